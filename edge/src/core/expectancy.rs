//! Interaction expectancy, eq. 9: I_e = I_m ∧ I_f.
//!
//! I_m comes from the state machine. I_f is whether the TCP lies inside the
//! interaction field, a cylinder around the stick's axis, tested every cycle with
//! parry3d. From the grasp until the release the field is carried by the hand (it
//! follows the stick); after the release it stays where the stick was let go.
//! Without a field I_f is false, never undefined.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::math::{Pose, Rotation, Vector};
use parry3d::query::PointQuery;
use parry3d::shape::Cylinder;

use common::geometry::InteractionField;

/// Eq. 9.
pub fn interaction_expectancy(fsm_value: bool, field_value: bool) -> bool {
    fsm_value && field_value
}

#[derive(Debug, Clone, Copy)]
enum Placement {
    /// base_from_field
    Fixed(Isometry3<f64>),
    /// tcp_from_field, while the hand carries the stick.
    Carried(Isometry3<f64>),
}

/// The interaction field of the active target, if any.
#[derive(Debug, Clone, Copy)]
pub struct FieldTracker {
    field: Option<(Cylinder, Placement)>,
}

impl Default for FieldTracker {
    fn default() -> Self {
        Self::new()
    }
}

impl FieldTracker {
    pub fn new() -> Self {
        FieldTracker { field: None }
    }

    /// Replaces the field (a new target, or none).
    pub fn set(&mut self, field: Option<&InteractionField>) {
        self.field = field.map(|f| {
            let axis = f.p1() - f.p0();
            let length = axis.norm();
            let center = f.p0() + axis * 0.5;
            // parry's cylinder runs along its local y axis.
            let rotation =
                UnitQuaternion::rotation_between(&Vector3::y(), &axis).unwrap_or_else(|| {
                    UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
                });
            let shape = Cylinder::new((length * 0.5) as f32, f.radius as f32);
            (
                shape,
                Placement::Fixed(Isometry3::from_parts(
                    Translation3::from(center.coords),
                    rotation,
                )),
            )
        });
    }

    /// The hand holds the stick: from now on the field moves with the TCP.
    pub fn attach(&mut self, base_from_tcp: &Isometry3<f64>) {
        if let Some((_, placement)) = &mut self.field
            && let Placement::Fixed(base_from_field) = *placement
        {
            *placement = Placement::Carried(base_from_tcp.inverse() * base_from_field);
        }
    }

    /// The hand let go: the field stays where the stick is now.
    pub fn release(&mut self, base_from_tcp: &Isometry3<f64>) {
        if let Some((_, placement)) = &mut self.field
            && let Placement::Carried(tcp_from_field) = *placement
        {
            *placement = Placement::Fixed(base_from_tcp * tcp_from_field);
        }
    }

    pub fn is_carried(&self) -> bool {
        matches!(self.field, Some((_, Placement::Carried(_))))
    }

    /// base_from_field now, for display and records.
    pub fn pose(&self, base_from_tcp: &Isometry3<f64>) -> Option<Isometry3<f64>> {
        self.field.map(|(_, placement)| match placement {
            Placement::Fixed(p) => p,
            Placement::Carried(tcp_from_field) => base_from_tcp * tcp_from_field,
        })
    }

    /// I_f: the TCP is inside the field.
    pub fn contains_tcp(&self, base_from_tcp: &Isometry3<f64>) -> bool {
        let (Some((shape, _)), Some(pose)) = (self.field, self.pose(base_from_tcp)) else {
            return false;
        };
        let p: Point3<f64> = base_from_tcp.translation.vector.into();
        shape.contains_point(&to_parry(&pose), to_vector(&p.coords))
    }
}

fn to_vector(v: &Vector3<f64>) -> Vector {
    Vector::new(v.x as f32, v.y as f32, v.z as f32)
}

fn to_parry(pose: &Isometry3<f64>) -> Pose {
    let q = pose.rotation.quaternion();
    Pose::from_parts(
        to_vector(&pose.translation.vector),
        Rotation::from_xyzw(q.i as f32, q.j as f32, q.k as f32, q.w as f32),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field() -> InteractionField {
        InteractionField {
            p0: [0.7, 0.0, 0.0],
            p1: [0.8, 0.0, 1.0],
            radius: 0.1,
        }
    }

    fn at(x: f64, y: f64, z: f64) -> Isometry3<f64> {
        Isometry3::translation(x, y, z)
    }

    #[test]
    fn no_field_means_no_interaction() {
        let t = FieldTracker::new();
        assert!(!t.contains_tcp(&at(0.75, 0.0, 0.5)));
    }

    #[test]
    fn inside_and_outside_a_slanted_cylinder() {
        let mut t = FieldTracker::new();
        t.set(Some(&field()));
        assert!(t.contains_tcp(&at(0.75, 0.0, 0.5)));
        assert!(t.contains_tcp(&at(0.75, 0.09, 0.5)));
        assert!(!t.contains_tcp(&at(0.75, 0.11, 0.5)));
        assert!(!t.contains_tcp(&at(0.75, 0.0, 1.2)), "beyond the cap");
        assert!(!t.contains_tcp(&at(0.5, 0.0, 0.5)));
        t.set(None);
        assert!(!t.contains_tcp(&at(0.75, 0.0, 0.5)));
    }

    #[test]
    fn carried_field_follows_the_hand_until_released() {
        let mut t = FieldTracker::new();
        t.set(Some(&field()));
        let grasp = Isometry3::from_parts(
            Translation3::new(0.75, 0.05, 0.5),
            UnitQuaternion::from_euler_angles(0.0, 0.4, 0.0),
        );
        t.attach(&grasp);
        assert!(t.is_carried());
        let moved = Isometry3::from_parts(
            Translation3::new(0.3, 0.5, 0.9),
            UnitQuaternion::from_euler_angles(0.3, 0.1, 1.0),
        );
        assert!(t.contains_tcp(&moved), "the stick is in the hand");
        t.release(&moved);
        assert!(t.contains_tcp(&moved));
        let axis = t.pose(&moved).expect("field").rotation * Vector3::y();
        let away = axis.cross(&Vector3::x()).normalize() * 0.3;
        assert!(!t.contains_tcp(&(Isometry3::translation(away.x, away.y, away.z) * moved)));
    }

    #[test]
    fn expectancy_is_the_and_of_both() {
        assert!(interaction_expectancy(true, true));
        assert!(!interaction_expectancy(true, false));
        assert!(!interaction_expectancy(false, true));
        assert!(!interaction_expectancy(false, false));
    }
}
