//! Evaluating the model must not touch the heap: the edge calls it from its
//! real-time thread. A counting global allocator watches every model query.

use common::alloc_count::{CountingAllocator, count_allocations, counter_installed};
use common::model::{
    Frame, JointVector, RobotModel, Terms, cartesian_inertia, jacobian_transpose_pinv,
};
use nalgebra::{Point3, Vector3};

#[global_allocator]
static GLOBAL: CountingAllocator = CountingAllocator;

fn allocations_during(f: impl FnOnce()) -> u64 {
    assert!(
        counter_installed(),
        "the counting allocator must be installed"
    );
    count_allocations(f).1
}

#[test]
fn evaluating_the_model_allocates_nothing() {
    let urdf = include_str!(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../config/robot/iiwa14.urdf"
    ));
    let model = RobotModel::from_urdf_str(urdf, "lbr_link_ee", Vector3::new(0.0, 0.0, -9.81))
        .expect("URDF loads");
    let q = JointVector::from_column_slice(&[0.2, 0.6, -0.3, -1.1, 0.4, 0.9, -0.5]);
    let qd = JointVector::from_column_slice(&[0.5, -0.2, 0.3, 0.7, -0.4, 0.1, 0.9]);
    let mut terms = Terms::default();
    let mut checksum = 0.0;
    let count = allocations_during(|| {
        model.compute_all(&q, &qd, Frame::Tcp, &mut terms);
        let lambda = cartesian_inertia(&terms.jacobian, &terms.mass_matrix);
        let pinv = jacobian_transpose_pinv(&terms.jacobian, 0.01);
        checksum += lambda.sum() + pinv.sum();
        checksum += model.mass_matrix(&q).sum() + model.gravity_torque(&q).sum();
        checksum +=
            model.coriolis_torque(&q, &qd).sum() + model.inverse_dynamics(&q, &qd, &qd).sum();
        checksum += model.jacobian(&q, Frame::Flange).sum();
        checksum += model
            .point_jacobian(&q, 4, &Point3::new(0.0, 0.05, 0.1))
            .sum();
        checksum += model.tcp_pose(&q).translation.x + model.flange_pose(&q).translation.y;
        checksum += model.link_poses(&q)[7].translation.z;
    });
    assert!(checksum.is_finite());
    assert_eq!(count, 0, "model evaluation allocated {count} times");
}
