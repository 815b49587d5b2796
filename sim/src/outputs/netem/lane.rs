//! One direction of one flow, sans-IO: a chunk (what one TCP read returned) or a
//! datagram goes in with its arrival time and the link's [`Conditions`]; it comes
//! out at its release time, or is dropped.
//!
//! - Bandwidth: chunks are serialised one after the other at the link rate,
//!   then travel the latency ± a uniform jitter.
//! - TCP keeps its order: a chunk never leaves before the one ahead of it, so
//!   jitter does not reorder the stream, and a lost segment, which arrives one
//!   retransmission timeout late, holds up everything behind it.
//! - UDP may reorder; a lost datagram is gone, and a full queue drops.
//! - A blackhole passes nothing: TCP holds what it has until the blackhole ends
//!   (the reader stops once the queue is full), UDP drops.

use std::collections::BTreeMap;

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::outputs::netem::profile::{BurstLoss, Direction, DirectionProfile, LinkProfile, ms_ns};

/// Linux's minimum retransmission timeout.
pub const MIN_RTO_NS: u64 = 200_000_000;

/// One TCP segment's payload, for the loss draws: a chunk of n bytes is
/// ⌈n / SEGMENT_BYTES⌉ segments, each of which may be lost.
pub const SEGMENT_BYTES: usize = 1460;

/// The largest TCP read.
pub const MAX_CHUNK_BYTES: usize = 16 * 1024;

/// A TCP read carries at most what the link serialises in this long, so a slow
/// link delivers a stream in small pieces rather than in 16 KiB lumps.
const CHUNK_NS: f64 = 10e6;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Tcp,
    Udp,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Blackhole {
    Off,
    /// Scripted: it ends (or may change) at this time, ns.
    Until(u64),
    /// Until the control handle lifts it.
    UntilLifted,
}

/// What the link's script and the control handle impose at one moment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Conditions {
    pub blackhole: Blackhole,
    /// Added to every chunk's latency, ns.
    pub extra_delay_ns: u64,
    /// Lost on top of the profile's loss, 0..1.
    pub extra_loss: f64,
}

impl Conditions {
    pub const CLEAR: Conditions = Conditions {
        blackhole: Blackhole::Off,
        extra_delay_ns: 0,
        extra_loss: 0.0,
    };
}

/// The retransmission timeout a TCP sender on this link settles on, after RFC
/// 6298 (SRTT + 4·RTTVAR) with the spread standing in for RTTVAR, and never
/// below Linux's 200 ms floor.
pub fn retransmission_timeout_ns(rtt_ns: u64, rtt_jitter_ns: u64) -> u64 {
    MIN_RTO_NS.max(rtt_ns + 4 * rtt_jitter_ns)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// UDP: the queue had no room.
    QueueFull,
    /// UDP: the datagram was lost.
    Lost,
    /// UDP: sent into a blackhole.
    Blackhole,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Offer {
    Queued { release_ns: u64 },
    Dropped(DropReason),
}

#[derive(Debug, PartialEq, Eq)]
pub enum Next<T> {
    /// Send it now. `delayed`: loss, a scripted delay or a blackhole made it late.
    Deliver {
        payload: T,
        delayed: bool,
    },
    Dropped(T, DropReason),
    /// Nothing is due before this time (`None`: before the handle lifts a blackhole).
    Wait(Option<u64>),
    /// Nothing is queued.
    Idle,
}

struct Held<T> {
    payload: T,
    len: usize,
    delayed: bool,
}

pub struct Lane<T> {
    transport: Transport,
    profile: DirectionProfile,
    rtt_ns: u64,
    rtt_jitter_ns: u64,
    rng: ChaCha8Rng,
    /// Gilbert–Elliott state: the channel is bad.
    bad: bool,
    /// When the link has serialised everything accepted so far, ns.
    link_free_ns: u64,
    /// Release of the newest TCP chunk: the next one may not leave earlier.
    last_release_ns: u64,
    /// By release time, then by arrival.
    held: BTreeMap<(u64, u64), Held<T>>,
    arrivals: u64,
    bytes: usize,
    high_water: usize,
}

impl<T> Lane<T> {
    pub fn new(
        transport: Transport,
        profile: &LinkProfile,
        direction: Direction,
        seed: u64,
    ) -> Self {
        Lane {
            transport,
            profile: profile.direction(direction).clone(),
            rtt_ns: profile.rtt_ns(),
            rtt_jitter_ns: profile.rtt_jitter_ns(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            bad: false,
            link_free_ns: 0,
            last_release_ns: 0,
            held: BTreeMap::new(),
            arrivals: 0,
            bytes: 0,
            high_water: 0,
        }
    }

    /// Bytes held now.
    pub fn bytes(&self) -> usize {
        self.bytes
    }

    /// The most bytes held at once so far.
    pub fn high_water(&self) -> usize {
        self.high_water
    }

    /// How much a TCP reader may read now: 0 means the queue is full and the
    /// reader must wait, so that the sender's kernel buffers fill and it blocks.
    pub fn room(&self) -> usize {
        let free = (self.profile.queue_bytes as usize).saturating_sub(self.bytes);
        let chunk = match self.profile.bandwidth_mbit_s {
            Some(mbit) => ((mbit * 1e6 / 8.0 * CHUNK_NS * 1e-9) as usize)
                .clamp(SEGMENT_BYTES, MAX_CHUNK_BYTES),
            None => MAX_CHUNK_BYTES,
        };
        free.min(chunk)
    }

    /// The retransmission timeout while `extra_delay_ns` is added each way.
    pub fn rto_ns(&self, extra_delay_ns: u64) -> u64 {
        retransmission_timeout_ns(self.rtt_ns + 2 * extra_delay_ns, self.rtt_jitter_ns)
    }

    /// `len` bytes arrive at `now_ns`. TCP never drops: its reader offers at
    /// most [`Lane::room`].
    pub fn offer(&mut self, now_ns: u64, payload: T, len: usize, c: &Conditions) -> Offer {
        if self.transport == Transport::Udp {
            if self.bytes + len > self.profile.queue_bytes as usize {
                return Offer::Dropped(DropReason::QueueFull);
            }
            if c.blackhole != Blackhole::Off {
                return Offer::Dropped(DropReason::Blackhole);
            }
        }
        let start = now_ns.max(self.link_free_ns);
        self.link_free_ns = start + self.serialisation_ns(len);
        let mut release = self.link_free_ns + self.propagation_ns() + c.extra_delay_ns;
        let mut delayed = c.extra_delay_ns > 0;
        match self.transport {
            Transport::Udp => {
                // Lost on the wire: the bandwidth was spent all the same.
                if self.lost(c.extra_loss) {
                    return Offer::Dropped(DropReason::Lost);
                }
            }
            Transport::Tcp => {
                let mut lost = false;
                for _ in 0..len.div_ceil(SEGMENT_BYTES).max(1) {
                    lost |= self.lost(c.extra_loss);
                }
                if lost {
                    release += self.rto_ns(c.extra_delay_ns);
                    delayed = true;
                }
                release = release.max(self.last_release_ns);
                self.last_release_ns = release;
            }
        }
        self.held.insert(
            (release, self.arrivals),
            Held {
                payload,
                len,
                delayed,
            },
        );
        self.arrivals += 1;
        self.bytes += len;
        self.high_water = self.high_water.max(self.bytes);
        Offer::Queued {
            release_ns: release,
        }
    }

    /// What to do at `now_ns` with the chunk due first.
    pub fn next(&mut self, now_ns: u64, c: &Conditions) -> Next<T> {
        let Some(mut first) = self.held.first_entry() else {
            return Next::Idle;
        };
        let release = first.key().0;
        if release > now_ns {
            return Next::Wait(Some(release));
        }
        match (c.blackhole, self.transport) {
            (Blackhole::Off, _) => {
                let h = first.remove();
                self.bytes -= h.len;
                Next::Deliver {
                    payload: h.payload,
                    delayed: h.delayed,
                }
            }
            (_, Transport::Udp) => {
                let h = first.remove();
                self.bytes -= h.len;
                Next::Dropped(h.payload, DropReason::Blackhole)
            }
            (Blackhole::Until(end), Transport::Tcp) => {
                first.get_mut().delayed = true;
                Next::Wait(Some(end))
            }
            (Blackhole::UntilLifted, Transport::Tcp) => {
                first.get_mut().delayed = true;
                Next::Wait(None)
            }
        }
    }

    /// Forgets everything held (the flow was reset); returns how many chunks.
    pub fn discard(&mut self) -> usize {
        let n = self.held.len();
        self.held.clear();
        self.bytes = 0;
        n
    }

    fn serialisation_ns(&self, len: usize) -> u64 {
        self.profile
            .bandwidth_mbit_s
            .map_or(0, |mbit| (len as f64 * 8.0 * 1e3 / mbit).round() as u64)
    }

    fn propagation_ns(&mut self) -> u64 {
        let latency = ms_ns(self.profile.latency_ms);
        let jitter = ms_ns(self.profile.jitter_ms) as i64;
        if jitter == 0 {
            return latency;
        }
        latency.saturating_add_signed(self.rng.random_range(-jitter..=jitter))
    }

    /// One segment or datagram through the channel.
    fn lost(&mut self, extra_loss: f64) -> bool {
        let loss = match self.profile.burst {
            None => self.profile.loss,
            Some(BurstLoss {
                enter_bad,
                leave_bad,
                loss_bad,
            }) => {
                let flip = if self.bad { leave_bad } else { enter_bad };
                if self.rng.random::<f64>() < flip {
                    self.bad = !self.bad;
                }
                if self.bad {
                    loss_bad
                } else {
                    self.profile.loss
                }
            }
        };
        let lost = self.rng.random::<f64>() < loss;
        // Drawn every time so the script's loss does not shift the profile's draws.
        let extra = self.rng.random::<f64>() < extra_loss;
        lost || extra
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;
    const S: u64 = 1_000 * MS;

    fn profile(way: DirectionProfile) -> LinkProfile {
        LinkProfile {
            to_upstream: way.clone(),
            to_client: way,
            ..LinkProfile::ideal()
        }
    }

    fn way() -> DirectionProfile {
        LinkProfile::ideal().to_upstream
    }

    fn lane(transport: Transport, way: DirectionProfile, seed: u64) -> Lane<u64> {
        Lane::new(transport, &profile(way), Direction::ToUpstream, seed)
    }

    /// Every chunk's (arrival, release), delivering as soon as due.
    fn run(
        lane: &mut Lane<u64>,
        arrivals: impl Iterator<Item = u64>,
        len: usize,
    ) -> Vec<(u64, u64)> {
        let mut out = Vec::new();
        let mut arrivals = arrivals.peekable();
        let mut now = 0;
        loop {
            while arrivals.peek().is_some_and(|&t| t <= now) {
                let t = arrivals.next().unwrap_or(now);
                lane.offer(t, t, len, &Conditions::CLEAR);
            }
            match lane.next(now, &Conditions::CLEAR) {
                Next::Deliver { payload, .. } => out.push((payload, now)),
                Next::Wait(Some(t)) => now = arrivals.peek().map_or(t, |&a| a.min(t)),
                Next::Idle => match arrivals.peek() {
                    Some(&a) => now = a,
                    None => return out,
                },
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn lane_latency_and_jitter_stay_in_their_band_and_tcp_keeps_its_order() {
        let lte = DirectionProfile {
            latency_ms: 40.0,
            jitter_ms: 15.0,
            ..way()
        };
        let n = 20_000;
        // 5 ms apart: much less than the jitter's spread, so UDP reorders.
        let arrivals = || (0..n).map(|k| k * 5 * MS);
        let udp = run(&mut lane(Transport::Udp, lte.clone(), 3), arrivals(), 100);
        let delays: Vec<u64> = udp.iter().map(|(a, r)| r - a).collect();
        assert!(delays.iter().all(|d| (25 * MS..=55 * MS).contains(d)));
        let mean = delays.iter().sum::<u64>() as f64 / n as f64 / MS as f64;
        assert!((mean - 40.0).abs() < 0.3, "mean one-way delay {mean} ms");
        let spread = delays.iter().filter(|&&d| d < 32 * MS).count() as f64 / n as f64;
        assert!((spread - 7.0 / 30.0).abs() < 0.02, "{spread} below 32 ms");
        let reordered = udp.windows(2).filter(|w| w[1].0 < w[0].0).count();
        assert!(
            reordered > n as usize / 10,
            "UDP reordered only {reordered}"
        );

        let tcp = run(&mut lane(Transport::Tcp, lte, 3), arrivals(), 100);
        assert!(tcp.windows(2).all(|w| w[0].0 < w[1].0), "TCP reordered");
        assert!(
            tcp.iter()
                .all(|(a, r)| (25 * MS..=55 * MS).contains(&(r - a)))
        );
    }

    #[test]
    fn lane_bandwidth_spaces_chunks_at_the_link_rate() {
        let slow = DirectionProfile {
            latency_ms: 50.0,
            bandwidth_mbit_s: Some(1.0),
            queue_bytes: 1 << 20,
            ..way()
        };
        // 100 chunks of 1250 bytes at once: 10 ms each on the wire at 1 Mbit/s.
        let out = run(
            &mut lane(Transport::Tcp, slow, 1),
            std::iter::repeat_n(0, 100),
            1250,
        );
        let releases: Vec<u64> = out.iter().map(|&(_, r)| r).collect();
        assert_eq!(releases[0], 60 * MS);
        assert_eq!(releases[99], 1050 * MS);
        assert!(releases.windows(2).all(|w| w[1] - w[0] == 10 * MS));
    }

    #[test]
    fn lane_queue_bounds_what_it_holds_udp_drops_and_tcp_has_no_room() {
        let tight = DirectionProfile {
            bandwidth_mbit_s: Some(1.0),
            queue_bytes: 10_000,
            ..way()
        };
        let mut udp = lane(Transport::Udp, tight.clone(), 1);
        let offers: Vec<Offer> = (0..12)
            .map(|k| udp.offer(0, k, 1000, &Conditions::CLEAR))
            .collect();
        assert!(
            offers[..10]
                .iter()
                .all(|o| matches!(o, Offer::Queued { .. }))
        );
        assert_eq!(offers[10], Offer::Dropped(DropReason::QueueFull));
        assert_eq!((udp.bytes(), udp.high_water()), (10_000, 10_000));
        // One datagram leaves after its 8 ms on the wire: room for one more.
        assert!(matches!(
            udp.next(8 * MS, &Conditions::CLEAR),
            Next::Deliver { payload: 0, .. }
        ));
        assert!(matches!(
            udp.offer(8 * MS, 12, 1000, &Conditions::CLEAR),
            Offer::Queued { .. }
        ));

        let mut tcp = lane(Transport::Tcp, tight, 1);
        assert_eq!(
            tcp.room(),
            1460,
            "a 1 Mbit/s link reads a segment at a time"
        );
        while tcp.room() > 0 {
            let n = tcp.room();
            tcp.offer(0, 0, n, &Conditions::CLEAR);
        }
        assert_eq!(tcp.bytes(), 10_000);
    }

    #[test]
    fn lane_udp_loss_drops_that_fraction_of_datagrams() {
        let lossy = DirectionProfile {
            loss: 0.05,
            ..way()
        };
        let mut udp = lane(Transport::Udp, lossy, 11);
        let n = 40_000;
        let mut lost = 0;
        for k in 0..n {
            match udp.offer(k * MS, k, 100, &Conditions::CLEAR) {
                Offer::Dropped(DropReason::Lost) => lost += 1,
                Offer::Queued { .. } => {
                    udp.next(k * MS, &Conditions::CLEAR);
                }
                other => panic!("{other:?}"),
            }
        }
        let fraction = lost as f64 / n as f64;
        // 4.5 standard deviations of a binomial of 40 000 draws.
        assert!((fraction - 0.05).abs() < 0.005, "{fraction}");
        // The script's loss comes on top of the profile's.
        let mut both = lane(
            Transport::Udp,
            DirectionProfile {
                loss: 0.05,
                ..way()
            },
            11,
        );
        let extra = Conditions {
            extra_loss: 0.2,
            ..Conditions::CLEAR
        };
        let lost = (0..n)
            .filter(|&k| matches!(both.offer(k * MS, k, 1, &extra), Offer::Dropped(_)))
            .count();
        let fraction = lost as f64 / n as f64;
        assert!((fraction - (1.0 - 0.95 * 0.8)).abs() < 0.01, "{fraction}");
    }

    #[test]
    fn lane_tcp_loss_makes_a_segment_one_rto_late_and_the_stream_waits_for_it() {
        let lossy = DirectionProfile {
            latency_ms: 20.0,
            loss: 0.1,
            ..way()
        };
        let p = profile(lossy.clone());
        assert_eq!(
            Lane::<u64>::new(Transport::Tcp, &p, Direction::ToClient, 0).rto_ns(0),
            MIN_RTO_NS
        );
        let mut tcp = lane(Transport::Tcp, lossy, 5);
        let n = 20_000u64;
        let mut late = 0;
        for k in 0..n {
            // A second apart, so the order rule never adds to a chunk's wait.
            let t = k * S;
            let Offer::Queued { release_ns } = tcp.offer(t, k, 1000, &Conditions::CLEAR) else {
                panic!("TCP dropped");
            };
            assert!(
                release_ns == t + 20 * MS || release_ns == t + 220 * MS,
                "{release_ns} for {t}"
            );
            late += u64::from(release_ns > t + 20 * MS);
            tcp.next(release_ns, &Conditions::CLEAR);
        }
        let fraction = late as f64 / n as f64;
        assert!((fraction - 0.1).abs() < 0.01, "{fraction}");
        // A 14-segment chunk is late if any of its segments is lost.
        let mut big = lane(Transport::Tcp, DirectionProfile { loss: 0.1, ..way() }, 5);
        let late = (0..n)
            .filter(|&k| {
                let t = k * S;
                let r = big.offer(t, k, 14 * SEGMENT_BYTES, &Conditions::CLEAR);
                big.discard();
                r != Offer::Queued { release_ns: t }
            })
            .count();
        let expected = 1.0 - 0.9f64.powi(14);
        assert!((late as f64 / n as f64 - expected).abs() < 0.015, "{late}");

        // Head-of-line blocking: whatever follows a lost segment waits for it.
        let mut hol = lane(Transport::Tcp, DirectionProfile { loss: 0.5, ..way() }, 2);
        let mut released = Vec::new();
        for k in 0..200 {
            if let Offer::Queued { release_ns } = hol.offer(k * MS, k, 10, &Conditions::CLEAR) {
                released.push((k * MS, release_ns));
            }
        }
        let first_late = released.iter().position(|&(a, r)| r > a).unwrap_or(0);
        let (_, held_until) = released[first_late];
        assert_eq!(held_until, first_late as u64 * MS + MIN_RTO_NS);
        assert!(released[first_late..].iter().all(|&(_, r)| r >= held_until));
        assert!(released.windows(2).all(|w| w[0].1 <= w[1].1));
    }

    #[test]
    fn lane_rto_is_200_ms_or_the_rtt_and_four_jitters() {
        let rto = |up: DirectionProfile, down: DirectionProfile| {
            let p = LinkProfile {
                to_upstream: up,
                to_client: down,
                ..LinkProfile::ideal()
            };
            Lane::<()>::new(Transport::Tcp, &p, Direction::ToUpstream, 0).rto_ns(0)
        };
        let lat = |latency_ms, jitter_ms| DirectionProfile {
            latency_ms,
            jitter_ms,
            ..way()
        };
        assert_eq!(rto(lat(0.2, 0.05), lat(0.2, 0.05)), 200 * MS);
        assert_eq!(rto(lat(300.0, 5.0), lat(300.0, 5.0)), 640 * MS);
        assert_eq!(rto(lat(100.0, 20.0), lat(50.0, 0.0)), 230 * MS);
        // A scripted delay lengthens the round trip both ways.
        let p = profile(lat(100.0, 0.0));
        let l = Lane::<()>::new(Transport::Tcp, &p, Direction::ToUpstream, 0);
        assert_eq!(l.rto_ns(150 * MS), 500 * MS);
    }

    #[test]
    fn lane_gilbert_elliott_loss_comes_in_bursts_of_the_mean_length() {
        let bursty = DirectionProfile {
            loss: 0.0,
            burst: Some(BurstLoss {
                enter_bad: 0.01,
                leave_bad: 0.25,
                loss_bad: 1.0,
            }),
            ..way()
        };
        let mut udp = lane(Transport::Udp, bursty, 9);
        let n = 400_000;
        let lost: Vec<bool> = (0..n)
            .map(|k| {
                let dropped = matches!(udp.offer(k, k, 1, &Conditions::CLEAR), Offer::Dropped(_));
                udp.discard();
                dropped
            })
            .collect();
        let fraction = lost.iter().filter(|&&l| l).count() as f64 / n as f64;
        let stationary = 0.01 / (0.01 + 0.25);
        assert!(
            (fraction / stationary - 1.0).abs() < 0.1,
            "{fraction} vs {stationary}"
        );
        let bursts = lost.windows(2).filter(|w| !w[0] && w[1]).count();
        let mean_burst = lost.iter().filter(|&&l| l).count() as f64 / bursts as f64;
        assert!((mean_burst - 4.0).abs() < 0.3, "mean burst {mean_burst}");
    }

    #[test]
    fn lane_blackhole_holds_tcp_until_it_ends_and_drops_udp() {
        let hole = Conditions {
            blackhole: Blackhole::Until(2 * S),
            ..Conditions::CLEAR
        };
        let mut tcp = lane(Transport::Tcp, way(), 1);
        tcp.offer(S, 7, 10, &hole);
        assert_eq!(tcp.next(S, &hole), Next::Wait(Some(2 * S)));
        assert_eq!(
            tcp.next(2 * S, &Conditions::CLEAR),
            Next::Deliver {
                payload: 7,
                delayed: true
            }
        );
        let lifted = Conditions {
            blackhole: Blackhole::UntilLifted,
            ..Conditions::CLEAR
        };
        tcp.offer(3 * S, 8, 10, &Conditions::CLEAR);
        assert_eq!(tcp.next(3 * S, &lifted), Next::Wait(None));
        assert_eq!(
            tcp.next(9 * S, &Conditions::CLEAR),
            Next::Deliver {
                payload: 8,
                delayed: true
            }
        );

        let mut udp = lane(
            Transport::Udp,
            DirectionProfile {
                latency_ms: 10.0,
                ..way()
            },
            1,
        );
        assert_eq!(
            udp.offer(S, 1, 10, &hole),
            Offer::Dropped(DropReason::Blackhole)
        );
        // In flight when the blackhole starts: dropped when it would arrive.
        udp.offer(S - 5 * MS, 2, 10, &Conditions::CLEAR);
        assert_eq!(
            udp.next(S + 5 * MS, &hole),
            Next::Dropped(2, DropReason::Blackhole)
        );
        assert_eq!((udp.bytes(), udp.next(S, &hole)), (0, Next::Idle));
    }
}
