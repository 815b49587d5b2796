//! The link monitor: UP, DEGRADED or LOST from the peer's heartbeats and its
//! liveliness token. Sans-IO: arrivals and a monotonic time in, state changes out.
//! The edge runs one on the station's heartbeats, the station one on the edge's
//! state messages; both ends judge the same way.

use serde::{Deserialize, Serialize};

use crate::config::{Validate, Validator};

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "UPPERCASE")]
pub enum LinkState {
    Up,
    Degraded,
    /// Also the state before the peer was ever heard.
    #[default]
    Lost,
}

impl LinkState {
    pub fn name(self) -> &'static str {
        match self {
            LinkState::Up => "UP",
            LinkState::Degraded => "DEGRADED",
            LinkState::Lost => "LOST",
        }
    }

    pub fn from_name(name: &str) -> Option<Self> {
        [LinkState::Up, LinkState::Degraded, LinkState::Lost]
            .into_iter()
            .find(|s| s.name() == name)
    }
}

/// When a silence or a loss counts as DEGRADED or LOST.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct MonitorConfig {
    /// Silence after which the link is DEGRADED, s.
    pub degraded_after_s: f64,
    /// Silence after which the link is LOST, s.
    pub lost_after_s: f64,
    /// Share of expected messages missing over `window_s` that makes it DEGRADED.
    pub degraded_loss: f64,
    /// Window over which the loss is measured, s.
    pub window_s: f64,
    /// The peer's message period, s: how many messages the window should hold.
    pub expected_period_s: f64,
}

impl Validate for MonitorConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("degraded_after_s", self.degraded_after_s, 0.01, 60.0, "s");
        v.range("lost_after_s", self.lost_after_s, 0.02, 600.0, "s");
        if self.lost_after_s <= self.degraded_after_s {
            v.error(
                "lost_after_s",
                format!(
                    "must be greater than degraded_after_s ({} s)",
                    self.degraded_after_s
                ),
            );
        }
        v.range("degraded_loss", self.degraded_loss, 0.0, 1.0, "");
        v.range("window_s", self.window_s, 0.1, 60.0, "s");
        v.range(
            "expected_period_s",
            self.expected_period_s,
            0.001,
            10.0,
            "s",
        );
    }
}

/// Slots of the arrival window: enough for 60 s of 1 kHz would be wasteful; the
/// loss estimate needs only coarse bins.
const BINS: usize = 20;

#[derive(Debug, Clone)]
pub struct LinkMonitor {
    cfg: MonitorConfig,
    state: LinkState,
    since_ns: u64,
    last_heard_ns: Option<u64>,
    peer_alive: bool,
    /// Arrivals per bin of `window_s / BINS`, as a ring keyed by bin index.
    bins: [(u64, u32); BINS],
    /// Loss is measured from this bin on: a link that returns from LOST starts
    /// clean instead of counting its outage as loss for another window.
    first_bin: Option<u64>,
}

impl LinkMonitor {
    /// Starts LOST: nothing has been heard yet.
    pub fn new(cfg: MonitorConfig, now_ns: u64) -> Self {
        LinkMonitor {
            cfg,
            state: LinkState::Lost,
            since_ns: now_ns,
            last_heard_ns: None,
            peer_alive: false,
            bins: [(u64::MAX, 0); BINS],
            first_bin: None,
        }
    }

    pub fn state(&self) -> LinkState {
        self.state
    }

    /// When the current state began, ns.
    pub fn since_ns(&self) -> u64 {
        self.since_ns
    }

    pub fn set_config(&mut self, cfg: MonitorConfig) {
        self.cfg = cfg;
    }

    /// A message from the peer arrived.
    pub fn heard(&mut self, now_ns: u64) {
        self.last_heard_ns = Some(now_ns);
        // Heard at all means the peer exists, even before its token is seen.
        self.peer_alive = true;
        let bin = self.bin_of(now_ns);
        self.first_bin.get_or_insert(bin);
        let slot = &mut self.bins[(bin % BINS as u64) as usize];
        if slot.0 == bin {
            slot.1 += 1;
        } else {
            *slot = (bin, 1);
        }
    }

    /// The peer's liveliness token appeared or went away. A token gone means the
    /// peer's session closed or Zenoh lost it: LOST without waiting for silence.
    pub fn liveliness(&mut self, alive: bool) {
        self.peer_alive = alive;
    }

    /// Seconds since the peer was last heard.
    pub fn since_heard_s(&self, now_ns: u64) -> Option<f64> {
        self.last_heard_ns
            .map(|t| now_ns.saturating_sub(t) as f64 * 1e-9)
    }

    /// Share of the expected messages of the last full window that did not
    /// arrive, 0..1.
    pub fn loss(&self, now_ns: u64) -> f64 {
        let Some(first) = self.first_bin else {
            return 0.0;
        };
        let current = self.bin_of(now_ns);
        let oldest = current.saturating_sub(BINS as u64 - 1).max(first);
        // Only full bins: the current one is still filling.
        let received: u32 = self
            .bins
            .iter()
            .filter(|(bin, _)| *bin >= oldest && *bin < current && *bin != u64::MAX)
            .map(|(_, n)| *n)
            .sum();
        let full_bins = current.saturating_sub(oldest) as f64;
        let bin_s = self.cfg.window_s / BINS as f64;
        let expected = full_bins * bin_s / self.cfg.expected_period_s;
        if expected < 1.0 {
            return 0.0;
        }
        (1.0 - received as f64 / expected).clamp(0.0, 1.0)
    }

    /// Re-judges the link at `now_ns`; returns the new state when it changed.
    pub fn tick(&mut self, now_ns: u64) -> Option<LinkState> {
        let judged = match self.since_heard_s(now_ns) {
            _ if !self.peer_alive => LinkState::Lost,
            None => LinkState::Lost,
            Some(s) if s >= self.cfg.lost_after_s => LinkState::Lost,
            Some(s) if s >= self.cfg.degraded_after_s => LinkState::Degraded,
            Some(_) if self.loss(now_ns) > self.cfg.degraded_loss => LinkState::Degraded,
            Some(_) => LinkState::Up,
        };
        (judged != self.state).then(|| {
            if judged == LinkState::Lost {
                self.first_bin = None;
            }
            self.state = judged;
            self.since_ns = now_ns;
            judged
        })
    }

    fn bin_of(&self, now_ns: u64) -> u64 {
        let bin_ns = (self.cfg.window_s / BINS as f64 * 1e9).max(1.0) as u64;
        now_ns / bin_ns
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    fn cfg() -> MonitorConfig {
        MonitorConfig {
            degraded_after_s: 0.3,
            lost_after_s: 1.0,
            degraded_loss: 0.3,
            window_s: 2.0,
            expected_period_s: 0.1,
        }
    }

    /// Heartbeats every `period` ms from `from` to `to` ms, ticking every 10 ms;
    /// returns the changes with their times.
    fn drive(
        m: &mut LinkMonitor,
        from: u64,
        to: u64,
        period: Option<u64>,
    ) -> Vec<(u64, LinkState)> {
        let mut changes = Vec::new();
        let mut t = from * MS;
        while t < to * MS {
            if period.is_some_and(|p| (t / MS) % p == 0) {
                m.heard(t);
            }
            if let Some(s) = m.tick(t) {
                changes.push((t / MS, s));
            }
            t += 10 * MS;
        }
        changes
    }

    #[test]
    fn heartbeats_bring_the_link_up_and_silence_degrades_then_loses_it() {
        let mut m = LinkMonitor::new(cfg(), 0);
        assert_eq!(m.state(), LinkState::Lost);
        let up = drive(&mut m, 0, 3000, Some(100));
        assert_eq!(up, vec![(0, LinkState::Up)]);
        let cut = drive(&mut m, 3000, 5000, None);
        // Last heartbeat at 2900 ms: DEGRADED 300 ms later, LOST 1 s later.
        assert_eq!(
            cut,
            vec![(3200, LinkState::Degraded), (3900, LinkState::Lost)]
        );
        let back = drive(&mut m, 5000, 5500, Some(100));
        assert_eq!(back, vec![(5000, LinkState::Up)]);
    }

    #[test]
    fn a_lossy_link_is_degraded() {
        let mut m = LinkMonitor::new(cfg(), 0);
        // Every fourth heartbeat arrives: 75 % loss, never silent for 0.3 s.
        let changes = drive(&mut m, 0, 4000, Some(250));
        assert_eq!(changes.first(), Some(&(0, LinkState::Up)));
        assert_eq!(changes.last().map(|c| c.1), Some(LinkState::Degraded));
        assert!(m.loss(4000 * MS) > 0.5, "loss {}", m.loss(4000 * MS));
    }

    #[test]
    fn a_vanished_token_loses_the_link_at_once() {
        let mut m = LinkMonitor::new(cfg(), 0);
        drive(&mut m, 0, 1000, Some(100));
        m.liveliness(false);
        assert_eq!(m.tick(1000 * MS), Some(LinkState::Lost));
        assert_eq!(m.since_ns(), 1000 * MS);
    }

    #[test]
    fn full_delivery_has_no_loss() {
        let mut m = LinkMonitor::new(cfg(), 0);
        drive(&mut m, 0, 5000, Some(100));
        assert!(m.loss(5000 * MS) < 0.06, "loss {}", m.loss(5000 * MS));
    }

    #[test]
    fn config_names_inconsistent_thresholds() {
        let mut bad = cfg();
        bad.lost_after_s = 0.2;
        let mut v = Validator::new();
        bad.validate(&mut v);
        let errors = v.finish();
        assert!(
            errors.iter().any(|e| e.field == "lost_after_s"),
            "{errors:?}"
        );
    }
}
