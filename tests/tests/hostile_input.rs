//! The real `edge` under a flood of oversize and malformed messages on every key
//! it listens to, beside the real `sim` commanding it: every message is counted
//! and dropped, the FRI session keeps commanding, the edge's memory stays
//! bounded, and a well-formed request afterwards is answered as before.
//! Run with `--nocapture` for the figures.

use std::time::{Duration, Instant};

use anyhow::{Context, Result, anyhow, ensure};
use common::wire::{self, Ack, EdgeState, ParamsRequest, RequestHeader, WireMessage, keys};
use system_tests::{
    Subscription, config_dir, free_tcp_port, scratch, spoke_session, subscribe, zenoh_cell,
};
use zenoh::Wait;
use zenoh::qos::{CongestionControl, Priority};

const START: Duration = Duration::from_secs(60);
const ANSWER: Duration = Duration::from_secs(5);

/// Resident memory of process `pid`, bytes.
fn rss(pid: u32) -> Result<u64> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status"))?;
    let kb = status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
        .context("no VmRSS")?;
    Ok(kb * 1024)
}

fn newest_state(states: &Subscription, within: Duration) -> Result<EdgeState> {
    let deadline = Instant::now() + within;
    let mut last = None;
    while let Ok(Some(sample)) = states.try_recv() {
        last = Some(sample);
    }
    let sample = match last {
        Some(s) => s,
        None => states
            .recv_timeout(deadline.saturating_duration_since(Instant::now()))
            .map_err(|e| anyhow!("{e}"))?
            .context("the edge fell silent")?,
    };
    Ok(wire::decode(&sample.payload().to_bytes())?)
}

/// Sends `payload` as a query on `key` and waits out its answer: the payload, or
/// why there is none.
fn ask(session: &zenoh::Session, key: &str, payload: Vec<u8>) -> Result<Result<Vec<u8>, String>> {
    // The station's priority for requests: above the snapshots' replies.
    let replies = session
        .get(key)
        .payload(payload)
        .priority(Priority::InteractiveLow)
        .timeout(ANSWER)
        .wait()
        .map_err(|e| anyhow!("{key}: {e}"))?;
    Ok(
        match replies.recv_timeout(ANSWER + Duration::from_secs(1)) {
            Ok(Some(reply)) => match reply.result() {
                Ok(sample) => Ok(sample.payload().to_bytes().into_owned()),
                Err(e) => Err(String::from_utf8_lossy(&e.payload().to_bytes()).into_owned()),
            },
            Ok(None) => Err("no answer".to_owned()),
            Err(e) => Err(e.to_string()),
        },
    )
}

#[test]
fn oversize_and_malformed_messages_are_counted_and_dropped_and_the_edge_holds() -> Result<()> {
    let dir = scratch("hostile-input")?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    let robot_id = format!("hostile-{}", std::process::id());
    let (edge, _sim) = zenoh_cell(
        &dir,
        &robot_id,
        &endpoint,
        &config_dir().join("scenarios/paper-2kg.toml"),
    )?;
    let (session, robot) = spoke_session(&robot_id, &endpoint)?;
    let states = subscribe(&session, keys::state(&robot))?;
    // Measured from a settled edge: commanding, its camera fusion buffers full.
    let deadline = Instant::now() + START;
    let before = loop {
        let s = newest_state(&states, START)?;
        if (s.commanding && s.stamp_ns > 5_000_000_000) || Instant::now() > deadline {
            break s;
        }
    };
    ensure!(
        before.commanding,
        "FRI commands before the flood: {before:?}"
    );
    let rss_before = rss(edge.id())?;

    // Oversize: a depth frame one byte over its cap, requests over theirs.
    let big_frame = vec![0u8; wire::DepthFrame::MAX_BYTES + 1];
    let big_targets = vec![0u8; wire::TargetsRequest::MAX_BYTES + 1];
    let big_params = vec![0u8; wire::ParamsRequest::MAX_BYTES + 1];
    let mut sent = 0u64;
    let mut refused_requests = 0;
    for round in 0..10u8 {
        session
            .put(keys::camera_depth(&robot), big_frame.clone())
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| anyhow!("{e}"))?;
        for key in [keys::heartbeat(&robot), keys::station_sequence(&robot)] {
            session
                .put(key.clone(), vec![0xff, round, 0x07])
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow!("{e}"))?;
            session
                .put(key, vec![0x0a; 200 * 1024])
                .congestion_control(CongestionControl::Block)
                .wait()
                .map_err(|e| anyhow!("{e}"))?;
        }
        sent += 4;
        for (key, payload) in [
            (keys::targets(&robot), big_targets.clone()),
            (keys::params(&robot), big_params.clone()),
            (keys::command(&robot), vec![0x12, 0x80, round]),
        ] {
            let answer = ask(&session, &key, payload)?;
            ensure!(answer.is_err(), "{key} answered garbage with an ack");
            refused_requests += 1;
        }
        sent += 3;
    }
    // A well-formed request is answered as before.
    let read = ParamsRequest {
        schema_version: ParamsRequest::SCHEMA_VERSION,
        request_id: "after-the-flood".into(),
        header: Some(RequestHeader {
            session_id: 0xf100d,
            seq: 1,
            sent_ns: before.stamp_ns,
            expires_ns: before.stamp_ns + 100_000_000_000,
            boot_id: before.boot_id,
        }),
        ..ParamsRequest::default()
    };
    // The same request again (same id and sequence) while the edge works off
    // the flood: answered once.
    let mut answer = Err(String::new());
    for _ in 0..4 {
        answer = ask(&session, &keys::params(&robot), wire::encode(&read))?;
        if answer.is_ok() {
            break;
        }
    }
    let answer = answer.map_err(|e| anyhow!("a good request after the flood: {e}"))?;
    let ack: Ack = wire::decode(&answer)?;
    ensure!(ack.accepted && !ack.params.is_empty(), "{ack:?}");
    // Snapshot queries far beyond what the edge lets wait at once, at the
    // station's priority for them; a request behind them is still answered.
    let snapshot = keys::camera_snapshot(&robot);
    let many: Vec<_> = (0..64)
        .map(|_| {
            session
                .get(format!("{snapshot}?frames=15"))
                .priority(Priority::DataLow)
                .timeout(ANSWER)
                .wait()
        })
        .collect::<Result<_, _>>()
        .map_err(|e| anyhow!("{e}"))?;
    let during = ParamsRequest {
        request_id: "during-the-snapshots".into(),
        header: read.header.clone().map(|h| RequestHeader { seq: 2, ..h }),
        ..read.clone()
    };
    let asked = Instant::now();
    let answer = ask(&session, &keys::params(&robot), wire::encode(&during))?
        .map_err(|e| anyhow!("a request behind 64 snapshot queries: {e}"))?;
    let behind_snapshots = asked.elapsed();
    let ack: Ack = wire::decode(&answer)?;
    ensure!(ack.accepted, "{ack:?}");
    let answered = many
        .iter()
        .filter(|r| r.recv_timeout(ANSWER * 2).ok().flatten().is_some())
        .count();

    let counted = Instant::now() + ANSWER * 4;
    let after = loop {
        let s = newest_state(&states, ANSWER)?;
        if s.malformed >= before.malformed + sent || Instant::now() > counted {
            break s;
        }
    };
    let rss_after = rss(edge.id())?;
    eprintln!(
        "{sent} bad messages and {refused_requests} bad requests: malformed {} → {}, \
         late answers {} → {}, cycles {} → {}, RSS {:.1} → {:.1} MiB, {answered}/64 snapshot queries answered, a request behind them answered in {:.0} ms",
        before.malformed,
        after.malformed,
        before.late_answers,
        after.late_answers,
        before.cycle,
        after.cycle,
        rss_before as f64 / 1048576.0,
        rss_after as f64 / 1048576.0,
        behind_snapshots.as_secs_f64() * 1e3
    );
    ensure!(
        after.malformed >= before.malformed + sent,
        "every bad message counted: {} of {sent}",
        after.malformed - before.malformed
    );
    ensure!(after.commanding, "FRI still commands after the flood");
    ensure!(after.cycle > before.cycle, "the RT loop kept stepping");
    ensure!(
        rss_after < rss_before + 256 * 1024 * 1024,
        "the edge's memory grew by {} MiB",
        (rss_after - rss_before) / 1048576
    );
    ensure!(
        answered == 64,
        "every snapshot query got an answer or a refusal"
    );

    Ok(())
}
