//! The operator station: perception of debris in depth clouds (the paper's
//! Method B), supervision of the edge over Zenoh, the paper's figures from an
//! edge flight log, and the `station` command line built on them.

pub mod client;
pub mod config;
pub mod ops;
pub mod perceive;
pub mod perception;
pub mod plot;
pub mod pointing;
pub mod record;
pub mod run;
pub mod session;
pub mod view;
