//! The `station perceive` binary on PLY files: output shapes, exit codes, messages.

// Shared with the other tests; this file uses only the rendering half.
#[allow(dead_code)]
mod support;

use std::process::Command;

use common::cloud::write_ply;
use sim::scene::camera::Smoke;
use support::*;

fn station(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_station"))
        .args(args)
        .env(
            "DEBRIS_CONFIG_DIR",
            concat!(env!("CARGO_MANIFEST_DIR"), "/../config"),
        )
        .output()
        .expect("the station binary runs")
}

fn temp_file(name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let path = std::env::temp_dir().join(format!("station-cli-{}-{name}", std::process::id()));
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn json_output_has_the_specified_shape() {
    let frame = render(
        &[stick(-0.1, 0.02, 1.0, 0.25), stick(0.12, 0.02, 1.0, 0.25)],
        &[],
        Smoke::NONE,
        11,
        GRASP_HEIGHT,
    );
    let path = temp_file("two.ply", &write_ply(&frame.cloud, true));
    let out = station(&["perceive", "--cloud", path.to_str().unwrap(), "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["plane"]["normal"].as_array().unwrap().len(), 3);
    assert!((v["plane"]["offset"].as_f64().unwrap() - WALL_X).abs() < 0.01);
    let targets = v["targets"].as_array().unwrap();
    assert_eq!(targets.len(), 2);
    for key in [
        "grasp",
        "field",
        "length",
        "confidence",
        "uncertainty_m",
        "points",
    ] {
        assert!(targets[0].get(key).is_some(), "{key}");
    }
    // Right (−y) first for the configured right hand.
    assert!(
        targets[0]["grasp"]["position"][1].as_f64() < targets[1]["grasp"]["position"][1].as_f64()
    );
    assert!(v["rejected"].as_array().unwrap().is_empty());
    assert!(v["timing_ms"]["total"].as_f64().unwrap() > 0.0);

    let left = station(&[
        "perceive",
        "--cloud",
        path.to_str().unwrap(),
        "--json",
        "--hand",
        "left",
    ]);
    let v: serde_json::Value = serde_json::from_slice(&left.stdout).unwrap();
    assert!(
        v["targets"][0]["grasp"]["position"][1].as_f64()
            > v["targets"][1]["grasp"]["position"][1].as_f64()
    );
    std::fs::remove_file(path).unwrap();
}

#[test]
fn unreadable_or_absurd_input_fails_with_a_named_problem() {
    let missing = station(&["perceive", "--cloud", "no-such-cloud.ply"]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("no-such-cloud.ply"));

    let garbage = temp_file("garbage.ply", b"this is not a ply file\n");
    let out = station(&["perceive", "--cloud", garbage.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("not a usable PLY"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    std::fs::remove_file(garbage).unwrap();

    let bad_pose = station(&["perceive", "--cloud", "x.ply", "--camera-pose", "1,2,3"]);
    assert!(!bad_pose.status.success());
    assert!(String::from_utf8_lossy(&bad_pose.stderr).contains("expected 7"));

    // A designation is checked before anything connects.
    for (args, needle) in [
        (
            vec!["target", "--near", "0.7,0.1"],
            "2 values; expected x,y,z in metres",
        ),
        (
            vec!["target", "--near", "0.7,a,0.5"],
            "expected x,y,z in metres",
        ),
        (
            vec!["target", "--near", "0.7,0,0.5", "--radius", "0.3"],
            "radius 0.300 m is outside 0.01..0.09 m",
        ),
        (vec!["target"], "station target needs --near x,y,z"),
        (vec!["run", "--radius", "0.05"], "--near"),
    ] {
        let out = station(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} must fail");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
}
