//! What the operator sees of one robot at one moment: the mirror's output, the
//! live view's and `station status`'s input.

use common::monitor::LinkState;
use common::wire::SequenceReport;
use serde::{Deserialize, Serialize};

/// Events the snapshot keeps, newest last.
pub const MAX_EVENTS: usize = 8;

/// Everything the operator sees of one robot at one moment.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    pub robot_id: String,
    /// The edge announces itself as alive.
    pub edge_alive: bool,
    pub robot_time_s: f64,
    pub fsm_state: String,
    /// How the task ended, once it has.
    pub outcome: Option<String>,
    pub i_m: bool,
    pub i_f: bool,
    pub i_e: bool,
    /// Stiffness diagonal: N/m for x, y, z, then Nm/rad for the rotations.
    pub k_diag: [f64; 6],
    /// External wrench at the TCP: N for x, y, z, then Nm.
    pub f_ext: [f64; 6],
    /// TCP position in the base frame, m.
    pub tcp_pos: [f64; 3],
    /// The edge is commanding the robot over FRI.
    pub commanding: bool,
    /// The last safety trip, if any.
    pub safety: Option<String>,
    pub link: Link,
    pub recorder: Recorder,
    pub targets: Targets,
    #[serde(default)]
    pub camera: Camera,
    pub params_version: Option<u64>,
    /// Oldest first, at most [`MAX_EVENTS`].
    pub last_events: Vec<RecentEvent>,
    /// An operator command sent and not yet acknowledged.
    pub pending: Option<String>,
    pub last_ack: Option<String>,
    /// The supervising station's clearing of the scene; None when no station
    /// runs one.
    #[serde(default)]
    pub sequence: Option<Sequence>,
}

impl Snapshot {
    /// Appends an event, dropping the oldest beyond [`MAX_EVENTS`].
    pub fn push_event(&mut self, t_s: f64, text: impl Into<String>) {
        self.last_events.push(RecentEvent {
            t_s,
            text: text.into(),
        });
        let excess = self.last_events.len().saturating_sub(MAX_EVENTS);
        self.last_events.drain(..excess);
    }
}

/// The station–edge link as the station measures it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Link {
    pub state: LinkState,
    pub rtt_ms: Option<f64>,
    pub loss_pct: f64,
    /// None until the edge is first heard.
    pub since_heard_s: Option<f64>,
    pub state_rate_hz: f64,
}

/// The edge's flight recorder.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Recorder {
    /// None when the edge is not recording.
    pub path: Option<String>,
    pub messages: u64,
    pub bytes: u64,
    /// Messages the recorder's queue had no room for: the disk fell behind.
    #[serde(default)]
    pub dropped: u64,
    pub error: Option<String>,
}

/// What the station has had from the camera, through the edge.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Clouds received: streamed ones and snapshot answers.
    pub clouds: u64,
    /// Robot seconds since the newest cloud's frame; None before the first.
    pub newest_age_s: Option<f64>,
    pub snapshots_failed: u64,
    pub last_failure: Option<String>,
}

/// The grasp targets the edge works from.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Targets {
    pub count: u32,
    /// Where they came from, e.g. "perception" or a file name.
    pub source: String,
    /// None when the edge has none.
    pub age_s: Option<f64>,
}

/// Where the station's clearing of the scene stands.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Sequence {
    /// "looking", "running", "clear", "gave up", …
    pub phase: String,
    /// Clear or gave up: the station does nothing more on its own.
    pub over: bool,
    /// Tasks that ended done, and tasks started.
    pub removed: u32,
    pub tasks: u32,
    /// Once over: "done", or the word of what stopped it.
    pub outcome: Option<String>,
    /// What was tried and why it failed, once it gave up.
    pub reason: Option<String>,
    /// What the station did and saw most recently, oldest first.
    pub steps: Vec<String>,
}

impl From<&SequenceReport> for Sequence {
    fn from(r: &SequenceReport) -> Self {
        let text = |s: &str| (!s.is_empty()).then(|| s.to_owned());
        Sequence {
            phase: r.phase().word().to_owned(),
            over: r.phase().is_over(),
            removed: r.removed,
            tasks: r.tasks,
            outcome: text(&r.outcome),
            reason: text(&r.reason),
            steps: r.steps.clone(),
        }
    }
}

impl Sequence {
    /// One line: the phase, what is done, and how it ended.
    pub fn summary(&self) -> String {
        let mut line = format!(
            "{}, {} removed in {} task(s)",
            self.phase, self.removed, self.tasks
        );
        if let Some(outcome) = &self.outcome {
            line += &format!(", outcome {outcome}");
        }
        line
    }

    /// Over with a reason: the station stopped without clearing the scene.
    pub fn gave_up(&self) -> bool {
        self.over && self.reason.is_some()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RecentEvent {
    pub t_s: f64,
    pub text: String,
}
