//! `config/station.toml`.

use std::path::{Path, PathBuf};

use common::config::{self, ConfigError, Validate, Validator};
use common::robot::PoseConfig;
use serde::Deserialize;

use crate::link::config::LinkConfig;
use crate::ops::SequenceConfig;
use crate::perception::PerceptionConfig;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StationConfig {
    /// Robot description, relative to this file.
    pub robot: PathBuf,
    /// Base-frame height of the grasp, m.
    pub grasp_height: f64,
    /// base_from_camera of the optical frame.
    pub camera: PoseConfig,
    pub perception: PerceptionConfig,
    pub link: LinkConfig,
    /// How `station run` clears a scene: views, retries, bounds.
    #[serde(default)]
    pub sequence: SequenceConfig,
}

impl StationConfig {
    /// Loads and validates; the robot path becomes relative to the current directory.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut cfg: StationConfig = config::load(path)?;
        cfg.robot = config::resolve_relative(path, &cfg.robot);
        Ok(cfg)
    }
}

impl Validate for StationConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("grasp_height", self.grasp_height, 0.0, 3.0, "m");
        v.range_each("camera.xyz", &self.camera.xyz, -5.0, 5.0, "m");
        let tau = std::f64::consts::TAU;
        v.range_each("camera.rpy", &self.camera.rpy, -tau, tau, "rad");
        v.nested("perception", &self.perception);
        v.nested("link", &self.link);
        v.nested("sequence", &self.sequence);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::robot::RobotConfig;
    use nalgebra::Vector3;
    use std::time::Duration;

    fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/station.toml")
    }

    #[test]
    fn the_shipped_config_parses_and_names_a_robot() {
        let cfg = StationConfig::load(&shipped()).unwrap();
        assert_eq!(cfg.perception, PerceptionConfig::default());
        let robot = RobotConfig::load(&cfg.robot).unwrap();
        assert!(robot.tool.palm_width > 0.0);
    }

    #[test]
    fn the_shipped_camera_looks_along_x_pitched_up_10_degrees() {
        let cfg = StationConfig::load(&shipped()).unwrap();
        let pose = cfg.camera.isometry();
        let forward = pose.rotation * Vector3::z();
        let right = pose.rotation * Vector3::x();
        let expected = Vector3::new(10f64.to_radians().cos(), 0.0, 10f64.to_radians().sin());
        assert!((forward - expected).norm() < 1e-9, "{forward:?}");
        assert!((right + Vector3::y()).norm() < 1e-9, "{right:?}");
        let sim = sim::scene::camera::CameraConfig::default().base_from_camera();
        assert!(sim.rotation.angle_to(&pose.rotation) < 1e-9);
        assert!((sim.translation.vector - pose.translation.vector).norm() < 1e-12);
    }

    #[test]
    fn out_of_range_values_name_file_field_and_range() {
        let text = std::fs::read_to_string(shipped())
            .unwrap()
            .replace("tolerance = 0.02", "tolerance = 0.5")
            .replace("residual = [0.003, 0.008]", "residual = [0.008, 0.003]");
        let err = config::parse::<StationConfig>(&text, Path::new("station.toml")).unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("station.toml"), "{msg}");
        assert!(
            msg.contains("perception.cluster.tolerance") && msg.contains("[0.001, 0.2] m"),
            "{msg}"
        );
        assert!(
            msg.contains("perception.confidence.residual") && msg.contains("increasing"),
            "{msg}"
        );
    }

    #[test]
    fn the_shipped_link_section_judges_the_state_rate() {
        let cfg = StationConfig::load(&shipped()).unwrap();
        assert_eq!(cfg.link.monitor.expected_period_s, 0.01);
        assert_eq!(cfg.link.heartbeat_period(), Duration::from_millis(50));
        let text = std::fs::read_to_string(shipped())
            .unwrap()
            .replace("retries = 3", "retries = 99")
            .replace("lost_after_s = 0.35", "lost_after_s = 0.1");
        let err = config::parse::<StationConfig>(&text, Path::new("station.toml")).unwrap_err();
        let fields: Vec<_> = err
            .field_errors()
            .iter()
            .map(|e| e.field.as_str())
            .collect();
        assert_eq!(
            fields,
            ["link.retries", "link.monitor.lost_after_s"],
            "{err}"
        );
    }

    #[test]
    fn unknown_keys_are_errors() {
        let text = std::fs::read_to_string(shipped())
            .unwrap()
            .replace("[perception.wall]", "[perception.wall]\nbogus = 1");
        let err = config::parse::<StationConfig>(&text, Path::new("station.toml")).unwrap_err();
        assert!(err.to_string().contains("bogus"), "{err}");
    }
}
