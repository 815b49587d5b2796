//! The edge's flight log: the messages of `proto/flight_log.proto`, which the
//! edge's recorder writes and the station's plots read, and the schema both embed.

include!(concat!(env!("OUT_DIR"), "/edge.log.rs"));

/// The encoded `FileDescriptorSet` of the flight-log schema and the wire schema it
/// imports, embedded in every MCAP file so any reader decodes the messages.
pub const SCHEMA_DESCRIPTORS: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/flight_log.fds"));
