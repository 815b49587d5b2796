//! Step benchmark: times `Cycle::step` on a running task and prints p50/p99/p99.9
//! (goal: p99.9 ≤ 50 µs). Run with `cargo bench -p edge --bench step`.

#[path = "../tests/support/mod.rs"]
mod support;

use std::time::Instant;

use edge::core::cycle::CycleOutput;
use edge::runtime::histogram::Histogram;

const WARM_UP: usize = 1_000;
const CYCLES: usize = 100_000;

fn main() {
    let mut edge = support::started_edge();
    let mut out = CycleOutput::default();
    let mut events = support::CountEvents::default();
    let mut q = support::HOME_Q;
    let mut t_ns = 1_000_000_000u64;
    let mut times = Histogram::new();
    for i in 0..WARM_UP + CYCLES {
        t_ns += 1_000_000;
        let input = support::input(t_ns, &q);
        let started = Instant::now();
        edge.step(&input, &mut out, &mut events);
        let elapsed = started.elapsed().as_nanos() as u64;
        if i >= WARM_UP {
            times.record(elapsed);
        }
        for (qi, tau) in q.iter_mut().zip(out.tau_command.iter()) {
            *qi += 1e-6 * tau;
        }
    }
    let us = |p| times.percentile(p) as f64 / 1000.0;
    println!(
        "Cycle::step over {CYCLES} cycles: p50 {:.1} us  p99 {:.1} us  p99.9 {:.1} us  max {:.1} us  (final state {})",
        us(0.5),
        us(0.99),
        us(0.999),
        times.max() as f64 / 1000.0,
        edge.state().name(),
    );
}
