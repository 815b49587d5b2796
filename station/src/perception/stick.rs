//! From one cluster to a target (or a reason it is not one): the stick test against
//! the palm, the grasp frame and position at the grasp height (or as high as a
//! stick too short for it can be held), the interaction field, the confidence and
//! the position uncertainty with what it is made of.

use std::fmt;

use common::geometry::{GraspFrame, InteractionField, Target};
use common::geometry::{Hand, grasp_edge_offset, wall_right};
use nalgebra::Vector3;
use serde::Serialize;

use super::config::{ConfidenceConfig, StickConfig, UncertaintyConfig};
use super::fit::{Line, LineSearch, fit_cylinder, fit_line};
use super::moments::to_f64;
use super::rng::SplitMix64;
use common::geometry::Plane;

/// Bin length along a stick for the visible-fraction estimate, m.
const COVERAGE_BIN: f64 = 0.02;

/// What the stick test sees of the world: the wall (normal toward the camera), the
/// camera position, the hand and the grasp height, all in the base frame.
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    pub wall: Plane,
    pub camera: Vector3<f64>,
    pub hand: Hand,
    pub grasp_height: f64,
    pub stick: &'a StickConfig,
    pub confidence: &'a ConfidenceConfig,
    pub uncertainty: &'a UncertaintyConfig,
}

impl Scene<'_> {
    /// The robot's right when it faces the wall.
    pub fn right(&self) -> Vector3<f64> {
        wall_right(&self.wall.normal)
    }

    fn line_search(&self) -> LineSearch {
        LineSearch {
            iterations: self.stick.iterations,
            score_samples: self.stick.score_samples as usize,
            threshold: self.hand.palm_width / 2.0,
            min_separation: self.hand.palm_width / 2.0,
        }
    }
}

/// Why a cluster is not a graspable stick.
#[derive(Debug, Clone, PartialEq)]
pub enum Reject {
    NoLine,
    NotLineLike {
        fraction: f64,
        needed: f64,
        band: f64,
    },
    TooShort {
        length: f64,
        palm: f64,
    },
    TooWide {
        width: f64,
        palm: f64,
    },
    AcrossWall {
        angle_deg: f64,
        max_deg: f64,
    },
    /// Horizontal: no height along it to grasp at.
    Flat,
    /// Seen only above the grasp height, by more than the grasp reach.
    AboveGraspHeight {
        low: f64,
        high: f64,
        height: f64,
    },
    /// So short that a palm width below its seen top is below the lowest grasp.
    BelowLowestGrasp {
        top: f64,
        grasp: f64,
        lowest: f64,
    },
    NoCylinder,
}

impl fmt::Display for Reject {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Reject::NoLine => write!(f, "no line fits: points too close together"),
            Reject::NotLineLike {
                fraction,
                needed,
                band,
            } => write!(
                f,
                "not stick-like: {:.0}% of the points lie within {band:.3} m of a line, need {:.0}%",
                fraction * 100.0,
                needed * 100.0
            ),
            Reject::TooShort { length, palm } => {
                write!(
                    f,
                    "too short: {length:.3} m, not longer than the palm ({palm:.3} m)"
                )
            }
            Reject::TooWide { width, palm } => {
                write!(
                    f,
                    "too wide: {width:.3} m, not narrower than the palm ({palm:.3} m)"
                )
            }
            Reject::AcrossWall { angle_deg, max_deg } => write!(
                f,
                "points away from the wall: {angle_deg:.0}° out of the wall plane, at most {max_deg:.0}°"
            ),
            Reject::Flat => write!(f, "out of reach: lies flat, no height along it to grasp at"),
            Reject::AboveGraspHeight { low, high, height } => write!(
                f,
                "out of reach: seen only from z = {low:.3} to {high:.3} m, above the grasp height {height:.3} m"
            ),
            Reject::BelowLowestGrasp { top, grasp, lowest } => write!(
                f,
                "out of reach: its seen top at z = {top:.3} m allows a grasp no higher than {grasp:.3} m, \
                 below the lowest grasp ({lowest:.3} m)"
            ),
            Reject::NoCylinder => write!(f, "no cylinder fits the points"),
        }
    }
}

/// The line of a cluster, pointing up.
pub fn cluster_line(points: &[[f32; 3]], scene: &Scene<'_>, rng: &mut SplitMix64) -> Option<Line> {
    fit_line(points, &scene.line_search(), rng).map(|mut line| {
        if line.direction.z < 0.0 {
            line.direction = -line.direction;
        }
        line
    })
}

/// Whether two cluster lines are one stick seen in pieces.
pub fn collinear(a: &Line, b: &Line, cfg: &StickConfig) -> bool {
    let cos = a.direction.dot(&b.direction).abs();
    cos >= cfg.merge_angle_deg.to_radians().cos()
        && a.distance2(&b.point).sqrt() <= cfg.merge_distance
        && b.distance2(&a.point).sqrt() <= cfg.merge_distance
}

/// Pixel layout of an organised cluster: pixel indices and the image width.
#[derive(Debug, Clone, Copy)]
pub struct Pixels<'a> {
    pub indices: &'a [u32],
    pub width: usize,
}

/// Where a target's grasp is along its stick.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "at", rename_all = "snake_case")]
pub enum GraspHeight {
    /// At the site's grasp height, base-frame z, m.
    Site { z_m: f64 },
    /// Lower than the site's `site_m`: the stick's seen top at `seen_top_m` is
    /// too low for it, so a palm width below that top, at `z_m`.
    Lowered {
        z_m: f64,
        site_m: f64,
        seen_top_m: f64,
    },
}

impl GraspHeight {
    pub fn z_m(&self) -> f64 {
        match *self {
            GraspHeight::Site { z_m } | GraspHeight::Lowered { z_m, .. } => z_m,
        }
    }
}

/// The 1-σ position uncertainty of a target by source, each alone, m; the
/// target's `uncertainty_m` is their root sum of squares.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Uncertainty {
    /// Noise averaged over the points near the grasp, the gap between the
    /// silhouette and the fitted radius and the model floor, grown by the holes
    /// in the silhouette.
    pub fit_m: f64,
    /// The axis error over the distance the grasp lies past a seen end.
    pub extrapolation_m: f64,
    /// The range bias of returns through smoke, by the share of the silhouette
    /// that did not return.
    pub smoke_m: f64,
    /// The camera calibration's shift and, over the range, its turn.
    pub calibration_m: f64,
    /// 1-σ direction error of the stick's axis (x_g), deg.
    pub axis_deg: f64,
}

impl Uncertainty {
    pub fn total_m(&self) -> f64 {
        (self.fit_m.powi(2)
            + self.extrapolation_m.powi(2)
            + self.smoke_m.powi(2)
            + self.calibration_m.powi(2))
        .sqrt()
    }
}

/// What perception says of a target beyond what the edge needs of it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TargetDetail {
    pub grasp_height: GraspHeight,
    pub uncertainty: Uncertainty,
}

/// A stick: its target and what perception says of it.
#[derive(Debug, Clone, PartialEq)]
pub struct Found {
    pub target: Target,
    pub detail: TargetDetail,
}

/// A stick lying on the floor, seen in front of the wall.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Lying {
    /// Middle of its seen extent, base frame, m.
    pub centre: [f64; 3],
    /// Seen length, m.
    pub length_m: f64,
    /// Distance of the centre from the wall plane, m.
    pub from_wall_m: f64,
}

/// `Some` when the cluster on `line` lies on the floor: the line near
/// horizontal, every point low above `floor`, and at least a palm long (shorter
/// is a fragment, not a stick).
pub fn lying(points: &[[f32; 3]], line: &Line, floor: &Plane, scene: &Scene<'_>) -> Option<Lying> {
    let cfg = scene.stick;
    if line.direction.z.abs() > cfg.lying_max_tilt_deg.to_radians().sin() {
        return None;
    }
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for p in points {
        let p = to_f64(p);
        if floor.signed_distance(&p).abs() > cfg.lying_max_height {
            return None;
        }
        let t = line.param(&p);
        (lo, hi) = (lo.min(t), hi.max(t));
    }
    let length_m = hi - lo;
    if !(length_m >= scene.hand.palm_width) {
        return None;
    }
    let centre = line.point + line.direction * (0.5 * (lo + hi));
    Some(Lying {
        centre: centre.into(),
        length_m,
        from_wall_m: scene.wall.signed_distance(&centre),
    })
}

/// The stick test and, for a stick, its target.
pub fn analyse(
    points: &[[f32; 3]],
    pixels: Option<Pixels<'_>>,
    line: &Line,
    scene: &Scene<'_>,
) -> Result<Found, Reject> {
    let palm = scene.hand.palm_width;
    let all: Vec<Vector3<f64>> = points.iter().map(to_f64).collect();
    let rough_width = apparent_width(&all, line, &scene.camera);
    if rough_width >= palm {
        return Err(Reject::TooWide {
            width: rough_width,
            palm,
        });
    }
    let band2 = (palm / 2.0).powi(2);
    let inliers: Vec<Vector3<f64>> = all
        .into_iter()
        .filter(|p| line.distance2(p) < band2)
        .collect();
    let fraction = inliers.len() as f64 / points.len().max(1) as f64;
    if fraction < scene.stick.min_inlier_fraction {
        return Err(Reject::NotLineLike {
            fraction,
            needed: scene.stick.min_inlier_fraction,
            band: palm / 2.0,
        });
    }
    let fit =
        fit_cylinder(&inliers, line, scene.stick.fit_points as usize).ok_or(Reject::NoCylinder)?;
    let mut axis = fit.cylinder.axis;
    if axis.direction.z < 0.0 {
        axis.direction = -axis.direction;
    }
    let radius = fit.cylinder.radius;

    let (t_min, t_max) = inliers
        .iter()
        .map(|p| axis.param(p))
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), t| {
            (lo.min(t), hi.max(t))
        });
    let length = t_max - t_min;
    if length <= palm {
        return Err(Reject::TooShort { length, palm });
    }
    let width = apparent_width(&inliers, &axis, &scene.camera);
    if width >= palm {
        return Err(Reject::TooWide { width, palm });
    }
    let angle_deg = axis
        .direction
        .dot(&scene.wall.normal)
        .abs()
        .asin()
        .to_degrees();
    if angle_deg > scene.stick.max_wall_angle_deg {
        return Err(Reject::AcrossWall {
            angle_deg,
            max_deg: scene.stick.max_wall_angle_deg,
        });
    }
    let (t_grasp, grasp_height) = grasp_along(&axis, t_min, t_max, scene)?;

    let right = scene.right();
    let position =
        axis.at(t_grasp) + grasp_edge_offset(&axis.direction, &right, radius, scene.hand.side());
    let x = axis.direction;
    let y = scene.wall.normal.cross(&x).normalize();
    let z = x.cross(&y);
    let grasp = GraspFrame {
        position: position.into(),
        x_axis: x.into(),
        y_axis: y.into(),
        z_axis: z.into(),
    };
    let field = InteractionField {
        p0: axis.at(t_min).into(),
        p1: axis.at(t_max).into(),
        radius: scene.hand.finger_length,
    };

    let z_grasp = grasp_height.z_m();
    let support = inliers
        .iter()
        .filter(|p| (p.z - z_grasp).abs() <= scene.stick.grasp_slab)
        .count();
    let visible = coverage(&inliers, &axis, t_min, t_max) * pixels.map_or(1.0, row_fill);
    let c = scene.confidence;
    // A cylinder seen whole has a silhouette as wide as its diameter.
    let radius_disagreement = (width / 2.0 - radius).abs();
    let on_surface = fit.kept_fraction * fraction;
    let confidence = ramp_down(fit.rms, c.residual)
        * ramp_up(points.len() as f64, c.points)
        * ramp_up(visible, c.visible)
        * ramp_up(on_surface, c.on_surface)
        * ramp_up(support as f64, c.grasp_support)
        * ramp_down(radius_disagreement, c.radius_mismatch);
    let uncertainty = uncertainty(
        &Evidence {
            rms: fit.rms,
            support,
            inliers: inliers.len(),
            length,
            radius_disagreement,
            visible,
            beyond: (t_min - t_grasp).max(t_grasp - t_max).max(0.0),
            range: (position - scene.camera).norm(),
        },
        scene.uncertainty,
    );

    Ok(Found {
        target: Target {
            grasp,
            field,
            length,
            confidence: confidence.clamp(0.0, 1.0),
            uncertainty_m: uncertainty.total_m(),
            points: points.len() as u32,
        },
        detail: TargetDetail {
            grasp_height,
            uncertainty,
        },
    })
}

/// Where along `axis` (seen from `t_min` to `t_max`) to grasp: at the site's
/// height when at least half a palm of the seen stick stands above it (and it
/// lies within the grasp reach of the seen foot, which may be hidden), and
/// otherwise, for a stick whose seen top is lower, as high as it can be held: a
/// palm width below that top. Never where nothing was seen: a hand closed over
/// a top that ends short of the palm's middle holds nothing, and a top out of
/// view still leaves the seen part to hold.
fn grasp_along(
    axis: &Line,
    t_min: f64,
    t_max: f64,
    scene: &Scene<'_>,
) -> Result<(f64, GraspHeight), Reject> {
    if axis.direction.z < 1e-3 {
        return Err(Reject::Flat);
    }
    let site = scene.grasp_height;
    let reach = scene.stick.grasp_reach;
    let (bottom, top) = (axis.at(t_min).z, axis.at(t_max).z);
    let t_site = (site - axis.point.z) / axis.direction.z;
    if t_site < t_min - reach {
        return Err(Reject::AboveGraspHeight {
            low: bottom,
            high: top,
            height: site,
        });
    }
    if t_site <= t_max - scene.hand.palm_width / 2.0 {
        return Ok((t_site, GraspHeight::Site { z_m: site }));
    }
    let t_highest = t_max - scene.hand.palm_width;
    let z = axis.at(t_highest).z;
    if z < scene.stick.min_grasp_height {
        return Err(Reject::BelowLowestGrasp {
            top,
            grasp: z,
            lowest: scene.stick.min_grasp_height,
        });
    }
    Ok((
        t_highest,
        GraspHeight::Lowered {
            z_m: z,
            site_m: site,
            seen_top_m: top,
        },
    ))
}

/// What the fit of one stick rests on.
#[derive(Debug, Clone, Copy)]
struct Evidence {
    /// RMS distance of the points to the cylinder, m.
    rms: f64,
    /// Points near the grasp height.
    support: usize,
    /// Points near the line.
    inliers: usize,
    /// Seen length, m.
    length: f64,
    /// |silhouette half-width − fitted radius|, m.
    radius_disagreement: f64,
    /// Share of the silhouette with returns, 0..1.
    visible: f64,
    /// How far the grasp lies past a seen end, m.
    beyond: f64,
    /// From the camera to the grasp, m.
    range: f64,
}

fn uncertainty(e: &Evidence, u: &UncertaintyConfig) -> Uncertainty {
    // Points spread evenly over a length L with lateral noise σ give the
    // line's direction to σ √(12 / n) / L.
    let axis_fit = e.rms * (12.0 / e.inliers.max(1) as f64).sqrt() / e.length.max(1e-3);
    let axis = axis_fit.hypot(u.axis_floor_deg.to_radians());
    let calibration_rad = u.calibration_sigma_deg.to_radians();
    let fit = (u.floor_m.powi(2)
        + 9.0 * e.rms.powi(2) / e.support.max(1) as f64
        + e.radius_disagreement.powi(2))
    .sqrt()
        / e.visible.max(0.1).sqrt();
    Uncertainty {
        fit_m: fit,
        extrapolation_m: axis * e.beyond,
        smoke_m: u.smoke_range_bias * e.range * (1.0 - e.visible).clamp(0.0, 1.0),
        calibration_m: u.calibration_sigma_m.hypot(e.range * calibration_rad),
        axis_deg: axis.hypot(calibration_rad).to_degrees(),
    }
}

/// Spread of the points across the axis as seen from the camera (2nd to 98th
/// percentile): the silhouette width, ≈ the diameter.
fn apparent_width(points: &[Vector3<f64>], axis: &Line, camera: &Vector3<f64>) -> f64 {
    let across = axis.direction.cross(&(camera - axis.point));
    let Some(across) = across.try_normalize(1e-9) else {
        return 0.0;
    };
    let mut s: Vec<f64> = points
        .iter()
        .map(|p| (p - axis.point).dot(&across))
        .collect();
    let n = s.len();
    let lo = *s.select_nth_unstable_by(n / 50, f64::total_cmp).1;
    let hi = *s.select_nth_unstable_by(n - 1 - n / 50, f64::total_cmp).1;
    hi - lo
}

/// Share of the stick's seen length (in 2 cm bins) that has points.
fn coverage(points: &[Vector3<f64>], axis: &Line, t_min: f64, t_max: f64) -> f64 {
    let bins = (((t_max - t_min) / COVERAGE_BIN).ceil() as usize).max(1);
    let mut hit = vec![false; bins];
    for p in points {
        let k = ((axis.param(p) - t_min) / COVERAGE_BIN) as usize;
        hit[k.min(bins - 1)] = true;
    }
    hit.iter().filter(|&&h| h).count() as f64 / bins as f64
}

/// Returns over the pixels the cluster spans row by row: holes left by smoke or
/// dropouts inside the silhouette lower it.
fn row_fill(pixels: Pixels<'_>) -> f64 {
    let rows = pixels.indices.iter().map(|&p| p as usize / pixels.width);
    let (Some(first), Some(last)) = (rows.clone().min(), rows.max()) else {
        return 0.0;
    };
    let mut span = vec![(usize::MAX, 0usize); last - first + 1];
    for &p in pixels.indices {
        let (row, col) = (p as usize / pixels.width, p as usize % pixels.width);
        let s = &mut span[row - first];
        *s = (s.0.min(col), s.1.max(col));
    }
    let covered: usize = span
        .iter()
        .filter(|s| s.0 != usize::MAX)
        .map(|s| s.1 - s.0 + 1)
        .sum();
    pixels.indices.len() as f64 / covered.max(1) as f64
}

/// 0 at or below `r[0]`, 1 at or above `r[1]`.
fn ramp_up(x: f64, r: [f64; 2]) -> f64 {
    ((x - r[0]) / (r[1] - r[0])).clamp(0.0, 1.0)
}

/// 1 at or below `r[0]`, 0 at or above `r[1]`.
fn ramp_down(x: f64, r: [f64; 2]) -> f64 {
    1.0 - ramp_up(x, r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::perception::config::PerceptionConfig;
    use crate::perception::synthetic::half_cylinder;
    use common::robot::Handedness;

    fn scene(cfg: &PerceptionConfig, handedness: Handedness) -> Scene<'_> {
        Scene {
            wall: Plane::through(Vector3::new(0.8, 0.0, 0.0), -Vector3::x()),
            camera: Vector3::new(0.05, 0.0, 0.3),
            hand: Hand {
                palm_width: 0.085,
                finger_length: 0.1,
                handedness,
            },
            grasp_height: 0.55,
            stick: &cfg.stick,
            confidence: &cfg.confidence,
            uncertainty: &cfg.uncertainty,
        }
    }

    fn grasp(points: &[[f32; 3]], s: &Scene<'_>) -> Result<Found, Reject> {
        let line = cluster_line(points, s, &mut SplitMix64::new(1)).unwrap();
        analyse(points, None, &line, s)
    }

    fn stick(radius: f64, y: f64) -> (Vec<[f32; 3]>, Vector3<f64>, Vector3<f64>) {
        // Lower end 0.25 m from the wall, upper end on it at z ≈ 0.97.
        let base = Vector3::new(0.55 - radius, y, 0.0);
        let dir = Vector3::new(0.25, 0.0, 0.97).normalize();
        let pts = half_cylinder(
            base + dir * 0.2,
            dir,
            radius,
            0.6,
            Vector3::new(0.05, 0.0, 0.3),
            0.0015,
        );
        (pts, base, dir)
    }

    #[test]
    fn right_of_a_wall_facing_the_robot_is_minus_y() {
        let cfg = PerceptionConfig::default();
        assert!((scene(&cfg, Handedness::Right).right() + Vector3::y()).norm() < 1e-12);
    }

    #[test]
    fn edge_offset_of_an_upright_and_a_rolled_stick() {
        let right = -Vector3::y();
        let up = grasp_edge_offset(&Vector3::z(), &right, 0.02, 1.0);
        assert!((up - right * 0.02).norm() < 1e-12);
        // Rolled 30° sideways: the horizontal section is an ellipse 2r/cos30° wide.
        let rolled = Vector3::new(0.0, -(30f64).to_radians().sin(), (30f64).to_radians().cos());
        let left = grasp_edge_offset(&rolled, &right, 0.02, -1.0);
        assert!(
            (left.dot(&right) + 0.02 / (30f64).to_radians().cos()).abs() < 1e-9,
            "{left:?}"
        );
        assert!(left.z.abs() < 1e-12);
    }

    #[test]
    fn a_stick_gives_a_grasp_on_its_right_edge_at_grasp_height() {
        let cfg = PerceptionConfig::default();
        for (hand, sign) in [(Handedness::Right, 1.0), (Handedness::Left, -1.0)] {
            let s = scene(&cfg, hand);
            let (pts, base, dir) = stick(0.02, -0.1);
            let Found { target: t, detail } = grasp(&pts, &s).unwrap();
            let axis_at = base + dir * ((0.55 - base.z) / dir.z);
            let expected = axis_at + s.right() * 0.02 * sign;
            let pos = Vector3::from(t.grasp.position);
            assert!(
                (pos - expected).norm() < 0.004,
                "{hand:?}: {pos:?} vs {expected:?}"
            );
            assert!(Vector3::from(t.grasp.x_axis).dot(&dir) > (1f64).to_radians().cos());
            t.check().unwrap();
            assert!(t.confidence > 0.8, "{}", t.confidence);
            assert!((t.length - 0.6).abs() < 0.02 && t.field.radius == 0.1);
            assert_eq!(detail.grasp_height, GraspHeight::Site { z_m: 0.55 });
            // Seen whole and within its ends: only the fit and the camera's
            // calibration (1.2 cm, and 1.2° over the range) are left.
            let u = detail.uncertainty;
            let range = (pos - s.camera).norm();
            let calibration = 0.012_f64.hypot(range * 1.2_f64.to_radians());
            assert!(u.fit_m < 0.005, "{u:?}");
            assert!((u.calibration_m - calibration).abs() < 1e-12, "{u:?}");
            assert_eq!(u.extrapolation_m, 0.0);
            assert!(u.smoke_m < 0.001, "{u:?}");
            assert!((t.uncertainty_m - u.total_m()).abs() < 1e-12);
            assert!(t.uncertainty_m < calibration + 0.002, "{u:?}");
            assert!(u.axis_deg > 2.0 && u.axis_deg < 2.5, "{u:?}");
        }
    }

    #[test]
    fn a_stick_too_short_for_the_grasp_height_is_grasped_a_palm_below_its_top() {
        let mut cfg = PerceptionConfig::default();
        let (thin, base, dir) = stick(0.01, 0.0);
        // Seen up to z = 0.4 m, below the site's 0.55 m.
        let low: Vec<[f32; 3]> = thin.iter().filter(|p| p[2] < 0.4).copied().collect();
        let found = grasp(&low, &scene(&cfg, Handedness::Right)).unwrap();
        let GraspHeight::Lowered {
            z_m,
            site_m,
            seen_top_m,
        } = found.detail.grasp_height
        else {
            panic!("{:?}", found.detail);
        };
        assert_eq!(site_m, 0.55);
        assert!((seen_top_m - 0.4).abs() < 0.005, "{seen_top_m}");
        // A palm width (0.085 m) along the stick, which rises 0.968 per metre.
        assert!((z_m - (seen_top_m - 0.085 * dir.z)).abs() < 0.002, "{z_m}");
        let pos = Vector3::from(found.target.grasp.position);
        let on_axis = base + dir * ((z_m - base.z) / dir.z);
        assert!((pos.z - z_m).abs() < 1e-9);
        assert!((pos - on_axis - Vector3::new(0.0, -0.01, 0.0)).norm() < 0.004);
        assert_eq!(found.detail.uncertainty.extrapolation_m, 0.0);
        // Seen up to just below the site's height, it is grasped on what was
        // seen, not above it: a hand closed over a top short of the palm's
        // middle holds nothing.
        let near: Vec<[f32; 3]> = thin.iter().filter(|p| p[2] < 0.57).copied().collect();
        let found = grasp(&near, &scene(&cfg, Handedness::Right)).unwrap();
        assert!(
            matches!(found.detail.grasp_height, GraspHeight::Lowered { z_m, .. } if z_m < 0.5),
            "{:?}",
            found.detail.grasp_height
        );
        // With half a palm of it above the site's height, the site it is.
        let tall: Vec<[f32; 3]> = thin.iter().filter(|p| p[2] < 0.6).copied().collect();
        let found = grasp(&tall, &scene(&cfg, Handedness::Right)).unwrap();
        assert_eq!(found.detail.grasp_height, GraspHeight::Site { z_m: 0.55 });
        // Not below the lowest grasp.
        cfg.stick.min_grasp_height = 0.35;
        let err = grasp(&low, &scene(&cfg, Handedness::Right)).unwrap_err();
        assert!(
            matches!(err, Reject::BelowLowestGrasp { grasp, lowest, .. } if grasp < lowest),
            "{err}"
        );
        assert!(err.to_string().starts_with("out of reach"), "{err}");
    }

    #[test]
    fn the_uncertainty_grows_with_what_degrades_the_estimate() {
        let cfg = PerceptionConfig::default();
        let u = &cfg.uncertainty;
        let clear = Evidence {
            rms: 0.0015,
            support: 300,
            inliers: 3000,
            length: 0.6,
            radius_disagreement: 0.001,
            visible: 1.0,
            beyond: 0.0,
            range: 0.6,
        };
        let base = uncertainty(&clear, u);
        assert_eq!((base.smoke_m, base.extrapolation_m), (0.0, 0.0));
        let total = |e: Evidence| uncertainty(&e, u).total_m();
        // Smoke: fewer and noisier returns, holes in the silhouette.
        let smoky = Evidence {
            rms: 0.004,
            support: 30,
            inliers: 300,
            visible: 0.4,
            ..clear
        };
        let s = uncertainty(&smoky, u);
        assert!(s.fit_m > 1.5 * base.fit_m, "{s:?} vs {base:?}");
        // 2 % of 0.6 m for the 60 % of the silhouette that did not return.
        assert!((s.smoke_m - 0.02 * 0.6 * 0.6).abs() < 1e-12, "{s:?}");
        assert!(s.axis_deg > base.axis_deg);
        // Extrapolation: 5 cm past the seen end at the axis error.
        let e = uncertainty(
            &Evidence {
                beyond: 0.05,
                ..clear
            },
            u,
        );
        assert!(
            (e.extrapolation_m - 0.05 * base.axis_deg.to_radians()).abs() < 0.0005,
            "{e:?}"
        );
        // Calibration: the turn acts over the range.
        let far = uncertainty(
            &Evidence {
                range: 1.2,
                ..clear
            },
            u,
        );
        assert!(far.calibration_m > base.calibration_m);
        let mut exact = cfg.uncertainty.clone();
        exact.calibration_sigma_m = 0.0;
        exact.calibration_sigma_deg = 0.0;
        assert_eq!(uncertainty(&clear, &exact).calibration_m, 0.0);
        for worse in [
            smoky,
            Evidence {
                beyond: 0.05,
                ..clear
            },
            Evidence {
                range: 1.2,
                ..clear
            },
        ] {
            assert!(total(worse) > total(clear));
        }
    }

    #[test]
    fn rejects_name_their_reason() {
        let cfg = PerceptionConfig::default();
        let s = scene(&cfg, Handedness::Right);
        let (pts, _, _) = stick(0.06, 0.0);
        let err = grasp(&pts, &s).unwrap_err();
        assert!(
            matches!(err, Reject::TooWide { width, .. } if width > 0.1),
            "{err}"
        );
        assert!(err.to_string().starts_with("too wide"));

        let (thin, _, _) = stick(0.01, 0.0);
        let thin_short: Vec<[f32; 3]> = thin
            .iter()
            .filter(|p| p[2] > 0.5 && p[2] < 0.56)
            .copied()
            .collect();
        assert!(matches!(
            grasp(&thin_short, &s),
            Err(Reject::TooShort { .. })
        ));

        // Its lower end hidden far above the grasp height.
        let high: Vec<[f32; 3]> = thin.iter().filter(|p| p[2] > 0.62).copied().collect();
        let err = grasp(&high, &s).unwrap_err();
        assert!(
            matches!(err, Reject::AboveGraspHeight { low, .. } if low > 0.615),
            "{err}"
        );
        assert!(err.to_string().starts_with("out of reach"), "{err}");
        // Just above it: extrapolated down, with the axis error over the gap.
        let above: Vec<[f32; 3]> = thin.iter().filter(|p| p[2] > 0.58).copied().collect();
        let found = grasp(&above, &s).unwrap();
        assert_eq!(found.detail.grasp_height, GraspHeight::Site { z_m: 0.55 });
        assert!(found.detail.uncertainty.extrapolation_m > 0.0005);
    }

    #[test]
    fn a_blob_is_too_wide_and_a_bent_rod_not_line_like() {
        let cfg = PerceptionConfig::default();
        let s = scene(&cfg, Handedness::Right);
        let blob: Vec<[f32; 3]> = (0..2000)
            .map(|i| {
                [
                    0.6,
                    -0.15 + (i % 40) as f32 * 0.0075,
                    0.4 + (i / 40) as f32 * 0.006,
                ]
            })
            .collect();
        assert!(matches!(grasp(&blob, &s), Err(Reject::TooWide { .. })));
        // An L: 0.4 m up, then 0.4 m sideways.
        let bent: Vec<[f32; 3]> = (0..800)
            .map(|i| {
                let t = (i % 400) as f32 * 0.001;
                if i < 400 {
                    [0.7, 0.0, 0.3 + t]
                } else {
                    [0.7, -t, 0.7]
                }
            })
            .collect();
        let err = grasp(&bent, &s).unwrap_err();
        assert!(
            matches!(err, Reject::NotLineLike { .. } | Reject::TooWide { .. }),
            "{err}"
        );
    }

    #[test]
    fn row_fill_counts_holes() {
        let full: Vec<u32> = (0..10)
            .flat_map(|r| (5..15).map(move |c| r * 100 + c))
            .collect();
        assert!(
            (row_fill(Pixels {
                indices: &full,
                width: 100
            }) - 1.0)
                .abs()
                < 1e-12
        );
        let holed: Vec<u32> = full
            .iter()
            .copied()
            .filter(|p| p % 2 == 0 || p % 100 == 5 || p % 100 == 14)
            .collect();
        let f = row_fill(Pixels {
            indices: &holed,
            width: 100,
        });
        assert!((f - 0.6).abs() < 1e-9, "{f}");
    }

    #[test]
    fn collinear_pieces_merge_and_parallel_sticks_do_not() {
        let cfg = PerceptionConfig::default();
        let dir = Vector3::new(0.25, 0.0, 0.97).normalize();
        let a = Line {
            point: Vector3::new(0.6, 0.0, 0.2),
            direction: dir,
        };
        let b = Line {
            point: a.at(0.4) + Vector3::new(0.0, 0.005, 0.0),
            direction: dir,
        };
        let c = Line {
            point: a.point + Vector3::new(0.0, 0.1, 0.0),
            direction: dir,
        };
        assert!(collinear(&a, &b, &cfg.stick));
        assert!(!collinear(&a, &c, &cfg.stick));
    }
}
