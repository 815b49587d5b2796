//! The simulated robot cell: a KUKA iiwa 14 behind a Sunrise-like FRI server, the
//! Pisa/IIT SoftHand, stick-like debris against a wall, and an RGB-D camera.
//!
//! Pure parts (physics, session state machine, scenario events) take inputs and a
//! time and return outputs; [`server`] is the thin UDP shell around them.

pub mod arm;
pub mod camera;
pub mod cli;
pub mod config;
pub mod contact;
pub mod controller;
pub mod hand;
pub mod output;
pub mod probe;
pub mod publish;
pub mod relay;
pub mod scenario;
pub mod server;
pub mod session;
pub mod simulation;
pub mod stick;
#[cfg(test)]
mod testing;
pub mod truth;
pub mod world;
