//! A userspace TCP proxy that can cut the link: while cut, every connection
//! through it is closed and new ones are refused, as a dead WAN link looks to
//! both ends; restored, it forwards again and the peers reconnect by themselves.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use anyhow::{Context, Result};

/// How often blocked threads look at the cut and stop flags.
const POLL: Duration = Duration::from_millis(20);

struct ProxyState {
    cut: AtomicBool,
    stop: AtomicBool,
    /// Both halves of every live connection, to close them at a cut.
    open: Mutex<Vec<TcpStream>>,
    bytes: AtomicU64,
}

pub struct TcpProxy {
    port: u16,
    shared: Arc<ProxyState>,
    acceptor: Option<JoinHandle<()>>,
}

impl TcpProxy {
    /// Listens on a free loopback port and forwards to `target`.
    pub fn start(target: SocketAddr) -> Result<TcpProxy> {
        let listener = TcpListener::bind("127.0.0.1:0").context("binding the proxy")?;
        listener.set_nonblocking(true)?;
        let port = listener.local_addr()?.port();
        let shared = Arc::new(ProxyState {
            cut: AtomicBool::new(false),
            stop: AtomicBool::new(false),
            open: Mutex::new(Vec::new()),
            bytes: AtomicU64::new(0),
        });
        let s = shared.clone();
        let acceptor = std::thread::spawn(move || accept(listener, target, s));
        Ok(TcpProxy {
            port,
            shared,
            acceptor: Some(acceptor),
        })
    }

    pub fn port(&self) -> u16 {
        self.port
    }

    /// Bytes forwarded either way so far.
    pub fn bytes(&self) -> u64 {
        self.shared.bytes.load(Ordering::Relaxed)
    }

    /// Closes every connection and refuses new ones until [`TcpProxy::restore`].
    pub fn cut(&self) {
        self.shared.cut.store(true, Ordering::SeqCst);
        let mut open = self.shared.open.lock().unwrap_or_else(|p| p.into_inner());
        for stream in open.drain(..) {
            let _ = stream.shutdown(Shutdown::Both);
        }
    }

    pub fn restore(&self) {
        self.shared.cut.store(false, Ordering::SeqCst);
    }
}

impl Drop for TcpProxy {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.cut();
        if let Some(a) = self.acceptor.take() {
            let _ = a.join();
        }
    }
}

fn accept(listener: TcpListener, target: SocketAddr, shared: Arc<ProxyState>) {
    while !shared.stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((client, _)) => {
                if shared.cut.load(Ordering::SeqCst) {
                    drop(client);
                    continue;
                }
                let Ok(server) = TcpStream::connect_timeout(&target, Duration::from_secs(2)) else {
                    continue;
                };
                let _ = client.set_nonblocking(false);
                let halves = [&client, &server].map(|s| s.try_clone());
                if let [Ok(c), Ok(s)] = halves {
                    let mut open = shared.open.lock().unwrap_or_else(|p| p.into_inner());
                    open.push(c);
                    open.push(s);
                }
                pipe(&client, &server, &shared);
                pipe(&server, &client, &shared);
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => std::thread::sleep(POLL),
            Err(_) => std::thread::sleep(POLL),
        }
    }
}

/// Copies `from` into `to` on its own thread until either end closes.
fn pipe(from: &TcpStream, to: &TcpStream, shared: &Arc<ProxyState>) {
    let (Ok(mut from), Ok(mut to)) = (from.try_clone(), to.try_clone()) else {
        return;
    };
    let shared = shared.clone();
    std::thread::spawn(move || {
        let _ = from.set_read_timeout(Some(POLL * 5));
        let mut buf = [0u8; 16 * 1024];
        loop {
            if shared.stop.load(Ordering::SeqCst) {
                break;
            }
            match from.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => {
                    // Counted before the write so that a peer that has read the
                    // bytes also sees them counted.
                    shared.bytes.fetch_add(n as u64, Ordering::Relaxed);
                    if to.write_all(&buf[..n]).is_err() {
                        break;
                    }
                }
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(_) => break,
            }
        }
        let _ = to.shutdown(Shutdown::Both);
        let _ = from.shutdown(Shutdown::Both);
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn forwards_and_a_cut_closes_and_refuses() -> Result<()> {
        let server = TcpListener::bind("127.0.0.1:0")?;
        let addr = server.local_addr()?;
        std::thread::spawn(move || {
            for mut s in server.incoming().map_while(Result::ok) {
                std::thread::spawn(move || {
                    let mut buf = [0u8; 64];
                    while let Ok(n) = s.read(&mut buf) {
                        if n == 0 || s.write_all(&buf[..n]).is_err() {
                            break;
                        }
                    }
                });
            }
        });
        let proxy = TcpProxy::start(addr)?;
        let mut c = TcpStream::connect(("127.0.0.1", proxy.port()))?;
        c.set_read_timeout(Some(Duration::from_secs(5)))?;
        c.write_all(b"ping")?;
        let mut back = [0u8; 4];
        c.read_exact(&mut back)?;
        assert_eq!(&back, b"ping");

        proxy.cut();
        let mut one = [0u8; 1];
        // The open connection is closed: a read ends (0 bytes or an error).
        assert!(!matches!(c.read(&mut one), Ok(1)));
        // A new one is accepted by the kernel, then closed by the proxy.
        let mut d = TcpStream::connect(("127.0.0.1", proxy.port()))?;
        d.set_read_timeout(Some(Duration::from_secs(5)))?;
        let _ = d.write_all(b"x");
        assert!(!matches!(d.read(&mut one), Ok(1)));

        proxy.restore();
        let mut e = TcpStream::connect(("127.0.0.1", proxy.port()))?;
        e.set_read_timeout(Some(Duration::from_secs(5)))?;
        e.write_all(b"pong")?;
        e.read_exact(&mut back)?;
        assert_eq!(&back, b"pong");
        assert!(proxy.bytes() >= 16);
        Ok(())
    }
}
