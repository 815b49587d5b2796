//! The model against Pinocchio on the shipped URDF, from the golden file written by
//! `tools/pinocchio/golden.py` (which `golden.py check` re-derives from Pinocchio).
//!
//! Agreement means, element by element, |ours − pinocchio| ≤ 1e-9 · max(1, |pinocchio|):
//! relative for large entries, absolute 1e-9 for entries near zero, where a relative
//! test would only compare rounding noise.

use std::path::{Path, PathBuf};

use common::model::{DOF, Frame, JointVector, RobotModel, Terms};
use common::robot::PoseConfig;
use nalgebra::{DMatrix, Isometry3, Vector3};
use serde::Deserialize;

const TOLERANCE: f64 = 1e-9;

#[derive(Deserialize)]
struct Golden {
    urdf: PathBuf,
    flange_link: String,
    flange_from_tcp: PoseConfig,
    gravity: [f64; 3],
    samples: Vec<Sample>,
}

#[derive(Deserialize)]
struct Pose {
    translation: [f64; 3],
    rotation: [[f64; 3]; 3],
}

#[derive(Deserialize)]
struct Sample {
    q: [f64; DOF],
    qd: [f64; DOF],
    flange: Pose,
    tcp: Pose,
    jacobian_tcp: [[f64; DOF]; 6],
    mass_matrix: [[f64; DOF]; DOF],
    gravity: [f64; DOF],
    coriolis: [f64; DOF],
}

fn workspace() -> &'static Path {
    Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/.."))
}

fn golden() -> Golden {
    let path = workspace().join("tools/pinocchio/iiwa14_golden.json");
    let text = std::fs::read_to_string(&path).expect("golden file is committed");
    serde_json::from_str(&text).expect("golden file parses")
}

fn rows<const C: usize>(rows: &[[f64; C]]) -> DMatrix<f64> {
    DMatrix::from_fn(rows.len(), C, |r, c| rows[r][c])
}

fn pose_matrix(p: &Isometry3<f64>) -> DMatrix<f64> {
    let h = p.to_homogeneous();
    DMatrix::from_fn(3, 4, |r, c| h[(r, c)])
}

fn golden_pose(p: &Pose) -> DMatrix<f64> {
    DMatrix::from_fn(3, 4, |r, c| {
        if c < 3 {
            p.rotation[r][c]
        } else {
            p.translation[r]
        }
    })
}

/// Worst violation of the tolerance, as a multiple of it (≤ 1 passes).
fn worst(ours: &DMatrix<f64>, theirs: &DMatrix<f64>) -> f64 {
    assert_eq!(ours.shape(), theirs.shape());
    ours.iter()
        .zip(theirs.iter())
        .map(|(a, b)| (a - b).abs() / (TOLERANCE * b.abs().max(1.0)))
        .fold(0.0, f64::max)
}

#[test]
fn model_agrees_with_pinocchio() {
    let golden = golden();
    assert!(
        golden.samples.len() >= 200,
        "golden file has {} samples",
        golden.samples.len()
    );
    let urdf = std::fs::read_to_string(workspace().join(&golden.urdf)).expect("URDF readable");
    let mut model =
        RobotModel::from_urdf_str(&urdf, &golden.flange_link, Vector3::from(golden.gravity))
            .expect("URDF loads");
    model.set_tcp(golden.flange_from_tcp.isometry());

    let mut terms = Terms::default();
    let mut failures = Vec::new();
    for (n, s) in golden.samples.iter().enumerate() {
        let q = JointVector::from(s.q);
        let qd = JointVector::from(s.qd);
        model.compute_all(&q, &qd, Frame::Tcp, &mut terms);
        let checks = [
            (
                "flange pose",
                pose_matrix(&terms.flange),
                golden_pose(&s.flange),
            ),
            ("tcp pose", pose_matrix(&terms.tcp), golden_pose(&s.tcp)),
            (
                "jacobian",
                DMatrix::from_column_slice(6, DOF, terms.jacobian.as_slice()),
                rows(&s.jacobian_tcp),
            ),
            (
                "mass matrix",
                DMatrix::from_column_slice(DOF, DOF, terms.mass_matrix.as_slice()),
                rows(&s.mass_matrix),
            ),
            (
                "gravity",
                DMatrix::from_column_slice(DOF, 1, terms.gravity.as_slice()),
                DMatrix::from_column_slice(DOF, 1, &s.gravity),
            ),
            (
                "coriolis",
                DMatrix::from_column_slice(DOF, 1, terms.coriolis.as_slice()),
                DMatrix::from_column_slice(DOF, 1, &s.coriolis),
            ),
        ];
        for (what, ours, theirs) in checks {
            let w = worst(&ours, &theirs);
            if w > 1.0 {
                failures.push(format!("sample {n}: {what} off by {w:.1}× the tolerance"));
            }
        }
    }
    assert!(
        failures.is_empty(),
        "{} disagreements:\n{}",
        failures.len(),
        failures.join("\n")
    );
}

#[test]
fn golden_tcp_is_the_configured_palm_frame() {
    let golden = golden();
    let cfg =
        common::robot::RobotConfig::load(&workspace().join("config/robot/iiwa14-softhand.toml"))
            .expect("sample config loads");
    assert_eq!(golden.flange_from_tcp, cfg.tool.flange_from_palm);
    assert_eq!(golden.flange_link, cfg.flange_link);
    assert_eq!(golden.gravity, cfg.gravity);
}
