//! `station perceive`: one PLY cloud through the perception pipeline, printed as
//! text or as the JSON object the issue specifies.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use common::clock::MonotonicClock;
use common::cloud::{Cloud as PlyCloud, PlyError, read_ply};
use common::config::ConfigError;
use common::robot::{Handedness, RobotConfig};
use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};

use crate::app::config::StationConfig;
use crate::perception::{self, Cloud, GraspHeight, Grid, Perception, PerceptionError, Request};
use common::geometry::Hand;

/// What the command was asked, with the command line's overrides of the config.
#[derive(Debug, Clone)]
pub struct PerceiveOptions {
    pub cloud: PathBuf,
    pub config: PathBuf,
    pub camera_pose: Option<Isometry3<f64>>,
    pub hand: Option<Handedness>,
    pub grasp_height: Option<f64>,
}

#[derive(Debug, thiserror::Error)]
pub enum PerceiveError {
    #[error("cannot read the cloud {path}: {source}")]
    ReadCloud {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path} is not a usable PLY cloud: {source}")]
    Ply {
        path: PathBuf,
        #[source]
        source: PlyError,
    },
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{path}: {source}")]
    Perception {
        path: PathBuf,
        #[source]
        source: PerceptionError,
    },
}

/// Reads the config, the robot's hand and the cloud, and runs the pipeline.
pub fn run(opts: &PerceiveOptions) -> Result<Perception, PerceiveError> {
    let cfg = StationConfig::load(&opts.config)?;
    let robot = RobotConfig::load(&cfg.robot)?;
    let mut hand = Hand::from(&robot.tool);
    if let Some(h) = opts.hand {
        hand.handedness = h;
    }
    let bytes = std::fs::read(&opts.cloud).map_err(|source| PerceiveError::ReadCloud {
        path: opts.cloud.clone(),
        source,
    })?;
    let ply = read_ply(&bytes).map_err(|source| PerceiveError::Ply {
        path: opts.cloud.clone(),
        source,
    })?;
    let request = Request {
        base_from_camera: opts.camera_pose.unwrap_or_else(|| cfg.camera.isometry()),
        hand,
        grasp_height: opts.grasp_height.unwrap_or(cfg.grasp_height),
        config: &cfg.perception,
    };
    perception::perceive(cloud_of(&ply), &request, &MonotonicClock::new()).map_err(|source| {
        PerceiveError::Perception {
            path: opts.cloud.clone(),
            source,
        }
    })
}

/// The pipeline's view of a cloud read from a file.
pub fn cloud_of(ply: &PlyCloud) -> Cloud<'_> {
    Cloud {
        points: ply.points(),
        grid: ply.as_organized().map(|c| Grid {
            width: c.width as usize,
            height: c.height as usize,
        }),
    }
}

/// `x,y,z,qw,qx,qy,qz` (base_from_camera); the quaternion must be unit length
/// within 1 %, and is renormalised.
pub fn parse_pose(text: &str) -> Result<Isometry3<f64>, String> {
    let values: Vec<f64> = text
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<f64>()
                .map_err(|_| format!("`{}` is not a number", s.trim()))
        })
        .collect::<Result<_, _>>()?;
    let [x, y, z, qw, qx, qy, qz] = values[..] else {
        return Err(format!(
            "expected 7 comma-separated numbers x,y,z,qw,qx,qy,qz, got {}",
            values.len()
        ));
    };
    if values.iter().any(|v| !v.is_finite()) {
        return Err("every value must be finite".into());
    }
    let q = Quaternion::new(qw, qx, qy, qz);
    if (q.norm() - 1.0).abs() > 0.01 {
        return Err(format!(
            "the quaternion (qw, qx, qy, qz) has norm {:.4}, not 1",
            q.norm()
        ));
    }
    Ok(Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_quaternion(q),
    ))
}

/// The human-readable summary.
pub fn describe(p: &Perception, path: &Path) -> String {
    let v3 = |v: [f64; 3]| format!("({:.3}, {:.3}, {:.3})", v[0], v[1], v[2]);
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{}: wall n = {}, offset {:.3} m; {} target(s), {} rejected; {:.1} ms",
        path.display(),
        v3(p.plane.normal),
        p.plane.offset,
        p.targets.len(),
        p.rejected.len(),
        p.timing_ms.total
    );
    for (i, (t, d)) in p.targets.iter().zip(&p.details).enumerate() {
        let _ = writeln!(
            out,
            "  target {}: grasp at {} m, x_g {}, length {:.3} m, confidence {:.2}, ±{:.3} m, {} points",
            i + 1,
            v3(t.grasp.position),
            v3(t.grasp.x_axis),
            t.length,
            t.confidence,
            t.uncertainty_m,
            t.points
        );
        if let GraspHeight::Lowered {
            z_m,
            site_m,
            seen_top_m,
        } = d.grasp_height
        {
            let _ = writeln!(
                out,
                "    grasped at z = {z_m:.3} m, below the grasp height {site_m:.3} m: its seen top is at {seen_top_m:.3} m"
            );
        }
        let u = &d.uncertainty;
        let _ = writeln!(
            out,
            "    uncertainty (1 σ): fit {:.3} m, extrapolation {:.3} m, smoke {:.3} m, calibration {:.3} m; axis {:.1}°",
            u.fit_m, u.extrapolation_m, u.smoke_m, u.calibration_m, u.axis_deg
        );
    }
    for r in &p.rejected {
        let _ = writeln!(out, "  rejected ({} points): {}", r.points, r.reason);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn poses_parse_and_absurd_ones_are_named() {
        let p = parse_pose("0.05, 0, 0.3, 1, 0, 0, 0").unwrap();
        assert!((p.translation.vector - Vector3::new(0.05, 0.0, 0.3)).norm() < 1e-12);
        assert!(parse_pose("1,2,3").unwrap_err().contains("got 3"));
        assert!(
            parse_pose("0,0,0,2,0,0,0")
                .unwrap_err()
                .contains("norm 2.0000")
        );
        assert!(parse_pose("0,0,x,1,0,0,0").unwrap_err().contains("`x`"));
        assert!(
            parse_pose("0,0,inf,1,0,0,0")
                .unwrap_err()
                .contains("finite")
        );
    }
}
