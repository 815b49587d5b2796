//! The edge's side of the station link, sans-IO: heartbeats and the station's
//! liveliness in, the link monitor's judgement out; commands, targets and
//! parameter sets admitted (or refused, with the reason) and answered once per
//! request id; the controller's events numbered for the station; the state
//! message built from the RT thread's status. The Zenoh node
//! ([`crate::link::node`]) and the in-process lockstep both drive it, so a run
//! in the evaluation admits exactly what a deployed edge admits.

use std::collections::{HashMap, VecDeque};

use common::geometry::TargetSet;
use common::monitor::{LinkMonitor, LinkState};
use common::wire::{
    self, Ack, CommandRequest, EdgeState, EventKind, Heartbeat, NO_TARGETS_HELD, ParamInfo,
    ParamProblem, ParamsRequest, SequencePhase, SequenceReport, TASK_RUNNING, TargetsRequest,
    TaskCommandKind, WireMessage,
};

use super::events::EventLog;
use crate::core::config::link::LinkConfig;
use crate::core::config::registry::Value;
use crate::core::cycle::validate_targets;
use crate::core::events::{Event, TaskCommand};
use crate::core::params::{Params, SetError};
use crate::runtime::Controls;
use crate::runtime::channels::Status;

/// Answers kept for repeated request ids.
const ANSWERS_KEPT: usize = 256;

/// Far above a report's 16 steps of operator text; a larger one is dropped.
const MAX_SEQUENCE_REPORT_BYTES: usize = 64 * 1024;

/// The queryables a station sends requests to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Service {
    Command,
    Targets,
    Params,
}

/// Saves an applied parameter set where it persists (the overlay file); the
/// error text goes into a fault event.
pub type Persist = Box<dyn FnMut(&Params) -> Result<(), String> + Send>;

pub struct LinkService {
    params: Params,
    persist: Option<Persist>,
    log: EventLog,
    monitor: LinkMonitor,
    /// The newest heartbeat: its seq, the station's send time and when it
    /// arrived here (the service's clock).
    heartbeat_echo: (u64, u64, u64),
    last_trip: String,
    answers: HashMap<String, Ack>,
    answer_order: VecDeque<String>,
    /// A target set was passed to the controller by this service.
    targets_sent: bool,
    /// Encoded events to publish, oldest first.
    outbox: Vec<Vec<u8>>,
    malformed: u64,
    /// The supervising station's newest sequence report.
    sequence: Option<SequenceReport>,
}

impl LinkService {
    /// `now_ns` starts the link monitor's clock (any monotonic clock, the same
    /// one every later call uses).
    pub fn new(link: &LinkConfig, params: Params, persist: Option<Persist>, now_ns: u64) -> Self {
        LinkService {
            log: EventLog::new(link.event_cache),
            monitor: LinkMonitor::new(link.heartbeat, now_ns),
            params,
            persist,
            heartbeat_echo: (0, 0, 0),
            last_trip: String::new(),
            answers: HashMap::new(),
            answer_order: VecDeque::new(),
            targets_sent: false,
            outbox: Vec::new(),
            malformed: 0,
            sequence: None,
        }
    }

    /// Messages that did not decode, since the start.
    pub fn malformed(&self) -> u64 {
        self.malformed
    }

    pub fn params(&self) -> &Params {
        &self.params
    }

    /// A heartbeat's payload arrived at `now_ns`.
    pub fn heartbeat(&mut self, payload: &[u8], now_ns: u64) {
        match wire::decode::<Heartbeat>(payload) {
            Ok(hb) => {
                self.monitor.heard(now_ns);
                self.heartbeat_echo = (hb.seq, hb.sent_ns, now_ns);
            }
            Err(_) => self.malformed += 1,
        }
    }

    /// A station's sequence report arrived at robot time `t_ns`: kept for
    /// [`LinkService::sequence`], and a sequence that has just ended becomes an
    /// event, so the flight of events says why the station stopped.
    pub fn sequence_report(&mut self, payload: &[u8], t_ns: u64) {
        if payload.len() > MAX_SEQUENCE_REPORT_BYTES {
            self.malformed += 1;
            return;
        }
        let Ok(report) = wire::decode::<SequenceReport>(payload) else {
            self.malformed += 1;
            return;
        };
        let ending = |r: &SequenceReport| {
            r.phase()
                .is_over()
                .then(|| (r.phase, r.removed, r.tasks, r.reason.clone()))
        };
        let ended = ending(&report);
        if ended.is_some() && ended != self.sequence.as_ref().and_then(ending) {
            let text = match report.phase() {
                SequencePhase::GaveUp => format!(
                    "the station gave up ({}) with {} removed in {} task(s): {}",
                    report.outcome, report.removed, report.tasks, report.reason
                ),
                _ => format!(
                    "the station found the scene clear: {} removed in {} task(s)",
                    report.removed, report.tasks
                ),
            };
            let msg = wire::encode(self.log.push(t_ns, EventKind::SequenceEnded, text, "", ""));
            self.outbox.push(msg);
        }
        self.sequence = Some(report);
    }

    /// The newest sequence report, encoded, for a query; None before any.
    pub fn sequence(&self) -> Option<Vec<u8>> {
        self.sequence.as_ref().map(wire::encode)
    }

    /// The station's liveliness token appeared (`true`) or went away.
    pub fn station_liveliness(&mut self, alive: bool) {
        self.monitor.liveliness(alive);
    }

    /// Re-judges the link; a change goes to the controller, which reports it in
    /// its own events at robot time. Returns the new state when it changed.
    pub fn tick(&mut self, now_ns: u64, controls: &Controls) -> Option<LinkState> {
        let state = self.monitor.tick(now_ns)?;
        if controls.send_link(state).is_err() {
            self.note(
                controls,
                EventKind::Fault,
                format!(
                    "link {} not passed to the controller: queue full",
                    state.name()
                ),
            );
        }
        Some(state)
    }

    /// A controller event, numbered and queued for publishing.
    pub fn controller_event(&mut self, t_ns: u64, event: &Event) {
        if let Event::SafetyTrip { cause, .. } = event {
            self.last_trip = cause.to_string();
        }
        let msg = wire::encode(self.log.push_controller(t_ns, event));
        self.outbox.push(msg);
    }

    /// An event of the link itself (a command's fate, a parameter change).
    pub fn note(&mut self, controls: &Controls, kind: EventKind, text: String) {
        let t = controls.status().t_ns;
        let msg = wire::encode(self.log.push(t, kind, text, "", ""));
        self.outbox.push(msg);
    }

    /// The encoded events to publish since the last call.
    pub fn take_events(&mut self) -> Vec<Vec<u8>> {
        std::mem::take(&mut self.outbox)
    }

    /// The event history after `after_seq`, encoded.
    pub fn history(&self, after_seq: u64) -> Vec<u8> {
        wire::encode(&self.log.history(after_seq))
    }

    /// The state message of `status`, encoded at `now_ns` (the clock of
    /// [`LinkService::heartbeat`]); `None` before the first cycle (the record
    /// holds zero quaternions: nothing to say yet).
    pub fn state(&self, status: &Status, now_ns: u64) -> Option<Vec<u8>> {
        let r = &status.record;
        let pose = |x: &[f64; 7]| common::wire::Pose::from(&common::cloud::Pose::from(*x));
        let msg = EdgeState {
            schema_version: EdgeState::SCHEMA_VERSION,
            stamp_ns: status.t_ns,
            cycle: status.cycle,
            fsm_state: status.fsm_state.to_owned(),
            outcome: status.outcome.unwrap_or_default().to_owned(),
            commanding: status.commanding,
            paused: r.paused,
            i_m: r.i_m,
            i_f: r.i_f,
            i_e: r.i_e,
            stiffness: r.k_diag.to_vec(),
            damping: r.d_diag.to_vec(),
            f_ext: r.f_ext.to_vec(),
            tcp: Some(pose(&r.x_a)),
            tcp_desired: Some(pose(&r.x_d)),
            q: r.q.to_vec(),
            link: self.monitor.state().name().to_owned(),
            params_version: self.params.version(),
            heartbeat_seq: self.heartbeat_echo.0,
            heartbeat_sent_ns: self.heartbeat_echo.1,
            heartbeat_held_ns: now_ns.saturating_sub(self.heartbeat_echo.2),
            last_event_seq: self.log.last_seq(),
            targets: u32::from(status.targets),
            late_answers: status.counters.late_answers,
            step_p99_ns: status.step_p99_ns,
            last_trip: self.last_trip.clone(),
        };
        msg.check().ok()?;
        Some(wire::encode(&msg))
    }

    /// A request's payload: the encoded ack, or the error text a request that
    /// does not decode gets. A repeated id gets its first answer.
    pub fn request(
        &mut self,
        service: Service,
        payload: &[u8],
        controls: &Controls,
    ) -> Result<Vec<u8>, String> {
        match service {
            Service::Command => {
                self.answer::<CommandRequest>(payload, controls, |s, req, c| s.command(req, c))
            }
            Service::Targets => {
                self.answer::<TargetsRequest>(payload, controls, |s, req, c| s.targets(req, c))
            }
            Service::Params => {
                self.answer::<ParamsRequest>(payload, controls, |s, req, c| s.set_params(req, c))
            }
        }
    }

    fn answer<R: WireMessage + RequestId>(
        &mut self,
        payload: &[u8],
        controls: &Controls,
        handle: impl FnOnce(&mut Self, &R, &Controls) -> Ack,
    ) -> Result<Vec<u8>, String> {
        let req = match wire::decode::<R>(payload) {
            Ok(req) => req,
            Err(e) => {
                self.malformed += 1;
                return Err(e.to_string());
            }
        };
        let id = req.request_id().to_owned();
        let ack = match self.answers.get(&id) {
            Some(ack) => ack.clone(),
            None => {
                let mut ack = handle(self, &req, controls);
                ack.request_id = id.clone();
                ack.schema_version = Ack::SCHEMA_VERSION;
                ack.stamp_ns = controls.status().t_ns;
                if self.answer_order.len() == ANSWERS_KEPT
                    && let Some(old) = self.answer_order.pop_front()
                {
                    self.answers.remove(&old);
                }
                self.answer_order.push_back(id.clone());
                self.answers.insert(id, ack.clone());
                ack
            }
        };
        Ok(wire::encode(&ack))
    }

    fn command(&mut self, req: &CommandRequest, controls: &Controls) -> Ack {
        let kind = TaskCommandKind::try_from(req.command).unwrap_or(TaskCommandKind::Unspecified);
        let status = controls.status();
        let running = status.fsm_state != "Idle";
        let paused = status.record.paused;
        let (command, refusal) = match kind {
            TaskCommandKind::Start if running => (None, Some(TASK_RUNNING)),
            // Targets acked a moment ago may not have reached the RT thread yet
            // (it takes them at its next cycle, before the start).
            TaskCommandKind::Start if status.targets == 0 && !self.targets_sent => {
                (None, Some(NO_TARGETS_HELD))
            }
            TaskCommandKind::Start => (Some(TaskCommand::Start), None),
            TaskCommandKind::Pause if !running => (None, Some("no task is running")),
            TaskCommandKind::Pause if paused => (None, Some("already paused")),
            TaskCommandKind::Pause => (Some(TaskCommand::Pause), None),
            TaskCommandKind::Resume if !paused => (None, Some("not paused")),
            TaskCommandKind::Resume => (Some(TaskCommand::Resume), None),
            TaskCommandKind::Abort if !running => (None, Some("no task is running")),
            TaskCommandKind::Abort => (Some(TaskCommand::Abort), None),
            TaskCommandKind::Unspecified => (None, Some("unknown command")),
        };
        let accepted = match command {
            Some(c) => match controls.send_command(c) {
                Ok(()) => true,
                Err(e) => return refused(&e.to_string()),
            },
            None => false,
        };
        self.note(
            controls,
            EventKind::Command,
            format!(
                "{} {}",
                kind.word(),
                if accepted {
                    "accepted".to_owned()
                } else {
                    format!("refused: {}", refusal.unwrap_or(""))
                }
            ),
        );
        if accepted {
            Ack {
                accepted: true,
                ..Ack::default()
            }
        } else {
            refused(refusal.unwrap_or(""))
        }
    }

    fn targets(&mut self, req: &TargetsRequest, controls: &Controls) -> Ack {
        let Some(set) = req.targets.as_ref() else {
            return refused("no targets");
        };
        let set = match TargetSet::try_from(set) {
            Ok(set) => set,
            Err(e) => return refused(&e.to_string()),
        };
        let now = controls.status().t_ns;
        if let Err(e) = validate_targets(&self.params.config().targets, &set, now) {
            self.note(controls, EventKind::TargetsRejected, e.to_string());
            return refused(&e.to_string());
        }
        let n = set.targets.len();
        match controls.send_targets(set) {
            Ok(()) => {
                self.targets_sent = true;
                Ack {
                    accepted: true,
                    reason: format!("{n} targets"),
                    ..Ack::default()
                }
            }
            Err(e) => refused(&e.to_string()),
        }
    }

    fn set_params(&mut self, req: &ParamsRequest, controls: &Controls) -> Ack {
        let list = |p: &Params| {
            p.list()
                .into_iter()
                .map(|e| ParamInfo {
                    key: e.key.to_owned(),
                    value: e.value,
                    unit: e.unit.to_owned(),
                    min: e.min,
                    max: e.max,
                    choices: e.choices.iter().map(|c| c.to_string()).collect(),
                })
                .collect()
        };
        if req.set.is_empty() {
            return Ack {
                accepted: true,
                params_version: self.params.version(),
                params: list(&self.params),
                ..Ack::default()
            };
        }
        let changes: Vec<(String, Value)> = req
            .set
            .iter()
            .map(|p| {
                let value = if p.word.is_empty() {
                    Value::Number(p.value)
                } else {
                    Value::Word(p.word.clone())
                };
                (p.key.clone(), value)
            })
            .collect();
        let if_version = req.check_version.then_some(req.if_version);
        let before = self.params.config().clone();
        match self.params.set(&changes, if_version) {
            Ok((config, version)) => {
                if let Some(persist) = &mut self.persist
                    && let Err(e) = persist(&self.params)
                {
                    self.note(
                        controls,
                        EventKind::Fault,
                        format!("parameters applied but not persisted: {e}"),
                    );
                }
                let text = crate::core::config::registry::diff(&before, &config)
                    .iter()
                    .map(|(k, old, new)| {
                        let p = crate::core::config::registry::find(k)
                            .expect("diff names registered keys");
                        format!("{k} {} -> {}", p.display(*old), p.display(*new))
                    })
                    .collect::<Vec<_>>()
                    .join(", ");
                self.monitor.set_config(config.link.heartbeat);
                if let Err(e) = controls.send_config(config, version) {
                    self.note(
                        controls,
                        EventKind::Fault,
                        format!("parameters version {version} not applied: {e}"),
                    );
                }
                self.note(
                    controls,
                    EventKind::Params,
                    format!("version {version}: {text}"),
                );
                Ack {
                    accepted: true,
                    params_version: version,
                    params: list(&self.params),
                    ..Ack::default()
                }
            }
            Err(e) => {
                let problems = match &e {
                    SetError::VersionMismatch { .. } => Vec::new(),
                    SetError::Rejected(rejections) => rejections
                        .iter()
                        .map(|r| ParamProblem {
                            key: r.key.clone(),
                            reason: r.reason.clone(),
                            min: r.allowed.map_or(f64::NAN, |a| a.0),
                            max: r.allowed.map_or(f64::NAN, |a| a.1),
                            choices: r.choices.iter().map(|c| c.to_string()).collect(),
                        })
                        .collect(),
                };
                Ack {
                    accepted: false,
                    reason: e.to_string(),
                    params_version: self.params.version(),
                    problems,
                    ..Ack::default()
                }
            }
        }
    }
}

fn refused(reason: &str) -> Ack {
    Ack {
        accepted: false,
        reason: reason.to_owned(),
        ..Ack::default()
    }
}

/// Requests answered idempotently by their id.
trait RequestId {
    fn request_id(&self) -> &str;
}

impl RequestId for CommandRequest {
    fn request_id(&self) -> &str {
        &self.request_id
    }
}

impl RequestId for TargetsRequest {
    fn request_id(&self) -> &str {
        &self.request_id
    }
}

impl RequestId for ParamsRequest {
    fn request_id(&self) -> &str {
        &self.request_id
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use common::wire::{EdgeEvent, SequencePhase};

    use super::*;
    use crate::core::config::EdgeConfig;

    fn service() -> LinkService {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/edge.toml");
        let cfg = common::config::load::<EdgeConfig>(&path).expect("config/edge.toml");
        LinkService::new(&cfg.link.clone(), Params::new(cfg), None, 0)
    }

    fn report(phase: SequencePhase, reason: &str) -> SequenceReport {
        SequenceReport {
            schema_version: SequenceReport::SCHEMA_VERSION,
            stamp_ns: 1,
            phase: phase.into(),
            removed: 1,
            tasks: 2,
            outcome: if phase.is_over() { "no_contact" } else { "" }.into(),
            reason: reason.into(),
            steps: vec!["task 2 ended at t=71.500s: no_contact".into()],
        }
    }

    fn events(s: &mut LinkService) -> Vec<EdgeEvent> {
        s.take_events()
            .iter()
            .map(|b| wire::decode::<EdgeEvent>(b).unwrap())
            .collect()
    }

    #[test]
    fn the_newest_report_is_kept_and_its_end_is_one_event() {
        let mut s = service();
        assert_eq!(s.sequence(), None);
        s.sequence_report(&wire::encode(&report(SequencePhase::Running, "")), 10);
        assert!(events(&mut s).is_empty(), "a running sequence is no event");
        let gave_up = report(SequencePhase::GaveUp, "the task ended no_contact");
        for t in [20, 30] {
            s.sequence_report(&wire::encode(&gave_up), t);
        }
        let ended = events(&mut s);
        assert_eq!(ended.len(), 1, "the same end again is no new event");
        assert_eq!(ended[0].kind(), EventKind::SequenceEnded);
        assert_eq!(ended[0].stamp_ns, 20);
        assert_eq!(
            ended[0].text,
            "the station gave up (no_contact) with 1 removed in 2 task(s): the task ended no_contact"
        );
        assert_eq!(s.sequence(), Some(wire::encode(&gave_up)));
    }

    #[test]
    fn a_report_that_does_not_decode_or_is_too_large_is_counted_and_dropped() {
        let mut s = service();
        let good = report(SequencePhase::Looking, "");
        s.sequence_report(&wire::encode(&good), 1);
        let mut huge = report(
            SequencePhase::GaveUp,
            &"x".repeat(MAX_SEQUENCE_REPORT_BYTES),
        );
        huge.steps.clear();
        for bad in [vec![0xff; 7], wire::encode(&huge)] {
            s.sequence_report(&bad, 2);
        }
        assert_eq!(s.malformed(), 2);
        assert_eq!(
            s.sequence(),
            Some(wire::encode(&good)),
            "the last good one stays"
        );
        assert!(events(&mut s).is_empty());
    }
}
