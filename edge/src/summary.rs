//! The run summary (`edge run --summary-json FILE`): the figures the paper reports,
//! accumulated cycle by cycle from the controller's records, plus the loop's timing
//! and link counters.

use serde::Serialize;

use crate::cycle::{CycleRecord, FsmState};
use crate::runtime::histogram::Histogram;

/// What the summary needs of one cycle.
#[derive(Debug, Clone, Copy)]
pub struct Observation {
    pub t_ns: u64,
    pub state: FsmState,
    pub k_diag: [f64; 6],
    pub f_ext: [f64; 6],
    pub x_d: [f64; 3],
    pub x_a: [f64; 3],
}

impl From<&CycleRecord> for Observation {
    fn from(r: &CycleRecord) -> Self {
        Observation {
            t_ns: r.t_ns,
            state: r.state,
            k_diag: r.k_diag,
            f_ext: r.f_ext,
            x_d: [r.x_d[0], r.x_d[1], r.x_d[2]],
            x_a: [r.x_a[0], r.x_a[1], r.x_a[2]],
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct StateSpan {
    pub name: String,
    /// s since the first cycle.
    pub t_start: f64,
    pub t_end: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Percentiles {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
}

impl Percentiles {
    /// From a histogram of nanoseconds, in microseconds.
    pub fn micros(h: &Histogram) -> Self {
        let us = |p| h.percentile(p) as f64 / 1000.0;
        Percentiles {
            p50: us(0.5),
            p99: us(0.99),
            p999: us(0.999),
        }
    }
}

/// Counters of the FRI loop over the run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct LoopCounters {
    pub cycles: u64,
    pub answers: u64,
    pub late_answers: u64,
    pub missed_cycles: u64,
    pub malformed: u64,
    /// Records the recorder could not take in time (the RT thread never waits).
    pub dropped_records: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Summary {
    pub outcome: String,
    pub states: Vec<StateSpan>,
    /// N/m; null when Pick was never reached.
    pub kz_max_pick: Option<f64>,
    pub kz_end_place: Option<f64>,
    pub k_change_hold: Option<f64>,
    /// N.
    pub peak_force_place: Option<f64>,
    /// m.
    pub tracking_error_pick_max: Option<f64>,
    pub step_time_us: Percentiles,
    pub answer_latency_us: Percentiles,
    pub late_answers: u64,
    /// Null when the counting allocator is not installed.
    pub allocations_in_step: Option<u64>,
    pub counters: LoopCounters,
}

/// Accumulates the summary figures; feed it every cycle in order.
#[derive(Debug, Clone, Default)]
pub struct SummaryBuilder {
    t0_ns: Option<u64>,
    states: Vec<StateSpan>,
    kz_max_pick: Option<f64>,
    kz_end_place: Option<f64>,
    hold_k_range: Option<([f64; 6], [f64; 6])>,
    peak_force_place: Option<f64>,
    tracking_error_pick_max: Option<f64>,
}

fn max_into(slot: &mut Option<f64>, value: f64) {
    *slot = Some(slot.map_or(value, |m| m.max(value)));
}

fn norm3(v: &[f64]) -> f64 {
    v.iter().take(3).map(|x| x * x).sum::<f64>().sqrt()
}

impl SummaryBuilder {
    pub fn observe(&mut self, o: &Observation) {
        let t0 = *self.t0_ns.get_or_insert(o.t_ns);
        let t = o.t_ns.saturating_sub(t0) as f64 * 1e-9;
        match self.states.last_mut() {
            Some(span) if span.name == o.state.name() => span.t_end = t,
            _ => self.states.push(StateSpan {
                name: o.state.name().to_string(),
                t_start: t,
                t_end: t,
            }),
        }
        let kz = o.k_diag[2];
        if o.state == FsmState::Pick {
            max_into(&mut self.kz_max_pick, kz);
            let error: [f64; 3] = std::array::from_fn(|i| o.x_d[i] - o.x_a[i]);
            max_into(&mut self.tracking_error_pick_max, norm3(&error));
        } else if o.state == FsmState::Hold {
            let (lo, hi) = self.hold_k_range.get_or_insert((o.k_diag, o.k_diag));
            for i in 0..6 {
                lo[i] = lo[i].min(o.k_diag[i]);
                hi[i] = hi[i].max(o.k_diag[i]);
            }
        } else if o.state == FsmState::PlaceDown {
            self.kz_end_place = Some(kz);
            max_into(&mut self.peak_force_place, norm3(&o.f_ext));
        }
    }

    pub fn finish(
        self,
        outcome: String,
        step_time: &Histogram,
        answer_latency: &Histogram,
        allocations_in_step: Option<u64>,
        counters: LoopCounters,
    ) -> Summary {
        let k_change_hold = self
            .hold_k_range
            .map(|(lo, hi)| (0..6).map(|i| hi[i] - lo[i]).fold(0.0_f64, |a, b| a.max(b)));
        Summary {
            outcome,
            states: self.states,
            kz_max_pick: self.kz_max_pick,
            kz_end_place: self.kz_end_place,
            k_change_hold,
            peak_force_place: self.peak_force_place,
            tracking_error_pick_max: self.tracking_error_pick_max,
            step_time_us: Percentiles::micros(step_time),
            answer_latency_us: Percentiles::micros(answer_latency),
            late_answers: counters.late_answers,
            allocations_in_step,
            counters,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(t_ms: u64, state: FsmState, kz: f64, fz: f64, err: f64) -> Observation {
        Observation {
            t_ns: 5_000_000_000 + t_ms * 1_000_000,
            state,
            k_diag: [100.0, 100.0, kz, 20.0, 20.0, 20.0],
            f_ext: [0.0, 0.0, fz, 0.0, 0.0, 9.0],
            x_d: [0.5, 0.0, 0.3],
            x_a: [0.5, 0.0, 0.3 - err],
        }
    }

    #[test]
    fn figures_come_from_their_phases() {
        let mut b = SummaryBuilder::default();
        let run = [
            obs(0, FsmState::Reach, 100.0, 50.0, 0.2),
            obs(1, FsmState::Pick, 100.0, 0.0, 0.01),
            obs(2, FsmState::Pick, 1900.0, 0.0, 0.03),
            obs(3, FsmState::Hold, 1900.0, 5.0, 0.0),
            obs(4, FsmState::Hold, 1900.5, 5.0, 0.0),
            obs(5, FsmState::PlaceDown, 800.0, -12.0, 0.0),
            obs(6, FsmState::PlaceDown, 100.0, 3.0, 0.0),
            obs(7, FsmState::Homing, 100.0, 99.0, 0.5),
        ];
        for o in &run {
            b.observe(o);
        }
        let s = b.finish(
            "done".into(),
            &Histogram::new(),
            &Histogram::new(),
            Some(0),
            LoopCounters::default(),
        );
        assert_eq!(s.kz_max_pick, Some(1900.0));
        assert_eq!(s.kz_end_place, Some(100.0));
        assert_eq!(s.k_change_hold, Some(0.5));
        assert_eq!(s.peak_force_place, Some(12.0));
        assert!((s.tracking_error_pick_max.unwrap() - 0.03).abs() < 1e-12);
        let names: Vec<_> = s.states.iter().map(|s| s.name.as_str()).collect();
        assert_eq!(names, ["Reach", "Pick", "Hold", "PlaceDown", "Homing"]);
        assert_eq!(s.states[1].t_start, 0.001);
        assert_eq!(s.states[1].t_end, 0.002);
    }

    #[test]
    fn figures_of_phases_never_reached_are_absent() {
        let mut b = SummaryBuilder::default();
        b.observe(&obs(0, FsmState::Reach, 100.0, 0.0, 0.0));
        let s = b.finish(
            "reach timeout".into(),
            &Histogram::new(),
            &Histogram::new(),
            None,
            LoopCounters::default(),
        );
        assert_eq!(s.kz_max_pick, None);
        assert_eq!(s.k_change_hold, None);
        assert_eq!(s.peak_force_place, None);
    }
}
