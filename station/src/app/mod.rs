//! The station's commands, composed from the layers below: the config file,
//! `station run`, `station perceive`.

pub mod config;
pub mod perceive;
pub mod run;
