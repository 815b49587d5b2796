//! The campaign's figures from its trial lines: success with its Wilson 95 %
//! interval and the failures by cause per controller, median and p95 of every
//! metric, and the paired comparison of self-tuning against each baseline over
//! the same worlds. Pure: trials in, numbers and text out.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use super::trial::TrialResult;

/// z of a two-sided 95 % interval.
const Z95: f64 = 1.959_963_984_540_054;

/// Wilson score interval of `successes` in `n` at 95 %.
pub fn wilson(successes: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let n = n as f64;
    let p = successes as f64 / n;
    let z2 = Z95 * Z95;
    let centre = (p + z2 / (2.0 * n)) / (1.0 + z2 / n);
    let half = Z95 / (1.0 + z2 / n) * (p * (1.0 - p) / n + z2 / (4.0 * n * n)).sqrt();
    // The interval holds p; rounding would put an all-success run's upper end
    // a hair below 1.
    [(centre - half).clamp(0.0, p), (centre + half).clamp(p, 1.0)]
}

/// Nearest-rank quantile of sorted values.
fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// Median by averaging the middle two of an even count.
fn median(sorted: &[f64]) -> Option<f64> {
    let n = sorted.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(sorted[n / 2]),
        _ => Some(0.5 * (sorted[n / 2 - 1] + sorted[n / 2])),
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Spread {
    pub n: usize,
    pub median: Option<f64>,
    pub p95: Option<f64>,
}

fn spread(mut values: Vec<f64>) -> Spread {
    values.retain(|v| v.is_finite());
    values.sort_by(f64::total_cmp);
    Spread {
        n: values.len(),
        median: median(&values),
        p95: quantile(&values, 0.95),
    }
}

/// A metric as the table shows it: a name, a unit, a scale to that unit.
pub struct Metric {
    pub key: &'static str,
    pub label: &'static str,
    pub unit: &'static str,
    pub scale: f64,
    pub value: fn(&TrialResult) -> Option<f64>,
}

pub const METRICS: &[Metric] = &[
    Metric {
        key: "tracking_error_pick",
        label: "track Pick",
        unit: "mm",
        scale: 1e3,
        value: |t| t.tracking_error_pick_m,
    },
    Metric {
        key: "peak_force_place",
        label: "peak F PD",
        unit: "N",
        scale: 1.0,
        value: |t| t.peak_force_place_n,
    },
    Metric {
        key: "contact_force_place",
        label: "contact F",
        unit: "N",
        scale: 1.0,
        value: |t| t.contact_force_place_n,
    },
    Metric {
        key: "max_force",
        label: "max F",
        unit: "N",
        scale: 1.0,
        value: |t| t.max_force_n,
    },
    Metric {
        key: "kz_end_pick",
        label: "Kz Pick",
        unit: "N/m",
        scale: 1.0,
        value: |t| t.kz_end_pick,
    },
    Metric {
        key: "kz_end_place",
        label: "Kz PD",
        unit: "N/m",
        scale: 1.0,
        value: |t| t.kz_end_place,
    },
    Metric {
        key: "adjust_travel",
        label: "Adjust",
        unit: "mm",
        scale: 1e3,
        value: |t| t.adjust_travel_m,
    },
    Metric {
        key: "perceptions",
        label: "views",
        unit: "",
        scale: 1.0,
        value: |t| Some(f64::from(t.perceptions)),
    },
    Metric {
        key: "robot_time",
        label: "time",
        unit: "s",
        scale: 1.0,
        value: |t| Some(t.robot_time_s),
    },
    Metric {
        key: "late_answers",
        label: "late",
        unit: "",
        scale: 1.0,
        value: |t| Some(t.late_answers as f64),
    },
    Metric {
        key: "missed_cycles",
        label: "missed",
        unit: "",
        scale: 1.0,
        value: |t| Some(t.missed_cycles as f64),
    },
];

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ControllerFigures {
    pub controller: String,
    pub trials: usize,
    pub successes: usize,
    pub success_rate: f64,
    pub wilson95: [f64; 2],
    /// Failures per cause, most frequent first, with the trials they happened in.
    pub causes: Vec<Cause>,
    /// In the table's units.
    pub metrics: BTreeMap<String, Spread>,
    /// Robot time per FSM state, median over trials, s.
    pub phase_s: BTreeMap<String, Spread>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Cause {
    /// The outcome word and, where one, the FSM state it ended in.
    pub cause: String,
    pub count: usize,
    pub trials: Vec<u64>,
}

/// Self-tuning against one baseline on the worlds both ran.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Paired {
    pub baseline: String,
    pub worlds: usize,
    /// Success rate of self-tuning minus the baseline's, with a 95 % interval
    /// from the discordant pairs.
    pub success_difference: f64,
    pub success_difference_95: [f64; 2],
    /// Worlds only self-tuning cleared, and only the baseline cleared.
    pub only_selftune: usize,
    pub only_baseline: usize,
    /// Median over the worlds where both have the figure of (self-tuning −
    /// baseline), in the table's units.
    pub tracking_error_difference: Spread,
    pub contact_force_difference: Spread,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub controllers: Vec<ControllerFigures>,
    pub paired: Vec<Paired>,
}

fn cause_of(t: &TrialResult) -> String {
    match &t.failed_in {
        Some(state) => format!("{} in {state}", t.cause),
        None => t.cause.clone(),
    }
}

/// The figures of `trials`, controllers in the order of `order`.
pub fn report(trials: &[TrialResult], order: &[String]) -> Report {
    let controllers: Vec<ControllerFigures> = order
        .iter()
        .map(|name| {
            let mine: Vec<&TrialResult> = trials.iter().filter(|t| &t.controller == name).collect();
            let successes = mine.iter().filter(|t| t.success).count();
            let mut causes: BTreeMap<String, Vec<u64>> = BTreeMap::new();
            for t in mine.iter().filter(|t| !t.success) {
                causes.entry(cause_of(t)).or_default().push(t.trial);
            }
            let mut causes: Vec<Cause> = causes
                .into_iter()
                .map(|(cause, mut trials)| {
                    trials.sort_unstable();
                    Cause {
                        cause,
                        count: trials.len(),
                        trials,
                    }
                })
                .collect();
            causes.sort_by(|a, b| b.count.cmp(&a.count).then(a.cause.cmp(&b.cause)));
            let metrics = METRICS
                .iter()
                .map(|m| {
                    let values = mine
                        .iter()
                        .filter_map(|t| (m.value)(t))
                        .map(|v| v * m.scale)
                        .collect();
                    (m.key.to_owned(), spread(values))
                })
                .collect();
            let mut phases: BTreeMap<String, Vec<f64>> = BTreeMap::new();
            for t in &mine {
                for (k, v) in &t.phase_s {
                    phases.entry(k.clone()).or_default().push(*v);
                }
            }
            ControllerFigures {
                controller: name.clone(),
                trials: mine.len(),
                successes,
                success_rate: if mine.is_empty() {
                    0.0
                } else {
                    successes as f64 / mine.len() as f64
                },
                wilson95: wilson(successes, mine.len()),
                causes,
                metrics,
                phase_s: phases.into_iter().map(|(k, v)| (k, spread(v))).collect(),
            }
        })
        .collect();
    let paired = if order.iter().any(|c| c == "selftune") {
        order
            .iter()
            .filter(|c| *c != "selftune")
            .map(|baseline| paired(trials, baseline))
            .collect()
    } else {
        Vec::new()
    };
    Report {
        controllers,
        paired,
    }
}

fn paired(trials: &[TrialResult], baseline: &str) -> Paired {
    let of = |name: &str| -> BTreeMap<u64, &TrialResult> {
        trials
            .iter()
            .filter(|t| t.controller == name)
            .map(|t| (t.trial, t))
            .collect()
    };
    let (tuned, base) = (of("selftune"), of(baseline));
    let pairs: Vec<(&TrialResult, &TrialResult)> = tuned
        .iter()
        .filter_map(|(k, a)| base.get(k).map(|b| (*a, *b)))
        .collect();
    let n = pairs.len();
    let only_selftune = pairs
        .iter()
        .filter(|(a, b)| a.success && !b.success)
        .count();
    let only_baseline = pairs
        .iter()
        .filter(|(a, b)| !a.success && b.success)
        .count();
    let (d, interval) = if n == 0 {
        (0.0, [0.0, 0.0])
    } else {
        let nf = n as f64;
        let (b, c) = (only_selftune as f64, only_baseline as f64);
        let d = (b - c) / nf;
        let se = ((b + c) - (b - c).powi(2) / nf).max(0.0).sqrt() / nf;
        (d, [d - Z95 * se, d + Z95 * se])
    };
    let difference = |f: fn(&TrialResult) -> Option<f64>, scale: f64| {
        spread(
            pairs
                .iter()
                .filter_map(|(a, b)| Some((f(a)? - f(b)?) * scale))
                .collect(),
        )
    };
    Paired {
        baseline: baseline.to_owned(),
        worlds: n,
        success_difference: d,
        success_difference_95: interval,
        only_selftune,
        only_baseline,
        tracking_error_difference: difference(|t| t.tracking_error_pick_m, 1e3),
        contact_force_difference: difference(|t| t.contact_force_place_n, 1.0),
    }
}

fn number(v: Option<f64>) -> String {
    match v {
        None => "-".into(),
        Some(v) if v.abs() >= 100.0 => format!("{v:.0}"),
        Some(v) if v.abs() >= 10.0 => format!("{v:.1}"),
        Some(v) => format!("{v:.2}"),
    }
}

/// The tables `eval` prints.
pub fn text(report: &Report) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "{:<12} {:>6} {:>8} {:>15}  failures by cause (trial)",
        "controller", "trials", "success", "Wilson 95 %"
    );
    for c in &report.controllers {
        let causes: Vec<String> = c
            .causes
            .iter()
            .map(|k| format!("{} {} (#{})", k.cause, k.count, k.trials[0]))
            .collect();
        let _ = writeln!(
            out,
            "{:<12} {:>6} {:>7.1}% {:>6.1}–{:<6.1}%  {}",
            c.controller,
            c.trials,
            100.0 * c.success_rate,
            100.0 * c.wilson95[0],
            100.0 * c.wilson95[1],
            if causes.is_empty() {
                "-".to_owned()
            } else {
                causes.join(", ")
            }
        );
    }
    let _ = writeln!(out, "\nmedian / p95 per trial");
    let _ = write!(out, "{:<12}", "controller");
    for m in METRICS {
        let head = if m.unit.is_empty() {
            m.label.to_owned()
        } else {
            format!("{} {}", m.label, m.unit)
        };
        let _ = write!(out, " {head:>15}");
    }
    let _ = writeln!(out);
    for c in &report.controllers {
        let _ = write!(out, "{:<12}", c.controller);
        for m in METRICS {
            let s = &c.metrics[m.key];
            let cell = format!("{}/{}", number(s.median), number(s.p95));
            let _ = write!(out, " {cell:>15}");
        }
        let _ = writeln!(out);
    }
    if !report.paired.is_empty() {
        let _ = writeln!(
            out,
            "\nself-tuning against each baseline, same worlds (self-tuning − baseline)"
        );
        let _ = writeln!(
            out,
            "{:<12} {:>6} {:>22} {:>13} {:>22} {:>22}",
            "baseline",
            "worlds",
            "success (95 %)",
            "only st/base",
            "track Pick mm (med,n)",
            "contact F N (med,n)"
        );
        for p in &report.paired {
            let _ = writeln!(
                out,
                "{:<12} {:>6} {:>22} {:>13} {:>22} {:>22}",
                p.baseline,
                p.worlds,
                format!(
                    "{:+.1} pp ({:+.1}, {:+.1})",
                    100.0 * p.success_difference,
                    100.0 * p.success_difference_95[0],
                    100.0 * p.success_difference_95[1]
                ),
                format!("{}/{}", p.only_selftune, p.only_baseline),
                format!(
                    "{} ({})",
                    number(p.tracking_error_difference.median),
                    p.tracking_error_difference.n
                ),
                format!(
                    "{} ({})",
                    number(p.contact_force_difference.median),
                    p.contact_force_difference.n
                ),
            );
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_matches_the_textbook_values() {
        // 81 of 100: 0.7222 .. 0.8749 (Wilson 1927, as tabulated by Newcombe 1998).
        let [lo, hi] = wilson(81, 100);
        assert!(
            (lo - 0.7222).abs() < 5e-4 && (hi - 0.8749).abs() < 5e-4,
            "{lo} {hi}"
        );
        let [lo, hi] = wilson(0, 10);
        assert!(lo == 0.0 && (hi - 0.2775).abs() < 5e-4, "{hi}");
        let [lo, hi] = wilson(10, 10);
        assert!(hi == 1.0 && (lo - 0.7225).abs() < 5e-4, "{lo} {hi}");
    }

    #[test]
    fn quantiles_are_nearest_rank_and_the_median_averages() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(quantile(&v, 0.95), Some(19.0));
        assert_eq!(median(&v), Some(10.5));
        assert_eq!(median(&[3.0]), Some(3.0));
        assert_eq!(median(&[]), None);
    }
}
