//! The sans-IO core: no sockets, files, threads or Zenoh. Inputs and a robot time
//! in, torques, hand commands and events out.

pub mod approach;
pub mod config;
pub mod controller;
pub mod cycle;
pub mod event_text;
pub mod events;
pub mod expectancy;
pub mod fsm;
pub mod params;
pub mod safety;
