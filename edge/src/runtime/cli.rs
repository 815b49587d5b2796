//! `edge run`: load the configuration, start the FRI loop, feed it targets and the
//! start command, wait for the task, write the summary.

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::cli::CommonArgs;
use common::config::ConfigError;
use common::geometry::{GeometryError, TargetSet};
use common::model::{ModelError, RobotModel};
use common::robot::RobotConfig;

use super::channels::Status;
use super::{ConfigTexts, RunReport, RunSettings, Running, RuntimeError};
use crate::config::EdgeConfig;
use crate::cycle::TaskCommand;

/// Robot description used unless `--robot` says otherwise, relative to the edge
/// configuration's folder.
const DEFAULT_ROBOT: &str = "robot/iiwa14-softhand.toml";

#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Targets file (the JSON `sim --ground-truth-targets` writes).
    #[arg(long, value_name = "FILE")]
    pub targets: Option<PathBuf>,

    /// Start the task by itself, run it once and exit: 0 when it ended done.
    #[arg(long, requires = "targets")]
    pub once: bool,

    /// UDP port the FRI client binds; 0 picks a free one (printed at start).
    #[arg(long, value_name = "N", default_value_t = common::fri::DEFAULT_PORT)]
    pub fri_port: u16,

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
}

impl RunArgs {
    /// Whether any option differs from its default.
    pub fn any_given(&self) -> bool {
        self.targets.is_some()
            || self.once
            || self.fri_port != common::fri::DEFAULT_PORT
            || self.summary_json.is_some()
            || self.record.is_some()
            || self.robot.is_some()
            || self.timeout.is_some()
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
    let config = EdgeConfig::parse(&edge_toml, &config_path)?;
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
    Ok(RunSettings {
        config,
        texts,
        model,
        fri_port: args.fri_port,
        record: args.record.clone(),
    })
}

pub fn load_targets(path: &Path) -> Result<TargetSet, RunError> {
    TargetSet::from_json(&read(path)?).map_err(|source| RunError::Targets {
        path: path.display().to_string(),
        source,
    })
}

/// Runs the edge until the task ends (`--once`), `stop` is set or the timeout
/// passes. `on_start` gets the bound port; `on_state` every FSM state change.
pub fn run(
    common: &CommonArgs,
    args: &RunArgs,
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
    let mut running = Running::start(settings)?;
    stop(running.stop_flag());
    on_start(running.port());
    if let Some(targets) = targets {
        running.send_targets(targets)?;
    }
    if args.once {
        running.send_command(TaskCommand::Start)?;
    }
    running.wait(args.once, timeout, on_state);
    let report = running.finish()?;
    if let Some(path) = &args.summary_json {
        let json = serde_json::to_string_pretty(&report.summary)
            .expect("the summary has only plain fields");
        std::fs::write(path, json + "\n").map_err(|source| RunError::Summary {
            path: path.display().to_string(),
            source,
        })?;
    }
    Ok(report)
}
