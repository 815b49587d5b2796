//! The task state machine of the paper's Fig. 3: each state is a motion primitive
//! producing X_d (quintic segments), the hand command, I_m and the stiffness
//! resets; failure arrows lead to Homing (the safe state), then Idle with the
//! outcome.
//!
//! Forces read here are the conditioned F_ext of the self-tuner, in its sign
//! convention: the wrench the environment exerts on the robot, so a payload's
//! weight reads negative z and an obstacle met while advancing along `dir` reads
//! negative along `dir`.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

use common::geometry::InteractionField;

use crate::core::approach::{self, ArmGeometry};
use crate::core::config::{FsmConfig, MotionConfig};
use crate::core::controller::trajectory::{PoseSample, PoseSegment};
use crate::core::events::{Event, EventSink};
use crate::core::events::{FsmState, Outcome};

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
        }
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
        let t = inp.task_ns;
        let since = |from: u64| t.saturating_sub(from) as f64 * 1e-9;
        let m = self.cfg.motion;
        match self.stage {
            Stage::Idle => {}
            Stage::Homing => {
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
            Stage::ReachPreGrasp => {
                if self.passed(inp) {
                    let end = self.standoff(0);
                    self.segment = PoseSegment::timed(*self.segment.end(), end, t, &m);
                    self.stage = Stage::ReachApproach;
                } else if self.overdue(t, self.cfg.reach.settle_timeout_s) {
                    self.fail(Outcome::ReachTimeout, inp, events);
                }
            }
            Stage::ReachApproach => {
                if self.touched(inp.filtered, &self.f_free) {
                    // Nearer than vision said: the hand is at it already.
                    let at = self.touched_pose(inp);
                    self.grasp_attempt = self.cfg.adjust.enabled.then_some(0);
                    self.enter_grasp(at, inp, events);
                } else if self.passed(inp) {
                    self.enter_adjust(inp, events);
                } else if self.overdue(t, self.cfg.reach.settle_timeout_s) {
                    self.fail(Outcome::ReachTimeout, inp, events);
                }
            }
            Stage::Adjust {
                attempt,
                advancing,
                baseline,
            } => {
                if self.touched(inp.filtered, &baseline) {
                    let at = self.touched_pose(inp);
                    self.grasp_attempt = Some(attempt);
                    self.enter_grasp(at, inp, events);
                } else if self.segment.finished(t) {
                    if advancing {
                        self.next_search(attempt + 1, inp, events);
                    } else {
                        self.advance_search(attempt, inp);
                    }
                }
            }
            Stage::Grasp => {
                if inp.hand >= self.cfg.grasp.closed_threshold {
                    self.enter_pick(inp, events);
                } else if since(self.entered_ns) > self.cfg.grasp.timeout_s {
                    self.fail_holding(Outcome::HandNotClosed, inp, events);
                }
            }
            Stage::Pick {
                confirmed,
                light_since,
            } => {
                let weight = self.f_grasp[2] - inp.filtered[2];
                let risen =
                    self.segment.sample(t).pose.translation.z - self.segment.start().translation.z;
                if !confirmed && risen >= self.cfg.pick.confirm_lift {
                    if weight >= self.cfg.pick.payload_min_force {
                        events.push(Event::GraspConfirmed {
                            t_ns: inp.robot_ns,
                            weight_n: weight,
                        });
                        self.stage = Stage::Pick {
                            confirmed: true,
                            light_since: None,
                        };
                    } else {
                        self.missed_grasp(inp, events);
                    }
                    return;
                }
                if confirmed {
                    let Some(light) = self.watch_weight(weight, light_since, t) else {
                        self.lose_object(inp, events);
                        return;
                    };
                    self.stage = Stage::Pick {
                        confirmed,
                        light_since: light,
                    };
                    if self.segment.finished(t)
                        && since(self.entered_ns)
                            >= self.segment.duration_s() + self.cfg.pick.settle_s
                    {
                        if self.cfg.hold.duration_s > 0.0 {
                            self.enter(Stage::Hold, t, inp.robot_ns, events);
                            let here = *self.segment.end();
                            self.segment = PoseSegment::hold(here, t);
                        } else {
                            self.enter_move_away(inp, events);
                        }
                    }
                }
            }
            Stage::Hold => {
                if since(self.entered_ns) >= self.cfg.hold.duration_s {
                    self.enter_move_away(inp, events);
                }
            }
            Stage::MoveAway { light_since } => {
                let weight = self.f_grasp[2] - inp.filtered[2];
                let Some(light) = self.watch_weight(weight, light_since, t) else {
                    self.lose_object(inp, events);
                    return;
                };
                self.stage = Stage::MoveAway { light_since: light };
                if self.segment.finished(t) {
                    let start = *self.segment.end();
                    let from_wall = self.grasp_pose().rotation * -Vector3::z();
                    let away = lean_direction(
                        self.cfg.move_away.offset,
                        &from_wall,
                        self.cfg.place_down.lean_from_wall,
                        self.cfg.place_down.clear_of_base,
                        &start.translation.vector,
                    );
                    let below = self.target.as_ref().map_or(0.0, seen_below_grasp);
                    let end = leaned(
                        &start,
                        &self.stick_in_tcp,
                        self.cfg.place_down.tilt,
                        &away,
                        below,
                    );
                    self.enter(
                        Stage::PlaceTilt {
                            baseline_z: inp.force[2],
                        },
                        t,
                        inp.robot_ns,
                        events,
                    );
                    // Timed by the turn: the hand's travel is the turn about the
                    // lower end, which stays put, not a move of its own.
                    let turn = start.rotation.angle_to(&end.rotation);
                    let duration = (turn / m.angular_speed).max(m.min_duration_s);
                    self.segment = PoseSegment::new(start, end, t, duration);
                }
            }
            Stage::PlaceTilt { baseline_z } => {
                // A low grasp or a short arm can put the lower end on the ground
                // while the stick still tilts: that is the ground contact too.
                if self.grounded(inp, baseline_z) {
                    events.push(Event::GroundContact {
                        t_ns: inp.robot_ns,
                        found: true,
                    });
                    self.settle(t);
                } else if self.segment.finished(t) {
                    let start = *self.segment.end();
                    let d = &self.cfg.place_down;
                    let end = Isometry3::translation(0.0, 0.0, -d.max_lower) * start;
                    self.segment = PoseSegment::new(start, end, t, d.max_lower / d.lower_speed);
                    self.stage = Stage::PlaceLower {
                        baseline_z: inp.force[2],
                    };
                }
            }
            Stage::PlaceLower { baseline_z } => {
                if self.grounded(inp, baseline_z) {
                    events.push(Event::GroundContact {
                        t_ns: inp.robot_ns,
                        found: true,
                    });
                    self.stage = Stage::PlaceRelieve {
                        baseline_z,
                        since: t,
                    };
                } else if self.segment.finished(t) {
                    events.push(Event::GroundContact {
                        t_ns: inp.robot_ns,
                        found: false,
                    });
                    self.settle(t);
                }
            }
            Stage::PlaceRelieve {
                baseline_z,
                since: from,
            } => {
                // The law softens only as the ground takes the weight off the
                // hand; stopping at first contact would leave it half-stiff.
                let d = &self.cfg.place_down;
                let held = (self.f_grasp[2] - baseline_z).max(0.0);
                let relieved = inp.force[2] - baseline_z >= d.relieve_share * held;
                if relieved || self.segment.finished(t) || since(from) >= d.settle_s {
                    self.settle(t);
                }
            }
            Stage::PlaceSettle { since: from } => {
                if since(from) >= self.cfg.place_down.settle_s {
                    self.ending = None;
                    self.enter_ungrasp(true, inp, events);
                }
            }
            Stage::UngraspOpen { give } => {
                if let Some(g) = give {
                    let dt = t.saturating_sub(g.last_ns) as f64 * 1e-9;
                    let held = self.segment.sample(t).pose;
                    let given = self.give_way(&held, inp.x_a, &g.from, dt);
                    self.segment = PoseSegment::hold(given, t);
                    self.stage = Stage::UngraspOpen {
                        give: Some(Give { last_ns: t, ..g }),
                    };
                }
                let open = inp.hand <= self.cfg.ungrasp.open_threshold;
                let late = since(self.entered_ns) > self.cfg.ungrasp.timeout_s;
                if open || late {
                    if !open && self.ending.is_none() {
                        self.ending = Some(Outcome::HandNotOpened);
                    }
                    let start = self.segment.sample(t).pose;
                    let end = start * Translation3::new(0.0, 0.0, -self.cfg.ungrasp.retreat);
                    self.segment = PoseSegment::timed(start, end, t, &m);
                    self.stage = Stage::UngraspRetreat;
                }
            }
            Stage::SafeHold => {
                if since(self.entered_ns) >= SAFE_HOLD_S {
                    self.enter_homing(t, inp.robot_ns, events);
                }
            }
            Stage::UngraspRetreat => {
                if self.segment.finished(t) {
                    if let Some(attempt) =
                        self.retry_attempt.take().filter(|_| self.ending.is_none())
                    {
                        self.enter(
                            Stage::Adjust {
                                attempt,
                                advancing: false,
                                baseline: *inp.filtered,
                            },
                            t,
                            inp.robot_ns,
                            events,
                        );
                        self.next_search(attempt, inp, events);
                        return;
                    }
                    if self.ending.is_none() {
                        self.ending = Some(Outcome::Done);
                    }
                    self.enter_homing(t, inp.robot_ns, events);
                }
            }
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

    fn enter_reach(&mut self, target: &TaskTarget, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        let start = self.segment.sample(t).pose;
        self.grasp_tcp = Some(self.grasp_pose_of(target));
        let standoff = self.standoff(0);
        let back = standoff.rotation * Vector3::z() * -self.cfg.reach.pre_grasp_distance;
        let pre = Isometry3::from_parts(
            Translation3::from(standoff.translation.vector + back),
            standoff.rotation,
        );
        self.f_free = *inp.filtered;
        self.enter(Stage::ReachPreGrasp, t, inp.robot_ns, events);
        self.segment = PoseSegment::timed(start, pre, t, &self.cfg.motion);
    }

    fn enter_adjust(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        if !self.cfg.adjust.enabled {
            let at = self.segment.sample(inp.task_ns).pose;
            self.grasp_attempt = None;
            self.enter_grasp(at, inp, events);
            return;
        }
        self.enter(
            Stage::Adjust {
                attempt: 0,
                advancing: true,
                baseline: *inp.filtered,
            },
            inp.task_ns,
            inp.robot_ns,
            events,
        );
        self.advance_search(0, inp);
    }

    /// Advances from `attempt`'s standoff toward the expected surface and past it
    /// by the target's uncertainty, compliantly, at the Adjust speed.
    fn advance_search(&mut self, attempt: usize, inp: &FsmInput) {
        let t = inp.task_ns;
        let a = &self.cfg.adjust;
        let sigma = self.target.map_or(0.0, |target| target.uncertainty_m);
        let travel =
            (self.surface_depth() + a.standoff + a.sigmas * sigma + a.margin).min(a.max_travel);
        let start = self.segment.sample(t).pose;
        let step = start.rotation * Vector3::z() * travel;
        let end = Isometry3::translation(step.x, step.y, step.z) * start;
        self.segment = PoseSegment::new(start, end, t, travel / a.speed);
        self.stage = Stage::Adjust {
            attempt,
            advancing: true,
            baseline: *inp.filtered,
        };
    }

    /// After an advance that touched nothing: across to the next lateral offset
    /// of the search pattern, or, with none left, home asking for new targets.
    fn next_search(&mut self, attempt: usize, inp: &FsmInput, events: &mut impl EventSink) {
        if attempt >= self.search_offsets().len() {
            events.push(Event::ReperceiveRequested { t_ns: inp.robot_ns });
            self.fail(Outcome::NoContact, inp, events);
            return;
        }
        let t = inp.task_ns;
        // From where the palm is: the compliant advance may have left X_d ahead
        // of it, against a surface too soft to reach the contact force, and the
        // stiffer move across would then press the palm into it.
        let start = self.touched_pose(inp);
        let end = self.standoff(attempt);
        let a = &self.cfg.adjust;
        let distance = (end.translation.vector - start.translation.vector).norm();
        // Back out and across a little faster than the advance: nothing is near.
        self.segment = PoseSegment::new(start, end, t, (distance / (2.0 * a.speed)).max(0.2));
        self.stage = Stage::Adjust {
            attempt,
            advancing: false,
            baseline: *inp.filtered,
        };
    }

    /// The lateral offsets the search tries, along the TCP's x (across the
    /// stick, in the wall's plane): 0, then +s, −s, +2s, … out to the
    /// uncertainty (at least one step each way), never past `max_lateral`.
    fn search_offsets(&self) -> SearchOffsets {
        let a = &self.cfg.adjust;
        let sigma = self.target.map_or(0.0, |target| target.uncertainty_m);
        let reach = (a.sigmas * sigma).max(a.lateral_step).min(a.max_lateral);
        let steps = if a.lateral_step > 0.0 {
            (reach / a.lateral_step + 1e-9).floor() as usize
        } else {
            0
        };
        SearchOffsets {
            step: a.lateral_step,
            count: 1 + 2 * steps,
        }
    }

    /// How far in front of the grasp point, along the approach, the palm meets
    /// the stick: its radius, from the grasp point's distance to the field's axis.
    fn surface_depth(&self) -> f64 {
        self.target.as_ref().map_or(0.0, target_surface_depth)
    }

    /// Where the search stands before advancing at lateral offset `attempt`:
    /// the standoff short of the expected surface.
    fn standoff(&self, attempt: usize) -> Isometry3<f64> {
        let grasp = self.grasp_pose();
        let n = grasp.rotation * Vector3::z();
        let across = grasp.rotation * Vector3::x();
        let back = self.surface_depth() + self.cfg.adjust.standoff;
        let p =
            grasp.translation.vector - n * back + across * self.search_offsets().offset(attempt);
        Isometry3::from_parts(Translation3::from(p), grasp.rotation)
    }

    /// Closes the hand with X_d held at `at`.
    fn enter_grasp(&mut self, at: Isometry3<f64>, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        self.segment = PoseSegment::hold(at, t);
        self.f_grasp = *inp.filtered;
        self.hand_command = 1.0;
        self.pending_stiffness = Some(self.k_default);
        self.enter(Stage::Grasp, t, inp.robot_ns, events);
    }

    fn enter_pick(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        let start = self.segment.sample(t).pose;
        if let Some(target) = &self.target {
            self.stick_in_tcp = start.rotation.inverse() * (target.grasp.rotation * Vector3::x());
        }
        let p = &self.cfg.pick;
        let approach = start.rotation * Vector3::z();
        let horizontal = Vector3::new(approach.x, approach.y, 0.0);
        let back = if horizontal.norm() > 1e-6 {
            -horizontal.normalize() * p.pull_back
        } else {
            Vector3::zeros()
        };
        let end = Isometry3::translation(back.x, back.y, back.z + p.lift) * start;
        let motion = MotionConfig {
            linear_speed: p.speed,
            ..self.cfg.motion
        };
        self.enter(
            Stage::Pick {
                confirmed: false,
                light_since: None,
            },
            t,
            inp.robot_ns,
            events,
        );
        self.segment = PoseSegment::timed(start, end, t, &motion);
        self.pending_field = FieldOp::Attach;
    }

    fn enter_move_away(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        let start = self.segment.sample(t).pose;
        let [x, y, z] = self.cfg.move_away.offset;
        let end = Isometry3::translation(x, y, z) * start;
        self.enter(
            Stage::MoveAway { light_since: None },
            t,
            inp.robot_ns,
            events,
        );
        self.segment = PoseSegment::timed(start, end, t, &self.cfg.motion);
    }

    /// X_d jumps to where the hand actually is: the spring no longer loads the
    /// hand against what it holds, so letting go releases no stored wrench.
    /// With `give`, X_d goes on following the hand while it opens
    /// ([`Fsm::give_way`]).
    fn enter_ungrasp(&mut self, give: bool, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        self.segment = PoseSegment::hold(*inp.x_a, t);
        self.hand_command = 0.0;
        self.pending_field = FieldOp::Release;
        let give = give.then_some(Give {
            from: *inp.x_a,
            last_ns: t,
        });
        self.enter(Stage::UngraspOpen { give }, t, inp.robot_ns, events);
    }

    /// X_d moved from `held` toward the hand's pose `x_a` at the give-way
    /// speeds, never farther than the give-way reach from `from`: a stick that
    /// leans on the opening hand pushes it without winding up a spring that
    /// would snap the wrist back when the stick slips off; a stick that drags
    /// the hand on is held once the reach is used up.
    fn give_way(
        &self,
        held: &Isometry3<f64>,
        x_a: &Isometry3<f64>,
        from: &Isometry3<f64>,
        dt: f64,
    ) -> Isometry3<f64> {
        let u = &self.cfg.ungrasp;
        let toward = x_a.translation.vector - held.translation.vector;
        let step = u.give_speed * dt;
        let mut p = held.translation.vector
            + if toward.norm() > step {
                toward * (step / toward.norm())
            } else {
                toward
            };
        let off = p - from.translation.vector;
        if off.norm() > u.give_reach {
            p = from.translation.vector + off * (u.give_reach / off.norm());
        }
        let turn = held.rotation.angle_to(&x_a.rotation);
        let max_turn = u.give_angular_speed * dt;
        let mut r = if turn > max_turn {
            held.rotation
                .try_slerp(&x_a.rotation, max_turn / turn, 1e-9)
                .unwrap_or(held.rotation)
        } else {
            x_a.rotation
        };
        let turned = from.rotation.angle_to(&r);
        if turned > u.give_angle {
            r = from
                .rotation
                .try_slerp(&r, u.give_angle / turned, 1e-9)
                .unwrap_or(from.rotation);
        }
        Isometry3::from_parts(Translation3::from(p), r)
    }

    /// The hand closed but holds no weight: it closed beside the stick, which
    /// the touch found at the palm's edge. Open, back off, and search on from the
    /// next offset of the pattern; with none left the stick most likely still
    /// stands where vision saw it, so a fresh view is worth another try.
    fn missed_grasp(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let offsets = self.search_offsets();
        match self.grasp_attempt.map(|a| a + 1) {
            Some(attempt) if attempt < offsets.len() => {
                events.push(Event::GraspMissed {
                    t_ns: inp.robot_ns,
                    next_offset_m: offsets.offset(attempt),
                });
                self.retry_attempt = Some(attempt);
                self.enter_ungrasp(false, inp, events);
            }
            _ => {
                events.push(Event::ReperceiveRequested { t_ns: inp.robot_ns });
                self.fail_holding(Outcome::GraspNotConfirmed, inp, events);
            }
        }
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

    /// The ground carries part of the stick: F_z rose since `baseline_z` by the
    /// contact force and by a share of the weight the hand held, so turning a
    /// heavy stick (which moves its weight about the wrist) is not taken for it.
    fn grounded(&self, inp: &FsmInput, baseline_z: f64) -> bool {
        let d = &self.cfg.place_down;
        let held = (self.f_grasp[2] - baseline_z).max(0.0);
        inp.force[2] - baseline_z > d.contact_force.max(d.contact_share * held)
    }

    /// Ends the lowering where the hand is and lets the law soften before the
    /// hand opens.
    fn settle(&mut self, t: u64) {
        let here = self.segment.sample(t).pose;
        self.segment = PoseSegment::hold(here, t);
        self.stage = Stage::PlaceSettle { since: t };
    }

    fn lose_object(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        events.push(Event::ObjectLost { t_ns: inp.robot_ns });
        self.pending_field = FieldOp::Release;
        self.fail(Outcome::ObjectLost, inp, events);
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

    /// `Some(new light_since)` while the weight is still there; `None` once it has
    /// been below `lost_force` for `lost_time_s`.
    fn watch_weight(&self, weight: f64, light_since: Option<u64>, t: u64) -> Option<Option<u64>> {
        if weight >= self.cfg.pick.lost_force {
            return Some(None);
        }
        let from = light_since.unwrap_or(t);
        if t.saturating_sub(from) as f64 * 1e-9 >= self.cfg.pick.lost_time_s {
            None
        } else {
            Some(Some(from))
        }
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

    /// Where the hand is: the TCP's position as measured (the compliant X_d ran
    /// on ahead of it) with the approach's orientation. At a contact the grasp
    /// closes there, without pressing on.
    fn touched_pose(&self, inp: &FsmInput) -> Isometry3<f64> {
        Isometry3::from_parts(
            inp.x_a.translation,
            self.segment.sample(inp.task_ns).pose.rotation,
        )
    }

    /// A contact since `baseline`: the external force changed by more than
    /// Adjust's contact force, whichever way (the paper's ΔF_ext ≠ 0).
    fn touched(&self, force: &Vector6<f64>, baseline: &Vector6<f64>) -> bool {
        (force.fixed_rows::<3>(0) - baseline.fixed_rows::<3>(0)).norm()
            > self.cfg.adjust.contact_force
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

/// The lateral offsets of the touch search, in the order tried.
#[derive(Debug, Clone, Copy)]
struct SearchOffsets {
    step: f64,
    count: usize,
}

impl SearchOffsets {
    fn len(&self) -> usize {
        self.count
    }

    /// 0, +s, −s, +2s, −2s, …
    fn offset(&self, i: usize) -> f64 {
        let k = i.div_ceil(2) as f64;
        if i % 2 == 1 {
            k * self.step
        } else {
            -k * self.step
        }
    }
}

/// K_c while searching: Adjust's stiffness on the translational axes, the
/// default on the rotational ones.
/// A base axis counts as along the palm normal when it carries this much of it
/// (cos 60°).
const ALONG_NORMAL: f64 = 0.5;

fn search_stiffness(cfg: &FsmConfig, k_default: &Vector6<f64>) -> Vector6<f64> {
    let mut k = *k_default;
    for i in 0..3 {
        k[i] = cfg.adjust.stiffness;
    }
    k
}

/// `pose` turned so that the stick it holds (its axis `stick_in_tcp`, TCP frame,
/// upper end) leans `angle` from the vertical toward the horizontal direction
/// `toward`: released, it falls that way. The turn is about the point of the
/// stick `pivot_below` metres below the hand, which stays where it is: turned
/// about the hand, the lower end of a long stick would swing toward the wall by
/// as much as the upper end leans away from it, into the wall or onto the spot
/// it would then fall from.
pub fn leaned(
    pose: &Isometry3<f64>,
    stick_in_tcp: &Vector3<f64>,
    angle: f64,
    toward: &Vector3<f64>,
    pivot_below: f64,
) -> Isometry3<f64> {
    let Some(toward) = Vector3::new(toward.x, toward.y, 0.0).try_normalize(1e-6) else {
        return *pose;
    };
    let now = pose.rotation * stick_in_tcp;
    let wanted = toward * angle.sin() + Vector3::z() * angle.cos();
    let turn =
        UnitQuaternion::rotation_between(&now, &wanted).unwrap_or_else(UnitQuaternion::identity);
    let p = pose.translation.vector + (wanted - now) * pivot_below;
    Isometry3::from_parts(Translation3::from(p), turn * pose.rotation)
}

/// How far along the stick its lowest seen point lies below the grasp point, m:
/// where Place Down turns it about (the foot may be lower, out of view).
fn seen_below_grasp(target: &TaskTarget) -> f64 {
    let axis = target.grasp.rotation * Vector3::x();
    let p0 = Vector3::from(target.field.p0);
    (target.grasp.translation.vector - p0).dot(&axis).max(0.0)
}

/// Where Place Down leans the upper end: the way Move Away went, off the site
/// the robot works next, and away from the wall by up to `from_wall_weight`
/// (`from_wall` points from the wall toward the robot), so the stick falls clear
/// of both; or outward from the base when Move Away went straight up. Away from
/// the wall is also toward the base, where the arm stands: the weight is cut back
/// until the fall line from `hand` passes no nearer the base's axis than
/// `clear_of_base`, and a fall never points back toward the base (with no
/// weight that clears, the stick falls along the circle about the base).
pub fn lean_direction(
    move_away: [f64; 3],
    from_wall: &Vector3<f64>,
    from_wall_weight: f64,
    clear_of_base: f64,
    hand: &Vector3<f64>,
) -> Vector3<f64> {
    let at = Vector3::new(hand.x, hand.y, 0.0);
    let side = Vector3::new(move_away[0], move_away[1], 0.0);
    let Some(side) = side.try_normalize(1e-6) else {
        return at;
    };
    let back = Vector3::new(from_wall.x, from_wall.y, 0.0)
        .try_normalize(1e-6)
        .unwrap_or_else(Vector3::zeros);
    let Some(outward) = at.try_normalize(1e-6) else {
        return side + back * from_wall_weight;
    };
    // Nearest the base's axis the ray from the hand along `d` comes.
    let nearest = |d: &Vector3<f64>| {
        if d.dot(&at) >= 0.0 {
            at.norm()
        } else {
            at.cross(&d.normalize()).norm()
        }
    };
    const STEPS: u32 = 20;
    (0..=STEPS)
        .map(|k| side + back * (from_wall_weight * f64::from(STEPS - k) / f64::from(STEPS)))
        .find(|d| nearest(d) >= clear_of_base)
        .unwrap_or_else(|| {
            let lean = side + back * from_wall_weight;
            if lean.dot(&outward) < 0.0 {
                lean - outward * lean.dot(&outward)
            } else {
                lean
            }
        })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::tests::sample;
    use nalgebra::{Matrix3, Rotation3};

    const DT_NS: u64 = 2_000_000;

    fn arm() -> ArmGeometry {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../config/robot/iiwa14-softhand.toml");
        let robot = common::robot::RobotConfig::load(&path).expect("robot config");
        ArmGeometry::from_model(&common::model::RobotModel::from_config(&robot).expect("model"))
    }

    #[derive(Default)]
    struct Log(Vec<Event>);
    impl EventSink for Log {
        fn push(&mut self, e: Event) {
            self.0.push(e);
        }
    }

    fn target() -> TaskTarget {
        let x_g = Vector3::new(0.204, 0.0, 0.979).normalize();
        let y_g = Vector3::y();
        let z_g = x_g.cross(&y_g);
        let r = Rotation3::from_matrix(&Matrix3::from_columns(&[x_g, y_g, z_g]));
        TaskTarget {
            grasp: Isometry3::from_parts(
                Translation3::new(0.72, -0.025, 0.55),
                UnitQuaternion::from(r),
            ),
            field: InteractionField {
                p0: [0.55, 0.0, 0.025],
                p1: [0.775, 0.0, 1.07],
                radius: 0.1,
            },
            uncertainty_m: 0.01,
        }
    }

    /// The world the FSM sees: the TCP follows X_d unless `stuck`, as an
    /// impedance of the stiffness the FSM asks for; the stick's surface lies
    /// `contact_depth` past the expected grasp point along the approach and,
    /// once touched, pushes the palm back as a spring of `stick_stiffness`, so
    /// the arm lags X_d there; a hand that follows its command after 0.3 s; the
    /// payload weighs `weight` N while held and lifted less than `ground_drop`
    /// below where it was picked.
    struct World {
        stuck: bool,
        contact_depth: Option<f64>,
        stick_stiffness: f64,
        closes: bool,
        weight: f64,
        drop_after_s: Option<f64>,
        ground_drop: f64,
        /// The lower end is on the ground this long after Place Down begins.
        ground_after_place_s: Option<f64>,
        /// Where the stick stands across the approach (along the grasp's TCP x)
        /// from where vision put it, m: the hand holds it only when it closes
        /// within 2 cm of that.
        stick_across: f64,
    }

    impl Default for World {
        fn default() -> Self {
            World {
                stuck: false,
                contact_depth: Some(0.01),
                stick_stiffness: 200.0,
                closes: true,
                weight: 19.6,
                drop_after_s: None,
                ground_drop: 0.3,
                ground_after_place_s: None,
                stick_across: 0.0,
            }
        }
    }

    struct Run {
        states: Vec<FsmState>,
        events: Vec<Event>,
        outcome: Option<Outcome>,
        fsm: Fsm,
        /// Largest |F_ext| the stick put on the palm in Adjust, N.
        adjust_force_max: f64,
        /// Farthest the palm pushed the stick's surface before the hand closed, m.
        stick_pushed_max: f64,
    }

    fn run(world: World, max_s: f64) -> Run {
        let mut cfg = sample().fsm;
        cfg.hold.duration_s = 1.0;
        cfg.motion.min_duration_s = 0.5;
        let home =
            Isometry3::from_parts(Translation3::new(0.55, 0.0, 0.65), target().grasp.rotation);
        let k = Vector6::new(100.0, 100.0, 100.0, 20.0, 20.0, 20.0);
        let mut fsm = Fsm::new(&cfg, home, k, home, arm());
        let mut log = Log::default();
        let mut x_a = home;
        let mut k_law = k;
        let (mut adjust_force_max, mut stick_pushed_max) = (0.0f64, 0.0f64);
        let mut hand = 0.0;
        let mut hand_target_since = 0u64;
        let mut last_cmd = 0.0;
        let mut picked_z: Option<f64> = None;
        let mut grasped_at: Option<u64> = None;
        let mut placing_since: Option<u64> = None;
        let tgt = target();
        let grasp_tcp = fsm.grasp_pose_of(&tgt);
        let approach = grasp_tcp.rotation * Vector3::z();
        let across = grasp_tcp.rotation * Vector3::x();
        let mut on_stick = false;
        fsm.start(Some(tgt), 0, 0, &mut log);
        let mut states = vec![fsm.state()];
        let mut t = 0u64;
        let mut out = fsm.step(
            &FsmInput {
                task_ns: 0,
                robot_ns: 0,
                x_a: &x_a,
                force: &Vector6::zeros(),
                filtered: &Vector6::zeros(),
                hand,
            },
            &mut log,
        );
        while (t as f64) * 1e-9 < max_s && fsm.is_running() {
            t += DT_NS;
            if let Some(k) = out.stiffness {
                k_law = k;
            }
            if out.hand_command != last_cmd {
                last_cmd = out.hand_command;
                hand_target_since = t;
            }
            if t - hand_target_since > 300_000_000 && (world.closes || last_cmd == 0.0) {
                if hand < 0.5 && last_cmd >= 0.5 {
                    let lateral =
                        (x_a.translation.vector - grasp_tcp.translation.vector).dot(&across);
                    on_stick = (lateral - world.stick_across).abs() <= 0.02;
                }
                hand = last_cmd;
            }
            let mut force = Vector6::zeros();
            if !world.stuck {
                x_a = out.desired.pose;
                let desired_depth =
                    (x_a.translation.vector - grasp_tcp.translation.vector).dot(&approach);
                if let Some(at) = world.contact_depth
                    && desired_depth > at
                    && fsm.state() != FsmState::Pick
                    && hand < 0.5
                {
                    // K (X_d − X_a) = k_s·pen·a, pen = (X_a − surface)·a, solved
                    // for the palm's penetration pen.
                    let k_arm = out.search_stiffness.unwrap_or(k_law);
                    let compliance: Vector3<f64> = Vector3::from_fn(|i, _| approach[i] / k_arm[i]);
                    let ks = world.stick_stiffness;
                    let pen = (desired_depth - at) / (1.0 + ks * compliance.dot(&approach));
                    x_a.translation.vector -= compliance * ks * pen;
                    force
                        .fixed_rows_mut::<3>(0)
                        .copy_from(&(-approach * ks * pen));
                    stick_pushed_max = stick_pushed_max.max(pen);
                    if fsm.state() == FsmState::Adjust {
                        adjust_force_max = adjust_force_max.max(ks * pen);
                    }
                }
            }
            let held = hand > 0.5 && world.closes && on_stick;
            if held && fsm.state() == FsmState::Pick && picked_z.is_none() {
                picked_z = Some(x_a.translation.z);
                grasped_at = Some(t);
            }
            let dropped = world
                .drop_after_s
                .zip(grasped_at)
                .is_some_and(|(after, at)| (t - at) as f64 * 1e-9 > after);
            if held
                && !dropped
                && let Some(z0) = picked_z
            {
                if fsm.state() == FsmState::PlaceDown {
                    placing_since.get_or_insert(t);
                }
                let set_down = world
                    .ground_after_place_s
                    .zip(placing_since)
                    .is_some_and(|(after, since)| (t - since) as f64 * 1e-9 > after);
                let on_ground = set_down || x_a.translation.z < z0 + 0.25 - world.ground_drop;
                let lifted = (x_a.translation.z - z0).clamp(0.0, 0.02) / 0.02;
                if !on_ground {
                    force[2] = -world.weight * lifted;
                }
            }
            out = fsm.step(
                &FsmInput {
                    task_ns: t,
                    robot_ns: t,
                    x_a: &x_a,
                    force: &force,
                    filtered: &force,
                    hand,
                },
                &mut log,
            );
            if *states.last().unwrap() != fsm.state() {
                states.push(fsm.state());
            }
        }
        Run {
            states,
            events: log.0,
            outcome: fsm.outcome(),
            fsm,
            adjust_force_max,
            stick_pushed_max,
        }
    }

    use FsmState::*;

    #[test]
    fn the_task_runs_through_every_state_and_ends_done() {
        let r = run(World::default(), 200.0);
        assert_eq!(
            r.states,
            vec![
                Homing, Reach, Adjust, Grasp, Pick, Hold, MoveAway, PlaceDown, Ungrasp, Homing,
                Idle
            ]
        );
        assert_eq!(r.outcome, Some(Outcome::Done));
        assert!(
            r.events
                .iter()
                .any(|e| matches!(e, Event::GraspConfirmed { weight_n, .. } if *weight_n > 19.0))
        );
        assert!(
            r.events
                .iter()
                .any(|e| matches!(e, Event::GroundContact { found: true, .. }))
        );
        assert!(r.fsm.target().is_none());
    }

    #[test]
    fn the_touch_search_feels_a_compliant_stick_and_grasps_without_pushing_it() {
        let contact = sample().fsm.adjust.contact_force;
        // The target's σ is 1 cm: 4 cm past the expected surface lies beyond
        // the search's travel, which ends there pressing less than the contact
        // force; the search then moves on without pressing harder.
        for (depth, ks, outcome) in [
            (0.01, 200.0, Outcome::Done),
            (0.025, 200.0, Outcome::Done),
            (0.0, 1000.0, Outcome::Done),
            (0.04, 200.0, Outcome::NoContact),
        ] {
            let r = run(
                World {
                    contact_depth: Some(depth),
                    stick_stiffness: ks,
                    ..World::default()
                },
                200.0,
            );
            assert_eq!(r.outcome, Some(outcome), "surface {depth} m, {ks} N/m");
            // Detection at the contact force, then the hand closes where it is.
            assert!(
                r.adjust_force_max > 0.5 * contact && r.adjust_force_max < contact + 0.2,
                "surface {depth} m, {ks} N/m: {:.2} N in Adjust",
                r.adjust_force_max
            );
            assert!(
                r.stick_pushed_max < 0.01,
                "surface {depth} m: stick pushed {:.4} m before the grasp",
                r.stick_pushed_max
            );
        }
    }

    #[test]
    fn the_opening_hand_gives_way_at_bounded_speed_and_reach() {
        let cfg = sample().fsm;
        let u = cfg.ungrasp.clone();
        let home = Isometry3::translation(0.5, 0.0, 0.5);
        let fsm = Fsm::new(&cfg, home, Vector6::repeat(100.0), home, arm());
        let pushed = Isometry3::from_parts(
            Translation3::new(0.8, 0.0, 0.5),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 1.5),
        );
        let once = fsm.give_way(&home, &pushed, &home, 0.1);
        let moved = (once.translation.vector - home.translation.vector).norm();
        assert!(
            (moved - u.give_speed * 0.1).abs() < 1e-12,
            "{moved} m in 0.1 s"
        );
        let turned = home.rotation.angle_to(&once.rotation);
        assert!(
            (turned - u.give_angular_speed * 0.1).abs() < 1e-9,
            "{turned} rad in 0.1 s"
        );
        let mut x_d = home;
        for _ in 0..100 {
            x_d = fsm.give_way(&x_d, &pushed, &home, 0.1);
        }
        let reach = (x_d.translation.vector - home.translation.vector).norm();
        assert!((reach - u.give_reach).abs() < 1e-9, "held at {reach} m");
        assert!((home.rotation.angle_to(&x_d.rotation) - u.give_angle).abs() < 1e-9);
        let near = Isometry3::translation(0.501, 0.0, 0.5);
        assert_eq!(
            fsm.give_way(&home, &near, &home, 0.1),
            near,
            "a small push is followed"
        );
    }

    #[test]
    fn ground_met_while_the_stick_still_tilts_ends_the_lowering_there() {
        let r = run(
            World {
                ground_after_place_s: Some(0.2),
                ..World::default()
            },
            200.0,
        );
        assert_eq!(r.outcome, Some(Outcome::Done));
        let entered = r
            .events
            .iter()
            .find_map(|e| match e {
                Event::StateChanged {
                    t_ns,
                    to: PlaceDown,
                    ..
                } => Some(*t_ns),
                _ => None,
            })
            .expect("Place Down");
        let contact = r
            .events
            .iter()
            .find_map(|e| match e {
                Event::GroundContact { t_ns, found: true } => Some(*t_ns),
                _ => None,
            })
            .expect("ground contact found");
        // The tilt takes at least the minimum segment time (0.5 s here).
        let after_s = (contact - entered) as f64 * 1e-9;
        assert!(
            (0.2..0.3).contains(&after_s),
            "contact {after_s} s into Place Down"
        );
    }

    #[test]
    fn interaction_is_expected_in_pick_and_place_down_only() {
        for s in [Idle, Homing, Reach, Adjust, Grasp, Hold, MoveAway, Ungrasp] {
            assert!(!s.expects_interaction(), "{s:?}");
        }
        assert!(Pick.expects_interaction() && PlaceDown.expects_interaction());
    }

    #[test]
    fn reach_timeout_goes_home() {
        let r = run(
            World {
                stuck: true,
                ..World::default()
            },
            200.0,
        );
        assert_eq!(r.states, vec![Homing, Reach, Homing, Idle]);
        assert_eq!(r.outcome, Some(Outcome::ReachTimeout));
    }

    #[test]
    fn adjust_without_contact_goes_home_and_asks_to_re_perceive() {
        let r = run(
            World {
                contact_depth: None,
                ..World::default()
            },
            200.0,
        );
        assert_eq!(r.states, vec![Homing, Reach, Adjust, Homing, Idle]);
        assert_eq!(r.outcome, Some(Outcome::NoContact));
        assert!(
            r.events
                .iter()
                .any(|e| matches!(e, Event::ReperceiveRequested { .. }))
        );
    }

    #[test]
    fn a_hand_that_does_not_close_opens_and_goes_home() {
        let r = run(
            World {
                closes: false,
                ..World::default()
            },
            200.0,
        );
        assert_eq!(
            r.states,
            vec![Homing, Reach, Adjust, Grasp, Ungrasp, Homing, Idle]
        );
        assert_eq!(r.outcome, Some(Outcome::HandNotClosed));
    }

    #[test]
    fn a_grasp_beside_the_stick_opens_and_touches_again_at_the_next_offset() {
        let step = sample().fsm.adjust.lateral_step;
        let r = run(
            World {
                stick_across: step,
                ..World::default()
            },
            300.0,
        );
        assert_eq!(
            r.states,
            vec![
                Homing, Reach, Adjust, Grasp, Pick, Ungrasp, Adjust, Grasp, Pick, Hold, MoveAway,
                PlaceDown, Ungrasp, Homing, Idle
            ]
        );
        assert_eq!(r.outcome, Some(Outcome::Done));
        let missed: Vec<f64> = r
            .events
            .iter()
            .filter_map(|e| match e {
                Event::GraspMissed { next_offset_m, .. } => Some(*next_offset_m),
                _ => None,
            })
            .collect();
        assert_eq!(missed, [step]);
    }

    #[test]
    fn a_grasp_without_weight_at_every_offset_is_not_confirmed_and_asks_to_re_perceive() {
        let r = run(
            World {
                weight: 0.0,
                ..World::default()
            },
            300.0,
        );
        // The target's uncertainty lets the search try 0, +s and −s.
        assert_eq!(
            r.states,
            vec![
                Homing, Reach, Adjust, Grasp, Pick, Ungrasp, Adjust, Grasp, Pick, Ungrasp, Adjust,
                Grasp, Pick, Ungrasp, Homing, Idle
            ]
        );
        assert_eq!(r.outcome, Some(Outcome::GraspNotConfirmed));
        assert!(
            r.events
                .iter()
                .any(|e| matches!(e, Event::ReperceiveRequested { .. }))
        );
    }

    #[test]
    fn an_object_lost_in_pick_goes_home_with_an_event() {
        let r = run(
            World {
                drop_after_s: Some(5.0),
                ..World::default()
            },
            200.0,
        );
        assert_eq!(
            r.states,
            vec![Homing, Reach, Adjust, Grasp, Pick, Homing, Idle]
        );
        assert_eq!(r.outcome, Some(Outcome::ObjectLost));
        assert!(
            r.events
                .iter()
                .any(|e| matches!(e, Event::ObjectLost { .. }))
        );
    }

    #[test]
    fn start_without_a_target_ends_at_once() {
        let cfg = sample().fsm;
        let k = Vector6::repeat(100.0);
        let mut fsm = Fsm::new(&cfg, Isometry3::identity(), k, Isometry3::identity(), arm());
        let mut log = Log::default();
        fsm.start(None, 0, 0, &mut log);
        assert_eq!(fsm.state(), Idle);
        assert_eq!(fsm.outcome(), Some(Outcome::NoTarget));
    }

    /// Steps an FSM whose TCP follows X_d exactly, with no forces, until
    /// `until` holds or `max_s` passes; returns the states it went through.
    fn follow(
        fsm: &mut Fsm,
        t: &mut u64,
        max_s: f64,
        log: &mut Log,
        until: impl Fn(&Fsm) -> bool,
    ) -> Vec<FsmState> {
        let mut states = vec![fsm.state()];
        let end = *t + (max_s * 1e9) as u64;
        while *t < end && !until(fsm) {
            *t += DT_NS;
            let x_a = fsm.desired(*t).pose;
            fsm.step(
                &FsmInput {
                    task_ns: *t,
                    robot_ns: *t,
                    x_a: &x_a,
                    force: &Vector6::zeros(),
                    filtered: &Vector6::zeros(),
                    hand: fsm.hand_command(),
                },
                log,
            );
            if states.last() != Some(&fsm.state()) {
                states.push(fsm.state());
            }
        }
        states
    }

    fn started() -> (Fsm, Log) {
        let mut cfg = sample().fsm;
        cfg.motion.min_duration_s = 0.5;
        let home =
            Isometry3::from_parts(Translation3::new(0.55, 0.0, 0.65), target().grasp.rotation);
        let mut fsm = Fsm::new(&cfg, home, Vector6::repeat(100.0), home, arm());
        let mut log = Log::default();
        fsm.start(Some(target()), 0, 0, &mut log);
        (fsm, log)
    }

    #[test]
    fn abort_holds_still_then_goes_home_and_ends_aborted() {
        let (mut fsm, mut log) = started();
        let mut t = 0;
        follow(&mut fsm, &mut t, 30.0, &mut log, |f| f.state() == Reach);
        assert_eq!(fsm.state(), Reach);
        let here = fsm.desired(t).pose;
        fsm.abort(here, t, t, &mut log);
        assert_eq!(fsm.state(), SafeHold);
        let aborted_at = t;
        let states = follow(&mut fsm, &mut t, 30.0, &mut log, |f| !f.is_running());
        assert_eq!(states, [SafeHold, Homing, Idle]);
        assert_eq!(fsm.outcome(), Some(Outcome::Aborted));
        // Still for the whole hold: X_d did not move before Homing began.
        let held_until = aborted_at + (SAFE_HOLD_S * 1e9) as u64 - DT_NS;
        assert_eq!(fsm.desired(held_until).pose, here);
    }

    #[test]
    fn stale_targets_in_reach_ask_for_fresh_ones_and_go_home() {
        let (mut fsm, mut log) = started();
        let mut t = 0;
        follow(&mut fsm, &mut t, 30.0, &mut log, |f| f.state() == Reach);
        fsm.reperceive(t, t, &mut log);
        assert!(log.0.contains(&Event::ReperceiveRequested { t_ns: t }));
        let states = follow(&mut fsm, &mut t, 30.0, &mut log, |f| !f.is_running());
        assert_eq!(states, [Homing, Idle]);
        assert_eq!(fsm.outcome(), Some(Outcome::TargetStale));
    }

    #[test]
    fn placing_down_leans_the_held_stick_toward_the_side_and_away_from_the_wall() {
        // A stick held leaning toward the wall (+x), 20° from the vertical.
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, 0.3, 0.6),
            UnitQuaternion::from_euler_angles(0.3, -0.4, 1.1),
        );
        let stick_world = Vector3::new(20f64.to_radians().sin(), 0.0, 20f64.to_radians().cos());
        let stick_in_tcp = pose.rotation.inverse() * stick_world;
        let away = lean_direction(
            [-0.04, 0.4, 0.1],
            &-Vector3::x(),
            0.3,
            0.3,
            &pose.translation.vector,
        );
        let placed = leaned(&pose, &stick_in_tcp, 0.35, &away, 0.0);
        let up = placed.rotation * stick_in_tcp;
        assert!((up.z - 0.35f64.cos()).abs() < 1e-12, "leans 0.35 rad: {up}");
        let horizontal = Vector3::new(up.x, up.y, 0.0).normalize();
        let expected = (Vector3::new(-0.04, 0.4, 0.0).normalize() - Vector3::x() * 0.3).normalize();
        assert!(
            (horizontal - expected).norm() < 1e-9,
            "{horizontal} vs {expected}"
        );
        assert_eq!(placed.translation, pose.translation);
    }

    #[test]
    fn a_fall_line_keeps_clear_of_the_base_and_never_points_back_at_it() {
        let nearest = |hand: &Vector3<f64>, d: &Vector3<f64>| {
            let at = Vector3::new(hand.x, hand.y, 0.0);
            at.cross(&d.normalize()).norm()
        };
        // Far to the left, the whole lean away from the wall clears the base.
        let far_left = Vector3::new(0.45, 0.7, 0.55);
        let full = lean_direction([0.0, 0.4, 0.0], &-Vector3::x(), 3.0, 0.55, &far_left);
        assert_eq!(full, Vector3::new(-3.0, 1.0, 0.0));
        // Nearer the base it is cut back to the least that passes 0.55 m off.
        let near = Vector3::new(0.5, 0.35, 0.55);
        let cut = lean_direction([0.0, 0.4, 0.0], &-Vector3::x(), 3.0, 0.55, &near);
        assert!(cut.x < 0.0 && cut.x > -3.0, "{cut}");
        assert!(nearest(&near, &cut) >= 0.55, "{}", nearest(&near, &cut));
        let more = cut + Vector3::new(-0.3, 0.0, 0.0);
        assert!(nearest(&near, &more) < 0.55, "the cut is the least needed");
        // Closer than the clearance anywhere: along the circle, not inward.
        let close = Vector3::new(0.4, 0.2, 0.55);
        let along = lean_direction([0.0, 0.4, 0.0], &-Vector3::x(), 3.0, 0.55, &close);
        let outward = Vector3::new(0.4, 0.2, 0.0).normalize();
        assert!(along.dot(&outward).abs() < 1e-12, "{along}");
        assert!(
            along.x < 0.0 && along.y > 0.0,
            "off the wall, to the side: {along}"
        );
    }

    #[test]
    fn a_move_away_straight_up_leans_outward_from_the_base() {
        let pose = Isometry3::translation(0.5, 0.3, 0.6);
        let away = lean_direction(
            [0.0, 0.0, 0.2],
            &-Vector3::x(),
            1.0,
            0.5,
            &pose.translation.vector,
        );
        let up = leaned(&pose, &Vector3::z(), 0.5, &away, 0.0).rotation * Vector3::z();
        let outward = Vector3::new(0.5, 0.3, 0.0).normalize();
        assert!((up.dot(&outward) - 0.5f64.sin()).abs() < 1e-12);
    }

    #[test]
    fn a_stick_is_tilted_about_its_lower_end_not_the_hand() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.5, 0.3, 0.6),
            UnitQuaternion::from_euler_angles(0.3, -0.4, 1.1),
        );
        let stick_world = Vector3::new(20f64.to_radians().sin(), 0.0, 20f64.to_radians().cos());
        let stick_in_tcp = pose.rotation.inverse() * stick_world;
        let below = 0.45;
        let foot = |p: &Isometry3<f64>| p.translation.vector - p.rotation * stick_in_tcp * below;
        let placed = leaned(
            &pose,
            &stick_in_tcp,
            0.35,
            &Vector3::new(-1.0, 1.0, 0.0),
            below,
        );
        assert!((foot(&placed) - foot(&pose)).norm() < 1e-12);
        let up = placed.rotation * stick_in_tcp;
        assert!((up.z - 0.35f64.cos()).abs() < 1e-12, "leans 0.35 rad: {up}");
        // The hand moved the way the stick leans, off the wall.
        assert!(placed.translation.x < pose.translation.x);
    }
}
