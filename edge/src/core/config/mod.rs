//! `config/edge.toml`: every parameter of the controller, the self-tuning law,
//! the task state machine and the safety layer.
//!
//! The structure is nested by concern so a parameter can be named by its dotted
//! path (`selftune.translation.alpha`) when it is tuned remotely. Units are SI and
//! given on each field.

pub mod fri;
pub mod link;
pub mod registry;

use std::path::Path;

use common::config::{self, ConfigError, Validate, Validator};
use serde::Deserialize;

/// Joint limits of the LBR iiwa 14 (rad, rad/s, Nm); configured values may be
/// tighter, never wider.
pub const IIWA14_POSITION_LIMITS: [f64; 7] = [
    170.0f64.to_radians(),
    120.0f64.to_radians(),
    170.0f64.to_radians(),
    120.0f64.to_radians(),
    170.0f64.to_radians(),
    120.0f64.to_radians(),
    175.0f64.to_radians(),
];
pub const IIWA14_VELOCITY_LIMITS: [f64; 7] = [
    85.0f64.to_radians(),
    85.0f64.to_radians(),
    100.0f64.to_radians(),
    75.0f64.to_radians(),
    130.0f64.to_radians(),
    135.0f64.to_radians(),
    135.0f64.to_radians(),
];
pub const IIWA14_TORQUE_LIMITS: [f64; 7] = [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0];

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeConfig {
    pub controller: ControllerConfig,
    pub selftune: SelfTuneConfig,
    pub fsm: FsmConfig,
    pub safety: SafetyConfig,
    pub targets: TargetPolicy,
    pub link: link::LinkConfig,
    pub fri: fri::FriConfig,
}

impl EdgeConfig {
    pub fn parse(text: &str, file: &Path) -> Result<Self, ConfigError> {
        config::parse(text, file)
    }
}

/// Cartesian impedance (eqs. 3, 8), nullspace task and the state estimate.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ControllerConfig {
    /// Default (and reset) diagonal of K_c, translational axes, N/m.
    pub stiffness_translational: f64,
    /// Default diagonal of K_c, rotational axes, Nm/rad.
    pub stiffness_rotational: f64,
    /// ζ of eq. 8 (D_diag = ζ I).
    pub damping_ratio: f64,
    /// Cut-off of the first-order filter on the finite-difference q̇, Hz.
    pub velocity_filter_hz: f64,
    /// λ of the damped J^{+T} used for F_ext (eq. 10), dimensionless.
    pub fext_pinv_damping: f64,
    /// A gap between two cycles longer than this resets the velocity estimate, s.
    pub max_cycle_gap_s: f64,
    pub nullspace: NullspaceConfig,
}

/// Constant nullspace stiffness toward a preferred posture (the homing posture).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NullspaceConfig {
    /// K_n, Nm/rad, same for every joint.
    pub stiffness: f64,
    /// D_n, Nm s/rad.
    pub damping: f64,
    /// Per-joint saturation of the posture error, rad.
    pub max_error: f64,
}

/// Eqs. 4–7, one law per group of axes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelfTuneConfig {
    pub translation: AxisLaw,
    pub rotation: AxisLaw,
    /// Cut-off of the first-order low-pass on F_ext before the difference of eq. 4,
    /// Hz; 0 turns it off.
    pub filter_hz: f64,
    /// Width of the backlash after the low-pass: changes of F_ext smaller than
    /// this do not reach the difference of eq. 4, N; 0 turns it off.
    pub deadband_force: f64,
    /// Same for the moments, Nm.
    pub deadband_torque: f64,
}

/// Parameters of eqs. 6 and 7 for one group of axes. Units below are for the
/// translational group; the rotational one reads Nm for N and rad for m.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisLaw {
    /// α of eq. 6, N/(m² s): stiffening per metre of error per second.
    pub alpha: f64,
    /// β of eq. 7, 1/(m s): softening per newton of force change per second.
    pub beta: f64,
    /// K_c,min, N/m.
    pub k_min: f64,
    /// K_c,max, N/m.
    pub k_max: f64,
    /// f_max of eq. 6: no stiffening while |F_ext| on the axis reaches it, N.
    pub f_max: f64,
    /// δx_max of eq. 7: no softening while the error on the axis reaches it, m.
    pub dx_max: f64,
    /// Once K_c lies outside [k_min, k_max] (the bounds were retuned), it moves
    /// toward them at most this fast rather than jumping, N/(m s).
    pub bound_rate: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FsmConfig {
    pub motion: MotionConfig,
    pub homing: HomingConfig,
    pub reach: ReachConfig,
    pub adjust: AdjustConfig,
    pub grasp: GraspConfig,
    pub pick: PickConfig,
    pub hold: HoldConfig,
    pub move_away: MoveAwayConfig,
    pub place_down: PlaceDownConfig,
    pub ungrasp: UngraspConfig,
}

/// How long a quintic segment takes: the longest of the three bounds. A quintic
/// peaks at 1.875 times its mean speed.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotionConfig {
    /// Mean translational speed, m/s.
    pub linear_speed: f64,
    /// Mean rotational speed, rad/s.
    pub angular_speed: f64,
    /// Shortest segment, s.
    pub min_duration_s: f64,
    /// A segment has arrived when the TCP is this close to its end, m.
    pub position_tolerance: f64,
    /// Same for the orientation, rad.
    pub orientation_tolerance: f64,
    /// After commanding was lost mid-task, the task resumes only if the TCP is
    /// still this close to X_d, m.
    pub resume_tolerance: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HomingConfig {
    /// Home posture, rad; its TCP pose is the centre of the workspace and it is the
    /// nullspace's preferred posture.
    pub q: [f64; 7],
    /// Give up waiting for arrival this long after the segment ended, s.
    pub settle_timeout_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReachConfig {
    /// Pre-grasp point: this far back from the grasp point against the palm
    /// normal (TCP z at the grasp pose), m.
    pub pre_grasp_distance: f64,
    /// Arrival at the grasp point must happen this long after the segment ended, s.
    pub settle_timeout_s: f64,
    /// Reach's waypoints (pre-grasp, standoff) count as passed within this, m.
    pub waypoint_tolerance: f64,
    /// Orientation of the TCP in the grasp frame (roll, pitch, yaw), rad.
    pub grasp_from_tcp_rpy: [f64; 3],
    /// The palm may pitch down from the grasp frame's orientation by up to this,
    /// in steps of `pitch_step_deg`, to keep the elbow (A4) bent by about
    /// `elbow_target_deg` at the grasp and the pre-grasp point, deg.
    pub max_pitch_deg: f64,
    pub pitch_step_deg: f64,
    pub elbow_target_deg: f64,
}

fn enabled() -> bool {
    true
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdjustConfig {
    /// Off: the hand closes where vision put the target, whatever it touched
    /// (the baseline the force-based correction is measured against).
    #[serde(default = "enabled")]
    pub enabled: bool,
    /// Advance speed, m/s.
    pub speed: f64,
    /// Translational stiffness while searching, N/m: far below the law's lower
    /// bound, so a stick in a precarious pose is touched, not pushed over.
    pub stiffness: f64,
    /// Translational stiffness in Reach, across the advance and between search
    /// offsets, N/m: at the law's 100 N/m the joints' friction leaves the palm
    /// centimetres from where it was sent.
    pub approach_stiffness: f64,
    /// Contact: the external force changed by this much since the move began, N.
    pub contact_force: f64,
    /// Reach stops this far short of where the stick's surface should be, m.
    pub standoff: f64,
    /// An advance goes past the expected surface by sigmas · uncertainty_m +
    /// margin, at most `max_travel` in all, m.
    pub sigmas: f64,
    pub margin: f64,
    pub max_travel: f64,
    /// An advance that touched nothing is tried again this far to either side
    /// (across the stick), then twice as far, out to sigmas · uncertainty_m and at
    /// least one step, never past `max_lateral`, m.
    pub lateral_step: f64,
    pub max_lateral: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspConfig {
    /// The hand counts as closed at this reading (0 open .. 1 closed).
    pub closed_threshold: f64,
    /// s
    pub timeout_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PickConfig {
    /// Lift along base +z, m.
    pub lift: f64,
    /// Pull back from the wall against the palm normal (horizontal part), m.
    pub pull_back: f64,
    /// Mean speed of the Pick segment, m/s: slower than other motions, so the
    /// payload loads the hand quasi-statically and the law sees its weight rather
    /// than the transient of lift-off.
    pub speed: f64,
    /// Extra time in Pick after the segment ends, so K can settle, s.
    pub settle_s: f64,
    /// The grasp is checked once X_d has risen this far, m.
    pub confirm_lift: f64,
    /// Confirmed when F_ext z fell by at least this since Grasp (the weight), N.
    pub payload_min_force: f64,
    /// Lost when the weight reads below this for `lost_time_s`, N.
    pub lost_force: f64,
    /// s
    pub lost_time_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HoldConfig {
    /// The perturbation window after Pick: 10 s in the paper's experiment, 0 in
    /// production, s.
    pub duration_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MoveAwayConfig {
    /// Translation from the Pick end, base frame, m.
    pub offset: [f64; 3],
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlaceDownConfig {
    /// The held stick leans this far from the vertical, its upper end the way
    /// Move Away went and away from the wall, before it is lowered, rad.
    pub tilt: f64,
    /// How much of the lean is away from the wall (0: all toward the side, 1:
    /// as much away from the wall as toward the side; the ratio of the two).
    pub lean_from_wall: f64,
    /// A released stick falls along a line that stays this far from the base's
    /// axis, m, where the arm stands: the lean away from the wall is cut back
    /// until it does (never below a fall along the circle about the base).
    pub clear_of_base: f64,
    /// Lowering speed, m/s.
    pub lower_speed: f64,
    /// Lowest the hand goes looking for the ground, m.
    pub max_lower: f64,
    /// Ground contact: F_ext z rose by this since lowering began, N, and by
    /// `contact_share` of the weight held.
    pub contact_force: f64,
    pub contact_share: f64,
    /// After contact the hand goes on lowering until the ground carries this
    /// share of the weight it held (or for `settle_s` at most).
    pub relieve_share: f64,
    /// Time after contact for the law to soften K before the hand opens, s.
    pub settle_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UngraspConfig {
    /// The hand counts as open at this reading.
    pub open_threshold: f64,
    /// s
    pub timeout_s: f64,
    /// Back off along −z of the TCP after opening, m.
    pub retreat: f64,
    /// While the hand opens after a placement, X_d follows where the stick
    /// pushes the hand at up to this speed, m/s…
    pub give_speed: f64,
    /// …and this turn rate, rad/s…
    pub give_angular_speed: f64,
    /// …never farther than this from where the opening began, m…
    pub give_reach: f64,
    /// …nor turned more than this, rad.
    pub give_angle: f64,
}

/// The last word before the torque leaves, independent of the task. Not remotely
/// tunable: limits change only with this file and a restart.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// |τ_i| clamp, Nm.
    pub torque_limits: [f64; 7],
    /// |dτ_i/dt| clamp, Nm/s.
    pub torque_rate_limit: f64,
    /// Joint position limits used, rad (symmetric).
    pub position_limits: [f64; 7],
    /// Repulsion starts this far from a position limit, rad.
    pub position_margin: f64,
    /// Spring of the repulsion per joint, Nm/rad.
    pub position_stiffness: [f64; 7],
    /// Joint velocity limits used, rad/s; exceeding one trips the hold.
    pub velocity_limits: [f64; 7],
    /// Damping is added above this fraction of the velocity limit.
    pub velocity_soft_fraction: f64,
    /// Per joint, Nm s/rad. Applied once per cycle and held, a joint damping
    /// is stable only below 2 M_ii / period: the wrist's small inertia needs a
    /// small one.
    pub velocity_damping: [f64; 7],
    /// TCP speed that trips the hold, m/s.
    pub cartesian_speed_limit: f64,
    /// |F_ext| (force part) that trips the hold, N.
    pub external_force_limit: f64,
    /// |F_ext| (moment part) that trips the hold, Nm.
    pub external_torque_limit: f64,
    /// Joint spring of the compliant hold toward the posture at the trip, Nm/rad.
    pub hold_stiffness: [f64; 7],
    /// Joint damping of the compliant hold, Nm s/rad (the same bound as
    /// `velocity_damping`).
    pub hold_damping: [f64; 7],
}

/// Which target sets `Cycle::set_targets` accepts.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetPolicy {
    /// Older camera frames are rejected, s.
    pub max_age_s: f64,
    /// Frames stamped further in the future are rejected, s.
    pub max_future_s: f64,
    /// Targets below this confidence are dropped.
    pub min_confidence: f64,
}

impl Validate for EdgeConfig {
    fn validate(&self, v: &mut Validator) {
        // The remotely tunable parameters' ranges live in their registry only, so
        // what a remote set may choose and what the file may say cannot differ.
        for p in registry::PARAMS {
            v.range(p.key, p.value(self), p.min, p.max, p.unit);
        }
        v.nested("controller", &self.controller);
        v.nested("selftune", &self.selftune);
        v.nested("fsm", &self.fsm);
        v.nested("safety", &self.safety);
        v.nested("link", &self.link);
        v.nested("fri", &self.fri);
        let c = &self.controller;
        for (name, law, k) in [
            (
                "translation",
                &self.selftune.translation,
                c.stiffness_translational,
            ),
            ("rotation", &self.selftune.rotation, c.stiffness_rotational),
        ] {
            if !(law.k_min <= k && k <= law.k_max) {
                v.error(
                    &format!("selftune.{name}"),
                    format!(
                        "k_min ({}) <= the default stiffness ({k}) <= k_max ({}) does not hold",
                        law.k_min, law.k_max
                    ),
                );
            }
        }
        for (i, q) in self.fsm.homing.q.iter().enumerate() {
            let lim = self.safety.position_limits[i] - self.safety.position_margin;
            if q.abs() > lim {
                v.error(
                    &format!("fsm.homing.q[{i}]"),
                    format!("{q} rad is outside the safe range ±{lim:.3} rad"),
                );
            }
        }
        let peak = 1.875 * self.fsm.motion.linear_speed;
        if peak >= self.safety.cartesian_speed_limit {
            v.error(
                "fsm.motion.linear_speed",
                format!(
                    "its quintic peak ({peak} m/s) must stay below safety.cartesian_speed_limit"
                ),
            );
        }
    }
}

impl Validate for ControllerConfig {
    fn validate(&self, v: &mut Validator) {
        v.range(
            "velocity_filter_hz",
            self.velocity_filter_hz,
            1.0,
            500.0,
            "Hz",
        );
        v.range("fext_pinv_damping", self.fext_pinv_damping, 0.0, 1.0, "");
        v.range("max_cycle_gap_s", self.max_cycle_gap_s, 0.001, 1.0, "s");
    }
}

impl Validate for SelfTuneConfig {
    fn validate(&self, v: &mut Validator) {
        v.nested("translation", &self.translation);
        v.nested("rotation", &self.rotation);
    }
}

impl Validate for AxisLaw {
    fn validate(&self, v: &mut Validator) {
        if self.k_min > self.k_max {
            v.error(
                "k_min",
                format!("{} exceeds k_max ({})", self.k_min, self.k_max),
            );
        }
    }
}

impl Validate for FsmConfig {
    fn validate(&self, v: &mut Validator) {
        v.range_each(
            "reach.grasp_from_tcp_rpy",
            &self.reach.grasp_from_tcp_rpy,
            -std::f64::consts::TAU,
            std::f64::consts::TAU,
            "rad",
        );
        let p = &self.pick;
        if p.confirm_lift > p.lift {
            v.error("pick.confirm_lift", "exceeds pick.lift");
        }
        if p.lost_force >= p.payload_min_force {
            v.error("pick.lost_force", "must be below pick.payload_min_force");
        }
        v.range_each("move_away.offset", &self.move_away.offset, -1.0, 1.0, "m");
        if self.ungrasp.open_threshold >= self.grasp.closed_threshold {
            v.error(
                "ungrasp.open_threshold",
                "must be below grasp.closed_threshold",
            );
        }
    }
}

impl Validate for SafetyConfig {
    fn validate(&self, v: &mut Validator) {
        for i in 0..7 {
            v.range(
                &format!("torque_limits[{i}]"),
                self.torque_limits[i],
                0.0,
                IIWA14_TORQUE_LIMITS[i],
                "Nm",
            );
            v.range(
                &format!("position_limits[{i}]"),
                self.position_limits[i],
                0.0,
                IIWA14_POSITION_LIMITS[i] + 1e-9,
                "rad",
            );
            v.range(
                &format!("velocity_limits[{i}]"),
                self.velocity_limits[i],
                0.0,
                IIWA14_VELOCITY_LIMITS[i] + 1e-9,
                "rad/s",
            );
        }
        v.range(
            "torque_rate_limit",
            self.torque_rate_limit,
            1.0,
            1e6,
            "Nm/s",
        );
        v.range("position_margin", self.position_margin, 0.0, 0.5, "rad");
        v.range_each(
            "position_stiffness",
            &self.position_stiffness,
            0.0,
            1000.0,
            "Nm/rad",
        );
        v.range(
            "velocity_soft_fraction",
            self.velocity_soft_fraction,
            0.1,
            1.0,
            "",
        );
        v.range_each(
            "velocity_damping",
            &self.velocity_damping,
            0.0,
            100.0,
            "Nm s/rad",
        );
        v.range(
            "cartesian_speed_limit",
            self.cartesian_speed_limit,
            0.01,
            3.0,
            "m/s",
        );
        v.range(
            "external_force_limit",
            self.external_force_limit,
            1.0,
            1000.0,
            "N",
        );
        v.range(
            "external_torque_limit",
            self.external_torque_limit,
            0.1,
            300.0,
            "Nm",
        );
        v.range_each("hold_stiffness", &self.hold_stiffness, 0.0, 500.0, "Nm/rad");
        v.range_each("hold_damping", &self.hold_damping, 0.0, 100.0, "Nm s/rad");
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    pub const SAMPLE: &str = include_str!("../../../../config/edge.toml");

    pub fn sample() -> EdgeConfig {
        EdgeConfig::parse(SAMPLE, Path::new("config/edge.toml")).expect("config/edge.toml")
    }

    /// The shipped robot's model.
    pub fn model() -> common::model::RobotModel {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/robot/iiwa14-softhand.toml");
        let robot = common::robot::RobotConfig::load(&path).expect("robot config");
        common::model::RobotModel::from_config(&robot).expect("model")
    }

    #[test]
    fn shipped_config_parses_with_the_paper_defaults() {
        let cfg = sample();
        assert_eq!(cfg.controller.stiffness_translational, 100.0);
        assert_eq!(cfg.controller.stiffness_rotational, 20.0);
        assert_eq!(cfg.selftune.translation.k_min, 100.0);
        assert_eq!(cfg.controller.damping_ratio, 0.7);
    }

    #[test]
    fn default_outside_bounds_is_named() {
        let text = SAMPLE.replace("k_min = 100.0", "k_min = 150.0");
        let err = EdgeConfig::parse(&text, Path::new("edge.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("edge.toml") && msg.contains("selftune.translation"),
            "{msg}"
        );
    }

    #[test]
    fn torque_limit_above_the_iiwa_is_rejected() {
        let text = SAMPLE.replace(
            "torque_limits = [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]",
            "torque_limits = [320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 400.0]",
        );
        let err = EdgeConfig::parse(&text, Path::new("edge.toml")).unwrap_err();
        assert_eq!(err.field_errors()[0].field, "safety.torque_limits[6]");
    }

    #[test]
    fn the_robots_configuration_is_the_simulators_but_for_fri_and_the_hold() {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/edge-iiwa.toml");
        let mut robot: EdgeConfig = config::load(&path).expect("config/edge-iiwa.toml");
        let sim = sample();
        assert_eq!(robot.fri.port, 30200);
        assert_eq!(robot.fri.send_period_ms, 2);
        assert_eq!(robot.fri.quality.start_at, fri::QualityLevel::Excellent);
        assert!(
            robot
                .fri
                .controller
                .ip()
                .is_some_and(|ip| !ip.is_loopback())
        );
        robot.fri = sim.fri.clone();
        robot.fsm.hold = sim.fsm.hold.clone();
        assert_eq!(
            robot, sim,
            "a change to config/edge.toml that edge-iiwa.toml lacks"
        );
    }

    #[test]
    fn fri_settings_out_of_range_are_named() {
        let text = SAMPLE.replace("send_period_ms = 2 ", "send_period_ms = 3 ");
        let err = EdgeConfig::parse(&text, Path::new("edge.toml")).unwrap_err();
        assert_eq!(err.field_errors()[0].field, "fri.send_period_ms");
        let text = SAMPLE.replace("command_at = \"good\"", "command_at = \"excellent\"");
        let err = EdgeConfig::parse(&text, Path::new("edge.toml")).unwrap_err();
        assert_eq!(err.field_errors()[0].field, "fri.quality.start_at");
        let text = SAMPLE.replace("command_at = \"good\"", "command_at = \"fair\"");
        let msg = EdgeConfig::parse(&text, Path::new("edge.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("fair") && msg.contains("excellent"), "{msg}");
        let text = SAMPLE.replace("controller = \"127.0.0.1\"", "controller = \"koni\"");
        let msg = EdgeConfig::parse(&text, Path::new("edge.toml"))
            .unwrap_err()
            .to_string();
        assert!(msg.contains("koni"), "{msg}");
    }

    #[test]
    fn unknown_field_is_rejected() {
        let text = SAMPLE.replace("[selftune]", "[selftune]\ngain = 3");
        assert!(EdgeConfig::parse(&text, Path::new("edge.toml")).is_err());
    }
}
