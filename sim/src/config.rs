//! `config/sim.toml`: physics, contacts, the simulated Sunrise controller, the FRI
//! server, the SoftHand and the camera. Scenario-specific facts (debris, events)
//! live in scenario files instead.

use std::path::{Path, PathBuf};

use common::config::{self, ConfigError, Validate, Validator};
use common::robot::RobotConfig;
use serde::Deserialize;

use crate::scene::camera::CameraConfig;

/// Per-joint values, joint order A1..A7.
pub type PerJoint = [f64; 7];

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimConfig {
    /// Robot config (URDF, tool), relative to this file.
    pub robot: PathBuf,
    pub physics: PhysicsConfig,
    pub contact: ContactConfig,
    pub controller: ControllerConfig,
    pub fri: FriConfig,
    pub hand: HandConfig,
    pub camera: CameraConfig,
    pub output: OutputConfig,
}

impl SimConfig {
    /// Loads and validates the file; the robot config path becomes absolute.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut cfg: SimConfig = config::load(path)?;
        cfg.robot = config::resolve_relative(path, &cfg.robot);
        Ok(cfg)
    }

    pub fn load_robot(&self) -> Result<RobotConfig, ConfigError> {
        RobotConfig::load(&self.robot)
    }
}

impl Validate for SimConfig {
    fn validate(&self, v: &mut Validator) {
        v.nested("physics", &self.physics);
        v.nested("contact", &self.contact);
        v.nested("controller", &self.controller);
        v.nested("fri", &self.fri);
        v.nested("hand", &self.hand);
        v.nested("camera", &self.camera);
        v.nested("output", &self.output);
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PhysicsConfig {
    /// Internal integration rate; each FRI cycle is split into enough substeps to reach it.
    pub substep_hz: f64,
    /// N m s/rad
    pub viscous_friction: PerJoint,
    /// N m
    pub coulomb_friction: PerJoint,
    /// Joint speed at which Coulomb friction reaches 76 % (tanh(1)) of its value, rad/s.
    pub coulomb_velocity: f64,
    /// Reflected rotor inertia added to the mass-matrix diagonal, kg m².
    pub armature: PerJoint,
    /// Spring of the mechanical end stops beyond the joint limits, N m/rad.
    pub stop_stiffness: f64,
    /// N m s/rad
    pub stop_damping: f64,
}

impl Validate for PhysicsConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("substep_hz", self.substep_hz, 4000.0, 100_000.0, "Hz");
        v.range_each(
            "viscous_friction",
            &self.viscous_friction,
            0.0,
            100.0,
            "N m s/rad",
        );
        v.range_each("coulomb_friction", &self.coulomb_friction, 0.0, 50.0, "N m");
        v.range(
            "coulomb_velocity",
            self.coulomb_velocity,
            1e-4,
            1.0,
            "rad/s",
        );
        v.range_each("armature", &self.armature, 0.0, 10.0, "kg m^2");
        v.range("stop_stiffness", self.stop_stiffness, 0.0, 1e6, "N m/rad");
        v.range("stop_damping", self.stop_damping, 0.0, 1e4, "N m s/rad");
    }
}

/// Penalty contact: normal spring-damper, tangential spring-damper capped by Coulomb.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ContactConfig {
    /// N/m per contact point.
    pub stiffness: f64,
    /// N s/m per contact point.
    pub damping: f64,
    /// N/m; the stick-slip spring that gives true static friction.
    pub tangential_stiffness: f64,
    /// N s/m
    pub tangential_damping: f64,
    pub floor_friction: f64,
    pub wall_friction: f64,
    pub hand_friction: f64,
    pub arm_friction: f64,
    /// Rolling resistance as a lever: a contact resists rolling with up to this
    /// many metres times its normal force, like static friction (a real stick's
    /// end is neither round nor rigid, and a stick leaning on a wall would
    /// otherwise roll its rounded ends sideways and fall), m.
    pub rolling_lever: f64,
    /// Radius of each arm link's capsule (joint origin i to joint origin i+1), m.
    pub link_radius: PerJoint,
    /// The hand's collision capsule, flange frame.
    pub hand_capsule: CapsuleConfig,
}

#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CapsuleConfig {
    pub a: [f64; 3],
    pub b: [f64; 3],
    pub radius: f64,
}

impl Validate for ContactConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("stiffness", self.stiffness, 1e2, 1e6, "N/m");
        v.range("damping", self.damping, 0.0, 1e4, "N s/m");
        v.range(
            "tangential_stiffness",
            self.tangential_stiffness,
            1e2,
            1e6,
            "N/m",
        );
        v.range(
            "tangential_damping",
            self.tangential_damping,
            0.0,
            1e4,
            "N s/m",
        );
        for (name, mu) in [
            ("floor_friction", self.floor_friction),
            ("wall_friction", self.wall_friction),
            ("hand_friction", self.hand_friction),
            ("arm_friction", self.arm_friction),
        ] {
            v.range(name, mu, 0.0, 2.0, "");
        }
        v.range("rolling_lever", self.rolling_lever, 0.0, 0.05, "m");
        v.range_each("link_radius", &self.link_radius, 0.0, 0.3, "m");
        v.range_each("hand_capsule.a", &self.hand_capsule.a, -0.5, 0.5, "m");
        v.range_each("hand_capsule.b", &self.hand_capsule.b, -0.5, 0.5, "m");
        v.range(
            "hand_capsule.radius",
            self.hand_capsule.radius,
            0.005,
            0.2,
            "m",
        );
    }
}

/// The Sunrise side: what it does when it is not applying the client's torque,
/// and how good its external-torque estimate is.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Joint impedance that holds the arm where it was when commanding stopped, N m/rad.
    pub hold_stiffness: PerJoint,
    /// N m s/rad
    pub hold_damping: PerJoint,
    /// 1-σ noise on each reported external torque, N m.
    pub external_torque_noise: PerJoint,
    /// Constant offset on each reported external torque, N m.
    pub external_torque_bias: PerJoint,
    /// 1-σ noise on the measured joint torque, N m.
    pub measured_torque_noise: PerJoint,
}

impl Validate for ControllerConfig {
    fn validate(&self, v: &mut Validator) {
        v.range_each("hold_stiffness", &self.hold_stiffness, 0.0, 1e5, "N m/rad");
        v.range_each("hold_damping", &self.hold_damping, 0.0, 1e3, "N m s/rad");
        v.range_each(
            "external_torque_noise",
            &self.external_torque_noise,
            0.0,
            10.0,
            "N m",
        );
        v.range_each(
            "external_torque_bias",
            &self.external_torque_bias,
            -20.0,
            20.0,
            "N m",
        );
        v.range_each(
            "measured_torque_noise",
            &self.measured_torque_noise,
            0.0,
            10.0,
            "N m",
        );
    }
}

/// The FRI server: periods, how answers are judged, when the session advances.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FriConfig {
    /// ms between monitoring messages; 1 or 2 (`--send-period-ms` overrides).
    pub send_period_ms: u32,
    /// Local address the server sends from and receives on.
    pub bind: String,
    /// In real time, an answer later than this after its monitoring message is late, ms.
    pub late_after_ms: f64,
    /// At `--speed max`, how long to wait for an answer before counting it missed, ms of wall time.
    pub lockstep_wait_ms: f64,
    /// Consecutive silence this long drops quality to POOR and ends commanding, ms.
    pub timeout_ms: f64,
    /// Cycles over which late and missed answers are counted.
    pub quality_window: u32,
    pub excellent_max_late: u32,
    pub good_max_late: u32,
    pub good_max_missed: u32,
    pub fair_max_missed: u32,
    /// At GOOD or better this long: MONITORING_WAIT → MONITORING_READY, ms.
    pub ready_after_ms: f64,
    /// In MONITORING_READY this long: the robot program starts the overlay, COMMANDING_WAIT, ms.
    pub commanding_after_ms: f64,
    /// Valid torque commands for this long in COMMANDING_WAIT: COMMANDING_ACTIVE, ms.
    pub active_after_ms: f64,
}

impl Validate for FriConfig {
    fn validate(&self, v: &mut Validator) {
        if !matches!(self.send_period_ms, 1 | 2) {
            v.error(
                "send_period_ms",
                format!("{} must be 1 or 2 ms", self.send_period_ms),
            );
        }
        if self.bind.parse::<std::net::SocketAddr>().is_err() {
            v.error(
                "bind",
                format!("`{}` is not an address like 127.0.0.1:0", self.bind),
            );
        }
        v.range("late_after_ms", self.late_after_ms, 0.1, 10.0, "ms");
        v.range(
            "lockstep_wait_ms",
            self.lockstep_wait_ms,
            1.0,
            60_000.0,
            "ms",
        );
        v.range("timeout_ms", self.timeout_ms, 1.0, 10_000.0, "ms");
        v.range(
            "quality_window",
            f64::from(self.quality_window),
            10.0,
            10_000.0,
            "cycles",
        );
        let window = f64::from(self.quality_window);
        for (name, n) in [
            ("excellent_max_late", self.excellent_max_late),
            ("good_max_late", self.good_max_late),
            ("good_max_missed", self.good_max_missed),
            ("fair_max_missed", self.fair_max_missed),
        ] {
            v.range(
                name,
                f64::from(n),
                0.0,
                window,
                "cycles (at most quality_window)",
            );
        }
        v.range("ready_after_ms", self.ready_after_ms, 0.0, 10_000.0, "ms");
        v.range(
            "commanding_after_ms",
            self.commanding_after_ms,
            0.0,
            10_000.0,
            "ms",
        );
        v.range("active_after_ms", self.active_after_ms, 0.0, 10_000.0, "ms");
    }
}

/// The SoftHand behind its Sunrise IOs.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HandConfig {
    /// Analog output the client writes: 0 open, 1 closed.
    pub command_io: String,
    /// Analog input reported in readIORequest: closure 0 (open) .. 1 (closed).
    pub state_io: String,
    /// Full open-to-closed travel, s.
    pub close_time: f64,
    /// Closure at which a stick within reach is caught.
    pub grasp_closure: f64,
    /// Closure below which a caught stick is let go.
    pub release_closure: f64,
    /// Where the fingers close, TCP (palm) frame, m.
    pub grasp_point: [f64; 3],
    /// A stick whose axis passes this close to the grasp point is caught, m.
    pub grasp_reach: f64,
}

impl Validate for HandConfig {
    fn validate(&self, v: &mut Validator) {
        for (name, io) in [
            ("command_io", &self.command_io),
            ("state_io", &self.state_io),
        ] {
            if io.is_empty() || io.len() > common::fri::MAX_NAME_LEN {
                v.error(name, "must be a name of 1 to 64 bytes");
            }
        }
        v.range("close_time", self.close_time, 0.01, 10.0, "s");
        v.range("grasp_closure", self.grasp_closure, 0.05, 1.0, "");
        v.range(
            "release_closure",
            self.release_closure,
            0.0,
            self.grasp_closure,
            "(below grasp_closure)",
        );
        v.range_each("grasp_point", &self.grasp_point, -0.3, 0.3, "m");
        v.range("grasp_reach", self.grasp_reach, 0.001, 0.3, "m");
    }
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Object poses per second of robot time in the run log.
    pub log_rate_hz: f64,
}

impl Validate for OutputConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("log_rate_hz", self.log_rate_hz, 0.1, 1000.0, "Hz");
    }
}
