//! KUKA FRI 2.x: the datagrams between the edge (FRI client) and the robot
//! controller or the simulator playing it. Sans-IO: bytes in, values out.
//!
//! A datagram is `u32 LE length | protobuf | u32 LE CRC-32 of the protobuf`, at
//! most [`MAX_DATAGRAM_LEN`] bytes. Monitoring messages ([`MonitoringMessage`],
//! controller → client) and command messages ([`CommandMessage`], client →
//! controller) both encode and decode, so the edge and the simulator share one codec.
//!
//! # Why two implementations of one schema
//! `proto/fri.proto` is the schema of record, and [`proto`] holds the prost types
//! generated from it: use them where allocation is fine (logs, tools, tests).
//! The edge's 1 kHz loop must not allocate after start-up, and prost decodes into
//! `Vec` and `String`. So the hot path uses a hand-written codec for exactly this
//! schema that reads and writes the fixed-size `Copy` types in this module
//! (`[f64; 7]` per joint vector, names and IO lists of fixed capacity, `Option`
//! for optional submessages) through borrowed buffers. It accepts packed and
//! unpacked repeated doubles, skips unknown fields and writes doubles unpacked,
//! as KUKA's client SDK does. Property tests keep the two in agreement, byte for
//! byte on encoding.
//!
//! # Stricter than protobuf
//! Decoding also validates what the controller relies on, and reports it as a
//! [`FriError`]: the message identifier, required fields, 7 values in every joint
//! vector (6 in a Cartesian vector, 7 in a transformation), finite doubles, known
//! enum values, names up to 64 bytes, list capacities, and a singular submessage
//! appearing at most once (protobuf would merge repeats; no FRI peer sends them).
//! Encoding refuses NaN and infinities the same way.

mod client;
mod codec;
mod error;
mod types;
mod wire;

pub use client::ClientCommand;
pub use codec::unframe;
pub use error::FriError;
pub use types::*;

/// The prost types generated from `proto/fri.proto`, the schema of record.
pub mod proto {
    include!(concat!(env!("OUT_DIR"), "/fri.rs"));
}

/// `messageIdentifier` of every monitoring message.
pub const MONITORING_MESSAGE_ID: u32 = 0x245142;
/// `messageIdentifier` of every command message.
pub const COMMAND_MESSAGE_ID: u32 = 0x34001;
/// Largest datagram either side sends or accepts.
pub const MAX_DATAGRAM_LEN: usize = 1500;
/// The length prefix and the CRC around the protobuf bytes.
pub const FRAME_OVERHEAD: usize = 8;
