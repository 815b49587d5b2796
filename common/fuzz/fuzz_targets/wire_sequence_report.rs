#![no_main]

use common_fuzz::bodies::{self, PeakAllocator};
use libfuzzer_sys::fuzz_target;

// The body checks its allocation bounds through it.
#[global_allocator]
static ALLOCATOR: PeakAllocator = PeakAllocator;

fuzz_target!(|bytes: &[u8]| {
    bodies::wire_sequence_report(bytes);
});
