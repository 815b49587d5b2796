//! `Edge::step` allocates nothing once warmed up: counted with the same global
//! allocator the edge binary installs.

mod support;

use common::alloc_count::{CountingAllocator, allocations, count_allocations, counter_installed};
use edge::cycle::{CycleOutput, FsmState};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn step_allocates_nothing_after_warm_up() {
    assert!(
        counter_installed(),
        "the counting allocator is not the global allocator"
    );
    let mut edge = support::started_edge();
    let mut out = CycleOutput::default();
    let mut events = support::CountEvents::default();
    let mut q = support::HOME_Q;
    let mut t_ns = 1_000_000_000u64;
    let mut task_cycles = 0u64;
    let mut cycle = |edge: &mut edge::cycle::Edge, q: &mut [f64; 7], t_ns: &mut u64| {
        *t_ns += 1_000_000;
        edge.step(&support::input(*t_ns, q), &mut out, &mut events);
        if out.record.state != FsmState::Idle {
            task_cycles += 1;
        }
        // Let the arm follow a little of the commanded torque, so the task moves on.
        for (qi, tau) in q.iter_mut().zip(out.tau_command.iter()) {
            *qi += 1e-6 * tau;
        }
    };
    for _ in 0..200 {
        cycle(&mut edge, &mut q, &mut t_ns);
    }
    let before = allocations();
    count_allocations(|| {
        for _ in 0..20_000 {
            cycle(&mut edge, &mut q, &mut t_ns);
        }
    });
    assert_eq!(allocations() - before, 0, "allocations inside 20 000 steps");
    assert!(task_cycles > 1000, "the task ran only {task_cycles} cycles");
}
