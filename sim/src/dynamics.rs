//! Rigid-body dynamics of the rig: a compound double pendulum in the vertical
//! plane, with viscous joint damping and an external hip torque.
//!
//! # Model
//!
//! Sign conventions are the ICD's (section 2): angles from straight down,
//! counter-clockwise positive, `θ1` the upper bar and `θ2` the lower bar, both
//! absolute; the knee angle is `ψ = θ2 − θ1`. The hip pivot is fixed at the
//! origin; `u_i = (sin θi, −cos θi)`.
//!
//! Each bar `i` has mass `m_i` (kg), centre of mass at distance `c_i` (m) along
//! `u_i` from its proximal joint (the hip for the upper bar, the knee for the
//! lower bar) and inertia `I_i` about its centre of mass (kg·m²). The upper bar
//! has length `L1` (from the [`Geometry`]).
//!
//! With `a = m1c1² + I1 + m2L1²`, `b = m2L1c2`, `d = m2c2² + I2` and
//! `Δ = θ1 − θ2`, the kinetic and potential energies are
//!
//! ```text
//! T = ½ a θ̇1² + ½ d θ̇2² + b cos Δ θ̇1 θ̇2
//! V = (m1c1 + m2L1) g (1 − cos θ1) + m2c2 g (1 − cos θ2)    (zero hanging at rest)
//! ```
//!
//! and Lagrange's equations with the generalised forces of a hip torque `τ`,
//! hip damping `−b1 θ̇1` and knee damping `−b2 (θ̇2 − θ̇1)` on the lower bar (equal
//! and opposite on the upper bar) are
//!
//! ```text
//! a θ̈1 + b cos Δ θ̈2 + b sin Δ θ̇2² + (m1c1 + m2L1) g sin θ1 = τ − b1 θ̇1 + b2 (θ̇2 − θ̇1)
//! b cos Δ θ̈1 + d θ̈2 − b sin Δ θ̇1² + m2c2 g sin θ2         = −b2 (θ̇2 − θ̇1)
//! ```
//!
//! The mass matrix `[[a, b cos Δ], [b cos Δ, d]]` has determinant
//! `ad − b² cos² Δ ≥ (m1c1² + I1) d + m2L1² I2 > 0`, so the accelerations always
//! exist. The power balance is `dE/dt = τ θ̇1 − b1 θ̇1² − b2 (θ̇2 − θ̇1)²`; the
//! tests check it, and check the equations against a Newton–Euler force and
//! moment balance of each bar.
//!
//! # Units
//!
//! SI throughout: kg, m, kg·m², N·m·s/rad for damping, N·m for torque, rad,
//! rad/s, rad/s², J.

use estimator::{Geometry, PendulumState, G_MPS2};
use serde::{Deserialize, Serialize};

use super::ode::rk4_step;

/// Default mass of each bar, kg.
pub const DEFAULT_MASS_KG: f64 = 1.0;
/// Default viscous damping at the hip and at the knee, N·m·s/rad. Small: a free
/// swing of the nominal rig decays with a time constant of about a minute.
pub const DEFAULT_DAMPING_NMS: f64 = 0.005;

/// Why a dynamics specification was refused. Keys are the rig file's
/// (`dynamics.<field>`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DynamicsError {
    /// A mass or inertia is not a finite positive number.
    #[error("{key} = {value}: must be a finite number greater than zero")]
    NotPositive {
        /// Rig-file key of the offending value.
        key: &'static str,
        /// The value found.
        value: f64,
    },
    /// A damping coefficient is negative or not finite.
    #[error("{key} = {value} N·m·s/rad: must be a finite number, zero or more")]
    Negative {
        /// Rig-file key of the offending value.
        key: &'static str,
        /// The value found.
        value: f64,
    },
    /// A centre of mass is not finite or lies off its bar.
    #[error(
        "{key} = {value} m: the centre of mass must lie on its bar, from 0 to {length_key} = {length} m (measured from the proximal joint)"
    )]
    OffBar {
        /// Rig-file key of the offending value.
        key: &'static str,
        /// The value found.
        value: f64,
        /// Key of the bar length.
        length_key: &'static str,
        /// The bar length, m.
        length: f64,
    },
}

/// The rig file's `[dynamics]` section: every field optional. Missing values
/// default to uniform 1 kg bars of the geometry's lengths (centre of mass at
/// `L/2`, `I = mL²/12`) and [`DEFAULT_DAMPING_NMS`] at both joints. Resolve it
/// against a [`Geometry`] with [`DynamicsSpec::resolve`].
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsSpec {
    /// Upper bar mass `m1`, kg.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub upper_mass_kg: Option<f64>,
    /// Lower bar mass `m2`, kg.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lower_mass_kg: Option<f64>,
    /// Upper bar centre of mass `c1`, m from the hip along the bar.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub upper_com_m: Option<f64>,
    /// Lower bar centre of mass `c2`, m from the knee along the bar.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lower_com_m: Option<f64>,
    /// Upper bar inertia about its centre of mass `I1`, kg·m².
    #[serde(skip_serializing_if = "Option::is_none")]
    pub upper_inertia_kgm2: Option<f64>,
    /// Lower bar inertia about its centre of mass `I2`, kg·m².
    #[serde(skip_serializing_if = "Option::is_none")]
    pub lower_inertia_kgm2: Option<f64>,
    /// Hip viscous damping `b1`, N·m·s/rad (torque `−b1 θ̇1` on the upper bar).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hip_damping_nms: Option<f64>,
    /// Knee viscous damping `b2`, N·m·s/rad (torque `−b2 (θ̇2 − θ̇1)` on the lower bar).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub knee_damping_nms: Option<f64>,
}

impl DynamicsSpec {
    /// A specification with both damping coefficients zero (the rest default):
    /// a conservative system, for energy checks.
    pub fn undamped() -> Self {
        Self {
            hip_damping_nms: Some(0.0),
            knee_damping_nms: Some(0.0),
            ..Self::default()
        }
    }

    /// Fill the defaults from `geometry` and validate: masses and inertias
    /// finite and positive, centres of mass on their bars, damping finite and
    /// non-negative.
    pub fn resolve(&self, geometry: &Geometry) -> Result<Dynamics, DynamicsError> {
        let l1 = geometry.upper_length_m();
        let l2 = geometry.lower_length_m();
        let m1 = self.upper_mass_kg.unwrap_or(DEFAULT_MASS_KG);
        let m2 = self.lower_mass_kg.unwrap_or(DEFAULT_MASS_KG);
        positive("dynamics.upper_mass_kg", m1)?;
        positive("dynamics.lower_mass_kg", m2)?;
        let c1 = self.upper_com_m.unwrap_or(0.5 * l1);
        let c2 = self.lower_com_m.unwrap_or(0.5 * l2);
        on_bar("dynamics.upper_com_m", c1, "geometry.upper_length", l1)?;
        on_bar("dynamics.lower_com_m", c2, "geometry.lower_length", l2)?;
        let i1 = self.upper_inertia_kgm2.unwrap_or(m1 * l1 * l1 / 12.0);
        let i2 = self.lower_inertia_kgm2.unwrap_or(m2 * l2 * l2 / 12.0);
        positive("dynamics.upper_inertia_kgm2", i1)?;
        positive("dynamics.lower_inertia_kgm2", i2)?;
        let b1 = self.hip_damping_nms.unwrap_or(DEFAULT_DAMPING_NMS);
        let b2 = self.knee_damping_nms.unwrap_or(DEFAULT_DAMPING_NMS);
        non_negative("dynamics.hip_damping_nms", b1)?;
        non_negative("dynamics.knee_damping_nms", b2)?;
        Ok(Dynamics {
            upper_length_m: l1,
            lower_length_m: l2,
            upper_mass_kg: m1,
            lower_mass_kg: m2,
            upper_com_m: c1,
            lower_com_m: c2,
            upper_inertia_kgm2: i1,
            lower_inertia_kgm2: i2,
            hip_damping_nms: b1,
            knee_damping_nms: b2,
            a: m1 * c1 * c1 + i1 + m2 * l1 * l1,
            b: m2 * l1 * c2,
            d: m2 * c2 * c2 + i2,
            k1: (m1 * c1 + m2 * l1) * G_MPS2,
            k2: m2 * c2 * G_MPS2,
        })
    }
}

fn positive(key: &'static str, value: f64) -> Result<(), DynamicsError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(DynamicsError::NotPositive { key, value })
    }
}

fn non_negative(key: &'static str, value: f64) -> Result<(), DynamicsError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(DynamicsError::Negative { key, value })
    }
}

fn on_bar(
    key: &'static str,
    value: f64,
    length_key: &'static str,
    length: f64,
) -> Result<(), DynamicsError> {
    if value.is_finite() && (0.0..=length).contains(&value) {
        Ok(())
    } else {
        Err(DynamicsError::OffBar {
            key,
            value,
            length_key,
            length,
        })
    }
}

/// Concrete, validated rigid-body parameters of the rig (see the module docs
/// for the equations). Built by [`DynamicsSpec::resolve`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Dynamics {
    upper_length_m: f64,
    lower_length_m: f64,
    upper_mass_kg: f64,
    lower_mass_kg: f64,
    upper_com_m: f64,
    lower_com_m: f64,
    upper_inertia_kgm2: f64,
    lower_inertia_kgm2: f64,
    hip_damping_nms: f64,
    knee_damping_nms: f64,
    #[serde(skip)]
    a: f64,
    #[serde(skip)]
    b: f64,
    #[serde(skip)]
    d: f64,
    #[serde(skip)]
    k1: f64,
    #[serde(skip)]
    k2: f64,
}

impl Dynamics {
    /// Upper bar length `L1`, m (from the geometry).
    pub fn upper_length_m(&self) -> f64 {
        self.upper_length_m
    }
    /// Lower bar length `L2`, m (from the geometry; it does not enter the dynamics
    /// except through the defaults).
    pub fn lower_length_m(&self) -> f64 {
        self.lower_length_m
    }
    /// `m1`, kg.
    pub fn upper_mass_kg(&self) -> f64 {
        self.upper_mass_kg
    }
    /// `m2`, kg.
    pub fn lower_mass_kg(&self) -> f64 {
        self.lower_mass_kg
    }
    /// `c1`, m from the hip.
    pub fn upper_com_m(&self) -> f64 {
        self.upper_com_m
    }
    /// `c2`, m from the knee.
    pub fn lower_com_m(&self) -> f64 {
        self.lower_com_m
    }
    /// `I1` about the upper bar's centre of mass, kg·m².
    pub fn upper_inertia_kgm2(&self) -> f64 {
        self.upper_inertia_kgm2
    }
    /// `I2` about the lower bar's centre of mass, kg·m².
    pub fn lower_inertia_kgm2(&self) -> f64 {
        self.lower_inertia_kgm2
    }
    /// `b1`, N·m·s/rad.
    pub fn hip_damping_nms(&self) -> f64 {
        self.hip_damping_nms
    }
    /// `b2`, N·m·s/rad.
    pub fn knee_damping_nms(&self) -> f64 {
        self.knee_damping_nms
    }

    /// `a = m1c1² + I1 + m2L1²`, kg·m²: the inertia about the hip of the upper bar
    /// with the lower bar's mass lumped at the knee — the most the hip motor
    /// ever sees with the knee free.
    pub fn hip_inertia_kgm2(&self) -> f64 {
        self.a
    }

    /// `a − b²/d`, kg·m²: the least effective inertia at the hip with the knee
    /// free. With no knee torque the hip sees `a − b² cos²Δ / d`, least when the
    /// bars are in line (`Δ = 0`) or folded back (`Δ = π`).
    pub fn min_hip_inertia_kgm2(&self) -> f64 {
        self.a - self.b * self.b / self.d
    }

    /// Highest small-oscillation angular frequency about the hanging rest, rad/s,
    /// from `det(K − ω² M) = 0` (used to size the integration step).
    pub fn max_linear_frequency_radps(&self) -> f64 {
        let (a, b, d, k1, k2) = (self.a, self.b, self.d, self.k1, self.k2);
        let qa = a * d - b * b;
        let qb = a * k2 + d * k1;
        let disc = (qb * qb - 4.0 * qa * k1 * k2).max(0.0);
        ((qb + disc.sqrt()) / (2.0 * qa)).sqrt()
    }

    /// Angular accelerations `(θ̈1, θ̈2)`, rad/s², of the free rig at the angles and
    /// rates of `state` (its accelerations are ignored) under hip torque `hip_torque_nm`.
    pub fn accelerations(&self, state: &PendulumState, hip_torque_nm: f64) -> (f64, f64) {
        let (w1, w2) = (state.omega1_radps, state.omega2_radps);
        let (s_delta, c_delta) = (state.theta1_rad - state.theta2_rad).sin_cos();
        let knee = self.knee_damping_nms * (w2 - w1);
        let rhs1 = hip_torque_nm - self.hip_damping_nms * w1 + knee
            - self.b * s_delta * w2 * w2
            - self.k1 * state.theta1_rad.sin();
        let rhs2 = -knee + self.b * s_delta * w1 * w1 - self.k2 * state.theta2_rad.sin();
        let m12 = self.b * c_delta;
        let det = self.a * self.d - m12 * m12;
        (
            (self.d * rhs1 - m12 * rhs2) / det,
            (self.a * rhs2 - m12 * rhs1) / det,
        )
    }

    /// `state` with its accelerations replaced by the dynamics' under `hip_torque_nm`.
    pub fn with_accelerations(&self, state: &PendulumState, hip_torque_nm: f64) -> PendulumState {
        let (alpha1_radps2, alpha2_radps2) = self.accelerations(state, hip_torque_nm);
        PendulumState {
            alpha1_radps2,
            alpha2_radps2,
            ..*state
        }
    }

    /// Kinetic energy, J.
    pub fn kinetic_energy_j(&self, state: &PendulumState) -> f64 {
        let (w1, w2) = (state.omega1_radps, state.omega2_radps);
        0.5 * self.a * w1 * w1
            + 0.5 * self.d * w2 * w2
            + self.b * (state.theta1_rad - state.theta2_rad).cos() * w1 * w2
    }

    /// Potential energy, J, zero hanging at rest.
    pub fn potential_energy_j(&self, state: &PendulumState) -> f64 {
        self.k1 * (1.0 - state.theta1_rad.cos()) + self.k2 * (1.0 - state.theta2_rad.cos())
    }

    /// Total mechanical energy, J (kinetic + potential, zero hanging at rest).
    pub fn energy_j(&self, state: &PendulumState) -> f64 {
        self.kinetic_energy_j(state) + self.potential_energy_j(state)
    }

    /// Rate of change of the energy, W: `τ θ̇1 − b1 θ̇1² − b2 (θ̇2 − θ̇1)²`.
    pub fn power_w(&self, state: &PendulumState, hip_torque_nm: f64) -> f64 {
        let (w1, w2) = (state.omega1_radps, state.omega2_radps);
        hip_torque_nm * w1
            - self.hip_damping_nms * w1 * w1
            - self.knee_damping_nms * (w2 - w1) * (w2 - w1)
    }

    /// One RK4 step of `dt_s` of the free rig under a constant hip torque. The
    /// returned state carries the accelerations at its end.
    pub fn step_rk4(&self, state: &PendulumState, dt_s: f64, hip_torque_nm: f64) -> PendulumState {
        let y = [
            state.theta1_rad,
            state.theta2_rad,
            state.omega1_radps,
            state.omega2_radps,
        ];
        let y = rk4_step(0.0, &y, dt_s, |_, y| {
            let s = joint_state(y);
            let (a1, a2) = self.accelerations(&s, hip_torque_nm);
            [y[2], y[3], a1, a2]
        });
        self.with_accelerations(&joint_state(&y), hip_torque_nm)
    }
}

/// A state from `[θ1, θ2, θ̇1, θ̇2]` with zero accelerations.
pub(crate) fn joint_state(y: &[f64]) -> PendulumState {
    PendulumState {
        theta1_rad: y[0],
        theta2_rad: y[1],
        omega1_radps: y[2],
        omega2_radps: y[3],
        alpha1_radps2: 0.0,
        alpha2_radps2: 0.0,
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2};
    use rand::{Rng, SeedableRng};

    fn nominal() -> Dynamics {
        DynamicsSpec::default()
            .resolve(&Geometry::nominal())
            .unwrap()
    }

    fn state(t1: f64, t2: f64, w1: f64, w2: f64) -> PendulumState {
        PendulumState {
            theta1_rad: t1,
            theta2_rad: t2,
            omega1_radps: w1,
            omega2_radps: w2,
            ..Default::default()
        }
    }

    fn cross(a: Vector2<f64>, b: Vector2<f64>) -> f64 {
        a.x * b.y - a.y * b.x
    }

    #[test]
    fn defaults_are_uniform_bars() {
        let d = nominal();
        assert_eq!(d.upper_mass_kg(), 1.0);
        assert_eq!(d.lower_com_m(), 0.2);
        assert!((d.upper_inertia_kgm2() - 0.4 * 0.4 / 12.0).abs() < 1e-15);
        assert_eq!(d.hip_damping_nms(), DEFAULT_DAMPING_NMS);
    }

    #[test]
    fn equations_satisfy_newton_euler_on_each_bar() {
        // Independent derivation: with the accelerations from the Lagrange
        // equations, the knee force that accelerates the lower bar's centre of
        // mass must also balance the moments on each bar.
        let spec = DynamicsSpec {
            upper_mass_kg: Some(1.3),
            lower_mass_kg: Some(0.7),
            upper_com_m: Some(0.17),
            lower_com_m: Some(0.23),
            upper_inertia_kgm2: Some(0.021),
            lower_inertia_kgm2: Some(0.009),
            hip_damping_nms: Some(0.05),
            knee_damping_nms: Some(0.08),
        };
        let g = Geometry::nominal();
        let dy = spec.resolve(&g).unwrap();
        let (m1, m2, c1, c2, i1, i2, l1) = (1.3, 0.7, 0.17, 0.23, 0.021, 0.009, 0.40);
        let (b1, b2) = (0.05, 0.08);
        let gravity = Vector2::new(0.0, -G_MPS2);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let s = state(
                rng.random_range(-3.0..3.0),
                rng.random_range(-3.0..3.0),
                rng.random_range(-6.0..6.0),
                rng.random_range(-6.0..6.0),
            );
            let tau = rng.random_range(-5.0..5.0);
            let (al1, al2) = dy.accelerations(&s, tau);
            let u = |t: f64| Vector2::new(t.sin(), -t.cos());
            let y = |t: f64| Vector2::new(t.cos(), t.sin());
            let (u1, u2, y1, y2) = (
                u(s.theta1_rad),
                u(s.theta2_rad),
                y(s.theta1_rad),
                y(s.theta2_rad),
            );
            let (w1, w2) = (s.omega1_radps, s.omega2_radps);
            let knee_accel = l1 * (al1 * y1 - w1 * w1 * u1);
            let acc2 = knee_accel + c2 * (al2 * y2 - w2 * w2 * u2);
            // Force of the upper bar on the lower bar at the knee.
            let f_knee = m2 * (acc2 - gravity);
            let knee_torque_on_lower = -b2 * (w2 - w1);
            // Lower bar, moments about its centre of mass.
            let lower = i2 * al2 - (cross(-c2 * u2, f_knee) + knee_torque_on_lower);
            // Upper bar, moments about the fixed hip.
            let upper = (i1 + m1 * c1 * c1) * al1
                - (tau - b1 * w1 - knee_torque_on_lower
                    + cross(c1 * u1, m1 * gravity)
                    + cross(l1 * u1, -f_knee));
            assert!(
                lower.abs() < 1e-12 && upper.abs() < 1e-12,
                "residuals {lower} {upper}"
            );
        }
    }

    #[test]
    fn energy_is_conserved_without_damping() {
        let dy = DynamicsSpec::undamped()
            .resolve(&Geometry::nominal())
            .unwrap();
        let mut s = state(30f64.to_radians(), 50f64.to_radians(), 0.0, 0.0);
        let e0 = dy.energy_j(&s);
        let h = 1.0 / 5000.0;
        let mut worst: f64 = 0.0;
        for _ in 0..50_000 {
            s = dy.step_rk4(&s, h, 0.0);
            worst = worst.max((dy.energy_j(&s) - e0).abs() / e0);
        }
        assert!(worst < 1e-6, "relative energy drift {worst}");
    }

    #[test]
    fn damping_dissipates_at_the_predicted_rate() {
        let spec = DynamicsSpec {
            hip_damping_nms: Some(0.02),
            knee_damping_nms: Some(0.03),
            ..Default::default()
        };
        let dy = spec.resolve(&Geometry::nominal()).unwrap();
        let mut s = state(0.5, 0.2, 1.0, -2.0);
        let h = 1e-4;
        let tau = 0.3;
        let mut e_pred = dy.energy_j(&s);
        for _ in 0..20_000 {
            // Trapezoidal integral of the power balance alongside.
            let p0 = dy.power_w(&s, tau);
            s = dy.step_rk4(&s, h, tau);
            e_pred += 0.5 * h * (p0 + dy.power_w(&s, tau));
        }
        let e = dy.energy_j(&s);
        assert!(
            (e - e_pred).abs() < 1e-7,
            "energy {e} vs power balance {e_pred}"
        );
    }

    #[test]
    fn small_oscillations_have_the_normal_mode_frequencies() {
        // Linearised about the hanging rest: M θ̈ + K θ = 0 with M and K built
        // here from the bar parameters; generalised eigenproblem by Cholesky.
        let (m1, m2, l1, c1, c2) = (1.0, 1.0, 0.4, 0.2, 0.2);
        let (i1, i2) = (0.16 / 12.0, 0.16 / 12.0);
        let m = Matrix2::new(
            m1 * c1 * c1 + i1 + m2 * l1 * l1,
            m2 * l1 * c2,
            m2 * l1 * c2,
            m2 * c2 * c2 + i2,
        );
        let k = Matrix2::new((m1 * c1 + m2 * l1) * G_MPS2, 0.0, 0.0, m2 * c2 * G_MPS2);
        let chol = m.cholesky().unwrap();
        let l_inv = chol.l().try_inverse().unwrap();
        let eig = (l_inv * k * l_inv.transpose()).symmetric_eigen();
        let dy = DynamicsSpec::undamped()
            .resolve(&Geometry::nominal())
            .unwrap();
        for j in 0..2 {
            let omega = eig.eigenvalues[j].sqrt();
            let shape = l_inv.transpose() * eig.eigenvectors.column(j);
            let shape = shape / shape.amax();
            let eps = 1e-3;
            let mut s = state(eps * shape[0], eps * shape[1], 0.0, 0.0);
            let h = 2e-4;
            let mut t = 0.0;
            let mut crossings = Vec::new();
            let mut prev = s.theta1_rad;
            while crossings.len() < 21 {
                s = dy.step_rk4(&s, h, 0.0);
                t += h;
                let cur = s.theta1_rad;
                if prev.signum() != cur.signum() && cur != 0.0 {
                    crossings.push(t - h * cur / (cur - prev));
                }
                prev = cur;
            }
            // 21 crossings span 10 periods.
            let period = (crossings[20] - crossings[0]) / 10.0;
            let want = std::f64::consts::TAU / omega;
            assert!(
                (period - want).abs() < 0.01 * want,
                "mode {j}: period {period} s vs {want} s"
            );
        }
    }

    #[test]
    fn bad_parameters_name_their_key() {
        let g = Geometry::nominal();
        let cases: [(DynamicsSpec, &str); 5] = [
            (
                DynamicsSpec {
                    upper_mass_kg: Some(0.0),
                    ..Default::default()
                },
                "dynamics.upper_mass_kg",
            ),
            (
                DynamicsSpec {
                    lower_inertia_kgm2: Some(f64::NAN),
                    ..Default::default()
                },
                "dynamics.lower_inertia_kgm2",
            ),
            (
                DynamicsSpec {
                    knee_damping_nms: Some(-1.0),
                    ..Default::default()
                },
                "dynamics.knee_damping_nms",
            ),
            (
                DynamicsSpec {
                    lower_com_m: Some(40.0),
                    ..Default::default()
                },
                "dynamics.lower_com_m",
            ),
            (
                DynamicsSpec {
                    upper_com_m: Some(f64::INFINITY),
                    ..Default::default()
                },
                "dynamics.upper_com_m",
            ),
        ];
        for (spec, key) in cases {
            let err = spec.resolve(&g).unwrap_err().to_string();
            assert!(err.contains(key), "{err}");
        }
    }

    #[test]
    fn spec_refuses_unknown_keys() {
        let err = toml::from_str::<DynamicsSpec>("upper_mass = 2.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("upper_mass"), "{err}");
        let ok: DynamicsSpec =
            toml::from_str("upper_mass_kg = 2\nknee_damping_nms = 0.01\n").unwrap();
        assert_eq!(ok.upper_mass_kg, Some(2.0));
        assert_eq!(ok.knee_damping_nms, Some(0.01));
    }
}
