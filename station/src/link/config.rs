//! The `[link]` section of `config/station.toml`.

use std::time::Duration;

use common::config::{Validate, Validator};
use common::monitor::MonitorConfig;
use serde::Deserialize;

/// How the station talks to the edge over Zenoh.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkConfig {
    /// How long one attempt of a request waits for the edge's answer, s.
    pub request_timeout_s: f64,
    /// Attempts after the first when a request times out; each reuses the
    /// request id, so the edge applies it once.
    pub retries: u32,
    /// Heartbeats per second; the edge's link monitor expects this rate.
    pub heartbeat_hz: f64,
    /// How the station judges the link from the edge's state messages.
    pub monitor: MonitorConfig,
}

impl LinkConfig {
    pub fn request_timeout(&self) -> Duration {
        Duration::from_secs_f64(self.request_timeout_s)
    }

    pub fn heartbeat_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.heartbeat_hz)
    }
}

impl Validate for LinkConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("request_timeout_s", self.request_timeout_s, 0.05, 60.0, "s");
        if self.retries > 20 {
            v.error(
                "retries",
                format!("{} is outside the allowed range [0, 20]", self.retries),
            );
        }
        v.range("heartbeat_hz", self.heartbeat_hz, 1.0, 100.0, "Hz");
        v.nested("monitor", &self.monitor);
    }
}
