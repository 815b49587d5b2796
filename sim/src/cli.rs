//! The `sim` command line: run a scenario against an FRI client, or generate a
//! random scenario.

use std::io::IsTerminal;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use anyhow::{Context, bail};
use clap::{Parser, Subcommand};
use common::cli::CommonArgs;

use crate::config::SimConfig;
use crate::fri::server::{Server, Speed, Stop};
use crate::fri::simulation::Simulation;
use crate::outputs::netem::emulator::Forward;
use crate::outputs::netem::profile::LinkProfile;
use crate::outputs::output::{
    CameraDriver, FrameFiles, FrameSink, FrameSinks, Outputs, RunLog, Status, final_json,
};
use crate::outputs::publish;
use crate::outputs::relay::{self, RobotClock};
use crate::scene::scenario::{self, Scenario};

const EXAMPLES: &str = "\
Examples:
  # The paper's 2 kg experiment in real time, edge listening on the default port
  sim --scenario config/scenarios/paper-2kg.toml

  # As fast as the client answers, with ground truth and a run log for a test
  sim --scenario config/scenarios/paper-0.7kg.toml --speed max \\
      --fri-client 127.0.0.1:30201 --ground-truth-targets targets.json --out run/

  # Depth frames and ground truth on Zenoh for subscribers that connect to port 7450
  # (by default the simulator connects to the edge on tcp/127.0.0.1:7447)
  sim --scenario config/scenarios/two-debris.toml --listen tcp/127.0.0.1:7450

  # The station reaches the edge through port 7448, cut by the scenario's outages
  sim --scenario config/scenarios/smoke-heavy.toml --link-relay 127.0.0.1:7448=127.0.0.1:7447
  station run --connect tcp/127.0.0.1:7448

  # The same over an LTE link (config/links/lte.toml); over flaky Wi-Fi and UDP, for an
  # edge listening on udp/127.0.0.1:7447
  sim --scenario config/scenarios/smoke-heavy.toml --link-profile lte \\
      --link-relay 127.0.0.1:7448=127.0.0.1:7447
  sim --scenario config/scenarios/paper-2kg.toml --link-profile wifi-flaky \\
      --link-relay udp/127.0.0.1:7448=127.0.0.1:7447

  # The camera's view of a scenario at its start, for station perceive
  sim frame --scenario config/scenarios/smoke-heavy.toml --out frame.ply

  # A random scenario, then run it with a 1 ms send period
  sim generate --seed 7 --out random-7.toml
  sim --scenario random-7.toml --send-period-ms 1";

#[derive(Debug, Parser)]
#[command(
    name = "sim",
    version,
    about = "Simulated KUKA iiwa 14 (Sunrise FRI server in torque overlay), SoftHand, debris and depth camera",
    after_help = EXAMPLES,
    args_conflicts_with_subcommands = true,
    subcommand_negates_reqs = true
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Option<Command>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Render the camera's view of a scenario at its start (sticks as placed, the
    /// arm at its initial pose, the smoke of t = 0) into an organised PLY, the
    /// cloud `station perceive --cloud` reads, without an FRI client.
    Frame {
        /// Scenario file (TOML).
        #[arg(long, value_name = "FILE")]
        scenario: PathBuf,
        /// PLY file to write (camera frame, organised).
        #[arg(long, value_name = "FILE.ply")]
        out: PathBuf,
        /// Seed of the sensor noise (default: the scenario's).
        #[arg(long)]
        seed: Option<u64>,
        /// Which frame of the run: the noise differs from frame to frame.
        #[arg(long, default_value_t = 0)]
        index: u64,
        #[command(flatten)]
        common: CommonArgs,
    },
    /// Write a random but valid scenario (1–3 sticks, a push, smoke) from a seed.
    Generate {
        #[arg(long)]
        seed: u64,
        /// Scenario file to write.
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Scenario file (TOML): debris, start pose, scripted events.
    #[arg(long, value_name = "FILE", required = true)]
    pub scenario: Option<PathBuf>,

    /// Where monitoring messages go: the FRI client's address.
    #[arg(long, value_name = "HOST:PORT", default_value = "127.0.0.1:30200")]
    pub fri_client: SocketAddr,

    /// Milliseconds between monitoring messages (overrides the config).
    #[arg(long, value_name = "MS", value_parser = clap::value_parser!(u32).range(1..=2))]
    pub send_period_ms: Option<u32>,

    /// `realtime` paces cycles by the wall clock; `max` runs lockstep with the client.
    #[arg(long, value_enum, default_value = "realtime")]
    pub speed: Speed,

    /// Seed of every random draw (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,

    /// Run this long in robot time instead of the scenario's duration, s (a
    /// station that takes a while to start the task needs the room).
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,

    /// Write the true grasp frames and interaction fields at start (the `edge --targets` format).
    #[arg(long, value_name = "FILE")]
    pub ground_truth_targets: Option<PathBuf>,

    /// Folder for ground_truth.json, run.jsonl, final.json and camera frame summaries.
    #[arg(long, value_name = "DIR")]
    pub out: Option<PathBuf>,

    /// Relay the station's link through LISTEN to UPSTREAM (the edge's Zenoh
    /// endpoint, HOST:PORT each), TCP unless prefixed `udp/`, through the link
    /// profile and the scenario's link events (outage, loss, delay, reset) at
    /// robot time; the station then connects to LISTEN.
    #[arg(long, value_name = "[udp/]LISTEN=UPSTREAM")]
    pub link_relay: Option<Forward>,

    /// The relay's link profile: a name in config/links (lan, lte, satcom,
    /// wifi-flaky, partition) or a file (default: an ideal link).
    #[arg(long, value_name = "NAME_OR_PATH", requires = "link_relay")]
    pub link_profile: Option<String>,

    /// Do not render camera frames into --out (rendering dominates a `--speed max` run).
    /// Frames on Zenoh are rendered only while someone subscribes, whatever this says.
    #[arg(long)]
    pub no_camera: bool,

    #[command(flatten)]
    pub common: CommonArgs,
}

/// Parses the command line and runs it.
pub fn main() -> anyhow::Result<()> {
    let cli = Cli::parse();
    match cli.command {
        Some(Command::Generate { seed, out }) => generate(seed, &out),
        Some(Command::Frame {
            scenario,
            out,
            seed,
            index,
            common,
        }) => frame(&common, &scenario, &out, seed, index),
        None => run(&cli.run),
    }
}

fn generate(seed: u64, out: &PathBuf) -> anyhow::Result<()> {
    let s = scenario::generate(seed);
    let text = format!(
        "# Generated by `sim generate --seed {seed}`.\n{}",
        s.to_toml().context("serialising the scenario")?
    );
    std::fs::write(out, text).with_context(|| format!("writing {}", out.display()))?;
    println!("wrote {} ({} sticks)", out.display(), s.sticks.len());
    Ok(())
}

fn frame(
    common: &CommonArgs,
    scenario: &std::path::Path,
    out: &std::path::Path,
    seed: Option<u64>,
    index: u64,
) -> anyhow::Result<()> {
    let cfg = SimConfig::load(&common.config_path("sim.toml"))?;
    let robot = cfg.load_robot()?;
    let scenario = Scenario::load(scenario)?;
    let seed = seed.unwrap_or(scenario.seed);
    let sim = Simulation::new(&cfg, &robot, scenario, seed, cfg.fri.send_period_ms)?;
    let frame = sim.render_frame(index);
    let cloud = common::cloud::Cloud::Organized(frame.to_cloud());
    std::fs::write(out, common::cloud::write_ply(&cloud, true))
        .with_context(|| format!("writing {}", out.display()))?;
    let valid = frame.depth_m.iter().filter(|d| d.is_finite()).count();
    println!(
        "wrote {} ({}x{}, {valid} returns, smoke {:.2} /m)",
        out.display(),
        frame.intrinsics.width,
        frame.intrinsics.height,
        sim.scenario().smoke_density(0.0)
    );
    Ok(())
}

pub fn run(args: &RunArgs) -> anyhow::Result<()> {
    let Some(scenario_path) = &args.scenario else {
        bail!("--scenario FILE is required");
    };
    let config_path = args.common.config_path("sim.toml");
    let cfg = SimConfig::load(&config_path)?;
    let robot = cfg.load_robot()?;
    // Links live beside the sim's config; read before anything starts, so a
    // wrong name fails at once.
    let profile = match &args.link_profile {
        Some(name) => {
            let config_dir = config_path.parent().unwrap_or(std::path::Path::new("."));
            LinkProfile::find(name, config_dir)?
        }
        None => LinkProfile::ideal(),
    };
    let mut scenario = Scenario::load(scenario_path)?;
    if let Some(d) = args.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds, not {d}");
        }
        scenario.duration = d;
    }
    let seed = args.seed.unwrap_or(scenario.seed);
    let period = args.send_period_ms.unwrap_or(cfg.fri.send_period_ms);
    let mut sim = Simulation::new(&cfg, &robot, scenario, seed, period)?;

    if let Some(path) = &args.ground_truth_targets {
        write_json(path, &serde_json::to_value(sim.ground_truth(&robot.tool)?)?)?;
    }
    let mut outputs = Outputs::default();
    let mut frame_sinks: Vec<Box<dyn FrameSink>> = Vec::new();
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        write_json(
            &dir.join("ground_truth.json"),
            &serde_json::to_value(sim.ground_truth(&robot.tool)?)?,
        )?;
        outputs.log = Some(RunLog::create(dir, cfg.output.log_rate_hz, &sim)?);
        if !args.no_camera {
            frame_sinks.push(Box::new(FrameFiles::create(dir)?));
        }
    }
    let (camera, truth) = publish::open(&args.common, &robot.tool, cfg.camera.period_ns())?;
    frame_sinks.push(Box::new(camera));
    outputs.camera = Some(CameraDriver::new(
        cfg.camera.period_ns(),
        sim.camera_config().clone(),
        Box::new(FrameSinks(frame_sinks)),
        args.speed == Speed::Max,
    )?);
    outputs.truth = Some(Box::new(truth));
    if std::io::stderr().is_terminal() {
        outputs.status = Some(Status::new());
    }

    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        ctrlc::set_handler(move || stop.store(true, Ordering::Relaxed))
            .context("installing the Ctrl-C handler")?;
    }
    let relay = match args.link_relay {
        Some(forward) => {
            let clock = RobotClock::default();
            outputs.clock = Some(clock.clone());
            let events = &sim.scenario().link_events;
            let description = profile.description.clone();
            let relay = relay::start(forward, profile, events, seed, &clock)?;
            eprintln!(
                "sim: link relay {forward} (listening on {}), link {description}, {} scripted link events",
                relay.local_addr(),
                events.len()
            );
            Some(relay)
        }
        None => None,
    };
    let server = Server::bind(&cfg.fri, args.fri_client, args.speed)?;
    eprintln!(
        "sim: scenario {} ({:.0} s), FRI {} -> {}, period {} ms, {} substeps, speed {:?}, seed {}",
        sim.scenario().name,
        sim.scenario().duration,
        server.local_addr()?,
        args.fri_client,
        period,
        sim.substeps(),
        args.speed,
        seed
    );
    // The controller's side of FRI runs on a real-time OS; this thread stands in.
    if let Err(e) = common::priority::real_time(common::priority::FRI_LOOP) {
        eprintln!("sim: the FRI server runs at normal priority ({e})");
    }
    let started = Instant::now();
    let stopped = server.run(&mut sim, &stop, &mut outputs)?;
    let wall = started.elapsed().as_secs_f64();
    outputs.finish()?;
    let frames = outputs.camera.as_ref().map_or(0, CameraDriver::frames);
    let skipped = outputs.camera.as_ref().map_or(0, CameraDriver::skipped);
    let summary = final_json(&sim, stopped, wall, frames);
    if let Some(dir) = &args.out {
        write_json(&dir.join("final.json"), &summary)?;
    }
    eprintln!(
        "sim: {} at t = {:.3} s after {wall:.2} s wall ({:.1}x), {} commands, {} bad datagrams, {frames} camera frames ({skipped} skipped: renderer busy), session {:?}",
        if stopped == Stop::Finished {
            "finished"
        } else {
            "interrupted"
        },
        sim.time(),
        sim.time() / wall.max(1e-9),
        sim.counters.commands,
        sim.counters.bad_datagrams,
        sim.session().state(),
    );
    if let Some(relay) = relay {
        let c = relay.control().counters();
        let (up, down) = (c.to_upstream, c.to_client);
        eprintln!(
            "sim: link relay: {} connections ({} refused, {} resets); to upstream {} bytes, {} dropped, {} delayed, queue peak {} bytes; to client {} bytes, {} dropped, {} delayed, queue peak {} bytes",
            c.connections,
            c.refused,
            c.resets,
            up.bytes,
            up.dropped,
            up.delayed,
            up.queue_high_water_bytes,
            down.bytes,
            down.dropped,
            down.delayed,
            down.queue_high_water_bytes
        );
    }
    Ok(())
}

fn write_json(path: &std::path::Path, value: &serde_json::Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))
}
