//! The hand-written codec against the prost types generated from `fri.proto`, the
//! schema of record: same values both ways, same bytes, and no panics on garbage.

use common::fri::proto;
use common::fri::*;
use proptest::prelude::*;
use prost::Message;

fn to_proto_header(identifier: u32, h: &Header) -> proto::MessageHeader {
    proto::MessageHeader {
        message_identifier: identifier,
        sequence_counter: h.sequence_counter,
        reflected_sequence_counter: h.reflected_sequence_counter,
    }
}

fn to_proto_joints(values: &Option<[f64; 7]>) -> Option<proto::JointValues> {
    values.map(|v| proto::JointValues { value: v.to_vec() })
}

fn to_proto_cartesian(values: &Option<[f64; 6]>) -> Option<proto::CartesianVector> {
    values.map(|v| proto::CartesianVector {
        element: v.to_vec(),
    })
}

fn to_proto_timestamp(t: &TimeStamp) -> proto::TimeStamp {
    proto::TimeStamp {
        sec: t.sec,
        nanosec: t.nanosec,
    }
}

fn to_proto_transformation(t: &Transformation) -> proto::QuaternionTransformation {
    proto::QuaternionTransformation {
        name: t.name.as_str().to_owned(),
        element: t.element.to_vec(),
        timestamp: t.timestamp.as_ref().map(to_proto_timestamp),
    }
}

fn to_proto_io(io: &IoValue) -> proto::FriIoValue {
    proto::FriIoValue {
        name: io.name.as_str().to_owned(),
        r#type: io.io_type.into(),
        direction: io.direction.into(),
        digital_value: io.digital_value,
        analog_value: io.analog_value,
    }
}

fn to_proto_redundancy(r: &RedundancyInformation) -> proto::RedundancyInformation {
    proto::RedundancyInformation {
        strategy: r.strategy.into(),
        value: r.value,
    }
}

fn to_proto_monitoring(m: &MonitoringMessage) -> proto::FriMonitoringMessage {
    proto::FriMonitoringMessage {
        header: to_proto_header(MONITORING_MESSAGE_ID, &m.header),
        robot_info: m.robot_info.map(|r| proto::RobotInfo {
            number_of_joints: r.number_of_joints,
            safety_state: r.safety_state.map(i32::from),
            drive_state: r
                .drive_state
                .iter()
                .flatten()
                .map(|&s| i32::from(s))
                .collect(),
            operation_mode: r.operation_mode.map(i32::from),
            control_mode: r.control_mode.map(i32::from),
        }),
        monitor_data: m.monitor_data.as_ref().map(|d| proto::MessageMonitorData {
            measured_joint_position: to_proto_joints(&d.measured_joint_position),
            measured_torque: to_proto_joints(&d.measured_torque),
            commanded_torque: to_proto_joints(&d.commanded_torque),
            external_torque: to_proto_joints(&d.external_torque),
            external_force: to_proto_cartesian(&d.external_force),
            read_io_request: d.read_io_request.iter().map(to_proto_io).collect(),
            measured_cartesian_pose: d
                .measured_cartesian_pose
                .as_ref()
                .map(to_proto_transformation),
            measured_redundancy_information: d
                .measured_redundancy_information
                .as_ref()
                .map(to_proto_redundancy),
            timestamp: d.timestamp.as_ref().map(to_proto_timestamp),
        }),
        connection_info: m.connection_info.map(|c| proto::ConnectionInfo {
            session_state: c.session_state.into(),
            quality: c.quality.into(),
            send_period: c.send_period,
            receive_multiplier: c.receive_multiplier,
        }),
        ipo_data: m.ipo_data.as_ref().map(|d| proto::MessageIpoData {
            joint_position: to_proto_joints(&d.joint_position),
            cartesian_pose: d.cartesian_pose.as_ref().map(to_proto_transformation),
            redundancy_information: d.redundancy_information.as_ref().map(to_proto_redundancy),
            client_command_mode: d.client_command_mode.map(i32::from),
            overlay_type: d.overlay_type.map(i32::from),
            tracking_performance: d.tracking_performance,
        }),
        requested_transformations: m
            .requested_transformations
            .iter()
            .map(to_proto_transformation)
            .collect(),
    }
}

fn to_proto_command(m: &CommandMessage) -> proto::FriCommandMessage {
    proto::FriCommandMessage {
        header: to_proto_header(COMMAND_MESSAGE_ID, &m.header),
        command_data: m.command_data.as_ref().map(|d| proto::MessageCommandData {
            joint_position: to_proto_joints(&d.joint_position),
            cartesian_wrench_feed_forward: to_proto_cartesian(&d.cartesian_wrench_feed_forward),
            joint_torque: to_proto_joints(&d.joint_torque),
            commanded_transformations: d
                .commanded_transformations
                .iter()
                .map(to_proto_transformation)
                .collect(),
            write_io_request: d.write_io_request.iter().map(to_proto_io).collect(),
            cartesian_pose: d.cartesian_pose.as_ref().map(to_proto_transformation),
            redundancy_information: d.redundancy_information.as_ref().map(to_proto_redundancy),
        }),
    }
}

fn frame(payload: &[u8]) -> Vec<u8> {
    let mut datagram = (payload.len() as u32).to_le_bytes().to_vec();
    datagram.extend_from_slice(payload);
    datagram.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    datagram
}

fn finite() -> impl Strategy<Value = f64> {
    use proptest::num::f64::{NEGATIVE, NORMAL, POSITIVE, SUBNORMAL, ZERO};
    POSITIVE | NEGATIVE | NORMAL | SUBNORMAL | ZERO
}

fn joints() -> impl Strategy<Value = [f64; 7]> {
    prop::array::uniform7(finite())
}

fn name() -> impl Strategy<Value = Name> {
    // Up to 16 characters of up to 4 bytes each stays within the 64-byte limit.
    "\\PC{0,16}".prop_map(|s| Name::new(&s).expect("at most 64 bytes"))
}

macro_rules! one_of {
    ($($value:expr),+ $(,)?) => {
        prop_oneof![$(Just($value)),+]
    };
}

fn timestamp() -> impl Strategy<Value = TimeStamp> {
    (any::<u32>(), any::<u32>()).prop_map(|(sec, nanosec)| TimeStamp { sec, nanosec })
}

fn transformation() -> impl Strategy<Value = Transformation> {
    (
        name(),
        prop::array::uniform7(finite()),
        prop::option::of(timestamp()),
    )
        .prop_map(|(name, element, timestamp)| Transformation {
            name,
            element,
            timestamp,
        })
}

fn transformations() -> impl Strategy<Value = Transformations> {
    prop::collection::vec(transformation(), 0..=MAX_TRANSFORMATIONS)
        .prop_map(|v| Transformations::from_slice(&v).expect("within capacity"))
}

fn io_value() -> impl Strategy<Value = IoValue> {
    (
        name(),
        one_of![IoType::Boolean, IoType::Digital, IoType::Analog],
        one_of![IoDirection::Input, IoDirection::Output],
        prop::option::of(any::<u64>()),
        prop::option::of(finite()),
    )
        .prop_map(
            |(name, io_type, direction, digital_value, analog_value)| IoValue {
                name,
                io_type,
                direction,
                digital_value,
                analog_value,
            },
        )
}

fn io_values() -> impl Strategy<Value = IoValues> {
    prop::collection::vec(io_value(), 0..=MAX_IO_VALUES)
        .prop_map(|v| IoValues::from_slice(&v).expect("within capacity"))
}

fn redundancy() -> impl Strategy<Value = RedundancyInformation> {
    (
        one_of![RedundancyStrategy::E1, RedundancyStrategy::None],
        finite(),
    )
        .prop_map(|(strategy, value)| RedundancyInformation { strategy, value })
}

fn header() -> impl Strategy<Value = Header> {
    (any::<u32>(), any::<u32>()).prop_map(|(sequence_counter, reflected_sequence_counter)| Header {
        sequence_counter,
        reflected_sequence_counter,
    })
}

fn robot_info() -> impl Strategy<Value = RobotInfo> {
    let drive = one_of![
        DriveState::Off,
        DriveState::Transitioning,
        DriveState::Active
    ];
    (
        prop::option::of(any::<i32>()),
        prop::option::of(one_of![
            SafetyState::NormalOperation,
            SafetyState::SafetyStopLevel0,
            SafetyState::SafetyStopLevel1,
            SafetyState::SafetyStopLevel2,
        ]),
        prop::option::of(prop::array::uniform7(drive)),
        prop::option::of(one_of![
            OperationMode::TestMode1,
            OperationMode::TestMode2,
            OperationMode::AutomaticMode,
        ]),
        prop::option::of(one_of![
            ControlMode::PositionControlMode,
            ControlMode::CartesianImpedanceControlMode,
            ControlMode::JointImpedanceControlMode,
            ControlMode::NoControlMode,
        ]),
    )
        .prop_map(
            |(number_of_joints, safety_state, drive_state, operation_mode, control_mode)| {
                RobotInfo {
                    number_of_joints,
                    safety_state,
                    drive_state,
                    operation_mode,
                    control_mode,
                }
            },
        )
}

fn connection_info() -> impl Strategy<Value = ConnectionInfo> {
    (
        one_of![
            SessionState::Idle,
            SessionState::MonitoringWait,
            SessionState::MonitoringReady,
            SessionState::CommandingWait,
            SessionState::CommandingActive,
        ],
        one_of![
            ConnectionQuality::Poor,
            ConnectionQuality::Fair,
            ConnectionQuality::Good,
            ConnectionQuality::Excellent,
        ],
        prop::option::of(any::<u32>()),
        prop::option::of(any::<u32>()),
    )
        .prop_map(
            |(session_state, quality, send_period, receive_multiplier)| ConnectionInfo {
                session_state,
                quality,
                send_period,
                receive_multiplier,
            },
        )
}

fn monitor_data() -> impl Strategy<Value = MonitorData> {
    (
        prop::option::of(joints()),
        prop::option::of(joints()),
        prop::option::of(joints()),
        prop::option::of(joints()),
        prop::option::of(prop::array::uniform6(finite())),
        io_values(),
        prop::option::of(transformation()),
        prop::option::of(redundancy()),
        prop::option::of(timestamp()),
    )
        .prop_map(
            |(
                measured_joint_position,
                measured_torque,
                commanded_torque,
                external_torque,
                external_force,
                read_io_request,
                measured_cartesian_pose,
                measured_redundancy_information,
                timestamp,
            )| MonitorData {
                measured_joint_position,
                measured_torque,
                commanded_torque,
                external_torque,
                external_force,
                read_io_request,
                measured_cartesian_pose,
                measured_redundancy_information,
                timestamp,
            },
        )
}

fn ipo_data() -> impl Strategy<Value = IpoData> {
    (
        prop::option::of(joints()),
        prop::option::of(transformation()),
        prop::option::of(redundancy()),
        prop::option::of(one_of![
            ClientCommandMode::NoCommandMode,
            ClientCommandMode::JointPosition,
            ClientCommandMode::Wrench,
            ClientCommandMode::Torque,
            ClientCommandMode::CartesianPose,
        ]),
        prop::option::of(one_of![
            OverlayType::NoOverlay,
            OverlayType::Joint,
            OverlayType::Cartesian
        ]),
        prop::option::of(finite()),
    )
        .prop_map(
            |(
                joint_position,
                cartesian_pose,
                redundancy_information,
                client_command_mode,
                overlay_type,
                tracking_performance,
            )| IpoData {
                joint_position,
                cartesian_pose,
                redundancy_information,
                client_command_mode,
                overlay_type,
                tracking_performance,
            },
        )
}

/// Monitoring messages small enough for one datagram: the IO list and the
/// transformations are drawn from full capacity only one at a time.
fn monitoring() -> impl Strategy<Value = MonitoringMessage> {
    (
        header(),
        prop::option::of(robot_info()),
        prop::option::of(monitor_data()),
        prop::option::of(connection_info()),
        prop::option::of(ipo_data()),
        prop::collection::vec(transformation(), 0..=2),
    )
        .prop_map(
            |(header, robot_info, monitor_data, connection_info, ipo_data, transformations)| {
                MonitoringMessage {
                    header,
                    robot_info,
                    monitor_data,
                    connection_info,
                    ipo_data,
                    requested_transformations: Transformations::from_slice(&transformations)
                        .expect("within capacity"),
                }
            },
        )
}

fn command_data() -> impl Strategy<Value = CommandData> {
    (
        prop::option::of(joints()),
        prop::option::of(prop::array::uniform6(finite())),
        prop::option::of(joints()),
        transformations(),
        io_values(),
        prop::option::of(transformation()),
        prop::option::of(redundancy()),
    )
        .prop_map(
            |(
                joint_position,
                cartesian_wrench_feed_forward,
                joint_torque,
                commanded_transformations,
                write_io_request,
                cartesian_pose,
                redundancy_information,
            )| CommandData {
                joint_position,
                cartesian_wrench_feed_forward,
                joint_torque,
                commanded_transformations,
                write_io_request,
                cartesian_pose,
                redundancy_information,
            },
        )
}

fn command() -> impl Strategy<Value = CommandMessage> {
    (header(), prop::option::of(command_data())).prop_map(|(header, command_data)| CommandMessage {
        header,
        command_data,
    })
}

/// Encodes with ours, or `None` when the drawn message is larger than a datagram.
fn encode_ours(encode: impl FnOnce(&mut [u8]) -> Result<usize, FriError>) -> Option<Vec<u8>> {
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    match encode(&mut out) {
        Ok(len) => Some(out[..len].to_vec()),
        Err(FriError::EncodeOverflow { capacity }) => {
            assert_eq!(capacity, MAX_DATAGRAM_LEN);
            None
        }
        Err(e) => panic!("valid message refused: {e}"),
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(512))]

    #[test]
    fn monitoring_ours_to_prost(m in monitoring()) {
        let Some(datagram) = encode_ours(|out| m.encode(out)) else { return Ok(()) };
        let payload = unframe(&datagram).expect("our frame is valid");
        let decoded = proto::FriMonitoringMessage::decode(payload).expect("prost decodes ours");
        prop_assert_eq!(&decoded, &to_proto_monitoring(&m));
        prop_assert_eq!(decoded.encode_to_vec(), payload.to_vec());
    }

    #[test]
    fn monitoring_prost_to_ours(m in monitoring()) {
        let payload = to_proto_monitoring(&m).encode_to_vec();
        prop_assume!(payload.len() + FRAME_OVERHEAD <= MAX_DATAGRAM_LEN);
        let decoded = MonitoringMessage::decode(&frame(&payload)).expect("ours decodes prost");
        prop_assert_eq!(decoded, m);
        prop_assert_eq!(to_proto_monitoring(&decoded), to_proto_monitoring(&m));
    }

    #[test]
    fn monitoring_round_trip(m in monitoring()) {
        let Some(datagram) = encode_ours(|out| m.encode(out)) else { return Ok(()) };
        prop_assert_eq!(MonitoringMessage::decode(&datagram), Ok(m));
    }

    #[test]
    fn command_ours_to_prost(m in command()) {
        let Some(datagram) = encode_ours(|out| m.encode(out)) else { return Ok(()) };
        let payload = unframe(&datagram).expect("our frame is valid");
        let decoded = proto::FriCommandMessage::decode(payload).expect("prost decodes ours");
        prop_assert_eq!(&decoded, &to_proto_command(&m));
        prop_assert_eq!(decoded.encode_to_vec(), payload.to_vec());
    }

    #[test]
    fn command_prost_to_ours(m in command()) {
        let payload = to_proto_command(&m).encode_to_vec();
        prop_assume!(payload.len() + FRAME_OVERHEAD <= MAX_DATAGRAM_LEN);
        let decoded = CommandMessage::decode(&frame(&payload)).expect("ours decodes prost");
        prop_assert_eq!(decoded, m);
    }

    #[test]
    fn command_round_trip(m in command()) {
        let Some(datagram) = encode_ours(|out| m.encode(out)) else { return Ok(()) };
        prop_assert_eq!(CommandMessage::decode(&datagram), Ok(m));
    }

    #[test]
    fn arbitrary_datagrams_never_panic(bytes in prop::collection::vec(any::<u8>(), 0..1600)) {
        let _ = MonitoringMessage::decode(&bytes);
        let _ = CommandMessage::decode(&bytes);
    }

    #[test]
    fn arbitrary_payloads_in_a_valid_frame_never_panic(
        payload in prop::collection::vec(any::<u8>(), 0..1492),
    ) {
        let datagram = frame(&payload);
        let _ = MonitoringMessage::decode(&datagram);
        let _ = CommandMessage::decode(&datagram);
    }

    #[test]
    fn corrupted_valid_messages_never_panic(
        m in monitoring(),
        c in command(),
        flips in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
    ) {
        for payload in [to_proto_monitoring(&m).encode_to_vec(), to_proto_command(&c).encode_to_vec()] {
            let mut payload = payload;
            for (index, value) in &flips {
                let i = index.index(payload.len());
                payload[i] ^= value;
            }
            let datagram = frame(&payload);
            let _ = MonitoringMessage::decode(&datagram);
            let _ = CommandMessage::decode(&datagram);
        }
    }
}
