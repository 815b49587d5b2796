//! The live Foxglove view of `station run --foxglove`, read by an independent
//! client of Foxglove's published WebSocket protocol (Python, `websockets` and
//! `protobuf`, from `DEBRIS_PYTHON`): with the real sim, edge and station on the
//! 2 kg scene, every channel the layout opens is advertised with its schema and
//! gives messages that decode to the arm, the TCP, the cloud, the targets and the
//! edge's series; the URDF is served as an asset.

use std::process::Command;
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail, ensure};
use edge::core::events::FsmState;
use serde_json::Value;
use system_tests::{Process, binary, config_dir, free_tcp_port, scratch, workspace, zenoh_cell};

/// Topic, message encoding and schema name, as the layout in
/// `config/foxglove/station.json` subscribes to them.
const CHANNELS: [(&str, &str, &str); 11] = [
    ("/tf", "protobuf", "foxglove.FrameTransforms"),
    ("/joint_states", "protobuf", "foxglove.JointStates"),
    ("/arm", "protobuf", "foxglove.SceneUpdate"),
    ("/camera/points", "protobuf", "foxglove.PointCloud"),
    ("/targets/scene", "protobuf", "foxglove.SceneUpdate"),
    ("/edge/events", "protobuf", "foxglove.Log"),
    ("/robot_description", "json", "std_msgs/String"),
    ("/edge/fsm", "json", "debris.FsmState"),
    ("/edge/wrench", "json", "debris.Wrench"),
    ("/edge/stiffness", "json", "debris.Stiffness"),
    ("/edge/expectancy", "json", "debris.Expectancy"),
];

/// The port the station says it serves on.
fn served_port(log: &std::path::Path, deadline: Instant) -> Result<u16> {
    const SAYS: &str = "Foxglove live view on ws://127.0.0.1:";
    while Instant::now() < deadline {
        let text = std::fs::read_to_string(log).unwrap_or_default();
        if let Some(rest) = text.lines().find_map(|l| l.split(SAYS).nth(1)) {
            return rest.trim().parse().context("the served port");
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    bail!("the station never said where it serves the live view")
}

fn last<'a>(report: &'a Value, topic: &str) -> Result<&'a Value> {
    report["messages"][topic]["last"]
        .as_object()
        .map(|_| &report["messages"][topic]["last"])
        .with_context(|| format!("no message on {topic}: {report:#}"))
}

#[test]
fn an_independent_client_sees_every_channel_of_the_live_view() -> Result<()> {
    let Some(python) = std::env::var_os("DEBRIS_PYTHON") else {
        ensure!(
            std::env::var_os("CI").is_none(),
            "CI must set DEBRIS_PYTHON to a Python with websockets and protobuf"
        );
        eprintln!("DEBRIS_PYTHON is not set: the Foxglove client is not run");
        return Ok(());
    };
    let dir = scratch("foxglove-live")?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    let robot_id = format!("foxglove-{}", std::process::id());
    let scene = config_dir().join("scenarios/paper-2kg.toml");
    let _cell = zenoh_cell(&dir, &robot_id, &endpoint, &scene)?;
    let log = dir.join("station.log");
    let _station = Process::spawn(
        "station",
        Command::new(binary("station")?)
            .arg("run")
            .arg("--config")
            .arg(config_dir().join("station.toml"))
            .args(["--robot-id", &robot_id, "--connect", &endpoint])
            .args([
                "--auto-start",
                "--foxglove",
                "127.0.0.1:0",
                "--timeout-s",
                "280",
            ])
            .stdout(std::fs::File::create(&log)?),
    )?;
    let port = served_port(&log, Instant::now() + Duration::from_secs(60))?;

    let topics: Vec<&str> = CHANNELS.iter().map(|c| c.0).collect();
    let out = Command::new(python)
        .arg(workspace().join("tests/python/foxglove_client.py"))
        .arg(port.to_string())
        .args(["--topics", &topics.join(","), "--seconds", "180"])
        .args(["--asset", "package://debris/robot.urdf"])
        .output()
        .context("running the Foxglove client")?;
    ensure!(
        out.status.success(),
        "the Foxglove client failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let report: Value = serde_json::from_slice(&out.stdout).context("the client's report")?;

    for (topic, encoding, schema) in CHANNELS {
        let channel = &report["channels"][topic];
        ensure!(
            channel["encoding"] == encoding && channel["schemaName"] == schema,
            "{topic} is advertised as {channel}, not {encoding} {schema}"
        );
    }

    let tf = last(&report, "/tf")?;
    let children: Vec<&str> = tf["transforms"]
        .as_array()
        .context("transforms")?
        .iter()
        .filter_map(|t| t["child_frame_id"].as_str())
        .collect();
    for frame in ["lbr_link_0", "lbr_link_7", "tcp", "tcp_desired"] {
        ensure!(
            children.contains(&frame),
            "/tf has no {frame}: {children:?}"
        );
    }
    let joints: Vec<&str> = last(&report, "/joint_states")?["joints"]
        .as_array()
        .context("joints")?
        .iter()
        .filter_map(|j| j["name"].as_str())
        .collect();
    let expected: Vec<String> = (1..=7).map(|i| format!("lbr_A{i}")).collect();
    ensure!(joints == expected, "joint names {joints:?}");
    let arm = &last(&report, "/arm")?["entities"][0]["cylinders"];
    ensure!(
        arm.as_array().is_some_and(|c| c.len() >= 5),
        "the arm's links: {arm}"
    );

    let cloud = last(&report, "/camera/points")?;
    let bytes = cloud["data_bytes"].as_u64().unwrap_or(0);
    ensure!(
        cloud["point_stride"] == 12 && bytes > 0 && bytes % 12 == 0,
        "the cloud: {cloud}"
    );
    let target = &last(&report, "/targets/scene")?["entities"][0];
    ensure!(
        target["arrows"].as_array().is_some_and(|a| a.len() == 3)
            && target["cylinders"].as_array().is_some_and(|c| c.len() == 1),
        "a target is its grasp frame and its field: {target}"
    );
    let event = last(&report, "/edge/events")?;
    ensure!(
        event["message"].as_str().is_some_and(|m| !m.is_empty()),
        "an event reads as words: {event}"
    );

    let fsm = last(&report, "/edge/fsm")?;
    ensure!(
        fsm["state"]
            .as_str()
            .is_some_and(|s| FsmState::ALL.iter().any(|state| state.name() == s)),
        "the FSM state: {fsm}"
    );
    let k = last(&report, "/edge/stiffness")?;
    let k_z = k["k_z"].as_f64().context("k_z")?;
    ensure!((50.0..=5000.0).contains(&k_z), "K_z {k_z} N/m");
    ensure!(
        last(&report, "/edge/wrench")?["fz"].as_f64().is_some(),
        "the wrench has F_z"
    );
    let i = last(&report, "/edge/expectancy")?;
    for key in ["i_m", "i_f", "i_e"] {
        ensure!(matches!(i[key].as_u64(), Some(0 | 1)), "{key}: {i}");
    }

    let urdf = std::fs::read_to_string(config_dir().join("robot/iiwa14.urdf"))?;
    ensure!(
        report["asset"]["status"] == 0 && report["asset"]["text"] == urdf.as_str(),
        "the URDF asset: {}",
        report["asset"]["error"]
    );
    ensure!(
        last(&report, "/robot_description")?["data"] == urdf.as_str(),
        "/robot_description is the URDF"
    );
    Ok(())
}
