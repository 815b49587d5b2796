//! Clears a scene stick by stick, sans-IO: asks the edge for a view, perceives
//! it, sends the targets, starts the task, watches it end, and goes round again
//! until a view after a removal holds no stick. A view that gives nothing is
//! asked for again fused from more frames (smoke scatters differently in each,
//! the debris stays put), and the operator is told why it gave nothing. A task
//! the edge ended after asking for new targets is retried on a fresh view, a
//! bounded number of times; any other failure ends the sequence with its reason.
//!
//! The shell owns the transport: it sends what [`Sequencer::poll`] asks for
//! (one request at a time), with its own timeouts and retries, and hands the
//! answer back; [`Sequencer::verdict`] says when the sequence is over.

use common::clock::ManualClock;
use common::cloud::{ExpandError, expand};
use common::config::{Validate, Validator};
use common::geometry::TargetSet;
use std::collections::VecDeque;

use common::wire::{
    Ack, MAX_SEQUENCE_STEPS, ReducedCloud, SequencePhase, SequenceReport, TASK_RUNNING,
    TaskCommandKind, WireMessage as _,
};
use nalgebra::{Isometry3, Point3};
use serde::Deserialize;

use crate::model::mirror::EdgeMirror;
use crate::model::pointing::Designation;
use crate::perception::{
    self, Cloud, GraspHeight, Lying, Perception, PerceptionConfig, PerceptionError,
    Request as Perceive,
};
use common::geometry::Hand;

/// `[sequence]` of the station's configuration.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SequenceConfig {
    /// Views without a target before the station stops looking.
    pub perceive_attempts: u32,
    /// Wait before the next view after one that gave nothing, s.
    pub perceive_retry_s: f64,
    /// Frames the edge fuses into the first, the second and every later view
    /// of a scene that gave nothing so far.
    pub fuse_frames: [u32; 3],
    /// A refused or unanswered start is sent again after this long, s…
    pub start_retry_s: f64,
    /// …this many times in all.
    pub start_attempts: u32,
    /// Fresh views the edge may ask for per stick before the station gives up.
    pub max_reperceives: u32,
    /// Tasks started in one sequence, whatever their outcome.
    pub max_tasks: u32,
    /// A stick lying on the floor nearer the wall than this (its centre, m)
    /// still blocks the site: the scene is not clear, and the operator is told.
    pub lying_near_wall_m: f64,
}

impl Default for SequenceConfig {
    fn default() -> Self {
        SequenceConfig {
            perceive_attempts: 10,
            perceive_retry_s: 1.0,
            fuse_frames: [1, 5, 15],
            start_retry_s: 1.0,
            start_attempts: 10,
            max_reperceives: 3,
            max_tasks: 12,
            lying_near_wall_m: 0.2,
        }
    }
}

impl Validate for SequenceConfig {
    fn validate(&self, v: &mut Validator) {
        v.range(
            "perceive_attempts",
            f64::from(self.perceive_attempts),
            1.0,
            1000.0,
            "frames",
        );
        v.range("perceive_retry_s", self.perceive_retry_s, 0.0, 60.0, "s");
        let frames = self.fuse_frames.map(f64::from);
        v.range_each("fuse_frames", &frames, 1.0, 100.0, "frames");
        if frames.windows(2).any(|w| w[1] < w[0]) {
            v.error(
                "fuse_frames",
                format!("{:?} must not decrease", self.fuse_frames),
            );
        }
        v.range("start_retry_s", self.start_retry_s, 0.0, 60.0, "s");
        v.range(
            "start_attempts",
            f64::from(self.start_attempts),
            1.0,
            100.0,
            "",
        );
        v.range(
            "max_reperceives",
            f64::from(self.max_reperceives),
            0.0,
            100.0,
            "",
        );
        v.range("max_tasks", f64::from(self.max_tasks), 1.0, 1000.0, "");
        v.range("lying_near_wall_m", self.lying_near_wall_m, 0.0, 5.0, "m");
    }
}

/// Perception of a reduced cloud from the edge, with what the station knows of
/// the site: the camera's mount, the hand and the grasp height.
#[derive(Debug, Clone)]
pub struct Perceiver {
    pub config: PerceptionConfig,
    /// base_from_camera for clouds that do not carry their own.
    pub camera: Isometry3<f64>,
    pub hand: Hand,
    pub grasp_height: f64,
}

#[derive(Debug, thiserror::Error)]
pub enum PerceiveCloudError {
    #[error(transparent)]
    Expand(#[from] ExpandError),
    #[error(transparent)]
    Perception(#[from] PerceptionError),
}

impl Perceiver {
    /// Perception of one reduced cloud, stamped with its frame's robot time.
    pub fn perceive(&self, cloud: &ReducedCloud) -> Result<View, PerceiveCloudError> {
        let base_points = expand(cloud)?;
        let base_from_camera = cloud
            .base_from_camera
            .as_ref()
            .and_then(|p| Isometry3::try_from(p).ok())
            .unwrap_or(self.camera);
        let camera_from_base = base_from_camera.inverse();
        let points: Vec<[f32; 3]> = base_points
            .iter()
            .map(|p| {
                let q = camera_from_base
                    * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let request = Perceive {
            base_from_camera,
            hand: self.hand,
            grasp_height: self.grasp_height,
            config: &self.config,
        };
        let perception = perception::perceive(
            Cloud {
                points: &points,
                grid: None,
            },
            &request,
            &ManualClock::default(),
        )?;
        Ok(View {
            stamp_ns: cloud.stamp_ns,
            perception,
        })
    }
}

/// What perception made of one view.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    /// Robot time of the (newest) frame, ns.
    pub stamp_ns: u64,
    pub perception: Perception,
}

impl View {
    /// The targets as the edge takes them.
    pub fn target_set(&self) -> TargetSet {
        self.perception.target_set(self.stamp_ns)
    }

    /// One line per target for the operator: its confidence and uncertainty,
    /// and where a grasp is lower than the site's height.
    fn describe_targets(&self) -> String {
        let p = &self.perception;
        p.targets
            .iter()
            .zip(&p.details)
            .map(|(t, d)| {
                let mut line = format!("confidence {:.2}, ±{:.3} m", t.confidence, t.uncertainty_m);
                if let GraspHeight::Lowered {
                    z_m,
                    site_m,
                    seen_top_m,
                } = d.grasp_height
                {
                    line += &format!(
                        ", grasped at z = {z_m:.3} m below the site's {site_m:.3} m: \
                         its seen top is at {seen_top_m:.3} m"
                    );
                }
                line
            })
            .collect::<Vec<_>>()
            .join("; ")
    }

    /// The sticks this view saw lying on the floor within `near_m` of the wall.
    fn lying_near_wall(&self, near_m: f64) -> Vec<Lying> {
        self.perception
            .rejected
            .iter()
            .filter_map(|r| r.lying)
            .filter(|l| l.from_wall_m < near_m)
            .collect()
    }

    /// Why the view holds no target: what stood in front of the wall and the
    /// rule each cluster failed.
    fn why_empty(&self) -> String {
        let rejected = &self.perception.rejected;
        if rejected.is_empty() {
            return "nothing stands in front of the wall".to_owned();
        }
        let reasons: Vec<String> = rejected
            .iter()
            .map(|r| format!("{} points {}", r.points, r.reason))
            .collect();
        format!(
            "{} cluster(s) rejected: {}",
            rejected.len(),
            reasons.join("; ")
        )
    }
}

/// What the sequencer wants sent to the edge.
#[derive(Debug, Clone, PartialEq)]
pub enum Request {
    /// A fresh camera view, reduced for perception, fused from this many of
    /// the newest frames.
    Snapshot {
        frames: u32,
    },
    Targets(TargetSet),
    Command(TaskCommandKind),
}

/// How a sequence ended.
#[derive(Debug, Clone, PartialEq)]
pub enum Verdict {
    /// A view after the last removal held no stick.
    Clear { removed: u32 },
    /// Stopped before the scene was clear.
    GaveUp {
        removed: u32,
        /// What was tried and why it failed, for the operator.
        reason: String,
        /// The edge's outcome of the last task, when one ended.
        last_outcome: Option<String>,
        /// Sticks the last view saw lying on the floor near the wall: no task
        /// here lifts them.
        lying: u32,
    },
}

impl Verdict {
    /// "done", or the word of what stopped it: the last task's outcome, or
    /// what the station itself could not do.
    pub fn outcome(&self) -> &str {
        match self {
            Verdict::Clear { .. } => "done",
            Verdict::GaveUp {
                last_outcome: Some(o),
                ..
            } => o,
            Verdict::GaveUp { lying, .. } if *lying > 0 => "stick_lying",
            Verdict::GaveUp { removed, .. } if *removed == 0 => "no_targets",
            Verdict::GaveUp { .. } => "gave_up",
        }
    }

    pub fn removed(&self) -> u32 {
        match self {
            Verdict::Clear { removed } | Verdict::GaveUp { removed, .. } => *removed,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
enum Phase {
    /// Asking for views; `empty` of them gave nothing so far.
    Perceive {
        empty: u32,
        not_before: u64,
    },
    Publish {
        set: TargetSet,
    },
    /// Targets on the edge; the operator says when.
    AwaitGo,
    Start {
        attempt: u32,
        unanswered: bool,
        not_before: u64,
    },
    /// The task runs since the edge's robot time `since`.
    Watch {
        since: u64,
    },
    Over(Verdict),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Pending {
    Snapshot { frames: u32 },
    Targets,
    Start,
}

pub struct Sequencer {
    cfg: SequenceConfig,
    perceiver: Perceiver,
    /// The operator's go is needed before each start.
    confirm: bool,
    go: bool,
    phase: Phase,
    pending: Option<Pending>,
    removed: u32,
    tasks: u32,
    /// Fresh views asked for by the edge for the current stick.
    reperceives: u32,
    /// Target sets the edge refused in a row.
    refusals: u32,
    /// Frames perceived and target sets the edge accepted.
    pub perceptions: u32,
    pub reperceives_total: u32,
    /// The edge's reperceive requests already acted on.
    handled_requests: u64,
    /// The last task end acted on (its event seq).
    handled_end: u64,
    last_outcome: Option<String>,
    /// The first task watched was already running on the edge when this
    /// station came: it supervises that task to its end.
    attached: bool,
    /// The operator's pointing, used for the next target set until a task
    /// from it ends done.
    designation: Option<Designation>,
    /// What the newest view without a target saw lying near the wall.
    lying: Vec<Lying>,
    /// The newest view without a target saw something standing that failed
    /// the stick test: the scene is not clear.
    standing: bool,
    lines: Vec<String>,
    /// The newest lines, kept for the report.
    steps: VecDeque<String>,
}

fn seconds(ns: u64) -> f64 {
    ns as f64 * 1e-9
}

fn after(now_ns: u64, s: f64) -> u64 {
    now_ns.saturating_add((s.max(0.0) * 1e9) as u64)
}

impl Sequencer {
    /// `confirm`: wait for [`Sequencer::go`] before each start; otherwise start
    /// as soon as the targets are on the edge.
    pub fn new(
        cfg: SequenceConfig,
        perceiver: Perceiver,
        confirm: bool,
        mirror: &EdgeMirror,
    ) -> Self {
        Sequencer {
            cfg,
            perceiver,
            confirm,
            go: false,
            phase: Phase::Perceive {
                empty: 0,
                not_before: 0,
            },
            pending: None,
            removed: 0,
            tasks: 0,
            reperceives: 0,
            refusals: 0,
            perceptions: 0,
            reperceives_total: 0,
            handled_requests: mirror.reperceive_requests(),
            handled_end: mirror.last_task_end().map_or(0, |e| e.seq),
            last_outcome: None,
            attached: false,
            designation: None,
            lying: Vec::new(),
            standing: false,
            lines: Vec::new(),
            steps: VecDeque::with_capacity(MAX_SEQUENCE_STEPS),
        }
    }

    /// The next target set comes from `designation` (perception's stick near
    /// it, or a hypothesis the touch search verifies) instead of the view alone.
    /// A sequence that is over starts again on it: the operator has seen
    /// what the station could not.
    pub fn designate(&mut self, designation: Designation) {
        let [x, y, z] = designation.point;
        self.designation = Some(designation);
        let again = matches!(self.phase, Phase::Over(_));
        self.say(format!(
            "the operator designated a stick near x={x:.3}, y={y:.3}, z={z:.3} m \
             (±{:.3} m){}",
            designation.radius_m,
            if again { "; looking again" } else { "" }
        ));
        if again {
            self.reperceives = 0;
            self.refusals = 0;
            self.phase = Phase::Perceive {
                empty: 0,
                not_before: 0,
            };
        }
    }

    /// This station found a task under way and supervised it.
    pub fn attached(&self) -> bool {
        self.attached
    }

    pub fn verdict(&self) -> Option<&Verdict> {
        match &self.phase {
            Phase::Over(v) => Some(v),
            _ => None,
        }
    }

    /// Targets are on the edge and the operator's go is awaited.
    pub fn awaiting_go(&self) -> bool {
        self.phase == Phase::AwaitGo
    }

    /// The operator's go for the next start.
    pub fn go(&mut self) {
        self.go = true;
    }

    /// Sticks removed so far (tasks that ended done).
    pub fn removed(&self) -> u32 {
        self.removed
    }

    /// Lines for the operator since the last call, oldest first.
    pub fn take_lines(&mut self) -> Vec<String> {
        std::mem::take(&mut self.lines)
    }

    fn say(&mut self, line: String) {
        if self.steps.len() == MAX_SEQUENCE_STEPS {
            self.steps.pop_front();
        }
        self.steps.push_back(line.clone());
        self.lines.push(line);
    }

    /// Where the sequence stands, stamped with the edge's robot time `stamp_ns`.
    pub fn report(&self, stamp_ns: u64) -> SequenceReport {
        let phase = match &self.phase {
            Phase::Perceive { .. } => SequencePhase::Looking,
            Phase::Publish { .. } => SequencePhase::SendingTargets,
            Phase::AwaitGo => SequencePhase::AwaitingGo,
            Phase::Start { .. } => SequencePhase::Starting,
            Phase::Watch { .. } => SequencePhase::Running,
            Phase::Over(Verdict::Clear { .. }) => SequencePhase::Clear,
            Phase::Over(Verdict::GaveUp { .. }) => SequencePhase::GaveUp,
        };
        let (outcome, reason) = match self.verdict() {
            Some(v @ Verdict::GaveUp { reason, .. }) => (v.outcome().to_owned(), reason.clone()),
            Some(v) => (v.outcome().to_owned(), String::new()),
            None => (String::new(), String::new()),
        };
        SequenceReport {
            schema_version: SequenceReport::SCHEMA_VERSION,
            stamp_ns,
            phase: phase.into(),
            removed: self.removed,
            tasks: self.tasks,
            outcome,
            reason,
            steps: self.steps.iter().cloned().collect(),
        }
    }

    /// Ends the sequence now (the operator quit, the run's time is up).
    pub fn stop(&mut self, reason: &str) {
        if self.verdict().is_none() {
            self.give_up(reason.to_owned());
        }
    }

    /// What to send now, if anything; `now_ns` on the shell's clock.
    pub fn poll(&mut self, now_ns: u64, mirror: &EdgeMirror) -> Option<Request> {
        if self.pending.is_some() {
            return None;
        }
        match self.phase.clone() {
            // Until this station's first task, a task seen running came from a
            // station before it, also after a view or a refused start.
            Phase::Perceive { .. }
            | Phase::Publish { .. }
            | Phase::AwaitGo
            | Phase::Start { .. }
                if self.tasks == 0 && self.attach(mirror) =>
            {
                self.poll(now_ns, mirror)
            }
            Phase::Perceive { empty, not_before } if now_ns >= not_before => {
                let frames = self.frames_for(empty);
                self.pending = Some(Pending::Snapshot { frames });
                Some(Request::Snapshot { frames })
            }
            Phase::Publish { set } => {
                self.pending = Some(Pending::Targets);
                Some(Request::Targets(set))
            }
            Phase::AwaitGo if self.go || !self.confirm => {
                self.go = false;
                self.phase = Phase::Start {
                    attempt: 1,
                    unanswered: false,
                    not_before: now_ns,
                };
                self.poll(now_ns, mirror)
            }
            Phase::Start { not_before, .. } if now_ns >= not_before => {
                self.pending = Some(Pending::Start);
                Some(Request::Command(TaskCommandKind::Start))
            }
            Phase::Watch { since } => {
                self.watch(now_ns, since, mirror);
                if matches!(self.phase, Phase::Watch { .. }) {
                    None
                } else {
                    self.poll(now_ns, mirror)
                }
            }
            _ => None,
        }
    }

    /// Before this station's first task: a task the edge reports running (a
    /// station before this one started it) is watched to its end instead of
    /// perceiving a scene the arm is working in.
    fn attach(&mut self, mirror: &EdgeMirror) -> bool {
        let Some(state) = mirror.state() else {
            return false;
        };
        if state.fsm_state == "Idle" || !state.outcome.is_empty() {
            return false;
        }
        self.tasks = 1;
        self.attached = true;
        self.say(format!(
            "attached to the task running on the edge ({} at t={:.3}s); supervising it to its end",
            state.fsm_state,
            seconds(state.stamp_ns)
        ));
        self.phase = Phase::Watch {
            since: state.stamp_ns,
        };
        true
    }

    /// Frames to fuse into a view after `empty` views that gave nothing.
    fn frames_for(&self, empty: u32) -> u32 {
        let ladder = &self.cfg.fuse_frames;
        ladder[(empty as usize).min(ladder.len() - 1)]
    }

    /// The answer to a [`Request::Snapshot`]: perceived here.
    pub fn on_snapshot(&mut self, now_ns: u64, answer: Result<ReducedCloud, String>) {
        if let (Some(d), Ok(cloud)) = (self.designation, &answer) {
            match self.perceiver.perceive(cloud) {
                Ok(view) => self.on_view(now_ns, Ok(view)),
                Err(e) => {
                    let awaited = matches!(self.pending.take(), Some(Pending::Snapshot { .. }));
                    if awaited && matches!(self.phase, Phase::Perceive { .. }) {
                        let note = format!(" (perception: {e})");
                        self.designated(d, cloud.stamp_ns, None, &note);
                    }
                }
            }
            return;
        }
        let view = match answer {
            Ok(cloud) => self
                .perceiver
                .perceive(&cloud)
                .map_err(|e| format!("perception: {e}")),
            Err(e) => Err(format!("camera snapshot: {e}")),
        };
        self.on_view(now_ns, view);
    }

    /// What a [`Request::Snapshot`] showed: perception of the view, or why
    /// there is none.
    pub fn on_view(&mut self, now_ns: u64, view: Result<View, String>) {
        let Some(Pending::Snapshot { frames }) = self.pending else {
            return;
        };
        self.pending = None;
        let Phase::Perceive { empty, .. } = self.phase else {
            return;
        };
        if let (Some(d), Ok(view)) = (self.designation, &view) {
            return self.designated(d, view.stamp_ns, Some(view), "");
        }
        let fused = match frames {
            1 => "1 frame".to_owned(),
            n => format!("{n} fused frames"),
        };
        let problem = match view {
            Ok(view) if !view.perception.targets.is_empty() => {
                self.lying.clear();
                self.perceptions += 1;
                self.say(format!(
                    "perception: {} target(s) in the view at t={:.3}s ({fused}): {}",
                    view.perception.targets.len(),
                    seconds(view.stamp_ns),
                    view.describe_targets()
                ));
                self.phase = Phase::Publish {
                    set: view.target_set(),
                };
                return;
            }
            Ok(view) => {
                self.lying = view.lying_near_wall(self.cfg.lying_near_wall_m);
                self.standing = view.perception.rejected.iter().any(|r| r.lying.is_none());
                format!(
                    "no targets in the view at t={:.3}s ({fused}): {}",
                    seconds(view.stamp_ns),
                    view.why_empty()
                )
            }
            Err(e) => format!("{e} ({fused})"),
        };
        let empty = empty + 1;
        if empty < self.cfg.perceive_attempts {
            self.say(format!(
                "{problem}; next view fused from {} frame(s) ({empty} of {})",
                self.frames_for(empty),
                self.cfg.perceive_attempts
            ));
            self.phase = Phase::Perceive {
                empty,
                not_before: after(now_ns, self.cfg.perceive_retry_s),
            };
        } else if !self.lying.is_empty() {
            let sticks: Vec<String> = self
                .lying
                .iter()
                .map(|l| {
                    let [x, y, _] = l.centre;
                    format!(
                        "{:.2} m long at x={x:.2}, y={y:.2} m, {:.2} m from the wall",
                        l.length_m, l.from_wall_m
                    )
                })
                .collect();
            self.give_up(format!(
                "{problem}; {} stick(s) lie on the floor within {:.2} m of the wall ({}): \
                 this task lifts leaning sticks only, clear them by hand",
                sticks.len(),
                self.cfg.lying_near_wall_m,
                sticks.join("; ")
            ));
        } else if self.standing {
            self.give_up(format!(
                "{problem}; none in {empty} views: what stands in front of the wall is \
                 no stick the hand can take, clear it by hand"
            ));
        } else if self.removed > 0 && self.last_outcome.as_deref() == Some("done") {
            self.say(format!(
                "{problem}; none in {empty} views after {} removal(s): the scene is clear",
                self.removed
            ));
            self.phase = Phase::Over(Verdict::Clear {
                removed: self.removed,
            });
        } else {
            self.give_up(format!("{problem}; none in {empty} views"));
        }
    }

    /// The answer to a snapshot while the operator's designation stands: its
    /// target set, whatever the view held.
    fn designated(&mut self, d: Designation, stamp_ns: u64, view: Option<&View>, note: &str) {
        let (set, line) = d.target_set(stamp_ns, view);
        self.perceptions += 1;
        self.say(format!("{line}{note}"));
        self.phase = Phase::Publish { set };
    }

    /// The answer to a [`Request::Targets`] or a start.
    pub fn on_ack(&mut self, now_ns: u64, answer: Result<Ack, String>) {
        match self.pending.take() {
            Some(Pending::Targets) => self.on_targets_ack(now_ns, answer),
            Some(Pending::Start) => self.on_start_ack(now_ns, answer),
            other => self.pending = other,
        }
    }

    fn on_targets_ack(&mut self, now_ns: u64, answer: Result<Ack, String>) {
        match answer {
            Ok(ack) if ack.accepted => {
                self.refusals = 0;
                self.say("targets on the edge".to_owned());
                self.phase = Phase::AwaitGo;
                if self.confirm {
                    self.say("waiting for the operator to start".to_owned());
                }
            }
            other => {
                let why = match other {
                    Ok(ack) => format!("refused: {}", ack.reason),
                    Err(e) => format!("not answered: {e}"),
                };
                // A scene whose every view the edge refuses does not change
                // by looking again forever.
                self.refusals += 1;
                if self.refusals >= self.cfg.perceive_attempts {
                    self.give_up(format!(
                        "the targets of {} views in a row were {why}",
                        self.refusals
                    ));
                    return;
                }
                self.say(format!("targets {why}; perceiving a new frame"));
                self.phase = Phase::Perceive {
                    empty: 0,
                    not_before: after(now_ns, self.cfg.perceive_retry_s),
                };
            }
        }
    }

    fn on_start_ack(&mut self, now_ns: u64, answer: Result<Ack, String>) {
        let Phase::Start {
            attempt,
            unanswered,
            ..
        } = self.phase
        else {
            return;
        };
        let failed = match &answer {
            Ok(ack) if ack.accepted || (unanswered && ack.reason == TASK_RUNNING) => {
                self.tasks += 1;
                self.say(format!(
                    "task {} started at t={:.3}s",
                    self.tasks,
                    seconds(ack.stamp_ns)
                ));
                self.phase = Phase::Watch {
                    since: ack.stamp_ns,
                };
                return;
            }
            Ok(ack) => format!("start refused: {}", ack.reason),
            Err(e) => format!("start not answered: {e}"),
        };
        let unanswered = unanswered || answer.is_err();
        if attempt < self.cfg.start_attempts {
            self.say(format!(
                "{failed} (attempt {attempt} of {})",
                self.cfg.start_attempts
            ));
            self.phase = Phase::Start {
                attempt: attempt + 1,
                unanswered,
                not_before: after(now_ns, self.cfg.start_retry_s),
            };
        } else {
            self.give_up(format!("{failed} after {attempt} attempts"));
        }
    }

    fn watch(&mut self, now_ns: u64, since: u64, mirror: &EdgeMirror) {
        let Some(end) = mirror.last_task_end() else {
            return;
        };
        if end.seq <= self.handled_end || end.stamp_ns < since {
            return;
        }
        self.handled_end = end.seq;
        let outcome = end.outcome.clone();
        let asked = mirror.reperceive_requests() > self.handled_requests;
        self.handled_requests = mirror.reperceive_requests();
        self.say(format!(
            "task {} ended at t={:.3}s: {outcome}",
            self.tasks,
            seconds(end.stamp_ns)
        ));
        self.last_outcome = Some(outcome.clone());
        let fresh = Phase::Perceive {
            empty: 0,
            not_before: now_ns,
        };
        if self.tasks >= self.cfg.max_tasks {
            self.give_up(format!("{} tasks started, the most allowed", self.tasks));
        } else if outcome == "done" {
            self.removed += 1;
            self.reperceives = 0;
            self.designation = None;
            self.phase = fresh;
        } else if asked && self.reperceives < self.cfg.max_reperceives {
            self.reperceives += 1;
            self.reperceives_total += 1;
            self.say(format!(
                "the edge asked for new targets ({} of {})",
                self.reperceives, self.cfg.max_reperceives
            ));
            self.phase = fresh;
        } else {
            let tried = if asked {
                format!(", after {} fresh views", self.reperceives)
            } else {
                String::new()
            };
            self.give_up(format!("the task ended {outcome}{tried}"));
        }
    }

    fn give_up(&mut self, reason: String) {
        self.say(format!("giving up: {reason}"));
        self.phase = Phase::Over(Verdict::GaveUp {
            removed: self.removed,
            reason,
            last_outcome: self.last_outcome.clone().filter(|o| o != "done"),
            lying: self.lying.len() as u32,
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::geometry::{GraspFrame, InteractionField, Target};
    use common::monitor::MonitorConfig;
    use common::robot::Handedness;
    use common::wire::{EdgeEvent, EventKind, WireMessage};

    use crate::perception::{Rejected, TargetDetail, Timing, Uncertainty, WallPlane};

    const S: u64 = 1_000_000_000;

    fn mirror() -> EdgeMirror {
        EdgeMirror::new(
            "r1",
            MonitorConfig {
                degraded_after_s: 0.3,
                lost_after_s: 1.0,
                degraded_loss: 0.3,
                window_s: 2.0,
                expected_period_s: 0.01,
            },
            0,
        )
    }

    fn sequencer(confirm: bool, mirror: &EdgeMirror) -> Sequencer {
        let cfg = SequenceConfig {
            perceive_attempts: 3,
            max_reperceives: 1,
            ..SequenceConfig::default()
        };
        sequencer_with(cfg, confirm, mirror)
    }

    fn sequencer_with(cfg: SequenceConfig, confirm: bool, mirror: &EdgeMirror) -> Sequencer {
        let perceiver = Perceiver {
            config: PerceptionConfig::default(),
            camera: Isometry3::identity(),
            hand: Hand {
                palm_width: 0.085,
                finger_length: 0.1,
                handedness: Handedness::Right,
            },
            grasp_height: 0.55,
        };
        Sequencer::new(cfg, perceiver, confirm, mirror)
    }

    fn target() -> Target {
        Target {
            grasp: GraspFrame {
                position: [0.75, 0.0, 0.55],
                x_axis: [0.0, 0.0, 1.0],
                y_axis: [0.0, 1.0, 0.0],
                z_axis: [-1.0, 0.0, 0.0],
            },
            field: InteractionField {
                p0: [0.7, 0.0, 0.0],
                p1: [0.8, 0.0, 1.0],
                radius: 0.1,
            },
            length: 1.0,
            confidence: 0.9,
            uncertainty_m: 0.01,
            points: 500,
        }
    }

    fn detail(grasp_height: GraspHeight) -> TargetDetail {
        TargetDetail {
            grasp_height,
            uncertainty: Uncertainty {
                fit_m: 0.01,
                extrapolation_m: 0.0,
                smoke_m: 0.0,
                calibration_m: 0.0,
                axis_deg: 2.0,
            },
        }
    }

    /// A view of `n` sticks, each grasped at the site's height.
    fn view(n: usize, stamp_ns: u64) -> View {
        View {
            stamp_ns,
            perception: Perception {
                plane: WallPlane {
                    normal: [-1.0, 0.0, 0.0],
                    offset: 0.8,
                },
                targets: vec![target(); n],
                details: vec![detail(GraspHeight::Site { z_m: 0.55 }); n],
                rejected: Vec::new(),
                timing_ms: Timing::default(),
            },
        }
    }

    /// A view in which every cluster failed the stick test.
    fn rejected(stamp_ns: u64, reasons: &[(u32, &str)]) -> View {
        let mut v = view(0, stamp_ns);
        v.perception.rejected = reasons
            .iter()
            .map(|&(points, reason)| Rejected {
                points,
                reason: reason.into(),
                lying: None,
            })
            .collect();
        v
    }

    fn ack(accepted: bool, reason: &str, stamp_ns: u64) -> Result<Ack, String> {
        Ok(Ack {
            accepted,
            reason: reason.into(),
            stamp_ns,
            ..Ack::default()
        })
    }

    fn event(seq: u64, stamp_ns: u64, kind: EventKind, outcome: &str) -> EdgeEvent {
        EdgeEvent {
            schema_version: EdgeEvent::SCHEMA_VERSION,
            seq,
            stamp_ns,
            kind: kind as i32,
            text: kind.word().into(),
            outcome: outcome.into(),
            ..EdgeEvent::default()
        }
    }

    /// Drives one stick from the view to the running task; returns the time.
    /// A view of `sticks`, its targets acked, up to the START sent.
    fn up_to_start(s: &mut Sequencer, c: &EdgeMirror, now: u64, sticks: usize) {
        assert_eq!(s.poll(now, c), Some(Request::Snapshot { frames: 1 }));
        s.on_view(now, Ok(view(sticks, now)));
        assert!(matches!(s.poll(now, c), Some(Request::Targets(t)) if t.targets.len() == sticks));
        s.on_ack(now, ack(true, "", now));
        assert_eq!(
            s.poll(now, c),
            Some(Request::Command(TaskCommandKind::Start))
        );
    }

    fn start_one(s: &mut Sequencer, c: &EdgeMirror, now: u64, sticks: usize) -> u64 {
        up_to_start(s, c, now, sticks);
        s.on_ack(now, ack(true, "", now + 1));
        assert_eq!(s.poll(now, c), None, "watching the task");
        now + 1
    }

    #[test]
    fn a_scene_of_two_sticks_is_cleared_stick_by_stick_until_a_view_holds_none() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        let started = start_one(&mut s, &c, S, 2);
        c.on_event(event(1, started + 50 * S, EventKind::TaskEnded, "done"));
        let t = started + 51 * S;
        let started = start_one(&mut s, &c, t, 1);
        assert_eq!(s.removed(), 1);
        c.on_event(event(2, started + 50 * S, EventKind::TaskEnded, "done"));
        let mut t = started + 51 * S;
        for frames in [1, 5, 15] {
            assert_eq!(s.poll(t, &c), Some(Request::Snapshot { frames }));
            s.on_view(t, Ok(view(0, t)));
            t += 2 * S;
        }
        assert_eq!(s.verdict(), Some(&Verdict::Clear { removed: 2 }));
        assert_eq!(s.verdict().map(Verdict::outcome), Some("done"));
        assert_eq!(s.perceptions, 2);
    }

    #[test]
    fn targets_the_edge_keeps_refusing_end_in_a_give_up_not_a_loop() {
        let c = mirror();
        let mut s = sequencer(false, &c);
        let mut t = S;
        let mut views = 0;
        while s.verdict().is_none() && views < 100 {
            assert!(matches!(s.poll(t, &c), Some(Request::Snapshot { .. })));
            s.on_view(t, Ok(view(1, t)));
            assert!(matches!(s.poll(t, &c), Some(Request::Targets(_))));
            s.on_ack(t, ack(false, "no target reaches the minimum confidence", t));
            views += 1;
            t += 2 * S;
        }
        assert_eq!(views, 3, "the test sequencer's perceive_attempts");
        let Some(Verdict::GaveUp { reason, .. }) = s.verdict() else {
            panic!("{:?}", s.verdict());
        };
        assert!(
            reason.contains("3 views in a row") && reason.contains("minimum confidence"),
            "{reason}"
        );
    }

    /// One stick removed, then `view_of(t)` for every view after it until the
    /// sequencer's verdict.
    fn after_one_removal(view_of: impl Fn(u64) -> View) -> Verdict {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        let started = start_one(&mut s, &c, S, 1);
        c.on_event(event(1, started + 50 * S, EventKind::TaskEnded, "done"));
        let mut t = started + 51 * S;
        while s.verdict().is_none() {
            assert!(matches!(s.poll(t, &c), Some(Request::Snapshot { .. })));
            s.on_view(t, Ok(view_of(t)));
            t += 2 * S;
        }
        s.verdict().cloned().expect("a verdict")
    }

    #[test]
    fn a_stick_lying_by_the_wall_is_reported_not_called_clear() {
        let lying = |from_wall_m: f64| Rejected {
            points: 400,
            reason: "lies on the floor".into(),
            lying: Some(Lying {
                centre: [0.8 - from_wall_m, 0.3, 0.03],
                length_m: 0.6,
                from_wall_m,
            }),
        };
        for (near, far, verdict) in [(true, true, "stick_lying"), (false, true, "done")] {
            let v = after_one_removal(|t| {
                let mut v = view(0, t);
                v.perception.rejected = [(near, 0.12), (far, 0.5)]
                    .iter()
                    .filter(|(seen, _)| *seen)
                    .map(|&(_, d)| lying(d))
                    .collect();
                v
            });
            assert_eq!(v.outcome(), verdict, "{v:?}");
            if let Verdict::GaveUp { reason, lying, .. } = &v {
                assert_eq!(*lying, 1, "only the one by the wall counts");
                assert!(
                    reason.contains("1 stick(s) lie on the floor")
                        && reason.contains("x=0.68, y=0.30")
                        && reason.contains("clear them by hand"),
                    "{reason}"
                );
            }
        }
    }

    #[test]
    fn something_standing_that_is_no_stick_is_not_called_clear() {
        let wide = "too wide: 0.170 m, not narrower than the palm (0.085 m)";
        let v = after_one_removal(|t| rejected(t, &[(2257, wide)]));
        let Verdict::GaveUp { reason, .. } = v else {
            panic!("{v:?}");
        };
        assert!(
            reason.contains("too wide: 0.170 m") && reason.contains("clear it by hand"),
            "{reason}"
        );
    }

    #[test]
    fn the_report_follows_the_sequence_and_says_why_it_gave_up() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        let phase = |s: &Sequencer| s.report(0).phase();
        assert_eq!(phase(&s), SequencePhase::Looking);
        let started = start_one(&mut s, &c, S, 1);
        let report = s.report(started);
        assert_eq!(
            (report.phase(), report.tasks, report.stamp_ns),
            (SequencePhase::Running, 1, started)
        );
        assert_eq!(report.steps.last().unwrap(), "task 1 started at t=1.000s");
        c.on_event(event(
            1,
            started + 50 * S,
            EventKind::TaskEnded,
            "no_contact",
        ));
        assert_eq!(s.poll(started + 51 * S, &c), None);
        let report = s.report(started + 51 * S);
        assert_eq!(report.phase(), SequencePhase::GaveUp);
        assert_eq!((report.removed, report.outcome.as_str()), (0, "no_contact"));
        assert_eq!(report.reason, "the task ended no_contact");
        assert_eq!(
            report.steps.last().unwrap(),
            "giving up: the task ended no_contact"
        );
        assert!(common::wire::decode::<SequenceReport>(&common::wire::encode(&report)).is_ok());
    }

    #[test]
    fn the_report_keeps_only_the_newest_steps() {
        let c = mirror();
        let mut s = sequencer_with(
            SequenceConfig {
                perceive_attempts: 40,
                ..SequenceConfig::default()
            },
            false,
            &c,
        );
        let mut t = S;
        for _ in 0..30 {
            assert!(matches!(s.poll(t, &c), Some(Request::Snapshot { .. })));
            s.on_view(t, Ok(view(0, t)));
            t += 2 * S;
        }
        let report = s.report(t);
        assert_eq!(report.steps.len(), MAX_SEQUENCE_STEPS);
        assert!(
            report.steps.last().unwrap().contains("(30 of 40)"),
            "{report:?}"
        );
    }

    #[test]
    fn a_designation_after_a_give_up_looks_again_at_the_point() {
        let c = mirror();
        let mut s = sequencer(false, &c);
        let mut t = S;
        while s.verdict().is_none() {
            assert!(matches!(s.poll(t, &c), Some(Request::Snapshot { .. })));
            s.on_view(t, Ok(view(0, t)));
            t += 2 * S;
        }
        assert_eq!(s.report(t).phase(), SequencePhase::GaveUp);
        s.designate(Designation::new([0.75, 0.0, 0.5], 0.06).unwrap());
        assert_eq!(s.report(t).phase(), SequencePhase::Looking);
        assert!(
            s.take_lines()
                .last()
                .unwrap()
                .ends_with("(±0.060 m); looking again"),
            "the operator is told"
        );
        assert_eq!(s.poll(t, &c), Some(Request::Snapshot { frames: 1 }));
        s.on_view(t, Ok(view(0, t)));
        let Some(Request::Targets(set)) = s.poll(t, &c) else {
            panic!("the designation gives a target on an empty view");
        };
        assert_eq!(set.source, "operator");
        assert_eq!(set.targets[0].uncertainty_m, 0.06 / 3.0);
    }

    #[test]
    fn a_station_that_finds_a_task_running_supervises_it_to_its_end() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        let running = common::wire::EdgeState {
            stamp_ns: 40 * S,
            fsm_state: "Hold".into(),
            stiffness: vec![100.0; 6],
            f_ext: vec![0.0; 6],
            ..common::wire::EdgeState::default()
        };
        c.on_state(running, 40 * S);
        assert_eq!(s.poll(40 * S, &c), None, "no view while the arm works");
        assert!(s.attached());
        assert!(
            s.take_lines()[0].starts_with("attached to the task running on the edge (Hold"),
            "the operator is told"
        );
        c.on_event(event(1, 70 * S, EventKind::TaskEnded, "done"));
        assert_eq!(s.poll(71 * S, &c), Some(Request::Snapshot { frames: 1 }));
        assert_eq!(s.removed(), 1);
        for i in 0..3 {
            s.on_view(71 * S + i * 10 * S, Ok(view(0, 71 * S)));
            s.poll(71 * S + (i + 1) * 10 * S, &c);
        }
        assert_eq!(s.verdict(), Some(&Verdict::Clear { removed: 1 }));
    }

    #[test]
    fn a_start_refused_because_a_task_runs_attaches_to_it_instead_of_retrying() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        // The first view went out before the edge's first state arrived.
        up_to_start(&mut s, &c, 0, 1);
        c.on_state(
            common::wire::EdgeState {
                stamp_ns: S,
                fsm_state: "Pick".into(),
                stiffness: vec![100.0; 6],
                f_ext: vec![0.0; 6],
                ..common::wire::EdgeState::default()
            },
            S,
        );
        s.on_ack(S, ack(false, TASK_RUNNING, S));
        assert_eq!(s.poll(3 * S, &c), None, "no second start");
        assert!(s.attached());
        assert!(
            s.take_lines()
                .iter()
                .any(|l| l.starts_with("attached to the task running on the edge (Pick")),
            "the operator is told"
        );
    }

    #[test]
    fn a_designation_sends_a_target_where_the_view_saw_none_and_ends_with_the_task() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        s.designate(Designation::new([0.75, 0.1, 0.55], 0.06).unwrap());
        assert_eq!(s.poll(S, &c), Some(Request::Snapshot { frames: 1 }));
        s.on_view(S, Ok(view(0, S)));
        let Some(Request::Targets(set)) = s.poll(S, &c) else {
            panic!("the designation is sent at once")
        };
        assert_eq!((set.source.as_str(), set.targets.len()), ("operator", 1));
        assert!((set.targets[0].uncertainty_m - 0.02).abs() < 1e-12);
        let lines = s.take_lines();
        assert!(lines[0].starts_with("the operator designated a stick near x=0.750"));
        assert!(
            lines[1].contains("no stick seen within 0.060 m"),
            "{lines:?}"
        );
        s.on_ack(S, ack(true, "", S));
        assert_eq!(
            s.poll(S, &c),
            Some(Request::Command(TaskCommandKind::Start))
        );
        s.on_ack(S, ack(true, "", S + 1));
        c.on_event(event(1, 60 * S, EventKind::TaskEnded, "done"));
        assert_eq!(s.poll(61 * S, &c), Some(Request::Snapshot { frames: 1 }));
        s.on_view(61 * S, Ok(view(1, 61 * S)));
        let Some(Request::Targets(set)) = s.poll(61 * S, &c) else {
            panic!("perception's targets once the designated stick is gone")
        };
        assert_eq!(set.source, "perception");
    }

    #[test]
    fn a_view_waits_out_the_retry_after_one_that_gave_nothing() {
        let c = mirror();
        let mut s = sequencer(false, &c);
        assert_eq!(s.poll(0, &c), Some(Request::Snapshot { frames: 1 }));
        s.on_view(0, Err("camera snapshot: no camera frame yet".into()));
        assert_eq!(s.poll(S / 2, &c), None);
        assert_eq!(s.poll(S, &c), Some(Request::Snapshot { frames: 5 }));
        s.on_view(S, Ok(view(0, S)));
        assert_eq!(s.poll(2 * S, &c), Some(Request::Snapshot { frames: 15 }));
        s.on_view(2 * S, Ok(view(0, 2 * S)));
        match s.verdict() {
            Some(v @ Verdict::GaveUp { reason, .. }) => {
                assert_eq!(v.outcome(), "no_targets");
                assert!(reason.contains("none in 3 views"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        let lines = s.take_lines();
        assert!(
            lines[0].contains("no camera frame yet (1 frame)")
                && lines[0].contains("next view fused from 5 frame(s)"),
            "{lines:?}"
        );
    }

    #[test]
    fn a_running_task_after_an_unanswered_start_is_ours_and_otherwise_a_refusal() {
        let c = mirror();
        let mut s = sequencer(false, &c);
        up_to_start(&mut s, &c, 0, 1);
        s.on_ack(0, ack(false, TASK_RUNNING, 5));
        assert_eq!(s.poll(S / 2, &c), None, "a refusal waits for the retry");
        assert_eq!(
            s.poll(S, &c),
            Some(Request::Command(TaskCommandKind::Start))
        );
        s.on_ack(S, Err("no answer".into()));
        assert_eq!(
            s.poll(2 * S, &c),
            Some(Request::Command(TaskCommandKind::Start))
        );
        s.on_ack(2 * S, ack(false, TASK_RUNNING, 7));
        assert_eq!(s.poll(3 * S, &c), None);
        assert!(s.take_lines().iter().any(|l| l.contains("task 1 started")));
    }

    #[test]
    fn a_task_that_asked_for_new_targets_is_retried_a_bounded_number_of_times() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        let started = start_one(&mut s, &c, S, 1);
        c.on_event(event(1, started + S, EventKind::Reperceive, ""));
        c.on_event(event(
            2,
            started + 2 * S,
            EventKind::TaskEnded,
            "no_contact",
        ));
        let started = start_one(&mut s, &c, started + 3 * S, 1);
        c.on_event(event(3, started + S, EventKind::Reperceive, ""));
        c.on_event(event(
            4,
            started + 2 * S,
            EventKind::TaskEnded,
            "no_contact",
        ));
        assert_eq!(s.poll(started + 3 * S, &c), None);
        match s.verdict() {
            Some(v @ Verdict::GaveUp { reason, .. }) => {
                assert_eq!(v.outcome(), "no_contact");
                assert!(reason.contains("after 1 fresh views"), "{reason}");
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(s.reperceives_total, 1);
    }

    #[test]
    fn a_failure_without_a_request_for_targets_ends_the_sequence() {
        let mut c = mirror();
        let mut s = sequencer(false, &c);
        let started = start_one(&mut s, &c, S, 1);
        c.on_event(event(1, started - 1, EventKind::TaskEnded, "done"));
        assert_eq!(
            s.poll(started + S, &c),
            None,
            "an end before the start is not ours"
        );
        assert!(s.verdict().is_none());
        c.on_event(event(2, started + S, EventKind::TaskEnded, "safety_stop"));
        s.poll(started + 2 * S, &c);
        assert_eq!(s.verdict().map(Verdict::outcome), Some("safety_stop"));
    }

    #[test]
    fn with_confirmation_the_start_waits_for_the_operator() {
        let c = mirror();
        let mut s = sequencer(true, &c);
        s.poll(0, &c);
        s.on_view(0, Ok(view(1, 0)));
        s.poll(0, &c);
        s.on_ack(0, ack(true, "", 0));
        assert!(s.awaiting_go());
        assert_eq!(s.poll(10 * S, &c), None);
        s.go();
        assert_eq!(
            s.poll(10 * S, &c),
            Some(Request::Command(TaskCommandKind::Start))
        );
    }

    #[test]
    fn a_view_that_gave_nothing_is_fused_from_more_frames_and_says_why() {
        let mut c = mirror();
        let cfg = SequenceConfig {
            perceive_attempts: 5,
            ..SequenceConfig::default()
        };
        let mut s = sequencer_with(cfg, false, &c);
        assert_eq!(s.poll(0, &c), Some(Request::Snapshot { frames: 1 }));
        s.on_view(
            0,
            Ok(rejected(
                0,
                &[
                    (
                        1200,
                        "too wide: 0.120 m, not narrower than the palm (0.085 m)",
                    ),
                    (
                        300,
                        "out of reach: lies flat, no height along it to grasp at",
                    ),
                ],
            )),
        );
        assert_eq!(s.poll(S, &c), Some(Request::Snapshot { frames: 5 }));
        s.on_view(S, Err("perception: no wall: the best plane…".into()));
        assert_eq!(s.poll(2 * S, &c), Some(Request::Snapshot { frames: 15 }));
        s.on_view(2 * S, Ok(view(0, 2 * S)));
        assert_eq!(s.poll(3 * S, &c), Some(Request::Snapshot { frames: 15 }));
        let mut low = view(1, 3 * S);
        low.perception.targets[0].confidence = 0.12;
        low.perception.details[0].grasp_height = GraspHeight::Lowered {
            z_m: 0.47,
            site_m: 0.55,
            seen_top_m: 0.555,
        };
        s.on_view(3 * S, Ok(low));
        assert!(matches!(s.poll(3 * S, &c), Some(Request::Targets(t)) if t.targets.len() == 1));
        let lines = s.take_lines();
        assert!(
            lines[0].starts_with("no targets in the view at t=0.000s (1 frame): 2 cluster(s) rejected: 1200 points too wide")
                && lines[0].contains("300 points out of reach: lies flat")
                && lines[0].ends_with("next view fused from 5 frame(s) (1 of 5)"),
            "{}",
            lines[0]
        );
        assert!(
            lines[1].starts_with("perception: no wall") && lines[1].contains("(5 fused frames)"),
            "{}",
            lines[1]
        );
        assert!(
            lines[2].contains("nothing stands in front of the wall"),
            "{}",
            lines[2]
        );
        assert_eq!(
            lines[3],
            "perception: 1 target(s) in the view at t=3.000s (15 fused frames): confidence 0.12, \
             ±0.010 m, grasped at z = 0.470 m below the site's 0.550 m: its seen top is at 0.555 m"
        );
        // After the removal the next view starts from one frame again.
        s.on_ack(3 * S, ack(true, "", 3 * S));
        s.poll(3 * S, &c);
        s.on_ack(3 * S, ack(true, "", 3 * S + 1));
        c.on_event(event(1, 10 * S, EventKind::TaskEnded, "done"));
        assert_eq!(s.poll(11 * S, &c), Some(Request::Snapshot { frames: 1 }));
    }

    #[test]
    fn fused_frame_counts_are_validated() {
        let mut v = Validator::new();
        SequenceConfig {
            fuse_frames: [5, 1, 200],
            ..SequenceConfig::default()
        }
        .validate(&mut v);
        let errors: Vec<String> = v
            .finish()
            .iter()
            .map(|e| format!("{}: {}", e.field, e.message))
            .collect();
        assert_eq!(errors.len(), 2, "{errors:?}");
        assert!(errors[0].starts_with("fuse_frames[2]"), "{errors:?}");
        assert!(errors[1].contains("must not decrease"), "{errors:?}");
    }
}
