//! Synthetic point sets for the unit tests: what a depth camera sees of simple shapes.

use nalgebra::Vector3;

use super::rng::SplitMix64;

/// The camera-facing half of a cylinder: axis through `base` along `dir`, seen
/// from `eye`, with deterministic ± noise.
pub fn half_cylinder(
    base: Vector3<f64>,
    dir: Vector3<f64>,
    radius: f64,
    length: f64,
    eye: Vector3<f64>,
    noise: f64,
) -> Vec<[f32; 3]> {
    let dir = dir.normalize();
    let e1 = dir.cross(&Vector3::y()).normalize();
    let e2 = dir.cross(&e1);
    let mut rng = SplitMix64::new(9);
    let mut out = Vec::new();
    for i in 0..200 {
        let t = length * i as f64 / 200.0;
        for k in 0..36 {
            let ang = std::f64::consts::TAU * k as f64 / 36.0;
            let normal = e1 * ang.cos() + e2 * ang.sin();
            let surface = base + dir * t + normal * radius;
            if normal.dot(&(eye - surface)) <= 0.0 {
                continue;
            }
            let e = (rng.below(2001) as f64 / 1000.0 - 1.0) * noise;
            let p = surface + (eye - surface).normalize() * e;
            out.push([p.x as f32, p.y as f32, p.z as f32]);
        }
    }
    out
}

/// A wall at x = 0.8 (optional), the floor z = 0 (optional) and upright-ish
/// cylinders, seen by a `width`×`height` pinhole camera; NaN where nothing is hit.
/// Returns camera-frame points (z forward, x right, y down) and base_from_camera.
pub struct ToyScene {
    pub wall: bool,
    pub floor: bool,
    /// (point on axis, direction, radius, parameter range along the direction).
    pub sticks: Vec<(Vector3<f64>, Vector3<f64>, f64, (f64, f64))>,
}

pub fn toy_camera_pose() -> nalgebra::Isometry3<f64> {
    let z = Vector3::new(10f64.to_radians().cos(), 0.0, 10f64.to_radians().sin());
    let x = -Vector3::y();
    let y = z.cross(&x);
    let r = nalgebra::Rotation3::from_basis_unchecked(&[x, y, z]);
    nalgebra::Isometry3::from_parts(
        nalgebra::Translation3::new(0.05, 0.0, 0.30),
        nalgebra::UnitQuaternion::from_rotation_matrix(&r),
    )
}

impl ToyScene {
    pub fn render(&self, width: usize, height: usize, focal: f64) -> Vec<[f32; 3]> {
        self.render_from(&toy_camera_pose(), width, height, focal)
    }

    /// As [`ToyScene::render`], from a camera at `pose` (base from camera).
    pub fn render_from(
        &self,
        pose: &nalgebra::Isometry3<f64>,
        width: usize,
        height: usize,
        focal: f64,
    ) -> Vec<[f32; 3]> {
        let eye = pose.translation.vector;
        let mut out = Vec::with_capacity(width * height);
        for row in 0..height {
            for col in 0..width {
                let ray_cam = Vector3::new(
                    (col as f64 + 0.5 - width as f64 / 2.0) / focal,
                    (row as f64 + 0.5 - height as f64 / 2.0) / focal,
                    1.0,
                );
                let ray = pose.rotation * ray_cam;
                let mut best = f64::INFINITY;
                if self.wall && ray.x > 1e-9 {
                    best = best.min((0.8 - eye.x) / ray.x);
                }
                if self.floor && ray.z < -1e-9 {
                    best = best.min(-eye.z / ray.z);
                }
                for (p, d, r, (t0, t1)) in &self.sticks {
                    if let Some(s) = hit_cylinder(&eye, &ray, p, &d.normalize(), *r, *t0, *t1) {
                        best = best.min(s);
                    }
                }
                // The optical z of the hit is `best`, because ray_cam.z = 1.
                out.push(if best.is_finite() {
                    let q = ray_cam * best;
                    [q.x as f32, q.y as f32, q.z as f32]
                } else {
                    [f32::NAN; 3]
                });
            }
        }
        out
    }
}

fn hit_cylinder(
    eye: &Vector3<f64>,
    ray: &Vector3<f64>,
    p: &Vector3<f64>,
    d: &Vector3<f64>,
    r: f64,
    t0: f64,
    t1: f64,
) -> Option<f64> {
    let w = eye - p;
    let rp = ray - d * ray.dot(d);
    let wp = w - d * w.dot(d);
    let a = rp.norm_squared();
    let b = 2.0 * rp.dot(&wp);
    let c = wp.norm_squared() - r * r;
    let disc = b * b - 4.0 * a * c;
    if a < 1e-12 || disc < 0.0 {
        return None;
    }
    let s = (-b - disc.sqrt()) / (2.0 * a);
    let t = (eye + ray * s - p).dot(d);
    (s > 0.0 && t >= t0 && t <= t1).then_some(s)
}
