//! Flight recorder: an MCAP file with zstd-compressed chunks, one protobuf message
//! per record (schema in `common/proto/flight_log.proto`, embedded in the file so Foxglove
//! and any MCAP reader decode it). It runs off the RT thread.
//!
//! Crash safety: a chunk becomes readable only once it is finished, so the
//! recorder finishes its chunk and flushes the file at least every
//! [`FLUSH_INTERVAL`] of wall time and of robot time; a `kill -9` loses at most
//! that much. [`read_messages`] reads such a file up to its last complete chunk.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::Path;
use std::time::{Duration, Instant};

use common::fri::{ConnectionQuality, SessionState};
use common::model::JointVector;
use mcap::{Compression, McapError, WriteOptions, records::MessageHeader};

use crate::core::cycle::CycleInput;
use crate::core::events::{Event, TaskCommand};
use crate::runtime::channels::CycleLog;
use common::flight_log::{self as proto, SCHEMA_DESCRIPTORS};
use common::monitor::LinkState;

/// Longest span of records that sits in an unfinished chunk.
pub const FLUSH_INTERVAL: Duration = Duration::from_millis(500);

/// Above this many uncompressed bytes a chunk is finished early.
const CHUNK_SIZE: u64 = 4 << 20;

#[derive(Debug, thiserror::Error)]
pub enum RecorderError {
    #[error("flight log {path}: {source}")]
    Create {
        path: String,
        source: std::io::Error,
    },
    #[error("flight log: {0}")]
    Mcap(#[from] McapError),
}

/// The log's topics, each with its message type.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Topic {
    Cycle,
    Input,
    Event,
    Targets,
    Command,
    Config,
    Params,
    Stats,
}

impl Topic {
    pub const ALL: [Topic; 8] = [
        Topic::Cycle,
        Topic::Input,
        Topic::Event,
        Topic::Targets,
        Topic::Command,
        Topic::Config,
        Topic::Params,
        Topic::Stats,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Topic::Cycle => "/edge/cycle",
            Topic::Input => "/edge/input",
            Topic::Event => "/edge/event",
            Topic::Targets => "/edge/targets",
            Topic::Command => "/edge/command",
            Topic::Config => "/edge/config",
            Topic::Params => "/edge/params",
            Topic::Stats => "/edge/stats",
        }
    }

    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    /// Fully qualified protobuf message name.
    pub fn schema(self) -> &'static str {
        match self {
            Topic::Cycle => "edge.log.Cycle",
            Topic::Input => "edge.log.CycleInput",
            Topic::Event => "edge.log.Event",
            Topic::Targets => "edge.log.Targets",
            Topic::Command => "edge.log.Command",
            Topic::Config => "edge.log.Config",
            Topic::Params => "edge.log.ParamChange",
            Topic::Stats => "edge.log.Stats",
        }
    }
}

/// Writes flight-log messages to an MCAP file.
pub struct FlightRecorder<W: Write + Seek> {
    writer: mcap::Writer<W>,
    channels: BTreeMap<Topic, u16>,
    sequence: u32,
    buffer: Vec<u8>,
    last_flush_wall: Instant,
    last_flush_robot_ns: Option<u64>,
}

impl FlightRecorder<BufWriter<File>> {
    pub fn create(path: &Path) -> Result<Self, RecorderError> {
        let file = File::create(path).map_err(|source| RecorderError::Create {
            path: path.display().to_string(),
            source,
        })?;
        FlightRecorder::new(BufWriter::new(file))
    }
}

impl<W: Write + Seek> FlightRecorder<W> {
    pub fn new(sink: W) -> Result<Self, RecorderError> {
        let mut writer = WriteOptions::new()
            .compression(Some(Compression::Zstd))
            .chunk_size(Some(CHUNK_SIZE))
            .profile("")
            .library(concat!("edge ", env!("CARGO_PKG_VERSION")))
            .create(sink)?;
        let mut channels = BTreeMap::new();
        for topic in Topic::ALL {
            let schema = writer.add_schema(topic.schema(), "protobuf", SCHEMA_DESCRIPTORS)?;
            let channel = writer.add_channel(schema, topic.name(), "protobuf", &BTreeMap::new())?;
            channels.insert(topic, channel);
        }
        Ok(FlightRecorder {
            writer,
            channels,
            sequence: 0,
            buffer: Vec::with_capacity(1024),
            last_flush_wall: Instant::now(),
            last_flush_robot_ns: None,
        })
    }

    /// Appends one message stamped with robot time `t_ns`.
    pub fn write<M: prost::Message>(
        &mut self,
        topic: Topic,
        t_ns: u64,
        message: &M,
    ) -> Result<(), RecorderError> {
        self.buffer.clear();
        message
            .encode(&mut self.buffer)
            .expect("a Vec grows to fit any message");
        self.sequence = self.sequence.wrapping_add(1);
        let header = MessageHeader {
            channel_id: self.channels[&topic],
            sequence: self.sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        self.writer.write_to_known_channel(&header, &self.buffer)?;
        let robot_due = match self.last_flush_robot_ns {
            None => {
                self.last_flush_robot_ns = Some(t_ns);
                false
            }
            Some(last) => t_ns.saturating_sub(last) >= FLUSH_INTERVAL.as_nanos() as u64,
        };
        if robot_due {
            self.flush_at(t_ns)?;
        }
        Ok(())
    }

    /// Finishes the open chunk when [`FLUSH_INTERVAL`] of wall time has passed;
    /// call it regularly even when no messages come.
    pub fn flush_if_due(&mut self) -> Result<(), RecorderError> {
        if self.last_flush_wall.elapsed() >= FLUSH_INTERVAL {
            self.flush()?;
        }
        Ok(())
    }

    /// Finishes the open chunk and flushes the file.
    pub fn flush(&mut self) -> Result<(), RecorderError> {
        self.writer.flush()?;
        self.last_flush_wall = Instant::now();
        Ok(())
    }

    fn flush_at(&mut self, t_ns: u64) -> Result<(), RecorderError> {
        self.flush()?;
        self.last_flush_robot_ns = Some(t_ns);
        Ok(())
    }

    /// Writes the summary and footer.
    pub fn finish(mut self) -> Result<(), RecorderError> {
        self.writer.finish()?;
        Ok(())
    }
}

impl From<&CycleLog> for proto::Cycle {
    fn from(c: &CycleLog) -> Self {
        let r = &c.record;
        proto::Cycle {
            cycle: c.cycle,
            t_ns: r.t_ns,
            q: r.q.to_vec(),
            qd: r.qd.to_vec(),
            tau_cmd: r.tau_cmd.to_vec(),
            tau_ext: r.tau_ext.to_vec(),
            f_ext: r.f_ext.to_vec(),
            x_d: r.x_d.to_vec(),
            x_a: r.x_a.to_vec(),
            k_diag: r.k_diag.to_vec(),
            d_diag: r.d_diag.to_vec(),
            i_m: r.i_m,
            i_f: r.i_f,
            i_e: r.i_e,
            state: r.state.name().to_string(),
            step_time_ns: c.step_time_ns,
            commanding: r.commanding,
            hand_command: r.hand_command,
        }
    }
}

impl From<&CycleLog> for proto::CycleInput {
    fn from(c: &CycleLog) -> Self {
        let i = &c.input;
        proto::CycleInput {
            cycle: c.cycle,
            robot_time_ns: i.robot_time_ns,
            q: i.q.as_slice().to_vec(),
            tau_measured: i.tau_measured.as_slice().to_vec(),
            tau_external: i.tau_external.as_slice().to_vec(),
            session: i32::from(i.session) as u32,
            quality: i32::from(i.quality) as u32,
            hand_measured: i.hand_measured,
        }
    }
}

/// The controller's input back from its log form.
pub fn cycle_input(m: &proto::CycleInput) -> Result<CycleInput, String> {
    let joints = |name: &str, v: &[f64]| -> Result<JointVector, String> {
        if v.len() == 7 {
            Ok(JointVector::from_column_slice(v))
        } else {
            Err(format!("cycle {}: {name} has {} values", m.cycle, v.len()))
        }
    };
    let enum_value = |v: u32| i32::try_from(v).unwrap_or(i32::MAX);
    Ok(CycleInput {
        robot_time_ns: m.robot_time_ns,
        q: joints("q", &m.q)?,
        tau_measured: joints("tau_measured", &m.tau_measured)?,
        tau_external: joints("tau_external", &m.tau_external)?,
        session: SessionState::try_from(enum_value(m.session)).map_err(|e| e.to_string())?,
        quality: ConnectionQuality::try_from(enum_value(m.quality)).map_err(|e| e.to_string())?,
        hand_measured: m.hand_measured,
    })
}

pub fn event_message(cycle: u64, t_ns: u64, event: &Event) -> proto::Event {
    proto::Event {
        cycle,
        t_ns,
        kind: event.kind() as i32,
        detail: event.to_string(),
    }
}

pub fn command_name(command: TaskCommand) -> &'static str {
    match command {
        TaskCommand::Start => "start",
        TaskCommand::Pause => "pause",
        TaskCommand::Resume => "resume",
        TaskCommand::Abort => "abort",
    }
}

/// Link changes travel in the command topic ("link:LOST"): they steer the task
/// like commands do, and replay applies them at the same cycle.
pub fn link_command_name(state: LinkState) -> String {
    format!("link:{}", state.name())
}

pub fn parse_link_command(name: &str) -> Option<LinkState> {
    name.strip_prefix("link:").and_then(LinkState::from_name)
}

pub fn parse_command(name: &str) -> Option<TaskCommand> {
    [
        TaskCommand::Start,
        TaskCommand::Pause,
        TaskCommand::Resume,
        TaskCommand::Abort,
    ]
    .into_iter()
    .find(|c| command_name(*c) == name)
}

/// One message read back from a flight log.
#[derive(Debug, Clone)]
pub struct LoggedMessage {
    pub topic: Topic,
    pub log_time: u64,
    pub data: Vec<u8>,
}

/// What [`read_messages`] found.
#[derive(Debug)]
pub struct ReadBack {
    pub messages: Vec<LoggedMessage>,
    /// Why reading stopped early: a truncated file (the recorder was killed) ends
    /// in an incomplete chunk and has no summary or footer.
    pub truncated: Option<McapError>,
}

/// Reads every flight-log message up to the end of the file or its last complete
/// chunk, whichever comes first; messages on topics this edge does not know are
/// skipped.
pub fn read_messages(mcap: &[u8]) -> Result<ReadBack, McapError> {
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let stream = mcap::MessageStream::new_with_options(mcap, options)?;
    let mut messages = Vec::new();
    let mut truncated = None;
    for item in stream {
        match item {
            Ok(message) => {
                if let Some(topic) = Topic::from_name(&message.channel.topic) {
                    messages.push(LoggedMessage {
                        topic,
                        log_time: message.log_time,
                        data: message.data.into_owned(),
                    });
                }
            }
            Err(e) => {
                truncated = Some(e);
                break;
            }
        }
    }
    Ok(ReadBack {
        messages,
        truncated,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;
    use std::io::Cursor;

    fn cycle(i: u64) -> proto::Cycle {
        proto::Cycle {
            cycle: i,
            t_ns: i * 1_000_000,
            q: vec![0.1 * i as f64; 7],
            state: "Pick".into(),
            ..Default::default()
        }
    }

    fn record(n: u64) -> Vec<u8> {
        let mut rec = FlightRecorder::new(Cursor::new(Vec::new())).unwrap();
        for i in 0..n {
            let c = cycle(i);
            rec.write(Topic::Cycle, c.t_ns, &c).unwrap();
        }
        rec.flush().unwrap();
        rec.writer.finish().unwrap();
        rec.writer.into_inner().into_inner()
    }

    #[test]
    fn messages_round_trip_in_order() {
        let bytes = record(3000);
        let back = read_messages(&bytes).unwrap();
        assert!(back.truncated.is_none());
        assert_eq!(back.messages.len(), 3000);
        for (i, m) in back.messages.iter().enumerate() {
            assert_eq!(m.topic, Topic::Cycle);
            assert_eq!(proto::Cycle::decode(&m.data[..]).unwrap(), cycle(i as u64));
        }
    }

    #[test]
    fn robot_time_finishes_chunks_every_interval() {
        // 3 s of robot time at 1 kHz: at least five chunks whatever the wall clock did.
        let bytes = record(3000);
        let chunks = mcap::read::LinearReader::new(&bytes)
            .unwrap()
            .filter(|r| matches!(r, Ok(mcap::records::Record::Chunk { .. })))
            .count();
        assert!(chunks >= 5, "{chunks} chunks");
    }

    #[test]
    fn a_cut_file_reads_up_to_its_last_complete_chunk() {
        let bytes = record(3000);
        // Cut inside the summary: the data section is whole.
        let back = read_messages(&bytes[..bytes.len() - 40]).unwrap();
        assert_eq!(back.messages.len(), 3000);
        // Cut inside a chunk: the chunks before it read back.
        let back = read_messages(&bytes[..bytes.len() / 2]).unwrap();
        assert!(back.truncated.is_some());
        let n = back.messages.len();
        assert!(n > 500 && n < 3000, "{n} messages");
        for (i, m) in back.messages.iter().enumerate() {
            assert_eq!(proto::Cycle::decode(&m.data[..]).unwrap(), cycle(i as u64));
        }
    }
}
