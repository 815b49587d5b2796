use nalgebra::{Isometry3, Matrix3, Matrix6, Point3, Translation3, UnitQuaternion, Vector3};
use proptest::prelude::*;

use super::*;

const IIWA_URDF: &str = include_str!(concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/../config/robot/iiwa14.urdf"
));
const GRAVITY: Vector3<f64> = Vector3::new(0.0, 0.0, -9.81);

fn arm() -> RobotModel {
    RobotModel::from_urdf_str(IIWA_URDF, "lbr_link_ee", GRAVITY).expect("the shipped URDF loads")
}

/// The arm with an off-axis tool, so no symmetry of the bare arm hides a mistake.
fn tooled_arm() -> RobotModel {
    let mut model = arm();
    model.set_tcp(Isometry3::from_parts(
        Translation3::new(0.02, -0.01, 0.1),
        UnitQuaternion::from_euler_angles(0.3, -0.2, 0.5),
    ));
    model.attach(&Inertia {
        mass: 0.8,
        com: Vector3::new(0.01, 0.02, 0.06),
        inertia_at_com: Matrix3::new(
            0.002, 0.0001, 0.0, 0.0001, 0.0015, 0.0002, 0.0, 0.0002, 0.001,
        ),
    });
    model
}

fn within_limits() -> impl Strategy<Value = JointVector> {
    let limits = arm().limits().clone();
    prop::array::uniform7(0.0..1.0f64).prop_map(move |u| {
        JointVector::from_fn(|i, _| limits.lower[i] + u[i] * (limits.upper[i] - limits.lower[i]))
    })
}

fn velocities() -> impl Strategy<Value = JointVector> {
    prop::array::uniform7(-2.0..2.0f64).prop_map(JointVector::from)
}

fn close<const R: usize, const C: usize>(
    a: &nalgebra::SMatrix<f64, R, C>,
    b: &nalgebra::SMatrix<f64, R, C>,
    tol: f64,
) -> bool {
    (a - b).amax() <= tol * b.amax().max(1.0)
}

/// Angular velocity ω from two nearby rotations: R(t+h) R(t−h)ᵀ ≈ exp([ω] 2h).
fn angular_difference(plus: &Isometry3<f64>, minus: &Isometry3<f64>, step: f64) -> Vector3<f64> {
    (plus.rotation * minus.rotation.inverse()).scaled_axis() / (2.0 * step)
}

const STEP: f64 = 1e-6;

fn kinetic_energy(model: &RobotModel, q: &JointVector, qd: &JointVector) -> f64 {
    0.5 * (qd.transpose() * model.mass_matrix(q) * qd)[(0, 0)]
}

fn potential_energy(model: &RobotModel, q: &JointVector) -> f64 {
    let poses = model.link_poses(q);
    (1..=DOF)
        .map(|l| {
            let body = model.body_inertia(l);
            let c = poses[l].transform_point(&body.com.into());
            -body.mass * model.gravity().dot(&c.coords)
        })
        .sum()
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn mass_matrix_is_symmetric_positive_definite(q in within_limits()) {
        let m = tooled_arm().mass_matrix(&q);
        prop_assert!((m - m.transpose()).amax() < 1e-12);
        let smallest = m.symmetric_eigenvalues().min();
        prop_assert!(smallest > 1e-4, "smallest eigenvalue {smallest}");
    }

    #[test]
    fn rnea_is_m_qdd_plus_c_qd_plus_g(q in within_limits(), qd in velocities(), qdd in velocities()) {
        let model = tooled_arm();
        let tau = model.inverse_dynamics(&q, &qd, &qdd);
        let expected = model.mass_matrix(&q) * qdd + model.coriolis_torque(&q, &qd) + model.gravity_torque(&q);
        prop_assert!(close(&tau, &expected, 1e-11), "{tau} vs {expected}");
    }

    #[test]
    fn jacobian_matches_differences_of_forward_kinematics(q in within_limits()) {
        let model = tooled_arm();
        for (frame, pose) in [
            (Frame::Tcp, RobotModel::tcp_pose as fn(&RobotModel, &JointVector) -> Isometry3<f64>),
            (Frame::Flange, RobotModel::flange_pose),
        ] {
            let j = model.jacobian(&q, frame);
            for i in 0..DOF {
                let mut dq = JointVector::zeros();
                dq[i] = STEP;
                let (plus, minus) = (pose(&model, &(q + dq)), pose(&model, &(q - dq)));
                let linear = (plus.translation.vector - minus.translation.vector) / (2.0 * STEP);
                let angular = angular_difference(&plus, &minus, STEP);
                prop_assert!((j.fixed_view::<3, 1>(0, i) - linear).amax() < 1e-7, "{frame:?} linear column {i}");
                prop_assert!((j.fixed_view::<3, 1>(3, i) - angular).amax() < 1e-7, "{frame:?} angular column {i}");
            }
        }
    }

    #[test]
    fn point_jacobian_matches_differences_of_link_poses(q in within_limits(), link in 1usize..=DOF) {
        let model = tooled_arm();
        let point = Point3::new(0.03, -0.05, 0.1);
        let j = model.point_jacobian(&q, link, &point);
        for i in 0..DOF {
            let mut dq = JointVector::zeros();
            dq[i] = STEP;
            let at = |q: &JointVector| model.link_poses(q)[link].transform_point(&point).coords;
            let expected = (at(&(q + dq)) - at(&(q - dq))) / (2.0 * STEP);
            prop_assert!((j.column(i) - expected).amax() < 1e-7, "link {link} column {i}");
        }
    }

    #[test]
    fn m_dot_minus_two_c_is_skew_along_qd(q in within_limits(), qd in velocities()) {
        let model = tooled_arm();
        let h = STEP;
        let m_dot = (model.mass_matrix(&(q + qd * h)) - model.mass_matrix(&(q - qd * h))) / (2.0 * h);
        let c_qd = model.coriolis_torque(&q, &qd);
        let residual = (qd.transpose() * m_dot * qd)[(0, 0)] - 2.0 * qd.dot(&c_qd);
        prop_assert!(residual.abs() < 1e-6 * qd.norm_squared().max(1.0), "residual {residual}");
    }

    #[test]
    fn coriolis_follows_from_lagrange(q in within_limits(), qd in velocities()) {
        // C q̇ = Ṁ q̇ − ∂T/∂q with T = ½ q̇ᵀ M q̇.
        let model = tooled_arm();
        let h = STEP;
        let m_dot = (model.mass_matrix(&(q + qd * h)) - model.mass_matrix(&(q - qd * h))) / (2.0 * h);
        let dt_dq = JointVector::from_fn(|i, _| {
            let mut dq = JointVector::zeros();
            dq[i] = h;
            (kinetic_energy(&model, &(q + dq), &qd) - kinetic_energy(&model, &(q - dq), &qd)) / (2.0 * h)
        });
        let expected = m_dot * qd - dt_dq;
        let c_qd = model.coriolis_torque(&q, &qd);
        prop_assert!((c_qd - expected).amax() < 1e-6 * expected.amax().max(1.0), "{c_qd} vs {expected}");
    }

    #[test]
    fn gravity_is_the_gradient_of_potential_energy(q in within_limits()) {
        let model = tooled_arm();
        let g = model.gravity_torque(&q);
        let expected = JointVector::from_fn(|i, _| {
            let mut dq = JointVector::zeros();
            dq[i] = STEP;
            (potential_energy(&model, &(q + dq)) - potential_energy(&model, &(q - dq))) / (2.0 * STEP)
        });
        prop_assert!((g - expected).amax() < 1e-6, "{g} vs {expected}");
    }

    #[test]
    fn compute_all_equals_the_single_queries(q in within_limits(), qd in velocities()) {
        let model = tooled_arm();
        for frame in [Frame::Tcp, Frame::Flange] {
            let mut terms = Terms::default();
            model.compute_all(&q, &qd, frame, &mut terms);
            prop_assert_eq!(terms.mass_matrix, model.mass_matrix(&q));
            prop_assert_eq!(terms.gravity, model.gravity_torque(&q));
            prop_assert_eq!(terms.coriolis, model.coriolis_torque(&q, &qd));
            prop_assert_eq!(terms.jacobian, model.jacobian(&q, frame));
            prop_assert_eq!(terms.flange, model.flange_pose(&q));
            prop_assert_eq!(terms.tcp, model.tcp_pose(&q));
            prop_assert_eq!(terms.link_poses, model.link_poses(&q));
        }
    }

    #[test]
    fn an_attached_point_mass_adds_its_weight_and_inertia(q in within_limits(), mass in 0.1..5.0f64) {
        let bare = arm();
        let mut loaded = arm();
        let at = Vector3::new(0.05, 0.0, 0.12);
        loaded.attach(&Inertia { mass, com: at, inertia_at_com: Matrix3::zeros() });
        let in_link7 = bare.link7_from_flange().transform_point(&at.into());
        let jp = bare.point_jacobian(&q, DOF, &in_link7);
        let dg = loaded.gravity_torque(&q) - bare.gravity_torque(&q);
        let dm = loaded.mass_matrix(&q) - bare.mass_matrix(&q);
        prop_assert!((dg + jp.transpose() * (GRAVITY * mass)).amax() < 1e-10);
        prop_assert!((dm - jp.transpose() * jp * mass).amax() < 1e-10);
    }

    #[test]
    fn cartesian_inertia_inverts_the_mobility(q in within_limits()) {
        let model = tooled_arm();
        let (j, m) = (model.jacobian(&q, Frame::Tcp), model.mass_matrix(&q));
        let mobility = j * m.try_inverse().expect("M is invertible") * j.transpose();
        let smallest = mobility.symmetric_eigenvalues().min();
        prop_assume!(smallest > 1e-4 * mobility.symmetric_eigenvalues().max());
        let lambda = cartesian_inertia(&j, &m);
        prop_assert!((lambda * mobility - Matrix6::identity()).amax() < 1e-8);
    }

    #[test]
    fn damped_pseudo_inverse_recovers_a_wrench(q in within_limits(), w in prop::array::uniform6(-50.0..50.0f64)) {
        let model = tooled_arm();
        let j = model.jacobian(&q, Frame::Tcp);
        let jjt_eigen = (j * j.transpose()).symmetric_eigenvalues();
        prop_assume!(jjt_eigen.min() > 1e-3);
        let wrench = nalgebra::Vector6::from(w);
        let estimate = jacobian_transpose_pinv(&j, 0.0) * (j.transpose() * wrench);
        prop_assert!((estimate - wrench).amax() < 1e-8 * wrench.amax().max(1.0));
    }
}

#[test]
fn cartesian_inertia_stays_bounded_at_the_stretched_singularity() {
    let model = tooled_arm();
    let q = JointVector::zeros();
    let (j, m) = (model.jacobian(&q, Frame::Tcp), model.mass_matrix(&q));
    let lambda = cartesian_inertia(&j, &m);
    assert!(lambda.iter().all(|v| v.is_finite()));
    assert!((lambda - lambda.transpose()).amax() < 1e-9 * lambda.amax());
    let mobility = j * m.try_inverse().expect("M is invertible") * j.transpose();
    let cap = 1.0 / (CARTESIAN_INERTIA_EIGEN_FLOOR * mobility.symmetric_eigenvalues().max());
    let eig = lambda.symmetric_eigenvalues();
    assert!(eig.max() <= cap * (1.0 + 1e-6), "{} > cap {cap}", eig.max());
    assert!(
        (eig.max() - cap).abs() < 1e-3 * cap,
        "the singular direction sits on the cap"
    );
    assert!(eig.min() > 0.0);
}

#[test]
fn damping_bounds_the_pseudo_inverse_at_a_singularity() {
    let j = tooled_arm().jacobian(&JointVector::zeros(), Frame::Tcp);
    let damping = 0.05;
    let pinv = jacobian_transpose_pinv(&j, damping);
    // σ / (σ² + λ²) ≤ 1 / (2λ) for every singular value σ.
    assert!(pinv.norm() <= 6f64.sqrt() / (2.0 * damping));
    assert!(pinv.iter().all(|v| v.is_finite()));
}

#[test]
fn stretched_arm_reaches_the_summed_height_and_barely_feels_gravity() {
    let model = arm();
    let q = JointVector::zeros();
    // Only the sub-millimetre x offsets of the centres of mass (link 2: 0.136 mm) load the joints.
    assert!(model.gravity_torque(&q).amax() < 0.01);
    assert!(model.gravity_torque(&q).amax() > 1e-4);
    let height = 0.1475 + 0.2125 + 0.228 + 0.192 + 0.2075 + 0.1925 + 0.091 + 0.035;
    let flange = model.flange_pose(&q);
    assert!((flange.translation.vector - Vector3::new(0.0, 0.0, height)).norm() < 1e-12);
    assert!(flange.rotation.angle() < 1e-12);
}

#[test]
fn limits_come_from_the_urdf() {
    let model = arm();
    let deg = std::f64::consts::PI / 180.0;
    let expected_upper = [170.0, 120.0, 170.0, 120.0, 170.0, 120.0, 175.0].map(|d| d * deg);
    let limits = model.limits();
    for (i, expected) in expected_upper.iter().enumerate() {
        assert!((limits.upper[i] - expected).abs() < 1e-9);
        assert_eq!(limits.lower[i], -limits.upper[i]);
    }
    assert_eq!(
        limits.effort.as_slice(),
        &[320.0, 320.0, 176.0, 176.0, 110.0, 40.0, 40.0]
    );
    assert!((limits.velocity[0] - 85.0 * deg).abs() < 1e-9);
}

#[test]
fn config_attaches_the_hand_and_moves_the_tcp_to_the_palm() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config/robot/iiwa14-softhand.toml");
    let cfg = crate::robot::RobotConfig::load(&path).expect("sample config loads");
    let model = RobotModel::from_config(&cfg).expect("sample config builds a model");
    assert!((model.body_inertia(7).mass - (0.265331 + cfg.tool.mass)).abs() < 1e-12);
    let q = JointVector::from_column_slice(&[0.1, 0.5, -0.2, -1.2, 0.3, 0.8, 0.4]);
    let offset = model.flange_pose(&q).inverse() * model.tcp_pose(&q);
    assert!((offset.translation.vector - Vector3::new(0.0, 0.0, 0.10)).norm() < 1e-12);
}

/// A made-up 7R chain whose joint origins carry rotations and whose axes are
/// oblique, with a fixed joint between joints 3 and 4 and a fixed tool link.
fn oblique_urdf(split_link7: bool) -> String {
    let mut s = String::from("<robot name=\"oblique\"><link name=\"l0\"/>");
    let rpys = [
        [0.1, -0.2, 0.3],
        [0.5, 0.0, -0.4],
        [-0.3, 0.7, 0.2],
        [0.0, 0.0, 1.2],
        [0.9, -0.1, 0.0],
        [-0.6, 0.2, 0.4],
        [0.3, 0.3, -0.3],
    ];
    let axes = [
        "0 0 1",
        "0.3 1 0",
        "1 0 0.2",
        "0 -1 0",
        "0.5 0.5 0.5",
        "0 1 0",
        "0 0 -1",
    ];
    for k in 0..DOF {
        let parent = if k == 3 {
            "l3b".to_owned()
        } else {
            format!("l{k}")
        };
        let [r, p, y] = rpys[k];
        s += &format!(
            "<joint name=\"j{n}\" type=\"revolute\"><parent link=\"{parent}\"/><child link=\"l{n}\"/>\
             <origin xyz=\"0.01 {dy} 0.15\" rpy=\"{r} {p} {y}\"/><axis xyz=\"{axis}\"/>\
             <limit lower=\"-2\" upper=\"2\" effort=\"100\" velocity=\"2\"/></joint>",
            n = k + 1,
            dy = 0.02 * k as f64,
            axis = axes[k],
        );
        let mass = if k == 6 && split_link7 {
            0.5
        } else {
            1.0 + 0.1 * k as f64
        };
        s += &format!(
            "<link name=\"l{n}\"><inertial><origin xyz=\"0.01 -0.02 0.07\" rpy=\"0.2 0.1 -0.3\"/>\
             <mass value=\"{mass}\"/><inertia ixx=\"0.02\" ixy=\"0.001\" ixz=\"0\" iyy=\"0.03\" iyz=\"0.002\" izz=\"0.01\"/>\
             </inertial></link>",
            n = k + 1,
        );
        if k == 2 {
            s += "<joint name=\"j3b\" type=\"fixed\"><parent link=\"l3\"/><child link=\"l3b\"/>\
                  <origin xyz=\"0 0.03 0.05\" rpy=\"0.4 0 0.2\"/></joint><link name=\"l3b\"/>";
        }
    }
    if split_link7 {
        // The other half of link 7's 1.6 kg, on a fixed child at the same place.
        s += "<joint name=\"j7b\" type=\"fixed\"><parent link=\"l7\"/><child link=\"l7b\"/>\
              <origin xyz=\"0.01 -0.02 0.07\" rpy=\"0.2 0.1 -0.3\"/></joint>\
              <link name=\"l7b\"><inertial><mass value=\"1.1\"/>\
              <inertia ixx=\"0\" ixy=\"0\" ixz=\"0\" iyy=\"0\" iyz=\"0\" izz=\"0\"/></inertial></link>";
    }
    s += "<joint name=\"jee\" type=\"fixed\"><parent link=\"l7\"/><child link=\"ee\"/>\
          <origin xyz=\"0.02 0 0.05\" rpy=\"0 0.3 0\"/></joint><link name=\"ee\"/></robot>";
    s
}

fn pose(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

#[test]
fn oblique_origins_and_axes_follow_the_urdf_conventions() {
    let model = RobotModel::from_urdf_str(&oblique_urdf(false), "ee", GRAVITY).expect("loads");
    let q = JointVector::from_column_slice(&[0.3, -0.7, 1.1, 0.4, -1.5, 0.9, 0.2]);
    let rpys = [
        [0.1, -0.2, 0.3],
        [0.5, 0.0, -0.4],
        [-0.3, 0.7, 0.2],
        [0.0, 0.0, 1.2],
        [0.9, -0.1, 0.0],
        [-0.6, 0.2, 0.4],
        [0.3, 0.3, -0.3],
    ];
    let axes = [
        [0.0, 0.0, 1.0],
        [0.3, 1.0, 0.0],
        [1.0, 0.0, 0.2],
        [0.0, -1.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, -1.0],
    ];
    let mut expected = Isometry3::identity();
    for k in 0..DOF {
        if k == 3 {
            expected *= pose([0.0, 0.03, 0.05], [0.4, 0.0, 0.2]);
        }
        expected *= pose([0.01, 0.02 * k as f64, 0.15], rpys[k]);
        let axis = nalgebra::Unit::new_normalize(Vector3::from(axes[k]));
        expected *= UnitQuaternion::from_axis_angle(&axis, q[k]);
        let got = model.link_poses(&q)[k + 1];
        assert!(
            (got.to_homogeneous() - expected.to_homogeneous()).amax() < 1e-12,
            "link {}",
            k + 1
        );
    }
    expected *= pose([0.02, 0.0, 0.05], [0.0, 0.3, 0.0]);
    let flange = model.flange_pose(&q);
    assert!((flange.to_homogeneous() - expected.to_homogeneous()).amax() < 1e-12);
}

#[test]
fn links_on_fixed_joints_merge_into_their_moving_link() {
    let whole = RobotModel::from_urdf_str(&oblique_urdf(false), "ee", GRAVITY).expect("loads");
    let split = RobotModel::from_urdf_str(&oblique_urdf(true), "ee", GRAVITY).expect("loads");
    let q = JointVector::from_column_slice(&[0.3, -0.7, 1.1, 0.4, -1.5, 0.9, 0.2]);
    let qd = JointVector::from_column_slice(&[0.5, 0.1, -0.3, 0.8, -1.0, 0.2, 0.6]);
    // Same total mass at the same centre with the same rotational inertia, so the
    // dynamics must not see the split.
    assert!((whole.mass_matrix(&q) - split.mass_matrix(&q)).amax() < 1e-12);
    assert!((whole.gravity_torque(&q) - split.gravity_torque(&q)).amax() < 1e-12);
    assert!((whole.coriolis_torque(&q, &qd) - split.coriolis_torque(&q, &qd)).amax() < 1e-12);
}

fn load_error(urdf: &str, flange: &str) -> ModelError {
    RobotModel::from_urdf_str(urdf, flange, GRAVITY).expect_err("must be rejected")
}

#[test]
fn unusable_urdfs_are_rejected_with_a_reason() {
    assert!(matches!(load_error("<robot", "ee"), ModelError::Parse(_)));
    assert!(
        matches!(load_error(IIWA_URDF, "tool0"), ModelError::MissingFlangeLink(l) if l == "tool0")
    );
    assert!(matches!(
        load_error(IIWA_URDF, "lbr_link_6"),
        ModelError::JointCount { found: 6, .. }
    ));
    let prismatic = IIWA_URDF.replacen(
        "name=\"lbr_A3\" type=\"revolute\"",
        "name=\"lbr_A3\" type=\"prismatic\"",
        1,
    );
    assert!(matches!(
        load_error(&prismatic, "lbr_link_ee"),
        ModelError::UnsupportedJoint { joint, .. } if joint == "lbr_A3"
    ));
    let negative = IIWA_URDF.replacen("<mass value=\"5.289529\" />", "<mass value=\"-1\" />", 1);
    assert!(matches!(
        load_error(&negative, "lbr_link_ee"),
        ModelError::NegativeMass { .. }
    ));
    let nan = IIWA_URDF.replacen("<mass value=\"5.289529\" />", "<mass value=\"NaN\" />", 1);
    assert!(matches!(
        load_error(&nan, "lbr_link_ee"),
        ModelError::NonFinite { what: "mass", .. }
    ));
    let zero_axis = IIWA_URDF.replacen("<axis xyz=\"0.0 1.0 0.0\" />", "<axis xyz=\"0 0 0\" />", 1);
    assert!(
        matches!(load_error(&zero_axis, "lbr_link_ee"), ModelError::ZeroAxis(j) if j == "lbr_A2")
    );
    let extra = IIWA_URDF.replacen(
        "</robot>",
        "<joint name=\"finger\" type=\"revolute\"><parent link=\"lbr_link_7\"/><child link=\"f\"/>\
         <axis xyz=\"1 0 0\"/><limit lower=\"0\" upper=\"1\" effort=\"1\" velocity=\"1\"/></joint>\
         <link name=\"f\"/></robot>",
        1,
    );
    assert!(matches!(load_error(&extra, "lbr_link_ee"), ModelError::OffChain(j) if j == "finger"));
    let second_root = IIWA_URDF.replacen("</robot>", "<link name=\"stray\"/></robot>", 1);
    assert!(
        matches!(load_error(&second_root, "lbr_link_ee"), ModelError::Roots(r) if r.len() == 2)
    );
}

#[test]
fn the_chain_is_named_as_the_urdf_names_it() {
    let (links, joints) = RobotModel::chain_names(IIWA_URDF, "lbr_link_ee").unwrap();
    let expected_links: Vec<String> = (0..=7).map(|i| format!("lbr_link_{i}")).collect();
    let expected_joints: Vec<String> = (1..=7).map(|i| format!("lbr_A{i}")).collect();
    assert_eq!((links, joints), (expected_links, expected_joints));
}
