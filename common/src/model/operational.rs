//! Operational-space quantities: Cartesian inertia and the damped Jᵀ pseudo-inverse.

use nalgebra::{Matrix6, SMatrix};

use super::{DOF, Jacobian, JointMatrix};

/// Floor on the eigenvalues of J M⁻¹ Jᵀ, as a fraction of the largest one.
///
/// Near a singularity an eigenvalue of J M⁻¹ Jᵀ tends to zero and Λ's matching
/// eigenvalue to infinity. Raising every eigenvalue to at least this fraction of the
/// largest caps Λ's condition number at its inverse, so Λ stays finite and its
/// well-conditioned directions are untouched. The ratio is taken on the mixed-unit
/// matrix (1/kg, 1/(kg m), 1/(kg m²) with SI units), which for this arm puts the cap
/// around 10⁴ kg in a singular linear direction.
pub const CARTESIAN_INERTIA_EIGEN_FLOOR: f64 = 1e-6;

/// Λ = (J M⁻¹ Jᵀ)⁻¹, regularised near singularities by
/// [`CARTESIAN_INERTIA_EIGEN_FLOOR`]: J M⁻¹ Jᵀ is eigen-decomposed, eigenvalues
/// below the floor are raised to it, and the result is inverted from the
/// decomposition. Returns zeros if `mass_matrix` is not positive definite (no
/// physical arm has such a mass matrix) or if J is zero.
pub fn cartesian_inertia(jacobian: &Jacobian, mass_matrix: &JointMatrix) -> Matrix6<f64> {
    let Some(chol) = mass_matrix.cholesky() else {
        return Matrix6::zeros();
    };
    let m_inv_jt = chol.solve(&jacobian.transpose());
    let mobility = jacobian * m_inv_jt;
    floored_inverse(&((mobility + mobility.transpose()) * 0.5))
}

/// Damped J^{+T} = (J Jᵀ + λ² I)⁻¹ J, so an external wrench is estimated from
/// external joint torques as F = J^{+T} τ (paper eq. 10). `damping` λ keeps it
/// bounded near singularities; with λ = 0 at an exact singularity the eigenvalue
/// floor of [`cartesian_inertia`] applies instead.
pub fn jacobian_transpose_pinv(jacobian: &Jacobian, damping: f64) -> SMatrix<f64, 6, DOF> {
    let jjt = jacobian * jacobian.transpose() + Matrix6::identity() * (damping * damping);
    match jjt.cholesky() {
        Some(chol) => chol.solve(jacobian),
        None => floored_inverse(&jjt) * jacobian,
    }
}

/// Inverse of a symmetric positive semi-definite matrix with its eigenvalues
/// raised to at least [`CARTESIAN_INERTIA_EIGEN_FLOOR`] times the largest.
fn floored_inverse(a: &Matrix6<f64>) -> Matrix6<f64> {
    let eig = a.symmetric_eigen();
    let largest = eig.eigenvalues.max();
    if largest.is_nan() || largest <= 0.0 {
        return Matrix6::zeros();
    }
    let floor = largest * CARTESIAN_INERTIA_EIGEN_FLOOR;
    let inverse = eig.eigenvalues.map(|l| 1.0 / l.max(floor));
    eig.eigenvectors * Matrix6::from_diagonal(&inverse) * eig.eigenvectors.transpose()
}
