//! The edge's run-time machinery around the sans-IO controller: the RT thread
//! running the FRI loop, the sink thread feeding the recorder and the summary,
//! and the queues between them and the caller.

pub mod channels;
pub mod cli;
pub mod histogram;
pub mod sink;

use std::net::{Ipv4Addr, UdpSocket};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::geometry::TargetSet;
use common::model::RobotModel;
use crossbeam_utils::atomic::AtomicCell;

use crate::config::EdgeConfig;
use crate::cycle::{Edge, EdgeError, TaskCommand};
use crate::fri_loop::{FriLoop, LoopChannels, LoopReport};
use crate::recorder::{FlightRecorder, RecorderError, Topic, proto};
use crate::summary::{Summary, SummaryBuilder};
use channels::{INBOUND_RING_CAPACITY, Inbound, LOG_RING_CAPACITY, Status, StatusCell};
use sink::{Sink, SinkReport};

#[derive(Debug, thiserror::Error)]
pub enum RuntimeError {
    #[error("cannot bind the FRI port {port}: {source}")]
    Bind { port: u16, source: std::io::Error },
    #[error("FRI socket: {0}")]
    Socket(std::io::Error),
    #[error("cannot start the {0} thread: {1}")]
    Spawn(&'static str, std::io::Error),
    #[error("the {0} thread panicked")]
    Panicked(&'static str),
    #[error("the controller's inbound queue is full")]
    InboundFull,
    #[error(transparent)]
    Recorder(#[from] RecorderError),
    #[error(transparent)]
    Edge(#[from] EdgeError),
}

/// The configuration texts a run started from; recorded so a log replays alone.
#[derive(Debug, Clone, Default)]
pub struct ConfigTexts {
    pub edge_toml: String,
    pub robot_toml: String,
    pub urdf: String,
}

pub struct RunSettings {
    pub config: EdgeConfig,
    pub texts: ConfigTexts,
    pub model: RobotModel,
    /// 0 picks a free port.
    pub fri_port: u16,
    pub record: Option<PathBuf>,
}

/// A started edge: the RT and sink threads run until [`Running::finish`].
pub struct Running {
    port: u16,
    inbound: rtrb::Producer<Inbound>,
    status: StatusCell,
    stop: Arc<AtomicBool>,
    sink_done: Arc<AtomicBool>,
    rt: JoinHandle<LoopReport>,
    sink: JoinHandle<SinkReport>,
    counter_installed: bool,
}

/// How a run ended.
pub struct RunReport {
    pub summary: Summary,
    /// "done", a failure, or `None` when the task never ended.
    pub outcome: Option<&'static str>,
    pub recorder_error: Option<RecorderError>,
}

impl Running {
    pub fn start(settings: RunSettings) -> Result<Running, RuntimeError> {
        let socket =
            UdpSocket::bind((Ipv4Addr::UNSPECIFIED, settings.fri_port)).map_err(|source| {
                RuntimeError::Bind {
                    port: settings.fri_port,
                    source,
                }
            })?;
        let recorder = match &settings.record {
            Some(path) => {
                let mut r = FlightRecorder::create(path)?;
                let texts = &settings.texts;
                r.write(
                    Topic::Config,
                    0,
                    &proto::Config {
                        edge_toml: texts.edge_toml.clone(),
                        robot_toml: texts.robot_toml.clone(),
                        urdf: texts.urdf.clone(),
                    },
                )?;
                Some(r)
            }
            None => None,
        };
        // Probe before the RT thread counts, so the probe's own count is not mixed in.
        let counter_installed = common::alloc_count::counter_installed();
        let edge = Edge::new(&settings.config, settings.model)?;
        let (log_tx, log_rx) = rtrb::RingBuffer::new(LOG_RING_CAPACITY);
        let (inbound_tx, inbound_rx) = rtrb::RingBuffer::new(INBOUND_RING_CAPACITY);
        let status: StatusCell = Arc::new(AtomicCell::new(Status::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let sink_done = Arc::new(AtomicBool::new(false));
        let fri = FriLoop::new(
            socket,
            edge,
            LoopChannels {
                inbound: inbound_rx,
                log: log_tx,
                status: status.clone(),
                stop: stop.clone(),
            },
        )
        .map_err(RuntimeError::Socket)?;
        let port = fri.port();
        let sink = Sink::new(log_rx, recorder, SummaryBuilder::default());
        let done = sink_done.clone();
        let sink = std::thread::Builder::new()
            .name("edge-recorder".into())
            .spawn(move || sink.run(done))
            .map_err(|e| RuntimeError::Spawn("recorder", e))?;
        let rt = std::thread::Builder::new()
            .name("edge-rt".into())
            .spawn(move || fri.run())
            .map_err(|e| RuntimeError::Spawn("RT", e))?;
        Ok(Running {
            port,
            inbound: inbound_tx,
            status,
            stop,
            sink_done,
            rt,
            sink,
            counter_installed,
        })
    }

    /// The bound FRI port.
    pub fn port(&self) -> u16 {
        self.port
    }

    pub fn status(&self) -> Status {
        self.status.load()
    }

    /// Setting this flag ends the run (e.g. from a Ctrl-C handler).
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    pub fn send_targets(&mut self, targets: TargetSet) -> Result<(), RuntimeError> {
        self.inbound
            .push(Inbound::Targets(Box::new(targets)))
            .map_err(|_| RuntimeError::InboundFull)
    }

    pub fn send_command(&mut self, command: TaskCommand) -> Result<(), RuntimeError> {
        self.inbound
            .push(Inbound::Command(command))
            .map_err(|_| RuntimeError::InboundFull)
    }

    /// Waits until the task ends (when `until_outcome`), the stop flag is set, or
    /// `timeout` passes, whichever comes first; `on_state` sees every FSM state
    /// change.
    pub fn wait(
        &self,
        until_outcome: bool,
        timeout: Option<Duration>,
        mut on_state: impl FnMut(&Status),
    ) {
        let started = Instant::now();
        let mut last_state = "";
        while !self.stop.load(Ordering::Relaxed) {
            let status = self.status();
            if status.fsm_state != last_state {
                last_state = status.fsm_state;
                on_state(&status);
            }
            if until_outcome && status.outcome.is_some() {
                return;
            }
            if timeout.is_some_and(|t| started.elapsed() >= t) {
                return;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// Stops both threads, finishes the flight log and builds the summary.
    pub fn finish(self) -> Result<RunReport, RuntimeError> {
        self.stop.store(true, Ordering::Relaxed);
        let report = self.rt.join().map_err(|_| RuntimeError::Panicked("RT"))?;
        self.sink_done.store(true, Ordering::Release);
        let sink = self
            .sink
            .join()
            .map_err(|_| RuntimeError::Panicked("recorder"))?;
        let outcome = report.edge.outcome().map(|o| o.name());
        let summary = sink.summary.finish(
            outcome.unwrap_or("unfinished").to_string(),
            &report.step_time,
            &report.answer_latency,
            self.counter_installed.then_some(report.allocations_in_step),
            report.counters,
        );
        Ok(RunReport {
            summary,
            outcome,
            recorder_error: sink.recorder_error,
        })
    }
}
