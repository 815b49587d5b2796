//! The evaluation campaign: N randomized debris removals per controller, the
//! same worlds for every controller, and the tables, trial lines and figures
//! that say how often the robot clears the debris and at what cost.

use std::io::{IsTerminal as _, Write as _};
use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::Parser;
use system_tests::eval::trial::{self, Setup};
use system_tests::eval::world::Ranges;
use system_tests::eval::{Campaign, Progress, figures, report, trial_dir};

const EXAMPLES: &str = "\
Examples:
  eval --trials 200 --seed 7 --out out/eval                 # the campaign, every controller
  eval --trials 20 --controllers selftune,fixed-2000        # a quick paired comparison
  eval --seed 7 --only 42 --controllers selftune            # replay trial 42 with its flight log
  eval --ranges heavy.toml                                  # override some ranges of config/eval.toml";

const ALL_CONTROLLERS: &str = "selftune,fixed-100,fixed-500,fixed-2000,no-adjust";

/// Randomized debris removals: self-tuning against fixed-stiffness baselines.
#[derive(Debug, Parser)]
#[command(name = "eval", after_help = EXAMPLES)]
struct Args {
    /// Trials per controller.
    #[arg(long, default_value_t = 200)]
    trials: u64,
    /// Campaign seed: trial k always gets the same world from (seed, k).
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Run only these trials (repeatable), with their flight logs.
    #[arg(long = "only", value_name = "K")]
    only: Vec<u64>,
    /// Comma-separated: selftune, no-adjust, fixed-K (K in N/m).
    #[arg(long, default_value = ALL_CONTROLLERS)]
    controllers: String,
    /// Worker threads [default: the machine's cores].
    #[arg(long)]
    jobs: Option<usize>,
    /// TOML overriding any part of config/eval.toml.
    #[arg(long, value_name = "FILE")]
    ranges: Option<PathBuf>,
    /// Output folder: trials.jsonl, summary.json, figures.
    #[arg(long, default_value = "out/eval")]
    out: PathBuf,
    /// Write every trial's flight log and scenario (always with --only).
    #[arg(long)]
    logs: bool,
}

/// config/eval.toml with `overrides` merged over it, table by table.
fn ranges(config: &std::path::Path, overrides: Option<&PathBuf>) -> Result<Ranges> {
    let base = config.join("eval.toml");
    let Some(path) = overrides else {
        return Ok(Ranges::load(&base)?);
    };
    let read = |p: &std::path::Path| -> Result<toml::Table> {
        std::fs::read_to_string(p)
            .with_context(|| format!("reading {}", p.display()))?
            .parse::<toml::Table>()
            .with_context(|| format!("{}: not TOML", p.display()))
    };
    let mut doc = read(&base)?;
    for (section, value) in read(path)? {
        match (doc.get_mut(&section), value) {
            (Some(toml::Value::Table(into)), toml::Value::Table(from)) => into.extend(from),
            (_, value) => {
                doc.insert(section, value);
            }
        }
    }
    Ok(common::config::parse(&toml::to_string(&doc)?, path)?)
}

fn config_dir() -> PathBuf {
    std::env::var_os("DEBRIS_CONFIG_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(system_tests::config_dir)
}

fn clock(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    format!("{}:{:02}:{:02}", s / 3600, s / 60 % 60, s % 60)
}

fn bar(p: &Progress) -> String {
    const WIDTH: usize = 30;
    let filled = WIDTH * p.done / p.total.max(1);
    format!(
        "[{}{}] {}/{} trials, success {:.1}%, {} elapsed, {} left",
        "=".repeat(filled),
        " ".repeat(WIDTH - filled),
        p.done,
        p.total,
        100.0 * p.successes as f64 / p.done.max(1) as f64,
        clock(p.elapsed_s),
        p.left_s().map_or("-".into(), clock),
    )
}

fn main() -> Result<()> {
    let args = Args::parse();
    let config = config_dir();
    let ranges = ranges(&config, args.ranges.as_ref())?;
    let controllers = trial::controllers(&args.controllers)?;
    let trials: Vec<u64> = if args.only.is_empty() {
        (0..args.trials).collect()
    } else {
        args.only.clone()
    };
    if trials.is_empty() {
        bail!("--trials 0 runs nothing");
    }
    let jobs = args
        .jobs
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let campaign = Campaign {
        setup: Setup::load(&config)?,
        ranges,
        seed: args.seed,
        trials,
        controllers,
        jobs,
        out: args.out.clone(),
        logs: args.logs || !args.only.is_empty(),
    };
    let names: Vec<String> = campaign.controllers.iter().map(|c| c.name()).collect();
    eprintln!(
        "eval: {} trial(s) x {} controller(s) ({}), seed {}, {jobs} job(s) -> {}",
        campaign.trials.len(),
        names.len(),
        names.join(", "),
        args.seed,
        args.out.display()
    );
    let terminal = std::io::stderr().is_terminal();
    let mut last_line = 0;
    let outcome = campaign.run(|p| {
        if terminal {
            eprint!("\r{}", bar(&p));
            let _ = std::io::stderr().flush();
        } else if p.done == p.total || p.done * 20 / p.total.max(1) > last_line {
            last_line = p.done * 20 / p.total.max(1);
            eprintln!("{}", bar(&p));
        }
    })?;
    if terminal {
        eprintln!();
    }
    let report = report::report(&outcome.results, &names);
    println!("\n{}", report::text(&report));
    let robot_s: f64 = outcome.results.iter().map(|r| r.robot_time_s).sum();
    let busy_s: f64 = outcome.results.iter().map(|r| r.wall_s).sum();
    println!(
        "{} runs in {} wall ({jobs} job(s)); {:.0} s of robot time, {:.1}x real time per trial on one core",
        outcome.results.len(),
        clock(outcome.wall_s),
        robot_s,
        robot_s / busy_s.max(1e-9),
    );
    let summary = serde_json::json!({
        "seed": args.seed,
        "trials": campaign.trials,
        "controllers": names,
        "jobs": jobs,
        "wall_s": outcome.wall_s,
        "robot_s": robot_s,
        "real_time_factor_per_core": robot_s / busy_s.max(1e-9),
        "ranges": campaign.ranges,
        "report": report,
    });
    let path = args.out.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    figures::draw_all(&args.out, &outcome.worlds, &outcome.results, &names)?;
    println!(
        "Trial lines, summary and figures are in {}",
        args.out.display()
    );
    if !args.only.is_empty() {
        for k in &args.only {
            for c in &campaign.controllers {
                println!(
                    "  trial {k} {}: {}",
                    c.name(),
                    trial_dir(&args.out, *k, c).join("edge.mcap").display()
                );
            }
        }
    }
    Ok(())
}
