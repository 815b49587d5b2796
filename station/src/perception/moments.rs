//! First and second moments of a point set, for least-squares plane and line fits
//! (the principal axes of the scatter matrix).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

/// Sums taken relative to `origin` so that f64 sums of squares stay well conditioned
/// whatever the distance of the points from the base frame's origin.
#[derive(Debug, Clone)]
pub struct Moments {
    origin: Vector3<f64>,
    n: usize,
    sum: Vector3<f64>,
    outer: Matrix3<f64>,
}

impl Moments {
    pub fn new(origin: Vector3<f64>) -> Self {
        Moments {
            origin,
            n: 0,
            sum: Vector3::zeros(),
            outer: Matrix3::zeros(),
        }
    }

    pub fn add(&mut self, p: &[f32; 3]) {
        let d = to_f64(p) - self.origin;
        self.n += 1;
        self.sum += d;
        self.outer += d * d.transpose();
    }

    pub fn count(&self) -> usize {
        self.n
    }

    pub fn mean(&self) -> Vector3<f64> {
        self.origin + self.sum / self.n.max(1) as f64
    }

    fn covariance(&self) -> Matrix3<f64> {
        let n = self.n.max(1) as f64;
        let m = self.sum / n;
        self.outer / n - m * m.transpose()
    }

    /// Eigenvectors of the covariance sorted by ascending eigenvalue, with the values.
    pub fn principal_axes(&self) -> ([Vector3<f64>; 3], [f64; 3]) {
        let eig = SymmetricEigen::new(self.covariance());
        let mut order = [0usize, 1, 2];
        order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
        let axis = |i: usize| eig.eigenvectors.column(order[i]).into_owned().normalize();
        (
            [axis(0), axis(1), axis(2)],
            [
                eig.eigenvalues[order[0]],
                eig.eigenvalues[order[1]],
                eig.eigenvalues[order[2]],
            ],
        )
    }
}

pub fn to_f64(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axes_of_an_elongated_flat_set() {
        let mut m = Moments::new(Vector3::new(10.0, 0.0, 0.0));
        for i in 0..100 {
            for j in 0..10 {
                m.add(&[10.0 + i as f32 * 0.01, 0.5, j as f32 * 0.01]);
            }
        }
        let (axes, values) = m.principal_axes();
        assert_eq!(m.count(), 1000);
        assert!((m.mean() - Vector3::new(10.495, 0.5, 0.045)).norm() < 1e-6);
        assert!(axes[0].y.abs() > 0.999_999, "{:?}", axes[0]);
        assert!(axes[2].x.abs() > 0.999_999, "{:?}", axes[2]);
        assert!(values[0].abs() < 1e-9 && values[2] > values[1]);
    }
}
