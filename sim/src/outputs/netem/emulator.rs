//! The emulator: one forward (TCP or UDP, LISTEN → UPSTREAM) through a link with
//! a profile and a script, on a clock, switched by its [`LinkControl`].

use std::fmt;
use std::net::{SocketAddr, TcpListener, UdpSocket};
use std::str::FromStr;
use std::sync::Arc;
use std::thread::JoinHandle;

use anyhow::{Context, bail};

use crate::outputs::netem::clock::LinkClock;
use crate::outputs::netem::control::{LinkControl, Shared};
use crate::outputs::netem::lane::Transport;
use crate::outputs::netem::profile::LinkProfile;
use crate::outputs::netem::script::{LinkState, ScriptedEvent};
use crate::outputs::netem::{tcp, udp};

/// What is forwarded: clients connect (TCP) or send (UDP) to `listen`, the
/// emulator passes it on to `upstream` and the answers back.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Forward {
    pub transport: Transport,
    pub listen: SocketAddr,
    pub upstream: SocketAddr,
}

impl Forward {
    pub fn tcp(listen: SocketAddr, upstream: SocketAddr) -> Self {
        Forward {
            transport: Transport::Tcp,
            listen,
            upstream,
        }
    }

    pub fn udp(listen: SocketAddr, upstream: SocketAddr) -> Self {
        Forward {
            transport: Transport::Udp,
            listen,
            upstream,
        }
    }
}

/// `[tcp/|udp/]LISTEN=UPSTREAM`, each HOST:PORT; TCP unless it says udp.
impl FromStr for Forward {
    type Err = String;

    fn from_str(text: &str) -> Result<Self, String> {
        let (transport, rest) = match text.split_once('/') {
            Some(("tcp", rest)) => (Transport::Tcp, rest),
            Some(("udp", rest)) => (Transport::Udp, rest),
            Some((other, _)) => {
                return Err(format!("`{other}` is neither tcp nor udp in `{text}`"));
            }
            None => (Transport::Tcp, text),
        };
        let (listen, upstream) = rest.split_once('=').ok_or_else(|| {
            format!("`{text}` is not [tcp/|udp/]LISTEN=UPSTREAM (HOST:PORT=HOST:PORT)")
        })?;
        let addr = |s: &str| {
            s.trim()
                .parse::<SocketAddr>()
                .map_err(|e| format!("`{s}` is not HOST:PORT: {e}"))
        };
        Ok(Forward {
            transport,
            listen: addr(listen)?,
            upstream: addr(upstream)?,
        })
    }
}

impl fmt::Display for Forward {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let t = match self.transport {
            Transport::Tcp => "tcp",
            Transport::Udp => "udp",
        };
        write!(f, "{t}/{}={}", self.listen, self.upstream)
    }
}

/// Everything the emulator is started with but its clock.
#[derive(Debug, Clone)]
pub struct LinkSetup {
    pub forward: Forward,
    pub profile: LinkProfile,
    /// On the emulator's clock, as [`crate::outputs::netem::script`] describes.
    pub events: Vec<ScriptedEvent>,
    /// Seed of every random draw (loss, jitter, fades).
    pub seed: u64,
}

impl LinkSetup {
    /// An ideal link, no script, seed 0.
    pub fn new(forward: Forward) -> Self {
        LinkSetup {
            forward,
            profile: LinkProfile::ideal(),
            events: Vec::new(),
            seed: 0,
        }
    }
}

/// A running emulator; dropping it closes every flow and joins its threads.
pub struct LinkEmulator {
    local_addr: SocketAddr,
    control: LinkControl,
    supervisor: Option<JoinHandle<()>>,
}

impl LinkEmulator {
    pub fn start(setup: LinkSetup, clock: Arc<LinkClock>) -> anyhow::Result<LinkEmulator> {
        let forward = setup.forward;
        if forward.listen == forward.upstream {
            bail!(
                "the link emulator cannot listen on its own upstream {}",
                forward.listen
            );
        }
        let state = LinkState::new(&setup.profile, setup.events, setup.seed);
        let shared = Arc::new(Shared::new(
            clock,
            forward.transport,
            setup.profile,
            state,
            setup.seed,
        ));
        let s = Arc::clone(&shared);
        let thread = std::thread::Builder::new();
        let (local_addr, supervisor) = match forward.transport {
            Transport::Tcp => {
                let listener = TcpListener::bind(forward.listen).with_context(|| {
                    format!("binding the link emulator to tcp {}", forward.listen)
                })?;
                listener.set_nonblocking(true)?;
                let addr = listener.local_addr()?;
                let t = thread
                    .name("netem-tcp".into())
                    .spawn(move || tcp::serve(listener, forward.upstream, s))?;
                (addr, t)
            }
            Transport::Udp => {
                let socket = UdpSocket::bind(forward.listen).with_context(|| {
                    format!("binding the link emulator to udp {}", forward.listen)
                })?;
                let addr = socket.local_addr()?;
                let t = thread
                    .name("netem-udp".into())
                    .spawn(move || udp::serve(socket, forward.upstream, s))?;
                (addr, t)
            }
        };
        Ok(LinkEmulator {
            local_addr,
            control: LinkControl(shared),
            supervisor: Some(supervisor),
        })
    }

    /// Where clients connect: `forward.listen` with the port the system chose for 0.
    pub fn local_addr(&self) -> SocketAddr {
        self.local_addr
    }

    /// Blackhole, reset, cut and restore, and the counters; clone it for another thread.
    pub fn control(&self) -> &LinkControl {
        &self.control
    }
}

impl Drop for LinkEmulator {
    fn drop(&mut self) {
        self.control.0.stop();
        if let Some(t) = self.supervisor.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::outputs::netem::control::LinkCounters;
    use crate::outputs::netem::profile::DirectionProfile;
    use common::clock::ManualClock;
    use std::io::{ErrorKind, Read, Write};
    use std::net::{TcpListener, TcpStream};
    use std::time::{Duration, Instant};

    const WAIT: Duration = Duration::from_secs(5);

    fn any() -> SocketAddr {
        "127.0.0.1:0".parse().unwrap()
    }

    fn both(way: DirectionProfile) -> LinkProfile {
        LinkProfile {
            to_upstream: way.clone(),
            to_client: way,
            ..LinkProfile::ideal()
        }
    }

    /// A TCP echo server on loopback.
    fn tcp_echo() -> SocketAddr {
        let listener = TcpListener::bind(any()).unwrap();
        let addr = listener.local_addr().unwrap();
        std::thread::spawn(move || {
            for mut s in listener.incoming().flatten() {
                std::thread::spawn(move || {
                    let mut buf = [0u8; 16 * 1024];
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

    /// Up to `n` bytes, or what arrived within `within`.
    fn read_up_to(s: &mut TcpStream, n: usize, within: Duration) -> Vec<u8> {
        let deadline = Instant::now() + within;
        let mut out = Vec::new();
        let mut buf = vec![0u8; 64 * 1024];
        while out.len() < n {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                break;
            }
            s.set_read_timeout(Some(left)).unwrap();
            match s.read(&mut buf[..(n - out.len()).min(64 * 1024)]) {
                Ok(0) | Err(_) => break,
                Ok(k) => out.extend_from_slice(&buf[..k]),
            }
        }
        out
    }

    /// The connection was closed: a read ends with 0 bytes or an error.
    fn closed(s: &mut TcpStream) -> bool {
        s.set_read_timeout(Some(WAIT)).unwrap();
        let mut one = [0u8; 1];
        match s.read(&mut one) {
            Ok(0) => true,
            Ok(_) => false,
            Err(e) => !matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut),
        }
    }

    /// `pick` of the counters once it is `expected`, or as it is after `WAIT`: a
    /// writer counts a chunk once its socket took it, so the answer may come first.
    fn settled<T: PartialEq + Copy>(
        link: &LinkControl,
        pick: impl Fn(&LinkCounters) -> T,
        expected: T,
    ) -> T {
        let deadline = Instant::now() + WAIT;
        loop {
            let got = pick(&link.counters());
            if got == expected || Instant::now() > deadline {
                return got;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    fn tcp_emulator(profile: LinkProfile, upstream: SocketAddr) -> LinkEmulator {
        let setup = LinkSetup {
            profile,
            ..LinkSetup::new(Forward::tcp(any(), upstream))
        };
        LinkEmulator::start(setup, LinkClock::wall()).unwrap()
    }

    #[test]
    fn netem_forward_arguments_name_what_is_wrong() {
        let a: SocketAddr = "127.0.0.1:7448".parse().unwrap();
        let b: SocketAddr = "127.0.0.1:7447".parse().unwrap();
        assert_eq!(
            "127.0.0.1:7448=127.0.0.1:7447".parse(),
            Ok(Forward::tcp(a, b))
        );
        assert_eq!(
            "tcp/127.0.0.1:7448=127.0.0.1:7447".parse(),
            Ok(Forward::tcp(a, b))
        );
        let udp: Forward = "udp/127.0.0.1:7448=127.0.0.1:7447".parse().unwrap();
        assert_eq!(udp, Forward::udp(a, b));
        assert_eq!(udp.to_string(), "udp/127.0.0.1:7448=127.0.0.1:7447");
        let err = |t: &str| t.parse::<Forward>().unwrap_err();
        assert!(err("127.0.0.1:7448").contains("LISTEN=UPSTREAM"));
        assert!(err("x=127.0.0.1:1").contains("`x` is not HOST:PORT"));
        assert!(err("sctp/1.2.3.4:1=1.2.3.4:2").contains("neither tcp nor udp"));
        let same = LinkEmulator::start(LinkSetup::new(Forward::tcp(a, a)), LinkClock::wall());
        assert!(same.is_err());
    }

    #[test]
    fn netem_tcp_forwards_both_ways_and_counts_what_it_delivers() {
        let link = tcp_emulator(LinkProfile::ideal(), tcp_echo());
        let mut s = TcpStream::connect(link.local_addr()).unwrap();
        s.write_all(b"hello").unwrap();
        assert_eq!(read_up_to(&mut s, 5, WAIT), b"hello");
        let pick = |c: &LinkCounters| (c.connections, c.to_upstream.bytes, c.to_client.bytes);
        assert_eq!(settled(link.control(), pick, (1, 5, 5)), (1, 5, 5));
        let c = link.control().counters();
        assert_eq!((c.to_upstream.dropped, c.to_upstream.delayed), (0, 0));
        assert!((1..=5).contains(&c.to_upstream.queue_high_water_bytes));
    }

    #[test]
    fn netem_tcp_cut_closes_and_refuses_and_restore_lets_peers_reconnect() {
        let link = tcp_emulator(LinkProfile::ideal(), tcp_echo());
        let control = link.control();
        let mut c = TcpStream::connect(link.local_addr()).unwrap();
        c.write_all(b"ping").unwrap();
        assert_eq!(read_up_to(&mut c, 4, WAIT), b"ping");

        control.cut();
        assert!(closed(&mut c), "the open connection is closed");
        // A new one is accepted by the kernel, then closed by the emulator.
        let mut d = TcpStream::connect(link.local_addr()).unwrap();
        let _ = d.write_all(b"x");
        assert!(closed(&mut d), "a new connection is refused");

        control.restore();
        let mut e = TcpStream::connect(link.local_addr()).unwrap();
        e.write_all(b"pong").unwrap();
        assert_eq!(read_up_to(&mut e, 4, WAIT), b"pong");
        let counts = control.counters();
        assert_eq!(
            (counts.connections, counts.refused, counts.resets),
            (2, 1, 1)
        );

        // A reset alone closes what is open and refuses nothing.
        control.reset();
        assert!(closed(&mut e));
        let mut f = TcpStream::connect(link.local_addr()).unwrap();
        f.write_all(b"again").unwrap();
        assert_eq!(read_up_to(&mut f, 5, WAIT), b"again");
    }

    #[test]
    fn netem_tcp_blackhole_keeps_the_connection_and_delivers_what_it_held() {
        let link = tcp_emulator(LinkProfile::ideal(), tcp_echo());
        let mut s = TcpStream::connect(link.local_addr()).unwrap();
        s.write_all(b"up").unwrap();
        assert_eq!(read_up_to(&mut s, 2, WAIT), b"up");
        link.control().blackhole(true);
        s.write_all(b"held").unwrap();
        assert_eq!(
            read_up_to(&mut s, 4, Duration::from_millis(300)),
            b"",
            "nothing crosses a blackhole"
        );
        link.control().blackhole(false);
        assert_eq!(read_up_to(&mut s, 4, WAIT), b"held");
        let pick = |c: &LinkCounters| {
            let (up, down) = (c.to_upstream, c.to_client);
            (c.connections, c.resets, up.bytes, down.bytes, up.delayed)
        };
        assert_eq!(
            settled(link.control(), pick, (1, 0, 6, 6, 1)),
            (1, 0, 6, 6, 1)
        );
    }

    #[test]
    fn netem_tcp_full_queue_stops_the_reader_so_the_sender_blocks() {
        // Upstream takes the connection and reads nothing until told.
        let server = TcpListener::bind(any()).unwrap();
        let upstream = server.local_addr().unwrap();
        let (go, wait_go) = std::sync::mpsc::channel::<()>();
        let reader = std::thread::spawn(move || {
            let (mut s, _) = server.accept().unwrap();
            wait_go.recv_timeout(Duration::from_secs(30)).unwrap();
            s.set_read_timeout(Some(WAIT)).unwrap();
            let mut total = 0usize;
            let mut buf = vec![0u8; 64 * 1024];
            while let Ok(n @ 1..) = s.read(&mut buf) {
                total += n;
            }
            total
        });
        let queue = 64 * 1024;
        let profile = both(DirectionProfile {
            queue_bytes: queue,
            ..LinkProfile::ideal().to_upstream
        });
        let link = tcp_emulator(profile, upstream);
        let mut s = TcpStream::connect(link.local_addr()).unwrap();
        s.set_nonblocking(true).unwrap();
        let chunk = vec![7u8; 64 * 1024];
        let (mut sent, mut blocked_since) = (0usize, None::<Instant>);
        let deadline = Instant::now() + Duration::from_secs(20);
        // Blocked for good: no byte accepted for half a second.
        while blocked_since.is_none_or(|t| t.elapsed() < Duration::from_millis(500)) {
            assert!(Instant::now() < deadline, "the sender never blocked");
            assert!(sent < 256 << 20, "the emulator took {sent} bytes");
            match s.write(&chunk) {
                Ok(n) => {
                    sent += n;
                    blocked_since = None;
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    blocked_since.get_or_insert_with(Instant::now);
                    std::thread::sleep(Duration::from_millis(10));
                }
                Err(e) => panic!("{e}"),
            }
        }
        let c = link.control().counters();
        eprintln!(
            "the sender blocked after {sent} bytes; queue high water {}",
            c.to_upstream.queue_high_water_bytes
        );
        assert!(c.to_upstream.queue_high_water_bytes <= queue);
        assert!(c.to_upstream.queue_high_water_bytes > queue / 2);
        // Upstream reads again: every byte arrives.
        go.send(()).unwrap();
        s.shutdown(std::net::Shutdown::Write).unwrap();
        assert_eq!(reader.join().unwrap(), sent);
    }

    #[test]
    fn netem_tcp_bandwidth_and_latency_hold_on_the_wall_clock() {
        let profile = both(DirectionProfile {
            latency_ms: 100.0,
            bandwidth_mbit_s: Some(8.0),
            queue_bytes: 256 * 1024,
            ..LinkProfile::ideal().to_upstream
        });
        let link = tcp_emulator(profile, tcp_echo());
        let mut s = TcpStream::connect(link.local_addr()).unwrap();
        let started = Instant::now();
        s.write_all(b"rtt").unwrap();
        assert_eq!(read_up_to(&mut s, 3, WAIT), b"rtt");
        let rtt = started.elapsed();
        assert!(
            rtt >= Duration::from_millis(200) && rtt < Duration::from_secs(1),
            "{rtt:?}"
        );

        // 500 kB each way at 8 Mbit/s: half a second on the wire, plus the round trip.
        let n = 500_000;
        let writer = {
            let mut w = s.try_clone().unwrap();
            std::thread::spawn(move || w.write_all(&vec![1u8; n]).is_ok())
        };
        let started = Instant::now();
        let back = read_up_to(&mut s, n, Duration::from_secs(20));
        let took = started.elapsed();
        assert!(writer.join().unwrap());
        assert_eq!(back.len(), n);
        assert!(took >= Duration::from_millis(650), "{took:?}");
        assert!(took < Duration::from_secs(3), "{took:?}");
    }

    #[test]
    fn netem_on_a_stepped_clock_bytes_wait_for_the_clock_not_the_wall() {
        let manual = ManualClock::at(0);
        let clock = LinkClock::stepped(Arc::new(manual.clone()));
        let setup = LinkSetup {
            profile: both(DirectionProfile {
                latency_ms: 100.0,
                ..LinkProfile::ideal().to_upstream
            }),
            ..LinkSetup::new(Forward::tcp(any(), tcp_echo()))
        };
        let link = LinkEmulator::start(setup, Arc::clone(&clock)).unwrap();
        let mut s = TcpStream::connect(link.local_addr()).unwrap();
        s.write_all(b"tick").unwrap();
        assert_eq!(read_up_to(&mut s, 4, Duration::from_millis(300)), b"");
        manual.advance(Duration::from_millis(100));
        clock.moved();
        // Upstream has it; the echo now waits its 100 ms back.
        settled(link.control(), |c| c.to_upstream.bytes, 4);
        assert_eq!(read_up_to(&mut s, 4, Duration::from_millis(300)), b"");
        manual.advance(Duration::from_millis(100));
        clock.moved();
        assert_eq!(read_up_to(&mut s, 4, WAIT), b"tick");
    }

    #[test]
    fn netem_drop_joins_promptly_with_bytes_held_and_connections_open() {
        let link = tcp_emulator(LinkProfile::ideal(), tcp_echo());
        let mut s = TcpStream::connect(link.local_addr()).unwrap();
        link.control().blackhole(true);
        s.write_all(b"stuck").unwrap();
        settled(link.control(), |c| c.to_upstream.queue_high_water_bytes, 5);
        let started = Instant::now();
        drop(link);
        assert!(
            started.elapsed() < Duration::from_secs(1),
            "{:?}",
            started.elapsed()
        );
        assert!(closed(&mut s));
    }

    /// A UDP socket that answers every datagram to whoever sent it, prefixed.
    fn udp_echo() -> SocketAddr {
        let socket = UdpSocket::bind(any()).unwrap();
        let addr = socket.local_addr().unwrap();
        std::thread::spawn(move || {
            let mut buf = [0u8; 2048];
            while let Ok((n, from)) = socket.recv_from(&mut buf) {
                let mut answer = b"re:".to_vec();
                answer.extend_from_slice(&buf[..n]);
                let _ = socket.send_to(&answer, from);
            }
        });
        addr
    }

    fn udp_client(within: Duration) -> UdpSocket {
        let s = UdpSocket::bind(any()).unwrap();
        s.set_read_timeout(Some(within)).unwrap();
        s
    }

    fn recv(s: &UdpSocket, within: Duration) -> Option<Vec<u8>> {
        s.set_read_timeout(Some(within)).unwrap();
        let mut buf = [0u8; 2048];
        s.recv(&mut buf).ok().map(|n| buf[..n].to_vec())
    }

    fn udp_emulator(profile: LinkProfile, upstream: SocketAddr) -> LinkEmulator {
        let setup = LinkSetup {
            profile,
            ..LinkSetup::new(Forward::udp(any(), upstream))
        };
        LinkEmulator::start(setup, LinkClock::wall()).unwrap()
    }

    #[test]
    fn netem_udp_gives_each_client_its_own_association_and_its_own_replies() {
        let link = udp_emulator(LinkProfile::ideal(), udp_echo());
        let (a, b) = (udp_client(WAIT), udp_client(WAIT));
        for _ in 0..3 {
            a.send_to(b"a", link.local_addr()).unwrap();
            b.send_to(b"b", link.local_addr()).unwrap();
            assert_eq!(recv(&a, WAIT).as_deref(), Some(&b"re:a"[..]));
            assert_eq!(recv(&b, WAIT).as_deref(), Some(&b"re:b"[..]));
        }
        let pick = |c: &LinkCounters| {
            let (up, down) = (c.to_upstream, c.to_client);
            (
                c.connections,
                up.delivered,
                down.delivered,
                up.bytes,
                down.bytes,
            )
        };
        assert_eq!(
            settled(link.control(), pick, (2, 6, 6, 6, 24)),
            (2, 6, 6, 6, 24)
        );
    }

    #[test]
    fn netem_udp_blackhole_drops_and_cut_refuses_until_restored() {
        let link = udp_emulator(LinkProfile::ideal(), udp_echo());
        let control = link.control();
        let s = udp_client(WAIT);
        s.send_to(b"1", link.local_addr()).unwrap();
        assert_eq!(recv(&s, WAIT).as_deref(), Some(&b"re:1"[..]));
        control.blackhole(true);
        for _ in 0..5 {
            s.send_to(b"lost", link.local_addr()).unwrap();
        }
        assert_eq!(recv(&s, Duration::from_millis(300)), None);
        assert_eq!(settled(control, |c| c.to_upstream.dropped, 5), 5);
        control.blackhole(false);
        s.send_to(b"2", link.local_addr()).unwrap();
        assert_eq!(recv(&s, WAIT).as_deref(), Some(&b"re:2"[..]));

        control.cut();
        s.send_to(b"refused", link.local_addr()).unwrap();
        assert_eq!(recv(&s, Duration::from_millis(300)), None);
        control.restore();
        s.send_to(b"3", link.local_addr()).unwrap();
        assert_eq!(recv(&s, WAIT).as_deref(), Some(&b"re:3"[..]));
        let c = control.counters();
        assert_eq!((c.connections, c.refused, c.resets), (2, 1, 1));
    }

    #[test]
    fn netem_udp_full_queue_drops_the_burst_it_cannot_hold() {
        let upstream = UdpSocket::bind(any()).unwrap();
        let profile = both(DirectionProfile {
            bandwidth_mbit_s: Some(1.0),
            queue_bytes: 10_000,
            ..LinkProfile::ideal().to_upstream
        });
        let link = udp_emulator(profile, upstream.local_addr().unwrap());
        let s = udp_client(WAIT);
        let datagram = [5u8; 1000];
        for _ in 0..50 {
            s.send_to(&datagram, link.local_addr()).unwrap();
        }
        let mut received = 0;
        while recv(&upstream, Duration::from_millis(500)).is_some() {
            received += 1;
        }
        let c = link.control().counters();
        assert_eq!(received + c.to_upstream.dropped, 50);
        assert!((10..=30).contains(&received), "{received} of 50 passed");
        assert!(c.to_upstream.queue_high_water_bytes <= 10_000);
    }
}
