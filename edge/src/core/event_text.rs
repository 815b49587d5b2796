//! What an event is called: its kind (the wire's `EventKind`, which the station,
//! the flight log and scripts match on) and a sentence for the operator. The
//! time is not in the sentence: every event carries it beside the text.

use std::fmt;

use common::wire::EventKind;

use crate::core::events::Outcome;
use crate::core::events::{Event, LinkAction, TaskCommand};
use crate::core::events::{FaultSource, LimitCause, TripCause};

impl Event {
    /// The kind the wire and the flight log carry.
    pub fn kind(&self) -> EventKind {
        match self {
            Event::StateChanged { .. } => EventKind::State,
            Event::SafetyTrip { .. } => EventKind::SafetyTrip,
            Event::SafetyLimit { .. } => EventKind::SafetyLimit,
            Event::Fault { .. } => EventKind::Fault,
            Event::TaskEnded { .. } => EventKind::TaskEnded,
            Event::ReperceiveRequested { .. } => EventKind::Reperceive,
            Event::GraspConfirmed { .. } => EventKind::GraspConfirmed,
            Event::ObjectLost { .. } => EventKind::ObjectLost,
            Event::GraspMissed { .. } => EventKind::GraspMissed,
            Event::GroundContact { .. } => EventKind::GroundContact,
            Event::CommandingChanged { .. } => EventKind::Commanding,
            Event::CommandIgnored { .. } | Event::CommandExpired { .. } => {
                EventKind::CommandIgnored
            }
            Event::LinkChanged { .. } | Event::LinkSilent { .. } => EventKind::Link,
            Event::LinkPolicy { .. } => EventKind::LinkPolicy,
        }
    }
}

/// Joints as KUKA names them, A1..A7.
struct Joint(u8);

impl fmt::Display for Joint {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "A{}", u32::from(self.0) + 1)
    }
}

impl fmt::Display for FaultSource {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            FaultSource::Measurement => "the measured joint state",
            FaultSource::ExternalForce => "the external force estimate",
            FaultSource::Command => "the commanded torque",
        })
    }
}

impl fmt::Display for TripCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            TripCause::JointVelocity { joint } => {
                write!(f, "{} over its velocity limit", Joint(joint))
            }
            TripCause::JointPosition { joint } => {
                write!(f, "{} past its position limit", Joint(joint))
            }
            TripCause::CartesianSpeed => f.write_str("TCP speed over its limit"),
            TripCause::ExternalForce => f.write_str("external force over its limit"),
            TripCause::ExternalTorque => f.write_str("external joint torque over its limit"),
            TripCause::NonFinite(source) => write!(f, "a non-finite value in {source}"),
        }
    }
}

impl fmt::Display for LimitCause {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            LimitCause::Torque { joint } => write!(f, "torque of {} clamped", Joint(joint)),
            LimitCause::TorqueRate { joint } => {
                write!(f, "torque rate of {} clamped", Joint(joint))
            }
            LimitCause::PositionMargin { joint } => {
                write!(
                    f,
                    "{} within its margin of the position limit",
                    Joint(joint)
                )
            }
            LimitCause::VelocityMargin { joint } => {
                write!(
                    f,
                    "{} within its margin of the velocity limit",
                    Joint(joint)
                )
            }
        }
    }
}

impl fmt::Display for Outcome {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Outcome::Done => f.write_str("done"),
            Outcome::Aborted => f.write_str("aborted by the operator"),
            Outcome::NoTarget => f.write_str("no usable target"),
            Outcome::ReachTimeout => f.write_str("the reach did not settle in time"),
            Outcome::HomingTimeout => f.write_str("homing did not settle in time"),
            Outcome::NoContact => f.write_str("the touch search found nothing"),
            Outcome::HandNotClosed => f.write_str("the hand did not close"),
            Outcome::GraspNotConfirmed => f.write_str("no weight in the hand after the grasp"),
            Outcome::ObjectLost => f.write_str("the object slipped from the hand"),
            Outcome::HandNotOpened => f.write_str("the hand did not open"),
            Outcome::SafetyStop(cause) => write!(f, "safety stop: {cause}"),
            Outcome::CommandingLost => f.write_str("FRI stopped commanding and the arm moved"),
            Outcome::TargetStale => f.write_str("the targets grew too old while the link was down"),
        }
    }
}

fn command_word(command: TaskCommand) -> &'static str {
    match command {
        TaskCommand::Start => "start",
        TaskCommand::Pause => "pause",
        TaskCommand::Resume => "resume",
        TaskCommand::Abort => "abort",
    }
}

impl fmt::Display for Event {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Event::StateChanged { from, to, .. } => {
                write!(f, "{} → {}", from.name(), to.name())
            }
            Event::SafetyTrip { cause, .. } => write!(f, "safety trip: {cause}; holding"),
            Event::SafetyLimit { cause, .. } => write!(f, "safety limit: {cause}"),
            Event::Fault { what, .. } => write!(f, "fault: a non-finite value in {what}"),
            Event::TaskEnded { outcome, .. } => write!(f, "task ended: {outcome}"),
            Event::ReperceiveRequested { .. } => f.write_str("new targets wanted"),
            Event::GraspConfirmed { weight_n, .. } => {
                write!(f, "grasp confirmed: {weight_n:.1} N in the hand")
            }
            Event::ObjectLost { .. } => f.write_str("object lost from the hand"),
            Event::GraspMissed { next_offset_m, .. } => write!(
                f,
                "no weight in the closed hand: opening, touching again at {:+.0} cm across the stick",
                next_offset_m * 100.0
            ),
            Event::GroundContact { found: true, .. } => f.write_str("ground contact"),
            Event::GroundContact { found: false, .. } => {
                f.write_str("lowest point reached without ground contact")
            }
            Event::CommandingChanged { commanding, .. } => f.write_str(if commanding {
                "FRI commanding started"
            } else {
                "FRI commanding stopped"
            }),
            Event::CommandIgnored { command, .. } => {
                write!(f, "{} ignored in this state", command_word(command))
            }
            Event::CommandExpired { command, .. } => write!(
                f,
                "{} expired before it could act: dropped",
                command_word(command)
            ),
            Event::LinkSilent { silent_ms, .. } => write!(
                f,
                "the link side has not refreshed the station link for {silent_ms} ms: treating it as LOST"
            ),
            Event::LinkChanged { state, .. } => write!(f, "station link {}", state.name()),
            Event::LinkPolicy { action, .. } => f.write_str(match action {
                LinkAction::Paused => "station link lost: task paused",
                LinkAction::Resumed => "station link back: task resumed",
                LinkAction::AwaitingOperator => {
                    "station link back: the task stays paused until the operator resumes it"
                }
                LinkAction::Homing => "station link lost: going home",
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::events::FsmState;

    #[test]
    fn operators_read_words_not_debug_output() {
        let cases = [
            (
                Event::CommandingChanged {
                    t_ns: 344_000_000,
                    commanding: true,
                },
                "commanding",
                "FRI commanding started",
            ),
            (
                Event::SafetyLimit {
                    t_ns: 0,
                    cause: LimitCause::PositionMargin { joint: 3 },
                },
                "safety_limit",
                "safety limit: A4 within its margin of the position limit",
            ),
            (
                Event::StateChanged {
                    t_ns: 0,
                    from: FsmState::Grasp,
                    to: FsmState::Pick,
                },
                "state",
                "Grasp → Pick",
            ),
            (
                Event::TaskEnded {
                    t_ns: 0,
                    outcome: Outcome::SafetyStop(TripCause::JointVelocity { joint: 0 }),
                },
                "task_ended",
                "task ended: safety stop: A1 over its velocity limit",
            ),
        ];
        for (event, kind, text) in cases {
            assert_eq!(event.kind().word(), kind);
            assert_eq!(event.to_string(), text);
        }
    }

    #[test]
    fn no_text_carries_a_field_name_or_a_brace() {
        let events = [
            Event::GraspConfirmed {
                t_ns: 1,
                weight_n: 19.61,
            },
            Event::GroundContact {
                t_ns: 1,
                found: false,
            },
            Event::Fault {
                t_ns: 1,
                what: FaultSource::Command,
            },
            Event::CommandIgnored {
                t_ns: 1,
                command: TaskCommand::Resume,
            },
            Event::LinkPolicy {
                t_ns: 1,
                action: LinkAction::Homing,
            },
        ];
        for e in events {
            let text = e.to_string();
            assert!(
                !text.contains('{') && !text.contains("t_ns") && !text.contains('_'),
                "{text}"
            );
        }
    }
}
