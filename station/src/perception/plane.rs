//! Plane detection: RANSAC over point triples with a constraint on the normal's
//! tilt, then a least-squares (principal axis) refit on the inliers.

use common::geometry::Plane;

use super::moments::{Moments, to_f64};
use super::rng::SplitMix64;

#[inline]
pub fn distance_f32(c: &[f32; 4], p: &[f32; 3]) -> f32 {
    c[0] * p[0] + c[1] * p[1] + c[2] * p[2] + c[3]
}

/// What the RANSAC accepts as a plane hypothesis.
#[derive(Debug, Clone, Copy)]
pub struct PlaneSearch {
    pub iterations: u32,
    /// Hypotheses are scored on this many randomly chosen points, not on all.
    pub score_samples: usize,
    /// Inlier distance, m.
    pub threshold: f64,
    /// Accepted |n_z| range: [0, sin tilt] for a wall, [cos tilt, 1] for a floor.
    pub abs_normal_z: (f64, f64),
}

/// The best hypothesis and the fraction of scored points it explained.
#[derive(Debug, Clone, Copy)]
pub struct Hypothesis {
    pub plane: Plane,
    pub score: f64,
}

pub fn ransac(
    points: &[[f32; 3]],
    search: &PlaneSearch,
    rng: &mut SplitMix64,
) -> Option<Hypothesis> {
    if points.len() < 3 {
        return None;
    }
    let sample: Vec<[f32; 3]> = (0..search.score_samples.min(points.len()))
        .map(|_| points[rng.below(points.len())])
        .collect();
    let threshold = search.threshold as f32;
    let mut best: Option<(Plane, usize)> = None;
    for _ in 0..search.iterations {
        let a = to_f64(&points[rng.below(points.len())]);
        let b = to_f64(&points[rng.below(points.len())]);
        let c = to_f64(&points[rng.below(points.len())]);
        let cross = (b - a).cross(&(c - a));
        let norm = cross.norm();
        // Nearly collinear triples give a normal dominated by noise.
        if norm < 1e-6 {
            continue;
        }
        let normal = cross / norm;
        let nz = normal.z.abs();
        if nz < search.abs_normal_z.0 || nz > search.abs_normal_z.1 {
            continue;
        }
        let plane = Plane::through(a, normal);
        let coeff = plane.coefficients();
        let count = sample
            .iter()
            .filter(|p| distance_f32(&coeff, p).abs() < threshold)
            .count();
        if best.is_none_or(|(_, n)| count > n) {
            best = Some((plane, count));
        }
    }
    best.map(|(plane, count)| Hypothesis {
        plane,
        score: count as f64 / sample.len() as f64,
    })
}

/// Least-squares plane through the points within the search's threshold of `plane`,
/// its normal kept on the same side as the input's; `None` with fewer than three
/// inliers or when the refit leaves the search's tilt range (the inliers of a slice
/// through several sticks can be flatter across than along).
pub fn refit(points: &[[f32; 3]], plane: &Plane, search: &PlaneSearch) -> Option<Plane> {
    let coeff = plane.coefficients();
    let threshold = search.threshold as f32;
    let origin = -plane.normal * plane.offset;
    let mut m = Moments::new(origin);
    for p in points {
        if distance_f32(&coeff, p).abs() < threshold {
            m.add(p);
        }
    }
    if m.count() < 3 {
        return None;
    }
    let (axes, _) = m.principal_axes();
    let normal = if axes[0].dot(&plane.normal) < 0.0 {
        -axes[0]
    } else {
        axes[0]
    };
    let nz = normal.z.abs();
    (nz >= search.abs_normal_z.0 && nz <= search.abs_normal_z.1)
        .then(|| Plane::through(m.mean(), normal))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn grid_on_plane(
        origin: Vector3<f64>,
        u: Vector3<f64>,
        v: Vector3<f64>,
        n: usize,
        noise: f64,
        rng: &mut SplitMix64,
    ) -> Vec<[f32; 3]> {
        let normal = u.cross(&v).normalize();
        let mut out = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let e = (rng.below(2001) as f64 / 1000.0 - 1.0) * noise;
                let p = origin + u * (i as f64 / n as f64) + v * (j as f64 / n as f64) + normal * e;
                out.push([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        out
    }

    fn wall_search() -> PlaneSearch {
        PlaneSearch {
            iterations: 200,
            score_samples: 2000,
            threshold: 0.01,
            abs_normal_z: (0.0, 0.5),
        }
    }

    #[test]
    fn finds_the_wall_and_refits_it() {
        let mut rng = SplitMix64::new(1);
        // Wall x = 0.8 spanning y ∈ [-0.5, 0.5], z ∈ [0, 1], noise ±3 mm.
        let mut pts = grid_on_plane(
            Vector3::new(0.8, -0.5, 0.0),
            Vector3::y(),
            Vector3::z(),
            120,
            0.003,
            &mut rng,
        );
        // 30 % clutter in front of it.
        for i in 0..6000 {
            let t = i as f32 / 6000.0;
            pts.push([
                0.3 + 0.4 * t,
                -0.4 + 0.8 * ((i * 37 % 100) as f32 / 100.0),
                0.2 + 0.6 * t,
            ]);
        }
        let hyp = ransac(&pts, &wall_search(), &mut rng).unwrap();
        assert!(hyp.score > 0.6, "{}", hyp.score);
        let plane = refit(&pts, &hyp.plane, &wall_search())
            .unwrap()
            .facing(&Vector3::new(0.05, 0.0, 0.3));
        assert!(
            (plane.normal - Vector3::new(-1.0, 0.0, 0.0)).norm() < 2e-3,
            "{:?}",
            plane.normal
        );
        assert!((plane.offset - 0.8).abs() < 1e-3, "{}", plane.offset);
    }

    #[test]
    fn the_tilt_constraint_skips_a_larger_floor() {
        let mut rng = SplitMix64::new(2);
        let mut pts = grid_on_plane(
            Vector3::new(0.0, -1.0, 0.0),
            Vector3::x() * 0.8,
            Vector3::y() * 2.0,
            150,
            0.002,
            &mut rng,
        );
        pts.extend(grid_on_plane(
            Vector3::new(0.8, -0.5, 0.1),
            Vector3::y(),
            Vector3::z(),
            80,
            0.002,
            &mut rng,
        ));
        let hyp = ransac(&pts, &wall_search(), &mut rng).unwrap();
        assert!(hyp.plane.normal.x.abs() > 0.99, "{:?}", hyp.plane.normal);
        let floor = PlaneSearch {
            abs_normal_z: (0.97, 1.0),
            ..wall_search()
        };
        let hyp = ransac(&pts, &floor, &mut rng).unwrap();
        assert!(
            hyp.plane.normal.z.abs() > 0.99 && hyp.plane.offset.abs() < 0.01,
            "{hyp:?}"
        );
    }

    #[test]
    fn too_few_points_give_no_hypothesis() {
        assert!(
            ransac(
                &[[0.0, 0.0, 1.0]; 2],
                &wall_search(),
                &mut SplitMix64::new(0)
            )
            .is_none()
        );
    }

    #[test]
    fn facing_puts_the_viewpoint_on_the_positive_side() {
        let p = Plane::through(Vector3::new(0.8, 0.0, 0.0), Vector3::x());
        let f = p.facing(&Vector3::zeros());
        assert!(f.signed_distance(&Vector3::zeros()) > 0.0);
        assert!((f.signed_distance(&Vector3::new(0.7, 0.3, 0.1)) - 0.1).abs() < 1e-12);
    }
}
