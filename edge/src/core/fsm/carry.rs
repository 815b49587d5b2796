//! Grasp, Pick, Hold and Move Away: the hand closes, the lift confirms the grasp by
//! the payload's weight, and the stick is carried off while its weight stays.

use nalgebra::{Isometry3, Vector3};

use super::place::{lean_direction, leaned, seen_below_grasp};
use super::{FieldOp, Fsm, FsmInput, Stage};
use crate::core::config::MotionConfig;
use crate::core::controller::trajectory::PoseSegment;
use crate::core::events::{Event, EventSink, Outcome};

impl Fsm {
    /// The hand closing.
    pub(super) fn advance_grasp(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        if inp.hand >= self.cfg.grasp.closed_threshold {
            self.enter_pick(inp, events);
        } else if inp.since_s(self.entered_ns) > self.cfg.grasp.timeout_s {
            self.fail_holding(Outcome::HandNotClosed, inp, events);
        }
    }

    /// Lifting: the weight confirms the grasp, then must stay until the lift settles.
    pub(super) fn advance_pick(
        &mut self,
        confirmed: bool,
        light_since: Option<u64>,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        let weight = self.f_grasp[2] - inp.filtered[2];
        let risen = self.segment.sample(t).pose.translation.z - self.segment.start().translation.z;
        if !confirmed && risen >= self.cfg.pick.confirm_lift {
            if weight >= self.cfg.pick.payload_min_force || self.rehearsal {
                events.push(Event::GraspConfirmed {
                    t_ns: inp.robot_ns,
                    weight_n: weight,
                });
                self.stage = Stage::Pick {
                    confirmed: true,
                    light_since: None,
                };
            } else {
                self.missed_grasp(inp, events);
            }
            return;
        }
        if confirmed {
            let Some(light) = self.watch_weight(weight, light_since, t) else {
                self.lose_object(inp, events);
                return;
            };
            self.stage = Stage::Pick {
                confirmed,
                light_since: light,
            };
            if self.segment.finished(t)
                && inp.since_s(self.entered_ns)
                    >= self.segment.duration_s() + self.cfg.pick.settle_s
            {
                if self.cfg.hold.duration_s > 0.0 {
                    self.enter(Stage::Hold, t, inp.robot_ns, events);
                    let here = *self.segment.end();
                    self.segment = PoseSegment::hold(here, t);
                } else {
                    self.enter_move_away(inp, events);
                }
            }
        }
    }

    /// The perturbation window after Pick.
    pub(super) fn advance_hold(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        if inp.since_s(self.entered_ns) >= self.cfg.hold.duration_s {
            self.enter_move_away(inp, events);
        }
    }

    /// Carrying the stick off; at the end, the tilt of Place Down.
    pub(super) fn advance_move_away(
        &mut self,
        light_since: Option<u64>,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        let m = self.cfg.motion;
        let weight = self.f_grasp[2] - inp.filtered[2];
        let Some(light) = self.watch_weight(weight, light_since, t) else {
            self.lose_object(inp, events);
            return;
        };
        self.stage = Stage::MoveAway { light_since: light };
        if self.segment.finished(t) {
            let start = *self.segment.end();
            let from_wall = self.grasp_pose().rotation * -Vector3::z();
            let away = lean_direction(
                self.cfg.move_away.offset,
                &from_wall,
                self.cfg.place_down.lean_from_wall,
                self.cfg.place_down.clear_of_base,
                &start.translation.vector,
            );
            let below = self.target.as_ref().map_or(0.0, seen_below_grasp);
            let end = leaned(
                &start,
                &self.stick_in_tcp,
                self.cfg.place_down.tilt,
                &away,
                below,
            );
            self.enter(
                Stage::PlaceTilt {
                    baseline_z: inp.force[2],
                },
                t,
                inp.robot_ns,
                events,
            );
            // Timed by the turn: the hand's travel is the turn about the
            // lower end, which stays put, not a move of its own.
            let turn = start.rotation.angle_to(&end.rotation);
            let duration = (turn / m.angular_speed).max(m.min_duration_s);
            self.segment = PoseSegment::new(start, end, t, duration);
        }
    }

    pub(super) fn enter_pick(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        let start = self.segment.sample(t).pose;
        if let Some(target) = &self.target {
            self.stick_in_tcp = start.rotation.inverse() * (target.grasp.rotation * Vector3::x());
        }
        let p = &self.cfg.pick;
        let approach = start.rotation * Vector3::z();
        let horizontal = Vector3::new(approach.x, approach.y, 0.0);
        let back = if horizontal.norm() > 1e-6 {
            -horizontal.normalize() * p.pull_back
        } else {
            Vector3::zeros()
        };
        let end = Isometry3::translation(back.x, back.y, back.z + p.lift) * start;
        let motion = MotionConfig {
            linear_speed: p.speed,
            ..self.cfg.motion
        };
        self.enter(
            Stage::Pick {
                confirmed: false,
                light_since: None,
            },
            t,
            inp.robot_ns,
            events,
        );
        self.segment = PoseSegment::timed(start, end, t, &motion);
        self.pending_field = FieldOp::Attach;
    }

    pub(super) fn enter_move_away(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        let start = self.segment.sample(t).pose;
        let [x, y, z] = self.cfg.move_away.offset;
        let end = Isometry3::translation(x, y, z) * start;
        self.enter(
            Stage::MoveAway { light_since: None },
            t,
            inp.robot_ns,
            events,
        );
        self.segment = PoseSegment::timed(start, end, t, &self.cfg.motion);
    }

    /// The hand closed but holds no weight: it closed beside the stick, which
    /// the touch found at the palm's edge. Open, back off, and search on from the
    /// next offset of the pattern; with none left the stick most likely still
    /// stands where vision saw it, so a fresh view is worth another try.
    pub(super) fn missed_grasp(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let offsets = self.search_offsets();
        match self.grasp_attempt.map(|a| a + 1) {
            Some(attempt) if attempt < offsets.len() => {
                events.push(Event::GraspMissed {
                    t_ns: inp.robot_ns,
                    next_offset_m: offsets.offset(attempt),
                });
                self.retry_attempt = Some(attempt);
                self.enter_ungrasp(false, inp, events);
            }
            _ => {
                events.push(Event::ReperceiveRequested { t_ns: inp.robot_ns });
                self.fail_holding(Outcome::GraspNotConfirmed, inp, events);
            }
        }
    }

    pub(super) fn lose_object(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        events.push(Event::ObjectLost { t_ns: inp.robot_ns });
        self.pending_field = FieldOp::Release;
        self.fail(Outcome::ObjectLost, inp, events);
    }

    /// `Some(new light_since)` while the weight is still there; `None` once it has
    /// been below `lost_force` for `lost_time_s`.
    pub(super) fn watch_weight(
        &self,
        weight: f64,
        light_since: Option<u64>,
        t: u64,
    ) -> Option<Option<u64>> {
        if weight >= self.cfg.pick.lost_force || self.rehearsal {
            return Some(None);
        }
        let from = light_since.unwrap_or(t);
        if t.saturating_sub(from) as f64 * 1e-9 >= self.cfg.pick.lost_time_s {
            None
        } else {
            Some(Some(from))
        }
    }
}
