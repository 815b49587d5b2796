//! The evaluation campaign: hundreds of randomized debris removals, each
//! controller on the same worlds, in-process lockstep (see [`trial`]), spread
//! over worker threads; then the tables, the trial lines and the figures.

pub mod figures;
pub mod net;
pub mod report;
pub mod trial;
pub mod world;

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::time::Instant;

use anyhow::{Context, Result};
use serde::Serialize;

use trial::{Controller, Setup, TrialResult};
use world::{Ranges, World};

/// What a campaign runs.
pub struct Campaign {
    pub setup: Setup,
    pub ranges: Ranges,
    pub seed: u64,
    pub trials: Vec<u64>,
    pub controllers: Vec<Controller>,
    pub jobs: usize,
    pub out: PathBuf,
    /// Write each trial's flight log and scenario.
    pub logs: bool,
}

/// How far a campaign has got.
#[derive(Debug, Clone, Copy)]
pub struct Progress {
    pub done: usize,
    pub total: usize,
    pub successes: usize,
    pub elapsed_s: f64,
}

impl Progress {
    /// Wall time left at the rate so far, s.
    pub fn left_s(&self) -> Option<f64> {
        (self.done > 0).then(|| self.elapsed_s / self.done as f64 * (self.total - self.done) as f64)
    }
}

/// One line of `trials.jsonl`.
#[derive(Serialize)]
struct Line<'a> {
    #[serde(flatten)]
    result: &'a TrialResult,
    world: &'a World,
}

/// What a finished campaign hands back.
pub struct Outcome {
    pub worlds: Vec<World>,
    pub results: Vec<TrialResult>,
    pub wall_s: f64,
}

/// Where trial `k`'s logs for `controller` go.
pub fn trial_dir(out: &Path, trial: u64, controller: &Controller) -> PathBuf {
    out.join(format!("trial-{trial}")).join(controller.name())
}

impl Campaign {
    /// Runs every (trial, controller) pair; `progress` sees each one finish.
    /// Trial lines are appended to `trials.jsonl` as they finish and rewritten in
    /// order at the end.
    pub fn run(&self, mut progress: impl FnMut(Progress)) -> Result<Outcome> {
        std::fs::create_dir_all(&self.out)
            .with_context(|| format!("creating {}", self.out.display()))?;
        let worlds = self.worlds();
        let work: Vec<(usize, Controller)> = (0..worlds.len())
            .flat_map(|w| self.controllers.iter().map(move |c| (w, *c)))
            .collect();
        let lines_path = self.out.join("trials.jsonl");
        let mut lines = std::io::BufWriter::new(
            std::fs::File::create(&lines_path)
                .with_context(|| format!("creating {}", lines_path.display()))?,
        );
        let started = Instant::now();
        let next = AtomicUsize::new(0);
        let (tx, rx) = mpsc::channel();
        let mut results = Vec::with_capacity(work.len());
        std::thread::scope(|scope| -> Result<()> {
            for _ in 0..self.jobs.max(1).min(work.len().max(1)) {
                let tx = tx.clone();
                let (work, worlds, next) = (&work, &worlds, &next);
                scope.spawn(move || {
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&(w, controller)) = work.get(i) else {
                            return;
                        };
                        let world = &worlds[w];
                        let result = self.one(world, controller);
                        if tx.send((w, result)).is_err() {
                            return;
                        }
                    }
                });
            }
            drop(tx);
            let mut successes = 0;
            for (w, result) in rx {
                let result = result?;
                successes += usize::from(result.success);
                let line = serde_json::to_string(&Line {
                    result: &result,
                    world: &worlds[w],
                })?;
                writeln!(lines, "{line}")?;
                results.push(result);
                progress(Progress {
                    done: results.len(),
                    total: work.len(),
                    successes,
                    elapsed_s: started.elapsed().as_secs_f64(),
                });
            }
            Ok(())
        })?;
        drop(lines);
        let order = |c: &Controller| self.controllers.iter().position(|x| x == c);
        results.sort_by_key(|r| {
            (
                r.trial,
                Controller::parse(&r.controller)
                    .ok()
                    .and_then(|c| order(&c)),
            )
        });
        let mut sorted = String::new();
        for r in &results {
            let world = worlds
                .iter()
                .find(|w| w.trial == r.trial)
                .expect("every result comes from a world");
            sorted.push_str(&serde_json::to_string(&Line { result: r, world })?);
            sorted.push('\n');
        }
        std::fs::write(&lines_path, sorted)
            .with_context(|| format!("writing {}", lines_path.display()))?;
        Ok(Outcome {
            worlds,
            results,
            wall_s: started.elapsed().as_secs_f64(),
        })
    }

    /// Every trial's world, drawn on the campaign's jobs: the stand check
    /// settles each draw in the simulator.
    fn worlds(&self) -> Vec<World> {
        let stands = |s: &sim::scene::scenario::Scenario| trial::sticks_stand(&self.setup, s);
        let next = AtomicUsize::new(0);
        let mut worlds: Vec<World> = std::thread::scope(|scope| {
            let workers: Vec<_> = (0..self.jobs.max(1))
                .map(|_| {
                    scope.spawn(|| {
                        let mut mine = Vec::new();
                        while let Some(&k) = self.trials.get(next.fetch_add(1, Ordering::Relaxed)) {
                            mine.push(world::world(&self.ranges, self.seed, k, &stands));
                        }
                        mine
                    })
                })
                .collect();
            workers
                .into_iter()
                .flat_map(|w| w.join().expect("a world draw does not panic"))
                .collect()
        });
        worlds.sort_by_key(|w| self.trials.iter().position(|&k| k == w.trial));
        worlds
    }

    fn one(&self, world: &World, controller: Controller) -> Result<TrialResult> {
        let dir = self
            .logs
            .then(|| trial_dir(&self.out, world.trial, &controller));
        if let Some(dir) = &dir {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
            let scenario = world
                .scenario
                .to_toml()
                .context("writing the trial's scenario")?;
            std::fs::write(dir.join("scenario.toml"), scenario)?;
        }
        trial::run(&self.setup, world, controller, dir.as_deref())
            .with_context(|| format!("trial {} with {}", world.trial, controller.name()))
    }
}
