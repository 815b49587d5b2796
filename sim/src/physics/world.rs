//! The physical world: the arm with its hand, the floor, the wall and the sticks,
//! coupled through penalty contacts. One call of [`World::substep`] advances
//! everything by one internal step.

use common::model::{DOF, Inertia, JointVector};
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use parry3d::math::{Pose, Vector as PVec};
use parry3d::shape::{Capsule, Cylinder, HalfSpace, Shape};

use crate::config::ContactConfig;
use crate::physics::arm::{Actuation, Arm};
use crate::physics::contact::{Bounds, ContactForce, Contacts, to_pose, to_pvec};
use crate::physics::hand::{Grasp, HandEvent, SoftHand};
use crate::physics::stick::Stick;
use crate::scene::scenario::StickShape;

/// What can be pushed by a contact.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Body {
    Static,
    Stick(usize),
    /// Arm link 1..=7; the hand and a grasped stick belong to link 7.
    Link(usize),
}

impl Body {
    fn id(self) -> u64 {
        match self {
            Body::Static => 0,
            Body::Link(l) => 1 + l as u64,
            Body::Stick(i) => 100 + i as u64,
        }
    }
}

/// One side of a contact pair: the body the force acts on and its shape where it is.
#[derive(Clone, Copy)]
struct Side<'a> {
    body: Body,
    pose: &'a Pose,
    shape: &'a dyn Shape,
}

/// The arm's links and the hand as capsules, with their bounds.
struct ArmShapes {
    shapes: [Capsule; DOF + 1],
    bounds: [Bounds; DOF + 1],
}

impl ArmShapes {
    fn new(capsules: &[(Point3<f64>, Point3<f64>, f64); DOF + 1]) -> Self {
        ArmShapes {
            shapes: std::array::from_fn(|i| {
                let (a, b, r) = capsules[i];
                Capsule::new(to_pvec(&a.coords), to_pvec(&b.coords), r as f32)
            }),
            bounds: std::array::from_fn(|i| {
                let (a, b, r) = capsules[i];
                Bounds::of_segment(&a, &b, r)
            }),
        }
    }

    /// Capsule `i`; the last one is the hand, on link 7.
    fn side(&self, i: usize) -> Side<'_> {
        Side {
            body: Body::Link((i + 1).min(DOF)),
            pose: &IDENTITY,
            shape: &self.shapes[i],
        }
    }
}

/// The sticks' poses, bounds and collision shapes for one substep.
#[derive(Default)]
struct StickShapes {
    poses: Vec<Isometry3<f64>>,
    bounds: Vec<Bounds>,
    geometry: Vec<(StickGeometry, Isometry3<f64>)>,
}

impl StickShapes {
    /// Where stick `i`'s collision shape is.
    fn pose(&self, i: usize) -> Pose {
        to_pose(&(self.poses[i] * self.geometry[i].1))
    }
}

/// The floor z = 0 and the wall x = wall_x.
struct Site {
    floor: HalfSpace,
    wall: HalfSpace,
    wall_pose: Pose,
}

impl Site {
    fn new(wall_x: f64) -> Self {
        Site {
            floor: HalfSpace::new(PVec::Z),
            wall: HalfSpace::new(-PVec::X),
            wall_pose: to_pose(&Isometry3::translation(wall_x, 0.0, 0.0)),
        }
    }

    fn floor(&self) -> Side<'_> {
        Side {
            body: Body::Static,
            pose: &IDENTITY,
            shape: &self.floor,
        }
    }

    fn wall(&self) -> Side<'_> {
        Side {
            body: Body::Static,
            pose: &self.wall_pose,
            shape: &self.wall,
        }
    }
}

const IDENTITY: Pose = Pose::IDENTITY;

/// Things that happened in a substep, for the run log.
#[derive(Debug, Clone, PartialEq)]
pub enum WorldEvent {
    Grasped {
        stick: usize,
    },
    /// The hand closed with nothing within reach.
    ClosedEmpty,
    Released {
        stick: usize,
    },
}

/// One substep's outcome at the joints.
#[derive(Debug, Clone, Copy)]
pub struct SubstepResult {
    /// True external torque: contacts and the push.
    pub external_torque: JointVector,
    pub measured_torque: JointVector,
}

enum StickGeometry {
    Capsule(Capsule),
    Cylinder(Cylinder),
}

impl StickGeometry {
    fn new(stick: &Stick) -> (Self, Isometry3<f64>) {
        match stick.shape {
            StickShape::Capsule => (
                StickGeometry::Capsule(Capsule::new_z(
                    (stick.length / 2.0 - stick.radius) as f32,
                    stick.radius as f32,
                )),
                Isometry3::identity(),
            ),
            // parry's cylinders stand along y; turn y onto the stick's z.
            StickShape::Cylinder => (
                StickGeometry::Cylinder(Cylinder::new(
                    (stick.length / 2.0) as f32,
                    stick.radius as f32,
                )),
                Isometry3::rotation(Vector3::x() * std::f64::consts::FRAC_PI_2),
            ),
        }
    }

    fn shape(&self) -> &dyn Shape {
        match self {
            StickGeometry::Capsule(c) => c,
            StickGeometry::Cylinder(c) => c,
        }
    }
}

pub struct World {
    pub arm: Arm,
    pub sticks: Vec<Stick>,
    pub hand: SoftHand,
    /// Kept between substeps so the contact pass allocates nothing.
    shapes: StickShapes,
    contacts: Contacts,
    wall_x: f64,
    gravity: Vector3<f64>,
    flange_from_tcp: Isometry3<f64>,
    scratch: Vec<ContactForce>,
    link_force: [Vector3<f64>; DOF + 1],
    link_moment: [Vector3<f64>; DOF + 1],
    stick_force: Vec<Vector3<f64>>,
    stick_torque: Vec<Vector3<f64>>,
    pub events: Vec<WorldEvent>,
    /// Deepest overlap seen by any contact since the start, m.
    pub max_depth: f64,
}

impl World {
    pub fn new(
        arm: Arm,
        sticks: Vec<Stick>,
        hand: SoftHand,
        contact: ContactConfig,
        wall_x: f64,
    ) -> Self {
        let gravity = arm.model().gravity();
        let flange_from_tcp = *arm.model().flange_from_tcp();
        let geometry = sticks.iter().map(StickGeometry::new).collect();
        let n = sticks.len();
        World {
            arm,
            sticks,
            hand,
            shapes: StickShapes {
                poses: Vec::with_capacity(n),
                bounds: Vec::with_capacity(n),
                geometry,
            },
            contacts: Contacts::new(contact),
            wall_x,
            gravity,
            flange_from_tcp,
            scratch: Vec::new(),
            link_force: [Vector3::zeros(); DOF + 1],
            link_moment: [Vector3::zeros(); DOF + 1],
            stick_force: vec![Vector3::zeros(); n],
            stick_torque: vec![Vector3::zeros(); n],
            events: Vec::new(),
            max_depth: 0.0,
        }
    }

    pub fn wall_x(&self) -> f64 {
        self.wall_x
    }

    pub fn tcp_pose(&self) -> Isometry3<f64> {
        self.arm.kinematics().flange * self.flange_from_tcp
    }

    /// World pose of stick `i`, held or free.
    pub fn stick_pose(&self, i: usize) -> Isometry3<f64> {
        match self.hand.grasp {
            Some(g) if g.stick == i => self.arm.kinematics().flange * g.flange_from_stick,
            _ => self.sticks[i].pose,
        }
    }

    pub fn grasped(&self) -> Option<usize> {
        self.hand.grasp.map(|g| g.stick)
    }

    /// The arm's collision capsules: (from, to, radius) per link 1..=7, then the hand's.
    pub fn arm_capsules(&self) -> [(Point3<f64>, Point3<f64>, f64); DOF + 1] {
        let k = self.arm.kinematics();
        let cfg = self.contacts.config();
        std::array::from_fn(|i| {
            if i < DOF {
                let a = Point3::from(k.poses[i + 1].translation.vector);
                let b = if i + 1 < DOF {
                    Point3::from(k.poses[i + 2].translation.vector)
                } else {
                    Point3::from(k.flange.translation.vector)
                };
                (a, b, cfg.link_radius[i])
            } else {
                let h = cfg.hand_capsule;
                (
                    k.flange * Point3::from(h.a),
                    k.flange * Point3::from(h.b),
                    h.radius,
                )
            }
        })
    }

    /// Changes a stick's mass (and, if held, the payload the arm carries).
    pub fn set_stick_mass(&mut self, i: usize, mass: f64) {
        self.sticks[i].mass = mass;
        if self.grasped() == Some(i) {
            self.update_payload();
        }
    }

    fn update_payload(&mut self) {
        let payload = self.hand.grasp.map(|g| {
            let s = &self.sticks[g.stick];
            Inertia {
                mass: s.mass,
                com: Vector3::zeros(),
                inertia_at_com: s.inertia_body(),
            }
            .transformed(&g.flange_from_stick)
        });
        self.arm.set_payload(payload);
    }

    /// Advances the world by `dt` with the controller's `actuation` and a wrench
    /// (force, torque; base-aligned) applied at the TCP.
    pub fn substep(&mut self, dt: f64, actuation: &Actuation, push: &[f64; 6]) -> SubstepResult {
        self.link_force = [Vector3::zeros(); DOF + 1];
        self.link_moment = [Vector3::zeros(); DOF + 1];
        self.stick_force
            .iter_mut()
            .for_each(|f| *f = Vector3::zeros());
        self.stick_torque
            .iter_mut()
            .for_each(|t| *t = Vector3::zeros());

        self.collide_all(dt);

        let tcp = self.tcp_pose().translation.vector;
        let f = Vector3::new(push[0], push[1], push[2]);
        let m = Vector3::new(push[3], push[4], push[5]);
        self.link_force[DOF] += f;
        self.link_moment[DOF] += tcp.cross(&f) + m;

        let external_torque = self
            .arm
            .kinematics()
            .joint_torque(&self.link_force, &self.link_moment);
        let step = self.arm.step(dt, actuation, &external_torque);

        let held = self.grasped();
        for (i, s) in self.sticks.iter_mut().enumerate() {
            if held != Some(i) {
                s.integrate(
                    dt,
                    &self.gravity,
                    &self.stick_force[i],
                    &self.stick_torque[i],
                );
            }
        }

        match self.hand.update(dt) {
            Some(HandEvent::Closing) => self.try_grasp(),
            Some(HandEvent::Released) => self.release(),
            None => {}
        }
        SubstepResult {
            external_torque,
            measured_torque: step.measured_torque,
        }
    }

    /// Every contact of this substep, in a fixed order (the friction springs
    /// are keyed by pair, and the sums must not depend on the order they are
    /// found in): the arm against the site, then each stick against the site,
    /// the arm and the sticks after it.
    fn collide_all(&mut self, dt: f64) {
        let arm = ArmShapes::new(&self.arm_capsules());
        let site = Site::new(self.wall_x);
        let cfg = self.contacts.config().clone();
        self.contacts.begin();
        self.collide_arm_with_site(&arm, &site, &cfg, dt);
        // The shapes are taken out for the loop so the pairs can update the
        // world's accumulators.
        let mut sticks = std::mem::take(&mut self.shapes);
        sticks.poses.clear();
        sticks.bounds.clear();
        for (i, stick) in self.sticks.iter().enumerate() {
            let pose = self.stick_pose(i);
            sticks.bounds.push(Bounds {
                centre: Point3::from(pose.translation.vector),
                radius: stick.length / 2.0,
            });
            sticks.poses.push(pose);
        }
        for i in 0..self.sticks.len() {
            self.collide_stick(i, &sticks, &arm, &site, &cfg, dt);
        }
        self.contacts.end();
        self.shapes = sticks;
    }

    fn collide_arm_with_site(
        &mut self,
        arm: &ArmShapes,
        site: &Site,
        cfg: &ContactConfig,
        dt: f64,
    ) {
        for i in 0..=DOF {
            let b = &arm.bounds[i];
            let link = arm.side(i);
            if b.reaches_plane(&Vector3::z(), 0.0) {
                let friction = cfg.floor_friction.min(cfg.arm_friction);
                self.pair(site.floor(), link, i as u64, friction, dt);
            }
            if b.reaches_plane(&-Vector3::x(), -self.wall_x) {
                let friction = cfg.wall_friction.min(cfg.arm_friction);
                self.pair(site.wall(), link, 10 + i as u64, friction, dt);
            }
        }
    }

    /// Stick `i` against the floor, the wall, the arm (unless the hand holds it)
    /// and the sticks after it.
    fn collide_stick(
        &mut self,
        i: usize,
        sticks: &StickShapes,
        arm: &ArmShapes,
        site: &Site,
        cfg: &ContactConfig,
        dt: f64,
    ) {
        let held = self.grasped();
        let body_of = |k: usize| {
            if held == Some(k) {
                Body::Link(DOF)
            } else {
                Body::Stick(k)
            }
        };
        let pose = sticks.pose(i);
        let stick = Side {
            body: body_of(i),
            pose: &pose,
            shape: sticks.geometry[i].0.shape(),
        };
        let bounds = sticks.bounds[i];
        let mu = self.sticks[i].friction;
        if bounds.reaches_plane(&Vector3::z(), 0.0) {
            self.pair(site.floor(), stick, 0, (mu * cfg.floor_friction).sqrt(), dt);
        }
        if bounds.reaches_plane(&-Vector3::x(), -self.wall_x) {
            self.pair(site.wall(), stick, 1, (mu * cfg.wall_friction).sqrt(), dt);
        }
        if held != Some(i) {
            for c in 0..=DOF {
                if arm.bounds[c].overlaps(&bounds) {
                    let friction = if c == DOF {
                        cfg.hand_friction
                    } else {
                        cfg.arm_friction
                    };
                    self.pair(
                        arm.side(c),
                        stick,
                        20 + c as u64,
                        (mu * friction).sqrt(),
                        dt,
                    );
                }
            }
        }
        for j in i + 1..self.sticks.len() {
            if !sticks.bounds[j].overlaps(&bounds) {
                continue;
            }
            let pose_j = sticks.pose(j);
            let other = Side {
                body: body_of(j),
                pose: &pose_j,
                shape: sticks.geometry[j].0.shape(),
            };
            let friction = (mu * self.sticks[j].friction).sqrt();
            self.pair(stick, other, 40, friction, dt);
        }
    }

    fn pair(&mut self, a: Side<'_>, b: Side<'_>, salt: u64, friction: f64, dt: f64) {
        let (a, pose_a, shape_a) = (a.body, a.pose, a.shape);
        let (b, pose_b, shape_b) = (b.body, b.pose, b.shape);
        let key = (a.id() << 40) | (b.id() << 16) | salt;
        let sticks = &self.sticks;
        let k = self.arm.kinematics();
        let velocity = |body: Body, p: &Vector3<f64>| match body {
            Body::Static => Vector3::zeros(),
            Body::Stick(i) => sticks[i].point_velocity(p),
            Body::Link(l) => k.point_velocity(l, p),
        };
        let spin = |body: Body| match body {
            Body::Static => Vector3::zeros(),
            Body::Stick(i) => sticks[i].angular_velocity,
            Body::Link(l) => k.omega[l],
        };
        let relative_spin = spin(b) - spin(a);
        self.scratch.clear();
        self.contacts.collide(
            key,
            pose_a,
            shape_a,
            pose_b,
            shape_b,
            friction,
            dt,
            |p| velocity(b, p) - velocity(a, p),
            &relative_spin,
            &mut self.scratch,
        );
        for i in 0..self.scratch.len() {
            let c = self.scratch[i];
            self.max_depth = self.max_depth.max(c.depth);
            self.apply(b, &c.point, &c.force);
            self.apply(a, &c.point, &-c.force);
            self.apply_torque(b, &c.torque);
            self.apply_torque(a, &-c.torque);
        }
    }

    fn apply_torque(&mut self, body: Body, torque: &Vector3<f64>) {
        match body {
            Body::Static => {}
            Body::Stick(i) => self.stick_torque[i] += torque,
            Body::Link(l) => self.link_moment[l] += torque,
        }
    }

    fn apply(&mut self, body: Body, point: &Vector3<f64>, force: &Vector3<f64>) {
        match body {
            Body::Static => {}
            Body::Stick(i) => {
                self.stick_force[i] += force;
                self.stick_torque[i] +=
                    (point - self.sticks[i].pose.translation.vector).cross(force);
            }
            Body::Link(l) => {
                self.link_force[l] += force;
                self.link_moment[l] += point.cross(force);
            }
        }
    }

    /// The closest free stick whose axis passes within reach of the grasp point.
    fn try_grasp(&mut self) {
        let cfg = self.hand.config();
        let grasp_point = self.tcp_pose() * Point3::from(cfg.grasp_point);
        let reach = cfg.grasp_reach;
        let best = (0..self.sticks.len())
            .map(|i| {
                let (a, b) = self.sticks[i].axis_points();
                (i, segment_distance(&grasp_point, &a, &b))
            })
            .filter(|&(_, d)| d <= reach)
            .min_by(|x, y| x.1.total_cmp(&y.1));
        match best {
            Some((stick, _)) => {
                let flange = self.arm.kinematics().flange;
                self.hand.grasp = Some(Grasp {
                    stick,
                    flange_from_stick: flange.inverse() * self.sticks[stick].pose,
                });
                self.update_payload();
                self.events.push(WorldEvent::Grasped { stick });
            }
            None => self.events.push(WorldEvent::ClosedEmpty),
        }
    }

    /// Lets go: the stick leaves with the velocity the hand gave it.
    fn release(&mut self) {
        let Some(g) = self.hand.grasp.take() else {
            return;
        };
        let k = self.arm.kinematics();
        let pose = k.flange * g.flange_from_stick;
        let s = &mut self.sticks[g.stick];
        s.pose = Isometry3::from_parts(
            Translation3::from(pose.translation.vector),
            UnitQuaternion::from(pose.rotation),
        );
        s.velocity = k.point_velocity(DOF, &pose.translation.vector);
        s.angular_velocity = k.omega[DOF];
        self.update_payload();
        self.events.push(WorldEvent::Released { stick: g.stick });
    }

    /// Unloads the contacts' friction springs (see [`Contacts::reset_springs`]).
    pub fn reset_friction(&mut self) {
        self.contacts.reset_springs();
    }
}

fn segment_distance(p: &Point3<f64>, a: &Point3<f64>, b: &Point3<f64>) -> f64 {
    let ab = b - a;
    let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
    (p - (a + ab * t)).norm()
}
