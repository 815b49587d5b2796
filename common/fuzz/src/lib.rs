//! The wire fuzz targets' bodies and seeds, a library so the targets, the seed
//! writer and the stable test (`common/tests/wire_fuzz_bodies.rs`, which
//! includes these files) share them.

pub mod bodies;
pub mod seeds;
