//! The KUKA controller's side of FRI: the session state machine, the simulation
//! it steps, the UDP server around them, and a minimal client that probes one.

pub mod probe;
pub mod server;
pub mod session;
pub mod simulation;
