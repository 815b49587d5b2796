//! `edge run`: load the configuration, start the FRI loop, feed it targets and the
//! start command, wait for the task, write the summary.

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::cli::CommonArgs;
use common::config::ConfigError;
use common::geometry::{GeometryError, TargetSet};
use common::model::{ModelError, RobotModel};
use common::priority::RtRequest;
use common::robot::RobotConfig;

use crate::core::config::EdgeConfig;
use crate::core::events::TaskCommand;
use crate::core::params::{OverlayError, Params};
use crate::link::node::{LinkNode, NodeSettings};
use crate::runtime::channels::Status;
use crate::runtime::{ConfigTexts, RunReport, RunSettings, Running, RuntimeError};
use common::link::{Exposure, Role, checked_config};
use common::wire::keys::RobotId;

/// [`NodeSettings`] before the robot id is known to be valid.
struct NodeSettingsDraft {
    robot: Result<RobotId, RunError>,
    link: crate::core::config::link::LinkConfig,
    params: Params,
    params_file: Option<PathBuf>,
}

/// Robot description used unless `--robot` says otherwise, relative to the edge
/// configuration's folder.
const DEFAULT_ROBOT: &str = "robot/iiwa14-softhand.toml";

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Targets file (the JSON `sim --ground-truth-targets` writes).
    #[arg(long, value_name = "FILE")]
    pub targets: Option<PathBuf>,

    /// Run one task and exit: 0 when it ended done. With --targets the edge
    /// starts it by itself; otherwise it waits for the station to.
    #[arg(long)]
    pub once: bool,

    /// Do not open the Zenoh link to the station (FRI and the flight log only).
    #[arg(long)]
    pub no_link: bool,

    /// UDP port the FRI client binds; 0 picks a free one (printed at start)
    /// [default: the configuration's fri.port].
    #[arg(long, value_name = "N")]
    pub fri_port: Option<u16>,

    /// Write the run summary (JSON) here when the run ends.
    #[arg(long, value_name = "FILE")]
    pub summary_json: Option<PathBuf>,

    /// Flight-log every cycle into this MCAP file.
    #[arg(long, value_name = "FILE.mcap")]
    pub record: Option<PathBuf>,

    /// Robot description (TOML) [default: robot/iiwa14-softhand.toml beside the config].
    #[arg(long, value_name = "FILE")]
    pub robot: Option<PathBuf>,

    /// Give up after this many seconds of wall time.
    #[arg(long, value_name = "SECONDS")]
    pub timeout: Option<f64>,

    /// Remotely set parameters persist in this TOML overlay and are applied over
    /// the configuration on start (a missing file is an empty overlay)
    /// [default: not persisted].
    #[arg(long, value_name = "FILE")]
    pub params_file: Option<PathBuf>,

    /// Pin the FRI loop's thread to this CPU (an isolated one: `edge doctor`
    /// lists them) [default: any].
    #[arg(long, value_name = "N")]
    pub cpu: Option<usize>,

    /// Run the whole task on the robot's monitoring data, computing and logging
    /// every torque, but command a zero overlay: the arm stays where it is and
    /// the summary (`torques`) says how large the torques would have been.
    #[arg(long, conflicts_with = "torque_scale")]
    pub dry_run: bool,

    /// Send this share (0.1 to 1) of each torque the controller computes, for a
    /// staged first run; the safety layer bounds the torque before it is scaled.
    #[arg(long, value_name = "SHARE", default_value_t = 1.0, value_parser = torque_scale)]
    pub torque_scale: f64,

    /// SCHED_FIFO priority of the FRI loop's thread, 1-99; 0 runs it at
    /// normal priority.
    #[arg(long, value_name = "N", default_value_t = common::priority::FRI_LOOP,
          value_parser = clap::value_parser!(i32).range(0..=99))]
    pub rt_priority: i32,
}

fn torque_scale(text: &str) -> Result<f64, String> {
    match text.parse::<f64>() {
        Ok(share) if (0.1..=1.0).contains(&share) => Ok(share),
        _ => Err("a share from 0.1 to 1 (--dry-run sends none)".to_owned()),
    }
}

impl RunArgs {
    /// Whether any option differs from its default.
    pub fn any_given(&self) -> bool {
        self.targets.is_some()
            || self.once
            || self.fri_port.is_some()
            || self.summary_json.is_some()
            || self.record.is_some()
            || self.robot.is_some()
            || self.timeout.is_some()
            || self.params_file.is_some()
            || self.no_link
            || self.cpu.is_some()
            || self.dry_run
            || self.torque_scale != 1.0
            || self.rt_priority != common::priority::FRI_LOOP
    }
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("parameter overlay {0}")]
    Params(#[from] OverlayError),
    #[error("robot model: {0}")]
    Model(#[from] ModelError),
    #[error("targets file {path}: {source}")]
    Targets { path: String, source: GeometryError },
    #[error("--timeout must be a positive number of seconds")]
    Timeout,
    #[error("cannot write the summary {path}: {source}")]
    Summary {
        path: String,
        source: std::io::Error,
    },
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("the Zenoh link: {0}")]
    Link(String),
}

fn read(path: &Path) -> Result<String, RunError> {
    std::fs::read_to_string(path).map_err(|source| RunError::Read {
        path: path.display().to_string(),
        source,
    })
}

/// Loads everything a run needs before any thread starts.
pub fn settings(common: &CommonArgs, args: &RunArgs) -> Result<RunSettings, RunError> {
    let config_path = common.config_path("edge.toml");
    let edge_toml = read(&config_path)?;
    let mut params = Params::new(EdgeConfig::parse(&edge_toml, &config_path)?);
    if let Some(path) = &args.params_file {
        crate::runtime::overlay::load(&mut params, path)?;
    }
    let robot_path = args.robot.clone().unwrap_or_else(|| {
        config_path
            .parent()
            .unwrap_or(Path::new("."))
            .join(DEFAULT_ROBOT)
    });
    let robot = RobotConfig::load(&robot_path)?;
    let texts = ConfigTexts {
        edge_toml,
        robot_toml: read(&robot_path)?,
        urdf: read(&robot.urdf)?,
    };
    let model = RobotModel::from_config(&robot)?;
    let fri_port = args.fri_port.unwrap_or(params.config().fri.port);
    Ok(RunSettings {
        params,
        params_file: args.params_file.clone(),
        texts,
        model,
        fri_port,
        record: args.record.clone(),
        rt: RtRequest {
            priority: args.rt_priority,
            cpu: args.cpu,
            lock_memory: true,
        },
        torque_scale: if args.dry_run { 0.0 } else { args.torque_scale },
    })
}

/// How long the link stays up after the run, so the last state and events reach
/// the station.
const LINGER: Duration = Duration::from_millis(300);

/// The Zenoh configuration, refused when it would let other hosts reach the
/// edge unprotected unless `exposure` allows it; then each such listener gets
/// a warning.
fn link_config(common: &CommonArgs, exposure: Exposure) -> Result<zenoh::Config, RunError> {
    let (config, unprotected) =
        checked_config(common, Role::Hub, exposure).map_err(|e| RunError::Link(e.to_string()))?;
    for listener in unprotected {
        eprintln!(
            "edge: WARNING: --insecure: listening on {listener}: anyone who reaches it can \
             watch the robot and command it"
        );
    }
    Ok(config)
}

fn open_link(
    config: zenoh::Config,
    settings: NodeSettingsDraft,
    running: &mut Running,
) -> Result<LinkNode, RunError> {
    let settings = NodeSettings {
        robot: settings.robot?,
        link: settings.link,
        params: settings.params,
        params_file: settings.params_file,
    };
    let events = running
        .take_events()
        .ok_or_else(|| RunError::Link("the events were already taken".into()))?;
    LinkNode::start(config, settings, running.controls(), events)
        .map_err(|e| RunError::Link(e.to_string()))
}

pub fn load_targets(path: &Path) -> Result<TargetSet, RunError> {
    TargetSet::from_json(&read(path)?).map_err(|source| RunError::Targets {
        path: path.display().to_string(),
        source,
    })
}

/// Runs the edge until the task ends (`--once`), `stop` is set or the timeout
/// passes. `on_start` gets the bound port; `on_state` every FSM state change.
/// `exposure` is the secure default's, or `--insecure`'s.
pub fn run(
    common: &CommonArgs,
    args: &RunArgs,
    exposure: Exposure,
    stop: impl FnOnce(std::sync::Arc<std::sync::atomic::AtomicBool>),
    on_start: impl FnOnce(u16),
    on_state: impl FnMut(&Status),
) -> Result<RunReport, RunError> {
    let timeout = match args.timeout {
        Some(s) if s.is_finite() && s > 0.0 => Some(Duration::from_secs_f64(s)),
        Some(_) => return Err(RunError::Timeout),
        None => None,
    };
    let settings = settings(common, args)?;
    let targets = args.targets.as_deref().map(load_targets).transpose()?;
    // Before the FRI loop starts: a refused configuration starts nothing.
    let link_config = (!args.no_link)
        .then(|| link_config(common, exposure))
        .transpose()?;
    let node_settings = (!args.no_link).then(|| NodeSettingsDraft {
        robot: RobotId::new(&common.robot_id).map_err(|e| RunError::Link(e.to_string())),
        link: settings.params.config().link.clone(),
        params: settings.params.clone(),
        params_file: settings.params_file.clone(),
    });
    let mut running = Running::start(settings)?;
    let node = match node_settings.zip(link_config) {
        Some((node_settings, config)) => Some(open_link(config, node_settings, &mut running)?),
        None => None,
    };
    stop(running.stop_flag());
    on_start(running.port());
    let starts_itself = targets.is_some();
    if let Some(targets) = targets {
        running.send_targets(targets)?;
    }
    if args.once && starts_itself {
        running.send_command(TaskCommand::Start)?;
    }
    running.wait(args.once, timeout, on_state);
    let report = running.finish()?;
    let link = node.map(|node| {
        // The station hears the outcome in the last states before the link closes.
        std::thread::sleep(LINGER);
        node.stop()
    });
    if let Some(path) = &args.summary_json {
        let json = serde_json::to_string_pretty(&report.summary)
            .expect("the summary has only plain fields");
        std::fs::write(path, json + "\n").map_err(|source| RunError::Summary {
            path: path.display().to_string(),
            source,
        })?;
    }
    // The summary is written whatever became of the link.
    link.transpose()
        .map_err(|e| RunError::Link(e.to_string()))?;
    Ok(report)
}
