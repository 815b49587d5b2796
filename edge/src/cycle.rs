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

use crate::config::EdgeConfig;
use crate::controller::selftune::SelfTuner;
use crate::controller::{self, Gains, Operational};
use crate::expectancy::{FieldTracker, interaction_expectancy};
use crate::fsm::{FieldOp, Fsm, FsmInput, Outcome, TaskTarget};
pub use crate::fsm::FsmState;
use crate::safety::{FaultSource, LimitCause, Safety, SafetyInput, TripCause};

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

impl Default for FsmState {
    fn default() -> Self {
        FsmState::Idle
    }
}

/// Something the edge reports; `Copy` and heap-free so the RT thread can queue it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    StateChanged { t_ns: u64, from: FsmState, to: FsmState },
    SafetyTrip { t_ns: u64, cause: TripCause },
    /// A safety limit started shaping the torque (reported when it starts).
    SafetyLimit { t_ns: u64, cause: LimitCause },
    Fault { t_ns: u64, what: FaultSource },
    TaskEnded { t_ns: u64, outcome: Outcome },
    /// Adjust found nothing where vision put the target.
    ReperceiveRequested { t_ns: u64 },
    /// The payload's weight confirmed the grasp, N.
    GraspConfirmed { t_ns: u64, weight_n: f64 },
    ObjectLost { t_ns: u64 },
    /// Place Down stopped lowering: with ground contact, or at its lowest point.
    GroundContact { t_ns: u64, found: bool },
    CommandingChanged { t_ns: u64, commanding: bool },
    CommandIgnored { t_ns: u64, command: TaskCommand },
    TargetsAccepted { t_ns: u64, count: u8 },
}

pub trait EventSink {
    fn push(&mut self, event: Event);
}

/// Operator (or `--once`) commands.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TaskCommand {
    Start,
    Pause,
    Resume,
    Abort,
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

pub struct Edge {
    cfg: EdgeConfig,
    model: RobotModel,
    terms: Terms,
    tuner: SelfTuner,
    safety: Safety,
    fsm: Fsm,
    field: FieldTracker,
    targets: [Option<TaskTarget>; MAX_TARGETS],
    pending: [Option<TaskCommand>; 4],
    k_default: Vector6<f64>,
    q_home: JointVector,
    q_prev: Option<JointVector>,
    qd: JointVector,
    t_prev: Option<u64>,
    task_ns: u64,
    paused: bool,
    /// Paused because FRI stopped commanding (not by the operator).
    suspended: bool,
    commanding: bool,
    started: bool,
    /// The last cycle's measurement was unusable.
    faulted: bool,
}

impl Edge {
    pub fn new(cfg: &EdgeConfig, model: RobotModel) -> Result<Self, EdgeError> {
        let q_home = JointVector::from(cfg.fsm.homing.q);
        let home = model.tcp_pose(&q_home);
        if !home.translation.vector.iter().all(|v| v.is_finite()) {
            return Err(EdgeError::BadHome);
        }
        let c = &cfg.controller;
        let (kt, kr) = (c.stiffness_translational, c.stiffness_rotational);
        let k_default = Vector6::new(kt, kt, kt, kr, kr, kr);
        Ok(Edge {
            tuner: SelfTuner::new(&cfg.selftune, k_default),
            safety: Safety::new(&cfg.safety),
            fsm: Fsm::new(&cfg.fsm, home, k_default, home),
            field: FieldTracker::new(),
            targets: [None; MAX_TARGETS],
            pending: [None; 4],
            k_default,
            q_home,
            q_prev: None,
            qd: JointVector::zeros(),
            t_prev: None,
            task_ns: 0,
            paused: false,
            suspended: false,
            commanding: false,
            started: false,
            faulted: false,
            terms: Terms::default(),
            model,
            cfg: cfg.clone(),
        })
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
        let p = &self.cfg.targets;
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
        let mut kept = [None; MAX_TARGETS];
        let usable = set
            .targets
            .iter()
            .filter(|t| t.confidence >= p.min_confidence)
            .take(MAX_TARGETS);
        let mut count = 0;
        for (slot, t) in kept.iter_mut().zip(usable) {
            *slot = Some(TaskTarget {
                grasp: t.grasp.isometry(),
                field: t.field,
                uncertainty_m: t.uncertainty_m,
            });
            count += 1;
        }
        if count == 0 && !set.targets.is_empty() {
            return Err(TargetRejected::LowConfidence);
        }
        self.targets = kept;
        if !self.fsm.is_running() {
            self.field.set(self.targets[0].as_ref().map(|t| &t.field));
        }
        Ok(())
    }

    /// Queues a command; it takes effect at the next step.
    pub fn command(&mut self, cmd: TaskCommand, _now_ns: u64) {
        if let Some(slot) = self.pending.iter_mut().find(|s| s.is_none()) {
            *slot = Some(cmd);
        } else if cmd == TaskCommand::Abort {
            self.pending[self.pending.len() - 1] = Some(cmd);
        }
    }

    pub fn step(&mut self, input: &CycleInput, out: &mut CycleOutput, events: &mut impl EventSink) {
        let t = input.robot_time_ns;
        let dt = self.advance_clock(input);
        let commanding = matches!(
            input.session,
            SessionState::CommandingWait | SessionState::CommandingActive
        ) && input.quality as i32 >= ConnectionQuality::Good as i32;
        if commanding != self.commanding {
            events.push(Event::CommandingChanged { t_ns: t, commanding });
        }

        let measured_ok = input.q.iter().chain(self.qd.iter()).all(|v| v.is_finite());
        let op = if measured_ok {
            self.model
                .compute_all(&input.q, &self.qd, Frame::Tcp, &mut self.terms);
            Operational::new(&self.terms, &self.qd, &input.tau_external, self.cfg.controller.fext_pinv_damping)
        } else {
            None
        };
        let Some(op) = op else {
            self.fault(input, out, commanding, events);
            return;
        };
        self.faulted = false;
        let x_a = self.terms.tcp;

        if !self.started {
            self.started = true;
            self.fsm.track(x_a, self.task_ns);
        }
        self.supervise_commanding(commanding, &x_a, t, events);
        if commanding && !self.paused {
            self.task_ns += (dt * 1e9).round() as u64;
        }
        self.run_commands(&x_a, t, events);
        if !commanding {
            self.fsm.track(x_a, self.task_ns);
        }

        self.tuner.observe(&op.f_ext, dt);
        let force = self.tuner.conditioned_force();
        let fsm_out = self.fsm.step(
            &FsmInput {
                task_ns: self.task_ns,
                robot_ns: t,
                x_a: &x_a,
                force: &force,
                hand: input.hand_measured,
            },
            events,
        );
        if let Some(k) = fsm_out.stiffness {
            self.tuner.set_stiffness(k);
        }
        match fsm_out.field {
            FieldOp::Keep => {}
            FieldOp::Attach => self.field.attach(&x_a),
            FieldOp::Release => self.field.release(&x_a),
        }
        let i_m = fsm_out.interaction && !self.paused;
        let i_f = self.field.contains_tcp(&x_a);
        let i_e = interaction_expectancy(i_m, i_f);
        let desired = fsm_out.desired;
        let error = controller::impedance::pose_error(&desired.pose, &x_a);
        self.tuner.adapt(&error, dt, i_e);

        let stiffness = *self.tuner.stiffness();
        let cmd = controller::torque(
            &self.terms.jacobian,
            &op,
            &input.q,
            &self.qd,
            &x_a,
            &desired,
            &Gains {
                stiffness: &stiffness,
                damping_ratio: self.cfg.controller.damping_ratio,
                nullspace_stiffness: self.cfg.controller.nullspace.stiffness,
                nullspace_damping: self.cfg.controller.nullspace.damping,
                preferred: &self.q_home,
            },
        );

        let tau = if commanding {
            let (tau, report) = self.safety.apply(
                &cmd.tau,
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
                    .stop(Outcome::SafetyStop(cause), x_a, self.task_ns, t, events);
            }
            tau
        } else {
            self.safety.idle();
            JointVector::zeros()
        };

        out.tau_command = tau;
        out.hand_command = fsm_out.hand_command;
        out.commanding = commanding;
        let r = &mut out.record;
        r.t_ns = t;
        r.task_ns = self.task_ns;
        r.q = input.q.into();
        r.qd = self.qd.into();
        r.tau_cmd = tau.into();
        r.tau_ext = input.tau_external.into();
        r.f_ext = op.f_ext.into();
        r.f_ext_conditioned = force.into();
        r.x_d = pose_array(&desired.pose);
        r.x_a = pose_array(&x_a);
        r.xd_dot = desired.twist.into();
        r.k_diag = stiffness.into();
        r.d_diag = cmd.damping.diagonal().into();
        r.i_m = i_m;
        r.i_f = i_f;
        r.i_e = i_e;
        r.state = self.fsm.state();
        r.hand_command = fsm_out.hand_command;
        r.hand_measured = input.hand_measured;
        r.commanding = commanding;
        r.paused = self.paused;
        r.safety_hold = self.safety.tripped().is_some();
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
        if dt <= self.cfg.controller.max_cycle_gap_s { dt } else { 0.0 }
    }

    /// Pauses a running task while FRI does not command; on return it resumes if
    /// the arm is still at X_d, and ends the task otherwise.
    fn supervise_commanding(&mut self, commanding: bool, x_a: &Isometry3<f64>, t: u64, events: &mut impl EventSink) {
        let was = self.commanding;
        self.commanding = commanding;
        if was && !commanding && self.fsm.is_running() && !self.paused {
            self.paused = true;
            self.suspended = true;
        }
        if !was && commanding {
            self.safety.idle();
            if self.suspended {
                self.suspended = false;
                self.paused = false;
                let x_d = self.fsm.desired(self.task_ns).pose;
                let off = (x_d.translation.vector - x_a.translation.vector).norm();
                if off > self.cfg.fsm.motion.resume_tolerance {
                    self.fsm
                        .stop(Outcome::CommandingLost, *x_a, self.task_ns, t, events);
                }
            }
        }
    }

    fn run_commands(&mut self, x_a: &Isometry3<f64>, t: u64, events: &mut impl EventSink) {
        for i in 0..self.pending.len() {
            let Some(cmd) = self.pending[i] else {
                continue;
            };
            let running = self.fsm.is_running();
            if cmd == TaskCommand::Start && !running && !self.commanding {
                // Kept until FRI commands: a task cannot start on a robot it cannot move.
                continue;
            }
            self.pending[i] = None;
            match cmd {
                TaskCommand::Start if !running => {
                    self.safety.reset();
                    self.paused = false;
                    self.suspended = false;
                    self.tuner.set_stiffness(self.k_default);
                    let target = self.targets[0];
                    self.field.set(target.as_ref().map(|t| &t.field));
                    self.fsm.start(target, self.task_ns, t, events);
                }
                TaskCommand::Pause if running && !self.paused => self.paused = true,
                TaskCommand::Resume if running && self.paused && !self.suspended => self.paused = false,
                TaskCommand::Abort if running => {
                    self.paused = false;
                    self.suspended = false;
                    let here = self.fsm.desired(self.task_ns).pose;
                    let hold = if self.commanding { here } else { *x_a };
                    self.fsm.stop(Outcome::Aborted, hold, self.task_ns, t, events);
                }
                _ => events.push(Event::CommandIgnored { t_ns: t, command: cmd }),
            }
        }
    }

    /// The measured state is not usable: zero overlay, the hold latched, the task
    /// stopped.
    fn fault(&mut self, input: &CycleInput, out: &mut CycleOutput, commanding: bool, events: &mut impl EventSink) {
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
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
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
