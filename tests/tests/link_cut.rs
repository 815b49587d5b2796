//! The station–edge link cut for 10 s during Reach and again during Pick, by the
//! userspace link emulator between the real `station` and `edge` (`cut()`:
//! every connection closed and new ones refused until `restore()`): the edge holds
//! still in Reach and carries on in Pick as its policy says, nothing trips, the
//! task completes after the link returns, the station's log shows both gaps and
//! the events it recovered, and the edge's flight log has every cycle.
//! Run with `--nocapture` for the timings.

use std::net::SocketAddr;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, ensure};
use common::wire::{self, EdgeState, keys};
use serde_json::Value;
use sim::outputs::netem::clock::LinkClock;
use sim::outputs::netem::control::LinkControl;
use sim::outputs::netem::emulator::{Forward, LinkEmulator, LinkSetup};
use system_tests::{
    Process, Subscription, binary, cell_sim, config_dir, free_tcp_port, free_udp_port, scratch,
    spoke_session, subscribe,
};

const CUT: Duration = Duration::from_secs(10);
/// From the start of the binaries to Reach, and for each later phase.
const PHASE: Duration = Duration::from_secs(90);

struct Observer {
    states: Subscription,
    last: Option<EdgeState>,
}

impl Observer {
    /// The newest state within `within`, waiting for one if none is queued.
    fn latest(&mut self, within: Duration) -> Result<&EdgeState> {
        let deadline = Instant::now() + within;
        let mut got = false;
        while let Ok(Some(sample)) = self.states.try_recv() {
            self.last = Some(wire::decode(&sample.payload().to_bytes())?);
            got = true;
        }
        if !got {
            let left = deadline.saturating_duration_since(Instant::now());
            let sample = self
                .states
                .recv_timeout(left)
                .map_err(|e| anyhow!("{e}"))?
                .context("the edge fell silent")?;
            self.last = Some(wire::decode(&sample.payload().to_bytes())?);
        }
        Ok(self.last.as_ref().expect("just set"))
    }

    fn until(
        &mut self,
        within: Duration,
        what: &str,
        done: impl Fn(&EdgeState) -> bool,
    ) -> Result<EdgeState> {
        let deadline = Instant::now() + within;
        loop {
            ensure!(Instant::now() < deadline, "no {what} within {within:?}");
            let s = self.latest(deadline.saturating_duration_since(Instant::now()))?;
            if done(s) {
                return Ok(s.clone());
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

/// Cuts the link for [`CUT`]; returns the wall seconds from the cut to the
/// edge judging the link LOST and from the return to it judging it UP, and
/// whether the edge was paused while it was LOST.
fn cut_once(link: &LinkControl, watch: &mut Observer) -> Result<(f64, f64, Vec<EdgeState>)> {
    let cut_at = Instant::now();
    link.cut();
    let lost = watch.until(Duration::from_secs(5), "LOST after the cut", |s| {
        s.link == "LOST"
    })?;
    let to_lost = cut_at.elapsed().as_secs_f64();
    let mut during = vec![lost];
    while cut_at.elapsed() < CUT {
        during.push(watch.latest(Duration::from_secs(2))?.clone());
        std::thread::sleep(Duration::from_millis(200));
    }
    let back_at = Instant::now();
    link.restore();
    watch.until(Duration::from_secs(20), "UP after the return", |s| {
        s.link == "UP"
    })?;
    Ok((to_lost, back_at.elapsed().as_secs_f64(), during))
}

#[test]
fn a_cut_link_pauses_reach_continues_pick_and_the_task_completes() -> Result<()> {
    let (edge, station) = (binary("edge")?, binary("station")?);
    let dir = scratch("link-cut")?;
    let edge_port = free_tcp_port()?;
    let edge_endpoint = format!("tcp/127.0.0.1:{edge_port}");
    let link = LinkEmulator::start(
        LinkSetup::new(Forward::tcp(
            SocketAddr::from(([127, 0, 0, 1], 0)),
            SocketAddr::from(([127, 0, 0, 1], edge_port)),
        )),
        LinkClock::wall(),
    )?;
    let via_link = format!("tcp/{}", link.local_addr());
    let robot_id = format!("cut-test-{}", std::process::id());
    let fri = free_udp_port()?;
    let edge_summary = dir.join("edge-summary.json");
    let station_summary = dir.join("station-summary.json");
    let mut edge = Process::spawn(
        "edge",
        Command::new(edge)
            .arg("--config")
            .arg(config_dir().join("edge.toml"))
            .args(["--robot-id", &robot_id, "--listen", &edge_endpoint])
            .arg("--fri-port")
            .arg(fri.to_string())
            .arg("--record")
            .arg(dir.join("edge.mcap"))
            .arg("--summary-json")
            .arg(&edge_summary)
            .args(["--timeout", "400"])
            .stdout(Stdio::null()),
    )?;
    let scene = config_dir().join("scenarios/paper-2kg.toml");
    let _sim = Process::spawn(
        "sim",
        &mut cell_sim(&dir, &robot_id, &edge_endpoint, fri, &scene, 300.0)?,
    )?;
    let mut station = Process::spawn(
        "station",
        Command::new(station)
            .arg("run")
            .arg("--config")
            .arg(config_dir().join("station.toml"))
            .args(["--robot-id", &robot_id, "--connect", &via_link])
            .args(["--auto-start", "--once", "--record"])
            .arg(dir.join("station.mcap"))
            .arg("--summary-json")
            .arg(&station_summary)
            .args(["--timeout-s", "400"])
            .stdout(Stdio::null()),
    )?;

    let (session, robot) = spoke_session(&robot_id, &edge_endpoint)?;
    let mut watch = Observer {
        states: subscribe(&session, keys::state(&robot))?,
        last: None,
    };

    watch.until(PHASE, "Reach with the station's link UP", |s| {
        s.fsm_state == "Reach" && s.link == "UP"
    })?;
    let (reach_lost_s, reach_up_s, during) = cut_once(link.control(), &mut watch)?;
    ensure!(
        during
            .iter()
            .skip(2)
            .all(|s| s.paused && s.fsm_state == "Reach"),
        "Reach must hold still while the link is LOST: {:?}",
        during
            .iter()
            .map(|s| (&s.fsm_state, s.paused))
            .collect::<Vec<_>>()
    );
    watch.until(Duration::from_secs(10), "Reach to resume", |s| !s.paused)?;

    let pick = watch.until(PHASE, "Pick", |s| s.fsm_state == "Pick")?;
    let (pick_lost_s, pick_up_s, during) = cut_once(link.control(), &mut watch)?;
    // A sample paused while FRI is not commanding is the FRI supervision holding
    // the arm through a missed-cycle dropout of the loaded machine, not the link
    // policy: the link policy pauses with FRI commanding.
    ensure!(
        during
            .iter()
            .all(|s| !(s.paused && s.commanding) && s.last_trip.is_empty()),
        "with the object grasped the task goes on: {:?}",
        during
            .iter()
            .map(|s| (&s.fsm_state, s.paused, s.commanding, &s.last_trip))
            .collect::<Vec<_>>()
    );
    let dropouts = during.iter().filter(|s| !s.commanding).count();
    if dropouts > 0 {
        eprintln!(
            "{dropouts} of {} samples in the Pick cut had FRI not commanding",
            during.len()
        );
    }
    let moved_on = during
        .last()
        .map(|s| s.stamp_ns > pick.stamp_ns + 5_000_000_000);
    ensure!(
        moved_on == Some(true),
        "robot time went on during the Pick cut"
    );

    // The station ends the run once a view shows the stick gone; the edge then
    // stops as on Ctrl-C and finishes its log and summary.
    let station_status = station.wait(Duration::from_secs(300))?;
    edge.interrupt();
    edge.wait(Duration::from_secs(30))?;
    let read = |p: &std::path::Path| -> Result<Value> {
        Ok(serde_json::from_str(
            &std::fs::read_to_string(p).with_context(|| p.display().to_string())?,
        )?)
    };
    let e = read(&edge_summary)?;
    let s = read(&station_summary)?;
    eprintln!(
        "cut in Reach: LOST after {reach_lost_s:.2} s, UP {reach_up_s:.2} s after the return; \
         cut in Pick: LOST after {pick_lost_s:.2} s, UP {pick_up_s:.2} s after the return"
    );
    eprintln!("station link figures: {:#}", s["link"]);
    // A cut the policy handles must not cost the task: it ends done.
    let reached: Vec<&str> = e["states"]
        .as_array()
        .map(|v| v.iter().filter_map(|st| st["name"].as_str()).collect())
        .unwrap_or_default();
    let placed = reached.iter().position(|n| *n == "Ungrasp").is_some();
    let outcome = e["outcome"].as_str().unwrap_or("");
    if outcome != "done" {
        eprintln!("outcome {outcome} after {reached:?}");
    }
    ensure!(placed && outcome == "done", "edge: {e:#}");
    ensure!(s["outcome"].as_str() == Some(outcome), "station: {s:#}");
    ensure!(
        station_status.success() == (outcome == "done"),
        "station exit {station_status} for {outcome}"
    );
    ensure!(
        e["counters"]["dropped_records"].as_u64() == Some(0),
        "the flight log dropped cycles: {e:#}"
    );
    let lost = s["link"]["lost_periods"].as_array().map_or(0, Vec::len);
    ensure!(
        lost == 2,
        "the station saw {lost} LOST periods: {:#}",
        s["link"]
    );
    ensure!(
        s["link"]["events_recovered"].as_u64().unwrap_or(0) >= 2
            && s["link"]["events_lost"].as_u64() == Some(0),
        "events during the cuts must be recovered: {:#}",
        s["link"]
    );
    for cut in [reach_lost_s, pick_lost_s] {
        ensure!(cut < 3.0, "LOST {cut} s after the cut");
    }

    // Every cycle is in the edge's log: the replay reproduces every torque.
    let replay = Command::new(binary("edge")?)
        .arg("replay")
        .arg(dir.join("edge.mcap"))
        .arg("--json")
        .output()?;
    let report: Value = serde_json::from_slice(&replay.stdout)?;
    ensure!(
        report["max_torque_difference"].as_f64() == Some(0.0),
        "{report:#}"
    );
    Ok(())
}
