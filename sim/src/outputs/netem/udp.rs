//! UDP forwarding: one receiver on the listening socket, which also carries out
//! scripted resets, and per client address an association: a socket of its own
//! towards upstream (so replies find their client), a receiver on it, and a
//! writer per direction.

use std::collections::HashMap;
use std::io::ErrorKind;
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use crate::outputs::netem::control::{
    Flow, LaneCell, SUPERVISE_INTERVAL, Sent, Shared, WAIT_LIMIT, deliver,
};
use crate::outputs::netem::lane::Offer;
use crate::outputs::netem::profile::Direction;

/// Room for the largest datagram.
const DATAGRAM_BYTES: usize = 64 * 1024;

struct Association {
    client: SocketAddr,
    upstream: UdpSocket,
    closed: AtomicBool,
    lanes: [Mutex<LaneCell>; 2],
}

impl Flow for Association {
    fn close(&self) {
        self.closed.store(true, Ordering::SeqCst);
    }

    fn is_closed(&self) -> bool {
        self.closed.load(Ordering::SeqCst)
    }
}

/// Receives from clients until the emulator stops, then joins every association.
pub(crate) fn serve(socket: UdpSocket, upstream: SocketAddr, shared: Arc<Shared>) {
    let socket = Arc::new(socket);
    let _ = socket.set_read_timeout(Some(SUPERVISE_INTERVAL));
    let _ = socket.set_write_timeout(Some(WAIT_LIMIT));
    let mut by_client: HashMap<SocketAddr, Arc<Association>> = HashMap::new();
    let mut open: Vec<(Arc<Association>, Vec<JoinHandle<()>>)> = Vec::new();
    let mut resets_done = shared.admission(shared.clock.now_ns()).1;
    let mut buf = vec![0u8; DATAGRAM_BYTES];
    let mut count = 0u64;
    while !shared.stopping() {
        let (_, resets, _) = shared.admission(shared.clock.now_ns());
        if resets > resets_done {
            resets_done = resets;
            shared.reset();
        }
        if let Ok((n, client)) = socket.recv_from(&mut buf) {
            // Asked again: the handle may have restored the link while this waited.
            if shared.admission(shared.clock.now_ns()).0 {
                shared.refused();
                continue;
            }
            let live = by_client.get(&client).filter(|a| !a.is_closed()).cloned();
            let assoc = match live {
                Some(a) => a,
                None => {
                    // None: refused (counted), or no socket to upstream (counted dropped).
                    let Some((a, threads)) = associate(client, upstream, &socket, &shared, count)
                    else {
                        continue;
                    };
                    count += 1;
                    by_client.insert(client, Arc::clone(&a));
                    open.push((Arc::clone(&a), threads));
                    a
                }
            };
            offer(&shared, &assoc, Direction::ToUpstream, &buf[..n]);
        }
        open.retain_mut(|(a, threads)| {
            if !a.is_closed() || threads.iter().any(|t| !t.is_finished()) {
                return true;
            }
            for t in threads.drain(..) {
                let _ = t.join();
            }
            false
        });
        by_client.retain(|_, a| !a.is_closed());
        shared.forget_closed();
    }
    shared.close_all();
    for (_, threads) in open {
        for t in threads {
            let _ = t.join();
        }
    }
}

fn offer(shared: &Shared, assoc: &Association, d: Direction, datagram: &[u8]) {
    let now = shared.clock.now_ns();
    let c = shared.conditions(now);
    let mut cell = assoc.lanes[d.index()]
        .lock()
        .unwrap_or_else(|p| p.into_inner());
    match cell.lane.offer(now, datagram.to_vec(), datagram.len(), &c) {
        Offer::Queued { .. } => {
            shared.queued(d, &cell.lane);
            drop(cell);
            shared.clock.ring();
        }
        Offer::Dropped(_) => shared.dropped(d, 1),
    }
}

fn associate(
    client: SocketAddr,
    upstream: SocketAddr,
    listener: &Arc<UdpSocket>,
    shared: &Arc<Shared>,
    n: u64,
) -> Option<(Arc<Association>, Vec<JoinHandle<()>>)> {
    let any: SocketAddr = if upstream.is_ipv4() {
        (Ipv4Addr::UNSPECIFIED, 0).into()
    } else {
        (Ipv6Addr::UNSPECIFIED, 0).into()
    };
    let Ok(socket) = UdpSocket::bind(any).and_then(|s| s.connect(upstream).map(|()| s)) else {
        shared.dropped(Direction::ToUpstream, 1);
        return None;
    };
    let _ = socket.set_read_timeout(Some(WAIT_LIMIT));
    let _ = socket.set_write_timeout(Some(WAIT_LIMIT));
    let assoc = Arc::new(Association {
        client,
        upstream: socket,
        closed: AtomicBool::new(false),
        lanes: Direction::BOTH.map(|d| Mutex::new(shared.lane(d, n))),
    });
    if !shared.admit(Arc::clone(&assoc) as Arc<dyn Flow>) {
        return None;
    }
    let spawn = |role: &str, job: Box<dyn FnOnce() + Send>| {
        let spawned = std::thread::Builder::new()
            .name(format!("netem-udp{n}-{role}"))
            .spawn(job);
        if spawned.is_err() {
            assoc.close();
        }
        spawned.ok()
    };
    let receiver = {
        let (a, s) = (Arc::clone(&assoc), Arc::clone(shared));
        spawn("receive", Box::new(move || receive_from_upstream(&a, &s)))
    };
    let to_upstream = {
        let (a, s) = (Arc::clone(&assoc), Arc::clone(shared));
        let lane = move || {
            deliver(&s, a.as_ref(), Direction::ToUpstream, &a.lanes[0], |b| {
                sent(a.upstream.send(b))
            });
        };
        spawn("to_upstream", Box::new(lane))
    };
    let to_client = {
        let (a, s, l) = (Arc::clone(&assoc), Arc::clone(shared), Arc::clone(listener));
        let lane = move || {
            deliver(&s, a.as_ref(), Direction::ToClient, &a.lanes[1], |b| {
                sent(l.send_to(b, a.client))
            });
        };
        spawn("to_client", Box::new(lane))
    };
    let threads = [receiver, to_upstream, to_client]
        .into_iter()
        .flatten()
        .collect();
    Some((assoc, threads))
}

fn receive_from_upstream(assoc: &Association, shared: &Shared) {
    let mut buf = vec![0u8; DATAGRAM_BYTES];
    while !shared.stopping() && !assoc.is_closed() {
        match assoc.upstream.recv(&mut buf) {
            Ok(n) => offer(shared, assoc, Direction::ToClient, &buf[..n]),
            // Timeouts, and the ICMP errors of an upstream not (yet) listening.
            Err(e)
                if matches!(
                    e.kind(),
                    ErrorKind::WouldBlock
                        | ErrorKind::TimedOut
                        | ErrorKind::Interrupted
                        | ErrorKind::ConnectionRefused
                        | ErrorKind::ConnectionReset
                ) => {}
            Err(_) => assoc.close(),
        }
    }
    shared.clock.ring();
}

fn sent(result: std::io::Result<usize>) -> Sent {
    match result {
        Ok(_) => Sent::Done,
        Err(_) => Sent::Failed,
    }
}
