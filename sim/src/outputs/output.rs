//! What a run leaves behind and shows: the JSON-lines run log, the final state,
//! camera frames handed to a sink, and the once-a-second status line.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;
use std::time::Instant;

use anyhow::Context;
use common::cloud::{Cloud, DepthFrame, write_ply};
use serde_json::{Value, json};

use crate::fri::server::{Observer, Stop};
use crate::fri::simulation::{FrameRequest, SimEvent, Simulation};
use crate::scene::camera::CameraConfig;

/// Where rendered depth frames go: files, Zenoh.
pub trait FrameSink: Send {
    /// Whether the frame of this camera instant should be rendered at all.
    fn wants_frame(&self) -> bool {
        true
    }
    fn frame(&mut self, frame: &DepthFrame) -> anyhow::Result<()>;
}

/// Several sinks; a frame is rendered when one of them wants it.
pub struct FrameSinks(pub Vec<Box<dyn FrameSink>>);

impl FrameSink for FrameSinks {
    fn wants_frame(&self) -> bool {
        self.0.iter().any(|s| s.wants_frame())
    }

    fn frame(&mut self, frame: &DepthFrame) -> anyhow::Result<()> {
        for sink in &mut self.0 {
            if sink.wants_frame() {
                sink.frame(frame)?;
            }
        }
        Ok(())
    }
}

/// Takes the world's state whenever robot time passes the next camera instant
/// and renders it on a thread of its own, as a camera is a device of its own: a
/// 20 ms frame rendered in the cycle loop would stall the FRI server past the
/// client's deadline. In real time a frame that finds the renderer busy is
/// skipped (and counted); at `--speed max` the loop waits, so every instant is
/// rendered and a run stays reproducible.
pub struct CameraDriver {
    requests: Option<SyncSender<FrameRequest>>,
    renderer: Option<JoinHandle<anyhow::Result<()>>>,
    rendered: Arc<AtomicU64>,
    skipped: u64,
    wait_for_renderer: bool,
    next_ns: u64,
    period_ns: u64,
    /// Camera instants so far, rendered or not: the frame's noise seed, so a
    /// frame does not depend on whether earlier ones were watched.
    instant: u64,
}

impl CameraDriver {
    pub fn new(
        period_ns: u64,
        camera: CameraConfig,
        mut sink: Box<dyn FrameSink>,
        wait_for_renderer: bool,
    ) -> anyhow::Result<Self> {
        let (requests, inbox) = sync_channel::<FrameRequest>(1);
        let rendered = Arc::new(AtomicU64::new(0));
        let count = Arc::clone(&rendered);
        let renderer = std::thread::Builder::new()
            .name("sim-camera".into())
            .spawn(move || {
                // In real time ray casting yields to the FRI loop (refused, it only
                // competes). In lockstep the loop waits for each frame, so a
                // low-priority renderer would only stall it behind everything else.
                if !wait_for_renderer {
                    let _ = common::priority::background();
                }
                for request in inbox {
                    if sink.wants_frame() {
                        sink.frame(&request.render(&camera))?;
                        count.fetch_add(1, Ordering::Relaxed);
                    }
                }
                Ok(())
            })
            .context("starting the camera thread")?;
        Ok(CameraDriver {
            requests: Some(requests),
            renderer: Some(renderer),
            rendered,
            skipped: 0,
            wait_for_renderer,
            next_ns: 0,
            period_ns,
            instant: 0,
        })
    }

    /// Frames rendered and handed to the sinks.
    pub fn frames(&self) -> u64 {
        self.rendered.load(Ordering::Relaxed)
    }

    /// Camera instants that found the renderer busy (real time only).
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    fn after_cycle(&mut self, sim: &Simulation) -> anyhow::Result<()> {
        if sim.time_ns() < self.next_ns {
            return Ok(());
        }
        let Some(requests) = &self.requests else {
            return Ok(());
        };
        let request = sim.frame_request(self.instant);
        let sent = if self.wait_for_renderer {
            requests.send(request).map_err(|_| ())
        } else {
            match requests.try_send(request) {
                Err(TrySendError::Full(_)) => {
                    self.skipped += 1;
                    Ok(())
                }
                other => other.map_err(|_| ()),
            }
        };
        if sent.is_err() {
            return Err(self.stop_renderer());
        }
        self.instant += 1;
        self.next_ns += self.period_ns;
        Ok(())
    }

    /// Lets the renderer finish what it holds; its error, if it had one.
    pub fn finish(&mut self) -> anyhow::Result<()> {
        self.requests = None;
        match self.renderer.take().map(JoinHandle::join) {
            None | Some(Ok(Ok(()))) => Ok(()),
            Some(Ok(Err(e))) => Err(e.context("camera frame sink")),
            Some(Err(_)) => Err(anyhow::anyhow!("the camera thread panicked")),
        }
    }

    fn stop_renderer(&mut self) -> anyhow::Error {
        match self.finish() {
            Err(e) => e,
            Ok(()) => anyhow::anyhow!("the camera thread ended"),
        }
    }
}

/// Writes a line per frame to the run log's folder and the first frame as a
/// 16-bit PGM of millimetres (0 where there was no return).
pub struct FrameFiles {
    dir: PathBuf,
    lines: BufWriter<File>,
    written_image: bool,
}

impl FrameFiles {
    pub fn create(dir: &Path) -> anyhow::Result<Self> {
        let path = dir.join("frames.jsonl");
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        Ok(FrameFiles {
            dir: dir.to_owned(),
            lines: BufWriter::new(file),
            written_image: false,
        })
    }
}

impl FrameSink for FrameFiles {
    fn frame(&mut self, frame: &DepthFrame) -> anyhow::Result<()> {
        let valid = frame.depth_m.iter().filter(|d| d.is_finite()).count();
        let line = json!({
            "stamp_ns": frame.stamp_ns,
            "width": frame.intrinsics.width,
            "height": frame.intrinsics.height,
            "valid_fraction": valid as f64 / frame.depth_m.len().max(1) as f64,
        });
        writeln!(self.lines, "{line}")?;
        if !self.written_image {
            self.written_image = true;
            // The first frame three ways: an image to look at, the organised cloud
            // perception reads, and the camera pose and stamp that go with it.
            let pgm = self.dir.join("depth-first.pgm");
            std::fs::write(&pgm, pgm_millimetres(frame))
                .with_context(|| format!("writing {}", pgm.display()))?;
            let ply = self.dir.join("depth-first.ply");
            std::fs::write(&ply, write_ply(&Cloud::Organized(frame.to_cloud()), true))
                .with_context(|| format!("writing {}", ply.display()))?;
            let meta = self.dir.join("depth-first.json");
            let pose = &frame.base_from_camera;
            let camera = json!({
                "stamp_ns": frame.stamp_ns,
                "intrinsics": frame.intrinsics,
                "base_from_camera": [
                    pose.position[0], pose.position[1], pose.position[2],
                    pose.orientation[0], pose.orientation[1], pose.orientation[2], pose.orientation[3],
                ],
            });
            std::fs::write(&meta, format!("{camera:#}\n"))
                .with_context(|| format!("writing {}", meta.display()))?;
        }
        Ok(())
    }
}

fn pgm_millimetres(frame: &DepthFrame) -> Vec<u8> {
    let k = &frame.intrinsics;
    let mut out = format!("P5\n{} {}\n65535\n", k.width, k.height).into_bytes();
    for d in &frame.depth_m {
        let mm = if d.is_finite() {
            (d * 1000.0).round().clamp(0.0, 65535.0) as u16
        } else {
            0
        };
        out.extend_from_slice(&mm.to_be_bytes());
    }
    out
}

/// `run.jsonl`: object poses at the configured rate, and every event.
pub struct RunLog {
    out: BufWriter<File>,
    next_ns: u64,
    period_ns: u64,
}

impl RunLog {
    pub fn create(dir: &Path, rate_hz: f64, sim: &Simulation) -> anyhow::Result<Self> {
        let path = dir.join("run.jsonl");
        let file = File::create(&path).with_context(|| format!("creating {}", path.display()))?;
        let mut log = RunLog {
            out: BufWriter::new(file),
            next_ns: 0,
            period_ns: (1e9 / rate_hz) as u64,
        };
        let start = json!({
            "t": 0.0,
            "kind": "start",
            "scenario": sim.scenario().name,
            "seed": sim.seed(),
            "send_period_ms": sim.period_ms(),
            "substeps": sim.substeps(),
        });
        writeln!(log.out, "{start}")?;
        log.objects(sim)?;
        Ok(log)
    }

    fn objects(&mut self, sim: &Simulation) -> anyhow::Result<()> {
        let tcp = sim.world.tcp_pose();
        let line = json!({
            "t": sim.time(),
            "kind": "state",
            "session": format!("{:?}", sim.session().state()),
            "quality": format!("{:?}", sim.session().quality()),
            "q": sim.world.arm.q.as_slice(),
            "tcp": tcp.translation.vector.as_slice(),
            "hand_closure": sim.world.hand.closure(),
            "push": sim.push_wrench(),
            "objects": objects_json(sim),
        });
        writeln!(self.out, "{line}")?;
        Ok(())
    }

    /// Writes the events since the last call and, when due, the objects' poses.
    pub fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()> {
        let events: Vec<(f64, SimEvent)> = sim.drain_events().collect();
        for (t, e) in events {
            writeln!(self.out, "{}", event_json(t, &e))?;
        }
        if sim.time_ns() >= self.next_ns {
            self.objects(sim)?;
            self.next_ns += self.period_ns;
        }
        Ok(())
    }

    pub fn flush(&mut self) -> anyhow::Result<()> {
        self.out.flush()?;
        Ok(())
    }
}

pub fn objects_json(sim: &Simulation) -> Value {
    let held = sim.world.grasped();
    let objects: Vec<Value> = sim
        .world
        .sticks
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let pose = sim.world.stick_pose(i);
            let q = pose.rotation.coords;
            let (a, b) = s.axis_points();
            json!({
                "name": s.name,
                "position": pose.translation.vector.as_slice(),
                "quaternion_xyzw": [q.x, q.y, q.z, q.w],
                "axis_low": a.coords.as_slice(),
                "axis_high": b.coords.as_slice(),
                "mass": s.mass,
                "grasped": held == Some(i),
                "speed": if held == Some(i) { 0.0 } else { s.velocity.norm() },
            })
        })
        .collect();
    Value::Array(objects)
}

fn event_json(t: f64, e: &SimEvent) -> Value {
    match e {
        SimEvent::Session(tr) => json!({
            "t": t, "kind": "session",
            "from": format!("{:?}", tr.from), "to": format!("{:?}", tr.to),
            "quality": format!("{:?}", tr.quality),
        }),
        SimEvent::Grasped { object } => {
            json!({"t": t, "kind": "hand", "event": "grasped", "object": object})
        }
        SimEvent::ClosedEmpty => json!({"t": t, "kind": "hand", "event": "closed_empty"}),
        SimEvent::Released { object } => {
            json!({"t": t, "kind": "hand", "event": "released", "object": object})
        }
        SimEvent::MassChanged { object, mass } => {
            json!({"t": t, "kind": "mass_change", "object": object, "mass": mass})
        }
        SimEvent::PushStarted => json!({"t": t, "kind": "push", "event": "started"}),
        SimEvent::PushEnded => json!({"t": t, "kind": "push", "event": "ended"}),
    }
}

/// The run's end state, `final.json`.
pub fn final_json(sim: &Simulation, stop: Stop, wall_seconds: f64, frames: u64) -> Value {
    let s = sim.session();
    json!({
        "scenario": sim.scenario().name,
        "seed": sim.seed(),
        "stop": match stop { Stop::Finished => "finished", Stop::Interrupted => "interrupted" },
        "end_time": sim.time(),
        "wall_seconds": wall_seconds,
        "session": {
            "state": format!("{:?}", s.state()),
            "quality": format!("{:?}", s.quality()),
            "answered": s.answered,
            "late": s.late_total,
            "missed": s.missed_total,
        },
        "counters": sim.counters,
        "camera_frames": frames,
        "max_penetration_m": sim.world.max_depth,
        "q": sim.world.arm.q.as_slice(),
        "objects": objects_json(sim),
    })
}

/// One status line per wall second on a terminal.
pub struct Status {
    last: Instant,
    last_time: f64,
}

impl Status {
    pub fn new() -> Self {
        Status {
            last: Instant::now(),
            last_time: 0.0,
        }
    }

    fn after_cycle(&mut self, sim: &Simulation) {
        let elapsed = self.last.elapsed().as_secs_f64();
        if elapsed < 1.0 {
            return;
        }
        let speed = (sim.time() - self.last_time) / elapsed;
        let held = sim
            .world
            .grasped()
            .map_or("-", |i| sim.world.sticks[i].name.as_str());
        eprintln!(
            "t {:6.1}/{:.0} s  x{speed:5.2}  {:?} {:?}  cmds {} bad {}  hand {:.2} holding {held}",
            sim.time(),
            sim.scenario().duration,
            sim.session().state(),
            sim.session().quality(),
            sim.counters.commands,
            sim.counters.bad_datagrams,
            sim.world.hand.closure(),
        );
        self.last = Instant::now();
        self.last_time = sim.time();
    }
}

impl Default for Status {
    fn default() -> Self {
        Self::new()
    }
}

/// Everything that watches a run; each part optional.
#[derive(Default)]
pub struct Outputs {
    pub log: Option<RunLog>,
    pub camera: Option<CameraDriver>,
    /// Ground truth for whoever scores the run.
    pub truth: Option<Box<dyn Observer + Send>>,
    pub status: Option<Status>,
    /// Robot time for the link relay's threads.
    pub clock: Option<crate::outputs::relay::RobotClock>,
}

impl Outputs {
    pub fn finish(&mut self) -> anyhow::Result<()> {
        if let Some(camera) = &mut self.camera {
            camera.finish()?;
        }
        if let Some(log) = &mut self.log {
            log.flush()?;
        }
        Ok(())
    }
}

impl Observer for Outputs {
    fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()> {
        match &mut self.log {
            Some(log) => log.after_cycle(sim)?,
            // Nobody reads the events: do not let them pile up.
            None => sim.drain_events().for_each(drop),
        }
        if let Some(camera) = &mut self.camera {
            camera.after_cycle(sim)?;
        }
        if let Some(truth) = &mut self.truth {
            truth.after_cycle(sim)?;
        }
        if let Some(status) = &mut self.status {
            status.after_cycle(sim);
        }
        if let Some(clock) = &self.clock {
            clock.set(sim.time_ns());
        }
        Ok(())
    }
}
