//! The wire fuzz targets' bodies (`common/fuzz/src/bodies.rs`) on the stable
//! toolchain, with the normal tests: every decoder gets its seed, every
//! truncation and byte flip of it, random mutations of the seeds and random
//! bytes, and must neither panic nor break its round trip, invariants or
//! allocation bounds. `cargo fuzz` explores further from the same seeds.

#[path = "../fuzz/src/bodies.rs"]
mod bodies;
#[path = "../fuzz/src/seeds.rs"]
mod seeds;

use common::wire::{
    Ack, CommandRequest, DepthFrame, EdgeEvent, EdgeState, EventHistory, GroundTruth, Heartbeat,
    ParamsRequest, ReducedCloud, SequenceReport, TargetsRequest, WireMessage,
};
use proptest::prelude::*;

use bodies::{Body, PeakAllocator, TARGETS, peak_bytes, versioned};
use seeds::{Seed, seeds};

#[global_allocator]
static ALLOCATOR: PeakAllocator = PeakAllocator;

fn body(target: &str) -> Body {
    TARGETS
        .iter()
        .find_map(|(name, body)| (*name == target).then_some(*body))
        .unwrap_or_else(|| panic!("no target {target}"))
}

/// Runs `body` on `input`, naming the seed and the change in a failure.
fn survives(seed: &Seed, change: &str, input: &[u8]) {
    let run = std::panic::catch_unwind(|| body(seed.target)(input));
    if run.is_err() {
        panic!(
            "{} on seed {} {change}: input {input:02x?}",
            seed.target, seed.name
        );
    }
}

#[test]
fn wire_fuzz_every_target_has_a_seed_it_accepts() {
    let all = seeds();
    for (target, body) in TARGETS {
        let mine: Vec<&Seed> = all.iter().filter(|s| s.target == target).collect();
        assert!(!mine.is_empty(), "{target} has no seed");
        for seed in mine {
            assert!(body(&seed.bytes), "{target} refuses its seed {}", seed.name);
        }
    }
}

#[test]
fn wire_fuzz_allocation_tracking_is_installed() {
    let ((), peak) = peak_bytes(|| drop(std::hint::black_box(vec![0_u8; 1 << 20])));
    assert!(peak >= 1 << 20, "peak {peak}");
}

fn schema_version_is_field_one<M: WireMessage>() {
    let msg = M::decode(versioned::<M>(&[]).as_slice()).expect("a version alone decodes");
    assert_eq!(msg.schema_version(), M::SCHEMA_VERSION, "{}", M::NAME);
}

/// The bodies put a valid version in front of the input to reach the checks.
#[test]
fn wire_fuzz_schema_version_is_field_one_of_every_message() {
    schema_version_is_field_one::<DepthFrame>();
    schema_version_is_field_one::<GroundTruth>();
    schema_version_is_field_one::<EdgeState>();
    schema_version_is_field_one::<Heartbeat>();
    schema_version_is_field_one::<EdgeEvent>();
    schema_version_is_field_one::<EventHistory>();
    schema_version_is_field_one::<CommandRequest>();
    schema_version_is_field_one::<TargetsRequest>();
    schema_version_is_field_one::<ParamsRequest>();
    schema_version_is_field_one::<Ack>();
    schema_version_is_field_one::<SequenceReport>();
    schema_version_is_field_one::<ReducedCloud>();
}

/// Byte values a flip writes: bit 0, the sign or continuation bit, all bits,
/// and a zero.
const FLIPS: [fn(u8) -> u8; 4] = [|b| b ^ 0x01, |b| b ^ 0x80, |b| !b, |_| 0];

#[test]
fn wire_fuzz_seeds_survive_every_truncation_and_byte_flip() {
    let mut inputs = 0_usize;
    for seed in seeds() {
        for len in 0..seed.bytes.len() {
            survives(&seed, &format!("cut to {len} bytes"), &seed.bytes[..len]);
            inputs += 1;
        }
        let mut input = seed.bytes.clone();
        for at in 0..input.len() {
            for flip in FLIPS {
                let original = input[at];
                input[at] = flip(original);
                survives(&seed, &format!("with byte {at} set"), &input);
                input[at] = original;
                inputs += 1;
            }
        }
    }
    assert!(inputs > 10_000, "only {inputs} inputs");
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(2048))]

    #[test]
    fn wire_fuzz_random_bytes(bytes in prop::collection::vec(any::<u8>(), 0..600)) {
        for (_, body) in TARGETS {
            body(&bytes);
        }
    }

    #[test]
    fn wire_fuzz_random_mutations_of_the_seeds(
        pick in any::<prop::sample::Index>(),
        writes in prop::collection::vec((any::<prop::sample::Index>(), any::<u8>()), 1..8),
        cut in any::<prop::sample::Index>(),
        cut_it in any::<bool>(),
    ) {
        let all = seeds();
        let seed = &all[pick.index(all.len())];
        let mut input = seed.bytes.clone();
        for (at, value) in writes {
            if !input.is_empty() {
                let at = at.index(input.len());
                input[at] = value;
            }
        }
        if cut_it {
            input.truncate(cut.index(input.len() + 1));
        }
        body(seed.target)(&input);
    }
}
