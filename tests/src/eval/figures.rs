//! The campaign's PNG figures: success rate against the heaviest stick's mass,
//! the smoke density and the calibration error (one line per controller, with
//! the Wilson interval as error bars), and the distributions of tracking error
//! and contact force per controller (empirical CDFs).

use std::path::Path;

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use station::ui::plot::render::{FAMILY, font_registered};

use super::report::wilson;
use super::trial::TrialResult;
use super::world::World;

const SIZE: (u32, u32) = (1000, 640);
const COLORS: [RGBColor; 6] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
];
const BINS: usize = 5;

fn draw_error(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing a figure: {e}")
}

/// A world's value on a figure's x axis.
pub struct Axis {
    pub file: &'static str,
    pub title: &'static str,
    pub label: &'static str,
    pub value: fn(&World) -> f64,
}

pub const AXES: [Axis; 3] = [
    Axis {
        file: "success_vs_mass.png",
        title: "Success rate vs the heaviest stick's mass",
        label: "mass, kg",
        value: |w| w.scenario.sticks.iter().map(|s| s.mass).fold(0.0, f64::max),
    },
    Axis {
        file: "success_vs_smoke.png",
        title: "Success rate vs smoke density",
        label: "smoke density, 1/m",
        value: |w| w.smoke,
    },
    Axis {
        file: "success_vs_calibration.png",
        title: "Success rate vs camera calibration error",
        label: "calibration shift, cm",
        value: |w| w.calibration[0] * 100.0,
    },
];

/// Every figure into `dir`.
pub fn draw_all(
    dir: &Path,
    worlds: &[World],
    trials: &[TrialResult],
    controllers: &[String],
) -> Result<()> {
    font_registered().map_err(draw_error)?;
    for axis in &AXES {
        success_figure(&dir.join(axis.file), axis, worlds, trials, controllers)?;
    }
    cdf_figure(
        &dir.join("tracking_error.png"),
        "Tracking error in Pick (max |ΔX|)",
        "mm",
        trials,
        controllers,
        |t| t.tracking_error_pick_m.map(|m| m * 1e3),
    )?;
    cdf_figure(
        &dir.join("contact_force.png"),
        "Contact force at ground contact in Place Down (above the hanging weight)",
        "N",
        trials,
        controllers,
        |t| t.contact_force_place_n,
    )
}

fn success_figure(
    path: &Path,
    axis: &Axis,
    worlds: &[World],
    trials: &[TrialResult],
    controllers: &[String],
) -> Result<()> {
    let x_of = |trial: u64| {
        worlds
            .iter()
            .find(|w| w.trial == trial)
            .map(|w| (axis.value)(w))
    };
    let xs: Vec<f64> = worlds.iter().map(|w| (axis.value)(w)).collect();
    let lo = xs.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let (lo, hi) = if lo.is_finite() && hi > lo {
        (lo, hi)
    } else {
        (0.0, 1.0)
    };
    let width = (hi - lo) / BINS as f64;
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(axis.title, (FAMILY, 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(lo..hi, 0.0..1.05)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(axis.label)
        .y_desc("success rate")
        .label_style((FAMILY, 15))
        .draw()
        .map_err(draw_error)?;
    for (ci, name) in controllers.iter().enumerate() {
        let color = COLORS[ci % COLORS.len()];
        let mut points = Vec::new();
        for b in 0..BINS {
            let (a, z) = (lo + width * b as f64, lo + width * (b + 1) as f64);
            let in_bin: Vec<&TrialResult> = trials
                .iter()
                .filter(|t| &t.controller == name)
                .filter(|t| {
                    x_of(t.trial).is_some_and(|x| x >= a && (x < z || (b + 1 == BINS && x <= z)))
                })
                .collect();
            if in_bin.is_empty() {
                continue;
            }
            let ok = in_bin.iter().filter(|t| t.success).count();
            let [w_lo, w_hi] = wilson(ok, in_bin.len());
            points.push((0.5 * (a + z), ok as f64 / in_bin.len() as f64, w_lo, w_hi));
        }
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p.0, p.1)),
                color.stroke_width(2),
            ))
            .map_err(draw_error)?
            .label(name.as_str())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart
            .draw_series(
                points
                    .iter()
                    .map(|p| ErrorBar::new_vertical(p.0, p.2, p.1, p.3, color.filled(), 8)),
            )
            .map_err(draw_error)?;
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 15))
        .position(SeriesLabelPosition::LowerLeft)
        .draw()
        .map_err(draw_error)?;
    root.present().map_err(draw_error)?;
    Ok(())
}

fn cdf_figure(
    path: &Path,
    title: &str,
    unit: &str,
    trials: &[TrialResult],
    controllers: &[String],
    value: fn(&TrialResult) -> Option<f64>,
) -> Result<()> {
    let series: Vec<(usize, Vec<f64>)> = controllers
        .iter()
        .enumerate()
        .map(|(ci, name)| {
            let mut v: Vec<f64> = trials
                .iter()
                .filter(|t| &t.controller == name)
                .filter_map(value)
                .filter(|v| v.is_finite())
                .collect();
            v.sort_by(f64::total_cmp);
            (ci, v)
        })
        .collect();
    let hi = series
        .iter()
        .flat_map(|(_, v)| v.last().copied())
        .fold(0.0, f64::max);
    let hi = if hi > 0.0 { hi * 1.05 } else { 1.0 };
    let root = BitMapBackend::new(path, SIZE).into_drawing_area();
    root.fill(&WHITE).map_err(draw_error)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, (FAMILY, 22))
        .margin(16)
        .x_label_area_size(48)
        .y_label_area_size(64)
        .build_cartesian_2d(0.0..hi, 0.0..1.0)
        .map_err(draw_error)?;
    chart
        .configure_mesh()
        .x_desc(unit)
        .y_desc("share of trials at or below")
        .label_style((FAMILY, 15))
        .draw()
        .map_err(draw_error)?;
    for (ci, values) in &series {
        if values.is_empty() {
            continue;
        }
        let color = COLORS[ci % COLORS.len()];
        let n = values.len() as f64;
        let steps = values
            .iter()
            .enumerate()
            .flat_map(|(i, v)| [(*v, i as f64 / n), (*v, (i + 1) as f64 / n)]);
        chart
            .draw_series(LineSeries::new(steps, color.stroke_width(2)))
            .map_err(draw_error)?
            .label(format!("{} (n = {})", controllers[*ci], values.len()))
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font((FAMILY, 15))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(draw_error)?;
    root.present().map_err(draw_error)?;
    Ok(())
}
