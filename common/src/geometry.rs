//! Geometry the station and the edge exchange: grasp frames, interaction fields,
//! targets. The JSON form is the one `sim --ground-truth-targets` writes,
//! `edge --targets` reads and `station perceive --json` prints.

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::robot::{Handedness, ToolConfig};

/// A plane n·p + offset = 0, |n| = 1, base frame: the wall and the floor as the
/// simulator draws them and as perception finds them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    pub fn through(point: Vector3<f64>, normal: Vector3<f64>) -> Self {
        Plane {
            normal,
            offset: -normal.dot(&point),
        }
    }

    /// The wall x = `x`, its normal toward the robot (−x).
    pub fn wall(x: f64) -> Self {
        Plane {
            normal: -Vector3::x(),
            offset: x,
        }
    }

    /// The floor z = 0, normal up.
    pub fn floor() -> Self {
        Plane {
            normal: Vector3::z(),
            offset: 0.0,
        }
    }

    pub fn signed_distance(&self, p: &Vector3<f64>) -> f64 {
        self.normal.dot(p) + self.offset
    }

    pub fn flipped(&self) -> Self {
        Plane {
            normal: -self.normal,
            offset: -self.offset,
        }
    }

    /// The same plane with its normal on the side of `viewpoint`.
    pub fn facing(&self, viewpoint: &Vector3<f64>) -> Self {
        if self.signed_distance(viewpoint) < 0.0 {
            self.flipped()
        } else {
            *self
        }
    }

    /// f32 coefficients for the per-point loops.
    pub fn coefficients(&self) -> [f32; 4] {
        [
            self.normal.x as f32,
            self.normal.y as f32,
            self.normal.z as f32,
            self.offset as f32,
        ]
    }
}

/// What of the hand decides a target: sticks must be longer and narrower than the
/// palm, the interaction field's radius is the finger length, and the grasp goes
/// to the stick's edge on the hand's side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hand {
    /// m
    pub palm_width: f64,
    /// m
    pub finger_length: f64,
    pub handedness: Handedness,
}

impl From<&ToolConfig> for Hand {
    fn from(tool: &ToolConfig) -> Self {
        Hand {
            palm_width: tool.palm_width,
            finger_length: tool.finger_length,
            handedness: tool.handedness,
        }
    }
}

impl Hand {
    /// Which way along [`wall_right`] the grasp edge lies: +1 for a right hand.
    pub fn side(&self) -> f64 {
        match self.handedness {
            Handedness::Right => 1.0,
            Handedness::Left => -1.0,
        }
    }
}

/// (−n_w) × ẑ, unit: the robot's right when it faces a wall whose normal `n_w`
/// points toward it.
pub fn wall_right(wall_normal: &Vector3<f64>) -> Vector3<f64> {
    let r = (-wall_normal).cross(&Vector3::z());
    r.try_normalize(1e-9).unwrap_or_else(Vector3::y)
}

/// From a stick's axis to the right-most (`side` = 1) or left-most (−1) point of
/// its horizontal cross-section at the grasp height, an ellipse when the stick is
/// tilted: where the fingers close. The simulator's true targets and perception
/// both grasp there.
///
/// With h₁ = `right`, h₂ = ẑ × h₁ and b = (a·h₁, a·h₂), the section is
/// uᵀ(I − bbᵀ)u = r², (I − bbᵀ)⁻¹ = I + bbᵀ/a_z², and the extreme along h₁ is
/// u = r M⁻¹h₁ / √(h₁ᵀM⁻¹h₁).
pub fn grasp_edge_offset(
    axis: &Vector3<f64>,
    right: &Vector3<f64>,
    radius: f64,
    side: f64,
) -> Vector3<f64> {
    let h2 = Vector3::z().cross(right);
    let (b1, b2) = (axis.dot(right), axis.dot(&h2));
    let az2 = axis.z.powi(2).max(1e-6);
    let (m1, m2) = (1.0 + b1 * b1 / az2, b1 * b2 / az2);
    (right * m1 + h2 * m2) * (side * radius / m1.sqrt())
}

/// A grasp frame in the robot base frame: x along the stick pointing up,
/// y = n_wall × x, z = x × y (the palm's approach direction is +z).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspFrame {
    pub position: [f64; 3],
    pub x_axis: [f64; 3],
    pub y_axis: [f64; 3],
    pub z_axis: [f64; 3],
}

impl GraspFrame {
    /// base_from_grasp.
    pub fn isometry(&self) -> Isometry3<f64> {
        let m = Matrix3::from_columns(&[
            Vector3::from(self.x_axis),
            Vector3::from(self.y_axis),
            Vector3::from(self.z_axis),
        ]);
        let rotation = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
        Isometry3::from_parts(Translation3::from(Vector3::from(self.position)), rotation)
    }

    pub fn from_isometry(pose: &Isometry3<f64>) -> Self {
        let r = pose.rotation.to_rotation_matrix();
        let col = |i: usize| -> [f64; 3] { r.matrix().column(i).into_owned().into() };
        GraspFrame {
            position: pose.translation.vector.into(),
            x_axis: col(0),
            y_axis: col(1),
            z_axis: col(2),
        }
    }

    /// Axes unit length and mutually orthogonal within `tol`, all values finite.
    pub fn check(&self, tol: f64) -> Result<(), GeometryError> {
        let all = self
            .position
            .iter()
            .chain(&self.x_axis)
            .chain(&self.y_axis)
            .chain(&self.z_axis);
        if all.into_iter().any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite("grasp"));
        }
        let (x, y, z) = (
            Vector3::from(self.x_axis),
            Vector3::from(self.y_axis),
            Vector3::from(self.z_axis),
        );
        let unit = [x.norm(), y.norm(), z.norm()]
            .iter()
            .all(|n| (n - 1.0).abs() < tol);
        let orthogonal = x.dot(&y).abs() < tol && y.dot(&z).abs() < tol && x.dot(&z).abs() < tol;
        let right_handed = (x.cross(&y) - z).norm() < 10.0 * tol;
        if unit && orthogonal && right_handed {
            Ok(())
        } else {
            Err(GeometryError::NotOrthonormal)
        }
    }
}

/// A cylinder around a stick's axis: the TCP inside it means an interaction with
/// that stick is expected (I_f of eq. 9).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InteractionField {
    pub p0: [f64; 3],
    pub p1: [f64; 3],
    pub radius: f64,
}

impl InteractionField {
    pub fn p0(&self) -> Point3<f64> {
        Point3::from(self.p0)
    }
    pub fn p1(&self) -> Point3<f64> {
        Point3::from(self.p1)
    }

    pub fn check(&self) -> Result<(), GeometryError> {
        if self.p0.iter().chain(&self.p1).any(|v| !v.is_finite()) || !self.radius.is_finite() {
            return Err(GeometryError::NonFinite("field"));
        }
        if self.radius <= 0.0 || (self.p1() - self.p0()).norm() <= 0.0 {
            return Err(GeometryError::DegenerateField);
        }
        Ok(())
    }
}

/// One graspable stick as perception (or ground truth) reports it, base frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Target {
    pub grasp: GraspFrame,
    pub field: InteractionField,
    /// m
    pub length: f64,
    /// 0..1
    pub confidence: f64,
    /// 1-σ position uncertainty of the grasp point, m; bounds the Adjust travel.
    pub uncertainty_m: f64,
    /// Points of the cluster it was fitted to (0 for ground truth).
    #[serde(default)]
    pub points: u32,
}

impl Target {
    pub fn check(&self) -> Result<(), GeometryError> {
        self.grasp.check(1e-6)?;
        self.field.check()?;
        if !(0.0..=1.0).contains(&self.confidence) {
            return Err(GeometryError::OutOfRange("confidence"));
        }
        if !(self.uncertainty_m.is_finite() && self.uncertainty_m >= 0.0) {
            return Err(GeometryError::OutOfRange("uncertainty_m"));
        }
        if !(self.length.is_finite() && self.length > 0.0) {
            return Err(GeometryError::OutOfRange("length"));
        }
        Ok(())
    }
}

/// A set of targets from one camera frame, ordered as they should be removed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSet {
    /// Robot time of the camera frame the targets come from, ns.
    pub frame_stamp_ns: u64,
    /// Who produced them, e.g. "ground-truth" or "perception".
    pub source: String,
    pub targets: Vec<Target>,
}

impl TargetSet {
    pub fn from_json(text: &str) -> Result<Self, GeometryError> {
        let set: TargetSet =
            serde_json::from_str(text).map_err(|e| GeometryError::Json(e.to_string()))?;
        for t in &set.targets {
            t.check()?;
        }
        Ok(set)
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    #[error("{0} has a non-finite value")]
    NonFinite(&'static str),
    #[error("grasp axes are not an orthonormal right-handed frame")]
    NotOrthonormal,
    #[error("interaction field has zero length or non-positive radius")]
    DegenerateField,
    #[error("{0} is out of range")]
    OutOfRange(&'static str),
    #[error("target JSON: {0}")]
    Json(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grasp_frame_isometry_round_trip() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.6, -0.1, 0.4),
            UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1),
        );
        let g = GraspFrame::from_isometry(&pose);
        g.check(1e-9).unwrap();
        let back = g.isometry();
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&pose.rotation) < 1e-9);
    }

    #[test]
    fn skewed_axes_are_rejected() {
        let mut g = GraspFrame::from_isometry(&Isometry3::identity());
        g.y_axis = [0.1, 1.0, 0.0];
        assert_eq!(g.check(1e-6), Err(GeometryError::NotOrthonormal));
        g.y_axis = [f64::NAN, 1.0, 0.0];
        assert_eq!(g.check(1e-6), Err(GeometryError::NonFinite("grasp")));
    }
}
