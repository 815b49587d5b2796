//! Pipeline time per frame (median of many runs):
//! `cargo bench -p station --bench speed -- [--cloud FILE.ply] [--runs N] [--write-ply FILE.ply]`.
//! Without `--cloud` it renders the two-stick simulator frame; `--write-ply` saves
//! that frame so another tool can time itself on the very same input.

// Shared with the tests; this bench uses only the rendering half.
#[allow(dead_code)]
#[path = "../tests/support/mod.rs"]
mod support;

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, bail};
use common::clock::MonotonicClock;
use common::cloud::read_ply;
use common::cloud::write_ply;
use sim::scene::camera::Smoke;
use station::app::perceive::cloud_of;
use station::perception::{PerceptionConfig, Request, Timing, perceive};
use support::*;

fn main() -> anyhow::Result<()> {
    let mut cloud_path: Option<PathBuf> = None;
    let mut write_path: Option<PathBuf> = None;
    let mut runs = 50usize;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--cloud" => cloud_path = args.next().map(PathBuf::from),
            "--write-ply" => write_path = args.next().map(PathBuf::from),
            "--runs" => runs = args.next().context("--runs needs a number")?.parse()?,
            // cargo bench passes --bench to every bench binary.
            "--bench" => {}
            other => bail!("unknown argument {other}"),
        }
    }
    let sticks: Vec<_> = spread(2)
        .into_iter()
        .map(|y| stick(y, 0.02, 1.0, 0.25))
        .collect();
    let rendered = render(&sticks, &[], Smoke::NONE, 1, GRASP_HEIGHT);
    if let Some(path) = &write_path {
        std::fs::write(path, write_ply(&rendered.cloud, true))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    let cloud = match &cloud_path {
        Some(path) => {
            read_ply(&std::fs::read(path).with_context(|| format!("reading {}", path.display()))?)?
        }
        None => rendered.cloud,
    };
    let config = PerceptionConfig::default();
    let request = Request {
        base_from_camera: rendered.base_from_camera,
        hand: hand(),
        grasp_height: GRASP_HEIGHT,
        config: &config,
    };
    let view = cloud_of(&cloud);
    let mut times = Vec::with_capacity(runs);
    let mut stages: Vec<Timing> = Vec::with_capacity(runs);
    let mut targets = 0;
    for _ in 0..runs.max(1) + 3 {
        let t0 = Instant::now();
        let out = perceive(view, &request, &MonotonicClock::new())?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
        stages.push(out.timing_ms);
        targets = out.targets.len();
    }
    // The first runs warm caches and the allocator.
    let mut times = times.split_off(3);
    let stages = stages.split_off(3);
    let median = |mut v: Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let stage = |f: fn(&Timing) -> f64| median(stages.iter().map(f).collect());
    times.sort_by(f64::total_cmp);
    let p90 = times[times.len() * 9 / 10];
    let med = median(times.clone());
    println!(
        "station pipeline: {} points, {targets} targets, median {med:.2} ms, p90 {p90:.2} ms over {} runs",
        view.points.len(),
        times.len()
    );
    println!(
        "  stage medians (ms): transform {:.2}, wall {:.2}, floor {:.2}, cluster {:.2}, fit {:.2}",
        stage(|t| t.transform),
        stage(|t| t.wall),
        stage(|t| t.floor),
        stage(|t| t.cluster),
        stage(|t| t.fit)
    );
    println!("median_ms={med:.4}");
    Ok(())
}
