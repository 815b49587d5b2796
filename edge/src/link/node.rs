//! The edge's Zenoh node: publishes state and events, serves commands, targets,
//! parameters and the event history, judges the station link from its
//! heartbeats, and forwards the camera within a byte budget. Two threads, off the
//! RT thread: it reaches the controller only through [`Controls`], which never
//! blocks the RT thread, so the robot's safety never depends on the link.

use std::collections::{HashMap, VecDeque};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::cloud::{self, Governor, ReduceParams};
use common::geometry::TargetSet;
use common::monitor::{LinkMonitor, LinkState};
use common::wire::{
    self, Ack, CommandRequest, DepthFrame, EdgeState, Heartbeat, ParamInfo, ParamProblem,
    ParamsRequest, TASK_RUNNING, TargetsRequest, TaskCommandKind, WireMessage, keys,
};
use zenoh::Wait;
use zenoh::handlers::{FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::sample::{Sample, SampleKind};

use super::config::LinkConfig;
use super::events::EventLog;
use crate::cycle::{TaskCommand, validate_targets};
use crate::params::{Params, SetError, Value};
use crate::runtime::{Controls, ForwardedEvent};

/// How often the node looks at its queues: bounds the answer time of a request
/// and the delay of an event, well under the heartbeat period.
const POLL: Duration = Duration::from_millis(2);
/// Answers kept for repeated request ids.
const ANSWERS_KEPT: usize = 256;

#[derive(Debug, thiserror::Error)]
pub enum NodeError {
    #[error("declaring {what} on Zenoh: {reason}")]
    Declare { what: String, reason: String },
    #[error("cannot start the {0} thread: {1}")]
    Spawn(&'static str, std::io::Error),
    #[error("the link's camera settings: {0}")]
    Camera(String),
}

fn declare<T>(what: &str, r: zenoh::Result<T>) -> Result<T, NodeError> {
    r.map_err(|e| NodeError::Declare {
        what: what.to_owned(),
        reason: e.to_string(),
    })
}

/// What the node reports of itself (for the run's end and for tests).
#[derive(Debug, Default)]
pub struct NodeCounters {
    pub states_sent: AtomicU64,
    pub events_sent: AtomicU64,
    pub malformed: AtomicU64,
    pub frames_in: AtomicU64,
    pub clouds_sent: AtomicU64,
    pub cloud_bytes: AtomicU64,
    pub raw_frame_bytes: AtomicU64,
}

pub struct NodeSettings {
    pub robot: keys::RobotId,
    pub link: LinkConfig,
    pub params: Params,
    pub params_file: Option<PathBuf>,
}

/// A running node; [`LinkNode::stop`] ends both threads.
pub struct LinkNode {
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
    pub counters: Arc<NodeCounters>,
}

impl LinkNode {
    pub fn start(
        session: zenoh::Session,
        settings: NodeSettings,
        controls: Controls,
        events: Receiver<ForwardedEvent>,
    ) -> Result<LinkNode, NodeError> {
        let stop = Arc::new(AtomicBool::new(false));
        let counters = Arc::new(NodeCounters::default());
        let quality = Arc::new(AtomicU8::new(LinkState::Lost as u8));
        let camera = CameraThread::new(&session, &settings, quality.clone(), counters.clone())?;
        let main = MainThread::new(
            session,
            settings,
            controls,
            events,
            quality,
            counters.clone(),
        )?;
        let s = stop.clone();
        let main = std::thread::Builder::new()
            .name("edge-link".into())
            .spawn(move || main.run(&s))
            .map_err(|e| NodeError::Spawn("link", e))?;
        let s = stop.clone();
        let camera = std::thread::Builder::new()
            .name("edge-camera".into())
            .spawn(move || camera.run(&s))
            .map_err(|e| NodeError::Spawn("camera", e))?;
        Ok(LinkNode {
            stop,
            threads: vec![main, camera],
            counters,
        })
    }

    /// Ends both threads; the events the controller emitted until now are
    /// published first.
    pub fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads {
            let _ = t.join();
        }
    }
}

struct MainThread {
    session: zenoh::Session,
    link: LinkConfig,
    params: Params,
    params_file: Option<PathBuf>,
    controls: Controls,
    events_in: Receiver<ForwardedEvent>,
    quality: Arc<AtomicU8>,
    counters: Arc<NodeCounters>,
    state_pub: Publisher<'static>,
    event_pub: Publisher<'static>,
    command_q: Queryable<FifoChannelHandler<Query>>,
    targets_q: Queryable<FifoChannelHandler<Query>>,
    params_q: Queryable<FifoChannelHandler<Query>>,
    history_q: Queryable<FifoChannelHandler<Query>>,
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
    station_alive: Subscriber<FifoChannelHandler<Sample>>,
    _token: zenoh::liveliness::LivelinessToken,
    log: EventLog,
    monitor: LinkMonitor,
    started: Instant,
    heartbeat_echo: (u64, u64),
    last_trip: String,
    answers: HashMap<String, Ack>,
    answer_order: VecDeque<String>,
    /// A target set was passed to the controller by this node.
    targets_sent: bool,
}

impl MainThread {
    fn new(
        session: zenoh::Session,
        settings: NodeSettings,
        controls: Controls,
        events_in: Receiver<ForwardedEvent>,
        quality: Arc<AtomicU8>,
        counters: Arc<NodeCounters>,
    ) -> Result<Self, NodeError> {
        let r = &settings.robot;
        let state_pub = declare(
            "the state publisher",
            session
                .declare_publisher(keys::state(r))
                .priority(Priority::InteractiveHigh)
                .congestion_control(CongestionControl::Drop)
                .express(true)
                .wait(),
        )?;
        let event_pub = declare(
            "the event publisher",
            session
                .declare_publisher(keys::events(r))
                .priority(Priority::DataHigh)
                .congestion_control(CongestionControl::Block)
                .wait(),
        )?;
        let queryable = |key: String| declare(&key.clone(), session.declare_queryable(key).wait());
        let command_q = queryable(keys::command(r))?;
        let targets_q = queryable(keys::targets(r))?;
        let params_q = queryable(keys::params(r))?;
        let history_q = queryable(keys::event_history(r))?;
        let heartbeats = declare(
            "the heartbeat subscriber",
            session.declare_subscriber(keys::heartbeat(r)).wait(),
        )?;
        let station_alive = declare(
            "the station liveliness subscriber",
            session
                .liveliness()
                .declare_subscriber(keys::station_alive(r))
                .history(true)
                .wait(),
        )?;
        let token = declare(
            "the edge liveliness token",
            session
                .liveliness()
                .declare_token(keys::edge_alive(r))
                .wait(),
        )?;
        let started = Instant::now();
        Ok(MainThread {
            log: EventLog::new(settings.link.event_cache),
            monitor: LinkMonitor::new(settings.link.heartbeat, 0),
            link: settings.link,
            params: settings.params,
            params_file: settings.params_file,
            session,
            controls,
            events_in,
            quality,
            counters,
            state_pub,
            event_pub,
            command_q,
            targets_q,
            params_q,
            history_q,
            heartbeats,
            station_alive,
            _token: token,
            started,
            heartbeat_echo: (0, 0),
            last_trip: String::new(),
            answers: HashMap::new(),
            answer_order: VecDeque::new(),
            targets_sent: false,
        })
    }

    fn now_ns(&self) -> u64 {
        self.started.elapsed().as_nanos() as u64
    }

    fn run(mut self, stop: &AtomicBool) {
        let period = Duration::from_secs_f64(1.0 / self.link.state_rate_hz);
        let mut next_state = Instant::now();
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            self.forward_events();
            if stopping {
                break;
            }
            self.watch_link();
            self.serve();
            if Instant::now() >= next_state {
                self.publish_state();
                next_state += period;
                if next_state < Instant::now() {
                    next_state = Instant::now() + period;
                }
            }
            std::thread::sleep(POLL);
        }
        let _ = self.session.close().wait();
    }

    fn forward_events(&mut self) {
        while let Ok((_, t_ns, event)) = self.events_in.try_recv() {
            if let crate::cycle::Event::SafetyTrip { cause, .. } = event {
                self.last_trip = format!("{cause:?}");
            }
            let msg = wire::encode(self.log.push_controller(t_ns, &event));
            self.put_event(msg);
        }
    }

    fn put_event(&self, bytes: Vec<u8>) {
        if self.event_pub.put(bytes).wait().is_ok() {
            self.counters.events_sent.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn note(&mut self, kind: &str, text: String) {
        let t = self.controls.status().t_ns;
        let msg = wire::encode(self.log.push(t, kind, text, "", ""));
        self.put_event(msg);
    }

    fn watch_link(&mut self) {
        let now = self.now_ns();
        while let Ok(Some(sample)) = self.station_alive.try_recv() {
            self.monitor.liveliness(sample.kind() == SampleKind::Put);
        }
        while let Ok(Some(sample)) = self.heartbeats.try_recv() {
            match wire::decode::<Heartbeat>(&sample.payload().to_bytes()) {
                Ok(hb) => {
                    self.monitor.heard(now);
                    self.heartbeat_echo = (hb.seq, hb.sent_ns);
                }
                Err(_) => {
                    self.counters.malformed.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        if let Some(state) = self.monitor.tick(now) {
            self.quality.store(state as u8, Ordering::Relaxed);
            // The RT thread reports the change in its own events, at robot time.
            if self.controls.send_link(state).is_err() {
                self.note(
                    "fault",
                    format!(
                        "link {} not passed to the controller: queue full",
                        state.name()
                    ),
                );
            }
        }
    }

    fn publish_state(&mut self) {
        let s = self.controls.status();
        let r = &s.record;
        let pose = |x: &[f64; 7]| common::wire::Pose {
            position: Some([x[0], x[1], x[2]].into()),
            orientation: Some(common::wire::Quaternion {
                x: x[4],
                y: x[5],
                z: x[6],
                w: x[3],
            }),
        };
        let msg = EdgeState {
            schema_version: EdgeState::SCHEMA_VERSION,
            stamp_ns: s.t_ns,
            cycle: s.cycle,
            fsm_state: s.fsm_state.to_owned(),
            outcome: s.outcome.unwrap_or_default().to_owned(),
            commanding: s.commanding,
            paused: r.paused,
            i_m: r.i_m,
            i_f: r.i_f,
            i_e: r.i_e,
            stiffness: r.k_diag.to_vec(),
            damping: r.d_diag.to_vec(),
            f_ext: r.f_ext.to_vec(),
            tcp: Some(pose(&r.x_a)),
            tcp_desired: Some(pose(&r.x_d)),
            q: r.q.to_vec(),
            link: self.monitor.state().name().to_owned(),
            params_version: self.params.version(),
            heartbeat_seq: self.heartbeat_echo.0,
            heartbeat_sent_ns: self.heartbeat_echo.1,
            last_event_seq: self.log.last_seq(),
            targets: u32::from(s.targets),
            late_answers: s.counters.late_answers,
            step_p99_ns: s.step_p99_ns,
            last_trip: self.last_trip.clone(),
        };
        // Before the first cycle the record holds zero quaternions: nothing to say yet.
        if msg.check().is_err() {
            return;
        }
        if self.state_pub.put(wire::encode(&msg)).wait().is_ok() {
            self.counters.states_sent.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn serve(&mut self) {
        while let Ok(Some(q)) = self.command_q.try_recv() {
            self.answer::<CommandRequest>(&q, |node, req| node.command(req));
        }
        while let Ok(Some(q)) = self.targets_q.try_recv() {
            self.answer::<TargetsRequest>(&q, |node, req| node.targets(req));
        }
        while let Ok(Some(q)) = self.params_q.try_recv() {
            self.answer::<ParamsRequest>(&q, |node, req| node.set_params(req));
        }
        while let Ok(Some(q)) = self.history_q.try_recv() {
            let after = q
                .parameters()
                .get("after")
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
            let _ = q
                .reply(q.key_expr().clone(), wire::encode(&self.log.history(after)))
                .wait();
        }
    }

    /// Decodes a request, answers a repeated id with its first answer, and
    /// refuses what does not decode.
    fn answer<R: WireMessage + RequestId>(
        &mut self,
        q: &Query,
        handle: impl FnOnce(&mut Self, &R) -> Ack,
    ) {
        let bytes = q
            .payload()
            .map(|p| p.to_bytes().into_owned())
            .unwrap_or_default();
        let req = match wire::decode::<R>(&bytes) {
            Ok(req) => req,
            Err(e) => {
                self.counters.malformed.fetch_add(1, Ordering::Relaxed);
                let _ = q.reply_err(e.to_string()).wait();
                return;
            }
        };
        let id = req.request_id().to_owned();
        let ack = match self.answers.get(&id) {
            Some(ack) => ack.clone(),
            None => {
                let mut ack = handle(self, &req);
                ack.request_id = id.clone();
                ack.schema_version = Ack::SCHEMA_VERSION;
                ack.stamp_ns = self.controls.status().t_ns;
                if self.answer_order.len() == ANSWERS_KEPT
                    && let Some(old) = self.answer_order.pop_front()
                {
                    self.answers.remove(&old);
                }
                self.answer_order.push_back(id.clone());
                self.answers.insert(id, ack.clone());
                ack
            }
        };
        let _ = q.reply(q.key_expr().clone(), wire::encode(&ack)).wait();
    }

    fn command(&mut self, req: &CommandRequest) -> Ack {
        let kind = TaskCommandKind::try_from(req.command).unwrap_or(TaskCommandKind::Unspecified);
        let status = self.controls.status();
        let running = status.fsm_state != "Idle";
        let paused = status.record.paused;
        let (command, refusal) = match kind {
            TaskCommandKind::Start if running => (None, Some(TASK_RUNNING)),
            // Targets acked a moment ago may not have reached the RT thread yet
            // (it takes them at its next cycle, before the start).
            TaskCommandKind::Start if status.targets == 0 && !self.targets_sent => {
                (None, Some("no targets held"))
            }
            TaskCommandKind::Start => (Some(TaskCommand::Start), None),
            TaskCommandKind::Pause if !running => (None, Some("no task is running")),
            TaskCommandKind::Pause if paused => (None, Some("already paused")),
            TaskCommandKind::Pause => (Some(TaskCommand::Pause), None),
            TaskCommandKind::Resume if !paused => (None, Some("not paused")),
            TaskCommandKind::Resume => (Some(TaskCommand::Resume), None),
            TaskCommandKind::Abort if !running => (None, Some("no task is running")),
            TaskCommandKind::Abort => (Some(TaskCommand::Abort), None),
            TaskCommandKind::Unspecified => (None, Some("unknown command")),
        };
        let accepted = match command {
            Some(c) => match self.controls.send_command(c) {
                Ok(()) => true,
                Err(e) => return refused(&e.to_string()),
            },
            None => false,
        };
        self.note(
            "command",
            format!(
                "{} {}",
                kind.word(),
                if accepted {
                    "accepted".to_owned()
                } else {
                    format!("refused: {}", refusal.unwrap_or(""))
                }
            ),
        );
        if accepted {
            Ack {
                accepted: true,
                ..Ack::default()
            }
        } else {
            refused(refusal.unwrap_or(""))
        }
    }

    fn targets(&mut self, req: &TargetsRequest) -> Ack {
        let Some(set) = req.targets.as_ref() else {
            return refused("no targets");
        };
        let set = match TargetSet::try_from(set) {
            Ok(set) => set,
            Err(e) => return refused(&e.to_string()),
        };
        let now = self.controls.status().t_ns;
        if let Err(e) = validate_targets(&self.params.config().targets, &set, now) {
            self.note("targets_rejected", e.to_string());
            return refused(&e.to_string());
        }
        let n = set.targets.len();
        match self.controls.send_targets(set) {
            Ok(()) => {
                self.targets_sent = true;
                Ack {
                    accepted: true,
                    reason: format!("{n} targets"),
                    ..Ack::default()
                }
            }
            Err(e) => refused(&e.to_string()),
        }
    }

    fn set_params(&mut self, req: &ParamsRequest) -> Ack {
        let list = |p: &Params| {
            p.list()
                .into_iter()
                .map(|e| ParamInfo {
                    key: e.key.to_owned(),
                    value: e.value,
                    unit: e.unit.to_owned(),
                    min: e.min,
                    max: e.max,
                    choices: e.choices.iter().map(|c| c.to_string()).collect(),
                })
                .collect()
        };
        if req.set.is_empty() {
            return Ack {
                accepted: true,
                params_version: self.params.version(),
                params: list(&self.params),
                ..Ack::default()
            };
        }
        let changes: Vec<(String, Value)> = req
            .set
            .iter()
            .map(|p| {
                let value = if p.word.is_empty() {
                    Value::Number(p.value)
                } else {
                    Value::Word(p.word.clone())
                };
                (p.key.clone(), value)
            })
            .collect();
        let if_version = req.check_version.then_some(req.if_version);
        let before = self.params.config().clone();
        match self.params.set(&changes, if_version) {
            Ok((config, version)) => {
                if let Some(path) = &self.params_file
                    && let Err(e) = self.params.save_overlay(path)
                {
                    self.note(
                        "fault",
                        format!("parameters applied but not persisted: {e}"),
                    );
                }
                let text = crate::params::diff(&before, &config)
                    .iter()
                    .map(|(k, old, new)| {
                        let p = crate::params::find(k).expect("diff names registered keys");
                        format!("{k} {} -> {}", p.display(*old), p.display(*new))
                    })
                    .collect::<Vec<_>>()
                    .join(", ");
                self.monitor.set_config(config.link.heartbeat);
                if let Err(e) = self.controls.send_config(config, version) {
                    self.note(
                        "fault",
                        format!("parameters version {version} not applied: {e}"),
                    );
                }
                self.note("params", format!("version {version}: {text}"));
                Ack {
                    accepted: true,
                    params_version: version,
                    params: list(&self.params),
                    ..Ack::default()
                }
            }
            Err(e) => {
                let problems = match &e {
                    SetError::VersionMismatch { .. } => Vec::new(),
                    SetError::Rejected(rejections) => rejections
                        .iter()
                        .map(|r| ParamProblem {
                            key: r.key.clone(),
                            reason: r.reason.clone(),
                            min: r.allowed.map_or(f64::NAN, |a| a.0),
                            max: r.allowed.map_or(f64::NAN, |a| a.1),
                            choices: r.choices.iter().map(|c| c.to_string()).collect(),
                        })
                        .collect(),
                };
                Ack {
                    accepted: false,
                    reason: e.to_string(),
                    params_version: self.params.version(),
                    problems,
                    ..Ack::default()
                }
            }
        }
    }
}

fn refused(reason: &str) -> Ack {
    Ack {
        accepted: false,
        reason: reason.to_owned(),
        ..Ack::default()
    }
}

/// Requests answered idempotently by their id.
trait RequestId {
    fn request_id(&self) -> &str;
}

impl RequestId for CommandRequest {
    fn request_id(&self) -> &str {
        &self.request_id
    }
}

impl RequestId for TargetsRequest {
    fn request_id(&self) -> &str {
        &self.request_id
    }
}

impl RequestId for ParamsRequest {
    fn request_id(&self) -> &str {
        &self.request_id
    }
}

/// Reduces camera frames on its own thread: a frame takes milliseconds, which the
/// state stream must not wait for.
struct CameraThread {
    frames: Subscriber<RingChannelHandler<Sample>>,
    snapshot_q: Queryable<FifoChannelHandler<Query>>,
    cloud_pub: Publisher<'static>,
    governor: Governor,
    reduce: ReduceParams,
    snapshot: ReduceParams,
    quality: Arc<AtomicU8>,
    counters: Arc<NodeCounters>,
    started: Instant,
}

impl CameraThread {
    fn new(
        session: &zenoh::Session,
        settings: &NodeSettings,
        quality: Arc<AtomicU8>,
        counters: Arc<NodeCounters>,
    ) -> Result<Self, NodeError> {
        let r = &settings.robot;
        let c = &settings.link.camera;
        let reduce = ReduceParams::new(c.box_min, c.box_max, c.budget.voxel_max_m)
            .map_err(|e| NodeError::Camera(format!("{e:?}")))?;
        let snapshot = reduce
            .with_voxel(c.snapshot_voxel_m)
            .map_err(|e| NodeError::Camera(format!("{e:?}")))?;
        let governor = Governor::new(c.budget).map_err(|e| NodeError::Camera(format!("{e:?}")))?;
        Ok(CameraThread {
            frames: declare(
                "the camera subscriber",
                session
                    .declare_subscriber(keys::camera_depth(r))
                    .with(RingChannel::new(1))
                    .wait(),
            )?,
            snapshot_q: declare(
                "the snapshot queryable",
                session.declare_queryable(keys::camera_snapshot(r)).wait(),
            )?,
            cloud_pub: declare(
                "the reduced-cloud publisher",
                session
                    .declare_publisher(keys::camera_reduced(r))
                    .priority(Priority::DataLow)
                    .congestion_control(CongestionControl::Drop)
                    .wait(),
            )?,
            governor,
            reduce,
            snapshot,
            quality,
            counters,
            started: Instant::now(),
        })
    }

    fn run(mut self, stop: &AtomicBool) {
        let mut latest: Option<cloud::DepthFrame> = None;
        let mut fresh = false;
        while !stop.load(Ordering::Relaxed) {
            let now = self.started.elapsed().as_nanos() as u64;
            let quality = match self.quality.load(Ordering::Relaxed) {
                q if q == LinkState::Up as u8 => 1.0,
                q if q == LinkState::Degraded as u8 => 0.3,
                _ => 0.0,
            };
            self.governor.set_link_quality(now, quality);
            if let Ok(Some(sample)) = self.frames.try_recv() {
                match wire::decode::<DepthFrame>(&sample.payload().to_bytes())
                    .and_then(|m| cloud::DepthFrame::try_from(&m))
                {
                    Ok(frame) => {
                        self.counters.frames_in.fetch_add(1, Ordering::Relaxed);
                        latest = Some(frame);
                        fresh = true;
                    }
                    Err(_) => {
                        self.counters.malformed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            while let Ok(Some(q)) = self.snapshot_q.try_recv() {
                match &latest {
                    Some(frame) => {
                        let cloud = cloud::reduce(frame, &self.snapshot);
                        let _ = q.reply(q.key_expr().clone(), wire::encode(&cloud)).wait();
                    }
                    None => {
                        let _ = q.reply_err("no camera frame yet").wait();
                    }
                }
            }
            if fresh
                && let Some(frame) = &latest
                && self.governor.ready(now)
                && let Ok(params) = self.reduce.with_voxel(self.governor.voxel_m())
            {
                fresh = false;
                let cloud = cloud::reduce(frame, &params);
                let bytes = wire::encode(&cloud);
                if self.governor.admit(now, bytes.len())
                    && self.cloud_pub.put(bytes.clone()).wait().is_ok()
                {
                    self.counters.clouds_sent.fetch_add(1, Ordering::Relaxed);
                    self.counters
                        .cloud_bytes
                        .fetch_add(bytes.len() as u64, Ordering::Relaxed);
                    self.counters
                        .raw_frame_bytes
                        .fetch_add(cloud.source_frame_bytes, Ordering::Relaxed);
                }
            }
            std::thread::sleep(POLL);
        }
    }
}
