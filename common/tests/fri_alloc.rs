//! The hot-path codec allocates nothing: decode, build and encode one control step.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use common::fri::{ClientCommand, MAX_DATAGRAM_LEN, MonitoringMessage};

thread_local! {
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

/// Counts allocations per thread, so the test harness's own threads do not interfere.
struct Counting;

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

const MON_27: &[u8] = include_bytes!("data/fri/mon_27.bin");

#[test]
fn control_step_codec_does_not_allocate() {
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let before = ALLOCATIONS.with(Cell::get);
    let mut sent = 0;
    for sequence in 0..100u32 {
        let monitoring = MonitoringMessage::decode(MON_27).expect("decodes");
        let q = *monitoring.measured_joint_position().expect("measured q");
        let torque = *monitoring.measured_torque().expect("measured torque");
        let command =
            ClientCommand::torque(sequence, monitoring.header.sequence_counter, q, torque);
        sent += command.encode(&mut out).expect("encodes");
    }
    let after = ALLOCATIONS.with(Cell::get);
    assert_eq!(after - before, 0);
    assert_eq!(sent, 100 * 151);
}
