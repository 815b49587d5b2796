//! Fifth-order (quintic) Cartesian segments for X_d: position along a straight
//! line, orientation by slerp, both with the same quintic time scaling so the pose
//! starts and ends at rest with zero acceleration.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3, Vector6};

use crate::core::config::MotionConfig;

/// Quintic time scaling σ(s) = 10s³ − 15s⁴ + 6s⁵ on s ∈ [0, 1] and its first two
/// derivatives with respect to s; s outside [0, 1] is held at the ends.
pub fn quintic(s: f64) -> (f64, f64, f64) {
    if s <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if s >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let s2 = s * s;
    let s3 = s2 * s;
    (
        s3 * (10.0 - 15.0 * s + 6.0 * s2),
        30.0 * s2 * (1.0 - 2.0 * s + s2),
        60.0 * s * (1.0 - 3.0 * s + 2.0 * s2),
    )
}

/// A desired pose and twist (linear then angular, base frame).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSample {
    pub pose: Isometry3<f64>,
    pub twist: Vector6<f64>,
}

/// One quintic segment from `start` to `end`, timed in task nanoseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseSegment {
    start: Isometry3<f64>,
    end: Isometry3<f64>,
    /// Rotation vector of end · start⁻¹, base frame.
    rotation: Vector3<f64>,
    t0_ns: u64,
    duration_s: f64,
}

impl PoseSegment {
    pub fn new(start: Isometry3<f64>, end: Isometry3<f64>, t0_ns: u64, duration_s: f64) -> Self {
        let rotation = (end.rotation * start.rotation.inverse()).scaled_axis();
        PoseSegment {
            start,
            end,
            rotation,
            t0_ns,
            duration_s: duration_s.max(0.0),
        }
    }

    /// A segment whose duration follows from its length and the mean speeds.
    pub fn timed(start: Isometry3<f64>, end: Isometry3<f64>, t0_ns: u64, m: &MotionConfig) -> Self {
        let distance = (end.translation.vector - start.translation.vector).norm();
        let angle = start.rotation.angle_to(&end.rotation);
        let duration = (distance / m.linear_speed)
            .max(angle / m.angular_speed)
            .max(m.min_duration_s);
        Self::new(start, end, t0_ns, duration)
    }

    /// Standing still at `pose`.
    pub fn hold(pose: Isometry3<f64>, t0_ns: u64) -> Self {
        Self::new(pose, pose, t0_ns, 0.0)
    }

    pub fn start(&self) -> &Isometry3<f64> {
        &self.start
    }

    pub fn end(&self) -> &Isometry3<f64> {
        &self.end
    }

    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Seconds since the segment began (0 before it).
    pub fn elapsed_s(&self, t_ns: u64) -> f64 {
        t_ns.saturating_sub(self.t0_ns) as f64 * 1e-9
    }

    pub fn finished(&self, t_ns: u64) -> bool {
        self.elapsed_s(t_ns) >= self.duration_s
    }

    pub fn sample(&self, t_ns: u64) -> PoseSample {
        if self.duration_s <= 0.0 {
            return PoseSample {
                pose: self.end,
                twist: Vector6::zeros(),
            };
        }
        let (sigma, dsigma, _) = quintic(self.elapsed_s(t_ns) / self.duration_s);
        let rate = dsigma / self.duration_s;
        let delta = self.end.translation.vector - self.start.translation.vector;
        let position = self.start.translation.vector + delta * sigma;
        let rotation =
            UnitQuaternion::from_scaled_axis(self.rotation * sigma) * self.start.rotation;
        let linear = delta * rate;
        let angular = self.rotation * rate;
        PoseSample {
            pose: Isometry3::from_parts(Translation3::from(position), rotation),
            twist: Vector6::new(
                linear.x, linear.y, linear.z, angular.x, angular.y, angular.z,
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pose(x: f64, y: f64, z: f64, r: f64, p: f64, yaw: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(x, y, z),
            UnitQuaternion::from_euler_angles(r, p, yaw),
        )
    }

    #[test]
    fn quintic_boundary_conditions() {
        assert_eq!(quintic(0.0), (0.0, 0.0, 0.0));
        assert_eq!(quintic(1.0), (1.0, 0.0, 0.0));
        let (mid, v, a) = quintic(0.5);
        assert!((mid - 0.5).abs() < 1e-12);
        assert!((v - 1.875).abs() < 1e-12, "peak speed 15/8");
        assert!(a.abs() < 1e-12);
        let eps = 1e-6;
        let (p0, v0, a0) = quintic(eps);
        assert!(p0 < 1e-15 && v0 < 1e-10 && a0 < 1e-4);
        let (p1, v1, a1) = quintic(1.0 - eps);
        assert!((1.0 - p1) < 1e-15 && v1 < 1e-10 && a1.abs() < 1e-4);
    }

    #[test]
    fn quintic_derivatives_match_finite_differences() {
        for s in [0.1, 0.3, 0.7, 0.9] {
            let h = 1e-6;
            let (p_hi, v_hi, _) = quintic(s + h);
            let (p_lo, v_lo, _) = quintic(s - h);
            let (_, v, a) = quintic(s);
            assert!(((p_hi - p_lo) / (2.0 * h) - v).abs() < 1e-6);
            assert!(((v_hi - v_lo) / (2.0 * h) - a).abs() < 1e-5);
        }
    }

    #[test]
    fn segment_starts_and_ends_at_rest_on_its_poses() {
        let a = pose(0.5, 0.0, 0.4, 0.0, 0.0, 0.0);
        let b = pose(0.6, 0.2, 0.3, 0.3, -0.2, 0.8);
        let seg = PoseSegment::new(a, b, 1_000, 2.0);
        let s0 = seg.sample(1_000);
        assert!((s0.pose.translation.vector - a.translation.vector).norm() < 1e-12);
        assert!(s0.twist.norm() < 1e-12);
        let s1 = seg.sample(1_000 + 2_000_000_000);
        assert!((s1.pose.translation.vector - b.translation.vector).norm() < 1e-12);
        assert!(s1.pose.rotation.angle_to(&b.rotation) < 1e-9);
        assert!(s1.twist.norm() < 1e-12);
        assert!(seg.finished(1_000 + 2_000_000_000));
        assert!(!seg.finished(1_000 + 1_999_999_000));
    }

    #[test]
    fn segment_twist_is_the_derivative_of_its_pose() {
        let a = pose(0.5, 0.0, 0.4, 0.1, 0.0, 0.0);
        let b = pose(0.6, 0.2, 0.3, 0.3, -0.2, 0.8);
        let seg = PoseSegment::new(a, b, 0, 3.0);
        let t = 1_234_000_000u64;
        let h = 1_000u64;
        let lo = seg.sample(t - h);
        let hi = seg.sample(t + h);
        let dt = 2.0 * h as f64 * 1e-9;
        let v = (hi.pose.translation.vector - lo.pose.translation.vector) / dt;
        let w = (hi.pose.rotation * lo.pose.rotation.inverse()).scaled_axis() / dt;
        let twist = seg.sample(t).twist;
        assert!((v - twist.fixed_rows::<3>(0)).norm() < 1e-5);
        assert!((w - twist.fixed_rows::<3>(3)).norm() < 1e-5);
    }

    #[test]
    fn timed_segment_respects_the_mean_speeds() {
        let m = MotionConfig {
            linear_speed: 0.1,
            angular_speed: 0.5,
            min_duration_s: 1.0,
            position_tolerance: 0.01,
            orientation_tolerance: 0.05,
            resume_tolerance: 0.05,
        };
        let a = pose(0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
        let far = pose(0.5, 0.0, 0.0, 0.0, 0.0, 0.0);
        assert!((PoseSegment::timed(a, far, 0, &m).duration_s() - 5.0).abs() < 1e-12);
        let turned = pose(0.0, 0.0, 0.0, 0.0, 0.0, 1.5);
        assert!((PoseSegment::timed(a, turned, 0, &m).duration_s() - 3.0).abs() < 1e-9);
        assert_eq!(PoseSegment::timed(a, a, 0, &m).duration_s(), 1.0);
    }
}
