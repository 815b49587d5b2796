//! What a trial draws: `config/eval.toml` gives every range, and trial k of seed
//! S always gets the same world from (S, k), whatever else runs.

use std::path::Path;

use common::config::{self, ConfigError, Validate, Validator};
use edge::core::events::FsmState;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use sim::scene::scenario::{
    CameraError, Placement, Scenario, SmokeKey, StickShape, StickSpec, WorldSpec,
};

/// `[min, max]`, drawn uniformly.
pub type Range = [f64; 2];

/// `config/eval.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Ranges {
    pub sticks: StickRanges,
    pub wall: WallRanges,
    pub vision: VisionRanges,
    pub push: PushRanges,
    pub link: LinkRanges,
    pub trial: TrialLimits,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct StickRanges {
    /// Sticks per trial, inclusive.
    pub count: [u32; 2],
    pub shapes: Vec<StickShape>,
    pub length_m: Range,
    pub radius_m: Range,
    pub mass_kg: Range,
    pub friction: Range,
    /// Where the lower end stands, base frame.
    pub foot_x_m: Range,
    pub foot_y_m: Range,
    /// Direction of the lean about the vertical, 0 = straight at the wall.
    pub yaw_deg: Range,
    /// Closest two sticks' surfaces may come, m: sticks never overlap.
    pub min_gap_m: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct WallRanges {
    pub x_m: Range,
    /// The site's grasp height, which the station is told.
    pub grasp_height_m: Range,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct VisionRanges {
    /// Extinction coefficient the smoke reaches, 1/m.
    pub smoke_density: Range,
    /// Share of trials whose smoke thickens from clear air; the rest are constant.
    pub thickening_share: f64,
    /// When thickening smoke reaches its density, s of robot time.
    pub thickening_s: Range,
    /// Size of the camera's extrinsic calibration error: a shift of this many
    /// metres and a turn of this many degrees, each in a random direction.
    pub calibration_shift_m: Range,
    pub calibration_turn_deg: Range,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct PushRanges {
    /// Share of trials in which someone pushes the arm during Hold.
    pub share: f64,
    /// Peak force, random direction, N.
    pub force_n: Range,
    pub duration_s: Range,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct LinkRanges {
    /// Share of trials with a link event.
    pub share: f64,
    /// Of those, the share that are outages; the rest lose messages.
    pub outage_share: f64,
    pub outage_s: Range,
    /// Share of messages lost, 0..1.
    pub loss: Range,
    pub loss_s: Range,
    /// The FSM phases an event may start in (the first time the edge enters it).
    pub phases: Vec<String>,
    /// After entering the phase, s.
    pub delay_s: Range,
}

#[derive(Debug, Clone, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct TrialLimits {
    /// Robot time a trial may take per stick, s.
    pub time_limit_per_stick_s: f64,
}

fn range(v: &mut Validator, field: &str, r: Range, min: f64, max: f64, unit: &str) {
    v.range(&format!("{field}[0]"), r[0], min, max, unit);
    v.range(&format!("{field}[1]"), r[1], r[0].max(min), max, unit);
}

impl Validate for Ranges {
    fn validate(&self, v: &mut Validator) {
        let s = &self.sticks;
        v.range("sticks.count[0]", f64::from(s.count[0]), 1.0, 6.0, "sticks");
        v.range(
            "sticks.count[1]",
            f64::from(s.count[1]),
            f64::from(s.count[0]),
            6.0,
            "sticks",
        );
        if s.shapes.is_empty() {
            v.error("sticks.shapes", "needs at least one of capsule, cylinder");
        }
        range(v, "sticks.length_m", s.length_m, 0.2, 3.0, "m");
        range(v, "sticks.radius_m", s.radius_m, 0.003, 0.1, "m");
        range(v, "sticks.mass_kg", s.mass_kg, 0.01, 10.0, "kg");
        range(v, "sticks.friction", s.friction, 0.0, 2.0, "");
        range(v, "sticks.foot_x_m", s.foot_x_m, 0.2, 2.0, "m");
        range(v, "sticks.foot_y_m", s.foot_y_m, -2.0, 2.0, "m");
        range(v, "sticks.yaw_deg", s.yaw_deg, -80.0, 80.0, "deg");
        v.range("sticks.min_gap_m", s.min_gap_m, 0.0, 0.5, "m");
        range(v, "wall.x_m", self.wall.x_m, 0.3, 3.0, "m");
        range(
            v,
            "wall.grasp_height_m",
            self.wall.grasp_height_m,
            0.05,
            2.0,
            "m",
        );
        if self.wall.x_m[0] <= s.foot_x_m[1] + s.radius_m[1] {
            v.error("wall.x_m", "the wall must stand beyond the farthest foot");
        }
        let c = &self.vision;
        range(v, "vision.smoke_density", c.smoke_density, 0.0, 20.0, "1/m");
        v.range("vision.thickening_share", c.thickening_share, 0.0, 1.0, "");
        range(v, "vision.thickening_s", c.thickening_s, 0.0, 600.0, "s");
        range(
            v,
            "vision.calibration_shift_m",
            c.calibration_shift_m,
            0.0,
            0.2,
            "m",
        );
        range(
            v,
            "vision.calibration_turn_deg",
            c.calibration_turn_deg,
            0.0,
            20.0,
            "deg",
        );
        let p = &self.push;
        v.range("push.share", p.share, 0.0, 1.0, "");
        range(v, "push.force_n", p.force_n, 0.0, 200.0, "N");
        range(
            v,
            "push.duration_s",
            p.duration_s,
            0.1,
            9.0,
            "s (Hold lasts 10 s)",
        );
        let l = &self.link;
        v.range("link.share", l.share, 0.0, 1.0, "");
        v.range("link.outage_share", l.outage_share, 0.0, 1.0, "");
        range(v, "link.outage_s", l.outage_s, 0.0, 600.0, "s");
        range(v, "link.loss", l.loss, 0.0, 1.0, "");
        range(v, "link.loss_s", l.loss_s, 0.0, 600.0, "s");
        range(v, "link.delay_s", l.delay_s, 0.0, 60.0, "s");
        if l.phases.is_empty() {
            v.error("link.phases", "needs at least one phase");
        }
        let phases: Vec<&str> = FsmState::ALL
            .into_iter()
            .filter(|s| s.is_task_phase())
            .map(FsmState::name)
            .collect();
        for (i, phase) in l.phases.iter().enumerate() {
            if !phases.contains(&phase.as_str()) {
                v.error(
                    &format!("link.phases[{i}]"),
                    format!("`{phase}` is not one of {}", phases.join(", ")),
                );
            }
        }
        v.range(
            "trial.time_limit_per_stick_s",
            self.trial.time_limit_per_stick_s,
            10.0,
            3600.0,
            "s",
        );
    }
}

impl Ranges {
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        config::load(path)
    }
}

/// A push on the arm during Hold.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Push {
    /// After Hold begins, s.
    pub delay_s: f64,
    pub duration_s: f64,
    /// Peak force, base frame, N.
    pub force_n: [f64; 3],
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LinkImpairment {
    /// Nothing gets through; the sockets stay open.
    Outage,
    /// This share of messages is lost.
    Loss(f64),
}

/// A link event that starts in an FSM phase.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LinkEvent {
    pub phase: String,
    /// After the edge first enters `phase`, s.
    pub delay_s: f64,
    pub duration_s: f64,
    pub impairment: LinkImpairment,
}

/// Everything a trial draws.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct World {
    pub trial: u64,
    /// The simulator's scenario: sticks, wall, smoke, camera error, noise seed.
    pub scenario: Scenario,
    /// The height the station is told to grasp at, m.
    pub grasp_height: f64,
    pub push: Option<Push>,
    pub link: Option<LinkEvent>,
    /// |calibration shift|, m, and turn, deg.
    pub calibration: [f64; 2],
    /// The density the smoke reaches, 1/m.
    pub smoke: f64,
    /// Robot time the trial may take, s.
    pub time_limit_s: f64,
    /// Where the operator points at the first stick; the campaign never does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pointed: Option<Pointed>,
    /// Stick draws thrown away because a stick did not stay leaning.
    #[serde(default)]
    pub redrawn: u32,
}

/// An operator's designation (`station run --near x,y,z --radius R`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pointed {
    /// Base frame, m.
    pub point: [f64; 3],
    pub radius_m: f64,
}

/// The seed of trial `k` of campaign seed `s`: a trial's world never depends on
/// which other trials run.
pub fn trial_seed(seed: u64, trial: u64) -> u64 {
    // SplitMix64 of the pair: neighbouring trials get unrelated streams.
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(trial.wrapping_add(1).wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    // 63 bits: the scenario file keeps it as a TOML (signed) integer.
    (z ^ (z >> 31)) >> 1
}

fn draw(rng: &mut ChaCha8Rng, r: Range) -> f64 {
    if r[1] > r[0] {
        rng.random_range(r[0]..=r[1])
    } else {
        r[0]
    }
}

/// A unit vector in a uniformly random direction.
fn direction(rng: &mut ChaCha8Rng) -> [f64; 3] {
    let z: f64 = rng.random_range(-1.0..=1.0);
    let phi: f64 = rng.random_range(0.0..std::f64::consts::TAU);
    let r = (1.0 - z * z).max(0.0).sqrt();
    [r * phi.cos(), r * phi.sin(), z]
}

/// Axis end points of a leaning stick as the simulator places it (its centre
/// line from the foot up).
fn axis(spec: &StickSpec, wall_x: f64) -> ([f64; 3], [f64; 3]) {
    let stick = sim::physics::stick::Stick::from_spec(spec, wall_x);
    let (a, b) = stick.axis_points();
    ([a.x, a.y, a.z], [b.x, b.y, b.z])
}

fn segment_distance(a0: [f64; 3], a1: [f64; 3], b0: [f64; 3], b1: [f64; 3]) -> f64 {
    use nalgebra::Vector3;
    let (p, q) = (Vector3::from(a0), Vector3::from(b0));
    let (d1, d2) = (Vector3::from(a1) - p, Vector3::from(b1) - q);
    let r = p - q;
    let (a, e, f) = (d1.dot(&d1), d2.dot(&d2), d2.dot(&r));
    let c = d1.dot(&r);
    let b = d1.dot(&d2);
    let denom = a * e - b * b;
    let mut s = if denom > 1e-12 {
        ((b * f - c * e) / denom).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let mut t = (b * s + f) / e;
    if t < 0.0 {
        t = 0.0;
        s = (-c / a).clamp(0.0, 1.0);
    } else if t > 1.0 {
        t = 1.0;
        s = ((b - c) / a).clamp(0.0, 1.0);
    }
    ((p + d1 * s) - (q + d2 * t)).norm()
}

/// Attempts at placing one more stick clear of the others before the trial
/// makes do with fewer.
const PLACEMENT_TRIES: usize = 50;

/// Draws of a trial's sticks before it makes do with ones that do not stand.
const STAND_TRIES: u32 = 20;

/// The sticks of one draw, each clear of those before it.
fn draw_sticks(rng: &mut ChaCha8Rng, s: &StickRanges, wall_x: f64) -> Vec<StickSpec> {
    let count = rng.random_range(s.count[0]..=s.count[1]);
    let mut sticks: Vec<StickSpec> = Vec::new();
    let mut axes = Vec::new();
    for i in 0..count {
        for _ in 0..PLACEMENT_TRIES {
            let shape = s.shapes[rng.random_range(0..s.shapes.len())];
            let spec = StickSpec {
                name: format!("stick-{i}"),
                shape,
                length: draw(rng, s.length_m),
                radius: draw(rng, s.radius_m),
                mass: draw(rng, s.mass_kg),
                friction: draw(rng, s.friction),
                foot: [draw(rng, s.foot_x_m), draw(rng, s.foot_y_m)],
                placement: Placement::Leaning,
                yaw_deg: draw(rng, s.yaw_deg),
            };
            let (a, b) = axis(&spec, wall_x);
            let clear = sticks.iter().zip(&axes).all(|(other, (c, d))| {
                let other: &StickSpec = other;
                segment_distance(a, b, *c, *d) >= spec.radius + other.radius + s.min_gap_m
            });
            if clear {
                sticks.push(spec);
                axes.push((a, b));
                break;
            }
        }
    }
    sticks
}

/// Trial `trial` of campaign `seed`. `stands` tells whether a draw's sticks stay
/// leaning as placed (the simulator settles them): a stick that slides down the
/// wall before the robot moves is not debris to clear, so such a draw is redrawn.
pub fn world(ranges: &Ranges, seed: u64, trial: u64, stands: &dyn Fn(&Scenario) -> bool) -> World {
    let trial_seed = trial_seed(seed, trial);
    let mut rng = ChaCha8Rng::seed_from_u64(trial_seed);
    let wall_x = draw(&mut rng, ranges.wall.x_m);
    let grasp_height = draw(&mut rng, ranges.wall.grasp_height_m);
    let mut sticks = draw_sticks(&mut rng, &ranges.sticks, wall_x);
    let mut redrawn = 0;
    while redrawn < STAND_TRIES && !stands(&standing(trial_seed, wall_x, grasp_height, &sticks)) {
        sticks = draw_sticks(&mut rng, &ranges.sticks, wall_x);
        redrawn += 1;
    }
    let v = &ranges.vision;
    let smoke = draw(&mut rng, v.smoke_density);
    let smoke_keys = if rng.random_bool(v.thickening_share) {
        vec![
            SmokeKey {
                t: 0.0,
                density: 0.0,
            },
            SmokeKey {
                t: draw(&mut rng, v.thickening_s),
                density: smoke,
            },
        ]
    } else {
        vec![SmokeKey {
            t: 0.0,
            density: smoke,
        }]
    };
    let shift = draw(&mut rng, v.calibration_shift_m);
    let turn = draw(&mut rng, v.calibration_turn_deg);
    let (shift_dir, turn_axis) = (direction(&mut rng), direction(&mut rng));
    // A turn about a unit axis as roll/pitch/yaw.
    let rotation = nalgebra::UnitQuaternion::from_axis_angle(
        &nalgebra::Unit::new_normalize(nalgebra::Vector3::from(turn_axis)),
        turn.to_radians(),
    );
    let (r, p, y) = rotation.euler_angles();
    let camera_error = CameraError {
        xyz: shift_dir.map(|c| c * shift),
        rpy_deg: [r.to_degrees(), p.to_degrees(), y.to_degrees()],
    };
    let push = rng.random_bool(ranges.push.share).then(|| {
        let duration_s = draw(&mut rng, ranges.push.duration_s);
        let force = draw(&mut rng, ranges.push.force_n);
        Push {
            // Hold lasts 10 s; the push lies inside it, clear of both ends.
            delay_s: rng.random_range(0.5..=(9.5 - duration_s).max(0.5)),
            duration_s,
            force_n: direction(&mut rng).map(|c| c * force),
        }
    });
    let l = &ranges.link;
    let link = rng.random_bool(l.share).then(|| {
        let phase = l.phases[rng.random_range(0..l.phases.len())].clone();
        let delay_s = draw(&mut rng, l.delay_s);
        if rng.random_bool(l.outage_share) {
            LinkEvent {
                phase,
                delay_s,
                duration_s: draw(&mut rng, l.outage_s),
                impairment: LinkImpairment::Outage,
            }
        } else {
            let loss = draw(&mut rng, l.loss);
            LinkEvent {
                phase,
                delay_s,
                duration_s: draw(&mut rng, l.loss_s),
                impairment: LinkImpairment::Loss(loss),
            }
        }
    });
    let time_limit_s = ranges.trial.time_limit_per_stick_s * sticks.len().max(1) as f64;
    let scenario = Scenario {
        name: format!("eval-{seed}-{trial}"),
        description: format!("Trial {trial} of the evaluation campaign with seed {seed}."),
        duration: time_limit_s + 60.0,
        smoke: smoke_keys,
        camera_error,
        ..standing(trial_seed, wall_x, grasp_height, &sticks)
    };
    World {
        trial,
        scenario,
        grasp_height,
        push,
        link,
        calibration: [shift, turn],
        smoke,
        time_limit_s,
        pointed: None,
        redrawn,
    }
}

/// The sticks alone, in clear air: what the stand check settles.
fn standing(seed: u64, wall_x: f64, grasp_height: f64, sticks: &[StickSpec]) -> Scenario {
    Scenario {
        name: "stand-check".into(),
        description: String::new(),
        duration: 1.0,
        seed,
        initial_joint_position_deg: sim::scene::scenario::HOME_DEG,
        world: WorldSpec {
            wall_x,
            grasp_height,
        },
        sticks: sticks.to_vec(),
        pushes: Vec::new(),
        mass_changes: Vec::new(),
        smoke: Vec::new(),
        link_events: Vec::new(),
        camera_error: CameraError::default(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ranges() -> Ranges {
        Ranges::load(&crate::config_dir().join("eval.toml")).expect("config/eval.toml")
    }

    #[test]
    fn a_trial_gets_the_same_world_from_its_seed_and_index() {
        let r = ranges();
        assert_eq!(world(&r, 7, 3, &|_| true), world(&r, 7, 3, &|_| true));
        assert_ne!(world(&r, 7, 3, &|_| true), world(&r, 7, 4, &|_| true));
        assert_ne!(world(&r, 7, 3, &|_| true), world(&r, 8, 3, &|_| true));
    }

    #[test]
    fn worlds_stay_inside_their_ranges_and_sticks_never_overlap() {
        let r = ranges();
        for k in 0..200 {
            let w = world(&r, 11, k, &|_| true);
            let s = &w.scenario;
            let n = s.sticks.len() as u32;
            assert!(n >= 1 && n <= r.sticks.count[1], "trial {k}: {n} sticks");
            let text = s.to_toml().expect("a scenario serialises");
            let back: Scenario = config::parse(&text, Path::new("scenario.toml"))
                .unwrap_or_else(|e| panic!("trial {k}: the scenario file reads back: {e}"));
            assert_eq!(&back, s, "trial {k}");
            for (i, a) in s.sticks.iter().enumerate() {
                assert!(a.length >= r.sticks.length_m[0] && a.length <= r.sticks.length_m[1]);
                assert!(a.mass >= r.sticks.mass_kg[0] && a.mass <= r.sticks.mass_kg[1]);
                for b in &s.sticks[i + 1..] {
                    let (a0, a1) = axis(a, s.world.wall_x);
                    let (b0, b1) = axis(b, s.world.wall_x);
                    let d = segment_distance(a0, a1, b0, b1);
                    assert!(d >= a.radius + b.radius, "trial {k}: sticks {d} m apart");
                }
            }
            assert!(w.calibration[0] <= r.vision.calibration_shift_m[1] + 1e-12);
            assert!(w.calibration[1] <= r.vision.calibration_turn_deg[1] + 1e-12);
            let e = s.camera_error.isometry();
            assert!((e.translation.vector.norm() - w.calibration[0]).abs() < 1e-9);
            assert!((e.rotation.angle().to_degrees() - w.calibration[1]).abs() < 1e-6);
            if let Some(p) = w.push {
                assert!(p.delay_s + p.duration_s <= 9.5 + 1e-9);
                let f = nalgebra::Vector3::from(p.force_n).norm();
                assert!(f <= r.push.force_n[1] + 1e-9);
            }
        }
    }

    /// Trial 38 of seed 7 first draws a 2.8 kg capsule with friction 0.32 that
    /// slides down the wall sideways before the robot moves.
    #[test]
    fn a_draw_whose_sticks_slide_down_the_wall_is_drawn_again() {
        let r = ranges();
        let setup = crate::eval::trial::Setup::load(&crate::config_dir()).expect("setup");
        let stands = |s: &Scenario| crate::eval::trial::sticks_stand(&setup, s);
        let first = world(&r, 7, 38, &|_| true);
        assert_eq!(first.redrawn, 0);
        assert!(!stands(&first.scenario), "the first draw's sticks stand");
        let checked = world(&r, 7, 38, &stands);
        assert!(checked.redrawn >= 1 && stands(&checked.scenario));
        assert_ne!(checked.scenario.sticks, first.scenario.sticks);
        assert_eq!(checked.scenario.world, first.scenario.world);
    }

    #[test]
    fn segment_distance_is_that_of_the_closest_points() {
        let d = segment_distance([0.0; 3], [1.0, 0.0, 0.0], [0.5, 1.0, -1.0], [0.5, 1.0, 1.0]);
        assert!((d - 1.0).abs() < 1e-12);
        let d = segment_distance([0.0; 3], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]);
        assert!((d - 1.0).abs() < 1e-12);
    }
}
