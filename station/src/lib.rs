//! The operator station: perception of debris in depth clouds (the paper's
//! Method B), and the `station` command line built on it.

pub mod config;
pub mod perceive;
pub mod perception;
