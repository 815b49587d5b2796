//! What the station does with an edge: the task sequencing that clears a scene
//! stick by stick, sans-IO, and the task that drives it against an edge
//! (`drive`). Its shells are `station run` (over Zenoh) and the evaluation's
//! in-process lockstep.

pub mod designation;
pub mod drive;
pub mod sequencer;

pub use sequencer::{Perceiver, Request, SequenceConfig, Sequencer, Verdict, View};
