//! The sim's link relay (`sim --link-relay`): the link emulator between the
//! station and the edge, on robot time, playing the scenario's link events on
//! top of a link profile.
//!
//! What each event does:
//! - `outage`: a silent blackhole. Nothing passes either way until it ends;
//!   over TCP what was sent meanwhile arrives after it, as TCP retransmits once
//!   the link is back (a long outage outlives the Zenoh lease and the peers drop
//!   the session themselves), over UDP it is lost;
//! - `loss` (fraction `value`): lost on top of the profile's loss; a lost TCP
//!   segment arrives one retransmission timeout late, and the stream behind it
//!   waits (head-of-line blocking);
//! - `delay` (`value` ms): added to every chunk's latency;
//! - `reset`: every connection is closed at `start`, new ones are refused
//!   until `end`.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};

use common::clock::Clock;

use crate::outputs::netem::clock::LinkClock;
use crate::outputs::netem::emulator::{Forward, LinkEmulator, LinkSetup};
use crate::outputs::netem::profile::LinkProfile;
use crate::outputs::netem::script::{Scripted, ScriptedEvent};
use crate::scene::scenario::{LinkEvent, LinkEventKind};

#[derive(Debug, Default)]
struct RobotTime(AtomicU64);

impl Clock for RobotTime {
    fn now_ns(&self) -> u64 {
        // SeqCst pairs with the emulator registering a due time before it reads the clock.
        self.0.load(Ordering::SeqCst)
    }
}

/// Robot time as the simulation last stepped it, for the relay's threads; they
/// wake when it reaches what they wait for.
#[derive(Clone)]
pub struct RobotClock {
    time: Arc<RobotTime>,
    link: Arc<LinkClock>,
}

impl Default for RobotClock {
    fn default() -> Self {
        let time = Arc::new(RobotTime::default());
        let link = LinkClock::stepped(Arc::clone(&time) as Arc<dyn Clock>);
        RobotClock { time, link }
    }
}

impl fmt::Debug for RobotClock {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_tuple("RobotClock").field(&self.now_ns()).finish()
    }
}

impl RobotClock {
    pub fn set(&self, t_ns: u64) {
        self.time.0.store(t_ns, Ordering::SeqCst);
        self.link.moved();
    }

    pub fn now_ns(&self) -> u64 {
        self.time.now_ns()
    }

    pub fn link_clock(&self) -> Arc<LinkClock> {
        Arc::clone(&self.link)
    }
}

fn seconds_ns(s: f64) -> u64 {
    // Saturates: an event may last until f64::MAX.
    (s * 1e9).round() as u64
}

/// The scenario's link events as the emulator's script.
pub fn scripted_events(events: &[LinkEvent]) -> Vec<ScriptedEvent> {
    events
        .iter()
        .map(|e| ScriptedEvent {
            start_ns: seconds_ns(e.start),
            end_ns: seconds_ns(e.end),
            kind: match e.kind {
                LinkEventKind::Outage => Scripted::Blackhole,
                LinkEventKind::Loss => Scripted::Loss(e.value),
                LinkEventKind::Delay => Scripted::Delay(seconds_ns(e.value * 1e-3)),
                LinkEventKind::Reset => Scripted::Reset,
            },
        })
        .collect()
}

/// Starts the relay: `forward` through `profile`, with the scenario's events, on robot time.
pub fn start(
    forward: Forward,
    profile: LinkProfile,
    events: &[LinkEvent],
    seed: u64,
    clock: &RobotClock,
) -> anyhow::Result<LinkEmulator> {
    let setup = LinkSetup {
        forward,
        profile,
        events: scripted_events(events),
        seed,
    };
    LinkEmulator::start(setup, clock.link_clock())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outputs::netem::lane::{Lane, MIN_RTO_NS, Next, Offer, Transport};
    use crate::outputs::netem::profile::Direction;
    use crate::outputs::netem::script::LinkState;
    use std::io::{ErrorKind, Read, Write};
    use std::net::{SocketAddr, TcpListener, TcpStream};
    use std::time::{Duration, Instant};

    const S: u64 = 1_000_000_000;

    fn event(kind: LinkEventKind, start: f64, end: f64, value: f64) -> LinkEvent {
        LinkEvent {
            start,
            end,
            kind,
            value,
        }
    }

    /// The scenario's events through the emulator's sans-IO parts, over TCP.
    struct Played {
        state: LinkState,
        lane: Lane<u64>,
    }

    impl Played {
        fn new(events: &[LinkEvent], seed: u64) -> Self {
            let profile = LinkProfile::ideal();
            Played {
                state: LinkState::new(&profile, scripted_events(events), seed),
                lane: Lane::new(Transport::Tcp, &profile, Direction::ToClient, seed),
            }
        }

        fn release(&mut self, t: u64) -> u64 {
            let c = self.state.conditions(t);
            match self.lane.offer(t, t, 1, &c) {
                Offer::Queued { release_ns } => release_ns,
                Offer::Dropped(why) => panic!("TCP dropped: {why:?}"),
            }
        }

        /// When the chunk offered first is delivered, stepping through what it waits for.
        fn delivered(&mut self, from: u64) -> u64 {
            let mut now = from;
            loop {
                let c = self.state.conditions(now);
                match self.lane.next(now, &c) {
                    Next::Deliver { .. } => return now,
                    Next::Wait(Some(t)) => now = t,
                    other => panic!("{other:?} at {now}"),
                }
            }
        }
    }

    #[test]
    fn relay_outage_holds_what_is_sent_until_it_ends() {
        let mut p = Played::new(&[event(LinkEventKind::Outage, 1.0, 2.0, 0.0)], 1);
        p.release(S / 2);
        assert_eq!(p.delivered(S / 2), S / 2);
        p.release(S + 1);
        assert_eq!(p.delivered(S + 1), 2 * S);
        p.release(2 * S - 1);
        assert_eq!(p.delivered(2 * S - 1), 2 * S);
        p.release(2 * S + 5);
        assert_eq!(p.delivered(2 * S + 5), 2 * S + 5);
    }

    #[test]
    fn relay_delay_shifts_every_chunk_and_keeps_the_order() {
        let mut p = Played::new(&[event(LinkEventKind::Delay, 0.0, 10.0, 150.0)], 1);
        assert_eq!(p.release(S), S + 150_000_000);
        assert_eq!(p.release(S + 1), S + 150_000_001);
        // A delay that ends does not let later chunks overtake earlier ones.
        let mut p = Played::new(&[event(LinkEventKind::Delay, 0.0, 1.0, 500.0)], 1);
        let held = p.release(S - 1);
        assert_eq!(p.release(S), held);
    }

    #[test]
    fn relay_loss_makes_that_fraction_of_chunks_a_retransmission_late() {
        let mut p = Played::new(&[event(LinkEventKind::Loss, 0.0, 1e5, 0.3)], 7);
        let n = 10_000u64;
        let mut late = 0;
        for k in 0..n {
            // A second apart, so the order rule never adds to a chunk's wait.
            let t = k * S;
            let r = p.release(t);
            assert!(r == t || r == t + MIN_RTO_NS, "{r} for {t}");
            late += u64::from(r > t);
        }
        let fraction = late as f64 / n as f64;
        assert!((fraction - 0.3).abs() < 0.03, "{fraction}");
        let mut none = Played::new(&[event(LinkEventKind::Loss, 0.0, 100.0, 0.0)], 7);
        assert!((0..1000).all(|k| none.release(k * S / 10) == k * S / 10));
    }

    #[test]
    fn relay_events_become_the_emulators_script() {
        let script = scripted_events(&[
            event(LinkEventKind::Outage, 25.0, 27.0, 0.0),
            event(LinkEventKind::Delay, 1.0, 2.0, 150.0),
            event(LinkEventKind::Loss, 1.0, f64::MAX, 0.1),
            event(LinkEventKind::Reset, 3.0, 3.0, 0.0),
        ]);
        let kinds: Vec<Scripted> = script.iter().map(|e| e.kind).collect();
        assert_eq!(
            kinds,
            [
                Scripted::Blackhole,
                Scripted::Delay(150_000_000),
                Scripted::Loss(0.1),
                Scripted::Reset
            ]
        );
        assert_eq!((script[0].start_ns, script[0].end_ns), (25 * S, 27 * S));
        assert_eq!(script[2].end_ns, u64::MAX);
    }

    /// An echo server on loopback, for the relay to forward to.
    fn echo() -> SocketAddr {
        let listener = TcpListener::bind("127.0.0.1:0").unwrap();
        let addr = listener.local_addr().unwrap();
        std::thread::spawn(move || {
            for mut s in listener.incoming().flatten() {
                std::thread::spawn(move || {
                    let mut buf = [0u8; 1024];
                    while let Ok(n @ 1..) = s.read(&mut buf) {
                        if s.write_all(&buf[..n]).is_err() {
                            break;
                        }
                    }
                });
            }
        });
        addr
    }

    fn read_some(s: &mut TcpStream, wait: Duration) -> Vec<u8> {
        s.set_read_timeout(Some(wait)).unwrap();
        let mut buf = [0u8; 64];
        match s.read(&mut buf) {
            Ok(n) => buf[..n].to_vec(),
            Err(_) => Vec::new(),
        }
    }

    fn relay(events: &[LinkEvent], clock: &RobotClock) -> LinkEmulator {
        let forward = Forward::tcp("127.0.0.1:0".parse().unwrap(), echo());
        start(forward, LinkProfile::ideal(), events, 3, clock).unwrap()
    }

    #[test]
    fn relay_bytes_cross_and_wait_out_an_outage_on_robot_time() {
        let clock = RobotClock::default();
        let relay = relay(&[event(LinkEventKind::Outage, 1.0, 2.0, 0.0)], &clock);
        let mut s = TcpStream::connect(relay.local_addr()).unwrap();
        clock.set(S / 2);
        s.write_all(b"up").unwrap();
        assert_eq!(read_some(&mut s, Duration::from_secs(5)), b"up");
        clock.set(3 * S / 2);
        s.write_all(b"cut").unwrap();
        assert_eq!(
            read_some(&mut s, Duration::from_millis(300)),
            b"",
            "nothing crosses during the outage"
        );
        clock.set(2 * S);
        assert_eq!(read_some(&mut s, Duration::from_secs(5)), b"cut");
        // The relay counts a chunk after writing it: the echo may arrive first.
        let deadline = Instant::now() + Duration::from_secs(5);
        let counted = loop {
            let c = relay.control().counters();
            let counted = (
                c.connections,
                c.to_upstream.bytes,
                c.to_client.bytes,
                c.to_upstream.delayed,
            );
            if counted == (1, 5, 5, 1) || Instant::now() > deadline {
                break counted;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(counted, (1, 5, 5, 1));
    }

    #[test]
    fn relay_reset_event_closes_at_its_start_and_refuses_until_its_end() {
        let clock = RobotClock::default();
        let relay = relay(&[event(LinkEventKind::Reset, 1.0, 2.0, 0.0)], &clock);
        let closed = |s: &mut TcpStream| {
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            match s.read(&mut [0u8; 1]) {
                Ok(n) => n == 0,
                Err(e) => !matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut),
            }
        };
        let mut s = TcpStream::connect(relay.local_addr()).unwrap();
        clock.set(S / 2);
        s.write_all(b"up").unwrap();
        assert_eq!(read_some(&mut s, Duration::from_secs(5)), b"up");
        clock.set(S);
        assert!(closed(&mut s), "closed at the reset's start");
        clock.set(3 * S / 2);
        let mut refused = TcpStream::connect(relay.local_addr()).unwrap();
        assert!(closed(&mut refused), "refused within the reset's window");
        clock.set(2 * S);
        let mut again = TcpStream::connect(relay.local_addr()).unwrap();
        again.write_all(b"back").unwrap();
        assert_eq!(read_some(&mut again, Duration::from_secs(5)), b"back");
        let c = relay.control().counters();
        assert_eq!((c.connections, c.refused, c.resets), (2, 1, 1));
    }
}
