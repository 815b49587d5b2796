//! Malformed and unusual datagrams: each gives its typed error, or the right values.

use common::fri::proto;
use common::fri::*;
use prost::Message;

const CMD_27: &[u8] = include_bytes!("data/fri/cmd_27.bin");
const MON_27: &[u8] = include_bytes!("data/fri/mon_27.bin");

fn frame(payload: &[u8]) -> Vec<u8> {
    let mut datagram = (payload.len() as u32).to_le_bytes().to_vec();
    datagram.extend_from_slice(payload);
    datagram.extend_from_slice(&crc32fast::hash(payload).to_le_bytes());
    datagram
}

fn payload_of(datagram: &[u8]) -> Vec<u8> {
    datagram[4..datagram.len() - 4].to_vec()
}

fn header(identifier: u32) -> proto::MessageHeader {
    proto::MessageHeader {
        message_identifier: identifier,
        sequence_counter: 1,
        reflected_sequence_counter: 2,
    }
}

fn command_with(data: proto::MessageCommandData) -> Vec<u8> {
    frame(
        &proto::FriCommandMessage {
            header: header(COMMAND_MESSAGE_ID),
            command_data: Some(data),
        }
        .encode_to_vec(),
    )
}

fn io(name: &str) -> proto::FriIoValue {
    proto::FriIoValue {
        name: name.to_owned(),
        r#type: IoType::Boolean.into(),
        direction: IoDirection::Output.into(),
        digital_value: Some(1),
        analog_value: None,
    }
}

#[test]
fn short_datagrams() {
    assert_eq!(
        CommandMessage::decode(&[]),
        Err(FriError::TooShort { len: 0 })
    );
    assert_eq!(
        MonitoringMessage::decode(&CMD_27[..7]),
        Err(FriError::TooShort { len: 7 })
    );
}

#[test]
fn oversize_datagram() {
    let payload = vec![0u8; MAX_DATAGRAM_LEN - FRAME_OVERHEAD + 1];
    assert_eq!(
        CommandMessage::decode(&frame(&payload)),
        Err(FriError::Oversize { len: 1501 })
    );
}

#[test]
fn length_field_mismatch() {
    let mut datagram = CMD_27.to_vec();
    datagram[0] = 0x90;
    assert_eq!(
        CommandMessage::decode(&datagram),
        Err(FriError::LengthMismatch {
            declared: 0x90,
            actual: 0x8f
        })
    );
}

#[test]
fn bad_crc() {
    let mut datagram = CMD_27.to_vec();
    datagram[20] ^= 1;
    assert!(matches!(
        CommandMessage::decode(&datagram),
        Err(FriError::BadCrc {
            received: 0xf6c6_244c,
            ..
        })
    ));
}

#[test]
fn wrong_identifier() {
    assert_eq!(
        MonitoringMessage::decode(CMD_27),
        Err(FriError::WrongIdentifier {
            expected: MONITORING_MESSAGE_ID,
            found: COMMAND_MESSAGE_ID
        })
    );
    assert_eq!(
        CommandMessage::decode(MON_27),
        Err(FriError::WrongIdentifier {
            expected: COMMAND_MESSAGE_ID,
            found: MONITORING_MESSAGE_ID
        })
    );
}

#[test]
fn truncated_protobuf() {
    let payload = payload_of(CMD_27);
    for cut in [1, 3, 12, 100, payload.len() - 1] {
        assert_eq!(
            CommandMessage::decode(&frame(&payload[..cut])),
            Err(FriError::Truncated),
            "cut at {cut}"
        );
    }
}

#[test]
fn invalid_protobuf() {
    // header field 1 sent as fixed32 instead of a submessage
    assert!(matches!(
        CommandMessage::decode(&frame(&[0x0d, 0, 0, 0, 0])),
        Err(FriError::InvalidProtobuf { .. })
    ));
    // field number 0
    assert!(matches!(
        CommandMessage::decode(&frame(&[0x00, 0x00])),
        Err(FriError::InvalidProtobuf { .. })
    ));
    // an 11-byte varint
    assert!(matches!(
        CommandMessage::decode(&frame(&[
            0xa0, 0x01, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x01
        ])),
        Err(FriError::InvalidProtobuf { .. })
    ));
    // a group closed with another field number
    assert!(matches!(
        CommandMessage::decode(&frame(&[0xbb, 0x01, 0xc4, 0x01])),
        Err(FriError::InvalidProtobuf { .. })
    ));
}

#[test]
fn missing_required_fields() {
    assert_eq!(
        CommandMessage::decode(&frame(&[])),
        Err(FriError::MissingField {
            field: "FRICommandMessage.header"
        })
    );
    // header with identifier and sequenceCounter only
    let payload = [0x0a, 0x06, 0x08, 0x81, 0x80, 0x0d, 0x10, 0x03];
    assert_eq!(
        CommandMessage::decode(&frame(&payload)),
        Err(FriError::MissingField {
            field: "MessageHeader.reflectedSequenceCounter"
        })
    );
    let mut io = io("out");
    io.name = String::new();
    let mut without_type = proto::FriIoValue::encode_to_vec(&io);
    // drop `type` (bytes 2..4: key 0x10, value 0)
    without_type.drain(2..4);
    let mut data = vec![0x2a, without_type.len() as u8];
    data.extend_from_slice(&without_type);
    let mut payload = proto::FriCommandMessage {
        header: header(COMMAND_MESSAGE_ID),
        command_data: None,
    }
    .encode_to_vec();
    payload.push(0x12);
    payload.push(data.len() as u8);
    payload.extend_from_slice(&data);
    assert_eq!(
        CommandMessage::decode(&frame(&payload)),
        Err(FriError::MissingField {
            field: "FriIOValue.type"
        })
    );
}

#[test]
fn duplicate_submessage() {
    let mut payload = payload_of(CMD_27);
    payload.extend_from_slice(&payload_of(CMD_27)[..10]);
    assert_eq!(
        CommandMessage::decode(&frame(&payload)),
        Err(FriError::DuplicateField {
            field: "FRICommandMessage.header"
        })
    );
}

#[test]
fn non_finite_joint_values() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        let mut payload = payload_of(CMD_27);
        // the second jointTorque double: after 13 bytes of header/commandData prefix,
        // 65 of jointPosition, 2 of jointTorque prefix, 9 of its first value and a key
        let at = 13 + 65 + 2 + 9 + 1;
        payload[at..at + 8].copy_from_slice(&bad.to_le_bytes());
        assert_eq!(
            CommandMessage::decode(&frame(&payload)),
            Err(FriError::NonFinite {
                field: "MessageCommandData.jointTorque"
            })
        );
        let command = ClientCommand::torque(1, 2, [0.0; 7], [0.0, bad, 0.0, 0.0, 0.0, 0.0, 0.0]);
        assert_eq!(
            command.encode(&mut [0u8; MAX_DATAGRAM_LEN]),
            Err(FriError::NonFinite {
                field: "MessageCommandData.jointTorque"
            })
        );
    }
}

#[test]
fn wrong_joint_count() {
    for count in [0, 6, 8] {
        let datagram = command_with(proto::MessageCommandData {
            joint_position: Some(proto::JointValues {
                value: vec![0.0; count],
            }),
            ..Default::default()
        });
        assert_eq!(
            CommandMessage::decode(&datagram),
            Err(FriError::WrongJointCount {
                field: "MessageCommandData.jointPosition",
                count
            })
        );
    }
    let datagram = command_with(proto::MessageCommandData {
        cartesian_wrench_feed_forward: Some(proto::CartesianVector {
            element: vec![0.0; 7],
        }),
        ..Default::default()
    });
    assert_eq!(
        CommandMessage::decode(&datagram),
        Err(FriError::WrongElementCount {
            field: "MessageCommandData.cartesianWrenchFeedForward",
            expected: 6,
            count: 7
        })
    );
}

#[test]
fn string_too_long() {
    let datagram = command_with(proto::MessageCommandData {
        write_io_request: vec![io(&"x".repeat(65))],
        ..Default::default()
    });
    assert_eq!(
        CommandMessage::decode(&datagram),
        Err(FriError::StringTooLong { len: 65 })
    );
    assert_eq!(
        Name::new(&"x".repeat(65)),
        Err(FriError::StringTooLong { len: 65 })
    );
    assert_eq!(Name::new(&"x".repeat(64)).map(|n| n.as_str().len()), Ok(64));
}

#[test]
fn too_many_io_values() {
    let datagram = command_with(proto::MessageCommandData {
        write_io_request: (0..=MAX_IO_VALUES).map(|i| io(&format!("io{i}"))).collect(),
        ..Default::default()
    });
    assert_eq!(
        CommandMessage::decode(&datagram),
        Err(FriError::TooManyValues {
            capacity: MAX_IO_VALUES
        })
    );
    let mut command = ClientCommand::torque(1, 2, [0.0; 7], [0.0; 7]);
    for i in 0..MAX_IO_VALUES {
        let value =
            IoValue::boolean(&format!("io{i}"), IoDirection::Output, true).expect("name fits");
        command = command.write_io(value).expect("within capacity");
    }
    let extra = IoValue::boolean("extra", IoDirection::Output, true).expect("name fits");
    assert_eq!(
        command.write_io(extra),
        Err(FriError::TooManyValues {
            capacity: MAX_IO_VALUES
        })
    );
}

#[test]
fn unknown_enum_value() {
    let payload = proto::FriMonitoringMessage {
        header: header(MONITORING_MESSAGE_ID),
        connection_info: Some(proto::ConnectionInfo {
            session_state: 9,
            quality: 3,
            send_period: None,
            receive_multiplier: None,
        }),
        ..Default::default()
    }
    .encode_to_vec();
    assert_eq!(
        MonitoringMessage::decode(&frame(&payload)),
        Err(FriError::UnknownEnumValue {
            enum_name: "SessionState",
            value: 9
        })
    );
    assert_eq!(
        SessionState::try_from(4),
        Ok(SessionState::CommandingActive)
    );
    assert_eq!(ConnectionQuality::try_from(2), Ok(ConnectionQuality::Good));
}

#[test]
fn encode_overflow() {
    let command = ClientCommand::torque(3, 42, [0.5; 7], [1.0; 7]);
    assert_eq!(
        command.encode(&mut [0u8; 100]),
        Err(FriError::EncodeOverflow { capacity: 100 })
    );
    assert_eq!(
        command.encode(&mut [0u8; 4]),
        Err(FriError::EncodeOverflow { capacity: 4 })
    );
    let long = |i: usize| Name::new(&format!("{i:064}")).expect("64 bytes");
    let io = IoValue {
        name: long(0),
        io_type: IoType::Analog,
        direction: IoDirection::Input,
        digital_value: Some(u64::MAX),
        analog_value: Some(1.0),
    };
    let pose = Transformation {
        name: long(1),
        element: [1.0; 7],
        timestamp: Some(TimeStamp {
            sec: u32::MAX,
            nanosec: u32::MAX,
        }),
    };
    let full = MonitoringMessage {
        monitor_data: Some(MonitorData {
            read_io_request: IoValues::from_slice(&[io; MAX_IO_VALUES]).expect("capacity"),
            ..Default::default()
        }),
        requested_transformations: Transformations::from_slice(&[pose; MAX_TRANSFORMATIONS])
            .expect("capacity"),
        ..Default::default()
    };
    assert_eq!(
        full.encode(&mut [0u8; 4096]),
        Err(FriError::EncodeOverflow {
            capacity: MAX_DATAGRAM_LEN
        })
    );
}

#[test]
fn packed_joint_values_are_accepted() {
    let packed = |field: u8, values: [f64; 7]| {
        let mut bytes = vec![field << 3 | 2, 58, 0x0a, 56];
        values
            .iter()
            .for_each(|v| bytes.extend_from_slice(&v.to_le_bytes()));
        bytes
    };
    let position = std::array::from_fn(|i| 0.5 + i as f64);
    let torque = std::array::from_fn(|i| -(i as f64));
    let mut data = packed(1, position);
    data.extend(packed(3, torque));
    let mut payload = payload_of(CMD_27)[..10].to_vec();
    payload.extend_from_slice(&[0x12, data.len() as u8]);
    payload.extend_from_slice(&data);
    let decoded = CommandMessage::decode(&frame(&payload)).expect("packed decodes");
    assert_eq!(
        decoded,
        CommandMessage::decode(CMD_27).expect("cmd_27 decodes")
    );
}

#[test]
fn unknown_fields_are_skipped() {
    let unknown = [
        0xa0, 0x01, 0x96, 0x01, // field 20, varint 150
        0xad, 0x01, 1, 2, 3, 4, // field 21, fixed32
        0xb1, 0x01, 1, 2, 3, 4, 5, 6, 7, 8, // field 22, fixed64
        0xb2, 0x01, 2, 0xaa, 0xbb, // field 22, 2 bytes
        0xbb, 0x01, 0x08, 0x01, 0xc3, 0x01, 0xc4, 0x01, 0xbc,
        0x01, // group 23 holding group 24
    ];
    let mut header_with_unknown = vec![0x0a, 0x08 + unknown.len() as u8];
    header_with_unknown.extend_from_slice(&unknown);
    header_with_unknown.extend_from_slice(&payload_of(CMD_27)[2..10]);
    let mut payload = header_with_unknown;
    payload.extend_from_slice(&unknown);
    payload.extend_from_slice(&payload_of(CMD_27)[10..]);
    payload.extend_from_slice(&unknown);
    assert_eq!(
        CommandMessage::decode(&frame(&payload)),
        CommandMessage::decode(CMD_27)
    );
}

#[test]
fn convenience_accessors() {
    let mut monitoring = MonitoringMessage::decode(MON_27).expect("decodes");
    let data = monitoring.monitor_data.as_mut().expect("monitorData");
    data.timestamp = Some(TimeStamp {
        sec: 12,
        nanosec: 345,
    });
    data.read_io_request
        .push(IoValue::boolean("hand_closed", IoDirection::Input, true).expect("name fits"))
        .expect("capacity");
    data.read_io_request
        .push(IoValue::analog("grip", IoDirection::Input, 0.25).expect("name fits"))
        .expect("capacity");
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let len = monitoring.encode(&mut out).expect("encodes");
    let decoded = MonitoringMessage::decode(&out[..len]).expect("decodes");
    assert_eq!(decoded.timestamp_ns(), Some(12_000_000_345));
    assert_eq!(
        decoded.read_io("hand_closed").and_then(IoValue::as_bool),
        Some(true)
    );
    assert_eq!(
        decoded.read_io("grip").and_then(|io| io.analog_value),
        Some(0.25)
    );
    assert_eq!(decoded.read_io("grip").and_then(IoValue::as_bool), None);
    assert_eq!(decoded.read_io("missing"), None);

    let command = ClientCommand::torque(5, 42, [0.1; 7], [2.0; 7])
        .write_io(IoValue::digital("mode", IoDirection::Output, 3).expect("name fits"))
        .expect("capacity");
    let len = command.encode(&mut out).expect("encodes");
    let decoded = CommandMessage::decode(&out[..len]).expect("decodes");
    assert_eq!(&decoded, command.message());
    assert_eq!(
        decoded.write_io("mode").and_then(|io| io.digital_value),
        Some(3)
    );
    assert_eq!(decoded.joint_torque(), Some(&[2.0; 7]));
}
