//! Robot description: which URDF, which gravity, and the tool on the flange
//! (the Pisa/IIT SoftHand), as read from `config/robot/*.toml`.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Matrix3, Translation3, UnitQuaternion, Vector3};
use serde::Deserialize;

use crate::config::{self, ConfigError, Validate, Validator};

/// Which hand is mounted; decides which edge of a stick the grasp goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Handedness {
    Right,
    Left,
}

/// A rigid transform as written in config: translation in metres and roll-pitch-yaw
/// in radians (URDF convention: R = Rz(yaw) Ry(pitch) Rx(roll)).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseConfig {
    pub xyz: [f64; 3],
    #[serde(default)]
    pub rpy: [f64; 3],
}

impl PoseConfig {
    pub fn isometry(&self) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(self.xyz[0], self.xyz[1], self.xyz[2]),
            UnitQuaternion::from_euler_angles(self.rpy[0], self.rpy[1], self.rpy[2]),
        )
    }
}

/// The tool on the flange. Its inertia is what the KUKA controller is told about
/// (it compensates its gravity); anything grasped is not, and appears as external load.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolConfig {
    pub name: String,
    /// kg
    pub mass: f64,
    /// Centre of mass in the flange frame, m.
    pub center_of_mass: [f64; 3],
    /// Inertia about the centre of mass, flange-aligned axes: [ixx, iyy, izz, ixy, ixz, iyz], kg m².
    pub inertia: [f64; 6],
    /// The TCP (palm frame): z out of the palm, x along the fingers.
    pub flange_from_palm: PoseConfig,
    /// Longest finger, m; also the interaction-field radius.
    pub finger_length: f64,
    /// Palm width, m; sticks must be narrower than this and longer than it.
    pub palm_width: f64,
    pub handedness: Handedness,
}

impl ToolConfig {
    pub fn flange_from_tcp(&self) -> Isometry3<f64> {
        self.flange_from_palm.isometry()
    }

    pub fn center_of_mass(&self) -> Vector3<f64> {
        Vector3::from(self.center_of_mass)
    }

    /// Inertia about the centre of mass as a symmetric matrix.
    pub fn inertia_matrix(&self) -> Matrix3<f64> {
        let [xx, yy, zz, xy, xz, yz] = self.inertia;
        Matrix3::new(xx, xy, xz, xy, yy, yz, xz, yz, zz)
    }
}

impl Validate for ToolConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("mass", self.mass, 0.0, 14.0, "kg");
        v.range_each("center_of_mass", &self.center_of_mass, -0.5, 0.5, "m");
        v.range_each("inertia", &self.inertia[..3], 0.0, 1.0, "kg m^2");
        v.range_each("inertia", &self.inertia[3..], -1.0, 1.0, "kg m^2");
        v.range_each(
            "flange_from_palm.xyz",
            &self.flange_from_palm.xyz,
            -0.5,
            0.5,
            "m",
        );
        v.range_each(
            "flange_from_palm.rpy",
            &self.flange_from_palm.rpy,
            -std::f64::consts::TAU,
            std::f64::consts::TAU,
            "rad",
        );
        v.range("finger_length", self.finger_length, 0.01, 0.3, "m");
        v.range("palm_width", self.palm_width, 0.02, 0.3, "m");
    }
}

/// `config/robot/*.toml`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// URDF file, relative to the robot config file.
    pub urdf: PathBuf,
    /// Link whose frame is the flange.
    pub flange_link: String,
    /// m/s², base frame.
    pub gravity: [f64; 3],
    pub tool: ToolConfig,
}

impl RobotConfig {
    /// Loads and validates a robot config; the URDF path becomes absolute.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let mut cfg: RobotConfig = config::load(path)?;
        cfg.urdf = config::resolve_relative(path, &cfg.urdf);
        Ok(cfg)
    }

    pub fn gravity(&self) -> Vector3<f64> {
        Vector3::from(self.gravity)
    }
}

impl Validate for RobotConfig {
    fn validate(&self, v: &mut Validator) {
        v.range_each("gravity", &self.gravity, -20.0, 20.0, "m/s^2");
        if self.flange_link.is_empty() {
            v.error("flange_link", "must name a link of the URDF");
        }
        v.nested("tool", &self.tool);
    }
}
