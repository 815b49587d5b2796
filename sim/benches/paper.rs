//! `cargo bench -p sim --bench paper`: the 60 s paper scenario at `--speed max`
//! against a zero-torque FRI client over UDP loopback, then the cost of rendering
//! the camera frame of that scene.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use sim::config::SimConfig;
use sim::fri::probe::Probe;
use sim::fri::server::{Observer, Server, Speed};
use sim::fri::simulation::Simulation;
use sim::scene::scenario::Scenario;

struct Quiet;

impl Observer for Quiet {
    fn after_cycle(&mut self, sim: &mut Simulation) -> anyhow::Result<()> {
        sim.drain_events().for_each(drop);
        Ok(())
    }
}

fn main() -> anyhow::Result<()> {
    let config = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../config");
    let cfg = SimConfig::load(&config.join("sim.toml"))?;
    let robot = cfg.load_robot()?;
    let scenario = Scenario::load(&config.join("scenarios/paper-2kg.toml"))?;
    let seed = scenario.seed;
    let duration = scenario.duration;
    let mut sim = Simulation::new(&cfg, &robot, scenario, seed, cfg.fri.send_period_ms)?;

    let mut probe = Probe::bind()?;
    let server = Server::bind(&cfg.fri, probe.local_addr()?, Speed::Max)?;
    let stop = Arc::new(AtomicBool::new(false));
    let client =
        std::thread::spawn(
            move || {
                while let Ok(Some(_)) = probe.serve_one(Duration::from_secs(2)) {}
            },
        );
    let started = Instant::now();
    server.run(&mut sim, &stop, &mut Quiet)?;
    let wall = started.elapsed().as_secs_f64();
    drop(server);
    client.join().ok();
    println!(
        "paper-2kg, {duration:.0} s at --speed max, {} ms period, {} substeps: {wall:.2} s wall, {:.1} simulated s per wall s ({} cycles, {} commands)",
        sim.period_ms(),
        sim.substeps(),
        sim.time() / wall,
        sim.counters.cycles,
        sim.counters.commands,
    );

    let frames = 10;
    let started = Instant::now();
    for i in 0..frames {
        std::hint::black_box(sim.render_frame(i));
    }
    let per_frame = started.elapsed().as_secs_f64() / frames as f64;
    println!(
        "camera frame {}x{} of the running scene ({} threads): {:.1} ms",
        cfg.camera.intrinsics.width,
        cfg.camera.intrinsics.height,
        cfg.camera.threads,
        per_frame * 1e3
    );
    Ok(())
}
