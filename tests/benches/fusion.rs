//! Perception on the edge's fused snapshots against smoke density, for 1, 5 and
//! 15 fused frames: `cargo bench -p system-tests --bench fusion`.
//!
//! The campaign's first worlds (config/eval.toml, seed 7), each with its smoke
//! set to the row's density and its camera calibration exact, so the table
//! shows what smoke alone does. Every frame of a snapshot is rendered from the
//! same world with its own noise and smoke seed, as the camera's frames of a
//! still scene are. A grasp counts as found when it lies within 5 cm of a true
//! one; errors are to the nearest true grasp.

use common::geometry::Hand;
use edge::core::config::EdgeConfig;
use edge::link::camera::CameraLink;
use nalgebra::Vector3;
use sim::config::SimConfig;
use sim::fri::simulation::Simulation;
use sim::scene::scenario::{CameraError, SmokeKey};
use station::app::config::StationConfig;
use station::ops::Perceiver;
use system_tests::config_dir;
use system_tests::eval::world::{Ranges, world};

const WORLDS: u64 = 12;
const DENSITIES: [f64; 6] = [0.0, 0.3, 0.6, 1.0, 1.5, 2.0];
const FRAMES: [u32; 3] = [1, 5, 15];
const FOUND_WITHIN_M: f64 = 0.05;

#[derive(Default)]
struct Row {
    sticks: usize,
    found: usize,
    errors_m: Vec<f64>,
    confidence: Vec<f64>,
    failed_views: usize,
}

fn main() {
    let config = config_dir();
    let sim_cfg = SimConfig::load(&config.join("sim.toml")).expect("sim.toml");
    let station = StationConfig::load(&config.join("station.toml")).expect("station.toml");
    let edge = common::config::load::<EdgeConfig>(&config.join("edge.toml")).expect("edge.toml");
    let camera = CameraLink::new(&edge.link.camera).expect("camera settings");
    let ranges = Ranges::load(&config.join("eval.toml")).expect("eval.toml");
    let robot = sim_cfg.load_robot().expect("robot");
    let hand = Hand::from(&robot.tool);
    println!(
        "Fused snapshots vs smoke: {WORLDS} campaign worlds (seed 7), exact calibration; \
         found = grasp within {:.0} cm of a true one",
        FOUND_WITHIN_M * 100.0
    );
    println!(
        "density_1/m  frames  found/sticks  median_err_mm  p90_err_mm  max_err_mm  mean_conf  views_failed"
    );
    // A world with a stick whose top is below the site's grasp height has no
    // ground-truth grasp at that height (perception lowers it): left out, and said.
    // The camera sees the world as drawn, so the campaign's check that its sticks
    // stay standing once settled does not matter here.
    let worlds: Vec<_> = (0..WORLDS)
        .map(|k| world(&ranges, 7, k, &|_| true))
        .filter(|w| {
            Simulation::new(&sim_cfg, &robot, w.scenario.clone(), w.scenario.seed, 2)
                .and_then(|sim| sim.ground_truth(&robot.tool))
                .is_ok()
        })
        .collect();
    println!(
        "{} of the {WORLDS} worlds have a ground-truth grasp at the site's height",
        worlds.len()
    );
    for density in DENSITIES {
        for frames in FRAMES {
            let mut row = Row::default();
            for w in &worlds {
                let mut scenario = w.scenario.clone();
                scenario.smoke = vec![SmokeKey { t: 0.0, density }];
                scenario.camera_error = CameraError::default();
                let seed = scenario.seed;
                let sim = Simulation::new(&sim_cfg, &robot, scenario, seed, 2).expect("sim");
                let truth = sim.ground_truth(&robot.tool).expect("ground truth");
                let rendered: Vec<_> = (0..u64::from(frames))
                    .map(|i| sim.render_frame(i))
                    .collect();
                let views: Vec<_> = rendered.iter().collect();
                let perceiver = Perceiver {
                    config: station.perception.clone(),
                    camera: station.camera.isometry(),
                    hand,
                    grasp_height: w.grasp_height,
                };
                row.sticks += truth.targets.len();
                let Ok(view) = perceiver.perceive(&camera.fuse(&views).expect("frames")) else {
                    row.failed_views += 1;
                    continue;
                };
                for t in &view.target_set().targets {
                    let e = truth
                        .targets
                        .iter()
                        .map(|g| {
                            (Vector3::from(g.grasp.position) - Vector3::from(t.grasp.position))
                                .norm()
                        })
                        .fold(f64::INFINITY, f64::min);
                    if e < FOUND_WITHIN_M {
                        row.found += 1;
                    }
                    row.errors_m.push(e);
                    row.confidence.push(t.confidence);
                }
            }
            print_row(density, frames, &mut row);
        }
    }
}

fn print_row(density: f64, frames: u32, row: &mut Row) {
    row.errors_m.sort_by(f64::total_cmp);
    let at = |p: f64| {
        if row.errors_m.is_empty() {
            f64::NAN
        } else {
            let i = ((p * row.errors_m.len() as f64).ceil() as usize).clamp(1, row.errors_m.len());
            row.errors_m[i - 1] * 1e3
        }
    };
    let mean_conf = if row.confidence.is_empty() {
        f64::NAN
    } else {
        row.confidence.iter().sum::<f64>() / row.confidence.len() as f64
    };
    println!(
        "{density:>11.1}  {frames:>6}  {:>5}/{:<6}  {:>13.1}  {:>10.1}  {:>10.1}  {mean_conf:>9.2}  {:>12}",
        row.found,
        row.sticks,
        at(0.5),
        at(0.9),
        at(1.0),
        row.failed_views
    );
}
