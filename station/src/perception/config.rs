//! Tunables of the perception pipeline, as read from the `[perception]` table of
//! `config/station.toml`.

use common::config::{Validate, Validator};
use serde::Deserialize;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerceptionConfig {
    /// Seed of every random choice, so a frame always gives the same result.
    pub seed: u64,
    /// Returns nearer or farther than this from the camera are ignored, m.
    pub min_range: f64,
    pub max_range: f64,
    pub wall: WallConfig,
    pub floor: FloorConfig,
    pub cluster: ClusterConfig,
    pub stick: StickConfig,
    pub confidence: ConfidenceConfig,
    pub uncertainty: UncertaintyConfig,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallConfig {
    pub iterations: u32,
    pub score_samples: u32,
    /// Inlier distance, m.
    pub threshold: f64,
    /// The wall's normal is at most this far from horizontal, deg.
    pub max_tilt_deg: f64,
    /// Share of the valid points the wall must explain.
    pub min_inlier_fraction: f64,
    /// The wall's inliers spread at least this much (standard deviation) in both
    /// directions, m.
    pub min_spread: f64,
    /// A wall hides what is behind it: at most this share of the points may lie
    /// farther than twice the margin behind it.
    pub max_behind_fraction: f64,
    /// Points nearer the wall than this are wall, m.
    pub margin: f64,
    /// Points farther in front of the wall than this are ignored, m.
    pub max_front: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FloorConfig {
    pub iterations: u32,
    /// The floor's normal is at most this far from vertical, deg.
    pub max_tilt_deg: f64,
    /// Inlier distance, m.
    pub threshold: f64,
    /// A floor needs at least this many inliers…
    pub min_points: u32,
    /// …spread at least this much (standard deviation) in both directions, m;
    /// a horizontal slice through several upright sticks is not a floor.
    pub min_spread: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClusterConfig {
    /// Points closer than this are one object, m.
    pub tolerance: f64,
    /// Half-size of the pixel window searched for neighbours in an organised cloud.
    pub grid_radius: u32,
    /// A point takes part only with at least `min_support` other points within
    /// `support_radius` (m); 0 keeps every point.
    pub support_radius: f64,
    pub min_support: u32,
    /// Smaller clusters are noise and not reported.
    pub min_points: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StickConfig {
    pub iterations: u32,
    pub score_samples: u32,
    /// Share of a cluster's points within half a palm of its line for it to be a stick.
    pub min_inlier_fraction: f64,
    /// Largest angle between a stick and the wall plane, deg (beyond it y_g = n_w × x_g
    /// is ill-defined).
    pub max_wall_angle_deg: f64,
    /// How far below the lowest seen point of a stick the grasp height may
    /// lie, m (its foot may be hidden).
    pub grasp_reach: f64,
    /// A stick seen only farther below the grasp height is grasped a palm
    /// width below its seen top, but not below this height, m: the hand would
    /// meet the floor.
    pub min_grasp_height: f64,
    /// Half-height of the slice around the grasp height whose points support it, m.
    pub grasp_slab: f64,
    /// Clusters on one line (direction within this angle, deg, and within
    /// `merge_distance` of each other's line, m) are one stick broken by an occluder.
    pub merge_angle_deg: f64,
    pub merge_distance: f64,
    /// At most this many points per cluster take part in the cylinder iterations.
    pub fit_points: u32,
    /// A cluster whose line is within this of horizontal, deg, and whose every
    /// point is within `lying_max_height` of the floor (m) is a stick lying on
    /// the floor: not a target, but reported.
    pub lying_max_tilt_deg: f64,
    pub lying_max_height: f64,
    /// A cluster too wide for the palm is two sticks side by side when two
    /// lines explain it with an empty space this wide between them (m), which
    /// holds at most `split_gap_share` of its points (smoke returns).
    pub split_gap: f64,
    pub split_gap_share: f64,
}

/// Each factor of the confidence ramps linearly from 0 at its bad end to 1 at its good end.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConfidenceConfig {
    /// RMS cylinder residual, m: [good, bad].
    pub residual: [f64; 2],
    /// Cluster size: [bad, good].
    pub points: [f64; 2],
    /// Visible fraction of the stick's silhouette: [bad, good].
    pub visible: [f64; 2],
    /// Share of points on the cylinder surface: [bad, good].
    pub on_surface: [f64; 2],
    /// Points near the grasp height: [bad, good].
    pub grasp_support: [f64; 2],
    /// |silhouette half-width − fitted radius|, m: [good, bad].
    pub radius_mismatch: [f64; 2],
}

/// What the 1-σ uncertainty of a target is made of, besides the fit itself.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UncertaintyConfig {
    /// Position uncertainty no fit gets below (the stick model's error), m.
    pub floor_m: f64,
    /// Direction error no axis fit gets below, deg; it grows the uncertainty
    /// of a grasp extrapolated past the seen end of a stick.
    pub axis_floor_deg: f64,
    /// The camera's extrinsic calibration, 1 σ: the optical frame may be this
    /// far from where the station believes it, m…
    pub calibration_sigma_m: f64,
    /// …and turned by this much, deg, which moves a point by its range times
    /// the angle.
    pub calibration_sigma_deg: f64,
    /// In thick smoke the returns that get through come back this share of
    /// their range short; scaled by the share of the stick's silhouette that
    /// did not return.
    pub smoke_range_bias: f64,
}

impl Default for PerceptionConfig {
    fn default() -> Self {
        PerceptionConfig {
            seed: 1,
            min_range: 0.2,
            max_range: 6.0,
            wall: WallConfig {
                iterations: 200,
                score_samples: 3000,
                threshold: 0.01,
                max_tilt_deg: 30.0,
                min_inlier_fraction: 0.3,
                min_spread: 0.1,
                max_behind_fraction: 0.05,
                margin: 0.015,
                max_front: 0.8,
            },
            floor: FloorConfig {
                iterations: 100,
                max_tilt_deg: 15.0,
                threshold: 0.015,
                min_points: 500,
                min_spread: 0.08,
            },
            cluster: ClusterConfig {
                tolerance: 0.02,
                grid_radius: 2,
                support_radius: 0.01,
                min_support: 2,
                min_points: 100,
            },
            stick: StickConfig {
                iterations: 100,
                score_samples: 500,
                min_inlier_fraction: 0.8,
                max_wall_angle_deg: 60.0,
                grasp_reach: 0.05,
                min_grasp_height: 0.15,
                grasp_slab: 0.03,
                merge_angle_deg: 5.0,
                merge_distance: 0.02,
                fit_points: 2000,
                lying_max_tilt_deg: 20.0,
                lying_max_height: 0.12,
                split_gap: 0.01,
                split_gap_share: 0.02,
            },
            confidence: ConfidenceConfig {
                residual: [0.003, 0.008],
                points: [100.0, 800.0],
                visible: [0.3, 0.8],
                on_surface: [0.6, 0.9],
                grasp_support: [10.0, 100.0],
                radius_mismatch: [0.004, 0.012],
            },
            uncertainty: UncertaintyConfig {
                floor_m: 0.003,
                axis_floor_deg: 2.0,
                calibration_sigma_m: 0.012,
                calibration_sigma_deg: 1.2,
                smoke_range_bias: 0.02,
            },
        }
    }
}

impl Validate for PerceptionConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("min_range", self.min_range, 0.0, 10.0, "m");
        v.range("max_range", self.max_range, 0.1, 50.0, "m");
        if self.min_range >= self.max_range {
            v.error("min_range", "must be below max_range");
        }
        v.nested("wall", &self.wall);
        v.nested("floor", &self.floor);
        v.nested("cluster", &self.cluster);
        v.nested("stick", &self.stick);
        v.nested("confidence", &self.confidence);
        v.nested("uncertainty", &self.uncertainty);
    }
}

impl Validate for WallConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("iterations", f64::from(self.iterations), 1.0, 100_000.0, "");
        v.range(
            "score_samples",
            f64::from(self.score_samples),
            10.0,
            1_000_000.0,
            "",
        );
        v.range("threshold", self.threshold, 0.001, 0.1, "m");
        v.range("max_tilt_deg", self.max_tilt_deg, 0.0, 89.0, "deg");
        v.range(
            "min_inlier_fraction",
            self.min_inlier_fraction,
            0.01,
            1.0,
            "",
        );
        v.range("min_spread", self.min_spread, 0.0, 5.0, "m");
        v.range(
            "max_behind_fraction",
            self.max_behind_fraction,
            0.0,
            1.0,
            "",
        );
        v.range("margin", self.margin, 0.0, 0.2, "m");
        v.range("max_front", self.max_front, 0.05, 5.0, "m");
        if self.margin >= self.max_front {
            v.error("margin", "must be below max_front");
        }
    }
}

impl Validate for FloorConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("iterations", f64::from(self.iterations), 0.0, 100_000.0, "");
        v.range("max_tilt_deg", self.max_tilt_deg, 0.0, 45.0, "deg");
        v.range("threshold", self.threshold, 0.001, 0.1, "m");
        v.range("min_points", f64::from(self.min_points), 3.0, 1e7, "");
        v.range("min_spread", self.min_spread, 0.0, 5.0, "m");
    }
}

impl Validate for ClusterConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("tolerance", self.tolerance, 0.001, 0.2, "m");
        v.range("grid_radius", f64::from(self.grid_radius), 1.0, 10.0, "px");
        v.range("support_radius", self.support_radius, 0.001, 0.1, "m");
        v.range(
            "min_support",
            f64::from(self.min_support),
            0.0,
            1000.0,
            "points",
        );
        v.range("min_points", f64::from(self.min_points), 3.0, 1e7, "");
    }
}

impl Validate for StickConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("iterations", f64::from(self.iterations), 1.0, 100_000.0, "");
        v.range(
            "score_samples",
            f64::from(self.score_samples),
            10.0,
            1_000_000.0,
            "",
        );
        v.range(
            "min_inlier_fraction",
            self.min_inlier_fraction,
            0.0,
            1.0,
            "",
        );
        v.range(
            "max_wall_angle_deg",
            self.max_wall_angle_deg,
            1.0,
            85.0,
            "deg",
        );
        v.range("grasp_reach", self.grasp_reach, 0.0, 1.0, "m");
        v.range("min_grasp_height", self.min_grasp_height, 0.0, 3.0, "m");
        v.range("grasp_slab", self.grasp_slab, 0.002, 0.5, "m");
        v.range("merge_angle_deg", self.merge_angle_deg, 0.0, 45.0, "deg");
        v.range("merge_distance", self.merge_distance, 0.0, 0.5, "m");
        v.range("fit_points", f64::from(self.fit_points), 20.0, 1e6, "");
        v.range(
            "lying_max_tilt_deg",
            self.lying_max_tilt_deg,
            0.0,
            45.0,
            "deg",
        );
        v.range("lying_max_height", self.lying_max_height, 0.01, 0.5, "m");
        v.range("split_gap", self.split_gap, 0.001, 0.2, "m");
        v.range("split_gap_share", self.split_gap_share, 0.0, 0.5, "");
    }
}

impl Validate for ConfidenceConfig {
    fn validate(&self, v: &mut Validator) {
        let mut ramp = |field: &str, r: [f64; 2], max: f64, unit: &str| {
            v.range_each(field, &r, 0.0, max, unit);
            if r[0] >= r[1] {
                v.error(field, format!("[{}, {}] must be increasing", r[0], r[1]));
            }
        };
        ramp("residual", self.residual, 0.1, "m");
        ramp("points", self.points, 1e7, "");
        ramp("visible", self.visible, 1.0, "");
        ramp("on_surface", self.on_surface, 1.0, "");
        ramp("grasp_support", self.grasp_support, 1e7, "");
        ramp("radius_mismatch", self.radius_mismatch, 0.1, "m");
    }
}

impl Validate for UncertaintyConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("floor_m", self.floor_m, 0.0, 0.5, "m");
        v.range("axis_floor_deg", self.axis_floor_deg, 0.0, 45.0, "deg");
        v.range(
            "calibration_sigma_m",
            self.calibration_sigma_m,
            0.0,
            0.5,
            "m",
        );
        v.range(
            "calibration_sigma_deg",
            self.calibration_sigma_deg,
            0.0,
            45.0,
            "deg",
        );
        v.range("smoke_range_bias", self.smoke_range_bias, 0.0, 0.5, "");
    }
}
