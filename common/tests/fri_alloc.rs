//! The hot-path codec allocates nothing: decode, build and encode one control step.

use common::alloc_count::{CountingAllocator, count_allocations, counter_installed};
use common::fri::{ClientCommand, MAX_DATAGRAM_LEN, MonitoringMessage};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

const MON_27: &[u8] = include_bytes!("data/fri/mon_27.bin");

#[test]
fn control_step_codec_does_not_allocate() {
    assert!(
        counter_installed(),
        "the counting allocator must be installed"
    );
    let mut out = [0u8; MAX_DATAGRAM_LEN];
    let mut sent = 0;
    let ((), allocated) = count_allocations(|| {
        for sequence in 0..100u32 {
            let monitoring = MonitoringMessage::decode(MON_27).expect("decodes");
            let q = *monitoring.measured_joint_position().expect("measured q");
            let torque = *monitoring.measured_torque().expect("measured torque");
            let command =
                ClientCommand::torque(sequence, monitoring.header.sequence_counter, q, torque);
            sent += command.encode(&mut out).expect("encodes");
        }
    });
    assert_eq!(allocated, 0);
    assert_eq!(sent, 100 * 151);
}
