//! What the edge reports and is told, in words the whole edge shares: the task's
//! states and outcomes, the safety layer's causes, the events of a step and the
//! operator's task commands. Every type is `Copy` and heap-free so the RT thread can
//! queue it.

use common::monitor::LinkState;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FsmState {
    /// No task: holding the pose.
    Idle,
    Homing,
    Reach,
    Adjust,
    Grasp,
    Pick,
    /// The perturbation window after Pick.
    Hold,
    MoveAway,
    PlaceDown,
    Ungrasp,
    /// After an abort: still, compliant, before Homing.
    SafeHold,
}

impl FsmState {
    /// Every state, in the order a task goes through them.
    pub const ALL: [FsmState; 11] = [
        FsmState::Idle,
        FsmState::Homing,
        FsmState::Reach,
        FsmState::Adjust,
        FsmState::Grasp,
        FsmState::Pick,
        FsmState::Hold,
        FsmState::MoveAway,
        FsmState::PlaceDown,
        FsmState::Ungrasp,
        FsmState::SafeHold,
    ];

    /// A phase of a task: neither idle nor held after an abort.
    pub fn is_task_phase(self) -> bool {
        !matches!(self, FsmState::Idle | FsmState::SafeHold)
    }

    pub fn name(self) -> &'static str {
        match self {
            FsmState::Idle => "Idle",
            FsmState::Homing => "Homing",
            FsmState::Reach => "Reach",
            FsmState::Adjust => "Adjust",
            FsmState::Grasp => "Grasp",
            FsmState::Pick => "Pick",
            FsmState::Hold => "Hold",
            FsmState::MoveAway => "MoveAway",
            FsmState::PlaceDown => "PlaceDown",
            FsmState::Ungrasp => "Ungrasp",
            FsmState::SafeHold => "SafeHold",
        }
    }

    /// I_m: an interaction is expected in Pick and Place Down.
    pub fn expects_interaction(self) -> bool {
        matches!(self, FsmState::Pick | FsmState::PlaceDown)
    }
}

/// How a task ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Outcome {
    Done,
    Aborted,
    /// Start without a usable target.
    NoTarget,
    ReachTimeout,
    HomingTimeout,
    /// Adjust travelled its maximum without contact.
    NoContact,
    HandNotClosed,
    GraspNotConfirmed,
    ObjectLost,
    HandNotOpened,
    SafetyStop(TripCause),
    /// FRI stopped commanding mid-task and the arm moved away from X_d meanwhile.
    CommandingLost,
    /// The targets grew too old to move into contact on (the link was down).
    TargetStale,
}

impl Outcome {
    pub fn name(self) -> &'static str {
        match self {
            Outcome::Done => "done",
            Outcome::Aborted => "aborted",
            Outcome::NoTarget => "no_target",
            Outcome::ReachTimeout => "reach_timeout",
            Outcome::HomingTimeout => "homing_timeout",
            Outcome::NoContact => "no_contact",
            Outcome::HandNotClosed => "hand_not_closed",
            Outcome::GraspNotConfirmed => "grasp_not_confirmed",
            Outcome::ObjectLost => "object_lost",
            Outcome::HandNotOpened => "hand_not_opened",
            Outcome::SafetyStop(_) => "safety_stop",
            Outcome::CommandingLost => "commanding_lost",
            Outcome::TargetStale => "target_stale",
        }
    }
}

/// Why the hold was latched.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TripCause {
    /// A joint exceeded its velocity limit.
    JointVelocity {
        joint: u8,
    },
    /// A joint is past its position limit.
    JointPosition {
        joint: u8,
    },
    CartesianSpeed,
    ExternalForce,
    ExternalTorque,
    /// Something was NaN or infinite.
    NonFinite(FaultSource),
}

/// Where a non-finite value was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FaultSource {
    /// The measured joint state or its velocity estimate.
    Measurement,
    /// The external torque or the wrench estimated from it.
    ExternalForce,
    /// The torque the controller proposed.
    Command,
}

/// A limit that started shaping the torque this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LimitCause {
    Torque { joint: u8 },
    TorqueRate { joint: u8 },
    PositionMargin { joint: u8 },
    VelocityMargin { joint: u8 },
}

impl Default for FsmState {
    fn default() -> Self {
        FsmState::Idle
    }
}

/// Something the edge reports; `Copy` and heap-free so the RT thread can queue it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    StateChanged {
        t_ns: u64,
        from: FsmState,
        to: FsmState,
    },
    SafetyTrip {
        t_ns: u64,
        cause: TripCause,
    },
    /// A safety limit started shaping the torque (reported when it starts).
    SafetyLimit {
        t_ns: u64,
        cause: LimitCause,
    },
    Fault {
        t_ns: u64,
        what: FaultSource,
    },
    TaskEnded {
        t_ns: u64,
        outcome: Outcome,
    },
    /// Adjust found nothing where vision put the target.
    ReperceiveRequested {
        t_ns: u64,
    },
    /// The payload's weight confirmed the grasp, N.
    GraspConfirmed {
        t_ns: u64,
        weight_n: f64,
    },
    ObjectLost {
        t_ns: u64,
    },
    /// The hand closed holding nothing; the touch search goes on at this
    /// lateral offset, m.
    GraspMissed {
        t_ns: u64,
        next_offset_m: f64,
    },
    /// Place Down stopped lowering: with ground contact, or at its lowest point.
    GroundContact {
        t_ns: u64,
        found: bool,
    },
    CommandingChanged {
        t_ns: u64,
        commanding: bool,
    },
    CommandIgnored {
        t_ns: u64,
        command: TaskCommand,
    },
    /// A command still waiting (a START for FRI to command) passed its expiry
    /// and was dropped: the station had told its operator it failed.
    CommandExpired {
        t_ns: u64,
        command: TaskCommand,
    },
    /// The edge's link side stopped refreshing the controller's view of the
    /// station link: the controller treats the link as LOST on its own.
    LinkSilent {
        t_ns: u64,
        silent_ms: u32,
    },
    /// The link monitor's judgement of the station link changed.
    LinkChanged {
        t_ns: u64,
        state: LinkState,
    },
    /// The link-loss policy paused (`hold`) or ended (`home`) the task, or
    /// resumed it when the link returned.
    LinkPolicy {
        t_ns: u64,
        action: LinkAction,
    },
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkAction {
    Paused,
    Resumed,
    /// The link returned; the policy leaves the resume to the operator.
    AwaitingOperator,
    Homing,
}

pub trait EventSink {
    fn push(&mut self, event: Event);
}

/// A command as the link hands it to the controller: a ticket, so the link can
/// tell the station what became of it, and the robot time after which it must
/// not act.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CommandOrder {
    pub command: TaskCommand,
    pub ticket: u32,
    pub expires_ns: u64,
}

impl CommandOrder {
    /// A command with no station behind it (`--once`, a test): it never expires.
    pub fn local(command: TaskCommand) -> Self {
        CommandOrder {
            command,
            ticket: 0,
            expires_ns: u64::MAX,
        }
    }
}

/// What the controller did with a ticketed command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Verdict {
    #[default]
    Applied,
    /// Not possible in the task's state (e.g. a RESUME with nothing held).
    Ignored,
    Expired,
    /// More commands waited than the controller keeps.
    Dropped,
}

/// One command's verdict, kept for the link to read back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CommandFate {
    pub ticket: u32,
    pub verdict: Verdict,
}

/// Operator (or `--once`) commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskCommand {
    Start,
    Pause,
    Resume,
    Abort,
}
