//! The controller's view of an FRI session, sans-IO: every cycle the caller says
//! how the client answered (on time, late, not at all) and whether it sent a
//! usable torque command; the session grades the connection and walks
//! MONITORING_WAIT → MONITORING_READY → COMMANDING_WAIT → COMMANDING_ACTIVE, and
//! back to MONITORING_WAIT as soon as the quality drops below GOOD.

use std::collections::VecDeque;

use common::fri::{ConnectionQuality, SessionState};

use crate::config::FriConfig;

/// How the client answered one monitoring message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    OnTime,
    Late,
    Missed,
}

/// A change of session state, for the log.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Transition {
    pub from: SessionState,
    pub to: SessionState,
    pub quality: ConnectionQuality,
}

#[derive(Debug, Clone)]
pub struct Session {
    cfg: FriConfig,
    period_ms: f64,
    state: SessionState,
    quality: ConnectionQuality,
    window: VecDeque<Answer>,
    late: u32,
    missed: u32,
    consecutive_missed: u32,
    /// Time spent at GOOD or better in MONITORING_WAIT, or in the current state, ms.
    timer_ms: f64,
    pub answered: u64,
    pub late_total: u64,
    pub missed_total: u64,
}

impl Session {
    pub fn new(cfg: FriConfig, period_ms: u32) -> Self {
        let window_len = cfg.quality_window as usize;
        Session {
            period_ms: f64::from(period_ms),
            state: SessionState::MonitoringWait,
            quality: ConnectionQuality::Poor,
            // No client has answered yet: the window starts as all misses.
            window: std::iter::repeat_n(Answer::Missed, window_len).collect(),
            late: 0,
            missed: cfg.quality_window,
            consecutive_missed: 0,
            timer_ms: 0.0,
            cfg,
            answered: 0,
            late_total: 0,
            missed_total: 0,
        }
    }

    pub fn state(&self) -> SessionState {
        self.state
    }

    pub fn quality(&self) -> ConnectionQuality {
        self.quality
    }

    /// Whether the client's torque is applied.
    pub fn is_commanding(&self) -> bool {
        self.state == SessionState::CommandingActive
    }

    /// Whether the controller expects commands (and takes IO writes).
    pub fn expects_commands(&self) -> bool {
        matches!(
            self.state,
            SessionState::CommandingWait | SessionState::CommandingActive
        )
    }

    /// Ends one cycle: grades the answer and advances the state.
    pub fn end_cycle(&mut self, answer: Answer, torque_command: bool) -> Option<Transition> {
        match answer {
            Answer::OnTime => self.answered += 1,
            Answer::Late => {
                self.answered += 1;
                self.late_total += 1;
            }
            Answer::Missed => self.missed_total += 1,
        }
        self.push(answer);
        self.quality = self.grade();
        let from = self.state;
        let good = matches!(
            self.quality,
            ConnectionQuality::Good | ConnectionQuality::Excellent
        );
        self.timer_ms += self.period_ms;
        let next = match self.state {
            _ if !good => SessionState::MonitoringWait,
            SessionState::Idle | SessionState::MonitoringWait
                if self.timer_ms >= self.cfg.ready_after_ms =>
            {
                SessionState::MonitoringReady
            }
            SessionState::MonitoringReady if self.timer_ms >= self.cfg.commanding_after_ms => {
                SessionState::CommandingWait
            }
            SessionState::CommandingWait if !torque_command => {
                // The overlay needs an unbroken run of commands to start.
                self.timer_ms = 0.0;
                SessionState::CommandingWait
            }
            SessionState::CommandingWait if self.timer_ms >= self.cfg.active_after_ms => {
                SessionState::CommandingActive
            }
            s => s,
        };
        if !good {
            self.timer_ms = 0.0;
        }
        if next == from {
            return None;
        }
        self.state = next;
        self.timer_ms = 0.0;
        Some(Transition {
            from,
            to: next,
            quality: self.quality,
        })
    }

    fn push(&mut self, answer: Answer) {
        if let Some(old) = self.window.pop_front() {
            match old {
                Answer::Late => self.late -= 1,
                Answer::Missed => self.missed -= 1,
                Answer::OnTime => {}
            }
        }
        match answer {
            Answer::Late => self.late += 1,
            Answer::Missed => self.missed += 1,
            Answer::OnTime => {}
        }
        self.window.push_back(answer);
        self.consecutive_missed = if answer == Answer::Missed {
            self.consecutive_missed + 1
        } else {
            0
        };
    }

    fn grade(&self) -> ConnectionQuality {
        let c = &self.cfg;
        let silent_ms = f64::from(self.consecutive_missed) * self.period_ms;
        if silent_ms >= c.timeout_ms {
            ConnectionQuality::Poor
        } else if self.missed == 0 && self.late <= c.excellent_max_late {
            ConnectionQuality::Excellent
        } else if self.missed <= c.good_max_missed && self.late <= c.good_max_late {
            ConnectionQuality::Good
        } else if self.missed <= c.fair_max_missed {
            ConnectionQuality::Fair
        } else {
            ConnectionQuality::Poor
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session() -> Session {
        let cfg = crate::testing::sim_config().fri;
        Session::new(cfg, 2)
    }

    fn run(s: &mut Session, answer: Answer, cycles: usize) -> Vec<Transition> {
        (0..cycles)
            .filter_map(|_| s.end_cycle(answer, true))
            .collect()
    }

    #[test]
    fn a_prompt_client_reaches_commanding_active_in_order() {
        let mut s = session();
        let t = run(&mut s, Answer::OnTime, 2000);
        let states: Vec<SessionState> = t.iter().map(|t| t.to).collect();
        assert_eq!(
            states,
            [
                SessionState::MonitoringReady,
                SessionState::CommandingWait,
                SessionState::CommandingActive
            ]
        );
        assert_eq!(s.quality(), ConnectionQuality::Excellent);
    }

    #[test]
    fn silence_leaves_commanding_within_the_timeout() {
        let mut s = session();
        run(&mut s, Answer::OnTime, 2000);
        assert!(s.is_commanding());
        let timeout_cycles = (s.cfg.timeout_ms / 2.0).ceil() as usize;
        let mut left_after = None;
        for i in 1..=timeout_cycles {
            if s.end_cycle(Answer::Missed, false).is_some() {
                left_after = Some(i);
                break;
            }
        }
        assert!(left_after.is_some(), "still {:?}", s.state());
        assert_eq!(s.state(), SessionState::MonitoringWait);
    }

    #[test]
    fn a_few_late_answers_keep_commanding_many_do_not() {
        let mut s = session();
        run(&mut s, Answer::OnTime, 2000);
        let good_late = s.cfg.good_max_late as usize;
        for _ in 0..good_late {
            s.end_cycle(Answer::Late, true);
            s.end_cycle(Answer::OnTime, true);
        }
        assert!(s.is_commanding(), "{:?}", s.quality());
        run(&mut s, Answer::Late, good_late + 1);
        assert!(!s.is_commanding());
    }

    #[test]
    fn commanding_wait_needs_torque_commands() {
        let mut s = session();
        for _ in 0..5000 {
            s.end_cycle(Answer::OnTime, false);
        }
        assert_eq!(s.state(), SessionState::CommandingWait);
        run(&mut s, Answer::OnTime, 100);
        assert_eq!(s.state(), SessionState::CommandingActive);
    }
}
