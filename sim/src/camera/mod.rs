//! The RGB-D camera's depth channel: a ray per pixel through the scene, then the
//! sensor's faults — range-dependent noise, no return at grazing angles or on the
//! far side of depth edges, range limits — and smoke that swallows returns or
//! sends them back early. Scene, camera and seed in, frame out; the same seed gives
//! the same frame whatever the thread count.

mod scene;

pub use scene::{Plane, Scene, Shape};

use common::cloud::{DepthFrame, Intrinsics, Pose};
use common::config::{Validate, Validator};
use common::robot::PoseConfig;
use nalgebra::{Isometry3, Point3, Rotation3, UnitQuaternion, Vector3};
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::{Rng, SeedableRng};
use serde::Deserialize;

use scene::Prepared;

/// Axial depth noise σ(z) = `sigma_m` + `quadratic_per_m` (z − `reference_depth_m`)².
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NoiseConfig {
    pub enabled: bool,
    /// m
    pub sigma_m: f64,
    /// 1/m
    pub quadratic_per_m: f64,
    /// m
    pub reference_depth_m: f64,
}

impl Default for NoiseConfig {
    /// The Kinect-class model of Nguyen et al. (2012).
    fn default() -> Self {
        NoiseConfig {
            enabled: true,
            sigma_m: 0.0012,
            quadratic_per_m: 0.0019,
            reference_depth_m: 0.4,
        }
    }
}

impl NoiseConfig {
    pub fn sigma(&self, z: f64) -> f64 {
        let dz = z - self.reference_depth_m;
        self.sigma_m + self.quadratic_per_m * dz * dz
    }
}

impl Validate for NoiseConfig {
    fn validate(&self, v: &mut Validator) {
        v.range("sigma_m", self.sigma_m, 0.0, 0.1, "m");
        v.range("quadratic_per_m", self.quadratic_per_m, 0.0, 0.1, "1/m");
        v.range("reference_depth_m", self.reference_depth_m, 0.0, 10.0, "m");
    }
}

/// Where along the in-smoke path an early return comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Scatter {
    Uniform,
    /// Density ∝ exp(−2σs): light scattered near the camera is the most likely to
    /// make it back.
    Exponential,
}

/// How the sensor behaves in smoke; how much smoke there is comes per frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SmokeModel {
    /// Share of lost returns that come back early, scattered from the smoke.
    pub early_return_fraction: f64,
    pub scatter: Scatter,
    /// Surviving returns come back this fraction of their range short when the
    /// smoke takes nearly everything (scaled by the lost share 1 − T).
    pub range_bias: f64,
}

impl Default for SmokeModel {
    fn default() -> Self {
        SmokeModel {
            early_return_fraction: 0.3,
            scatter: Scatter::Exponential,
            range_bias: 0.02,
        }
    }
}

impl Validate for SmokeModel {
    fn validate(&self, v: &mut Validator) {
        v.range("early_return_fraction", self.early_return_fraction, 0.0, 1.0, "");
        v.range("range_bias", self.range_bias, 0.0, 0.5, "");
    }
}

/// The `[camera]` section of the simulator's config.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    pub intrinsics: Intrinsics,
    /// Pose of the camera body (x forward, y left, z up) in the base frame; the
    /// optical frame (z forward, x right, y down) follows from it.
    pub mount: PoseConfig,
    pub rate_hz: f64,
    pub noise: NoiseConfig,
    /// No return where the angle between ray and surface normal is larger, deg.
    pub grazing_limit_deg: f64,
    /// No return where a neighbouring pixel is nearer by more than this share of the
    /// depth: the far side of an edge, where the projector's pattern is shadowed.
    pub edge_jump_fraction: f64,
    /// Depth range with returns, m.
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    pub smoke: SmokeModel,
    /// Threads that share a frame's rows.
    pub threads: u32,
}

impl Default for CameraConfig {
    /// In front of the robot base, 0.30 m up, looking at the wall pitched up 10°.
    fn default() -> Self {
        CameraConfig {
            intrinsics: Intrinsics::default(),
            mount: PoseConfig {
                xyz: [0.05, 0.0, 0.30],
                rpy: [0.0, -10f64.to_radians(), 0.0],
            },
            rate_hz: 30.0,
            noise: NoiseConfig::default(),
            grazing_limit_deg: 80.0,
            edge_jump_fraction: 0.05,
            min_depth_m: 0.3,
            max_depth_m: 4.0,
            smoke: SmokeModel::default(),
            threads: 2,
        }
    }
}

impl CameraConfig {
    /// base_from_camera of the optical frame.
    pub fn base_from_camera(&self) -> Isometry3<f64> {
        // Columns: the optical x (right), y (down), z (forward) in body axes.
        let body_from_optical = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::new(
            0.0, 0.0, 1.0, //
            -1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0,
        ));
        let mount = self.mount.isometry();
        Isometry3::from_parts(
            mount.translation,
            mount.rotation * UnitQuaternion::from_rotation_matrix(&body_from_optical),
        )
    }

    /// Time between frames, ns.
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rate_hz).round() as u64
    }
}

impl Validate for CameraConfig {
    fn validate(&self, v: &mut Validator) {
        v.nested("intrinsics", &self.intrinsics);
        v.range_each("mount.xyz", &self.mount.xyz, -5.0, 5.0, "m");
        let tau = std::f64::consts::TAU;
        v.range_each("mount.rpy", &self.mount.rpy, -tau, tau, "rad");
        v.range("rate_hz", self.rate_hz, 1.0, 120.0, "Hz");
        v.nested("noise", &self.noise);
        v.range("grazing_limit_deg", self.grazing_limit_deg, 1.0, 90.0, "deg");
        v.range("edge_jump_fraction", self.edge_jump_fraction, 0.001, 1.0, "");
        v.range("min_depth_m", self.min_depth_m, 0.05, 10.0, "m");
        v.range("max_depth_m", self.max_depth_m, 0.1, 20.0, "m");
        if self.min_depth_m >= self.max_depth_m {
            v.error("max_depth_m", format!("must exceed min_depth_m ({})", self.min_depth_m));
        }
        v.nested("smoke", &self.smoke);
        v.range("threads", f64::from(self.threads), 1.0, 16.0, "");
    }
}

/// An axis-aligned box in the base frame, m.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SmokeBox {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

/// Smoke in one frame.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Smoke {
    /// Extinction coefficient σ, 1/m; a return over a path R through the smoke
    /// survives with probability exp(−2σR).
    pub density_per_m: f64,
    /// Where the smoke is; everywhere when absent.
    #[serde(default)]
    pub region: Option<SmokeBox>,
}

impl Smoke {
    pub const NONE: Smoke = Smoke {
        density_per_m: 0.0,
        region: None,
    };

    pub fn everywhere(density_per_m: f64) -> Self {
        Smoke {
            density_per_m,
            region: None,
        }
    }

    /// The stretch [s0, s1] of the ray `origin + s dir` (unit dir) inside the smoke
    /// before `end`.
    fn segment(&self, origin: &Vector3<f64>, dir: &Vector3<f64>, end: f64) -> Option<(f64, f64)> {
        let (mut s0, mut s1) = (0.0_f64, end);
        if let Some(b) = &self.region {
            for i in 0..3 {
                let inv = 1.0 / dir[i];
                let t1 = (b.min[i] - origin[i]) * inv;
                let t2 = (b.max[i] - origin[i]) * inv;
                s0 = s0.max(t1.min(t2));
                s1 = s1.min(t1.max(t2));
            }
        }
        (s1 > s0).then_some((s0, s1))
    }
}

/// A per-frame seed from the run's seed and the frame number, so consecutive
/// frames have independent noise.
pub fn frame_seed(run_seed: u64, frame_index: u64) -> u64 {
    // SplitMix64's finaliser: neighbouring inputs give unrelated outputs.
    let mut z = run_seed ^ frame_index.wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Ideal surface depth of one pixel before the sensor's faults.
#[derive(Debug, Clone, Copy)]
struct Trace {
    /// Camera z of the first surface, infinite when the ray hits nothing.
    z: f32,
    /// The surface would return (not at a grazing angle).
    returns: bool,
}

/// A bounded shape and the image rectangle its bounding sphere projects into.
struct Candidate {
    shape: Prepared,
    u: (i32, i32),
    v: (i32, i32),
}

/// The image interval, in pixels, that a sphere's projection covers along one
/// image axis; `lateral` is the sphere centre's coordinate along that axis.
fn screen_interval(lateral: f64, z: f64, radius: f64, f: f64, c: f64, size: u32) -> (i32, i32) {
    let full = (0, size as i32 - 1);
    let d = lateral.hypot(z);
    if d <= radius {
        return full;
    }
    let centre = lateral.atan2(z);
    let half = (radius / d).asin();
    let half_pi = std::f64::consts::FRAC_PI_2;
    if centre - half <= -half_pi || centre + half >= half_pi {
        return full;
    }
    let lo = (f * (centre - half).tan() + c).floor() as i32 - 1;
    let hi = (f * (centre + half).tan() + c).ceil() as i32 + 1;
    (lo.max(0), hi.min(size as i32 - 1))
}

/// The frame's geometry in the camera frame, ready to trace.
struct Prepass {
    planes: Vec<Prepared>,
    bounded: Vec<Candidate>,
}

impl Prepass {
    fn new(scene: &Scene, camera_from_base: &Isometry3<f64>, k: &Intrinsics) -> Self {
        let mut planes = Vec::new();
        let mut bounded = Vec::new();
        for shape in &scene.shapes {
            let prepared = Prepared::new(shape, camera_from_base);
            match prepared.bounding_sphere() {
                None => planes.push(prepared),
                Some((c, r)) if c.z + r > 0.0 => {
                    let u = screen_interval(c.x, c.z, r, k.fx, k.cx, k.width);
                    let v = screen_interval(c.y, c.z, r, k.fy, k.cy, k.height);
                    if u.0 <= u.1 && v.0 <= v.1 {
                        bounded.push(Candidate {
                            shape: prepared,
                            u,
                            v,
                        });
                    }
                }
                Some(_) => {}
            }
        }
        Prepass { planes, bounded }
    }
}

fn ray(k: &Intrinsics, u: usize, v: usize) -> Vector3<f64> {
    Vector3::new(
        (u as f64 - k.cx) / k.fx,
        (v as f64 - k.cy) / k.fy,
        1.0,
    )
    .normalize()
}

fn trace_row(pre: &Prepass, k: &Intrinsics, cos_limit: f64, v: usize, out: &mut [Trace]) {
    let row: Vec<&Candidate> = pre
        .bounded
        .iter()
        .filter(|c| (c.v.0..=c.v.1).contains(&(v as i32)))
        .collect();
    for (u, px) in out.iter_mut().enumerate() {
        let rd = ray(k, u, v);
        let mut best: Option<scene::Hit> = None;
        let mut consider = |shape: &Prepared| {
            if let Some(hit) = shape.intersect(&rd)
                && best.is_none_or(|b| hit.t < b.t)
            {
                best = Some(hit);
            }
        };
        for plane in &pre.planes {
            consider(plane);
        }
        for c in &row {
            if (c.u.0..=c.u.1).contains(&(u as i32)) {
                consider(&c.shape);
            }
        }
        *px = match best {
            Some(hit) => Trace {
                z: (hit.t * rd.z) as f32,
                returns: hit.normal.dot(&rd).abs() >= cos_limit,
            },
            None => Trace {
                z: f32::INFINITY,
                returns: false,
            },
        };
    }
}

/// Uniform draws in [0, 1) and standard normals from one row's random stream.
struct Draws {
    rng: ChaCha8Rng,
    spare: Option<f64>,
}

impl Draws {
    fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Box–Muller, keeping the second value for the next call.
    fn normal(&mut self) -> f64 {
        if let Some(n) = self.spare.take() {
            return n;
        }
        let r = (-2.0 * (1.0 - self.uniform()).ln()).sqrt();
        let (s, c) = (std::f64::consts::TAU * self.uniform()).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
}

/// What the sensor reports for the rows `rows` given the whole ideal image.
struct Sensor<'a> {
    config: &'a CameraConfig,
    smoke: &'a Smoke,
    traces: &'a [Trace],
    camera_in_base: Vector3<f64>,
    base_from_camera: Rotation3<f64>,
    seed: u64,
}

impl Sensor<'_> {
    /// The far side of a depth edge: a neighbour is nearer by more than the jump.
    fn behind_edge(&self, u: usize, v: usize, z: f32) -> bool {
        let k = &self.config.intrinsics;
        let (w, h) = (k.width as usize, k.height as usize);
        let limit = z - z * self.config.edge_jump_fraction as f32;
        let nearer = |uu: usize, vv: usize| self.traces[vv * w + uu].z < limit;
        (u > 0 && nearer(u - 1, v))
            || (u + 1 < w && nearer(u + 1, v))
            || (v > 0 && nearer(u, v - 1))
            || (v + 1 < h && nearer(u, v + 1))
    }

    fn row(&self, v: usize, out: &mut [f32]) {
        let cfg = self.config;
        let k = &cfg.intrinsics;
        let w = k.width as usize;
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        rng.set_stream(v as u64);
        let mut draws = Draws { rng, spare: None };
        let sigma = self.smoke.density_per_m;
        for (u, px) in out.iter_mut().enumerate() {
            let trace = self.traces[v * w + u];
            let rd = ray(k, u, v);
            let surface =
                (trace.returns && !self.behind_edge(u, v, trace.z)).then_some(f64::from(trace.z));
            let mut z = surface;
            if sigma > 0.0 {
                let end_z = if trace.z.is_finite() {
                    f64::from(trace.z)
                } else {
                    cfg.max_depth_m
                };
                let end = end_z / rd.z;
                let dir = self.base_from_camera * rd;
                if let Some((s0, s1)) = self.smoke.segment(&self.camera_in_base, &dir, end) {
                    let transmission = (-2.0 * sigma * (s1 - s0)).exp();
                    if draws.uniform() < transmission {
                        let pull = 1.0 - cfg.smoke.range_bias * (1.0 - transmission);
                        z = surface.map(|z| z * pull);
                    } else if draws.uniform() < cfg.smoke.early_return_fraction {
                        let s = match cfg.smoke.scatter {
                            Scatter::Uniform => s0 + draws.uniform() * (s1 - s0),
                            Scatter::Exponential => {
                                let span = 1.0 - (-2.0 * sigma * (s1 - s0)).exp();
                                s0 - (1.0 - draws.uniform() * span).ln() / (2.0 * sigma)
                            }
                        };
                        z = Some(s * rd.z);
                    } else {
                        z = None;
                    }
                }
            }
            if cfg.noise.enabled {
                z = z.map(|z| z + cfg.noise.sigma(z) * draws.normal());
            }
            *px = match z {
                Some(z) if (cfg.min_depth_m..=cfg.max_depth_m).contains(&z) => z as f32,
                _ => f32::NAN,
            };
        }
    }
}

/// Runs `work(row, row_slice)` over the rows of a `width`-wide image on `threads`
/// threads, each taking a contiguous band.
fn for_each_row<T: Send>(
    data: &mut [T],
    width: usize,
    threads: usize,
    work: impl Fn(usize, &mut [T]) + Sync,
) {
    let rows = data.len() / width.max(1);
    let band = rows.div_ceil(threads.max(1)).max(1);
    std::thread::scope(|s| {
        for (i, chunk) in data.chunks_mut(band * width).enumerate() {
            let work = &work;
            let mut job = move || {
                for (j, row) in chunk.chunks_mut(width).enumerate() {
                    work(i * band + j, row);
                }
            };
            if i + 1 == rows.div_ceil(band) {
                job();
            } else {
                s.spawn(job);
            }
        }
    });
}

/// Renders one depth frame of `scene` seen from `config`'s mount.
pub fn render(
    config: &CameraConfig,
    scene: &Scene,
    smoke: &Smoke,
    stamp_ns: u64,
    seed: u64,
) -> DepthFrame {
    render_from(config, &config.base_from_camera(), scene, smoke, stamp_ns, seed)
}

/// Renders one depth frame from an explicit optical-frame pose (a camera that
/// moves, or a test that wants a simple view).
pub fn render_from(
    config: &CameraConfig,
    base_from_camera: &Isometry3<f64>,
    scene: &Scene,
    smoke: &Smoke,
    stamp_ns: u64,
    seed: u64,
) -> DepthFrame {
    let k = config.intrinsics;
    let width = k.width as usize;
    let threads = config.threads as usize;
    let pre = Prepass::new(scene, &base_from_camera.inverse(), &k);
    let cos_limit = config.grazing_limit_deg.to_radians().cos();

    let mut traces = vec![
        Trace {
            z: f32::INFINITY,
            returns: false
        };
        k.pixel_count()
    ];
    for_each_row(&mut traces, width, threads, |v, row| {
        trace_row(&pre, &k, cos_limit, v, row)
    });

    let sensor = Sensor {
        config,
        smoke,
        traces: &traces,
        camera_in_base: base_from_camera.translation.vector,
        base_from_camera: base_from_camera.rotation.to_rotation_matrix(),
        seed,
    };
    let mut depth_m = vec![f32::NAN; k.pixel_count()];
    for_each_row(&mut depth_m, width, threads, |v, row| sensor.row(v, row));

    DepthFrame {
        stamp_ns,
        intrinsics: k,
        base_from_camera: Pose::from_isometry(base_from_camera),
        depth_m,
    }
}

/// Image coordinates of the base-frame point `p`; `None` behind the camera.
pub fn pixel_of(
    config: &CameraConfig,
    base_from_camera: &Isometry3<f64>,
    p: &Point3<f64>,
) -> Option<[f64; 2]> {
    let q = base_from_camera.inverse() * p;
    config.intrinsics.project([q.x, q.y, q.z])
}

#[cfg(test)]
mod tests;
