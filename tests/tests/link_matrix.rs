//! The link-loss matrix. Its fast subset runs with the tests: a silent 2 s
//! blackhole in Reach on `lan` and in Pick on `lte`, the sockets left open so
//! nothing but the heartbeats can tell. Each end calls the link LOST, telemetry
//! comes back after the blackhole, the station loses no event, and the task
//! ends done. Run with `--nocapture` for the rows.
//!
//! The whole matrix is `the_link_loss_matrix`, ignored by default (about half an
//! hour per profile plus its quiet run); it prints a Markdown table:
//!
//! ```sh
//! LINK_MATRIX_PROFILES=lan,lte LINK_MATRIX_CARRIERS=tcp,quic LINK_MATRIX_QUIET_S=600 \
//!   LINK_MATRIX_ONLY="in Reach" \
//!   cargo test --workspace --locked -- --ignored the_link_loss_matrix --nocapture
//! ```
//!
//! `LINK_MATRIX_CARRIERS` (`tcp` by default) carries the station's session over
//! Zenoh's TCP or QUIC link (QUIC rows make a throwaway certificate with openssl).
//!
//! It is a test rather than a cargo bench so it builds with the test suite's
//! profile and features, which the binaries it starts are built with too.

use anyhow::{Context, Result, ensure};
use system_tests::matrix::{self, Carrier, Disturbance, Row, RowResult};
use system_tests::scratch;

/// The edge's and the station's `lost_after_s` (0.35 s) and the round trip, with
/// a loaded machine's scheduling on top (the goal, 0.5 s, is the matrix's to
/// show on a quiet machine).
const DETECTED_WITHIN_S: f64 = 1.0;

fn blackhole(profile: &str, phase: &str, tag: &str) -> Result<()> {
    let row = Row {
        profile: profile.to_owned(),
        carrier: Carrier::Tcp,
        disturbance: Disturbance::Blackhole {
            phase: phase.to_owned(),
            secs: 2.0,
        },
    };
    let result = matrix::run(&row, &scratch(&format!("link-matrix-{tag}"))?, tag)?;
    eprintln!("{}", matrix::table(std::slice::from_ref(&result)));
    let edge = result.edge_lost_s.unwrap_or(f64::INFINITY);
    ensure!(
        edge <= DETECTED_WITHIN_S,
        "the edge took {edge} s: {result:?}"
    );
    ensure!(result.outcome == "done", "{result:?}");
    ensure!(result.events_lost == Some(0), "{result:?}");
    ensure!(
        result.resumed_s.is_none_or(|s| s < 5.0),
        "telemetry back {:?} s after the blackhole",
        result.resumed_s
    );
    Ok(())
}

#[test]
fn a_silent_blackhole_in_reach_on_lan_is_detected_and_the_task_completes() -> Result<()> {
    blackhole("lan", "Reach", "lan-reach")
}

#[test]
fn a_silent_blackhole_in_pick_on_lte_is_detected_and_the_task_completes() -> Result<()> {
    blackhole("lte", "Pick", "lte-pick")
}

#[test]
#[ignore = "the whole matrix takes hours: run it on purpose (see the module documentation)"]
fn the_link_loss_matrix() -> Result<()> {
    let var =
        |name: &str, default: &str| std::env::var(name).unwrap_or_else(|_| default.to_owned());
    let profiles = var("LINK_MATRIX_PROFILES", "lan,lte,satcom,wifi-flaky");
    let quiet_s: f64 = var("LINK_MATRIX_QUIET_S", "600").parse()?;
    let only = var("LINK_MATRIX_ONLY", "");
    let carriers = var("LINK_MATRIX_CARRIERS", "tcp")
        .split(',')
        .map(|c| {
            Carrier::from_name(c.trim()).with_context(|| format!("no carrier {c:?}: tcp, quic"))
        })
        .collect::<Result<Vec<_>>>()?;
    let names: Vec<&str> = profiles.split(',').map(str::trim).collect();
    let rows: Vec<Row> = matrix::rows(&names, &carriers, quiet_s)
        .into_iter()
        .filter(|r| only.is_empty() || only.split(',').any(|o| r.name().contains(o.trim())))
        .collect();
    let out = scratch("link-matrix")?;
    eprintln!(
        "link matrix: {} rows, logs under {}",
        rows.len(),
        out.display()
    );
    let mut results = Vec::new();
    for (i, row) in rows.iter().enumerate() {
        eprintln!("[{}/{}] {}", i + 1, rows.len(), row.name());
        let result = matrix::run(row, &out.join(format!("row-{i:03}")), &i.to_string())
            .unwrap_or_else(|e| RowResult {
                row: row.name(),
                outcome: format!("harness error: {e}"),
                ..RowResult::default()
            });
        eprint!("{}", matrix::table(std::slice::from_ref(&result)));
        results.push(result);
    }
    println!("{}", matrix::table(&results));
    Ok(())
}
