//! The secondary task: a constant joint stiffness K_n toward a preferred posture,
//! projected with the dynamically consistent nullspace projector
//! N = I − Jᵀ Λ J M⁻¹ (Dietrich, Ott, Albu-Schäffer 2015), so it produces no
//! acceleration of the TCP.

use nalgebra::{Cholesky, Const, Matrix6};

use common::model::{Jacobian, JointVector};

/// N τ₀ for τ₀ = K_n sat(q_pref − q) − D_n q̇. The posture error is saturated per
/// joint at `max_error` so a start far from the preferred posture pulls gently
/// instead of whipping the arm through the nullspace.
#[allow(clippy::too_many_arguments)]
pub fn posture_torque(
    q: &JointVector,
    qd: &JointVector,
    preferred: &JointVector,
    stiffness: f64,
    damping: f64,
    max_error: f64,
    jacobian: &Jacobian,
    inertia: &Matrix6<f64>,
    mass_cholesky: &Cholesky<f64, Const<7>>,
) -> JointVector {
    let error = (preferred - q).map(|e| e.clamp(-max_error, max_error));
    let tau0 = error * stiffness - qd * damping;
    let m_inv_tau0 = mass_cholesky.solve(&tau0);
    tau0 - jacobian.transpose() * (inertia * (jacobian * m_inv_tau0))
}
