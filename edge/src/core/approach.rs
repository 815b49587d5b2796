//! How the hand approaches a target, chosen so the arm can get there: an iiwa's
//! elbow bend (A4) is set by how far its wrist centre is from its shoulder, and
//! a palm that faces the wall horizontally puts the wrist centre of a grasp close
//! in front of the robot near the elbow's limit, and that of the pre-grasp point
//! beyond it. Pitching the palm down about the horizontal (it still faces the
//! wall, so an advance presses the stick against it) raises the wrist centre and
//! opens the elbow. Pure geometry of the model, allocation-free.

use nalgebra::{Isometry3, Unit, UnitQuaternion, Vector3};

use common::model::{JointVector, RobotModel};

use crate::core::config::ReachConfig;

/// The arm's lengths that decide the elbow, from the model at q = 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmGeometry {
    /// A2's axis crossing, base frame.
    pub shoulder: Vector3<f64>,
    /// A2 to A4, m.
    pub upper_arm: f64,
    /// A4 to A6, m.
    pub forearm: f64,
    /// A6 to the TCP along the tool's axis, m.
    pub wrist: f64,
}

impl ArmGeometry {
    /// At q = 0 the arm stands straight up: A2's, A4's and A6's axes cross A1's
    /// there, wherever along their own axes the model puts the joint frames.
    pub fn from_model(model: &RobotModel) -> Self {
        let q = JointVector::zeros();
        let links = model.link_poses(&q);
        let jacobian = model.jacobian(&q, common::model::Frame::Tcp);
        let axis =
            |i: usize| -> Vector3<f64> { jacobian.fixed_view::<3, 1>(3, i - 1).into_owned() };
        let base = (links[1].translation.vector, axis(1));
        // Where joint i's axis crosses A1's (the point of A1's axis nearest it).
        let crossing = |i: usize| closest_on(&base, &(links[i].translation.vector, axis(i)));
        let (shoulder, elbow, wrist) = (crossing(2), crossing(4), crossing(6));
        ArmGeometry {
            shoulder,
            upper_arm: (elbow - shoulder).norm(),
            forearm: (wrist - elbow).norm(),
            wrist: (model.tcp_pose(&q).translation.vector - wrist).norm(),
        }
    }

    /// The elbow's bend from straight, rad, for the TCP at `p` with the palm
    /// normal (TCP z) `n`; `None` when the wrist centre is out of reach.
    pub fn elbow_bend(&self, p: &Vector3<f64>, n: &Vector3<f64>) -> Option<f64> {
        let wrist_centre = p - n * self.wrist;
        let d = (wrist_centre - self.shoulder).norm();
        let (a, b) = (self.upper_arm, self.forearm);
        let cos_inner = (a * a + b * b - d * d) / (2.0 * a * b);
        (-1.0..=1.0)
            .contains(&cos_inner)
            .then(|| std::f64::consts::PI - cos_inner.acos())
    }
}

/// The point of line `a` (a point and a direction) nearest line `b`.
fn closest_on(a: &(Vector3<f64>, Vector3<f64>), b: &(Vector3<f64>, Vector3<f64>)) -> Vector3<f64> {
    let ((p, u), (q, v)) = (a, b);
    let w = p - q;
    let (uu, uv, vv) = (u.dot(u), u.dot(v), v.dot(v));
    let (uw, vw) = (u.dot(&w), v.dot(&w));
    let den = uu * vv - uv * uv;
    let s = if den.abs() > 1e-12 {
        (uv * vw - vv * uw) / den
    } else {
        0.0
    };
    p + u * s
}

/// `tcp` (the TCP's pose at the grasp point) turned about the horizontal so its
/// palm normal points `pitch` further down.
fn pitched(tcp: &Isometry3<f64>, pitch: f64) -> Isometry3<f64> {
    let n = tcp.rotation * Vector3::z();
    let Some(axis) = Unit::try_new(n.cross(&Vector3::z()), 1e-6) else {
        return *tcp;
    };
    let turn = UnitQuaternion::from_axis_angle(&axis, -pitch);
    Isometry3::from_parts(tcp.translation, turn * tcp.rotation)
}

/// The TCP pose to grasp at: `tcp` pitched down by the smallest step that keeps
/// the elbow's bend at the grasp and at the pre-grasp point (`back` metres back
/// along the palm normal) nearest `elbow_target_deg`, never past
/// `max_pitch_deg`. Out of reach everywhere, `tcp` unchanged.
pub fn choose(
    arm: &ArmGeometry,
    tcp: &Isometry3<f64>,
    back: f64,
    cfg: &ReachConfig,
) -> Isometry3<f64> {
    let target = cfg.elbow_target_deg.to_radians();
    let steps = (cfg.max_pitch_deg / cfg.pitch_step_deg).floor().max(0.0) as u32;
    let mut best: Option<(f64, Isometry3<f64>)> = None;
    for k in 0..=steps {
        let pose = pitched(tcp, (f64::from(k) * cfg.pitch_step_deg).to_radians());
        let n = pose.rotation * Vector3::z();
        let p = pose.translation.vector;
        let (Some(at_grasp), Some(at_pre)) =
            (arm.elbow_bend(&p, &n), arm.elbow_bend(&(p - n * back), &n))
        else {
            continue;
        };
        let score = (at_grasp - target).abs().max((at_pre - target).abs());
        // Strictly better only: of equals, the least pitched.
        if best.is_none_or(|(s, _)| score < s - 1e-9) {
            best = Some((score, pose));
        }
    }
    best.map_or(*tcp, |(_, pose)| pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::tests::{model, sample};

    #[test]
    fn the_elbow_bend_is_that_of_the_joint_angle_the_model_gives() {
        let model = model();
        let arm = ArmGeometry::from_model(&model);
        for q4 in [-0.6_f64, -1.2, -1.9] {
            let q = JointVector::from([0.3, 0.5, -0.2, q4, 0.4, -0.8, 1.0]);
            let tcp = model.tcp_pose(&q);
            let bend = arm
                .elbow_bend(&tcp.translation.vector, &(tcp.rotation * Vector3::z()))
                .expect("in reach");
            assert!((bend - q4.abs()).abs() < 1e-9, "{bend} vs {q4}");
        }
    }

    #[test]
    fn a_grasp_close_in_front_is_pitched_down_until_the_elbow_opens() {
        let model = model();
        let arm = ArmGeometry::from_model(&model);
        let cfg = sample().fsm.reach;
        // Palm toward the wall, 20° down (a stick leaning 20°), 0.60 m in front, low.
        let horizontal = UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0);
        let down = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 20f64.to_radians());
        let tcp = Isometry3::from_parts(
            nalgebra::Translation3::new(0.60, 0.0, 0.45),
            down * horizontal,
        );
        let n0 = tcp.rotation * Vector3::z();
        let bend = |pose: &Isometry3<f64>, back: f64| {
            let n = pose.rotation * Vector3::z();
            arm.elbow_bend(&(pose.translation.vector - n * back), &n)
                .map(f64::to_degrees)
        };
        let before = bend(&tcp, cfg.pre_grasp_distance);
        assert!(
            before.is_none_or(|b| b > 115.0),
            "the pre-grasp is beyond the elbow's reach: {before:?}"
        );
        let chosen = choose(&arm, &tcp, cfg.pre_grasp_distance, &cfg);
        let n = chosen.rotation * Vector3::z();
        assert!(n.z < n0.z, "pitched down: {n0} -> {n}");
        assert!(n.x > 0.0, "the palm still faces the wall: {n}");
        assert_eq!(chosen.translation, tcp.translation);
        for back in [0.0, cfg.pre_grasp_distance] {
            let b = bend(&chosen, back).expect("in reach");
            assert!(b < 110.0, "elbow bend {b:.0}° at {back} m back");
        }
    }

    #[test]
    fn a_comfortable_grasp_keeps_its_orientation() {
        let model = model();
        let arm = ArmGeometry::from_model(&model);
        let mut cfg = sample().fsm.reach;
        // Far out, the elbow is already near the target with the palm level.
        let tcp = Isometry3::from_parts(
            nalgebra::Translation3::new(0.78, 0.0, 0.55),
            UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0),
        );
        let n = tcp.rotation * Vector3::z();
        cfg.elbow_target_deg = arm
            .elbow_bend(&tcp.translation.vector, &n)
            .expect("in reach")
            .to_degrees();
        assert_eq!(choose(&arm, &tcp, 0.0, &cfg), tcp);
    }
}
