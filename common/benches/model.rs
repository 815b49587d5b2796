//! Cost of one control cycle's model terms: M, g, C q̇ and the TCP Jacobian
//! together (`compute_all`), the figure `tools/pinocchio/bench.sh` sets beside
//! Pinocchio's `computeAllTerms`.

use std::hint::black_box;

use common::model::{Frame, JointVector, RobotModel, Terms};
use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;

/// Configurations cycled through, so the timing is not of one memorised input.
const CONFIGURATIONS: usize = 64;

fn configurations(model: &RobotModel) -> Vec<(JointVector, JointVector)> {
    let limits = model.limits();
    // A fixed low-discrepancy walk through the joint box: reproducible without a
    // random-number dependency.
    let fraction = |n: usize, i: usize| ((n * (2 * i + 3)) as f64 * 0.618_033_988_749_895).fract();
    (0..CONFIGURATIONS)
        .map(|n| {
            let q = JointVector::from_fn(|i, _| {
                limits.lower[i] + fraction(n, i) * (limits.upper[i] - limits.lower[i])
            });
            let qd =
                JointVector::from_fn(|i, _| (2.0 * fraction(n + 7, i) - 1.0) * limits.velocity[i]);
            (q, qd)
        })
        .collect()
}

fn compute_all(c: &mut Criterion) {
    let urdf = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/robot/iiwa14.urdf"
    ));
    let mut model = RobotModel::from_urdf_str(urdf, "lbr_link_ee", Vector3::new(0.0, 0.0, -9.81))
        .expect("the shipped URDF loads");
    model.set_tcp(nalgebra::Isometry3::translation(0.0, 0.0, 0.1));
    let inputs = configurations(&model);
    let mut terms = Terms::default();
    let mut n = 0;
    c.bench_function("compute_all", |b| {
        b.iter(|| {
            let (q, qd) = &inputs[n % CONFIGURATIONS];
            n += 1;
            model.compute_all(black_box(q), black_box(qd), Frame::Tcp, &mut terms);
            black_box(&terms);
        })
    });
}

criterion_group!(benches, compute_all);
criterion_main!(benches);
