//! The edge's run-time machinery around the sans-IO controller: the RT thread
//! running the FRI loop, the sink thread feeding the recorder and the summary,
//! and the queues between them and the caller.

pub mod channels;
pub mod fri_loop;
pub mod histogram;
pub mod loopback;
pub mod overlay;
pub mod recorder;
pub mod replay;
pub mod sink;
pub mod summary;
pub mod transport;
pub mod watchdog;

use std::net::{Ipv4Addr, UdpSocket};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::geometry::TargetSet;
use common::model::RobotModel;
use crossbeam_utils::atomic::AtomicCell;

use crate::core::config::EdgeConfig;
use crate::core::cycle::{Cycle, EdgeError};
use crate::core::events::{CommandOrder, Event, TaskCommand};
use crate::core::params::Params;
use crate::runtime::fri_loop::{FriClient, FriLoop, LoopChannels, LoopReport};
use crate::runtime::recorder::{FlightRecorder, RecorderError, Topic};
use crate::runtime::summary::{Summary, SummaryBuilder};
use channels::{INBOUND_RING_CAPACITY, Inbound, LOG_RING_CAPACITY, Status, StatusCell};
use common::flight_log as proto;
use common::monitor::LinkState;
use common::priority::{RtGranted, RtRequest};
use sink::{Sink, SinkReport};
use tokio::sync::mpsc;
use transport::UdpTransport;
use watchdog::LinkBeat;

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
    Cycle(#[from] EdgeError),
}

/// The configuration texts a run started from; recorded so a log replays alone.
#[derive(Debug, Clone, Default)]
pub struct ConfigTexts {
    pub edge_toml: String,
    pub robot_toml: String,
    pub urdf: String,
}

pub struct RunSettings {
    /// The configuration the edge starts with (the file and the overlay), and
    /// its version: what a remote set starts from.
    pub params: Params,
    /// Where applied sets persist; `None`: they are not persisted.
    pub params_file: Option<PathBuf>,
    pub texts: ConfigTexts,
    pub model: RobotModel,
    /// 0 picks a free port.
    pub fri_port: u16,
    pub record: Option<PathBuf>,
    /// What the FRI loop's thread asks of the host.
    pub rt: RtRequest,
    /// Share of the controller's torques sent to the robot: 1 normally; 0 is
    /// a dry run, whose task rehearses ([`Cycle::rehearse`]).
    pub torque_scale: f64,
}

/// A started edge: the RT and sink threads run until [`Running::finish`].
/// What other threads (the Zenoh link) hold to steer a running edge: cheap to
/// clone, never blocks the RT thread (the lock guards only the producer end).
#[derive(Clone)]
pub struct Controls {
    inbound: Arc<Mutex<rtrb::Producer<Inbound>>>,
    status: StatusCell,
    link_beat: LinkBeat,
}

impl Controls {
    pub fn status(&self) -> Status {
        self.status.load()
    }

    fn push(&self, item: Inbound) -> Result<(), RuntimeError> {
        let mut inbound = self.inbound.lock().unwrap_or_else(|p| p.into_inner());
        inbound.push(item).map_err(|_| RuntimeError::InboundFull)
    }

    /// Targets for the next task; `ticket` (non-zero) comes back in the
    /// status's `targets_fate`.
    pub fn send_targets(&self, targets: TargetSet, ticket: u32) -> Result<(), RuntimeError> {
        self.push(Inbound::Targets {
            targets: Box::new(targets),
            ticket,
        })
    }

    /// Retuned parameters (from [`Params::set`]): applied between two steps and
    /// recorded with their version.
    pub fn send_config(&self, config: EdgeConfig, version: u64) -> Result<(), RuntimeError> {
        self.push(Inbound::Config {
            config: Box::new(config),
            version,
        })
    }

    pub fn send_command(&self, order: CommandOrder) -> Result<(), RuntimeError> {
        self.push(Inbound::Command(order))
    }

    /// Controls with no RT thread behind them: the inbound ring's far end and
    /// the status cell are the caller's, to play the RT thread in a test.
    pub fn detached() -> (Controls, rtrb::Consumer<Inbound>, StatusCell, LinkBeat) {
        let (tx, rx) = rtrb::RingBuffer::new(INBOUND_RING_CAPACITY);
        let status: StatusCell = Arc::new(AtomicCell::new(Status::default()));
        let beat = LinkBeat::default();
        let controls = Controls {
            inbound: Arc::new(Mutex::new(tx)),
            status: status.clone(),
            link_beat: beat.clone(),
        };
        (controls, rx, status, beat)
    }

    /// The link side's judgement of the station link, at every tick of its link
    /// watch: the RT thread's watchdog holds as LOST when these stop.
    pub fn beat_link(&self, state: LinkState) {
        self.link_beat.beat(state);
    }
}

/// An event as the sink forwards it: the cycle and robot time it happened at.
pub type ForwardedEvent = (u64, u64, Event);

/// Events kept for a link that has not attached yet; beyond, they are dropped
/// (the flight log keeps them all).
pub const EVENT_FORWARD_CAPACITY: usize = 4096;

/// The link's end of the events the sink thread forwards: a tokio channel, so
/// the link's task awaits it, which the sink thread fills without a runtime.
pub type EventReceiver = mpsc::Receiver<ForwardedEvent>;

pub struct Running {
    port: u16,
    controls: Controls,
    events: Option<EventReceiver>,
    status: StatusCell,
    stop: Arc<AtomicBool>,
    sink_done: Arc<AtomicBool>,
    rt: JoinHandle<(RtGranted, LoopReport)>,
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

/// The queues and the sink of one run, before any thread takes them.
struct Wiring {
    edge: Cycle,
    channels: LoopChannels,
    controls: Controls,
    status: StatusCell,
    sink: Sink,
    events: EventReceiver,
    counter_installed: bool,
}

impl Wiring {
    fn new(settings: RunSettings) -> Result<Wiring, RuntimeError> {
        let dry_run = settings.torque_scale == 0.0;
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
                        params_toml: settings.params.overlay_toml(),
                        dry_run,
                    },
                )?;
                Some(r)
            }
            None => None,
        };
        // Probe before the RT side counts, so the probe's own count is not mixed in.
        let counter_installed = common::alloc_count::counter_installed();
        let mut edge = Cycle::new(settings.params.config(), settings.model)?;
        if dry_run {
            edge.rehearse();
        }
        let (log_tx, log_rx) = rtrb::RingBuffer::new(LOG_RING_CAPACITY);
        let (inbound_tx, inbound_rx) = rtrb::RingBuffer::new(INBOUND_RING_CAPACITY);
        let status: StatusCell = Arc::new(AtomicCell::new(Status {
            config_version: settings.params.version(),
            ..Status::default()
        }));
        let (events_tx, events_rx) = mpsc::channel(EVENT_FORWARD_CAPACITY);
        let sink = Sink::new(
            log_rx,
            recorder,
            SummaryBuilder::default()
                .with_position_limits(settings.params.config().safety.position_limits),
            settings.params.config().clone(),
            events_tx,
        );
        let link_beat = LinkBeat::default();
        Ok(Wiring {
            edge,
            channels: LoopChannels {
                inbound: inbound_rx,
                log: log_tx,
                status: status.clone(),
                link_beat: link_beat.clone(),
            },
            controls: Controls {
                inbound: Arc::new(Mutex::new(inbound_tx)),
                status: status.clone(),
                link_beat,
            },
            status,
            sink,
            events: events_rx,
            counter_installed,
        })
    }
}

fn report(
    loop_report: LoopReport,
    sink: SinkReport,
    counter_installed: bool,
    rt: Option<RtGranted>,
) -> RunReport {
    let outcome = loop_report.edge.outcome().map(|o| o.name());
    let mut summary = sink.summary.finish(
        outcome.unwrap_or("unfinished").to_string(),
        &loop_report.step_time,
        &loop_report.answer_latency,
        counter_installed.then_some(loop_report.allocations_in_step),
        loop_report.counters,
    );
    summary.torques = loop_report.torques;
    summary.rt = rt;
    RunReport {
        summary,
        outcome,
        recorder_error: sink.recorder_error,
    }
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
        let (request, torque_scale) = (settings.rt, settings.torque_scale);
        let controller = settings.params.config().fri.controller;
        let w = Wiring::new(settings)?;
        let stop = Arc::new(AtomicBool::new(false));
        let sink_done = Arc::new(AtomicBool::new(false));
        let transport = UdpTransport::new(socket, controller).map_err(RuntimeError::Socket)?;
        let fri = FriLoop::new(transport, w.edge, w.channels, stop.clone())
            .with_torque_scale(torque_scale);
        let port = fri.port();
        let done = sink_done.clone();
        let sink = w.sink;
        let sink = std::thread::Builder::new()
            .name("edge-recorder".into())
            .spawn(move || sink.run(done))
            .map_err(|e| RuntimeError::Spawn("recorder", e))?;
        let rt = std::thread::Builder::new()
            .name("edge-rt".into())
            .spawn(move || {
                let granted = common::priority::apply(&request);
                for warning in &granted.warnings {
                    eprintln!("edge: {warning}");
                }
                (granted, fri.run())
            })
            .map_err(|e| RuntimeError::Spawn("RT", e))?;
        Ok(Running {
            port,
            controls: w.controls,
            events: Some(w.events),
            status: w.status,
            stop,
            sink_done,
            rt,
            sink,
            counter_installed: w.counter_installed,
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

    pub fn controls(&self) -> Controls {
        self.controls.clone()
    }

    /// Every event from the start of the run on, once (for the Zenoh link).
    pub fn take_events(&mut self) -> Option<EventReceiver> {
        self.events.take()
    }

    pub fn send_targets(&mut self, targets: TargetSet) -> Result<(), RuntimeError> {
        self.controls.send_targets(targets, 0)
    }

    /// Retuned parameters (from [`Params::set`]): applied between two steps and
    /// recorded with their version.
    pub fn send_config(&mut self, config: EdgeConfig, version: u64) -> Result<(), RuntimeError> {
        self.controls.send_config(config, version)
    }

    /// A local command (`--once`): no ticket, no expiry.
    pub fn send_command(&mut self, command: TaskCommand) -> Result<(), RuntimeError> {
        self.controls.send_command(CommandOrder::local(command))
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
        let (granted, loop_report) = self.rt.join().map_err(|_| RuntimeError::Panicked("RT"))?;
        self.sink_done.store(true, Ordering::Release);
        let sink = self
            .sink
            .join()
            .map_err(|_| RuntimeError::Panicked("recorder"))?;
        Ok(report(
            loop_report,
            sink,
            self.counter_installed,
            Some(granted),
        ))
    }
}

/// The same edge with no threads and no socket: the caller hands it each FRI
/// datagram and drains its log, in one thread, in lockstep with whatever plays
/// the controller (the evaluation runs the simulator this way).
pub struct Lockstep {
    fri: FriClient,
    sink: Sink,
    controls: Controls,
    events: EventReceiver,
    counter_installed: bool,
}

impl Lockstep {
    pub fn new(settings: RunSettings) -> Result<Lockstep, RuntimeError> {
        let torque_scale = settings.torque_scale;
        let w = Wiring::new(settings)?;
        Ok(Lockstep {
            fri: FriClient::new(w.edge, w.channels, 0).with_torque_scale(torque_scale),
            sink: w.sink,
            controls: w.controls,
            events: w.events,
            counter_installed: w.counter_installed,
        })
    }

    /// One monitoring datagram: the answer's bytes (empty when nothing is sent).
    /// The answer counts as on time: in lockstep the controller waits for it.
    pub fn receive(&mut self, datagram: &[u8]) -> &[u8] {
        match self.fri.receive(datagram) {
            Some(stepped) if stepped.answer_len > 0 => {
                self.fri.answered(Duration::ZERO, stepped.period);
                self.fri.answer(&stepped)
            }
            _ => &[],
        }
    }

    /// Feeds the summary and the flight log with what the steps did, and
    /// returns the events since the last call (what the link publishes).
    pub fn drain(&mut self) -> impl Iterator<Item = ForwardedEvent> + '_ {
        self.sink.drain();
        std::iter::from_fn(|| self.events.try_recv().ok())
    }

    pub fn controls(&self) -> &Controls {
        &self.controls
    }

    pub fn status(&self) -> Status {
        self.controls.status()
    }

    /// Finishes the flight log and builds the summary.
    pub fn finish(self) -> RunReport {
        let sink = self.sink.finish();
        report(self.fri.finish(), sink, self.counter_installed, None)
    }
}
