//! A stick of debris: a capsule or cylinder as a free rigid body.
//!
//! The body frame sits at the centre of mass with z along the stick's axis.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::scenario::{Placement, StickShape, StickSpec, lean_direction};

#[derive(Debug, Clone)]
pub struct Stick {
    pub name: String,
    pub shape: StickShape,
    /// End to end, m.
    pub length: f64,
    pub radius: f64,
    pub mass: f64,
    pub friction: f64,
    /// base_from_stick (centre of mass, z along the axis).
    pub pose: Isometry3<f64>,
    pub velocity: Vector3<f64>,
    pub angular_velocity: Vector3<f64>,
}

impl Stick {
    /// The stick as the scenario places it: touching floor (and wall), not penetrating.
    pub fn from_spec(spec: &StickSpec, wall_x: f64) -> Self {
        let mut stick = Stick {
            name: spec.name.clone(),
            shape: spec.shape,
            length: spec.length,
            radius: spec.radius,
            mass: spec.mass,
            friction: spec.friction,
            pose: Isometry3::identity(),
            velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
        };
        let tilt = match spec.placement {
            Placement::Standing => 0.0,
            Placement::Leaning => {
                // The horizontal extent from the floor contact to the wall contact grows
                // with the tilt; bisect for the one that spans foot → wall.
                let span = wall_x - spec.foot[0];
                let (mut lo, mut hi) = (0.0, std::f64::consts::FRAC_PI_2);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    let u = lean_direction(mid, spec.yaw_deg);
                    let reach =
                        stick.support(&u, &Vector3::x()).x - stick.support(&u, &-Vector3::z()).x;
                    if reach < span {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                0.5 * (lo + hi)
            }
        };
        let axis = lean_direction(tilt, spec.yaw_deg);
        let lowest = stick.support(&axis, &-Vector3::z());
        let centre = Vector3::new(spec.foot[0], spec.foot[1], 0.0) - lowest;
        stick.pose = Isometry3::from_parts(
            Translation3::from(centre),
            UnitQuaternion::rotation_between(&Vector3::z(), &axis)
                .unwrap_or_else(UnitQuaternion::identity),
        );
        stick
    }

    /// The point farthest along `dir` of the stick centred at the origin with axis `axis`.
    fn support(&self, axis: &Vector3<f64>, dir: &Vector3<f64>) -> Vector3<f64> {
        let half = self.length / 2.0;
        match self.shape {
            StickShape::Capsule => {
                let seg = half - self.radius;
                axis * seg * axis.dot(dir).signum() + dir * self.radius
            }
            StickShape::Cylinder => {
                let radial = dir - axis * axis.dot(dir);
                let radial = radial.try_normalize(1e-12).unwrap_or_else(Vector3::zeros);
                axis * half * axis.dot(dir).signum() + radial * self.radius
            }
        }
    }

    /// Body-frame inertia about the centre of mass (solid cylinder; the caps of a
    /// capsule change it by a few per cent).
    pub fn inertia_body(&self) -> Matrix3<f64> {
        let (m, r, l) = (self.mass, self.radius, self.length);
        let across = m * (3.0 * r * r + l * l) / 12.0;
        Matrix3::from_diagonal(&Vector3::new(across, across, 0.5 * m * r * r))
    }

    pub fn inertia_world(&self) -> Matrix3<f64> {
        let r = self.pose.rotation.to_rotation_matrix();
        r.matrix() * self.inertia_body() * r.matrix().transpose()
    }

    /// Axis end points (the capsule's segment, or the cylinder's cap centres), world.
    pub fn axis_points(&self) -> (Point3<f64>, Point3<f64>) {
        let half = match self.shape {
            StickShape::Capsule => self.length / 2.0 - self.radius,
            StickShape::Cylinder => self.length / 2.0,
        };
        (
            self.pose * Point3::new(0.0, 0.0, -half),
            self.pose * Point3::new(0.0, 0.0, half),
        )
    }

    pub fn point_velocity(&self, p: &Vector3<f64>) -> Vector3<f64> {
        self.velocity
            + self
                .angular_velocity
                .cross(&(p - self.pose.translation.vector))
    }

    /// Semi-implicit Euler under the summed contact force and torque (about the centre of mass).
    pub fn integrate(
        &mut self,
        dt: f64,
        gravity: &Vector3<f64>,
        force: &Vector3<f64>,
        torque: &Vector3<f64>,
    ) {
        self.velocity += (force / self.mass + gravity) * dt;
        let inertia = self.inertia_world();
        let gyroscopic = self
            .angular_velocity
            .cross(&(inertia * self.angular_velocity));
        if let Some(inv) = inertia.try_inverse() {
            self.angular_velocity += inv * (torque - gyroscopic) * dt;
        }
        self.pose.translation.vector += self.velocity * dt;
        self.pose.rotation =
            UnitQuaternion::from_scaled_axis(self.angular_velocity * dt) * self.pose.rotation;
        self.pose.rotation.renormalize();
    }

    pub fn kinetic_energy(&self) -> f64 {
        0.5 * self.mass * self.velocity.norm_squared()
            + 0.5
                * self
                    .angular_velocity
                    .dot(&(self.inertia_world() * self.angular_velocity))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::scenario::StickSpec;

    fn spec(shape: StickShape) -> StickSpec {
        StickSpec {
            name: "s".into(),
            shape,
            length: 1.1,
            radius: 0.02,
            mass: 2.0,
            friction: 0.6,
            foot: [0.55, 0.0],
            placement: Placement::Leaning,
            yaw_deg: 5.0,
        }
    }

    #[test]
    fn leaning_stick_touches_floor_at_foot_and_wall() {
        for shape in [StickShape::Capsule, StickShape::Cylinder] {
            let s = Stick::from_spec(&spec(shape), 0.8);
            let axis = s.pose.rotation * Vector3::z();
            let c = s.pose.translation.vector;
            let low = c + s.support(&axis, &-Vector3::z());
            let wall = c + s.support(&axis, &Vector3::x());
            assert!(
                low.z.abs() < 1e-9 && (low.x - 0.55).abs() < 1e-9,
                "{shape:?} {low}"
            );
            assert!((wall.x - 0.8).abs() < 1e-6, "{shape:?} {wall}");
            let top = s.axis_points().1;
            assert!(top.z > 0.9 && top.z < 1.1, "{shape:?} top {top}");
        }
    }
}
