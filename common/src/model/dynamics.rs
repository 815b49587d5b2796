//! Forward kinematics, CRBA and RNEA in the base frame.
//!
//! Spatial vectors are split into their angular and linear 3-vectors and taken
//! about the base origin: a motion is (ω, v) with v the velocity of the body point
//! passing through the origin, a force is (n, f) with n the moment about the origin.
//! Joint i's screw is then S_i = (z_i, o_i × z_i), and a body's spatial inertia is
//! (m, h = m c, I_O) with I_O its rotational inertia about the origin.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use super::{DOF, Frame, Jacobian, JointMatrix, JointVector, RobotModel, Terms};

/// Link frames and joint screws at one configuration, all in the base frame.
pub(super) struct Kinematics {
    /// base_from_link_i rotation, i = 0..=7.
    pub rotation: [Matrix3<f64>; DOF + 1],
    /// Origin of link i, i = 0..=7; link i's origin is joint i's position.
    pub position: [Vector3<f64>; DOF + 1],
    /// Joint i's unit axis (0-based joint index).
    pub axis: [Vector3<f64>; DOF],
    /// o_i × z_i: linear part of joint i's screw about the base origin.
    pub moment: [Vector3<f64>; DOF],
}

impl Kinematics {
    pub fn link_pose(&self, i: usize) -> Isometry3<f64> {
        isometry(&self.rotation[i], &self.position[i])
    }

    pub fn point_on_link7(&self, link7_from_frame: &Isometry3<f64>) -> Vector3<f64> {
        self.position[DOF] + self.rotation[DOF] * link7_from_frame.translation.vector
    }

    pub fn pose_on_link7(&self, link7_from_frame: &Isometry3<f64>) -> Isometry3<f64> {
        let r = self.rotation[DOF] * link7_from_frame.rotation.to_rotation_matrix().matrix();
        isometry(&r, &self.point_on_link7(link7_from_frame))
    }

    /// Geometric Jacobian of the point `p` (base frame) moving with link 7.
    pub fn jacobian_at(&self, p: &Vector3<f64>) -> Jacobian {
        let mut j = Jacobian::zeros();
        for i in 0..DOF {
            let z = &self.axis[i];
            // z × (p − o) = z × p + o × z
            let linear = z.cross(p) + self.moment[i];
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&linear);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(z);
        }
        j
    }
}

fn isometry(r: &Matrix3<f64>, p: &Vector3<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::from(*p),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(*r)),
    )
}

/// Rotation by `angle` about the unit vector `axis` (Rodrigues).
fn axis_rotation(axis: &Vector3<f64>, angle: f64) -> Matrix3<f64> {
    let (s, c) = angle.sin_cos();
    let t = 1.0 - c;
    let (x, y, z) = (axis.x, axis.y, axis.z);
    Matrix3::new(
        t * x * x + c,
        t * x * y - s * z,
        t * x * z + s * y,
        t * x * y + s * z,
        t * y * y + c,
        t * y * z - s * x,
        t * x * z - s * y,
        t * y * z + s * x,
        t * z * z + c,
    )
}

/// Spatial inertia of one body (or a composite) about the base origin.
#[derive(Clone, Copy)]
struct SpatialInertia {
    mass: f64,
    /// First moment m c.
    h: Vector3<f64>,
    /// Rotational inertia about the base origin.
    i_origin: Matrix3<f64>,
}

impl SpatialInertia {
    const ZERO: SpatialInertia = SpatialInertia {
        mass: 0.0,
        h: Vector3::new(0.0, 0.0, 0.0),
        i_origin: Matrix3::new(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    };

    /// Momentum (n, f) of the motion (ω, v).
    fn apply(&self, w: &Vector3<f64>, v: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
        (
            self.i_origin * w + self.h.cross(v),
            v * self.mass - self.h.cross(w),
        )
    }

    fn add(&self, other: &SpatialInertia) -> SpatialInertia {
        SpatialInertia {
            mass: self.mass + other.mass,
            h: self.h + other.h,
            i_origin: self.i_origin + other.i_origin,
        }
    }
}

impl RobotModel {
    pub(super) fn kinematics(&self, q: &JointVector) -> Kinematics {
        let mut k = Kinematics {
            rotation: [Matrix3::identity(); DOF + 1],
            position: [Vector3::zeros(); DOF + 1],
            axis: [Vector3::zeros(); DOF],
            moment: [Vector3::zeros(); DOF],
        };
        for (i, joint) in self.joints.iter().enumerate() {
            let parent = k.rotation[i];
            let base_from_joint = parent * joint.rotation;
            let origin = k.position[i] + parent * joint.translation;
            let axis = base_from_joint * joint.axis;
            k.position[i + 1] = origin;
            k.axis[i] = axis;
            k.moment[i] = origin.cross(&axis);
            k.rotation[i + 1] = base_from_joint * axis_rotation(&joint.axis, q[i]);
        }
        k
    }

    fn spatial_inertias(&self, k: &Kinematics) -> [SpatialInertia; DOF] {
        std::array::from_fn(|i| {
            let body = &self.bodies[i];
            let r = &k.rotation[i + 1];
            let c = k.position[i + 1] + r * body.com;
            let at_com = r * body.inertia_at_com * r.transpose();
            SpatialInertia {
                mass: body.mass,
                h: c * body.mass,
                i_origin: at_com + super::parallel_axis(body.mass, &c),
            }
        })
    }

    /// Composite inertia of bodies i..7 for each i.
    fn composites(bodies: &[SpatialInertia; DOF]) -> [SpatialInertia; DOF] {
        let mut c = [SpatialInertia::ZERO; DOF];
        let mut acc = SpatialInertia::ZERO;
        for i in (0..DOF).rev() {
            acc = acc.add(&bodies[i]);
            c[i] = acc;
        }
        c
    }

    /// CRBA: M_ji = S_jᵀ (I^c_i S_i) for j ≤ i.
    fn crba(k: &Kinematics, composites: &[SpatialInertia; DOF]) -> JointMatrix {
        let mut m = JointMatrix::zeros();
        for i in 0..DOF {
            let (n, f) = composites[i].apply(&k.axis[i], &k.moment[i]);
            for j in 0..=i {
                let mji = k.axis[j].dot(&n) + k.moment[j].dot(&f);
                m[(j, i)] = mji;
                m[(i, j)] = mji;
            }
        }
        m
    }

    /// g(q) from the composites: each joint carries the weight of everything
    /// outboard of it, so no second pass over the bodies is needed.
    fn gravity_from_composites(
        &self,
        k: &Kinematics,
        composites: &[SpatialInertia; DOF],
    ) -> JointVector {
        let up = -self.gravity;
        JointVector::from_fn(|i, _| {
            let c = &composites[i];
            k.axis[i].dot(&c.h.cross(&up)) + k.moment[i].dot(&(up * c.mass))
        })
    }

    /// RNEA: τ = M q̈ + C q̇ + (gravity term for `gravity`).
    fn rnea(
        k: &Kinematics,
        bodies: &[SpatialInertia; DOF],
        qd: &JointVector,
        qdd: &JointVector,
        gravity: &Vector3<f64>,
    ) -> JointVector {
        let (mut w, mut v) = (Vector3::zeros(), Vector3::zeros());
        // A uniform field is the same as accelerating the base upwards.
        let (mut dw, mut dv) = (Vector3::zeros(), -gravity);
        let mut forces = [(Vector3::zeros(), Vector3::zeros()); DOF];
        for i in 0..DOF {
            let (z, s) = (&k.axis[i], &k.moment[i]);
            // Velocity-product term (V_{i-1} × S_i) q̇_i, spatial motion cross product.
            dw += z * qdd[i] + w.cross(z) * qd[i];
            dv += s * qdd[i] + (w.cross(s) + v.cross(z)) * qd[i];
            w += z * qd[i];
            v += s * qd[i];
            let (n_mom, f_mom) = bodies[i].apply(&w, &v);
            let (n_acc, f_acc) = bodies[i].apply(&dw, &dv);
            forces[i] = (
                n_acc + w.cross(&n_mom) + v.cross(&f_mom),
                f_acc + w.cross(&f_mom),
            );
        }
        let mut tau = JointVector::zeros();
        let (mut n, mut f) = (Vector3::zeros(), Vector3::zeros());
        for i in (0..DOF).rev() {
            n += forces[i].0;
            f += forces[i].1;
            tau[i] = k.axis[i].dot(&n) + k.moment[i].dot(&f);
        }
        tau
    }

    /// Mass matrix (CRBA).
    pub fn mass_matrix(&self, q: &JointVector) -> JointMatrix {
        let k = self.kinematics(q);
        let composites = Self::composites(&self.spatial_inertias(&k));
        Self::crba(&k, &composites)
    }

    /// g(q), the torque that holds the arm still against gravity.
    pub fn gravity_torque(&self, q: &JointVector) -> JointVector {
        let k = self.kinematics(q);
        let composites = Self::composites(&self.spatial_inertias(&k));
        self.gravity_from_composites(&k, &composites)
    }

    /// C(q, q̇) q̇, the Coriolis and centrifugal torques.
    pub fn coriolis_torque(&self, q: &JointVector, qd: &JointVector) -> JointVector {
        let k = self.kinematics(q);
        let bodies = self.spatial_inertias(&k);
        Self::rnea(&k, &bodies, qd, &JointVector::zeros(), &Vector3::zeros())
    }

    /// τ = M(q) q̈ + C(q, q̇) q̇ + g(q) (RNEA with gravity).
    pub fn inverse_dynamics(
        &self,
        q: &JointVector,
        qd: &JointVector,
        qdd: &JointVector,
    ) -> JointVector {
        let k = self.kinematics(q);
        let bodies = self.spatial_inertias(&k);
        Self::rnea(&k, &bodies, qd, qdd, &self.gravity)
    }

    /// Mass matrix, gravity, C q̇, Jacobian at `frame` and all poses from one
    /// forward pass, written into `out`.
    pub fn compute_all(&self, q: &JointVector, qd: &JointVector, frame: Frame, out: &mut Terms) {
        let k = self.kinematics(q);
        let bodies = self.spatial_inertias(&k);
        let composites = Self::composites(&bodies);
        out.mass_matrix = Self::crba(&k, &composites);
        out.gravity = self.gravity_from_composites(&k, &composites);
        out.coriolis = Self::rnea(&k, &bodies, qd, &JointVector::zeros(), &Vector3::zeros());
        out.jacobian = k.jacobian_at(&k.point_on_link7(self.link7_from(frame)));
        out.flange = k.pose_on_link7(&self.link7_from_flange);
        out.tcp = k.pose_on_link7(&self.link7_from_tcp);
        for (i, pose) in out.link_poses.iter_mut().enumerate() {
            *pose = k.link_pose(i);
        }
    }
}
