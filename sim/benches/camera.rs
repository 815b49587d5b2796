//! Cost of one 640×480 depth frame of the paper's scene: wall, floor, one stick,
//! the arm reaching toward it as capsules and the hand as a box.

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Isometry3, Point3, Vector3};
use sim::scene::camera::{CameraConfig, Scene, Shape, Smoke, render};
use sim::scene::truth::Stick;

fn paper_scene() -> Scene {
    let mut scene = Scene::debris_on_wall(0.8, &[Stick::leaning(0.8, 0.55, 0.0, 1.0, 0.02)]);
    let joints = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(0.0, 0.0, 0.36),
        Point3::new(0.25, -0.2, 0.55),
        Point3::new(0.45, -0.15, 0.50),
        Point3::new(0.56, -0.06, 0.52),
    ];
    for (pair, radius) in joints.windows(2).zip([0.09, 0.07, 0.06, 0.05]) {
        scene.push(Shape::Capsule {
            p0: pair[0],
            p1: pair[1],
            radius,
        });
    }
    scene.push(Shape::Cuboid {
        base_from_box: Isometry3::translation(0.62, -0.04, 0.55),
        half_extents: Vector3::new(0.03, 0.06, 0.05),
    });
    scene
}

fn frame(c: &mut Criterion) {
    let scene = paper_scene();
    let config = CameraConfig::default();
    let both = CameraConfig {
        threads: 2,
        ..config.clone()
    };
    let mut seed = 0;
    let mut bench = |name: &str, config: &CameraConfig, smoke: Smoke| {
        c.bench_function(name, |b| {
            b.iter(|| {
                seed += 1;
                render(config, &scene, &smoke, 0, seed)
            })
        });
    };
    bench("frame 640x480, 1 thread", &config, Smoke::NONE);
    bench(
        "frame 640x480, 1 thread, smoke 0.5/m",
        &config,
        Smoke::everywhere(0.5),
    );
    bench("frame 640x480, 2 threads", &both, Smoke::NONE);
    bench(
        "frame 640x480, 2 threads, smoke 0.5/m",
        &both,
        Smoke::everywhere(0.5),
    );
}

criterion_group!(benches, frame);
criterion_main!(benches);
