//! The task state machine against a small world: a stick, a hand, a wall.

use super::*;
use crate::core::config::tests::sample;
use nalgebra::Translation3;
use nalgebra::{Matrix3, Rotation3};

const DT_NS: u64 = 2_000_000;

fn arm() -> ArmGeometry {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../config/robot/iiwa14-softhand.toml");
    let robot = common::robot::RobotConfig::load(&path).expect("robot config");
    ArmGeometry::from_model(&common::model::RobotModel::from_config(&robot).expect("model"))
}

#[derive(Default)]
struct Log(Vec<Event>);
impl EventSink for Log {
    fn push(&mut self, e: Event) {
        self.0.push(e);
    }
}

fn target() -> TaskTarget {
    let x_g = Vector3::new(0.204, 0.0, 0.979).normalize();
    let y_g = Vector3::y();
    let z_g = x_g.cross(&y_g);
    let r = Rotation3::from_matrix(&Matrix3::from_columns(&[x_g, y_g, z_g]));
    TaskTarget {
        grasp: Isometry3::from_parts(
            Translation3::new(0.72, -0.025, 0.55),
            UnitQuaternion::from(r),
        ),
        field: InteractionField {
            p0: [0.55, 0.0, 0.025],
            p1: [0.775, 0.0, 1.07],
            radius: 0.1,
        },
        uncertainty_m: 0.01,
    }
}

/// The world the FSM sees: the TCP follows X_d unless `stuck`, as an
/// impedance of the stiffness the FSM asks for; the stick's surface lies
/// `contact_depth` past the expected grasp point along the approach and,
/// once touched, pushes the palm back as a spring of `stick_stiffness`, so
/// the arm lags X_d there; a hand that follows its command after 0.3 s; the
/// payload weighs `weight` N while held and lifted less than `ground_drop`
/// below where it was picked.
struct World {
    stuck: bool,
    contact_depth: Option<f64>,
    stick_stiffness: f64,
    closes: bool,
    weight: f64,
    drop_after_s: Option<f64>,
    ground_drop: f64,
    /// The lower end is on the ground this long after Place Down begins.
    ground_after_place_s: Option<f64>,
    /// Where the stick stands across the approach (along the grasp's TCP x)
    /// from where vision put it, m: the hand holds it only when it closes
    /// within 2 cm of that.
    stick_across: f64,
    /// The FSM rehearses ([`Fsm::rehearse`]).
    rehearse: bool,
}

impl Default for World {
    fn default() -> Self {
        World {
            stuck: false,
            contact_depth: Some(0.01),
            stick_stiffness: 200.0,
            closes: true,
            weight: 19.6,
            drop_after_s: None,
            ground_drop: 0.3,
            ground_after_place_s: None,
            stick_across: 0.0,
            rehearse: false,
        }
    }
}

struct Run {
    states: Vec<FsmState>,
    events: Vec<Event>,
    outcome: Option<Outcome>,
    fsm: Fsm,
    /// Largest |F_ext| the stick put on the palm in Adjust, N.
    adjust_force_max: f64,
    /// Farthest the palm pushed the stick's surface before the hand closed, m.
    stick_pushed_max: f64,
    /// X_d when the hand began to close.
    grasped_at: Option<Isometry3<f64>>,
}

fn run(world: World, max_s: f64) -> Run {
    let mut cfg = sample().fsm;
    cfg.hold.duration_s = 1.0;
    cfg.motion.min_duration_s = 0.5;
    let home = Isometry3::from_parts(Translation3::new(0.55, 0.0, 0.65), target().grasp.rotation);
    let k = Vector6::new(100.0, 100.0, 100.0, 20.0, 20.0, 20.0);
    let mut fsm = Fsm::new(&cfg, home, k, home, arm());
    if world.rehearse {
        fsm.rehearse();
    }
    let mut grasp_pose = None;
    let mut log = Log::default();
    let mut x_a = home;
    let mut k_law = k;
    let (mut adjust_force_max, mut stick_pushed_max) = (0.0f64, 0.0f64);
    let mut hand = 0.0;
    let mut hand_target_since = 0u64;
    let mut last_cmd = 0.0;
    let mut picked_z: Option<f64> = None;
    let mut grasped_at: Option<u64> = None;
    let mut placing_since: Option<u64> = None;
    let tgt = target();
    let grasp_tcp = fsm.grasp_pose_of(&tgt);
    let approach = grasp_tcp.rotation * Vector3::z();
    let across = grasp_tcp.rotation * Vector3::x();
    let mut on_stick = false;
    fsm.start(Some(tgt), 0, 0, &mut log);
    let mut states = vec![fsm.state()];
    let mut t = 0u64;
    let mut out = fsm.step(
        &FsmInput {
            task_ns: 0,
            robot_ns: 0,
            x_a: &x_a,
            force: &Vector6::zeros(),
            filtered: &Vector6::zeros(),
            hand,
        },
        &mut log,
    );
    while (t as f64) * 1e-9 < max_s && fsm.is_running() {
        t += DT_NS;
        if let Some(k) = out.stiffness {
            k_law = k;
        }
        if out.hand_command != last_cmd {
            last_cmd = out.hand_command;
            hand_target_since = t;
        }
        if t - hand_target_since > 300_000_000 && (world.closes || last_cmd == 0.0) {
            if hand < 0.5 && last_cmd >= 0.5 {
                let lateral = (x_a.translation.vector - grasp_tcp.translation.vector).dot(&across);
                on_stick = (lateral - world.stick_across).abs() <= 0.02;
            }
            hand = last_cmd;
        }
        let mut force = Vector6::zeros();
        if !world.stuck {
            x_a = out.desired.pose;
            let desired_depth =
                (x_a.translation.vector - grasp_tcp.translation.vector).dot(&approach);
            if let Some(at) = world.contact_depth
                && desired_depth > at
                && fsm.state() != FsmState::Pick
                && hand < 0.5
            {
                // K (X_d − X_a) = k_s·pen·a, pen = (X_a − surface)·a, solved
                // for the palm's penetration pen.
                let k_arm = out.search_stiffness.unwrap_or(k_law);
                let compliance: Vector3<f64> = Vector3::from_fn(|i, _| approach[i] / k_arm[i]);
                let ks = world.stick_stiffness;
                let pen = (desired_depth - at) / (1.0 + ks * compliance.dot(&approach));
                x_a.translation.vector -= compliance * ks * pen;
                force
                    .fixed_rows_mut::<3>(0)
                    .copy_from(&(-approach * ks * pen));
                stick_pushed_max = stick_pushed_max.max(pen);
                if fsm.state() == FsmState::Adjust {
                    adjust_force_max = adjust_force_max.max(ks * pen);
                }
            }
        }
        let held = hand > 0.5 && world.closes && on_stick;
        if held && fsm.state() == FsmState::Pick && picked_z.is_none() {
            picked_z = Some(x_a.translation.z);
            grasped_at = Some(t);
        }
        let dropped = world
            .drop_after_s
            .zip(grasped_at)
            .is_some_and(|(after, at)| (t - at) as f64 * 1e-9 > after);
        if held
            && !dropped
            && let Some(z0) = picked_z
        {
            if fsm.state() == FsmState::PlaceDown {
                placing_since.get_or_insert(t);
            }
            let set_down = world
                .ground_after_place_s
                .zip(placing_since)
                .is_some_and(|(after, since)| (t - since) as f64 * 1e-9 > after);
            let on_ground = set_down || x_a.translation.z < z0 + 0.25 - world.ground_drop;
            let lifted = (x_a.translation.z - z0).clamp(0.0, 0.02) / 0.02;
            if !on_ground {
                force[2] = -world.weight * lifted;
            }
        }
        out = fsm.step(
            &FsmInput {
                task_ns: t,
                robot_ns: t,
                x_a: &x_a,
                force: &force,
                filtered: &force,
                hand,
            },
            &mut log,
        );
        if *states.last().unwrap() != fsm.state() {
            states.push(fsm.state());
            if fsm.state() == FsmState::Grasp {
                grasp_pose.get_or_insert(out.desired.pose);
            }
        }
    }
    Run {
        states,
        events: log.0,
        outcome: fsm.outcome(),
        fsm,
        adjust_force_max,
        stick_pushed_max,
        grasped_at: grasp_pose,
    }
}

use FsmState::*;

/// The states of a task that ends done.
const WHOLE_TASK: [FsmState; 11] = [
    Homing, Reach, Adjust, Grasp, Pick, Hold, MoveAway, PlaceDown, Ungrasp, Homing, Idle,
];

#[test]
fn the_task_runs_through_every_state_and_ends_done() {
    let r = run(World::default(), 200.0);
    assert_eq!(r.states, WHOLE_TASK);
    assert_eq!(r.outcome, Some(Outcome::Done));
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::GraspConfirmed { weight_n, .. } if *weight_n > 19.0))
    );
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::GroundContact { found: true, .. }))
    );
    assert!(r.fsm.target().is_none());
}

#[test]
fn a_rehearsal_runs_the_whole_task_on_its_reference_while_the_arm_stays_still() {
    let still = || World {
        stuck: true,
        contact_depth: None,
        weight: 0.0,
        ..World::default()
    };
    let r = run(
        World {
            rehearse: true,
            ..still()
        },
        200.0,
    );
    assert_eq!(r.states, WHOLE_TASK);
    assert_eq!(r.outcome, Some(Outcome::Done));
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::GroundContact { found: true, .. }))
    );
    // The touch is taken where vision put the stick's surface: the grasp
    // point, within one step of the search's advance.
    let grasp = r.fsm.grasp_pose_of(&target()).translation.vector;
    let at = r.grasped_at.expect("the hand closed").translation.vector;
    assert!((at - grasp).norm() < 1e-3, "{}", (at - grasp).norm());

    // The same still arm without the rehearsal never gets past Reach.
    let r = run(still(), 200.0);
    assert_eq!(r.outcome, Some(Outcome::ReachTimeout));
}

#[test]
fn the_touch_search_feels_a_compliant_stick_and_grasps_without_pushing_it() {
    let contact = sample().fsm.adjust.contact_force;
    // The target's σ is 1 cm: 4 cm past the expected surface lies beyond
    // the search's travel, which ends there pressing less than the contact
    // force; the search then moves on without pressing harder.
    for (depth, ks, outcome) in [
        (0.01, 200.0, Outcome::Done),
        (0.025, 200.0, Outcome::Done),
        (0.0, 1000.0, Outcome::Done),
        (0.04, 200.0, Outcome::NoContact),
    ] {
        let r = run(
            World {
                contact_depth: Some(depth),
                stick_stiffness: ks,
                ..World::default()
            },
            200.0,
        );
        assert_eq!(r.outcome, Some(outcome), "surface {depth} m, {ks} N/m");
        // Detection at the contact force, then the hand closes where it is.
        assert!(
            r.adjust_force_max > 0.5 * contact && r.adjust_force_max < contact + 0.2,
            "surface {depth} m, {ks} N/m: {:.2} N in Adjust",
            r.adjust_force_max
        );
        assert!(
            r.stick_pushed_max < 0.01,
            "surface {depth} m: stick pushed {:.4} m before the grasp",
            r.stick_pushed_max
        );
    }
}

#[test]
fn the_opening_hand_gives_way_at_bounded_speed_and_reach() {
    let cfg = sample().fsm;
    let u = cfg.ungrasp.clone();
    let home = Isometry3::translation(0.5, 0.0, 0.5);
    let fsm = Fsm::new(&cfg, home, Vector6::repeat(100.0), home, arm());
    let pushed = Isometry3::from_parts(
        Translation3::new(0.8, 0.0, 0.5),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 1.5),
    );
    let once = fsm.give_way(&home, &pushed, &home, 0.1);
    let moved = (once.translation.vector - home.translation.vector).norm();
    assert!(
        (moved - u.give_speed * 0.1).abs() < 1e-12,
        "{moved} m in 0.1 s"
    );
    let turned = home.rotation.angle_to(&once.rotation);
    assert!(
        (turned - u.give_angular_speed * 0.1).abs() < 1e-9,
        "{turned} rad in 0.1 s"
    );
    let mut x_d = home;
    for _ in 0..100 {
        x_d = fsm.give_way(&x_d, &pushed, &home, 0.1);
    }
    let reach = (x_d.translation.vector - home.translation.vector).norm();
    assert!((reach - u.give_reach).abs() < 1e-9, "held at {reach} m");
    assert!((home.rotation.angle_to(&x_d.rotation) - u.give_angle).abs() < 1e-9);
    let near = Isometry3::translation(0.501, 0.0, 0.5);
    assert_eq!(
        fsm.give_way(&home, &near, &home, 0.1),
        near,
        "a small push is followed"
    );
}

#[test]
fn ground_met_while_the_stick_still_tilts_ends_the_lowering_there() {
    let r = run(
        World {
            ground_after_place_s: Some(0.2),
            ..World::default()
        },
        200.0,
    );
    assert_eq!(r.outcome, Some(Outcome::Done));
    let entered = r
        .events
        .iter()
        .find_map(|e| match e {
            Event::StateChanged {
                t_ns,
                to: PlaceDown,
                ..
            } => Some(*t_ns),
            _ => None,
        })
        .expect("Place Down");
    let contact = r
        .events
        .iter()
        .find_map(|e| match e {
            Event::GroundContact { t_ns, found: true } => Some(*t_ns),
            _ => None,
        })
        .expect("ground contact found");
    // The tilt takes at least the minimum segment time (0.5 s here).
    let after_s = (contact - entered) as f64 * 1e-9;
    assert!(
        (0.2..0.3).contains(&after_s),
        "contact {after_s} s into Place Down"
    );
}

#[test]
fn interaction_is_expected_in_pick_and_place_down_only() {
    for s in [Idle, Homing, Reach, Adjust, Grasp, Hold, MoveAway, Ungrasp] {
        assert!(!s.expects_interaction(), "{s:?}");
    }
    assert!(Pick.expects_interaction() && PlaceDown.expects_interaction());
}

#[test]
fn reach_timeout_goes_home() {
    let r = run(
        World {
            stuck: true,
            ..World::default()
        },
        200.0,
    );
    assert_eq!(r.states, vec![Homing, Reach, Homing, Idle]);
    assert_eq!(r.outcome, Some(Outcome::ReachTimeout));
}

#[test]
fn adjust_without_contact_goes_home_and_asks_to_re_perceive() {
    let r = run(
        World {
            contact_depth: None,
            ..World::default()
        },
        200.0,
    );
    assert_eq!(r.states, vec![Homing, Reach, Adjust, Homing, Idle]);
    assert_eq!(r.outcome, Some(Outcome::NoContact));
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::ReperceiveRequested { .. }))
    );
}

#[test]
fn a_hand_that_does_not_close_opens_and_goes_home() {
    let r = run(
        World {
            closes: false,
            ..World::default()
        },
        200.0,
    );
    assert_eq!(
        r.states,
        vec![Homing, Reach, Adjust, Grasp, Ungrasp, Homing, Idle]
    );
    assert_eq!(r.outcome, Some(Outcome::HandNotClosed));
}

#[test]
fn a_grasp_beside_the_stick_opens_and_touches_again_at_the_next_offset() {
    let step = sample().fsm.adjust.lateral_step;
    let r = run(
        World {
            stick_across: step,
            ..World::default()
        },
        300.0,
    );
    assert_eq!(
        r.states,
        vec![
            Homing, Reach, Adjust, Grasp, Pick, Ungrasp, Adjust, Grasp, Pick, Hold, MoveAway,
            PlaceDown, Ungrasp, Homing, Idle
        ]
    );
    assert_eq!(r.outcome, Some(Outcome::Done));
    let missed: Vec<f64> = r
        .events
        .iter()
        .filter_map(|e| match e {
            Event::GraspMissed { next_offset_m, .. } => Some(*next_offset_m),
            _ => None,
        })
        .collect();
    assert_eq!(missed, [step]);
}

#[test]
fn a_grasp_without_weight_at_every_offset_is_not_confirmed_and_asks_to_re_perceive() {
    let r = run(
        World {
            weight: 0.0,
            ..World::default()
        },
        300.0,
    );
    // The target's uncertainty lets the search try 0, +s and −s.
    assert_eq!(
        r.states,
        vec![
            Homing, Reach, Adjust, Grasp, Pick, Ungrasp, Adjust, Grasp, Pick, Ungrasp, Adjust,
            Grasp, Pick, Ungrasp, Homing, Idle
        ]
    );
    assert_eq!(r.outcome, Some(Outcome::GraspNotConfirmed));
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::ReperceiveRequested { .. }))
    );
}

#[test]
fn an_object_lost_in_pick_goes_home_with_an_event() {
    let r = run(
        World {
            drop_after_s: Some(5.0),
            ..World::default()
        },
        200.0,
    );
    assert_eq!(
        r.states,
        vec![Homing, Reach, Adjust, Grasp, Pick, Homing, Idle]
    );
    assert_eq!(r.outcome, Some(Outcome::ObjectLost));
    assert!(
        r.events
            .iter()
            .any(|e| matches!(e, Event::ObjectLost { .. }))
    );
}

#[test]
fn start_without_a_target_ends_at_once() {
    let cfg = sample().fsm;
    let k = Vector6::repeat(100.0);
    let mut fsm = Fsm::new(&cfg, Isometry3::identity(), k, Isometry3::identity(), arm());
    let mut log = Log::default();
    fsm.start(None, 0, 0, &mut log);
    assert_eq!(fsm.state(), Idle);
    assert_eq!(fsm.outcome(), Some(Outcome::NoTarget));
}

/// Steps an FSM whose TCP follows X_d exactly, with no forces, until
/// `until` holds or `max_s` passes; returns the states it went through.
fn follow(
    fsm: &mut Fsm,
    t: &mut u64,
    max_s: f64,
    log: &mut Log,
    until: impl Fn(&Fsm) -> bool,
) -> Vec<FsmState> {
    let mut states = vec![fsm.state()];
    let end = *t + (max_s * 1e9) as u64;
    while *t < end && !until(fsm) {
        *t += DT_NS;
        let x_a = fsm.desired(*t).pose;
        fsm.step(
            &FsmInput {
                task_ns: *t,
                robot_ns: *t,
                x_a: &x_a,
                force: &Vector6::zeros(),
                filtered: &Vector6::zeros(),
                hand: fsm.hand_command(),
            },
            log,
        );
        if states.last() != Some(&fsm.state()) {
            states.push(fsm.state());
        }
    }
    states
}

fn started() -> (Fsm, Log) {
    let mut cfg = sample().fsm;
    cfg.motion.min_duration_s = 0.5;
    let home = Isometry3::from_parts(Translation3::new(0.55, 0.0, 0.65), target().grasp.rotation);
    let mut fsm = Fsm::new(&cfg, home, Vector6::repeat(100.0), home, arm());
    let mut log = Log::default();
    fsm.start(Some(target()), 0, 0, &mut log);
    (fsm, log)
}

#[test]
fn abort_holds_still_then_goes_home_and_ends_aborted() {
    let (mut fsm, mut log) = started();
    let mut t = 0;
    follow(&mut fsm, &mut t, 30.0, &mut log, |f| f.state() == Reach);
    assert_eq!(fsm.state(), Reach);
    let here = fsm.desired(t).pose;
    fsm.abort(here, t, t, &mut log);
    assert_eq!(fsm.state(), SafeHold);
    let aborted_at = t;
    let states = follow(&mut fsm, &mut t, 30.0, &mut log, |f| !f.is_running());
    assert_eq!(states, [SafeHold, Homing, Idle]);
    assert_eq!(fsm.outcome(), Some(Outcome::Aborted));
    // Still for the whole hold: X_d did not move before Homing began.
    let held_until = aborted_at + (SAFE_HOLD_S * 1e9) as u64 - DT_NS;
    assert_eq!(fsm.desired(held_until).pose, here);
}

#[test]
fn stale_targets_in_reach_ask_for_fresh_ones_and_go_home() {
    let (mut fsm, mut log) = started();
    let mut t = 0;
    follow(&mut fsm, &mut t, 30.0, &mut log, |f| f.state() == Reach);
    fsm.reperceive(t, t, &mut log);
    assert!(log.0.contains(&Event::ReperceiveRequested { t_ns: t }));
    let states = follow(&mut fsm, &mut t, 30.0, &mut log, |f| !f.is_running());
    assert_eq!(states, [Homing, Idle]);
    assert_eq!(fsm.outcome(), Some(Outcome::TargetStale));
}

#[test]
fn placing_down_leans_the_held_stick_toward_the_side_and_away_from_the_wall() {
    // A stick held leaning toward the wall (+x), 20° from the vertical.
    let pose = Isometry3::from_parts(
        Translation3::new(0.5, 0.3, 0.6),
        UnitQuaternion::from_euler_angles(0.3, -0.4, 1.1),
    );
    let stick_world = Vector3::new(20f64.to_radians().sin(), 0.0, 20f64.to_radians().cos());
    let stick_in_tcp = pose.rotation.inverse() * stick_world;
    let away = lean_direction(
        [-0.04, 0.4, 0.1],
        &-Vector3::x(),
        0.3,
        0.3,
        &pose.translation.vector,
    );
    let placed = leaned(&pose, &stick_in_tcp, 0.35, &away, 0.0);
    let up = placed.rotation * stick_in_tcp;
    assert!((up.z - 0.35f64.cos()).abs() < 1e-12, "leans 0.35 rad: {up}");
    let horizontal = Vector3::new(up.x, up.y, 0.0).normalize();
    let expected = (Vector3::new(-0.04, 0.4, 0.0).normalize() - Vector3::x() * 0.3).normalize();
    assert!(
        (horizontal - expected).norm() < 1e-9,
        "{horizontal} vs {expected}"
    );
    assert_eq!(placed.translation, pose.translation);
}

#[test]
fn a_fall_line_keeps_clear_of_the_base_and_never_points_back_at_it() {
    let nearest = |hand: &Vector3<f64>, d: &Vector3<f64>| {
        let at = Vector3::new(hand.x, hand.y, 0.0);
        at.cross(&d.normalize()).norm()
    };
    // Far to the left, the whole lean away from the wall clears the base.
    let far_left = Vector3::new(0.45, 0.7, 0.55);
    let full = lean_direction([0.0, 0.4, 0.0], &-Vector3::x(), 3.0, 0.55, &far_left);
    assert_eq!(full, Vector3::new(-3.0, 1.0, 0.0));
    // Nearer the base it is cut back to the least that passes 0.55 m off.
    let near = Vector3::new(0.5, 0.35, 0.55);
    let cut = lean_direction([0.0, 0.4, 0.0], &-Vector3::x(), 3.0, 0.55, &near);
    assert!(cut.x < 0.0 && cut.x > -3.0, "{cut}");
    assert!(nearest(&near, &cut) >= 0.55, "{}", nearest(&near, &cut));
    let more = cut + Vector3::new(-0.3, 0.0, 0.0);
    assert!(nearest(&near, &more) < 0.55, "the cut is the least needed");
    // Closer than the clearance anywhere: along the circle, not inward.
    let close = Vector3::new(0.4, 0.2, 0.55);
    let along = lean_direction([0.0, 0.4, 0.0], &-Vector3::x(), 3.0, 0.55, &close);
    let outward = Vector3::new(0.4, 0.2, 0.0).normalize();
    assert!(along.dot(&outward).abs() < 1e-12, "{along}");
    assert!(
        along.x < 0.0 && along.y > 0.0,
        "off the wall, to the side: {along}"
    );
}

#[test]
fn a_move_away_straight_up_leans_outward_from_the_base() {
    let pose = Isometry3::translation(0.5, 0.3, 0.6);
    let away = lean_direction(
        [0.0, 0.0, 0.2],
        &-Vector3::x(),
        1.0,
        0.5,
        &pose.translation.vector,
    );
    let up = leaned(&pose, &Vector3::z(), 0.5, &away, 0.0).rotation * Vector3::z();
    let outward = Vector3::new(0.5, 0.3, 0.0).normalize();
    assert!((up.dot(&outward) - 0.5f64.sin()).abs() < 1e-12);
}

#[test]
fn a_stick_is_tilted_about_its_lower_end_not_the_hand() {
    let pose = Isometry3::from_parts(
        Translation3::new(0.5, 0.3, 0.6),
        UnitQuaternion::from_euler_angles(0.3, -0.4, 1.1),
    );
    let stick_world = Vector3::new(20f64.to_radians().sin(), 0.0, 20f64.to_radians().cos());
    let stick_in_tcp = pose.rotation.inverse() * stick_world;
    let below = 0.45;
    let foot = |p: &Isometry3<f64>| p.translation.vector - p.rotation * stick_in_tcp * below;
    let placed = leaned(
        &pose,
        &stick_in_tcp,
        0.35,
        &Vector3::new(-1.0, 1.0, 0.0),
        below,
    );
    assert!((foot(&placed) - foot(&pose)).norm() < 1e-12);
    let up = placed.rotation * stick_in_tcp;
    assert!((up.z - 0.35f64.cos()).abs() < 1e-12, "leans 0.35 rad: {up}");
    // The hand moved the way the stick leans, off the wall.
    assert!(placed.translation.x < pose.translation.x);
}
