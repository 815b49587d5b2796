//! The station's picture of the edge: the mirror of its state and events, the
//! snapshot the operator reads, and the operator's pointing.

pub mod mirror;
pub mod pointing;
pub mod scene;
pub mod snapshot;
