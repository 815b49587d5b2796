//! The edge's Zenoh node: publishes state and events, serves commands, targets,
//! parameters, the event history and the station's newest sequence report, judges the station link from its
//! heartbeats, and forwards the camera within a byte budget. Two threads, off the
//! RT thread: it reaches the controller only through [`Controls`], which never
//! blocks the RT thread, so the robot's safety never depends on the link.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::cloud;
use common::monitor::LinkState;
use common::wire::{self, DepthFrame, keys};
use zenoh::Wait;
use zenoh::handlers::{FifoChannelHandler, RingChannel, RingChannelHandler};
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::query::{Query, Queryable};
use zenoh::sample::{Sample, SampleKind};

use super::camera::CameraLink;
use super::service::{LinkService, Persist, Service};
use crate::core::config::link::LinkConfig;
use crate::core::params::Params;
use crate::runtime::{Controls, ForwardedEvent};

/// How often the node looks at its queues: bounds the answer time of a request
/// and the delay of an event, well under the heartbeat period.
const POLL: Duration = Duration::from_millis(2);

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
    state_rate_hz: f64,
    service: LinkService,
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
    /// The station's sequence: its reports in, `station status`'s queries answered.
    sequence_q: Queryable<FifoChannelHandler<Query>>,
    sequence_reports: Subscriber<FifoChannelHandler<Sample>>,
    heartbeats: Subscriber<FifoChannelHandler<Sample>>,
    station_alive: Subscriber<FifoChannelHandler<Sample>>,
    _token: zenoh::liveliness::LivelinessToken,
    started: Instant,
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
        let sequence_q = queryable(keys::station_sequence(r))?;
        let sequence_reports = declare(
            "the sequence subscriber",
            session.declare_subscriber(keys::station_sequence(r)).wait(),
        )?;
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
        let persist: Option<Persist> = settings.params_file.map(|path| -> Persist {
            Box::new(move |params: &Params| {
                crate::runtime::overlay::save(params, &path).map_err(|e| e.to_string())
            })
        });
        Ok(MainThread {
            service: LinkService::new(&settings.link, settings.params, persist, 0),
            state_rate_hz: settings.link.state_rate_hz,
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
            sequence_q,
            sequence_reports,
            heartbeats,
            station_alive,
            _token: token,
            started: Instant::now(),
        })
    }

    fn now_ns(&self) -> u64 {
        self.started.elapsed().as_nanos() as u64
    }

    fn run(mut self, stop: &AtomicBool) {
        let period = Duration::from_secs_f64(1.0 / self.state_rate_hz);
        let mut next_state = Instant::now();
        loop {
            let stopping = stop.load(Ordering::Relaxed);
            self.forward_events();
            if stopping {
                break;
            }
            self.watch_link();
            self.serve();
            self.publish_events();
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
            self.service.controller_event(t_ns, &event);
        }
        self.publish_events();
    }

    fn publish_events(&mut self) {
        for bytes in self.service.take_events() {
            if self.event_pub.put(bytes).wait().is_ok() {
                self.counters.events_sent.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn watch_link(&mut self) {
        let now = self.now_ns();
        while let Ok(Some(sample)) = self.station_alive.try_recv() {
            self.service
                .station_liveliness(sample.kind() == SampleKind::Put);
        }
        while let Ok(Some(sample)) = self.heartbeats.try_recv() {
            self.service.heartbeat(&sample.payload().to_bytes(), now);
        }
        while let Ok(Some(sample)) = self.sequence_reports.try_recv() {
            let t_ns = self.controls.status().t_ns;
            self.service
                .sequence_report(&sample.payload().to_bytes(), t_ns);
        }
        if let Some(state) = self.service.tick(now, &self.controls) {
            self.quality.store(state as u8, Ordering::Relaxed);
        }
        self.counters
            .malformed
            .store(self.service.malformed(), Ordering::Relaxed);
    }

    fn publish_state(&mut self) {
        let now = self.now_ns();
        let Some(bytes) = self.service.state(&self.controls.status(), now) else {
            return;
        };
        if self.state_pub.put(bytes).wait().is_ok() {
            self.counters.states_sent.fetch_add(1, Ordering::Relaxed);
        }
    }

    fn serve(&mut self) {
        let queues = [
            (Service::Command, &self.command_q),
            (Service::Targets, &self.targets_q),
            (Service::Params, &self.params_q),
        ];
        for (service, queue) in queues {
            while let Ok(Some(q)) = queue.try_recv() {
                let payload = q
                    .payload()
                    .map(|p| p.to_bytes().into_owned())
                    .unwrap_or_default();
                let _ = match self.service.request(service, &payload, &self.controls) {
                    Ok(ack) => q.reply(q.key_expr().clone(), ack).wait(),
                    Err(e) => q.reply_err(e).wait(),
                };
            }
        }
        while let Ok(Some(q)) = self.history_q.try_recv() {
            let after = q
                .parameters()
                .get("after")
                .and_then(|v| v.parse::<u64>().ok())
                .unwrap_or(0);
            let _ = q
                .reply(q.key_expr().clone(), self.service.history(after))
                .wait();
        }
        while let Ok(Some(q)) = self.sequence_q.try_recv() {
            let _ = match self.service.sequence() {
                Some(report) => q.reply(q.key_expr().clone(), report).wait(),
                None => q.reply_err("no station has reported a sequence").wait(),
            };
        }
    }
}

/// Reduces camera frames on its own thread: a frame takes milliseconds, which the
/// state stream must not wait for.
struct CameraThread {
    frames: Subscriber<RingChannelHandler<Sample>>,
    snapshot_q: Queryable<FifoChannelHandler<Query>>,
    cloud_pub: Publisher<'static>,
    camera: CameraLink,
    /// Snapshot queries waiting for the frames they ask to fuse.
    waiting: Vec<SnapshotQuery>,
    /// How long a snapshot waits for the frames it asks for: the fusion window.
    max_wait: Duration,
    quality: Arc<AtomicU8>,
    counters: Arc<NodeCounters>,
    started: Instant,
}

/// A station's request for a snapshot fused from `frames` frames
/// (`camera/snapshot?frames=N`, one without the parameter).
struct SnapshotQuery {
    query: Query,
    frames: u32,
    since: Instant,
}

impl CameraThread {
    fn new(
        session: &zenoh::Session,
        settings: &NodeSettings,
        quality: Arc<AtomicU8>,
        counters: Arc<NodeCounters>,
    ) -> Result<Self, NodeError> {
        let r = &settings.robot;
        let camera =
            CameraLink::new(&settings.link.camera).map_err(|e| NodeError::Camera(e.to_string()))?;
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
            camera,
            waiting: Vec::new(),
            max_wait: Duration::from_secs_f64(settings.link.camera.fusion.window_s),
            quality,
            counters,
            started: Instant::now(),
        })
    }

    fn run(mut self, stop: &AtomicBool) {
        let mut fresh = false;
        while !stop.load(Ordering::Relaxed) {
            let now = self.started.elapsed().as_nanos() as u64;
            let state = match self.quality.load(Ordering::Relaxed) {
                q if q == LinkState::Up as u8 => LinkState::Up,
                q if q == LinkState::Degraded as u8 => LinkState::Degraded,
                _ => LinkState::Lost,
            };
            self.camera.set_link(now, state);
            if let Ok(Some(sample)) = self.frames.try_recv() {
                match wire::decode::<DepthFrame>(&sample.payload().to_bytes())
                    .and_then(|m| cloud::DepthFrame::try_from(&m))
                {
                    Ok(frame) => {
                        self.counters.frames_in.fetch_add(1, Ordering::Relaxed);
                        self.camera.push_frame(frame);
                        fresh = true;
                    }
                    Err(_) => {
                        self.counters.malformed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
            while let Ok(Some(query)) = self.snapshot_q.try_recv() {
                let frames = query
                    .parameters()
                    .get("frames")
                    .and_then(|v| v.parse::<u32>().ok())
                    .unwrap_or(1)
                    .clamp(1, self.camera.max_frames());
                self.waiting.push(SnapshotQuery {
                    query,
                    frames,
                    since: Instant::now(),
                });
            }
            self.answer_snapshots();
            if fresh && self.camera.ready(now) {
                fresh = false;
                if let Some((bytes, raw)) = self.camera.stream(now)
                    && self.cloud_pub.put(bytes.clone()).wait().is_ok()
                {
                    self.counters.clouds_sent.fetch_add(1, Ordering::Relaxed);
                    self.counters
                        .cloud_bytes
                        .fetch_add(bytes.len() as u64, Ordering::Relaxed);
                    self.counters
                        .raw_frame_bytes
                        .fetch_add(raw, Ordering::Relaxed);
                }
            }
            std::thread::sleep(POLL);
        }
    }

    /// Answers each waiting snapshot once the window holds the frames it asks
    /// for, or with what it holds once it has waited the window out.
    fn answer_snapshots(&mut self) {
        let camera = &self.camera;
        let max_wait = self.max_wait;
        self.waiting.retain(|w| {
            let complete = camera.available(w.frames) >= w.frames as usize;
            if !complete && w.since.elapsed() < max_wait {
                return true;
            }
            let q = &w.query;
            let _ = match camera.snapshot(w.frames) {
                Some(cloud) => q.reply(q.key_expr().clone(), wire::encode(&cloud)).wait(),
                None => q.reply_err("no camera frame yet").wait(),
            };
            false
        });
    }
}
