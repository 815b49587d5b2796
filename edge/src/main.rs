use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use common::alloc_count::CountingAllocator;
use common::cli::CommonArgs;
use common::link::Exposure;
use edge::app::run::RunArgs;

// Counts allocations inside the control step for the run summary.
#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const EXAMPLES: &str = "\
Examples:
  edge --targets targets.json --once                 run the task once against the controller on port 30200
  edge run --targets targets.json --once --fri-port 0 --summary-json summary.json --record run.mcap
  edge --config config/edge.toml run                 serve the controller until Ctrl-C
  edge --zenoh-config config/zenoh/edge-tls.json5 --listen tls/0.0.0.0:7448 --listen tcp/127.0.0.1:7447
                                                     mutual TLS for a station across the WAN, the sim on loopback
  edge replay run.mcap                               replay a flight log offline; prints the torque difference
  edge model --q 0,0.5,0,-1.2,0,0.8,0 --json
  edge model --q 0,0,0,0,0,0,0 --tcp flange
  edge doctor                                        check this host for a 1 ms FRI loop (one table)
  edge doctor --period-ms 2 --cpu 3 --json           as JSON, for the CPU the loop will be pinned to";

/// The edge computer beside the robot: FRI client, self-tuning impedance, FSM,
/// flight recorder. Without a subcommand it runs (as `edge run`).
#[derive(Debug, Parser)]
#[command(name = "edge", version, after_help = EXAMPLES)]
struct Cli {
    #[command(flatten)]
    common: CommonArgs,
    #[command(flatten)]
    run: RunArgs,
    /// Listen where other hosts reach the edge even without TLS and
    /// authentication (refused by default; a warning names each such endpoint).
    /// Only on a network you trust: whoever reaches the port commands the robot.
    #[arg(long, global = true)]
    insecure: bool,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the FRI client and the controller (the default).
    Run(RunArgs),
    /// Replay a flight log through a fresh controller and compare the torques.
    Replay {
        /// The MCAP file `edge run --record` wrote.
        log: PathBuf,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
    },
    /// Evaluate the robot model at one configuration (check a URDF, script tests).
    Model(edge::app::inspect::ModelArgs),
    /// Check this host for the FRI loop: real-time kernel, scheduling and memory
    /// limits, CPUs, the NIC to the controller, and a loopback timing run.
    Doctor(edge::app::doctor::DoctorArgs),
}

fn run(common: &CommonArgs, args: &RunArgs, exposure: Exposure) -> anyhow::Result<ExitCode> {
    let report = edge::app::run::run(
        common,
        args,
        exposure,
        |stop| {
            let handler = move || stop.store(true, std::sync::atomic::Ordering::Relaxed);
            if let Err(e) = ctrlc::set_handler(handler) {
                eprintln!(
                    "edge: no Ctrl-C or SIGTERM handler ({e}); the flight log may lose its last second"
                );
            }
        },
        |port| {
            println!("edge: FRI client on UDP port {port}");
            // Scripts wait for this line to learn an ephemeral port.
            let _ = std::io::stdout().flush();
        },
        |status| {
            eprintln!(
                "edge: t = {:8.3} s  {}",
                status.t_ns as f64 * 1e-9,
                status.fsm_state
            )
        },
    )?;
    if let Some(e) = &report.recorder_error {
        eprintln!("edge: flight log incomplete: {e}");
    }
    let s = &report.summary;
    eprintln!(
        "edge: outcome {}, {} cycles, step p50/p99/p99.9 {:.1}/{:.1}/{:.1} us, {} late, {} missed, {} malformed",
        s.outcome,
        s.counters.cycles,
        s.step_time_us.p50,
        s.step_time_us.p99,
        s.step_time_us.p999,
        s.late_answers,
        s.counters.missed_cycles,
        s.counters.malformed,
    );
    let ok = !args.once || report.outcome == Some("done");
    Ok(if ok {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

fn replay(log: &std::path::Path, json: bool) -> anyhow::Result<ExitCode> {
    let report = edge::runtime::replay::replay_file(log)
        .with_context(|| format!("replaying {}", log.display()))?;
    if json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        println!(
            "{} cycles, {} target sets, {} commands replayed; max torque difference {:e} Nm; {} state mismatches{}",
            report.cycles,
            report.targets,
            report.commands,
            report.max_torque_difference,
            report.state_mismatches,
            if report.truncated {
                " (log truncated)"
            } else {
                ""
            },
        );
    }
    let exact = report.max_torque_difference == 0.0 && report.state_mismatches == 0;
    Ok(if exact {
        ExitCode::SUCCESS
    } else {
        ExitCode::FAILURE
    })
}

/// Exits 1 when a check failed, so a bring-up script stops there.
/// The controller's address and period default to the configuration's `[fri]`.
fn doctor(shared: &CommonArgs, args: &edge::app::doctor::DoctorArgs) -> anyhow::Result<ExitCode> {
    let config =
        common::config::load::<edge::core::config::EdgeConfig>(&shared.config_path("edge.toml"))?;
    let report = edge::app::doctor::run(args, &config.fri, |line| eprintln!("{line}"))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", report.table());
    }
    Ok(if report.failed() {
        ExitCode::FAILURE
    } else {
        ExitCode::SUCCESS
    })
}

fn main() -> anyhow::Result<ExitCode> {
    let cli = Cli::parse();
    if cli.command.is_some() && cli.run.any_given() {
        anyhow::bail!("run options go after `run`, or without a subcommand");
    }
    let exposure = if cli.insecure {
        Exposure::Allow
    } else {
        Exposure::Refuse
    };
    match &cli.command {
        None => run(&cli.common, &cli.run, exposure),
        Some(Command::Run(args)) => run(&cli.common, args, exposure),
        Some(Command::Replay { log, json }) => replay(log, *json),
        Some(Command::Model(args)) => {
            edge::app::inspect::run(&cli.common, args)?;
            Ok(ExitCode::SUCCESS)
        }
        Some(Command::Doctor(args)) => doctor(&cli.common, args),
    }
}
