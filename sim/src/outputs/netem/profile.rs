//! Link profiles (`config/links/*.toml`): what the network does to each direction
//! of every flow through the emulator, and whether it fades or starts cut off.

use std::path::{Path, PathBuf};

use common::config::{self, ConfigError, Validate, Validator};
use serde::Deserialize;

/// Which way bytes travel: from the client (who connects to the emulator's
/// listening address) to upstream, or back.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    ToUpstream,
    ToClient,
}

impl Direction {
    pub const BOTH: [Direction; 2] = [Direction::ToUpstream, Direction::ToClient];

    pub fn index(self) -> usize {
        match self {
            Direction::ToUpstream => 0,
            Direction::ToClient => 1,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Direction::ToUpstream => "to_upstream",
            Direction::ToClient => "to_client",
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkProfile {
    #[serde(default)]
    pub description: String,
    pub to_upstream: DirectionProfile,
    pub to_client: DirectionProfile,
    /// Blackholes at random times, as a radio link fades.
    #[serde(default)]
    pub fades: Option<Fades>,
    /// The link starts in a blackhole that lasts until the control handle lifts it.
    #[serde(default)]
    pub start_in_blackhole: bool,
}

/// One direction's impairments.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectionProfile {
    /// One-way latency, ms.
    pub latency_ms: f64,
    /// Half-width of the uniform spread around the latency, ms (at most `latency_ms`).
    #[serde(default)]
    pub jitter_ms: f64,
    /// Link rate, Mbit/s (10⁶ bit/s); absent: no limit but the sockets'.
    #[serde(default)]
    pub bandwidth_mbit_s: Option<f64>,
    /// The most bytes this direction holds at once (waiting for the bandwidth,
    /// in flight, or held by a blackhole); it must cover bandwidth × latency or it
    /// caps the throughput.
    pub queue_bytes: u64,
    /// Fraction of segments (TCP) or datagrams (UDP) lost independently, 0..1.
    #[serde(default)]
    pub loss: f64,
    /// Bursty loss: a Gilbert–Elliott channel whose good state loses `loss`.
    #[serde(default)]
    pub burst: Option<BurstLoss>,
}

/// A two-state Gilbert–Elliott channel, stepped once per segment or datagram.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BurstLoss {
    /// Probability that a good channel turns bad.
    pub enter_bad: f64,
    /// Probability that a bad channel turns good: 1 / the mean burst length.
    pub leave_bad: f64,
    /// Fraction lost while the channel is bad.
    pub loss_bad: f64,
}

/// Random blackholes: exponential gaps, uniform durations.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Fades {
    /// Mean time from the end of one fade to the start of the next, s.
    pub mean_interval_s: f64,
    /// Shortest fade, s.
    pub min_s: f64,
    /// Longest fade, s.
    pub max_s: f64,
}

/// Queue of the ideal link: room for any burst a test or the sim sends.
const IDEAL_QUEUE_BYTES: u64 = 4 << 20;

impl LinkProfile {
    /// No latency, no loss, no limit: only scripted events and the handle impair it.
    pub fn ideal() -> Self {
        let way = DirectionProfile {
            latency_ms: 0.0,
            jitter_ms: 0.0,
            bandwidth_mbit_s: None,
            queue_bytes: IDEAL_QUEUE_BYTES,
            loss: 0.0,
            burst: None,
        };
        LinkProfile {
            description: "ideal".to_owned(),
            to_upstream: way.clone(),
            to_client: way,
            fades: None,
            start_in_blackhole: false,
        }
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        config::load(path)
    }

    /// `name_or_path` is a file (it has a folder or an extension) or the name of
    /// one in `<config_dir>/links/`.
    pub fn find(name_or_path: &str, config_dir: &Path) -> Result<Self, ConfigError> {
        Self::load(&Self::path_of(name_or_path, config_dir))
    }

    fn path_of(name_or_path: &str, config_dir: &Path) -> PathBuf {
        let path = Path::new(name_or_path);
        if path.extension().is_some() || path.components().count() > 1 {
            path.to_owned()
        } else {
            config_dir
                .join("links")
                .join(format!("{name_or_path}.toml"))
        }
    }

    pub fn direction(&self, d: Direction) -> &DirectionProfile {
        match d {
            Direction::ToUpstream => &self.to_upstream,
            Direction::ToClient => &self.to_client,
        }
    }

    /// The round trip's latency, ns.
    pub fn rtt_ns(&self) -> u64 {
        ms_ns(self.to_upstream.latency_ms + self.to_client.latency_ms)
    }

    /// The round trip's spread: both directions' jitter add up, ns.
    pub fn rtt_jitter_ns(&self) -> u64 {
        ms_ns(self.to_upstream.jitter_ms + self.to_client.jitter_ms)
    }
}

pub(crate) fn ms_ns(ms: f64) -> u64 {
    (ms * 1e6).round().max(0.0) as u64
}

pub(crate) fn s_ns(s: f64) -> u64 {
    (s * 1e9).round().max(0.0) as u64
}

impl Validate for LinkProfile {
    fn validate(&self, v: &mut Validator) {
        v.nested("to_upstream", &self.to_upstream);
        v.nested("to_client", &self.to_client);
        if let Some(f) = &self.fades {
            v.nested("fades", f);
        }
    }
}

impl Validate for DirectionProfile {
    fn validate(&self, v: &mut Validator) {
        v.range("latency_ms", self.latency_ms, 0.0, 60_000.0, "ms");
        v.range(
            "jitter_ms",
            self.jitter_ms,
            0.0,
            self.latency_ms.max(0.0),
            "ms (at most latency_ms)",
        );
        if let Some(b) = self.bandwidth_mbit_s {
            v.range("bandwidth_mbit_s", b, 0.001, 100_000.0, "Mbit/s");
        }
        v.range(
            "queue_bytes",
            self.queue_bytes as f64,
            1500.0,
            (1u64 << 30) as f64,
            "bytes",
        );
        v.range("loss", self.loss, 0.0, 1.0, "(fraction lost)");
        if let Some(b) = &self.burst {
            v.nested("burst", b);
        }
    }
}

impl Validate for BurstLoss {
    fn validate(&self, v: &mut Validator) {
        v.range("enter_bad", self.enter_bad, 0.0, 1.0, "(probability)");
        v.range(
            "leave_bad",
            self.leave_bad,
            1e-6,
            1.0,
            "(probability; 0 would never leave)",
        );
        v.range("loss_bad", self.loss_bad, 0.0, 1.0, "(fraction lost)");
    }
}

impl Validate for Fades {
    fn validate(&self, v: &mut Validator) {
        v.range("mean_interval_s", self.mean_interval_s, 0.1, 1e6, "s");
        v.range("min_s", self.min_s, 0.001, 3600.0, "s");
        v.range(
            "max_s",
            self.max_s,
            self.min_s.max(0.001),
            3600.0,
            "s (at least min_s)",
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn links() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
    }

    #[test]
    fn link_profiles_load_by_name_with_the_figures_they_promise() {
        let lan = LinkProfile::find("lan", &links()).unwrap();
        assert_eq!(lan.to_upstream.latency_ms, 0.2);
        assert_eq!(lan.to_client.loss, 0.0);
        let lte = LinkProfile::find("lte", &links()).unwrap();
        assert_eq!(
            (lte.to_client.latency_ms, lte.to_client.jitter_ms),
            (40.0, 15.0)
        );
        assert_eq!(lte.to_client.bandwidth_mbit_s, Some(10.0));
        assert_eq!(lte.to_upstream.loss, 0.005);
        let satcom = LinkProfile::find("satcom", &links()).unwrap();
        assert_eq!(satcom.rtt_ns(), 600_000_000);
        assert_eq!(satcom.to_upstream.bandwidth_mbit_s, Some(1.0));
        assert_eq!(satcom.to_client.loss, 0.01);
        let wifi = LinkProfile::find("wifi-flaky", &links()).unwrap();
        let fades = wifi.fades.unwrap();
        assert_eq!((fades.min_s, fades.max_s), (1.0, 3.0));
        assert!(wifi.to_client.burst.is_some());
        assert!(
            LinkProfile::find("partition", &links())
                .unwrap()
                .start_in_blackhole
        );
        // A path is taken as it is.
        let by_path = links().join("links/lan.toml");
        let text = by_path.to_string_lossy().into_owned();
        assert_eq!(
            LinkProfile::find(&text, Path::new("/nowhere")).unwrap(),
            lan
        );
    }

    #[test]
    fn link_profile_errors_name_the_file_the_field_and_the_range() {
        let text = "[to_upstream]\nlatency_ms = 10.0\njitter_ms = 20.0\nqueue_bytes = 100000\n\
                    [to_client]\nlatency_ms = 10.0\nqueue_bytes = 100\nloss = 1.5\n\
                    [to_client.burst]\nenter_bad = 0.1\nleave_bad = 0.0\nloss_bad = 1.0\n";
        let err = config::parse::<LinkProfile>(text, Path::new("links/bad.toml")).unwrap_err();
        let fields: Vec<&str> = err
            .field_errors()
            .iter()
            .map(|e| e.field.as_str())
            .collect();
        assert_eq!(
            fields,
            [
                "to_upstream.jitter_ms",
                "to_client.queue_bytes",
                "to_client.loss",
                "to_client.burst.leave_bad"
            ]
        );
        let text = err.to_string();
        assert!(text.contains("links/bad.toml"), "{text}");
        assert!(text.contains("[0, 1] (fraction lost)"), "{text}");
        assert!(text.contains("ms (at most latency_ms)"), "{text}");
        let unknown = "[to_upstream]\nlatency_ms = 1.0\nqueue_bytes = 2000\ndelay_ms = 3.0\n";
        let err = config::parse::<LinkProfile>(unknown, Path::new("x.toml")).unwrap_err();
        assert!(err.to_string().contains("delay_ms"), "{err}");
        let missing = LinkProfile::find("no-such-link", &links()).unwrap_err();
        assert!(
            missing.to_string().contains("links/no-such-link.toml"),
            "{missing}"
        );
    }
}
