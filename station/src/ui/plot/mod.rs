//! `station plot`: the figures of the paper's experiments from an edge flight log.
//! Fig. 5 stacks external force, Cartesian displacement, stiffness and the
//! interaction values I_m, I_f, I_e over the whole run with the FSM's state changes
//! as dashed lines; Fig. 6 repeats the first three panels during the first Pick.

pub mod log;
pub mod render;
pub mod series;

use std::path::{Path, PathBuf};

use render::{Annotations, DrawError, Quantity};
use series::{PICK, Phase, SeriesError, Traces};

pub const FIG5_FILE: &str = "fig5.png";
pub const FIG6_FILE: &str = "fig6.png";

#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    #[error("reading {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("{path}: {source}")]
    Log { path: String, source: log::LogError },
    #[error("{path}: {source}")]
    Series { path: String, source: SeriesError },
    #[error("creating {path}: {source}")]
    OutDir {
        path: String,
        source: std::io::Error,
    },
    #[error("drawing {path}: {source}")]
    Draw { path: String, source: DrawError },
}

/// What was plotted.
#[derive(Debug)]
pub struct PlotReport {
    pub fig5: PathBuf,
    /// Absent when the FSM never reached Pick.
    pub fig6: Option<PathBuf>,
    pub cycles: usize,
    /// Seconds from the first to the last cycle.
    pub duration: f64,
    pub phases: Vec<Phase>,
    /// Why the log ended early, when it was cut (a killed recorder).
    pub truncated: Option<String>,
}

/// Reads the flight log at `log_path` and writes the figures into `out_dir`.
pub fn plot(log_path: &Path, out_dir: &Path) -> Result<PlotReport, PlotError> {
    let name = log_path.display().to_string();
    let bytes = std::fs::read(log_path).map_err(|source| PlotError::Read {
        path: name.clone(),
        source,
    })?;
    let flight = log::read(&bytes).map_err(|source| PlotError::Log {
        path: name.clone(),
        source,
    })?;
    let traces = Traces::from_cycles(&flight.cycles).map_err(|source| PlotError::Series {
        path: name.clone(),
        source,
    })?;
    let phases = series::phases(&flight.cycles);
    let markers = series::markers(&flight.events, &flight.cycles);
    std::fs::create_dir_all(out_dir).map_err(|source| PlotError::OutDir {
        path: out_dir.display().to_string(),
        source,
    })?;
    let notes = Annotations {
        phases: &phases,
        markers: &markers,
    };
    let draw = |file: &str, title: &str, panels: &[Quantity], traces: &Traces| {
        let path = out_dir.join(file);
        render::figure(&path, title, panels, traces, &notes).map_err(|source| PlotError::Draw {
            path: path.display().to_string(),
            source,
        })?;
        Ok::<_, PlotError>(path)
    };
    let fig5 = draw(
        FIG5_FILE,
        "Fig. 5: debris removal, whole run",
        &Quantity::FIG5,
        &traces,
    )?;
    let fig6 = match series::first_phase(&phases, PICK) {
        Some(pick) => {
            let title = format!(
                "Fig. 6: state Pick, {:.2} s to {:.2} s",
                pick.start, pick.end
            );
            let window = traces.window(pick.start, pick.end);
            Some(draw(FIG6_FILE, &title, &Quantity::FIG5[..3], &window)?)
        }
        None => None,
    };
    Ok(PlotReport {
        fig5,
        fig6,
        cycles: traces.len(),
        duration: traces.t.last().copied().unwrap_or_default(),
        phases,
        truncated: flight.truncated.map(|e| e.to_string()),
    })
}

/// A few lines for the operator about what was plotted.
pub fn describe(report: &PlotReport) -> String {
    let mut out = format!("{} cycles over {:.2} s\n", report.cycles, report.duration);
    if let Some(why) = &report.truncated {
        out += &format!("warning: the log is cut ({why}); plotted up to its last complete chunk\n");
    }
    out += "phases:";
    for p in &report.phases {
        out += &format!(" {} {:.2}–{:.2} s;", p.state, p.start, p.end);
    }
    out += "\n";
    out += &format!("wrote {}\n", report.fig5.display());
    match &report.fig6 {
        Some(path) => out += &format!("wrote {}\n", path.display()),
        None => out += &format!("no Pick state in the log: {FIG6_FILE} not written\n"),
    }
    out
}
