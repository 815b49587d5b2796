//! The network between the robot site and the operator, as the scenario scripts
//! it: a TCP relay that the station's Zenoh session goes through, applying the
//! scenario's link events at robot time.
//!
//! A byte stream cannot lose bytes, so each event is what it does to TCP:
//! - `outage`: nothing passes either way until it ends; what was sent meanwhile
//!   arrives after it, as TCP retransmits once the link is back (a long outage
//!   outlives the Zenoh lease and the peers drop the session themselves);
//! - `loss` (fraction `value`): a lost segment arrives one retransmission
//!   timeout late, and the stream behind it waits (head-of-line blocking);
//! - `delay` (`value` ms): every chunk arrives that much later.
//!
//! [`Impairment`] decides when a chunk may leave (sans-IO); [`LinkRelay`] does
//! the sockets.

use std::collections::VecDeque;
use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, bail};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::scene::scenario::{LinkEvent, LinkEventKind};

/// Linux's minimum retransmission timeout: how late a lost segment arrives.
pub const RETRANSMIT_NS: u64 = 200_000_000;

/// How often waiting threads look at the clock and the stop flag.
const POLL: Duration = Duration::from_millis(1);

/// Robot time as the simulation last stepped it, for the relay's threads.
#[derive(Debug, Clone, Default)]
pub struct RobotClock(Arc<AtomicU64>);

impl RobotClock {
    pub fn set(&self, t_ns: u64) {
        self.0.store(t_ns, Ordering::Relaxed);
    }

    pub fn now_ns(&self) -> u64 {
        self.0.load(Ordering::Relaxed)
    }
}

/// When a chunk may leave, for one direction of one connection.
#[derive(Debug, Clone)]
pub struct Impairment {
    events: Vec<LinkEvent>,
    rng: ChaCha8Rng,
    /// Release time of the last chunk: a stream keeps its order.
    last_release_ns: u64,
}

impl Impairment {
    pub fn new(events: &[LinkEvent], seed: u64) -> Self {
        Impairment {
            events: events.to_vec(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            last_release_ns: 0,
        }
    }

    /// Robot time at which a chunk that arrived at `arrival_ns` is delivered.
    pub fn release_ns(&mut self, arrival_ns: u64) -> u64 {
        let t = arrival_ns as f64 * 1e-9;
        let mut release = arrival_ns;
        for e in self.events.iter().filter(|e| (e.start..e.end).contains(&t)) {
            match e.kind {
                LinkEventKind::Outage => release = release.max(seconds_ns(e.end)),
                LinkEventKind::Delay => release = release.max(arrival_ns + ms_ns(e.value)),
                LinkEventKind::Loss => {
                    if self.rng.random::<f64>() < e.value {
                        release += RETRANSMIT_NS;
                    }
                }
            }
        }
        // An outage that starts while the chunk waits holds it too.
        if let Some(end) = self.outage_end(release) {
            release = end;
        }
        self.last_release_ns = release.max(self.last_release_ns);
        self.last_release_ns
    }

    /// The end of the outage in force at `t_ns`, if one is.
    pub fn outage_end(&self, t_ns: u64) -> Option<u64> {
        let t = t_ns as f64 * 1e-9;
        self.events
            .iter()
            .filter(|e| e.kind == LinkEventKind::Outage && (e.start..e.end).contains(&t))
            .map(|e| seconds_ns(e.end))
            .max()
    }
}

fn seconds_ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

fn ms_ns(ms: f64) -> u64 {
    (ms * 1e6).round() as u64
}

/// `LISTEN=UPSTREAM` of `sim --link-relay`.
pub fn parse_relay(text: &str) -> Result<(SocketAddr, SocketAddr), String> {
    let (listen, upstream) = text
        .split_once('=')
        .ok_or_else(|| format!("`{text}` is not LISTEN=UPSTREAM (HOST:PORT=HOST:PORT)"))?;
    let addr = |s: &str| {
        s.trim()
            .parse::<SocketAddr>()
            .map_err(|e| format!("`{s}` is not HOST:PORT: {e}"))
    };
    Ok((addr(listen)?, addr(upstream)?))
}

#[derive(Debug, Default)]
struct RelayState {
    stop: AtomicBool,
    /// Bytes delivered, either way.
    bytes: AtomicU64,
    /// Chunks an event made late.
    held: AtomicU64,
    connections: AtomicU64,
}

/// What went through the relay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RelayCounters {
    pub connections: u64,
    pub bytes: u64,
    pub held_chunks: u64,
}

pub struct LinkRelay {
    addr: SocketAddr,
    shared: Arc<RelayState>,
    acceptor: Option<JoinHandle<()>>,
}

impl LinkRelay {
    /// Listens on `listen` and relays every connection to `upstream`.
    pub fn start(
        listen: SocketAddr,
        upstream: SocketAddr,
        events: &[LinkEvent],
        seed: u64,
        clock: RobotClock,
    ) -> anyhow::Result<LinkRelay> {
        if listen == upstream {
            bail!("the link relay cannot listen on its own upstream {listen}");
        }
        let listener = TcpListener::bind(listen)
            .with_context(|| format!("binding the link relay {listen}"))?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(RelayState::default());
        let events = events.to_vec();
        let s = Arc::clone(&shared);
        let acceptor = std::thread::Builder::new()
            .name("link-relay".into())
            .spawn(move || accept(&listener, upstream, &events, seed, &clock, &s))?;
        Ok(LinkRelay {
            addr,
            shared,
            acceptor: Some(acceptor),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    pub fn counters(&self) -> RelayCounters {
        RelayCounters {
            connections: self.shared.connections.load(Ordering::Relaxed),
            bytes: self.shared.bytes.load(Ordering::Relaxed),
            held_chunks: self.shared.held.load(Ordering::Relaxed),
        }
    }
}

impl Drop for LinkRelay {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        if let Some(a) = self.acceptor.take() {
            let _ = a.join();
        }
    }
}

fn accept(
    listener: &TcpListener,
    upstream: SocketAddr,
    events: &[LinkEvent],
    seed: u64,
    clock: &RobotClock,
    shared: &Arc<RelayState>,
) {
    let mut pumps = Vec::new();
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((client, _)) => {
                let Ok(server) = TcpStream::connect_timeout(&upstream, Duration::from_secs(2))
                else {
                    continue;
                };
                let n = shared.connections.fetch_add(1, Ordering::Relaxed);
                let _ = client.set_nonblocking(false);
                for (dir, from, to) in [(0, &client, &server), (1, &server, &client)] {
                    let impairment = Impairment::new(events, seed ^ (n << 1 | dir));
                    if let (Ok(from), Ok(to)) = (from.try_clone(), to.try_clone()) {
                        pumps.extend(pump(from, to, impairment, clock.clone(), shared));
                    }
                }
            }
            Err(_) => std::thread::sleep(POLL * 10),
        }
    }
    for p in pumps {
        let _ = p.join();
    }
}

/// Chunks read and not yet delivered, with their release times.
#[derive(Default)]
struct Queue {
    chunks: Mutex<(VecDeque<(u64, Vec<u8>)>, bool)>,
    ready: Condvar,
}

/// Reads `from` on one thread and delivers to `to` from another, each chunk at
/// its release time; either end closing closes both.
fn pump(
    mut from: TcpStream,
    mut to: TcpStream,
    mut impairment: Impairment,
    clock: RobotClock,
    shared: &Arc<RelayState>,
) -> Vec<JoinHandle<()>> {
    let queue = Arc::new(Queue::default());
    let reader = {
        let (queue, clock, shared) = (Arc::clone(&queue), clock.clone(), Arc::clone(shared));
        std::thread::spawn(move || {
            let _ = from.set_read_timeout(Some(POLL * 20));
            let mut buf = vec![0u8; 64 * 1024];
            while !shared.stop.load(Ordering::SeqCst) {
                match from.read(&mut buf) {
                    Ok(0) => break,
                    Ok(n) => {
                        let now = clock.now_ns();
                        let release = impairment.release_ns(now);
                        if release > now {
                            shared.held.fetch_add(1, Ordering::Relaxed);
                        }
                        let mut q = queue.chunks.lock().unwrap_or_else(|p| p.into_inner());
                        q.0.push_back((release, buf[..n].to_vec()));
                        queue.ready.notify_one();
                    }
                    Err(e)
                        if matches!(
                            e.kind(),
                            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                        ) => {}
                    Err(_) => break,
                }
            }
            let mut q = queue.chunks.lock().unwrap_or_else(|p| p.into_inner());
            q.1 = true;
            queue.ready.notify_one();
        })
    };
    let writer = {
        let shared = Arc::clone(shared);
        std::thread::spawn(move || {
            loop {
                let next = {
                    let mut q = queue.chunks.lock().unwrap_or_else(|p| p.into_inner());
                    while q.0.is_empty() && !q.1 && !shared.stop.load(Ordering::SeqCst) {
                        q = queue
                            .ready
                            .wait_timeout(q, POLL * 20)
                            .unwrap_or_else(|p| p.into_inner())
                            .0;
                    }
                    match q.0.front() {
                        Some(&(release, _)) if release <= clock.now_ns() => q.0.pop_front(),
                        Some(_) => None,
                        None => break,
                    }
                };
                if shared.stop.load(Ordering::SeqCst) {
                    break;
                }
                match next {
                    Some((_, bytes)) => {
                        if to.write_all(&bytes).is_err() {
                            break;
                        }
                        shared
                            .bytes
                            .fetch_add(bytes.len() as u64, Ordering::Relaxed);
                    }
                    None => std::thread::sleep(POLL),
                }
            }
            let _ = to.shutdown(Shutdown::Both);
        })
    };
    vec![reader, writer]
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Instant;

    fn event(kind: LinkEventKind, start: f64, end: f64, value: f64) -> LinkEvent {
        LinkEvent {
            start,
            end,
            kind,
            value,
        }
    }

    const S: u64 = 1_000_000_000;

    #[test]
    fn an_outage_holds_what_is_sent_until_it_ends() {
        let mut i = Impairment::new(&[event(LinkEventKind::Outage, 1.0, 2.0, 0.0)], 1);
        assert_eq!(i.release_ns(S / 2), S / 2);
        assert_eq!(i.release_ns(S + 1), 2 * S);
        assert_eq!(i.release_ns(2 * S - 1), 2 * S);
        assert_eq!(i.release_ns(2 * S + 5), 2 * S + 5);
        assert_eq!(i.outage_end(3 * S / 2), Some(2 * S));
        assert_eq!(i.outage_end(2 * S), None);
    }

    #[test]
    fn a_delay_shifts_every_chunk_and_keeps_the_order() {
        let mut i = Impairment::new(&[event(LinkEventKind::Delay, 0.0, 10.0, 150.0)], 1);
        assert_eq!(i.release_ns(S), S + 150_000_000);
        assert_eq!(i.release_ns(S + 1), S + 150_000_001);
        // A delay that ends does not let later chunks overtake earlier ones.
        let mut i = Impairment::new(&[event(LinkEventKind::Delay, 0.0, 1.0, 500.0)], 1);
        let held = i.release_ns(S - 1);
        assert_eq!(i.release_ns(S), held);
    }

    #[test]
    fn loss_makes_that_fraction_of_chunks_a_retransmission_late() {
        let mut i = Impairment::new(&[event(LinkEventKind::Loss, 0.0, 1e5, 0.3)], 7);
        let n = 10_000u64;
        let mut late = 0;
        for k in 0..n {
            // A second apart, so the order rule never adds to a chunk's wait.
            let t = k * S;
            let r = i.release_ns(t);
            assert!(r == t || r == t + RETRANSMIT_NS, "{r} for {t}");
            late += u64::from(r > t);
        }
        let fraction = late as f64 / n as f64;
        assert!((fraction - 0.3).abs() < 0.03, "{fraction}");
        let mut none = Impairment::new(&[event(LinkEventKind::Loss, 0.0, 100.0, 0.0)], 7);
        assert!((0..1000).all(|k| none.release_ns(k * S / 10) == k * S / 10));
    }

    #[test]
    fn relay_arguments_name_what_is_wrong() {
        assert_eq!(
            parse_relay("127.0.0.1:7448=127.0.0.1:7447"),
            Ok((
                "127.0.0.1:7448".parse().unwrap(),
                "127.0.0.1:7447".parse().unwrap()
            ))
        );
        assert!(
            parse_relay("127.0.0.1:7448")
                .unwrap_err()
                .contains("LISTEN=UPSTREAM")
        );
        assert!(
            parse_relay("x=127.0.0.1:1")
                .unwrap_err()
                .contains("`x` is not HOST:PORT")
        );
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

    #[test]
    fn bytes_cross_the_relay_and_wait_out_an_outage_on_robot_time() {
        let clock = RobotClock::default();
        let relay = LinkRelay::start(
            "127.0.0.1:0".parse().unwrap(),
            echo(),
            &[event(LinkEventKind::Outage, 1.0, 2.0, 0.0)],
            3,
            clock.clone(),
        )
        .unwrap();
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
            let c = relay.counters();
            let counted = (c.connections, c.bytes, c.held_chunks);
            if counted == (1, 10, 1) || Instant::now() > deadline {
                break counted;
            }
            std::thread::sleep(Duration::from_millis(5));
        };
        assert_eq!(counted, (1, 10, 1));
    }
}
