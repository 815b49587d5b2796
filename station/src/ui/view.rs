//! The operator's view of one robot: the snapshot the station keeps of the edge,
//! drawn as a live terminal view for `station run`, as one line per update when
//! the output is not a terminal, and as text or JSON for `station status`.
//!
//! Everything here is sans-IO except [`run_tui_while`]: whoever talks to the edge fills a
//! [`Snapshot`], and the view only reads it.

use std::io::{self, IsTerminal as _};
use std::time::Duration;

use crossterm::event::EventStream;
use futures_core::Stream as _;
use tokio::time::MissedTickBehavior;

use ratatui::Frame;
use ratatui::crossterm::event::{Event, KeyCode, KeyEvent, KeyEventKind, KeyModifiers};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Color, Modifier, Style};
use ratatui::text::{Line, Span};
use ratatui::widgets::{Block, Borders, Paragraph, Row, Table};

use common::monitor::LinkState;

use crate::model::pointing::Designation;
use crate::model::snapshot::{Camera, Link, Sequence, Snapshot, Targets};

/// Redraw period of the live view (~10 Hz: fast enough to follow the FSM, cheap over SSH).
const FRAME_PERIOD: Duration = Duration::from_millis(100);

/// Below this size the panes do not fit and the compact view is drawn instead.
const FULL_MIN_WIDTH: u16 = 80;
const FULL_MIN_HEIGHT: u16 = 24;

const HINTS: [(&str, &str); 6] = [
    ("s", "start"),
    ("p", "pause"),
    ("r", "resume"),
    ("a", "abort (hold, home)"),
    ("d", "designate"),
    ("q", "quit"),
];
const COMPACT_HINTS: [(&str, &str); 6] = [
    ("s", "start"),
    ("p", "pause"),
    ("r", "resume"),
    ("a", "abort"),
    ("d", "designate"),
    ("q", "quit"),
];

const AXES: [&str; 6] = ["x", "y", "z", "rx", "ry", "rz"];
const K_UNITS: [&str; 6] = ["N/m", "N/m", "N/m", "Nm/rad", "Nm/rad", "Nm/rad"];
const F_NAMES: [&str; 6] = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"];
const F_UNITS: [&str; 6] = ["N", "N", "N", "Nm", "Nm", "Nm"];

/// What the operator asked for with a key.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    Start,
    Pause,
    Resume,
    /// Safe hold, then Homing.
    Abort,
    /// The stick is about here: the next target comes from this pointing.
    Designate(Designation),
    Quit,
}

/// The live view's keyboard: a key acts at once, except `d`, which opens a
/// line for a designation (`x,y,z` or `x,y,z,radius`, m) that Enter sends and
/// Esc drops.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Keys {
    /// The designation being typed.
    prompt: Option<String>,
    /// Why the one typed last was refused.
    refused: Option<String>,
}

impl Keys {
    pub fn on_key(&mut self, key: KeyEvent) -> Option<Action> {
        if key.kind != KeyEventKind::Press {
            return None;
        }
        let Some(text) = &mut self.prompt else {
            let plain = !key.modifiers.intersects(!KeyModifiers::SHIFT);
            if plain && matches!(key.code, KeyCode::Char('d' | 'D')) {
                self.prompt = Some(String::new());
                return None;
            }
            return key_action(key);
        };
        if key.modifiers.contains(KeyModifiers::CONTROL) {
            return (key.code == KeyCode::Char('c')).then_some(Action::Quit);
        }
        match key.code {
            KeyCode::Esc => {
                self.prompt = None;
                self.refused = None;
                None
            }
            KeyCode::Enter => match Designation::parse(text) {
                Ok(d) => {
                    self.prompt = None;
                    self.refused = None;
                    Some(Action::Designate(d))
                }
                Err(e) => {
                    self.refused = Some(e.to_string());
                    None
                }
            },
            KeyCode::Backspace => {
                text.pop();
                None
            }
            KeyCode::Char(c) if c.is_ascii_digit() || ".,-+ ".contains(c) => {
                text.push(c);
                None
            }
            _ => None,
        }
    }

    /// The footer while a designation is typed.
    fn prompt_lines(&self) -> Option<Vec<Line<'static>>> {
        let text = self.prompt.as_ref()?;
        let mut lines = vec![Line::from(vec![
            Span::styled(
                "designate near x,y,z[,radius] m",
                Style::new().add_modifier(Modifier::BOLD),
            ),
            Span::raw(format!(" (Enter sends, Esc drops): {text}_")),
        ])];
        lines.extend(
            self.refused
                .as_ref()
                .map(|why| Line::styled(why.clone(), Style::new().fg(Color::Red))),
        );
        Some(lines)
    }
}

/// The action a key press asks for. Ctrl-C and Esc quit too, since raw mode keeps
/// Ctrl-C from raising SIGINT; other modified keys do nothing so that a stray
/// shortcut never aborts or starts the task.
pub fn key_action(key: KeyEvent) -> Option<Action> {
    if key.kind != KeyEventKind::Press {
        return None;
    }
    if key.modifiers.contains(KeyModifiers::CONTROL) {
        return (key.code == KeyCode::Char('c')).then_some(Action::Quit);
    }
    if key
        .modifiers
        .intersects(KeyModifiers::ALT | KeyModifiers::SUPER | KeyModifiers::META)
    {
        return None;
    }
    match key.code {
        KeyCode::Esc => Some(Action::Quit),
        KeyCode::Char(c) => match c.to_ascii_lowercase() {
            's' => Some(Action::Start),
            'p' => Some(Action::Pause),
            'r' => Some(Action::Resume),
            'a' => Some(Action::Abort),
            'q' => Some(Action::Quit),
            _ => None,
        },
        _ => None,
    }
}

/// Draws the whole view into the frame.
pub fn render(frame: &mut Frame, snap: &Snapshot, keys: &Keys) {
    let area = frame.area();
    if area.width < FULL_MIN_WIDTH || area.height < FULL_MIN_HEIGHT {
        render_compact(frame, area, snap, keys);
        return;
    }
    // The sequence takes two lines of the header: where it stands, and why it
    // gave up or what it did last.
    let header_rows = if snap.sequence.is_some() { 6 } else { 4 };
    let [header, lamps, tables, bottom, footer] = Layout::vertical([
        Constraint::Length(header_rows),
        Constraint::Length(3),
        Constraint::Length(8),
        Constraint::Fill(1),
        Constraint::Length(3),
    ])
    .areas(area);
    render_header(frame, header, snap);
    render_lamps(frame, lamps, snap);

    let [k, f, link] = Layout::horizontal([
        Constraint::Percentage(32),
        Constraint::Percentage(32),
        Constraint::Percentage(36),
    ])
    .areas(tables);
    frame.render_widget(
        axis_table(" stiffness K ", AXES, &snap.k_diag, K_UNITS, 1),
        k,
    );
    frame.render_widget(
        axis_table(" external wrench F_ext ", F_NAMES, &snap.f_ext, F_UNITS, 2),
        f,
    );
    render_link(frame, link, &snap.link);

    let [recorder, events] =
        Layout::horizontal([Constraint::Percentage(40), Constraint::Percentage(60)]).areas(bottom);
    render_recorder(frame, recorder, snap);
    render_events(frame, events, snap);
    render_footer(frame, footer, snap, keys);
}

/// What the operator needs most when the panes do not fit: state, link, lamps,
/// the pending command, and the keys on the last row.
fn render_compact(frame: &mut Frame, area: Rect, snap: &Snapshot, keys: &Keys) {
    let [body, last_row] =
        Layout::vertical([Constraint::Fill(1), Constraint::Length(1)]).areas(area);
    let mut lines = vec![
        Line::from(state_spans(snap)),
        Line::from(vec![
            Span::raw("link "),
            Span::styled(snap.link.state.name(), link_style(snap.link.state)),
            Span::raw(format!(" rtt {}", opt_unit(snap.link.rtt_ms, 1, " ms"))),
        ]),
        Line::from(
            [("I_m", snap.i_m), ("I_f", snap.i_f), ("I_e", snap.i_e)]
                .into_iter()
                .flat_map(|(name, on)| {
                    let [symbol, label] = lamp(name, on);
                    [symbol, label, Span::raw(" ")]
                })
                .collect::<Vec<_>>(),
        ),
    ];
    if let Some(seq) = &snap.sequence {
        lines.extend(sequence_lines(seq));
    }
    lines.extend(ack_line(snap));
    // The prompt takes the keys' row; why it was refused goes above.
    let mut last = Line::from(key_hints(&COMPACT_HINTS));
    if let Some(mut prompt) = keys.prompt_lines() {
        last = prompt.remove(0);
        lines.extend(prompt);
    }
    frame.render_widget(Paragraph::new(lines), body);
    frame.render_widget(Paragraph::new(last), last_row);
}

fn state_spans(snap: &Snapshot) -> Vec<Span<'static>> {
    let state = if snap.fsm_state.is_empty() {
        "unknown"
    } else {
        &snap.fsm_state
    };
    let mut spans = vec![Span::styled(
        format!(" {state} "),
        Style::new()
            .fg(Color::Black)
            .bg(Color::Cyan)
            .add_modifier(Modifier::BOLD),
    )];
    if let Some(outcome) = &snap.outcome {
        spans.push(Span::raw("  outcome "));
        spans.push(Span::styled(
            outcome.clone(),
            Style::new().add_modifier(Modifier::BOLD),
        ));
    }
    spans
}

fn render_header(frame: &mut Frame, area: Rect, snap: &Snapshot) {
    let first = state_spans(snap);
    let [x, y, z] = snap.tcp_pos;
    let (edge, edge_style) = if snap.edge_alive {
        ("edge alive", Style::new().fg(Color::Green))
    } else {
        (
            "edge silent",
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        )
    };
    let second = vec![
        Span::raw(format!("t={:.3}s  ", snap.robot_time_s)),
        Span::raw(format!("TCP x={x:.3} y={y:.3} z={z:.3} m  ")),
        Span::styled(edge, edge_style),
    ];
    let block = Block::bordered().title(Line::styled(
        format!(" robot {} ", snap.robot_id),
        Style::new().add_modifier(Modifier::BOLD),
    ));
    let mut lines = vec![Line::from(first), Line::from(second)];
    lines.extend(snap.sequence.as_ref().map_or_else(Vec::new, sequence_lines));
    frame.render_widget(Paragraph::new(lines).block(block), area);
}

/// Where the sequence stands, then why it gave up or else what it did last.
fn sequence_lines(seq: &Sequence) -> Vec<Line<'static>> {
    let style = if seq.gave_up() {
        Style::new().fg(Color::Red).add_modifier(Modifier::BOLD)
    } else if seq.over {
        Style::new().fg(Color::Green).add_modifier(Modifier::BOLD)
    } else {
        Style::new().add_modifier(Modifier::BOLD)
    };
    let mut lines = vec![Line::from(vec![
        Span::raw("sequence "),
        Span::styled(seq.summary(), style),
    ])];
    match (&seq.reason, seq.steps.last()) {
        (Some(reason), _) if seq.gave_up() => lines.push(Line::styled(
            format!("gave up: {reason}"),
            Style::new().fg(Color::Red),
        )),
        (_, Some(step)) => lines.push(Line::styled(step.clone(), Style::new().fg(Color::DarkGray))),
        _ => {}
    }
    lines
}

fn render_lamps(frame: &mut Frame, area: Rect, snap: &Snapshot) {
    let mut spans = Vec::new();
    for (name, on) in [("I_m", snap.i_m), ("I_f", snap.i_f), ("I_e", snap.i_e)] {
        spans.extend(lamp(name, on));
        spans.push(Span::raw("  "));
    }
    spans.push(Span::raw(if snap.commanding {
        " commanding"
    } else {
        " not commanding"
    }));
    spans.push(Span::raw("   safety "));
    spans.push(match &snap.safety {
        Some(trip) => Span::styled(
            trip.clone(),
            Style::new().fg(Color::Red).add_modifier(Modifier::BOLD),
        ),
        None => Span::styled("no trip", Style::new().fg(Color::Green)),
    });
    frame.render_widget(
        Paragraph::new(Line::from(spans)).block(Block::bordered().title(" interaction ")),
        area,
    );
}

/// A lit lamp is green and filled, an unlit one grey and hollow, so it reads
/// without colour too.
fn lamp(name: &str, on: bool) -> [Span<'static>; 2] {
    let (symbol, style) = if on {
        (
            "●",
            Style::new().fg(Color::Green).add_modifier(Modifier::BOLD),
        )
    } else {
        ("○", Style::new().fg(Color::DarkGray))
    };
    [
        Span::styled(symbol, style),
        Span::styled(format!(" {name}"), style),
    ]
}

fn axis_table<'a>(
    title: &'a str,
    names: [&'a str; 6],
    values: &[f64; 6],
    units: [&'a str; 6],
    decimals: usize,
) -> Table<'a> {
    let rows = (0..6).map(|i| {
        Row::new([
            names[i].to_string(),
            format!("{:>10.decimals$}", values[i]),
            units[i].to_string(),
        ])
    });
    Table::new(
        rows,
        [
            Constraint::Length(3),
            Constraint::Length(10),
            Constraint::Length(6),
        ],
    )
    .block(Block::bordered().title(title))
}

fn render_link(frame: &mut Frame, area: Rect, link: &Link) {
    let lines = vec![
        Line::from(vec![
            Span::raw("state  "),
            Span::styled(link.state.name(), link_style(link.state)),
        ]),
        Line::from(format!("rtt    {}", opt_unit(link.rtt_ms, 1, " ms"))),
        Line::from(format!("loss   {:.1} %", link.loss_pct)),
        Line::from(format!("heard  {}", heard(link.since_heard_s))),
        Line::from(format!("rate   {:.0} Hz state", link.state_rate_hz)),
    ];
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" link ")),
        area,
    );
}

fn link_style(state: LinkState) -> Style {
    let color = match state {
        LinkState::Up => Color::Green,
        LinkState::Degraded => Color::Yellow,
        LinkState::Lost => Color::Red,
    };
    Style::new().fg(color).add_modifier(Modifier::BOLD)
}

fn render_recorder(frame: &mut Frame, area: Rect, snap: &Snapshot) {
    let rec = &snap.recorder;
    let mut lines = vec![
        Line::from(format!("file     {}", rec.path.as_deref().unwrap_or("off"))),
        Line::from(format!(
            "written  {} msgs, {}",
            rec.messages,
            human_bytes(rec.bytes)
        )),
    ];
    if let Some(err) = &rec.error {
        lines.push(Line::styled(
            format!("error    {err}"),
            Style::new().fg(Color::Red),
        ));
    }
    lines.push(Line::from(format!(
        "targets  {}",
        targets_text(&snap.targets)
    )));
    let camera = Line::from(format!("camera   {}", camera_text(&snap.camera)));
    lines.push(if snap.camera.clouds == 0 {
        camera.style(Style::new().fg(Color::Yellow))
    } else {
        camera
    });
    lines.push(Line::from(format!(
        "params   {}",
        params_text(snap.params_version)
    )));
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" recorder ")),
        area,
    );
}

fn render_events(frame: &mut Frame, area: Rect, snap: &Snapshot) {
    // Newest at the bottom; when the panel is short the oldest are the ones cut.
    let room = usize::from(area.height.saturating_sub(2));
    let skip = snap.last_events.len().saturating_sub(room);
    let lines: Vec<Line> = snap.last_events[skip..]
        .iter()
        .map(|e| Line::from(format!("{:>9.3}s  {}", e.t_s, e.text)))
        .collect();
    frame.render_widget(
        Paragraph::new(lines).block(Block::bordered().title(" events ")),
        area,
    );
}

fn render_footer(frame: &mut Frame, area: Rect, snap: &Snapshot, keys: &Keys) {
    let lines = keys.prompt_lines().unwrap_or_else(|| {
        let mut lines = vec![Line::from(key_hints(&HINTS))];
        lines.extend(ack_line(snap));
        lines
    });
    let block = Block::new().borders(Borders::TOP).title(" keys ");
    frame.render_widget(Paragraph::new(lines).block(block), area);
}

fn key_hints(hints: &[(&'static str, &'static str)]) -> Vec<Span<'static>> {
    let key = Style::new()
        .fg(Color::Black)
        .bg(Color::White)
        .add_modifier(Modifier::BOLD);
    hints
        .iter()
        .flat_map(|&(k, what)| [Span::styled(k, key), Span::raw(format!(" {what}  "))])
        .collect()
}

/// The pending command, or else the last acknowledgement.
fn ack_line(snap: &Snapshot) -> Option<Line<'static>> {
    match (&snap.pending, &snap.last_ack) {
        (Some(pending), _) => Some(Line::styled(
            format!("awaiting ack: {pending}"),
            Style::new().fg(Color::Yellow),
        )),
        (None, Some(ack)) => Some(Line::styled(
            format!("ack: {ack}"),
            Style::new().fg(Color::Green),
        )),
        (None, None) => None,
    }
}

/// One line per update, for a log or a pipe.
pub fn plain_line(snap: &Snapshot) -> String {
    let k = snap.k_diag.map(|v| format!("{v:.0}")).join(" ");
    let f = snap.f_ext.map(|v| format!("{v:.1}")).join(" ");
    let link = &snap.link;
    let mut line = format!(
        "t={:.3}s {} Im={} If={} Ie={} K=[{k}] F=[{f}] link={} rtt={} loss={:.1}% heard={} rec={}",
        snap.robot_time_s,
        snap.fsm_state,
        u8::from(snap.i_m),
        u8::from(snap.i_f),
        u8::from(snap.i_e),
        link.state.name(),
        opt_unit(link.rtt_ms, 1, "ms"),
        link.loss_pct,
        link.since_heard_s
            .map_or("never".to_string(), |s| format!("{s:.2}s")),
        match &snap.recorder.path {
            Some(_) => format!("{} msgs", snap.recorder.messages),
            None => "off".to_string(),
        },
    );
    line.push_str(&format!(" cam={}", snap.camera.clouds));
    let extras = [
        ("outcome", &snap.outcome),
        ("safety", &snap.safety),
        ("rec_error", &snap.recorder.error),
        ("pending", &snap.pending),
    ];
    for (name, value) in extras {
        if let Some(value) = value {
            line.push_str(&format!(" {name}={value}"));
        }
    }
    line
}

/// A multi-line human snapshot for `station status`.
pub fn status_text(snap: &Snapshot) -> String {
    let mut out = String::new();
    let mut field = |name: &str, value: String| out.push_str(&format!("{name:<10} {value}\n"));
    field(
        "robot",
        format!(
            "{} ({})",
            snap.robot_id,
            if snap.edge_alive {
                "edge alive"
            } else {
                "edge silent"
            }
        ),
    );
    field("time", format!("{:.3} s", snap.robot_time_s));
    field("state", snap.fsm_state.clone());
    field(
        "outcome",
        snap.outcome.clone().unwrap_or_else(|| "-".to_string()),
    );
    field(
        "flags",
        format!(
            "I_m={} I_f={} I_e={} commanding={}",
            u8::from(snap.i_m),
            u8::from(snap.i_f),
            u8::from(snap.i_e),
            if snap.commanding { "yes" } else { "no" }
        ),
    );
    field("K", axis_values(AXES, &snap.k_diag, 1, "N/m, Nm/rad"));
    field("F_ext", axis_values(F_NAMES, &snap.f_ext, 2, "N, Nm"));
    let [x, y, z] = snap.tcp_pos;
    field("TCP", format!("x={x:.3} y={y:.3} z={z:.3} m"));
    field(
        "safety",
        snap.safety.clone().unwrap_or_else(|| "no trip".to_string()),
    );
    let link = &snap.link;
    field(
        "link",
        format!(
            "{}, rtt {}, loss {:.1} %, heard {}, state {:.0} Hz",
            link.state.name(),
            opt_unit(link.rtt_ms, 1, " ms"),
            link.loss_pct,
            heard(link.since_heard_s),
            link.state_rate_hz
        ),
    );
    let rec = &snap.recorder;
    field(
        "recorder",
        match &rec.path {
            Some(path) if rec.dropped > 0 => format!(
                "{path}: {} msgs, {}, {} dropped (disk too slow)",
                rec.messages,
                human_bytes(rec.bytes),
                rec.dropped
            ),
            Some(path) => format!("{path}: {} msgs, {}", rec.messages, human_bytes(rec.bytes)),
            None => "off".to_string(),
        },
    );
    if let Some(err) = &rec.error {
        field("rec error", err.clone());
    }
    field("targets", targets_text(&snap.targets));
    field("camera", camera_text(&snap.camera));
    field("params", params_text(snap.params_version));
    field(
        "pending",
        snap.pending.clone().unwrap_or_else(|| "-".to_string()),
    );
    field(
        "last ack",
        snap.last_ack.clone().unwrap_or_else(|| "-".to_string()),
    );
    match &snap.sequence {
        Some(seq) => {
            field("sequence", seq.summary());
            if let Some(reason) = seq.reason.as_ref().filter(|_| seq.gave_up()) {
                field("gave up", reason.clone());
            }
            out.push_str("steps\n");
            for step in &seq.steps {
                out.push_str(&format!("  {step}\n"));
            }
        }
        None => field("sequence", "no station is clearing this scene".to_string()),
    }
    out.push_str("events\n");
    for e in &snap.last_events {
        out.push_str(&format!("  {:>9.3} s  {}\n", e.t_s, e.text));
    }
    out
}

fn axis_values(names: [&str; 6], values: &[f64; 6], decimals: usize, units: &str) -> String {
    let parts: Vec<String> = names
        .iter()
        .zip(values)
        .map(|(n, v)| format!("{n}={v:.decimals$}"))
        .collect();
    format!("{} ({units})", parts.join(" "))
}

fn opt_unit(value: Option<f64>, decimals: usize, unit: &str) -> String {
    value.map_or("-".to_string(), |v| format!("{v:.decimals$}{unit}"))
}

fn heard(since_s: Option<f64>) -> String {
    since_s.map_or("never".to_string(), |s| format!("{s:.2} s ago"))
}

fn targets_text(t: &Targets) -> String {
    let source = if t.source.is_empty() { "-" } else { &t.source };
    match t.age_s {
        Some(age) => format!("{} from {source}, {age:.1} s old", t.count),
        None => format!("{} from {source}", t.count),
    }
}

fn camera_text(c: &Camera) -> String {
    let mut text = match c.newest_age_s {
        _ if c.clouds == 0 => "no cloud received".to_string(),
        Some(age) => format!("{} clouds, newest frame {age:.1} s old", c.clouds),
        None => format!("{} clouds", c.clouds),
    };
    if let Some(e) = &c.last_failure {
        text.push_str(&format!(
            "; {} snapshot(s) failed, the last: {e}",
            c.snapshots_failed
        ));
    }
    text
}

fn params_text(version: Option<u64>) -> String {
    version.map_or("-".to_string(), |v| format!("v{v}"))
}

fn human_bytes(bytes: u64) -> String {
    const UNITS: [&str; 4] = ["KiB", "MiB", "GiB", "TiB"];
    if bytes < 1024 {
        return format!("{bytes} B");
    }
    let mut value = bytes as f64 / 1024.0;
    let mut unit = 0;
    while value >= 1024.0 && unit + 1 < UNITS.len() {
        value /= 1024.0;
        unit += 1;
    }
    format!("{value:.1} {}", UNITS[unit])
}

/// Whether stdout is a terminal, i.e. whether `station run` shows the live view
/// rather than plain lines.
pub fn is_terminal() -> bool {
    io::stdout().is_terminal()
}

/// Leaves raw mode and the alternate screen however the view ends: return, error
/// or unwinding panic. The panic hook that `ratatui::try_init` installs restores
/// the terminal before the panic message is printed, so the message stays readable.
struct RestoreTerminal;

impl Drop for RestoreTerminal {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// Runs the live view until the operator quits or `poll` returns `None` (once
/// the task it watches has ended): takes a fresh snapshot from `poll` and
/// redraws about ten times a second, and hands every other key action to
/// `on_action`, redrawing at once so that a typed key or a pending
/// acknowledgement shows. The keys come as a stream the frame timer races.
pub async fn run_tui_while(
    mut poll: impl FnMut() -> Option<Snapshot>,
    mut on_action: impl FnMut(Action),
) -> io::Result<()> {
    // Before init, so that a half-done init is undone too.
    let _restore = RestoreTerminal;
    let mut terminal = ratatui::try_init()?;
    let mut keys = Keys::default();
    let mut events = EventStream::new();
    let mut frames = tokio::time::interval(FRAME_PERIOD);
    frames.set_missed_tick_behavior(MissedTickBehavior::Delay);
    loop {
        let Some(snap) = poll() else {
            return Ok(());
        };
        terminal.draw(|frame| render(frame, &snap, &keys))?;
        tokio::select! {
            _ = frames.tick() => {}
            event = std::future::poll_fn(|cx| Pin::new(&mut events).poll_next(cx)) => match event {
                Some(Ok(Event::Key(key))) => match keys.on_key(key) {
                    Some(Action::Quit) => return Ok(()),
                    Some(action) => on_action(action),
                    None => {}
                },
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(e),
                None => return Ok(()),
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use common::wire::SequenceReport;
    use ratatui::Terminal;

    use crate::model::snapshot::Recorder;
    use ratatui::backend::TestBackend;
    use ratatui::buffer::Buffer;

    use super::*;

    fn picking() -> Snapshot {
        let mut snap = Snapshot {
            robot_id: "iiwa-1".to_string(),
            edge_alive: true,
            robot_time_s: 12.345,
            fsm_state: "Pick".to_string(),
            outcome: None,
            i_m: true,
            i_f: true,
            i_e: true,
            k_diag: [100.0, 100.0, 1848.0, 20.0, 20.0, 20.0],
            f_ext: [0.5, -1.25, 12.0, 0.0, 0.1, -0.05],
            tcp_pos: [0.6, -0.1, 0.45],
            commanding: true,
            safety: None,
            link: Link {
                state: LinkState::Up,
                rtt_ms: Some(1.23),
                loss_pct: 0.0,
                since_heard_s: Some(0.02),
                state_rate_hz: 100.0,
            },
            recorder: Recorder {
                path: Some("run.mcap".to_string()),
                messages: 1234,
                bytes: 3 * 1024 * 1024 / 2,
                dropped: 0,
                error: None,
            },
            targets: Targets {
                count: 3,
                source: "perception".to_string(),
                age_s: Some(4.25),
            },
            camera: Camera {
                clouds: 4,
                newest_age_s: Some(4.25),
                snapshots_failed: 0,
                last_failure: None,
            },
            params_version: Some(7),
            last_events: Vec::new(),
            pending: None,
            last_ack: None,
            sequence: None,
        };
        snap.push_event(10.0, "Approach -> Pick");
        snap
    }

    fn gave_up() -> Sequence {
        Sequence {
            phase: "gave up".into(),
            over: true,
            removed: 1,
            tasks: 2,
            outcome: Some("no_contact".into()),
            reason: Some("the task ended no_contact, after 3 fresh views".into()),
            steps: vec![
                "task 2 started at t=40.000s".into(),
                "task 2 ended at t=71.500s: no_contact".into(),
            ],
        }
    }

    #[test]
    fn a_give_up_is_shown_in_red_with_its_reason() {
        let mut snap = picking();
        snap.sequence = Some(gave_up());
        for (width, height) in [(100, 30), (80, 24), (60, 8)] {
            let buffer = draw(&snap, width, height);
            let screen = text(&buffer);
            assert!(
                screen.contains("gave up, 1 removed in 2 task(s), outcome no_contact"),
                "{width}×{height}:\n{screen}"
            );
            assert!(screen.contains("gave up: the task ended"), "{screen}");
            assert_eq!(color_of(&buffer, "gave up: the task"), Color::Red);
        }
        let mut running = gave_up();
        running.phase = "running".into();
        running.over = false;
        running.reason = None;
        running.outcome = None;
        snap.sequence = Some(running);
        let screen = text(&draw(&snap, 100, 30));
        assert!(
            screen.contains("sequence running, 1 removed in 2 task(s)"),
            "{screen}"
        );
        assert!(screen.contains("task 2 ended at t=71.500s"), "{screen}");
        assert!(!screen.contains("gave up"), "{screen}");
    }

    #[test]
    fn status_text_says_why_the_sequence_gave_up_and_what_it_did() {
        let mut snap = picking();
        assert!(status_text(&snap).contains("sequence   no station is clearing this scene\n"));
        snap.sequence = Some(gave_up());
        let text = status_text(&snap);
        for needle in [
            "sequence   gave up, 1 removed in 2 task(s), outcome no_contact\n",
            "gave up    the task ended no_contact, after 3 fresh views\n",
            "steps\n  task 2 started at t=40.000s\n  task 2 ended at t=71.500s: no_contact\n",
        ] {
            assert!(text.contains(needle), "{needle:?} not in\n{text}");
        }
    }

    #[test]
    fn a_report_from_the_wire_reads_as_the_operator_sees_it() {
        let report = SequenceReport {
            schema_version: 1,
            stamp_ns: 5,
            phase: common::wire::SequencePhase::GaveUp.into(),
            removed: 1,
            tasks: 2,
            outcome: "no_contact".into(),
            reason: "the task ended no_contact, after 3 fresh views".into(),
            steps: gave_up().steps,
        };
        assert_eq!(Sequence::from(&report), gave_up());
        let looking = SequenceReport {
            phase: common::wire::SequencePhase::Looking.into(),
            outcome: String::new(),
            reason: String::new(),
            ..report
        };
        let seq = Sequence::from(&looking);
        assert_eq!(
            (seq.phase.as_str(), seq.over, seq.outcome, seq.reason),
            ("looking", false, None, None)
        );
    }

    fn draw(snap: &Snapshot, width: u16, height: u16) -> Buffer {
        draw_with(snap, &Keys::default(), width, height)
    }

    fn draw_with(snap: &Snapshot, keys: &Keys, width: u16, height: u16) -> Buffer {
        let mut terminal = Terminal::new(TestBackend::new(width, height)).unwrap();
        terminal.draw(|frame| render(frame, snap, keys)).unwrap();
        terminal.backend().buffer().clone()
    }

    fn lines(buffer: &Buffer) -> Vec<String> {
        let area = buffer.area;
        (0..area.height)
            .map(|y| (0..area.width).map(|x| buffer[(x, y)].symbol()).collect())
            .collect()
    }

    fn text(buffer: &Buffer) -> String {
        lines(buffer).join("\n")
    }

    /// Foreground colour of the first cell of `needle` on screen.
    fn color_of(buffer: &Buffer, needle: &str) -> Color {
        for (y, line) in lines(buffer).iter().enumerate() {
            if let Some(byte) = line.find(needle) {
                let x = line[..byte].chars().count();
                return buffer[(x as u16, y as u16)].fg;
            }
        }
        panic!("{needle:?} not on screen:\n{}", text(buffer));
    }

    #[test]
    fn view_shows_state_gains_wrench_link_recorder_and_keys() {
        let screen = text(&draw(&picking(), 100, 30));
        for needle in [
            "robot iiwa-1",
            " Pick ",
            "t=12.345s",
            "1848.0",
            "100.0",
            "20.0",
            "N/m",
            "Nm/rad",
            "12.00",
            "-1.25",
            "UP",
            "1.2 ms",
            "0.0 %",
            "0.02 s ago",
            "run.mcap",
            "1234 msgs, 1.5 MiB",
            "3 from perception, 4.2 s old",
            "params   v7",
            "Approach -> Pick",
            "s start",
            "p pause",
            "r resume",
            "a abort",
            "q quit",
        ] {
            assert!(
                screen.contains(needle),
                "{needle:?} missing from:\n{screen}"
            );
        }
    }

    #[test]
    fn link_state_is_coloured_by_health() {
        let mut snap = picking();
        assert_eq!(color_of(&draw(&snap, 100, 30), "UP"), Color::Green);
        snap.link.state = LinkState::Degraded;
        assert_eq!(color_of(&draw(&snap, 100, 30), "DEGRADED"), Color::Yellow);
        snap.link = Link {
            state: LinkState::Lost,
            rtt_ms: None,
            since_heard_s: Some(3.5),
            ..snap.link
        };
        let buffer = draw(&snap, 100, 30);
        assert_eq!(color_of(&buffer, "LOST"), Color::Red);
        assert!(text(&buffer).contains("3.50 s ago"));
    }

    #[test]
    fn lamps_light_only_for_set_flags() {
        let mut snap = picking();
        snap.i_f = false;
        snap.i_e = false;
        let buffer = draw(&snap, 100, 30);
        let screen = text(&buffer);
        assert!(screen.contains("● I_m"), "{screen}");
        assert!(screen.contains("○ I_f"), "{screen}");
        assert!(screen.contains("○ I_e"), "{screen}");
        assert_eq!(color_of(&buffer, "● I_m"), Color::Green);
        assert_eq!(color_of(&buffer, "○ I_e"), Color::DarkGray);
    }

    #[test]
    fn footer_shows_the_pending_command_then_its_ack() {
        let mut snap = picking();
        snap.pending = Some("pause".to_string());
        snap.last_ack = Some("start accepted".to_string());
        let buffer = draw(&snap, 100, 30);
        assert_eq!(color_of(&buffer, "awaiting ack: pause"), Color::Yellow);
        assert!(!text(&buffer).contains("start accepted"));
        snap.pending = None;
        snap.last_ack = Some("pause accepted".to_string());
        assert_eq!(
            color_of(&draw(&snap, 100, 30), "ack: pause accepted"),
            Color::Green
        );
    }

    #[test]
    fn trips_outcome_and_recorder_errors_are_shown() {
        let mut snap = picking();
        snap.fsm_state = "SafeHold".to_string();
        snap.outcome = Some("Aborted".to_string());
        snap.safety = Some("force limit 120 N".to_string());
        snap.recorder.error = Some("disk full".to_string());
        snap.edge_alive = false;
        let buffer = draw(&snap, 100, 30);
        let screen = text(&buffer);
        assert!(screen.contains(" SafeHold "), "{screen}");
        assert!(screen.contains("outcome Aborted"), "{screen}");
        assert_eq!(color_of(&buffer, "force limit 120 N"), Color::Red);
        assert_eq!(color_of(&buffer, "error    disk full"), Color::Red);
        assert_eq!(color_of(&buffer, "edge silent"), Color::Red);
    }

    #[test]
    fn events_panel_keeps_the_newest_when_short() {
        let mut snap = picking();
        for i in 0..12 {
            snap.push_event(f64::from(i), format!("event {i}"));
        }
        let screen = text(&draw(&snap, 80, 24));
        assert!(screen.contains("event 11"), "{screen}");
        assert!(!screen.contains("event 0 "), "{screen}");
        assert!(screen.contains(" Pick "), "{screen}");
        assert!(screen.contains("q quit"), "{screen}");
    }

    #[test]
    fn small_terminal_gets_the_compact_view() {
        let mut snap = picking();
        snap.link.state = LinkState::Lost;
        snap.pending = Some("abort".to_string());
        let buffer = draw(&snap, 60, 8);
        let screen = text(&buffer);
        for needle in [
            " Pick ",
            "link LOST",
            "● I_e",
            "awaiting ack: abort",
            "a abort",
            "q quit",
        ] {
            assert!(
                screen.contains(needle),
                "{needle:?} missing from:\n{screen}"
            );
        }
        assert_eq!(color_of(&buffer, "LOST"), Color::Red);
        assert!(text(&draw(&snap, 12, 3)).contains("Pick"));
    }

    #[test]
    fn push_event_keeps_the_last_eight() {
        let mut snap = Snapshot::default();
        for i in 0..20 {
            snap.push_event(f64::from(i), format!("e{i}"));
        }
        let texts: Vec<&str> = snap.last_events.iter().map(|e| e.text.as_str()).collect();
        assert_eq!(
            texts,
            ["e12", "e13", "e14", "e15", "e16", "e17", "e18", "e19"]
        );
    }

    #[test]
    fn plain_line_has_the_essentials_on_one_line() {
        assert_eq!(
            plain_line(&picking()),
            "t=12.345s Pick Im=1 If=1 Ie=1 K=[100 100 1848 20 20 20] F=[0.5 -1.2 12.0 0.0 0.1 -0.1] \
             link=UP rtt=1.2ms loss=0.0% heard=0.02s rec=1234 msgs cam=4"
        );
    }

    #[test]
    fn plain_line_for_a_lost_link_and_a_finished_task() {
        let mut snap = picking();
        snap.link = Link::default();
        snap.recorder.path = None;
        snap.outcome = Some("Success".to_string());
        snap.pending = Some("abort".to_string());
        let line = plain_line(&snap);
        assert!(!line.contains('\n'));
        assert!(
            line.ends_with(
                "link=LOST rtt=- loss=0.0% heard=never rec=off cam=4 outcome=Success pending=abort"
            ),
            "{line}"
        );
    }

    #[test]
    fn status_text_lists_every_part() {
        let text = status_text(&picking());
        for needle in [
            "robot      iiwa-1 (edge alive)\n",
            "time       12.345 s\n",
            "state      Pick\n",
            "flags      I_m=1 I_f=1 I_e=1 commanding=yes\n",
            "K          x=100.0 y=100.0 z=1848.0 rx=20.0 ry=20.0 rz=20.0 (N/m, Nm/rad)\n",
            "F_ext      Fx=0.50 Fy=-1.25 Fz=12.00 Mx=0.00 My=0.10 Mz=-0.05 (N, Nm)\n",
            "link       UP, rtt 1.2 ms, loss 0.0 %, heard 0.02 s ago, state 100 Hz\n",
            "recorder   run.mcap: 1234 msgs, 1.5 MiB\n",
            "targets    3 from perception, 4.2 s old\n",
            "camera     4 clouds, newest frame 4.2 s old\n",
            "params     v7\n",
            "events\n     10.000 s  Approach -> Pick\n",
        ] {
            assert!(text.contains(needle), "{needle:?} missing from:\n{text}");
        }
    }

    #[test]
    fn snapshot_survives_a_json_round_trip() {
        let mut snap = picking();
        snap.safety = Some("joint limit".to_string());
        snap.pending = Some("resume".to_string());
        let json = serde_json::to_string(&snap).unwrap();
        let value: serde_json::Value = serde_json::from_str(&json).unwrap();
        assert_eq!(value["link"]["state"], "UP");
        assert_eq!(value["k_diag"][2], 1848.0);
        assert_eq!(serde_json::from_str::<Snapshot>(&json).unwrap(), snap);
        for (state, name) in [
            (LinkState::Degraded, "\"DEGRADED\""),
            (LinkState::Lost, "\"LOST\""),
        ] {
            assert_eq!(serde_json::to_string(&state).unwrap(), name);
        }
    }

    #[test]
    fn keys_map_to_actions() {
        let press = |code, modifiers| key_action(KeyEvent::new(code, modifiers));
        let none = KeyModifiers::NONE;
        assert_eq!(press(KeyCode::Char('s'), none), Some(Action::Start));
        assert_eq!(press(KeyCode::Char('p'), none), Some(Action::Pause));
        assert_eq!(press(KeyCode::Char('r'), none), Some(Action::Resume));
        assert_eq!(press(KeyCode::Char('a'), none), Some(Action::Abort));
        assert_eq!(press(KeyCode::Char('q'), none), Some(Action::Quit));
        assert_eq!(
            press(KeyCode::Char('A'), KeyModifiers::SHIFT),
            Some(Action::Abort)
        );
        assert_eq!(press(KeyCode::Esc, none), Some(Action::Quit));
        assert_eq!(
            press(KeyCode::Char('c'), KeyModifiers::CONTROL),
            Some(Action::Quit)
        );
        assert_eq!(press(KeyCode::Char('a'), KeyModifiers::CONTROL), None);
        assert_eq!(press(KeyCode::Char('s'), KeyModifiers::ALT), None);
        assert_eq!(press(KeyCode::Char('x'), none), None);
        assert_eq!(press(KeyCode::Enter, none), None);
        let release = KeyEvent::new_with_kind(KeyCode::Char('a'), none, KeyEventKind::Release);
        assert_eq!(key_action(release), None);
    }

    fn type_keys(keys: &mut Keys, text: &str) -> Vec<Option<Action>> {
        text.chars()
            .map(|c| {
                let code = match c {
                    '\n' => KeyCode::Enter,
                    '\x08' => KeyCode::Backspace,
                    '\x1b' => KeyCode::Esc,
                    c => KeyCode::Char(c),
                };
                keys.on_key(KeyEvent::new(code, KeyModifiers::NONE))
            })
            .collect()
    }

    #[test]
    fn d_opens_a_line_for_the_designation_that_enter_sends() {
        let mut keys = Keys::default();
        let actions = type_keys(&mut keys, "d0.75,0.05,0.5x5,0.07");
        assert!(
            actions.iter().all(Option::is_none),
            "typing acts on nothing"
        );
        let screen = text(&draw_with(&picking(), &keys, 100, 30));
        assert!(
            screen.contains(
                "designate near x,y,z[,radius] m (Enter sends, Esc drops): 0.75,0.05,0.55,0.07_"
            ),
            "letters are not typed: {screen}"
        );
        assert!(!screen.contains("q quit"), "the prompt replaces the keys");
        let sent = type_keys(&mut keys, "\n").pop().flatten();
        assert_eq!(
            sent,
            Some(Action::Designate(
                Designation::new([0.75, 0.05, 0.55], 0.07).unwrap()
            ))
        );
        assert_eq!(keys, Keys::default(), "the prompt closes");
        assert_eq!(type_keys(&mut keys, "s"), [Some(Action::Start)]);
    }

    #[test]
    fn a_designation_that_does_not_parse_stays_open_with_the_reason() {
        let mut keys = Keys::default();
        let actions = type_keys(&mut keys, "d0.75,0.05\n");
        assert_eq!(actions.last(), Some(&None));
        for (width, height) in [(100, 30), (60, 8)] {
            let buffer = draw_with(&picking(), &keys, width, height);
            let needle = "\"0.75,0.05\" is not x,y,z";
            assert_eq!(color_of(&buffer, needle), Color::Red, "{}", text(&buffer));
        }
        type_keys(&mut keys, "\x08\x08\x08\x08\x08,0.5\n");
        assert_eq!(
            keys.refused.as_deref(),
            Some("\"0.75,0.5\" is not x,y,z or x,y,z,radius in metres")
        );
        assert_eq!(
            type_keys(&mut keys, "\x1bq"),
            [None, Some(Action::Quit)],
            "Esc drops it"
        );
        assert_eq!(keys, Keys::default());
    }
}
