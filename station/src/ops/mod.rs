//! What the station does with an edge, sans-IO: the task sequencing that clears a
//! scene stick by stick. Its shells are `station run` (over Zenoh) and the
//! evaluation's in-process lockstep.

pub mod designation;
pub mod sequencer;

pub use sequencer::{Perceiver, Request, SequenceConfig, Sequencer, Verdict, View};
