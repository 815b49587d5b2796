//! The station's view of an edge as a trait: what operating one needs (its
//! mirror, commands, targets, parameters, camera views, the sequence report).
//! [`EdgeLink`] is the Zenoh implementation; tests drive the sequencing against
//! an edge in memory.

use std::future::Future;
use std::sync::MutexGuard;

use common::geometry::TargetSet;
use common::wire::{Ack, ParamValue, ReducedCloud, SequenceReport, TaskCommandKind};
use tokio::sync::watch;

use crate::link::session::{EdgeLink, RequestError};
use crate::model::mirror::EdgeMirror;
use crate::model::snapshot::Snapshot;

pub trait Edge: Send + Sync {
    /// Station time, ns; the mirror's clock.
    fn now_ns(&self) -> u64;
    /// The mirror, briefly: what arrives from the edge waits while it is held.
    fn mirror(&self) -> MutexGuard<'_, EdgeMirror>;
    /// Moves whenever what the edge sent changed the mirror.
    fn changes(&self) -> watch::Receiver<u64>;
    /// The operator's view at this moment.
    fn snapshot(&self) -> Snapshot;
    fn command(
        &self,
        kind: TaskCommandKind,
    ) -> impl Future<Output = Result<Ack, RequestError>> + Send;
    fn send_targets(
        &self,
        set: &TargetSet,
    ) -> impl Future<Output = Result<Ack, RequestError>> + Send;
    /// Reads (empty `set`) or sets parameters, compare-and-set with `if_version`.
    fn params(
        &self,
        set: Vec<ParamValue>,
        if_version: Option<u64>,
    ) -> impl Future<Output = Result<Ack, RequestError>> + Send;
    /// The newest `frames` camera frames, fused and reduced for perception.
    fn camera_snapshot(
        &self,
        frames: u32,
    ) -> impl Future<Output = Result<ReducedCloud, RequestError>> + Send;
    fn report_sequence(&self, report: SequenceReport) -> impl Future<Output = ()> + Send;
}

impl Edge for EdgeLink {
    fn now_ns(&self) -> u64 {
        EdgeLink::now_ns(self)
    }

    fn mirror(&self) -> MutexGuard<'_, EdgeMirror> {
        EdgeLink::mirror(self)
    }

    fn changes(&self) -> watch::Receiver<u64> {
        EdgeLink::changes(self)
    }

    fn snapshot(&self) -> Snapshot {
        EdgeLink::snapshot(self)
    }

    fn command(
        &self,
        kind: TaskCommandKind,
    ) -> impl Future<Output = Result<Ack, RequestError>> + Send {
        EdgeLink::command(self, kind)
    }

    fn send_targets(
        &self,
        set: &TargetSet,
    ) -> impl Future<Output = Result<Ack, RequestError>> + Send {
        EdgeLink::send_targets(self, set)
    }

    fn params(
        &self,
        set: Vec<ParamValue>,
        if_version: Option<u64>,
    ) -> impl Future<Output = Result<Ack, RequestError>> + Send {
        EdgeLink::params(self, set, if_version)
    }

    fn camera_snapshot(
        &self,
        frames: u32,
    ) -> impl Future<Output = Result<ReducedCloud, RequestError>> + Send {
        EdgeLink::camera_snapshot(self, frames)
    }

    fn report_sequence(&self, report: SequenceReport) -> impl Future<Output = ()> + Send {
        EdgeLink::report_sequence(self, report)
    }
}
