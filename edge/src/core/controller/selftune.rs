//! The self-tuning law of the paper, eqs. 4–7, per Cartesian axis.
//!
//! Sign convention: F_ext is the wrench the environment exerts on the robot at the
//! TCP, base axes (eq. 10 applied to the FRI external torque, which is the joint
//! torque the environment applies). A mass m hanging from the hand therefore reads
//! F_ext,z = −m g: while a payload loads the hand F_ext,z falls (ΔF < 0, eq. 6
//! stiffens z), and when the carried object meets the ground the ground takes the
//! weight and F_ext,z rises back (ΔF > 0, eq. 7 softens z). The same rule is applied
//! to every axis, as in the paper.

use nalgebra::Vector6;

use crate::core::config::{AxisLaw, SelfTuneConfig};

/// Per-axis state of the law; also conditions F_ext (low-pass, dead-band) before
/// the difference of eq. 4.
#[derive(Debug, Clone)]
pub struct SelfTuner {
    laws: [AxisLaw; 6],
    filter_hz: f64,
    deadband: [f64; 6],
    filtered: Vector6<f64>,
    /// Conditioned F_ext of this cycle and of the one before.
    current: Option<Vector6<f64>>,
    last: Option<Vector6<f64>>,
    stiffness: Vector6<f64>,
}

impl SelfTuner {
    pub fn new(cfg: &SelfTuneConfig, stiffness: Vector6<f64>) -> Self {
        let (t, r) = (cfg.translation, cfg.rotation);
        let (df, dm) = (cfg.deadband_force, cfg.deadband_torque);
        SelfTuner {
            laws: [t, t, t, r, r, r],
            filter_hz: cfg.filter_hz,
            deadband: [df, df, df, dm, dm, dm],
            filtered: Vector6::zeros(),
            current: None,
            last: None,
            stiffness,
        }
    }

    /// New law parameters at a cycle boundary; K_c and the force history stay.
    /// Should K_c now lie outside the bounds, [`SelfTuner::adapt`] brings it in
    /// at the bound rate instead of letting it jump.
    pub fn set_laws(&mut self, cfg: &SelfTuneConfig) {
        let (t, r) = (cfg.translation, cfg.rotation);
        let (df, dm) = (cfg.deadband_force, cfg.deadband_torque);
        self.laws = [t, t, t, r, r, r];
        self.filter_hz = cfg.filter_hz;
        self.deadband = [df, df, df, dm, dm, dm];
    }

    /// Diagonal of K_c.
    pub fn stiffness(&self) -> &Vector6<f64> {
        &self.stiffness
    }

    /// Sets K_c directly (state defaults, resets), clamped to the bounds.
    pub fn set_stiffness(&mut self, k: Vector6<f64>) {
        for i in 0..6 {
            self.stiffness[i] = k[i].clamp(self.laws[i].k_min, self.laws[i].k_max);
        }
    }

    /// The conditioned F_ext of the last observation.
    pub fn conditioned_force(&self) -> Vector6<f64> {
        self.current.unwrap_or_else(Vector6::zeros)
    }

    /// F_ext low-passed, before the dead-band.
    pub fn filtered_force(&self) -> Vector6<f64> {
        self.filtered
    }

    /// Conditions `f_ext` and keeps it with the previous one for eq. 4. Runs
    /// every cycle whatever I_e says, so the first ΔF after I_e turns on is a true
    /// one-cycle difference. A non-finite wrench is skipped (the safety layer
    /// reports it) so it cannot poison the filter.
    pub fn observe(&mut self, f_ext: &Vector6<f64>, dt: f64) {
        if !f_ext.iter().all(|v| v.is_finite()) {
            return;
        }
        let conditioned = self.condition(f_ext, dt);
        self.last = self.current.replace(conditioned);
    }

    /// Eqs. 5–7 on the last observed ΔF_ext, with `error` = X_d − X_a, only when
    /// `expected` (I_e). An axis whose K_c lies outside retuned bounds instead
    /// moves toward them by at most `bound_rate`·dt, whatever I_e says.
    pub fn adapt(&mut self, error: &Vector6<f64>, dt: f64, expected: bool) {
        if !(dt > 0.0) {
            return;
        }
        let forces = match (self.current, self.last) {
            (Some(current), Some(previous)) if expected => Some((current, previous)),
            _ => None,
        };
        for i in 0..6 {
            let law = &self.laws[i];
            let k = self.stiffness[i];
            let bounded = k.clamp(law.k_min, law.k_max);
            if bounded != k {
                let step = law.bound_rate * dt;
                self.stiffness[i] = if (bounded - k).abs() <= step {
                    bounded
                } else {
                    k + step.copysign(bounded - k)
                };
                continue;
            }
            let Some((current, previous)) = forces else {
                continue;
            };
            let force = current[i];
            let delta_f = force - previous[i];
            let delta_x = error[i].abs();
            let next = if delta_f < 0.0 && force.abs() < law.f_max {
                k + law.alpha * delta_x * dt
            } else if delta_f > 0.0 && delta_x < law.dx_max {
                k - law.beta * delta_f * dt
            } else {
                k
            };
            self.stiffness[i] = next.clamp(law.k_min, law.k_max);
        }
    }

    /// Low-pass, then a backlash of the dead-band's width: the conditioned value
    /// moves only once the filtered force has left the band around it. Noise and
    /// small wobbles then give ΔF = 0 at any load, not only near zero force.
    fn condition(&mut self, f_ext: &Vector6<f64>, dt: f64) -> Vector6<f64> {
        let Some(mut held) = self.current else {
            self.filtered = *f_ext;
            return self.filtered;
        };
        if self.filter_hz > 0.0 && dt > 0.0 {
            let tau = 1.0 / (std::f64::consts::TAU * self.filter_hz);
            let a = dt / (dt + tau);
            self.filtered += (f_ext - self.filtered) * a;
        } else {
            self.filtered = *f_ext;
        }
        for i in 0..6 {
            let gap = self.filtered[i] - held[i];
            if gap.abs() > self.deadband[i] {
                held[i] = self.filtered[i] - self.deadband[i].copysign(gap);
            }
        }
        held
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.001;

    impl SelfTuner {
        fn update(&mut self, f: &Vector6<f64>, error: &Vector6<f64>, dt: f64, expected: bool) {
            self.observe(f, dt);
            self.adapt(error, dt, expected);
        }
    }

    fn paper_law() -> SelfTuneConfig {
        SelfTuneConfig {
            translation: AxisLaw {
                alpha: 1000.0,
                beta: 2000.0,
                k_min: 100.0,
                k_max: 2000.0,
                f_max: 30.0,
                dx_max: 0.05,
                bound_rate: 500.0,
            },
            rotation: AxisLaw {
                alpha: 100.0,
                beta: 200.0,
                k_min: 20.0,
                k_max: 150.0,
                f_max: 10.0,
                dx_max: 0.2,
                bound_rate: 50.0,
            },
            filter_hz: 0.0,
            deadband_force: 0.0,
            deadband_torque: 0.0,
        }
    }

    fn k0() -> Vector6<f64> {
        Vector6::new(100.0, 100.0, 100.0, 20.0, 20.0, 20.0)
    }

    fn z(v: f64) -> Vector6<f64> {
        Vector6::new(0.0, 0.0, v, 0.0, 0.0, 0.0)
    }

    fn primed(k: Vector6<f64>, f: Vector6<f64>) -> SelfTuner {
        let mut t = SelfTuner::new(&paper_law(), k);
        t.update(&f, &Vector6::zeros(), DT, true);
        t
    }

    #[test]
    fn falling_force_stiffens_by_alpha_dx_dt() {
        let mut t = primed(k0(), z(-5.0));
        t.update(&z(-6.0), &z(-0.04), DT, true);
        assert!((t.stiffness()[2] - (100.0 + 1000.0 * 0.04 * DT)).abs() < 1e-12);
        assert_eq!(t.stiffness()[0], 100.0, "other axes see ΔF = 0");
    }

    #[test]
    fn no_stiffening_at_or_above_f_max() {
        let mut t = primed(k0(), z(-29.0));
        t.update(&z(-31.0), &z(0.04), DT, true);
        assert_eq!(t.stiffness()[2], 100.0);
    }

    #[test]
    fn rising_force_softens_by_beta_df_dt() {
        let mut t = primed(
            Vector6::new(100.0, 100.0, 1500.0, 20.0, 20.0, 20.0),
            z(-19.0),
        );
        t.update(&z(-17.0), &z(0.01), DT, true);
        assert!((t.stiffness()[2] - (1500.0 - 2000.0 * 2.0 * DT)).abs() < 1e-9);
    }

    #[test]
    fn no_softening_at_or_above_dx_max() {
        let mut t = primed(
            Vector6::new(100.0, 100.0, 1500.0, 20.0, 20.0, 20.0),
            z(-19.0),
        );
        t.update(&z(-17.0), &z(0.06), DT, true);
        assert_eq!(t.stiffness()[2], 1500.0);
    }

    #[test]
    fn stiffness_is_clamped_to_its_bounds() {
        let mut t = primed(
            Vector6::new(100.0, 100.0, 1999.99, 20.0, 20.0, 20.0),
            z(0.0),
        );
        t.update(&z(-1.0), &z(0.5), DT, true);
        assert_eq!(t.stiffness()[2], 2000.0);
        let mut t = primed(
            Vector6::new(100.0, 100.0, 100.1, 20.0, 20.0, 20.0),
            z(-20.0),
        );
        t.update(&z(0.0), &z(0.0), DT, true);
        assert_eq!(t.stiffness()[2], 100.0);
    }

    #[test]
    fn retuned_bounds_pull_k_in_at_the_bound_rate() {
        let mut t = primed(
            Vector6::new(100.0, 100.0, 1800.0, 20.0, 20.0, 140.0),
            Vector6::zeros(),
        );
        let mut cfg = paper_law();
        cfg.translation.k_max = 1500.0;
        cfg.rotation.k_min = 40.0;
        cfg.rotation.k_max = 100.0;
        t.set_laws(&cfg);
        let (rate_t, rate_r) = (cfg.translation.bound_rate, cfg.rotation.bound_rate);
        let mut k = *t.stiffness();
        let mut cycles = 0;
        while *t.stiffness() != Vector6::new(100.0, 100.0, 1500.0, 40.0, 40.0, 100.0) {
            // The law would stiffen z (falling force, large error): the bound wins.
            t.update(&z(-1.0 - cycles as f64), &z(0.5), DT, true);
            let next = *t.stiffness();
            for i in 0..6 {
                let rate = if i < 3 { rate_t } else { rate_r };
                assert!(
                    (next[i] - k[i]).abs() <= rate * DT + 1e-9,
                    "axis {i} jumped"
                );
            }
            k = next;
            cycles += 1;
            assert!(cycles < 1000, "K never reached the bounds: {k}");
        }
        // 300 N/m at 500 N/(m s) takes 0.6 s; 40 Nm/rad at 50 Nm/(rad s) 0.8 s.
        assert!((799..=801).contains(&cycles), "{cycles} cycles");
        assert_eq!(t.stiffness()[1], 100.0, "an axis within the bounds stays");
    }

    #[test]
    fn rotation_axes_use_their_own_law() {
        let f = Vector6::new(0.0, 0.0, 0.0, 1.0, 0.0, 0.0);
        let mut t = primed(k0(), f);
        t.update(&Vector6::zeros(), &Vector6::zeros(), DT, true);
        assert_eq!(t.stiffness()[3], 20.0, "already at the rotational k_min");
        t.update(
            &Vector6::new(0.0, 0.0, 0.0, -1.0, 0.0, 0.0),
            &Vector6::new(0.0, 0.0, 0.0, 0.1, 0.0, 0.0),
            DT,
            true,
        );
        assert!((t.stiffness()[3] - (20.0 + 100.0 * 0.1 * DT)).abs() < 1e-12);
    }

    #[test]
    fn nothing_changes_without_interaction_expectancy() {
        let mut t = primed(k0(), Vector6::zeros());
        for i in 0..2000 {
            let push = 40.0 * (i as f64 * 0.01).sin();
            let f = Vector6::new(push, -push, push, 1.0, -1.0, 0.5);
            t.update(&f, &Vector6::repeat(0.1), DT, false);
        }
        assert_eq!(*t.stiffness(), k0());
    }

    #[test]
    fn dead_band_and_filter_suppress_noise_but_keep_the_load() {
        let mut cfg = paper_law();
        cfg.deadband_force = 0.5;
        cfg.filter_hz = 5.0;
        let mut t = SelfTuner::new(&cfg, k0());
        let noise = |i: i32| if i % 2 == 0 { 0.3 } else { -0.3 };
        for i in 0..1000 {
            t.update(&z(noise(i)), &z(0.01), DT, true);
        }
        assert_eq!(
            t.stiffness()[2],
            100.0,
            "noise inside the dead-band is no load"
        );
        for _ in 0..1000 {
            t.update(&z(-19.6), &z(0.1), DT, true);
        }
        assert!(t.stiffness()[2] > 150.0);
        assert!(t.conditioned_force()[2] < -19.0);
    }

    #[test]
    fn dead_band_keeps_noise_on_a_held_load_from_moving_k() {
        let mut cfg = paper_law();
        cfg.deadband_force = 0.5;
        let mut t = SelfTuner::new(&cfg, k0());
        let noise = |i: i32| if i % 2 == 0 { 0.2 } else { -0.2 };
        t.update(&z(0.0), &z(0.0), DT, true);
        t.update(&z(-19.6), &z(0.1), DT, true);
        assert!(t.stiffness()[2] > 100.0, "the load step stiffens");
        // The band settles on the noise's extent within its first swing...
        for i in 0..2 {
            t.update(&z(-19.6 + noise(i)), &z(0.1), DT, true);
        }
        let loaded = t.stiffness()[2];
        // ...and from then on the noise moves nothing.
        for i in 0..1000 {
            t.update(&z(-19.6 + noise(i)), &z(0.1), DT, true);
        }
        assert_eq!(
            t.stiffness()[2],
            loaded,
            "noise on a held load is no load change"
        );
    }

    #[test]
    fn dead_band_passes_changes_beyond_its_width_one_to_one() {
        let mut cfg = paper_law();
        cfg.deadband_force = 0.5;
        let mut t = SelfTuner::new(&cfg, k0());
        t.observe(&z(-10.0), DT);
        t.observe(&z(-10.4), DT);
        assert_eq!(t.conditioned_force()[2], -10.0);
        t.observe(&z(-12.0), DT);
        assert_eq!(t.conditioned_force()[2], -11.5);
        t.observe(&z(-11.2), DT);
        assert_eq!(t.conditioned_force()[2], -11.5);
        t.observe(&z(-9.0), DT);
        assert_eq!(t.conditioned_force()[2], -9.5);
    }
}
