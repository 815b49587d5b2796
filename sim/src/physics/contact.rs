//! Penalty contacts between convex shapes: parry3d finds the contact manifold, a
//! spring–damper pushes along the normal, and a tangential spring capped by
//! Coulomb's cone gives friction that truly sticks (a leaning stick stays put
//! instead of creeping, as a velocity-regularised law would let it).
//!
//! parry3d works in f32 glam types; this module is the one place that converts.

use nalgebra::{Isometry3, Point3, Vector3};
use parry3d::math::{Pose, Rot3, Vector as PVec};
use parry3d::query::{ContactManifold, DefaultQueryDispatcher, PersistentQueryDispatcher};
use parry3d::shape::Shape;

use crate::config::ContactConfig;

pub fn to_pose(iso: &Isometry3<f64>) -> Pose {
    let t = iso.translation.vector;
    let q = iso.rotation.coords;
    Pose::from_parts(
        PVec::new(t.x as f32, t.y as f32, t.z as f32),
        Rot3::from_xyzw(q.x as f32, q.y as f32, q.z as f32, q.w as f32),
    )
}

pub fn to_pvec(v: &Vector3<f64>) -> PVec {
    PVec::new(v.x as f32, v.y as f32, v.z as f32)
}

fn from_pvec(v: PVec) -> Vector3<f64> {
    Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z))
}

/// One contact's effect: `force` acts on the second body at `point` and
/// `torque` (rolling resistance) on it too (and their opposites on the first).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContactForce {
    pub point: Vector3<f64>,
    pub force: Vector3<f64>,
    pub torque: Vector3<f64>,
    pub normal: Vector3<f64>,
    /// m, positive when the shapes overlap.
    pub depth: f64,
}

/// A contact of one pair is the same contact as last substep's within this
/// distance, m: a manifold's feature ids change as a resting body rocks by
/// micrometres, and a spring reset at every change would let it creep.
const SAME_CONTACT_M: f64 = 0.01;

#[derive(Debug, Clone, Copy)]
struct Slot {
    key: u64,
    /// Where the contact was last substep, world.
    point: Vector3<f64>,
    /// Stretch of the tangential spring, world.
    stretch: Vector3<f64>,
    /// Wind-up of the rolling spring (rotation about tangent axes), world, rad.
    roll: Vector3<f64>,
    seen: bool,
}

/// Contact state that persists across substeps (the friction springs).
pub struct Contacts {
    cfg: ContactConfig,
    slots: Vec<Slot>,
    manifold: ContactManifold<(), ()>,
}

impl Contacts {
    pub fn new(cfg: ContactConfig) -> Self {
        Contacts {
            cfg,
            slots: Vec::new(),
            manifold: ContactManifold::new(),
        }
    }

    pub fn config(&self) -> &ContactConfig {
        &self.cfg
    }

    /// Call once per substep before the pairs.
    pub fn begin(&mut self) {
        for s in &mut self.slots {
            s.seen = false;
        }
    }

    /// Unloads every friction spring where its contact is now: what the springs
    /// took up while a resting body sank into its supports is not a load it bears.
    pub fn reset_springs(&mut self) {
        for s in &mut self.slots {
            s.stretch = Vector3::zeros();
            s.roll = Vector3::zeros();
        }
    }

    /// Call once per substep after the pairs: contacts not seen again are gone.
    pub fn end(&mut self) {
        self.slots.retain(|s| s.seen);
    }

    /// Collides shape 1 and shape 2 (world poses), pushing one force per contact
    /// point into `out`. `relative_velocity(p)` is the velocity of body 2 minus
    /// that of body 1 at the world point `p`, `relative_spin` the angular
    /// velocity of body 2 minus body 1's. `key` names the pair, stable over time.
    #[allow(clippy::too_many_arguments)]
    pub fn collide(
        &mut self,
        key: u64,
        pose1: &Pose,
        shape1: &dyn Shape,
        pose2: &Pose,
        shape2: &dyn Shape,
        friction: f64,
        dt: f64,
        relative_velocity: impl Fn(&Vector3<f64>) -> Vector3<f64>,
        relative_spin: &Vector3<f64>,
        out: &mut Vec<ContactForce>,
    ) {
        let pos12 = pose1.inv_mul(pose2);
        self.manifold.clear();
        self.manifold.points.clear();
        if DefaultQueryDispatcher
            .contact_manifold_convex_convex(
                &pos12,
                shape1,
                shape2,
                None,
                None,
                0.0,
                &mut self.manifold,
            )
            .is_err()
        {
            return;
        }
        let normal = from_pvec(pose1.rotation * self.manifold.local_n1);
        let Some(normal) = normal.try_normalize(1e-9) else {
            return;
        };
        for c in &self.manifold.points {
            if c.dist > 0.0 {
                continue;
            }
            let p1 = from_pvec(*pose1 * c.local_p1);
            let p2 = from_pvec(*pose2 * c.local_p2);
            let point = 0.5 * (p1 + p2);
            let depth = -f64::from(c.dist);
            let v = relative_velocity(&point);
            let vn = v.dot(&normal);
            let fn_ = (self.cfg.stiffness * depth - self.cfg.damping * vn).max(0.0);
            let nearest = self
                .slots
                .iter()
                .enumerate()
                .filter(|(_, s)| s.key == key && !s.seen)
                .map(|(i, s)| (i, (s.point - point).norm()))
                .filter(|(_, d)| *d < SAME_CONTACT_M)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            let slot = match nearest {
                Some((i, _)) => i,
                None => {
                    self.slots.push(Slot {
                        key,
                        point,
                        stretch: Vector3::zeros(),
                        roll: Vector3::zeros(),
                        seen: false,
                    });
                    self.slots.len() - 1
                }
            };
            let slot = &mut self.slots[slot];
            slot.seen = true;
            slot.point = point;
            let vt = v - normal * vn;
            // Keep the spring in the current tangent plane with its length.
            let old = slot.stretch;
            let projected = old - normal * old.dot(&normal);
            let mut stretch = match projected.try_normalize(1e-15) {
                Some(dir) => dir * old.norm(),
                None => Vector3::zeros(),
            };
            stretch += vt * dt;
            let mut ft =
                -self.cfg.tangential_stiffness * stretch - self.cfg.tangential_damping * vt;
            let cap = friction * fn_;
            let ft_norm = ft.norm();
            if ft_norm > cap {
                ft *= cap / ft_norm;
                // Sliding: the spring holds exactly what the cone allows.
                stretch = -ft / self.cfg.tangential_stiffness;
            }
            slot.stretch = stretch;
            let torque = roll_torque(slot, &self.cfg, &normal, relative_spin, fn_, dt);
            out.push(ContactForce {
                point,
                force: normal * fn_ + ft,
                torque,
                normal,
                depth,
            });
        }
    }
}

/// Rolling resistance as a spring on the rolling angle, capped like friction
/// at `rolling_lever` times the normal force: it holds a resting body still
/// instead of only slowing its roll. Spin about the normal is not resisted.
fn roll_torque(
    slot: &mut Slot,
    cfg: &ContactConfig,
    normal: &Vector3<f64>,
    spin: &Vector3<f64>,
    fn_: f64,
    dt: f64,
) -> Vector3<f64> {
    let lever = cfg.rolling_lever;
    if lever <= 0.0 {
        return Vector3::zeros();
    }
    let (k, c) = (
        cfg.tangential_stiffness * lever * lever,
        cfg.tangential_damping * lever * lever,
    );
    let rolling = spin - normal * spin.dot(normal);
    let old = slot.roll;
    let projected = old - normal * old.dot(normal);
    let mut roll = match projected.try_normalize(1e-15) {
        Some(dir) => dir * old.norm(),
        None => Vector3::zeros(),
    };
    roll += rolling * dt;
    let mut torque = -k * roll - c * rolling;
    let cap = lever * fn_;
    let size = torque.norm();
    if size > cap {
        torque *= cap / size;
        roll = -torque / k;
    }
    slot.roll = roll;
    torque
}

/// A cheap bounding sphere for skipping pairs that cannot touch.
#[derive(Debug, Clone, Copy)]
pub struct Bounds {
    pub centre: Point3<f64>,
    pub radius: f64,
}

impl Bounds {
    pub fn of_segment(a: &Point3<f64>, b: &Point3<f64>, radius: f64) -> Self {
        Bounds {
            centre: nalgebra::center(a, b),
            radius: 0.5 * (b - a).norm() + radius,
        }
    }

    pub fn overlaps(&self, other: &Bounds) -> bool {
        (self.centre - other.centre).norm() <= self.radius + other.radius
    }

    /// Might it touch the half-space {x : n·x ≤ offset}?
    pub fn reaches_plane(&self, normal: &Vector3<f64>, offset: f64) -> bool {
        normal.dot(&self.centre.coords) - offset <= self.radius
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::shape::{Capsule, HalfSpace};

    #[test]
    fn a_capsule_lying_on_the_floor_gets_two_contacts_pushing_up() {
        let cfg = crate::testing::sim_config().contact;
        let k = cfg.stiffness;
        let mut contacts = Contacts::new(cfg);
        let floor = HalfSpace::new(PVec::Z);
        let capsule = Capsule::new(PVec::new(-0.4, 0.0, 0.0), PVec::new(0.4, 0.0, 0.0), 0.02);
        let pose = Isometry3::translation(0.5, 0.0, 0.019);
        let mut out = Vec::new();
        contacts.begin();
        contacts.collide(
            1,
            &Pose::identity(),
            &floor,
            &to_pose(&pose),
            &capsule,
            0.5,
            1e-4,
            |_| Vector3::zeros(),
            &Vector3::zeros(),
            &mut out,
        );
        contacts.end();
        assert_eq!(out.len(), 2);
        for c in &out {
            assert!((c.normal - Vector3::z()).norm() < 1e-6);
            assert!((c.force.z - k * 0.001).abs() < 0.01 * k * 0.001, "{:?}", c);
        }
    }
}
