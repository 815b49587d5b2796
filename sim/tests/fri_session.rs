//! The FRI server over UDP loopback, driven by a client built on the shared codec.

mod support;

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use common::fri::SessionState;
use sim::fri::probe::Probe;
use sim::fri::server::{Observer, Server, Speed, Stop};
use sim::fri::simulation::Simulation;

struct Quiet;

impl Observer for Quiet {
    fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()> {
        sim.drain_events().for_each(drop);
        Ok(())
    }
}

/// Runs the server of `sim` in a thread until `stop` is set; returns the simulation.
fn spawn(
    mut sim: Simulation,
    cfg: &sim::config::SimConfig,
    client: std::net::SocketAddr,
    speed: Speed,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<(Simulation, Stop)> {
    let server = Server::bind(&cfg.fri, client, speed).expect("bind");
    std::thread::spawn(move || {
        let r = server.run(&mut sim, &stop, &mut Quiet).expect("server run");
        (sim, r)
    })
}

#[test]
fn a_codec_client_walks_the_session_to_commanding_active_and_silence_ends_it() {
    let mut cfg = support::sim_config();
    // Lockstep, so a loaded test machine cannot make answers late; silence costs this per cycle.
    cfg.fri.lockstep_wait_ms = 20.0;
    let sim = support::simulation(&cfg, "paper-2kg.toml");
    let mut probe = Probe::bind().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = spawn(
        sim,
        &cfg,
        probe.local_addr().unwrap(),
        Speed::Max,
        stop.clone(),
    );

    let mut seen = vec![SessionState::Idle];
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut active_at_ns = None;
    while Instant::now() < deadline {
        let m = probe
            .serve_one(Duration::from_millis(200))
            .unwrap()
            .expect("monitoring messages keep coming");
        let state = m.session_state().unwrap();
        if seen.last() != Some(&state) {
            seen.push(state);
        }
        if state == SessionState::CommandingActive {
            active_at_ns = m.timestamp_ns();
            break;
        }
    }
    assert_eq!(
        seen,
        [
            SessionState::Idle,
            SessionState::MonitoringWait,
            SessionState::MonitoringReady,
            SessionState::CommandingWait,
            SessionState::CommandingActive
        ]
    );
    let active_at_ns = active_at_ns.expect("reached COMMANDING_ACTIVE");
    // Keep commanding a little, then fall silent and watch the state.
    for _ in 0..100 {
        probe
            .serve_one(Duration::from_millis(200))
            .unwrap()
            .expect("messages");
    }
    let mut silent_from_ns = None;
    let mut left_after_ms = None;
    let deadline = Instant::now() + Duration::from_secs(5);
    while Instant::now() < deadline {
        let m = probe
            .receive(Duration::from_millis(200))
            .unwrap()
            .expect("messages");
        let t = m.timestamp_ns().unwrap();
        let from = *silent_from_ns.get_or_insert(t);
        if m.session_state() != Some(SessionState::CommandingActive) {
            left_after_ms = Some((t - from) as f64 * 1e-6);
            break;
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (sim, stopped) = handle.join().unwrap();
    assert_eq!(stopped, Stop::Interrupted);
    let left_after_ms = left_after_ms.expect("left COMMANDING_ACTIVE");
    eprintln!(
        "active at {:.3} s; left {left_after_ms:.1} ms after the client fell silent",
        active_at_ns as f64 * 1e-9
    );
    assert!(
        left_after_ms <= cfg.fri.timeout_ms,
        "left after {left_after_ms} ms"
    );
    assert_eq!(sim.counters.bad_datagrams, 0);
}

#[test]
fn bad_datagrams_are_counted_and_dropped() {
    let mut cfg = support::sim_config();
    cfg.fri.lockstep_wait_ms = 50.0;
    let mut sim = support::simulation(&cfg, "paper-2kg.toml");
    sim.counters = Default::default();
    let mut probe = Probe::bind().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = spawn(
        sim,
        &cfg,
        probe.local_addr().unwrap(),
        Speed::Max,
        stop.clone(),
    );
    let mut reached = false;
    for i in 0..2000 {
        let m = probe
            .receive(Duration::from_millis(500))
            .unwrap()
            .expect("messages");
        if i % 10 == 0 {
            probe.send_raw(&[0xde, 0xad, 0xbe, 0xef, 1, 2, 3]).unwrap();
            probe.send_raw(&[0u8; 40]).unwrap();
        }
        probe.answer(&m).unwrap();
        if m.session_state() == Some(SessionState::CommandingActive) {
            reached = true;
            break;
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (sim, _) = handle.join().unwrap();
    assert!(
        reached,
        "garbage between commands does not stop the session"
    );
    assert!(sim.counters.bad_datagrams >= 20, "{:?}", sim.counters);
}

#[test]
fn in_real_time_a_prompt_client_reaches_commanding_active_on_the_wall_clock() {
    let mut cfg = support::sim_config();
    // Generous for a test machine shared with builds; the session logic is the same.
    cfg.fri.late_after_ms = 1.9;
    let sim = support::simulation(&cfg, "paper-2kg.toml");
    let mut probe = Probe::bind().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let handle = spawn(
        sim,
        &cfg,
        probe.local_addr().unwrap(),
        Speed::Realtime,
        stop.clone(),
    );
    let started = Instant::now();
    let mut active = None;
    while started.elapsed() < Duration::from_secs(10) {
        let m = probe
            .serve_one(Duration::from_millis(200))
            .unwrap()
            .expect("messages");
        if m.session_state() == Some(SessionState::CommandingActive) {
            active = Some((started.elapsed(), m.timestamp_ns().unwrap()));
            break;
        }
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (sim, _) = handle.join().unwrap();
    let (wall, robot_ns) = active.unwrap_or_else(|| {
        panic!(
            "not active; {:?} {:?}",
            sim.session().quality(),
            sim.session()
        )
    });
    let robot = robot_ns as f64 * 1e-9;
    eprintln!(
        "active after {:.3} s wall, {robot:.3} s robot time",
        wall.as_secs_f64()
    );
    assert!(
        (wall.as_secs_f64() - robot).abs() < 0.2 + 0.1 * robot,
        "paced by the wall clock"
    );
}

/// Stalls the simulator's own loop for longer than a period every `every` cycles.
struct Stalling {
    every: u64,
    cycles: u64,
    stalls: u64,
}

impl Observer for Stalling {
    fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()> {
        sim.drain_events().for_each(drop);
        self.cycles += 1;
        if self.cycles % self.every == 0 {
            self.stalls += 1;
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok(())
    }
}

#[test]
fn a_simulator_behind_its_schedule_does_not_count_its_lateness_as_missed_answers() {
    let cfg = support::sim_config();
    let mut sim = support::simulation(&cfg, "paper-2kg.toml");
    let mut probe = Probe::bind().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let server = Server::bind(&cfg.fri, probe.local_addr().unwrap(), Speed::Realtime).unwrap();
    let flag = stop.clone();
    let handle = std::thread::spawn(move || {
        let mut observer = Stalling {
            every: 25,
            cycles: 0,
            stalls: 0,
        };
        server.run(&mut sim, &flag, &mut observer).unwrap();
        (sim, observer.stalls)
    });
    let started = Instant::now();
    while started.elapsed() < Duration::from_secs(2) {
        probe
            .serve_one(Duration::from_millis(200))
            .unwrap()
            .expect("messages");
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let (sim, stalls) = handle.join().unwrap();
    // Each stall leaves the next message due already: without a whole period to
    // answer it, every stall would strand one answer as stale.
    assert!(stalls >= 10, "{stalls} stalls");
    assert!(
        sim.counters.stale_commands * 4 < stalls,
        "{} stale answers after {stalls} stalls",
        sim.counters.stale_commands
    );
}
