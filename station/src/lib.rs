//! The operator station: perception of debris in depth clouds (the paper's
//! Method B), the paper's figures from an edge flight log, and the `station`
//! command line built on them.

pub mod config;
pub mod perceive;
pub mod perception;
pub mod plot;
