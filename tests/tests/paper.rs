//! The paper's two experiments against the simulator at `--speed max`, with the
//! real `sim` and `edge` binaries on loopback: both end done with the paper's
//! figures, their flight logs replay exactly and read in Python, and the
//! self-tuning controller beats fixed-stiffness baselines where the paper says.
//! Run with `--nocapture` to see the table.

use std::process::Command;
use std::sync::Mutex;

use anyhow::{Context, Result, ensure};
use serde_json::Value;
use system_tests::{PaperRun, binary, figure, fixed_stiffness_config, paper_run, workspace};

/// Lower bound of the translational stiffness in config/edge.toml, N/m.
const K_MIN: f64 = 100.0;
/// Fig. 5's K_z at the end of the 2 kg Pick, N/m, and the band around it.
const KZ_PAPER_2KG: f64 = 1900.0;
const KZ_BAND: f64 = 0.15;
/// The scenario's push (15–20 N per axis) must swing |F_ext| by more than this
/// inside Hold, N, for "K did not move" to mean anything.
const HOLD_PUSH_SWING_N: f64 = 10.0;

/// Runs share two cores: one at a time keeps answer timing representative.
static ONE_RUN_AT_A_TIME: Mutex<()> = Mutex::new(());

fn run(name: &str, scenario: &str, config: Option<&str>) -> Result<PaperRun> {
    let _turn = ONE_RUN_AT_A_TIME
        .lock()
        .unwrap_or_else(|poisoned| poisoned.into_inner());
    paper_run(name, scenario, config)
}

fn ensure_done(name: &str, run: &PaperRun) -> Result<()> {
    let outcome = run.summary.get("outcome").and_then(Value::as_str);
    ensure!(
        outcome == Some("done") && run.edge_status.success(),
        "{name}: outcome {outcome:?}, edge exit {}; summary:\n{:#}",
        run.edge_status,
        run.summary
    );
    Ok(())
}

fn need(summary: &Value, key: &str) -> Result<f64> {
    figure(summary, key).with_context(|| format!("the summary has no {key}: {summary:#}"))
}

/// A figure of the run's one task (those the run summary does not sum up).
fn task_figure(summary: &Value, key: &str) -> Option<f64> {
    summary["tasks"].get(0).and_then(|t| figure(t, key))
}

/// `edge replay` of the run's log must reproduce every torque exactly.
/// Fig. 5's shape from the flight log: within a state, K_z rises only on
/// cycles with I_e (the law is gated by it), and it does rise in Pick.
/// Reach and Adjust set their own search stiffness; state entries set K_c.
fn ensure_k_rises_only_with_ie(name: &str, run: &PaperRun) -> Result<()> {
    use common::flight_log as proto;
    use edge::runtime::recorder::Topic;
    use prost::Message as _;
    let bytes = std::fs::read(&run.log).context("reading the flight log")?;
    let log = edge::runtime::recorder::read_messages(&bytes).context("opening the flight log")?;
    let mut last: Option<proto::Cycle> = None;
    let (mut rises, mut rises_without_ie) = (0u64, Vec::new());
    for m in log.messages.iter().filter(|m| m.topic == Topic::Cycle) {
        let c = proto::Cycle::decode(&m.data[..]).context("a cycle decodes")?;
        if let Some(p) = &last
            && p.state == c.state
            && !matches!(c.state.as_str(), "Reach" | "Adjust")
            && c.k_diag[2] > p.k_diag[2]
        {
            if c.i_e {
                rises += 1;
            } else {
                rises_without_ie.push((c.t_ns as f64 * 1e-9, c.state.clone()));
            }
        }
        last = Some(c);
    }
    ensure!(
        rises_without_ie.is_empty(),
        "{name}: K_z rose without I_e at {:?}",
        &rises_without_ie[..rises_without_ie.len().min(5)]
    );
    ensure!(rises > 100, "{name}: K_z rose on only {rises} cycles");
    Ok(())
}

fn ensure_replays_exactly(run: &PaperRun) -> Result<()> {
    let out = Command::new(binary("edge")?)
        .arg("replay")
        .arg(&run.log)
        .arg("--json")
        .output()
        .context("running edge replay")?;
    let report: Value = serde_json::from_slice(&out.stdout).context("edge replay --json output")?;
    ensure!(out.status.success(), "edge replay failed: {report:#}");
    ensure!(
        report["max_torque_difference"].as_f64() == Some(0.0),
        "replay differs: {report:#}"
    );
    ensure!(
        report["cycles"].as_u64().unwrap_or(0) > 1000,
        "short replay: {report:#}"
    );
    Ok(())
}

/// The independent reader: Python's `mcap` package, from `DEBRIS_PYTHON`.
fn ensure_python_reads(run: &PaperRun) -> Result<()> {
    let Some(python) = std::env::var_os("DEBRIS_PYTHON") else {
        ensure!(
            std::env::var_os("CI").is_none(),
            "CI must set DEBRIS_PYTHON to a Python with the mcap package"
        );
        eprintln!("DEBRIS_PYTHON is not set: the Python flight-log reader is not run");
        return Ok(());
    };
    let out = Command::new(python)
        .arg(workspace().join("tests/python/read_flight_log.py"))
        .arg(&run.log)
        .output()
        .context("running the Python reader")?;
    ensure!(
        out.status.success(),
        "the Python reader failed:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    Ok(())
}

#[test]
fn both_paper_scenarios_complete_with_the_papers_figures() -> Result<()> {
    let heavy = run("paper-2kg", "paper-2kg.toml", None)?;
    ensure_done("2 kg", &heavy)?;
    let light = run("paper-0.7kg", "paper-0.7kg.toml", None)?;
    ensure_done("0.7 kg", &light)?;

    let mut table =
        String::from("scenario  kz_max_pick  k_change_hold  kz_end_place  peak_force_place\n");
    for (name, r) in [("2 kg", &heavy), ("0.7 kg", &light)] {
        let s = &r.summary;
        table += &format!(
            "{name:8}  {:9.0} N/m  {:9.3} N/m  {:8.1} N/m  {:12.1} N\n",
            need(s, "kz_max_pick")?,
            need(s, "k_change_hold")?,
            need(s, "kz_end_place")?,
            need(s, "peak_force_place")?,
        );
    }
    eprintln!("{table}(paper: kz_max_pick about 1900 N/m for 2 kg, 1330 N/m for 0.7 kg)");

    let (kz_heavy, kz_light) = (
        need(&heavy.summary, "kz_max_pick")?,
        need(&light.summary, "kz_max_pick")?,
    );
    // Fig. 5: about 1900 N/m with 2 kg. The law gives K ∝ weight^(4/7) once
    // loaded, so 0.7 kg lands near 1900 · 0.35^(4/7) ≈ 1040 N/m, not the
    // paper's 1330: both are reported, the band holds the 2 kg figure.
    ensure!(
        (KZ_PAPER_2KG * (1.0 - KZ_BAND)..=KZ_PAPER_2KG * (1.0 + KZ_BAND)).contains(&kz_heavy),
        "2 kg: K_z {kz_heavy:.0} N/m in Pick, the paper's {KZ_PAPER_2KG} ± {:.0} %",
        KZ_BAND * 100.0
    );
    ensure!(
        kz_heavy > kz_light && kz_light > 2.0 * K_MIN,
        "the heavier stick must stiffen Pick more: {kz_heavy} vs {kz_light} N/m \
         (paper: 1900 vs 1330)"
    );
    for (name, r) in [("2 kg", &heavy), ("0.7 kg", &light)] {
        let s = &r.summary;
        let hold = need(s, "k_change_hold")?;
        let task = &s["tasks"][0];
        let swing = task["force_swing_hold"].as_f64().unwrap_or(0.0);
        ensure!(
            swing > HOLD_PUSH_SWING_N,
            "{name}: |F_ext| swung by {swing:.1} N in Hold: the push did not land there"
        );
        ensure!(
            hold < 1e-6,
            "{name}: K changed by {hold} N/m in Hold while pushed ({swing:.1} N of swing)"
        );
        let end = need(s, "kz_end_place")?;
        ensure!(
            (end - K_MIN).abs() < 1.0,
            "{name}: K_z {end} N/m at the end of Place Down, not its lower bound"
        );
        ensure!(
            s["allocations_in_step"].as_u64() == Some(0),
            "{name}: the step allocated: {s:#}"
        );
        ensure!(
            s["counters"]["dropped_records"].as_u64() == Some(0),
            "{name}: the recorder dropped records: {s:#}"
        );
    }
    for (name, r) in [("2 kg", &heavy), ("0.7 kg", &light)] {
        ensure_k_rises_only_with_ie(name, r)?;
    }
    ensure_replays_exactly(&heavy)?;
    ensure_python_reads(&heavy)?;
    for r in [heavy, light] {
        let _ = std::fs::remove_dir_all(&r.dir);
    }
    Ok(())
}

#[test]
fn self_tuning_beats_fixed_stiffness_baselines() -> Result<()> {
    let tuned = run("tuned-2kg", "paper-2kg.toml", None)?;
    ensure_done("self-tuning", &tuned)?;
    let soft = run(
        "soft-2kg",
        "paper-2kg.toml",
        Some(&fixed_stiffness_config(100.0)?),
    )?;
    let stiff = run(
        "stiff-2kg",
        "paper-2kg.toml",
        Some(&fixed_stiffness_config(2000.0)?),
    )?;

    let mut table = String::from(
        "2 kg stick          outcome     tracking_error_pick_max  peak_force_place  contact_force_place\n",
    );
    for (name, r) in [
        ("self-tuning", &tuned),
        ("fixed K = 100", &soft),
        ("fixed K = 2000", &stiff),
    ] {
        let s = &r.summary;
        let show = |key| figure(s, key).map_or("-".to_string(), |v| format!("{v:.4}"));
        table += &format!(
            "{name:18}  {:10}  {:>21} m  {:>14} N  {:>17} N\n",
            s["outcome"].as_str().unwrap_or("?"),
            show("tracking_error_pick_max"),
            show("peak_force_place"),
            task_figure(s, "contact_force_place").map_or("-".to_string(), |v| format!("{v:.4}")),
        );
    }
    eprintln!("{table}");

    let tuned_error = need(&tuned.summary, "tracking_error_pick_max")?;
    let soft_error = need(&soft.summary, "tracking_error_pick_max")?;
    ensure!(
        tuned_error < soft_error,
        "tracking error in Pick {tuned_error} m is not below the soft baseline's {soft_error} m"
    );
    // What the ground pressed on the hand, over the hanging weight: the peak
    // |F_ext| in Place Down is mostly that weight, the same for every stiffness.
    let contact = |r: &PaperRun| {
        task_figure(&r.summary, "contact_force_place")
            .with_context(|| format!("no contact_force_place in {:#}", r.summary))
    };
    let (tuned_force, stiff_force) = (contact(&tuned)?, contact(&stiff)?);
    ensure!(
        tuned_force < stiff_force,
        "ground contact force in Place Down {tuned_force} N is not below the stiff baseline's {stiff_force} N"
    );
    for r in [tuned, soft, stiff] {
        let _ = std::fs::remove_dir_all(&r.dir);
    }
    Ok(())
}
