//! The simulator on Zenoh, as a camera driver and a ground-truth source:
//! depth frames on `debris/<robot-id>/camera/depth` and what is true on
//! `debris/<robot-id>/ground_truth`, both at the camera's instants and with the
//! same stamp, so a test can hold perception's answer against the truth.
//!
//! Rendering a frame costs more than many FRI cycles, so at `--speed max` an
//! unwatched camera would dominate the run. Each key is therefore rendered and
//! published only while a subscriber matches it (Zenoh's matching status, a
//! local lookup): with nobody listening a run costs what it did without Zenoh,
//! and a subscriber gets frames from the next camera instant on. A frame's noise
//! is seeded by its camera instant, so what a subscriber sees does not depend on
//! when it came.
//!
//! The session's endpoints come from `--listen` / `--connect`
//! ([`common::link::peer_config`]); by default the simulator connects to the
//! edge on loopback and keeps retrying in the background, so it runs the same
//! with no Zenoh peer at all.

use anyhow::{Context, anyhow};
use common::cli::CommonArgs;
use common::cloud::DepthFrame;
use common::link::{self, Role};
use common::robot::ToolConfig;
use common::wire::{self, GroundTruth, ObjectPose, keys};
use zenoh::pubsub::Publisher;
use zenoh::qos::{CongestionControl, Priority};
use zenoh::{Session, Wait};

use crate::fri::server::Observer;
use crate::fri::simulation::Simulation;
use crate::outputs::output::FrameSink;

/// Opens the session and declares both publishers. `period_ns` is the camera's.
pub fn open(
    args: &CommonArgs,
    tool: &ToolConfig,
    period_ns: u64,
) -> anyhow::Result<(CameraPublisher, TruthPublisher)> {
    let robot = keys::RobotId::new(&args.robot_id)?;
    let config = link::peer_config(args, Role::Spoke)?;
    let session = zenoh::open(config)
        .wait()
        .map_err(|e| anyhow!("opening the Zenoh session: {e}"))?;
    let declare = |key: String, priority| {
        session
            .declare_publisher(key.clone())
            .priority(priority)
            // Never stall the physics for a slow subscriber.
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| anyhow!("declaring the Zenoh publisher {key}: {e}"))
    };
    let camera = declare(keys::camera_depth(&robot), Priority::Background)?;
    let truth = declare(keys::ground_truth(&robot), Priority::Data)?;
    eprintln!(
        "sim: Zenoh peer {}, publishing {} and {} while subscribed",
        session.zid(),
        camera.key_expr(),
        truth.key_expr()
    );
    Ok((
        CameraPublisher {
            publisher: camera,
            _session: session.clone(),
        },
        TruthPublisher {
            publisher: truth,
            _session: session,
            tool: tool.clone(),
            next_ns: 0,
            period_ns,
        },
    ))
}

/// True while at least one subscriber matches; a failed lookup counts as none.
fn matching(publisher: &Publisher<'static>) -> bool {
    publisher
        .matching_status()
        .wait()
        .is_ok_and(|status| status.matching())
}

fn put(publisher: &Publisher<'static>, bytes: Vec<u8>) -> anyhow::Result<()> {
    publisher
        .put(bytes)
        .wait()
        .map_err(|e| anyhow!("publishing on {}: {e}", publisher.key_expr()))
}

/// Full depth frames, [`wire::DepthFrame`].
pub struct CameraPublisher {
    publisher: Publisher<'static>,
    /// The session closes with its last handle; publishers hold only a weak one.
    _session: Session,
}

impl FrameSink for CameraPublisher {
    fn wants_frame(&self) -> bool {
        matching(&self.publisher)
    }

    fn frame(&mut self, frame: &DepthFrame) -> anyhow::Result<()> {
        put(
            &self.publisher,
            wire::encode(&wire::DepthFrame::from(frame)),
        )
    }
}

/// Object poses and true targets, [`GroundTruth`].
pub struct TruthPublisher {
    publisher: Publisher<'static>,
    _session: Session,
    tool: ToolConfig,
    next_ns: u64,
    period_ns: u64,
}

impl Observer for TruthPublisher {
    fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()> {
        if sim.time_ns() < self.next_ns {
            return Ok(());
        }
        self.next_ns += self.period_ns;
        if !matching(&self.publisher) {
            return Ok(());
        }
        // No target set while a stick has no grasp (lying flat, held up).
        let targets = sim.ground_truth(&self.tool).ok();
        let objects = sim
            .world
            .sticks
            .iter()
            .enumerate()
            .map(|(i, s)| ObjectPose {
                name: s.name.clone(),
                pose: Some(wire::Pose::from(&sim.world.stick_pose(i))),
                length: s.length,
                radius: s.radius,
                mass: s.mass,
            })
            .collect();
        let truth = GroundTruth::new(sim.time_ns(), targets.as_ref(), objects);
        put(&self.publisher, wire::encode(&truth)).context("ground truth")
    }
}
