//! The station's side of the Zenoh link to the edge, and its recording.

pub mod config;
pub mod edge;
pub mod record;
pub mod session;
