//! `station plot` on synthetic flight logs: figures written with the expected size
//! and content, cut logs still plotted, and clear errors for what is not a log.

use std::collections::BTreeMap;
use std::io::Cursor;
use std::path::{Path, PathBuf};
use std::process::Command;

use common::flight_log as proto;
use mcap::records::MessageHeader;
use mcap::{Compression, WriteOptions};
use station::ui::plot::log::{CYCLE_TOPIC, EVENT_TOPIC};
use station::ui::plot::render::{Quantity, WIDTH, figure_height};
use station::ui::plot::{self, FIG5_FILE, FIG6_FILE};

/// The run: (state, seconds) at 1 kHz.
const RUN: [(&str, f64); 7] = [
    ("Homing", 0.6),
    ("Reach", 0.8),
    ("Grasp", 0.3),
    ("Pick", 1.5),
    ("Hold", 0.7),
    ("PlaceDown", 0.9),
    ("Ungrasp", 0.4),
];
const K_MIN: f64 = 100.0;
const K_PICK_END: f64 = 1900.0;

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("station-plot-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// K_z: ramps up through Pick, holds through Hold, ramps back down in Place Down.
fn k_z(state: &str, progress: f64) -> f64 {
    match state {
        "Pick" => K_MIN + (K_PICK_END - K_MIN) * progress,
        "Hold" | "MoveAway" => K_PICK_END,
        "PlaceDown" => K_PICK_END - (K_PICK_END - K_MIN) * progress,
        _ => K_MIN,
    }
}

fn cycles() -> Vec<proto::Cycle> {
    let mut out = Vec::new();
    for (state, seconds) in RUN {
        let n = (seconds * 1000.0) as u64;
        for j in 0..n {
            let i = out.len() as u64;
            let expects = matches!(state, "Pick" | "PlaceDown");
            let in_field = !matches!(state, "Homing");
            let t = i as f64 * 1e-3;
            out.push(proto::Cycle {
                cycle: i,
                t_ns: 2_000_000_000 + i * 1_000_000,
                q: vec![0.0; 7],
                f_ext: vec![
                    (3.0 * t).sin(),
                    0.5,
                    if expects { -19.6 } else { 0.0 },
                    0.0,
                    0.0,
                    0.0,
                ],
                x_d: vec![0.6, 0.0, 0.4 + 0.01 * t, 0.0, 0.0, 0.0, 1.0],
                x_a: vec![0.6, 0.001, 0.4, 0.0, 0.0, 0.0, 1.0],
                k_diag: vec![
                    K_MIN,
                    K_MIN,
                    k_z(state, j as f64 / n as f64),
                    20.0,
                    20.0,
                    20.0,
                ],
                d_diag: vec![1.0; 6],
                i_m: expects,
                i_f: in_field,
                i_e: expects && in_field,
                state: state.to_string(),
                ..Default::default()
            });
        }
    }
    out
}

/// An MCAP file as the edge writes it: zstd chunks finished every 500 cycles.
fn flight_log(cycles: &[proto::Cycle], with_cycles: bool) -> Vec<u8> {
    let mut writer = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .create(Cursor::new(Vec::new()))
        .unwrap();
    let mut channel = |name: &str, topic: &str| {
        let schema = writer.add_schema(name, "protobuf", &[]).unwrap();
        writer
            .add_channel(schema, topic, "protobuf", &BTreeMap::new())
            .unwrap()
    };
    let cycle_channel = channel("edge.log.Cycle", CYCLE_TOPIC);
    let event_channel = channel("edge.log.Event", EVENT_TOPIC);
    let mut sequence = 0;
    let mut write = |writer: &mut mcap::Writer<_>, channel_id, t_ns, data: Vec<u8>| {
        sequence += 1;
        let header = MessageHeader {
            channel_id,
            sequence,
            log_time: t_ns,
            publish_time: t_ns,
        };
        writer.write_to_known_channel(&header, &data).unwrap();
    };
    for (i, c) in cycles.iter().enumerate() {
        let previous = i.checked_sub(1).map(|p| cycles[p].state.as_str());
        if previous.is_some_and(|p| p != c.state) {
            let event = proto::Event {
                cycle: c.cycle,
                t_ns: c.t_ns,
                kind: common::wire::EventKind::State as i32,
                detail: format!("{} → {}", previous.unwrap_or_default(), c.state),
            };
            write(
                &mut writer,
                event_channel,
                c.t_ns,
                prost::Message::encode_to_vec(&event),
            );
        }
        if with_cycles {
            write(
                &mut writer,
                cycle_channel,
                c.t_ns,
                prost::Message::encode_to_vec(c),
            );
        }
        if i % 500 == 499 {
            writer.flush().unwrap();
        }
    }
    writer.finish().unwrap();
    writer.into_inner().into_inner()
}

/// Width, height and the share of pixels that are not white.
fn png_summary(path: &Path) -> (u32, u32, f64) {
    let file = std::fs::File::open(path).unwrap();
    let mut reader = png::Decoder::new(std::io::BufReader::new(file))
        .read_info()
        .unwrap();
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).unwrap();
    let channels = info.color_type.samples();
    let pixels = &buf[..info.buffer_size()];
    let inked = pixels
        .chunks(channels)
        .filter(|px| px.iter().take(3).any(|&v| v < 250))
        .count();
    (
        info.width,
        info.height,
        inked as f64 / (pixels.len() / channels) as f64,
    )
}

fn station(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_station"))
        .args(args)
        .output()
        .expect("the station binary runs")
}

fn plot_log(name: &str, bytes: &[u8]) -> (PathBuf, Result<plot::PlotReport, plot::PlotError>) {
    let dir = temp_dir(name);
    let log = dir.join("run.mcap");
    std::fs::write(&log, bytes).unwrap();
    let out = dir.join("figures");
    let report = plot::plot(&log, &out);
    (out, report)
}

#[test]
fn a_run_plots_both_figures_at_their_size() {
    let cycles = cycles();
    let (out, report) = plot_log("full", &flight_log(&cycles, true));
    let report = report.unwrap();
    assert!(report.truncated.is_none());
    assert_eq!(report.cycles, cycles.len());
    let states: Vec<&str> = report.phases.iter().map(|p| p.state.as_str()).collect();
    assert_eq!(states, RUN.map(|(s, _)| s));
    let pick = &report.phases[3];
    assert!((pick.start - 1.7).abs() < 1e-9 && (pick.end - 3.2).abs() < 1e-9);

    assert_eq!(report.fig5, out.join(FIG5_FILE));
    assert_eq!(report.fig6.as_deref(), Some(out.join(FIG6_FILE).as_path()));
    let (w, h, ink) = png_summary(&report.fig5);
    assert_eq!((w, h), (WIDTH, figure_height(&Quantity::FIG5)));
    assert!(ink > 0.02, "fig5 is nearly blank: {ink}");
    let (w, h, ink) = png_summary(&out.join(FIG6_FILE));
    assert_eq!((w, h), (WIDTH, figure_height(&Quantity::FIG5[..3])));
    assert!(ink > 0.02, "fig6 is nearly blank: {ink}");
    assert!(plot::describe(&report).contains("Pick 1.70–3.20 s"));
}

#[test]
fn the_pick_window_holds_the_stiffness_ramp() {
    let cycles = cycles();
    let traces = station::ui::plot::series::Traces::from_cycles(&cycles).unwrap();
    let phases = station::ui::plot::series::phases(&cycles);
    let pick = station::ui::plot::series::first_phase(&phases, "Pick").unwrap();
    let window = traces.window(pick.start, pick.end);
    let k_z = &window.k[2];
    assert_eq!(k_z.first(), Some(&K_MIN));
    // The window ends on the first Hold cycle, where K_z has reached its peak.
    assert_eq!(k_z.last(), Some(&K_PICK_END));
    assert!(k_z.windows(2).all(|w| w[1] >= w[0]));
    assert!(window.i_e.iter().take(k_z.len() - 1).all(|&v| v == 1.0));
}

#[test]
fn a_cut_log_plots_up_to_its_last_complete_chunk() {
    let cycles = cycles();
    let bytes = flight_log(&cycles, true);
    let (_, report) = plot_log("cut", &bytes[..bytes.len() / 2]);
    let report = report.unwrap();
    assert!(report.truncated.is_some());
    assert!(
        report.cycles > 500 && report.cycles < cycles.len(),
        "{}",
        report.cycles
    );
    assert!(report.fig5.exists());
    assert!(plot::describe(&report).contains("warning: the log is cut"));
}

#[test]
fn a_log_without_pick_writes_fig5_only() {
    let cycles: Vec<_> = cycles()
        .into_iter()
        .filter(|c| c.state == "Homing")
        .collect();
    let (out, report) = plot_log("nopick", &flight_log(&cycles, true));
    let report = report.unwrap();
    assert!(report.fig6.is_none());
    assert!(report.fig5.exists());
    assert!(!out.join(FIG6_FILE).exists());
    assert!(plot::describe(&report).contains("fig6.png not written"));
}

#[test]
fn the_cli_writes_the_figures() {
    let dir = temp_dir("cli");
    let log = dir.join("run.mcap");
    std::fs::write(&log, flight_log(&cycles(), true)).unwrap();
    let out = dir.join("figs");
    let run = station(&[
        "plot",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stdout).contains("fig6.png"));
    assert!(out.join(FIG5_FILE).exists() && out.join(FIG6_FILE).exists());
}

#[test]
fn the_cli_refuses_what_is_not_a_flight_log() {
    let cycles = cycles();
    let cases: [(&str, Vec<u8>, &str); 3] = [
        ("text", b"not a log at all".to_vec(), "not an MCAP file"),
        (
            "events",
            flight_log(&cycles, false),
            "no /edge/cycle messages; topics in the log: /edge/event",
        ),
        ("empty", flight_log(&[], true), "no complete message"),
    ];
    for (name, bytes, expected) in cases {
        let dir = temp_dir(name);
        let log = dir.join("run.mcap");
        std::fs::write(&log, bytes).unwrap();
        let out = dir.join("figs");
        let run = station(&[
            "plot",
            log.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{name}");
        assert!(stderr.contains(expected), "{name}: {stderr}");
        assert!(!out.join(FIG5_FILE).exists(), "{name}");
    }
    let missing = station(&["plot", "no-such-log.mcap", "--out", "figs"]);
    assert!(!missing.status.success());
    assert!(String::from_utf8_lossy(&missing.stderr).contains("reading no-such-log.mcap"));
}

#[test]
fn help_shows_an_example() {
    let help = station(&["plot", "--help"]);
    assert!(help.status.success());
    assert!(String::from_utf8_lossy(&help.stdout).contains("station plot run.mcap --out figures"));
}
