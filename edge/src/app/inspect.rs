//! `edge model`: evaluates the robot model at one configuration, for people
//! checking a URDF or tool definition and for scripted tests.

use std::fmt;
use std::io::Write;

use anyhow::Context;
use common::cli::CommonArgs;
use common::model::{DOF, Frame, JointLimits, JointVector, RobotModel, Terms, cartesian_inertia};
use common::robot::RobotConfig;
use nalgebra::{Isometry3, SMatrix};
use serde::Serialize;

/// Where the Jacobian and Λ are taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum TcpChoice {
    /// The SoftHand's palm frame from the robot config.
    Palm,
    /// The URDF's flange link.
    Flange,
}

/// Arguments of `edge model`. The model includes the configured tool's inertia.
#[derive(Debug, Clone, clap::Args)]
pub struct ModelArgs {
    /// The shared options again, so `edge model --config FILE` works where the
    /// top level does not take options together with a subcommand.
    #[command(flatten)]
    pub common: CommonArgs,
    /// Joint positions in rad, seven comma-separated values.
    #[arg(
        long,
        value_name = "Q1,...,Q7",
        value_delimiter = ',',
        allow_hyphen_values = true,
        required = true
    )]
    pub q: Vec<f64>,
    /// Joint velocities in rad/s, seven comma-separated values (default: zero).
    #[arg(
        long,
        value_name = "QD1,...,QD7",
        value_delimiter = ',',
        allow_hyphen_values = true
    )]
    pub qd: Option<Vec<f64>>,
    /// Frame for the TCP pose, the Jacobian and Λ.
    #[arg(long, value_enum, default_value_t = TcpChoice::Palm)]
    pub tcp: TcpChoice,
    /// Print one JSON object instead of a readable listing.
    #[arg(long)]
    pub json: bool,
}

/// Why the joint values on the command line cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InspectError {
    #[error("--{name} needs {DOF} comma-separated values, got {found}")]
    WrongCount { name: &'static str, found: usize },
    #[error("--{name}: value {index} ({value}) is not a finite number")]
    NonFinite {
        name: &'static str,
        index: usize,
        value: f64,
    },
}

fn joint_vector(name: &'static str, values: &[f64]) -> Result<JointVector, InspectError> {
    if values.len() != DOF {
        return Err(InspectError::WrongCount {
            name,
            found: values.len(),
        });
    }
    if let Some((index, &value)) = values.iter().enumerate().find(|(_, v)| !v.is_finite()) {
        return Err(InspectError::NonFinite {
            name,
            index: index + 1,
            value,
        });
    }
    Ok(JointVector::from_column_slice(values))
}

impl ModelArgs {
    /// q and q̇ as checked joint vectors.
    pub fn joints(&self) -> Result<(JointVector, JointVector), InspectError> {
        let q = joint_vector("q", &self.q)?;
        let qd = match &self.qd {
            Some(values) => joint_vector("qd", values)?,
            None => JointVector::zeros(),
        };
        Ok((q, qd))
    }
}

/// Human-readable notes for positions or velocities beyond the URDF limits; the
/// model still evaluates there, so these warn rather than fail.
pub fn limit_warnings(limits: &JointLimits, q: &JointVector, qd: &JointVector) -> Vec<String> {
    let mut warnings = Vec::new();
    for i in 0..DOF {
        if q[i] < limits.lower[i] || q[i] > limits.upper[i] {
            warnings.push(format!(
                "q{} = {} rad is outside the joint limits [{:.4}, {:.4}] rad",
                i + 1,
                q[i],
                limits.lower[i],
                limits.upper[i]
            ));
        }
        if qd[i].abs() > limits.velocity[i] {
            warnings.push(format!(
                "qd{} = {} rad/s exceeds the velocity limit {:.4} rad/s",
                i + 1,
                qd[i],
                limits.velocity[i]
            ));
        }
    }
    warnings
}

/// A pose as printed: position in m, unit quaternion w, x, y, z.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PoseReport {
    pub position: [f64; 3],
    pub quaternion: [f64; 4],
}

impl From<&Isometry3<f64>> for PoseReport {
    fn from(p: &Isometry3<f64>) -> Self {
        let t = p.translation.vector;
        let r = p.rotation;
        PoseReport {
            position: [t.x, t.y, t.z],
            quaternion: [r.w, r.i, r.j, r.k],
        }
    }
}

/// Everything `edge model` prints.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub tcp_pose: PoseReport,
    pub flange_pose: PoseReport,
    pub jacobian: [[f64; DOF]; 6],
    pub mass_matrix: [[f64; DOF]; DOF],
    pub gravity: [f64; DOF],
    pub coriolis: [f64; DOF],
    pub lambda: [[f64; 6]; 6],
}

fn rows<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> [[f64; C]; R] {
    std::array::from_fn(|r| std::array::from_fn(|c| m[(r, c)]))
}

/// Evaluates the model at (q, q̇). With [`TcpChoice::Flange`] the TCP is moved to
/// the flange, so `tcp_pose`, the Jacobian and Λ all refer to the flange.
pub fn evaluate(model: &RobotModel, q: &JointVector, qd: &JointVector, tcp: TcpChoice) -> Report {
    let mut model = model.clone();
    if tcp == TcpChoice::Flange {
        model.set_tcp(Isometry3::identity());
    }
    let mut terms = Terms::default();
    model.compute_all(q, qd, Frame::Tcp, &mut terms);
    Report {
        tcp_pose: (&terms.tcp).into(),
        flange_pose: (&terms.flange).into(),
        jacobian: rows(&terms.jacobian),
        mass_matrix: rows(&terms.mass_matrix),
        gravity: terms.gravity.into(),
        coriolis: terms.coriolis.into(),
        lambda: rows(&cartesian_inertia(&terms.jacobian, &terms.mass_matrix)),
    }
}

fn write_rows<const C: usize>(
    f: &mut fmt::Formatter<'_>,
    title: &str,
    rows: &[[f64; C]],
) -> fmt::Result {
    writeln!(f, "{title}")?;
    for row in rows {
        for v in row {
            write!(f, " {v:>11.5}")?;
        }
        writeln!(f)?;
    }
    Ok(())
}

fn write_pose(f: &mut fmt::Formatter<'_>, title: &str, p: &PoseReport) -> fmt::Result {
    let [x, y, z] = p.position;
    let [w, qx, qy, qz] = p.quaternion;
    writeln!(
        f,
        "{title:<12} position [{x:.5}, {y:.5}, {z:.5}] m, quaternion (w, x, y, z) [{w:.5}, {qx:.5}, {qy:.5}, {qz:.5}]"
    )
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write_pose(f, "TCP", &self.tcp_pose)?;
        write_pose(f, "flange", &self.flange_pose)?;
        write_rows(
            f,
            "Jacobian at the TCP (rows vx vy vz wx wy wz):",
            &self.jacobian,
        )?;
        write_rows(f, "mass matrix M(q), kg m²:", &self.mass_matrix)?;
        write_rows(f, "gravity torque g(q), N m:", &[self.gravity])?;
        write_rows(
            f,
            "Coriolis and centrifugal C(q, qd) qd, N m:",
            &[self.coriolis],
        )?;
        write_rows(f, "Cartesian inertia Λ at the TCP:", &self.lambda)
    }
}

/// `edge model`: load the robot config (the `--config` file if given, as an option
/// of `model` or of `edge`), evaluate, print.
pub fn run(common: &CommonArgs, args: &ModelArgs) -> anyhow::Result<()> {
    let (q, qd) = args.joints()?;
    let common = if args.common.config.is_some() {
        &args.common
    } else {
        common
    };
    let path = common.config_path("robot/iiwa14-softhand.toml");
    let cfg = RobotConfig::load(&path)?;
    let model = RobotModel::from_config(&cfg)
        .with_context(|| format!("{}: cannot build the robot model", path.display()))?;
    for warning in limit_warnings(model.limits(), &q, &qd) {
        eprintln!("warning: {warning}");
    }
    let report = evaluate(&model, &q, &qd, args.tcp);
    // Written, not printed, so a closed pipe is an error rather than a panic.
    let mut out = std::io::stdout().lock();
    if args.json {
        writeln!(out, "{}", serde_json::to_string_pretty(&report)?)?;
    } else {
        write!(out, "{report}")?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::tests::model;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: ModelArgs,
    }

    fn parse(argv: &[&str]) -> Result<ModelArgs, clap::Error> {
        Cli::try_parse_from(std::iter::once("model").chain(argv.iter().copied())).map(|c| c.args)
    }

    #[test]
    fn negative_values_and_defaults_parse() {
        let args = parse(&["--q", "-0.5,0.5,0,-1.2,0,0.8,-3"]).expect("parses");
        assert_eq!(args.q, vec![-0.5, 0.5, 0.0, -1.2, 0.0, 0.8, -3.0]);
        assert_eq!(args.tcp, TcpChoice::Palm);
        assert!(!args.json);
        let (q, qd) = args.joints().expect("seven finite values");
        assert_eq!(q[6], -3.0);
        assert_eq!(qd, JointVector::zeros());
    }

    #[test]
    fn velocities_frame_and_json_parse() {
        let args = parse(&[
            "--q=0,0,0,0,0,0,0",
            "--qd",
            "-1,2,0,0,0,0,0.5",
            "--tcp",
            "flange",
            "--json",
        ])
        .expect("parses");
        assert_eq!(args.tcp, TcpChoice::Flange);
        assert!(args.json);
        assert_eq!(args.joints().expect("valid").1[1], 2.0);
    }

    #[test]
    fn wrong_counts_are_rejected() {
        let short = parse(&["--q", "0,0,0"]).expect("clap accepts any count");
        assert_eq!(
            short.joints(),
            Err(InspectError::WrongCount {
                name: "q",
                found: 3
            })
        );
        let long = parse(&["--q", "0,0,0,0,0,0,0", "--qd", "0,0,0,0,0,0,0,0"]).expect("parses");
        assert_eq!(
            long.joints(),
            Err(InspectError::WrongCount {
                name: "qd",
                found: 8
            })
        );
    }

    #[test]
    fn non_finite_and_non_numeric_values_are_rejected() {
        let args = parse(&["--q", "0,0,NaN,0,0,0,0"]).expect("NaN is a float to clap");
        assert!(matches!(
            args.joints(),
            Err(InspectError::NonFinite {
                name: "q",
                index: 3,
                ..
            })
        ));
        let args = parse(&["--q", "0,0,0,0,0,0,0", "--qd", "0,inf,0,0,0,0,0"]).expect("parses");
        assert!(matches!(
            args.joints(),
            Err(InspectError::NonFinite {
                name: "qd",
                index: 2,
                ..
            })
        ));
        assert!(parse(&["--q", "0,0,zero,0,0,0,0"]).is_err());
        assert!(parse(&[]).is_err(), "--q is required");
        assert!(parse(&["--q", "0,0,0,0,0,0,0", "--tcp", "wrist"]).is_err());
    }

    #[test]
    fn a_robot_config_can_be_named_after_the_subcommand() {
        let args = parse(&["--config", "other.toml", "--q", "0,0,0,0,0,0,0"]).expect("parses");
        assert_eq!(
            args.common.config,
            Some(std::path::PathBuf::from("other.toml"))
        );
    }

    #[test]
    fn limit_violations_are_named() {
        let model = model();
        let mut q = JointVector::zeros();
        q[1] = 2.5;
        let mut qd = JointVector::zeros();
        qd[6] = -10.0;
        let warnings = limit_warnings(model.limits(), &q, &qd);
        assert_eq!(warnings.len(), 2);
        assert!(warnings[0].starts_with("q2 = 2.5 rad"));
        assert!(warnings[1].starts_with("qd7 = -10 rad/s"));
        assert!(
            limit_warnings(model.limits(), &JointVector::zeros(), &JointVector::zeros()).is_empty()
        );
    }

    #[test]
    fn json_has_the_documented_keys_and_shapes() {
        let q = JointVector::from_column_slice(&[0.0, 0.5, 0.0, -1.2, 0.0, 0.8, 0.0]);
        let report = evaluate(&model(), &q, &JointVector::zeros(), TcpChoice::Palm);
        let value = serde_json::to_value(&report).expect("serialises");
        let object = value.as_object().expect("one object");
        let mut keys: Vec<&str> = object.keys().map(String::as_str).collect();
        keys.sort_unstable();
        assert_eq!(
            keys,
            [
                "coriolis",
                "flange_pose",
                "gravity",
                "jacobian",
                "lambda",
                "mass_matrix",
                "tcp_pose"
            ]
        );
        assert_eq!(value["jacobian"].as_array().map(Vec::len), Some(6));
        assert_eq!(value["jacobian"][0].as_array().map(Vec::len), Some(7));
        assert_eq!(value["lambda"][5].as_array().map(Vec::len), Some(6));
        assert_eq!(
            value["tcp_pose"]["quaternion"].as_array().map(Vec::len),
            Some(4)
        );
        // At rest C q̇ vanishes; the palm sits 0.10 m beyond the flange.
        assert!(report.coriolis.iter().all(|c| *c == 0.0));
        let offset: f64 = (0..3)
            .map(|i| (report.tcp_pose.position[i] - report.flange_pose.position[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!((offset - 0.10).abs() < 1e-12, "palm offset {offset}");
    }

    #[test]
    fn flange_choice_moves_the_tcp_to_the_flange() {
        let q = JointVector::from_column_slice(&[0.3, 0.5, -0.2, -1.2, 0.4, 0.8, 0.1]);
        let model = model();
        let palm = evaluate(&model, &q, &JointVector::zeros(), TcpChoice::Palm);
        let flange = evaluate(&model, &q, &JointVector::zeros(), TcpChoice::Flange);
        assert_eq!(flange.tcp_pose, flange.flange_pose);
        assert_eq!(flange.flange_pose, palm.flange_pose);
        assert_eq!(flange.mass_matrix, palm.mass_matrix);
        // Angular rows agree; linear rows differ by the lever arm to the palm.
        assert_eq!(flange.jacobian[3..], palm.jacobian[3..]);
        assert!((0..DOF).any(|c| (flange.jacobian[0][c] - palm.jacobian[0][c]).abs() > 1e-3));
    }
}
