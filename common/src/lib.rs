//! Everything the edge, the station and the simulator agree on: the robot model,
//! the FRI codec, configuration with validation, and the shared command line.
//! No sockets, threads or clocks live here.

pub mod alloc_count;
pub mod cli;
pub mod cloud;
pub mod config;
pub mod fri;
pub mod geometry;
pub mod model;
pub mod robot;
