//! The run summary (`edge run --summary-json FILE`): the figures the paper reports,
//! accumulated cycle by cycle from the controller's records, plus the loop's timing
//! and link counters.

use common::priority::RtGranted;
use std::collections::BTreeMap;

use serde::Serialize;

use crate::core::cycle::CycleRecord;
use crate::core::events::{Event, FsmState};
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
    pub q: [f64; 7],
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
            q: r.q,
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
    /// Monitoring messages stating another send period than `fri.send_period_ms`.
    pub other_period: u64,
    /// Datagrams from another sender than `fri.controller`, dropped unanswered.
    pub foreign: u64,
}

/// The figures of one task (one stick), from leaving Idle to its end.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct TaskSummary {
    /// "done" or the failure; None when the run ended first.
    pub outcome: Option<String>,
    /// Where a failure was decided: the state the first failure arrow left.
    pub failed_in: Option<String>,
    /// Robot time, s.
    pub started_s: f64,
    pub ended_s: Option<f64>,
    /// Robot time per FSM state, s.
    pub phase_s: BTreeMap<String, f64>,
    /// N/m
    pub kz_max_pick: Option<f64>,
    pub kz_end_pick: Option<f64>,
    pub kz_end_place: Option<f64>,
    /// Largest change of any K_c diagonal entry during Hold.
    pub k_change_hold: Option<f64>,
    /// Swing (max − min) of |F_ext| during Hold, N: what pushed the arm there.
    pub force_swing_hold: Option<f64>,
    /// Largest |X_d − X_a| in Pick, m.
    pub tracking_error_pick_max: Option<f64>,
    /// Largest |F_ext| in Place Down, N (the hanging weight included).
    pub peak_force_place: Option<f64>,
    /// Largest rise of F_z over the hanging weight in Place Down, N: what the
    /// ground contact pressed on the hand.
    pub contact_force_place: Option<f64>,
    /// Largest |F_ext| over the task, N.
    pub max_force: Option<f64>,
    /// How far X_d advanced in Adjust, m.
    pub adjust_travel: Option<f64>,
    /// Largest change of F_ext (low-passed at 5 Hz) in Adjust from its value
    /// when Adjust began, N: how hard the touch search pressed on what it found.
    pub adjust_force: Option<f64>,
    /// Per joint, the least distance to its position limit over the task, rad.
    pub joint_clearance: Option<[f64; 7]>,
}

/// The largest torque of each joint over a run's commanding cycles, Nm: what
/// the controller computed and what was sent, which differ only when the run
/// scales its torques (`edge run --torque-scale`) or withholds them (`--dry-run`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TorquePeaks {
    /// Share of the computed torque that was sent.
    pub scale: f64,
    pub computed_max_nm: [f64; 7],
    pub commanded_max_nm: [f64; 7],
}

impl TorquePeaks {
    pub fn observe(&mut self, computed: &[f64; 7], commanded: &[f64; 7]) {
        for j in 0..7 {
            self.computed_max_nm[j] = self.computed_max_nm[j].max(computed[j].abs());
            self.commanded_max_nm[j] = self.commanded_max_nm[j].max(commanded[j].abs());
        }
    }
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
    /// Per joint, the least distance to its position limit over the run, rad.
    pub joint_clearance: Option<[f64; 7]>,
    /// One entry per task the run started, in order.
    pub tasks: Vec<TaskSummary>,
    pub step_time_us: Percentiles,
    pub answer_latency_us: Percentiles,
    pub late_answers: u64,
    /// Null when the counting allocator is not installed.
    pub allocations_in_step: Option<u64>,
    pub counters: LoopCounters,
    /// The largest torques the controller computed and the robot was sent.
    pub torques: TorquePeaks,
    /// What the host granted the FRI loop's thread; null in lockstep, where
    /// no thread of its own runs it.
    pub rt: Option<RtGranted>,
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
    /// The joints' position limits, rad; without them no clearance is kept.
    position_limits: Option<[f64; 7]>,
    joint_clearance: Option<[f64; 7]>,
    tasks: Vec<TaskSummary>,
    task: Option<TaskBuilder>,
}

/// How long the hanging weight is averaged at the start of Place Down, s.
const HANGING_WINDOW_S: f64 = 0.5;

/// The task under way.
#[derive(Debug, Clone, Default)]
struct TaskBuilder {
    figures: TaskSummary,
    last: Option<(u64, FsmState)>,
    hold_k: Option<([f64; 6], [f64; 6])>,
    hold_force: Option<(f64, f64)>,
    place_since_ns: Option<u64>,
    hanging: (f64, u32),
    adjust_from: Option<[f64; 3]>,
    /// F_ext when Adjust began and F_ext low-passed since: the search's contact
    /// force is the change of the one from the other.
    adjust_force_from: Option<([f64; 3], [f64; 3])>,
    last_adjust_ns: Option<u64>,
}

/// Low-pass on F_ext for the Adjust contact force, Hz: the single-cycle
/// estimate's noise (several N at the wrist) is not a force on the stick.
const ADJUST_FORCE_FILTER_HZ: f64 = 5.0;

/// The task FSM's successful arrows: any other transition is a failure arrow.
fn nominal(from: FsmState, to: FsmState) -> bool {
    use FsmState::*;
    matches!(
        (from, to),
        (Idle, Homing)
            | (Homing, Reach)
            | (Reach, Adjust)
            | (Reach, Grasp)
            | (Adjust, Grasp)
            | (Grasp, Pick)
            | (Pick, Hold)
            | (Pick, MoveAway)
            | (Hold, MoveAway)
            | (MoveAway, PlaceDown)
            | (PlaceDown, Ungrasp)
            | (Ungrasp, Homing)
            | (Homing, Idle)
    )
}

/// Lowers each joint's clearance to what `q` leaves it.
fn clearance_into(slot: &mut Option<[f64; 7]>, limits: &[f64; 7], q: &[f64; 7]) {
    let now: [f64; 7] = std::array::from_fn(|i| limits[i] - q[i].abs());
    let least = slot.get_or_insert(now);
    for i in 0..7 {
        least[i] = least[i].min(now[i]);
    }
}

impl TaskBuilder {
    fn observe(&mut self, o: &Observation, limits: Option<&[f64; 7]>) {
        let f = &mut self.figures;
        if let Some(limits) = limits {
            clearance_into(&mut f.joint_clearance, limits, &o.q);
        }
        if let Some((t_prev, state)) = self.last {
            *f.phase_s.entry(state.name().to_owned()).or_default() +=
                o.t_ns.saturating_sub(t_prev) as f64 * 1e-9;
            if state == FsmState::Adjust
                && o.state != FsmState::Adjust
                && let Some(from) = self.adjust_from.take()
            {
                self.adjust_force_from = None;
                self.last_adjust_ns = None;
                let travel = norm3(&std::array::from_fn::<f64, 3, _>(|i| o.x_d[i] - from[i]));
                f.adjust_travel = Some(f.adjust_travel.unwrap_or(0.0) + travel);
            }
        }
        self.last = Some((o.t_ns, o.state));
        let force = norm3(&o.f_ext);
        max_into(&mut f.max_force, force);
        let kz = o.k_diag[2];
        match o.state {
            FsmState::Adjust => {
                self.adjust_from.get_or_insert(o.x_d);
                let dt = self
                    .last_adjust_ns
                    .map_or(0.0, |t| o.t_ns.saturating_sub(t) as f64 * 1e-9);
                self.last_adjust_ns = Some(o.t_ns);
                let f3 = [o.f_ext[0], o.f_ext[1], o.f_ext[2]];
                let (from, low) = self.adjust_force_from.get_or_insert((f3, f3));
                let tau = 1.0 / (std::f64::consts::TAU * ADJUST_FORCE_FILTER_HZ);
                let a = dt / (dt + tau);
                for i in 0..3 {
                    low[i] += (f3[i] - low[i]) * a;
                }
                let change: [f64; 3] = std::array::from_fn(|i| low[i] - from[i]);
                max_into(&mut f.adjust_force, norm3(&change));
            }
            FsmState::Pick => {
                max_into(&mut f.kz_max_pick, kz);
                f.kz_end_pick = Some(kz);
                let error: [f64; 3] = std::array::from_fn(|i| o.x_d[i] - o.x_a[i]);
                max_into(&mut f.tracking_error_pick_max, norm3(&error));
            }
            FsmState::Hold => {
                let (lo, hi) = self.hold_k.get_or_insert((o.k_diag, o.k_diag));
                for i in 0..6 {
                    lo[i] = lo[i].min(o.k_diag[i]);
                    hi[i] = hi[i].max(o.k_diag[i]);
                }
                let (lo, hi) = self.hold_force.get_or_insert((force, force));
                *lo = lo.min(force);
                *hi = hi.max(force);
            }
            FsmState::PlaceDown => {
                f.kz_end_place = Some(kz);
                max_into(&mut f.peak_force_place, force);
                let since = *self.place_since_ns.get_or_insert(o.t_ns);
                if (o.t_ns - since) as f64 * 1e-9 < HANGING_WINDOW_S {
                    self.hanging.0 += o.f_ext[2];
                    self.hanging.1 += 1;
                } else {
                    let hanging = self.hanging.0 / f64::from(self.hanging.1.max(1));
                    max_into(&mut f.contact_force_place, o.f_ext[2] - hanging);
                }
            }
            _ => {}
        }
    }

    fn transition(&mut self, from: FsmState, to: FsmState) {
        if !nominal(from, to) && self.figures.failed_in.is_none() {
            self.figures.failed_in = Some(from.name().to_owned());
        }
    }

    fn finish(mut self, outcome: Option<&str>, ended_s: Option<f64>) -> TaskSummary {
        let f = &mut self.figures;
        f.outcome = outcome.map(str::to_owned);
        f.ended_s = ended_s;
        if outcome.is_none_or(|o| o == "done") {
            f.failed_in = None;
        } else if f.failed_in.is_none() {
            f.failed_in = self.last.map(|(_, s)| s.name().to_owned());
        }
        f.k_change_hold = self
            .hold_k
            .map(|(lo, hi)| (0..6).map(|i| hi[i] - lo[i]).fold(0.0_f64, f64::max));
        f.force_swing_hold = self.hold_force.map(|(lo, hi)| hi - lo);
        self.figures
    }
}

fn max_into(slot: &mut Option<f64>, value: f64) {
    *slot = Some(slot.map_or(value, |m| m.max(value)));
}

fn norm3(v: &[f64]) -> f64 {
    v.iter().take(3).map(|x| x * x).sum::<f64>().sqrt()
}

impl SummaryBuilder {
    /// A controller event, in order with the cycles: task boundaries.
    pub fn observe_event(&mut self, t_ns: u64, event: &Event) {
        let t = t_ns as f64 * 1e-9;
        match event {
            Event::StateChanged { from, to, .. } => {
                if *from == FsmState::Idle && self.task.is_none() {
                    self.task = Some(TaskBuilder {
                        figures: TaskSummary {
                            started_s: t,
                            ..TaskSummary::default()
                        },
                        ..TaskBuilder::default()
                    });
                }
                if let Some(task) = &mut self.task {
                    task.transition(*from, *to);
                }
            }
            Event::TaskEnded { outcome, .. } => {
                let task = self.task.take().unwrap_or(TaskBuilder {
                    figures: TaskSummary {
                        started_s: t,
                        ..TaskSummary::default()
                    },
                    ..TaskBuilder::default()
                });
                self.tasks.push(task.finish(Some(outcome.name()), Some(t)));
            }
            _ => {}
        }
    }

    /// Keeps each joint's least distance to these limits, rad.
    pub fn with_position_limits(mut self, limits: [f64; 7]) -> Self {
        self.position_limits = Some(limits);
        self
    }

    pub fn observe(&mut self, o: &Observation) {
        if let Some(task) = &mut self.task {
            task.observe(o, self.position_limits.as_ref());
        }
        if let Some(limits) = &self.position_limits {
            clearance_into(&mut self.joint_clearance, limits, &o.q);
        }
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
        mut self,
        outcome: String,
        step_time: &Histogram,
        answer_latency: &Histogram,
        allocations_in_step: Option<u64>,
        counters: LoopCounters,
    ) -> Summary {
        if let Some(task) = self.task.take() {
            self.tasks.push(task.finish(None, None));
        }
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
            joint_clearance: self.joint_clearance,
            tasks: self.tasks,
            step_time_us: Percentiles::micros(step_time),
            answer_latency_us: Percentiles::micros(answer_latency),
            late_answers: counters.late_answers,
            allocations_in_step,
            counters,
            torques: TorquePeaks::default(),
            rt: None,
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
            q: [0.0, 0.5, 0.0, -1.0, 0.0, 0.5, 0.0],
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
        let s = finish_counted(b, "done");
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
    fn joint_clearance_is_the_least_distance_to_each_limit() {
        let limits = [2.967, 2.094, 2.967, 2.094, 2.967, 2.094, 3.054];
        let mut b = SummaryBuilder::default().with_position_limits(limits);
        let mut near = obs(0, FsmState::Reach, 100.0, 0.0, 0.0);
        near.q[3] = -1.95;
        near.q[6] = 3.0;
        b.observe(&near);
        b.observe(&obs(1, FsmState::Reach, 100.0, 0.0, 0.0));
        let s = finish(b, "done");
        let c = s.joint_clearance.expect("limits given");
        assert!((c[3] - (2.094 - 1.95)).abs() < 1e-12, "{c:?}");
        assert!((c[6] - 0.054).abs() < 1e-12, "{c:?}");
        assert!((c[1] - (2.094 - 0.5)).abs() < 1e-12, "{c:?}");
        assert!((c[0] - 2.967).abs() < 1e-12, "{c:?}");
    }

    #[test]
    fn without_limits_no_clearance_is_claimed() {
        let mut b = SummaryBuilder::default();
        b.observe(&obs(0, FsmState::Reach, 100.0, 0.0, 0.0));
        let s = finish(b, "done");
        assert_eq!(s.joint_clearance, None);
    }

    /// The summary of a run without loop figures.
    fn finish(b: SummaryBuilder, outcome: &str) -> Summary {
        b.finish(
            outcome.into(),
            &Histogram::new(),
            &Histogram::new(),
            None,
            LoopCounters::default(),
        )
    }

    /// The same, with the allocation counter installed and at zero.
    fn finish_counted(b: SummaryBuilder, outcome: &str) -> Summary {
        b.finish(
            outcome.into(),
            &Histogram::new(),
            &Histogram::new(),
            Some(0),
            LoopCounters::default(),
        )
    }

    fn change(b: &mut SummaryBuilder, t_ms: u64, from: FsmState, to: FsmState) {
        b.observe_event(
            5_000_000_000 + t_ms * 1_000_000,
            &Event::StateChanged { t_ns: 0, from, to },
        );
    }

    #[test]
    fn each_task_gets_its_own_figures_and_a_failure_names_where_it_was_decided() {
        use crate::core::events::Outcome;
        let mut b = SummaryBuilder::default();
        change(&mut b, 0, FsmState::Idle, FsmState::Homing);
        b.observe(&obs(0, FsmState::Homing, 100.0, 0.0, 0.0));
        change(&mut b, 1, FsmState::Homing, FsmState::Reach);
        b.observe(&obs(1, FsmState::Reach, 100.0, 0.0, 0.0));
        change(&mut b, 2, FsmState::Reach, FsmState::Pick);
        b.observe(&obs(2, FsmState::Pick, 1500.0, -15.0, 0.02));
        b.observe(&obs(3, FsmState::Pick, 1600.0, -15.0, 0.01));
        change(&mut b, 4, FsmState::Pick, FsmState::PlaceDown);
        // Hanging at -15 N, then the ground pushes up 8 N above it.
        for i in 0..600 {
            b.observe(&obs(4 + i, FsmState::PlaceDown, 1600.0, -15.0, 0.0));
        }
        b.observe(&obs(604, FsmState::PlaceDown, 100.0, -7.0, 0.0));
        b.observe_event(
            5_700_000_000,
            &Event::TaskEnded {
                t_ns: 0,
                outcome: Outcome::Done,
            },
        );
        b.observe(&obs(700, FsmState::Idle, 100.0, 0.0, 0.0));
        change(&mut b, 800, FsmState::Idle, FsmState::Homing);
        change(&mut b, 801, FsmState::Homing, FsmState::Reach);
        b.observe(&obs(801, FsmState::Reach, 100.0, 0.0, 0.0));
        change(&mut b, 900, FsmState::Reach, FsmState::Homing);
        b.observe(&obs(900, FsmState::Homing, 100.0, 0.0, 0.0));
        b.observe_event(
            6_000_000_000,
            &Event::TaskEnded {
                t_ns: 0,
                outcome: Outcome::ReachTimeout,
            },
        );
        let s = finish(b, "reach_timeout");
        assert_eq!(s.tasks.len(), 2);
        let (first, second) = (&s.tasks[0], &s.tasks[1]);
        assert_eq!(first.outcome.as_deref(), Some("done"));
        assert_eq!(first.failed_in, None);
        assert_eq!(first.kz_max_pick, Some(1600.0));
        assert_eq!(first.kz_end_pick, Some(1600.0));
        assert_eq!(first.kz_end_place, Some(100.0));
        assert!((first.tracking_error_pick_max.unwrap() - 0.02).abs() < 1e-12);
        assert!((first.contact_force_place.unwrap() - 8.0).abs() < 1e-9);
        assert_eq!(first.ended_s, Some(5.7));
        assert_eq!(second.outcome.as_deref(), Some("reach_timeout"));
        assert_eq!(second.failed_in.as_deref(), Some("Reach"));
        assert_eq!(second.kz_max_pick, None);
        assert!((second.phase_s["Reach"] - 0.099).abs() < 1e-9);
    }

    #[test]
    fn figures_of_phases_never_reached_are_absent() {
        let mut b = SummaryBuilder::default();
        b.observe(&obs(0, FsmState::Reach, 100.0, 0.0, 0.0));
        let s = finish(b, "reach timeout");
        assert_eq!(s.kz_max_pick, None);
        assert_eq!(s.k_change_hold, None);
        assert_eq!(s.peak_force_place, None);
    }
}
