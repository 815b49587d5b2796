use super::*;
use crate::truth::Stick;
use common::config::Validator;

/// A camera at the base origin looking along +x, no pitch, noise off.
fn level() -> CameraConfig {
    CameraConfig {
        mount: PoseConfig {
            xyz: [0.0, 0.0, 0.0],
            rpy: [0.0, 0.0, 0.0],
        },
        noise: NoiseConfig {
            enabled: false,
            ..NoiseConfig::default()
        },
        ..CameraConfig::default()
    }
}

fn wall_only(x: f64) -> Scene {
    let mut scene = Scene::default();
    scene.push(Shape::Plane(Plane::wall(x)));
    scene
}

fn shot(config: &CameraConfig, scene: &Scene, smoke: &Smoke, seed: u64) -> DepthFrame {
    render(config, scene, smoke, 0, seed)
}

fn at(frame: &DepthFrame, u: u32, v: u32) -> f32 {
    frame.depth(u, v).unwrap_or(f32::NAN)
}

fn same(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| (x.is_nan() && y.is_nan()) || x == y)
}

#[test]
fn optical_frame_looks_along_the_mount_x_pitched_up() {
    let pose = CameraConfig::default().base_from_camera();
    let forward = pose.rotation * Vector3::z();
    let right = pose.rotation * Vector3::x();
    let down = pose.rotation * Vector3::y();
    let p = 10f64.to_radians();
    assert!((forward - Vector3::new(p.cos(), 0.0, p.sin())).norm() < 1e-12);
    assert!((right + Vector3::y()).norm() < 1e-12);
    assert!(down.z < -0.98);
    assert!((pose.translation.vector - Vector3::new(0.05, 0.0, 0.30)).norm() < 1e-12);
}

#[test]
fn a_facing_wall_has_the_same_depth_everywhere() {
    let frame = shot(&level(), &wall_only(1.25), &Smoke::NONE, 1);
    assert_eq!(frame.depth_m.len(), 640 * 480);
    assert!(frame.depth_m.iter().all(|z| (z - 1.25).abs() < 1e-6));
    let cloud = frame.to_cloud();
    // Corner pixel (0, 0): x = (0 − 319.5) 1.25 / 570.3.
    let p = cloud.at(0, 0).unwrap();
    assert!((p[0] + 319.5 * 1.25 / 570.3).abs() < 1e-5);
}

#[test]
fn noise_follows_the_axial_model() {
    let config = CameraConfig {
        noise: NoiseConfig::default(),
        ..level()
    };
    for (wall, sigma) in [(1.0, 0.0012 + 0.0019 * 0.36), (2.0, 0.0012 + 0.0019 * 2.56)] {
        let frame = shot(&config, &wall_only(wall), &Smoke::NONE, 7);
        let n = frame.depth_m.len() as f64;
        let mean = frame.depth_m.iter().map(|&z| f64::from(z)).sum::<f64>() / n;
        let var = frame
            .depth_m
            .iter()
            .map(|&z| (f64::from(z) - mean).powi(2))
            .sum::<f64>()
            / n;
        assert!((mean - wall).abs() < 0.05 * sigma, "mean {mean}");
        assert!((var.sqrt() / sigma - 1.0).abs() < 0.02, "σ {} vs {sigma}", var.sqrt());
    }
}

#[test]
fn the_floor_drops_out_at_grazing_angles() {
    let mut floor = Scene::default();
    floor.push(Shape::Plane(Plane::floor()));
    let config = CameraConfig {
        mount: PoseConfig {
            xyz: [0.0, 0.0, 0.3],
            rpy: [0.0, 0.0, 0.0],
        },
        ..level()
    };
    let frame = shot(&config, &floor, &Smoke::NONE, 1);
    // Centre column: 80° from the normal where (v − 239.5)/570.3 = tan 10°, v ≈ 340.
    assert!(at(&frame, 320, 330).is_nan());
    assert!(at(&frame, 320, 100).is_nan(), "above the horizon");
    let z = at(&frame, 320, 350);
    assert!((f64::from(z) - 0.3 * 570.3 / 110.5).abs() < 1e-4, "{z}");
}

#[test]
fn depth_outside_the_range_limits_is_missing() {
    let far = shot(&level(), &wall_only(4.5), &Smoke::NONE, 1);
    assert!(far.depth_m.iter().all(|z| z.is_nan()));
    let near = shot(&level(), &wall_only(0.2), &Smoke::NONE, 1);
    assert!(near.depth_m.iter().all(|z| z.is_nan()));
}

#[test]
fn the_far_side_of_an_edge_has_no_return() {
    // A vertical capsule 1 m ahead, 5 cm radius, in front of the wall at 1.5 m.
    let mut scene = wall_only(1.5);
    scene.push(Shape::Capsule {
        p0: Point3::new(1.0, 0.0, -0.5),
        p1: Point3::new(1.0, 0.0, 0.5),
        radius: 0.05,
    });
    let frame = shot(&level(), &scene, &Smoke::NONE, 1);
    let row: Vec<f32> = (0..640).map(|u| at(&frame, u, 240)).collect();
    assert!((row[320] - 0.95).abs() < 1e-5, "{}", row[320]);
    let stick: Vec<usize> = (0..640).filter(|&u| row[u] < 1.2).collect();
    let (left, right) = (stick[0], stick[stick.len() - 1]);
    // Silhouette half-width: atan(0.05 / 1) ≈ 28.5 px.
    assert!((right - left) as f64 > 54.0 && ((right - left) as f64) < 60.0);
    assert!(row[left - 1].is_nan() && row[right + 1].is_nan());
    assert!((row[left - 2] - 1.5).abs() < 1e-5 && (row[right + 2] - 1.5).abs() < 1e-5);
}

#[test]
fn cylinders_and_boxes_show_at_their_depth() {
    let mut scene = wall_only(2.0);
    scene
        .push(Shape::Cylinder {
            p0: Point3::new(1.0, 0.3, -0.2),
            p1: Point3::new(1.0, 0.3, 0.2),
            radius: 0.03,
        })
        .push(Shape::Cuboid {
            base_from_box: Isometry3::translation(1.5, -0.3, 0.0),
            half_extents: Vector3::new(0.1, 0.1, 0.1),
        });
    let config = level();
    let frame = shot(&config, &scene, &Smoke::NONE, 1);
    let pose = config.base_from_camera();
    let [u, v] = pixel_of(&config, &pose, &Point3::new(0.97, 0.3, 0.0)).unwrap();
    let z = at(&frame, u.round() as u32, v.round() as u32);
    assert!((0.97..0.971).contains(&z), "cylinder {z}");
    let [u, v] = pixel_of(&config, &pose, &Point3::new(1.4, -0.3, 0.0)).unwrap();
    assert!((at(&frame, u.round() as u32, v.round() as u32) - 1.4).abs() < 1e-5);
}

#[test]
fn smoke_loses_returns_with_probability_one_minus_transmission() {
    let config = CameraConfig {
        smoke: SmokeModel {
            early_return_fraction: 0.0,
            range_bias: 0.0,
            ..SmokeModel::default()
        },
        ..level()
    };
    let sigma = 0.5;
    let frame = shot(&config, &wall_only(1.0), &Smoke::everywhere(sigma), 3);
    let k = config.intrinsics;
    let mut expected = 0.0;
    for v in 0..480 {
        for u in 0..640 {
            let range = 1.0 / ray(&k, u, v).z;
            expected += 1.0 - (-2.0 * sigma * range).exp();
        }
    }
    expected /= k.pixel_count() as f64;
    let lost = frame.depth_m.iter().filter(|z| z.is_nan()).count() as f64 / k.pixel_count() as f64;
    assert!((lost - expected).abs() < 0.005, "lost {lost}, expected {expected}");
    // Survivors keep their true depth when there is no bias.
    assert!(frame.depth_m.iter().filter(|z| !z.is_nan()).all(|z| (z - 1.0).abs() < 1e-6));
}

#[test]
fn smoke_in_a_box_only_touches_rays_through_it() {
    let config = CameraConfig {
        smoke: SmokeModel {
            early_return_fraction: 0.0,
            ..SmokeModel::default()
        },
        ..level()
    };
    // Dense smoke filling the left half of the view (base y > 0.1) only.
    let smoke = Smoke {
        density_per_m: 20.0,
        region: Some(SmokeBox {
            min: [0.2, 0.1, -1.0],
            max: [0.8, 1.0, 1.0],
        }),
    };
    let frame = shot(&config, &wall_only(1.0), &smoke, 3);
    // Column 600 looks at y ≈ −0.49: clear. Column 20 at y ≈ +0.53: through the box.
    assert!((0..480).all(|v| (at(&frame, 600, v) - 1.0).abs() < 1e-6));
    let lost = (0..480).filter(|&v| at(&frame, 20, v).is_nan()).count();
    assert!(lost > 470, "{lost}");
}

#[test]
fn early_returns_come_from_inside_the_smoke_and_bias_short() {
    let (wall, sigma) = (2.0, 0.5);
    let frame_with = |scatter| {
        let config = CameraConfig {
            smoke: SmokeModel {
                early_return_fraction: 1.0,
                scatter,
                range_bias: 0.0,
            },
            min_depth_m: 0.0,
            ..level()
        };
        shot(&config, &wall_only(wall), &Smoke::everywhere(sigma), 5)
    };
    let early = |frame: &DepthFrame| {
        let early: Vec<f64> = frame
            .depth_m
            .iter()
            .filter(|&&z| z < wall as f32 - 1e-4)
            .map(|&z| f64::from(z))
            .collect();
        let share = early.len() as f64 / frame.depth_m.len() as f64;
        (share, early.iter().sum::<f64>() / early.len() as f64)
    };
    // Expected share of early returns and their mean depth for each scatter law:
    // on a ray with path L, lost with 1 − e^(−2σL); uniform gives s̄ = L/2, the
    // exponential with rate λ = 2σ truncated to [0, L] gives 1/λ − L/(e^(λL) − 1).
    let k = level().intrinsics;
    let (mut lost, mut uniform_z, mut exponential_z) = (0.0, 0.0, 0.0);
    let lambda = 2.0 * sigma;
    for v in 0..480 {
        for u in 0..640 {
            let dz = ray(&k, u, v).z;
            let path = wall / dz;
            let p = 1.0 - (-lambda * path).exp();
            lost += p;
            uniform_z += p * dz * path / 2.0;
            exponential_z += p * dz * (1.0 / lambda - path / ((lambda * path).exp() - 1.0));
        }
    }
    let n = k.pixel_count() as f64;

    let uniform = frame_with(Scatter::Uniform);
    assert!(uniform.depth_m.iter().all(|z| z.is_finite() && *z <= wall as f32 + 1e-6));
    let (share, mean) = early(&uniform);
    assert!((share - lost / n).abs() < 0.005, "{share} vs {}", lost / n);
    assert!((mean - uniform_z / lost).abs() < 0.005, "{mean} vs {}", uniform_z / lost);

    let (share, mean) = early(&frame_with(Scatter::Exponential));
    assert!((share - lost / n).abs() < 0.005, "{share}");
    assert!((mean - exponential_z / lost).abs() < 0.005, "{mean} vs {}", exponential_z / lost);
    assert!(mean < 0.75 * uniform_z / lost);
}

#[test]
fn surviving_returns_in_smoke_come_back_short() {
    let config = CameraConfig {
        smoke: SmokeModel {
            early_return_fraction: 0.0,
            range_bias: 0.1,
            ..SmokeModel::default()
        },
        ..level()
    };
    let frame = shot(&config, &wall_only(1.0), &Smoke::everywhere(0.5), 5);
    // Centre pixel range ≈ 1: z = 1 − 0.1 (1 − e^−1).
    let z = at(&frame, 320, 240);
    let expected = 1.0 - 0.1 * (1.0 - (-1.0f64).exp());
    assert!(z.is_nan() || (f64::from(z) - expected).abs() < 1e-4, "{z}");
    let survivors: Vec<f32> = frame.depth_m.iter().copied().filter(|z| !z.is_nan()).collect();
    assert!(!survivors.is_empty() && survivors.iter().all(|&z| z < 0.97));
}

#[test]
fn frames_repeat_for_a_seed_whatever_the_thread_count() {
    let scene = Scene::debris_on_wall(0.8, &[Stick::leaning(0.8, 0.55, 0.0, 1.0, 0.02)]);
    let noisy = CameraConfig::default();
    let smoke = Smoke::everywhere(0.3);
    let a = render(&noisy, &scene, &smoke, 0, 11);
    let b = render(
        &CameraConfig {
            threads: 1,
            ..noisy.clone()
        },
        &scene,
        &smoke,
        0,
        11,
    );
    let c = render(&noisy, &scene, &smoke, 0, 12);
    assert!(same(&a.depth_m, &b.depth_m));
    assert!(!same(&a.depth_m, &c.depth_m));
    assert_ne!(frame_seed(1, 0), frame_seed(1, 1));
    assert_ne!(frame_seed(1, 0), frame_seed(2, 0));
}

#[test]
fn the_paper_scene_shows_the_stick_in_front_of_the_wall() {
    let stick = Stick::leaning(0.8, 0.55, 0.0, 1.0, 0.02);
    let scene = Scene::debris_on_wall(0.8, &[stick]);
    let config = CameraConfig {
        noise: NoiseConfig {
            enabled: false,
            ..NoiseConfig::default()
        },
        ..CameraConfig::default()
    };
    let frame = render(&config, &scene, &Smoke::NONE, 99, 1);
    assert_eq!(frame.stamp_ns, 99);
    let pose = frame.base_from_camera.isometry();
    // The axis point at the grasp height, seen through its own pixel: the front
    // surface lies at most a radius nearer.
    let axis = stick.bottom + (stick.top - stick.bottom) * ((0.55 - stick.bottom.z) / (stick.top.z - stick.bottom.z));
    let [u, v] = pixel_of(&config, &pose, &axis).unwrap();
    let z = f64::from(at(&frame, u.round() as u32, v.round() as u32));
    let axis_z = (pose.inverse() * axis).z;
    assert!(z < axis_z && z > axis_z - 0.021, "{z} vs {axis_z}");
    // Every returned point lies on the floor, the wall or the stick.
    let cloud = frame.to_cloud();
    let mut on_stick = 0;
    for p in cloud.points.iter().filter(|p| common::cloud::is_valid(p)) {
        let q = pose * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let along = (stick.top - stick.bottom).normalize();
        let rel = q - stick.bottom;
        let off_axis = (rel - along * rel.dot(&along)).norm();
        let stick_hit = (off_axis - 0.02).abs() < 1e-3;
        on_stick += usize::from(stick_hit);
        assert!(q.z.abs() < 1e-3 || (q.x - 0.8).abs() < 1e-3 || stick_hit, "{q:?}");
    }
    assert!(on_stick > 2000, "{on_stick}");
}

#[test]
fn config_defaults_validate_and_toml_overrides_parse() {
    let mut v = Validator::new();
    CameraConfig::default().validate(&mut v);
    assert!(v.finish().is_empty());
    let text = "rate_hz = 15.0\ngrazing_limit_deg = 70.0\n[noise]\nenabled = false\n[smoke]\nscatter = \"uniform\"\n";
    let config: CameraConfig = toml::from_str(text).unwrap();
    assert_eq!(config.rate_hz, 15.0);
    assert!(!config.noise.enabled && config.noise.sigma_m == 0.0012);
    assert_eq!(config.smoke.scatter, Scatter::Uniform);
    assert_eq!(config.period_ns(), 66_666_667);
    assert!(toml::from_str::<CameraConfig>("exposure = 3\n").is_err());

    let bad = CameraConfig {
        min_depth_m: 5.0,
        grazing_limit_deg: 120.0,
        ..CameraConfig::default()
    };
    let mut v = Validator::new();
    bad.validate(&mut v);
    let fields: Vec<String> = v.finish().into_iter().map(|e| e.field).collect();
    assert_eq!(fields, ["grazing_limit_deg", "max_depth_m"]);
}
