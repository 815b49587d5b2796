//! Place Down and Ungrasp: the stick tilted the way it is to fall, lowered until the
//! ground carries it, released with the hand giving way, and the retreat.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use super::{FieldOp, Fsm, FsmInput, Give, Stage, TaskTarget};
use crate::core::controller::trajectory::PoseSegment;
use crate::core::events::{Event, EventSink, Outcome};

impl Fsm {
    /// Tilting the stick the way it is to fall; then lowering.
    pub(super) fn advance_place_tilt(
        &mut self,
        baseline_z: f64,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        // A low grasp or a short arm can put the lower end on the ground
        // while the stick still tilts: that is the ground contact too.
        if self.grounded(inp, baseline_z) {
            ground_contact(inp, true, events);
            self.settle(t);
        } else if self.segment.finished(t) {
            let start = *self.segment.end();
            let d = &self.cfg.place_down;
            let end = Isometry3::translation(0.0, 0.0, -d.max_lower) * start;
            self.segment = PoseSegment::new(start, end, t, d.max_lower / d.lower_speed);
            self.stage = Stage::PlaceLower {
                baseline_z: inp.force[2],
            };
        }
    }

    /// Lowering until the ground takes the stick, or to the lowest point.
    pub(super) fn advance_place_lower(
        &mut self,
        baseline_z: f64,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        if self.grounded(inp, baseline_z) {
            ground_contact(inp, true, events);
            self.stage = Stage::PlaceRelieve {
                baseline_z,
                since: t,
            };
        } else if self.segment.finished(t) {
            ground_contact(inp, false, events);
            self.settle(t);
        }
    }

    /// Lowering on, softly, until the ground carries the weight.
    pub(super) fn advance_place_relieve(&mut self, baseline_z: f64, from: u64, inp: &FsmInput) {
        let t = inp.task_ns;
        // The law softens only as the ground takes the weight off the
        // hand; stopping at first contact would leave it half-stiff.
        let d = &self.cfg.place_down;
        let held = (self.f_grasp[2] - baseline_z).max(0.0);
        let relieved = inp.force[2] - baseline_z >= d.relieve_share * held;
        if relieved || self.segment.finished(t) || inp.since_s(from) >= d.settle_s {
            self.settle(t);
        }
    }

    /// Holding still while the law softens; then the hand opens.
    pub(super) fn advance_place_settle(
        &mut self,
        from: u64,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        if inp.since_s(from) >= self.cfg.place_down.settle_s {
            self.ending = None;
            self.enter_ungrasp(true, inp, events);
        }
    }

    /// Opening the hand, giving way where what it lets go of pushes; then the retreat.
    pub(super) fn advance_ungrasp_open(&mut self, give: Option<Give>, inp: &FsmInput) {
        let t = inp.task_ns;
        let m = self.cfg.motion;
        if let Some(g) = give {
            let dt = t.saturating_sub(g.last_ns) as f64 * 1e-9;
            let held = self.segment.sample(t).pose;
            let given = self.give_way(&held, inp.x_a, &g.from, dt);
            self.segment = PoseSegment::hold(given, t);
            self.stage = Stage::UngraspOpen {
                give: Some(Give { last_ns: t, ..g }),
            };
        }
        let open = inp.hand <= self.cfg.ungrasp.open_threshold;
        let late = inp.since_s(self.entered_ns) > self.cfg.ungrasp.timeout_s;
        if open || late {
            if !open && self.ending.is_none() {
                self.ending = Some(Outcome::HandNotOpened);
            }
            let start = self.segment.sample(t).pose;
            let end = start * Translation3::new(0.0, 0.0, -self.cfg.ungrasp.retreat);
            self.segment = PoseSegment::timed(start, end, t, &m);
            self.stage = Stage::UngraspRetreat;
        }
    }

    /// Backing off the released stick: the search again after a missed grasp, else home.
    pub(super) fn advance_ungrasp_retreat(&mut self, inp: &FsmInput, events: &mut impl EventSink) {
        let t = inp.task_ns;
        if self.segment.finished(t) {
            if let Some(attempt) = self.retry_attempt.take().filter(|_| self.ending.is_none()) {
                self.enter(
                    Stage::Adjust {
                        attempt,
                        advancing: false,
                        baseline: *inp.filtered,
                    },
                    t,
                    inp.robot_ns,
                    events,
                );
                self.next_search(attempt, inp, events);
                return;
            }
            if self.ending.is_none() {
                self.ending = Some(Outcome::Done);
            }
            self.enter_homing(t, inp.robot_ns, events);
        }
    }

    /// X_d jumps to where the hand actually is: the spring no longer loads the
    /// hand against what it holds, so letting go releases no stored wrench.
    /// With `give`, X_d goes on following the hand while it opens
    /// ([`Fsm::give_way`]).
    pub(super) fn enter_ungrasp(
        &mut self,
        give: bool,
        inp: &FsmInput,
        events: &mut impl EventSink,
    ) {
        let t = inp.task_ns;
        self.segment = PoseSegment::hold(*inp.x_a, t);
        self.hand_command = 0.0;
        self.pending_field = FieldOp::Release;
        let give = give.then_some(Give {
            from: *inp.x_a,
            last_ns: t,
        });
        self.enter(Stage::UngraspOpen { give }, t, inp.robot_ns, events);
    }

    /// X_d moved from `held` toward the hand's pose `x_a` at the give-way
    /// speeds, never farther than the give-way reach from `from`: a stick that
    /// leans on the opening hand pushes it without winding up a spring that
    /// would snap the wrist back when the stick slips off; a stick that drags
    /// the hand on is held once the reach is used up.
    pub(super) fn give_way(
        &self,
        held: &Isometry3<f64>,
        x_a: &Isometry3<f64>,
        from: &Isometry3<f64>,
        dt: f64,
    ) -> Isometry3<f64> {
        let u = &self.cfg.ungrasp;
        let toward = x_a.translation.vector - held.translation.vector;
        let step = u.give_speed * dt;
        let mut p = held.translation.vector
            + if toward.norm() > step {
                toward * (step / toward.norm())
            } else {
                toward
            };
        let off = p - from.translation.vector;
        if off.norm() > u.give_reach {
            p = from.translation.vector + off * (u.give_reach / off.norm());
        }
        let turn = held.rotation.angle_to(&x_a.rotation);
        let max_turn = u.give_angular_speed * dt;
        let mut r = if turn > max_turn {
            held.rotation
                .try_slerp(&x_a.rotation, max_turn / turn, 1e-9)
                .unwrap_or(held.rotation)
        } else {
            x_a.rotation
        };
        let turned = from.rotation.angle_to(&r);
        if turned > u.give_angle {
            r = from
                .rotation
                .try_slerp(&r, u.give_angle / turned, 1e-9)
                .unwrap_or(from.rotation);
        }
        Isometry3::from_parts(Translation3::from(p), r)
    }

    /// The ground carries part of the stick: F_z rose since `baseline_z` by the
    /// contact force and by a share of the weight the hand held, so turning a
    /// heavy stick (which moves its weight about the wrist) is not taken for it.
    /// In a rehearsal: lowered by as much as Pick lifted it.
    pub(super) fn grounded(&self, inp: &FsmInput, baseline_z: f64) -> bool {
        if self.rehearsal {
            let lowered = self.segment.start().translation.z
                - self.segment.sample(inp.task_ns).pose.translation.z;
            return matches!(self.stage, Stage::PlaceLower { .. }) && lowered >= self.cfg.pick.lift;
        }
        let d = &self.cfg.place_down;
        let held = (self.f_grasp[2] - baseline_z).max(0.0);
        inp.force[2] - baseline_z > d.contact_force.max(d.contact_share * held)
    }

    /// Ends the lowering where the hand is and lets the law soften before the
    /// hand opens.
    pub(super) fn settle(&mut self, t: u64) {
        let here = self.segment.sample(t).pose;
        self.segment = PoseSegment::hold(here, t);
        self.stage = Stage::PlaceSettle { since: t };
    }
}

/// `pose` turned so that the stick it holds (its axis `stick_in_tcp`, TCP frame,
/// upper end) leans `angle` from the vertical toward the horizontal direction
/// `toward`: released, it falls that way. The turn is about the point of the
/// stick `pivot_below` metres below the hand, which stays where it is: turned
/// about the hand, the lower end of a long stick would swing toward the wall by
/// as much as the upper end leans away from it, into the wall or onto the spot
/// it would then fall from.
pub fn leaned(
    pose: &Isometry3<f64>,
    stick_in_tcp: &Vector3<f64>,
    angle: f64,
    toward: &Vector3<f64>,
    pivot_below: f64,
) -> Isometry3<f64> {
    let Some(toward) = Vector3::new(toward.x, toward.y, 0.0).try_normalize(1e-6) else {
        return *pose;
    };
    let now = pose.rotation * stick_in_tcp;
    let wanted = toward * angle.sin() + Vector3::z() * angle.cos();
    let turn =
        UnitQuaternion::rotation_between(&now, &wanted).unwrap_or_else(UnitQuaternion::identity);
    let p = pose.translation.vector + (wanted - now) * pivot_below;
    Isometry3::from_parts(Translation3::from(p), turn * pose.rotation)
}

/// How far along the stick its lowest seen point lies below the grasp point, m:
/// where Place Down turns it about (the foot may be lower, out of view).
pub(super) fn seen_below_grasp(target: &TaskTarget) -> f64 {
    let axis = target.grasp.rotation * Vector3::x();
    let p0 = Vector3::from(target.field.p0);
    (target.grasp.translation.vector - p0).dot(&axis).max(0.0)
}

/// Where Place Down leans the upper end: the way Move Away went, off the site
/// the robot works next, and away from the wall by up to `from_wall_weight`
/// (`from_wall` points from the wall toward the robot), so the stick falls clear
/// of both; or outward from the base when Move Away went straight up. Away from
/// the wall is also toward the base, where the arm stands: the weight is cut back
/// until the fall line from `hand` passes no nearer the base's axis than
/// `clear_of_base`, and a fall never points back toward the base (with no
/// weight that clears, the stick falls along the circle about the base).
pub fn lean_direction(
    move_away: [f64; 3],
    from_wall: &Vector3<f64>,
    from_wall_weight: f64,
    clear_of_base: f64,
    hand: &Vector3<f64>,
) -> Vector3<f64> {
    let at = Vector3::new(hand.x, hand.y, 0.0);
    let side = Vector3::new(move_away[0], move_away[1], 0.0);
    let Some(side) = side.try_normalize(1e-6) else {
        return at;
    };
    let back = Vector3::new(from_wall.x, from_wall.y, 0.0)
        .try_normalize(1e-6)
        .unwrap_or_else(Vector3::zeros);
    let Some(outward) = at.try_normalize(1e-6) else {
        return side + back * from_wall_weight;
    };
    // Nearest the base's axis the ray from the hand along `d` comes.
    let nearest = |d: &Vector3<f64>| {
        if d.dot(&at) >= 0.0 {
            at.norm()
        } else {
            at.cross(&d.normalize()).norm()
        }
    };
    const STEPS: u32 = 20;
    (0..=STEPS)
        .map(|k| side + back * (from_wall_weight * f64::from(STEPS - k) / f64::from(STEPS)))
        .find(|d| nearest(d) >= clear_of_base)
        .unwrap_or_else(|| {
            let lean = side + back * from_wall_weight;
            if lean.dot(&outward) < 0.0 {
                lean - outward * lean.dot(&outward)
            } else {
                lean
            }
        })
}

/// Place Down met the ground (`found`) or lowered its whole way without.
fn ground_contact(inp: &FsmInput, found: bool, events: &mut impl EventSink) {
    events.push(Event::GroundContact {
        t_ns: inp.robot_ns,
        found,
    });
}
