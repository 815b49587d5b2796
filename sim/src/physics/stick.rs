//! A stick of debris: a capsule or cylinder as a free rigid body.
//!
//! The body frame sits at the centre of mass with z along the stick's axis.

use nalgebra::{Isometry3, Matrix3, Point3, Translation3, UnitQuaternion, Vector3};

use crate::scene::scenario::{Placement, StickShape, StickSpec, lean_direction};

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

    /// Semi-implicit Euler under the summed contact force and torque (about the
    /// centre of mass). The torque steps the angular momentum, and the rotation
    /// between torques is the torque-free motion of a symmetric top, exact: the
    /// axis precesses about the momentum at |L|/I_across while the stick spins
    /// about its own axis. Stepping the velocity with the explicit gyroscopic
    /// term instead gains energy every step on a body whose axial inertia is a
    /// thousandth of its transverse one, until a tumbling stick's spin runs away.
    pub fn integrate(
        &mut self,
        dt: f64,
        gravity: &Vector3<f64>,
        force: &Vector3<f64>,
        torque: &Vector3<f64>,
    ) {
        self.velocity += (force / self.mass + gravity) * dt;
        self.pose.translation.vector += self.velocity * dt;
        let body = self.inertia_body();
        let (across, axial) = (body[(0, 0)], body[(2, 2)]);
        let momentum = self.inertia_world() * self.angular_velocity + torque * dt;
        let axis = self.pose.rotation * Vector3::z();
        // ω = L / I_across + s (1 − I_axial / I_across) a, s = L·a / I_axial.
        let spin = momentum.dot(&axis) / axial * (1.0 - axial / across);
        let precession = UnitQuaternion::from_scaled_axis(momentum / across * dt);
        let own = UnitQuaternion::from_scaled_axis(Vector3::z() * spin * dt);
        self.pose.rotation = precession * self.pose.rotation * own;
        self.pose.rotation.renormalize();
        self.angular_velocity = momentum / across + self.pose.rotation * Vector3::z() * spin;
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
    use crate::scene::scenario::StickSpec;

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
    fn a_thin_stick_tumbling_freely_keeps_its_energy_and_momentum() {
        let mut s = Stick::from_spec(&spec(StickShape::Cylinder), 0.8);
        // Spinning fast about its own axis and tumbling: the case that ran away.
        s.angular_velocity = s.pose.rotation * Vector3::new(3.0, 0.0, 40.0);
        let momentum = |s: &Stick| s.inertia_world() * s.angular_velocity;
        let (e0, l0) = (s.kinetic_energy(), momentum(&s));
        let dt = 1.0 / 5000.0;
        for _ in 0..50_000 {
            s.integrate(dt, &Vector3::zeros(), &Vector3::zeros(), &Vector3::zeros());
        }
        let (e1, l1) = (s.kinetic_energy(), momentum(&s));
        assert!((e1 - e0).abs() < 1e-6 * e0, "energy {e0} -> {e1}");
        assert!((l1 - l0).norm() < 1e-6 * l0.norm(), "momentum {l0} -> {l1}");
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
