//! A userspace link emulator: TCP or UDP forwarded from a listening address to
//! an upstream one through a network that a profile (`config/links/*.toml`), a
//! script (a scenario's link events, the profile's random fades) and a control
//! handle impair, each direction on its own. What it models and what it cannot
//! show: `docs/link-emulation.md`.
//!
//! The decisions are sans-IO: [`lane`] (one direction of one flow: latency,
//! jitter, bandwidth, queue, loss) and [`script`] (the link's state over time)
//! take inputs and a time and say when a chunk leaves or that it is dropped;
//! `tcp` and `udp` move the bytes on threads that wait on a [`clock::LinkClock`].

pub mod clock;
pub mod control;
pub mod emulator;
pub mod lane;
pub mod profile;
pub mod script;
mod tcp;
mod udp;
