//! The running system sees what `station perceive` sees: perception on the
//! simulator's full depth frame and on the snapshot the edge makes of the same
//! frame for the link give the same targets.

use common::clock::ManualClock;
use common::geometry::Hand;
use common::geometry::TargetSet;
use edge::core::config::EdgeConfig;
use edge::link::camera::CameraLink;
use nalgebra::Vector3;
use sim::config::SimConfig;
use sim::fri::simulation::Simulation;
use sim::scene::scenario::{Scenario, SmokeKey};
use station::app::config::StationConfig;
use station::ops::Perceiver;
use station::perception::{self, Cloud, Grid, Request};
use system_tests::config_dir;
use system_tests::eval::world::{Ranges, world};

struct Fixture {
    sim: SimConfig,
    station: StationConfig,
    camera: CameraLink,
}

fn fixture() -> Fixture {
    let config = config_dir();
    let edge = common::config::load::<EdgeConfig>(&config.join("edge.toml")).expect("edge.toml");
    Fixture {
        sim: SimConfig::load(&config.join("sim.toml")).expect("sim.toml"),
        station: StationConfig::load(&config.join("station.toml")).expect("station.toml"),
        camera: CameraLink::new(&edge.link.camera).expect("camera settings"),
    }
}

/// Targets of the full frame (organised, camera frame) and of the edge's snapshot.
fn both(f: &Fixture, scenario: Scenario, grasp_height: f64) -> (TargetSet, TargetSet) {
    let robot = f.sim.load_robot().expect("robot");
    let seed = scenario.seed;
    let sim = Simulation::new(&f.sim, &robot, scenario, seed, 2).expect("sim");
    let frame = sim.render_frame(0);
    let hand = Hand::from(&robot.tool);
    let cloud = frame.to_cloud();
    let request = Request {
        base_from_camera: frame.base_from_camera.isometry(),
        hand,
        grasp_height,
        config: &f.station.perception,
    };
    let full = perception::perceive(
        Cloud {
            points: &cloud.points,
            grid: Some(Grid {
                width: cloud.width as usize,
                height: cloud.height as usize,
            }),
        },
        &request,
        &ManualClock::default(),
    )
    .map(|p| p.target_set(frame.stamp_ns))
    .unwrap_or_else(|e| panic!("full frame: {e}"));
    let perceiver = Perceiver {
        config: f.station.perception.clone(),
        camera: f.station.camera.isometry(),
        hand,
        grasp_height,
    };
    let snapshot = perceiver
        .perceive(&f.camera.fuse(&[&frame]).expect("a frame"))
        .unwrap_or_else(|e| panic!("snapshot: {e}"))
        .target_set();
    (full, snapshot)
}

fn same_targets(what: &str, full: &TargetSet, snapshot: &TargetSet) {
    assert_eq!(
        full.targets.len(),
        snapshot.targets.len(),
        "{what}: {} targets in the full frame, {} in the snapshot",
        full.targets.len(),
        snapshot.targets.len()
    );
    for (a, d) in full.targets.iter().zip(nearest(full, snapshot)) {
        assert!(
            d < 0.01,
            "{what}: the full frame's grasp at {:?} has none in the snapshot within 1 cm \
             (nearest {d:.4} m)",
            a.grasp.position,
        );
    }
}

/// For each target of `a`, the distance to the nearest grasp in `b`: targets
/// that tie in confidence may come in either order.
fn nearest(a: &TargetSet, b: &TargetSet) -> Vec<f64> {
    a.targets
        .iter()
        .map(|x| {
            b.targets
                .iter()
                .map(|y| (Vector3::from(x.grasp.position) - Vector3::from(y.grasp.position)).norm())
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

#[test]
fn light_smoke_gives_the_same_targets_on_the_full_frame_and_the_snapshot() {
    let f = fixture();
    let mut scenario =
        Scenario::load(&config_dir().join("scenarios/paper-2kg.toml")).expect("scenario");
    scenario.smoke = vec![SmokeKey {
        t: 0.0,
        density: 0.3,
    }];
    let (full, snapshot) = both(&f, scenario, 0.55);
    assert_eq!(full.targets.len(), 1, "the stick is seen in the full frame");
    same_targets("paper-2kg in 0.3 /m smoke", &full, &snapshot);
}

/// Every stick is found both ways; where the full frame is sure of a grasp
/// (confidence ≥ 0.5) the snapshot puts it within 1 cm. A doubtful one may
/// differ: in thick smoke whether a short stick's top is seen above the site's
/// height decides between two grasps, each of which Adjust then verifies.
#[test]
fn the_campaign_s_worlds_give_the_same_targets_both_ways() {
    let f = fixture();
    let ranges = Ranges::load(&config_dir().join("eval.toml")).expect("eval.toml");
    let mut differ = Vec::new();
    let mut compared = 0;
    for k in 0..12 {
        let w = world(&ranges, 7, k, &|_| true);
        let (full, snapshot) = both(&f, w.scenario.clone(), w.grasp_height);
        let mut matched = full.targets.len() == snapshot.targets.len()
            && full.targets.len() == w.scenario.sticks.len();
        for (t, d) in full.targets.iter().zip(nearest(&full, &snapshot)) {
            eprintln!(
                "trial {k}: confidence {:.2} full, nearest snapshot grasp {:.4} m",
                t.confidence, d
            );
            if t.confidence >= 0.5 {
                compared += 1;
                matched &= d < 0.01;
            }
        }
        if !matched {
            differ.push(k);
        }
    }
    assert!(differ.is_empty(), "trials whose views differ: {differ:?}");
    assert!(compared >= 10, "only {compared} sure grasps compared");
}
