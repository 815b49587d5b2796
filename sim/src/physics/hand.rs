//! The Pisa/IIT SoftHand as the controller sees it: one analog output (0 open,
//! 1 closed) drives a closure that follows at a finite speed; one analog input
//! reports the closure.

use nalgebra::Isometry3;

use crate::config::HandConfig;

/// A stick held rigidly at the pose it had relative to the flange when caught.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Grasp {
    pub stick: usize,
    pub flange_from_stick: Isometry3<f64>,
}

/// What one update of the hand calls for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HandEvent {
    /// The closure passed the grasp threshold: catch what is within reach.
    Closing,
    /// The closure fell below the release threshold while holding.
    Released,
}

#[derive(Debug, Clone)]
pub struct SoftHand {
    cfg: HandConfig,
    command: f64,
    closure: f64,
    pub grasp: Option<Grasp>,
}

impl SoftHand {
    pub fn new(cfg: HandConfig) -> Self {
        SoftHand {
            cfg,
            command: 0.0,
            closure: 0.0,
            grasp: None,
        }
    }

    pub fn config(&self) -> &HandConfig {
        &self.cfg
    }

    /// The commanded closure, clamped to 0..1; NaN leaves the command as it was.
    pub fn command(&mut self, value: f64) {
        if value.is_finite() {
            self.command = value.clamp(0.0, 1.0);
        }
    }

    pub fn commanded(&self) -> f64 {
        self.command
    }

    pub fn closure(&self) -> f64 {
        self.closure
    }

    pub fn update(&mut self, dt: f64) -> Option<HandEvent> {
        let before = self.closure;
        let step = dt / self.cfg.close_time;
        self.closure += (self.command - self.closure).clamp(-step, step);
        let threshold = self.cfg.grasp_closure;
        if before < threshold && self.closure >= threshold {
            return Some(HandEvent::Closing);
        }
        if self.grasp.is_some() && self.closure < self.cfg.release_closure {
            return Some(HandEvent::Released);
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closes_at_its_speed_and_signals_once() {
        let cfg = crate::testing::sim_config().hand;
        let close_time = cfg.close_time;
        let mut hand = SoftHand::new(cfg);
        hand.command(1.0);
        let dt = 0.001;
        let mut events = 0;
        let mut t = 0.0;
        while hand.closure() < 1.0 && t < 10.0 {
            events += usize::from(hand.update(dt) == Some(HandEvent::Closing));
            t += dt;
        }
        assert_eq!(events, 1);
        assert!((t - close_time).abs() < 2.0 * dt, "closed after {t} s");
        hand.command(f64::NAN);
        assert_eq!(hand.commanded(), 1.0);
    }
}
