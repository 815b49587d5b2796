//! The RT thread's own judgement of whether the link side still talks to it.
//!
//! The link side writes its view of the station link into a [`LinkBeat`] at every
//! tick of its link watch (10 ms); the RT thread reads it every cycle through a
//! [`LinkWatchdog`]. While the beats come, the controller's link state is the
//! link side's; when they stop for [`LINK_WATCHDOG_NS`] of robot time (a wedged
//! runtime, a dead Zenoh task, a link thread starved of CPU), the controller
//! treats the station as LOST on its own and its link-loss policy acts. An edge
//! without a link side never beats and is never judged.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use common::monitor::LinkState;

/// Silence of the link side after which the RT thread holds as if LOST: fifty
/// ticks of the link watch, far above any scheduling hiccup of a healthy one.
pub const LINK_WATCHDOG_NS: u64 = 500_000_000;

/// The link side's latest word on the station link, one atomic: a beat count in
/// the high bits, the state in the low two. Zero: never beaten.
#[derive(Debug, Clone, Default)]
pub struct LinkBeat(Arc<AtomicU64>);

const STATE_BITS: u32 = 2;

impl LinkBeat {
    /// A beat carrying the link side's current judgement.
    pub fn beat(&self, state: LinkState) {
        let code = match state {
            LinkState::Up => 0,
            LinkState::Degraded => 1,
            LinkState::Lost => 2,
        };
        let count = (self.0.load(Ordering::Relaxed) >> STATE_BITS).wrapping_add(1);
        self.0.store(count << STATE_BITS | code, Ordering::Release);
    }

    pub fn read(&self) -> u64 {
        self.0.load(Ordering::Acquire)
    }
}

fn state_of(raw: u64) -> LinkState {
    match raw & ((1 << STATE_BITS) - 1) {
        0 => LinkState::Up,
        1 => LinkState::Degraded,
        _ => LinkState::Lost,
    }
}

/// What the watchdog makes of one cycle's reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Judgement {
    /// Nothing to change.
    Same,
    /// The link side's state, to pass on (it changed, or the side is back).
    Link(LinkState),
    /// The link side fell silent: LOST, for this long, ms.
    Silent(u32),
}

/// Sans-IO: a beat reading and the cycle's robot time in, a judgement out.
#[derive(Debug, Clone)]
pub struct LinkWatchdog {
    timeout_ns: u64,
    last_raw: u64,
    /// Robot time of the last new beat.
    last_beat_ns: u64,
    /// The state last passed on; `None` before the first beat.
    passed: Option<LinkState>,
    silent: bool,
}

impl LinkWatchdog {
    pub fn new(timeout_ns: u64) -> Self {
        LinkWatchdog {
            timeout_ns,
            last_raw: 0,
            last_beat_ns: 0,
            passed: None,
            silent: false,
        }
    }

    pub fn observe(&mut self, raw: u64, t_ns: u64) -> Judgement {
        if raw == 0 {
            return Judgement::Same;
        }
        if raw != self.last_raw {
            self.last_raw = raw;
            self.last_beat_ns = t_ns;
            let state = state_of(raw);
            if self.silent || self.passed != Some(state) {
                self.silent = false;
                self.passed = Some(state);
                return Judgement::Link(state);
            }
            return Judgement::Same;
        }
        let quiet = t_ns.saturating_sub(self.last_beat_ns);
        if !self.silent && quiet > self.timeout_ns {
            self.silent = true;
            self.passed = Some(LinkState::Lost);
            return Judgement::Silent((quiet / 1_000_000).min(u64::from(u32::MAX)) as u32);
        }
        Judgement::Same
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn beats_pass_their_state_on_change_and_silence_is_lost_after_the_timeout() {
        let beat = LinkBeat::default();
        let mut dog = LinkWatchdog::new(LINK_WATCHDOG_NS);
        assert_eq!(dog.observe(beat.read(), 0), Judgement::Same, "never beaten");
        assert_eq!(dog.observe(beat.read(), 10_000 * MS), Judgement::Same);
        beat.beat(LinkState::Lost);
        assert_eq!(
            dog.observe(beat.read(), 1),
            Judgement::Link(LinkState::Lost)
        );
        beat.beat(LinkState::Up);
        assert_eq!(
            dog.observe(beat.read(), 10 * MS),
            Judgement::Link(LinkState::Up)
        );
        beat.beat(LinkState::Up);
        assert_eq!(dog.observe(beat.read(), 20 * MS), Judgement::Same);
        assert_eq!(dog.observe(beat.read(), 520 * MS), Judgement::Same);
        assert_eq!(dog.observe(beat.read(), 521 * MS), Judgement::Silent(501));
        assert_eq!(dog.observe(beat.read(), 900 * MS), Judgement::Same, "once");
        beat.beat(LinkState::Up);
        assert_eq!(
            dog.observe(beat.read(), 901 * MS),
            Judgement::Link(LinkState::Up),
            "the link side's word counts again once it beats"
        );
    }
}
