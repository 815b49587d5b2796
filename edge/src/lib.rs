//! The edge beside the robot, in three layers whose imports point down only:
//! `core` (the sans-IO controller, task and safety), `runtime` (the RT FRI loop and
//! what it feeds: recorder, summary, overlay file), `link` (the Zenoh service) and
//! `app`, the composition root the binary calls. `docs/architecture.md` draws it.

pub mod app;
pub mod core;
pub mod link;
pub mod runtime;
