use std::path::PathBuf;

use anyhow::Context as _;
use clap::{Parser, Subcommand, ValueEnum};
use common::cli::CommonArgs;
use common::robot::Handedness;
use nalgebra::Isometry3;
use station::perceive::{self, PerceiveOptions};
use station::plot;

/// The operator station of the debris-removal stack.
#[derive(Debug, Parser)]
#[command(name = "station", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    Perceive(PerceiveArgs),
    Plot(PlotArgs),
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

fn main() -> anyhow::Result<()> {
    match Cli::parse().command {
        Command::Perceive(args) => perceive(&args),
        Command::Plot(args) => {
            let report = plot::plot(&args.log, &args.out).context("station plot failed")?;
            print!("{}", plot::describe(&report));
            Ok(())
        }
    }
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
        let set = perceive::target_set(&result, args.frame_stamp_ns);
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
