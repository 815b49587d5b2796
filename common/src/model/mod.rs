//! Rigid-body model of the 7-joint arm: forward kinematics, geometric Jacobians,
//! mass matrix (CRBA), Coriolis/centrifugal and gravity torques (RNEA), and the
//! operational-space quantities the impedance controller needs.
//!
//! The URDF is parsed once; afterwards every quantity lives in fixed-size nalgebra
//! types and no evaluation touches the heap, so the 1 kHz loop may call anything
//! here. The dynamics run in the base frame with spatial vectors taken about the
//! base origin: the joint screws are then simply `(z, o × z)` and composite
//! inertias are plain sums, which keeps CRBA and RNEA short.

mod dynamics;
mod load;
mod operational;
#[cfg(test)]
mod tests;

use nalgebra::{Isometry3, Matrix3, SMatrix, SVector, Vector3};

pub use load::ModelError;
pub use operational::{CARTESIAN_INERTIA_EIGEN_FLOOR, cartesian_inertia, jacobian_transpose_pinv};

/// Degrees of freedom of the arm.
pub const DOF: usize = 7;

pub type JointVector = SVector<f64, DOF>;
pub type JointMatrix = SMatrix<f64, DOF, DOF>;
/// Geometric Jacobian, base-aligned, linear rows (0..3) above angular rows (3..6).
pub type Jacobian = SMatrix<f64, 6, DOF>;

/// Inertia of a rigid body, expressed in that body's frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Inertia {
    /// kg
    pub mass: f64,
    /// Centre of mass, m.
    pub com: Vector3<f64>,
    /// Rotational inertia about the centre of mass, axes of the body frame, kg m².
    pub inertia_at_com: Matrix3<f64>,
}

impl Inertia {
    pub fn zero() -> Self {
        Inertia {
            mass: 0.0,
            com: Vector3::zeros(),
            inertia_at_com: Matrix3::zeros(),
        }
    }

    /// The same body described in another frame, given `other_from_body`.
    pub fn transformed(&self, other_from_body: &Isometry3<f64>) -> Inertia {
        let r = other_from_body.rotation.to_rotation_matrix();
        Inertia {
            mass: self.mass,
            com: other_from_body.transform_point(&self.com.into()).coords,
            inertia_at_com: r.matrix() * self.inertia_at_com * r.matrix().transpose(),
        }
    }

    /// Two bodies (in the same frame) welded into one.
    pub fn combined(&self, other: &Inertia) -> Inertia {
        let mass = self.mass + other.mass;
        if mass <= 0.0 {
            return Inertia {
                mass,
                com: Vector3::zeros(),
                inertia_at_com: self.inertia_at_com + other.inertia_at_com,
            };
        }
        let com = (self.com * self.mass + other.com * other.mass) / mass;
        let about_com = |b: &Inertia| b.inertia_at_com + parallel_axis(b.mass, &(b.com - com));
        Inertia {
            mass,
            com,
            inertia_at_com: about_com(self) + about_com(other),
        }
    }

    pub fn is_finite(&self) -> bool {
        self.mass.is_finite()
            && self.com.iter().all(|v| v.is_finite())
            && self.inertia_at_com.iter().all(|v| v.is_finite())
    }
}

/// Steiner term: inertia of a point mass `mass` at offset `d`.
fn parallel_axis(mass: f64, d: &Vector3<f64>) -> Matrix3<f64> {
    (Matrix3::identity() * d.norm_squared() - d * d.transpose()) * mass
}

/// Joint limits in URDF order (rad, rad/s, N m).
#[derive(Clone, Debug, PartialEq)]
pub struct JointLimits {
    pub lower: JointVector,
    pub upper: JointVector,
    pub velocity: JointVector,
    pub effort: JointVector,
}

/// Where a Jacobian is taken.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Frame {
    /// The tool centre point (the SoftHand's palm frame when loaded from config).
    Tcp,
    /// The URDF's flange link.
    Flange,
}

/// One revolute joint: where it sits on its parent link and which way it turns.
#[derive(Clone, Copy, Debug, PartialEq)]
struct JointData {
    /// Rotation of the joint frame (at q = 0) relative to the parent link.
    rotation: Matrix3<f64>,
    /// Joint origin in the parent link frame.
    translation: Vector3<f64>,
    /// Unit axis in the joint frame (which is also the child link frame).
    axis: Vector3<f64>,
}

/// The arm as a fixed-size kinematic chain with its inertias.
#[derive(Clone, Debug)]
pub struct RobotModel {
    joints: [JointData; DOF],
    /// Body i + 1 (the link moved by joint i), in its own frame; fixed URDF links
    /// and attached tools are already merged in.
    bodies: [Inertia; DOF],
    limits: JointLimits,
    gravity: Vector3<f64>,
    link7_from_flange: Isometry3<f64>,
    flange_from_tcp: Isometry3<f64>,
    /// Cached product, so the TCP costs one transform per evaluation.
    link7_from_tcp: Isometry3<f64>,
}

/// Everything the controller needs each cycle, filled by [`RobotModel::compute_all`].
#[derive(Clone, Debug, PartialEq)]
pub struct Terms {
    pub mass_matrix: JointMatrix,
    pub gravity: JointVector,
    /// C(q, q̇) q̇
    pub coriolis: JointVector,
    /// At the frame asked for.
    pub jacobian: Jacobian,
    /// base_from_flange
    pub flange: Isometry3<f64>,
    /// base_from_tcp
    pub tcp: Isometry3<f64>,
    /// base_from_link_i, i = 0..=7
    pub link_poses: [Isometry3<f64>; DOF + 1],
}

impl Default for Terms {
    fn default() -> Self {
        Terms {
            mass_matrix: JointMatrix::zeros(),
            gravity: JointVector::zeros(),
            coriolis: JointVector::zeros(),
            jacobian: Jacobian::zeros(),
            flange: Isometry3::identity(),
            tcp: Isometry3::identity(),
            link_poses: [Isometry3::identity(); DOF + 1],
        }
    }
}

impl RobotModel {
    pub fn limits(&self) -> &JointLimits {
        &self.limits
    }

    /// Gravitational acceleration in the base frame, m/s².
    pub fn gravity(&self) -> Vector3<f64> {
        self.gravity
    }

    pub fn flange_from_tcp(&self) -> &Isometry3<f64> {
        &self.flange_from_tcp
    }

    pub fn link7_from_flange(&self) -> &Isometry3<f64> {
        &self.link7_from_flange
    }

    pub fn set_tcp(&mut self, flange_from_tcp: Isometry3<f64>) {
        self.flange_from_tcp = flange_from_tcp;
        self.link7_from_tcp = self.link7_from_flange * flange_from_tcp;
    }

    /// Body `link` (1..=7) with everything merged into it, in its own frame.
    pub fn body_inertia(&self, link: usize) -> &Inertia {
        &self.bodies[link - 1]
    }

    /// Rigidly adds a body (tool, grasped object) to link 7.
    pub fn attach(&mut self, inertia_in_flange: &Inertia) {
        let in_link7 = inertia_in_flange.transformed(&self.link7_from_flange);
        self.bodies[DOF - 1] = self.bodies[DOF - 1].combined(&in_link7);
    }

    /// base_from_link_i for i = 0..=7 (link 0 is the base).
    pub fn link_poses(&self, q: &JointVector) -> [Isometry3<f64>; DOF + 1] {
        let k = self.kinematics(q);
        std::array::from_fn(|i| k.link_pose(i))
    }

    pub fn flange_pose(&self, q: &JointVector) -> Isometry3<f64> {
        self.kinematics(q).pose_on_link7(&self.link7_from_flange)
    }

    pub fn tcp_pose(&self, q: &JointVector) -> Isometry3<f64> {
        self.kinematics(q).pose_on_link7(&self.link7_from_tcp)
    }

    /// Geometric Jacobian at the frame's origin, base-aligned, linear rows first.
    pub fn jacobian(&self, q: &JointVector, frame: Frame) -> Jacobian {
        let k = self.kinematics(q);
        k.jacobian_at(&k.point_on_link7(self.link7_from(frame)))
    }

    /// Linear-velocity Jacobian of a point fixed on `link` (1..=7; 0, the base,
    /// gives zeros). Panics for `link` > 7, as an index out of range would.
    pub fn point_jacobian(
        &self,
        q: &JointVector,
        link: usize,
        point_in_link: &nalgebra::Point3<f64>,
    ) -> SMatrix<f64, 3, DOF> {
        assert!(link <= DOF, "link {link} does not exist (0..={DOF})");
        let k = self.kinematics(q);
        let p = k.position[link] + k.rotation[link] * point_in_link.coords;
        let mut j = SMatrix::<f64, 3, DOF>::zeros();
        for i in 0..link {
            j.set_column(i, &k.axis[i].cross(&(p - k.position[i + 1])));
        }
        j
    }

    fn link7_from(&self, frame: Frame) -> &Isometry3<f64> {
        match frame {
            Frame::Tcp => &self.link7_from_tcp,
            Frame::Flange => &self.link7_from_flange,
        }
    }
}
