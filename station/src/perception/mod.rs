//! The paper's Method B (object localisation and grasp pose extraction) as a
//! sans-IO pipeline: one depth cloud and the camera pose in, the wall plane, the
//! targets in removal order and the rejected clusters out.
//!
//! Stages: transform to the base frame → wall plane (RANSAC + least squares) →
//! floor removal → Euclidean clusters of what stands in front of the wall → per
//! cluster a line, a cylinder and the stick test → grasp frames, fields, ordering.
//!
//! The floor is a plane too, often as large as the visible wall. The wall is taken
//! as the plane with the most inliers among those whose normal is within
//! `wall.max_tilt_deg` of horizontal; the floor is then removed from the points in
//! front of the wall (a near-horizontal plane that is large and spread out), so it
//! neither becomes a cluster nor joins the sticks standing on it into one.

pub mod cluster;
pub mod config;
pub mod fit;
mod moments;
pub mod plane;
pub mod rng;
pub mod split;
pub mod stick;
#[cfg(test)]
pub(crate) mod synthetic;

use common::clock::Clock;
use common::geometry::{Hand, Plane, Target, TargetSet};
use nalgebra::{Isometry3, Vector3};
use serde::Serialize;

pub use config::PerceptionConfig;
use moments::Moments;
use plane::{PlaneSearch, distance_f32};
use rng::SplitMix64;
use stick::{Found, Pixels, Scene};
pub use stick::{GraspHeight, Lying, TargetDetail, Uncertainty};

/// Fewer valid returns than this cannot hold a wall and a stick.
const MIN_VALID_POINTS: usize = 100;

/// A depth cloud in the camera's optical frame (z forward, x right, y down), NaN
/// for missing returns; `grid` is the image size when the cloud is organised.
#[derive(Debug, Clone, Copy)]
pub struct Cloud<'a> {
    pub points: &'a [[f32; 3]],
    pub grid: Option<Grid>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grid {
    pub width: usize,
    pub height: usize,
}

/// What the pipeline is asked, besides the cloud.
#[derive(Debug, Clone, Copy)]
pub struct Request<'a> {
    pub base_from_camera: Isometry3<f64>,
    pub hand: Hand,
    /// Base-frame z of the grasp, m.
    pub grasp_height: f64,
    pub config: &'a PerceptionConfig,
}

/// The result for one frame, in the base frame; serialises as `station perceive --json`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Perception {
    pub plane: WallPlane,
    pub targets: Vec<Target>,
    /// One per target, in the same order: where its grasp height came from and
    /// what its uncertainty is made of.
    pub details: Vec<TargetDetail>,
    pub rejected: Vec<Rejected>,
    pub timing_ms: Timing,
}

impl Perception {
    /// The targets as the target set the edge takes.
    pub fn target_set(&self, frame_stamp_ns: u64) -> TargetSet {
        TargetSet {
            frame_stamp_ns,
            source: "perception".to_owned(),
            targets: self.targets.clone(),
        }
    }
}

/// n·p + offset = 0 with n toward the camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct WallPlane {
    pub normal: [f64; 3],
    pub offset: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Rejected {
    pub points: u32,
    pub reason: String,
    /// Set when the cluster is a stick lying on the floor.
    pub lying: Option<Lying>,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Timing {
    pub total: f64,
    pub transform: f64,
    pub wall: f64,
    pub floor: f64,
    pub cluster: f64,
    pub fit: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PerceptionError {
    #[error("the cloud claims a {width}×{height} grid ({} pixels) but holds {points} points", width * height)]
    GridMismatch {
        width: usize,
        height: usize,
        points: usize,
    },
    #[error(
        "only {valid} of {points} points are finite returns between {min_range} and {max_range} m from the camera; need at least {needed}"
    )]
    TooFewPoints {
        valid: usize,
        points: usize,
        min_range: f64,
        max_range: f64,
        needed: usize,
    },
    #[error(
        "no wall: the best plane with a normal within {max_tilt_deg}° of horizontal explains {inliers} of {points} points, need {needed}"
    )]
    NoPlane {
        inliers: usize,
        points: usize,
        needed: usize,
        max_tilt_deg: f64,
    },
    #[error(
        "no wall: the best wall-like plane spreads only {spread:.3} m (σ) across, need {needed} m"
    )]
    NarrowPlane { spread: f64, needed: f64 },
    #[error(
        "no wall: {:.0}% of the points lie behind the best plane, but a wall hides what is behind it (at most {:.0}%)",
        fraction * 100.0,
        allowed * 100.0
    )]
    PlaneNotBehind { fraction: f64, allowed: f64 },
    #[error("the camera pose is not a finite rigid transform")]
    BadPose,
    #[error("the grasp height {0} m is not finite")]
    BadGraspHeight(f64),
}

/// Runs the whole pipeline on one frame. The stage timings come from `clock`; a
/// clock that does not move (a `ManualClock` never advanced) makes the outputs
/// bit-identical run to run.
pub fn perceive(
    cloud: Cloud<'_>,
    req: &Request<'_>,
    clock: &impl Clock,
) -> Result<Perception, PerceptionError> {
    let cfg = req.config;
    let start = now_ms(clock);
    let mut timing = Timing::default();
    let mut since = start;
    check_request(&cloud, req)?;
    let camera = req.base_from_camera.translation.vector;

    let base = to_base(&cloud, req);
    lap(clock, &mut timing.transform, &mut since);

    let valid = base.points.len();
    if valid < MIN_VALID_POINTS {
        return Err(PerceptionError::TooFewPoints {
            valid,
            points: cloud.points.len(),
            min_range: cfg.min_range,
            max_range: cfg.max_range,
            needed: MIN_VALID_POINTS,
        });
    }
    let wall = find_wall(&base.points, &camera, cfg)?;
    let (inliers, behind, mut front) = split_by_wall(&base, &wall, cfg);
    let behind_fraction = behind as f64 / valid as f64;
    if behind_fraction > cfg.wall.max_behind_fraction {
        return Err(PerceptionError::PlaneNotBehind {
            fraction: behind_fraction,
            allowed: cfg.wall.max_behind_fraction,
        });
    }
    let needed = (cfg.wall.min_inlier_fraction * valid as f64).ceil() as usize;
    if inliers < needed {
        return Err(PerceptionError::NoPlane {
            inliers,
            points: valid,
            needed,
            max_tilt_deg: cfg.wall.max_tilt_deg,
        });
    }
    lap(clock, &mut timing.wall, &mut since);

    let floor = remove_floor(&mut front, cfg);
    lap(clock, &mut timing.floor, &mut since);

    drop_unsupported(&mut front, cloud.grid, cfg);
    // With the stray returns gone, the points of a stick that smoke left full
    // of holes still lie within the tolerance of each other, if not within a
    // pixel window: organised or not, the same 3-D neighbourhood joins them.
    let clusters = cluster::euclidean_clusters(
        &front.points,
        cluster::Neighbourhood::KdTree,
        cfg.cluster.tolerance,
        cfg.cluster.min_points as usize,
    );
    lap(clock, &mut timing.cluster, &mut since);

    let scene = Scene {
        wall,
        camera,
        hand: req.hand,
        grasp_height: req.grasp_height,
        stick: &cfg.stick,
        confidence: &cfg.confidence,
        uncertainty: &cfg.uncertainty,
    };
    let split = split::SplitRule {
        gap: cfg.stick.split_gap,
        gap_share: cfg.stick.split_gap_share,
        min_points: cfg.cluster.min_points as usize,
    };
    let (found, rejected) = fit_clusters(
        &front,
        &clusters,
        cloud.grid,
        &scene,
        floor.as_ref(),
        &split,
        cfg.seed,
    );
    let (targets, details) = found.into_iter().map(|f| (f.target, f.detail)).unzip();
    lap(clock, &mut timing.fit, &mut since);
    timing.total = now_ms(clock) - start;

    Ok(Perception {
        plane: WallPlane {
            normal: wall.normal.into(),
            offset: wall.offset,
        },
        targets,
        details,
        rejected,
        timing_ms: timing,
    })
}

fn now_ms(clock: &impl Clock) -> f64 {
    clock.now_ns() as f64 * 1e-6
}

/// Stores the time since `since` in `slot` and restarts from now.
fn lap(clock: &impl Clock, slot: &mut f64, since: &mut f64) {
    let now = now_ms(clock);
    *slot = now - *since;
    *since = now;
}

fn check_request(cloud: &Cloud<'_>, req: &Request<'_>) -> Result<(), PerceptionError> {
    if let Some(g) = cloud.grid
        && g.width * g.height != cloud.points.len()
    {
        return Err(PerceptionError::GridMismatch {
            width: g.width,
            height: g.height,
            points: cloud.points.len(),
        });
    }
    let pose = &req.base_from_camera;
    let finite = pose.translation.vector.iter().all(|v| v.is_finite())
        && pose.rotation.coords.iter().all(|v| v.is_finite());
    if !finite {
        return Err(PerceptionError::BadPose);
    }
    if !req.grasp_height.is_finite() {
        return Err(PerceptionError::BadGraspHeight(req.grasp_height));
    }
    Ok(())
}

/// Points in the base frame with the pixel each came from.
struct BasePoints {
    points: Vec<[f32; 3]>,
    pixels: Vec<u32>,
}

fn to_base(cloud: &Cloud<'_>, req: &Request<'_>) -> BasePoints {
    let r = req.base_from_camera.rotation.to_rotation_matrix();
    let m = r.matrix().map(|v| v as f32);
    let t = req.base_from_camera.translation.vector.map(|v| v as f32);
    let (lo2, hi2) = (
        (req.config.min_range * req.config.min_range) as f32,
        (req.config.max_range * req.config.max_range) as f32,
    );
    let mut out = BasePoints {
        points: Vec::with_capacity(cloud.points.len()),
        pixels: Vec::with_capacity(cloud.points.len()),
    };
    for (i, q) in cloud.points.iter().enumerate() {
        let r2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2];
        // NaN fails both comparisons, so missing returns drop out here too.
        if !(r2 >= lo2 && r2 <= hi2) {
            continue;
        }
        out.points.push([
            m[(0, 0)] * q[0] + m[(0, 1)] * q[1] + m[(0, 2)] * q[2] + t.x,
            m[(1, 0)] * q[0] + m[(1, 1)] * q[1] + m[(1, 2)] * q[2] + t.y,
            m[(2, 0)] * q[0] + m[(2, 1)] * q[1] + m[(2, 2)] * q[2] + t.z,
        ]);
        out.pixels.push(i as u32);
    }
    out
}

fn find_wall(
    points: &[[f32; 3]],
    camera: &Vector3<f64>,
    cfg: &PerceptionConfig,
) -> Result<Plane, PerceptionError> {
    let no_plane = |inliers| PerceptionError::NoPlane {
        inliers,
        points: points.len(),
        needed: (cfg.wall.min_inlier_fraction * points.len() as f64).ceil() as usize,
        max_tilt_deg: cfg.wall.max_tilt_deg,
    };
    let search = PlaneSearch {
        iterations: cfg.wall.iterations,
        score_samples: cfg.wall.score_samples as usize,
        threshold: cfg.wall.threshold,
        abs_normal_z: (0.0, cfg.wall.max_tilt_deg.to_radians().sin()),
    };
    let mut rng = SplitMix64::new(cfg.seed);
    let hyp = plane::ransac(points, &search, &mut rng).ok_or_else(|| no_plane(0))?;
    let wall = plane::refit(points, &hyp.plane, &search).ok_or_else(|| no_plane(0))?;
    // A wall is wide both ways; the front stripe of a stick is a plane too, but narrow.
    let c = wall.coefficients();
    let stride = (points.len() / search.score_samples.max(1)).max(1);
    let mut m = Moments::new(-wall.normal * wall.offset);
    points
        .iter()
        .step_by(stride)
        .filter(|p| distance_f32(&c, p).abs() < cfg.wall.threshold as f32)
        .for_each(|p| m.add(p));
    let spread = m.principal_axes().1[1].max(0.0).sqrt();
    if spread < cfg.wall.min_spread {
        return Err(PerceptionError::NarrowPlane {
            spread,
            needed: cfg.wall.min_spread,
        });
    }
    Ok(wall.facing(camera))
}

/// Counts the wall's inliers and the points behind it (beyond twice the margin), and
/// keeps the points in front of it.
fn split_by_wall(
    base: &BasePoints,
    wall: &Plane,
    cfg: &PerceptionConfig,
) -> (usize, usize, BasePoints) {
    let c = wall.coefficients();
    let (thr, margin, max_front) = (
        cfg.wall.threshold as f32,
        cfg.wall.margin as f32,
        cfg.wall.max_front as f32,
    );
    let mut inliers = 0;
    let mut behind = 0;
    let mut front = BasePoints {
        points: Vec::new(),
        pixels: Vec::new(),
    };
    for (p, &px) in base.points.iter().zip(&base.pixels) {
        let d = distance_f32(&c, p);
        if d.abs() < thr {
            inliers += 1;
        } else if d < -2.0 * margin {
            behind += 1;
        }
        if d > margin && d < max_front {
            front.points.push(*p);
            front.pixels.push(px);
        }
    }
    (inliers, behind, front)
}

/// Removes the floor's points from `front` and returns the floor, when one is found.
fn remove_floor(front: &mut BasePoints, cfg: &PerceptionConfig) -> Option<Plane> {
    let f = &cfg.floor;
    if f.iterations == 0 || front.points.len() < f.min_points as usize {
        return None;
    }
    let search = PlaneSearch {
        iterations: f.iterations,
        score_samples: cfg.wall.score_samples as usize,
        threshold: f.threshold,
        abs_normal_z: (f.max_tilt_deg.to_radians().cos(), 1.0),
    };
    let mut rng = SplitMix64::new(cfg.seed.wrapping_add(1));
    let floor = plane::ransac(&front.points, &search, &mut rng)
        .and_then(|h| plane::refit(&front.points, &h.plane, &search))?;
    let c = floor.coefficients();
    let thr = f.threshold as f32;
    let on_floor = |p: &[f32; 3]| distance_f32(&c, p).abs() < thr;
    let mut m = Moments::new(-floor.normal * floor.offset);
    front
        .points
        .iter()
        .filter(|p| on_floor(p))
        .for_each(|p| m.add(p));
    let (_, spread) = m.principal_axes();
    if m.count() < f.min_points as usize || spread[1].max(0.0).sqrt() < f.min_spread {
        return None;
    }
    let keep: Vec<bool> = front.points.iter().map(|p| !on_floor(p)).collect();
    let mut k = keep.iter();
    front.points.retain(|_| *k.next().unwrap_or(&true));
    let mut k = keep.iter();
    front.pixels.retain(|_| *k.next().unwrap_or(&true));
    Some(floor)
}

/// Keeps the points with enough neighbours: smoke's early returns lie alone,
/// each at its own depth, where a surface's returns have neighbours all round.
fn drop_unsupported(front: &mut BasePoints, grid: Option<Grid>, cfg: &PerceptionConfig) {
    let c = &cfg.cluster;
    if c.min_support == 0 {
        return;
    }
    let neighbourhood = match grid {
        Some(grid) => cluster::Neighbourhood::Grid {
            width: grid.width,
            height: grid.height,
            pixels: &front.pixels,
            radius: c.grid_radius as usize,
        },
        None => cluster::Neighbourhood::KdTree,
    };
    let keep = cluster::supported(
        &front.points,
        neighbourhood,
        c.support_radius,
        c.min_support as usize,
    );
    let mut k = keep.iter();
    front.points.retain(|_| *k.next().unwrap_or(&true));
    let mut k = keep.iter();
    front.pixels.retain(|_| *k.next().unwrap_or(&true));
}

/// How many times a too-wide cluster may split: up to four sticks side by side.
const SPLITS: u32 = 2;

/// Points of one cluster (or part of one), their pixels, and their line.
struct Part<'a> {
    points: &'a [[f32; 3]],
    pixels: &'a [u32],
    line: fit::Line,
}

/// The stick test on `part`; a part too wide for the palm that is two sticks
/// side by side is tested as both, `splits` more times at most.
fn analyse_part(
    part: &Part<'_>,
    grid: Option<Grid>,
    scene: &Scene<'_>,
    split: &split::SplitRule,
    splits: u32,
    targets: &mut Vec<Found>,
    rejected: &mut Vec<Rejected>,
) {
    let px = grid.map(|gr| Pixels {
        indices: part.pixels,
        width: gr.width,
    });
    let reason = match stick::analyse(part.points, px, &part.line, scene) {
        Ok(t) => return targets.push(t),
        Err(reason) => reason,
    };
    let halves = (splits > 0 && matches!(reason, stick::Reject::TooWide { .. }))
        .then(|| split::side_by_side(part.points, &part.line, &scene.wall.normal, split))
        .flatten();
    let Some(halves) = halves else {
        return rejected.push(Rejected {
            points: part.points.len() as u32,
            reason: reason.to_string(),
            lying: None,
        });
    };
    for half in halves {
        let points: Vec<[f32; 3]> = half.indices.iter().map(|&i| part.points[i]).collect();
        let pixels: Vec<u32> = half.indices.iter().map(|&i| part.pixels[i]).collect();
        let half = Part {
            points: &points,
            pixels: &pixels,
            line: half.line,
        };
        analyse_part(&half, grid, scene, split, splits - 1, targets, rejected);
    }
}

/// Line per cluster, collinear pieces merged, then the stick test; sticks in
/// removal order (right to left for a right hand).
fn fit_clusters(
    front: &BasePoints,
    clusters: &[Vec<u32>],
    grid: Option<Grid>,
    scene: &Scene<'_>,
    floor: Option<&Plane>,
    split: &split::SplitRule,
    seed: u64,
) -> (Vec<Found>, Vec<Rejected>) {
    let gather = |idx: &[u32]| -> (Vec<[f32; 3]>, Vec<u32>) {
        idx.iter()
            .map(|&i| (front.points[i as usize], front.pixels[i as usize]))
            .unzip()
    };
    let rng_for =
        |k: usize| SplitMix64::new(seed ^ (k as u64 + 1).wrapping_mul(0xD1B5_4A32_D192_ED03));
    let lines: Vec<Option<fit::Line>> = clusters
        .iter()
        .enumerate()
        .map(|(k, idx)| stick::cluster_line(&gather(idx).0, scene, &mut rng_for(k)))
        .collect();

    // Group collinear clusters; each group keeps the position of its first cluster.
    let mut group: Vec<usize> = (0..clusters.len()).collect();
    for i in 0..clusters.len() {
        for j in i + 1..clusters.len() {
            if let (Some(a), Some(b)) = (&lines[i], &lines[j])
                && group[j] == j
                && stick::collinear(a, b, scene.stick)
            {
                group[j] = group[i];
            }
        }
    }

    let side = scene.hand.side();
    let right = scene.right();
    let mut targets = Vec::new();
    let mut rejected = Vec::new();
    for g in 0..clusters.len() {
        let members: Vec<usize> = (0..clusters.len()).filter(|&k| group[k] == g).collect();
        if members.is_empty() {
            continue;
        }
        let mut idx: Vec<u32> = members
            .iter()
            .flat_map(|&k| clusters[k].iter().copied())
            .collect();
        idx.sort_unstable();
        let (points, pixels) = gather(&idx);
        let line = if members.len() == 1 {
            lines[g]
        } else {
            stick::cluster_line(&points, scene, &mut rng_for(g))
        };
        if let (Some(line), Some(floor)) = (&line, floor)
            && let Some(lying) = stick::lying(&points, line, floor, scene)
        {
            rejected.push(Rejected {
                points: points.len() as u32,
                reason: format!(
                    "lies on the floor: {:.2} m long, {:.2} m from the wall",
                    lying.length_m, lying.from_wall_m
                ),
                lying: Some(lying),
            });
            continue;
        }
        match line {
            Some(line) => {
                let part = Part {
                    points: &points,
                    pixels: &pixels,
                    line,
                };
                analyse_part(
                    &part,
                    grid,
                    scene,
                    split,
                    SPLITS,
                    &mut targets,
                    &mut rejected,
                );
            }
            None => rejected.push(Rejected {
                points: points.len() as u32,
                reason: stick::Reject::NoLine.to_string(),
                lying: None,
            }),
        }
    }
    let key = |f: &Found| side * Vector3::from(f.target.grasp.position).dot(&right);
    targets.sort_by(|a, b| key(b).total_cmp(&key(a)));
    (targets, rejected)
}

#[cfg(test)]
mod tests {
    use super::synthetic::{ToyScene, toy_camera_pose};
    use super::*;
    use common::clock::ManualClock;
    use common::robot::Handedness;

    const W: usize = 320;
    const H: usize = 240;
    const F: f64 = 262.5;

    fn hand(handedness: Handedness) -> Hand {
        Hand {
            palm_width: 0.085,
            finger_length: 0.1,
            handedness,
        }
    }

    /// Half a palm below the top of the toy camera's view (0.547 m at the wall).
    const SITE_HEIGHT: f64 = 0.5;

    fn stick_at(y: f64, radius: f64) -> (Vector3<f64>, Vector3<f64>, f64, (f64, f64)) {
        let dir = Vector3::new(-0.25, 0.0, 0.97).normalize();
        (Vector3::new(0.55, y, 0.0), dir, radius, (0.0, 1.0))
    }

    fn run(
        scene: &ToyScene,
        handedness: Handedness,
        organised: bool,
    ) -> Result<Perception, PerceptionError> {
        let pts = scene.render(W, H, F);
        let cfg = PerceptionConfig::default();
        let req = Request {
            base_from_camera: toy_camera_pose(),
            hand: hand(handedness),
            grasp_height: SITE_HEIGHT,
            config: &cfg,
        };
        let grid = organised.then_some(Grid {
            width: W,
            height: H,
        });
        perceive(Cloud { points: &pts, grid }, &req, &ManualClock::default())
    }

    #[test]
    fn wall_floor_and_three_sticks_organised_and_not() {
        let scene = ToyScene {
            wall: true,
            floor: true,
            sticks: vec![
                stick_at(0.25, 0.02),
                stick_at(-0.2, 0.015),
                stick_at(0.02, 0.03),
            ],
        };
        for organised in [true, false] {
            let out = run(&scene, Handedness::Right, organised).unwrap();
            let n = Vector3::from(out.plane.normal);
            assert!(
                (n + Vector3::x()).norm() < 1e-3 && (out.plane.offset - 0.8).abs() < 1e-3,
                "{:?}",
                out.plane
            );
            assert_eq!(
                out.targets.len(),
                3,
                "organised {organised}: {:?}",
                out.rejected
            );
            let ys: Vec<f64> = out.targets.iter().map(|t| t.grasp.position[1]).collect();
            // Right to left: y rising; each on its stick's right (−y) edge.
            for (y, (y0, r)) in ys.iter().zip([(-0.2, 0.015), (0.02, 0.03), (0.25, 0.02)]) {
                assert!((y - (y0 - r)).abs() < 0.005, "{ys:?}");
            }
            for t in &out.targets {
                assert!((t.grasp.position[2] - SITE_HEIGHT).abs() < 1e-9);
                let x = Vector3::from(t.grasp.x_axis);
                assert!(
                    x.angle(&Vector3::new(-0.25, 0.0, 0.97)) < 1f64.to_radians(),
                    "{x:?}"
                );
                t.check().unwrap();
            }
        }
    }

    /// 1.5 cm between their surfaces, inside the cluster tolerance (2 cm): one
    /// cluster, too wide for the palm, that is two sticks.
    #[test]
    fn two_sticks_nearer_than_the_cluster_tolerance_are_two_targets() {
        let scene = ToyScene {
            wall: true,
            floor: true,
            sticks: vec![stick_at(0.0, 0.02), stick_at(0.055, 0.02)],
        };
        for organised in [true, false] {
            let out = run(&scene, Handedness::Right, organised).unwrap();
            let ys: Vec<f64> = out.targets.iter().map(|t| t.grasp.position[1]).collect();
            assert_eq!(ys.len(), 2, "organised {organised}: {:?}", out.rejected);
            assert!(
                (ys[0] + 0.02).abs() < 0.005 && (ys[1] - 0.035).abs() < 0.005,
                "organised {organised}: {ys:?}"
            );
        }
    }

    #[test]
    fn a_left_hand_grasps_left_edges_left_to_right() {
        let scene = ToyScene {
            wall: true,
            floor: false,
            sticks: vec![stick_at(0.15, 0.02), stick_at(-0.15, 0.02)],
        };
        let out = run(&scene, Handedness::Left, true).unwrap();
        let ys: Vec<f64> = out.targets.iter().map(|t| t.grasp.position[1]).collect();
        assert_eq!(ys.len(), 2);
        assert!(
            (ys[0] - 0.17).abs() < 0.005 && (ys[1] + 0.13).abs() < 0.005,
            "{ys:?}"
        );
    }

    #[test]
    fn floor_alone_is_no_wall_and_an_empty_wall_has_no_targets() {
        let floor_only = ToyScene {
            wall: false,
            floor: true,
            sticks: vec![],
        };
        assert!(matches!(
            run(&floor_only, Handedness::Right, true),
            Err(PerceptionError::NoPlane { .. })
        ));
        let empty = ToyScene {
            wall: true,
            floor: true,
            sticks: vec![],
        };
        let out = run(&empty, Handedness::Right, true).unwrap();
        assert!(
            out.targets.is_empty() && out.rejected.is_empty(),
            "{:?}",
            out.rejected
        );
    }

    #[test]
    fn a_stick_lying_on_the_floor_is_reported_with_where_it_lies() {
        // Lying along y, 0.15 m in front of the wall, beside one that leans.
        let lying = (
            Vector3::new(0.65, -0.3, 0.03),
            Vector3::y(),
            0.03,
            (0.0, 0.4),
        );
        let scene = ToyScene {
            wall: true,
            floor: true,
            sticks: vec![stick_at(0.25, 0.02), lying],
        };
        // High and looking down 35°, so the floor in front of the wall is in view.
        let down = 35f64.to_radians();
        let z = Vector3::new(down.cos(), 0.0, -down.sin());
        let x = -Vector3::y();
        let pose = Isometry3::from_parts(
            nalgebra::Translation3::new(-0.3, 0.0, 1.0),
            nalgebra::UnitQuaternion::from_rotation_matrix(
                &nalgebra::Rotation3::from_basis_unchecked(&[x, z.cross(&x), z]),
            ),
        );
        let pts = scene.render_from(&pose, W, H, F);
        let cfg = PerceptionConfig::default();
        let req = Request {
            base_from_camera: pose,
            hand: hand(Handedness::Right),
            grasp_height: SITE_HEIGHT,
            config: &cfg,
        };
        let cloud = Cloud {
            points: &pts,
            grid: Some(Grid {
                width: W,
                height: H,
            }),
        };
        let out = perceive(cloud, &req, &ManualClock::default()).unwrap();
        assert_eq!(out.targets.len(), 1, "{:?}", out.rejected);
        let found: Vec<Lying> = out.rejected.iter().filter_map(|r| r.lying).collect();
        let [l] = found[..] else {
            panic!("one lying stick: {:?}", out.rejected);
        };
        assert!((l.from_wall_m - 0.15).abs() < 0.02, "{l:?}");
        assert!((l.centre[1] + 0.1).abs() < 0.05, "{l:?}");
        assert!(l.length_m > 0.3 && l.length_m < 0.42, "{l:?}");
    }

    #[test]
    fn floor_removal_leaves_coplanar_sticks_whole() {
        let scene = ToyScene {
            wall: true,
            floor: true,
            sticks: [-0.25, -0.08, 0.08, 0.25]
                .iter()
                .map(|&y| stick_at(y, 0.03))
                .collect(),
        };
        let with_floor = run(&scene, Handedness::Right, true).unwrap();
        let points: Vec<u32> = with_floor.targets.iter().map(|t| t.points).collect();
        assert_eq!(points.len(), 4, "{:?}", with_floor.rejected);
        let pts = scene.render(W, H, F);
        let mut cfg = PerceptionConfig::default();
        cfg.floor.iterations = 0;
        let req = Request {
            base_from_camera: toy_camera_pose(),
            hand: hand(Handedness::Right),
            grasp_height: SITE_HEIGHT,
            config: &cfg,
        };
        let grid = Some(Grid {
            width: W,
            height: H,
        });
        let without =
            perceive(Cloud { points: &pts, grid }, &req, &ManualClock::default()).unwrap();
        // Only the few points within the floor threshold at the sticks' feet may go.
        for (a, b) in points.iter().zip(&without.targets) {
            assert!(*a as f64 >= 0.95 * b.points as f64, "{a} vs {}", b.points);
        }
    }

    #[test]
    fn same_seed_same_output() {
        let scene = ToyScene {
            wall: true,
            floor: true,
            sticks: vec![stick_at(0.1, 0.02)],
        };
        assert_eq!(
            run(&scene, Handedness::Right, true),
            run(&scene, Handedness::Right, true)
        );
    }

    #[test]
    fn bad_inputs_are_named() {
        let cfg = PerceptionConfig::default();
        let req = Request {
            base_from_camera: toy_camera_pose(),
            hand: hand(Handedness::Right),
            grasp_height: SITE_HEIGHT,
            config: &cfg,
        };
        let pts = vec![[f32::NAN; 3]; 12];
        let grid = Some(Grid {
            width: 4,
            height: 4,
        });
        let err =
            perceive(Cloud { points: &pts, grid }, &req, &ManualClock::default()).unwrap_err();
        assert!(
            err.to_string()
                .contains("4×4 grid (16 pixels) but holds 12"),
            "{err}"
        );
        let err = perceive(
            Cloud {
                points: &pts,
                grid: None,
            },
            &req,
            &ManualClock::default(),
        )
        .unwrap_err();
        assert!(
            matches!(
                err,
                PerceptionError::TooFewPoints {
                    valid: 0,
                    points: 12,
                    ..
                }
            ),
            "{err}"
        );
    }
}
