//! The last stage before a torque leaves the edge, independent of the controller
//! and the task: it only sees the measured state and the proposed torque.
//!
//! Trips latch a compliant hold (a weak joint spring toward the posture at the
//! trip plus joint damping; the KUKA controller keeps compensating gravity) until
//! [`Safety::reset`]. Limits (torque, torque rate, joint-limit repulsion, velocity
//! damping) shape the torque without tripping. A non-finite value anywhere gives a
//! zero overlay for that cycle and latches the hold.

use nalgebra::Vector6;

use common::model::JointVector;

use crate::core::config::SafetyConfig;
use crate::core::events::{FaultSource, LimitCause, TripCause};

/// What the safety layer saw that the rest of the edge must report.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SafetyReport {
    /// A trip latched this cycle.
    pub trip: Option<TripCause>,
    /// A limit that was not active the cycle before (the first one only).
    pub limit: Option<LimitCause>,
}

/// Measured quantities the checks need.
#[derive(Debug, Clone, Copy)]
pub struct SafetyInput<'a> {
    pub q: &'a JointVector,
    pub qd: &'a JointVector,
    /// TCP linear speed, m/s.
    pub tcp_speed: f64,
    /// Estimated external wrench at the TCP.
    pub f_ext: &'a Vector6<f64>,
    /// s since the last cycle.
    pub dt: f64,
}

#[derive(Debug, Clone)]
pub struct Safety {
    cfg: SafetyConfig,
    previous: JointVector,
    hold: Option<(TripCause, JointVector)>,
    /// Bit per limit kind and joint that was active last cycle.
    active: u32,
}

impl Safety {
    pub fn new(cfg: &SafetyConfig) -> Self {
        Safety {
            cfg: cfg.clone(),
            previous: JointVector::zeros(),
            hold: None,
            active: 0,
        }
    }

    /// The latched trip, if any.
    pub fn tripped(&self) -> Option<TripCause> {
        self.hold.map(|(cause, _)| cause)
    }

    /// Clears the hold (a new task begins).
    pub fn reset(&mut self) {
        self.hold = None;
    }

    /// Not commanding: the robot receives zero overlay, so the rate limit restarts
    /// from zero.
    pub fn idle(&mut self) {
        self.previous = JointVector::zeros();
        self.active = 0;
    }

    /// The torque to send for `proposed`, and what happened.
    pub fn apply(
        &mut self,
        proposed: &JointVector,
        s: &SafetyInput,
    ) -> (JointVector, SafetyReport) {
        let mut report = SafetyReport::default();
        let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
        let fault =
            if !finite(s.q.as_slice()) || !finite(s.qd.as_slice()) || !s.tcp_speed.is_finite() {
                Some(FaultSource::Measurement)
            } else if !finite(s.f_ext.as_slice()) {
                Some(FaultSource::ExternalForce)
            } else if !finite(proposed.as_slice()) {
                Some(FaultSource::Command)
            } else {
                None
            };
        if let Some(source) = fault {
            self.latch(TripCause::NonFinite(source), s.q, &mut report);
            self.previous = JointVector::zeros();
            return (JointVector::zeros(), report);
        }
        if let Some(cause) = self.check(s) {
            self.latch(cause, s.q, &mut report);
        }
        let mut tau = match self.hold {
            Some((_, q_hold)) if finite(q_hold.as_slice()) => {
                (q_hold - s.q).component_mul(&JointVector::from(self.cfg.hold_stiffness))
                    - s.qd
                        .component_mul(&JointVector::from(self.cfg.hold_damping))
            }
            Some(_) => -s
                .qd
                .component_mul(&JointVector::from(self.cfg.hold_damping)),
            None => *proposed,
        };
        let mut active = 0u32;
        for i in 0..7 {
            let limit = self.cfg.position_limits[i];
            let margin = self.cfg.position_margin;
            let upper_gap = limit - s.q[i];
            let lower_gap = s.q[i] + limit;
            if upper_gap < margin {
                tau[i] -= self.cfg.position_stiffness[i] * (margin - upper_gap)
                    + self.cfg.velocity_damping[i] * s.qd[i].max(0.0);
                active |= bit(2, i);
            } else if lower_gap < margin {
                tau[i] += self.cfg.position_stiffness[i] * (margin - lower_gap)
                    - self.cfg.velocity_damping[i] * s.qd[i].min(0.0);
                active |= bit(2, i);
            }
            let soft = self.cfg.velocity_soft_fraction * self.cfg.velocity_limits[i];
            if s.qd[i].abs() > soft {
                tau[i] -= self.cfg.velocity_damping[i] * (s.qd[i] - soft * s.qd[i].signum());
                active |= bit(3, i);
            }
            let step = self.cfg.torque_rate_limit * s.dt.max(0.0);
            let change = tau[i] - self.previous[i];
            if change.abs() > step {
                tau[i] = self.previous[i] + step * change.signum();
                active |= bit(1, i);
            }
            let max = self.cfg.torque_limits[i];
            if tau[i].abs() > max {
                tau[i] = max * tau[i].signum();
                active |= bit(0, i);
            }
        }
        report.limit = first_new(active & !self.active);
        self.active = active;
        self.previous = tau;
        (tau, report)
    }

    fn check(&self, s: &SafetyInput) -> Option<TripCause> {
        for i in 0..7 {
            if s.qd[i].abs() > self.cfg.velocity_limits[i] {
                return Some(TripCause::JointVelocity { joint: i as u8 });
            }
            if s.q[i].abs() > self.cfg.position_limits[i] {
                return Some(TripCause::JointPosition { joint: i as u8 });
            }
        }
        if s.tcp_speed > self.cfg.cartesian_speed_limit {
            return Some(TripCause::CartesianSpeed);
        }
        if s.f_ext.fixed_rows::<3>(0).norm() > self.cfg.external_force_limit {
            return Some(TripCause::ExternalForce);
        }
        if s.f_ext.fixed_rows::<3>(3).norm() > self.cfg.external_torque_limit {
            return Some(TripCause::ExternalTorque);
        }
        None
    }

    fn latch(&mut self, cause: TripCause, q: &JointVector, report: &mut SafetyReport) {
        if self.hold.is_none() {
            self.hold = Some((cause, *q));
            report.trip = Some(cause);
        }
    }
}

/// Limit kinds 0..4 (torque, rate, position, velocity) × 7 joints.
fn bit(kind: u32, joint: usize) -> u32 {
    1 << (kind * 7 + joint as u32)
}

fn first_new(bits: u32) -> Option<LimitCause> {
    if bits == 0 {
        return None;
    }
    let index = bits.trailing_zeros();
    let joint = (index % 7) as u8;
    Some(match index / 7 {
        0 => LimitCause::Torque { joint },
        1 => LimitCause::TorqueRate { joint },
        2 => LimitCause::PositionMargin { joint },
        _ => LimitCause::VelocityMargin { joint },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::config::tests::sample;

    const DT: f64 = 0.001;

    fn input<'a>(q: &'a JointVector, qd: &'a JointVector, f: &'a Vector6<f64>) -> SafetyInput<'a> {
        SafetyInput {
            q,
            qd,
            tcp_speed: 0.0,
            f_ext: f,
            dt: DT,
        }
    }

    fn safety() -> Safety {
        Safety::new(&sample().safety)
    }

    /// Runs until the rate limit has let the torque through.
    fn settle(s: &mut Safety, tau: &JointVector, inp: &SafetyInput) -> (JointVector, SafetyReport) {
        let mut last = s.apply(tau, inp);
        for _ in 0..1000 {
            last = s.apply(tau, inp);
        }
        last
    }

    #[test]
    fn torque_is_clamped_to_the_iiwa_limits() {
        let mut s = safety();
        let (q, qd, f) = (JointVector::zeros(), JointVector::zeros(), Vector6::zeros());
        let tau = JointVector::from_column_slice(&[500.0, -500.0, 200.0, 10.0, 0.0, 60.0, -60.0]);
        let (out, _) = settle(&mut s, &tau, &input(&q, &qd, &f));
        let expected = [320.0, -320.0, 176.0, 10.0, 0.0, 40.0, -40.0];
        for i in 0..7 {
            assert!((out[i] - expected[i]).abs() < 1e-9, "joint {i}: {}", out[i]);
        }
        assert!(s.tripped().is_none(), "clamping is not a trip");
    }

    #[test]
    fn torque_rate_is_limited_and_reported_once() {
        let mut s = safety();
        let (q, qd, f) = (JointVector::zeros(), JointVector::zeros(), Vector6::zeros());
        let tau = JointVector::repeat(10.0);
        let (out, report) = s.apply(&tau, &input(&q, &qd, &f));
        assert!((out[0] - 2000.0 * DT).abs() < 1e-12);
        assert_eq!(report.limit, Some(LimitCause::TorqueRate { joint: 0 }));
        let (out, report) = s.apply(&tau, &input(&q, &qd, &f));
        assert!((out[0] - 4.0).abs() < 1e-12);
        assert_eq!(report.limit, None, "still limited, already reported");
    }

    #[test]
    fn near_a_joint_limit_the_torque_pushes_back() {
        let mut s = safety();
        let mut q = JointVector::zeros();
        q[3] = 2.094 - 0.05;
        let (qd, f) = (JointVector::zeros(), Vector6::zeros());
        let (out, _) = settle(&mut s, &JointVector::zeros(), &input(&q, &qd, &f));
        assert!((out[3] - -(200.0 * 0.05)).abs() < 1e-9, "{}", out[3]);
        q[3] = -q[3];
        let (out, _) = settle(&mut s, &JointVector::zeros(), &input(&q, &qd, &f));
        assert!((out[3] - 200.0 * 0.05).abs() < 1e-9);
    }

    #[test]
    fn large_external_force_trips_a_compliant_hold() {
        let mut s = safety();
        let q = JointVector::repeat(0.1);
        let qd = JointVector::zeros();
        let f = Vector6::new(0.0, 90.0, 0.0, 0.0, 0.0, 0.0);
        let (_, report) = s.apply(&JointVector::repeat(5.0), &input(&q, &qd, &f));
        assert_eq!(report.trip, Some(TripCause::ExternalForce));
        let moved = JointVector::repeat(0.2);
        let (out, report) = settle(&mut s, &JointVector::repeat(5.0), &input(&moved, &qd, &f));
        assert_eq!(report.trip, None, "latched, reported once");
        assert!(
            (out[0] - 50.0 * -0.1).abs() < 1e-9,
            "spring back toward the trip posture"
        );
        s.reset();
        assert!(s.tripped().is_none());
    }

    #[test]
    fn speed_trips() {
        let mut s = safety();
        let q = JointVector::zeros();
        let mut qd = JointVector::zeros();
        qd[1] = 1.6;
        let f = Vector6::zeros();
        let (_, r) = s.apply(&JointVector::zeros(), &input(&q, &qd, &f));
        assert_eq!(r.trip, Some(TripCause::JointVelocity { joint: 1 }));
        let mut s = safety();
        let qd = JointVector::zeros();
        let mut inp = input(&q, &qd, &f);
        inp.tcp_speed = 0.6;
        let (_, r) = s.apply(&JointVector::zeros(), &inp);
        assert_eq!(r.trip, Some(TripCause::CartesianSpeed));
    }

    #[test]
    fn non_finite_gives_zero_overlay_and_a_fault() {
        let mut s = safety();
        let (q, qd, f) = (JointVector::zeros(), JointVector::zeros(), Vector6::zeros());
        let mut tau = JointVector::repeat(1.0);
        tau[4] = f64::NAN;
        let (out, r) = s.apply(&tau, &input(&q, &qd, &f));
        assert_eq!(out, JointVector::zeros());
        assert_eq!(r.trip, Some(TripCause::NonFinite(FaultSource::Command)));
        let mut bad_q = q;
        bad_q[0] = f64::INFINITY;
        let mut s = safety();
        let (out, r) = s.apply(&JointVector::zeros(), &input(&bad_q, &qd, &f));
        assert_eq!(out, JointVector::zeros());
        assert_eq!(r.trip, Some(TripCause::NonFinite(FaultSource::Measurement)));
    }
}
