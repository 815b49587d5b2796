//! Offline replay of a flight log: a fresh [`Cycle`] built from the recorded
//! configuration gets the recorded inputs, targets, commands and parameter
//! changes at the cycles they were applied at, and its torques are compared with the recorded ones.
//! The step is deterministic, so the difference must be exactly zero.

use std::path::Path;

use common::config::ConfigError;
use common::geometry::{GeometryError, TargetSet};
use common::model::{Inertia, ModelError, RobotModel};
use common::robot::RobotConfig;
use prost::Message;
use serde::Serialize;

use crate::core::config::EdgeConfig;
use crate::core::config::registry;
use crate::core::cycle::{Cycle, CycleOutput, EdgeError};
use crate::core::events::{CommandOrder, Event, EventSink};
use crate::core::params::{OverlayError, Params};
use crate::runtime::recorder::{self, Topic};
use common::flight_log as proto;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("cannot read {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("not a readable MCAP file: {0}")]
    Mcap(#[from] mcap::McapError),
    #[error("the log has no /edge/config message, so it cannot be replayed")]
    NoConfig,
    #[error("a {topic} message does not decode: {source}")]
    Decode {
        topic: &'static str,
        source: prost::DecodeError,
    },
    #[error("recorded configuration: {0}")]
    Config(#[from] ConfigError),
    #[error("recorded parameter overlay: {0}")]
    Overlay(#[from] OverlayError),
    #[error("unknown parameter {0:?} in the log")]
    Param(String),
    #[error("recorded robot model: {0}")]
    Model(#[from] ModelError),
    #[error("recorded targets: {0}")]
    Targets(#[from] GeometryError),
    #[error("recorded configuration: {0}")]
    Cycle(#[from] EdgeError),
    #[error("recorded input: {0}")]
    Input(String),
    #[error("unknown task command {0:?} in the log")]
    Command(String),
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ReplayReport {
    pub cycles: u64,
    pub targets: u64,
    pub commands: u64,
    pub param_changes: u64,
    /// Largest |τ_replayed − τ_recorded| over every joint and cycle, Nm.
    pub max_torque_difference: f64,
    /// Cycles whose replayed FSM state differs from the recorded one.
    pub state_mismatches: u64,
    /// The log ended without its summary (the edge was killed).
    pub truncated: bool,
}

/// Events of the replayed run are not needed: the torques are compared.
struct Discard;

impl EventSink for Discard {
    fn push(&mut self, _: Event) {}
}

fn decode<M: Message + Default>(topic: Topic, data: &[u8]) -> Result<M, ReplayError> {
    M::decode(data).map_err(|source| ReplayError::Decode {
        topic: topic.name(),
        source,
    })
}

/// The robot model exactly as the recording edge built it, from the recorded
/// robot configuration and URDF text.
fn recorded_model(robot_toml: &str, urdf: &str) -> Result<RobotModel, ReplayError> {
    let cfg: RobotConfig = common::config::parse(robot_toml, Path::new("recorded robot config"))?;
    let mut model = RobotModel::from_urdf_str(urdf, &cfg.flange_link, cfg.gravity())?;
    model.attach(&Inertia {
        mass: cfg.tool.mass,
        com: cfg.tool.center_of_mass(),
        inertia_at_com: cfg.tool.inertia_matrix(),
    });
    model.set_tcp(cfg.tool.flange_from_tcp());
    Ok(model)
}

pub fn replay_file(path: &Path) -> Result<ReplayReport, ReplayError> {
    let bytes = std::fs::read(path).map_err(|source| ReplayError::Read {
        path: path.display().to_string(),
        source,
    })?;
    replay(&bytes)
}

pub fn replay(mcap: &[u8]) -> Result<ReplayReport, ReplayError> {
    let log = recorder::read_messages(mcap)?;
    let config = log
        .messages
        .iter()
        .find(|m| m.topic == Topic::Config)
        .ok_or(ReplayError::NoConfig)?;
    let config: proto::Config = decode(Topic::Config, &config.data)?;
    let mut start = Params::new(EdgeConfig::parse(
        &config.edge_toml,
        Path::new("recorded edge config"),
    )?);
    if !config.params_toml.is_empty() {
        start.apply_overlay(&config.params_toml, Path::new("recorded parameter overlay"))?;
    }
    let mut tuned = start.config().clone();
    let model = recorded_model(&config.robot_toml, &config.urdf)?;
    let mut edge = Cycle::new(&tuned, model)?;
    if config.dry_run {
        edge.rehearse();
    }
    let mut output = CycleOutput::default();
    let mut stepped: Option<u64> = None;
    let mut report = ReplayReport {
        cycles: 0,
        targets: 0,
        commands: 0,
        param_changes: 0,
        max_torque_difference: 0.0,
        state_mismatches: 0,
        truncated: log.truncated.is_some(),
    };
    for message in &log.messages {
        match message.topic {
            Topic::Targets => {
                let m: proto::Targets = decode(message.topic, &message.data)?;
                // Refused sets are refused again: the result is part of the replay.
                let _ = edge.set_targets(&TargetSet::from_json(&m.json)?, m.t_ns);
                report.targets += 1;
            }
            Topic::Command => {
                let m: proto::Command = decode(message.topic, &message.data)?;
                if let Some(state) = recorder::parse_link_command(&m.command) {
                    edge.set_link(state);
                } else {
                    let command = recorder::parse_command(&m.command)
                        .ok_or_else(|| ReplayError::Command(m.command.clone()))?;
                    edge.command(CommandOrder {
                        command,
                        ticket: m.ticket,
                        expires_ns: if m.expires_ns == 0 {
                            u64::MAX
                        } else {
                            m.expires_ns
                        },
                    });
                    report.commands += 1;
                }
            }
            Topic::Params => {
                let m: proto::ParamChange = decode(message.topic, &message.data)?;
                for change in &m.changes {
                    registry::find(&change.key)
                        .ok_or_else(|| ReplayError::Param(change.key.clone()))?
                        .set_value(&mut tuned, change.new);
                }
                edge.apply_config(&tuned);
                report.param_changes += 1;
            }
            Topic::Input => {
                let m: proto::CycleInput = decode(message.topic, &message.data)?;
                let input = recorder::cycle_input(&m).map_err(ReplayError::Input)?;
                edge.step(&input, &mut output, &mut Discard);
                stepped = Some(m.cycle);
                report.cycles += 1;
            }
            Topic::Cycle => {
                let m: proto::Cycle = decode(message.topic, &message.data)?;
                if stepped != Some(m.cycle) {
                    continue;
                }
                for (replayed, recorded) in output.tau_command.iter().zip(&m.tau_cmd) {
                    let d = (replayed - recorded).abs();
                    // NaN must count as a difference, so no `f64::max`.
                    if d.is_nan() || d > report.max_torque_difference {
                        report.max_torque_difference = d;
                    }
                }
                if edge.state().name() != m.state {
                    report.state_mismatches += 1;
                }
            }
            Topic::Event | Topic::Config | Topic::Stats => {}
        }
    }
    Ok(report)
}
