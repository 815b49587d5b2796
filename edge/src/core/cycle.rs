//! One control cycle of the edge, sans-IO: measured state and robot time in, the
//! overlay torque, the hand command and a record out.
//!
//! Order within a step: velocity estimate → model terms → F_ext (eq. 10) → task
//! commands → FSM (X_d, I_m, hand) → I_f and I_e (eq. 9) → self-tuning (eqs. 4–7)
//! → damping (eq. 8) and torque (eqs. 2, 3) → safety. The step allocates nothing
//! and is a pure function of the sequence of inputs, targets and commands, so a
//! recorded run replays bit for bit.

use nalgebra::{Isometry3, Vector6};

use common::fri::{ConnectionQuality, SessionState};
use common::geometry::{GeometryError, TargetSet};
use common::model::{Frame, JointVector, RobotModel, Terms};

use crate::core::config::{EdgeConfig, TargetPolicy};
use crate::core::controller::selftune::SelfTuner;
use crate::core::controller::trajectory::PoseSample;
use crate::core::controller::{self, Gains, Operational};
use crate::core::events::{
    CommandFate, CommandOrder, Event, EventSink, FsmState, TaskCommand, Verdict,
};
use crate::core::expectancy::{FieldTracker, interaction_expectancy};
use common::monitor::LinkState;

use crate::core::config::link::{OnLoss, ResumeAfterLoss};
use crate::core::events::Outcome;
use crate::core::events::{FaultSource, LinkAction, TripCause};
use crate::core::fsm::{FieldOp, Fsm, FsmInput, TaskTarget};
use crate::core::safety::{Safety, SafetyInput};

/// Whether a target set may be used at robot time `now_ns`: not stale by its
/// camera frame's stamp, not from the future, every target valid, at least one
/// confident enough. What [`Cycle::set_targets`] checks, for callers that answer
/// the sender before the RT thread sees the set.
pub fn validate_targets(
    p: &TargetPolicy,
    set: &TargetSet,
    now_ns: u64,
) -> Result<(), TargetRejected> {
    if now_ns >= set.frame_stamp_ns {
        let age_s = (now_ns - set.frame_stamp_ns) as f64 * 1e-9;
        if age_s > p.max_age_s {
            return Err(TargetRejected::Stale {
                age_s,
                limit_s: p.max_age_s,
            });
        }
    } else {
        let ahead_s = (set.frame_stamp_ns - now_ns) as f64 * 1e-9;
        if ahead_s > p.max_future_s {
            return Err(TargetRejected::FromFuture { ahead_s });
        }
    }
    for (index, target) in set.targets.iter().enumerate() {
        target.check().map_err(|e| TargetRejected::Invalid {
            index,
            what: describe(&e),
        })?;
    }
    if !set.targets.is_empty() && !set.targets.iter().any(|t| t.confidence >= p.min_confidence) {
        return Err(TargetRejected::LowConfidence);
    }
    Ok(())
}

/// Targets kept from one set; later ones are dropped.
pub const MAX_TARGETS: usize = 8;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CycleInput {
    /// Controller timestamp of the monitoring message, ns.
    pub robot_time_ns: u64,
    pub q: JointVector,
    pub tau_measured: JointVector,
    /// The joint torque the environment applies to the robot (FRI externalTorque).
    pub tau_external: JointVector,
    pub session: SessionState,
    pub quality: ConnectionQuality,
    /// 0 open .. 1 closed, from readIORequest.
    pub hand_measured: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleOutput {
    /// Overlay torque to send (zero when not commanding), Nm.
    pub tau_command: JointVector,
    /// 0 open .. 1 closed.
    pub hand_command: f64,
    /// False: send the measured position and zero torque.
    pub commanding: bool,
    pub record: CycleRecord,
}

/// Everything the flight recorder keeps of one cycle. Poses are x y z qw qx qy qz
/// (base frame); F_ext is the wrench the environment exerts at the TCP.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CycleRecord {
    pub t_ns: u64,
    /// Task clock (frozen while paused or not commanding), ns.
    pub task_ns: u64,
    pub q: [f64; 7],
    pub qd: [f64; 7],
    pub tau_cmd: [f64; 7],
    pub tau_ext: [f64; 7],
    /// N, Nm
    pub f_ext: [f64; 6],
    /// The conditioned F_ext the self-tuning law differences.
    pub f_ext_conditioned: [f64; 6],
    pub x_d: [f64; 7],
    pub x_a: [f64; 7],
    /// Ẋ_d
    pub xd_dot: [f64; 6],
    pub k_diag: [f64; 6],
    pub d_diag: [f64; 6],
    pub i_m: bool,
    pub i_f: bool,
    pub i_e: bool,
    pub state: FsmState,
    pub hand_command: f64,
    pub hand_measured: f64,
    pub commanding: bool,
    pub paused: bool,
    /// The safety layer holds the arm.
    pub safety_hold: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum TargetRejected {
    #[error("camera frame is {age_s:.3} s old (limit {limit_s} s)")]
    Stale { age_s: f64, limit_s: f64 },
    #[error("camera frame is stamped {ahead_s:.3} s in the future")]
    FromFuture { ahead_s: f64 },
    #[error("target {index}: {what}")]
    Invalid { index: usize, what: &'static str },
    #[error("no target reaches the minimum confidence")]
    LowConfidence,
}

#[derive(Debug, thiserror::Error)]
pub enum EdgeError {
    #[error("fsm.homing.q gives a non-finite TCP pose")]
    BadHome,
}

/// Why a running task is held still (its clock frozen, I_m off).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Hold {
    #[default]
    None,
    /// The operator paused it; a resume goes on.
    Operator,
    /// FRI stopped commanding; it goes on when FRI commands again with the arm
    /// still at X_d, and ends otherwise.
    Commanding,
    /// The link-loss policy holds it until the station link returns (or the
    /// operator resumes).
    Link,
}

impl Hold {
    pub fn is_held(self) -> bool {
        self != Hold::None
    }

    /// As the state message says it: empty when nothing holds the task.
    pub fn word(self) -> &'static str {
        match self {
            Hold::None => "",
            Hold::Operator => "operator",
            Hold::Commanding => "commanding",
            Hold::Link => "link",
        }
    }
}

/// Verdicts kept for the link to read back: more than the commands a station
/// has in flight at once.
pub const FATES_KEPT: usize = 4;

/// What the task asks of one cycle, after the FSM and the self-tuning law.
struct Plan {
    desired: PoseSample,
    hand_command: f64,
    /// The conditioned F_ext the law differenced.
    force: Vector6<f64>,
    /// K_c for the torque: the law's, or Adjust's search compliance.
    stiffness: Vector6<f64>,
    i_m: bool,
    i_f: bool,
    i_e: bool,
}

pub struct Cycle {
    cfg: EdgeConfig,
    model: RobotModel,
    terms: Terms,
    tuner: SelfTuner,
    safety: Safety,
    fsm: Fsm,
    field: FieldTracker,
    targets: [Option<TaskTarget>; MAX_TARGETS],
    /// Robot time of the camera frame the held targets come from.
    targets_frame_ns: Option<u64>,
    link: LinkState,
    /// A link change not yet reported (it arrives between steps).
    link_changed: bool,
    pending: [Option<CommandOrder>; 4],
    /// The newest verdicts on ticketed commands, a ring at `next_fate`.
    fates: [CommandFate; FATES_KEPT],
    next_fate: usize,
    k_default: Vector6<f64>,
    q_home: JointVector,
    q_prev: Option<JointVector>,
    qd: JointVector,
    t_prev: Option<u64>,
    task_ns: u64,
    hold: Hold,
    /// A link hold whose link came back, left for the operator to resume.
    awaiting_operator: bool,
    commanding: bool,
    started: bool,
    /// The last cycle's measurement was unusable.
    faulted: bool,
}

impl Cycle {
    pub fn new(cfg: &EdgeConfig, model: RobotModel) -> Result<Self, EdgeError> {
        let q_home = JointVector::from(cfg.fsm.homing.q);
        let home = model.tcp_pose(&q_home);
        if !home.translation.vector.iter().all(|v| v.is_finite()) {
            return Err(EdgeError::BadHome);
        }
        let c = &cfg.controller;
        let (kt, kr) = (c.stiffness_translational, c.stiffness_rotational);
        let k_default = Vector6::new(kt, kt, kt, kr, kr, kr);
        Ok(Cycle {
            tuner: SelfTuner::new(&cfg.selftune, k_default),
            safety: Safety::new(&cfg.safety),
            fsm: Fsm::new(
                &cfg.fsm,
                home,
                k_default,
                home,
                crate::core::approach::ArmGeometry::from_model(&model),
            ),
            field: FieldTracker::new(),
            targets: [None; MAX_TARGETS],
            targets_frame_ns: None,
            // Until a link monitor says otherwise (an edge run without Zenoh has
            // no station to lose).
            link: LinkState::Up,
            link_changed: false,
            pending: [None; 4],
            fates: [CommandFate::default(); FATES_KEPT],
            next_fate: 0,
            k_default,
            q_home,
            q_prev: None,
            qd: JointVector::zeros(),
            t_prev: None,
            task_ns: 0,
            hold: Hold::None,
            awaiting_operator: false,
            commanding: false,
            started: false,
            faulted: false,
            terms: Terms::default(),
            model,
            cfg: cfg.clone(),
        })
    }

    pub fn config(&self) -> &EdgeConfig {
        &self.cfg
    }

    /// A dry run: the task's decisions follow the reference ([`Fsm::rehearse`]);
    /// the torques are computed as in any run.
    pub fn rehearse(&mut self) {
        self.fsm.rehearse();
    }

    /// Takes the remotely tunable parameters of `cfg` ([`crate::core::config::registry::PARAMS`],
    /// validated by [`crate::core::params::Params::set`]) between two steps; the rest,
    /// the safety limits above all, stays as the edge was built. Allocates and
    /// frees nothing, for the RT thread. A new default K_c applies at the next
    /// state that resets K; K outside new bounds moves in at the bound rate.
    pub fn apply_config(&mut self, cfg: &EdgeConfig) {
        crate::core::config::registry::copy_tunable(cfg, &mut self.cfg);
        let c = &self.cfg.controller;
        let (kt, kr) = (c.stiffness_translational, c.stiffness_rotational);
        self.k_default = Vector6::new(kt, kt, kt, kr, kr, kr);
        self.tuner.set_laws(&self.cfg.selftune);
        // The FSM keeps its own copy: ours goes in, its old one comes back and is
        // brought up to date like ours was.
        self.fsm.swap_config(&mut self.cfg.fsm, self.k_default);
        crate::core::config::registry::copy_tunable(cfg, &mut self.cfg);
    }

    pub fn state(&self) -> FsmState {
        self.fsm.state()
    }

    /// How the last task ended; `None` before the first or while one runs.
    pub fn outcome(&self) -> Option<Outcome> {
        if self.fsm.is_running() {
            None
        } else {
            self.fsm.outcome()
        }
    }

    /// Validates and keeps a target set (copied into fixed storage). A running
    /// task keeps the target it started with.
    pub fn set_targets(&mut self, set: &TargetSet, now_ns: u64) -> Result<(), TargetRejected> {
        validate_targets(&self.cfg.targets, set, now_ns)?;
        let p = &self.cfg.targets;
        let mut kept = [None; MAX_TARGETS];
        let usable = set
            .targets
            .iter()
            .filter(|t| t.confidence >= p.min_confidence)
            .take(MAX_TARGETS);
        for (slot, t) in kept.iter_mut().zip(usable) {
            *slot = Some(TaskTarget {
                grasp: t.grasp.isometry(),
                field: t.field,
                uncertainty_m: t.uncertainty_m,
            });
        }
        self.targets = kept;
        self.targets_frame_ns = Some(set.frame_stamp_ns);
        if !self.fsm.is_running() {
            self.field
                .set(self.next_target().as_ref().map(|t| &t.field));
        }
        Ok(())
    }

    /// Of the targets held, the one farthest the way Move Away goes: the stick
    /// it carries off then never sweeps past one still standing.
    fn next_target(&self) -> Option<TaskTarget> {
        let [x, y, _] = self.cfg.fsm.move_away.offset;
        let side = nalgebra::Vector3::new(x, y, 0.0);
        self.targets
            .iter()
            .flatten()
            .max_by(|a, b| {
                let along = |t: &TaskTarget| t.grasp.translation.vector.dot(&side);
                along(a).total_cmp(&along(b))
            })
            .copied()
    }

    /// Targets held for the next task.
    pub fn target_count(&self) -> u8 {
        self.targets.iter().filter(|t| t.is_some()).count() as u8
    }

    /// The link monitor's judgement; acted on at the next step.
    pub fn set_link(&mut self, state: LinkState) {
        if state != self.link {
            self.link = state;
            self.link_changed = true;
        }
    }

    /// Queues a command; it takes effect at the next step, or never once its
    /// expiry has passed. Its verdict goes to [`Cycle::fates`].
    pub fn command(&mut self, order: CommandOrder) {
        if let Some(slot) = self.pending.iter_mut().find(|s| s.is_none()) {
            *slot = Some(order);
        } else if order.command == TaskCommand::Abort {
            let last = self.pending.len() - 1;
            if let Some(dropped) = self.pending[last].replace(order) {
                self.record_fate(dropped.ticket, Verdict::Dropped);
            }
        } else {
            self.record_fate(order.ticket, Verdict::Dropped);
        }
    }

    /// The newest verdicts on ticketed commands (ticket 0: none yet).
    pub fn fates(&self) -> [CommandFate; FATES_KEPT] {
        self.fates
    }

    /// Why the running task is held, if it is.
    pub fn hold(&self) -> Hold {
        self.hold
    }

    fn record_fate(&mut self, ticket: u32, verdict: Verdict) {
        if ticket == 0 {
            return;
        }
        self.fates[self.next_fate] = CommandFate { ticket, verdict };
        self.next_fate = (self.next_fate + 1) % FATES_KEPT;
    }

    pub fn step(&mut self, input: &CycleInput, out: &mut CycleOutput, events: &mut impl EventSink) {
        let t = input.robot_time_ns;
        let dt = self.advance_clock(input);
        let thresholds = &self.cfg.fri.quality;
        let least = if self.commanding {
            thresholds.command_at
        } else {
            thresholds.start_at
        };
        let commanding = matches!(
            input.session,
            SessionState::CommandingWait | SessionState::CommandingActive
        ) && least.admits(input.quality);
        if commanding != self.commanding {
            events.push(Event::CommandingChanged {
                t_ns: t,
                commanding,
            });
        }
        let Some(op) = self.measure(input) else {
            self.fault(input, out, commanding, events);
            return;
        };
        self.faulted = false;
        let x_a = self.terms.tcp;
        self.supervise(commanding, &x_a, dt, t, events);
        let plan = self.plan(input, &op, &x_a, dt, events);
        let cmd = controller::torque(
            &self.terms.jacobian,
            &op,
            &input.q,
            &self.qd,
            &x_a,
            &plan.desired,
            &Gains {
                stiffness: &plan.stiffness,
                damping_ratio: self.cfg.controller.damping_ratio,
                nullspace_stiffness: self.cfg.controller.nullspace.stiffness,
                nullspace_damping: self.cfg.controller.nullspace.damping,
                nullspace_max_error: self.cfg.controller.nullspace.max_error,
                preferred: &self.q_home,
            },
        );
        let tau = if commanding {
            self.guard(&cmd.tau, input, &op, &x_a, dt, events)
        } else {
            self.safety.idle();
            JointVector::zeros()
        };

        out.tau_command = tau;
        out.hand_command = plan.hand_command;
        out.commanding = commanding;
        let r = &mut out.record;
        r.t_ns = t;
        r.task_ns = self.task_ns;
        r.q = input.q.into();
        r.qd = self.qd.into();
        r.tau_cmd = tau.into();
        r.tau_ext = input.tau_external.into();
        r.f_ext = op.f_ext.into();
        r.f_ext_conditioned = plan.force.into();
        r.x_d = pose_array(&plan.desired.pose);
        r.x_a = pose_array(&x_a);
        r.xd_dot = plan.desired.twist.into();
        r.k_diag = plan.stiffness.into();
        r.d_diag = cmd.damping.diagonal().into();
        r.i_m = plan.i_m;
        r.i_f = plan.i_f;
        r.i_e = plan.i_e;
        r.state = self.fsm.state();
        r.hand_command = plan.hand_command;
        r.hand_measured = input.hand_measured;
        r.commanding = commanding;
        r.paused = self.hold.is_held();
        r.safety_hold = self.safety.tripped().is_some();
    }

    /// The model terms at the measured state and the operational-space quantities
    /// (F_ext by eq. 10); `None` when the measurement is not usable.
    fn measure(&mut self, input: &CycleInput) -> Option<Operational> {
        if !input.q.iter().chain(self.qd.iter()).all(|v| v.is_finite()) {
            return None;
        }
        self.model
            .compute_all(&input.q, &self.qd, Frame::Tcp, &mut self.terms);
        Operational::new(
            &self.terms,
            &self.qd,
            &input.tau_external,
            self.cfg.controller.fext_pinv_damping,
        )
    }

    /// Before the task moves: FRI commanding, the task clock, the operator's
    /// commands and the link-loss policy.
    fn supervise(
        &mut self,
        commanding: bool,
        x_a: &Isometry3<f64>,
        dt: f64,
        t: u64,
        events: &mut impl EventSink,
    ) {
        if !self.started {
            self.started = true;
            self.fsm.track(*x_a, self.task_ns);
        }
        self.supervise_commanding(commanding, x_a, t, events);
        if commanding && !self.hold.is_held() {
            self.task_ns += (dt * 1e9).round() as u64;
        }
        self.run_commands(x_a, t, events);
        self.supervise_link(t, events);
        if !commanding {
            self.fsm.track(*x_a, self.task_ns);
        }
    }

    /// The task's step (X_d, I_m, the hand, stiffness resets), the interaction
    /// field and I_e (eq. 9), and the self-tuning law (eqs. 4–7).
    fn plan(
        &mut self,
        input: &CycleInput,
        op: &Operational,
        x_a: &Isometry3<f64>,
        dt: f64,
        events: &mut impl EventSink,
    ) -> Plan {
        self.tuner.observe(&op.f_ext, dt);
        let force = self.tuner.conditioned_force();
        let filtered = self.tuner.filtered_force();
        let fsm_out = self.fsm.step(
            &FsmInput {
                task_ns: self.task_ns,
                robot_ns: input.robot_time_ns,
                x_a,
                force: &force,
                filtered: &filtered,
                hand: input.hand_measured,
            },
            events,
        );
        if let Some(k) = fsm_out.stiffness {
            self.tuner.set_stiffness(k);
        }
        match fsm_out.field {
            FieldOp::Keep => {}
            FieldOp::Attach => self.field.attach(x_a),
            FieldOp::Release => self.field.release(x_a),
        }
        let i_m = fsm_out.interaction && !self.hold.is_held();
        let i_f = self.field.contains_tcp(x_a);
        let i_e = interaction_expectancy(i_m, i_f);
        let error = controller::impedance::pose_error(&fsm_out.desired.pose, x_a);
        let before = *self.tuner.stiffness();
        self.tuner.adapt(&error, dt, i_e);
        if fsm_out.soften_only {
            self.tuner.set_stiffness(before.inf(self.tuner.stiffness()));
        } else if fsm_out.stiffen_only {
            self.tuner.set_stiffness(before.sup(self.tuner.stiffness()));
        }
        Plan {
            desired: fsm_out.desired,
            hand_command: fsm_out.hand_command,
            force,
            stiffness: fsm_out.search_stiffness.unwrap_or(*self.tuner.stiffness()),
            i_m,
            i_f,
            i_e,
        }
    }

    /// The safety layer over the proposed torque; a trip stops the task.
    fn guard(
        &mut self,
        tau: &JointVector,
        input: &CycleInput,
        op: &Operational,
        x_a: &Isometry3<f64>,
        dt: f64,
        events: &mut impl EventSink,
    ) -> JointVector {
        let t = input.robot_time_ns;
        let (tau, report) = self.safety.apply(
            tau,
            &SafetyInput {
                q: &input.q,
                qd: &self.qd,
                tcp_speed: op.twist.fixed_rows::<3>(0).norm(),
                f_ext: &op.f_ext,
                dt,
            },
        );
        if let Some(cause) = report.limit {
            events.push(Event::SafetyLimit { t_ns: t, cause });
        }
        if let Some(cause) = report.trip {
            match cause {
                TripCause::NonFinite(what) => events.push(Event::Fault { t_ns: t, what }),
                _ => events.push(Event::SafetyTrip { t_ns: t, cause }),
            }
            self.fsm
                .stop(Outcome::SafetyStop(cause), *x_a, self.task_ns, t, events);
        }
        tau
    }

    /// Updates dt and q̇ (filtered finite difference); returns dt in s (0 on the
    /// first cycle or after a gap).
    fn advance_clock(&mut self, input: &CycleInput) -> f64 {
        let t = input.robot_time_ns;
        let dt = match self.t_prev {
            Some(prev) if t > prev => (t - prev) as f64 * 1e-9,
            _ => 0.0,
        };
        let q_ok = input.q.iter().all(|v| v.is_finite());
        match self.q_prev {
            Some(q_prev) if q_ok && dt > 0.0 && dt <= self.cfg.controller.max_cycle_gap_s => {
                let raw = (input.q - q_prev) / dt;
                let tau = 1.0 / (std::f64::consts::TAU * self.cfg.controller.velocity_filter_hz);
                self.qd += (raw - self.qd) * (dt / (dt + tau));
            }
            _ => self.qd = JointVector::zeros(),
        }
        if q_ok {
            self.q_prev = Some(input.q);
        }
        if self.t_prev.is_none_or(|prev| t > prev) {
            self.t_prev = Some(t);
        }
        if dt <= self.cfg.controller.max_cycle_gap_s {
            dt
        } else {
            0.0
        }
    }

    /// Pauses a running task while FRI does not command; on return it resumes if
    /// the arm is still at X_d, and ends the task otherwise.
    fn supervise_commanding(
        &mut self,
        commanding: bool,
        x_a: &Isometry3<f64>,
        t: u64,
        events: &mut impl EventSink,
    ) {
        let was = self.commanding;
        self.commanding = commanding;
        if was && !commanding && self.fsm.is_running() && !self.hold.is_held() {
            self.hold = Hold::Commanding;
        }
        if !was && commanding {
            self.safety.idle();
            if self.hold == Hold::Commanding {
                self.hold = Hold::None;
                let x_d = self.fsm.desired(self.task_ns).pose;
                let off = (x_d.translation.vector - x_a.translation.vector).norm();
                // A rehearsal's arm was never at X_d.
                if off > self.cfg.fsm.motion.resume_tolerance && !self.fsm.is_rehearsal() {
                    self.fsm
                        .stop(Outcome::CommandingLost, *x_a, self.task_ns, t, events);
                }
            }
        }
    }

    fn run_commands(&mut self, x_a: &Isometry3<f64>, t: u64, events: &mut impl EventSink) {
        for i in 0..self.pending.len() {
            let Some(order) = self.pending[i] else {
                continue;
            };
            let cmd = order.command;
            let running = self.fsm.is_running();
            if t > order.expires_ns {
                self.pending[i] = None;
                self.record_fate(order.ticket, Verdict::Expired);
                events.push(Event::CommandExpired {
                    t_ns: t,
                    command: cmd,
                });
                continue;
            }
            if cmd == TaskCommand::Start && !running && !self.commanding {
                // Kept until FRI commands: a task cannot start on a robot it cannot move.
                continue;
            }
            self.pending[i] = None;
            let verdict = match cmd {
                TaskCommand::Start if !running => {
                    self.safety.reset();
                    self.hold = Hold::None;
                    self.tuner.set_stiffness(self.k_default);
                    let target = self.next_target();
                    self.field.set(target.as_ref().map(|t| &t.field));
                    self.fsm.start(target, self.task_ns, t, events);
                    Verdict::Applied
                }
                // An operator's pause during a link hold outlasts the link's return.
                TaskCommand::Pause if running && matches!(self.hold, Hold::None | Hold::Link) => {
                    self.hold = Hold::Operator;
                    Verdict::Applied
                }
                TaskCommand::Resume
                    if running && matches!(self.hold, Hold::Operator | Hold::Link) =>
                {
                    self.hold = Hold::None;
                    Verdict::Applied
                }
                TaskCommand::Abort if running => {
                    self.hold = Hold::None;
                    let here = self.fsm.desired(self.task_ns).pose;
                    let hold = if self.commanding { here } else { *x_a };
                    self.fsm.abort(hold, self.task_ns, t, events);
                    Verdict::Applied
                }
                _ => {
                    events.push(Event::CommandIgnored {
                        t_ns: t,
                        command: cmd,
                    });
                    Verdict::Ignored
                }
            };
            self.record_fate(order.ticket, verdict);
        }
    }

    /// The link-loss policy of `[link.policy]`, and never moving into contact on
    /// targets older than `link.target_valid_s`.
    fn supervise_link(&mut self, t: u64, events: &mut impl EventSink) {
        if std::mem::take(&mut self.link_changed) {
            events.push(Event::LinkChanged {
                t_ns: t,
                state: self.link,
            });
        }
        let state = self.fsm.state();
        let approaching = matches!(state, FsmState::Reach | FsmState::Adjust);
        let link = &self.cfg.link;
        if self.link == LinkState::Lost && self.fsm.is_running() && !self.hold.is_held() {
            let grasped = matches!(
                state,
                FsmState::Grasp
                    | FsmState::Pick
                    | FsmState::Hold
                    | FsmState::MoveAway
                    | FsmState::PlaceDown
            );
            let policy = if approaching {
                link.policy.approach
            } else if grasped {
                link.policy.grasped
            } else {
                OnLoss::Continue
            };
            match policy {
                OnLoss::Continue => {}
                OnLoss::Hold => {
                    self.hold = Hold::Link;
                    events.push(Event::LinkPolicy {
                        t_ns: t,
                        action: LinkAction::Paused,
                    });
                }
                OnLoss::Home => {
                    let here = self.fsm.desired(self.task_ns).pose;
                    self.fsm.abort(here, self.task_ns, t, events);
                    events.push(Event::LinkPolicy {
                        t_ns: t,
                        action: LinkAction::Homing,
                    });
                }
            }
        }
        if self.link != LinkState::Lost && self.hold == Hold::Link && !self.awaiting_operator {
            match link.policy.resume {
                ResumeAfterLoss::Automatic => {
                    self.hold = Hold::None;
                    events.push(Event::LinkPolicy {
                        t_ns: t,
                        action: LinkAction::Resumed,
                    });
                }
                ResumeAfterLoss::Operator => {
                    self.awaiting_operator = true;
                    events.push(Event::LinkPolicy {
                        t_ns: t,
                        action: LinkAction::AwaitingOperator,
                    });
                }
            }
        }
        if self.hold != Hold::Link {
            self.awaiting_operator = false;
        }
        if approaching && !self.hold.is_held() {
            let age_s = self
                .targets_frame_ns
                .map_or(f64::INFINITY, |f| t.saturating_sub(f) as f64 * 1e-9);
            if age_s > link.target_valid_s {
                self.fsm.reperceive(self.task_ns, t, events);
            }
        }
    }

    /// The measured state is not usable: zero overlay, the hold latched, the task
    /// stopped.
    fn fault(
        &mut self,
        input: &CycleInput,
        out: &mut CycleOutput,
        commanding: bool,
        events: &mut impl EventSink,
    ) {
        let t = input.robot_time_ns;
        if !self.faulted {
            events.push(Event::Fault {
                t_ns: t,
                what: FaultSource::Measurement,
            });
        }
        self.faulted = true;
        let zero = JointVector::zeros();
        self.safety.apply(
            &zero,
            &SafetyInput {
                q: &input.q,
                qd: &self.qd,
                tcp_speed: f64::NAN,
                f_ext: &Vector6::zeros(),
                dt: 0.0,
            },
        );
        let hold = self.fsm.desired(self.task_ns).pose;
        let cause = TripCause::NonFinite(FaultSource::Measurement);
        self.fsm
            .stop(Outcome::SafetyStop(cause), hold, self.task_ns, t, events);
        self.commanding = commanding;
        out.tau_command = zero;
        out.hand_command = self.fsm.hand_command();
        out.commanding = commanding;
        out.record = CycleRecord {
            t_ns: t,
            task_ns: self.task_ns,
            tau_ext: input.tau_external.into(),
            state: self.fsm.state(),
            hand_command: out.hand_command,
            hand_measured: input.hand_measured,
            commanding,
            safety_hold: true,
            ..out.record
        };
    }
}

fn pose_array(p: &Isometry3<f64>) -> [f64; 7] {
    common::cloud::Pose::from_isometry(p).into()
}

fn describe(e: &GeometryError) -> &'static str {
    match e {
        GeometryError::NonFinite(_) => "non-finite value",
        GeometryError::NotOrthonormal => "grasp axes not orthonormal",
        GeometryError::DegenerateField => "degenerate interaction field",
        GeometryError::OutOfRange(what) => what,
        GeometryError::Json(_) => "malformed",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::tests::{model, sample};
    use crate::core::controller::trajectory::PoseSample;

    #[derive(Default)]
    struct Log(Vec<Event>);
    impl EventSink for Log {
        fn push(&mut self, e: Event) {
            self.0.push(e);
        }
    }

    /// M q̈ = τ_cmd + τ_payload − c q̇ (gravity of arm and tool compensated, as the
    /// KUKA controller does); the payload is a force at the TCP, which is also
    /// what the external-torque estimate reports.
    struct Plant {
        model: RobotModel,
        terms: Terms,
        q: JointVector,
        qd: JointVector,
    }

    impl Plant {
        fn payload_torque(&mut self, wrench: &Vector6<f64>) -> JointVector {
            self.model
                .compute_all(&self.q, &self.qd, Frame::Tcp, &mut self.terms);
            self.terms.jacobian.transpose() * wrench
        }

        fn advance(&mut self, tau: &JointVector, tau_ext: &JointVector, dt: f64) {
            self.model
                .compute_all(&self.q, &self.qd, Frame::Tcp, &mut self.terms);
            let rhs = tau + tau_ext - self.qd * 0.5 - self.terms.coriolis;
            let qdd = self.terms.mass_matrix.cholesky().expect("M").solve(&rhs);
            self.qd += qdd * dt;
            self.q += self.qd * dt;
        }
    }

    /// Holds X_d at the start pose under a payload loaded over 0.5 s; returns
    /// K_z once it has loaded (at [`LOADED_STEPS`]), K_z after 4 s and the sag then.
    fn hold_under_load(expected: bool, mass: f64) -> (f64, f64, f64) {
        let cfg = sample();
        let model = model();
        let q0 = JointVector::from(cfg.fsm.homing.q);
        let mut plant = Plant {
            terms: Terms::default(),
            q: q0,
            qd: JointVector::zeros(),
            model: model.clone(),
        };
        let x_d = model.tcp_pose(&q0);
        let desired = PoseSample {
            pose: x_d,
            twist: Vector6::zeros(),
        };
        let c = &cfg.controller;
        let k0 = Vector6::new(100.0, 100.0, 100.0, 20.0, 20.0, 20.0);
        let mut tuner = SelfTuner::new(&cfg.selftune, k0);
        let mut terms = Terms::default();
        let dt = 0.001;
        let mut qd_est = JointVector::zeros();
        let mut q_prev = q0;
        let mut k_loaded = 0.0;
        for i in 0..4000 {
            if i == LOADED_STEPS {
                k_loaded = tuner.stiffness()[2];
            }
            let t = i as f64 * dt;
            let load = (t / 0.5).min(1.0) * mass * 9.81;
            let tau_ext = plant.payload_torque(&Vector6::new(0.0, 0.0, -load, 0.0, 0.0, 0.0));
            let raw = (plant.q - q_prev) / dt;
            q_prev = plant.q;
            qd_est += (raw - qd_est) * 0.3;
            model.compute_all(&plant.q, &qd_est, Frame::Tcp, &mut terms);
            let op = Operational::new(&terms, &qd_est, &tau_ext, c.fext_pinv_damping).expect("op");
            tuner.observe(&op.f_ext, dt);
            let error = controller::impedance::pose_error(&x_d, &terms.tcp);
            tuner.adapt(&error, dt, expected);
            let k = *tuner.stiffness();
            let cmd = controller::torque(
                &terms.jacobian,
                &op,
                &plant.q,
                &qd_est,
                &terms.tcp,
                &desired,
                &Gains {
                    stiffness: &k,
                    damping_ratio: c.damping_ratio,
                    nullspace_stiffness: c.nullspace.stiffness,
                    nullspace_damping: c.nullspace.damping,
                    nullspace_max_error: c.nullspace.max_error,
                    preferred: &q0,
                },
            );
            plant.advance(&cmd.tau, &tau_ext, dt);
        }
        let sag = x_d.translation.z - model.tcp_pose(&plant.q).translation.z;
        (k_loaded, tuner.stiffness()[2], sag)
    }

    /// The payload has loaded and the filtered force nearly settled (0.5 s ramp,
    /// 2 Hz low-pass); later the held load's creeping filter output keeps
    /// stiffening up to k_max.
    const LOADED_STEPS: usize = 700;

    /// K_z the law gives for the load of [`hold_under_load`] with the arm
    /// taken as a static spring: the sag is the hanging weight over K_z, and
    /// eqs. 4–7 run on the same load profile, with no arm, no dynamics.
    fn law_under_load(mass: f64) -> f64 {
        let cfg = sample();
        let k0 = Vector6::new(100.0, 100.0, 100.0, 20.0, 20.0, 20.0);
        let mut tuner = SelfTuner::new(&cfg.selftune, k0);
        let dt = 0.001;
        for i in 0..LOADED_STEPS {
            let load = (i as f64 * dt / 0.5).min(1.0) * mass * 9.81;
            tuner.observe(&Vector6::new(0.0, 0.0, -load, 0.0, 0.0, 0.0), dt);
            let sag = load / tuner.stiffness()[2];
            tuner.adapt(&Vector6::new(0.0, 0.0, sag, 0.0, 0.0, 0.0), dt, true);
        }
        tuner.stiffness()[2]
    }

    #[test]
    fn payload_raises_k_z_only_when_interaction_is_expected() {
        let (k_on, _, sag_on) = hold_under_load(true, 2.0);
        let (_, k_off, sag_off) = hold_under_load(false, 2.0);
        assert_eq!(k_off, 100.0, "K unchanged with I_e false");
        assert!(
            sag_off > 0.15,
            "compliant: 19.6 N on 100 N/m sags ~0.2 m, got {sag_off}"
        );
        // The arm's own dynamics and the operational-space estimate of the
        // load move it little from what the law gives a static spring.
        let k_law = law_under_load(2.0);
        assert!(
            (k_on - k_law).abs() < 0.1 * k_law && k_law < 0.9 * sample().selftune.translation.k_max,
            "2 kg: K_z {k_on:.0} N/m on the arm, {k_law:.0} N/m from the law"
        );
        assert!(
            sag_on < 0.5 * sag_off,
            "stiffer holds better: {sag_on} vs {sag_off}"
        );
        let (k_light, _, _) = hold_under_load(true, 0.7);
        eprintln!(
            "K_z 2 kg {k_on:.0} N/m (sag {sag_on:.4} m, fixed {sag_off:.4} m), 0.7 kg {k_light:.0} N/m"
        );
        let k_light_law = law_under_load(0.7);
        assert!(
            (k_light - k_light_law).abs() < 0.1 * k_light_law && k_light < k_on,
            "0.7 kg: K_z {k_light:.0} N/m on the arm, {k_light_law:.0} N/m from the law; 2 kg {k_on:.0}"
        );
    }

    #[test]
    fn nullspace_torque_does_not_accelerate_the_tcp() {
        let model = model();
        let q = JointVector::from([0.2, -0.3, 0.4, -1.6, 0.3, -0.4, 1.2]);
        let qd = JointVector::from([0.1, -0.2, 0.05, 0.3, -0.1, 0.2, 0.0]);
        let mut terms = Terms::default();
        model.compute_all(&q, &qd, Frame::Tcp, &mut terms);
        let op = Operational::new(&terms, &qd, &JointVector::zeros(), 0.0).expect("op");
        let preferred = JointVector::from(sample().fsm.homing.q);
        let tau = controller::nullspace::posture_torque(
            &q,
            &qd,
            &preferred,
            10.0,
            1.0,
            0.5,
            &terms.jacobian,
            &op.inertia,
            &op.mass_cholesky,
        );
        assert!(tau.norm() > 1.0, "the posture task does act: {tau}");
        let tcp_accel = terms.jacobian * op.mass_cholesky.solve(&tau);
        assert!(
            tcp_accel.norm() < 1e-9 * tau.norm().max(1.0) * 1e3,
            "{tcp_accel}"
        );
    }

    fn input(t_ns: u64, q: JointVector, tau_ext: JointVector) -> CycleInput {
        CycleInput {
            robot_time_ns: t_ns,
            q,
            tau_measured: JointVector::zeros(),
            tau_external: tau_ext,
            session: SessionState::CommandingActive,
            quality: ConnectionQuality::Excellent,
            hand_measured: 0.0,
        }
    }

    /// One second of the cycle in closed loop with the plant, pushed sideways at 0.3 s.
    fn edge_run(session_after: SessionState) -> (Vec<[f64; 7]>, Vec<Event>, CycleOutput) {
        let cfg = sample();
        let model = model();
        let q0 = JointVector::from(cfg.fsm.homing.q);
        let mut edge = Cycle::new(&cfg, model.clone()).expect("edge");
        let mut plant = Plant {
            terms: Terms::default(),
            q: q0,
            qd: JointVector::zeros(),
            model,
        };
        let mut out = CycleOutput::default();
        let mut log = Log::default();
        let mut torques = Vec::new();
        for i in 0..1000u64 {
            let push = if i > 300 {
                Vector6::new(0.0, 10.0, 0.0, 0.0, 0.0, 0.0)
            } else {
                Vector6::zeros()
            };
            let tau_ext = plant.payload_torque(&push);
            let mut inp = input(i * 1_000_000, plant.q, tau_ext);
            if i > 800 {
                inp.session = session_after;
            }
            edge.step(&inp, &mut out, &mut log);
            torques.push(out.tau_command.into());
            plant.advance(&out.tau_command, &tau_ext, 0.001);
        }
        (torques, log.0, out)
    }

    /// A stick in front of the robot, seen at robot time 0.
    fn one_target() -> TargetSet {
        let text = r#"{"frame_stamp_ns": 0, "source": "test", "targets": [{
            "grasp": {"position": [0.75, 0.0, 0.55], "x_axis": [0,0,1], "y_axis": [0,1,0], "z_axis": [-1,0,0]},
            "field": {"p0": [0.7, 0, 0], "p1": [0.8, 0, 1.0], "radius": 0.1},
            "length": 1.0, "confidence": 0.9, "uncertainty_m": 0.01}]}"#;
        TargetSet::from_json(text).expect("json")
    }

    /// The cycle and the plant in closed loop with one target, started; `each` sees every
    /// step after it and may act on the edge. Returns the events.
    fn task_run(steps: u64, mut each: impl FnMut(u64, &mut Cycle, &CycleOutput)) -> Vec<Event> {
        let cfg = sample();
        let model = model();
        let mut edge = Cycle::new(&cfg, model.clone()).expect("edge");
        edge.set_targets(&one_target(), 0).expect("fresh targets");
        edge.command(CommandOrder::local(TaskCommand::Start));
        let mut plant = Plant {
            terms: Terms::default(),
            q: JointVector::from(cfg.fsm.homing.q),
            qd: JointVector::zeros(),
            model,
        };
        let mut out = CycleOutput::default();
        let mut log = Log::default();
        for i in 0..steps {
            let inp = input(i * 1_000_000, plant.q, JointVector::zeros());
            edge.step(&inp, &mut out, &mut log);
            plant.advance(&out.tau_command, &JointVector::zeros(), 0.001);
            each(i, &mut edge, &out);
        }
        log.0
    }

    fn order(command: TaskCommand, ticket: u32, expires_ns: u64) -> CommandOrder {
        CommandOrder {
            command,
            ticket,
            expires_ns,
        }
    }

    #[test]
    fn an_operators_pause_during_a_link_hold_outlasts_the_links_return() {
        let mut lost_at = None;
        let mut after_return = Vec::new();
        let mut fates = None;
        let events = task_run(6000, |i, edge, out| match lost_at {
            None if out.record.state == FsmState::Reach => {
                edge.set_link(LinkState::Lost);
                lost_at = Some(i);
            }
            Some(at) if i == at + 100 => edge.command(order(TaskCommand::Pause, 7, u64::MAX)),
            Some(at) if i == at + 200 => edge.set_link(LinkState::Up),
            Some(at) if i > at + 300 && i < at + 2000 => {
                after_return.push((out.record.paused, edge.hold()));
            }
            Some(at) if i == at + 2000 => {
                edge.command(order(TaskCommand::Resume, 8, u64::MAX));
            }
            Some(at) if i == at + 2001 => fates = Some(edge.fates()),
            _ => {}
        });
        assert!(
            after_return.iter().all(|&(p, h)| p && h == Hold::Operator),
            "the link came back and the robot stayed paused"
        );
        let fates = fates.expect("ran to the resume");
        for (ticket, verdict) in [(7, Verdict::Applied), (8, Verdict::Applied)] {
            assert!(
                fates.contains(&CommandFate { ticket, verdict }),
                "{fates:?}"
            );
        }
        let actions: Vec<LinkAction> = events
            .iter()
            .filter_map(|e| match e {
                Event::LinkPolicy { action, .. } => Some(*action),
                _ => None,
            })
            .collect();
        assert_eq!(actions, [LinkAction::Paused], "no resume by the link");
    }

    #[test]
    fn a_command_past_its_expiry_never_acts() {
        let cfg = sample();
        let mut edge = Cycle::new(&cfg, model()).expect("edge");
        // FRI is not commanding: a START waits, here past its expiry.
        edge.command(order(TaskCommand::Start, 3, 5_000_000));
        let mut out = CycleOutput::default();
        let mut log = Log::default();
        let q = JointVector::from(cfg.fsm.homing.q);
        for i in 0..10 {
            let mut inp = input(i * 1_000_000, q, JointVector::zeros());
            inp.session = SessionState::MonitoringReady;
            edge.step(&inp, &mut out, &mut log);
        }
        assert_eq!(edge.state(), FsmState::Idle);
        assert!(edge.fates().contains(&CommandFate {
            ticket: 3,
            verdict: Verdict::Expired
        }));
        assert!(log.0.iter().any(|e| matches!(
            e,
            Event::CommandExpired {
                command: TaskCommand::Start,
                t_ns: 6_000_000
            }
        )));
        // Commanding now finds nothing left to start.
        let inp = input(20_000_000, q, JointVector::zeros());
        edge.step(&inp, &mut out, &mut log);
        assert_eq!(edge.state(), FsmState::Idle);
    }

    #[test]
    fn with_resume_left_to_the_operator_the_link_hold_waits_for_resume() {
        let mut cfg = sample();
        cfg.link.policy.resume = ResumeAfterLoss::Operator;
        let mut edge = Cycle::new(&cfg, model()).expect("edge");
        edge.set_targets(&one_target(), 0).expect("fresh targets");
        edge.command(CommandOrder::local(TaskCommand::Start));
        let q = JointVector::from(cfg.fsm.homing.q);
        let mut out = CycleOutput::default();
        let mut log = Log::default();
        let mut step = |edge: &mut Cycle, i: u64| {
            edge.step(
                &input(i * 1_000_000, q, JointVector::zeros()),
                &mut out,
                &mut log,
            );
            out.record.paused
        };
        let mut i = 0;
        while edge.state() != FsmState::Reach && i < 5000 {
            step(&mut edge, i);
            i += 1;
        }
        assert_eq!(edge.state(), FsmState::Reach);
        edge.set_link(LinkState::Lost);
        for k in 0..50 {
            step(&mut edge, i + k);
        }
        edge.set_link(LinkState::Up);
        let held = (50..500).all(|k| step(&mut edge, i + k));
        assert!(held, "still held with the link UP");
        edge.command(CommandOrder::local(TaskCommand::Resume));
        step(&mut edge, i + 500);
        assert!(!step(&mut edge, i + 501), "the operator's resume ends it");
        let actions: Vec<LinkAction> = log
            .0
            .iter()
            .filter_map(|e| match e {
                Event::LinkPolicy { action, .. } => Some(*action),
                _ => None,
            })
            .collect();
        assert_eq!(actions, [LinkAction::Paused, LinkAction::AwaitingOperator]);
    }

    #[test]
    fn a_lost_link_holds_reach_still_and_its_return_resumes_it() {
        let mut lost_at = None;
        let mut held = Vec::new();
        let mut resumed = None;
        let events = task_run(9000, |i, edge, out| {
            let r = &out.record;
            match lost_at {
                None if r.state == FsmState::Reach => {
                    edge.set_link(LinkState::Lost);
                    lost_at = Some(i);
                }
                Some(at) if i == at + 1000 => edge.set_link(LinkState::Up),
                Some(at) if i > at + 1 && i < at + 1000 => held.push((r.x_d, r.paused, r.task_ns)),
                Some(at) if i > at + 1000 && resumed.is_none() && !r.paused => {
                    resumed = Some(r.task_ns)
                }
                _ => {}
            }
        });
        assert!(lost_at.is_some(), "the task reached Reach");
        assert!(held.iter().all(|h| h.1), "paused for the whole outage");
        assert!(
            held.windows(2)
                .all(|w| w[0].0 == w[1].0 && w[0].2 == w[1].2),
            "X_d and the task clock stood still"
        );
        assert!(resumed.is_some(), "resumed once the link returned");
        let actions: Vec<LinkAction> = events
            .iter()
            .filter_map(|e| match e {
                Event::LinkPolicy { action, .. } => Some(*action),
                _ => None,
            })
            .collect();
        assert_eq!(actions, [LinkAction::Paused, LinkAction::Resumed]);
        let changes = events
            .iter()
            .filter(|e| matches!(e, Event::LinkChanged { .. }))
            .count();
        assert_eq!(changes, 2);
    }

    #[test]
    fn step_is_deterministic() {
        let (a, _, _) = edge_run(SessionState::CommandingActive);
        let (b, _, _) = edge_run(SessionState::CommandingActive);
        assert!(
            a.iter()
                .zip(&b)
                .all(|(x, y)| x.iter().zip(y).all(|(p, q)| p.to_bits() == q.to_bits()))
        );
        assert!(a[500].iter().any(|v| v.abs() > 0.1), "the push is resisted");
    }

    #[test]
    fn losing_commanding_sends_zero_torque() {
        let (t, events, out) = edge_run(SessionState::MonitoringReady);
        assert!(!out.commanding);
        assert_eq!(t[900], [0.0; 7]);
        assert!(events.iter().any(|e| matches!(
            e,
            Event::CommandingChanged {
                commanding: false,
                ..
            }
        )));
    }

    #[test]
    fn commanding_starts_at_start_at_and_stops_below_command_at() {
        use crate::core::config::fri::QualityLevel;
        use ConnectionQuality::{Excellent, Fair, Good};
        let mut cfg = sample();
        cfg.fri.quality.command_at = QualityLevel::Good;
        cfg.fri.quality.start_at = QualityLevel::Excellent;
        let mut edge = Cycle::new(&cfg, model()).expect("edge");
        let (mut out, mut log) = (CycleOutput::default(), Log::default());
        let q = JointVector::from(cfg.fsm.homing.q);
        let mut commanding = Vec::new();
        for (i, quality) in [Good, Excellent, Good, Fair, Good, Excellent]
            .into_iter()
            .enumerate()
        {
            let inp = CycleInput {
                quality,
                ..input(i as u64 * 1_000_000, q, JointVector::zeros())
            };
            edge.step(&inp, &mut out, &mut log);
            commanding.push(out.commanding);
        }
        assert_eq!(commanding, [false, true, true, false, false, true]);
    }

    #[test]
    fn non_finite_measurement_gives_zero_overlay_and_a_fault() {
        let cfg = sample();
        let mut edge = Cycle::new(&cfg, model()).expect("edge");
        let mut out = CycleOutput::default();
        let mut log = Log::default();
        let q0 = JointVector::from(cfg.fsm.homing.q);
        edge.step(&input(0, q0, JointVector::zeros()), &mut out, &mut log);
        let mut q = q0;
        q[2] = f64::NAN;
        edge.step(
            &input(1_000_000, q, JointVector::zeros()),
            &mut out,
            &mut log,
        );
        assert_eq!(out.tau_command, JointVector::zeros());
        assert!(log.0.iter().any(|e| matches!(
            e,
            Event::Fault {
                what: FaultSource::Measurement,
                ..
            }
        )));
        let mut tau_ext = JointVector::zeros();
        tau_ext[0] = f64::INFINITY;
        let mut edge = Cycle::new(&cfg, model()).expect("edge");
        let mut log = Log::default();
        edge.step(&input(0, q0, tau_ext), &mut out, &mut log);
        assert_eq!(out.tau_command, JointVector::zeros());
        assert!(log.0.iter().any(|e| matches!(
            e,
            Event::Fault {
                what: FaultSource::ExternalForce,
                ..
            }
        )));
    }

    #[test]
    fn stale_and_invalid_targets_are_rejected() {
        let cfg = sample();
        let mut edge = Cycle::new(&cfg, model()).expect("edge");
        let text = r#"{"frame_stamp_ns": 1000000000, "source": "test", "targets": [{
            "grasp": {"position": [0.75, 0.0, 0.55], "x_axis": [0,0,1], "y_axis": [0,1,0], "z_axis": [-1,0,0]},
            "field": {"p0": [0.7, 0, 0], "p1": [0.8, 0, 1.0], "radius": 0.1},
            "length": 1.0, "confidence": 0.9, "uncertainty_m": 0.01}]}"#;
        let set = TargetSet::from_json(text).expect("json");
        assert!(edge.set_targets(&set, 2_000_000_000).is_ok());
        assert!(matches!(
            edge.set_targets(&set, 7_000_000_000),
            Err(TargetRejected::Stale { .. })
        ));
        let mut bad = set.clone();
        bad.targets[0].grasp.y_axis = [0.0, 0.5, 0.0];
        assert!(matches!(
            edge.set_targets(&bad, 1_000_000_000),
            Err(TargetRejected::Invalid { index: 0, .. })
        ));
        let mut low = set.clone();
        low.targets[0].confidence = 0.01;
        assert_eq!(
            edge.set_targets(&low, 1_000_000_000),
            Err(TargetRejected::LowConfidence)
        );
    }
}
