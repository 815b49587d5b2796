//! How FRI datagrams reach the RT loop and how its answers leave: the
//! [`FriTransport`] trait, over the UDP socket the robot controller talks to
//! ([`UdpTransport`]) or in memory ([`memory_link`], for tests that play the
//! controller without a socket). Neither allocates per datagram: the in-memory
//! one moves fixed-size [`Datagram`]s through channels sized up front.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::time::Duration;

use common::fri::MAX_DATAGRAM_LEN;

use crate::core::config::fri::ControllerAddress;

/// How long one receive waits before the loop checks for a stop request.
pub const RECEIVE_TIMEOUT: Duration = Duration::from_millis(50);

/// Datagrams the in-memory link holds each way: far more than a loop that
/// answers every datagram before the next is ever behind.
pub const MEMORY_LINK_CAPACITY: usize = 64;

/// What the FRI loop receives datagrams from and answers through.
pub trait FriTransport {
    /// Waits up to [`RECEIVE_TIMEOUT`] for the next datagram and copies it into
    /// `buf` (cut to its length, as UDP does): its length, or `None` when none
    /// came in time.
    fn receive(&mut self, buf: &mut [u8]) -> io::Result<Option<usize>>;

    /// Sends `datagram` to whoever sent the last datagram received.
    fn answer(&mut self, datagram: &[u8]) -> io::Result<()>;

    /// The UDP port the controller sends to, for the status; 0 when there is none.
    fn port(&self) -> u16;

    /// Datagrams dropped so far because they came from another sender than the
    /// controller.
    fn foreign(&self) -> u64;
}

/// The bound FRI socket: datagrams from the controller's address only; answers
/// go back to the sender of the last datagram.
pub struct UdpTransport {
    socket: UdpSocket,
    controller: ControllerAddress,
    peer: Option<SocketAddr>,
    port: u16,
    foreign: u64,
}

impl UdpTransport {
    pub fn new(socket: UdpSocket, controller: ControllerAddress) -> io::Result<Self> {
        socket.set_read_timeout(Some(RECEIVE_TIMEOUT))?;
        let port = socket.local_addr()?.port();
        Ok(UdpTransport {
            socket,
            controller,
            peer: None,
            port,
            foreign: 0,
        })
    }
}

impl FriTransport for UdpTransport {
    fn receive(&mut self, buf: &mut [u8]) -> io::Result<Option<usize>> {
        match self.socket.recv_from(buf) {
            Ok((_, from)) if !self.controller.accepts(from.ip()) => {
                self.foreign += 1;
                Ok(None)
            }
            Ok((len, from)) => {
                self.peer = Some(from);
                Ok(Some(len))
            }
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                Ok(None)
            }
            Err(e) => Err(e),
        }
    }

    fn answer(&mut self, datagram: &[u8]) -> io::Result<()> {
        let peer = self.peer.ok_or(io::ErrorKind::NotConnected)?;
        self.socket.send_to(datagram, peer).map(|_| ())
    }

    fn port(&self) -> u16 {
        self.port
    }

    fn foreign(&self) -> u64 {
        self.foreign
    }
}

/// One datagram by value, up to FRI's largest.
#[derive(Clone, Copy)]
pub struct Datagram {
    len: usize,
    bytes: [u8; MAX_DATAGRAM_LEN],
}

impl Datagram {
    /// `None` when `bytes` is longer than [`MAX_DATAGRAM_LEN`].
    pub fn new(bytes: &[u8]) -> Option<Self> {
        let mut datagram = Datagram {
            len: bytes.len(),
            bytes: [0; MAX_DATAGRAM_LEN],
        };
        datagram
            .bytes
            .get_mut(..bytes.len())?
            .copy_from_slice(bytes);
        Some(datagram)
    }

    pub fn bytes(&self) -> &[u8] {
        &self.bytes[..self.len]
    }
}

/// The loop's end of an in-memory FRI connection.
pub struct MemoryTransport {
    inbound: Receiver<Datagram>,
    outbound: SyncSender<Datagram>,
}

/// The controller's end of an in-memory FRI connection.
pub struct MemoryController {
    to_loop: SyncSender<Datagram>,
    from_loop: Receiver<Datagram>,
}

/// An in-memory FRI connection: the loop's end and the controller's.
pub fn memory_link() -> (MemoryTransport, MemoryController) {
    let (to_loop, inbound) = mpsc::sync_channel(MEMORY_LINK_CAPACITY);
    let (outbound, from_loop) = mpsc::sync_channel(MEMORY_LINK_CAPACITY);
    (
        MemoryTransport { inbound, outbound },
        MemoryController { to_loop, from_loop },
    )
}

impl FriTransport for MemoryTransport {
    fn receive(&mut self, buf: &mut [u8]) -> io::Result<Option<usize>> {
        match self.inbound.recv_timeout(RECEIVE_TIMEOUT) {
            Ok(datagram) => {
                let len = datagram.len.min(buf.len());
                buf[..len].copy_from_slice(&datagram.bytes[..len]);
                Ok(Some(len))
            }
            Err(RecvTimeoutError::Timeout) => Ok(None),
            // A controller that hung up is silent, as a UDP peer that went away;
            // waiting the timeout out keeps the loop from spinning.
            Err(RecvTimeoutError::Disconnected) => {
                std::thread::sleep(RECEIVE_TIMEOUT);
                Ok(None)
            }
        }
    }

    fn answer(&mut self, datagram: &[u8]) -> io::Result<()> {
        let datagram = Datagram::new(datagram).ok_or(io::ErrorKind::InvalidInput)?;
        self.outbound.try_send(datagram).map_err(refused)
    }

    fn port(&self) -> u16 {
        0
    }

    fn foreign(&self) -> u64 {
        0
    }
}

impl MemoryController {
    /// Hands the loop a datagram; refused when it is longer than
    /// [`MAX_DATAGRAM_LEN`], the loop is [`MEMORY_LINK_CAPACITY`] behind or gone.
    pub fn send(&self, bytes: &[u8]) -> io::Result<()> {
        let datagram = Datagram::new(bytes).ok_or(io::ErrorKind::InvalidInput)?;
        self.to_loop.try_send(datagram).map_err(refused)
    }

    /// The loop's next answer, or `None` when none comes within `timeout`.
    pub fn answer(&self, timeout: Duration) -> Option<Datagram> {
        self.from_loop.recv_timeout(timeout).ok()
    }
}

fn refused(e: TrySendError<Datagram>) -> io::Error {
    match e {
        TrySendError::Full(_) => io::ErrorKind::WouldBlock.into(),
        TrySendError::Disconnected(_) => io::ErrorKind::BrokenPipe.into(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_datagram_crosses_the_memory_link_both_ways_and_is_cut_to_the_buffer() {
        let (mut transport, controller) = memory_link();
        controller.send(&[1, 2, 3, 4]).expect("queued");
        let mut buf = [0u8; 3];
        assert_eq!(transport.receive(&mut buf).expect("received"), Some(3));
        assert_eq!(buf, [1, 2, 3]);
        transport.answer(&[9, 8]).expect("answered");
        let answer = controller
            .answer(Duration::from_secs(1))
            .expect("an answer");
        assert_eq!(answer.bytes(), [9, 8]);
    }

    #[test]
    fn too_long_a_datagram_is_refused_and_silence_is_none() {
        let (mut transport, controller) = memory_link();
        let err = controller
            .send(&[0; MAX_DATAGRAM_LEN + 1])
            .expect_err("longer than FRI's largest");
        assert_eq!(err.kind(), io::ErrorKind::InvalidInput);
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        assert_eq!(transport.receive(&mut buf).expect("a timeout"), None);
    }

    #[test]
    fn a_udp_answer_goes_to_the_last_sender() {
        let edge = UdpSocket::bind("127.0.0.1:0").expect("bind");
        let mut transport = UdpTransport::new(edge, ControllerAddress::Any).expect("the transport");
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        assert!(
            transport.answer(&[1]).is_err(),
            "answered before anyone sent"
        );
        let controller = UdpSocket::bind("127.0.0.1:0").expect("bind");
        controller
            .set_read_timeout(Some(Duration::from_secs(1)))
            .expect("timeout");
        controller
            .send_to(&[5, 6], ("127.0.0.1", transport.port()))
            .expect("sent");
        assert_eq!(transport.receive(&mut buf).expect("received"), Some(2));
        transport.answer(&[7]).expect("answered");
        let mut back = [0u8; 8];
        let (len, _) = controller.recv_from(&mut back).expect("the answer");
        assert_eq!(&back[..len], [7]);
    }

    #[test]
    fn only_the_controllers_datagrams_are_received_the_rest_counted() {
        let edge = UdpSocket::bind("127.0.0.1:0").expect("bind");
        let controller = ControllerAddress::Only("127.0.0.1".parse().expect("an address"));
        let mut transport = UdpTransport::new(edge, controller).expect("the transport");
        let port = transport.port();
        // Another host, as loopback can stand one in: any 127/8 source.
        let stranger = UdpSocket::bind("127.0.0.2:0").expect("bind 127.0.0.2");
        stranger
            .send_to(&[1, 2, 3], ("127.0.0.1", port))
            .expect("sent");
        let mut buf = [0u8; MAX_DATAGRAM_LEN];
        assert_eq!(transport.receive(&mut buf).expect("dropped"), None);
        assert_eq!(transport.foreign(), 1);
        assert!(transport.answer(&[1]).is_err(), "the stranger was answered");
        let robot = UdpSocket::bind("127.0.0.1:0").expect("bind");
        robot.send_to(&[5, 6], ("127.0.0.1", port)).expect("sent");
        assert_eq!(transport.receive(&mut buf).expect("received"), Some(2));
        assert_eq!(transport.foreign(), 1);
    }
}
