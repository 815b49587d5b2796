//! Hand-written encoding and decoding of exactly the FRI schema, into and out of
//! the fixed-size types: the hot path, which must not allocate.

use super::types::*;
use super::wire::{Reader, Writer};
use super::{
    COMMAND_MESSAGE_ID, FRAME_OVERHEAD, FriError, MAX_DATAGRAM_LEN, MONITORING_MESSAGE_ID,
};

impl MonitoringMessage {
    /// Decodes one whole datagram (length | protobuf | CRC).
    pub fn decode(datagram: &[u8]) -> Result<Self, FriError> {
        decode_monitoring(unframe(datagram)?)
    }

    /// Encodes one whole datagram into `out` and returns its length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, FriError> {
        frame(out, |w| encode_monitoring(w, self))
    }
}

impl CommandMessage {
    /// Decodes one whole datagram (length | protobuf | CRC).
    pub fn decode(datagram: &[u8]) -> Result<Self, FriError> {
        decode_command(unframe(datagram)?)
    }

    /// Encodes one whole datagram into `out` and returns its length.
    pub fn encode(&self, out: &mut [u8]) -> Result<usize, FriError> {
        frame(out, |w| encode_command(w, self))
    }
}

/// The protobuf bytes of a datagram, after checking its size, length field and CRC.
pub fn unframe(datagram: &[u8]) -> Result<&[u8], FriError> {
    let len = datagram.len();
    if len > MAX_DATAGRAM_LEN {
        return Err(FriError::Oversize { len });
    }
    let (declared, rest) = datagram
        .split_first_chunk::<4>()
        .ok_or(FriError::TooShort { len })?;
    let (payload, crc) = rest
        .split_last_chunk::<4>()
        .ok_or(FriError::TooShort { len })?;
    let declared = u32::from_le_bytes(*declared);
    if usize::try_from(declared) != Ok(payload.len()) {
        return Err(FriError::LengthMismatch {
            declared,
            actual: payload.len(),
        });
    }
    let received = u32::from_le_bytes(*crc);
    let computed = crc32fast::hash(payload);
    if received != computed {
        return Err(FriError::BadCrc { received, computed });
    }
    Ok(payload)
}

fn frame(
    out: &mut [u8],
    write: impl FnOnce(&mut Writer) -> Result<(), FriError>,
) -> Result<usize, FriError> {
    let capacity = out.len().min(MAX_DATAGRAM_LEN);
    let overflow = FriError::EncodeOverflow { capacity };
    let (prefix, rest) = out.split_first_chunk_mut::<4>().ok_or(overflow)?;
    let payload_capacity = capacity.checked_sub(FRAME_OVERHEAD).ok_or(overflow)?;
    let (payload, _) = rest.split_at_mut(payload_capacity);
    let mut writer = Writer::new(payload);
    // Report the datagram's capacity, not the payload's.
    write(&mut writer).map_err(|e| match e {
        FriError::EncodeOverflow { .. } => overflow,
        other => other,
    })?;
    let len = writer.written();
    *prefix = (len as u32).to_le_bytes();
    let crc = crc32fast::hash(&rest[..len]);
    rest[len..len + 4].copy_from_slice(&crc.to_le_bytes());
    Ok(len + FRAME_OVERHEAD)
}

fn set_once<T>(slot: &mut Option<T>, value: T, field: &'static str) -> Result<(), FriError> {
    if slot.is_some() {
        return Err(FriError::DuplicateField { field });
    }
    *slot = Some(value);
    Ok(())
}

fn required<T>(value: Option<T>, field: &'static str) -> Result<T, FriError> {
    value.ok_or(FriError::MissingField { field })
}

fn finite(value: f64, field: &'static str) -> Result<f64, FriError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(FriError::NonFinite { field })
    }
}

/// Collects a repeated field into a fixed array, counting past the end so the
/// error can say how many there were.
struct Collect<T, const N: usize> {
    values: [T; N],
    count: usize,
}

impl<T: Copy + Default, const N: usize> Collect<T, N> {
    fn new() -> Self {
        Self {
            values: [T::default(); N],
            count: 0,
        }
    }

    fn push(&mut self, value: T) {
        if let Some(slot) = self.values.get_mut(self.count) {
            *slot = value;
        }
        self.count += 1;
    }

    fn joints(self, field: &'static str) -> Result<[T; N], FriError> {
        if self.count == N {
            Ok(self.values)
        } else {
            Err(FriError::WrongJointCount {
                field,
                count: self.count,
            })
        }
    }

    fn elements(self, field: &'static str) -> Result<[T; N], FriError> {
        if self.count == N {
            Ok(self.values)
        } else {
            Err(FriError::WrongElementCount {
                field,
                expected: N,
                count: self.count,
            })
        }
    }
}

fn finite_array<const N: usize>(
    values: [f64; N],
    field: &'static str,
) -> Result<[f64; N], FriError> {
    if values.iter().all(|v| v.is_finite()) {
        Ok(values)
    } else {
        Err(FriError::NonFinite { field })
    }
}

fn decode_header(bytes: &[u8], expected: u32) -> Result<Header, FriError> {
    let mut r = Reader::new(bytes);
    let (mut identifier, mut sequence, mut reflected) = (None, None, None);
    while !r.is_empty() {
        match r.key()? {
            (1, t) => identifier = Some(r.uint32(t)?),
            (2, t) => sequence = Some(r.uint32(t)?),
            (3, t) => reflected = Some(r.uint32(t)?),
            (f, t) => r.skip(f, t)?,
        }
    }
    let found = required(identifier, "MessageHeader.messageIdentifier")?;
    if found != expected {
        return Err(FriError::WrongIdentifier { expected, found });
    }
    Ok(Header {
        sequence_counter: required(sequence, "MessageHeader.sequenceCounter")?,
        reflected_sequence_counter: required(reflected, "MessageHeader.reflectedSequenceCounter")?,
    })
}

fn decode_joint_values(bytes: &[u8], field: &'static str) -> Result<JointValues, FriError> {
    let mut r = Reader::new(bytes);
    let mut values = Collect::<f64, JOINTS>::new();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => r.repeated_double(t, |v| values.push(v))?,
            (f, t) => r.skip(f, t)?,
        }
    }
    finite_array(values.joints(field)?, field)
}

fn decode_cartesian_vector(bytes: &[u8], field: &'static str) -> Result<CartesianVector, FriError> {
    let mut r = Reader::new(bytes);
    let mut values = Collect::<f64, 6>::new();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => r.repeated_double(t, |v| values.push(v))?,
            (f, t) => r.skip(f, t)?,
        }
    }
    finite_array(values.elements(field)?, field)
}

fn decode_timestamp(bytes: &[u8]) -> Result<TimeStamp, FriError> {
    let mut r = Reader::new(bytes);
    let (mut sec, mut nanosec) = (None, None);
    while !r.is_empty() {
        match r.key()? {
            (1, t) => sec = Some(r.uint32(t)?),
            (2, t) => nanosec = Some(r.uint32(t)?),
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(TimeStamp {
        sec: required(sec, "TimeStamp.sec")?,
        nanosec: required(nanosec, "TimeStamp.nanosec")?,
    })
}

fn decode_transformation(bytes: &[u8]) -> Result<Transformation, FriError> {
    const ELEMENT: &str = "QuaternionTransformation.element";
    let mut r = Reader::new(bytes);
    let mut name = None;
    let mut element = Collect::<f64, 7>::new();
    let mut timestamp = None;
    while !r.is_empty() {
        match r.key()? {
            (1, t) => name = Some(Name::new(r.string(t)?)?),
            (2, t) => r.repeated_double(t, |v| element.push(v))?,
            (3, t) => set_once(
                &mut timestamp,
                decode_timestamp(r.bytes(t)?)?,
                "QuaternionTransformation.timestamp",
            )?,
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(Transformation {
        name: required(name, "QuaternionTransformation.name")?,
        element: finite_array(element.elements(ELEMENT)?, ELEMENT)?,
        timestamp,
    })
}

fn decode_io_value(bytes: &[u8]) -> Result<IoValue, FriError> {
    let mut r = Reader::new(bytes);
    let (mut name, mut io_type, mut direction) = (None, None, None);
    let (mut digital_value, mut analog_value) = (None, None);
    while !r.is_empty() {
        match r.key()? {
            (1, t) => name = Some(Name::new(r.string(t)?)?),
            (2, t) => io_type = Some(r.enumeration(t)?),
            (3, t) => direction = Some(r.enumeration(t)?),
            (4, t) => digital_value = Some(r.uint64(t)?),
            (5, t) => analog_value = Some(finite(r.double(t)?, "FriIOValue.analogValue")?),
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(IoValue {
        name: required(name, "FriIOValue.name")?,
        io_type: required(io_type, "FriIOValue.type")?,
        direction: required(direction, "FriIOValue.direction")?,
        digital_value,
        analog_value,
    })
}

fn decode_redundancy(bytes: &[u8]) -> Result<RedundancyInformation, FriError> {
    let mut r = Reader::new(bytes);
    let (mut strategy, mut value) = (None, None);
    while !r.is_empty() {
        match r.key()? {
            (1, t) => strategy = Some(r.enumeration(t)?),
            (2, t) => value = Some(finite(r.double(t)?, "RedundancyInformation.value")?),
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(RedundancyInformation {
        strategy: required(strategy, "RedundancyInformation.strategy")?,
        value: required(value, "RedundancyInformation.value")?,
    })
}

fn decode_connection_info(bytes: &[u8]) -> Result<ConnectionInfo, FriError> {
    let mut r = Reader::new(bytes);
    let (mut session_state, mut quality) = (None, None);
    let mut info = ConnectionInfo::default();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => session_state = Some(r.enumeration(t)?),
            (2, t) => quality = Some(r.enumeration(t)?),
            (3, t) => info.send_period = Some(r.uint32(t)?),
            (4, t) => info.receive_multiplier = Some(r.uint32(t)?),
            (f, t) => r.skip(f, t)?,
        }
    }
    info.session_state = required(session_state, "ConnectionInfo.sessionState")?;
    info.quality = required(quality, "ConnectionInfo.quality")?;
    Ok(info)
}

fn decode_robot_info(bytes: &[u8]) -> Result<RobotInfo, FriError> {
    let mut r = Reader::new(bytes);
    let mut info = RobotInfo::default();
    let mut drive_state = Collect::<DriveState, JOINTS>::new();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => info.number_of_joints = Some(r.int32(t)?),
            (2, t) => info.safety_state = Some(r.enumeration(t)?),
            (5, t) => r.repeated_enum(t, |v| drive_state.push(v))?,
            (6, t) => info.operation_mode = Some(r.enumeration(t)?),
            (7, t) => info.control_mode = Some(r.enumeration(t)?),
            (f, t) => r.skip(f, t)?,
        }
    }
    if drive_state.count > 0 {
        info.drive_state = Some(drive_state.joints("RobotInfo.driveState")?);
    }
    Ok(info)
}

fn decode_monitor_data(bytes: &[u8]) -> Result<MonitorData, FriError> {
    let mut r = Reader::new(bytes);
    let mut data = MonitorData::default();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => {
                const FIELD: &str = "MessageMonitorData.measuredJointPosition";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.measured_joint_position, values, FIELD)?;
            }
            (2, t) => {
                const FIELD: &str = "MessageMonitorData.measuredTorque";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.measured_torque, values, FIELD)?;
            }
            (4, t) => {
                const FIELD: &str = "MessageMonitorData.commandedTorque";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.commanded_torque, values, FIELD)?;
            }
            (5, t) => {
                const FIELD: &str = "MessageMonitorData.externalTorque";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.external_torque, values, FIELD)?;
            }
            (6, t) => {
                const FIELD: &str = "MessageMonitorData.externalForce";
                let values = decode_cartesian_vector(r.bytes(t)?, FIELD)?;
                set_once(&mut data.external_force, values, FIELD)?;
            }
            (8, t) => data.read_io_request.push(decode_io_value(r.bytes(t)?)?)?,
            (9, t) => set_once(
                &mut data.measured_cartesian_pose,
                decode_transformation(r.bytes(t)?)?,
                "MessageMonitorData.measuredCartesianPose",
            )?,
            (10, t) => set_once(
                &mut data.measured_redundancy_information,
                decode_redundancy(r.bytes(t)?)?,
                "MessageMonitorData.measuredRedundancyInformation",
            )?,
            (15, t) => set_once(
                &mut data.timestamp,
                decode_timestamp(r.bytes(t)?)?,
                "MessageMonitorData.timestamp",
            )?,
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(data)
}

fn decode_ipo_data(bytes: &[u8]) -> Result<IpoData, FriError> {
    let mut r = Reader::new(bytes);
    let mut data = IpoData::default();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => {
                const FIELD: &str = "MessageIpoData.jointPosition";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.joint_position, values, FIELD)?;
            }
            (2, t) => set_once(
                &mut data.cartesian_pose,
                decode_transformation(r.bytes(t)?)?,
                "MessageIpoData.cartesianPose",
            )?,
            (3, t) => set_once(
                &mut data.redundancy_information,
                decode_redundancy(r.bytes(t)?)?,
                "MessageIpoData.redundancyInformation",
            )?,
            (10, t) => data.client_command_mode = Some(r.enumeration(t)?),
            (11, t) => data.overlay_type = Some(r.enumeration(t)?),
            (12, t) => {
                data.tracking_performance =
                    Some(finite(r.double(t)?, "MessageIpoData.trackingPerformance")?)
            }
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(data)
}

fn decode_command_data(bytes: &[u8]) -> Result<CommandData, FriError> {
    let mut r = Reader::new(bytes);
    let mut data = CommandData::default();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => {
                const FIELD: &str = "MessageCommandData.jointPosition";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.joint_position, values, FIELD)?;
            }
            (2, t) => {
                const FIELD: &str = "MessageCommandData.cartesianWrenchFeedForward";
                let values = decode_cartesian_vector(r.bytes(t)?, FIELD)?;
                set_once(&mut data.cartesian_wrench_feed_forward, values, FIELD)?;
            }
            (3, t) => {
                const FIELD: &str = "MessageCommandData.jointTorque";
                let values = decode_joint_values(r.bytes(t)?, FIELD)?;
                set_once(&mut data.joint_torque, values, FIELD)?;
            }
            (4, t) => data
                .commanded_transformations
                .push(decode_transformation(r.bytes(t)?)?)?,
            (5, t) => data.write_io_request.push(decode_io_value(r.bytes(t)?)?)?,
            (6, t) => set_once(
                &mut data.cartesian_pose,
                decode_transformation(r.bytes(t)?)?,
                "MessageCommandData.cartesianPose",
            )?,
            (7, t) => set_once(
                &mut data.redundancy_information,
                decode_redundancy(r.bytes(t)?)?,
                "MessageCommandData.redundancyInformation",
            )?,
            (f, t) => r.skip(f, t)?,
        }
    }
    Ok(data)
}

fn decode_monitoring(bytes: &[u8]) -> Result<MonitoringMessage, FriError> {
    let mut r = Reader::new(bytes);
    let mut header = None;
    let mut message = MonitoringMessage::default();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => set_once(
                &mut header,
                decode_header(r.bytes(t)?, MONITORING_MESSAGE_ID)?,
                "FRIMonitoringMessage.header",
            )?,
            (2, t) => set_once(
                &mut message.robot_info,
                decode_robot_info(r.bytes(t)?)?,
                "FRIMonitoringMessage.robotInfo",
            )?,
            (3, t) => set_once(
                &mut message.monitor_data,
                decode_monitor_data(r.bytes(t)?)?,
                "FRIMonitoringMessage.monitorData",
            )?,
            (4, t) => set_once(
                &mut message.connection_info,
                decode_connection_info(r.bytes(t)?)?,
                "FRIMonitoringMessage.connectionInfo",
            )?,
            (5, t) => set_once(
                &mut message.ipo_data,
                decode_ipo_data(r.bytes(t)?)?,
                "FRIMonitoringMessage.ipoData",
            )?,
            (6, t) => message
                .requested_transformations
                .push(decode_transformation(r.bytes(t)?)?)?,
            (f, t) => r.skip(f, t)?,
        }
    }
    message.header = required(header, "FRIMonitoringMessage.header")?;
    Ok(message)
}

fn decode_command(bytes: &[u8]) -> Result<CommandMessage, FriError> {
    let mut r = Reader::new(bytes);
    let mut header = None;
    let mut message = CommandMessage::default();
    while !r.is_empty() {
        match r.key()? {
            (1, t) => set_once(
                &mut header,
                decode_header(r.bytes(t)?, COMMAND_MESSAGE_ID)?,
                "FRICommandMessage.header",
            )?,
            (2, t) => set_once(
                &mut message.command_data,
                decode_command_data(r.bytes(t)?)?,
                "FRICommandMessage.commandData",
            )?,
            (f, t) => r.skip(f, t)?,
        }
    }
    message.header = required(header, "FRICommandMessage.header")?;
    Ok(message)
}

fn encode_header(w: &mut Writer, field: u32, identifier: u32, h: &Header) -> Result<(), FriError> {
    w.message(field, |w| {
        w.uint32(1, identifier)?;
        w.uint32(2, h.sequence_counter)?;
        w.uint32(3, h.reflected_sequence_counter)
    })
}

fn encode_doubles<const N: usize>(
    w: &mut Writer,
    field: u32,
    values: Option<&[f64; N]>,
    name: &'static str,
) -> Result<(), FriError> {
    match values {
        Some(values) => w.message(field, |w| w.repeated_double(1, values, name)),
        None => Ok(()),
    }
}

fn encode_timestamp(w: &mut Writer, field: u32, t: Option<&TimeStamp>) -> Result<(), FriError> {
    match t {
        Some(t) => w.message(field, |w| {
            w.uint32(1, t.sec)?;
            w.uint32(2, t.nanosec)
        }),
        None => Ok(()),
    }
}

fn encode_transformation(w: &mut Writer, field: u32, t: &Transformation) -> Result<(), FriError> {
    w.message(field, |w| {
        w.string(1, t.name.as_str())?;
        w.repeated_double(2, &t.element, "QuaternionTransformation.element")?;
        encode_timestamp(w, 3, t.timestamp.as_ref())
    })
}

fn encode_io_value(w: &mut Writer, field: u32, io: &IoValue) -> Result<(), FriError> {
    w.message(field, |w| {
        w.string(1, io.name.as_str())?;
        w.int32(2, io.io_type.into())?;
        w.int32(3, io.direction.into())?;
        if let Some(value) = io.digital_value {
            w.uint64(4, value)?;
        }
        if let Some(value) = io.analog_value {
            w.double(5, value, "FriIOValue.analogValue")?;
        }
        Ok(())
    })
}

fn encode_redundancy(
    w: &mut Writer,
    field: u32,
    info: Option<&RedundancyInformation>,
) -> Result<(), FriError> {
    match info {
        Some(info) => w.message(field, |w| {
            w.int32(1, info.strategy.into())?;
            w.double(2, info.value, "RedundancyInformation.value")
        }),
        None => Ok(()),
    }
}

fn encode_optional_enum<E: Copy + Into<i32>>(
    w: &mut Writer,
    field: u32,
    value: Option<E>,
) -> Result<(), FriError> {
    match value {
        Some(value) => w.int32(field, value.into()),
        None => Ok(()),
    }
}

fn encode_robot_info(w: &mut Writer, info: &RobotInfo) -> Result<(), FriError> {
    if let Some(joints) = info.number_of_joints {
        w.int32(1, joints)?;
    }
    encode_optional_enum(w, 2, info.safety_state)?;
    for &state in info.drive_state.iter().flatten() {
        w.int32(5, state.into())?;
    }
    encode_optional_enum(w, 6, info.operation_mode)?;
    encode_optional_enum(w, 7, info.control_mode)
}

fn encode_monitor_data(w: &mut Writer, d: &MonitorData) -> Result<(), FriError> {
    encode_doubles(
        w,
        1,
        d.measured_joint_position.as_ref(),
        "MessageMonitorData.measuredJointPosition",
    )?;
    encode_doubles(
        w,
        2,
        d.measured_torque.as_ref(),
        "MessageMonitorData.measuredTorque",
    )?;
    encode_doubles(
        w,
        4,
        d.commanded_torque.as_ref(),
        "MessageMonitorData.commandedTorque",
    )?;
    encode_doubles(
        w,
        5,
        d.external_torque.as_ref(),
        "MessageMonitorData.externalTorque",
    )?;
    encode_doubles(
        w,
        6,
        d.external_force.as_ref(),
        "MessageMonitorData.externalForce",
    )?;
    for io in &d.read_io_request {
        encode_io_value(w, 8, io)?;
    }
    if let Some(pose) = &d.measured_cartesian_pose {
        encode_transformation(w, 9, pose)?;
    }
    encode_redundancy(w, 10, d.measured_redundancy_information.as_ref())?;
    encode_timestamp(w, 15, d.timestamp.as_ref())
}

fn encode_connection_info(w: &mut Writer, info: &ConnectionInfo) -> Result<(), FriError> {
    w.int32(1, info.session_state.into())?;
    w.int32(2, info.quality.into())?;
    if let Some(period) = info.send_period {
        w.uint32(3, period)?;
    }
    if let Some(multiplier) = info.receive_multiplier {
        w.uint32(4, multiplier)?;
    }
    Ok(())
}

fn encode_ipo_data(w: &mut Writer, d: &IpoData) -> Result<(), FriError> {
    encode_doubles(
        w,
        1,
        d.joint_position.as_ref(),
        "MessageIpoData.jointPosition",
    )?;
    if let Some(pose) = &d.cartesian_pose {
        encode_transformation(w, 2, pose)?;
    }
    encode_redundancy(w, 3, d.redundancy_information.as_ref())?;
    encode_optional_enum(w, 10, d.client_command_mode)?;
    encode_optional_enum(w, 11, d.overlay_type)?;
    if let Some(performance) = d.tracking_performance {
        w.double(12, performance, "MessageIpoData.trackingPerformance")?;
    }
    Ok(())
}

fn encode_command_data(w: &mut Writer, d: &CommandData) -> Result<(), FriError> {
    encode_doubles(
        w,
        1,
        d.joint_position.as_ref(),
        "MessageCommandData.jointPosition",
    )?;
    encode_doubles(
        w,
        2,
        d.cartesian_wrench_feed_forward.as_ref(),
        "MessageCommandData.cartesianWrenchFeedForward",
    )?;
    encode_doubles(
        w,
        3,
        d.joint_torque.as_ref(),
        "MessageCommandData.jointTorque",
    )?;
    for t in &d.commanded_transformations {
        encode_transformation(w, 4, t)?;
    }
    for io in &d.write_io_request {
        encode_io_value(w, 5, io)?;
    }
    if let Some(pose) = &d.cartesian_pose {
        encode_transformation(w, 6, pose)?;
    }
    encode_redundancy(w, 7, d.redundancy_information.as_ref())
}

fn encode_monitoring(w: &mut Writer, m: &MonitoringMessage) -> Result<(), FriError> {
    encode_header(w, 1, MONITORING_MESSAGE_ID, &m.header)?;
    if let Some(info) = &m.robot_info {
        w.message(2, |w| encode_robot_info(w, info))?;
    }
    if let Some(data) = &m.monitor_data {
        w.message(3, |w| encode_monitor_data(w, data))?;
    }
    if let Some(info) = &m.connection_info {
        w.message(4, |w| encode_connection_info(w, info))?;
    }
    if let Some(data) = &m.ipo_data {
        w.message(5, |w| encode_ipo_data(w, data))?;
    }
    for t in &m.requested_transformations {
        encode_transformation(w, 6, t)?;
    }
    Ok(())
}

fn encode_command(w: &mut Writer, m: &CommandMessage) -> Result<(), FriError> {
    encode_header(w, 1, COMMAND_MESSAGE_ID, &m.header)?;
    if let Some(data) = &m.command_data {
        w.message(2, |w| encode_command_data(w, data))?;
    }
    Ok(())
}
