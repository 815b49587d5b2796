//! Fixed-size, `Copy` mirrors of the FRI messages: what the hot-path codec reads
//! into and writes from.

use std::fmt;

use super::FriError;

/// Joints of the LBR iiwa 14; every `JointValues` on the wire must carry this many.
pub const JOINTS: usize = 7;
/// Byte limit of a `name` string in `QuaternionTransformation` and `FriIOValue`.
pub const MAX_NAME_LEN: usize = 64;
/// Capacity for `readIORequest` / `writeIORequest` per message.
pub const MAX_IO_VALUES: usize = 10;
/// Capacity for `requestedTransformations` / `commandedTransformations` per message.
pub const MAX_TRANSFORMATIONS: usize = 5;

/// One value per joint, in joint order (rad, Nm).
pub type JointValues = [f64; JOINTS];
/// Force x y z (N) then torque x y z (Nm).
pub type CartesianVector = [f64; 6];
pub type IoValues = FixedList<IoValue, MAX_IO_VALUES>;
pub type Transformations = FixedList<Transformation, MAX_TRANSFORMATIONS>;

macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        $name:ident, default $default:ident {
            $($variant:ident = $value:literal),+ $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
        pub enum $name {
            $($variant = $value),+
        }

        impl Default for $name {
            fn default() -> Self {
                Self::$default
            }
        }

        impl TryFrom<i32> for $name {
            type Error = FriError;

            fn try_from(value: i32) -> Result<Self, FriError> {
                match value {
                    $($value => Ok(Self::$variant),)+
                    _ => Err(FriError::UnknownEnumValue {
                        enum_name: stringify!($name),
                        value,
                    }),
                }
            }
        }

        impl From<$name> for i32 {
            fn from(value: $name) -> i32 {
                value as i32
            }
        }
    };
}

wire_enum! {
    /// `FRISessionState`: the controller's view of the session.
    SessionState, default Idle {
        Idle = 0,
        MonitoringWait = 1,
        MonitoringReady = 2,
        CommandingWait = 3,
        CommandingActive = 4,
    }
}

wire_enum! {
    /// `FRIConnectionQuality`: below `Good` the controller will not command.
    ConnectionQuality, default Poor {
        Poor = 0,
        Fair = 1,
        Good = 2,
        Excellent = 3,
    }
}

wire_enum! {
    SafetyState, default NormalOperation {
        NormalOperation = 0,
        SafetyStopLevel0 = 1,
        SafetyStopLevel1 = 2,
        SafetyStopLevel2 = 3,
    }
}

wire_enum! {
    OperationMode, default TestMode1 {
        TestMode1 = 0,
        TestMode2 = 1,
        AutomaticMode = 2,
    }
}

wire_enum! {
    DriveState, default Off {
        Off = 0,
        Transitioning = 1,
        Active = 2,
    }
}

wire_enum! {
    ControlMode, default PositionControlMode {
        PositionControlMode = 0,
        CartesianImpedanceControlMode = 1,
        JointImpedanceControlMode = 2,
        NoControlMode = 3,
    }
}

wire_enum! {
    ClientCommandMode, default NoCommandMode {
        NoCommandMode = 0,
        JointPosition = 1,
        Wrench = 2,
        Torque = 3,
        CartesianPose = 4,
    }
}

wire_enum! {
    OverlayType, default NoOverlay {
        NoOverlay = 0,
        Joint = 1,
        Cartesian = 2,
    }
}

wire_enum! {
    /// `FriIOType`; booleans travel in `digital_value` as 0 or 1.
    IoType, default Boolean {
        Boolean = 0,
        Digital = 1,
        Analog = 2,
    }
}

wire_enum! {
    IoDirection, default Input {
        Input = 0,
        Output = 1,
    }
}

wire_enum! {
    RedundancyStrategy, default E1 {
        E1 = 0,
        None = 4,
    }
}

/// A UTF-8 string of at most [`MAX_NAME_LEN`] bytes, stored inline.
#[derive(Clone, Copy, PartialEq, Eq, Hash)]
pub struct Name {
    len: u8,
    bytes: [u8; MAX_NAME_LEN],
}

impl Name {
    pub fn new(name: &str) -> Result<Self, FriError> {
        let len = name.len();
        let mut bytes = [0; MAX_NAME_LEN];
        bytes
            .get_mut(..len)
            .ok_or(FriError::StringTooLong { len })?
            .copy_from_slice(name.as_bytes());
        Ok(Self {
            len: len as u8,
            bytes,
        })
    }

    pub fn as_str(&self) -> &str {
        // Only ever filled from a `&str`, so the bytes are valid UTF-8.
        std::str::from_utf8(&self.bytes[..usize::from(self.len)]).unwrap_or_default()
    }
}

impl Default for Name {
    fn default() -> Self {
        Self {
            len: 0,
            bytes: [0; MAX_NAME_LEN],
        }
    }
}

impl fmt::Debug for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        fmt::Debug::fmt(self.as_str(), f)
    }
}

impl fmt::Display for Name {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

/// A repeated field with a fixed capacity, stored inline.
#[derive(Clone, Copy)]
pub struct FixedList<T: Copy + Default, const N: usize> {
    len: usize,
    items: [T; N],
}

impl<T: Copy + Default, const N: usize> FixedList<T, N> {
    pub fn new() -> Self {
        Self {
            len: 0,
            items: [T::default(); N],
        }
    }

    pub fn from_slice(items: &[T]) -> Result<Self, FriError> {
        let mut list = Self::new();
        for &item in items {
            list.push(item)?;
        }
        Ok(list)
    }

    pub fn push(&mut self, item: T) -> Result<(), FriError> {
        let slot = self
            .items
            .get_mut(self.len)
            .ok_or(FriError::TooManyValues { capacity: N })?;
        *slot = item;
        self.len += 1;
        Ok(())
    }

    pub fn as_slice(&self) -> &[T] {
        &self.items[..self.len]
    }

    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    pub fn iter(&self) -> std::slice::Iter<'_, T> {
        self.as_slice().iter()
    }
}

impl<T: Copy + Default, const N: usize> Default for FixedList<T, N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: Copy + Default + PartialEq, const N: usize> PartialEq for FixedList<T, N> {
    fn eq(&self, other: &Self) -> bool {
        self.as_slice() == other.as_slice()
    }
}

impl<T: Copy + Default + fmt::Debug, const N: usize> fmt::Debug for FixedList<T, N> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_list().entries(self.as_slice()).finish()
    }
}

impl<'a, T: Copy + Default, const N: usize> IntoIterator for &'a FixedList<T, N> {
    type Item = &'a T;
    type IntoIter = std::slice::Iter<'a, T>;

    fn into_iter(self) -> Self::IntoIter {
        self.iter()
    }
}

/// `MessageHeader` without the identifier: the message type implies it, so a
/// header with the wrong one cannot be built.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    pub sequence_counter: u32,
    pub reflected_sequence_counter: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct TimeStamp {
    pub sec: u32,
    pub nanosec: u32,
}

impl TimeStamp {
    pub fn as_nanos(&self) -> u64 {
        u64::from(self.sec) * 1_000_000_000 + u64::from(self.nanosec)
    }
}

/// `QuaternionTransformation`: a named pose, x y z (m) then qw qx qy qz.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Transformation {
    pub name: Name,
    pub element: [f64; 7],
    pub timestamp: Option<TimeStamp>,
}

/// `FriIOValue`: one Sunrise IO, read or to be written.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IoValue {
    pub name: Name,
    pub io_type: IoType,
    pub direction: IoDirection,
    pub digital_value: Option<u64>,
    pub analog_value: Option<f64>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RedundancyInformation {
    pub strategy: RedundancyStrategy,
    pub value: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ConnectionInfo {
    pub session_state: SessionState,
    pub quality: ConnectionQuality,
    /// Milliseconds between monitoring messages.
    pub send_period: Option<u32>,
    pub receive_multiplier: Option<u32>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct RobotInfo {
    pub number_of_joints: Option<i32>,
    pub safety_state: Option<SafetyState>,
    /// One per joint when present.
    pub drive_state: Option<[DriveState; JOINTS]>,
    pub operation_mode: Option<OperationMode>,
    pub control_mode: Option<ControlMode>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MonitorData {
    pub measured_joint_position: Option<JointValues>,
    pub measured_torque: Option<JointValues>,
    pub commanded_torque: Option<JointValues>,
    pub external_torque: Option<JointValues>,
    pub external_force: Option<CartesianVector>,
    pub read_io_request: IoValues,
    pub measured_cartesian_pose: Option<Transformation>,
    pub measured_redundancy_information: Option<RedundancyInformation>,
    pub timestamp: Option<TimeStamp>,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct IpoData {
    pub joint_position: Option<JointValues>,
    pub cartesian_pose: Option<Transformation>,
    pub redundancy_information: Option<RedundancyInformation>,
    pub client_command_mode: Option<ClientCommandMode>,
    pub overlay_type: Option<OverlayType>,
    pub tracking_performance: Option<f64>,
}

/// `FRIMonitoringMessage`, controller → client.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MonitoringMessage {
    pub header: Header,
    pub robot_info: Option<RobotInfo>,
    pub monitor_data: Option<MonitorData>,
    pub connection_info: Option<ConnectionInfo>,
    pub ipo_data: Option<IpoData>,
    pub requested_transformations: Transformations,
}

#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandData {
    pub joint_position: Option<JointValues>,
    pub cartesian_wrench_feed_forward: Option<CartesianVector>,
    pub joint_torque: Option<JointValues>,
    pub commanded_transformations: Transformations,
    pub write_io_request: IoValues,
    pub cartesian_pose: Option<Transformation>,
    pub redundancy_information: Option<RedundancyInformation>,
}

/// `FRICommandMessage`, client → controller.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CommandMessage {
    pub header: Header,
    pub command_data: Option<CommandData>,
}
