//! The first steps on a real robot, against the simulator: `edge doctor` on this
//! host, and `edge --dry-run`, which computes and logs every torque on the
//! robot's live data while it commands none.

use std::path::Path;
use std::process::Command;

use common::flight_log as proto;
use edge::runtime::recorder::{self, Topic};
use prost::Message;
use serde_json::Value;
use system_tests::{binary, paper_run_with};

/// The flight log's cycles, in order.
fn cycles(log: &Path) -> Vec<proto::Cycle> {
    let bytes = std::fs::read(log).expect("the flight log");
    recorder::read_messages(&bytes)
        .expect("a readable flight log")
        .messages
        .iter()
        .filter(|m| m.topic == Topic::Cycle)
        .map(|m| proto::Cycle::decode(m.data.as_slice()).expect("a cycle record"))
        .collect()
}

fn max_abs(values: impl IntoIterator<Item = f64>) -> f64 {
    values.into_iter().fold(0.0, |m, v| m.max(v.abs()))
}

/// The FSM states a run passed through, in order.
fn states(summary: &Value) -> Vec<String> {
    summary["states"]
        .as_array()
        .expect("states")
        .iter()
        .filter_map(|s| s["name"].as_str().map(str::to_owned))
        .collect()
}

fn peaks(summary: &Value, which: &str) -> Vec<f64> {
    summary["torques"][which]
        .as_array()
        .expect("seven peaks")
        .iter()
        .filter_map(Value::as_f64)
        .collect()
}

#[test]
fn a_dry_run_leaves_the_arm_still_through_the_whole_task_and_logs_a_normal_runs_torques() {
    let dry = paper_run_with("dry-run", "paper-2kg.toml", None, &["--dry-run"]).expect("a dry run");
    let normal =
        paper_run_with("dry-run-normal", "paper-2kg.toml", None, &[]).expect("a normal run");
    // The whole task, state for state as the normal run went through it.
    assert_eq!(dry.summary["outcome"], "done", "{}", dry.summary["outcome"]);
    assert!(dry.edge_status.success(), "a dry run ending done exits 0");
    assert_eq!(normal.summary["outcome"], "done");
    assert_eq!(states(&dry.summary), states(&normal.summary));
    assert!(
        states(&dry.summary).iter().any(|s| s == "PlaceDown"),
        "{:?}",
        states(&dry.summary)
    );

    assert_eq!(dry.summary["torques"]["scale"], 0.0);
    assert!(
        peaks(&dry.summary, "commanded_max_nm")
            .iter()
            .all(|t| *t == 0.0)
    );
    let computed = max_abs(peaks(&dry.summary, "computed_max_nm"));
    assert!(
        computed > 5.0,
        "the controller computed at most {computed} Nm"
    );

    let dry_cycles = cycles(&dry.log);
    assert!(dry_cycles.len() > 10_000, "{} cycles", dry_cycles.len());
    let q0 = dry_cycles[0].q.clone();
    let travel = max_abs(
        dry_cycles
            .iter()
            .flat_map(|c| c.q.iter().zip(&q0).map(|(q, q0)| q - q0)),
    );
    assert!(
        travel < 1e-3,
        "the arm moved {travel} rad with no torque sent"
    );
    // Logged torques are the controller's own: a replay, rehearsing as the
    // dry run did, computes the same.
    let replay = edge::runtime::replay::replay_file(&dry.log).expect("a replay");
    assert_eq!(replay.max_torque_difference, 0.0);
    assert_eq!(replay.state_mismatches, 0);

    // The normal run from the same start computes the same torques for as long
    // as its arm is where the dry run's is: until the first torque it sent has
    // moved it, a few cycles in.
    let normal_cycles = cycles(&normal.log);
    let commanding = |c: &&proto::Cycle| c.tau_cmd.iter().any(|t| *t != 0.0);
    let pairs: Vec<(&proto::Cycle, &proto::Cycle)> = dry_cycles
        .iter()
        .filter(commanding)
        .zip(normal_cycles.iter().filter(commanding))
        .take(50)
        .collect();
    let same_place = pairs
        .iter()
        .take_while(|(d, n)| d.q == n.q && d.qd == n.qd)
        .collect::<Vec<_>>();
    assert!(
        same_place.len() >= 3,
        "{} cycles in the same place",
        same_place.len()
    );
    for (d, n) in &same_place {
        assert_eq!(d.tau_cmd, n.tau_cmd, "cycle {}", d.cycle);
    }
    let moved = pairs.last().map_or(0.0, |(d, n)| {
        max_abs(d.q.iter().zip(&n.q).map(|(a, b)| a - b))
    });
    assert!(moved > 0.0, "the normal run's arm never moved");
    eprintln!(
        "dry run: {} cycles, arm travel {travel:.2e} rad, computed peaks {:?} Nm; \
         normal run's commanded peaks {:?} Nm; {} cycles identical before the normal arm moved",
        dry_cycles.len(),
        peaks(&dry.summary, "computed_max_nm"),
        peaks(&normal.summary, "commanded_max_nm"),
        same_place.len()
    );
}

#[test]
fn the_doctor_reports_every_check_of_this_host_with_its_figures() {
    let out = Command::new(binary("edge").expect("edge"))
        .args(["doctor", "--json", "--seconds", "1", "--period-ms", "2"])
        .output()
        .expect("edge doctor");
    let report: Value = serde_json::from_slice(&out.stdout).expect("JSON on stdout");
    let checks = report["checks"].as_array().expect("checks");
    let names: Vec<&str> = checks.iter().filter_map(|c| c["check"].as_str()).collect();
    assert_eq!(
        names,
        [
            "real-time kernel",
            "SCHED_FIFO",
            "memory locking",
            "CPU frequency governor",
            "isolated CPUs",
            "NIC to the controller",
            "FRI loop timing",
        ]
    );
    for c in checks {
        let verdict = c["verdict"].as_str().expect("a verdict");
        assert!(["pass", "warn", "fail"].contains(&verdict), "{c}");
        assert!(!c["measured"].as_str().unwrap_or("").is_empty(), "{c}");
        assert_eq!(c["fix"].as_str() == Some(""), verdict == "pass", "{c}");
    }
    let release = std::fs::read_to_string("/proc/sys/kernel/osrelease").expect("osrelease");
    assert!(
        checks[0]["measured"]
            .as_str()
            .unwrap_or("")
            .starts_with(release.trim())
    );
    let timing = &report["timing"];
    assert_eq!(timing["sent"], 500);
    assert_eq!(timing["period_us"], 2000.0);
    assert!(timing["wake_p50_us"].as_f64().is_some_and(|p| p > 0.0));
    let failed = checks.iter().any(|c| c["verdict"] == "fail");
    assert_eq!(
        out.status.success(),
        !failed,
        "the exit code says whether a check failed"
    );
}
