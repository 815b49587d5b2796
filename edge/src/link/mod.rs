//! The edge's side of the Zenoh link to the station.

pub mod camera;
pub mod events;
pub mod node;
pub mod service;
