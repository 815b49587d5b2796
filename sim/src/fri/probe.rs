//! A minimal FRI client on the shared codec: it answers each monitoring message
//! with a torque command (zero unless told otherwise). The system tests and the
//! benchmark drive the simulator with it; it is also a quick way to check that a
//! simulator is alive.

use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

use common::fri::{
    ClientCommand, IoDirection, IoValue, JointValues, MAX_DATAGRAM_LEN, MonitoringMessage,
};

pub struct Probe {
    socket: UdpSocket,
    sequence: u32,
    buf: [u8; MAX_DATAGRAM_LEN],
    /// Answers go here once a monitoring message has arrived.
    server: Option<SocketAddr>,
    pub torque: JointValues,
    /// Written to the hand's analog output with every command when set.
    pub hand: Option<(String, f64)>,
    pub bad_datagrams: u64,
}

impl Probe {
    /// Binds an ephemeral loopback port.
    pub fn bind() -> io::Result<Self> {
        Ok(Probe {
            socket: UdpSocket::bind("127.0.0.1:0")?,
            sequence: 0,
            buf: [0; MAX_DATAGRAM_LEN],
            server: None,
            torque: [0.0; 7],
            hand: None,
            bad_datagrams: 0,
        })
    }

    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// The next monitoring message, or `None` after `timeout`; undecodable datagrams are counted.
    pub fn receive(&mut self, timeout: Duration) -> io::Result<Option<MonitoringMessage>> {
        self.socket
            .set_read_timeout(Some(timeout.max(Duration::from_micros(1))))?;
        loop {
            match self.socket.recv_from(&mut self.buf) {
                Ok((n, from)) => match MonitoringMessage::decode(&self.buf[..n]) {
                    Ok(m) => {
                        self.server = Some(from);
                        return Ok(Some(m));
                    }
                    Err(_) => self.bad_datagrams += 1,
                },
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                    ) =>
                {
                    return Ok(None);
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// Answers `m` with the current torque (and hand output).
    pub fn answer(&mut self, m: &MonitoringMessage) -> io::Result<()> {
        let Some(server) = self.server else {
            return Ok(());
        };
        let q = m.measured_joint_position().copied().unwrap_or([0.0; 7]);
        self.sequence = self.sequence.wrapping_add(1);
        let mut cmd =
            ClientCommand::torque(self.sequence, m.header.sequence_counter, q, self.torque);
        if let Some((name, value)) = &self.hand {
            let io =
                IoValue::analog(name, IoDirection::Output, *value).map_err(io::Error::other)?;
            cmd = cmd.write_io(io).map_err(io::Error::other)?;
        }
        let n = cmd.encode(&mut self.buf).map_err(io::Error::other)?;
        self.socket.send_to(&self.buf[..n], server)?;
        Ok(())
    }

    /// Receives one message and answers it; `None` after `timeout`.
    pub fn serve_one(&mut self, timeout: Duration) -> io::Result<Option<MonitoringMessage>> {
        let m = self.receive(timeout)?;
        if let Some(m) = &m {
            self.answer(m)?;
        }
        Ok(m)
    }

    /// Sends raw bytes to the server (for fault injection).
    pub fn send_raw(&self, bytes: &[u8]) -> io::Result<()> {
        match self.server {
            Some(server) => self.socket.send_to(bytes, server).map(|_| ()),
            None => Ok(()),
        }
    }
}
