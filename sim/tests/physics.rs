//! Physics checks on the sans-IO simulation: a gravity-compensated arm holds still,
//! a dropped stick settles on the floor.

mod support;

use common::fri::SessionState;
use common::model::RobotModel;
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use sim::fri::session::Answer;
use sim::fri::simulation::Simulation;
use sim::physics::arm::{Actuation, Arm};
use sim::physics::hand::SoftHand;
use sim::physics::stick::Stick;
use sim::physics::world::World;
use sim::scene::scenario::StickShape;

/// Answers every cycle with a zero overlay until the session is active.
fn activate(sim: &mut Simulation) {
    for _ in 0..5000 {
        let m = sim.monitoring_message();
        if m.session_state() == Some(SessionState::CommandingActive) {
            return;
        }
        let cmd =
            common::fri::ClientCommand::torque(1, m.header.sequence_counter, [0.0; 7], [0.0; 7]);
        sim.handle_command(cmd.message());
        sim.finish_cycle(Answer::OnTime);
    }
    panic!("session never became active");
}

#[test]
fn zero_overlay_holds_the_arm_still_within_a_millimetre_for_ten_seconds() {
    let cfg = support::sim_config();
    let mut sim = support::simulation(&cfg, "paper-2kg.toml");
    activate(&mut sim);
    let start = sim.world.tcp_pose().translation.vector;
    let t0 = sim.time();
    let mut worst: f64 = 0.0;
    while sim.time() < t0 + 10.0 {
        let m = sim.monitoring_message();
        let cmd =
            common::fri::ClientCommand::torque(1, m.header.sequence_counter, [0.0; 7], [0.0; 7]);
        sim.handle_command(cmd.message());
        sim.finish_cycle(Answer::OnTime);
        worst = worst.max((sim.world.tcp_pose().translation.vector - start).norm());
    }
    eprintln!("TCP drift over 10 s with zero overlay: {:.3e} m", worst);
    assert_eq!(sim.session().state(), SessionState::CommandingActive);
    assert!(worst < 1e-3, "drifted {worst} m");
}

#[test]
fn without_gravity_compensation_the_arm_sags() {
    let cfg = support::sim_config();
    let mut sim = support::simulation(&cfg, "paper-2kg.toml");
    activate(&mut sim);
    sim.controller_mut().compensate_gravity = false;
    let z0 = sim.world.tcp_pose().translation.z;
    for _ in 0..100 {
        let m = sim.monitoring_message();
        let cmd =
            common::fri::ClientCommand::torque(1, m.header.sequence_counter, [0.0; 7], [0.0; 7]);
        sim.handle_command(cmd.message());
        sim.finish_cycle(Answer::OnTime);
    }
    let drop = z0 - sim.world.tcp_pose().translation.z;
    eprintln!("TCP dropped {drop:.3} m in 0.2 s without compensation");
    assert!(drop > 0.02, "dropped only {drop} m");
}

fn free_world(stick: Stick) -> World {
    let cfg = support::sim_config();
    let robot = support::robot_config(&cfg);
    let model = RobotModel::from_config(&robot).unwrap();
    let q = support::scenario("paper-2kg.toml").initial_joint_position();
    let arm = Arm::new(model, cfg.physics.clone(), q);
    World::new(
        arm,
        vec![stick],
        SoftHand::new(cfg.hand.clone()),
        cfg.contact.clone(),
        0.8,
    )
}

#[test]
fn a_stick_dropped_from_thirty_centimetres_comes_to_rest_on_the_floor() {
    for shape in [StickShape::Capsule, StickShape::Cylinder] {
        let radius = 0.02;
        // Slightly tilted so it hits with one end first, then rolls and settles.
        let stick = Stick {
            name: "dropped".into(),
            shape,
            length: 1.0,
            radius,
            mass: 1.0,
            friction: 0.6,
            pose: Isometry3::from_parts(
                Translation3::new(0.1, 0.5, 0.3 + radius + 0.03),
                UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2 + 0.06, 0.3),
            ),
            velocity: Vector3::zeros(),
            angular_velocity: Vector3::zeros(),
        };
        let mut world = free_world(stick);
        let hold = Actuation {
            torque: world.arm.terms().gravity,
            damping: nalgebra::SVector::<f64, 7>::zeros(),
        };
        let dt = 1.0 / 5000.0;
        let mut lowest: f64 = f64::MAX;
        let mut late_positions = Vec::new();
        for i in 0..(4.0 / dt) as usize {
            let act = Actuation {
                torque: world.arm.terms().gravity,
                ..hold
            };
            world.substep(dt, &act, &[0.0; 6]);
            let (a, b) = world.sticks[0].axis_points();
            lowest = lowest.min(a.z.min(b.z));
            if i as f64 * dt > 3.5 {
                late_positions.push(world.sticks[0].pose.translation.vector);
            }
        }
        let s = &world.sticks[0];
        let (a, b) = s.axis_points();
        let spread = late_positions
            .iter()
            .map(|p| (p - late_positions[0]).norm())
            .fold(0.0, f64::max);
        eprintln!(
            "{shape:?}: axis ends at z {:.4} / {:.4} m, speed {:.2e} m/s, deepest overlap {:.2e} m, motion in the last 0.5 s {:.2e} m",
            a.z,
            b.z,
            s.velocity.norm(),
            world.max_depth,
            spread
        );
        assert!(
            (a.z - radius).abs() < 2e-3 && (b.z - radius).abs() < 2e-3,
            "{shape:?} lies flat on the floor"
        );
        // The impact compresses the penalty spring by about v·sqrt(m/k); the axis
        // itself never reaches the floor.
        assert!(lowest > 0.0, "{shape:?} tunnelled to {lowest}");
        assert!(
            world.max_depth < radius,
            "{shape:?} overlap {}",
            world.max_depth
        );
        assert!(
            s.velocity.norm() < 1e-3 && s.angular_velocity.norm() < 1e-2,
            "{shape:?} still moving"
        );
        assert!(spread < 2e-4, "{shape:?} jitters by {spread} m");
    }
}

#[test]
fn a_leaning_stick_stays_put() {
    let cfg = support::sim_config();
    let mut sim = support::simulation(&cfg, "paper-2kg.toml");
    let start = sim.world.sticks[0].pose.translation.vector;
    activate(&mut sim);
    for _ in 0..2500 {
        sim.finish_cycle(Answer::Missed);
    }
    let moved = (sim.world.sticks[0].pose.translation.vector - start).norm();
    eprintln!("leaning stick moved {moved:.2e} m in {:.1} s", sim.time());
    assert!(moved < 2e-3, "moved {moved} m");
}
