//! The FRI loop against a stand-in controller on loopback: garbage is counted and
//! never answered, sequence gaps count as missed cycles, and a SIGKILLed edge
//! leaves a flight log that reads (and replays) up to its last second. The same
//! loop in memory: every answer reflects its datagram's counter with torques
//! within the iiwa's limits.

mod support;

use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::cli::CommonArgs;
use common::flight_log as proto;
use common::fri::{MAX_DATAGRAM_LEN, SessionState};
use edge::app::run::{RunArgs, settings};
use edge::core::config::IIWA14_TORQUE_LIMITS;
use edge::core::config::registry::Value;
use edge::runtime::Running;
use edge::runtime::recorder::Topic;
use prost::Message;
use support::{FakeController, MemoryLoop};

const WAIT: Duration = Duration::from_secs(10);

fn run_args() -> RunArgs {
    RunArgs {
        targets: None,
        once: false,
        fri_port: Some(0),
        summary_json: None,
        record: None,
        robot: None,
        timeout: None,
        params_file: None,
        no_link: true,
        cpu: None,
        dry_run: false,
        torque_scale: 1.0,
        rt_priority: common::priority::FRI_LOOP,
    }
}

fn common_args() -> CommonArgs {
    CommonArgs {
        config: Some(support::config_dir().join("edge.toml")),
        robot_id: "test".into(),
        connect: Vec::new(),
        listen: Vec::new(),
        zenoh_config: None,
        verbose: 0,
    }
}

fn start() -> Running {
    Running::start(settings(&common_args(), &run_args()).expect("settings load"))
        .expect("the edge starts")
}

/// Polls until `done` holds, failing after [`WAIT`].
fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let started = Instant::now();
    while !done() {
        assert!(started.elapsed() < WAIT, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn malformed_datagrams_are_counted_dropped_and_never_answered() {
    let running = start();
    let mut controller = FakeController::new(running.port());
    let mut valid = [0u8; MAX_DATAGRAM_LEN];
    let len = controller
        .message(1_000_000_000, SessionState::CommandingActive)
        .encode(&mut valid)
        .expect("encode");
    let garbage = support::garbage(&valid[..len]);
    for datagram in &garbage {
        controller.send_raw(datagram);
    }
    let n = garbage.len() as u64;
    wait_for("the malformed count", || {
        running.status().counters.malformed == n
    });
    assert!(controller.answer().is_none(), "the edge answered garbage");

    // Still alive: silent while IDLE, a bare answer while monitoring, a torque
    // command while commanding.
    controller.send(1_001_000_000, SessionState::Idle);
    assert!(
        controller.answer().is_none(),
        "the edge answered while IDLE"
    );
    controller.send(1_002_000_000, SessionState::MonitoringReady);
    let answer = controller.answer().expect("an answer while monitoring");
    assert_eq!(
        answer.header.reflected_sequence_counter,
        controller.sequence
    );
    assert!(
        answer.command_data.is_none(),
        "the edge commanded while monitoring"
    );
    controller.send(1_003_000_000, SessionState::CommandingActive);
    let answer = controller.answer().expect("an answer while commanding");
    assert_eq!(
        answer.header.reflected_sequence_counter,
        controller.sequence
    );
    assert!(answer.joint_position().is_some() && answer.joint_torque().is_some());

    let report = running.finish().expect("the edge stops");
    assert_eq!(report.summary.counters.malformed, n);
    assert_eq!(report.summary.counters.cycles, 3);
    assert_eq!(report.summary.counters.answers, 2);
}

#[test]
fn sequence_gaps_count_as_missed_cycles() {
    let running = start();
    let mut controller = FakeController::new(running.port());
    for t_ms in [1000, 1001] {
        controller.send(t_ms * 1_000_000, SessionState::CommandingActive);
        controller.answer().expect("an answer");
    }
    controller.sequence += 3;
    controller.send(1_005_000_000, SessionState::CommandingActive);
    controller.answer().expect("an answer");
    let report = running.finish().expect("the edge stops");
    assert_eq!(report.summary.counters.missed_cycles, 3);
    assert_eq!(report.summary.counters.answers, 3);
}

#[test]
fn a_killed_edge_loses_at_most_the_last_second_of_its_log() {
    let dir = support::scratch("kill");
    let log = dir.join("run.mcap");
    let mut child = Command::new(env!("CARGO_BIN_EXE_edge"))
        .arg("--config")
        .arg(support::config_dir().join("edge.toml"))
        .args(["run", "--no-link", "--fri-port", "0", "--record"])
        .arg(&log)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .expect("start the edge");
    let stdout = child.stdout.take().expect("piped stdout");
    let (port_tx, port_rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(port) = line.strip_prefix("edge: FRI client on UDP port ") {
                let _ = port_tx.send(port.trim().parse::<u16>().ok());
            }
        }
    });
    let port = port_rx
        .recv_timeout(WAIT)
        .ok()
        .flatten()
        .expect("the edge prints its port");

    // 2.5 s of 1 kHz cycles in real time, then SIGKILL.
    let mut controller = FakeController::new(port);
    let t0 = 1_000_000_000u64;
    let started = Instant::now();
    let mut last_answered = None;
    for i in 0..2500u64 {
        let t_ns = t0 + i * 1_000_000;
        controller.send(t_ns, SessionState::CommandingActive);
        if controller.answer().is_some() {
            last_answered = Some(t_ns);
        }
        let due = started + Duration::from_millis(i + 1);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
    }
    child.kill().expect("SIGKILL the edge");
    let _ = child.wait();
    let last_answered = last_answered.expect("the edge answered");

    let bytes = std::fs::read(&log).expect("the flight log exists");
    let back = edge::runtime::recorder::read_messages(&bytes).expect("the log opens");
    let last_logged = back
        .messages
        .iter()
        .filter(|m| m.topic == Topic::Cycle)
        .map(|m| {
            proto::Cycle::decode(&m.data[..])
                .expect("a cycle decodes")
                .t_ns
        })
        .max()
        .expect("cycles were logged");
    let lost_s = last_answered.saturating_sub(last_logged) as f64 * 1e-9;
    assert!(lost_s <= 1.0, "the kill lost {lost_s:.3} s of log");

    // What survived still replays exactly.
    let replay = edge::runtime::replay::replay(&bytes).expect("the truncated log replays");
    let inputs = back
        .messages
        .iter()
        .filter(|m| m.topic == Topic::Input)
        .count() as u64;
    assert_eq!(replay.cycles, inputs, "every logged input is replayed");
    assert_eq!(replay.max_torque_difference, 0.0);
    assert_eq!(replay.state_mismatches, 0);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_parameter_change_persists_is_recorded_and_replays_exactly() {
    let dir = support::scratch("params");
    let log = dir.join("run.mcap");
    let overlay = dir.join("params.toml");
    std::fs::write(
        &overlay,
        "version = 3\n[controller.nullspace]\nstiffness = 20.0\n",
    )
    .expect("write the overlay");
    let mut args = run_args();
    args.record = Some(log.clone());
    args.params_file = Some(overlay.clone());
    let settings = settings(&common_args(), &args).expect("settings load");
    assert_eq!(settings.params.version(), 3);
    assert_eq!(
        settings.params.config().controller.nullspace.stiffness,
        20.0
    );
    let mut params = settings.params.clone();
    let mut running = Running::start(settings).expect("the edge starts");
    let mut controller = FakeController::new(running.port());
    let t0 = 1_000_000_000u64;
    for i in 0..100u64 {
        if i == 50 {
            let (config, version) = params
                .set(
                    &[("controller.nullspace.stiffness".into(), Value::Number(40.0))],
                    Some(3),
                )
                .expect("in range");
            edge::runtime::overlay::save(&params, &overlay).expect("persisted");
            running.send_config(config, version).expect("queued");
        }
        controller.send(t0 + i * 1_000_000, SessionState::CommandingActive);
        controller.answer().expect("an answer");
    }
    running.finish().expect("the edge stops");

    let bytes = std::fs::read(&log).expect("the flight log exists");
    let back = edge::runtime::recorder::read_messages(&bytes).expect("the log opens");
    let changes: Vec<proto::ParamChange> = back
        .messages
        .iter()
        .filter(|m| m.topic == Topic::Params)
        .map(|m| proto::ParamChange::decode(&m.data[..]).expect("decodes"))
        .collect();
    assert_eq!(changes.len(), 1);
    assert_eq!((changes[0].cycle, changes[0].version), (50, 4));
    assert_eq!(
        changes[0].changes,
        [proto::ParamValue {
            key: "controller.nullspace.stiffness".into(),
            old: 20.0,
            new: 40.0,
        }]
    );
    let replay = edge::runtime::replay::replay(&bytes).expect("the log replays");
    assert_eq!(replay.param_changes, 1);
    assert_eq!(replay.max_torque_difference, 0.0);
    assert_eq!(replay.state_mismatches, 0);

    let mut restarted = edge::core::params::Params::new(support::edge_config());
    edge::runtime::overlay::load(&mut restarted, &overlay).expect("the overlay loads");
    assert_eq!(restarted.version(), 4);
    assert_eq!(restarted.config().controller.nullspace.stiffness, 40.0);
}

#[test]
fn fri_loop_in_memory_answers_each_datagram_with_its_counter_and_bounded_torques() {
    let mut fri = MemoryLoop::start(support::started_edge());
    let cycles = 500u64;
    let mut torqued = 0;
    for i in 1..=cycles {
        fri.send(
            1_000_000_000 + i * 1_000_000,
            SessionState::CommandingActive,
        );
        let answer = fri.answer();
        assert_eq!(answer.header.reflected_sequence_counter, fri.sequence);
        assert!(answer.joint_position().is_some(), "no position commanded");
        let tau = answer.joint_torque().expect("a torque while commanding");
        for (j, (t, limit)) in tau.iter().zip(IIWA14_TORQUE_LIMITS).enumerate() {
            assert!(
                t.is_finite() && t.abs() <= limit,
                "cycle {i}: joint {j} torque {t} Nm beyond ±{limit} Nm"
            );
        }
        if tau.iter().any(|t| *t != 0.0) {
            torqued += 1;
        }
    }
    assert!(torqued > 0, "the controller never commanded a torque");
    let report = fri.finish();
    assert_eq!(report.counters.cycles, cycles);
    assert_eq!(report.counters.answers, cycles);
    assert_eq!(report.counters.malformed, 0);
    assert_eq!(report.counters.missed_cycles, 0);
}

#[test]
fn fri_loop_in_memory_counts_garbage_as_malformed_and_never_answers_it() {
    let mut fri = MemoryLoop::start(support::started_edge());
    let mut valid = [0u8; MAX_DATAGRAM_LEN];
    let len = support::monitoring(1, 1_000_000_000, SessionState::CommandingActive)
        .encode(&mut valid)
        .expect("encode");
    let garbage = support::garbage(&valid[..len]);
    for datagram in &garbage {
        fri.send_raw(datagram);
    }
    // In order, in memory: the first answer is to the first datagram answered.
    fri.send(1_001_000_000, SessionState::Idle);
    fri.send(1_002_000_000, SessionState::MonitoringReady);
    let answer = fri.answer();
    assert_eq!(answer.header.reflected_sequence_counter, fri.sequence);
    assert!(answer.command_data.is_none(), "commanded while monitoring");
    let report = fri.finish();
    assert_eq!(report.counters.malformed, garbage.len() as u64);
    assert_eq!(report.counters.cycles, 2);
    assert_eq!(report.counters.answers, 1);
}

/// The RT thread on its own: while the link side beats, its word is the
/// controller's; once it stops for half a second of robot time the loop holds
/// as LOST and says why, and its next beat counts again.
#[test]
fn the_rt_loop_treats_a_silent_link_side_as_a_lost_link() {
    use edge::runtime::channels::{INBOUND_RING_CAPACITY, LOG_RING_CAPACITY, LogItem, Status};
    use edge::runtime::fri_loop::{FriClient, LoopChannels};
    use edge::runtime::watchdog::LinkBeat;
    use std::sync::Arc;

    let (_inbound_tx, inbound) = rtrb::RingBuffer::new(INBOUND_RING_CAPACITY);
    let (log, mut log_rx) = rtrb::RingBuffer::new(LOG_RING_CAPACITY);
    let beat = LinkBeat::default();
    let channels = LoopChannels {
        inbound,
        log,
        status: Arc::new(crossbeam_utils::atomic::AtomicCell::new(Status::default())),
        link_beat: beat.clone(),
    };
    let mut client = FriClient::new(support::started_edge(), channels, 0);
    let mut buf = [0u8; MAX_DATAGRAM_LEN];
    let mut links = Vec::new();
    let mut silent = Vec::new();
    for ms in 0..1500u64 {
        // The link side beats every 10 ms until 300 ms, and again from 1200 ms.
        if (ms < 300 || ms >= 1200) && ms % 10 == 0 {
            beat.beat(common::monitor::LinkState::Up);
        }
        let t_ns = ms * 1_000_000;
        let len = support::monitoring(ms as u32 + 1, t_ns, SessionState::CommandingActive)
            .encode(&mut buf)
            .expect("encode");
        client.receive(&buf[..len]).expect("a valid datagram steps");
        while let Ok(item) = log_rx.pop() {
            match item {
                LogItem::Link { t_ns, state, .. } => links.push((t_ns / 1_000_000, state)),
                LogItem::Event {
                    event: edge::core::events::Event::LinkSilent { silent_ms, .. },
                    t_ns,
                    ..
                } => silent.push((t_ns / 1_000_000, silent_ms)),
                _ => {}
            }
        }
    }
    use common::monitor::LinkState::{Lost, Up};
    assert_eq!(links, [(0, Up), (791, Lost), (1200, Up)]);
    assert_eq!(silent, [(791, 501)]);
}
