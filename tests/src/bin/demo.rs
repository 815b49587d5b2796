//! The debris-removal demo: the paper's two experiments end to end with the real
//! binaries. For each one the simulator plays the KUKA controller, hand and
//! camera; the station finds the stick in the simulator's first depth frame; the
//! edge runs the whole task against the simulator over FRI on UDP loopback with
//! the station's targets. Prints a summary table and leaves every log behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde_json::Value;
use system_tests::{
    Process, RUN_TIMEOUT, binary, config_dir, free_udp_port, wait_for_file, workspace,
};

const EXAMPLES: &str = "\
Examples:
  demo                      # both paper experiments in real time (about two minutes)
  demo --speed max          # as fast as the CPU allows
  demo --scenario paper-2kg --out out/2kg";

/// Runs the paper's debris-removal experiments: sim, station perception and edge.
#[derive(Debug, Parser)]
#[command(name = "demo", after_help = EXAMPLES)]
struct Args {
    /// `realtime` paces the simulator by the wall clock; `max` runs lockstep.
    #[arg(long, default_value = "realtime", value_parser = ["realtime", "max"])]
    speed: String,
    /// Scenario names in config/scenarios/ (repeatable).
    #[arg(long = "scenario", default_values_t = ["paper-2kg".to_string(), "paper-0.7kg".to_string()])]
    scenarios: Vec<String>,
    /// Output folder; default out/demo-<unix time>.
    #[arg(long)]
    out: Option<PathBuf>,
}

struct Experiment {
    name: String,
    summary: Value,
    perception_error_mm: Option<f64>,
    outcome_ok: bool,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let out = match &args.out {
        Some(dir) => dir.clone(),
        None => {
            let now = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.as_secs());
            workspace().join("out").join(format!("demo-{now}"))
        }
    };
    eprintln!("demo: building sim, edge and station");
    let bins = Binaries {
        sim: binary("sim")?,
        edge: binary("edge")?,
        station: binary("station")?,
    };
    let mut experiments = Vec::new();
    for name in &args.scenarios {
        let dir = out.join(name);
        std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
        eprintln!("demo: {name} ({} speed) -> {}", args.speed, dir.display());
        experiments.push(run_experiment(&bins, name, &args.speed, &dir)?);
    }
    print_table(&experiments);
    println!(
        "\nLogs, summaries and the first depth frame of each run are in {}",
        out.display()
    );
    println!(
        "(Zenoh between edge and station and the live station view are not in this demo yet: the station's targets reach the edge as a file.)"
    );
    if experiments.iter().all(|e| e.outcome_ok) {
        Ok(())
    } else {
        bail!("not every experiment ended done")
    }
}

struct Binaries {
    sim: PathBuf,
    edge: PathBuf,
    station: PathBuf,
}

fn run_experiment(bins: &Binaries, name: &str, speed: &str, dir: &Path) -> Result<Experiment> {
    let port = free_udp_port()?;
    let sim_out = dir.join("sim");
    let ground_truth = dir.join("ground-truth.json");
    let sim_log = std::fs::File::create(dir.join("sim.log"))?;
    let mut sim = Process::spawn(
        "sim",
        Command::new(&bins.sim)
            .arg("--config")
            .arg(config_dir().join("sim.toml"))
            .arg("--scenario")
            .arg(config_dir().join("scenarios").join(format!("{name}.toml")))
            .args(["--speed", speed, "--fri-client"])
            .arg(format!("127.0.0.1:{port}"))
            .arg("--ground-truth-targets")
            .arg(&ground_truth)
            .arg("--out")
            .arg(&sim_out)
            .stdout(sim_log),
    )?;

    // Perception on the simulator's first frame, as the station would on a live one.
    let meta_path = sim_out.join("depth-first.json");
    wait_for_file(&meta_path, Duration::from_secs(60))?;
    let meta: Value = serde_json::from_str(&std::fs::read_to_string(&meta_path)?)?;
    let pose: Vec<String> = meta["base_from_camera"]
        .as_array()
        .context("depth-first.json has no base_from_camera")?
        .iter()
        .map(|v| v.as_f64().unwrap_or(f64::NAN).to_string())
        .collect();
    let stamp = meta["stamp_ns"].as_u64().unwrap_or(0);
    let targets = dir.join("targets.json");
    let perception = Command::new(&bins.station)
        .arg("perceive")
        .arg("--config")
        .arg(config_dir().join("station.toml"))
        .arg("--cloud")
        .arg(sim_out.join("depth-first.ply"))
        .arg(format!("--camera-pose={}", pose.join(",")))
        .arg("--targets-out")
        .arg(&targets)
        .arg("--frame-stamp-ns")
        .arg(stamp.to_string())
        .arg("--json")
        .output()
        .context("running station perceive")?;
    std::fs::write(dir.join("perception.json"), &perception.stdout)?;
    if !perception.status.success() {
        bail!(
            "station perceive failed on {name}: {}",
            String::from_utf8_lossy(&perception.stderr)
        );
    }
    let perception_error_mm = grasp_error_mm(&targets, &ground_truth);

    let summary_path = dir.join("summary.json");
    let edge_log = std::fs::File::create(dir.join("edge.log"))?;
    let mut edge = Process::spawn(
        "edge",
        Command::new(&bins.edge)
            .arg("--config")
            .arg(config_dir().join("edge.toml"))
            .arg("--robot")
            .arg(config_dir().join("robot/iiwa14-softhand.toml"))
            .arg("--targets")
            .arg(&targets)
            .arg("--once")
            .arg("--no-link")
            .arg("--fri-port")
            .arg(port.to_string())
            .arg("--summary-json")
            .arg(&summary_path)
            .arg("--record")
            .arg(dir.join("edge.mcap"))
            .arg("--timeout")
            .arg(RUN_TIMEOUT.as_secs().to_string())
            .stdout(edge_log)
            .stderr(Stdio::null()),
    )?;
    let status = edge.wait(RUN_TIMEOUT + Duration::from_secs(30))?;
    // The task is over; the simulator would otherwise run to its scenario's end.
    sim.interrupt();
    let _ = sim.wait(Duration::from_secs(10));
    let summary: Value = serde_json::from_str(
        &std::fs::read_to_string(&summary_path)
            .with_context(|| format!("reading {}", summary_path.display()))?,
    )?;
    let outcome_ok = status.success() && summary["outcome"] == "done";
    Ok(Experiment {
        name: name.to_string(),
        summary,
        perception_error_mm,
        outcome_ok,
    })
}

/// Distance between the first perceived grasp point and the first true one.
fn grasp_error_mm(perceived: &Path, truth: &Path) -> Option<f64> {
    let read = |p: &Path| -> Option<[f64; 3]> {
        let v: Value = serde_json::from_str(&std::fs::read_to_string(p).ok()?).ok()?;
        let pos = v["targets"][0]["grasp"]["position"].as_array()?;
        Some([pos[0].as_f64()?, pos[1].as_f64()?, pos[2].as_f64()?])
    };
    let (a, b) = (read(perceived)?, read(truth)?);
    let d2: f64 = a.iter().zip(&b).map(|(x, y)| (x - y) * (x - y)).sum();
    Some(d2.sqrt() * 1000.0)
}

fn print_table(experiments: &[Experiment]) {
    let num = |v: &Value, digits: usize| -> String {
        v.as_f64()
            .map_or("-".to_string(), |x| format!("{x:.digits$}"))
    };
    println!();
    println!(
        "{:<12} {:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9} {:>7} {:>6} {:>9}",
        "experiment",
        "outcome",
        "Kz max",
        "dK Hold",
        "Kz end PD",
        "peak F PD",
        "track Pick",
        "vision",
        "late",
        "missed",
        "step p99.9"
    );
    println!(
        "{:<12} {:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9} {:>7} {:>6} {:>9}",
        "", "", "N/m", "N/m", "N/m", "N", "mm", "mm", "", "", "us"
    );
    for e in experiments {
        let s = &e.summary;
        let tracking_mm = s["tracking_error_pick_max"].as_f64().map(|m| m * 1000.0);
        println!(
            "{:<12} {:<12} {:>10} {:>10} {:>10} {:>10} {:>10} {:>9} {:>7} {:>6} {:>9}",
            e.name,
            s["outcome"].as_str().unwrap_or("?"),
            num(&s["kz_max_pick"], 0),
            num(&s["k_change_hold"], 1),
            num(&s["kz_end_place"], 0),
            num(&s["peak_force_place"], 1),
            tracking_mm.map_or("-".to_string(), |x| format!("{x:.1}")),
            e.perception_error_mm
                .map_or("-".to_string(), |x| format!("{x:.1}")),
            num(&s["counters"]["late_answers"], 0),
            num(&s["counters"]["missed_cycles"], 0),
            num(&s["step_time_us"]["p999"], 1),
        );
    }
    println!("\nTime per phase (s):");
    for e in experiments {
        let phases: Vec<String> = e.summary["states"]
            .as_array()
            .map(|states| {
                states
                    .iter()
                    .filter(|st| st["name"] != "Idle")
                    .map(|st| {
                        let d = st["t_end"].as_f64().unwrap_or(0.0)
                            - st["t_start"].as_f64().unwrap_or(0.0);
                        format!("{} {d:.1}", st["name"].as_str().unwrap_or("?"))
                    })
                    .collect()
            })
            .unwrap_or_default();
        println!("  {:<12} {}", e.name, phases.join(", "));
    }
}
