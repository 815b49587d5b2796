//! The time series and FSM phases of the paper's Fig. 5 and Fig. 6, taken from the
//! logged control cycles.

use common::flight_log as proto;
use common::wire::EventKind;

/// The FSM state whose interval Fig. 6 shows.
pub const PICK: &str = "Pick";

/// Event kinds marked on the figures: what stopped or disturbed the controller.
const MARKED_EVENTS: [EventKind; 2] = [EventKind::SafetyTrip, EventKind::Fault];

#[derive(Debug, thiserror::Error)]
pub enum SeriesError {
    #[error("cycle {cycle}: {field} has {len} values, expected at least {need}")]
    ShortField {
        cycle: u64,
        field: &'static str,
        len: usize,
        need: usize,
    },
}

/// Columns of the plotted quantities, one entry per cycle; times in s from the
/// first cycle.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Traces {
    pub t: Vec<f64>,
    /// External force on the TCP, x y z, N.
    pub f_ext: [Vec<f64>; 3],
    /// ΔX = X_d − X_a, x y z, m.
    pub dx: [Vec<f64>; 3],
    /// Translational diagonal of the Cartesian stiffness K_c, N/m.
    pub k: [Vec<f64>; 3],
    /// The interaction values I_m, I_f, I_e as 0 or 1.
    pub i_m: Vec<f64>,
    pub i_f: Vec<f64>,
    pub i_e: Vec<f64>,
}

/// One stay of the FSM in a state, s.
#[derive(Debug, Clone, PartialEq)]
pub struct Phase {
    pub state: String,
    pub start: f64,
    pub end: f64,
}

/// A logged event drawn on the figures, s.
#[derive(Debug, Clone, PartialEq)]
pub struct Marker {
    pub t: f64,
    pub label: String,
}

fn seconds_since(t_ns: u64, t0_ns: u64) -> f64 {
    (i128::from(t_ns) - i128::from(t0_ns)) as f64 * 1e-9
}

fn xyz(cycle: &proto::Cycle, field: &'static str, v: &[f64]) -> Result<[f64; 3], SeriesError> {
    match v {
        [x, y, z, ..] => Ok([*x, *y, *z]),
        _ => Err(SeriesError::ShortField {
            cycle: cycle.cycle,
            field,
            len: v.len(),
            need: 3,
        }),
    }
}

fn flag(b: bool) -> f64 {
    if b { 1.0 } else { 0.0 }
}

impl Traces {
    pub fn from_cycles(cycles: &[proto::Cycle]) -> Result<Traces, SeriesError> {
        let t0 = cycles.first().map_or(0, |c| c.t_ns);
        let mut traces = Traces::default();
        for c in cycles {
            let f = xyz(c, "f_ext", &c.f_ext)?;
            let x_d = xyz(c, "x_d", &c.x_d)?;
            let x_a = xyz(c, "x_a", &c.x_a)?;
            let k = xyz(c, "k_diag", &c.k_diag)?;
            traces.t.push(seconds_since(c.t_ns, t0));
            for axis in 0..3 {
                traces.f_ext[axis].push(f[axis]);
                traces.dx[axis].push(x_d[axis] - x_a[axis]);
                traces.k[axis].push(k[axis]);
            }
            traces.i_m.push(flag(c.i_m));
            traces.i_f.push(flag(c.i_f));
            traces.i_e.push(flag(c.i_e));
        }
        Ok(traces)
    }

    pub fn len(&self) -> usize {
        self.t.len()
    }

    pub fn is_empty(&self) -> bool {
        self.t.is_empty()
    }

    /// The samples with `start <= t <= end`; times are sorted, as the cycles are.
    pub fn window(&self, start: f64, end: f64) -> Traces {
        let from = self.t.partition_point(|&t| t < start);
        let to = self.t.partition_point(|&t| t <= end).max(from);
        let cut = |v: &Vec<f64>| v[from..to].to_vec();
        Traces {
            t: cut(&self.t),
            f_ext: self.f_ext.each_ref().map(cut),
            dx: self.dx.each_ref().map(cut),
            k: self.k.each_ref().map(cut),
            i_m: cut(&self.i_m),
            i_f: cut(&self.i_f),
            i_e: cut(&self.i_e),
        }
    }
}

/// The FSM's stays in its states, in order: a phase ends where the next begins, the
/// last one at the last cycle.
pub fn phases(cycles: &[proto::Cycle]) -> Vec<Phase> {
    let t0 = cycles.first().map_or(0, |c| c.t_ns);
    let mut phases: Vec<Phase> = Vec::new();
    for c in cycles {
        let t = seconds_since(c.t_ns, t0);
        match phases.last_mut() {
            Some(last) if last.state == c.state => last.end = t,
            _ => {
                if let Some(last) = phases.last_mut() {
                    last.end = t;
                }
                phases.push(Phase {
                    state: c.state.clone(),
                    start: t,
                    end: t,
                });
            }
        }
    }
    phases
}

/// The first stay in `state`, if the FSM reached it.
pub fn first_phase<'a>(phases: &'a [Phase], state: &str) -> Option<&'a Phase> {
    phases.iter().find(|p| p.state == state)
}

/// Safety trips and faults, on the cycles' time axis.
pub fn markers(events: &[proto::Event], cycles: &[proto::Cycle]) -> Vec<Marker> {
    let t0 = cycles.first().map_or(0, |c| c.t_ns);
    events
        .iter()
        .filter(|e| MARKED_EVENTS.contains(&e.kind()))
        .map(|e| Marker {
            t: seconds_since(e.t_ns, t0),
            label: e.kind().word().to_owned(),
        })
        .collect()
}

/// At most `2 * buckets` points of `(t, y)` that keep each bucket's minimum and
/// maximum, so peaks and switching edges survive where plain striding would drop
/// them. Buckets split the samples by index: the cycles come at a steady rate.
pub fn decimate(t: &[f64], y: &[f64], buckets: usize) -> Vec<(f64, f64)> {
    let n = t.len().min(y.len());
    if buckets == 0 || n <= 2 * buckets {
        return t.iter().copied().zip(y.iter().copied()).take(n).collect();
    }
    let mut points = Vec::with_capacity(2 * buckets);
    for b in 0..buckets {
        let (from, to) = (b * n / buckets, (b + 1) * n / buckets);
        let bucket = &y[from..to];
        let (mut lo, mut hi) = (0, 0);
        for (i, &v) in bucket.iter().enumerate() {
            if v < bucket[lo] {
                lo = i;
            }
            if v > bucket[hi] {
                hi = i;
            }
        }
        let (first, second) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        points.push((t[from + first], y[from + first]));
        if second != first {
            points.push((t[from + second], y[from + second]));
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cycle(i: u64, state: &str, k_z: f64) -> proto::Cycle {
        proto::Cycle {
            cycle: i,
            t_ns: 5_000_000_000 + i * 1_000_000,
            f_ext: vec![1.0, 2.0, -3.0 * i as f64, 0.0, 0.0, 0.0],
            x_d: vec![0.5, 0.0, 0.3 + 0.001 * i as f64, 0.0, 0.0, 0.0, 1.0],
            x_a: vec![0.5, 0.01, 0.3, 0.0, 0.0, 0.0, 1.0],
            k_diag: vec![100.0, 100.0, k_z, 20.0, 20.0, 20.0],
            i_m: state == PICK,
            i_f: true,
            i_e: state == PICK,
            state: state.to_string(),
            ..Default::default()
        }
    }

    fn run() -> Vec<proto::Cycle> {
        let states = [("Grasp", 3), ("Pick", 4), ("Hold", 2), ("Pick", 2)];
        let mut cycles = Vec::new();
        for (state, n) in states {
            for _ in 0..n {
                let i = cycles.len() as u64;
                cycles.push(cycle(i, state, 100.0 + 10.0 * i as f64));
            }
        }
        cycles
    }

    #[test]
    fn traces_are_relative_to_the_first_cycle() {
        let traces = Traces::from_cycles(&run()).unwrap();
        assert_eq!(traces.len(), 11);
        assert_eq!(traces.t[0], 0.0);
        assert!((traces.t[10] - 0.010).abs() < 1e-12);
        assert_eq!(traces.f_ext[2][4], -12.0);
        assert!((traces.dx[1][0] + 0.01).abs() < 1e-12);
        assert!((traces.dx[2][5] - 0.005).abs() < 1e-12);
        assert_eq!(traces.k[2][3], 130.0);
        assert_eq!(traces.k[0][3], 100.0);
        assert_eq!(traces.i_m[..4], [0.0, 0.0, 0.0, 1.0]);
        assert_eq!(traces.i_f, vec![1.0; 11]);
    }

    #[test]
    fn a_short_vector_names_its_cycle_and_field() {
        let mut cycles = run();
        cycles[6].k_diag.truncate(2);
        let err = Traces::from_cycles(&cycles).unwrap_err();
        assert_eq!(
            err.to_string(),
            "cycle 6: k_diag has 2 values, expected at least 3"
        );
    }

    #[test]
    fn phases_follow_state_changes() {
        let phases = phases(&run());
        let names: Vec<&str> = phases.iter().map(|p| p.state.as_str()).collect();
        assert_eq!(names, ["Grasp", "Pick", "Hold", "Pick"]);
        let bounds: Vec<(f64, f64)> = phases
            .iter()
            .map(|p| ((p.start * 1e3).round(), (p.end * 1e3).round()))
            .collect();
        assert_eq!(bounds, [(0.0, 3.0), (3.0, 7.0), (7.0, 9.0), (9.0, 10.0)]);
    }

    #[test]
    fn the_pick_window_is_the_first_pick() {
        let cycles = run();
        let traces = Traces::from_cycles(&cycles).unwrap();
        let phases = phases(&cycles);
        let pick = first_phase(&phases, PICK).unwrap();
        assert_eq!(*pick, phases[1]);
        let window = traces.window(pick.start, pick.end);
        // Cycles 3..=7: the four Pick cycles and the first of Hold, where Pick ends.
        assert_eq!(window.k[2], [130.0, 140.0, 150.0, 160.0, 170.0]);
        assert_eq!(window.len(), 5);
        assert!(first_phase(&phases, "PlaceDown").is_none());
        assert!(traces.window(20.0, 30.0).is_empty());
    }

    #[test]
    fn markers_keep_trips_and_faults_only() {
        let cycles = run();
        let event = |kind: EventKind, t_ns| proto::Event {
            t_ns,
            kind: kind as i32,
            ..Default::default()
        };
        let events = [
            event(EventKind::State, 5_003_000_000),
            event(EventKind::SafetyTrip, 5_008_000_000),
            event(EventKind::Fault, 5_009_500_000),
        ];
        let marks = markers(&events, &cycles);
        assert_eq!(marks.len(), 2);
        assert_eq!(marks[0].label, "safety_trip");
        assert!((marks[0].t - 0.008).abs() < 1e-12);
        assert!((marks[1].t - 0.0095).abs() < 1e-12);
    }

    #[test]
    fn decimation_keeps_extremes_and_order() {
        let t: Vec<f64> = (0..10_000).map(|i| i as f64 * 1e-3).collect();
        let mut y = vec![0.0; 10_000];
        y[1234] = 5.0;
        y[7777] = -2.0;
        let points = decimate(&t, &y, 100);
        assert!(points.len() <= 200);
        assert!(points.windows(2).all(|w| w[0].0 < w[1].0));
        assert!(points.contains(&(t[1234], 5.0)));
        assert!(points.contains(&(t[7777], -2.0)));
        assert_eq!(points[0].0, 0.0);
    }

    #[test]
    fn short_series_are_not_decimated() {
        let t = [0.0, 1.0, 2.0];
        let y = [3.0, 4.0, 5.0];
        assert_eq!(
            decimate(&t, &y, 10),
            vec![(0.0, 3.0), (1.0, 4.0), (2.0, 5.0)]
        );
    }
}
