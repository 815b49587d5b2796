//! The sequencer task against an edge held in memory, through the same trait the
//! Zenoh link implements: the edge's camera is the simulator's, rendering the
//! sticks still standing; START runs a task that takes away the stick nearest
//! the first target and ends done. Every wait has a timeout.

#[allow(dead_code)] // the rendered frames and their truth serve the perception tests
mod support;

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use common::clock::{Clock as _, MonotonicClock};
use common::cloud::{ReduceParams, reduce};
use common::geometry::TargetSet;
use common::monitor::MonitorConfig;
use common::wire::{
    Ack, EdgeEvent, EventKind, ParamValue, ReducedCloud, SequenceReport, TaskCommandKind,
    WireMessage,
};
use nalgebra::Vector3;
use sim::scene::camera::{CameraConfig, Scene, Smoke};
use sim::scene::truth::Stick;
use station::link::edge::Edge;
use station::link::session::{RequestError, lock};
use station::model::mirror::EdgeMirror;
use station::model::snapshot::Snapshot;
use station::ops::drive;
use station::ops::{Perceiver, SequenceConfig, Sequencer, Verdict};
use station::perception::PerceptionConfig;
use support::{GRASP_HEIGHT, WALL_X, hand, spread, stick};
use tokio::sync::watch;

const TIMEOUT: Duration = Duration::from_secs(60);

/// What the edge in memory was asked, in order.
#[derive(Debug, Clone, PartialEq)]
enum Asked {
    Snapshot,
    Targets(usize),
    Start,
}

struct MemoryEdge {
    clock: MonotonicClock,
    mirror: Mutex<EdgeMirror>,
    changes: watch::Sender<u64>,
    sticks: Mutex<Vec<Stick>>,
    targets: Mutex<Option<TargetSet>>,
    asked: Mutex<Vec<Asked>>,
    events: AtomicU64,
    /// Refuses every target set with this reason.
    refuse_targets: Option<&'static str>,
}

impl MemoryEdge {
    fn new(sticks: Vec<Stick>) -> Self {
        let clock = MonotonicClock::new();
        let monitor = MonitorConfig {
            degraded_after_s: 0.3,
            lost_after_s: 1.0,
            degraded_loss: 0.3,
            window_s: 2.0,
            expected_period_s: 0.01,
        };
        MemoryEdge {
            mirror: Mutex::new(EdgeMirror::new("memory", monitor, clock.now_ns())),
            clock,
            changes: watch::Sender::new(0),
            sticks: Mutex::new(sticks),
            targets: Mutex::new(None),
            asked: Mutex::new(Vec::new()),
            events: AtomicU64::new(0),
            refuse_targets: None,
        }
    }

    fn ack(&self, accepted: bool, reason: &str) -> Ack {
        Ack {
            accepted,
            reason: reason.into(),
            stamp_ns: self.clock.now_ns(),
            ..Ack::default()
        }
    }

    /// The task on the first target: the stick nearest its grasp point goes.
    fn run_task(&self) {
        let Some(target) = lock(&self.targets)
            .as_ref()
            .and_then(|s| s.targets.first().cloned())
        else {
            return;
        };
        let grasp = Vector3::from(target.grasp.position);
        let mut sticks = lock(&self.sticks);
        let nearest = (0..sticks.len()).min_by(|&a, &b| {
            let d = |s: &Stick| (s.top.coords - grasp).xy().norm();
            d(&sticks[a]).total_cmp(&d(&sticks[b]))
        });
        if let Some(i) = nearest {
            sticks.remove(i);
        }
        let seq = self.events.fetch_add(1, Ordering::Relaxed) + 1;
        let end = EdgeEvent {
            schema_version: EdgeEvent::SCHEMA_VERSION,
            seq,
            stamp_ns: self.clock.now_ns(),
            kind: EventKind::TaskEnded as i32,
            text: EventKind::TaskEnded.word().into(),
            outcome: "done".into(),
            ..EdgeEvent::default()
        };
        lock(&self.mirror).on_event(end);
        self.changes.send_modify(|n| *n += 1);
    }
}

impl Edge for MemoryEdge {
    fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    fn mirror(&self) -> MutexGuard<'_, EdgeMirror> {
        lock(&self.mirror)
    }

    fn changes(&self) -> watch::Receiver<u64> {
        self.changes.subscribe()
    }

    fn snapshot(&self) -> Snapshot {
        lock(&self.mirror).snapshot(self.clock.now_ns())
    }

    async fn command(&self, kind: TaskCommandKind) -> Result<Ack, RequestError> {
        lock(&self.asked).push(Asked::Start);
        assert_eq!(kind, TaskCommandKind::Start, "the sequencer only starts");
        let ack = self.ack(true, "");
        self.run_task();
        Ok(ack)
    }

    async fn send_targets(&self, set: &TargetSet) -> Result<Ack, RequestError> {
        lock(&self.asked).push(Asked::Targets(set.targets.len()));
        if let Some(reason) = self.refuse_targets {
            return Ok(self.ack(false, reason));
        }
        *lock(&self.targets) = Some(set.clone());
        Ok(self.ack(true, ""))
    }

    async fn params(
        &self,
        _set: Vec<ParamValue>,
        _if_version: Option<u64>,
    ) -> Result<Ack, RequestError> {
        Ok(self.ack(true, ""))
    }

    async fn camera_snapshot(&self, _frames: u32) -> Result<ReducedCloud, RequestError> {
        lock(&self.asked).push(Asked::Snapshot);
        let scene = Scene::debris_on_wall(WALL_X, &lock(&self.sticks));
        let frame = sim::scene::camera::render(
            &CameraConfig::default(),
            &scene,
            &Smoke::NONE,
            self.clock.now_ns(),
            7,
        );
        let params = ReduceParams::new([0.2, -0.6, -0.05], [1.0, 0.6, 1.5], 0.005)
            .expect("a valid box and voxel");
        Ok(reduce(&frame, &params))
    }

    async fn report_sequence(&self, _report: SequenceReport) {}
}

fn sequencer(edge: &MemoryEdge) -> Sequencer {
    let perceiver = Perceiver {
        config: PerceptionConfig::default(),
        camera: CameraConfig::default().base_from_camera(),
        hand: hand(),
        grasp_height: GRASP_HEIGHT,
    };
    let cfg = SequenceConfig {
        perceive_attempts: 2,
        perceive_retry_s: 0.05,
        fuse_frames: [1, 1, 1],
        ..SequenceConfig::default()
    };
    Sequencer::new(cfg, perceiver, false, &edge.mirror())
}

/// Runs the sequencer task until it has a verdict (or [`TIMEOUT`]).
async fn sequence_to_verdict(edge: Arc<MemoryEdge>) -> (Verdict, Vec<String>) {
    let sequencer = Arc::new(Mutex::new(sequencer(&edge)));
    let lines = Arc::new(Mutex::new(Vec::new()));
    let (stop, stopped) = watch::channel(false);
    let task = {
        let (edge, sequencer, lines) = (edge.clone(), sequencer.clone(), lines.clone());
        tokio::spawn(async move { drive::sequence(&*edge, &sequencer, &lines, stopped).await })
    };
    let mut changes = edge.changes();
    let verdict = tokio::time::timeout(TIMEOUT, async {
        loop {
            if let Some(v) = lock(&sequencer).verdict().cloned() {
                return v;
            }
            tokio::select! {
                _ = changes.changed() => {}
                () = tokio::time::sleep(Duration::from_millis(20)) => {}
            }
        }
    })
    .await
    .expect("a verdict in time");
    stop.send_replace(true);
    tokio::time::timeout(TIMEOUT, task)
        .await
        .expect("the task ends on stop")
        .expect("the task did not panic");
    let lines = lock(&lines).clone();
    (verdict, lines)
}

fn two_sticks() -> Vec<Stick> {
    spread(2)
        .into_iter()
        .map(|y| stick(y, 0.02, 1.0, 0.35))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn two_sticks_are_cleared_one_task_each_until_a_view_holds_none() {
    let edge = Arc::new(MemoryEdge::new(two_sticks()));
    let (verdict, lines) = sequence_to_verdict(edge.clone()).await;
    assert!(
        matches!(verdict, Verdict::Clear { removed: 2, .. }),
        "{verdict:?}\n{}",
        lines.join("\n")
    );
    assert!(lock(&edge.sticks).is_empty(), "the edge's scene is clear");
    let asked = lock(&edge.asked).clone();
    assert_eq!(
        asked[..6],
        [
            Asked::Snapshot,
            Asked::Targets(2),
            Asked::Start,
            Asked::Snapshot,
            Asked::Targets(1),
            Asked::Start,
        ],
        "{asked:?}"
    );
    assert!(
        asked[6..].iter().all(|a| *a == Asked::Snapshot),
        "only views after the last task: {asked:?}"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn targets_the_edge_keeps_refusing_end_the_sequence_with_its_reason_and_no_start() {
    let edge = Arc::new(MemoryEdge {
        refuse_targets: Some("outside the workspace"),
        ..MemoryEdge::new(two_sticks())
    });
    let (verdict, lines) = sequence_to_verdict(edge.clone()).await;
    let Verdict::GaveUp {
        removed, reason, ..
    } = &verdict
    else {
        panic!("{verdict:?}\n{}", lines.join("\n"));
    };
    assert_eq!(*removed, 0);
    assert!(reason.contains("outside the workspace"), "{reason}");
    assert!(
        !lock(&edge.asked).contains(&Asked::Start),
        "nothing started on refused targets"
    );
    assert_eq!(lock(&edge.sticks).len(), 2);
}
