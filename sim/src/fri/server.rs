//! The UDP shell around [`Simulation`]: sends each monitoring message to the
//! client, collects commands from whoever sends valid ones, and decides by its
//! clock whether the answer was on time. Bad datagrams are counted and dropped.

use std::io::ErrorKind;
use std::net::{SocketAddr, UdpSocket};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use common::fri::{CommandMessage, MAX_DATAGRAM_LEN};

use crate::config::FriConfig;
use crate::fri::session::Answer;
use crate::fri::simulation::{CommandFit, Simulation};

/// How robot time relates to wall time.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Speed {
    /// One send period of robot time per send period of wall time.
    Realtime,
    /// Lockstep: the next cycle starts as soon as the client has answered.
    Max,
}

/// Called after every cycle; returning an error ends the run.
pub trait Observer {
    fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()>;
}

#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    #[error("cannot bind the FRI socket to {addr}: {source}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    #[error("FRI socket: {0}")]
    Socket(#[from] std::io::Error),
    #[error("encoding a monitoring message: {0}")]
    Encode(#[from] common::fri::FriError),
    #[error("{0:#}")]
    Observer(anyhow::Error),
}

/// Why the run loop stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The scenario's end time.
    Finished,
    /// The stop flag (Ctrl-C).
    Interrupted,
}

pub struct Server {
    socket: UdpSocket,
    client: SocketAddr,
    speed: Speed,
    late_after: Duration,
    lockstep_wait: Duration,
}

impl Server {
    pub fn bind(cfg: &FriConfig, client: SocketAddr, speed: Speed) -> Result<Self, ServerError> {
        let socket = UdpSocket::bind(&cfg.bind).map_err(|source| ServerError::Bind {
            addr: cfg.bind.clone(),
            source,
        })?;
        Ok(Server {
            socket,
            client,
            speed,
            late_after: Duration::from_secs_f64(cfg.late_after_ms * 1e-3),
            lockstep_wait: Duration::from_secs_f64(cfg.lockstep_wait_ms * 1e-3),
        })
    }

    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.socket.local_addr()
    }

    /// Runs cycles until the scenario ends or `stop` is set.
    pub fn run(
        &self,
        sim: &mut Simulation,
        stop: &Arc<AtomicBool>,
        observer: &mut dyn Observer,
    ) -> Result<Stop, ServerError> {
        let period = Duration::from_millis(u64::from(sim.period_ms()));
        let mut tx = [0u8; MAX_DATAGRAM_LEN];
        let mut rx = [0u8; MAX_DATAGRAM_LEN];
        // When this cycle's monitoring message is due.
        let mut due = Instant::now();
        while !sim.finished() {
            if stop.load(Ordering::Relaxed) {
                return Ok(Stop::Interrupted);
            }
            let len = sim.monitoring_message().encode(&mut tx)?;
            if self.socket.send_to(&tx[..len], self.client).is_err() {
                sim.counters.send_errors += 1;
            }
            let sent = Instant::now();
            let next = due + period;
            // Far behind (a stalled machine): the schedule restarts from now.
            let next = if next + period * 10 < sent {
                sent + period
            } else {
                next
            };
            let deadline = match self.speed {
                // The client always has a whole period from the send: a simulator
                // running behind its schedule must not count its own lateness as
                // the client's missed answers.
                Speed::Realtime => next.max(sent + period),
                Speed::Max => sent + self.lockstep_wait,
            };
            let answer = self.collect(sim, &mut rx, sent, deadline)?;
            // The physics runs as soon as the answer is in, so the whole period is
            // shared between the client's latency and the simulator's own work.
            sim.finish_cycle(answer);
            observer.after_cycle(sim).map_err(ServerError::Observer)?;
            if self.speed == Speed::Realtime {
                if let Some(rest) = next.checked_duration_since(Instant::now()) {
                    std::thread::sleep(rest);
                }
            }
            due = next;
        }
        Ok(Stop::Finished)
    }

    /// Receives until the first answer to this cycle or the deadline.
    fn collect(
        &self,
        sim: &mut Simulation,
        rx: &mut [u8],
        sent: Instant,
        deadline: Instant,
    ) -> Result<Answer, ServerError> {
        loop {
            let now = Instant::now();
            let Some(remaining) = deadline
                .checked_duration_since(now)
                .filter(|d| !d.is_zero())
            else {
                return Ok(Answer::Missed);
            };
            self.socket.set_read_timeout(Some(remaining))?;
            match self.socket.recv_from(rx) {
                Ok((n, _from)) => match CommandMessage::decode(&rx[..n]) {
                    Ok(cmd) => {
                        if sim.handle_command(&cmd) == CommandFit::Current {
                            let on_time =
                                self.speed == Speed::Max || sent.elapsed() <= self.late_after;
                            return Ok(if on_time {
                                Answer::OnTime
                            } else {
                                Answer::Late
                            });
                        }
                    }
                    Err(_) => sim.counters.bad_datagrams += 1,
                },
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {
                    return Ok(Answer::Missed);
                }
                // ICMP errors from an earlier send surface here; the next cycle sends again.
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::ConnectionRefused | ErrorKind::ConnectionReset
                    ) =>
                {
                    sim.counters.send_errors += 1;
                }
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e.into()),
            }
        }
    }
}
