//! Shared fixtures of the unit tests: the shipped configuration files.

use std::path::PathBuf;

use common::model::RobotModel;
use common::robot::RobotConfig;

use crate::config::SimConfig;

pub fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config")
}

pub fn sim_config() -> SimConfig {
    SimConfig::load(&config_dir().join("sim.toml")).expect("config/sim.toml")
}

pub fn robot_config() -> RobotConfig {
    sim_config().load_robot().expect("robot config")
}

pub fn model() -> RobotModel {
    RobotModel::from_config(&robot_config()).expect("robot model")
}
