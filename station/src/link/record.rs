//! The station's recorder: everything the station receives or publishes, in an
//! MCAP file that Foxglove opens as a 3D scene plus plots.
//!
//! - Wire messages are stored as they arrived ([`StationRecorder::record_raw`]),
//!   protobuf with the wire schema's FileDescriptorSet embedded, so plots read
//!   their fields directly.
//! - The camera cloud, the targets and the TCP pose are also written in
//!   Foxglove's well-known schemas (`foxglove.PointCloud`, `foxglove.SceneUpdate`,
//!   `foxglove.FrameTransform`, with the schemas of Foxglove's SDK), which its 3D
//!   panel draws.
//!
//! A message's log time is when the station received (or published) it, on the
//! station's clock; its publish time is the robot time it carries.
//!
//! Crash safety, as in the edge's flight recorder: chunks are zstd-compressed and
//! only finished chunks are readable, so the recorder finishes its chunk and
//! flushes the file at least every [`FLUSH_INTERVAL`] of wall time and of log
//! time; a killed station loses at most that much. A file cut that way has no
//! summary; MCAP readers that tolerate a missing end read it up to its last
//! complete chunk.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use common::geometry::TargetSet;
use mcap::records::MessageHeader;
use mcap::{Compression, McapError, WriteOptions};
use nalgebra::UnitQuaternion;
use prost::Message;

use foxglove::Encode;
use foxglove::messages::{FrameTransform, PointCloud, SceneUpdate};
use prost_types::FileDescriptorSet;

use crate::model::scene::{self, BASE_FRAME, TCP_FRAME};

/// Longest span of messages that sits in an unfinished chunk.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(500);

/// Above this many uncompressed bytes a chunk is finished early.
const CHUNK_SIZE: u64 = 4 << 20;

/// The protobuf package of the wire schema: a raw message's schema is named
/// `debris.wire.<message>`.
pub const WIRE_PACKAGE: &str = "debris.wire";

pub const CLOUD_TOPIC: &str = "/camera/points";
pub const TARGETS_TOPIC: &str = "/targets/scene";
pub const TF_TOPIC: &str = "/tf";

#[derive(Debug, thiserror::Error)]
pub enum RecordError {
    #[error("station log {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("station log: {0}")]
    Mcap(#[from] McapError),
    #[error("station log: closing the file: {0}")]
    Close(std::io::Error),
    #[error("station log: the wire schema has no message {0}")]
    UnknownMessage(String),
    #[error("station log: topic {topic} carries {recorded}, not {offered}")]
    TopicSchema {
        topic: String,
        recorded: String,
        offered: String,
    },
}

/// A channel and the fully qualified name of its schema.
struct Channel {
    id: u16,
    schema: String,
}

/// Writes the station's messages to an MCAP file.
pub struct StationRecorder<W: Write + Seek> {
    /// `None` only once [`StationRecorder::finish`] has taken it.
    writer: Option<mcap::Writer<W>>,
    /// Fully qualified names of the messages the wire schema defines.
    wire_messages: BTreeSet<String>,
    /// By topic.
    channels: BTreeMap<String, Channel>,
    sequence: u32,
    buffer: Vec<u8>,
    last_flush_wall: Instant,
    last_flush_log_ns: Option<u64>,
}

impl StationRecorder<BufWriter<File>> {
    pub fn create(path: &Path) -> Result<Self, RecordError> {
        let file = File::create(path).map_err(|source| RecordError::Create {
            path: path.display().to_string(),
            source,
        })?;
        StationRecorder::new(BufWriter::new(file))
    }
}

impl<W: Write + Seek> StationRecorder<W> {
    pub fn new(sink: W) -> Result<Self, RecordError> {
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            .profile("")
            .library(concat!("station ", env!("CARGO_PKG_VERSION")))
            .create(sink)?;
        let mut channels = BTreeMap::new();
        // Foxglove's own schemas, as its SDK describes them.
        for (topic, schema) in [
            (CLOUD_TOPIC, PointCloud::get_schema()),
            (TARGETS_TOPIC, SceneUpdate::get_schema()),
            (TF_TOPIC, FrameTransform::get_schema()),
        ] {
            let schema = schema.expect("Foxglove's messages carry their schema");
            let schema_id = writer.add_schema(&schema.name, &schema.encoding, &schema.data)?;
            let id = writer.add_channel(schema_id, topic, "protobuf", &BTreeMap::new())?;
            channels.insert(
                topic.to_string(),
                Channel {
                    id,
                    schema: schema.name,
                },
            );
        }
        Ok(StationRecorder {
            writer: Some(writer),
            wire_messages: message_names(common::wire::FILE_DESCRIPTOR_SET),
            channels,
            sequence: 0,
            buffer: Vec::with_capacity(1024),
            last_flush_wall: Instant::now(),
            last_flush_log_ns: None,
        })
    }

    /// Stores a wire message as it arrived. `message_name` is its message in the
    /// wire schema (`"DepthFrame"`); a topic carries one message type.
    pub fn record_raw(
        &mut self,
        topic: &str,
        message_name: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        bytes: &[u8],
    ) -> Result<(), RecordError> {
        let channel_id = self.wire_channel(topic, message_name)?;
        self.write(channel_id, log_time_ns, publish_time_ns, bytes)
    }

    /// A reduced camera cloud, points in the base frame, as `foxglove.PointCloud`
    /// on [`CLOUD_TOPIC`].
    pub fn record_cloud(
        &mut self,
        stamp_ns: u64,
        points_base_m: &[[f32; 3]],
    ) -> Result<(), RecordError> {
        let message = scene::point_cloud(stamp_ns, points_base_m);
        self.write_foxglove(CLOUD_TOPIC, stamp_ns, &message)
    }

    /// The targets the station published, as `foxglove.SceneUpdate` on
    /// [`TARGETS_TOPIC`]: it replaces the previous set in the scene.
    pub fn record_targets(
        &mut self,
        stamp_ns: u64,
        targets: &TargetSet,
    ) -> Result<(), RecordError> {
        let message = scene::targets(stamp_ns, targets);
        self.write_foxglove(TARGETS_TOPIC, stamp_ns, &message)
    }

    /// The TCP pose in the base frame, as the `foxglove.FrameTransform` base → tcp
    /// on [`TF_TOPIC`].
    pub fn record_tcp(
        &mut self,
        stamp_ns: u64,
        position_m: [f64; 3],
        orientation: &UnitQuaternion<f64>,
    ) -> Result<(), RecordError> {
        let message = scene::transform(stamp_ns, BASE_FRAME, TCP_FRAME, position_m, orientation);
        self.write_foxglove(TF_TOPIC, stamp_ns, &message)
    }

    /// Finishes the open chunk when [`FLUSH_INTERVAL`] of wall time has passed;
    /// call it regularly even when no messages come.
    pub fn flush_if_due(&mut self) -> Result<(), RecordError> {
        if self.last_flush_wall.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
        }
        Ok(())
    }

    /// Finishes the open chunk and flushes the file.
    pub fn flush(&mut self) -> Result<(), RecordError> {
        self.writer().flush()?;
        self.last_flush_wall = Instant::now();
        Ok(())
    }

    /// Writes the summary and footer and flushes the file.
    pub fn finish(mut self) -> Result<(), RecordError> {
        let mut writer = self.writer.take().expect("only finish takes the writer");
        writer.finish()?;
        writer.into_inner().flush().map_err(RecordError::Close)
    }

    fn writer(&mut self) -> &mut mcap::Writer<W> {
        self.writer.as_mut().expect("only finish takes the writer")
    }

    fn wire_channel(&mut self, topic: &str, message_name: &str) -> Result<u16, RecordError> {
        if let Some(channel) = self.channels.get(topic) {
            let same = channel
                .schema
                .strip_prefix(WIRE_PACKAGE)
                .and_then(|rest| rest.strip_prefix('.'))
                == Some(message_name);
            return if same {
                Ok(channel.id)
            } else {
                Err(RecordError::TopicSchema {
                    topic: topic.to_string(),
                    recorded: channel.schema.clone(),
                    offered: format!("{WIRE_PACKAGE}.{message_name}"),
                })
            };
        }
        let schema = format!("{WIRE_PACKAGE}.{message_name}");
        if !self.wire_messages.contains(&schema) {
            return Err(RecordError::UnknownMessage(schema));
        }
        let writer = self.writer();
        let schema_id =
            writer.add_schema(&schema, "protobuf", common::wire::FILE_DESCRIPTOR_SET)?;
        let id = writer.add_channel(schema_id, topic, "protobuf", &BTreeMap::new())?;
        self.channels
            .insert(topic.to_string(), Channel { id, schema });
        Ok(id)
    }

    /// Logged at the station's clock now: the conversions run as a message arrives
    /// or leaves.
    fn write_foxglove<M: Message>(
        &mut self,
        topic: &str,
        stamp_ns: u64,
        message: &M,
    ) -> Result<(), RecordError> {
        let channel_id = self.channels[topic].id;
        let mut buffer = std::mem::take(&mut self.buffer);
        buffer.clear();
        message
            .encode(&mut buffer)
            .expect("a Vec grows to fit any message");
        let written = self.write(channel_id, station_now_ns(), stamp_ns, &buffer);
        self.buffer = buffer;
        written
    }

    fn write(
        &mut self,
        channel_id: u16,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<(), RecordError> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        self.writer().write_to_known_channel(&header, data)?;
        let last = *self.last_flush_log_ns.get_or_insert(log_time_ns);
        let log_due = log_time_ns.saturating_sub(last) >= FLUSH_INTERVAL.as_nanos() as u64;
        if log_due || self.last_flush_wall.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
            self.last_flush_log_ns = Some(log_time_ns);
        }
        Ok(())
    }
}

/// Best effort for a recorder dropped without [`StationRecorder::finish`], e.g. on
/// an error path: a complete file if the disk allows.
impl<W: Write + Seek> Drop for StationRecorder<W> {
    fn drop(&mut self) {
        if let Some(mut writer) = self.writer.take()
            && writer.finish().is_ok()
        {
            let _ = writer.into_inner().flush();
        }
    }
}

/// Fully qualified names of the top-level messages in an encoded
/// FileDescriptorSet.
fn message_names(descriptors: &[u8]) -> BTreeSet<String> {
    let set = FileDescriptorSet::decode(descriptors)
        .expect("the build encodes the wire schema's descriptors");
    set.file
        .iter()
        .flat_map(|file| {
            file.message_type
                .iter()
                .map(move |message| format!("{}.{}", file.package(), message.name()))
        })
        .collect()
}

fn station_now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
