//! Conformance with datagrams written by KUKA's FRI Client SDK 2.7.

use common::fri::{
    ClientCommand, ClientCommandMode, CommandMessage, ConnectionQuality, DriveState,
    MAX_DATAGRAM_LEN, MonitoringMessage, OverlayType, SessionState,
};

const CMD_27: &[u8] = include_bytes!("data/fri/cmd_27.bin");
const MON_27: &[u8] = include_bytes!("data/fri/mon_27.bin");

fn joints(f: impl Fn(f64) -> f64) -> [f64; 7] {
    std::array::from_fn(|i| f(i as f64))
}

#[test]
fn sdk_command_decodes_to_documented_values() {
    let cmd = CommandMessage::decode(CMD_27).expect("cmd_27.bin decodes");
    assert_eq!(cmd.header.sequence_counter, 3);
    assert_eq!(cmd.header.reflected_sequence_counter, 42);
    assert_eq!(cmd.joint_position(), Some(&joints(|i| 0.5 + i)));
    let torque = cmd.joint_torque().expect("jointTorque present");
    assert_eq!(torque, &joints(|i| -i));
    assert!(torque[0].is_sign_negative(), "SDK wrote -0.0 for joint 1");
    let data = cmd.command_data.expect("commandData present");
    assert_eq!(data.cartesian_wrench_feed_forward, None);
    assert!(data.write_io_request.is_empty());
    assert!(data.commanded_transformations.is_empty());
}

#[test]
fn documented_command_values_encode_to_sdk_bytes() {
    let command = ClientCommand::torque(3, 42, joints(|i| 0.5 + i), joints(|i| -i));
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let len = command.encode(&mut out).expect("encodes");
    assert_eq!(len, 151);
    assert_eq!(&out[..len], CMD_27);
}

#[test]
fn sdk_monitoring_decodes_to_documented_values() {
    let mon = MonitoringMessage::decode(MON_27).expect("mon_27.bin decodes");
    assert_eq!(mon.header.sequence_counter, 42);
    assert_eq!(mon.header.reflected_sequence_counter, 7);

    assert_eq!(mon.session_state(), Some(SessionState::CommandingActive));
    assert_eq!(mon.quality(), Some(ConnectionQuality::Excellent));
    assert_eq!(mon.send_period_ms(), Some(2));
    assert_eq!(mon.receive_multiplier(), Some(1));

    let robot = mon.robot_info.expect("robotInfo present");
    assert_eq!(robot.number_of_joints, Some(7));
    assert_eq!(robot.drive_state, Some([DriveState::Active; 7]));
    assert_eq!(robot.safety_state, None);

    assert_eq!(
        mon.measured_joint_position(),
        Some(&joints(|i| 0.1 * (i + 1.0)))
    );
    assert_eq!(mon.measured_torque(), Some(&joints(|i| i + 1.0)));
    assert_eq!(mon.external_torque(), None);
    assert_eq!(mon.commanded_torque(), None);
    assert_eq!(mon.timestamp_ns(), None);

    assert_eq!(
        mon.ipo_joint_position(),
        Some(&joints(|i| 0.01 * (i + 1.0)))
    );
    let ipo = mon.ipo_data.expect("ipoData present");
    assert_eq!(ipo.client_command_mode, Some(ClientCommandMode::Torque));
    assert_eq!(ipo.overlay_type, Some(OverlayType::Joint));
}

#[test]
fn sdk_monitoring_reencodes_to_the_same_bytes() {
    let mon = MonitoringMessage::decode(MON_27).expect("mon_27.bin decodes");
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let len = mon.encode(&mut out).expect("encodes");
    assert_eq!(&out[..len], MON_27);
}
