//! The simulator as a camera driver on Zenoh: a peer on loopback subscribes to
//! `debris/<robot-id>/camera/depth` and `…/ground_truth`, and what arrives
//! decodes into a full VGA frame seen from the configured mount and the true
//! state of the paper's scenario.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use common::cloud;
use common::geometry::TargetSet;
use common::wire::{self, keys};
use system_tests::{
    Process, Subscription, binary, config_dir, free_tcp_port, free_udp_port, spoke_session,
    subscribe,
};

/// From the simulator's start to the first frame, on a loaded 2-core machine.
const TIMEOUT: Duration = Duration::from_secs(60);

fn next_payload(subscriber: &Subscription, deadline: Instant) -> Result<Vec<u8>> {
    let left = deadline.saturating_duration_since(Instant::now());
    match subscriber.recv_timeout(left) {
        Ok(Some(sample)) => Ok(sample.payload().to_bytes().into_owned()),
        Ok(None) => bail!("nothing on {} within {TIMEOUT:?}", subscriber.key_expr()),
        Err(e) => bail!("receiving on {}: {e}", subscriber.key_expr()),
    }
}

#[test]
fn sim_publishes_depth_frames_and_ground_truth() -> Result<()> {
    let sim = binary("sim")?;
    let endpoint = format!("tcp/127.0.0.1:{}", free_tcp_port()?);
    // A robot of its own, so no other stack on this machine is heard.
    let robot_id = format!("camera-test-{}", std::process::id());
    let _sim = Process::spawn(
        "sim",
        Command::new(sim)
            .arg("--config")
            .arg(config_dir().join("sim.toml"))
            .arg("--scenario")
            .arg(config_dir().join("scenarios/paper-2kg.toml"))
            .arg("--fri-client")
            .arg(format!("127.0.0.1:{}", free_udp_port()?))
            .args(["--robot-id", &robot_id, "--listen", &endpoint])
            .stdout(Stdio::null()),
    )?;

    let (session, robot) = spoke_session(&robot_id, &endpoint)?;
    let frames = subscribe(&session, keys::camera_depth(&robot))?;
    let truths = subscribe(&session, keys::ground_truth(&robot))?;
    let deadline = Instant::now() + TIMEOUT;

    let bytes = next_payload(&frames, deadline)?;
    let msg: wire::DepthFrame = wire::decode(&bytes).context("decoding the depth frame")?;
    let frame = cloud::DepthFrame::try_from(&msg)?;
    let valid: Vec<f32> = frame
        .depth_m
        .iter()
        .copied()
        .filter(|d| d.is_finite())
        .collect();
    println!(
        "depth frame: {} bytes on the wire for {}×{} pixels, {:.0} % with a return, stamp {} ns",
        bytes.len(),
        frame.intrinsics.width,
        frame.intrinsics.height,
        100.0 * valid.len() as f64 / frame.depth_m.len() as f64,
        frame.stamp_ns,
    );
    assert_eq!(
        (frame.intrinsics.width, frame.intrinsics.height),
        (640, 480)
    );
    assert_eq!(frame.depth_m.len(), 640 * 480);
    let overhead = bytes.len() - 2 * 640 * 480;
    assert!(overhead < 160, "{overhead} bytes beside the depth");
    // Floor, wall and the stick fill most of the view, within the camera's range.
    assert!(
        valid.len() > frame.depth_m.len() / 2,
        "{} returns",
        valid.len()
    );
    assert!(valid.iter().all(|d| (0.29..=4.1).contains(d)));

    let config = sim::config::SimConfig::load(&config_dir().join("sim.toml"))?;
    assert_eq!(frame.intrinsics, config.camera.intrinsics);
    let pose = &frame.base_from_camera;
    assert_eq!(pose.position, [0.05, 0.0, 0.30]);
    let expected = config.camera.base_from_camera();
    assert!(pose.isometry().rotation.angle_to(&expected.rotation) < 1e-12);
    // The optical axis (third column of the rotation) looks forward, pitched up
    // 10° toward the wall.
    let [w, x, y, z] = pose.orientation;
    let axis = [
        2.0 * (x * z + w * y),
        2.0 * (y * z - w * x),
        1.0 - 2.0 * (x * x + y * y),
    ];
    let pitch = 10f64.to_radians();
    assert!((axis[0] - pitch.cos()).abs() < 1e-9, "{axis:?}");
    assert!(
        axis[1].abs() < 1e-9 && (axis[2] - pitch.sin()).abs() < 1e-9,
        "{axis:?}"
    );

    let truth: wire::GroundTruth =
        wire::decode(&next_payload(&truths, deadline)?).context("decoding the ground truth")?;
    assert_eq!(truth.objects.len(), 1);
    let stick = &truth.objects[0];
    assert_eq!((stick.mass, stick.length > 0.5), (2.0, true), "{stick:?}");
    let position = stick
        .pose
        .as_ref()
        .and_then(|p| p.position.as_ref())
        .context("pose")?;
    assert!(position.x > 0.3 && position.z > 0.0, "{position:?}");
    let targets = TargetSet::try_from(truth.targets.as_ref().context("true targets")?)?;
    assert_eq!(targets.targets.len(), 1);
    assert_eq!(targets.frame_stamp_ns, truth.stamp_ns);
    assert_eq!(targets.source, "ground-truth");
    // Both come at camera instants, one period apart.
    let period_ns = config.camera.period_ns();
    let apart = truth.stamp_ns.abs_diff(frame.stamp_ns);
    assert!(apart % period_ns < 3_000_000 || period_ns - apart % period_ns < 3_000_000);
    Ok(())
}
