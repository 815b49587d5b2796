//! Simulator frames with ground truth for the end-to-end tests and the benchmark
//! tables: sticks leaning on the wall x = 0.8, rendered by the simulator's depth
//! camera and passed through a PLY file image before perception sees them.

use common::clock::ManualClock;
use common::cloud::{Cloud, read_ply, write_ply};
use common::geometry::Hand;
use common::geometry::Plane;
use common::geometry::Target;
use common::robot::Handedness;
use nalgebra::{Isometry3, Vector3};
use sim::scene::camera::{CameraConfig, Scene, Shape, Smoke};
use sim::scene::truth::{self, Stick};
use station::app::perceive::cloud_of;
use station::perception::{Perception, PerceptionConfig, PerceptionError, Request, perceive};

pub const WALL_X: f64 = 0.8;
pub const GRASP_HEIGHT: f64 = 0.55;

pub fn hand() -> Hand {
    Hand {
        palm_width: 0.085,
        finger_length: 0.10,
        handedness: Handedness::Right,
    }
}

/// A stick of `length` and `radius` at lateral position `y`, its foot `foot_gap`
/// from the wall, leaning on the wall.
pub fn stick(y: f64, radius: f64, length: f64, foot_gap: f64) -> Stick {
    let run = foot_gap - radius;
    let top_z = (length * length - run * run).sqrt() + radius;
    Stick::leaning(WALL_X, WALL_X - foot_gap, y, top_z, radius)
}

/// Lateral positions for `n` sticks spread across the view.
pub fn spread(n: usize) -> Vec<f64> {
    match n {
        1 => vec![0.0],
        2 => vec![-0.12, 0.12],
        3 => vec![-0.2, 0.0, 0.2],
        _ => vec![-0.25, -0.08, 0.08, 0.25],
    }
}

pub struct Frame {
    pub cloud: Cloud,
    pub base_from_camera: Isometry3<f64>,
    pub truth: Vec<Target>,
    pub grasp_height: f64,
}

/// Renders the sticks (plus `extra` shapes, e.g. occluders) on the wall and floor
/// and writes and reads the frame back through PLY.
pub fn render(
    sticks: &[Stick],
    extra: &[Shape],
    smoke: Smoke,
    seed: u64,
    grasp_height: f64,
) -> Frame {
    let mut scene = Scene::debris_on_wall(WALL_X, sticks);
    for s in extra {
        scene.push(*s);
    }
    let truth = truth::target_set(sticks, &Plane::wall(WALL_X), &hand(), grasp_height, 0)
        .expect("every test stick reaches the grasp height")
        .targets;
    render_scene(&scene, smoke, seed, truth, grasp_height)
}

/// Renders any scene with the default camera, through PLY (binary for even seeds).
pub fn render_scene(
    scene: &Scene,
    smoke: Smoke,
    seed: u64,
    truth: Vec<Target>,
    grasp_height: f64,
) -> Frame {
    let camera = CameraConfig::default();
    let frame = sim::scene::camera::render(&camera, scene, &smoke, 0, seed);
    let bytes = write_ply(&Cloud::Organized(frame.to_cloud()), seed % 2 == 0);
    let cloud = read_ply(&bytes).expect("a PLY the workspace wrote reads back");
    Frame {
        cloud,
        base_from_camera: frame.base_from_camera.isometry(),
        truth,
        grasp_height,
    }
}

pub fn run(frame: &Frame) -> Result<Perception, PerceptionError> {
    let config = PerceptionConfig::default();
    let request = Request {
        base_from_camera: frame.base_from_camera,
        hand: hand(),
        grasp_height: frame.grasp_height,
        config: &config,
    };
    perceive(cloud_of(&frame.cloud), &request, &ManualClock::default())
}

/// Grasp position error (m) and axis error (deg) of `found` against the nearest
/// ground-truth target; `None` without any truth.
pub fn error_to_truth(found: &Target, truth: &[Target]) -> Option<(f64, f64)> {
    let pos = Vector3::from(found.grasp.position);
    truth
        .iter()
        .map(|t| {
            let e = (Vector3::from(t.grasp.position) - pos).norm();
            let axis = Vector3::from(t.grasp.x_axis).angle(&Vector3::from(found.grasp.x_axis));
            (e, axis.to_degrees())
        })
        .min_by(|a, b| a.0.total_cmp(&b.0))
}
