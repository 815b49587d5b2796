//! The link's state over time, sans-IO: scripted events (a scenario's link
//! events, on the emulator's clock), the profile's random fades, and what the
//! control handle set. Every question takes the time it is asked at.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::outputs::netem::lane::{Blackhole, Conditions};
use crate::outputs::netem::profile::{Fades, LinkProfile, s_ns};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Scripted {
    /// Nothing passes either way; the sockets stay open.
    Blackhole,
    /// This fraction (0..1) is lost on top of the profile's loss.
    Loss(f64),
    /// This much is added to every chunk's latency, ns.
    Delay(u64),
    /// Every connection is closed at the start; new ones are refused until the end.
    Reset,
}

/// An event in force from `start_ns` (inclusive) to `end_ns` (exclusive).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ScriptedEvent {
    pub start_ns: u64,
    pub end_ns: u64,
    pub kind: Scripted,
}

impl ScriptedEvent {
    fn active(&self, t_ns: u64) -> bool {
        (self.start_ns..self.end_ns).contains(&t_ns)
    }
}

/// Fades drawn so far, each after the last, from a seeded generator.
struct FadeDraws {
    spec: Fades,
    rng: ChaCha8Rng,
    /// (start, end), ns, in order and apart.
    drawn: Vec<(u64, u64)>,
}

impl FadeDraws {
    /// Draws until a fade starts after `t_ns`, so every fade up to it is known.
    fn cover(&mut self, t_ns: u64) {
        while self.drawn.last().is_none_or(|&(start, _)| start <= t_ns) {
            let after = self.drawn.last().map_or(0, |&(_, end)| end);
            let gap = -self.spec.mean_interval_s * (1.0 - self.rng.random::<f64>()).ln();
            let length = self.rng.random_range(self.spec.min_s..=self.spec.max_s);
            let start = after + s_ns(gap).max(1);
            self.drawn.push((start, start + s_ns(length)));
        }
    }

    fn at(&mut self, t_ns: u64) -> Option<u64> {
        self.cover(t_ns);
        let i = self.drawn.partition_point(|&(start, _)| start <= t_ns);
        let (_, end) = *self.drawn.get(i.checked_sub(1)?)?;
        (t_ns < end).then_some(end)
    }
}

pub struct LinkState {
    events: Vec<ScriptedEvent>,
    fades: Option<FadeDraws>,
    /// The handle's blackhole (or the profile's from the start).
    blackhole: bool,
    /// The handle's cut: new connections are refused.
    cut: bool,
}

impl LinkState {
    pub fn new(profile: &LinkProfile, events: Vec<ScriptedEvent>, seed: u64) -> Self {
        LinkState {
            events,
            fades: profile.fades.map(|spec| FadeDraws {
                spec,
                rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6661_6465),
                drawn: Vec::new(),
            }),
            blackhole: profile.start_in_blackhole,
            cut: false,
        }
    }

    pub fn set_blackhole(&mut self, on: bool) {
        self.blackhole = on;
    }

    pub fn set_cut(&mut self, on: bool) {
        self.cut = on;
    }

    pub fn is_cut(&self) -> bool {
        self.cut
    }

    pub fn conditions(&mut self, t_ns: u64) -> Conditions {
        let mut c = Conditions::CLEAR;
        let mut blackhole_end: Option<u64> = None;
        for e in self.events.iter().filter(|e| e.active(t_ns)) {
            match e.kind {
                Scripted::Blackhole => {
                    blackhole_end = Some(blackhole_end.map_or(e.end_ns, |b| b.min(e.end_ns)));
                }
                Scripted::Loss(p) => c.extra_loss = 1.0 - (1.0 - c.extra_loss) * (1.0 - p),
                Scripted::Delay(d) => c.extra_delay_ns += d,
                Scripted::Reset => {}
            }
        }
        if let Some(end) = self.fades.as_mut().and_then(|f| f.at(t_ns)) {
            blackhole_end = Some(blackhole_end.map_or(end, |b| b.min(end)));
        }
        c.blackhole = match (self.blackhole, blackhole_end) {
            (true, _) => Blackhole::UntilLifted,
            (false, Some(end)) => Blackhole::Until(end),
            (false, None) => Blackhole::Off,
        };
        c
    }

    /// New connections are refused: the handle cut the link, or a scripted
    /// reset's window is open.
    pub fn refusing(&self, t_ns: u64) -> bool {
        self.cut
            || self
                .events
                .iter()
                .any(|e| e.kind == Scripted::Reset && e.active(t_ns))
    }

    /// How many scripted resets have started by `t_ns`.
    pub fn resets_started(&self, t_ns: u64) -> usize {
        self.events
            .iter()
            .filter(|e| e.kind == Scripted::Reset && e.start_ns <= t_ns)
            .count()
    }

    /// The next scripted reset after `t_ns`, for whoever carries it out to wait for.
    pub fn next_reset_after(&self, t_ns: u64) -> Option<u64> {
        self.events
            .iter()
            .filter(|e| e.kind == Scripted::Reset && e.start_ns > t_ns)
            .map(|e| e.start_ns)
            .min()
    }

    /// The fades up to `t_ns` (and the first after it), (start, end) in ns.
    pub fn fades_until(&mut self, t_ns: u64) -> &[(u64, u64)] {
        match &mut self.fades {
            Some(f) => {
                f.cover(t_ns);
                &f.drawn
            }
            None => &[],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const S: u64 = 1_000_000_000;

    fn event(start_ns: u64, end_ns: u64, kind: Scripted) -> ScriptedEvent {
        ScriptedEvent {
            start_ns,
            end_ns,
            kind,
        }
    }

    #[test]
    fn netem_script_combines_scripted_events_and_the_handle() {
        let events = vec![
            event(S, 3 * S, Scripted::Blackhole),
            event(2 * S, 5 * S, Scripted::Blackhole),
            event(0, 10 * S, Scripted::Delay(5_000_000)),
            event(4 * S, 6 * S, Scripted::Delay(1_000_000)),
            event(0, 10 * S, Scripted::Loss(0.5)),
            event(4 * S, 10 * S, Scripted::Loss(0.5)),
            event(7 * S, 8 * S, Scripted::Reset),
        ];
        let mut s = LinkState::new(&LinkProfile::ideal(), events, 1);
        assert_eq!(s.conditions(S / 2).blackhole, Blackhole::Off);
        assert_eq!(s.conditions(S).blackhole, Blackhole::Until(3 * S));
        assert_eq!(s.conditions(3 * S).blackhole, Blackhole::Until(5 * S));
        let c = s.conditions(4 * S);
        assert_eq!((c.extra_delay_ns, c.extra_loss), (6_000_000, 0.75));
        assert_eq!(s.conditions(5 * S).blackhole, Blackhole::Off);
        s.set_blackhole(true);
        assert_eq!(s.conditions(9 * S).blackhole, Blackhole::UntilLifted);
        s.set_blackhole(false);
        assert_eq!(s.conditions(9 * S).blackhole, Blackhole::Off);

        assert_eq!(s.resets_started(7 * S - 1), 0);
        assert_eq!(s.next_reset_after(0), Some(7 * S));
        assert_eq!(
            (s.resets_started(7 * S), s.next_reset_after(7 * S)),
            (1, None)
        );
        assert!(!s.refusing(6 * S) && s.refusing(7 * S) && !s.refusing(8 * S));
        s.set_cut(true);
        assert!(s.refusing(9 * S) && s.is_cut());
    }

    #[test]
    fn netem_script_fades_last_their_range_at_random_times_and_repeat_by_seed() {
        let profile = LinkProfile {
            fades: Some(Fades {
                mean_interval_s: 20.0,
                min_s: 1.0,
                max_s: 3.0,
            }),
            ..LinkProfile::ideal()
        };
        let hours = 100 * 3600 * S;
        let mut s = LinkState::new(&profile, Vec::new(), 4);
        let fades = s.fades_until(hours).to_vec();
        assert!(fades.iter().all(|&(a, b)| (S..=3 * S).contains(&(b - a))));
        let n = fades.len() as f64;
        let mean_length = fades.iter().map(|&(a, b)| (b - a) as f64).sum::<f64>() / n / S as f64;
        assert!(
            (mean_length - 2.0).abs() < 0.05,
            "mean fade {mean_length} s"
        );
        let gaps: Vec<f64> = fades
            .windows(2)
            .map(|w| (w[1].0 - w[0].1) as f64 / S as f64)
            .collect();
        let mean_gap = gaps.iter().sum::<f64>() / gaps.len() as f64;
        assert!((mean_gap - 20.0).abs() < 1.0, "mean gap {mean_gap} s");
        // Memoryless: a tenth of the gaps are shorter than 20 s × ln(10/9).
        let short = gaps
            .iter()
            .filter(|&&g| g < 20.0 * (10.0f64 / 9.0).ln())
            .count();
        assert!(
            (short as f64 / gaps.len() as f64 - 0.1).abs() < 0.02,
            "{short}"
        );

        let (a, b) = fades[3];
        assert_eq!(s.conditions(a).blackhole, Blackhole::Until(b));
        assert_eq!(s.conditions(b).blackhole, Blackhole::Off);
        assert_eq!(s.conditions(a - 1).blackhole, Blackhole::Off);
        // Asked in any order, and by a second state with the same seed, the same fades.
        let mut again = LinkState::new(&profile, Vec::new(), 4);
        assert_eq!(again.conditions(b - 1).blackhole, Blackhole::Until(b));
        assert_eq!(again.fades_until(hours), &fades[..]);
        let mut other = LinkState::new(&profile, Vec::new(), 5);
        assert_ne!(other.fades_until(hours)[0], fades[0]);
    }

    #[test]
    fn netem_script_partition_is_a_blackhole_until_lifted() {
        let partition = LinkProfile {
            start_in_blackhole: true,
            ..LinkProfile::ideal()
        };
        let mut s = LinkState::new(&partition, Vec::new(), 0);
        assert_eq!(s.conditions(0).blackhole, Blackhole::UntilLifted);
        assert_eq!(s.conditions(1000 * S).blackhole, Blackhole::UntilLifted);
        s.set_blackhole(false);
        assert_eq!(s.conditions(1000 * S).blackhole, Blackhole::Off);
    }
}
