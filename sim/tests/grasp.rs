//! The SoftHand catching and letting go of a stick, and the payload showing up
//! in the controller's external-torque estimate.

mod support;

use common::fri::{ClientCommand, IoDirection, IoValue, SessionState};
use common::model::DOF;
use nalgebra::{Isometry3, Point3, UnitQuaternion, Vector3};
use sim::fri::session::Answer;
use sim::fri::simulation::{SimEvent, Simulation};

/// One cycle with a zero overlay and the hand output at `hand`.
fn cycle(sim: &mut Simulation, hand: f64) -> common::fri::MonitoringMessage {
    let m = sim.monitoring_message();
    let io = IoValue::analog("SoftHandClose", IoDirection::Output, hand).unwrap();
    let cmd = ClientCommand::torque(1, m.header.sequence_counter, [0.0; 7], [0.0; 7])
        .write_io(io)
        .unwrap();
    sim.handle_command(cmd.message());
    sim.finish_cycle(Answer::OnTime);
    m
}

#[test]
fn closing_on_a_stick_carries_it_as_payload_and_opening_drops_it() {
    let mut cfg = support::sim_config();
    cfg.hand.close_time = 0.02;
    cfg.controller.external_torque_noise = [0.0; 7];
    let mut sim = support::simulation(&cfg, "paper-2kg.toml");
    while sim.session().state() != SessionState::CommandingActive {
        cycle(&mut sim, 0.0);
    }
    // Put the stick upright in the palm: its axis through the grasp point.
    let grasp_point = sim.world.tcp_pose() * Point3::from(cfg.hand.grasp_point);
    sim.world.sticks[0].pose =
        Isometry3::from_parts(grasp_point.coords.into(), UnitQuaternion::identity());
    let mut events = Vec::new();
    for _ in 0..20 {
        cycle(&mut sim, 1.0);
        events.extend(sim.drain_events().map(|(_, e)| e));
    }
    assert!(
        events.contains(&SimEvent::Grasped {
            object: "stick-2kg".into()
        }),
        "{events:?}"
    );
    assert_eq!(sim.world.grasped(), Some(0));
    // Unanswered, the controller holds the arm where it is; once it has stopped
    // sagging, the estimate is static. It compensates arm and hand only, so the
    // 2 kg hang on the joints as external torque, Jᵀ (0, 0, −m g) at the stick's centre.
    for _ in 0..600 {
        sim.finish_cycle(Answer::Missed);
    }
    assert!(!sim.session().is_commanding());
    let m = sim.monitoring_message();
    sim.finish_cycle(Answer::Missed);
    let tau = m.external_torque().unwrap();
    let q = sim.world.arm.q;
    let centre = sim.world.stick_pose(0).translation.vector;
    let k = sim.world.arm.kinematics();
    let p_link7 = k.poses[DOF].inverse_transform_point(&Point3::from(centre));
    let j = sim.world.arm.model().point_jacobian(&q, DOF, &p_link7);
    let expected = j.transpose() * Vector3::new(0.0, 0.0, -2.0 * 9.81);
    let error = (nalgebra::SVector::<f64, 7>::from(*tau) - expected).norm();
    eprintln!(
        "external torque {tau:?}\nexpected {:?}\nerror {error:.3} N m",
        expected.as_slice()
    );
    assert!(error < 0.05 * expected.norm(), "error {error}");
    while !sim.session().is_commanding() {
        cycle(&mut sim, 1.0);
    }
    assert_eq!(sim.world.grasped(), Some(0), "still held");

    for _ in 0..50 {
        cycle(&mut sim, 0.0);
        events.extend(sim.drain_events().map(|(_, e)| e));
    }
    assert!(
        events.contains(&SimEvent::Released {
            object: "stick-2kg".into()
        }),
        "{events:?}"
    );
    assert_eq!(sim.world.grasped(), None);
    for _ in 0..2500 {
        cycle(&mut sim, 0.0);
    }
    let s = &sim.world.sticks[0];
    let (a, b) = s.axis_points();
    eprintln!(
        "after release: ends at z {:.3} / {:.3} m, speed {:.2e} m/s",
        a.z,
        b.z,
        s.velocity.norm()
    );
    assert!(
        a.z.min(b.z) > 0.0 && a.z.min(b.z) < 0.05,
        "it rests on the floor"
    );
    assert!(s.velocity.norm() < 0.01, "it has settled");
}
