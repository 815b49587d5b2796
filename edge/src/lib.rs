
pub mod fri_loop;
pub mod recorder;
pub mod replay;
pub mod runtime;
pub mod summary;
pub mod config;
pub mod controller;
pub mod cycle;
pub mod expectancy;
pub mod fsm;
pub mod inspect;
pub mod safety;
