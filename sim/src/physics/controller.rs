//! The Sunrise side of the torque overlay: gravity compensation of the arm and the
//! configured tool (never of what the hand holds), plus either the client's
//! `jointTorque` or, when the client is not commanding, a joint impedance that
//! holds the arm where it is.

use common::model::{DOF, JointVector, RobotModel};

use crate::config::ControllerConfig;
use crate::physics::arm::{Actuation, Arm};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Joint impedance toward this position.
    Hold(JointVector),
    /// The client's overlay, already clamped to the torque limits.
    Torque(JointVector),
}

#[derive(Debug, Clone)]
pub struct SunriseController {
    /// Arm + configured tool: what KUKA's controller knows.
    model: RobotModel,
    cfg: ControllerConfig,
    effort: JointVector,
    /// Off only in tests that watch the arm fall.
    pub compensate_gravity: bool,
}

impl SunriseController {
    pub fn new(model: RobotModel, cfg: ControllerConfig) -> Self {
        let effort = model.limits().effort;
        SunriseController {
            model,
            cfg,
            effort,
            compensate_gravity: true,
        }
    }

    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// The client's torque within the joint limits; non-finite values become zero.
    pub fn clamp_overlay(&self, tau: &[f64; DOF]) -> JointVector {
        JointVector::from_fn(|i, _| {
            let t = tau[i];
            if t.is_finite() {
                t.clamp(-self.effort[i], self.effort[i])
            } else {
                0.0
            }
        })
    }

    pub fn actuation(&self, mode: &Mode, arm: &Arm) -> Actuation {
        let gravity = if self.compensate_gravity {
            self.model.gravity_torque(&arm.q)
        } else {
            JointVector::zeros()
        };
        let (mut torque, mut damping) = match mode {
            Mode::Torque(overlay) => (gravity + overlay, JointVector::zeros()),
            Mode::Hold(target) => {
                let k = JointVector::from(self.cfg.hold_stiffness);
                let d = JointVector::from(self.cfg.hold_damping);
                (
                    gravity + k.component_mul(&(target - arm.q)) - d.component_mul(&arm.qd),
                    d,
                )
            }
        };
        for i in 0..DOF {
            let limit = self.effort[i];
            if torque[i].abs() > limit {
                torque[i] = torque[i].clamp(-limit, limit);
                // Saturated: the motor no longer reacts to speed.
                damping[i] = 0.0;
            }
        }
        Actuation { torque, damping }
    }
}
