//! The `sim` binary end to end: a paper scenario at `--speed max` against a
//! codec client, with ground truth and a run log.

use std::process::Command;
use std::time::Duration;

use common::fri::SessionState;
use common::geometry::TargetSet;
use sim::fri::probe::Probe;

fn config_dir() -> std::path::PathBuf {
    std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config")
}

#[test]
fn the_paper_scenario_runs_to_its_end_with_a_trivial_client() {
    let out = std::env::temp_dir().join(format!("sim-cli-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let targets = out.join("targets.json");
    std::fs::create_dir_all(&out).unwrap();
    let mut probe = Probe::bind().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_sim"))
        .arg("--scenario")
        .arg(config_dir().join("scenarios/paper-0.7kg.toml"))
        .arg("--config")
        .arg(config_dir().join("sim.toml"))
        .args(["--speed", "max", "--no-camera", "--fri-client"])
        .arg(probe.local_addr().unwrap().to_string())
        .arg("--ground-truth-targets")
        .arg(&targets)
        .arg("--out")
        .arg(&out)
        .spawn()
        .expect("sim starts");
    let mut active = false;
    let mut last_ns = 0;
    while let Some(m) = probe.serve_one(Duration::from_secs(10)).unwrap() {
        active |= m.session_state() == Some(SessionState::CommandingActive);
        last_ns = m.timestamp_ns().unwrap();
    }
    let status = child.wait().unwrap();
    assert!(status.success());
    assert!(active, "the session reached COMMANDING_ACTIVE");
    assert!(last_ns as f64 * 1e-9 > 59.9, "ran to the scenario's end");

    let set = TargetSet::from_json(&std::fs::read_to_string(&targets).unwrap()).unwrap();
    assert_eq!(set.targets.len(), 1);
    assert!((set.targets[0].grasp.position[2] - 0.55).abs() < 1e-6);

    let final_state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("final.json")).unwrap()).unwrap();
    assert_eq!(final_state["stop"], "finished");
    assert_eq!(final_state["counters"]["bad_datagrams"], 0);
    let log = std::fs::read_to_string(out.join("run.jsonl")).unwrap();
    let lines: Vec<serde_json::Value> = log
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    // The paper's push counts from the grasp, and a client that only answers
    // never grasps: no one pushes an arm that holds nothing.
    assert!(
        !lines
            .iter()
            .any(|l| l["kind"] == "push" && l["event"] == "started")
    );
    assert!(
        lines
            .iter()
            .any(|l| l["kind"] == "session" && l["to"] == "CommandingActive")
    );
    let states = lines.iter().filter(|l| l["kind"] == "state").count();
    assert!(states > 1000, "{states} state lines at 20 Hz over 60 s");
    // Nobody touched the stick: it leans where it started.
    let first = &lines.iter().find(|l| l["kind"] == "state").unwrap()["objects"][0]["position"];
    let last = &final_state["objects"][0]["position"];
    let moved: f64 = (0..3)
        .map(|i| (first[i].as_f64().unwrap() - last[i].as_f64().unwrap()).powi(2))
        .sum::<f64>()
        .sqrt();
    assert!(moved < 2e-3, "stick moved {moved} m");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn generate_writes_a_scenario_that_loads() {
    let file = std::env::temp_dir().join(format!("sim-generated-{}.toml", std::process::id()));
    let status = Command::new(env!("CARGO_BIN_EXE_sim"))
        .args(["generate", "--seed", "11", "--out"])
        .arg(&file)
        .status()
        .unwrap();
    assert!(status.success());
    let s = sim::scene::scenario::Scenario::load(&file).unwrap();
    assert_eq!(s, sim::scene::scenario::generate(11));
    std::fs::remove_file(&file).ok();
}

#[test]
fn help_shows_examples() {
    let out = Command::new(env!("CARGO_BIN_EXE_sim"))
        .arg("--help")
        .output()
        .unwrap();
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("Examples:") && text.contains("--speed max"),
        "{text}"
    );
}
