use super::*;
use crate::scene::truth::Stick;
use common::config::Validator;
use common::geometry::Plane;
use nalgebra::Vector3;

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

/// Camera z of the unit ray through pixel (u, v).
fn ray_z(k: &Intrinsics, u: u32, v: u32) -> f64 {
    let x = (f64::from(u) - k.cx) / k.fx;
    let y = (f64::from(v) - k.cy) / k.fy;
    1.0 / (x * x + y * y + 1.0).sqrt()
}

fn same(a: &[f32], b: &[f32]) -> bool {
    a.len() == b.len()
        && a.iter()
            .zip(b)
            .all(|(x, y)| (x.is_nan() && y.is_nan()) || x == y)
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
fn inverse_normal_cdf_matches_tabulated_quantiles() {
    for (p, x) in [
        (0.5, 0.0),
        (0.975, 1.959963985),
        (0.84134474607, 1.0),
        (0.001, -3.090232306),
        (0.01, -2.326347874),
        (1e-9, -5.997807015),
    ] {
        assert!((inverse_normal_cdf(p) - x).abs() < 1e-7, "{p}");
        assert!((inverse_normal_cdf(1.0 - p) + x).abs() < 1e-6, "{p}");
    }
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
        assert!(
            (var.sqrt() / sigma - 1.0).abs() < 0.02,
            "σ {} vs {sigma}",
            var.sqrt()
        );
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
    // A 10 cm wide box face 1 m ahead, in front of the wall at 1.5 m.
    let mut scene = wall_only(1.5);
    scene.push(Shape::Cuboid {
        base_from_box: Isometry3::translation(1.05, 0.0, 0.0),
        half_extents: Vector3::new(0.05, 0.05, 0.5),
    });
    let frame = shot(&level(), &scene, &Smoke::NONE, 1);
    let row: Vec<f32> = (0..640).map(|u| at(&frame, u, 240)).collect();
    let face: Vec<usize> = (0..640).filter(|&u| (row[u] - 1.0).abs() < 1e-5).collect();
    let (left, right) = (face[0], face[face.len() - 1]);
    // 0.1 m at 1 m: 57 px, all of them returns.
    assert_eq!(face.len(), right - left + 1);
    assert!((56..=58).contains(&face.len()), "{}", face.len());
    // One wall pixel on each side is lost, the next one returns.
    assert!(row[left - 1].is_nan() && row[right + 1].is_nan());
    assert!((row[left - 2] - 1.5).abs() < 1e-5 && (row[right + 2] - 1.5).abs() < 1e-5);
    // The stick's own silhouette is lost to the grazing limit, not to the edge rule.
    let mut scene = wall_only(1.5);
    scene.push(Shape::Capsule {
        p0: Point3::new(1.0, 0.0, -0.5),
        p1: Point3::new(1.0, 0.0, 0.5),
        radius: 0.05,
    });
    let frame = shot(&level(), &scene, &Smoke::NONE, 1);
    assert!((at(&frame, 320, 240) - 0.95).abs() < 1e-5);
    let lost = (0..640).filter(|&u| at(&frame, u, 240).is_nan()).count();
    assert!((2..=6).contains(&lost), "{lost}");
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
            let range = 1.0 / ray_z(&k, u, v);
            expected += 1.0 - (-2.0 * sigma * range).exp();
        }
    }
    expected /= k.pixel_count() as f64;
    let lost = frame.depth_m.iter().filter(|z| z.is_nan()).count() as f64 / k.pixel_count() as f64;
    assert!(
        (lost - expected).abs() < 0.005,
        "lost {lost}, expected {expected}"
    );
    // Survivors keep their true depth when there is no bias.
    assert!(
        frame
            .depth_m
            .iter()
            .filter(|z| !z.is_nan())
            .all(|z| (z - 1.0).abs() < 1e-6)
    );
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
            let dz = ray_z(&k, u, v);
            let path = wall / dz;
            let p = 1.0 - (-lambda * path).exp();
            lost += p;
            uniform_z += p * dz * path / 2.0;
            exponential_z += p * dz * (1.0 / lambda - path / ((lambda * path).exp() - 1.0));
        }
    }
    let n = k.pixel_count() as f64;

    let uniform = frame_with(Scatter::Uniform);
    assert!(
        uniform
            .depth_m
            .iter()
            .all(|z| z.is_finite() && *z <= wall as f32 + 1e-6)
    );
    let (share, mean) = early(&uniform);
    assert!((share - lost / n).abs() < 0.005, "{share} vs {}", lost / n);
    assert!(
        (mean - uniform_z / lost).abs() < 0.005,
        "{mean} vs {}",
        uniform_z / lost
    );

    let (share, mean) = early(&frame_with(Scatter::Exponential));
    assert!((share - lost / n).abs() < 0.005, "{share}");
    assert!(
        (mean - exponential_z / lost).abs() < 0.005,
        "{mean} vs {}",
        exponential_z / lost
    );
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
    let survivors: Vec<f32> = frame
        .depth_m
        .iter()
        .copied()
        .filter(|z| !z.is_nan())
        .collect();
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
            threads: 2,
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
    // The axis point at the grasp height, seen through its pixel: along that ray
    // the surface is r / sin θ nearer, θ the angle between ray and axis.
    let along = (stick.top - stick.bottom).normalize();
    let axis = stick.bottom + along * ((0.55 - stick.bottom.z) / along.z);
    let [u, v] = pixel_of(&config, &pose, &axis).unwrap();
    let z = f64::from(at(&frame, u.round() as u32, v.round() as u32));
    let in_camera = pose.inverse() * axis;
    let to_axis = axis.coords - pose.translation.vector;
    let sin = to_axis.normalize().cross(&along).norm();
    let expected = in_camera.z * (1.0 - 0.02 / (sin * to_axis.norm()));
    assert!((z - expected).abs() < 2e-3, "{z} vs {expected}");
    // Every returned point lies on the floor, the wall or the stick.
    let cloud = frame.to_cloud();
    let mut on_stick = 0;
    for p in cloud.points.iter().filter(|p| common::cloud::is_valid(p)) {
        let q = pose * Point3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let rel = q - stick.bottom;
        let off_axis = (rel - along * rel.dot(&along)).norm();
        let stick_hit = (off_axis - 0.02).abs() < 1e-3;
        on_stick += usize::from(stick_hit);
        assert!(
            q.z.abs() < 1e-3 || (q.x - 0.8).abs() < 1e-3 || stick_hit,
            "{q:?}"
        );
    }
    assert!(on_stick > 2000, "{on_stick}");
}

/// The paper's scene with the arm reaching for the stick: links as capsules (the
/// first around the camera), the hand as a box.
fn arm_scene() -> Scene {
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
    scene
        .push(Shape::Cuboid {
            base_from_box: Isometry3::translation(0.62, -0.04, 0.55),
            half_extents: Vector3::new(0.03, 0.06, 0.05),
        })
        .push(Shape::Cylinder {
            p0: Point3::new(0.6, 0.3, 0.0),
            p1: Point3::new(0.7, 0.25, 0.9),
            radius: 0.03,
        });
    scene
}

#[test]
fn culling_finds_the_same_surfaces_as_testing_every_shape() {
    let config = CameraConfig::default();
    let pose = config.base_from_camera();
    let scene = arm_scene();
    let rays = Rays::new(&config.intrinsics);
    let traces = trace(&config, &pose, &scene, &rays);
    let camera_from_base = pose.inverse();
    let all: Vec<Prepared> = scene
        .shapes
        .iter()
        .map(|s| Prepared::new(s, &camera_from_base))
        .collect();
    let k = config.intrinsics;
    let mut seen = [0usize; 9];
    for v in 0..k.height as usize {
        let y = Rays::row_y(&k, v);
        for u in 0..k.width as usize {
            let (rd, rdrd) = rays.at(u, y);
            let nearest = all
                .iter()
                .enumerate()
                .filter_map(|(i, s)| s.intersect(&rd, rdrd).map(|h| (i, h.t)))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let z = traces[v * k.width as usize + u].z;
            match nearest {
                Some((i, t)) => {
                    seen[i] += 1;
                    assert!((f64::from(z) - t).abs() < 1e-6, "({u}, {v})");
                }
                None => assert!(z.is_infinite(), "({u}, {v})"),
            }
        }
    }
    // The wall hides the floor from this camera, the link around the camera is
    // invisible from inside and the shoulder link passes above the view; the
    // wall, the stick, the forearm, the wrist, the hand and the cylinder show.
    assert_eq!((seen[0], seen[3], seen[4]), (0, 0, 0), "{seen:?}");
    assert!(seen[1] > 100_000 && seen[2] > 1000, "{seen:?}");
    assert!(seen[5..].iter().all(|&n| n > 1000), "{seen:?}");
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
