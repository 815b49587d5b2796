//! The task state machine of the paper's Fig. 3: each state is a motion primitive
//! producing X_d (quintic segments), the hand command, I_m and the stiffness
//! resets; failure arrows lead to Homing (the safe state), then Idle with the
//! outcome.
//!
//! Forces read here are the conditioned F_ext of the self-tuner, in its sign
//! convention: the wrench the environment exerts on the robot, so a payload's
//! weight reads negative z and an obstacle met while advancing along `dir` reads
//! negative along `dir`.

use nalgebra::{Isometry3, UnitQuaternion, Vector3, Vector6};

use common::geometry::InteractionField;

use crate::core::approach::{self, ArmGeometry};
use crate::core::config::{FsmConfig, MotionConfig};
use crate::core::controller::trajectory::{PoseSample, PoseSegment};
use crate::core::events::{Event, EventSink};
use crate::core::events::{FsmState, Outcome};

mod carry;
mod place;
#[cfg(test)]
mod tests;
mod touch;

pub use place::{lean_direction, leaned};

/// How long an abort holds still before Homing, s: long enough for the arm to
/// come to rest and the operator to see it stop.
pub const SAFE_HOLD_S: f64 = 1.0;

/// What the task needs from a target, copied so the step owns it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskTarget {
    /// base_from_grasp
    pub grasp: Isometry3<f64>,
    pub field: InteractionField,
    /// 1-σ position uncertainty, m.
    pub uncertainty_m: f64,
}

/// What happens to the interaction field this cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FieldOp {
    Keep,
    /// The hand closed on the stick: the field follows the hand.
    Attach,
    /// The hand let go: the field stays where it is.
    Release,
}

#[derive(Debug, Clone, Copy)]
pub struct FsmInput<'a> {
    /// Task clock (frozen while paused), ns.
    pub task_ns: u64,
    /// Robot clock, for events, ns.
    pub robot_ns: u64,
    pub x_a: &'a Isometry3<f64>,
    /// Conditioned F_ext.
    pub force: &'a Vector6<f64>,
    /// F_ext low-passed, without the conditioning's dead-band: what contact
    /// detection reads (a compliant touch builds force slowly).
    pub filtered: &'a Vector6<f64>,
    /// Hand reading, 0 open .. 1 closed.
    pub hand: f64,
}

impl FsmInput<'_> {
    /// Task seconds since the task time `from`, ns.
    fn since_s(&self, from: u64) -> f64 {
        self.task_ns.saturating_sub(from) as f64 * 1e-9
    }
}

#[derive(Debug, Clone, Copy)]
pub struct FsmOutput {
    pub desired: PoseSample,
    /// I_m
    pub interaction: bool,
    pub hand_command: f64,
    /// Set K_c to this (state entry); `None` leaves it to the law.
    pub stiffness: Option<Vector6<f64>>,
    /// Adjust's search compliance: the torque uses this K_c instead of the
    /// law's, which it leaves alone (it may lie below the law's bounds).
    pub search_stiffness: Option<Vector6<f64>>,
    pub field: FieldOp,
    /// The ground has the object: a falling force is its rebound, not a load, so
    /// the law may only soften (the paper's Place Down ends here).
    pub soften_only: bool,
    /// Lowering, before the ground has it: a rising force is the held load
    /// swinging, not the ground, so the law may only stiffen.
    pub stiffen_only: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Stage {
    Idle,
    Homing,
    ReachPreGrasp,
    ReachApproach,
    /// The touch search: advances toward the expected surface at the lateral
    /// offsets of the pattern in turn, moving across between them.
    Adjust {
        /// Index into the lateral offsets.
        attempt: usize,
        /// Advancing (else moving to the next offset's standoff).
        advancing: bool,
        /// F_ext when this move began.
        baseline: Vector6<f64>,
    },
    Grasp,
    Pick {
        confirmed: bool,
        light_since: Option<u64>,
    },
    Hold,
    MoveAway {
        light_since: Option<u64>,
    },
    PlaceTilt {
        baseline_z: f64,
    },
    PlaceLower {
        baseline_z: f64,
    },
    /// The ground has touched the stick; lowering goes on, softly, until it
    /// carries the weight.
    PlaceRelieve {
        baseline_z: f64,
        since: u64,
    },
    PlaceSettle {
        since: u64,
    },
    /// Opening the hand. With `give` (after a placement: the ground carries
    /// the stick) X_d gives way where what the hand lets go of pushes it.
    UngraspOpen {
        give: Option<Give>,
    },
    UngraspRetreat,
    SafeHold,
}

/// X_d following the hand while it opens: from where the opening began, as of
/// the last cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Give {
    from: Isometry3<f64>,
    last_ns: u64,
}

impl Stage {
    fn state(self) -> FsmState {
        match self {
            Stage::Idle => FsmState::Idle,
            Stage::Homing => FsmState::Homing,
            Stage::ReachPreGrasp | Stage::ReachApproach => FsmState::Reach,
            Stage::Adjust { .. } => FsmState::Adjust,
            Stage::Grasp => FsmState::Grasp,
            Stage::Pick { .. } => FsmState::Pick,
            Stage::Hold => FsmState::Hold,
            Stage::MoveAway { .. } => FsmState::MoveAway,
            Stage::PlaceTilt { .. }
            | Stage::PlaceLower { .. }
            | Stage::PlaceRelieve { .. }
            | Stage::PlaceSettle { .. } => FsmState::PlaceDown,
            Stage::UngraspOpen { .. } | Stage::UngraspRetreat => FsmState::Ungrasp,
            Stage::SafeHold => FsmState::SafeHold,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Fsm {
    cfg: FsmConfig,
    grasp_from_tcp: UnitQuaternion<f64>,
    arm: ArmGeometry,
    k_default: Vector6<f64>,
    k_search: Vector6<f64>,
    home: Isometry3<f64>,
    stage: Stage,
    /// The TCP's pose at the grasp point of the task's target, as Reach chose it.
    grasp_tcp: Option<Isometry3<f64>>,
    segment: PoseSegment,
    entered_ns: u64,
    target: Option<TaskTarget>,
    /// The outcome the task ends with once Homing has arrived.
    ending: Option<Outcome>,
    outcome: Option<Outcome>,
    hand_command: f64,
    /// Free-space F_ext (filtered) at the start of Reach.
    f_free: Vector6<f64>,
    /// F_ext (filtered) when the hand began to close.
    f_grasp: Vector6<f64>,
    /// The held stick's axis, upper end, in the TCP frame (from the grasp frame).
    stick_in_tcp: Vector3<f64>,
    pending_stiffness: Option<Vector6<f64>>,
    pending_field: FieldOp,
    /// The touch search's offset the hand last closed at; `None` without the
    /// search (a grasp Adjust did not place cannot be retried beside itself).
    grasp_attempt: Option<usize>,
    /// After an empty grasp: the offset to search from once the hand is open.
    retry_attempt: Option<usize>,
    /// A dry run's: the arm is not moved, so what waits on it follows the
    /// reference instead ([`Fsm::rehearse`]).
    rehearsal: bool,
}

impl Fsm {
    /// `home` is the TCP pose of the homing posture; `k_default` the default K_c
    /// diagonal; `arm` what the approach to a target must keep reachable.
    pub fn new(
        cfg: &FsmConfig,
        home: Isometry3<f64>,
        k_default: Vector6<f64>,
        x_now: Isometry3<f64>,
        arm: ArmGeometry,
    ) -> Self {
        let [r, p, y] = cfg.reach.grasp_from_tcp_rpy;
        Fsm {
            cfg: cfg.clone(),
            grasp_from_tcp: UnitQuaternion::from_euler_angles(r, p, y),
            arm,
            k_default,
            k_search: search_stiffness(cfg, &k_default),
            home,
            stage: Stage::Idle,
            grasp_tcp: None,
            segment: PoseSegment::hold(x_now, 0),
            entered_ns: 0,
            target: None,
            ending: None,
            outcome: None,
            hand_command: 0.0,
            f_free: Vector6::zeros(),
            f_grasp: Vector6::zeros(),
            stick_in_tcp: Vector3::z(),
            pending_stiffness: None,
            pending_field: FieldOp::Keep,
            grasp_attempt: None,
            retry_attempt: None,
            rehearsal: false,
        }
    }

    /// For a dry run, where the torques are computed but not sent: the arm stays
    /// where it is, so every decision that waits on it takes the reference for
    /// it. A motion has arrived when its reference has; the search touches the
    /// stick at the surface vision expected; the lift confirms the grasp and the
    /// weight stays; the ground is met once the stick is lowered by as much as
    /// it was lifted. The hand is the real one and is read as it is.
    pub fn rehearse(&mut self) {
        self.rehearsal = true;
    }

    pub fn is_rehearsal(&self) -> bool {
        self.rehearsal
    }

    /// Live retuning at a cycle boundary: exchanges the task parameters with
    /// `cfg` (the caller keeps the old ones, so nothing is allocated or freed
    /// here) and takes a new default K_c. The Adjust axes and the grasp
    /// orientation stay as built; a segment under way keeps its timing.
    pub fn swap_config(&mut self, cfg: &mut FsmConfig, k_default: Vector6<f64>) {
        std::mem::swap(&mut self.cfg, cfg);
        self.k_default = k_default;
        self.k_search = search_stiffness(&self.cfg, &k_default);
    }

    pub fn state(&self) -> FsmState {
        self.stage.state()
    }

    pub fn outcome(&self) -> Option<Outcome> {
        self.outcome
    }

    pub fn target(&self) -> Option<&TaskTarget> {
        self.target.as_ref()
    }

    pub fn hand_command(&self) -> f64 {
        self.hand_command
    }

    pub fn is_running(&self) -> bool {
        self.stage != Stage::Idle
    }

    /// X_d now.
    pub fn desired(&self, task_ns: u64) -> PoseSample {
        self.segment.sample(task_ns)
    }

    /// Idle only: X_d follows `pose` (nothing commands the arm, or it was moved).
    pub fn track(&mut self, pose: Isometry3<f64>, task_ns: u64) {
        if self.stage == Stage::Idle {
            self.segment = PoseSegment::hold(pose, task_ns);
        }
    }

    /// Start a task on `target`: Homing first, then Reach.
    pub fn start(
        &mut self,
        target: Option<TaskTarget>,
        task_ns: u64,
        robot_ns: u64,
        events: &mut impl EventSink,
    ) {
        if self.stage != Stage::Idle {
            return;
        }
        self.outcome = None;
        let Some(target) = target else {
            self.outcome = Some(Outcome::NoTarget);
            events.push(Event::TaskEnded {
                t_ns: robot_ns,
                outcome: Outcome::NoTarget,
            });
            return;
        };
        self.target = Some(target);
        self.grasp_tcp = None;
        self.ending = None;
        self.retry_attempt = None;
        self.enter_homing(task_ns, robot_ns, events);
    }

    /// Stop where X_d is now and end the task with `outcome`.
    pub fn stop(
        &mut self,
        outcome: Outcome,
        hold_at: Isometry3<f64>,
        task_ns: u64,
        robot_ns: u64,
        events: &mut impl EventSink,
    ) {
        if self.stage == Stage::Idle {
            return;
        }
        self.segment = PoseSegment::hold(hold_at, task_ns);
        self.finish(outcome, task_ns, robot_ns, events);
    }

    /// Abort: hold still where X_d is for [`SAFE_HOLD_S`], then Homing; the task
    /// ends `aborted`.
    pub fn abort(
        &mut self,
        hold_at: Isometry3<f64>,
        task_ns: u64,
        robot_ns: u64,
        events: &mut impl EventSink,
    ) {
        if !self.is_running() || self.stage == Stage::SafeHold {
            return;
        }
        self.ending = Some(Outcome::Aborted);
        self.segment = PoseSegment::hold(hold_at, task_ns);
        self.pending_stiffness = Some(self.k_default);
        self.enter(Stage::SafeHold, task_ns, robot_ns, events);
    }

    /// The targets are too old to move into contact on: ask for fresh ones and go
    /// home (Reach and Adjust only; later phases no longer use them).
    pub fn reperceive(&mut self, task_ns: u64, robot_ns: u64, events: &mut impl EventSink) {
        if matches!(
            self.state(),
            FsmState::Reach | FsmState::Adjust | FsmState::Homing
        ) && self.ending.is_none()
        {
            events.push(Event::ReperceiveRequested { t_ns: robot_ns });
            self.ending = Some(Outcome::TargetStale);
            self.enter_homing(task_ns, robot_ns, events);
        }
    }

    pub fn step(&mut self, inp: &FsmInput, events: &mut impl EventSink) -> FsmOutput {
        let (reference, rehearsed);
        let inp = if self.rehearsal {
            reference = self.segment.sample(inp.task_ns).pose;
            rehearsed = FsmInput {
                x_a: &reference,
                ..*inp
            };
            &rehearsed
        } else {
            inp
        };
        self.advance(inp, events);
        let state = self.state();
        FsmOutput {
            desired: self.segment.sample(inp.task_ns),
            // Turning a heavy stick shifts its load on the wrist and reads as
            // unloading: the law softens Place Down only once lowering begins.
            interaction: state.expects_interaction()
                && !matches!(self.stage, Stage::PlaceTilt { .. }),
            hand_command: self.hand_command,
            stiffness: self.pending_stiffness.take(),
            search_stiffness: self.search_stiffness(),
            field: std::mem::replace(&mut self.pending_field, FieldOp::Keep),
            soften_only: matches!(
                self.stage,
                Stage::PlaceRelieve { .. } | Stage::PlaceSettle { .. }
            ),
            stiffen_only: matches!(self.stage, Stage::PlaceLower { .. }),
        }
    }

    /// The torque's K_c while reaching and searching. Reaching and moving
    /// between search offsets, the approach stiffness, so the palm arrives where
    /// the search is aimed; advancing, the search compliance on every base axis
    /// the palm normal runs along, the approach stiffness across it.
    fn search_stiffness(&self) -> Option<Vector6<f64>> {
        let a = &self.cfg.adjust;
        let mut k = self.k_search;
        match self.stage {
            Stage::ReachPreGrasp | Stage::ReachApproach => {
                for i in 0..3 {
                    k[i] = a.approach_stiffness;
                }
            }
            Stage::Adjust { advancing, .. } => {
                let n = self.grasp_pose().rotation * Vector3::z();
                for i in 0..3 {
                    if !advancing || n[i].abs() < ALONG_NORMAL {
                        k[i] = a.approach_stiffness;
                    }
                }
            }
            _ => return None,
        }
        Some(k)
    }

    fn advance(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        match self.stage {
            Stage::Idle => {}
            Stage::Homing => self.advance_homing(inp, events),
            Stage::ReachPreGrasp => self.advance_reach_pre_grasp(inp, events),
            Stage::ReachApproach => self.advance_reach_approach(inp, events),
            Stage::Adjust {
                attempt,
                advancing,
                baseline,
            } => self.advance_adjust(attempt, advancing, &baseline, inp, events),
            Stage::Grasp => self.advance_grasp(inp, events),
            Stage::Pick {
                confirmed,
                light_since,
            } => self.advance_pick(confirmed, light_since, inp, events),
            Stage::Hold => self.advance_hold(inp, events),
            Stage::MoveAway { light_since } => self.advance_move_away(light_since, inp, events),
            Stage::PlaceTilt { baseline_z } => self.advance_place_tilt(baseline_z, inp, events),
            Stage::PlaceLower { baseline_z } => self.advance_place_lower(baseline_z, inp, events),
            Stage::PlaceRelieve { baseline_z, since } => {
                self.advance_place_relieve(baseline_z, since, inp)
            }
            Stage::PlaceSettle { since } => self.advance_place_settle(since, inp, events),
            Stage::UngraspOpen { give } => self.advance_ungrasp_open(give, inp),
            Stage::SafeHold => self.advance_safe_hold(inp, events),
            Stage::UngraspRetreat => self.advance_ungrasp_retreat(inp, events),
        }
    }

    /// Home reached: the next target's Reach, or the end of the task.
    fn advance_homing(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        if self.arrived(inp) {
            let outcome = self.ending.unwrap_or(Outcome::Done);
            match (self.ending, self.target) {
                (None, Some(target)) => self.enter_reach(&target, inp, events),
                _ => self.finish(outcome, t, inp.robot_ns, events),
            }
        } else if self.overdue(t, self.cfg.homing.settle_timeout_s) {
            let outcome = self.ending.unwrap_or(Outcome::HomingTimeout);
            self.finish(outcome, t, inp.robot_ns, events);
        }
    }

    /// Still after an abort, then Homing.
    fn advance_safe_hold(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        if inp.since_s(self.entered_ns) >= SAFE_HOLD_S {
            self.enter_homing(t, inp.robot_ns, events);
        }
    }

    fn enter(&mut self, stage: Stage, task_ns: u64, robot_ns: u64, events: &mut impl EventSink) {
        let from = self.state();
        self.stage = stage;
        self.entered_ns = task_ns;
        let to = self.state();
        if from != to {
            events.push(Event::StateChanged {
                t_ns: robot_ns,
                from,
                to,
            });
        }
    }

    fn enter_homing(&mut self, t: u64, robot_ns: u64, events: &mut impl EventSink) {
        let start = self.segment.sample(t).pose;
        self.enter(Stage::Homing, t, robot_ns, events);
        self.segment = PoseSegment::timed(start, self.home, t, &self.cfg.motion);
        self.hand_command = 0.0;
        self.pending_stiffness = Some(self.k_default);
    }

    /// A failure with the hand empty: straight to Homing.
    fn fail(&mut self, outcome: Outcome, inp: &FsmInput, events: &mut impl EventSink) {
        self.ending = Some(outcome);
        self.enter_homing(inp.task_ns, inp.robot_ns, events);
    }

    /// A failure with the hand closed: open it first.
    fn fail_holding(&mut self, outcome: Outcome, inp: &FsmInput, events: &mut impl EventSink) {
        self.ending = Some(outcome);
        self.enter_ungrasp(false, inp, events);
    }

    fn finish(
        &mut self,
        outcome: Outcome,
        task_ns: u64,
        robot_ns: u64,
        events: &mut impl EventSink,
    ) {
        self.enter(Stage::Idle, task_ns, robot_ns, events);
        let here = self.segment.sample(task_ns).pose;
        self.segment = PoseSegment::hold(here, task_ns);
        self.target = None;
        self.grasp_tcp = None;
        self.ending = None;
        self.outcome = Some(outcome);
        events.push(Event::TaskEnded {
            t_ns: robot_ns,
            outcome,
        });
    }

    fn arrived(&self, inp: &FsmInput) -> bool {
        let m: &MotionConfig = &self.cfg.motion;
        let end = self.segment.end();
        self.segment.finished(inp.task_ns)
            && (end.translation.vector - inp.x_a.translation.vector).norm() < m.position_tolerance
            && end.rotation.angle_to(&inp.x_a.rotation) < m.orientation_tolerance
    }

    /// A waypoint of Reach is passed when the arm is near it once its segment
    /// ended: the compliant arm may stop a few centimetres short of it against its
    /// friction, and nothing is touched there.
    fn passed(&self, inp: &FsmInput) -> bool {
        let end = self.segment.end();
        self.segment.finished(inp.task_ns)
            && (end.translation.vector - inp.x_a.translation.vector).norm()
                < self.cfg.reach.waypoint_tolerance
            && end.rotation.angle_to(&inp.x_a.rotation) < self.cfg.motion.orientation_tolerance
    }

    fn overdue(&self, t: u64, settle_s: f64) -> bool {
        self.segment.elapsed_s(t) > self.segment.duration_s() + settle_s
    }

    fn grasp_pose(&self) -> Isometry3<f64> {
        self.grasp_tcp.unwrap_or(*self.segment.end())
    }

    /// The TCP's pose at `target`'s grasp point: the grasp frame's, pitched as
    /// the arm needs ([`approach::choose`]).
    pub fn grasp_pose_of(&self, target: &TaskTarget) -> Isometry3<f64> {
        let tcp = Isometry3::from_parts(
            target.grasp.translation,
            target.grasp.rotation * self.grasp_from_tcp,
        );
        let back = target_surface_depth(target)
            + self.cfg.adjust.standoff
            + self.cfg.reach.pre_grasp_distance;
        approach::choose(&self.arm, &tcp, back, &self.cfg.reach)
    }
}

/// A stick thicker than this is not one the hand grasps; caps what a target's
/// geometry can say about where its surface is, m.
const MAX_SURFACE_DEPTH: f64 = 0.06;

/// How far in front of `target`'s grasp point, along the approach, the palm
/// meets the stick: its radius, from the grasp point's distance to the field's
/// axis.
fn target_surface_depth(target: &TaskTarget) -> f64 {
    let (p0, p1) = (target.field.p0(), target.field.p1());
    let axis = p1 - p0;
    let g = target.grasp.translation.vector - p0.coords;
    let along = axis.dot(&g) / axis.norm_squared().max(1e-12);
    (g - axis * along).norm().min(MAX_SURFACE_DEPTH)
}

/// A base axis counts as along the palm normal when it carries this much of it
/// (cos 60°).
const ALONG_NORMAL: f64 = 0.5;

/// K_c while searching: Adjust's stiffness on the translational axes, the
/// default on the rotational ones.
fn search_stiffness(cfg: &FsmConfig, k_default: &Vector6<f64>) -> Vector6<f64> {
    let mut k = *k_default;
    for i in 0..3 {
        k[i] = cfg.adjust.stiffness;
    }
    k
}
