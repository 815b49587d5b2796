//! Draws the figures with plotters into PNG files. The text is drawn with a font
//! compiled into the binary, so plotting needs no system font libraries.

use std::error::Error;
use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};

use super::series::{Marker, Phase, Traces, decimate};

/// DejaVu Sans, under the Bitstream Vera licence beside it.
const FONT: &[u8] = include_bytes!("font/DejaVuSans.ttf");
/// The family every figure draws its text in (the embedded font).
pub const FAMILY: &str = "sans-serif";

/// Width of both figures and heights of a panel of measurements and of one of a
/// true/false value, px.
pub const WIDTH: u32 = 1400;
const PANEL_HEIGHT: u32 = 340;
const FLAG_PANEL_HEIGHT: u32 = 190;
const TITLE_HEIGHT: u32 = 50;
/// The strip above the panels that names the FSM states and events.
const STRIP_HEIGHT: u32 = 3 * LABEL_ROW;
const LABEL_ROW: u32 = 21;
const LABEL_SIZE: u32 = 15;
/// Horizontal layout shared by the strip and the panels, so their time axes line up.
const MARGIN_LEFT: u32 = 12;
const MARGIN_RIGHT: u32 = 24;
const Y_LABEL_AREA: u32 = 95;

/// Points per series and panel: about two per pixel column.
const BUCKETS: usize = WIDTH as usize;

const AXIS_COLORS: [RGBColor; 3] = [
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(31, 119, 180),
];
const PHASE_COLOR: RGBColor = RGBColor(70, 70, 70);
const MARKER_COLOR: RGBColor = RGBColor(200, 0, 0);

pub type DrawError = Box<dyn Error + Send + Sync>;

/// Height of a figure of `panels`, px.
pub fn figure_height(panels: &[Quantity]) -> u32 {
    TITLE_HEIGHT + STRIP_HEIGHT + panels.iter().map(Quantity::height).sum::<u32>()
}

/// What one panel shows.
pub enum Quantity {
    Force,
    Displacement,
    Stiffness,
    FsmInteraction,
    FieldInteraction,
    Expectancy,
}

impl Quantity {
    /// The panels of Fig. 5 in the paper's order (a)–(f); Fig. 6 has the first three.
    pub const FIG5: [Quantity; 6] = [
        Quantity::Force,
        Quantity::Displacement,
        Quantity::Stiffness,
        Quantity::FsmInteraction,
        Quantity::FieldInteraction,
        Quantity::Expectancy,
    ];

    fn title(&self) -> &'static str {
        match self {
            Quantity::Force => "(a) External force in Cartesian space",
            Quantity::Displacement => {
                "(b) Cartesian displacement between desired and actual position"
            }
            Quantity::Stiffness => "(c) Cartesian stiffness",
            Quantity::FsmInteraction => "(d) FSM interaction value",
            Quantity::FieldInteraction => "(e) Interaction field value",
            Quantity::Expectancy => "(f) Interaction expectancy",
        }
    }

    fn y_label(&self) -> &'static str {
        match self {
            Quantity::Force => "F_ext [N]",
            Quantity::Displacement => "ΔX = X_d − X_a [m]",
            Quantity::Stiffness => "K_c [N/m]",
            Quantity::FsmInteraction => "I_m",
            Quantity::FieldInteraction => "I_f",
            Quantity::Expectancy => "I_e",
        }
    }

    /// The series of the panel with their legend names.
    fn series<'a>(&self, traces: &'a Traces) -> Vec<(&'static str, &'a [f64])> {
        let axes = |v: &'a [Vec<f64>; 3], prefix: &'static [&'static str; 3]| {
            prefix
                .iter()
                .copied()
                .zip(v.iter().map(Vec::as_slice))
                .collect()
        };
        match self {
            Quantity::Force => axes(&traces.f_ext, &["F_x", "F_y", "F_z"]),
            Quantity::Displacement => axes(&traces.dx, &["ΔX_x", "ΔX_y", "ΔX_z"]),
            Quantity::Stiffness => axes(&traces.k, &["K_x", "K_y", "K_z"]),
            Quantity::FsmInteraction => vec![("I_m", &traces.i_m)],
            Quantity::FieldInteraction => vec![("I_f", &traces.i_f)],
            Quantity::Expectancy => vec![("I_e", &traces.i_e)],
        }
    }

    fn height(&self) -> u32 {
        if self.is_boolean() {
            FLAG_PANEL_HEIGHT
        } else {
            PANEL_HEIGHT
        }
    }

    fn is_boolean(&self) -> bool {
        matches!(
            self,
            Quantity::FsmInteraction | Quantity::FieldInteraction | Quantity::Expectancy
        )
    }
}

/// A vertical line across a panel, labelled in the top panel.
struct Line<'a> {
    t: f64,
    label: &'a str,
    color: RGBColor,
    dashed: bool,
}

/// Puts each label in the first row where it clears the labels already there;
/// with every row taken it goes in the last.
struct LabelRows {
    ends: [i32; Self::ROWS],
}

impl LabelRows {
    const ROWS: usize = (STRIP_HEIGHT / LABEL_ROW) as usize;
    const GAP: i32 = 6;

    fn new() -> Self {
        LabelRows {
            ends: [i32::MIN; Self::ROWS],
        }
    }

    /// The row for a label spanning pixel columns `x..x + width`.
    fn place(&mut self, x: i32, width: i32) -> usize {
        let row = self
            .ends
            .iter()
            .position(|&end| x >= end.saturating_add(Self::GAP))
            .unwrap_or(Self::ROWS - 1);
        self.ends[row] = x + width;
        row
    }
}

/// The FSM and event lines drawn across every panel.
pub struct Annotations<'a> {
    pub phases: &'a [Phase],
    pub markers: &'a [Marker],
}

/// Registers the embedded font with plotters, once per process.
pub fn font_registered() -> Result<(), DrawError> {
    static REGISTERED: OnceLock<bool> = OnceLock::new();
    if *REGISTERED.get_or_init(|| register_font(FAMILY, FontStyle::Normal, FONT).is_ok()) {
        Ok(())
    } else {
        Err("the embedded font does not parse".into())
    }
}

/// Draws `panels` stacked over one time axis into a PNG at `path`.
pub fn figure(
    path: &Path,
    title: &str,
    panels: &[Quantity],
    traces: &Traces,
    notes: &Annotations,
) -> Result<(), DrawError> {
    font_registered()?;
    let root = BitMapBackend::new(path, (WIDTH, figure_height(panels))).into_drawing_area();
    root.fill(&WHITE)?;
    let (head, body) = root.split_vertically(TITLE_HEIGHT);
    head.draw_text(
        title,
        &(FAMILY, 26).into_font().color(&BLACK),
        (20, (TITLE_HEIGHT / 2 - 13) as i32),
    )?;
    let (strip, body) = body.split_vertically(STRIP_HEIGHT);
    let x_range = time_range(traces);
    let lines = lines(notes, &x_range);
    labels(&strip, &lines, x_range.clone())?;
    let breaks: Vec<u32> = panels
        .iter()
        .scan(0, |y, q| {
            *y += q.height();
            Some(*y)
        })
        .collect();
    let areas = body.split_by_breakpoints([0u32; 0], &breaks[..breaks.len().saturating_sub(1)]);
    for (i, (quantity, area)) in panels.iter().zip(&areas).enumerate() {
        let time_label = i + 1 == panels.len();
        panel(area, quantity, traces, &lines, x_range.clone(), time_label)?;
    }
    root.present()?;
    Ok(())
}

fn time_range(traces: &Traces) -> std::ops::Range<f64> {
    match (traces.t.first(), traces.t.last()) {
        (Some(&a), Some(&b)) if b > a => a..b,
        (Some(&a), _) => a - 0.5..a + 0.5,
        _ => 0.0..1.0,
    }
}

/// The span of the series with a margin; a flat series gets a unit span so its
/// line sits mid-panel instead of on the frame.
fn value_range(series: &[(&str, &[f64])]) -> std::ops::Range<f64> {
    let values = series
        .iter()
        .flat_map(|(_, v)| v.iter().copied())
        .filter(|v| v.is_finite());
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
        (lo.min(v), hi.max(v))
    });
    if !lo.is_finite() {
        return -1.0..1.0;
    }
    let span = hi - lo;
    if span <= 1e-9 * lo.abs().max(1.0) {
        let pad = 0.5 * lo.abs().max(1e-3);
        return lo - pad..hi + pad;
    }
    lo - 0.08 * span..hi + 0.12 * span
}

/// The phase starts and event markers inside the time range, in time order.
fn lines<'a>(notes: &'a Annotations, x_range: &std::ops::Range<f64>) -> Vec<Line<'a>> {
    let phases = notes.phases.iter().map(|p| Line {
        t: p.start,
        label: &p.state,
        color: PHASE_COLOR,
        dashed: true,
    });
    let markers = notes.markers.iter().map(|m| Line {
        t: m.t,
        label: &m.label,
        color: MARKER_COLOR,
        dashed: false,
    });
    let mut lines: Vec<Line> = phases
        .chain(markers)
        .filter(|l| x_range.contains(&l.t))
        .collect();
    lines.sort_by(|a, b| a.t.total_cmp(&b.t));
    lines
}

/// Names each line in the strip, just right of where it starts.
fn labels(
    strip: &DrawingArea<BitMapBackend, Shift>,
    lines: &[Line],
    x_range: std::ops::Range<f64>,
) -> Result<(), DrawError> {
    let mut chart = ChartBuilder::on(strip)
        .margin_left(MARGIN_LEFT)
        .margin_right(MARGIN_RIGHT)
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x_range, 0.0..1.0)?;
    let right = chart.plotting_area().get_pixel_range().0.end + MARGIN_RIGHT as i32;
    let mut rows = LabelRows::new();
    for line in lines {
        let style = TextStyle::from((FAMILY, LABEL_SIZE).into_font()).color(&line.color);
        let (width, _) = strip.estimate_text_size(line.label, &style)?;
        let width = width as i32 + 4;
        let (x, _) = chart.backend_coord(&(line.t, 1.0));
        // A label that would run off the right edge goes left of its line.
        let dx = if x + width > right { -width } else { 4 };
        let row = rows.place(x + dx.min(0), width) as i32;
        let top = row * LABEL_ROW as i32 + 3;
        let tick = PathElement::new(
            [(0, top), (0, STRIP_HEIGHT as i32)],
            line.color.stroke_width(1),
        );
        let text = Text::new(line.label.to_string(), (dx, top), style);
        chart.draw_series(std::iter::once(
            EmptyElement::at((line.t, 1.0)) + tick + text,
        ))?;
    }
    Ok(())
}

fn panel(
    area: &DrawingArea<BitMapBackend, Shift>,
    quantity: &Quantity,
    traces: &Traces,
    lines: &[Line],
    x_range: std::ops::Range<f64>,
    time_label: bool,
) -> Result<(), DrawError> {
    let series = quantity.series(traces);
    let y_range = if quantity.is_boolean() {
        -0.15..1.3
    } else {
        value_range(&series)
    };
    let (y_lo, y_hi) = (y_range.start, y_range.end);
    let mut chart = ChartBuilder::on(area)
        .caption(quantity.title(), (FAMILY, 18))
        .margin_left(MARGIN_LEFT)
        .margin_right(MARGIN_RIGHT)
        .margin_top(6)
        .margin_bottom(6)
        .x_label_area_size(if time_label { 45 } else { 28 })
        .y_label_area_size(Y_LABEL_AREA)
        .build_cartesian_2d(x_range.clone(), y_range)?;

    let mut mesh = chart.configure_mesh();
    mesh.y_desc(quantity.y_label())
        .label_style((FAMILY, 14))
        .axis_desc_style((FAMILY, 16))
        .light_line_style(WHITE.mix(0.0));
    if time_label {
        mesh.x_desc("t [s]");
    }
    if quantity.is_boolean() {
        mesh.y_labels(2).y_label_formatter(&|v| {
            if *v > 0.5 {
                "True".into()
            } else {
                "False".into()
            }
        });
    }
    mesh.draw()?;

    for line in lines {
        let ends = [(line.t, y_lo), (line.t, y_hi)];
        if line.dashed {
            chart.draw_series(DashedLineSeries::new(
                ends,
                6,
                4,
                line.color.stroke_width(1),
            ))?;
        } else {
            chart.draw_series(LineSeries::new(ends, line.color.stroke_width(2)))?;
        }
    }
    for (i, (name, values)) in series.iter().enumerate() {
        let color = if series.len() == 3 {
            AXIS_COLORS[i]
        } else {
            BLACK
        };
        let points = decimate(&traces.t, values, BUCKETS);
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .label_font((FAMILY, 14))
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_range_contains_the_data_with_margin() {
        let a = [1.0, 3.0];
        let b = [-1.0, f64::NAN];
        let r = value_range(&[("a", &a), ("b", &b)]);
        assert!(r.start < -1.0 && r.end > 3.0);
    }

    #[test]
    fn a_flat_series_gets_a_visible_span() {
        let k = [100.0; 4];
        let r = value_range(&[("k", &k)]);
        assert!(r.start < 100.0 && r.end > 100.0);
        assert!(r.end - r.start > 1.0);
    }

    #[test]
    fn heights_stack_the_panels_under_the_title() {
        let top = TITLE_HEIGHT + STRIP_HEIGHT;
        assert_eq!(
            figure_height(&Quantity::FIG5),
            top + 3 * PANEL_HEIGHT + 3 * FLAG_PANEL_HEIGHT
        );
        assert_eq!(figure_height(&Quantity::FIG5[..3]), top + 3 * PANEL_HEIGHT);
    }

    #[test]
    fn labels_that_would_overlap_take_the_next_free_row() {
        let mut rows = LabelRows::new();
        assert_eq!(rows.place(100, 40), 0);
        assert_eq!(rows.place(120, 30), 1);
        assert_eq!(rows.place(150, 30), 0);
        assert_eq!(rows.place(155, 30), 2);
        assert_eq!(rows.place(153, 30), LabelRows::ROWS - 1);
        assert_eq!(rows.place(400, 30), 0);
    }
}
