//! The debris-removal demo: the paper's two experiments end to end with the real
//! binaries as separate processes. For each one the simulator plays the KUKA
//! controller, hand and camera; the edge runs the task against it over FRI on UDP
//! loopback and serves the station over Zenoh on TCP loopback; the station takes
//! a reduced camera frame from the edge, perceives the stick, sends the targets,
//! starts the task and records what it hears. Prints a summary table per
//! experiment and leaves logs, summaries and figures behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde_json::Value;
use system_tests::{
    Process, RUN_TIMEOUT, binary, config_dir, free_tcp_port, free_udp_port,
    period_tolerant_sim_config_in, workspace,
};

const EXAMPLES: &str = "\
Examples:
  demo                      # both paper experiments in real time (about two minutes)
  demo --speed max          # as fast as the CPU allows
  demo --scenario paper-2kg --out out/2kg";

/// Runs the paper's debris-removal experiments: sim, edge and station over FRI and Zenoh.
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
    /// The edge's run summary.
    summary: Value,
    /// The station's: link and camera figures.
    station: Value,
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
        "\nFlight logs (edge.mcap), station recordings (station.mcap, opens in Foxglove), summaries and figures are in {}",
        out.display()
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

/// At `--speed max` robot time runs tens of times faster than the wall clock,
/// so the seconds the station takes to perceive age its targets by minutes of
/// robot time: the freshness limits are widened for that run only (an overlay,
/// as `station params set` would leave).
const MAX_SPEED_OVERLAY: &str =
    "version = 0\n[targets]\nmax_age_s = 600.0\n[link]\ntarget_valid_s = 600.0\n";
/// The simulation runs until the demo stops it after the task, not to the
/// scenario's end: the task starts whenever the station is ready, and a loaded
/// machine may not keep the simulator at real time.
const SIM_DURATION_S: &str = "900";

fn run_experiment(bins: &Binaries, name: &str, speed: &str, dir: &Path) -> Result<Experiment> {
    let fri_port = free_udp_port()?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    let robot_id = format!("demo-{}", name.replace('.', "_"));
    let params = dir.join("params.toml");
    let _ = std::fs::remove_file(&params);
    if speed == "max" {
        std::fs::write(&params, MAX_SPEED_OVERLAY)?;
    }
    let summary_path = dir.join("summary.json");
    // The edge serves every task the station starts; the station ends the run
    // once the scene is clear (or it gives up), and the demo then stops the edge.
    let mut edge = Process::spawn(
        "edge",
        Command::new(&bins.edge)
            .arg("--config")
            .arg(config_dir().join("edge.toml"))
            .args(["--robot-id", &robot_id, "--listen", &endpoint])
            .arg("--fri-port")
            .arg(fri_port.to_string())
            .arg("--params-file")
            .arg(&params)
            .arg("--summary-json")
            .arg(&summary_path)
            .arg("--record")
            .arg(dir.join("edge.mcap"))
            .arg("--timeout")
            .arg(RUN_TIMEOUT.as_secs().to_string())
            .stdout(std::fs::File::create(dir.join("edge.log"))?)
            .stderr(Stdio::null()),
    )?;
    // Real time on a machine without a real-time kernel, with the camera, its
    // reduction and perception on the same two cores: the FRI quality window
    // tolerates the stalls that would end commanding under the strict defaults.
    let sim_config = match speed {
        "max" => config_dir().join("sim.toml"),
        _ => period_tolerant_sim_config_in(dir)?,
    };
    let mut sim_cmd = Command::new(&bins.sim);
    sim_cmd
        .arg("--config")
        .arg(&sim_config)
        .arg("--scenario")
        .arg(config_dir().join("scenarios").join(format!("{name}.toml")))
        .args(["--speed", speed, "--fri-client"])
        .arg(format!("127.0.0.1:{fri_port}"))
        .args(["--robot-id", &robot_id, "--connect", &endpoint])
        .arg("--ground-truth-targets")
        .arg(dir.join("ground-truth.json"))
        .arg("--out")
        .arg(dir.join("sim"))
        .stdout(std::fs::File::create(dir.join("sim.log"))?);
    sim_cmd.args(["--duration", SIM_DURATION_S]);
    let mut sim = Process::spawn("sim", &mut sim_cmd)?;
    let station_summary = dir.join("station-summary.json");
    let mut station = Process::spawn(
        "station",
        Command::new(&bins.station)
            .arg("run")
            .arg("--config")
            .arg(config_dir().join("station.toml"))
            .args(["--robot-id", &robot_id, "--connect", &endpoint])
            .args(["--auto-start", "--once", "--record"])
            .arg(dir.join("station.mcap"))
            .arg("--summary-json")
            .arg(&station_summary)
            .arg("--timeout-s")
            .arg(RUN_TIMEOUT.as_secs().to_string())
            .stdout(std::fs::File::create(dir.join("station.log"))?),
    )?;
    let station_status = station.wait(RUN_TIMEOUT + Duration::from_secs(30));
    edge.interrupt();
    let status = edge.wait(Duration::from_secs(30))?;
    // The tasks are over; the simulator would otherwise run to its scenario's end.
    sim.interrupt();
    let _ = sim.wait(Duration::from_secs(10));
    let plot = Command::new(&bins.station)
        .arg("plot")
        .arg(dir.join("edge.mcap"))
        .arg("--out")
        .arg(dir.join("figures"))
        .output()
        .context("running station plot")?;
    if !plot.status.success() {
        eprintln!(
            "demo: station plot failed: {}",
            String::from_utf8_lossy(&plot.stderr)
        );
    }
    let read = |path: &Path| -> Result<Value> {
        Ok(serde_json::from_str(
            &std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?,
        )?)
    };
    let summary = read(&summary_path)?;
    let station = read(&station_summary).unwrap_or(Value::Null);
    let outcome_ok = status.success()
        && station_status.is_ok_and(|s| s.success())
        && station["outcome"] == "done";
    Ok(Experiment {
        name: name.to_string(),
        summary,
        station,
        outcome_ok,
    })
}

fn print_table(experiments: &[Experiment]) {
    let num = |v: &Value, digits: usize| -> String {
        v.as_f64()
            .map_or("-".to_string(), |x| format!("{x:.digits$}"))
    };
    let row = |cells: [&str; 11]| {
        println!(
            "{:<14} {:<16} {:>8} {:>8} {:>9} {:>9} {:>9} {:>10} {:>6} {:>6} {:>10}",
            cells[0],
            cells[1],
            cells[2],
            cells[3],
            cells[4],
            cells[5],
            cells[6],
            cells[7],
            cells[8],
            cells[9],
            cells[10]
        )
    };
    println!();
    row([
        "experiment",
        "outcome",
        "Kz max",
        "dK Hold",
        "Kz end PD",
        "peak F PD",
        "contact F",
        "track Pick",
        "late",
        "missed",
        "step p99.9",
    ]);
    row(["", "", "N/m", "N/m", "N/m", "N", "N", "mm", "", "", "us"]);
    for e in experiments {
        let s = &e.summary;
        let station = e.station["outcome"].as_str().unwrap_or("unfinished");
        let removed = num(&e.station["removed"], 0);
        let removed = format!("{station} ({removed} removed)");
        let (late, missed, step) = (
            num(&s["counters"]["late_answers"], 0),
            num(&s["counters"]["missed_cycles"], 0),
            num(&s["step_time_us"]["p999"], 1),
        );
        row([
            &e.name, &removed, "", "", "", "", "", "", &late, &missed, &step,
        ]);
        for (i, t) in s["tasks"].as_array().into_iter().flatten().enumerate() {
            let tracking_mm = t["tracking_error_pick_max"].as_f64().map(|m| m * 1000.0);
            let outcome = match (t["outcome"].as_str(), t["failed_in"].as_str()) {
                (Some(o), Some(state)) => format!("{o} in {state}"),
                (Some(o), None) => o.to_owned(),
                (None, _) => "unfinished".to_owned(),
            };
            row([
                &format!("  task {}", i + 1),
                &outcome,
                &num(&t["kz_max_pick"], 0),
                &num(&t["k_change_hold"], 1),
                &num(&t["kz_end_place"], 0),
                &num(&t["peak_force_place"], 1),
                &num(&t["contact_force_place"], 1),
                &tracking_mm.map_or("-".to_string(), |x| format!("{x:.1}")),
                "",
                "",
                "",
            ]);
        }
    }
    println!("\nTime per phase (s):");
    for e in experiments {
        for (i, t) in tasks(&e.summary) {
            let phases: Vec<String> = t["phase_s"]
                .as_object()
                .map(|m| {
                    m.iter()
                        .map(|(k, v)| format!("{k} {:.1}", v.as_f64().unwrap_or(0.0)))
                        .collect()
                })
                .unwrap_or_default();
            println!("  {:<12} task {}: {}", e.name, i + 1, phases.join(", "));
        }
    }
    let margin =
        common::config::load::<edge::core::config::EdgeConfig>(&config_dir().join("edge.toml"))
            .map(|c| format!("{:.1}", c.safety.position_margin.to_degrees()))
            .unwrap_or_else(|e| format!("unknown ({e})"));
    println!(
        "\nLeast distance of each joint to its position limit over the task (deg; the safety layer's margin is {margin}):"
    );
    for e in experiments {
        for (i, t) in tasks(&e.summary) {
            let joints: Vec<String> = t["joint_clearance"]
                .as_array()
                .into_iter()
                .flatten()
                .enumerate()
                .map(|(j, c)| {
                    format!(
                        "A{} {:.0}",
                        j + 1,
                        c.as_f64().unwrap_or(f64::NAN).to_degrees()
                    )
                })
                .collect();
            println!("  {:<12} task {}: {}", e.name, i + 1, joints.join(", "));
        }
    }
    println!("\nLink and camera (station side):");
    for e in experiments {
        let l = &e.station["link"];
        let c = &e.station["camera"];
        println!(
            "  {:<12} rtt p50 {} ms, p99 {} ms; {} states, {} events ({} recovered, {} lost), {} LOST periods, longest silence {} s; camera {} clouds, {} bytes each, {}x smaller than the raw frame",
            e.name,
            num(&l["rtt_p50_ms"], 1),
            num(&l["rtt_p99_ms"], 1),
            num(&l["state_messages"], 0),
            num(&l["events_received"], 0),
            num(&l["events_recovered"], 0),
            num(&l["events_lost"], 0),
            l["lost_periods"].as_array().map_or(0, Vec::len),
            num(&l["max_silence_s"], 2),
            num(&c["frames"], 0),
            num(&c["bytes_per_frame"], 0),
            num(&c["ratio_to_raw"], 0),
        );
    }
}

/// The per-task summaries of one edge summary, numbered from 0.
fn tasks(summary: &serde_json::Value) -> impl Iterator<Item = (usize, &serde_json::Value)> {
    summary["tasks"]
        .as_array()
        .into_iter()
        .flatten()
        .enumerate()
}
