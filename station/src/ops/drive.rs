//! The sequencer as a task against an [`Edge`]: its requests go out one at a
//! time, with the edge's timeouts and retries, the lock on it is never held
//! while one is under way, and between requests it waits for news from the
//! edge (or its own timeouts), never a fixed sleep.

use std::sync::Mutex;
use std::time::Duration;

use common::wire::{Ack, TaskCommandKind};
use tokio::sync::watch;
use tokio::time::MissedTickBehavior;

use crate::link::edge::Edge;
use crate::link::session::lock;
use crate::ops::{Request, Sequencer};

/// The sequencer's own waits (a view that takes too long, a pause before
/// looking again) are judged at least this often when the edge is silent.
const TIMEOUT_CHECK: Duration = Duration::from_millis(50);

/// Sends a task command, showing it pending and then its answer.
pub async fn command<E: Edge>(edge: &E, kind: TaskCommandKind) -> Result<Ack, String> {
    let word = kind.word();
    edge.mirror().begin_request(word);
    let answer = edge.command(kind).await.map_err(|e| e.to_string());
    edge.mirror().finish_request(word, &answer);
    answer
}

/// Runs `sequencer` against `edge` until `stop` turns true (or its sender goes); its log lines go
/// to `lines`. Over is not the end: an operator's designation starts it again.
pub async fn sequence<E: Edge>(
    edge: &E,
    sequencer: &Mutex<Sequencer>,
    lines: &Mutex<Vec<String>>,
    mut stop: watch::Receiver<bool>,
) {
    let mut changes = edge.changes();
    let mut checks = tokio::time::interval(TIMEOUT_CHECK);
    checks.set_missed_tick_behavior(MissedTickBehavior::Delay);
    while !*stop.borrow() {
        let now = edge.now_ns();
        let (request, report) = {
            let mirror = edge.mirror();
            let mut sequencer = lock(sequencer);
            let request = sequencer.poll(now, &mirror);
            lock(lines).extend(sequencer.take_lines());
            let robot_ns = mirror.state().map_or(0, |s| s.stamp_ns);
            (request, sequencer.report(robot_ns))
        };
        edge.report_sequence(report).await;
        match request {
            Some(Request::Snapshot { frames }) => {
                let answer = edge
                    .camera_snapshot(frames)
                    .await
                    .map_err(|e| e.to_string());
                lock(sequencer).on_snapshot(edge.now_ns(), answer);
            }
            Some(Request::Targets(set)) => {
                edge.mirror().begin_request("targets");
                let answer = edge.send_targets(&set).await.map_err(|e| e.to_string());
                edge.mirror().finish_request("targets", &answer);
                lock(sequencer).on_ack(edge.now_ns(), answer);
            }
            Some(Request::Command(kind)) => {
                let answer = command(edge, kind).await;
                lock(sequencer).on_ack(edge.now_ns(), answer);
            }
            None => {
                tokio::select! {
                    // A stop, or its sender gone: the run is over either way.
                    changed = stop.changed() => if changed.is_err() { return },
                    _ = changes.changed() => {}
                    _ = checks.tick() => {}
                }
            }
        }
    }
}
