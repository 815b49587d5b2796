//! Reads the edge's flight log: an MCAP file with one protobuf message per record,
//! in the schema of `common/proto/flight_log.proto`.

use std::collections::BTreeSet;

use common::flight_log as proto;
use mcap::McapError;
use prost::Message as _;

pub const CYCLE_TOPIC: &str = "/edge/cycle";
pub const EVENT_TOPIC: &str = "/edge/event";

#[derive(Debug, thiserror::Error)]
pub enum LogError {
    #[error("not an MCAP file (it does not start with the MCAP magic bytes)")]
    NotMcap,
    #[error("the log holds no complete message")]
    Empty,
    #[error("reading MCAP: {0}")]
    Mcap(#[from] McapError),
    #[error("no {CYCLE_TOPIC} messages; topics in the log: {}", topics.join(", "))]
    NoCycleTopic { topics: Vec<String> },
    #[error("{topic} is encoded as {encoding:?}, expected protobuf")]
    Encoding { topic: String, encoding: String },
    #[error("{topic} message {index}: {source}")]
    Decode {
        topic: &'static str,
        index: usize,
        source: prost::DecodeError,
    },
}

/// The messages the plots need, in log order.
#[derive(Debug, Default)]
pub struct FlightLog {
    pub cycles: Vec<proto::Cycle>,
    pub events: Vec<proto::Event>,
    /// Why reading stopped before the end of the file: a recorder that was killed
    /// leaves an incomplete last chunk, and everything before it is still read.
    pub truncated: Option<McapError>,
}

/// Decodes the cycles and events of a flight log held in memory.
pub fn read(mcap: &[u8]) -> Result<FlightLog, LogError> {
    if !mcap.starts_with(mcap::MAGIC) {
        return Err(LogError::NotMcap);
    }
    let options = mcap::read::Options::IgnoreEndMagic.into();
    let stream = mcap::MessageStream::new_with_options(mcap, options)?;
    let mut log = FlightLog::default();
    let mut topics = BTreeSet::new();
    for item in stream {
        let message = match item {
            Ok(message) => message,
            Err(e) => {
                log.truncated = Some(e);
                break;
            }
        };
        let topic = message.channel.topic.as_str();
        topics.insert(topic.to_string());
        let wanted = match topic {
            CYCLE_TOPIC => CYCLE_TOPIC,
            EVENT_TOPIC => EVENT_TOPIC,
            _ => continue,
        };
        if message.channel.message_encoding != "protobuf" {
            return Err(LogError::Encoding {
                topic: wanted.to_string(),
                encoding: message.channel.message_encoding.clone(),
            });
        }
        let data = &message.data[..];
        if wanted == CYCLE_TOPIC {
            let cycle = proto::Cycle::decode(data).map_err(|source| LogError::Decode {
                topic: CYCLE_TOPIC,
                index: log.cycles.len(),
                source,
            })?;
            log.cycles.push(cycle);
        } else {
            let event = proto::Event::decode(data).map_err(|source| LogError::Decode {
                topic: EVENT_TOPIC,
                index: log.events.len(),
                source,
            })?;
            log.events.push(event);
        }
    }
    if topics.is_empty() {
        return Err(LogError::Empty);
    }
    if log.cycles.is_empty() {
        return Err(LogError::NoCycleTopic {
            topics: topics.into_iter().collect(),
        });
    }
    Ok(log)
}
