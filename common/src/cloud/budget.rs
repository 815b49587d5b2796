//! How often the edge may send a reduced cloud to the station, and how coarse,
//! so the camera stream fits the link. Sans-IO: the caller passes robot time,
//! the link quality it measured and the size of each frame it reduced.
//!
//! # Rate
//! A token bucket holds up to `bucket_bytes` and refills at
//! `budget_bytes_per_s` × link quality. A frame goes out only when the bucket
//! holds all of it, so up to any time t the bytes sent never exceed
//! ∫ budget · quality dt + bucket_bytes ≤ budget · t + bucket_bytes. The bucket
//! starts full.
//!
//! # Link quality
//! The share of the budget the link carries right now, 0..1: for example the
//! bytes the station reports receiving over the bytes sent in the last few
//! seconds, or measured throughput over the budget. 1 is the whole budget, 0
//! stops sending once the bucket is empty. Values outside 0..1 are clamped, NaN
//! reads as 0.
//!
//! # Voxel
//! The largest frame that still allows `min_rate_hz` is budget · quality /
//! min_rate_hz (and never more than the bucket). The governor aims at 80 % of
//! it, so frame-to-frame jitter does not push the rate below the minimum. A
//! cloud sampling a depth surface shrinks with the square of the voxel, so
//! after each frame the voxel scales by √(size / aim) when the size is above
//! the aim or below half of it, by at most ×2 per frame, within
//! [`voxel_min_m`, `voxel_max_m`]. It starts at the coarsest voxel, as nothing
//! is known about the link yet.

use serde::{Deserialize, Serialize};

use super::reduced::{InvalidParams, MAX_VOXEL_M, MIN_VOXEL_M};
use crate::config::{Validate, Validator};

/// Share of the largest affordable frame the voxel aims at.
const AIM_SHARE: f64 = 0.8;
/// Frames between this share of the aim and the aim keep the voxel.
const DEAD_BAND_LOW: f64 = 0.5;
/// The most the voxel changes after one frame, either way.
const MAX_STEP: f64 = 2.0;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BudgetParams {
    /// What reduced clouds may use of the link at full quality, bytes/s.
    pub budget_bytes_per_s: f64,
    /// Burst the bucket holds, bytes; a frame larger than this is never sent.
    pub bucket_bytes: f64,
    /// The voxel coarsens to keep at least this frame rate, Hz.
    pub min_rate_hz: f64,
    /// Finest voxel, used whenever the link allows it, m.
    pub voxel_min_m: f64,
    /// Coarsest voxel; below this the frame rate drops instead, m.
    pub voxel_max_m: f64,
}

impl Validate for BudgetParams {
    fn validate(&self, v: &mut Validator) {
        v.range(
            "budget_bytes_per_s",
            self.budget_bytes_per_s,
            1.0,
            1e10,
            "bytes/s",
        );
        v.range("bucket_bytes", self.bucket_bytes, 1.0, 1e10, "bytes");
        v.range("min_rate_hz", self.min_rate_hz, 0.01, 1000.0, "Hz");
        v.range(
            "voxel_min_m",
            self.voxel_min_m,
            MIN_VOXEL_M,
            MAX_VOXEL_M,
            "m",
        );
        v.range(
            "voxel_max_m",
            self.voxel_max_m,
            self.voxel_min_m,
            MAX_VOXEL_M,
            "m",
        );
    }
}

/// Decides, frame by frame, whether a reduced cloud may go out and which voxel
/// the next one uses. See the module documentation.
#[derive(Debug, Clone)]
pub struct Governor {
    params: BudgetParams,
    quality: f64,
    /// Bytes the bucket holds.
    tokens: f64,
    /// Robot time the bucket was last refilled to, ns; `None` before the first call.
    refilled_ns: Option<u64>,
    voxel_m: f64,
    /// Wire size of the last frame offered, bytes; 0 before the first.
    last_bytes: f64,
}

impl Governor {
    /// A full bucket, full link quality and the coarsest voxel.
    pub fn new(params: BudgetParams) -> Result<Self, InvalidParams> {
        let mut v = Validator::new();
        params.validate(&mut v);
        InvalidParams::check(v)?;
        Ok(Governor {
            params,
            quality: 1.0,
            tokens: params.bucket_bytes,
            refilled_ns: None,
            voxel_m: params.voxel_max_m,
            last_bytes: 0.0,
        })
    }

    /// The link quality measured at `now_ns` (robot time); the bucket refills
    /// at the previous quality up to then.
    pub fn set_link_quality(&mut self, now_ns: u64, quality: f64) {
        self.refill(now_ns);
        self.quality = if quality.is_nan() {
            0.0
        } else {
            quality.clamp(0.0, 1.0)
        };
    }

    pub fn link_quality(&self) -> f64 {
        self.quality
    }

    /// The voxel edge the next frame should be reduced with, m.
    pub fn voxel_m(&self) -> f64 {
        self.voxel_m
    }

    /// Whether a frame at `now_ns` is worth reducing: the bucket holds as much
    /// as the last frame took, so one like it would be admitted.
    pub fn ready(&mut self, now_ns: u64) -> bool {
        self.refill(now_ns);
        self.tokens >= self.last_bytes
    }

    /// Offers a reduced frame of `bytes` on the wire at `now_ns`: `true` takes
    /// its bytes from the bucket and the frame may be sent, `false` means drop
    /// it. Either way its size steers the next voxel.
    pub fn admit(&mut self, now_ns: u64, bytes: usize) -> bool {
        self.refill(now_ns);
        let bytes = bytes as f64;
        self.adapt(bytes);
        self.last_bytes = bytes;
        if self.tokens >= bytes {
            self.tokens -= bytes;
            true
        } else {
            false
        }
    }

    fn refill(&mut self, now_ns: u64) {
        if let Some(then) = self.refilled_ns {
            // Robot time does not run backwards; if a caller's does, no refill.
            let dt = now_ns.saturating_sub(then) as f64 * 1e-9;
            let rate = self.params.budget_bytes_per_s * self.quality;
            self.tokens = (self.tokens + rate * dt).min(self.params.bucket_bytes);
        }
        self.refilled_ns = Some(self.refilled_ns.map_or(now_ns, |then| then.max(now_ns)));
    }

    fn adapt(&mut self, bytes: f64) {
        let p = &self.params;
        let affordable = (p.budget_bytes_per_s * self.quality / p.min_rate_hz).min(p.bucket_bytes);
        let aim = affordable * AIM_SHARE;
        if bytes > aim || bytes < aim * DEAD_BAND_LOW {
            let step = if aim > 0.0 {
                (bytes / aim).sqrt().clamp(1.0 / MAX_STEP, MAX_STEP)
            } else {
                MAX_STEP
            };
            self.voxel_m = (self.voxel_m * step).clamp(p.voxel_min_m, p.voxel_max_m);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const PERIOD_NS: u64 = 33_333_333;

    fn params() -> BudgetParams {
        BudgetParams {
            budget_bytes_per_s: 100_000.0,
            bucket_bytes: 50_000.0,
            min_rate_hz: 5.0,
            voxel_min_m: 0.005,
            voxel_max_m: 0.05,
        }
    }

    /// Wire size of a frame reduced with voxel `v`: 30 kB at 1 cm, shrinking
    /// with the voxel's square, plus a fixed overhead.
    fn frame_bytes(v: f64) -> usize {
        (30_000.0 * (0.01 / v).powi(2) + 100.0) as usize
    }

    struct Run {
        /// Bytes sent up to the end of each frame period.
        sent_by: Vec<(u64, f64)>,
        /// Robot times of the frames sent.
        sent_at: Vec<u64>,
        bytes_after_5s: f64,
        voxel_m: f64,
    }

    /// 10 s of 30 Hz frames at a fixed link quality, robot time from `start_ns`.
    fn run(params: BudgetParams, quality: f64, start_ns: u64) -> Run {
        let mut g = Governor::new(params).unwrap();
        g.set_link_quality(start_ns, quality);
        let (mut total, mut bytes_after_5s) = (0.0, 0.0);
        let (mut sent_by, mut sent_at) = (Vec::new(), Vec::new());
        for i in 0..300 {
            let now = start_ns + i * PERIOD_NS;
            if g.ready(now) {
                let bytes = frame_bytes(g.voxel_m());
                if g.admit(now, bytes) {
                    total += bytes as f64;
                    sent_at.push(now);
                    if i >= 150 {
                        bytes_after_5s += bytes as f64;
                    }
                }
            }
            sent_by.push((now - start_ns, total));
        }
        Run {
            sent_by,
            sent_at,
            bytes_after_5s,
            voxel_m: g.voxel_m(),
        }
    }

    fn rate_after_5s(r: &Run, start_ns: u64) -> f64 {
        let late = r
            .sent_at
            .iter()
            .filter(|&&t| t >= start_ns + 150 * PERIOD_NS)
            .count();
        late as f64 / (150.0 * PERIOD_NS as f64 * 1e-9)
    }

    #[test]
    fn bytes_sent_never_exceed_the_budget_plus_one_bucket() {
        let p = params();
        for quality in [1.0, 0.5, 0.1] {
            let r = run(p, quality, 7_000_000_000);
            for &(t_ns, sent) in &r.sent_by {
                let allowed = p.budget_bytes_per_s * quality * t_ns as f64 * 1e-9 + p.bucket_bytes;
                assert!(
                    sent <= allowed,
                    "q {quality}: {sent} bytes by {t_ns} ns, {allowed} allowed"
                );
            }
            // The bucket is used: over 10 s at least 90 % of the allowance goes out.
            let (t_ns, sent) = *r.sent_by.last().unwrap();
            let allowance = p.budget_bytes_per_s * quality * t_ns as f64 * 1e-9;
            assert!(
                sent > 0.9 * allowance,
                "q {quality}: only {sent} of {allowance} bytes"
            );
        }
    }

    #[test]
    fn the_voxel_coarsens_to_keep_the_minimum_rate() {
        let p = params();
        let r = run(p, 1.0, 0);
        // Aim 16 kB at 5 Hz: 30 kB · (1 cm / v)² = 16 kB at v ≈ 1.37 cm.
        assert!((0.012..0.016).contains(&r.voxel_m), "voxel {}", r.voxel_m);
        let rate = rate_after_5s(&r, 0);
        assert!(rate >= p.min_rate_hz, "{rate} Hz");
    }

    #[test]
    fn a_generous_link_gets_the_finest_voxel_at_the_camera_rate() {
        let p = BudgetParams {
            budget_bytes_per_s: 10e6,
            bucket_bytes: 1e6,
            ..params()
        };
        let r = run(p, 1.0, 0);
        assert_eq!(r.voxel_m, p.voxel_min_m);
        assert_eq!(r.sent_at.len(), 300);
    }

    #[test]
    fn a_degraded_link_lowers_the_rate() {
        let p = params();
        let good = run(p, 1.0, 0);
        let poor = run(p, 0.3, 0);
        let bad = run(p, 0.05, 0);
        // Bytes per second over the last 5 s follow the quality…
        let byte_rate = |r: &Run| r.bytes_after_5s / 5.0;
        assert!(byte_rate(&good) > byte_rate(&poor) && byte_rate(&poor) > byte_rate(&bad));
        for (r, q) in [(&good, 1.0), (&poor, 0.3), (&bad, 0.05)] {
            assert!(
                byte_rate(r) <= p.budget_bytes_per_s * q * 1.05,
                "q {q}: {} B/s",
                byte_rate(r)
            );
        }
        // …by coarser voxels while that keeps the minimum frame rate…
        assert!(poor.voxel_m > good.voxel_m);
        assert!(rate_after_5s(&poor, 0) >= p.min_rate_hz);
        // …and by fewer frames once the voxel is at its coarsest.
        assert_eq!(bad.voxel_m, p.voxel_max_m);
        let bad_rate = rate_after_5s(&bad, 0);
        assert!(bad_rate > 0.0 && bad_rate < p.min_rate_hz, "{bad_rate} Hz");
    }

    #[test]
    fn a_link_that_carries_nothing_stops_after_the_bucket() {
        let p = params();
        let mut g = Governor::new(p).unwrap();
        g.set_link_quality(0, 0.0);
        let mut sent = 0;
        for i in 0..300 {
            let now = i * PERIOD_NS;
            if g.ready(now) && g.admit(now, 10_000) {
                sent += 10_000;
            }
        }
        assert_eq!(sent, 50_000);
        assert_eq!(g.voxel_m(), p.voxel_max_m);
        g.set_link_quality(300 * PERIOD_NS, f64::NAN);
        assert_eq!(g.link_quality(), 0.0);
        g.set_link_quality(300 * PERIOD_NS, 3.0);
        assert_eq!(g.link_quality(), 1.0);
    }

    #[test]
    fn invalid_params_name_their_fields() {
        let err = Governor::new(BudgetParams {
            budget_bytes_per_s: f64::NAN,
            voxel_max_m: 0.001,
            ..params()
        })
        .unwrap_err();
        let fields: Vec<_> = err.errors.iter().map(|e| e.field.as_str()).collect();
        assert_eq!(fields, ["budget_bytes_per_s", "voxel_max_m"]);
    }
}
