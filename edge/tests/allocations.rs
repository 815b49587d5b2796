//! `Cycle::step` allocates nothing once warmed up: counted with the same global
//! allocator the edge binary installs.

mod support;

use common::alloc_count::{CountingAllocator, count_allocations, counter_installed};
use edge::core::cycle::CycleOutput;
use edge::core::events::FsmState;
use edge::core::params::Params;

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
    let mut cycle = |edge: &mut edge::core::cycle::Cycle, q: &mut [f64; 7], t_ns: &mut u64| {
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
    let ((), allocated) = count_allocations(|| {
        for _ in 0..20_000 {
            cycle(&mut edge, &mut q, &mut t_ns);
        }
    });
    assert_eq!(allocated, 0, "allocations inside 20 000 steps");
    assert!(task_cycles > 1000, "the task ran only {task_cycles} cycles");
}

#[test]
fn a_config_applied_between_steps_takes_effect_without_allocating() {
    assert!(
        counter_installed(),
        "the counting allocator is not the global allocator"
    );
    let mut params = Params::new(support::edge_config());
    let (tuned_config, _) = params
        .set(
            &[(
                "controller.nullspace.stiffness".into(),
                edge::core::config::registry::Value::Number(40.0),
            )],
            Some(0),
        )
        .expect("in range");
    let mut tuned = support::started_edge();
    let mut reference = support::started_edge();
    let (mut out, mut out_ref) = (CycleOutput::default(), CycleOutput::default());
    let mut events = support::CountEvents::default();
    let q = support::HOME_Q;
    let mut t_ns = 1_000_000_000u64;
    for _ in 0..200 {
        t_ns += 1_000_000;
        tuned.step(&support::input(t_ns, &q), &mut out, &mut events);
        reference.step(&support::input(t_ns, &q), &mut out_ref, &mut events);
    }
    assert_eq!(out.tau_command, out_ref.tau_command, "the twins agree");
    let (first_step_difference, allocated) = count_allocations(|| {
        tuned.apply_config(&tuned_config);
        let mut first = None;
        for _ in 0..100 {
            t_ns += 1_000_000;
            tuned.step(&support::input(t_ns, &q), &mut out, &mut events);
            reference.step(&support::input(t_ns, &q), &mut out_ref, &mut events);
            first.get_or_insert((out.tau_command - out_ref.tau_command).norm());
        }
        first
    });
    assert_eq!(allocated, 0, "allocations applying and stepping");
    let pull = first_step_difference.expect("stepped");
    assert!(
        pull > 0.1,
        "from the next step on, the stiffer nullspace pulls harder toward the home posture: {pull} Nm"
    );
}

#[test]
fn fri_loop_in_memory_steps_without_allocating() {
    assert!(
        counter_installed(),
        "the counting allocator is not the global allocator"
    );
    let mut fri = support::MemoryLoop::start(support::started_edge());
    let cycles = 2000u64;
    for i in 1..=cycles {
        fri.send(
            1_000_000_000 + i * 1_000_000,
            common::fri::SessionState::CommandingActive,
        );
        fri.answer();
    }
    let report = fri.finish();
    assert_eq!(report.counters.answers, cycles);
    assert_eq!(
        report.allocations_in_step, 0,
        "allocations in the loop's steps"
    );
}
