//! Every Zenoh key expression of the system, rooted at `debris/<robot-id>/`, so a
//! fleet shares one Zenoh network and access control can be written per robot.
//!
//! | key (after `debris/<robot-id>/`) | from → to | how | QoS |
//! |---|---|---|---|
//! | `state` | edge → station | put, 100 Hz by default (configurable) | `InteractiveHigh`, drop on congestion: only the latest state matters |
//! | `events` | edge → station | put, one [`EdgeEvent`](super::EdgeEvent) with a gap-free sequence number | `DataHigh`, block on congestion (reliable) |
//! | `history/events` | station → edge | query with `after=SEQ`: the edge's cache of recent events, so a station that reconnects recovers what it missed | `DataHigh`, block |
//! | `heartbeat` | station → edge | put, 20 Hz; echoed in `state` for the round-trip time | `RealTime`, drop on congestion |
//! | `camera/depth` | camera driver (the sim) → edge, robot site only | put, 30 Hz, one full [`DepthFrame`](super::DepthFrame) (≈ 600 kB) | `Background`, drop on congestion: dropped before anything else |
//! | `camera/reduced` | edge → station | put, cropped, voxel-reduced, zstd, at a rate fitting the link budget | `DataLow`, drop on congestion |
//! | `camera/snapshot` | station → edge | query, no payload: one [`ReducedCloud`](super::ReducedCloud) of the latest frame at a fine voxel, for perception | `DataHigh`, block |
//! | `targets` | station → edge | query to the edge's queryable; acknowledged, idempotent by request id, timeout | `InteractiveHigh`, block |
//! | `command` | station → edge | query (start, pause, resume, abort); acknowledged, idempotent by request id, timeout | `RealTime`, block |
//! | `params` | station ↔ edge | query: get all, or set with compare-and-set on the version | `InteractiveLow`, block |
//! | `ground_truth` | sim → tests, evaluation | put at every camera instant, one [`GroundTruth`](super::GroundTruth) | `Data`, drop on congestion: the next one follows a frame later |
//! | `station/sequence` | station → edge | put at every change and each second, one [`SequenceReport`](super::SequenceReport): where the clearing of the scene stands and, once it gave up, why; the edge keeps the newest, answers queries on the key with it (`station status`) and makes the sequence's end an event | `DataHigh`, drop on congestion: the next repeat carries it |
//! | `alive/edge` | edge | liveliness token | — |
//! | `alive/station` | station | liveliness token | — |
//!
//! Publishers of high-rate keys publish only while a subscriber matches, so an
//! unwatched camera costs nothing.

use std::fmt;

use thiserror::Error;

const ROOT: &str = "debris";
const MAX_ROBOT_ID_LEN: usize = 64;

/// A robot identifier that is safe as one key-expression chunk: 1 to 64 ASCII
/// letters, digits, `-` or `_` (no `/`, wildcards or Zenoh's reserved `$ ? # @`).
#[derive(Debug, Clone, PartialEq, Eq, Hash)]
pub struct RobotId(String);

#[derive(Debug, Clone, PartialEq, Eq, Error)]
#[error("robot id {id:?} {reason}")]
pub struct InvalidRobotId {
    pub id: String,
    pub reason: &'static str,
}

impl RobotId {
    pub fn new(id: &str) -> Result<Self, InvalidRobotId> {
        let invalid = |reason| InvalidRobotId {
            id: id.to_owned(),
            reason,
        };
        if id.is_empty() {
            return Err(invalid("is empty"));
        }
        if id.len() > MAX_ROBOT_ID_LEN {
            return Err(invalid("is longer than 64 bytes"));
        }
        if !id
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        {
            return Err(invalid("may hold only ASCII letters, digits, '-' and '_'"));
        }
        Ok(RobotId(id.to_owned()))
    }
}

impl fmt::Display for RobotId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

/// `debris/<robot-id>/camera/depth`: full depth frames from the camera driver.
pub fn camera_depth(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/camera/depth")
}

/// `debris/<robot-id>/camera/reduced`: reduced clouds from the edge to the station.
pub fn camera_reduced(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/camera/reduced")
}

/// `debris/<robot-id>/camera/snapshot`: the edge's queryable of the latest frame,
/// reduced finely enough for perception.
pub fn camera_snapshot(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/camera/snapshot")
}

/// `debris/<robot-id>/ground_truth`: what the simulator knows to be true.
pub fn ground_truth(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/ground_truth")
}

/// `debris/<robot-id>/state`: the edge's state at the state rate.
pub fn state(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/state")
}

/// `debris/<robot-id>/events`: the edge's events as they happen.
pub fn events(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/events")
}

/// `debris/<robot-id>/history/events`: the edge's queryable of recent events.
pub fn event_history(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/history/events")
}

/// `debris/<robot-id>/heartbeat`: the station's heartbeat.
pub fn heartbeat(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/heartbeat")
}

/// `debris/<robot-id>/command`: the edge's queryable of task commands.
pub fn command(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/command")
}

/// `debris/<robot-id>/params`: the edge's queryable of tunable parameters.
pub fn params(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/params")
}

/// `debris/<robot-id>/targets`: the edge's queryable of grasp targets.
pub fn targets(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/targets")
}

/// `debris/<robot-id>/station/sequence`: the station's sequence reports, and the
/// edge's queryable of the newest.
pub fn station_sequence(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/station/sequence")
}

/// `debris/<robot-id>/alive/edge`: the edge's liveliness token.
pub fn edge_alive(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/alive/edge")
}

/// `debris/<robot-id>/alive/station`: the station's liveliness token.
pub fn station_alive(robot: &RobotId) -> String {
    format!("{ROOT}/{robot}/alive/station")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_are_rooted_at_the_robot() {
        let id = RobotId::new("iiwa14-01").unwrap();
        assert_eq!(camera_depth(&id), "debris/iiwa14-01/camera/depth");
        assert_eq!(camera_reduced(&id), "debris/iiwa14-01/camera/reduced");
        assert_eq!(camera_snapshot(&id), "debris/iiwa14-01/camera/snapshot");
        assert_eq!(ground_truth(&id), "debris/iiwa14-01/ground_truth");
    }

    #[test]
    fn robot_ids_that_would_break_a_key_are_refused() {
        assert!(RobotId::new("cell_3-arm-B").is_ok());
        assert!(RobotId::new(&"a".repeat(64)).is_ok());
        for (id, reason) in [
            ("", "is empty"),
            (&"a".repeat(65), "is longer than 64 bytes"),
            ("a/b", "may hold only ASCII letters, digits, '-' and '_'"),
            ("*", "may hold only ASCII letters, digits, '-' and '_'"),
            ("$x", "may hold only ASCII letters, digits, '-' and '_'"),
            (
                "robot one",
                "may hold only ASCII letters, digits, '-' and '_'",
            ),
            ("é", "may hold only ASCII letters, digits, '-' and '_'"),
        ] {
            assert_eq!(RobotId::new(id).unwrap_err().reason, reason, "{id:?}");
        }
    }
}
