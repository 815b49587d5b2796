//! The simulated robot cell behind one FRI connection, sans-IO: it builds the
//! monitoring message of the current cycle, takes the client's commands, and on
//! [`Simulation::finish_cycle`] advances the session and the physics by one send
//! period of robot time. The UDP loop in the server module only moves bytes and
//! decides, by its clock, whether an answer came in time.

use common::fri::{
    ClientCommandMode, CommandMessage, ConnectionInfo, ControlMode, DriveState, Header,
    IoDirection, IoValue, IoValues, IpoData, MonitorData, MonitoringMessage, OperationMode,
    OverlayType, RobotInfo, SafetyState, TimeStamp,
};
use common::model::{DOF, Frame, JointVector, ModelError, RobotModel, Terms};
use common::robot::RobotConfig;
use nalgebra::Point3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::config::SimConfig;
use crate::fri::session::{Answer, Session, Transition};
use crate::physics::arm::Arm;
use crate::physics::controller::{Mode, SunriseController};
use crate::physics::hand::SoftHand;
use crate::physics::stick::Stick;
use crate::physics::world::{World, WorldEvent};
use crate::scene::camera::{Scene, Shape, Smoke};
use crate::scene::scenario::{PushSchedule, Scenario, StickShape};
use crate::scene::truth;

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("robot model: {0}")]
    Model(#[from] ModelError),
    #[error("send period {0} ms: only 1 or 2 are supported")]
    SendPeriod(u32),
    #[error("ground truth: {0}")]
    Truth(#[from] truth::TruthError),
}

/// How a command datagram related to the cycle in progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CommandFit {
    /// It answers the monitoring message of this cycle.
    Current,
    /// It answers an older one; its torque is still the latest the client wants.
    Stale,
}

/// Something that happened, stamped with robot time, for the run log.
#[derive(Debug, Clone, PartialEq)]
pub enum SimEvent {
    Session(Transition),
    Grasped { object: String },
    ClosedEmpty,
    Released { object: String },
    MassChanged { object: String, mass: f64 },
    PushStarted,
    PushEnded,
}

/// Datagram and cycle counters.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct Counters {
    pub cycles: u64,
    pub commands: u64,
    pub stale_commands: u64,
    pub bad_datagrams: u64,
    pub send_errors: u64,
}

pub struct Simulation {
    scenario: Scenario,
    pub world: World,
    controller: SunriseController,
    session: Session,
    push: PushSchedule,
    rng: ChaCha8Rng,
    seed: u64,
    period_ms: u32,
    substeps: u32,
    step_ns: u64,
    time_ns: u64,
    sequence: u32,
    mode: Mode,
    /// The client's latest torque, clamped; held through a missed answer.
    overlay: JointVector,
    torque_this_cycle: bool,
    command_io: String,
    state_io: String,
    next_mass_change: usize,
    push_active: bool,
    /// Averages over the last cycle, as the controller's sensors would filter them.
    external_torque: JointVector,
    measured_torque: JointVector,
    ctrl_terms: Terms,
    pub counters: Counters,
    events: Vec<(f64, SimEvent)>,
    camera: crate::scene::camera::CameraConfig,
}

impl Simulation {
    pub fn new(
        cfg: &SimConfig,
        robot: &RobotConfig,
        scenario: Scenario,
        seed: u64,
        send_period_ms: u32,
    ) -> Result<Self, SimError> {
        if !matches!(send_period_ms, 1 | 2) {
            return Err(SimError::SendPeriod(send_period_ms));
        }
        let model = RobotModel::from_config(robot)?;
        let q0 = scenario.initial_joint_position();
        let arm = Arm::new(model.clone(), cfg.physics.clone(), q0);
        let sticks = scenario
            .sticks
            .iter()
            .map(|s| Stick::from_spec(s, scenario.world.wall_x))
            .collect();
        let world = World::new(
            arm,
            sticks,
            SoftHand::new(cfg.hand.clone()),
            cfg.contact.clone(),
            scenario.world.wall_x,
        );
        let period_ns = u64::from(send_period_ms) * 1_000_000;
        let substeps = (f64::from(send_period_ms) * 1e-3 * cfg.physics.substep_hz).ceil() as u32;
        let controller = SunriseController::new(model, cfg.controller.clone());
        let mut world = world;
        settle(
            &mut world,
            &controller,
            &Mode::Hold(q0),
            cfg.physics.substep_hz,
        );
        Ok(Simulation {
            push: PushSchedule::new(&scenario.pushes, seed),
            world,
            controller,
            session: Session::new(cfg.fri.clone(), send_period_ms),
            rng: ChaCha8Rng::seed_from_u64(seed),
            seed,
            period_ms: send_period_ms,
            substeps,
            step_ns: period_ns / u64::from(substeps),
            time_ns: 0,
            sequence: 0,
            mode: Mode::Hold(q0),
            overlay: JointVector::zeros(),
            torque_this_cycle: false,
            command_io: cfg.hand.command_io.clone(),
            state_io: cfg.hand.state_io.clone(),
            next_mass_change: 0,
            push_active: false,
            external_torque: JointVector::zeros(),
            measured_torque: JointVector::zeros(),
            ctrl_terms: Terms::default(),
            counters: Counters::default(),
            events: Vec::new(),
            camera: cfg.camera.clone(),
            scenario,
        })
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Robot time, s.
    pub fn time(&self) -> f64 {
        self.time_ns as f64 * 1e-9
    }

    pub fn time_ns(&self) -> u64 {
        self.time_ns
    }

    pub fn period_ms(&self) -> u32 {
        self.period_ms
    }

    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    pub fn finished(&self) -> bool {
        self.time() >= self.scenario.duration - 1e-9
    }

    pub fn session(&self) -> &Session {
        &self.session
    }

    pub fn controller_mut(&mut self) -> &mut SunriseController {
        &mut self.controller
    }

    pub fn mode(&self) -> &Mode {
        &self.mode
    }

    pub fn camera_config(&self) -> &crate::scene::camera::CameraConfig {
        &self.camera
    }

    /// Events since the last call.
    pub fn drain_events(&mut self) -> std::vec::Drain<'_, (f64, SimEvent)> {
        self.events.drain(..)
    }

    /// The sequence counter of the monitoring message of this cycle.
    pub fn sequence(&self) -> u32 {
        self.sequence
    }

    /// The monitoring message of this cycle (the state at the start of the cycle).
    pub fn monitoring_message(&mut self) -> MonitoringMessage {
        let arm = &self.world.arm;
        let q: [f64; DOF] = arm.q.into();
        let external_noise = self.controller.config().external_torque_noise;
        let external_bias = self.controller.config().external_torque_bias;
        let measured_noise = self.controller.config().measured_torque_noise;
        let mut external = [0.0; DOF];
        let mut measured = [0.0; DOF];
        for i in 0..DOF {
            external[i] = self.external_torque[i]
                + external_bias[i]
                + external_noise[i] * gaussian(&mut self.rng);
            measured[i] = self.measured_torque[i] + measured_noise[i] * gaussian(&mut self.rng);
        }
        let (ipo, commanded) = match self.mode {
            Mode::Hold(target) => (target.into(), [0.0; DOF]),
            Mode::Torque(tau) => (q, tau.into()),
        };
        let hand = &self.world.hand;
        let mut io = IoValues::new();
        for value in [
            IoValue::analog(&self.command_io, IoDirection::Output, hand.commanded()),
            IoValue::analog(&self.state_io, IoDirection::Input, hand.closure()),
        ]
        .into_iter()
        .flatten()
        {
            // Two entries always fit the list's capacity.
            let _ = io.push(value);
        }
        MonitoringMessage {
            header: Header {
                sequence_counter: self.sequence,
                reflected_sequence_counter: 0,
            },
            robot_info: Some(RobotInfo {
                number_of_joints: Some(DOF as i32),
                safety_state: Some(SafetyState::NormalOperation),
                drive_state: Some([DriveState::Active; DOF]),
                operation_mode: Some(OperationMode::AutomaticMode),
                control_mode: Some(ControlMode::JointImpedanceControlMode),
            }),
            monitor_data: Some(MonitorData {
                measured_joint_position: Some(q),
                measured_torque: Some(measured),
                commanded_torque: Some(commanded),
                external_torque: Some(external),
                read_io_request: io,
                timestamp: Some(TimeStamp {
                    sec: (self.time_ns / 1_000_000_000) as u32,
                    nanosec: (self.time_ns % 1_000_000_000) as u32,
                }),
                ..MonitorData::default()
            }),
            connection_info: Some(ConnectionInfo {
                session_state: self.session.state(),
                quality: self.session.quality(),
                send_period: Some(self.period_ms),
                receive_multiplier: Some(1),
            }),
            ipo_data: Some(IpoData {
                joint_position: Some(ipo),
                client_command_mode: Some(ClientCommandMode::Torque),
                overlay_type: Some(OverlayType::Joint),
                tracking_performance: Some(1.0),
                ..IpoData::default()
            }),
            ..MonitoringMessage::default()
        }
    }

    /// Takes a decoded command: its torque (while the controller expects commands)
    /// and its hand output.
    pub fn handle_command(&mut self, cmd: &CommandMessage) -> CommandFit {
        self.counters.commands += 1;
        let fit = if cmd.header.reflected_sequence_counter == self.sequence {
            CommandFit::Current
        } else {
            self.counters.stale_commands += 1;
            CommandFit::Stale
        };
        if self.session.expects_commands() {
            if let Some(tau) = cmd.joint_torque() {
                self.overlay = self.controller.clamp_overlay(tau);
                if fit == CommandFit::Current {
                    self.torque_this_cycle = true;
                }
            }
            if let Some(v) = cmd
                .write_io(&self.command_io)
                .and_then(|io| io.analog_value)
            {
                self.world.hand.command(v);
            }
        }
        fit
    }

    /// How an answer received in lockstep (the controller waits for it)
    /// grades: on time when it decodes and answers this cycle; a datagram that
    /// does not decode is counted and dropped.
    pub fn lockstep_answer(&mut self, datagram: &[u8]) -> Answer {
        if datagram.is_empty() {
            return Answer::Missed;
        }
        match CommandMessage::decode(datagram) {
            Ok(cmd) if self.handle_command(&cmd) == CommandFit::Current => Answer::OnTime,
            Ok(_) => Answer::Missed,
            Err(_) => {
                self.counters.bad_datagrams += 1;
                Answer::Missed
            }
        }
    }

    /// Ends the cycle: grades the answer, then runs the physics for one period.
    pub fn finish_cycle(&mut self, answer: Answer) {
        let t = self.time();
        if let Some(transition) = self.session.end_cycle(answer, self.torque_this_cycle) {
            self.events.push((t, SimEvent::Session(transition)));
        }
        self.torque_this_cycle = false;
        self.mode = match (self.session.is_commanding(), self.mode) {
            (true, _) => Mode::Torque(self.overlay),
            (false, Mode::Torque(_)) => Mode::Hold(self.world.arm.q),
            (false, hold) => hold,
        };
        if !self.session.is_commanding() {
            self.overlay = JointVector::zeros();
        }
        self.apply_scenario_events(t);

        let dt = self.step_ns as f64 * 1e-9;
        let mut external = JointVector::zeros();
        let mut measured = JointVector::zeros();
        for k in 0..self.substeps {
            let ts = t + f64::from(k) * dt;
            let actuation = self.controller.actuation(&self.mode, &self.world.arm);
            let push = self.push.wrench(ts);
            let r = self.world.substep(dt, &actuation, &push);
            external += r.external_torque;
            measured += r.measured_torque;
            for e in self.world.events.drain(..) {
                let name = |i: usize| self.world.sticks[i].name.clone();
                let event = match e {
                    WorldEvent::Grasped { stick } => {
                        self.push.grasped(ts);
                        SimEvent::Grasped {
                            object: name(stick),
                        }
                    }
                    WorldEvent::ClosedEmpty => SimEvent::ClosedEmpty,
                    WorldEvent::Released { stick } => SimEvent::Released {
                        object: name(stick),
                    },
                };
                self.events.push((ts, event));
            }
        }
        let n = f64::from(self.substeps);
        self.external_torque = external / n + self.payload_torque();
        self.measured_torque = measured / n;
        self.time_ns += self.step_ns * u64::from(self.substeps);
        self.sequence = self.sequence.wrapping_add(1);
        self.counters.cycles += 1;
    }

    /// What a held object adds to the controller's estimate: the difference between
    /// the dynamics it models (arm + tool) and the true ones.
    fn payload_torque(&mut self) -> JointVector {
        if self.world.arm.payload().is_none() {
            return JointVector::zeros();
        }
        let arm = &self.world.arm;
        self.controller
            .model()
            .compute_all(&arm.q, &arm.qd, Frame::Flange, &mut self.ctrl_terms);
        let (c, p) = (&self.ctrl_terms, arm.terms());
        (c.gravity - p.gravity)
            + (c.mass_matrix - p.mass_matrix) * arm.qdd
            + (c.coriolis - p.coriolis)
    }

    fn apply_scenario_events(&mut self, t: f64) {
        while let Some(m) = self.scenario.mass_changes.get(self.next_mass_change) {
            if m.t > t {
                break;
            }
            if let Some(i) = self.world.sticks.iter().position(|s| s.name == m.object) {
                self.world.set_stick_mass(i, m.mass);
                self.events.push((
                    t,
                    SimEvent::MassChanged {
                        object: m.object.clone(),
                        mass: m.mass,
                    },
                ));
            }
            self.next_mass_change += 1;
        }
        let active = self.push.is_active(t);
        if active != self.push_active {
            self.push_active = active;
            self.events.push((
                t,
                if active {
                    SimEvent::PushStarted
                } else {
                    SimEvent::PushEnded
                },
            ));
        }
    }

    /// Schedules a push from now on (robot time in `push` counts from the
    /// scenario's start); its human profile, if any, is seeded by the run.
    pub fn add_push(&mut self, push: crate::scene::scenario::PushEvent) {
        self.push
            .add(push, self.seed.wrapping_add(self.counters.cycles));
    }

    /// The current wrench of the scripted push (force, torque at the TCP).
    pub fn push_wrench(&self) -> [f64; 6] {
        self.push.wrench(self.time())
    }

    /// The true grasp targets of the sticks as they stand now.
    pub fn ground_truth(
        &self,
        tool: &common::robot::ToolConfig,
    ) -> Result<common::geometry::TargetSet, SimError> {
        let sticks: Vec<truth::Stick> = (0..self.world.sticks.len())
            .map(|i| self.truth_stick(i))
            .collect();
        Ok(truth::target_set(
            &sticks,
            &common::geometry::Plane::wall(self.world.wall_x()),
            &common::geometry::Hand::from(tool),
            self.scenario.world.grasp_height,
            self.time_ns,
        )?)
    }

    fn truth_stick(&self, i: usize) -> truth::Stick {
        let s = &self.world.sticks[i];
        let pose = self.world.stick_pose(i);
        let half = s.length / 2.0;
        truth::Stick {
            bottom: pose * Point3::new(0.0, 0.0, -half),
            top: pose * Point3::new(0.0, 0.0, half),
            radius: s.radius,
            shape: match s.shape {
                StickShape::Capsule => truth::StickShape::Capsule,
                StickShape::Cylinder => truth::StickShape::Cylinder,
            },
        }
    }

    /// Everything the camera can see now: floor, wall, sticks, arm links and hand.
    pub fn scene(&self) -> Scene {
        let sticks: Vec<truth::Stick> = (0..self.world.sticks.len())
            .map(|i| self.truth_stick(i))
            .collect();
        let mut scene = Scene::debris_on_wall(self.world.wall_x(), &sticks);
        for (a, b, radius) in self.world.arm_capsules() {
            scene.push(Shape::Capsule {
                p0: a,
                p1: b,
                radius,
            });
        }
        scene
    }

    pub fn smoke(&self) -> Smoke {
        Smoke::everywhere(self.scenario.smoke_density(self.time()))
    }

    /// Renders the camera's view now, seeded by the run seed and the frame number.
    pub fn render_frame(&self, frame_index: u64) -> common::cloud::DepthFrame {
        self.frame_request(frame_index).render(&self.camera)
    }

    /// What the camera's view now needs of the world, to render elsewhere.
    pub fn frame_request(&self, frame_index: u64) -> FrameRequest {
        let calibrated = self.camera.base_from_camera();
        FrameRequest {
            scene: self.scene(),
            smoke: self.smoke(),
            stamp_ns: self.time_ns,
            seed: crate::scene::camera::frame_seed(self.seed, frame_index),
            calibrated,
            true_pose: calibrated * self.scenario.camera_error.isometry(),
        }
    }
}

/// The world as one camera frame sees it: rendering it takes tens of
/// milliseconds, which a thread of its own spends while the world moves on.
pub struct FrameRequest {
    scene: Scene,
    smoke: Smoke,
    stamp_ns: u64,
    seed: u64,
    /// The pose the frame reports (the camera's calibration)…
    calibrated: nalgebra::Isometry3<f64>,
    /// …and the one it is seen from.
    true_pose: nalgebra::Isometry3<f64>,
}

impl FrameRequest {
    pub fn render(&self, camera: &crate::scene::camera::CameraConfig) -> common::cloud::DepthFrame {
        let mut frame = crate::scene::camera::render_from(
            camera,
            &self.true_pose,
            &self.scene,
            &self.smoke,
            self.stamp_ns,
            self.seed,
        );
        frame.base_from_camera = common::cloud::Pose::from_isometry(&self.calibrated);
        frame
    }
}

/// Longest the debris is given to come to rest before robot time starts, s.
const SETTLE_MAX_S: f64 = 10.0;
/// At rest: no stick point moves faster than this, m/s, for `SETTLE_QUIET_S`.
const SETTLE_SPEED: f64 = 1e-3;
const SETTLE_QUIET_S: f64 = 0.2;
/// By then a stick has sunk into its supports, s.
const SETTLE_SINK_S: f64 = 0.05;

/// Lets the debris come to rest as the scenario placed it, the arm held where
/// it starts: a stick leaning at a yaw its friction cannot hold slides along the
/// wall, or falls, before anyone looks. The robot finds the scene at rest.
fn settle(world: &mut World, controller: &SunriseController, hold: &Mode, substep_hz: f64) {
    let dt = 1.0 / substep_hz;
    let no_push = [0.0; 6];
    let (mut t, mut quiet) = (0.0, 0.0);
    let mut sunk = false;
    while t < SETTLE_MAX_S && quiet < SETTLE_QUIET_S {
        let actuation = controller.actuation(hold, &world.arm);
        world.substep(dt, &actuation, &no_push);
        world.events.clear();
        // Placed touching, a stick first sinks its own weight's depth into the
        // penalty floor, dragging its upper end down the wall: friction loaded
        // that way would leave none to hold it.
        if !sunk && t >= SETTLE_SINK_S {
            sunk = true;
            world.reset_friction();
        }
        let fastest = world
            .sticks
            .iter()
            .map(|s| s.velocity.norm() + s.angular_velocity.norm() * s.length / 2.0)
            .fold(0.0, f64::max);
        quiet = if fastest < SETTLE_SPEED {
            quiet + dt
        } else {
            0.0
        };
        t += dt;
    }
}

/// A standard normal draw (Box–Muller), so the noise needs no extra crate.
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random_range(f64::MIN_POSITIVE..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
