//! The station's Zenoh mirror against a fake edge in the test: a Zenoh session
//! on a free loopback port that answers the edge's queryables as the wire
//! contract says and publishes state messages that echo the station's heartbeat.

use std::net::TcpListener;
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use common::cli::CommonArgs;
use common::link::{Role, peer_config};
use common::wire::{
    self, Ack, CommandRequest, EdgeEvent, EdgeState, EventHistory, Heartbeat, ParamInfo,
    ParamProblem, ParamsRequest, Pose, Quaternion, TaskCommandKind, Vector3, WireMessage, keys,
};
use station::app::config::StationConfig;
use station::link::config::LinkConfig;
use station::link::session::{EdgeLink, Options};
use zenoh::pubsub::Subscriber;
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

/// Every wait of these tests; generous for a loaded 2-core machine.
const TIMEOUT: Duration = Duration::from_secs(20);

fn config_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../config")
}

fn free_endpoint() -> String {
    let listener = TcpListener::bind("127.0.0.1:0").expect("a free port");
    format!("tcp/127.0.0.1:{}", listener.local_addr().unwrap().port())
}

fn args(robot_id: &str, listen: Vec<String>, connect: Vec<String>) -> CommonArgs {
    CommonArgs {
        config: None,
        robot_id: robot_id.to_owned(),
        connect,
        listen,
        zenoh_config: None,
        verbose: 0,
    }
}

/// The station's tasks run on this; the test's own waits stay plain.
fn runtime() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .expect("a runtime")
}

fn wait_until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + TIMEOUT;
    while !done() {
        assert!(Instant::now() < deadline, "{what}: not within {TIMEOUT:?}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

fn pose() -> Option<Pose> {
    Some(Pose {
        position: Some(Vector3 {
            x: 0.5,
            y: 0.0,
            z: 0.4,
        }),
        orientation: Some(Quaternion {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            w: 1.0,
        }),
    })
}

fn event(seq: u64) -> EdgeEvent {
    EdgeEvent {
        schema_version: EdgeEvent::SCHEMA_VERSION,
        seq,
        stamp_ns: seq * 1_000_000_000,
        kind: common::wire::EventKind::StationNote as i32,
        text: format!("event {seq}"),
        from: String::new(),
        to: String::new(),
        outcome: String::new(),
        boot_id: BOOT_ID,
    }
}

/// The fake edge's run.
const BOOT_ID: u64 = 0x5eed;

const PARAMS_VERSION: u64 = 7;

fn params_table() -> Vec<ParamInfo> {
    let p = |key: &str, value, unit: &str, min, max| ParamInfo {
        key: key.into(),
        value,
        unit: unit.into(),
        min,
        max,
        choices: Vec::new(),
    };
    let policy = ParamInfo {
        choices: vec!["continue".into(), "hold".into(), "home".into()],
        ..p("link.policy.grasped", 0.0, "", 0.0, 2.0)
    };
    vec![
        p("stiffness.k_max_z", 2000.0, "N/m", 100.0, 5000.0),
        p("damping.xi", 0.7, "", 0.1, 2.0),
        policy,
    ]
}

/// The parameter service as the contract says: an empty set reads, a set is
/// applied whole or refused with each offending key.
fn answer_params(request: &ParamsRequest) -> Ack {
    let table = params_table();
    let problems: Vec<ParamProblem> = request
        .set
        .iter()
        .filter_map(|v| match table.iter().find(|p| p.key == v.key) {
            None => Some(ParamProblem {
                key: v.key.clone(),
                reason: "no such parameter".into(),
                min: 0.0,
                max: 0.0,
                choices: Vec::new(),
            }),
            Some(p) if !p.choices.is_empty() => {
                (!p.choices.contains(&v.word)).then(|| ParamProblem {
                    key: v.key.clone(),
                    reason: format!("`{}` is not a choice", v.word),
                    choices: p.choices.clone(),
                    ..ParamProblem::default()
                })
            }
            Some(_) if !v.word.is_empty() => Some(ParamProblem {
                key: v.key.clone(),
                reason: format!("`{}` is not a number", v.word),
                ..ParamProblem::default()
            }),
            Some(p) if !(p.min..=p.max).contains(&v.value) => Some(ParamProblem {
                key: v.key.clone(),
                reason: format!("{} is outside the allowed range", v.value),
                min: p.min,
                max: p.max,
                choices: Vec::new(),
            }),
            Some(_) => None,
        })
        .collect();
    let accepted = problems.is_empty();
    Ack {
        schema_version: Ack::SCHEMA_VERSION,
        request_id: request.request_id.clone(),
        accepted,
        reason: if accepted {
            String::new()
        } else {
            format!("{} value(s) refused", problems.len())
        },
        stamp_ns: 1,
        boot_id: BOOT_ID,
        params_version: PARAMS_VERSION + u64::from(accepted && !request.set.is_empty()),
        params: table,
        problems,
    }
}

fn reply(query: &Query, bytes: Vec<u8>) {
    query
        .reply(query.key_expr().clone(), bytes)
        .wait()
        .expect("the fake edge replies");
}

/// What the fake edge holds and saw.
#[derive(Default)]
struct EdgeLog {
    /// Every event the edge has, for its history.
    events: Vec<EdgeEvent>,
    history_queries: Vec<u64>,
    command_ids: Vec<String>,
    /// The newest heartbeat: seq, sent_ns.
    heartbeat: (u64, u64),
}

struct FakeEdge {
    session: Session,
    robot: keys::RobotId,
    endpoint: String,
    log: Arc<Mutex<EdgeLog>>,
    stop: Arc<AtomicBool>,
    publisher: Option<JoinHandle<()>>,
    _queryables: Vec<Queryable<()>>,
    _heartbeats: Subscriber<()>,
    _token: zenoh::liveliness::LivelinessToken,
}

impl FakeEdge {
    /// `ignore_first_command`: the first query of each command id goes
    /// unanswered, as if the answer were lost.
    fn start(robot_id: &str, ignore_first_command: bool) -> FakeEdge {
        let endpoint = free_endpoint();
        let config = peer_config(
            &args(robot_id, vec![endpoint.clone()], Vec::new()),
            Role::Hub,
        )
        .expect("a Zenoh configuration");
        let session = zenoh::open(config).wait().expect("the fake edge's session");
        let robot = keys::RobotId::new(robot_id).unwrap();
        let log = Arc::new(Mutex::new(EdgeLog::default()));

        let params = session
            .declare_queryable(keys::params(&robot))
            .callback(|query: Query| {
                let payload = query.payload().map(|p| p.to_bytes().into_owned());
                match wire::decode::<ParamsRequest>(payload.as_deref().unwrap_or_default()) {
                    Ok(request) => reply(&query, wire::encode(&answer_params(&request))),
                    Err(e) => query.reply_err(e.to_string()).wait().unwrap(),
                }
            })
            .wait()
            .unwrap();
        let seen = log.clone();
        let command = session
            .declare_queryable(keys::command(&robot))
            .callback(move |query: Query| {
                let payload = query.payload().map(|p| p.to_bytes().into_owned());
                let request: CommandRequest =
                    match wire::decode(payload.as_deref().unwrap_or_default()) {
                        Ok(r) => r,
                        Err(e) => return query.reply_err(e.to_string()).wait().unwrap(),
                    };
                let first = {
                    let mut log = seen.lock().unwrap();
                    log.command_ids.push(request.request_id.clone());
                    log.command_ids
                        .iter()
                        .filter(|id| **id == request.request_id)
                        .count()
                        == 1
                };
                if ignore_first_command && first {
                    return;
                }
                let ack = Ack {
                    schema_version: Ack::SCHEMA_VERSION,
                    request_id: request.request_id,
                    accepted: true,
                    stamp_ns: 1,
                    ..Ack::default()
                };
                reply(&query, wire::encode(&ack));
            })
            .wait()
            .unwrap();
        let held = log.clone();
        let history = session
            .declare_queryable(keys::event_history(&robot))
            .callback(move |query: Query| {
                let Some(after) = query.parameters().get("after").and_then(|a| a.parse().ok())
                else {
                    return query.reply_err("after=SEQ is missing").wait().unwrap();
                };
                let answer = {
                    let mut log = held.lock().unwrap();
                    log.history_queries.push(after);
                    EventHistory {
                        schema_version: EventHistory::SCHEMA_VERSION,
                        boot_id: BOOT_ID,
                        events: log
                            .events
                            .iter()
                            .filter(|e| e.seq > after)
                            .cloned()
                            .collect(),
                        oldest_seq: 1,
                    }
                };
                reply(&query, wire::encode(&answer));
            })
            .wait()
            .unwrap();
        let beats = log.clone();
        let heartbeats = session
            .declare_subscriber(keys::heartbeat(&robot))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                if let Ok(beat) = wire::decode::<Heartbeat>(&bytes) {
                    beats.lock().unwrap().heartbeat = (beat.seq, beat.sent_ns);
                }
            })
            .wait()
            .unwrap();
        let token = session
            .liveliness()
            .declare_token(keys::edge_alive(&robot))
            .wait()
            .unwrap();

        let stop = Arc::new(AtomicBool::new(false));
        let state_key = keys::state(&robot);
        let (states, stopped, echo) = (session.clone(), stop.clone(), log.clone());
        let publisher = std::thread::spawn(move || {
            let publisher = states.declare_publisher(state_key).wait().unwrap();
            let mut cycle = 0;
            while !stopped.load(Ordering::Relaxed) {
                cycle += 1;
                let (heartbeat, last_event_seq) = {
                    let log = echo.lock().unwrap();
                    (log.heartbeat, log.events.last().map_or(0, |e| e.seq))
                };
                let state = EdgeState {
                    schema_version: EdgeState::SCHEMA_VERSION,
                    stamp_ns: cycle * 10_000_000,
                    cycle,
                    fsm_state: "Homing".into(),
                    stiffness: vec![1500.0; 6],
                    damping: vec![50.0; 6],
                    f_ext: vec![0.0; 6],
                    q: vec![0.0; 7],
                    tcp: pose(),
                    tcp_desired: pose(),
                    link: "UP".into(),
                    params_version: PARAMS_VERSION,
                    heartbeat_seq: heartbeat.0,
                    heartbeat_sent_ns: heartbeat.1,
                    last_event_seq,
                    boot_id: BOOT_ID,
                    ..EdgeState::default()
                };
                let _ = publisher.put(wire::encode(&state)).wait();
                std::thread::sleep(Duration::from_millis(10));
            }
        });
        FakeEdge {
            session,
            robot,
            endpoint,
            log,
            stop,
            publisher: Some(publisher),
            _queryables: vec![params, command, history],
            _heartbeats: heartbeats,
            _token: token,
        }
    }

    fn station_args(&self) -> CommonArgs {
        args(
            &self.robot.to_string(),
            Vec::new(),
            vec![self.endpoint.clone()],
        )
    }

    /// The edge has the event; it is published only if `live`.
    fn event(&self, publisher: &zenoh::pubsub::Publisher<'_>, seq: u64, live: bool) {
        self.log.lock().unwrap().events.push(event(seq));
        if live {
            publisher.put(wire::encode(&event(seq))).wait().unwrap();
        }
    }
}

impl Drop for FakeEdge {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(handle) = self.publisher.take() {
            let _ = handle.join();
        }
    }
}

fn robot_id(test: &str) -> String {
    format!("client-{test}-{}", std::process::id())
}

/// The station binary against the fake edge.
fn station(edge: &FakeEdge, args: &[&str]) -> Output {
    let mut command = Command::new(env!("CARGO_BIN_EXE_station"));
    let robot = edge.robot.to_string();
    command
        .args(args)
        .args(["--robot-id", &robot, "--connect", &edge.endpoint])
        .env("DEBRIS_CONFIG_DIR", config_dir());
    command.output().expect("the station binary runs")
}

fn link_config(timeout_s: f64) -> LinkConfig {
    let cfg = StationConfig::load(&config_dir().join("station.toml")).unwrap();
    LinkConfig {
        request_timeout_s: timeout_s,
        ..cfg.link
    }
}

#[test]
fn status_shows_the_edge_with_a_round_trip() {
    let edge = FakeEdge::start(&robot_id("status"), false);
    let out = station(&edge, &["status", "--json", "--timeout-s", "20"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let snap: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(snap["fsm_state"], "Homing");
    assert_eq!(snap["edge_alive"], true);
    assert_eq!(snap["params_version"], PARAMS_VERSION);
    assert_eq!(snap["k_diag"][0], 1500.0);
    assert_eq!(snap["link"]["state"], "UP");
    let rtt = snap["link"]["rtt_ms"].as_f64().expect("a round trip");
    assert!(rtt > 0.0 && rtt < 2000.0, "{rtt}");
}

#[test]
fn status_without_an_edge_names_the_robot_and_the_timeout() {
    let robot = robot_id("silent");
    let out = Command::new(env!("CARGO_BIN_EXE_station"))
        .args(["status", "--timeout-s", "1", "--robot-id", &robot])
        .args(["--connect", &free_endpoint()])
        .env("DEBRIS_CONFIG_DIR", config_dir())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("no edge heard on debris/{robot} within 1 s")),
        "{stderr}"
    );
}

#[test]
fn params_json_lists_value_unit_and_range_under_the_version() {
    let edge = FakeEdge::start(&robot_id("params"), false);
    let out = station(&edge, &["params", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(
        json,
        serde_json::json!({
            "version": 7,
            "params": {
                "stiffness.k_max_z": {"value": 2000.0, "unit": "N/m", "min": 100.0, "max": 5000.0},
                "damping.xi": {"value": 0.7, "unit": "", "min": 0.1, "max": 2.0},
                "link.policy.grasped": {"value": "continue", "unit": "", "choices": ["continue", "hold", "home"]},
            }
        })
    );
}

#[test]
fn a_refused_set_names_each_key_with_its_range_and_exits_2() {
    let edge = FakeEdge::start(&robot_id("refused"), false);
    let out = station(
        &edge,
        &[
            "params",
            "set",
            "stiffness.k_max_z=9000",
            "damping.xi=0.8",
            "bogus=1",
        ],
    );
    assert_eq!(
        out.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr
            .contains("stiffness.k_max_z: 9000 is outside the allowed range (allowed [100, 5000])"),
        "{stderr}"
    );
    assert!(stderr.contains("bogus: no such parameter"), "{stderr}");
    assert!(!stderr.contains("damping.xi"), "{stderr}");

    let out = station(&edge, &["params", "set", "damping.xi=0.8", "--json"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(json["version"], PARAMS_VERSION + 1);
}

#[test]
fn a_choice_is_set_by_its_word_and_a_wrong_word_names_the_choices() {
    let edge = FakeEdge::start(&robot_id("choice"), false);
    let out = station(&edge, &["params", "set", "link.policy.grasped=hold"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = station(&edge, &["params", "set", "link.policy.grasped=wait"]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("link.policy.grasped: `wait` is not a choice (allowed continue|hold|home)"),
        "{stderr}"
    );
    let out = station(&edge, &["params", "set", "damping.xi=a b"]);
    assert_eq!(
        out.status.code(),
        Some(2),
        "a value that is neither is refused locally"
    );
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("`a b` is neither a number nor a word"),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn a_gap_in_the_events_is_recovered_from_the_history_in_order() {
    let edge = FakeEdge::start(&robot_id("gap"), false);
    let events = edge
        .session
        .declare_publisher(keys::events(&edge.robot))
        .wait()
        .unwrap();
    let options = Options {
        supervise: true,
        ..Options::default()
    };
    let rt = runtime();
    let station = rt
        .block_on(EdgeLink::connect(
            &edge.station_args(),
            link_config(2.0),
            &options,
        ))
        .unwrap();
    // Connected: the station has asked for what it missed, and hears events.
    wait_until("the history query on connecting", || {
        !edge.log.lock().unwrap().history_queries.is_empty()
    });
    wait_until("the station's event subscription", || {
        events.matching_status().wait().is_ok_and(|s| s.matching())
    });
    edge.event(&events, 1, true);
    edge.event(&events, 2, true);
    wait_until("events 1 and 2", || station.mirror().events.last_seq() == 2);
    edge.event(&events, 3, false);
    edge.event(&events, 4, false);
    edge.event(&events, 5, true);
    wait_until("events 3 to 5", || station.mirror().events.last_seq() == 5);

    let snap = station.snapshot();
    let texts: Vec<&str> = snap.last_events.iter().map(|e| e.text.as_str()).collect();
    assert_eq!(
        texts,
        [
            "event 1",
            "event 2",
            "event 3 (recovered)",
            "event 4 (recovered)",
            "event 5"
        ]
    );
    {
        let mirror = station.mirror();
        let tracker = &mirror.events;
        assert_eq!((tracker.recovered, tracker.gaps, tracker.lost), (2, 1, 0));
    }
    assert_eq!(edge.log.lock().unwrap().history_queries.last(), Some(&2));
    // The station's heartbeat came back in the state: a round trip on its clock.
    wait_until("a heartbeat echo", || {
        station.mirror().link_figures(0).rtt_p50_ms.is_some()
    });
    rt.block_on(station.close()).unwrap();
}

#[test]
fn a_request_without_an_answer_is_retried_with_the_same_id() {
    let edge = FakeEdge::start(&robot_id("retry"), true);
    let rt = runtime();
    let station = rt
        .block_on(EdgeLink::connect(
            &edge.station_args(),
            link_config(0.5),
            &Options::default(),
        ))
        .unwrap();
    wait_until("the edge", || station.snapshot().edge_alive);
    let ack = rt
        .block_on(station.command(TaskCommandKind::Pause))
        .unwrap();
    assert!(ack.accepted);
    let ids = edge.log.lock().unwrap().command_ids.clone();
    assert_eq!(ids.len(), 2, "{ids:?}");
    assert_eq!(ids[0], ids[1]);
    assert_eq!(ack.request_id, ids[0]);
    let next = rt
        .block_on(station.command(TaskCommandKind::Resume))
        .unwrap();
    assert_ne!(
        next.request_id, ack.request_id,
        "a new request gets a new id"
    );
    rt.block_on(station.close()).unwrap();
}
