//! Reach and Adjust: to the standoff short of where vision put the stick, then the
//! touch search (the paper's force-based correction of poor vision) until the palm
//! meets it, and the grasp there.

use nalgebra::{Isometry3, Translation3, Vector3, Vector6};

use super::{Fsm, FsmInput, Stage, TaskTarget, target_surface_depth};
use crate::core::controller::trajectory::PoseSegment;
use crate::core::events::{Event, EventSink, Outcome};

impl Fsm {
    /// At the pre-grasp pose: on to the standoff.
    pub(super) fn advance_reach_pre_grasp(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        let m = self.cfg.motion;
        if self.passed(inp) {
            let end = self.standoff(0);
            self.segment = PoseSegment::timed(*self.segment.end(), end, t, &m);
            self.stage = Stage::ReachApproach;
        } else if self.overdue(t, self.cfg.reach.settle_timeout_s) {
            self.fail(Outcome::ReachTimeout, inp, events);
        }
    }

    /// Toward the standoff: a touch on the way grasps there, arriving starts the search.
    pub(super) fn advance_reach_approach(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        if self.touched(inp, &self.f_free) {
            // Nearer than vision said: the hand is at it already.
            let at = self.touched_pose(inp);
            self.grasp_attempt = self.cfg.adjust.enabled.then_some(0);
            self.enter_grasp(at, inp, events);
        } else if self.passed(inp) {
            self.enter_adjust(inp, events);
        } else if self.overdue(t, self.cfg.reach.settle_timeout_s) {
            self.fail(Outcome::ReachTimeout, inp, events);
        }
    }

    /// The touch search: a contact grasps; an advance that met nothing moves across to the next offset.
    pub(super) fn advance_adjust(
        &mut self,
        attempt: usize,
        advancing: bool,
        baseline: &Vector6<f64>,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        if self.touched(inp, baseline) {
            let at = self.touched_pose(inp);
            self.grasp_attempt = Some(attempt);
            self.enter_grasp(at, inp, events);
        } else if self.segment.finished(t) {
            if advancing {
                self.next_search(attempt + 1, inp, events);
            } else {
                self.advance_search(attempt, inp);
            }
        }
    }

    pub(super) fn enter_reach(
        &mut self,
        target: &TaskTarget,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        let start = self.segment.sample(t).pose;
        self.grasp_tcp = Some(self.grasp_pose_of(target));
        let standoff = self.standoff(0);
        let back = standoff.rotation * Vector3::z() * -self.cfg.reach.pre_grasp_distance;
        let pre = Isometry3::from_parts(
            Translation3::from(standoff.translation.vector + back),
            standoff.rotation,
        );
        self.f_free = *inp.filtered;
        self.enter(Stage::ReachPreGrasp, t, inp.robot_ns, events);
        self.segment = PoseSegment::timed(start, pre, t, &self.cfg.motion);
    }

    pub(super) fn enter_adjust(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        if !self.cfg.adjust.enabled {
            let at = self.segment.sample(inp.task_ns).pose;
            self.grasp_attempt = None;
            self.enter_grasp(at, inp, events);
            return;
        }
        self.enter(
            Stage::Adjust {
                attempt: 0,
                advancing: true,
                baseline: *inp.filtered,
            },
            inp.task_ns,
            inp.robot_ns,
            events,
        );
        self.advance_search(0, inp);
    }

    /// Advances from `attempt`'s standoff toward the expected surface and past it
    /// by the target's uncertainty, compliantly, at the Adjust speed.
    pub(super) fn advance_search(&mut self, attempt: usize, inp: &FsmInput) {
        let t = inp.task_ns;
        let a = &self.cfg.adjust;
        let sigma = self.target.map_or(0.0, |target| target.uncertainty_m);
        let travel =
            (self.surface_depth() + a.standoff + a.sigmas * sigma + a.margin).min(a.max_travel);
        let start = self.segment.sample(t).pose;
        let step = start.rotation * Vector3::z() * travel;
        let end = Isometry3::translation(step.x, step.y, step.z) * start;
        self.segment = PoseSegment::new(start, end, t, travel / a.speed);
        self.stage = Stage::Adjust {
            attempt,
            advancing: true,
            baseline: *inp.filtered,
        };
    }

    /// After an advance that touched nothing: across to the next lateral offset
    /// of the search pattern, or, with none left, home asking for new targets.
    pub(super) fn next_search(
        &mut self,
        attempt: usize,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        if attempt >= self.search_offsets().len() {
            events.push(Event::ReperceiveRequested { t_ns: inp.robot_ns });
            self.fail(Outcome::NoContact, inp, events);
            return;
        }
        let t = inp.task_ns;
        // From where the palm is: the compliant advance may have left X_d ahead
        // of it, against a surface too soft to reach the contact force, and the
        // stiffer move across would then press the palm into it.
        let start = self.touched_pose(inp);
        let end = self.standoff(attempt);
        let a = &self.cfg.adjust;
        let distance = (end.translation.vector - start.translation.vector).norm();
        // Back out and across a little faster than the advance: nothing is near.
        self.segment = PoseSegment::new(start, end, t, (distance / (2.0 * a.speed)).max(0.2));
        self.stage = Stage::Adjust {
            attempt,
            advancing: false,
            baseline: *inp.filtered,
        };
    }

    /// The lateral offsets the search tries, along the TCP's x (across the
    /// stick, in the wall's plane): 0, then +s, −s, +2s, … out to the
    /// uncertainty (at least one step each way), never past `max_lateral`.
    pub(super) fn search_offsets(&self) -> SearchOffsets {
        let a = &self.cfg.adjust;
        let sigma = self.target.map_or(0.0, |target| target.uncertainty_m);
        let reach = (a.sigmas * sigma).max(a.lateral_step).min(a.max_lateral);
        let steps = if a.lateral_step > 0.0 {
            (reach / a.lateral_step + 1e-9).floor() as usize
        } else {
            0
        };
        SearchOffsets {
            step: a.lateral_step,
            count: 1 + 2 * steps,
        }
    }

    /// How far in front of the grasp point, along the approach, the palm meets
    /// the stick: its radius, from the grasp point's distance to the field's axis.
    pub(super) fn surface_depth(&self) -> f64 {
        self.target.as_ref().map_or(0.0, target_surface_depth)
    }

    /// Where the search stands before advancing at lateral offset `attempt`:
    /// the standoff short of the expected surface.
    pub(super) fn standoff(&self, attempt: usize) -> Isometry3<f64> {
        let grasp = self.grasp_pose();
        let n = grasp.rotation * Vector3::z();
        let across = grasp.rotation * Vector3::x();
        let back = self.surface_depth() + self.cfg.adjust.standoff;
        let p =
            grasp.translation.vector - n * back + across * self.search_offsets().offset(attempt);
        Isometry3::from_parts(Translation3::from(p), grasp.rotation)
    }

    /// Closes the hand with X_d held at `at`.
    pub(super) fn enter_grasp(
        &mut self,
        at: Isometry3<f64>,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        self.segment = PoseSegment::hold(at, t);
        self.f_grasp = *inp.filtered;
        self.hand_command = 1.0;
        self.pending_stiffness = Some(self.k_default);
        self.enter(Stage::Grasp, t, inp.robot_ns, events);
    }

    /// Where the hand is: the TCP's position as measured (the compliant X_d ran
    /// on ahead of it) with the approach's orientation. At a contact the grasp
    /// closes there, without pressing on.
    pub(super) fn touched_pose(&self, inp: &FsmInput) -> Isometry3<f64> {
        Isometry3::from_parts(
            inp.x_a.translation,
            self.segment.sample(inp.task_ns).pose.rotation,
        )
    }

    /// A contact since `baseline`: the external force changed by more than
    /// Adjust's contact force, whichever way (the paper's ΔF_ext ≠ 0). In a
    /// rehearsal: the first advance's reference has reached the expected surface.
    pub(super) fn touched(&self, inp: &FsmInput, baseline: &Vector6<f64>) -> bool {
        if self.rehearsal {
            let advanced = (self.segment.sample(inp.task_ns).pose.translation.vector
                - self.segment.start().translation.vector)
                .norm();
            return matches!(
                self.stage,
                Stage::Adjust {
                    attempt: 0,
                    advancing: true,
                    ..
                }
            ) && advanced >= self.surface_depth() + self.cfg.adjust.standoff;
        }
        (inp.filtered.fixed_rows::<3>(0) - baseline.fixed_rows::<3>(0)).norm()
            > self.cfg.adjust.contact_force
    }
}

/// The lateral offsets of the touch search, in the order tried.
#[derive(Debug, Clone, Copy)]
pub(super) struct SearchOffsets {
    step: f64,
    count: usize,
}

impl SearchOffsets {
    pub(super) fn len(&self) -> usize {
        self.count
    }

    /// 0, +s, −s, +2s, −2s, …
    pub(super) fn offset(&self, i: usize) -> f64 {
        let k = i.div_ceil(2) as f64;
        if i % 2 == 1 {
            k * self.step
        } else {
            -k * self.step
        }
    }
}
