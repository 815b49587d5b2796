//! The station–edge link inside one process: every message crosses at once
//! unless the trial's link event drops it (an outage drops everything, loss a
//! seeded share), and requests wait for their answer with the station's timeout
//! and retries, as the Zenoh session does.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::world::LinkImpairment;

/// Drops what the trial's link event says to drop.
#[derive(Debug)]
pub struct Net {
    event: Option<(u64, u64, LinkImpairment)>,
    rng: ChaCha8Rng,
    pub passed: u64,
    pub dropped: u64,
}

impl Net {
    pub fn new(seed: u64) -> Self {
        Net {
            event: None,
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x006e_6574_776f_726b),
            passed: 0,
            dropped: 0,
        }
    }

    /// From `start_ns` for `duration_s` the link suffers `impairment`.
    pub fn schedule(&mut self, start_ns: u64, duration_s: f64, impairment: LinkImpairment) {
        let end = start_ns.saturating_add((duration_s * 1e9) as u64);
        self.event = Some((start_ns, end, impairment));
    }

    /// Whether a message sent at `now_ns` gets through.
    pub fn passes(&mut self, now_ns: u64) -> bool {
        let through = match self.event {
            Some((start, end, impairment)) if now_ns >= start && now_ns < end => match impairment {
                LinkImpairment::Outage => false,
                LinkImpairment::Loss(share) => !self.rng.random_bool(share.clamp(0.0, 1.0)),
            },
            _ => true,
        };
        if through {
            self.passed += 1;
        } else {
            self.dropped += 1;
        }
        through
    }
}

/// One request waiting for its answer.
#[derive(Debug, Clone)]
pub struct Outstanding<Q> {
    pub query: Q,
    pub attempts: u32,
    pub deadline_ns: u64,
}

/// Requests under way, retried with the same payload (so the same request id)
/// when an attempt's answer does not come in time.
#[derive(Debug)]
pub struct Requests<Q> {
    timeout_ns: u64,
    attempts: u32,
    pending: Vec<Outstanding<Q>>,
}

/// What a due request needs now.
pub enum Due<Q> {
    /// Send it (again).
    Send(Q),
    /// Every attempt went unanswered.
    Failed(Q, String),
}

impl<Q: Clone> Requests<Q> {
    pub fn new(timeout_s: f64, retries: u32) -> Self {
        Requests {
            timeout_ns: (timeout_s * 1e9) as u64,
            attempts: retries + 1,
            pending: Vec::new(),
        }
    }

    /// Starts `query`; the caller sends its first attempt now.
    pub fn start(&mut self, query: Q, now_ns: u64) -> Q {
        self.pending.push(Outstanding {
            query: query.clone(),
            attempts: 1,
            deadline_ns: now_ns + self.timeout_ns,
        });
        query
    }

    /// The answer to the request at `index` arrived; it is done.
    pub fn answered(&mut self, index: usize) -> Q {
        self.pending.remove(index).query
    }

    pub fn position(&self, matches: impl Fn(&Q) -> bool) -> Option<usize> {
        self.pending.iter().position(|o| matches(&o.query))
    }

    /// Requests whose attempt timed out: sent again, or failed after the last.
    pub fn due(&mut self, now_ns: u64) -> Vec<Due<Q>> {
        let mut out = Vec::new();
        let mut i = 0;
        while i < self.pending.len() {
            let o = &mut self.pending[i];
            if now_ns < o.deadline_ns {
                i += 1;
                continue;
            }
            if o.attempts < self.attempts {
                o.attempts += 1;
                o.deadline_ns = now_ns + self.timeout_ns;
                out.push(Due::Send(o.query.clone()));
                i += 1;
            } else {
                let o = self.pending.remove(i);
                let why = format!(
                    "no answer in {} attempt(s) of {} s",
                    o.attempts,
                    self.timeout_ns as f64 * 1e-9
                );
                out.push(Due::Failed(o.query, why));
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_outage_drops_everything_inside_its_window_only() {
        let mut net = Net::new(1);
        net.schedule(1_000, 1e-6, LinkImpairment::Outage);
        assert!(net.passes(999));
        assert!(!net.passes(1_000));
        assert!(!net.passes(1_999));
        assert!(net.passes(2_000));
        assert_eq!((net.passed, net.dropped), (2, 2));
    }

    #[test]
    fn loss_drops_about_its_share() {
        let mut net = Net::new(2);
        net.schedule(0, 10.0, LinkImpairment::Loss(0.1));
        let through = (0..10_000).filter(|_| net.passes(5)).count();
        assert!((8_800..=9_200).contains(&through), "{through}");
    }

    #[test]
    fn a_request_is_retried_then_fails_after_its_last_attempt() {
        let mut r = Requests::new(2.0, 1);
        r.start("q", 0);
        assert!(r.due(1_999_999_999).is_empty());
        assert!(matches!(r.due(2_000_000_000)[..], [Due::Send("q")]));
        assert!(r.due(3_000_000_000).is_empty());
        match &r.due(4_000_000_000)[..] {
            [Due::Failed("q", why)] => assert!(why.contains("2 attempt(s)"), "{why}"),
            other => panic!("{}", other.len()),
        }
        assert!(r.position(|_| true).is_none());
    }
}
