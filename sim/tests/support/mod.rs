//! Fixtures shared by the system tests: the shipped configuration.

#![allow(dead_code)]

use std::path::PathBuf;

use common::robot::RobotConfig;
use sim::config::SimConfig;
use sim::fri::simulation::Simulation;
use sim::scene::scenario::Scenario;

pub fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config")
}

pub fn sim_config() -> SimConfig {
    SimConfig::load(&config_dir().join("sim.toml")).expect("config/sim.toml")
}

pub fn robot_config(cfg: &SimConfig) -> RobotConfig {
    cfg.load_robot().expect("robot config")
}

pub fn scenario(name: &str) -> Scenario {
    Scenario::load(&config_dir().join("scenarios").join(name)).expect("scenario")
}

pub fn simulation(cfg: &SimConfig, scenario_name: &str) -> Simulation {
    let robot = robot_config(cfg);
    let s = scenario(scenario_name);
    let seed = s.seed;
    Simulation::new(cfg, &robot, s, seed, cfg.fri.send_period_ms).expect("simulation")
}
