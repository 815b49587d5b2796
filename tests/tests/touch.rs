//! Force finds what vision misplaces (paper Sec. II-D): the paper's 2 kg stick
//! seen through a camera calibration off by 1, 2 and 3 cm along each base axis
//! and turned 2° about each, through smoke up to 1.5 /m, and, in smoke no view
//! sees through, where the operator points roughly. Each runs the whole task
//! in lockstep (simulator, FRI codec, edge, link service, station sequencer)
//! and must end done, the touch search changing F_ext by less than
//! [`ADJUST_FORCE_N`] and the stick moving less than 1 cm before the hand
//! closes on it (ground truth).

use std::sync::OnceLock;

use sim::scene::scenario::{CameraError, Scenario, SmokeKey};
use system_tests::config_dir;
use system_tests::eval::trial::{self, Controller, Setup};
use system_tests::eval::world::{Pointed, World};

/// Largest change of F_ext allowed in Adjust, N: the search stops at a 1 N
/// change of the low-passed force; the rest is the unfiltered estimate's noise
/// and the moves between search offsets.
const ADJUST_FORCE_N: f64 = 5.0;
const STICK_MOVED_M: f64 = 0.01;

fn setup() -> &'static Setup {
    static SETUP: OnceLock<Setup> = OnceLock::new();
    SETUP.get_or_init(|| Setup::load(&config_dir()).expect("the configuration loads"))
}

fn paper_world(trial: u64) -> World {
    let scenario =
        Scenario::load(&config_dir().join("scenarios/paper-2kg.toml")).expect("paper-2kg scenario");
    World {
        trial,
        grasp_height: scenario.world.grasp_height,
        scenario,
        push: None,
        link: None,
        calibration: [0.0, 0.0],
        smoke: 0.0,
        time_limit_s: 240.0,
        pointed: None,
        redrawn: 0,
    }
}

fn calibrated(trial: u64, error: CameraError) -> World {
    let mut w = paper_world(trial);
    let shift = error.xyz.iter().map(|v| v * v).sum::<f64>().sqrt();
    let turn = error.rpy_deg.iter().map(|v| v * v).sum::<f64>().sqrt();
    w.calibration = [shift, turn];
    w.scenario.camera_error = error;
    w
}

fn smoky(trial: u64, density: f64) -> World {
    let mut w = paper_world(trial);
    w.smoke = density;
    w.scenario.smoke = vec![SmokeKey { t: 0.0, density }];
    w
}

/// Runs each world and reports every one that fails, with what went wrong.
fn all_grasp(what: &str, worlds: Vec<World>) {
    let mut failed = Vec::new();
    for w in worlds {
        let r = trial::run(setup(), &w, Controller::SelfTune, None).expect("the trial runs");
        let adjust_force = r
            .tasks
            .iter()
            .filter_map(|t| t.adjust_force)
            .fold(0.0, f64::max);
        let moved = r
            .stick_moved_before_grasp_m
            .iter()
            .copied()
            .fold(0.0, f64::max);
        eprintln!(
            "{what} {:?} smoke {:.1}: {} in {:.0} s, Adjust ΔF max {adjust_force:.2} N, \
             stick moved {:.1} mm before the grasp, vision error {:?}",
            w.scenario.camera_error,
            w.smoke,
            r.cause,
            r.robot_time_s,
            moved * 1e3,
            r.vision_error_m
        );
        let grasped = !r.stick_moved_before_grasp_m.is_empty();
        if !(r.success && grasped && adjust_force < ADJUST_FORCE_N && moved < STICK_MOVED_M) {
            failed.push(format!(
                "{:?} smoke {}: {} (failed in {:?}), Adjust ΔF {adjust_force:.2} N, \
                 stick moved {:.1} mm; log: {:?}",
                w.scenario.camera_error,
                w.smoke,
                r.cause,
                r.failed_in,
                moved * 1e3,
                r.log
            ));
        }
    }
    assert!(failed.is_empty(), "{what}:\n{}", failed.join("\n"));
}

fn shifts(axis: usize) -> Vec<World> {
    [0.01, 0.02, 0.03]
        .iter()
        .enumerate()
        .map(|(i, d)| {
            let mut xyz = [0.0; 3];
            xyz[axis] = *d;
            calibrated(
                10 * axis as u64 + i as u64,
                CameraError {
                    xyz,
                    rpy_deg: [0.0; 3],
                },
            )
        })
        .collect()
}

#[test]
fn a_calibration_off_along_x_ends_in_a_grasp() {
    all_grasp("shift along x", shifts(0));
}

#[test]
fn a_calibration_off_along_y_ends_in_a_grasp() {
    all_grasp("shift along y", shifts(1));
}

#[test]
fn a_calibration_off_along_z_ends_in_a_grasp() {
    all_grasp("shift along z", shifts(2));
}

#[test]
fn a_calibration_turned_two_degrees_about_each_axis_ends_in_a_grasp() {
    let worlds = (0..3)
        .map(|axis| {
            let mut rpy_deg = [0.0; 3];
            rpy_deg[axis] = 2.0;
            calibrated(
                30 + axis as u64,
                CameraError {
                    xyz: [0.0; 3],
                    rpy_deg,
                },
            )
        })
        .collect();
    all_grasp("turn", worlds);
}

#[test]
fn smoke_up_to_one_and_a_half_per_metre_ends_in_a_grasp() {
    let worlds = [0.5, 1.0, 1.5]
        .iter()
        .enumerate()
        .map(|(i, d)| smoky(40 + i as u64, *d))
        .collect();
    all_grasp("smoke", worlds);
}

/// Smoke no fused view sees through: the operator points 4 cm off the stick
/// with a 6 cm radius, and the touch search finds it.
#[test]
fn where_no_view_sees_the_stick_the_operator_points_and_touch_finds_it() {
    let mut w = smoky(50, 4.0);
    let truth = sim::fri::simulation::Simulation::new(
        &setup().sim,
        &setup().robot,
        w.scenario.clone(),
        w.scenario.seed,
        setup().sim.fri.send_period_ms,
    )
    .expect("sim")
    .ground_truth(&setup().robot.tool)
    .expect("ground truth");
    let g = truth.targets[0].grasp.position;
    w.pointed = Some(Pointed {
        point: [g[0], g[1] + 0.03, g[2] + 0.027],
        radius_m: 0.06,
    });
    all_grasp("pointed", vec![w]);
}
