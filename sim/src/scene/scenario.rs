//! Scenario files (`config/scenarios/*.toml`): the debris, the arm's start pose and
//! the scripted events, plus a seeded generator of random ones. Evaluating the
//! events at a time is pure, so tests and the run loop share it.

use std::collections::HashSet;
use std::path::Path;

use common::config::{self, ConfigError, Validate, Validator};
use nalgebra::Vector3;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Robot time at which the run ends, s.
    pub duration: f64,
    /// Seed of every random draw (sensor noise, push profile) unless `--seed` is given.
    pub seed: u64,
    /// Arm pose at t = 0, degrees A1..A7.
    pub initial_joint_position_deg: [f64; 7],
    #[serde(default)]
    pub world: WorldSpec,
    #[serde(default, rename = "stick")]
    pub sticks: Vec<StickSpec>,
    #[serde(default, rename = "push")]
    pub pushes: Vec<PushEvent>,
    #[serde(default, rename = "mass_change")]
    pub mass_changes: Vec<MassChange>,
    /// Smoke density keyframes, linear in between, held after the last.
    #[serde(default)]
    pub smoke: Vec<SmokeKey>,
    #[serde(default, rename = "link_event")]
    pub link_events: Vec<LinkEvent>,
    /// How far the camera's true mount is from the calibrated one its frames
    /// report: perception then sees the scene through a bad extrinsic calibration.
    #[serde(default)]
    pub camera_error: CameraError,
}

/// An extrinsic calibration error: the camera's true optical frame is the
/// calibrated one moved by this (in the calibrated frame).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraError {
    /// m
    #[serde(default)]
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw, degrees.
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

impl CameraError {
    /// calibrated_from_true.
    pub fn isometry(&self) -> nalgebra::Isometry3<f64> {
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(self.xyz[0], self.xyz[1], self.xyz[2]),
            nalgebra::UnitQuaternion::from_euler_angles(r, p, y),
        )
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorldSpec {
    /// The wall (or door) plane x = wall_x, normal −x toward the robot, m.
    pub wall_x: f64,
    /// Height of the grasp point on each stick (ground truth and the edge's task), m.
    #[serde(default = "default_grasp_height")]
    pub grasp_height: f64,
}

fn default_grasp_height() -> f64 {
    0.55
}

impl Default for WorldSpec {
    fn default() -> Self {
        WorldSpec {
            wall_x: 0.80,
            grasp_height: default_grasp_height(),
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StickShape {
    Capsule,
    Cylinder,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Placement {
    /// Lower end on the floor at `foot`, upper end resting on the wall.
    Leaning,
    /// Upright on the floor at `foot`.
    Standing,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StickSpec {
    pub name: String,
    pub shape: StickShape,
    /// End to end, m.
    pub length: f64,
    /// m
    pub radius: f64,
    /// kg
    pub mass: f64,
    /// Coulomb coefficient of the stick's surface (combined with the other surface's).
    pub friction: f64,
    /// Where the lower end touches the floor, (x, y) m.
    pub foot: [f64; 2],
    pub placement: Placement,
    /// Direction of the lean about the vertical, 0 = straight toward the wall, degrees.
    #[serde(default)]
    pub yaw_deg: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PushProfile {
    /// The amplitudes held for the whole window (ramped in and out).
    Constant,
    /// A person shoving: smooth random-phase sums of sines per axis, seeded.
    Human,
}

/// What a push's `start` and `end` count from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PushClock {
    /// The scenario's start.
    #[default]
    Start,
    /// The first time the hand grasps an object: the push then meets the task
    /// in the same phase however long the station took to start it.
    Grasp,
}

/// A wrench applied at the TCP, base-aligned: someone pushing the arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PushEvent {
    pub start: f64,
    pub end: f64,
    /// What `start` and `end` count from, s.
    #[serde(default)]
    pub after: PushClock,
    /// Peak force per axis, N.
    pub force: [f64; 3],
    /// Peak torque per axis, N m.
    #[serde(default)]
    pub torque: [f64; 3],
    pub profile: PushProfile,
    /// Main frequency of the human profile, Hz.
    #[serde(default = "default_push_frequency")]
    pub frequency_hz: f64,
    /// Ramp in and out, s.
    #[serde(default = "default_push_ramp")]
    pub ramp: f64,
}

fn default_push_frequency() -> f64 {
    0.5
}

fn default_push_ramp() -> f64 {
    0.5
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MassChange {
    pub t: f64,
    /// Name of the stick.
    pub object: String,
    /// kg
    pub mass: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmokeKey {
    pub t: f64,
    /// Extinction coefficient σ of the smoke, 1/m (transmission exp(−2σR)).
    pub density: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LinkEventKind {
    /// Nothing gets through, and the connections stay open (a silent blackhole).
    Outage,
    /// A fraction `value` (0..1) of messages is lost.
    Loss,
    /// Every message is held back `value` ms.
    Delay,
    /// Every connection is closed at `start`; new ones are refused until `end`
    /// (`end = start`: closed, and the peers may reconnect at once).
    Reset,
}

/// A network impairment between edge and station, applied at robot time by
/// `sim --link-relay` (the relay, `outputs::relay`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkEvent {
    pub start: f64,
    pub end: f64,
    pub kind: LinkEventKind,
    #[serde(default)]
    pub value: f64,
}

impl Scenario {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        config::load(path)
    }

    pub fn initial_joint_position(&self) -> common::model::JointVector {
        common::model::JointVector::from_iterator(
            self.initial_joint_position_deg
                .iter()
                .map(|d| d.to_radians()),
        )
    }

    /// Smoke density at robot time `t`, 1/m.
    pub fn smoke_density(&self, t: f64) -> f64 {
        let keys = &self.smoke;
        match keys.iter().position(|k| k.t > t) {
            None => keys.last().map_or(0.0, |k| k.density),
            Some(0) => keys[0].density,
            Some(i) => {
                let (a, b) = (keys[i - 1], keys[i]);
                a.density + (b.density - a.density) * (t - a.t) / (b.t - a.t)
            }
        }
    }

    pub fn to_toml(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }
}

/// Push wrenches as functions of time, with the human profile's random phases drawn once.
#[derive(Debug, Clone)]
pub struct PushSchedule {
    pushes: Vec<(PushEvent, [[(f64, f64, f64); HARMONICS]; 6])>,
    grasped_at: Option<f64>,
}

const HARMONICS: usize = 3;

impl PushSchedule {
    pub fn new(pushes: &[PushEvent], seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7075_7368);
        let pushes = pushes
            .iter()
            .map(|p| {
                let terms = std::array::from_fn(|_| {
                    std::array::from_fn(|h| {
                        // Frequencies spread around the main one so the axes do not move in step.
                        let f = p.frequency_hz * (1.0 + h as f64) * rng.random_range(0.7..1.3);
                        let phase = rng.random_range(0.0..std::f64::consts::TAU);
                        let weight = 1.0 / (1.0 + h as f64);
                        (f, phase, weight)
                    })
                });
                (p.clone(), terms)
            })
            .collect();
        PushSchedule {
            pushes,
            grasped_at: None,
        }
    }

    /// The hand grasped an object at `t`; only the first grasp counts.
    pub fn grasped(&mut self, t: f64) {
        self.grasped_at.get_or_insert(t);
    }

    /// A push's window in scenario time; `None` until its clock has started.
    fn window(&self, p: &PushEvent) -> Option<(f64, f64)> {
        let offset = match p.after {
            PushClock::Start => 0.0,
            PushClock::Grasp => self.grasped_at?,
        };
        Some((p.start + offset, p.end + offset))
    }

    /// Force then torque at the TCP, base-aligned, at robot time `t`.
    pub fn wrench(&self, t: f64) -> [f64; 6] {
        let mut w = [0.0; 6];
        for (p, terms) in &self.pushes {
            let Some((start, end)) = self.window(p) else {
                continue;
            };
            if t < start || t > end {
                continue;
            }
            let envelope = smoothstep(((t - start) / p.ramp).min((end - t) / p.ramp));
            let peak = [
                p.force[0],
                p.force[1],
                p.force[2],
                p.torque[0],
                p.torque[1],
                p.torque[2],
            ];
            for axis in 0..6 {
                let shape = match p.profile {
                    PushProfile::Constant => 1.0,
                    PushProfile::Human => {
                        let norm: f64 = terms[axis].iter().map(|&(_, _, wt)| wt).sum();
                        terms[axis]
                            .iter()
                            .map(|&(f, phase, wt)| {
                                wt * (std::f64::consts::TAU * f * (t - start) + phase).sin()
                            })
                            .sum::<f64>()
                            / norm
                    }
                };
                w[axis] += peak[axis] * envelope * shape;
            }
        }
        w
    }

    /// A push scheduled while the run goes (by whoever supervises it).
    pub fn add(&mut self, push: PushEvent, seed: u64) {
        let mut added = PushSchedule::new(std::slice::from_ref(&push), seed);
        self.pushes.append(&mut added.pushes);
    }

    pub fn is_active(&self, t: f64) -> bool {
        self.pushes
            .iter()
            .filter_map(|(p, _)| self.window(p))
            .any(|(start, end)| t >= start && t <= end)
    }
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

impl Validate for Scenario {
    fn validate(&self, v: &mut Validator) {
        if self.name.is_empty() {
            v.error("name", "must not be empty");
        }
        v.range("duration", self.duration, 0.001, 86_400.0, "s");
        v.range_each(
            "initial_joint_position_deg",
            &self.initial_joint_position_deg,
            -175.0,
            175.0,
            "deg",
        );
        v.range("world.wall_x", self.world.wall_x, 0.3, 3.0, "m");
        v.range(
            "world.grasp_height",
            self.world.grasp_height,
            0.05,
            2.0,
            "m",
        );
        let mut names = HashSet::new();
        for (i, s) in self.sticks.iter().enumerate() {
            let field = format!("stick[{i}]");
            if !names.insert(s.name.as_str()) || s.name.is_empty() {
                v.error(
                    &format!("{field}.name"),
                    format!("`{}` must be non-empty and unique", s.name),
                );
            }
            v.nested(&field, s);
            if s.foot[0] + s.radius > self.world.wall_x {
                v.error(
                    &format!("{field}.foot"),
                    "the foot must stand in front of the wall (x < world.wall_x)",
                );
            }
            if s.placement == Placement::Leaning {
                let reach = self.world.wall_x - s.foot[0];
                if reach >= 0.9 * s.length {
                    v.error(
                        &format!("{field}.foot"),
                        format!(
                            "the wall is {reach:.3} m away; a {:.3} m stick cannot lean on it",
                            s.length
                        ),
                    );
                }
            }
        }
        for (i, p) in self.pushes.iter().enumerate() {
            let field = format!("push[{i}]");
            v.range(
                &format!("{field}.start"),
                p.start,
                0.0,
                self.duration,
                "s (within duration)",
            );
            v.range(
                &format!("{field}.end"),
                p.end,
                p.start,
                self.duration.max(p.start),
                "s (after start)",
            );
            v.range_each(&format!("{field}.force"), &p.force, -200.0, 200.0, "N");
            v.range_each(&format!("{field}.torque"), &p.torque, -30.0, 30.0, "N m");
            v.range(
                &format!("{field}.frequency_hz"),
                p.frequency_hz,
                0.01,
                10.0,
                "Hz",
            );
            v.range(&format!("{field}.ramp"), p.ramp, 0.001, 10.0, "s");
        }
        for (i, m) in self.mass_changes.iter().enumerate() {
            let field = format!("mass_change[{i}]");
            v.range(
                &format!("{field}.t"),
                m.t,
                0.0,
                self.duration,
                "s (within duration)",
            );
            v.range(&format!("{field}.mass"), m.mass, 0.01, 10.0, "kg");
            if !names.contains(m.object.as_str()) {
                v.error(
                    &format!("{field}.object"),
                    format!("no stick is called `{}`", m.object),
                );
            }
        }
        for (i, k) in self.smoke.iter().enumerate() {
            let field = format!("smoke[{i}]");
            let after = if i == 0 { 0.0 } else { self.smoke[i - 1].t };
            v.range(
                &format!("{field}.t"),
                k.t,
                after,
                f64::MAX,
                "s (increasing)",
            );
            v.range(&format!("{field}.density"), k.density, 0.0, 20.0, "1/m");
        }
        v.range_each("camera_error.xyz", &self.camera_error.xyz, -0.2, 0.2, "m");
        v.range_each(
            "camera_error.rpy_deg",
            &self.camera_error.rpy_deg,
            -20.0,
            20.0,
            "deg",
        );
        for (i, e) in self.link_events.iter().enumerate() {
            let field = format!("link_event[{i}]");
            v.range(
                &format!("{field}.start"),
                e.start,
                0.0,
                self.duration,
                "s (within duration)",
            );
            v.range(
                &format!("{field}.end"),
                e.end,
                e.start,
                f64::MAX,
                "s (after start)",
            );
            let (max, unit) = match e.kind {
                LinkEventKind::Outage | LinkEventKind::Reset => (f64::MAX, ""),
                LinkEventKind::Loss => (1.0, "(fraction lost)"),
                LinkEventKind::Delay => (60_000.0, "ms"),
            };
            v.range(&format!("{field}.value"), e.value, 0.0, max, unit);
        }
    }
}

impl Validate for StickSpec {
    fn validate(&self, v: &mut Validator) {
        v.range("radius", self.radius, 0.003, 0.1, "m");
        v.range(
            "length",
            self.length,
            4.0 * self.radius.max(0.0),
            3.0,
            "m (at least 4 radii)",
        );
        v.range("mass", self.mass, 0.01, 10.0, "kg");
        v.range("friction", self.friction, 0.0, 2.0, "");
        v.range_each("foot", &self.foot, -2.0, 3.0, "m");
        v.range("yaw_deg", self.yaw_deg, -80.0, 80.0, "deg");
    }
}

/// A random but valid scenario: 1–3 sticks leaning side by side, a push window, smoke.
pub fn generate(seed: u64) -> Scenario {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let count = rng.random_range(1..=3usize);
    let wall_x = rng.random_range(0.75..0.90);
    // Feet spaced along the wall so neighbouring sticks neither touch nor shadow each other badly.
    let spacing = 0.18;
    let first_y = -spacing * (count as f64 - 1.0) / 2.0;
    let sticks = (0..count)
        .map(|i| {
            let radius = rng.random_range(0.012..0.03);
            let length = rng.random_range(0.8..1.3);
            StickSpec {
                name: format!("stick-{i}"),
                shape: if rng.random_bool(0.5) {
                    StickShape::Capsule
                } else {
                    StickShape::Cylinder
                },
                length,
                radius,
                mass: rng.random_range(0.3..2.5),
                friction: rng.random_range(0.45..0.8),
                foot: [
                    wall_x - rng.random_range(0.18..0.30),
                    first_y + spacing * i as f64 + rng.random_range(-0.03..0.03),
                ],
                placement: Placement::Leaning,
                yaw_deg: rng.random_range(-8.0..8.0),
            }
        })
        .collect();
    let push_start = rng.random_range(15.0..30.0);
    let push_length = rng.random_range(3.0..10.0);
    let max_smoke = if rng.random_bool(0.5) {
        rng.random_range(0.0..1.5)
    } else {
        0.0
    };
    Scenario {
        name: format!("random-{seed}"),
        description: format!("Generated from seed {seed}."),
        duration: 60.0,
        seed,
        initial_joint_position_deg: HOME_DEG,
        world: WorldSpec {
            wall_x,
            grasp_height: default_grasp_height(),
        },
        sticks,
        pushes: vec![PushEvent {
            start: push_start,
            end: push_start + push_length,
            after: PushClock::Start,
            force: [
                rng.random_range(5.0..20.0),
                rng.random_range(5.0..20.0),
                rng.random_range(5.0..25.0),
            ],
            torque: [0.0; 3],
            profile: PushProfile::Human,
            frequency_hz: rng.random_range(0.3..0.8),
            ramp: 0.5,
        }],
        mass_changes: Vec::new(),
        camera_error: CameraError::default(),
        smoke: vec![
            SmokeKey {
                t: 0.0,
                density: 0.0,
            },
            SmokeKey {
                t: rng.random_range(5.0..40.0),
                density: max_smoke,
            },
        ],
        link_events: Vec::new(),
    }
}

/// The start pose of the shipped scenarios: hand raised in front of the base, palm toward the wall, clear of the debris.
pub const HOME_DEG: [f64; 7] = [0.0, -25.0, 0.0, -110.0, 0.0, 30.0, 0.0];

/// Unit vector along a stick of the given placement, from the lower end up.
pub fn lean_direction(tilt: f64, yaw_deg: f64) -> Vector3<f64> {
    let yaw = yaw_deg.to_radians();
    Vector3::new(tilt.sin() * yaw.cos(), tilt.sin() * yaw.sin(), tilt.cos())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn minimal() -> Scenario {
        let text = r#"
            name = "t"
            duration = 10.0
            seed = 3
            initial_joint_position_deg = [0, 25, 0, -95, 0, -30, 0]
            [[stick]]
            name = "a"
            shape = "capsule"
            length = 1.0
            radius = 0.02
            mass = 1.0
            friction = 0.5
            foot = [0.55, 0.0]
            placement = "leaning"
            [[push]]
            start = 2.0
            end = 4.0
            force = [10, 0, 0]
            profile = "constant"
            [[smoke]]
            t = 0
            density = 0
            [[smoke]]
            t = 10
            density = 2
        "#;
        config::parse(text, Path::new("t.toml")).unwrap()
    }

    #[test]
    fn smoke_interpolates_and_holds() {
        let s = minimal();
        assert_eq!(s.smoke_density(0.0), 0.0);
        assert!((s.smoke_density(5.0) - 1.0).abs() < 1e-12);
        assert_eq!(s.smoke_density(20.0), 2.0);
    }

    #[test]
    fn constant_push_ramps_in_and_out() {
        let s = minimal();
        let push = PushSchedule::new(&s.pushes, s.seed);
        assert_eq!(push.wrench(1.9)[0], 0.0);
        assert!((push.wrench(3.0)[0] - 10.0).abs() < 1e-12);
        assert!(push.wrench(2.1)[0] > 0.0 && push.wrench(2.1)[0] < 10.0);
        assert_eq!(push.wrench(4.1)[0], 0.0);
    }

    #[test]
    fn human_push_moves_every_axis_and_is_seeded() {
        let p = PushEvent {
            start: 0.0,
            end: 10.0,
            after: PushClock::Start,
            force: [10.0, 10.0, 10.0],
            torque: [0.0; 3],
            profile: PushProfile::Human,
            frequency_hz: 0.5,
            ramp: 0.5,
        };
        let a = PushSchedule::new(std::slice::from_ref(&p), 1);
        let b = PushSchedule::new(std::slice::from_ref(&p), 1);
        for axis in 0..3 {
            let samples: Vec<f64> = (0..100)
                .map(|i| a.wrench(0.5 + i as f64 * 0.09)[axis])
                .collect();
            let max = samples.iter().cloned().fold(f64::MIN, f64::max);
            let min = samples.iter().cloned().fold(f64::MAX, f64::min);
            assert!(max > 2.0 && min < -2.0, "axis {axis}: {min}..{max}");
            assert!(samples.iter().all(|f| f.abs() <= 10.0 + 1e-9));
        }
        assert_eq!(a.wrench(3.3), b.wrench(3.3));
    }

    #[test]
    fn a_push_after_the_grasp_waits_for_it() {
        let p = PushEvent {
            start: 1.0,
            end: 3.0,
            after: PushClock::Grasp,
            force: [10.0, 0.0, 0.0],
            torque: [0.0; 3],
            profile: PushProfile::Constant,
            frequency_hz: 0.5,
            ramp: 0.5,
        };
        let mut push = PushSchedule::new(&[p], 1);
        assert!(
            !push.is_active(2.0) && push.wrench(2.0)[0] == 0.0,
            "no grasp yet"
        );
        push.grasped(10.0);
        push.grasped(15.0);
        assert!(!push.is_active(10.9));
        assert!(push.is_active(12.0) && (push.wrench(12.0)[0] - 10.0).abs() < 1e-12);
        assert!(!push.is_active(13.1), "only the first grasp counts");
    }

    #[test]
    fn unknown_object_in_mass_change_is_named() {
        let mut s = minimal();
        s.mass_changes.push(MassChange {
            t: 1.0,
            object: "nope".into(),
            mass: 1.0,
        });
        let mut v = Validator::new();
        s.validate(&mut v);
        let errors = v.finish();
        assert_eq!(errors[0].field, "mass_change[0].object");
    }

    #[test]
    fn generated_scenarios_are_valid_and_reproducible() {
        for seed in 0..20 {
            let s = generate(seed);
            let text = s.to_toml().unwrap();
            let back: Scenario = config::parse(&text, Path::new("generated.toml"))
                .unwrap_or_else(|e| panic!("seed {seed}: {e}\n{text}"));
            assert_eq!(back, s);
            assert_eq!(generate(seed), s);
        }
    }
}
