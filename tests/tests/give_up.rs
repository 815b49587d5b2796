//! A station that gives up says so everywhere the operator looks: on a scene with
//! nothing at the wall, the real `station run` (kept running after the give-up,
//! as an operator's is) reports its sequence to the edge, and `station status`
//! shows it gave up and why, with the edge's event of it; the station's recording
//! holds the report at every change, and its summary the same reason.

use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use common::wire::{self, SequencePhase, SequenceReport};
use serde_json::Value;
use system_tests::{
    Process, binary, config_copy_in, config_dir, free_tcp_port, scratch, zenoh_cell,
};

const EMPTY_SCENE: &str = r#"
name = "empty-wall"
description = "The wall with nothing leaning on it."
duration = 300.0
seed = 1
initial_joint_position_deg = [0.0, -25.0, 0.0, -110.0, 0.0, 30.0, 0.0]

[world]
wall_x = 0.80
grasp_height = 0.55
"#;

/// The station's own file with two quick views before it gives up.
fn quick_station_config(dir: &std::path::Path) -> Result<std::path::PathBuf> {
    config_copy_in(dir, "station.toml", |doc| {
        let sequence = doc
            .get_mut("sequence")
            .and_then(toml::Value::as_table_mut)
            .context("config/station.toml has no [sequence]")?;
        sequence.insert("perceive_attempts".into(), toml::Value::Integer(2));
        sequence.insert("perceive_retry_s".into(), toml::Value::Float(0.2));
        Ok(())
    })
}

fn status_json(robot_id: &str, endpoint: &str) -> Result<Value> {
    let out = Command::new(binary("station")?)
        .arg("status")
        .arg("--config")
        .arg(config_dir().join("station.toml"))
        .args(["--robot-id", robot_id, "--connect", endpoint])
        .args(["--json", "--timeout-s", "10"])
        .output()?;
    ensure!(
        out.status.success(),
        "station status: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(serde_json::from_slice(&out.stdout)?)
}

fn recorded_reports(path: &std::path::Path) -> Result<Vec<SequenceReport>> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    let mut reports = Vec::new();
    for message in mcap::MessageStream::new(&bytes)? {
        let message = message?;
        if message.channel.topic == "/station/sequence" {
            reports.push(wire::decode::<SequenceReport>(&message.data)?);
        }
    }
    Ok(reports)
}

#[test]
fn a_give_up_is_in_station_status_the_recording_and_the_summary() -> Result<()> {
    let dir = scratch("give-up")?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    let robot_id = format!("give-up-{}", std::process::id());
    let scene = dir.join("empty-wall.toml");
    std::fs::write(&scene, EMPTY_SCENE)?;
    let _cell = zenoh_cell(&dir, &robot_id, &endpoint, &scene)?;
    let summary = dir.join("station-summary.json");
    let recording = dir.join("station.mcap");
    let mut station = Process::spawn(
        "station",
        Command::new(binary("station")?)
            .arg("run")
            .arg("--config")
            .arg(quick_station_config(&dir)?)
            .args(["--robot-id", &robot_id, "--connect", &endpoint])
            .arg("--auto-start")
            .arg("--record")
            .arg(&recording)
            .arg("--summary-json")
            .arg(&summary)
            .args(["--timeout-s", "240"])
            .stdout(std::fs::File::create(dir.join("station.log"))?),
    )?;

    let started = Instant::now();
    let deadline = started + Duration::from_secs(180);
    let (sequence, events) = loop {
        // Until the simulator's first FRI cycle the edge publishes no state,
        // and `station status` says so.
        let status = match status_json(&robot_id, &endpoint) {
            Ok(status) => status,
            Err(e) if Instant::now() < deadline => {
                eprintln!("{e:#}");
                continue;
            }
            Err(e) => return Err(e),
        };
        let sequence = &status["sequence"];
        let events: Vec<String> = status["last_events"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(|e| e["text"].as_str().map(str::to_owned))
            .collect();
        if sequence["over"] == true && events.iter().any(|e| e.starts_with("the station gave up")) {
            break (sequence.clone(), events);
        }
        if let Ok(exit) = station.wait(Duration::ZERO) {
            bail!("station run ended ({exit}) before station status saw it give up");
        }
        if Instant::now() >= deadline {
            bail!("no give-up in station status within 180 s: {status:#}");
        }
        std::thread::sleep(Duration::from_millis(500));
    };
    eprintln!(
        "station status after {:.1} s: {sequence:#}\nevents: {events:#?}",
        started.elapsed().as_secs_f64()
    );
    let given_up = format!(
        "the station gave up (no_targets) with 0 removed in 0 task(s): {}",
        sequence["reason"].as_str().unwrap_or_default()
    );
    ensure!(
        events.iter().any(|e| e.starts_with(&given_up)),
        "the edge's events hold the give-up: {events:?}"
    );
    ensure!(sequence["phase"] == "gave up", "{sequence:#}");
    ensure!(sequence["outcome"] == "no_targets", "{sequence:#}");
    let reason = sequence["reason"].as_str().context("no reason")?;
    ensure!(
        reason.starts_with("no targets in the view") && reason.contains("none in 2 views"),
        "the reason names what was seen and tried: {reason}"
    );
    let steps: Vec<&str> = sequence["steps"]
        .as_array()
        .context("no steps")?
        .iter()
        .filter_map(Value::as_str)
        .collect();
    ensure!(
        steps
            .iter()
            .any(|s| s.contains("next view fused from 5 frame(s)")),
        "the steps show the second, fused view: {steps:?}"
    );

    station.interrupt();
    station.wait(Duration::from_secs(30))?;
    eprintln!(
        "station ended after {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let summary: Value = serde_json::from_str(&std::fs::read_to_string(&summary)?)?;
    ensure!(
        summary["outcome"] == "no_targets" && summary["reason"].as_str() == Some(reason),
        "the summary gives the same reason: {summary:#}"
    );
    let reports = recorded_reports(&recording)?;
    eprintln!(
        "recording read after {:.1} s",
        started.elapsed().as_secs_f64()
    );
    let phases: Vec<SequencePhase> = reports.iter().map(SequenceReport::phase).collect();
    ensure!(
        phases.first() == Some(&SequencePhase::Looking)
            && phases.last() == Some(&SequencePhase::GaveUp),
        "recorded phases {phases:?}"
    );
    ensure!(
        reports.last().map(|r| r.reason.as_str()) == Some(reason),
        "the recording holds the give-up: {:?}",
        reports.last()
    );
    ensure!(
        reports.windows(2).all(|w| w[0].stamp_ns <= w[1].stamp_ns),
        "robot time never runs back"
    );
    Ok(())
}
