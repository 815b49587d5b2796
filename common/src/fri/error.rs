use thiserror::Error;

/// Why a datagram could not be decoded or a message could not be encoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Error)]
pub enum FriError {
    #[error("datagram of {len} bytes is shorter than the 8-byte length and CRC frame")]
    TooShort { len: usize },
    #[error("datagram of {len} bytes exceeds the FRI maximum of 1500 bytes")]
    Oversize { len: usize },
    #[error("length field says {declared} protobuf bytes but the datagram carries {actual}")]
    LengthMismatch { declared: u32, actual: usize },
    #[error("CRC-32 mismatch: datagram says {received:#010x}, payload hashes to {computed:#010x}")]
    BadCrc { received: u32, computed: u32 },
    #[error("message identifier {found:#x} where {expected:#x} was expected")]
    WrongIdentifier { expected: u32, found: u32 },
    #[error("protobuf ends inside a field")]
    Truncated,
    #[error("invalid protobuf: {reason}")]
    InvalidProtobuf { reason: &'static str },
    #[error("required field {field} is missing")]
    MissingField { field: &'static str },
    #[error("field {field} occurs twice")]
    DuplicateField { field: &'static str },
    #[error("{field} holds a NaN or infinite value")]
    NonFinite { field: &'static str },
    #[error("{field} has {count} values where the iiwa has 7 joints")]
    WrongJointCount { field: &'static str, count: usize },
    #[error("{field} has {count} elements where {expected} are required")]
    WrongElementCount {
        field: &'static str,
        expected: usize,
        count: usize,
    },
    #[error("string of {len} bytes exceeds the 64-byte limit")]
    StringTooLong { len: usize },
    #[error("more than {capacity} values in a repeated field")]
    TooManyValues { capacity: usize },
    #[error("{value} is not a valid {enum_name}")]
    UnknownEnumValue { enum_name: &'static str, value: i32 },
    #[error("message does not fit in {capacity} bytes")]
    EncodeOverflow { capacity: usize },
}
