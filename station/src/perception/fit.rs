//! Model fits on one cluster: a 3D line by RANSAC with a least-squares refit, and
//! a cylinder (axis and radius) refined from it by Levenberg–Marquardt, because the
//! camera sees only the front of a stick and the line through those points lies in
//! front of the true axis.

use nalgebra::{SMatrix, SVector, Vector3};

use super::moments::{Moments, to_f64};
use super::rng::SplitMix64;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Line {
    pub point: Vector3<f64>,
    /// Unit length.
    pub direction: Vector3<f64>,
}

impl Line {
    pub fn distance2(&self, p: &Vector3<f64>) -> f64 {
        let d = p - self.point;
        let t = d.dot(&self.direction);
        (d.norm_squared() - t * t).max(0.0)
    }

    /// Position of the foot of the perpendicular from `p`, along the direction.
    pub fn param(&self, p: &Vector3<f64>) -> f64 {
        (p - self.point).dot(&self.direction)
    }

    pub fn at(&self, t: f64) -> Vector3<f64> {
        self.point + self.direction * t
    }
}

/// The least-squares line of `points`, pointing up; `None` for fewer than two.
pub fn least_squares_line<'a>(points: impl IntoIterator<Item = &'a [f32; 3]>) -> Option<Line> {
    let mut points = points.into_iter().peekable();
    let mut m = Moments::new(to_f64(points.peek()?));
    points.for_each(|p| m.add(p));
    if m.count() < 2 {
        return None;
    }
    let (axes, _) = m.principal_axes();
    let up = if axes[2].z < 0.0 { -axes[2] } else { axes[2] };
    Some(Line {
        point: m.mean(),
        direction: up,
    })
}

/// How the line RANSAC runs.
#[derive(Debug, Clone, Copy)]
pub struct LineSearch {
    pub iterations: u32,
    pub score_samples: usize,
    /// Inlier distance from the line, m.
    pub threshold: f64,
    /// Sample pairs closer than this are skipped: their direction is mostly noise.
    pub min_separation: f64,
}

/// RANSAC line, then two least-squares refits on the inliers of the previous line.
pub fn fit_line(points: &[[f32; 3]], search: &LineSearch, rng: &mut SplitMix64) -> Option<Line> {
    if points.len() < 2 {
        return None;
    }
    let sample: Vec<Vector3<f64>> = if points.len() <= search.score_samples {
        points.iter().map(to_f64).collect()
    } else {
        (0..search.score_samples)
            .map(|_| to_f64(&points[rng.below(points.len())]))
            .collect()
    };
    let thr2 = search.threshold * search.threshold;
    let mut best: Option<(Line, usize)> = None;
    for _ in 0..search.iterations {
        let a = to_f64(&points[rng.below(points.len())]);
        let b = to_f64(&points[rng.below(points.len())]);
        let d = b - a;
        let len = d.norm();
        if len < search.min_separation {
            continue;
        }
        let line = Line {
            point: a,
            direction: d / len,
        };
        let count = sample.iter().filter(|p| line.distance2(p) < thr2).count();
        if best.is_none_or(|(_, n)| count > n) {
            best = Some((line, count));
        }
    }
    let (mut line, _) = best?;
    for _ in 0..2 {
        let mut m = Moments::new(line.point);
        for p in points {
            if line.distance2(&to_f64(p)) < thr2 {
                m.add(p);
            }
        }
        if m.count() < 2 {
            return None;
        }
        let (axes, _) = m.principal_axes();
        line = Line {
            point: m.mean(),
            direction: axes[2],
        };
    }
    Some(line)
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Cylinder {
    pub axis: Line,
    pub radius: f64,
}

impl Cylinder {
    pub fn residual(&self, p: &Vector3<f64>) -> f64 {
        self.axis.distance2(p).sqrt() - self.radius
    }
}

#[derive(Debug, Clone, Copy)]
pub struct CylinderFit {
    pub cylinder: Cylinder,
    /// RMS surface distance of the points kept, m.
    pub rms: f64,
    /// Share of the input points kept (within the trimming band).
    pub kept_fraction: f64,
}

/// Cylinder through `points` starting from `line` (roughly parallel to the axis).
/// At most `max_points` evenly strided points take part in the iterations.
pub fn fit_cylinder(
    points: &[Vector3<f64>],
    line: &Line,
    max_points: usize,
) -> Option<CylinderFit> {
    if points.len() < 10 {
        return None;
    }
    let stride = points.len().div_ceil(max_points.max(10));
    let subset: Vec<Vector3<f64>> = points.iter().step_by(stride).copied().collect();
    let initial = circle_start(&subset, line)?;
    let mut cyl = refine(&subset, initial);
    // Trim the far residuals (flying pixels, smoke returns) and refine once more.
    let band = trimming_band(&subset, &cyl);
    let trimmed: Vec<Vector3<f64>> = subset
        .iter()
        .filter(|p| cyl.residual(p).abs() <= band)
        .copied()
        .collect();
    if trimmed.len() >= 10 {
        cyl = refine(&trimmed, cyl);
    }
    let band = trimming_band(&subset, &cyl);
    let (mut kept, mut sum2) = (0usize, 0.0);
    for p in points {
        let r = cyl.residual(p);
        if r.abs() <= band {
            kept += 1;
            sum2 += r * r;
        }
    }
    let ok = cyl.radius.is_finite() && cyl.radius > 0.0 && kept > 0;
    ok.then(|| CylinderFit {
        cylinder: cyl,
        rms: (sum2 / kept as f64).sqrt(),
        kept_fraction: kept as f64 / points.len() as f64,
    })
}

/// Three robust standard deviations of the residuals, at least 3 mm.
fn trimming_band(points: &[Vector3<f64>], cyl: &Cylinder) -> f64 {
    let mut abs: Vec<f64> = points.iter().map(|p| cyl.residual(p).abs()).collect();
    let mid = abs.len() / 2;
    let (_, median, _) = abs.select_nth_unstable_by(mid, f64::total_cmp);
    (3.0 * 1.4826 * *median).max(0.003)
}

fn basis(direction: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let helper = if direction.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = direction.cross(&helper).normalize();
    (e1, direction.cross(&e1))
}

/// Algebraic (Kåsa) circle fit of the points projected along the line.
fn circle_start(points: &[Vector3<f64>], line: &Line) -> Option<Cylinder> {
    let (e1, e2) = basis(&line.direction);
    let mut ata = nalgebra::Matrix3::<f64>::zeros();
    let mut atb = Vector3::<f64>::zeros();
    for p in points {
        let d = p - line.point;
        let (x, y) = (d.dot(&e1), d.dot(&e2));
        let row = Vector3::new(x, y, 1.0);
        ata += row * row.transpose();
        atb += row * -(x * x + y * y);
    }
    let sol = ata.cholesky()?.solve(&atb);
    let (cx, cy) = (-sol.x / 2.0, -sol.y / 2.0);
    let r2 = cx * cx + cy * cy - sol.z;
    (r2 > 0.0).then(|| Cylinder {
        axis: Line {
            point: line.point + e1 * cx + e2 * cy,
            direction: line.direction,
        },
        radius: r2.sqrt(),
    })
}

/// Levenberg–Marquardt on (axis tilt ×2, axis shift ×2, radius), numeric Jacobian.
fn refine(points: &[Vector3<f64>], start: Cylinder) -> Cylinder {
    const STEP: f64 = 1e-7;
    let mut cyl = start;
    let mut lambda = 1e-3;
    let mut cost = cost_of(points, &cyl);
    for _ in 0..12 {
        let (e1, e2) = basis(&cyl.axis.direction);
        let at = |x: &SVector<f64, 5>| Cylinder {
            axis: Line {
                point: cyl.axis.point + e1 * x[2] + e2 * x[3],
                direction: (cyl.axis.direction + e1 * x[0] + e2 * x[1]).normalize(),
            },
            radius: cyl.radius + x[4],
        };
        let mut jtj = SMatrix::<f64, 5, 5>::zeros();
        let mut jtr = SVector::<f64, 5>::zeros();
        let shifted: Vec<Cylinder> = (0..5)
            .map(|k| {
                at(&SVector::<f64, 5>::from_fn(
                    |i, _| if i == k { STEP } else { 0.0 },
                ))
            })
            .collect();
        for p in points {
            let r = cyl.residual(p);
            let j = SVector::<f64, 5>::from_fn(|k, _| (shifted[k].residual(p) - r) / STEP);
            jtj += j * j.transpose();
            jtr += j * r;
        }
        let mut improved = false;
        for _ in 0..6 {
            let mut damped = jtj;
            for k in 0..5 {
                damped[(k, k)] += lambda * jtj[(k, k)].max(1e-12);
            }
            let Some(chol) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let candidate = at(&-chol.solve(&jtr));
            let c = cost_of(points, &candidate);
            if c < cost {
                let gain = (cost - c) / cost.max(1e-30);
                cyl = candidate;
                cost = c;
                lambda = (lambda / 3.0).max(1e-9);
                improved = gain > 1e-9;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    // Keep the axis point near the middle of the data so `param` values stay small.
    let centre = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let t = cyl.axis.param(&centre);
    cyl.axis.point = cyl.axis.at(t);
    cyl.radius = cyl.radius.abs();
    cyl
}

fn cost_of(points: &[Vector3<f64>], cyl: &Cylinder) -> f64 {
    points.iter().map(|p| cyl.residual(p).powi(2)).sum()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::synthetic::half_cylinder;

    fn search() -> LineSearch {
        LineSearch {
            iterations: 100,
            score_samples: 500,
            threshold: 0.0425,
            min_separation: 0.04,
        }
    }

    #[test]
    fn line_through_a_noisy_rod_with_outliers() {
        let dir = Vector3::new(0.3, 0.1, 1.0).normalize();
        let mut pts = half_cylinder(
            Vector3::new(0.6, 0.0, 0.2),
            dir,
            0.01,
            0.6,
            Vector3::new(0.05, 0.0, 0.3),
            0.002,
        );
        let n = pts.len();
        pts.extend((0..n / 5).map(|i| {
            [
                0.3 + (i % 7) as f32 * 0.05,
                -0.3 + (i % 11) as f32 * 0.05,
                0.5,
            ]
        }));
        let line = fit_line(&pts, &search(), &mut SplitMix64::new(4)).unwrap();
        assert!(
            line.direction.dot(&dir).abs() > (0.5f64).to_radians().cos(),
            "{:?}",
            line.direction
        );
    }

    #[test]
    fn cylinder_recovers_axis_and_radius_from_the_front_half() {
        let eye = Vector3::new(0.05, 0.0, 0.3);
        let dir = Vector3::new(0.25, -0.1, 1.0).normalize();
        let base = Vector3::new(0.6, -0.1, 0.1);
        for radius in [0.01, 0.04] {
            let pts = half_cylinder(base, dir, radius, 0.7, eye, 0.0015);
            let line = fit_line(&pts, &search(), &mut SplitMix64::new(5)).unwrap();
            let v: Vec<Vector3<f64>> = pts.iter().map(to_f64).collect();
            let fit = fit_cylinder(&v, &line, 2000).unwrap();
            let axis = fit.cylinder.axis;
            assert!(
                (fit.cylinder.radius - radius).abs() < 0.002,
                "r {radius}: {}",
                fit.cylinder.radius
            );
            assert!(axis.direction.dot(&dir).abs() > (0.5f64).to_radians().cos());
            let truth = Line {
                point: base,
                direction: dir,
            };
            assert!(
                truth.distance2(&axis.point).sqrt() < 0.002,
                "axis offset {}",
                truth.distance2(&axis.point).sqrt()
            );
            assert!(fit.rms < 0.0015 && fit.kept_fraction > 0.9, "{fit:?}");
        }
    }

    #[test]
    fn too_few_points_fail_cleanly() {
        let line = Line {
            point: Vector3::zeros(),
            direction: Vector3::z(),
        };
        assert!(fit_cylinder(&[Vector3::zeros(); 5], &line, 100).is_none());
        assert!(fit_line(&[[0.0; 3]], &search(), &mut SplitMix64::new(0)).is_none());
    }
}
