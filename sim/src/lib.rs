//! The simulated robot cell: a KUKA iiwa 14 behind a Sunrise-like FRI server, the
//! Pisa/IIT SoftHand, stick-like debris against a wall, and an RGB-D camera.
//!
//! Pure parts (physics, session state machine, scenario events) take inputs and a
//! time and return outputs; [`fri::server`] is the thin UDP shell around them.
//!
//! Layers, imports pointing down only (`docs/architecture.md`): `scene` ← `config`
//! ← `physics` ← `fri` ← `outputs` ← `cli`.

pub mod cli;
pub mod config;
pub mod fri;
pub mod outputs;
pub mod physics;
pub mod scene;
#[cfg(test)]
mod testing;
