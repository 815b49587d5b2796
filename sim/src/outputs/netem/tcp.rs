//! TCP forwarding: an acceptor that also carries out scripted resets, and for
//! each connection a reader and a writer per direction. A reader reads only
//! what its lane has room for, so a full queue leaves the bytes in the
//! sender's kernel buffers and the sender blocks.

use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crate::outputs::netem::control::{
    Delivered, Flow, LaneCell, SUPERVISE_INTERVAL, Sent, Shared, WAIT_LIMIT, deliver,
};
use crate::outputs::netem::lane::{MAX_CHUNK_BYTES, Offer};
use crate::outputs::netem::profile::Direction;

/// How long the emulator tries to reach upstream for a new connection.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);

struct Connection {
    client: TcpStream,
    upstream: TcpStream,
    closed: AtomicBool,
    lanes: [Mutex<LaneCell>; 2],
}

impl Flow for Connection {
    fn close(&self) {
        if !self.closed.swap(true, Ordering::SeqCst) {
            let _ = self.client.shutdown(Shutdown::Both);
            let _ = self.upstream.shutdown(Shutdown::Both);
        }
    }

    fn is_closed(&self) -> bool {
        self.closed.load(Ordering::SeqCst)
    }
}

impl Connection {
    /// The stream bytes of direction `d` are read from, and the one they go to.
    fn ends(&self, d: Direction) -> (&TcpStream, &TcpStream) {
        match d {
            Direction::ToUpstream => (&self.client, &self.upstream),
            Direction::ToClient => (&self.upstream, &self.client),
        }
    }
}

/// Accepts until the emulator stops, then closes every connection and joins
/// its threads.
pub(crate) fn serve(listener: TcpListener, upstream: SocketAddr, shared: Arc<Shared>) {
    let mut open: Vec<(Arc<Connection>, Vec<JoinHandle<()>>)> = Vec::new();
    let mut resets_done = shared.admission(shared.clock.now_ns()).1;
    let mut count = 0u64;
    while !shared.stopping() {
        let seen = shared.clock.generation();
        let now = shared.clock.now_ns();
        let (refusing, resets, next_reset) = shared.admission(now);
        if resets > resets_done {
            resets_done = resets;
            shared.reset();
        }
        // An error is WouldBlock, or out of descriptors: either way, try again shortly.
        if let Ok((client, _)) = listener.accept() {
            if refusing {
                shared.refused();
            } else if let Some(c) = connect(client, upstream, &shared, count) {
                count += 1;
                open.push(c);
            }
            continue;
        }
        open.retain(|(c, threads)| {
            let running = threads.iter().any(|t| !t.is_finished());
            if !running {
                c.close();
            }
            running
        });
        shared.forget_closed();
        shared.clock.wait(seen, next_reset, SUPERVISE_INTERVAL);
    }
    shared.close_all();
    for (_, threads) in open {
        for t in threads {
            let _ = t.join();
        }
    }
}

fn connect(
    client: TcpStream,
    upstream: SocketAddr,
    shared: &Arc<Shared>,
    n: u64,
) -> Option<(Arc<Connection>, Vec<JoinHandle<()>>)> {
    let Ok(server) = TcpStream::connect_timeout(&upstream, CONNECT_TIMEOUT) else {
        shared.refused();
        return None;
    };
    // The emulator decides when bytes leave, not Nagle's algorithm.
    for s in [&client, &server] {
        let _ = s.set_nonblocking(false);
        let _ = s.set_nodelay(true);
        let _ = s.set_read_timeout(Some(WAIT_LIMIT));
        let _ = s.set_write_timeout(Some(WAIT_LIMIT));
    }
    let conn = Arc::new(Connection {
        client,
        upstream: server,
        closed: AtomicBool::new(false),
        lanes: Direction::BOTH.map(|d| Mutex::new(shared.lane(d, n))),
    });
    if !shared.admit(Arc::clone(&conn) as Arc<dyn Flow>) {
        conn.close();
        return None;
    }
    let mut threads = Vec::new();
    for d in Direction::BOTH {
        let (from, to) = conn.ends(d);
        let (Ok(from), Ok(to)) = (from.try_clone(), to.try_clone()) else {
            conn.close();
            break;
        };
        let name = |role: &str| format!("netem-tcp{n}-{}-{role}", d.name());
        let spawned = [
            spawn(name("read"), read(from, d, &conn, shared)),
            spawn(name("write"), write(to, d, &conn, shared)),
        ];
        for t in spawned {
            match t {
                Some(t) => threads.push(t),
                None => conn.close(),
            }
        }
    }
    Some((conn, threads))
}

fn spawn(name: String, job: impl FnOnce() + Send + 'static) -> Option<JoinHandle<()>> {
    std::thread::Builder::new().name(name).spawn(job).ok()
}

fn read(
    mut from: TcpStream,
    d: Direction,
    conn: &Arc<Connection>,
    shared: &Arc<Shared>,
) -> impl FnOnce() + Send + 'static {
    let (conn, shared) = (Arc::clone(conn), Arc::clone(shared));
    move || {
        let cell = &conn.lanes[d.index()];
        let lock = || cell.lock().unwrap_or_else(|p| p.into_inner());
        let mut buf = vec![0u8; MAX_CHUNK_BYTES];
        while !shared.stopping() && !conn.is_closed() {
            let seen = shared.clock.generation();
            let room = lock().lane.room();
            if room == 0 {
                shared.clock.wait(seen, None, WAIT_LIMIT);
                continue;
            }
            match from.read(&mut buf[..room]) {
                Ok(0) => break,
                Ok(n) => {
                    let now = shared.clock.now_ns();
                    let c = shared.conditions(now);
                    let mut cell = lock();
                    let offer = cell.lane.offer(now, buf[..n].to_vec(), n, &c);
                    debug_assert!(matches!(offer, Offer::Queued { .. }), "{offer:?}");
                    shared.queued(d, &cell.lane);
                    drop(cell);
                    shared.clock.ring();
                }
                Err(e) if is_timeout(&e) => {}
                Err(_) => {
                    conn.close();
                    break;
                }
            }
        }
        lock().finished = true;
        shared.clock.ring();
    }
}

fn write(
    mut to: TcpStream,
    d: Direction,
    conn: &Arc<Connection>,
    shared: &Arc<Shared>,
) -> impl FnOnce() + Send + 'static {
    let (conn, shared) = (Arc::clone(conn), Arc::clone(shared));
    move || {
        let cell = &conn.lanes[d.index()];
        let sent = deliver(&shared, conn.as_ref(), d, cell, |bytes| {
            if write_all(&mut to, bytes, &shared, conn.as_ref()) {
                Sent::Done
            } else {
                Sent::Closed
            }
        });
        match sent {
            // The sender closed its side and all of it went through: pass the close on.
            Delivered::Drained => {
                let _ = to.shutdown(Shutdown::Write);
            }
            Delivered::Closed => conn.close(),
        }
        shared.clock.ring();
    }
}

/// Writes all of `bytes`, waiting out a slow receiver (that is back-pressure)
/// but not a closed flow or a stopping emulator.
fn write_all(to: &mut TcpStream, mut bytes: &[u8], shared: &Shared, flow: &dyn Flow) -> bool {
    while !bytes.is_empty() {
        match to.write(bytes) {
            Ok(0) => return false,
            Ok(n) => bytes = &bytes[n..],
            Err(e) if is_timeout(&e) || e.kind() == ErrorKind::Interrupted => {
                if shared.stopping() || flow.is_closed() {
                    return false;
                }
            }
            Err(_) => return false,
        }
    }
    true
}

fn is_timeout(e: &std::io::Error) -> bool {
    matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut)
}
