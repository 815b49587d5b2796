//! Fixed-bucket latency histogram: log-linear buckets (32 per power of two, so a
//! reported percentile is within about 3 % of the true value), no allocation,
//! `Copy`, so the RT thread records into it and hands snapshots out by value.

const SUB_BITS: u32 = 5;
const SUB: usize = 1 << SUB_BITS;
/// Largest exponent kept; values above 2^36 ns (about 69 s) land in the top bucket.
const MAX_EXP: u32 = 36;
const BUCKETS: usize = (MAX_EXP - SUB_BITS + 1) as usize * SUB;
const MAX_VALUE: u64 = (1 << MAX_EXP) - 1;

#[derive(Clone, Copy)]
pub struct Histogram {
    counts: [u32; BUCKETS],
    count: u64,
    max: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

impl std::fmt::Debug for Histogram {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Histogram")
            .field("count", &self.count)
            .field("p50", &self.percentile(0.5))
            .field("p99", &self.percentile(0.99))
            .field("max", &self.max)
            .finish()
    }
}

fn bucket_of(value: u64) -> usize {
    let v = value.min(MAX_VALUE);
    if v < SUB as u64 {
        return v as usize;
    }
    let exp = 63 - v.leading_zeros();
    let shift = exp - SUB_BITS;
    let mantissa = (v >> shift) as usize & (SUB - 1);
    (exp - SUB_BITS + 1) as usize * SUB + mantissa
}

/// The largest value that falls into `bucket`.
fn bucket_upper(bucket: usize) -> u64 {
    if bucket < SUB {
        return bucket as u64;
    }
    let shift = (bucket / SUB) as u32 - 1;
    let mantissa = (bucket % SUB) as u64;
    ((SUB as u64 + mantissa) << shift) + (1 << shift) - 1
}

impl Histogram {
    pub const fn new() -> Self {
        Histogram {
            counts: [0; BUCKETS],
            count: 0,
            max: 0,
        }
    }

    pub fn record(&mut self, value: u64) {
        let b = bucket_of(value);
        self.counts[b] = self.counts[b].saturating_add(1);
        self.count += 1;
        self.max = self.max.max(value);
    }

    pub fn count(&self) -> u64 {
        self.count
    }

    pub fn max(&self) -> u64 {
        self.max
    }

    /// The value below which a fraction `p` (0..=1) of the samples lie, as the upper
    /// edge of its bucket but never above the largest sample; 0 when empty.
    pub fn percentile(&self, p: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((p.clamp(0.0, 1.0) * self.count as f64).ceil() as u64).max(1);
        let mut seen = 0u64;
        for (bucket, &n) in self.counts.iter().enumerate() {
            seen += u64::from(n);
            if seen >= rank {
                return bucket_upper(bucket).min(self.max);
            }
        }
        self.max
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_contiguous_and_ordered() {
        let mut previous = None;
        for v in (0..5000u64).chain([1 << 20, (1 << 20) + 1, MAX_VALUE]) {
            let b = bucket_of(v);
            assert!(v <= bucket_upper(b), "value {v} above its bucket's edge");
            if b > 0 {
                assert!(v > bucket_upper(b - 1), "value {v} fits an earlier bucket");
            }
            if let Some(p) = previous {
                assert!(b >= p);
            }
            previous = Some(b);
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn percentiles_are_within_the_bucket_resolution() {
        let mut h = Histogram::new();
        for v in 1..=10_000u64 {
            h.record(v * 1000);
        }
        for (p, exact) in [
            (0.5, 5_000_000.0),
            (0.99, 9_900_000.0),
            (0.999, 9_990_000.0),
        ] {
            let got = h.percentile(p) as f64;
            assert!(
                got >= exact && got <= exact * 1.04,
                "p{p}: {got} vs {exact}"
            );
        }
        assert_eq!(h.percentile(1.0), 10_000_000);
        assert_eq!(Histogram::new().percentile(0.5), 0);
    }
}
