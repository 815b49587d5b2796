//! Checks of the supervision messages between edge and station: what a receiver
//! may rely on once [`decode`](super::decode) accepted one.

use super::{
    Ack, CommandRequest, EdgeEvent, EdgeState, EventHistory, EventKind, Heartbeat, ParamsRequest,
    RequestHeader, SequencePhase, SequenceReport, TargetsRequest, TaskCommandKind, WireError,
    WireMessage,
};

const KIB: usize = 1024;
const MIB: usize = 1024 * KIB;

/// A request id is printable and short, so it can be logged and kept as a key.
const MAX_REQUEST_ID: usize = 128;
/// Far more than the edge's table; bounds what one request can make it check.
const MAX_PARAMS: usize = 256;

fn request_id(message: &'static str, id: &str) -> Result<(), WireError> {
    if id.is_empty() {
        return Err(WireError::MissingField {
            message,
            field: "request_id",
        });
    }
    if id.len() > MAX_REQUEST_ID || id.chars().any(char::is_control) {
        return Err(WireError::OutOfRange {
            message,
            field: "request_id",
            reason: "must be 1 to 128 printable characters",
        });
    }
    Ok(())
}

fn header(message: &'static str, header: Option<&RequestHeader>) -> Result<(), WireError> {
    let header = header.ok_or(WireError::MissingField {
        message,
        field: "header",
    })?;
    let zero = |field| WireError::MissingField { message, field };
    if header.session_id == 0 {
        return Err(zero("header.session_id"));
    }
    if header.seq == 0 {
        return Err(zero("header.seq"));
    }
    if header.boot_id == 0 {
        return Err(zero("header.boot_id"));
    }
    if header.expires_ns < header.sent_ns {
        return Err(WireError::OutOfRange {
            message,
            field: "header.expires_ns",
            reason: "is before header.sent_ns",
        });
    }
    Ok(())
}

fn finite(message: &'static str, field: &'static str, values: &[f64]) -> Result<(), WireError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(())
    } else {
        Err(WireError::NonFinite { message, field })
    }
}

fn length(
    message: &'static str,
    field: &'static str,
    values: &[f64],
    n: usize,
    reason: &'static str,
) -> Result<(), WireError> {
    if values.len() == n {
        Ok(())
    } else {
        Err(WireError::OutOfRange {
            message,
            field,
            reason,
        })
    }
}

impl WireMessage for EdgeState {
    const NAME: &'static str = "edge state";
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 64 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        let m = Self::NAME;
        length(m, "stiffness", &self.stiffness, 6, "must hold 6 values")?;
        length(m, "damping", &self.damping, 6, "must hold 6 values")?;
        length(m, "f_ext", &self.f_ext, 6, "must hold 6 values")?;
        length(m, "q", &self.q, 7, "must hold 7 values")?;
        finite(m, "stiffness", &self.stiffness)?;
        finite(m, "damping", &self.damping)?;
        finite(m, "f_ext", &self.f_ext)?;
        finite(m, "q", &self.q)?;
        for (field, pose) in [("tcp", &self.tcp), ("tcp_desired", &self.tcp_desired)] {
            super::messages::pose(m, field, pose.as_ref())?;
        }
        Ok(())
    }
}

impl WireMessage for Heartbeat {
    const NAME: &'static str = "heartbeat";
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        Ok(())
    }
}

impl WireMessage for EdgeEvent {
    const NAME: &'static str = "edge event";
    const SCHEMA_VERSION: u32 = 2;
    const MAX_BYTES: usize = 64 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        // Unknown non-zero kinds pass: a newer edge's event still shows its text.
        if self.kind == EventKind::Unspecified as i32 {
            return Err(WireError::MissingField {
                message: Self::NAME,
                field: "kind",
            });
        }
        Ok(())
    }
}

impl WireMessage for EventHistory {
    const NAME: &'static str = "event history";
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 8 * MIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        for event in &self.events {
            event.check()?;
        }
        if self.events.windows(2).any(|w| w[1].seq <= w[0].seq) {
            return Err(WireError::OutOfRange {
                message: Self::NAME,
                field: "events",
                reason: "must be in increasing seq order",
            });
        }
        Ok(())
    }
}

impl WireMessage for CommandRequest {
    const NAME: &'static str = "command request";
    const SCHEMA_VERSION: u32 = 2;
    const MAX_BYTES: usize = 4 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        request_id(Self::NAME, &self.request_id)?;
        header(Self::NAME, self.header.as_ref())?;
        match TaskCommandKind::try_from(self.command) {
            Ok(TaskCommandKind::Unspecified) | Err(_) => Err(WireError::OutOfRange {
                message: Self::NAME,
                field: "command",
                reason: "must be start, pause, resume or abort",
            }),
            Ok(_) => Ok(()),
        }
    }
}

impl WireMessage for TargetsRequest {
    const NAME: &'static str = "targets request";
    const SCHEMA_VERSION: u32 = 2;
    const MAX_BYTES: usize = 256 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        request_id(Self::NAME, &self.request_id)?;
        header(Self::NAME, self.header.as_ref())?;
        let set = self.targets.as_ref().ok_or(WireError::MissingField {
            message: Self::NAME,
            field: "targets",
        })?;
        crate::geometry::TargetSet::try_from(set).map(|_| ())
    }
}

impl WireMessage for ParamsRequest {
    const NAME: &'static str = "params request";
    const SCHEMA_VERSION: u32 = 2;
    const MAX_BYTES: usize = 64 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        request_id(Self::NAME, &self.request_id)?;
        header(Self::NAME, self.header.as_ref())?;
        if self.set.len() > MAX_PARAMS {
            return Err(WireError::OutOfRange {
                message: Self::NAME,
                field: "set",
                reason: "holds more than 256 values",
            });
        }
        // Non-finite values are the edge's to refuse by key, with the key's range.
        Ok(())
    }
}

impl WireMessage for Ack {
    const NAME: &'static str = "acknowledgement";
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 256 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        request_id(Self::NAME, &self.request_id)
    }
}

/// Steps a sequence report carries; the station keeps no more.
pub const MAX_SEQUENCE_STEPS: usize = 16;

impl WireMessage for SequenceReport {
    const NAME: &'static str = "sequence report";
    const SCHEMA_VERSION: u32 = 1;
    const MAX_BYTES: usize = 64 * KIB;

    fn schema_version(&self) -> u32 {
        self.schema_version
    }

    fn check(&self) -> Result<(), WireError> {
        let out_of_range = |field, reason| WireError::OutOfRange {
            message: Self::NAME,
            field,
            reason,
        };
        match SequencePhase::try_from(self.phase) {
            Ok(SequencePhase::Unspecified) | Err(_) => {
                return Err(out_of_range("phase", "is not a known phase"));
            }
            Ok(_) => {}
        }
        if self.steps.len() > MAX_SEQUENCE_STEPS {
            return Err(out_of_range("steps", "holds more than 16 lines"));
        }
        Ok(())
    }
}

impl EventKind {
    /// The kind in the words scripts and `station status --json` match on.
    pub fn word(self) -> &'static str {
        match self {
            EventKind::Unspecified => "unspecified",
            EventKind::State => "state",
            EventKind::SafetyTrip => "safety_trip",
            EventKind::SafetyLimit => "safety_limit",
            EventKind::Fault => "fault",
            EventKind::TaskEnded => "task_ended",
            EventKind::Reperceive => "reperceive",
            EventKind::GraspConfirmed => "grasp_confirmed",
            EventKind::ObjectLost => "object_lost",
            EventKind::GraspMissed => "grasp_missed",
            EventKind::GroundContact => "ground_contact",
            EventKind::Commanding => "commanding",
            EventKind::CommandIgnored => "command_ignored",
            EventKind::Link => "link",
            EventKind::LinkPolicy => "link_policy",
            EventKind::Command => "command",
            EventKind::TargetsRejected => "targets_rejected",
            EventKind::Params => "params",
            EventKind::SequenceEnded => "sequence_ended",
            EventKind::StationNote => "note",
        }
    }
}

impl SequencePhase {
    /// The operator's word for it.
    pub fn word(self) -> &'static str {
        match self {
            SequencePhase::Unspecified => "unspecified",
            SequencePhase::Looking => "looking",
            SequencePhase::SendingTargets => "sending targets",
            SequencePhase::AwaitingGo => "awaiting go",
            SequencePhase::Starting => "starting",
            SequencePhase::Running => "running",
            SequencePhase::Clear => "clear",
            SequencePhase::GaveUp => "gave up",
        }
    }

    /// The sequence is over.
    pub fn is_over(self) -> bool {
        matches!(self, SequencePhase::Clear | SequencePhase::GaveUp)
    }
}

impl TaskCommandKind {
    /// The operator's word for it.
    pub fn word(self) -> &'static str {
        match self {
            TaskCommandKind::Unspecified => "unspecified",
            TaskCommandKind::Start => "start",
            TaskCommandKind::Pause => "pause",
            TaskCommandKind::Resume => "resume",
            TaskCommandKind::Abort => "abort",
        }
    }
}
