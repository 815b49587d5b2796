//! The registry of remotely tunable parameters: each one named by its dotted path
//! in `config/edge.toml`, with its unit, its allowed range and where it lives in
//! [`EdgeConfig`]. The file's validation and a remote set both take their ranges
//! from here, so the two cannot differ.

use std::fmt;

use super::EdgeConfig;
use super::link::{OnLoss, ResumeAfterLoss};

/// One tunable parameter and where it lives in [`EdgeConfig`].
pub struct Param {
    /// Dotted path in `config/edge.toml`.
    pub key: &'static str,
    pub unit: &'static str,
    pub min: f64,
    pub max: f64,
    /// For a choice, its words: the value is the index of one (0 ..= max).
    pub choices: &'static [&'static str],
    get: fn(&EdgeConfig) -> f64,
    set: fn(&mut EdgeConfig, f64),
}

impl Param {
    pub fn value(&self, cfg: &EdgeConfig) -> f64 {
        (self.get)(cfg)
    }

    pub fn set_value(&self, cfg: &mut EdgeConfig, value: f64) {
        (self.set)(cfg, value)
    }

    /// The word of a choice's `value`, `None` for a number.
    pub fn word(&self, value: f64) -> Option<&'static str> {
        if self.choices.is_empty() {
            return None;
        }
        self.choices.get(value as usize).copied()
    }

    /// `value` as it reads in the config file: a number or a choice's word.
    pub fn display(&self, value: f64) -> String {
        self.word(value)
            .map_or_else(|| value.to_string(), str::to_string)
    }

    /// What a set may give this parameter: a finite number, or one of the words.
    pub fn resolve(&self, value: &Value) -> Result<f64, String> {
        match (value, self.choices.is_empty()) {
            (Value::Number(v), true) if v.is_finite() => Ok(*v),
            (Value::Number(_), true) => Err("not a finite number".into()),
            (Value::Word(w), true) => Err(format!("`{w}` is not a number")),
            (Value::Word(w), false) => match self.choices.iter().position(|c| c == w) {
                Some(i) => Ok(i as f64),
                None => Err(format!("`{w}` is not one of {}", self.choices.join("|"))),
            },
            (Value::Number(_), false) => Err(format!("not one of {}", self.choices.join("|"))),
        }
    }
}

/// A value a set gives: a number, or the word of a choice.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Number(f64),
    Word(String),
}

impl fmt::Display for Value {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Value::Number(v) => write!(f, "{v}"),
            Value::Word(w) => write!(f, "{w}"),
        }
    }
}

/// `param!(a.b.c, unit, min, max)`: the key is the field's path.
macro_rules! param {
    ($first:ident $(. $rest:ident)*, $unit:expr, $min:expr, $max:expr) => {
        Param {
            key: concat!(stringify!($first) $(, ".", stringify!($rest))*),
            unit: $unit,
            min: $min,
            max: $max,
            choices: &[],
            get: |c| c.$first $(.$rest)*,
            set: |c, v| c.$first $(.$rest)* = v,
        }
    };
}

/// `choice!(a.b.c, Enum)`: a field of an enum with `WORDS`, `index` and
/// `from_index`.
macro_rules! choice {
    ($first:ident $(. $rest:ident)*, $enum:ty) => {
        Param {
            key: concat!(stringify!($first) $(, ".", stringify!($rest))*),
            unit: "",
            min: 0.0,
            max: (<$enum>::WORDS.len() - 1) as f64,
            choices: <$enum>::WORDS,
            get: |c| c.$first $(.$rest)*.index() as f64,
            set: |c, v| c.$first $(.$rest)* = <$enum>::from_index(v),
        }
    };
}

/// Every remotely tunable parameter; `EdgeConfig`'s validation takes their ranges
/// from here. A new one is one line.
pub const PARAMS: &[Param] = &[
    param!(controller.stiffness_translational, "N/m", 0.0, 5000.0),
    param!(controller.stiffness_rotational, "Nm/rad", 0.0, 500.0),
    param!(controller.damping_ratio, "", 0.0, 2.0),
    param!(controller.nullspace.stiffness, "Nm/rad", 0.0, 200.0),
    param!(controller.nullspace.damping, "Nm s/rad", 0.0, 50.0),
    param!(controller.nullspace.max_error, "rad", 0.01, 3.2),
    param!(selftune.translation.alpha, "N/(m² s)", 0.0, 1e9),
    param!(selftune.translation.beta, "1/(m s)", 0.0, 1e9),
    param!(selftune.translation.k_min, "N/m", 0.0, 5000.0),
    param!(selftune.translation.k_max, "N/m", 0.0, 5000.0),
    param!(selftune.translation.f_max, "N", 0.0, 1000.0),
    param!(selftune.translation.dx_max, "m", 0.0, 1.0),
    param!(selftune.translation.bound_rate, "N/(m s)", 1.0, 1e6),
    param!(selftune.rotation.alpha, "Nm/(rad² s)", 0.0, 1e9),
    param!(selftune.rotation.beta, "1/(rad s)", 0.0, 1e9),
    param!(selftune.rotation.k_min, "Nm/rad", 0.0, 5000.0),
    param!(selftune.rotation.k_max, "Nm/rad", 0.0, 5000.0),
    param!(selftune.rotation.f_max, "Nm", 0.0, 1000.0),
    param!(selftune.rotation.dx_max, "rad", 0.0, 1.0),
    param!(selftune.rotation.bound_rate, "Nm/(rad s)", 1.0, 1e6),
    param!(selftune.filter_hz, "Hz", 0.0, 500.0),
    param!(selftune.deadband_force, "N", 0.0, 50.0),
    param!(selftune.deadband_torque, "Nm", 0.0, 10.0),
    param!(fsm.motion.linear_speed, "m/s", 0.01, 1.0),
    param!(fsm.motion.angular_speed, "rad/s", 0.01, 2.0),
    param!(fsm.motion.min_duration_s, "s", 0.1, 60.0),
    param!(fsm.motion.position_tolerance, "m", 0.001, 0.2),
    param!(fsm.motion.orientation_tolerance, "rad", 0.001, 1.0),
    param!(fsm.motion.resume_tolerance, "m", 0.001, 0.5),
    param!(fsm.homing.settle_timeout_s, "s", 0.0, 120.0),
    param!(fsm.reach.pre_grasp_distance, "m", 0.0, 0.5),
    param!(fsm.reach.settle_timeout_s, "s", 0.0, 120.0),
    param!(fsm.reach.waypoint_tolerance, "m", 0.001, 0.2),
    param!(fsm.reach.max_pitch_deg, "deg", 0.0, 80.0),
    param!(fsm.reach.pitch_step_deg, "deg", 0.5, 45.0),
    param!(fsm.reach.elbow_target_deg, "deg", 10.0, 115.0),
    param!(fsm.adjust.speed, "m/s", 0.001, 0.1),
    param!(fsm.adjust.stiffness, "N/m", 5.0, 5000.0),
    param!(fsm.adjust.approach_stiffness, "N/m", 5.0, 5000.0),
    param!(fsm.adjust.contact_force, "N", 0.1, 50.0),
    param!(fsm.adjust.standoff, "m", 0.0, 0.2),
    param!(fsm.adjust.sigmas, "", 0.0, 10.0),
    param!(fsm.adjust.margin, "m", 0.0, 0.2),
    param!(fsm.adjust.max_travel, "m", 0.01, 0.5),
    param!(fsm.adjust.lateral_step, "m", 0.0, 0.2),
    param!(fsm.adjust.max_lateral, "m", 0.0, 0.5),
    param!(fsm.grasp.closed_threshold, "", 0.05, 1.0),
    param!(fsm.grasp.timeout_s, "s", 0.1, 60.0),
    param!(fsm.pick.lift, "m", 0.0, 0.8),
    param!(fsm.pick.pull_back, "m", 0.0, 0.8),
    param!(fsm.pick.speed, "m/s", 0.005, 1.0),
    param!(fsm.pick.settle_s, "s", 0.0, 60.0),
    param!(fsm.pick.confirm_lift, "m", 0.0, 0.8),
    param!(fsm.pick.payload_min_force, "N", 0.1, 200.0),
    param!(fsm.pick.lost_force, "N", 0.0, 200.0),
    param!(fsm.pick.lost_time_s, "s", 0.0, 10.0),
    param!(fsm.hold.duration_s, "s", 0.0, 600.0),
    param!(fsm.place_down.tilt, "rad", 0.0, 1.6),
    param!(fsm.place_down.lean_from_wall, "", 0.0, 10.0),
    param!(fsm.place_down.clear_of_base, "m", 0.0, 2.0),
    param!(fsm.place_down.lower_speed, "m/s", 0.005, 0.5),
    param!(fsm.place_down.max_lower, "m", 0.0, 1.5),
    param!(fsm.place_down.contact_force, "N", 0.1, 100.0),
    param!(fsm.place_down.contact_share, "", 0.0, 1.0),
    param!(fsm.place_down.relieve_share, "", 0.0, 1.0),
    param!(fsm.place_down.settle_s, "s", 0.0, 60.0),
    param!(fsm.ungrasp.open_threshold, "", 0.0, 0.95),
    param!(fsm.ungrasp.timeout_s, "s", 0.1, 60.0),
    param!(fsm.ungrasp.retreat, "m", 0.0, 0.5),
    param!(fsm.ungrasp.give_speed, "m/s", 0.0, 0.25),
    param!(fsm.ungrasp.give_angular_speed, "rad/s", 0.0, 2.0),
    param!(fsm.ungrasp.give_reach, "m", 0.0, 0.2),
    param!(fsm.ungrasp.give_angle, "rad", 0.0, 1.0),
    param!(targets.max_age_s, "s", 0.0, 3600.0),
    param!(targets.max_future_s, "s", 0.0, 10.0),
    param!(targets.min_confidence, "", 0.0, 1.0),
    param!(link.target_valid_s, "s", 1.0, 3600.0),
    param!(link.heartbeat.degraded_after_s, "s", 0.01, 60.0),
    param!(link.heartbeat.lost_after_s, "s", 0.02, 600.0),
    param!(link.heartbeat.degraded_loss, "", 0.0, 1.0),
    param!(link.heartbeat.window_s, "s", 0.1, 60.0),
    choice!(link.policy.approach, OnLoss),
    choice!(link.policy.grasped, OnLoss),
    choice!(link.policy.resume, ResumeAfterLoss),
];

/// The registry entry for `key`.
pub fn find(key: &str) -> Option<&'static Param> {
    PARAMS.iter().find(|p| p.key == key)
}

/// Copies every tunable parameter of `from` into `to`, nothing else. Allocation
/// free, for the RT thread.
pub fn copy_tunable(from: &EdgeConfig, to: &mut EdgeConfig) {
    for p in PARAMS {
        p.set_value(to, p.value(from));
    }
}

/// The tunable parameters that differ between `old` and `new`: (key, old, new).
pub fn diff(old: &EdgeConfig, new: &EdgeConfig) -> Vec<(&'static str, f64, f64)> {
    PARAMS
        .iter()
        .map(|p| (p.key, p.value(old), p.value(new)))
        .filter(|(_, a, b)| a.to_bits() != b.to_bits())
        .collect()
}
