//! The self-tuning Cartesian impedance controller (paper eqs. 3–8, 10): one cycle's
//! operational-space quantities, and the torque τ = Jᵀ F_c + τ_null.

pub mod impedance;
pub mod nullspace;
pub mod selftune;
pub mod trajectory;

use nalgebra::{Cholesky, Const, Isometry3, Matrix6, Vector6};

use common::model::{
    CARTESIAN_INERTIA_EIGEN_FLOOR, Jacobian, JointVector, Terms, jacobian_transpose_pinv,
};

use trajectory::PoseSample;

/// Quantities derived once per cycle from the model terms.
#[derive(Debug, Clone)]
pub struct Operational {
    /// Λ
    pub inertia: Matrix6<f64>,
    /// Λ*, Λ*² = Λ
    pub inertia_root: Matrix6<f64>,
    pub mass_cholesky: Cholesky<f64, Const<7>>,
    /// Eq. 10: F_ext = J^{+T} τ_ext.
    pub f_ext: Vector6<f64>,
    /// Ẋ_a = J q̇
    pub twist: Vector6<f64>,
}

impl Operational {
    /// `None` when M is not positive definite (a non-finite or broken model).
    pub fn new(
        terms: &Terms,
        qd: &JointVector,
        tau_ext: &JointVector,
        pinv_damping: f64,
    ) -> Option<Self> {
        let mass_cholesky = terms.mass_matrix.cholesky()?;
        let j = &terms.jacobian;
        let mobility = j * mass_cholesky.solve(&j.transpose());
        let (inertia, inertia_root) =
            impedance::inertia_and_root(&mobility, CARTESIAN_INERTIA_EIGEN_FLOOR);
        Some(Operational {
            inertia,
            inertia_root,
            mass_cholesky,
            f_ext: jacobian_transpose_pinv(j, pinv_damping) * tau_ext,
            twist: j * qd,
        })
    }
}

/// Gains of one cycle.
#[derive(Debug, Clone, Copy)]
pub struct Gains<'a> {
    /// K_c diagonal.
    pub stiffness: &'a Vector6<f64>,
    pub damping_ratio: f64,
    pub nullspace_stiffness: f64,
    pub nullspace_damping: f64,
    pub nullspace_max_error: f64,
    pub preferred: &'a JointVector,
}

/// The commanded overlay torque and the D_c it used.
#[derive(Debug, Clone, Copy)]
pub struct Command {
    pub tau: JointVector,
    pub damping: Matrix6<f64>,
    /// X_d − X_a
    pub error: Vector6<f64>,
}

/// τ = Jᵀ (K_c (X_d − X_a) + D_c (Ẋ_d − Ẋ_a)) + N τ₀ (eqs. 2, 3, 8).
pub fn torque(
    jacobian: &Jacobian,
    op: &Operational,
    q: &JointVector,
    qd: &JointVector,
    x_a: &Isometry3<f64>,
    desired: &PoseSample,
    gains: &Gains,
) -> Command {
    let error = impedance::pose_error(&desired.pose, x_a);
    let damping = impedance::damping(gains.stiffness, &op.inertia_root, gains.damping_ratio);
    let wrench = impedance::wrench(
        gains.stiffness,
        &damping,
        &error,
        &(desired.twist - op.twist),
    );
    let null = nullspace::posture_torque(
        q,
        qd,
        gains.preferred,
        gains.nullspace_stiffness,
        gains.nullspace_damping,
        gains.nullspace_max_error,
        jacobian,
        &op.inertia,
        &op.mass_cholesky,
    );
    Command {
        tau: jacobian.transpose() * wrench + null,
        damping,
        error,
    }
}
