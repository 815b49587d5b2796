//! The demo's scenarios beyond the paper's two (those run in `paper.rs`): heavy
//! smoke and two sticks, each through the real `demo` at `--speed max` (sim,
//! edge and station over FRI and Zenoh on loopback). The station must end done,
//! and the simulator's ground truth must agree: every stick it started with is
//! down on the floor, none still standing at the wall.

use std::process::Command;
use std::time::Duration;

use anyhow::{Context, Result, ensure};
use serde_json::Value;
use system_tests::{Process, RUN_TIMEOUT, binary, config_dir, scratch};

/// A stick whose upper end is below this is down, m (the thickest is 6 cm).
const LYING_BELOW_M: f64 = 0.15;

fn read(path: &std::path::Path) -> Result<Value> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
}

fn sticks_in(scenario: &str) -> Result<usize> {
    let path = config_dir()
        .join("scenarios")
        .join(format!("{scenario}.toml"));
    let text = std::fs::read_to_string(&path)?;
    let table: toml::Table = toml::from_str(&text)?;
    Ok(table
        .get("stick")
        .and_then(toml::Value::as_array)
        .map_or(0, Vec::len))
}

fn run_demo(scenario: &str) -> Result<()> {
    let dir = scratch(&format!("scenario-{scenario}"))?;
    let mut demo = Process::spawn(
        "demo",
        Command::new(binary("demo")?)
            .args(["--speed", "max", "--scenario", scenario, "--out"])
            .arg(&dir)
            .stdout(std::fs::File::create(dir.join("demo.log"))?)
            .stderr(std::fs::File::create(dir.join("demo.err"))?),
    )?;
    let status = demo.wait(RUN_TIMEOUT + Duration::from_secs(120))?;
    let out = dir.join(scenario);
    let station = read(&out.join("station-summary.json"))?;
    ensure!(
        status.success() && station["outcome"] == "done",
        "{scenario}: demo exit {status}, station {station:#}; logs in {}",
        out.display()
    );
    let expected = sticks_in(scenario)?;
    ensure!(
        station["removed"].as_u64() == Some(expected as u64),
        "{scenario}: {} removed of {expected}",
        station["removed"]
    );
    let truth = read(&out.join("sim").join("final.json"))?;
    let objects = truth["objects"].as_array().context("no objects")?;
    ensure!(objects.len() == expected, "{scenario}: {truth:#}");
    for object in objects {
        let top = ["axis_low", "axis_high"]
            .iter()
            .filter_map(|end| object[*end][2].as_f64())
            .fold(f64::NEG_INFINITY, f64::max);
        ensure!(
            top < LYING_BELOW_M,
            "{scenario}: {} still stands, top {top:.2} m",
            object["name"]
        );
    }
    Ok(())
}

#[test]
fn heavy_smoke_ends_with_the_stick_on_the_floor() -> Result<()> {
    run_demo("smoke-heavy")
}

#[test]
fn two_sticks_end_both_on_the_floor() -> Result<()> {
    run_demo("two-debris")
}
