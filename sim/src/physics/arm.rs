//! The arm's forward dynamics, M q̈ = τ − C q̇ − g + τ_ext, with joint friction and
//! end stops, integrated by semi-implicit Euler.
//!
//! Friction, end-stop damping and the controller's joint damping are treated
//! implicitly (their velocity derivative is added to the mass matrix times dt):
//! the wrist joints carry a few grams·m² of inertia, and explicit damping of the
//! size a real joint has would make them blow up at any practical step.

use common::model::{DOF, Frame, Inertia, JointMatrix, JointVector, RobotModel, Terms};
use nalgebra::{Isometry3, Vector3};

use crate::config::PhysicsConfig;

/// Where each joint is and how it turns, for mapping forces on links to joint torques.
#[derive(Debug, Clone)]
pub struct LinkKinematics {
    /// base_from_link_i, i = 0..=7.
    pub poses: [Isometry3<f64>; DOF + 1],
    pub flange: Isometry3<f64>,
    /// Axis of joint i (0-based), world.
    pub axes: [Vector3<f64>; DOF],
    /// Origin of joint i (0-based) = origin of link i + 1, world.
    pub origins: [Vector3<f64>; DOF],
    /// Angular velocity of link l, world.
    pub omega: [Vector3<f64>; DOF + 1],
    /// Velocity of the point of link l that is at the world origin (v = v0 + ω × p).
    pub v0: [Vector3<f64>; DOF + 1],
}

impl LinkKinematics {
    fn from_terms(terms: &Terms, qd: &JointVector) -> Self {
        let axes: [Vector3<f64>; DOF] =
            std::array::from_fn(|i| terms.jacobian.fixed_view::<3, 1>(3, i).into_owned());
        let origins: [Vector3<f64>; DOF] =
            std::array::from_fn(|i| terms.link_poses[i + 1].translation.vector);
        let mut omega = [Vector3::zeros(); DOF + 1];
        let mut v0 = [Vector3::zeros(); DOF + 1];
        for l in 1..=DOF {
            let i = l - 1;
            omega[l] = omega[l - 1] + axes[i] * qd[i];
            v0[l] = v0[l - 1] - axes[i].cross(&origins[i]) * qd[i];
        }
        LinkKinematics {
            poses: terms.link_poses,
            flange: terms.flange,
            axes,
            origins,
            omega,
            v0,
        }
    }

    /// Velocity of the point `p` (world) moving with link `l`.
    pub fn point_velocity(&self, l: usize, p: &Vector3<f64>) -> Vector3<f64> {
        self.v0[l] + self.omega[l].cross(p)
    }

    /// Joint torques of wrenches on the links: `force[l]` and `moment[l]` (about the
    /// world origin) act on link l.
    pub fn joint_torque(
        &self,
        force: &[Vector3<f64>; DOF + 1],
        moment: &[Vector3<f64>; DOF + 1],
    ) -> JointVector {
        let mut tau = JointVector::zeros();
        let mut f = Vector3::zeros();
        let mut m = Vector3::zeros();
        for l in (1..=DOF).rev() {
            f += force[l];
            m += moment[l];
            let i = l - 1;
            tau[i] = self.axes[i].dot(&(m - self.origins[i].cross(&f)));
        }
        tau
    }
}

/// What the controller adds to the joints in one substep.
#[derive(Debug, Clone, Copy)]
pub struct Actuation {
    /// Motor torque after the controller's own clamp, N m.
    pub torque: JointVector,
    /// ∂τ/∂q̇ of the controller (≥ 0 per joint), taken implicitly.
    pub damping: JointVector,
}

/// One substep's outcome.
#[derive(Debug, Clone, Copy)]
pub struct StepResult {
    /// What the joint torque sensors read: motor torque minus friction, N m.
    pub measured_torque: JointVector,
}

#[derive(Debug, Clone)]
pub struct Arm {
    /// Arm + tool + payload: the physics.
    model: RobotModel,
    /// Arm + tool, to rebuild `model` when the payload changes.
    bare: RobotModel,
    payload: Option<Inertia>,
    cfg: PhysicsConfig,
    terms: Terms,
    kinematics: LinkKinematics,
    pub q: JointVector,
    /// Velocity at the step, q̇ at the same time as `q`.
    pub qd: JointVector,
    /// Velocity over the last substep, the one that moved `q` (leapfrog).
    qd_half: JointVector,
    /// Acceleration of the last substep.
    pub qdd: JointVector,
}

impl Arm {
    pub fn new(model: RobotModel, cfg: PhysicsConfig, q: JointVector) -> Self {
        let mut terms = Terms::default();
        let qd = JointVector::zeros();
        model.compute_all(&q, &qd, Frame::Flange, &mut terms);
        let kinematics = LinkKinematics::from_terms(&terms, &qd);
        Arm {
            bare: model.clone(),
            model,
            payload: None,
            cfg,
            terms,
            kinematics,
            q,
            qd,
            qd_half: qd,
            qdd: JointVector::zeros(),
        }
    }

    /// The physics model, payload included.
    pub fn model(&self) -> &RobotModel {
        &self.model
    }

    /// Sets (or clears) a body rigidly held by the hand, flange frame.
    pub fn set_payload(&mut self, payload: Option<Inertia>) {
        self.model = self.bare.clone();
        if let Some(p) = &payload {
            self.model.attach(p);
        }
        self.payload = payload;
        self.refresh();
    }

    pub fn payload(&self) -> Option<&Inertia> {
        self.payload.as_ref()
    }

    /// Dynamics terms at the current state; call after changing q or q̇ by hand.
    pub fn refresh(&mut self) {
        self.model
            .compute_all(&self.q, &self.qd, Frame::Flange, &mut self.terms);
        self.kinematics = LinkKinematics::from_terms(&self.terms, &self.qd);
    }

    pub fn terms(&self) -> &Terms {
        &self.terms
    }

    pub fn kinematics(&self) -> &LinkKinematics {
        &self.kinematics
    }

    /// Advances by `dt` under `actuation` and the external joint torque `tau_ext`;
    /// the terms must be those of the current state (they are after every step).
    pub fn step(&mut self, dt: f64, actuation: &Actuation, tau_ext: &JointVector) -> StepResult {
        let cfg = &self.cfg;
        let limits = self.model.limits();
        let mut friction = JointVector::zeros();
        let mut implicit = actuation.damping;
        let mut stops = JointVector::zeros();
        for i in 0..DOF {
            let v = self.qd[i];
            let c = cfg.coulomb_friction[i];
            let th = (v / cfg.coulomb_velocity).tanh();
            friction[i] = -cfg.viscous_friction[i] * v - c * th;
            implicit[i] += cfg.viscous_friction[i] + c / cfg.coulomb_velocity * (1.0 - th * th);
            let over = if self.q[i] > limits.upper[i] {
                self.q[i] - limits.upper[i]
            } else if self.q[i] < limits.lower[i] {
                self.q[i] - limits.lower[i]
            } else {
                0.0
            };
            if over != 0.0 {
                stops[i] = -cfg.stop_stiffness * over - cfg.stop_damping * v;
                implicit[i] += cfg.stop_damping;
            }
        }
        let mut a: JointMatrix = self.terms.mass_matrix;
        for i in 0..DOF {
            a[(i, i)] += cfg.armature[i] + dt * implicit[i];
        }
        let rhs = actuation.torque + friction + stops + tau_ext
            - self.terms.coriolis
            - self.terms.gravity;
        // M is symmetric positive definite and the added diagonal is non-negative.
        self.qdd = match a.cholesky() {
            Some(chol) => chol.solve(&rhs),
            None => JointVector::zeros(),
        };
        let qd_half = self.qd_half + self.qdd * dt;
        // Friction as the sensors see it: at the velocity the implicit step settled on.
        let measured_torque = actuation.torque + friction
            - (implicit - actuation.damping).component_mul(&(qd_half - self.qd_half));
        self.qd_half = qd_half;
        self.q += qd_half * dt;
        // Coriolis, contacts and energy at the velocity of the step, not of the half
        // step: that keeps the scheme second order (0.01 % energy band at 5 kHz
        // instead of 1.8 %) at no extra cost.
        self.qd = qd_half + self.qdd * (0.5 * dt);
        self.refresh();
        StepResult { measured_torque }
    }

    /// ½ q̇ᵀ (M + armature) q̇, J.
    pub fn kinetic_energy(&self) -> f64 {
        let mut kinetic = 0.5 * self.qd.dot(&(self.terms.mass_matrix * self.qd));
        for i in 0..DOF {
            kinetic += 0.5 * self.cfg.armature[i] * self.qd[i] * self.qd[i];
        }
        kinetic
    }

    /// Gravitational potential of every body, zero at the base height, J.
    pub fn potential_energy(&self) -> f64 {
        let g = self.model.gravity();
        (1..=DOF)
            .map(|l| {
                let body = self.model.body_inertia(l);
                let com = self.terms.link_poses[l].transform_point(&body.com.into());
                -body.mass * g.dot(&com.coords)
            })
            .sum()
    }

    /// Energy stored in the end-stop springs, J.
    pub fn stop_energy(&self) -> f64 {
        let limits = self.model.limits();
        (0..DOF)
            .map(|i| {
                let over =
                    (self.q[i] - limits.upper[i]).max(0.0) + (limits.lower[i] - self.q[i]).max(0.0);
                0.5 * self.cfg.stop_stiffness * over * over
            })
            .sum()
    }

    pub fn energy(&self) -> f64 {
        self.kinetic_energy() + self.potential_energy() + self.stop_energy()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing;

    fn frictionless() -> PhysicsConfig {
        PhysicsConfig {
            viscous_friction: [0.0; 7],
            coulomb_friction: [0.0; 7],
            stop_damping: 0.0,
            ..testing::sim_config().physics
        }
    }

    #[test]
    fn link_torques_match_the_point_jacobian() {
        let model = testing::model();
        let q = JointVector::from_column_slice(&[0.3, 0.5, -0.2, -1.2, 0.4, 0.8, -0.5]);
        let arm = Arm::new(model.clone(), frictionless(), q);
        let k = arm.kinematics();
        let p = k.poses[5].transform_point(&nalgebra::Point3::new(0.02, -0.03, 0.05));
        let f = Vector3::new(3.0, -2.0, 5.0);
        let mut force = [Vector3::zeros(); DOF + 1];
        let mut moment = [Vector3::zeros(); DOF + 1];
        force[5] = f;
        moment[5] = p.coords.cross(&f);
        let tau = k.joint_torque(&force, &moment);
        let p_link = k.poses[5].inverse_transform_point(&p);
        let expected = model.point_jacobian(&q, 5, &p_link).transpose() * f;
        assert!((tau - expected).norm() < 1e-9, "{tau} vs {expected}");
    }

    #[test]
    fn energy_is_conserved_without_friction_over_ten_seconds() {
        // Ceiling-mounted (gravity +z in the base frame), so the arm hangs and swings
        // instead of collapsing onto its end stops and the floor.
        let mut robot = testing::robot_config();
        robot.gravity = [0.0, 0.0, 9.81];
        let model = RobotModel::from_config(&robot).unwrap();
        let q = JointVector::from_column_slice(&[0.2, 0.6, 0.1, -0.5, 0.2, 0.6, 0.0]);
        // End stops off: an impact between two steps is a separate, stiff problem.
        let cfg = PhysicsConfig {
            stop_stiffness: 0.0,
            ..frictionless()
        };
        let mut arm = Arm::new(model, cfg, q);
        let none = Actuation {
            torque: JointVector::zeros(),
            damping: JointVector::zeros(),
        };
        let dt = 1.0 / testing::sim_config().physics.substep_hz;
        let (mut min_e, mut max_e, mut max_kinetic) = (f64::MAX, f64::MIN, 0.0f64);
        for _ in 0..(10.0 / dt).round() as usize {
            arm.step(dt, &none, &JointVector::zeros());
            let e = arm.energy();
            min_e = min_e.min(e);
            max_e = max_e.max(e);
            max_kinetic = max_kinetic.max(arm.kinetic_energy());
        }
        // Relative to the energy the swing exchanges: the total has an arbitrary zero.
        let error = (max_e - min_e) / max_kinetic;
        eprintln!(
            "energy band {min_e:.4}..{max_e:.4} J, peak kinetic {max_kinetic:.2} J, error {:.4} %",
            error * 100.0
        );
        assert!(max_kinetic > 10.0, "the arm swings");
        assert!(
            error < 0.005,
            "energy error {:.3} % over 10 s",
            error * 100.0
        );
    }

    #[test]
    fn without_compensation_it_falls_as_gravity_says() {
        let q = JointVector::from_column_slice(&[0.0, 0.6, 0.0, -0.8, 0.0, 0.5, 0.0]);
        let mut arm = Arm::new(testing::model(), frictionless(), q);
        // The rotors' armature adds to the diagonal the motors see.
        let mut inertia = arm.terms().mass_matrix.clone();
        for i in 0..7 {
            inertia[(i, i)] += frictionless().armature[i];
        }
        let qdd0 = inertia.cholesky().unwrap().solve(&(-arm.terms().gravity));
        let none = Actuation {
            torque: JointVector::zeros(),
            damping: JointVector::zeros(),
        };
        let z0 = arm.terms().flange.translation.z;
        let dt = 1.0 / 5000.0;
        for _ in 0..50 {
            arm.step(dt, &none, &JointVector::zeros());
        }
        // Semi-implicit Euler covers n(n+1)/2 dt² under a constant acceleration.
        let expected = q + qdd0 * (dt * dt * 50.0 * 51.0 / 2.0);
        assert!(
            (arm.q - expected).norm() < 0.005 * (expected - q).norm(),
            "{} vs {}",
            arm.q,
            expected
        );
        assert!(
            arm.terms().flange.translation.z < z0 - 1e-4,
            "the hand drops"
        );
    }
}
