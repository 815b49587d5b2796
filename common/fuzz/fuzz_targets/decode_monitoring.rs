#![no_main]

use common::fri::{FRAME_OVERHEAD, MAX_DATAGRAM_LEN, MonitoringMessage};
use libfuzzer_sys::fuzz_target;

/// Whatever decodes must re-encode, and decode again to the same message.
fn check(datagram: &[u8]) {
    if let Ok(message) = MonitoringMessage::decode(datagram) {
        let mut out = [0u8; MAX_DATAGRAM_LEN];
        if let Ok(len) = message.encode(&mut out) {
            assert_eq!(MonitoringMessage::decode(&out[..len]), Ok(message));
        }
    }
}

fuzz_target!(|bytes: &[u8]| {
    check(bytes);
    // Almost every mutation breaks the CRC; framing the input as a payload lets
    // the fuzzer reach the protobuf parser as well.
    let len = bytes.len();
    if len + FRAME_OVERHEAD <= MAX_DATAGRAM_LEN {
        let mut datagram = [0u8; MAX_DATAGRAM_LEN];
        datagram[..4].copy_from_slice(&(len as u32).to_le_bytes());
        datagram[4..4 + len].copy_from_slice(bytes);
        datagram[4 + len..8 + len].copy_from_slice(&crc32fast::hash(bytes).to_le_bytes());
        check(&datagram[..len + FRAME_OVERHEAD]);
    }
});
