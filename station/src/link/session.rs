//! The station's Zenoh side: one session to one edge. Subscriptions feed the
//! sans-IO [`EdgeMirror`]; requests go to the edge's queryables with a timeout and
//! retries that reuse the request id; a supervising station also declares its
//! liveliness token and publishes its heartbeat. What arrives is handed to a
//! recorder thread over a channel, so no Zenoh callback ever waits on the disk.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use common::cli::CommonArgs;
use common::cloud::expand;
use common::geometry::TargetSet;
use common::link::{self, LinkError, Role};
use common::wire::keys::{self, InvalidRobotId, RobotId};
use common::wire::{
    self, Ack, CommandRequest, EdgeEvent, EdgeState, EventHistory, Heartbeat, ParamValue,
    ParamsRequest, ReducedCloud, SequenceReport, TargetsRequest, TaskCommandKind, WireError,
    WireMessage,
};
use nalgebra::{Quaternion, UnitQuaternion};
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::ConsolidationMode;
use zenoh::sample::{Sample, SampleKind};
use zenoh::{Session, Wait};

use crate::link::config::LinkConfig;
use crate::link::record::{FLUSH_INTERVAL, RecordError, StationRecorder};
use crate::model::mirror::{Applied, EdgeMirror};
use crate::model::snapshot;

pub const STATE_TOPIC: &str = "/edge/state";
pub const EVENTS_TOPIC: &str = "/edge/events";
pub const CAMERA_TOPIC: &str = "/camera/reduced";
pub const SNAPSHOT_TOPIC: &str = "/camera/snapshot";
pub const TARGETS_TOPIC: &str = "/station/targets";
pub const COMMANDS_TOPIC: &str = "/station/commands";
pub const ACKS_TOPIC: &str = "/station/acks";
pub const SEQUENCE_TOPIC: &str = "/station/sequence";

/// An unchanged sequence report goes to the edge again after this long.
const SEQUENCE_REPEAT: Duration = Duration::from_secs(1);

/// The station's monotonic clock: ns since the station started. Heartbeats
/// carry it and the edge echoes it, so round trips need no synchronised clocks.
#[derive(Debug, Clone, Copy)]
pub struct StationClock(Instant);

impl StationClock {
    pub fn new() -> Self {
        StationClock(Instant::now())
    }

    pub fn now_ns(&self) -> u64 {
        self.0.elapsed().as_nanos() as u64
    }
}

impl Default for StationClock {
    fn default() -> Self {
        Self::new()
    }
}

#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    #[error(transparent)]
    Link(#[from] LinkError),
    #[error(transparent)]
    RobotId(#[from] InvalidRobotId),
    #[error("Zenoh: {what}: {reason}")]
    Zenoh { what: String, reason: String },
    #[error(transparent)]
    Record(#[from] RecordError),
}

fn zenoh_error(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> SessionError {
    let what = what.into();
    move |e| SessionError::Zenoh {
        what,
        reason: e.to_string(),
    }
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RequestError {
    /// The edge answered with an error: the request itself is malformed.
    #[error("{key}: the edge refused the request: {reason}")]
    Refused { key: String, reason: String },
    #[error("{key}: no answer in {attempts} attempt(s) of {timeout_s} s")]
    NoAnswer {
        key: String,
        attempts: u32,
        timeout_s: f64,
    },
    #[error("{key}: {source}")]
    Undecodable { key: String, source: WireError },
    #[error("{key}: Zenoh: {reason}")]
    Zenoh { key: String, reason: String },
}

/// Unique request ids: this station's start and process, then a counter.
#[derive(Debug)]
struct RequestIds {
    prefix: String,
    next: AtomicU64,
}

impl RequestIds {
    fn new() -> Self {
        let started_ms = SystemTime::now()
            .duration_since(UNIX_EPOCH)
            .map_or(0, |d| d.as_millis());
        RequestIds {
            prefix: format!("station-{:x}-{started_ms:x}", std::process::id()),
            next: AtomicU64::new(1),
        }
    }

    fn next(&self) -> String {
        format!(
            "{}-{}",
            self.prefix,
            self.next.fetch_add(1, Ordering::Relaxed)
        )
    }
}

fn unix_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

/// What the recorder thread writes.
enum RecordJob {
    Raw {
        topic: &'static str,
        message: &'static str,
        log_ns: u64,
        publish_ns: u64,
        bytes: Vec<u8>,
    },
    Cloud(Box<ReducedCloud>),
    Targets(TargetSet),
    Tcp {
        stamp_ns: u64,
        position: [f64; 3],
        orientation: UnitQuaternion<f64>,
    },
    /// Finish the file: callbacks may still hold senders.
    Finish,
}

/// The sending end of the recorder thread; cheap to clone into callbacks.
#[derive(Clone)]
struct RecordSink(Sender<RecordJob>);

impl RecordSink {
    fn raw(&self, topic: &'static str, message: &'static str, publish_ns: u64, bytes: Vec<u8>) {
        // A send fails only once the recorder stopped; the run goes on without it.
        let _ = self.0.send(RecordJob::Raw {
            topic,
            message,
            log_ns: unix_now_ns(),
            publish_ns,
            bytes,
        });
    }

    fn job(&self, job: RecordJob) {
        let _ = self.0.send(job);
    }
}

/// The recorder thread and what it reports to the view.
struct RecorderThread {
    sink: RecordSink,
    handle: JoinHandle<Result<(), RecordError>>,
}

fn spawn_recorder(
    path: &Path,
    stats: Arc<Mutex<snapshot::Recorder>>,
) -> Result<RecorderThread, SessionError> {
    let mut recorder = StationRecorder::create(path)?;
    let (tx, rx) = mpsc::channel();
    *lock(&stats) = snapshot::Recorder {
        path: Some(path.display().to_string()),
        ..snapshot::Recorder::default()
    };
    let handle = std::thread::Builder::new()
        .name("station-recorder".into())
        .spawn(move || {
            record_loop(&mut recorder, &rx, &stats);
            recorder.finish()
        })
        .map_err(|e| SessionError::Zenoh {
            what: "starting the recorder thread".into(),
            reason: e.to_string(),
        })?;
    Ok(RecorderThread {
        sink: RecordSink(tx),
        handle,
    })
}

fn record_loop(
    recorder: &mut StationRecorder<std::io::BufWriter<std::fs::File>>,
    rx: &Receiver<RecordJob>,
    stats: &Mutex<snapshot::Recorder>,
) {
    loop {
        let job = match rx.recv_timeout(FLUSH_INTERVAL) {
            Ok(job) => job,
            Err(RecvTimeoutError::Timeout) => {
                if let Err(e) = recorder.flush_if_due() {
                    lock(stats).error = Some(e.to_string());
                }
                continue;
            }
            Err(RecvTimeoutError::Disconnected) => return,
        };
        let (result, bytes) = match job {
            RecordJob::Finish => return,
            RecordJob::Raw {
                topic,
                message,
                log_ns,
                publish_ns,
                bytes,
            } => (
                recorder.record_raw(topic, message, log_ns, publish_ns, &bytes),
                bytes.len(),
            ),
            RecordJob::Cloud(cloud) => match expand(&cloud) {
                Ok(points) => (
                    recorder.record_cloud(cloud.stamp_ns, &points),
                    points.len() * 12,
                ),
                Err(e) => {
                    lock(stats).error = Some(e.to_string());
                    continue;
                }
            },
            RecordJob::Targets(set) => (recorder.record_targets(set.frame_stamp_ns, &set), 0),
            RecordJob::Tcp {
                stamp_ns,
                position,
                orientation,
            } => (recorder.record_tcp(stamp_ns, position, &orientation), 56),
        };
        let mut s = lock(stats);
        match result {
            Ok(()) => {
                s.messages += 1;
                s.bytes += bytes as u64;
            }
            Err(e) => s.error = Some(e.to_string()),
        }
    }
}

/// A poisoned lock means a panicking callback: the data is still the best there is.
pub fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// Sees what the station receives from the edge and what it sends, as it
/// happens (the live Foxglove view). Called from Zenoh's callbacks and the
/// request path: it must return at once.
pub trait Watcher: Send + Sync {
    fn state(&self, state: &EdgeState);
    /// Streamed clouds and snapshot answers.
    fn cloud(&self, cloud: &ReducedCloud);
    /// In sequence order, each once.
    fn event(&self, event: &EdgeEvent);
    /// Targets the station sent.
    fn targets(&self, set: &TargetSet);
}

/// What a connection declares beyond listening.
#[derive(Clone, Default)]
pub struct Options {
    /// Declare the station's liveliness token and publish heartbeats: this
    /// station supervises the edge (`station run`), not just looks (`status`).
    pub supervise: bool,
    /// Record everything to this MCAP file.
    pub record: Option<PathBuf>,
    pub watcher: Option<Arc<dyn Watcher>>,
}

/// What the callbacks share.
struct CallbackState {
    mirror: Mutex<EdgeMirror>,
    clock: StationClock,
    record: Option<RecordSink>,
    watcher: Option<Arc<dyn Watcher>>,
    /// Wakes the history worker.
    history: Mutex<Sender<()>>,
    /// The sequencer's newest report and when it last went to the edge.
    sequence: Mutex<Option<(SequenceReport, Instant)>>,
}

impl CallbackState {
    fn mirror(&self) -> MutexGuard<'_, EdgeMirror> {
        lock(&self.mirror)
    }

    /// Events applied in sequence order, to the recorder and the watcher.
    fn share_events(&self, applied: &[Applied]) {
        for a in applied {
            if let Some(record) = &self.record {
                record.raw(
                    EVENTS_TOPIC,
                    "EdgeEvent",
                    a.event.stamp_ns,
                    wire::encode(&a.event),
                );
            }
            if let Some(watcher) = &self.watcher {
                watcher.event(&a.event);
            }
        }
    }

    fn wake_history(&self) {
        let _ = lock(&self.history).send(());
    }
}

/// A session with one edge.
pub struct EdgeLink {
    session: Session,
    robot: RobotId,
    link: LinkConfig,
    shared: Arc<CallbackState>,
    ids: RequestIds,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    recorder: Option<RecorderThread>,
    recorder_stats: Arc<Mutex<snapshot::Recorder>>,
    _subscribers: Vec<Subscriber<()>>,
    _token: Option<LivelinessToken>,
    sequence_pub: Option<Publisher<'static>>,
    closed: bool,
}

impl EdgeLink {
    /// Opens the session (a spoke: it connects to the edge by default) and
    /// subscribes to the edge's state, events, camera and liveliness.
    pub fn connect(
        args: &CommonArgs,
        link: LinkConfig,
        options: &Options,
    ) -> Result<Self, SessionError> {
        let robot = RobotId::new(&args.robot_id)?;
        let config = link::peer_config(args, Role::Spoke)?;
        let session = zenoh::open(config)
            .wait()
            .map_err(zenoh_error("opening the session"))?;
        let clock = StationClock::new();
        let recorder_stats = Arc::new(Mutex::new(snapshot::Recorder::default()));
        let recorder = options
            .record
            .as_deref()
            .map(|path| spawn_recorder(path, recorder_stats.clone()))
            .transpose()?;
        let (history_tx, history_rx) = mpsc::channel();
        let shared = Arc::new(CallbackState {
            mirror: Mutex::new(EdgeMirror::new(
                &args.robot_id,
                link.monitor,
                clock.now_ns(),
            )),
            clock,
            record: recorder.as_ref().map(|r| r.sink.clone()),
            watcher: options.watcher.clone(),
            history: Mutex::new(history_tx),
            sequence: Mutex::new(None),
        });
        let mut edge = EdgeLink {
            session,
            robot,
            link,
            shared,
            ids: RequestIds::new(),
            stop: Arc::new(AtomicBool::new(false)),
            threads: Vec::new(),
            recorder,
            recorder_stats,
            _subscribers: Vec::new(),
            _token: None,
            sequence_pub: None,
            closed: false,
        };
        edge.subscribe()?;
        edge.spawn_history_worker(history_rx)?;
        if options.supervise {
            edge.supervise()?;
        }
        Ok(edge)
    }

    pub fn robot(&self) -> &RobotId {
        &self.robot
    }

    pub fn clock(&self) -> StationClock {
        self.shared.clock
    }

    /// The mirror state, briefly: callbacks wait while it is held.
    pub fn mirror(&self) -> MutexGuard<'_, EdgeMirror> {
        self.shared.mirror()
    }

    /// The view at this moment, with the recorder's progress.
    pub fn snapshot(&self) -> snapshot::Snapshot {
        let now = self.shared.clock.now_ns();
        let recorder = lock(&self.recorder_stats).clone();
        let sequence = lock(&self.shared.sequence)
            .as_ref()
            .map(|(report, _)| snapshot::Sequence::from(report));
        let mut mirror = self.mirror();
        mirror.set_recorder(recorder);
        mirror.tick(now);
        snapshot::Snapshot {
            sequence,
            ..mirror.snapshot(now)
        }
    }

    fn subscribe(&mut self) -> Result<(), SessionError> {
        let shared = self.shared.clone();
        let state = self
            .session
            .declare_subscriber(keys::state(&self.robot))
            .callback(move |sample: Sample| on_state(&shared, &sample))
            .wait()
            .map_err(zenoh_error("subscribing to the state"))?;
        let shared = self.shared.clone();
        let events = self
            .session
            .declare_subscriber(keys::events(&self.robot))
            .callback(move |sample: Sample| on_event(&shared, &sample))
            .wait()
            .map_err(zenoh_error("subscribing to the events"))?;
        let shared = self.shared.clone();
        let camera = self
            .session
            .declare_subscriber(keys::camera_reduced(&self.robot))
            .callback(move |sample: Sample| {
                let bytes = sample.payload().to_bytes();
                on_cloud(&shared, &bytes, CAMERA_TOPIC);
            })
            .wait()
            .map_err(zenoh_error("subscribing to the camera"))?;
        let shared = self.shared.clone();
        let alive = self
            .session
            .liveliness()
            .declare_subscriber(keys::edge_alive(&self.robot))
            .history(true)
            .callback(move |sample: Sample| {
                let alive = sample.kind() == SampleKind::Put;
                shared.mirror().on_liveliness(alive, shared.clock.now_ns());
                if alive {
                    shared.wake_history();
                }
            })
            .wait()
            .map_err(zenoh_error("watching the edge's liveliness"))?;
        self._subscribers.extend([state, events, camera, alive]);
        Ok(())
    }

    /// Queries the edge's event history whenever the mirror finds it due.
    fn spawn_history_worker(&mut self, wake: Receiver<()>) -> Result<(), SessionError> {
        let shared = self.shared.clone();
        let requester = Requester {
            session: self.session.clone(),
            link: self.link,
        };
        let key = keys::event_history(&self.robot);
        let handle = std::thread::Builder::new()
            .name("station-history".into())
            .spawn(move || {
                // Woken by a callback, and at least every heartbeat period so a
                // state-detected gap is acted on even without one.
                loop {
                    match wake.recv_timeout(Duration::from_millis(100)) {
                        Ok(()) | Err(RecvTimeoutError::Timeout) => {}
                        Err(RecvTimeoutError::Disconnected) => return,
                    }
                    let Some(after) = shared.mirror().events.take_history_request() else {
                        continue;
                    };
                    let selector = format!("{key}?after={after}");
                    let answer =
                        requester.request::<EventHistory>(&selector, None, Priority::DataHigh);
                    let applied = match answer {
                        Ok(history) => shared.mirror().on_history(history),
                        Err(e) => shared.mirror().on_history_failed(&e.to_string()),
                    };
                    shared.share_events(&applied);
                }
            })
            .map_err(|e| SessionError::Zenoh {
                what: "starting the history worker".into(),
                reason: e.to_string(),
            })?;
        self.threads.push(handle);
        Ok(())
    }

    /// The station's token, heartbeat and the publisher of its sequence.
    fn supervise(&mut self) -> Result<(), SessionError> {
        let token = self
            .session
            .liveliness()
            .declare_token(keys::station_alive(&self.robot))
            .wait()
            .map_err(zenoh_error("declaring the station's liveliness token"))?;
        self._token = Some(token);
        let sequence = self
            .session
            .declare_publisher(keys::station_sequence(&self.robot))
            .priority(Priority::DataHigh)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(zenoh_error("declaring the sequence publisher"))?;
        self.sequence_pub = Some(sequence);
        let publisher = self
            .session
            .declare_publisher(keys::heartbeat(&self.robot))
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .express(true)
            .wait()
            .map_err(zenoh_error("declaring the heartbeat publisher"))?;
        let shared = self.shared.clone();
        let stop = self.stop.clone();
        let period = self.link.heartbeat_period();
        let handle = std::thread::Builder::new()
            .name("station-heartbeat".into())
            .spawn(move || {
                let mut seq = 0;
                let mut next = Instant::now();
                while !stop.load(Ordering::Relaxed) {
                    seq += 1;
                    let now = shared.clock.now_ns();
                    let beat = Heartbeat {
                        schema_version: Heartbeat::SCHEMA_VERSION,
                        seq,
                        sent_ns: now,
                    };
                    // Dropped on congestion by design; the next one follows.
                    let _ = publisher.put(wire::encode(&beat)).wait();
                    shared.mirror().tick(now);
                    next += period;
                    std::thread::sleep(next.saturating_duration_since(Instant::now()));
                }
            })
            .map_err(|e| SessionError::Zenoh {
                what: "starting the heartbeat".into(),
                reason: e.to_string(),
            })?;
        self.threads.push(handle);
        Ok(())
    }

    fn requester(&self) -> Requester {
        Requester {
            session: self.session.clone(),
            link: self.link,
        }
    }

    fn record_raw(
        &self,
        topic: &'static str,
        message: &'static str,
        publish_ns: u64,
        bytes: &[u8],
    ) {
        if let Some(record) = &self.shared.record {
            record.raw(topic, message, publish_ns, bytes.to_vec());
        }
    }

    /// Sends a task command and records the request and its answer.
    pub fn command(&self, kind: TaskCommandKind) -> Result<Ack, RequestError> {
        let request = CommandRequest {
            schema_version: CommandRequest::SCHEMA_VERSION,
            request_id: self.ids.next(),
            command: kind.into(),
        };
        let bytes = wire::encode(&request);
        self.record_raw(COMMANDS_TOPIC, "CommandRequest", 0, &bytes);
        self.acked(&keys::command(&self.robot), bytes, Priority::RealTime)
    }

    /// Publishes targets to the edge and records them.
    pub fn send_targets(&self, set: &TargetSet) -> Result<Ack, RequestError> {
        let request = TargetsRequest {
            schema_version: TargetsRequest::SCHEMA_VERSION,
            request_id: self.ids.next(),
            targets: Some(set.into()),
        };
        let bytes = wire::encode(&request);
        self.record_raw(TARGETS_TOPIC, "TargetsRequest", set.frame_stamp_ns, &bytes);
        if let Some(record) = &self.shared.record {
            record.job(RecordJob::Targets(set.clone()));
        }
        if let Some(watcher) = &self.shared.watcher {
            watcher.targets(set);
        }
        let ack = self.acked(
            &keys::targets(&self.robot),
            bytes,
            Priority::InteractiveHigh,
        )?;
        if ack.accepted {
            self.mirror()
                .on_targets_sent(&set.source, set.frame_stamp_ns);
        }
        Ok(ack)
    }

    /// Reads (empty `set`) or sets parameters; `if_version` makes it a
    /// compare-and-set. The answer carries the version either way.
    pub fn params(
        &self,
        set: Vec<ParamValue>,
        if_version: Option<u64>,
    ) -> Result<Ack, RequestError> {
        let request = ParamsRequest {
            schema_version: ParamsRequest::SCHEMA_VERSION,
            request_id: self.ids.next(),
            set,
            check_version: if_version.is_some(),
            if_version: if_version.unwrap_or(0),
        };
        let sent = Instant::now();
        let ack = self.acked(
            &keys::params(&self.robot),
            wire::encode(&request),
            Priority::InteractiveLow,
        )?;
        let mut mirror = self.mirror();
        mirror.set_params_version(ack.params_version);
        // A read is a round trip too: `status` measures the link with it.
        if request.set.is_empty() {
            mirror.on_round_trip(sent.elapsed().as_secs_f64() * 1e3);
        }
        Ok(ack)
    }

    /// The newest `frames` camera frames fused and reduced finely for
    /// perception; recorded and counted in the camera figures.
    pub fn camera_snapshot(&self, frames: u32) -> Result<ReducedCloud, RequestError> {
        let key = keys::camera_snapshot(&self.robot);
        let selector = format!("{key}?frames={frames}");
        let answer = self
            .requester()
            .raw(&selector, None, Priority::DataHigh)
            .and_then(|bytes| {
                let cloud: ReducedCloud =
                    wire::decode(&bytes).map_err(|source| RequestError::Undecodable {
                        key: key.clone(),
                        source,
                    })?;
                Ok((bytes, cloud))
            });
        let (bytes, cloud) = match answer {
            Ok(answer) => answer,
            Err(e) => {
                self.mirror().camera.on_snapshot_failed(&e.to_string());
                return Err(e);
            }
        };
        self.mirror()
            .camera
            .on_cloud(bytes.len(), cloud.source_frame_bytes, cloud.stamp_ns);
        self.record_raw(SNAPSHOT_TOPIC, "ReducedCloud", cloud.stamp_ns, &bytes);
        if let Some(record) = &self.shared.record {
            record.job(RecordJob::Cloud(Box::new(cloud.clone())));
        }
        if let Some(watcher) = &self.shared.watcher {
            watcher.cloud(&cloud);
        }
        Ok(cloud)
    }

    fn acked(&self, key: &str, bytes: Vec<u8>, priority: Priority) -> Result<Ack, RequestError> {
        let raw = self.requester().raw(key, Some(bytes), priority)?;
        self.record_raw(ACKS_TOPIC, "Ack", 0, &raw);
        wire::decode(&raw).map_err(|source| RequestError::Undecodable {
            key: key.to_owned(),
            source,
        })
    }

    /// Sends the sequencer's newest report to the edge, which keeps it for
    /// `station status` and makes its end an event: when more than its stamp
    /// changed, and every [`SEQUENCE_REPEAT`] so a restarted edge has it too.
    /// Recorded when more than its stamp changed.
    pub fn report_sequence(&self, report: SequenceReport) {
        let mut last = lock(&self.shared.sequence);
        let changed = last.as_ref().is_none_or(|(old, _)| {
            SequenceReport {
                stamp_ns: report.stamp_ns,
                ..old.clone()
            } != report
        });
        let due = last
            .as_ref()
            .is_none_or(|(_, sent)| sent.elapsed() >= SEQUENCE_REPEAT);
        if changed || due {
            let bytes = wire::encode(&report);
            if changed {
                self.record_raw(SEQUENCE_TOPIC, "SequenceReport", report.stamp_ns, &bytes);
            }
            if let Some(publisher) = &self.sequence_pub {
                // Never waits on a congested link: the next repeat carries it.
                let _ = publisher.put(bytes).wait();
            }
            *last = Some((report, Instant::now()));
        } else if let Some((old, _)) = last.as_mut() {
            old.stamp_ns = report.stamp_ns;
        }
    }

    /// The newest sequence report of a station supervising this robot, as the
    /// edge keeps it; None when none has reported. One query: `station status`
    /// must not wait out retries.
    pub fn station_sequence(&self) -> Result<Option<SequenceReport>, RequestError> {
        let key = keys::station_sequence(&self.robot);
        let timeout = self.link.request_timeout();
        let replies = self
            .session
            .get(&key)
            .consolidation(ConsolidationMode::None)
            .priority(Priority::DataHigh)
            .timeout(timeout)
            .wait()
            .map_err(|e| RequestError::Zenoh {
                key: key.clone(),
                reason: e.to_string(),
            })?;
        let deadline = Instant::now() + timeout + Duration::from_millis(100);
        let Ok(reply) = replies.recv_deadline(deadline) else {
            return Ok(None);
        };
        let Some(Ok(sample)) = reply.map(|r| r.into_result()) else {
            return Ok(None);
        };
        wire::decode(&sample.payload().to_bytes())
            .map(Some)
            .map_err(|source| RequestError::Undecodable { key, source })
    }

    /// Stops the heartbeat, withdraws the token, closes the session and
    /// finishes the recording.
    pub fn close(mut self) -> Result<(), SessionError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<(), SessionError> {
        self.stop.store(true, Ordering::Relaxed);
        self._token = None;
        self.sequence_pub = None;
        self._subscribers.clear();
        // The history worker ends when the last sender of its wake-up goes.
        let (dead, _) = mpsc::channel();
        *lock(&self.shared.history) = dead;
        for handle in self.threads.drain(..) {
            let _ = handle.join();
        }
        let closed = if self.closed {
            Ok(())
        } else {
            self.closed = true;
            self.session
                .close()
                .wait()
                .map_err(zenoh_error("closing the session"))
        };
        if let Some(RecorderThread { sink, handle }) = self.recorder.take() {
            sink.job(RecordJob::Finish);
            match handle.join() {
                Ok(result) => result?,
                Err(_) => {
                    return Err(SessionError::Zenoh {
                        what: "the recorder".into(),
                        reason: "its thread panicked".into(),
                    });
                }
            }
        }
        closed
    }
}

/// An edge dropped on an error path still stops its threads and finishes its file.
impl Drop for EdgeLink {
    fn drop(&mut self) {
        let _ = self.shutdown();
    }
}

/// Requests to the edge's queryables, with the configured timeout and retries.
struct Requester {
    session: Session,
    link: LinkConfig,
}

impl Requester {
    fn request<M: WireMessage>(
        &self,
        selector: &str,
        payload: Option<Vec<u8>>,
        priority: Priority,
    ) -> Result<M, RequestError> {
        let bytes = self.raw(selector, payload, priority)?;
        wire::decode(&bytes).map_err(|source| RequestError::Undecodable {
            key: selector.to_owned(),
            source,
        })
    }

    /// The first answer's payload. An attempt without one, however it ended,
    /// takes its whole timeout before the next, so a missing edge is not
    /// hammered; the payload (and its request id) is the same every time.
    fn raw(
        &self,
        selector: &str,
        payload: Option<Vec<u8>>,
        priority: Priority,
    ) -> Result<Vec<u8>, RequestError> {
        let timeout = self.link.request_timeout();
        let attempts = self.link.retries + 1;
        let zenoh = |e: zenoh::Error| RequestError::Zenoh {
            key: selector.to_owned(),
            reason: e.to_string(),
        };
        for _ in 0..attempts {
            let started = Instant::now();
            let mut get = self
                .session
                .get(selector)
                .consolidation(ConsolidationMode::None)
                .priority(priority)
                .congestion_control(CongestionControl::Block)
                .timeout(timeout);
            if let Some(payload) = &payload {
                get = get.payload(payload.clone());
            }
            let replies = get.wait().map_err(zenoh)?;
            // Ends with the first answer, or when the query is finished or times out.
            if let Ok(reply) = replies.recv_deadline(started + timeout + Duration::from_millis(100))
            {
                match reply.map(|r| r.into_result()) {
                    Some(Ok(sample)) => return Ok(sample.payload().to_bytes().into_owned()),
                    Some(Err(e)) => {
                        return Err(RequestError::Refused {
                            key: selector.to_owned(),
                            reason: e.payload().try_to_string().map_or_else(
                                |_| format!("{} bytes of non-text", e.payload().len()),
                                |s| s.into_owned(),
                            ),
                        });
                    }
                    None => {}
                }
            }
            std::thread::sleep((started + timeout).saturating_duration_since(Instant::now()));
        }
        Err(RequestError::NoAnswer {
            key: selector.to_owned(),
            attempts,
            timeout_s: self.link.request_timeout_s,
        })
    }
}

fn on_state(shared: &CallbackState, sample: &Sample) {
    let bytes = sample.payload().to_bytes();
    let now = shared.clock.now_ns();
    let state: EdgeState = match wire::decode(&bytes) {
        Ok(state) => state,
        Err(e) => return shared.mirror().on_undecodable("state", &e.to_string()),
    };
    if let Some(record) = &shared.record {
        record.raw(STATE_TOPIC, "EdgeState", state.stamp_ns, bytes.to_vec());
        if let Some(tcp) = tcp_of(&state) {
            record.job(tcp);
        }
    }
    if let Some(watcher) = &shared.watcher {
        watcher.state(&state);
    }
    let wake = {
        let mut mirror = shared.mirror();
        mirror.on_state(state, now);
        mirror.events.history_due()
    };
    if wake {
        shared.wake_history();
    }
}

fn tcp_of(state: &EdgeState) -> Option<RecordJob> {
    let tcp = state.tcp.as_ref()?;
    let p = tcp.position.as_ref()?;
    let q = tcp.orientation.as_ref()?;
    Some(RecordJob::Tcp {
        stamp_ns: state.stamp_ns,
        position: [p.x, p.y, p.z],
        orientation: UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
    })
}

fn on_event(shared: &CallbackState, sample: &Sample) {
    let bytes = sample.payload().to_bytes();
    let event: EdgeEvent = match wire::decode(&bytes) {
        Ok(event) => event,
        Err(e) => return shared.mirror().on_undecodable("event", &e.to_string()),
    };
    let (applied, wake) = {
        let mut mirror = shared.mirror();
        let applied = mirror.on_event(event);
        (applied, mirror.events.history_due())
    };
    shared.share_events(&applied);
    if wake {
        shared.wake_history();
    }
}

fn on_cloud(shared: &CallbackState, bytes: &[u8], topic: &'static str) {
    let cloud: ReducedCloud = match wire::decode(bytes) {
        Ok(cloud) => cloud,
        Err(e) => {
            return shared
                .mirror()
                .on_undecodable("camera cloud", &e.to_string());
        }
    };
    shared
        .mirror()
        .camera
        .on_cloud(bytes.len(), cloud.source_frame_bytes, cloud.stamp_ns);
    if let Some(watcher) = &shared.watcher {
        watcher.cloud(&cloud);
    }
    if let Some(record) = &shared.record {
        record.raw(topic, "ReducedCloud", cloud.stamp_ns, bytes.to_vec());
        record.job(RecordJob::Cloud(Box::new(cloud)));
    }
}
