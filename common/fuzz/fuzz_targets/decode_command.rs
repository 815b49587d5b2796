#![no_main]

use common::fri::{CommandMessage, MAX_DATAGRAM_LEN};
use libfuzzer_sys::fuzz_target;

// Whatever decodes must re-encode, and decode again to the same message.
fuzz_target!(|datagram: &[u8]| {
    if let Ok(message) = CommandMessage::decode(datagram) {
        let mut out = [0u8; MAX_DATAGRAM_LEN];
        if let Ok(len) = message.encode(&mut out) {
            assert_eq!(CommandMessage::decode(&out[..len]), Ok(message));
        }
    }
});
