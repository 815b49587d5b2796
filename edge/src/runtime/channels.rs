//! What crosses between the RT thread and the rest: bounded SPSC rings (rtrb) for
//! records and events out and for targets and commands in, and a latest-value
//! cell for the loop's status. None of them block the RT thread: a full ring drops
//! (and counts), the cell is a seqlock the writer never waits on.

use std::sync::Arc;

use common::geometry::TargetSet;
use crossbeam_utils::atomic::AtomicCell;

use crate::core::config::EdgeConfig;
use crate::core::cycle::{CycleInput, CycleRecord, FATES_KEPT, Hold, TargetRejected};
use crate::core::events::{CommandFate, CommandOrder, Event};
use crate::runtime::summary::LoopCounters;
use common::monitor::LinkState;

/// Records the ring holds: seconds of 1 kHz cycles, so a recorder stalled by a
/// slow disk catches up without the RT thread ever waiting.
pub const LOG_RING_CAPACITY: usize = 1 << 14;
/// Targets, commands and configurations waiting for the next cycle.
pub const INBOUND_RING_CAPACITY: usize = 64;

/// Into the RT thread, applied before the next step.
#[derive(Debug)]
pub enum Inbound {
    /// Boxed so the RT thread moves it on to the recorder instead of freeing it;
    /// the ticket comes back in [`Status::targets_fate`].
    Targets {
        targets: Box<TargetSet>,
        ticket: u32,
    },
    Command(CommandOrder),
    /// Retuned parameters and their version; boxed like targets.
    Config {
        config: Box<EdgeConfig>,
        version: u64,
    },
}

/// One control cycle as the recorder stores it.
#[derive(Debug, Clone, Copy)]
pub struct CycleLog {
    pub cycle: u64,
    pub input: CycleInput,
    pub record: CycleRecord,
    pub step_time_ns: u32,
}

/// Out of the RT thread, in the order it happened.
// Cycles are most of the traffic and travel unboxed: boxing would allocate on the
// RT thread.
#[allow(clippy::large_enum_variant)]
#[derive(Debug)]
pub enum LogItem {
    Cycle(CycleLog),
    Event {
        cycle: u64,
        t_ns: u64,
        event: Event,
    },
    Targets {
        cycle: u64,
        t_ns: u64,
        targets: Box<TargetSet>,
        rejected: Option<TargetRejected>,
    },
    Command {
        cycle: u64,
        t_ns: u64,
        order: CommandOrder,
    },
    Link {
        cycle: u64,
        t_ns: u64,
        state: LinkState,
    },
    /// The configuration applied before `cycle`.
    Config {
        cycle: u64,
        t_ns: u64,
        version: u64,
        config: Box<EdgeConfig>,
    },
    Stats(Status),
}

/// The loop's latest state, published every cycle.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Status {
    pub cycle: u64,
    pub t_ns: u64,
    /// The bound FRI port.
    pub port: u16,
    pub fsm_state: &'static str,
    /// Set once the task ended: "done" or the failure.
    pub outcome: Option<&'static str>,
    pub commanding: bool,
    pub counters: LoopCounters,
    pub step_p50_ns: u64,
    pub step_p99_ns: u64,
    pub step_p999_ns: u64,
    pub answer_p99_ns: u64,
    /// The last cycle, as the recorder keeps it.
    pub record: CycleRecord,
    /// Targets held for the next task.
    pub targets: u8,
    /// Why the running task is held, if it is.
    pub hold: Hold,
    /// The version of the parameters the controller runs.
    pub config_version: u64,
    /// The controller's newest verdicts on ticketed commands.
    pub fates: [CommandFate; FATES_KEPT],
    /// The newest ticketed target set and whether the controller kept it.
    pub targets_fate: TargetsFate,
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct TargetsFate {
    pub ticket: u32,
    pub accepted: bool,
}

pub type StatusCell = Arc<AtomicCell<Status>>;
