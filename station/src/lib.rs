//! The operator station: perception of debris in depth clouds (the paper's
//! Method B), supervision of the edge over Zenoh, the paper's figures from an
//! edge flight log, and the `station` command line built on them.
//!
//! Layers, imports pointing down only (`docs/architecture.md`): `model` and
//! `perception` ← `link` ← `ops` ← `ui` ← `app`.

pub mod app;
pub mod link;
pub mod model;
pub mod ops;
pub mod perception;
pub mod ui;
