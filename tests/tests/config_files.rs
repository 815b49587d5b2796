//! Every file in `config/` is read by the component that owns it: TOML files parse
//! and validate, the URDF loads into the robot model. A file no component claims
//! is an error too, so a sample config cannot rot unnoticed.

use std::path::{Path, PathBuf};

use common::model::RobotModel;
use common::robot::RobotConfig;
use system_tests::workspace;

fn files_under(dir: &Path, out: &mut Vec<PathBuf>) {
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let path = entry.expect("directory entry").path();
        if path.is_dir() {
            files_under(&path, out);
        } else {
            out.push(path);
        }
    }
}

fn check(path: &Path, relative: &str) -> Result<&'static str, String> {
    let fail = |e: &dyn std::fmt::Display| e.to_string();
    match relative {
        "edge.toml" => edge::config::EdgeConfig::load(path)
            .map(|_| "edge")
            .map_err(|e| fail(&e)),
        "sim.toml" => sim::config::SimConfig::load(path)
            .map(|_| "sim")
            .map_err(|e| fail(&e)),
        "station.toml" => station::config::StationConfig::load(path)
            .map(|_| "station")
            .map_err(|e| fail(&e)),
        r if r.starts_with("scenarios/") && r.ends_with(".toml") => {
            sim::scenario::Scenario::load(path)
                .map(|_| "scenario")
                .map_err(|e| fail(&e))
        }
        r if r.starts_with("robot/") && r.ends_with(".toml") => {
            let cfg = RobotConfig::load(path).map_err(|e| fail(&e))?;
            RobotModel::from_config(&cfg).map_err(|e| fail(&e))?;
            Ok("robot")
        }
        r if r.starts_with("robot/") && r.ends_with(".urdf") => {
            // Loaded through the robot configs that name it.
            Ok("urdf")
        }
        other => Err(format!("no component reads config/{other}")),
    }
}

#[test]
fn every_file_in_config_is_valid_for_its_component() {
    let root = workspace().join("config");
    let mut files = Vec::new();
    files_under(&root, &mut files);
    files.sort();
    let mut failures = Vec::new();
    let mut kinds = Vec::new();
    for path in &files {
        let relative = path
            .strip_prefix(&root)
            .expect("under config/")
            .to_string_lossy()
            .replace('\\', "/");
        match check(path, &relative) {
            Ok(kind) => kinds.push(kind),
            Err(e) => failures.push(format!("config/{relative}: {e}")),
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
    for kind in ["edge", "sim", "station", "scenario", "robot", "urdf"] {
        assert!(kinds.contains(&kind), "no {kind} file in config/");
    }
}

#[test]
fn every_robot_config_names_an_existing_urdf() {
    let dir = workspace().join("config/robot");
    let mut found = 0;
    for entry in std::fs::read_dir(&dir).expect("config/robot") {
        let path = entry.expect("entry").path();
        if path.extension().is_some_and(|e| e == "toml") {
            let cfg = RobotConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                cfg.urdf.is_file(),
                "{}: {} missing",
                path.display(),
                cfg.urdf.display()
            );
            found += 1;
        }
    }
    assert!(found > 0);
}
