use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};
use common::cli::CommonArgs;
use common::robot::Handedness;
use nalgebra::Isometry3;
use station::app::perceive::{self, PerceiveOptions};
use station::app::run::{self as live, RunOptions, StartMode};
use station::model::pointing::{DEFAULT_RADIUS_M, Designation};
use station::ui::plot;
use station::ui::view;

/// The operator station of the debris-removal stack.
#[derive(Debug, Parser)]
#[command(name = "station", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Status(StatusArgs),
    Params(ParamsArgs),
    Run(RunArgs),
    Perceive(PerceiveArgs),
    Target(TargetArgs),
    Plot(PlotArgs),
}

/// Where the operator points at a stick the camera cannot make out (smoke, a
/// bad calibration): takes a fused view from the edge's camera, sends the
/// stick perception sees within the radius of the point, or else a target at
/// the point whose uncertainty is the radius, which the edge's touch search
/// verifies; with --start, starts the task (then `station run` supervises it).
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  station target --near 0.75,0.05,0.55                       # radius 5 cm
  station target --near 0.75,0.05,0.55 --radius 0.08 --start && station run --once")]
struct TargetArgs {
    #[command(flatten)]
    common: CommonArgs,

    #[command(flatten)]
    near: NearArgs,

    /// Camera frames the edge fuses into the view.
    #[arg(long, value_name = "N", default_value_t = 15)]
    frames: u32,

    /// Start the task once the edge holds the target.
    #[arg(long)]
    start: bool,
}

#[derive(Debug, Clone, clap::Args)]
struct NearArgs {
    /// A point on the stick, base frame, m (x,y,z).
    #[arg(long, value_name = "x,y,z", value_parser = live::parse_point, allow_hyphen_values = true)]
    near: Option<[f64; 3]>,

    /// The stick lies within this distance of --near, m.
    #[arg(long, value_name = "R", default_value_t = DEFAULT_RADIUS_M, requires = "near")]
    radius: f64,
}

impl NearArgs {
    fn designation(&self) -> anyhow::Result<Option<Designation>> {
        self.near
            .map(|p| Designation::new(p, self.radius))
            .transpose()
            .context("--near/--radius")
    }
}

/// Connects to the edge, waits for one state message and prints what the
/// operator sees: FSM state, interaction flags, gains, wrench, link, targets and
/// the parameter version. A read-only look: no heartbeat, no token.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  station status
  station status --json | jq .link
  station status --connect tcp/10.0.0.2:7447 --robot-id cell3 --timeout-s 10")]
struct StatusArgs {
    #[command(flatten)]
    common: CommonArgs,

    /// Print the snapshot as one JSON object.
    #[arg(long)]
    json: bool,

    /// Give up (exit 1) when no state arrives within this long, s.
    #[arg(long, value_name = "S", default_value_t = 5.0)]
    timeout_s: f64,
}

/// Prints every tunable parameter of the edge (value, unit, allowed range) and
/// the parameter set's version, or sets some of them (`set`): all or nothing,
/// exit code 2 with each offending key and its allowed range when refused.
#[derive(Debug, clap::Args)]
#[command(
    args_conflicts_with_subcommands = true,
    after_help = "\
Examples:
  station params
  station params --json
  station params set selftune.translation.k_max=2500 controller.damping_ratio=0.8
  station params set link.policy.grasped=hold --if-version 7 --json"
)]
struct ParamsArgs {
    #[command(flatten)]
    common: CommonArgs,

    /// Print JSON: the version and, per key, its value, unit, min and max.
    #[arg(long)]
    json: bool,

    #[command(subcommand)]
    action: Option<ParamsAction>,
}

#[derive(Debug, Subcommand)]
enum ParamsAction {
    Set(ParamsSetArgs),
}

/// Sets parameters on the edge, all or none; prints the new version.
#[derive(Debug, clap::Args)]
struct ParamsSetArgs {
    #[command(flatten)]
    common: CommonArgs,

    /// What to set.
    #[arg(value_name = "KEY=VALUE", required = true, value_parser = live::parse_assignment)]
    assignments: Vec<common::wire::ParamValue>,

    /// Apply only if the edge's parameter version is still N (compare-and-set).
    #[arg(long, value_name = "N")]
    if_version: Option<u64>,

    /// Print the answer as JSON.
    #[arg(long)]
    json: bool,
}

/// Supervises one debris removal: takes a frame from the edge's camera,
/// perceives the sticks, publishes the targets, starts the task (at once, on
/// confirmation, or on `s` in the live view) and shows the edge's state, events
/// and the link until the operator quits (`q`) or, with --once, the task ends.
/// The live view needs a terminal; otherwise one line a second and one per event.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  station run                                         # live view; s starts, p/r/a pause, resume, abort
  station run --auto-start --once --record run.mcap --summary-json summary.json
  station run --confirm > log.txt                     # Enter on stdin starts the task
  station run --auto-start --once --timeout-s 300 --connect tcp/10.0.0.2:7447
  station run --auto-start --near 0.75,0.05,0.55 --radius 0.06   # the operator points at the stick
  station run --foxglove                              # open ws://127.0.0.1:8765 in Foxglove, layout config/foxglove/station.json")]
struct RunArgs {
    #[command(flatten)]
    common: CommonArgs,

    /// Start the task as soon as the edge holds the targets.
    #[arg(long, conflicts_with = "confirm")]
    auto_start: bool,

    /// Start the task after Enter on stdin (`s` in the live view).
    #[arg(long)]
    confirm: bool,

    /// Record everything received and sent to an MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    record: Option<PathBuf>,

    /// Exit once the task has an outcome: 0 if done, 1 otherwise.
    #[arg(long)]
    once: bool,

    /// Write the run's outcome, time per state, link and camera figures as JSON.
    #[arg(long, value_name = "FILE")]
    summary_json: Option<PathBuf>,

    /// Give up (exit 1) after this long, s.
    #[arg(long, value_name = "S")]
    timeout_s: Option<f64>,

    /// The first stick is where the operator points (see `station target`).
    #[command(flatten)]
    near: NearArgs,

    /// Serve a live Foxglove WebSocket view here (port 0: any free port; the
    /// station prints the one it took).
    #[arg(long, value_name = "ADDR", num_args = 0..=1, default_missing_value = station::ui::live::DEFAULT_ADDR)]
    foxglove: Option<std::net::SocketAddr>,
}

/// Finds stick-like debris in front of a wall in one depth cloud and prints the
/// grasp targets (removal order), the wall plane and what was rejected and why.
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  station perceive --cloud frame.ply
  station perceive --cloud frame.ply --json > perception.json
  station perceive --cloud frame.ply --targets-out targets.json   # for edge --targets
  station perceive --cloud frame.ply --hand left --grasp-height 0.6
  station perceive --cloud frame.ply --camera-pose 0.05,0,0.30,0.5,-0.5,0.5,-0.5 --config my-station.toml")]
struct PerceiveArgs {
    #[command(flatten)]
    common: CommonArgs,

    /// Depth cloud (PLY, ascii or binary little-endian, camera frame; organised when
    /// the header has PCL's `obj_info num_cols`/`num_rows`).
    #[arg(long, value_name = "FILE.ply")]
    cloud: PathBuf,

    /// base_from_camera as x,y,z,qw,qx,qy,qz (m, unit quaternion); default from the config.
    #[arg(long, value_name = "x,y,z,qw,qx,qy,qz", value_parser = perceive::parse_pose, allow_hyphen_values = true)]
    camera_pose: Option<Isometry3<f64>>,

    /// Which hand grasps; default from the robot config's tool.
    #[arg(long, value_enum)]
    hand: Option<HandArg>,

    /// Base-frame height of the grasp, m; default from the config.
    #[arg(long, value_name = "H")]
    grasp_height: Option<f64>,

    /// Print one JSON object instead of a summary.
    #[arg(long)]
    json: bool,

    /// Also write the targets as a target set (the file `edge --targets` reads).
    #[arg(long, value_name = "FILE")]
    targets_out: Option<PathBuf>,

    /// Robot time of the frame the cloud comes from, ns (stamped on --targets-out).
    #[arg(long, value_name = "NS", default_value_t = 0)]
    frame_stamp_ns: u64,
}

/// Draws the paper's figures from an edge flight log: fig5.png (external force,
/// Cartesian displacement, stiffness, I_m, I_f, I_e over the run, FSM state changes
/// as dashed lines) and fig6.png (force, displacement and stiffness during the first
/// Pick).
#[derive(Debug, clap::Args)]
#[command(after_help = "\
Examples:
  station plot run.mcap --out figures      # writes figures/fig5.png and figures/fig6.png")]
struct PlotArgs {
    /// The edge's flight log (`edge --record`); a log cut by a crash plots up to its
    /// last complete chunk.
    #[arg(value_name = "LOG.mcap")]
    log: PathBuf,

    /// Folder for the PNG files; created when missing.
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
enum HandArg {
    Right,
    Left,
}

fn main() -> anyhow::Result<ExitCode> {
    match Cli::parse().command {
        Command::Status(args) => on_runtime(status(&args)),
        Command::Params(args) => on_runtime(params(&args)),
        Command::Run(args) => on_runtime(run(&args)),
        Command::Perceive(args) => perceive(&args).map(|()| ExitCode::SUCCESS),
        Command::Target(args) => on_runtime(target(&args)),
        Command::Plot(args) => {
            let report = plot::plot(&args.log, &args.out).context("station plot failed")?;
            print!("{}", plot::describe(&report));
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// The commands that talk to an edge run on a multi-thread runtime. Its end does
/// not wait for a read of stdin that cannot be cancelled (`--confirm`).
fn on_runtime(
    command: impl std::future::Future<Output = anyhow::Result<ExitCode>>,
) -> anyhow::Result<ExitCode> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .thread_name("station")
        .enable_all()
        .build()
        .context("starting the station's runtime")?;
    let result = runtime.block_on(command);
    runtime.shutdown_timeout(Duration::from_millis(500));
    result
}

fn seconds(s: f64, flag: &str) -> anyhow::Result<Duration> {
    Duration::try_from_secs_f64(s).map_err(|_| anyhow::anyhow!("{flag} {s}: not a duration"))
}

async fn status(args: &StatusArgs) -> anyhow::Result<ExitCode> {
    let timeout = seconds(args.timeout_s, "--timeout-s")?;
    let snap = live::status(&args.common, timeout)
        .await
        .context("station status failed")?;
    if args.json {
        println!("{}", serde_json::to_string(&snap)?);
    } else {
        print!("{}", view::status_text(&snap));
    }
    Ok(ExitCode::SUCCESS)
}

/// Exit code of a refused `params set`: nothing was applied.
const REFUSED: u8 = 2;

async fn params(args: &ParamsArgs) -> anyhow::Result<ExitCode> {
    let Some(ParamsAction::Set(set)) = &args.action else {
        let ack = live::params_get(&args.common)
            .await
            .context("station params failed")?;
        if args.json {
            println!("{}", live::params_json(&ack));
        } else {
            print!("{}", live::params_text(&ack));
        }
        return Ok(ExitCode::SUCCESS);
    };
    let ack = live::params_set(&set.common, &set.assignments, set.if_version)
        .await
        .context("station params set failed")?;
    if !ack.accepted {
        if set.json {
            println!("{}", live::refusal_json(&ack));
        } else {
            eprint!("{}", live::refusal_text(&ack));
        }
        return Ok(ExitCode::from(REFUSED));
    }
    if set.json {
        println!("{}", live::params_json(&ack));
    } else {
        println!("applied, params version {}", ack.params_version);
    }
    Ok(ExitCode::SUCCESS)
}

async fn run(args: &RunArgs) -> anyhow::Result<ExitCode> {
    let opts = RunOptions {
        start: if args.auto_start {
            StartMode::Auto
        } else if args.confirm {
            StartMode::Confirm
        } else {
            StartMode::Key
        },
        record: args.record.clone(),
        once: args.once,
        summary_json: args.summary_json.clone(),
        timeout: args
            .timeout_s
            .map(|s| seconds(s, "--timeout-s"))
            .transpose()?,
        tui: view::is_terminal(),
        designation: args.near.designation()?,
        foxglove: args.foxglove,
    };
    let summary = live::run(&args.common, &opts)
        .await
        .context("station run failed")?;
    if summary.timed_out {
        eprintln!("station run: no outcome within the timeout");
        return Ok(ExitCode::FAILURE);
    }
    Ok(if args.once {
        ExitCode::from(summary.exit_code())
    } else {
        ExitCode::SUCCESS
    })
}

async fn target(args: &TargetArgs) -> anyhow::Result<ExitCode> {
    let Some(designation) = args.near.designation()? else {
        anyhow::bail!("station target needs --near x,y,z");
    };
    let sent = live::designate(&args.common, &designation, args.frames, args.start)
        .await
        .context("station target failed")?;
    println!("{}", sent.line);
    let answers =
        std::iter::once(("targets", &sent.targets)).chain(sent.start.iter().map(|a| ("start", a)));
    let mut refused = false;
    for (word, ack) in answers {
        println!(
            "{}",
            station::model::mirror::ack_text(word, &Ok(ack.clone()))
        );
        refused |= !ack.accepted;
    }
    Ok(if refused {
        ExitCode::from(REFUSED)
    } else {
        ExitCode::SUCCESS
    })
}

fn perceive(args: &PerceiveArgs) -> anyhow::Result<()> {
    let opts = PerceiveOptions {
        cloud: args.cloud.clone(),
        config: args.common.config_path("station.toml"),
        camera_pose: args.camera_pose,
        hand: args.hand.map(|h| match h {
            HandArg::Right => Handedness::Right,
            HandArg::Left => Handedness::Left,
        }),
        grasp_height: args.grasp_height,
    };
    let result = perceive::run(&opts).context("station perceive failed")?;
    if let Some(path) = &args.targets_out {
        let set = result.target_set(args.frame_stamp_ns);
        std::fs::write(path, serde_json::to_string_pretty(&set)? + "\n")
            .with_context(|| format!("writing {}", path.display()))?;
    }
    if args.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        print!("{}", perceive::describe(&result, &args.cloud));
    }
    Ok(())
}
