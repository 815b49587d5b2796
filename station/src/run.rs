//! The station's commands on a live edge: `station status`, `station params`
//! and `station run` (perceive, publish targets, start, supervise, record).

use std::collections::BTreeMap;
use std::io::{BufRead as _, Write as _};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use common::cli::CommonArgs;
use common::cloud::{ExpandError, expand};
use common::config::ConfigError;
use common::geometry::TargetSet;
use common::robot::RobotConfig;
use common::wire::{Ack, ParamInfo, ParamValue, ReducedCloud, TASK_RUNNING, TaskCommandKind};
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use serde::Serialize;

use crate::client::{CameraFigures, LinkFigures};
use crate::config::StationConfig;
use crate::perception::{self, Cloud, Hand, MonotonicClock, PerceptionError, Request};
use crate::session::{Edge, Options, RequestError, SessionError, lock};
use crate::view::{self, Action, Snapshot};

/// Poll period of the waits below: fine against a 100 Hz state, cheap on a CPU.
const POLL: Duration = Duration::from_millis(20);
/// How often the edge may ask for new targets in one run.
pub const MAX_REPERCEIVES: u32 = 3;
/// After a frame that gave no targets, the next try.
const PERCEIVE_RETRY: Duration = Duration::from_secs(1);
/// A refused or unanswered start is sent again this often, this many times.
const START_RETRY: Duration = Duration::from_secs(1);
const START_ATTEMPTS: u32 = 10;

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Session(#[from] SessionError),
    #[error(transparent)]
    Request(#[from] RequestError),
    #[error("no edge heard on debris/{robot} within {timeout_s} s")]
    NoEdge { robot: String, timeout_s: f64 },
    #[error("writing {}: {source}", path.display())]
    Write {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("the live view: {0}")]
    Terminal(std::io::Error),
}

fn load_config(common: &CommonArgs) -> Result<StationConfig, RunError> {
    Ok(StationConfig::load(&common.config_path("station.toml"))?)
}

/// Waits until the edge is heard (a state) or `deadline`.
fn wait_for_state(edge: &Edge, deadline: Instant) -> bool {
    while Instant::now() < deadline {
        if edge.client().state().is_some() {
            return true;
        }
        std::thread::sleep(POLL);
    }
    false
}

/// Waits until the edge announces itself or is heard, at most `timeout`: a
/// request before the session has found the edge would only time out.
fn wait_for_edge(edge: &Edge, timeout: Duration) {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        let snap = edge.snapshot();
        if snap.edge_alive || edge.client().state().is_some() {
            return;
        }
        std::thread::sleep(POLL);
    }
}

/// `station status`: one state from the edge and its parameter version. The
/// round trip is that of the parameter read, so a look at the edge never
/// disturbs the heartbeats its link monitor judges.
pub fn status(common: &CommonArgs, timeout: Duration) -> Result<Snapshot, RunError> {
    let cfg = load_config(common)?;
    let edge = Edge::connect(common, cfg.link, &Options::default())?;
    if !wait_for_state(&edge, Instant::now() + timeout) {
        return Err(RunError::NoEdge {
            robot: edge.robot().to_string(),
            timeout_s: timeout.as_secs_f64(),
        });
    }
    // The state carries the version too; a slow parameter service costs only the RTT.
    let _ = edge.params(Vec::new(), None);
    let snapshot = edge.snapshot();
    edge.close()?;
    Ok(snapshot)
}

/// `station params`: the edge's parameters and their version.
pub fn params_get(common: &CommonArgs) -> Result<Ack, RunError> {
    let cfg = load_config(common)?;
    let edge = Edge::connect(common, cfg.link, &Options::default())?;
    wait_for_edge(&edge, cfg.link.request_timeout());
    let ack = edge.params(Vec::new(), None)?;
    edge.close()?;
    Ok(ack)
}

/// `station params set`: all of `set` or nothing; the ack says which and why.
pub fn params_set(
    common: &CommonArgs,
    set: &[ParamValue],
    if_version: Option<u64>,
) -> Result<Ack, RunError> {
    let cfg = load_config(common)?;
    let edge = Edge::connect(common, cfg.link, &Options::default())?;
    wait_for_edge(&edge, cfg.link.request_timeout());
    let ack = edge.params(set.to_vec(), if_version)?;
    edge.close()?;
    Ok(ack)
}

/// `KEY=VALUE` of `station params set`: a number, or the word of a choice
/// (`link.policy.grasped=hold`); the edge checks which the key takes.
pub fn parse_assignment(text: &str) -> Result<ParamValue, String> {
    let (key, value) = text
        .split_once('=')
        .ok_or_else(|| format!("`{text}` is not KEY=VALUE"))?;
    let (key, value) = (key.trim(), value.trim());
    if key.is_empty() {
        return Err(format!("`{text}` has no key"));
    }
    let mut assignment = ParamValue {
        key: key.to_owned(),
        ..ParamValue::default()
    };
    match value.parse::<f64>() {
        Ok(number) => assignment.value = number,
        Err(_) if is_word(value) => assignment.word = value.to_owned(),
        Err(_) => return Err(format!("`{value}` is neither a number nor a word")),
    }
    Ok(assignment)
}

fn is_word(text: &str) -> bool {
    !text.is_empty()
        && text
            .chars()
            .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_')
}

/// A parameter's value as the config file writes it: a choice's word, or the number.
fn value_text(p: &ParamInfo) -> String {
    p.choices
        .get(p.value as usize)
        .filter(|_| !p.choices.is_empty())
        .cloned()
        .unwrap_or_else(|| p.value.to_string())
}

fn allowed_text(min: f64, max: f64, choices: &[String]) -> String {
    if choices.is_empty() {
        format!("[{min}, {max}]")
    } else {
        choices.join("|")
    }
}

/// `{"version": N, "params": {"KEY": {"value": V, "unit": "…", "min": A, "max": B}, …}}`;
/// a choice has its word as the value and `"choices": [...]` instead of a range.
pub fn params_json(ack: &Ack) -> serde_json::Value {
    let params: serde_json::Map<String, serde_json::Value> = ack
        .params
        .iter()
        .map(|p| {
            let entry = if p.choices.is_empty() {
                serde_json::json!({"value": p.value, "unit": p.unit, "min": p.min, "max": p.max})
            } else {
                serde_json::json!({"value": value_text(p), "unit": p.unit, "choices": p.choices})
            };
            (p.key.clone(), entry)
        })
        .collect();
    serde_json::json!({"version": ack.params_version, "params": params})
}

/// One line per parameter under its version.
pub fn params_text(ack: &Ack) -> String {
    let width = ack.params.iter().map(|p| p.key.len()).max().unwrap_or(0);
    let mut out = format!("params version {}\n", ack.params_version);
    for p in &ack.params {
        out.push_str(&format!(
            "  {:<width$}  {:>12}  {:<8} {}\n",
            p.key,
            value_text(p),
            p.unit,
            allowed_text(p.min, p.max, &p.choices)
        ));
    }
    out
}

/// Why a set was refused: each offending key with what it allows.
pub fn refusal_text(ack: &Ack) -> String {
    let mut out = format!("refused, nothing applied: {}\n", ack.reason);
    for p in &ack.problems {
        out.push_str(&format!(
            "  {}: {} (allowed {})\n",
            p.key,
            p.reason,
            allowed_text(p.min, p.max, &p.choices)
        ));
    }
    out
}

/// `station params set --json` on refusal.
pub fn refusal_json(ack: &Ack) -> serde_json::Value {
    let problems: Vec<_> = ack
        .problems
        .iter()
        .map(|p| {
            if p.choices.is_empty() {
                serde_json::json!({"key": p.key, "reason": p.reason, "min": p.min, "max": p.max})
            } else {
                serde_json::json!({"key": p.key, "reason": p.reason, "choices": p.choices})
            }
        })
        .collect();
    serde_json::json!({
        "accepted": false,
        "reason": ack.reason,
        "version": ack.params_version,
        "problems": problems,
    })
}

/// When the task starts once targets are on the edge.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StartMode {
    /// At once.
    Auto,
    /// After Enter on stdin (or `s` in the live view).
    Confirm,
    /// Only from the live view's `s`; without a terminal, not at all.
    Key,
}

#[derive(Debug, Clone)]
pub struct RunOptions {
    pub start: StartMode,
    pub record: Option<PathBuf>,
    /// End once the task has an outcome.
    pub once: bool,
    pub summary_json: Option<PathBuf>,
    pub timeout: Option<Duration>,
    /// The live view; plain lines otherwise.
    pub tui: bool,
}

/// What `station run --summary-json` writes.
#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    /// "done" or the failure; None if the task never ended in the run.
    pub outcome: Option<String>,
    pub timed_out: bool,
    /// Frames perceived and target sets accepted by the edge.
    pub perceptions: u32,
    pub reperceives: u32,
    /// Robot time per FSM state, from the edge's events, s.
    pub state_times_s: BTreeMap<String, f64>,
    pub link: LinkFigures,
    pub camera: CameraFigures,
}

impl Summary {
    /// `--once`: 0 when the task is done, 1 otherwise.
    pub fn exit_code(&self) -> u8 {
        u8::from(self.outcome.as_deref() != Some("done"))
    }
}

/// The targets of one reduced cloud.
pub fn perceive_cloud(
    cloud: &ReducedCloud,
    cfg: &StationConfig,
    hand: Hand,
) -> Result<TargetSet, PerceiveCloudError> {
    let base_points = expand(cloud)?;
    // Perception needs the viewpoint; a cloud without one was seen from the configured mount.
    let base_from_camera = cloud
        .base_from_camera
        .as_ref()
        .and_then(pose_of)
        .unwrap_or_else(|| cfg.camera.isometry());
    let camera_from_base = base_from_camera.inverse();
    let points: Vec<[f32; 3]> = base_points
        .iter()
        .map(|p| {
            let q =
                camera_from_base * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            [q.x as f32, q.y as f32, q.z as f32]
        })
        .collect();
    let request = Request {
        base_from_camera,
        hand,
        grasp_height: cfg.grasp_height,
        config: &cfg.perception,
    };
    let result = perception::perceive(
        Cloud {
            points: &points,
            grid: None,
        },
        &request,
        &mut MonotonicClock::new(),
    )?;
    Ok(crate::perceive::target_set(&result, cloud.stamp_ns))
}

#[derive(Debug, thiserror::Error)]
pub enum PerceiveCloudError {
    #[error(transparent)]
    Expand(#[from] ExpandError),
    #[error(transparent)]
    Perception(#[from] PerceptionError),
}

fn pose_of(pose: &common::wire::Pose) -> Option<Isometry3<f64>> {
    let p = pose.position.as_ref()?;
    let q = pose.orientation.as_ref()?;
    let values = [p.x, p.y, p.z, q.w, q.x, q.y, q.z];
    if !values.iter().all(|v| v.is_finite()) || [q.w, q.x, q.y, q.z].iter().all(|v| *v == 0.0) {
        return None;
    }
    Some(Isometry3::from_parts(
        Translation3::new(p.x, p.y, p.z),
        UnitQuaternion::from_quaternion(Quaternion::new(q.w, q.x, q.y, q.z)),
    ))
}

/// What the operator thread and the sequencer share.
struct Shared {
    edge: Edge,
    stop: AtomicBool,
    waiting_for_start: AtomicBool,
    start: Mutex<Sender<()>>,
    outcome: Mutex<Option<String>>,
    perceptions: Mutex<(u32, u32)>,
    lines: Mutex<Vec<String>>,
}

impl Shared {
    fn log(&self, line: String) {
        lock(&self.lines).push(line);
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Sends a task command, showing it pending and then its answer.
    fn command(&self, kind: TaskCommandKind) -> Option<Ack> {
        let word = kind.word();
        self.edge.client().begin_request(word);
        let answer = self.edge.command(kind).map_err(|e| e.to_string());
        self.edge.client().finish_request(word, &answer);
        answer.ok()
    }
}

/// `station run`.
pub fn run(common: &CommonArgs, opts: &RunOptions) -> Result<Summary, RunError> {
    let cfg = load_config(common)?;
    let hand = Hand::from(&RobotConfig::load(&cfg.robot)?.tool);
    let options = Options {
        supervise: true,
        record: opts.record.clone(),
    };
    let edge = Edge::connect(common, cfg.link, &options)?;
    let (start_tx, start_rx) = mpsc::channel();
    let shared = Arc::new(Shared {
        edge,
        stop: AtomicBool::new(false),
        waiting_for_start: AtomicBool::new(false),
        start: Mutex::new(start_tx),
        outcome: Mutex::new(None),
        perceptions: Mutex::new((0, 0)),
        lines: Mutex::new(Vec::new()),
    });
    if opts.start == StartMode::Confirm && !opts.tui {
        let start = lock(&shared.start).clone();
        // Detached: a blocked read of stdin must not hold up the exit.
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines() {
                if line.is_err() || start.send(()).is_err() {
                    return;
                }
            }
        });
    }
    let sequencer = {
        let shared = shared.clone();
        let (cfg, opts) = (cfg.clone(), opts.clone());
        std::thread::spawn(move || sequence(&shared, &cfg, hand, &opts, &start_rx))
    };
    let (commands_tx, commands_rx) = mpsc::channel::<TaskCommandKind>();
    let commander = {
        let shared = shared.clone();
        std::thread::spawn(move || {
            for kind in commands_rx {
                shared.command(kind);
            }
        })
    };
    let started = Instant::now();
    let timed_out =
        |shared: &Shared| opts.timeout.is_some_and(|t| started.elapsed() >= t) && !shared.stopped();
    let mut timed_out_flag = false;
    let ui = if opts.tui {
        view::run_tui_while(
            || {
                if lock(&shared.outcome).is_some() && opts.once || shared.stopped() {
                    return None;
                }
                if timed_out(&shared) {
                    timed_out_flag = true;
                    return None;
                }
                shared.edge.client().take_lines();
                lock(&shared.lines).clear();
                Some(shared.edge.snapshot())
            },
            |action| match action {
                Action::Start if shared.waiting_for_start.load(Ordering::Relaxed) => {
                    let _ = lock(&shared.start).send(());
                }
                Action::Start => {
                    let _ = commands_tx.send(TaskCommandKind::Start);
                }
                Action::Pause => {
                    let _ = commands_tx.send(TaskCommandKind::Pause);
                }
                Action::Resume => {
                    let _ = commands_tx.send(TaskCommandKind::Resume);
                }
                Action::Abort => {
                    let _ = commands_tx.send(TaskCommandKind::Abort);
                }
                Action::Quit => {}
            },
        )
        .map_err(RunError::Terminal)
    } else {
        let interrupted = interrupt_flag();
        let mut next_line = Instant::now();
        let mut out = std::io::stdout().lock();
        loop {
            let mut lines = shared.edge.client().take_lines();
            lines.append(&mut lock(&shared.lines));
            for line in lines {
                let _ = writeln!(out, "{line}");
            }
            if Instant::now() >= next_line {
                let _ = writeln!(out, "{}", view::plain_line(&shared.edge.snapshot()));
                next_line += Duration::from_secs(1);
            }
            let _ = out.flush();
            let done = opts.once && lock(&shared.outcome).is_some();
            if done || shared.stopped() || interrupted.load(Ordering::Relaxed) {
                break;
            }
            if timed_out(&shared) {
                timed_out_flag = true;
                let _ = writeln!(
                    out,
                    "no outcome within {:.0} s",
                    started.elapsed().as_secs_f64()
                );
                break;
            }
            std::thread::sleep(POLL);
        }
        Ok(())
    };
    shared.stop.store(true, Ordering::Relaxed);
    drop(commands_tx);
    let _ = commander.join();
    let _ = sequencer.join();
    let summary = {
        let client = shared.edge.client();
        let (perceptions, reperceives) = *lock(&shared.perceptions);
        Summary {
            outcome: lock(&shared.outcome).clone(),
            timed_out: timed_out_flag,
            perceptions,
            reperceives,
            state_times_s: client.state_times(),
            link: client.link_figures(shared.edge.clock().now_ns()),
            camera: client.camera.clone(),
        }
    };
    if let Some(path) = &opts.summary_json {
        write_json(path, &summary)?;
    }
    ui?;
    if let Ok(shared) = Arc::try_unwrap(shared) {
        shared.edge.close()?;
    }
    Ok(summary)
}

fn write_json(path: &Path, summary: &Summary) -> Result<(), RunError> {
    let text = serde_json::to_string_pretty(summary).expect("a summary serialises") + "\n";
    std::fs::write(path, text).map_err(|source| RunError::Write {
        path: path.to_owned(),
        source,
    })
}

/// Set by Ctrl-C, so the plain mode ends with a finished recording.
fn interrupt_flag() -> Arc<AtomicBool> {
    let flag = Arc::new(AtomicBool::new(false));
    let set = flag.clone();
    // Fails only if a handler is already installed, and then that one stands.
    let _ = ctrlc::set_handler(move || set.store(true, Ordering::Relaxed));
    flag
}

/// Sleeps up to `d`, in steps, unless stopped; false when stopped.
fn pause(shared: &Shared, d: Duration) -> bool {
    let until = Instant::now() + d;
    while Instant::now() < until {
        if shared.stopped() {
            return false;
        }
        std::thread::sleep(POLL.min(until.saturating_duration_since(Instant::now())));
    }
    !shared.stopped()
}

/// Perceives a fresh frame until it gives targets the edge accepts.
fn publish_targets(shared: &Shared, cfg: &StationConfig, hand: Hand) -> bool {
    while !shared.stopped() {
        let cloud = match shared.edge.camera_snapshot() {
            Ok(cloud) => cloud,
            Err(e) => {
                shared.log(format!("camera snapshot: {e}; retrying"));
                continue;
            }
        };
        let set = match perceive_cloud(&cloud, cfg, hand) {
            Ok(set) if !set.targets.is_empty() => set,
            Ok(_) => {
                shared.log("perception: no targets in the frame; trying a new one".into());
                pause(shared, PERCEIVE_RETRY);
                continue;
            }
            Err(e) => {
                shared.log(format!("perception: {e}; trying a new frame"));
                pause(shared, PERCEIVE_RETRY);
                continue;
            }
        };
        lock(&shared.perceptions).0 += 1;
        shared.edge.client().begin_request("targets");
        let answer = shared.edge.send_targets(&set).map_err(|e| e.to_string());
        shared.edge.client().finish_request("targets", &answer);
        match answer {
            Ok(ack) if ack.accepted => {
                shared.log(format!(
                    "{} target(s) from the frame at t={:.3}s on the edge",
                    set.targets.len(),
                    set.frame_stamp_ns as f64 / 1e9
                ));
                return true;
            }
            _ => {
                pause(shared, PERCEIVE_RETRY);
            }
        }
    }
    false
}

/// Waits for the operator's go; true once given.
fn wait_for_start(shared: &Shared, mode: StartMode, tui: bool, start: &Receiver<()>) -> bool {
    if mode == StartMode::Auto {
        return true;
    }
    if mode == StartMode::Key && !tui {
        shared.log("targets are on the edge; start the task from a station with a terminal or --auto-start".into());
        return false;
    }
    shared.log(if tui {
        "press s to start the task".into()
    } else {
        "press Enter to start the task".into()
    });
    // Keys pressed before the targets were there do not count.
    while start.try_recv().is_ok() {}
    shared.waiting_for_start.store(true, Ordering::Relaxed);
    let go = loop {
        if shared.stopped() {
            break false;
        }
        if start.recv_timeout(POLL * 5).is_ok() {
            break true;
        }
    };
    shared.waiting_for_start.store(false, Ordering::Relaxed);
    go
}

/// Sends the start until the edge takes it, and returns the edge's time of it.
/// Refusals pass (the last task still homing, targets on their way to the RT
/// thread) and answers get lost on a bad link, so both are retried; a start
/// whose answer was lost may have arrived, and then "a task is running" is it.
fn start_task(shared: &Shared) -> Option<u64> {
    let mut unanswered = false;
    for attempt in 1..=START_ATTEMPTS {
        let ack = shared.command(TaskCommandKind::Start);
        match start_answer(ack.as_ref(), unanswered) {
            StartAnswer::Started(stamp_ns) => return Some(stamp_ns),
            StartAnswer::Refused(reason) => shared.log(format!(
                "start refused: {reason} (attempt {attempt} of {START_ATTEMPTS})"
            )),
            StartAnswer::Unanswered => {
                unanswered = true;
                shared.log(format!(
                    "start not answered (attempt {attempt} of {START_ATTEMPTS})"
                ));
            }
        }
        if attempt < START_ATTEMPTS && !pause(shared, START_RETRY) {
            return None;
        }
    }
    shared.log("the edge did not take the start; start it from the view".into());
    None
}

#[derive(Debug, PartialEq)]
enum StartAnswer<'a> {
    /// The task runs, started at this robot time.
    Started(u64),
    Refused(&'a str),
    Unanswered,
}

/// What one START's answer means. An edge that refuses because a task is
/// running, after an attempt whose answer was lost, is running ours.
fn start_answer(ack: Option<&Ack>, earlier_unanswered: bool) -> StartAnswer<'_> {
    match ack {
        Some(ack) if ack.accepted => StartAnswer::Started(ack.stamp_ns),
        Some(ack) if earlier_unanswered && ack.reason == TASK_RUNNING => {
            StartAnswer::Started(ack.stamp_ns)
        }
        Some(ack) => StartAnswer::Refused(&ack.reason),
        None => StartAnswer::Unanswered,
    }
}

/// Perceive, publish, start; again when the edge asks (at most
/// [`MAX_REPERCEIVES`] times), until the task has an outcome. Without `--once`
/// the operator stays in charge after that, through the view's keys.
fn sequence(
    shared: &Shared,
    cfg: &StationConfig,
    hand: Hand,
    opts: &RunOptions,
    start: &Receiver<()>,
) {
    let mut reperceives = 0;
    let mut handled_requests = shared.edge.client().reperceive_requests();
    loop {
        if !publish_targets(shared, cfg, hand) {
            return;
        }
        let started_at = if wait_for_start(shared, opts.start, opts.tui, start) {
            start_task(shared)
        } else {
            None
        };
        // Watch the task: a request for new targets, or its end.
        loop {
            if shared.stopped() {
                return;
            }
            let client = shared.edge.client();
            if client.reperceive_requests() > handled_requests {
                handled_requests = client.reperceive_requests();
                drop(client);
                if reperceives < MAX_REPERCEIVES {
                    reperceives += 1;
                    lock(&shared.perceptions).1 = reperceives;
                    shared.log(format!(
                        "the edge asks for new targets ({reperceives} of {MAX_REPERCEIVES})"
                    ));
                    break;
                }
                shared.log(format!(
                    "the edge asks for new targets again; not after {MAX_REPERCEIVES} times"
                ));
                continue;
            }
            if let (Some(since), Some(state)) = (started_at, client.state()) {
                // Ended after our start, and every event up to then is in, so a
                // request for new targets just before is not taken for the end.
                let ended = !state.outcome.is_empty()
                    && state.stamp_ns >= since
                    && client.events.last_seq() >= state.last_event_seq;
                if ended && client.reperceive_requests() == handled_requests {
                    let outcome = state.outcome.clone();
                    drop(client);
                    shared.log(format!("task ended: {outcome}"));
                    *lock(&shared.outcome) = Some(outcome);
                    return;
                }
            }
            drop(client);
            std::thread::sleep(POLL);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ack(accepted: bool, reason: &str, stamp_ns: u64) -> Ack {
        Ack {
            accepted,
            reason: reason.to_owned(),
            stamp_ns,
            ..Ack::default()
        }
    }

    #[test]
    fn an_accepted_start_gives_the_edges_time_of_it() {
        let a = ack(true, "", 42);
        assert_eq!(start_answer(Some(&a), false), StartAnswer::Started(42));
    }

    #[test]
    fn a_running_task_after_a_lost_answer_is_our_start_and_otherwise_a_refusal() {
        let running = ack(false, TASK_RUNNING, 7);
        assert_eq!(start_answer(Some(&running), true), StartAnswer::Started(7));
        assert_eq!(
            start_answer(Some(&running), false),
            StartAnswer::Refused(TASK_RUNNING)
        );
        let no_targets = ack(false, "no targets held", 7);
        assert_eq!(
            start_answer(Some(&no_targets), true),
            StartAnswer::Refused("no targets held")
        );
        assert_eq!(start_answer(None, true), StartAnswer::Unanswered);
    }
}
