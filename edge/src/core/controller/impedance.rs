//! Cartesian impedance, eqs. 3 and 8: the wrench from pose and twist errors, and
//! the damping that keeps each direction at damping ratio ζ as K_c changes.

use nalgebra::{Isometry3, Matrix6, Vector6};

/// X_d − X_a: position difference, then the orientation error as the rotation
/// vector of R_d R_aᵀ (base frame), so a small error is the angle about each axis.
pub fn pose_error(desired: &Isometry3<f64>, actual: &Isometry3<f64>) -> Vector6<f64> {
    let p = desired.translation.vector - actual.translation.vector;
    let r = (desired.rotation * actual.rotation.inverse()).scaled_axis();
    Vector6::new(p.x, p.y, p.z, r.x, r.y, r.z)
}

/// Λ and its symmetric square root Λ*, from one eigen-decomposition of the
/// mobility J M⁻¹ Jᵀ. Eigenvalues below `floor` × the largest are raised to it, as
/// `common::model::cartesian_inertia` does, so both stay bounded at singularities.
pub fn inertia_and_root(mobility: &Matrix6<f64>, floor: f64) -> (Matrix6<f64>, Matrix6<f64>) {
    let eig = ((mobility + mobility.transpose()) * 0.5).symmetric_eigen();
    let largest = eig.eigenvalues.max();
    if !(largest > 0.0) {
        return (Matrix6::zeros(), Matrix6::zeros());
    }
    let lo = largest * floor;
    let inv = eig.eigenvalues.map(|l| 1.0 / l.max(lo));
    let inv_root = inv.map(f64::sqrt);
    let v = &eig.eigenvectors;
    (
        v * Matrix6::from_diagonal(&inv) * v.transpose(),
        v * Matrix6::from_diagonal(&inv_root) * v.transpose(),
    )
}

/// Eq. 8: D = Λ* D_ζ K* + K* D_ζ Λ* with D_ζ = ζ I and K* = diag(√k) (K_c is
/// diagonal, so its symmetric root is the element-wise one).
pub fn damping(stiffness: &Vector6<f64>, inertia_root: &Matrix6<f64>, zeta: f64) -> Matrix6<f64> {
    let k_root = Matrix6::from_diagonal(&stiffness.map(|k| k.max(0.0).sqrt()));
    let a = inertia_root * k_root;
    (a + a.transpose()) * zeta
}

/// Eq. 3: F_c = K_c (X_d − X_a) + D_c (Ẋ_d − Ẋ_a).
pub fn wrench(
    stiffness: &Vector6<f64>,
    damping: &Matrix6<f64>,
    error: &Vector6<f64>,
    twist_error: &Vector6<f64>,
) -> Vector6<f64> {
    stiffness.component_mul(error) + damping * twist_error
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3};

    #[test]
    fn rotation_error_is_the_rotation_vector() {
        let actual = Isometry3::from_parts(
            Translation3::new(0.5, 0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.2, -0.1, 0.4),
        );
        let turn = UnitQuaternion::from_scaled_axis(Vector3::new(0.0, 0.0, 0.3));
        let desired =
            Isometry3::from_parts(Translation3::new(0.6, 0.1, 0.2), turn * actual.rotation);
        let e = pose_error(&desired, &actual);
        assert!((e.fixed_rows::<3>(0) - Vector3::new(0.1, 0.0, -0.1)).norm() < 1e-12);
        assert!((e.fixed_rows::<3>(3) - Vector3::new(0.0, 0.0, 0.3)).norm() < 1e-12);
        let e = pose_error(&actual, &desired);
        assert!((e.fixed_rows::<3>(3) - Vector3::new(0.0, 0.0, -0.3)).norm() < 1e-12);
    }

    #[test]
    fn scalar_damping_is_two_zeta_root_k_lambda() {
        let lambda = 3.5;
        let k = 1900.0;
        let mobility = Matrix6::identity() / lambda;
        let (inertia, root) = inertia_and_root(&mobility, 1e-6);
        assert!((inertia - Matrix6::identity() * lambda).norm() < 1e-9);
        let d = damping(&Vector6::repeat(k), &root, 0.7);
        let expected = 2.0 * 0.7 * (k * lambda).sqrt();
        assert!((d - Matrix6::identity() * expected).norm() < 1e-9);
    }

    #[test]
    fn damping_is_symmetric_positive_definite_for_a_coupled_inertia() {
        let a = Matrix6::from_fn(|i, j| ((i * 7 + j * 3) % 5) as f64 * 0.1);
        let mobility = a * a.transpose() + Matrix6::identity() * 0.2;
        let (inertia, root) = inertia_and_root(&mobility, 1e-6);
        assert!((root * root - inertia).norm() < 1e-9);
        assert!((inertia * mobility - Matrix6::identity()).norm() < 1e-9);
        let k = Vector6::new(100.0, 1900.0, 100.0, 20.0, 20.0, 60.0);
        let d = damping(&k, &root, 0.7);
        assert!((d - d.transpose()).norm() < 1e-9);
        assert!(d.symmetric_eigen().eigenvalues.min() > 0.0);
    }

    #[test]
    fn wrench_is_spring_plus_damper() {
        let k = Vector6::new(100.0, 200.0, 300.0, 10.0, 20.0, 30.0);
        let d = Matrix6::identity() * 2.0;
        let f = wrench(&k, &d, &Vector6::repeat(0.01), &Vector6::repeat(-0.5));
        assert!((f - Vector6::new(0.0, 1.0, 2.0, -0.9, -0.8, -0.7)).norm() < 1e-12);
    }
}
