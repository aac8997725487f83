//! Rigid-body dynamics of the rig: a compound double pendulum in the vertical
//! plane, with viscous and Coulomb (dry) friction at both joints, an external
//! hip torque and an optionally moving hip pivot (base excitation).
//!
//! # Model
//!
//! Sign conventions are the ICD's (section 2): angles from straight down,
//! counter-clockwise positive, `θ1` the upper bar and `θ2` the lower bar, both
//! absolute; the knee angle is `ψ = θ2 − θ1`. The hip pivot is at `P(t)` (the
//! origin unless the base is excited); `u_i = (sin θi, −cos θi)` and
//! `y_i = (cos θi, sin θi)`.
//!
//! Each bar `i` has mass `m_i` (kg), centre of mass at distance `c_i` (m) along
//! `u_i` from its proximal joint (the hip for the upper bar, the knee for the
//! lower bar) and inertia `I_i` about its centre of mass (kg·m²). The upper bar
//! has length `L1` (from the [`Geometry`]).
//!
//! With `a = m1c1² + I1 + m2L1²`, `b = m2L1c2`, `d = m2c2² + I2`,
//! `h1 = m1c1 + m2L1`, `h2 = m2c2` and `Δ = θ1 − θ2`, the kinetic and potential
//! energies relative to the pivot are
//!
//! ```text
//! T = ½ a θ̇1² + ½ d θ̇2² + b cos Δ θ̇1 θ̇2
//! V = h1 g (1 − cos θ1) + h2 g (1 − cos θ2)    (zero hanging at rest)
//! ```
//!
//! and Lagrange's equations, in the pivot's (translating, non-rotating) frame,
//! with the generalised forces of a hip torque `τ`, viscous damping `b1`, `b2`,
//! Coulomb friction `F1`, `F2` and the pivot acceleration `P̈ = (ẍ, ÿ)` are
//!
//! ```text
//! a θ̈1 + b cos Δ θ̈2 + b sin Δ θ̇2² + h1 (g sin θ1 + P̈·y1) = τ − b1 ω1 − F1(ω1) + b2 ωk + F2(ωk)
//! b cos Δ θ̈1 + d θ̈2 − b sin Δ θ̇1² + h2 (g sin θ2 + P̈·y2) = −b2 ωk − F2(ωk)
//! ```
//!
//! with `ω1 = θ̇1`, the knee rate `ωk = θ̇2 − θ̇1` and `P̈·y_i = ẍ cos θi + ÿ sin θi`:
//! the pivot's acceleration acts like an extra gravity `−P̈` on both bars
//! (`g sin θi = g Y·y_i`). Every joint torque acts on the lower bar at the
//! knee and its reaction on the upper bar.
//!
//! ## Coulomb friction
//!
//! A dry-friction torque of magnitude `T` opposes the joint's rate. The ideal
//! law `T·sign(ω)` is discontinuous at `ω = 0`; the model regularises it as
//!
//! ```text
//! F(ω) = T · tanh(ω / ω_ε)
//! ```
//!
//! with `ω_ε` = `coulomb_velocity_radps` (default
//! [`DEFAULT_COULOMB_VELOCITY_RADPS`]): full friction once `|ω| ≫ ω_ε`
//! (96 % at `2ω_ε`), and for `|ω| ≪ ω_ε` a viscous torque of slope `T/ω_ε`.
//! The regularised joint never sticks: where gravity's torque is below `T` it
//! creeps at a rate of order `ω_ε` instead of stopping. A small `ω_ε` is truer
//! and stiffer; the integration step follows it (see
//! [`Dynamics::fastest_damping_rate_per_s`]).
//!
//! A small free swing of a bar with restoring stiffness `k` (N·m/rad) and dry
//! friction `T` loses `T·(A_n + A_{n+1})` of energy per half swing from `A_n`
//! to `−A_{n+1}`, so `½k(A_n² − A_{n+1}²) = T(A_n + A_{n+1})` and
//! `A_n − A_{n+1} = 2T/k`: the amplitude falls linearly, by `4T/k` per cycle
//! (viscous damping, by contrast, makes it fall exponentially).
//!
//! ## Power balance
//!
//! The energy `E = T + V` relative to the pivot changes as
//!
//! ```text
//! dE/dt = τ ω1 − b1 ω1² − b2 ωk² − F1(ω1) ω1 − F2(ωk) ωk − (h1 ω1 P̈·y1 + h2 ω2 P̈·y2)
//!         drive   viscous             Coulomb               base
//! ```
//!
//! The base term is the power of the inertial force `−m P̈` on each bar's mass,
//! `−P̈ · dG/dt·M` with `G` the centre of mass relative to the pivot
//! ([`PowerBalance`]). The mass matrix `[[a, b cos Δ], [b cos Δ, d]]` has
//! determinant `ad − b² cos² Δ ≥ (m1c1² + I1) d + m2L1² I2 > 0`, so the
//! accelerations always exist. The tests check the power balance with each
//! term, the equations against a Newton–Euler force and moment balance of each
//! bar (with a moving pivot and friction), and the linear decay of a dry
//! friction swing.
//!
//! ## Base excitation
//!
//! `[dynamics.base]` in the rig file ([`BaseExcitation`]) prescribes the pivot
//! along both axes, `x(t) = A_x sin(2π f_x t + φ_x)` and likewise `y(t)`, from
//! `t = 0` (the start of the run). It enters the equations above and the
//! specific force every sensor sees (`sim::truth`).
//!
//! # Units
//!
//! SI throughout: kg, m, kg·m², N·m·s/rad for damping, N·m for torque, rad,
//! rad/s, rad/s², J, W.

use std::f64::consts::TAU;

use estimator::forward::BarTrig;
use estimator::{Geometry, PendulumState, G_MPS2};
use serde::{Deserialize, Serialize};

use super::ode::rk4_step;

/// Default mass of each bar, kg.
pub const DEFAULT_MASS_KG: f64 = 1.0;
/// Default viscous damping at the hip and at the knee, N·m·s/rad. Small: a free
/// swing of the nominal rig decays with a time constant of about a minute.
pub const DEFAULT_DAMPING_NMS: f64 = 0.005;
/// Default regularisation velocity `ω_ε` of the Coulomb friction, rad/s.
pub const DEFAULT_COULOMB_VELOCITY_RADPS: f64 = 0.01;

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
    /// A value that must be finite is not.
    #[error("{key} = {value}: must be a finite number")]
    NotFinite {
        /// Rig-file key of the offending value.
        key: &'static str,
        /// The value found.
        value: f64,
    },
    /// A damping or friction coefficient (or a frequency) is negative or not finite.
    #[error("{key} = {value}: must be a finite number, zero or more")]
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
/// `L/2`, `I = mL²/12`), [`DEFAULT_DAMPING_NMS`] at both joints, no Coulomb
/// friction and a fixed pivot. Resolve it against a [`Geometry`] with
/// [`DynamicsSpec::resolve`].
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
    /// Hip Coulomb friction `T1`, N·m (torque `−T1 tanh(θ̇1/ω_ε)` on the upper
    /// bar); default 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub hip_coulomb_nm: Option<f64>,
    /// Knee Coulomb friction `T2`, N·m (torque `−T2 tanh((θ̇2 − θ̇1)/ω_ε)` on
    /// the lower bar, the reaction on the upper); default 0.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub knee_coulomb_nm: Option<f64>,
    /// Regularisation velocity `ω_ε` of both Coulomb torques, rad/s (default
    /// [`DEFAULT_COULOMB_VELOCITY_RADPS`]).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub coulomb_velocity_radps: Option<f64>,
    /// Prescribed motion of the hip pivot (`[dynamics.base]`); default still.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub base: Option<BaseExcitation>,
}

/// Prescribed sinusoidal motion of the hip pivot along both axes of the swing
/// plane (`[dynamics.base]` in the rig file), from `t = 0`:
/// `x(t) = x_amplitude_m · sin(2π x_frequency_hz t + x_phase_rad)`, likewise
/// `y(t)` (up positive). Every key optional; zero amplitudes (the default)
/// leave the pivot still.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BaseExcitation {
    /// Horizontal amplitude, m.
    pub x_amplitude_m: f64,
    /// Horizontal frequency, Hz.
    pub x_frequency_hz: f64,
    /// Horizontal phase at `t = 0`, rad.
    pub x_phase_rad: f64,
    /// Vertical amplitude, m.
    pub y_amplitude_m: f64,
    /// Vertical frequency, Hz.
    pub y_frequency_hz: f64,
    /// Vertical phase at `t = 0`, rad.
    pub y_phase_rad: f64,
}

/// Where the pivot is at one instant: position, velocity and acceleration
/// in the inertial frame (X horizontal, Y up).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PivotMotion {
    /// `(x, y)`, m.
    pub position_m: [f64; 2],
    /// `(ẋ, ẏ)`, m/s.
    pub velocity_mps: [f64; 2],
    /// `(ẍ, ÿ)`, m/s².
    pub accel_mps2: [f64; 2],
}

impl BaseExcitation {
    /// True when the pivot does not move (both amplitudes zero).
    pub fn is_still(&self) -> bool {
        self.x_amplitude_m == 0.0 && self.y_amplitude_m == 0.0
    }

    /// The pivot's motion at `t_s` (called at every stage of every fine
    /// step: a still base returns zero without evaluating its sines).
    pub fn at(&self, t_s: f64) -> PivotMotion {
        if self.is_still() {
            return PivotMotion::default();
        }
        let axis = |a: f64, f: f64, phi: f64| {
            let w = TAU * f;
            let (s, c) = (w * t_s + phi).sin_cos();
            (a * s, a * w * c, -a * w * w * s)
        };
        let (x, vx, ax) = axis(self.x_amplitude_m, self.x_frequency_hz, self.x_phase_rad);
        let (y, vy, ay) = axis(self.y_amplitude_m, self.y_frequency_hz, self.y_phase_rad);
        PivotMotion {
            position_m: [x, y],
            velocity_mps: [vx, vy],
            accel_mps2: [ax, ay],
        }
    }

    /// Fastest angular frequency of the excitation, rad/s (0 when still).
    pub fn max_angular_frequency_radps(&self) -> f64 {
        let x = if self.x_amplitude_m == 0.0 {
            0.0
        } else {
            self.x_frequency_hz
        };
        let y = if self.y_amplitude_m == 0.0 {
            0.0
        } else {
            self.y_frequency_hz
        };
        TAU * x.abs().max(y.abs())
    }

    fn validate(&self) -> Result<(), DynamicsError> {
        for (key, v) in [
            ("dynamics.base.x_amplitude_m", self.x_amplitude_m),
            ("dynamics.base.x_phase_rad", self.x_phase_rad),
            ("dynamics.base.y_amplitude_m", self.y_amplitude_m),
            ("dynamics.base.y_phase_rad", self.y_phase_rad),
        ] {
            if !v.is_finite() {
                return Err(DynamicsError::NotFinite { key, value: v });
            }
        }
        non_negative("dynamics.base.x_frequency_hz", self.x_frequency_hz)?;
        non_negative("dynamics.base.y_frequency_hz", self.y_frequency_hz)?;
        Ok(())
    }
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
        let f1 = self.hip_coulomb_nm.unwrap_or(0.0);
        let f2 = self.knee_coulomb_nm.unwrap_or(0.0);
        non_negative("dynamics.hip_coulomb_nm", f1)?;
        non_negative("dynamics.knee_coulomb_nm", f2)?;
        let eps = self
            .coulomb_velocity_radps
            .unwrap_or(DEFAULT_COULOMB_VELOCITY_RADPS);
        positive("dynamics.coulomb_velocity_radps", eps)?;
        let base = self.base.unwrap_or_default();
        base.validate()?;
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
            hip_coulomb_nm: f1,
            knee_coulomb_nm: f2,
            coulomb_velocity_radps: eps,
            base,
            a: m1 * c1 * c1 + i1 + m2 * l1 * l1,
            b: m2 * l1 * c2,
            d: m2 * c2 * c2 + i2,
            k1: (m1 * c1 + m2 * l1) * G_MPS2,
            k2: m2 * c2 * G_MPS2,
            h1: m1 * c1 + m2 * l1,
            h2: m2 * c2,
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
    hip_coulomb_nm: f64,
    knee_coulomb_nm: f64,
    coulomb_velocity_radps: f64,
    #[serde(skip_serializing_if = "BaseExcitation::is_still")]
    base: BaseExcitation,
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
    #[serde(skip)]
    h1: f64,
    #[serde(skip)]
    h2: f64,
}

/// The terms of the power balance `dE/dt`, W, at one instant (module docs):
/// `E` is the mechanical energy relative to the pivot.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PowerBalance {
    /// Hip drive `τ ω1`.
    pub drive_w: f64,
    /// Viscous damping `−b1 ω1² − b2 ωk²` (≤ 0).
    pub viscous_w: f64,
    /// Coulomb friction `−F1(ω1) ω1 − F2(ωk) ωk` (≤ 0).
    pub coulomb_w: f64,
    /// Work of the moving base `−(h1 ω1 P̈·y1 + h2 ω2 P̈·y2)`.
    pub base_w: f64,
}

impl PowerBalance {
    /// `dE/dt`, W: the sum of the terms.
    pub fn total_w(&self) -> f64 {
        self.drive_w + self.viscous_w + self.coulomb_w + self.base_w
    }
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
    /// Hip Coulomb friction `T1`, N·m.
    pub fn hip_coulomb_nm(&self) -> f64 {
        self.hip_coulomb_nm
    }
    /// Knee Coulomb friction `T2`, N·m.
    pub fn knee_coulomb_nm(&self) -> f64 {
        self.knee_coulomb_nm
    }
    /// Regularisation velocity `ω_ε` of the Coulomb friction, rad/s.
    pub fn coulomb_velocity_radps(&self) -> f64 {
        self.coulomb_velocity_radps
    }
    /// The pivot's prescribed motion.
    pub fn base(&self) -> &BaseExcitation {
        &self.base
    }
    /// The regularised Coulomb torques `(F1(θ̇1), F2(θ̇2 − θ̇1))`, N·m, with the
    /// sign of the rate they oppose.
    pub fn coulomb_torques_nm(&self, state: &PendulumState) -> (f64, f64) {
        let (w1, w2) = (state.omega1_radps, state.omega2_radps);
        let f = |t: f64, w: f64| {
            if t == 0.0 {
                0.0
            } else {
                t * (w / self.coulomb_velocity_radps).tanh()
            }
        };
        (f(self.hip_coulomb_nm, w1), f(self.knee_coulomb_nm, w2 - w1))
    }

    /// An upper bound on the fastest rate, 1/s, at which the joint losses act:
    /// with the linearised loss coefficients `C1 = b1 + T1/ω_ε` (hip) and
    /// `C2 = b2 + T2/ω_ε` (knee), the eigenvalues of `M⁻¹C` are at most
    /// `C1 eₕᵀM⁻¹eₕ + C2 eₖᵀM⁻¹eₖ` (`eₕ = (1, 0)`, `eₖ = (−1, 1)`), bounded over
    /// every pose by `(C1 d + C2 (a + d + 2b)) / (ad − b²)`. The integration
    /// step must resolve it.
    pub fn fastest_damping_rate_per_s(&self) -> f64 {
        let eps = self.coulomb_velocity_radps;
        let c1 = self.hip_damping_nms + self.hip_coulomb_nm / eps;
        let c2 = self.knee_damping_nms + self.knee_coulomb_nm / eps;
        let det = self.a * self.d - self.b * self.b;
        (c1 * self.d + c2 * (self.a + self.d + 2.0 * self.b)) / det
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
    /// rates of `state` (its accelerations are ignored) under hip torque
    /// `hip_torque_nm`, the pivot still.
    pub fn accelerations(&self, state: &PendulumState, hip_torque_nm: f64) -> (f64, f64) {
        self.accelerations_on_moving_base(state, hip_torque_nm, [0.0, 0.0])
    }

    /// Angular accelerations `(θ̈1, θ̈2)`, rad/s², as [`Dynamics::accelerations`]
    /// with the pivot accelerating at `pivot_accel_mps2 = (ẍ, ÿ)`.
    pub fn accelerations_on_moving_base(
        &self,
        state: &PendulumState,
        hip_torque_nm: f64,
        pivot_accel_mps2: [f64; 2],
    ) -> (f64, f64) {
        self.accelerations_with_trig(state, hip_torque_nm, pivot_accel_mps2, &BarTrig::of(state))
    }

    /// [`accelerations_on_moving_base`](Self::accelerations_on_moving_base)
    /// with the angles' sines and cosines given (`trig` must be
    /// `BarTrig::of(state)`): the simulator computes them once per
    /// evaluation and hands the same to the forward model.
    pub fn accelerations_with_trig(
        &self,
        state: &PendulumState,
        hip_torque_nm: f64,
        pivot_accel_mps2: [f64; 2],
        trig: &BarTrig,
    ) -> (f64, f64) {
        let (w1, w2) = (state.omega1_radps, state.omega2_radps);
        // One sin_cos per angle (shared); Δ = θ1 − θ2 from the difference formulas.
        let (s1, c1) = trig.theta1;
        let (s2, c2) = trig.theta2;
        let (s_delta, c_delta) = (s1 * c2 - c1 * s2, c1 * c2 + s1 * s2);
        let knee = self.knee_damping_nms * (w2 - w1);
        let mut rhs1 = hip_torque_nm - self.hip_damping_nms * w1 + knee
            - self.b * s_delta * w2 * w2
            - self.k1 * s1;
        let mut rhs2 = -knee + self.b * s_delta * w1 * w1 - self.k2 * s2;
        if self.hip_coulomb_nm != 0.0 || self.knee_coulomb_nm != 0.0 {
            let (f1, f2) = self.coulomb_torques_nm(state);
            rhs1 += f2 - f1;
            rhs2 -= f2;
        }
        if pivot_accel_mps2 != [0.0, 0.0] {
            let [ax, ay] = pivot_accel_mps2;
            rhs1 -= self.h1 * (ax * c1 + ay * s1);
            rhs2 -= self.h2 * (ax * c2 + ay * s2);
        }
        let m12 = self.b * c_delta;
        let det = self.a * self.d - m12 * m12;
        (
            (self.d * rhs1 - m12 * rhs2) / det,
            (self.a * rhs2 - m12 * rhs1) / det,
        )
    }

    /// `state` with its accelerations replaced by the dynamics' under `hip_torque_nm`.
    pub fn with_accelerations(&self, state: &PendulumState, hip_torque_nm: f64) -> PendulumState {
        self.with_accelerations_on_moving_base(state, hip_torque_nm, [0.0, 0.0])
    }

    /// `state` with its accelerations replaced by the dynamics' under
    /// `hip_torque_nm` with the pivot accelerating at `pivot_accel_mps2`.
    pub fn with_accelerations_on_moving_base(
        &self,
        state: &PendulumState,
        hip_torque_nm: f64,
        pivot_accel_mps2: [f64; 2],
    ) -> PendulumState {
        let (alpha1_radps2, alpha2_radps2) =
            self.accelerations_on_moving_base(state, hip_torque_nm, pivot_accel_mps2);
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

    /// Rate of change of the energy, W, with the pivot still:
    /// `τ θ̇1 − b1 θ̇1² − b2 (θ̇2 − θ̇1)² − F1 θ̇1 − F2 (θ̇2 − θ̇1)`.
    pub fn power_w(&self, state: &PendulumState, hip_torque_nm: f64) -> f64 {
        self.power_balance(state, hip_torque_nm, [0.0, 0.0])
            .total_w()
    }

    /// The terms of `dE/dt` (module docs) with the pivot accelerating at
    /// `pivot_accel_mps2`; `E` is [`Dynamics::energy_j`], relative to the pivot.
    pub fn power_balance(
        &self,
        state: &PendulumState,
        hip_torque_nm: f64,
        pivot_accel_mps2: [f64; 2],
    ) -> PowerBalance {
        let (w1, w2) = (state.omega1_radps, state.omega2_radps);
        let wk = w2 - w1;
        let (f1, f2) = self.coulomb_torques_nm(state);
        let [ax, ay] = pivot_accel_mps2;
        let (s1, c1) = state.theta1_rad.sin_cos();
        let (s2, c2) = state.theta2_rad.sin_cos();
        PowerBalance {
            drive_w: hip_torque_nm * w1,
            viscous_w: -self.hip_damping_nms * w1 * w1 - self.knee_damping_nms * wk * wk,
            coulomb_w: -f1 * w1 - f2 * wk,
            base_w: -(self.h1 * w1 * (ax * c1 + ay * s1) + self.h2 * w2 * (ax * c2 + ay * s2)),
        }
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
        // equations, each bar's centre of mass accelerates as the sum of the
        // forces on it says (which gives the knee and hip forces), and its
        // angular acceleration as the moments about its centre of mass say.
        // Every acceleration is absolute (the pivot's included); viscous and
        // Coulomb torques act at the joints. Once with a fixed pivot and no
        // dry friction, once with both.
        let (m1, m2, c1, c2, i1, i2, l1) = (1.3, 0.7, 0.17, 0.23, 0.021, 0.009, 0.40);
        let (b1, b2) = (0.05, 0.08);
        let base_spec = DynamicsSpec {
            upper_mass_kg: Some(m1),
            lower_mass_kg: Some(m2),
            upper_com_m: Some(c1),
            lower_com_m: Some(c2),
            upper_inertia_kgm2: Some(i1),
            lower_inertia_kgm2: Some(i2),
            hip_damping_nms: Some(b1),
            knee_damping_nms: Some(b2),
            ..Default::default()
        };
        // (hip T1, knee T2, ω_ε, pivot acceleration range, seed, tolerance)
        let cases = [
            (0.0, 0.0, 1.0, 0.0, 7, 1e-12),
            (0.3, 0.2, 0.5, 20.0, 8, 1e-11),
        ];
        let gravity = Vector2::new(0.0, -G_MPS2);
        for (t1, t2, eps, pivot_range, seed, tol) in cases {
            let dy = DynamicsSpec {
                hip_coulomb_nm: Some(t1),
                knee_coulomb_nm: Some(t2),
                coulomb_velocity_radps: Some(eps),
                ..base_spec
            }
            .resolve(&Geometry::nominal())
            .unwrap();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..200 {
                let s = state(
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-3.0..3.0),
                    rng.random_range(-6.0..6.0),
                    rng.random_range(-6.0..6.0),
                );
                let tau = rng.random_range(-5.0..5.0);
                let pivot = if pivot_range > 0.0 {
                    Vector2::new(
                        rng.random_range(-pivot_range..pivot_range),
                        rng.random_range(-pivot_range..pivot_range),
                    )
                } else {
                    Vector2::zeros()
                };
                let (al1, al2) = dy.accelerations_on_moving_base(&s, tau, [pivot.x, pivot.y]);
                let u = |t: f64| Vector2::new(t.sin(), -t.cos());
                let y = |t: f64| Vector2::new(t.cos(), t.sin());
                let (u1, u2, y1, y2) = (
                    u(s.theta1_rad),
                    u(s.theta2_rad),
                    y(s.theta1_rad),
                    y(s.theta2_rad),
                );
                let (w1, w2) = (s.omega1_radps, s.omega2_radps);
                let acc1 = pivot + c1 * (al1 * y1 - w1 * w1 * u1);
                let knee_accel = pivot + l1 * (al1 * y1 - w1 * w1 * u1);
                let acc2 = knee_accel + c2 * (al2 * y2 - w2 * w2 * u2);
                // Joint torques on the lower bar at the knee, the reaction on
                // the upper bar; hip torques on the upper bar.
                let knee_torque = -b2 * (w2 - w1) - t2 * ((w2 - w1) / eps).tanh();
                let hip_torque = tau - b1 * w1 - t1 * (w1 / eps).tanh();
                let f_knee = m2 * (acc2 - gravity); // on the lower bar, from the upper
                let f_hip = m1 * (acc1 - gravity) + f_knee; // on the upper bar, from the pivot
                let lower = i2 * al2 - (cross(-c2 * u2, f_knee) + knee_torque);
                let upper = i1 * al1
                    - (hip_torque - knee_torque
                        + cross(-c1 * u1, f_hip)
                        + cross((l1 - c1) * u1, -f_knee));
                assert!(
                    lower.abs() < tol && upper.abs() < tol,
                    "residuals {lower} {upper}"
                );
                if pivot_range == 0.0 {
                    assert_eq!((al1, al2), dy.accelerations(&s, tau));
                }
            }
        }
    }

    /// RK4 of the rig from `s` over `n` steps of `h` from t = 0 under hip
    /// torque `tau(t, state)`, the pivot moving as the dynamics' base; calls
    /// `visit(t, state)` at the start and after every step.
    fn trajectory(
        dy: &Dynamics,
        mut s: PendulumState,
        h: f64,
        n: usize,
        tau: impl Fn(f64, &PendulumState) -> f64,
        mut visit: impl FnMut(f64, &PendulumState),
    ) {
        visit(0.0, &s);
        for k in 0..n {
            let t = k as f64 * h;
            let y = [s.theta1_rad, s.theta2_rad, s.omega1_radps, s.omega2_radps];
            let y = crate::ode::rk4_step(t, &y, h, |t, y| {
                let js = joint_state(y);
                let (a1, a2) =
                    dy.accelerations_on_moving_base(&js, tau(t, &js), dy.base().at(t).accel_mps2);
                [y[2], y[3], a1, a2]
            });
            s = joint_state(&y);
            visit(t + h, &s);
        }
    }

    /// The energy change along [`trajectory`] and the power balance's
    /// trapezoidal integral beside it, with the integral of each term.
    fn integrate_power(
        dy: &Dynamics,
        s: PendulumState,
        h: f64,
        n: usize,
        tau: impl Fn(f64, &PendulumState) -> f64,
    ) -> (f64, f64, PowerBalance) {
        let mut terms = PowerBalance::default();
        let (mut e0, mut e1) = (0.0, 0.0);
        let mut prev: Option<PowerBalance> = None;
        trajectory(dy, s, h, n, &tau, |t, s| {
            let p = dy.power_balance(s, tau(t, s), dy.base().at(t).accel_mps2);
            match prev {
                Some(q) => {
                    terms.drive_w += 0.5 * h * (p.drive_w + q.drive_w);
                    terms.viscous_w += 0.5 * h * (p.viscous_w + q.viscous_w);
                    terms.coulomb_w += 0.5 * h * (p.coulomb_w + q.coulomb_w);
                    terms.base_w += 0.5 * h * (p.base_w + q.base_w);
                }
                None => e0 = dy.energy_j(s),
            }
            e1 = dy.energy_j(s);
            prev = Some(p);
        });
        (e1 - e0, terms.total_w(), terms)
    }

    #[test]
    fn power_balance_holds_with_each_term() {
        let g = Geometry::nominal();
        let s0 = state(0.5, 0.2, 1.0, -2.0);
        let h = 1e-4;
        let n = 30_000;
        let base = BaseExcitation {
            x_amplitude_m: 0.02,
            x_frequency_hz: 1.7,
            x_phase_rad: 0.3,
            y_amplitude_m: 0.015,
            y_frequency_hz: 2.3,
            y_phase_rad: -1.0,
        };
        let cases: [(&str, DynamicsSpec, bool); 5] = [
            ("viscous", DynamicsSpec::default(), false),
            (
                "coulomb",
                DynamicsSpec {
                    hip_coulomb_nm: Some(0.02),
                    knee_coulomb_nm: Some(0.015),
                    coulomb_velocity_radps: Some(0.05),
                    ..DynamicsSpec::undamped()
                },
                false,
            ),
            ("torque", DynamicsSpec::undamped(), true),
            (
                "base",
                DynamicsSpec {
                    base: Some(base),
                    ..DynamicsSpec::undamped()
                },
                false,
            ),
            (
                "all",
                DynamicsSpec {
                    hip_coulomb_nm: Some(0.02),
                    knee_coulomb_nm: Some(0.015),
                    base: Some(base),
                    ..DynamicsSpec::default()
                },
                true,
            ),
        ];
        for (name, spec, driven) in cases {
            let dy = spec.resolve(&g).unwrap();
            let tau = |t: f64, _: &PendulumState| {
                if driven {
                    0.4 * (TAU * 0.9 * t).sin()
                } else {
                    0.0
                }
            };
            let (de, integral, terms) = integrate_power(&dy, s0, h, n, tau);
            // Every term that is on must matter, so the check is not vacuous.
            let on = [
                (terms.drive_w, driven),
                (terms.viscous_w, spec.hip_damping_nms != Some(0.0)),
                (terms.coulomb_w, spec.hip_coulomb_nm.is_some()),
                (terms.base_w, spec.base.is_some()),
            ];
            for (v, want_on) in on {
                assert_eq!(v.abs() > 1e-3, want_on, "{name}: term {v} J ({terms:?})");
            }
            assert!(terms.viscous_w <= 0.0 && terms.coulomb_w <= 0.0, "{name}");
            // The trapezoidal rule's error, O(h²), on the work done.
            let moved = terms.drive_w.abs()
                + terms.viscous_w.abs()
                + terms.coulomb_w.abs()
                + terms.base_w.abs();
            assert!(
                (de - integral).abs() < 1e-7 * (1.0 + moved),
                "{name}: ΔE {de} J vs ∫P dt {integral} J"
            );
        }
    }

    #[test]
    fn base_work_equals_the_pivot_force_times_its_velocity() {
        // Independent of the pivot-frame bookkeeping: in the inertial frame the
        // rig's energy (from the centres of mass' absolute velocities) changes
        // by the work of the pivot force F = M·a_G + M·g·Y on the moving pivot,
        // the drive and the losses.
        let base = BaseExcitation {
            x_amplitude_m: 0.03,
            x_frequency_hz: 1.1,
            x_phase_rad: 0.0,
            y_amplitude_m: 0.02,
            y_frequency_hz: 1.9,
            y_phase_rad: 0.5,
        };
        let dy = DynamicsSpec {
            base: Some(base),
            ..DynamicsSpec::undamped()
        }
        .resolve(&Geometry::nominal())
        .unwrap();
        let (m1, m2, c1, c2, i1, i2, l1) = (1.0, 1.0, 0.2, 0.2, 0.16 / 12.0, 0.16 / 12.0, 0.4);
        let u = |t: f64| Vector2::new(t.sin(), -t.cos());
        let yv = |t: f64| Vector2::new(t.cos(), t.sin());
        let inertial = |t: f64, s: &PendulumState| {
            let p = base.at(t);
            let pv = Vector2::new(p.velocity_mps[0], p.velocity_mps[1]);
            let pos = Vector2::new(p.position_m[0], p.position_m[1]);
            let (w1, w2) = (s.omega1_radps, s.omega2_radps);
            let v1 = pv + c1 * w1 * yv(s.theta1_rad);
            let v2 = pv + l1 * w1 * yv(s.theta1_rad) + c2 * w2 * yv(s.theta2_rad);
            let g1 = pos + c1 * u(s.theta1_rad);
            let g2 = pos + l1 * u(s.theta1_rad) + c2 * u(s.theta2_rad);
            0.5 * m1 * v1.norm_squared()
                + 0.5 * m2 * v2.norm_squared()
                + 0.5 * (i1 * w1 * w1 + i2 * w2 * w2)
                + G_MPS2 * (m1 * g1.y + m2 * g2.y)
        };
        let pivot_power = |t: f64, s: &PendulumState| {
            let p = base.at(t);
            let pa = Vector2::new(p.accel_mps2[0], p.accel_mps2[1]);
            let pv = Vector2::new(p.velocity_mps[0], p.velocity_mps[1]);
            let s = dy.with_accelerations_on_moving_base(s, 0.0, p.accel_mps2);
            let (w1, w2) = (s.omega1_radps, s.omega2_radps);
            let (a1, a2) = (s.alpha1_radps2, s.alpha2_radps2);
            let acc1 = pa + c1 * (a1 * yv(s.theta1_rad) - w1 * w1 * u(s.theta1_rad));
            let acc2 = pa
                + l1 * (a1 * yv(s.theta1_rad) - w1 * w1 * u(s.theta1_rad))
                + c2 * (a2 * yv(s.theta2_rad) - w2 * w2 * u(s.theta2_rad));
            let force = m1 * acc1 + m2 * acc2 + (m1 + m2) * Vector2::new(0.0, G_MPS2);
            force.dot(&pv)
        };
        let s0 = state(0.4, -0.3, 0.0, 1.0);
        let h = 1e-4;
        let e0 = inertial(0.0, &s0);
        let (mut work, mut prev, mut last) = (0.0, None::<f64>, s0);
        trajectory(
            &dy,
            s0,
            h,
            40_000,
            |_, _| 0.0,
            |t, s| {
                let p = pivot_power(t, s);
                if let Some(q) = prev {
                    work += 0.5 * h * (p + q);
                }
                prev = Some(p);
                last = *s;
            },
        );
        let de = inertial(4.0, &last) - e0;
        assert!(work.abs() > 0.01, "the base did no work: {work} J");
        assert!((de - work).abs() < 1e-6, "ΔE {de} J vs pivot work {work} J");
    }

    #[test]
    fn dry_friction_swing_decays_linearly_by_four_t_over_k_per_cycle() {
        // A lower bar of negligible mass leaves the upper bar a compound
        // pendulum of stiffness k = h1·g (small angles). With hip dry friction
        // T and nothing else, each half swing from A_n to −A_{n+1} loses
        // T·(A_n + A_{n+1}) of k(1 − cos A) energy: exactly,
        // k(cos A_{n+1} − cos A_n) = T(A_n + A_{n+1}), and for small swings
        // A_n − A_{n+1} = 2T/k.
        let (m1, c1, m2, l1) = (1.0, 0.2, 1e-7, 0.4);
        let spec = DynamicsSpec {
            lower_mass_kg: Some(m2),
            lower_inertia_kgm2: Some(m2 * 0.16 / 12.0),
            hip_coulomb_nm: Some(0.004),
            coulomb_velocity_radps: Some(1e-3),
            ..DynamicsSpec::undamped()
        };
        let dy = spec.resolve(&Geometry::nominal()).unwrap();
        let k = (m1 * c1 + m2 * l1) * G_MPS2;
        let t_c = 0.004;
        let want_step = 2.0 * t_c / k;
        let mut s = state(0.1, 0.1, 0.0, 0.0);
        let h = 2e-4;
        // Turning points of θ1: where θ̇1 changes sign, interpolated.
        let mut peaks = vec![0.1];
        let mut prev = s;
        for _ in 0..100_000 {
            s = dy.step_rk4(&s, h, 0.0);
            if prev.omega1_radps.signum() != s.omega1_radps.signum() && prev.omega1_radps != 0.0 {
                // θ at θ̇ = 0 by the parabola through the two samples.
                let w0 = prev.omega1_radps;
                let a = prev.alpha1_radps2;
                peaks.push((prev.theta1_rad - 0.5 * w0 * w0 / a).abs());
            }
            prev = s;
            if peaks.len() == 12 {
                break;
            }
        }
        assert_eq!(peaks.len(), 12, "{peaks:?}");
        for w in peaks.windows(2) {
            let (a0, a1) = (w[0], w[1]);
            // Exact energy relation (large-angle correction included).
            let exact_residual = k * (a1.cos() - a0.cos()) - t_c * (a0 + a1);
            assert!(
                exact_residual.abs() < 2e-4 * t_c * (a0 + a1),
                "{a0} → {a1}: residual {exact_residual} J"
            );
            // Small-angle formula: off by the large-angle term A²/6 (0.17 % at 0.1 rad).
            assert!(
                ((a0 - a1) / want_step - 1.0).abs() < 0.005,
                "{a0} → {a1}: step {} vs 2T/k = {want_step}",
                a0 - a1
            );
        }
        // Linear, not exponential: the last half-swing loses as much
        // amplitude as the first, though the amplitude has fallen by a third.
        let first = peaks[0] - peaks[1];
        let last = peaks[10] - peaks[11];
        assert!(peaks[11] < 0.7 * peaks[0]);
        assert!((last / first - 1.0).abs() < 0.005, "{first} vs {last}");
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
        let cases: [(DynamicsSpec, &str); 9] = [
            (
                DynamicsSpec {
                    hip_coulomb_nm: Some(-0.1),
                    ..Default::default()
                },
                "dynamics.hip_coulomb_nm",
            ),
            (
                DynamicsSpec {
                    knee_coulomb_nm: Some(f64::NAN),
                    ..Default::default()
                },
                "dynamics.knee_coulomb_nm",
            ),
            (
                DynamicsSpec {
                    coulomb_velocity_radps: Some(0.0),
                    ..Default::default()
                },
                "dynamics.coulomb_velocity_radps",
            ),
            (
                DynamicsSpec {
                    base: Some(BaseExcitation {
                        y_frequency_hz: -1.0,
                        ..Default::default()
                    }),
                    ..Default::default()
                },
                "dynamics.base.y_frequency_hz",
            ),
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
        let ok: DynamicsSpec = toml::from_str(
            "hip_coulomb_nm = 0.02\nknee_coulomb_nm = 0.01\ncoulomb_velocity_radps = 0.005\n[base]\nx_amplitude_m = 0.01\nx_frequency_hz = 2\ny_phase_rad = 0.5\n",
        )
        .unwrap();
        assert_eq!(ok.hip_coulomb_nm, Some(0.02));
        assert_eq!(ok.knee_coulomb_nm, Some(0.01));
        assert_eq!(ok.coulomb_velocity_radps, Some(0.005));
        let base = ok.base.unwrap();
        assert_eq!(
            (
                base.x_amplitude_m,
                base.x_frequency_hz,
                base.y_phase_rad,
                base.y_amplitude_m
            ),
            (0.01, 2.0, 0.5, 0.0)
        );
        let err = toml::from_str::<DynamicsSpec>("[base]\nz_amplitude_m = 0.01\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("z_amplitude_m"), "{err}");
    }

    #[test]
    fn base_excitation_derivatives_are_consistent() {
        let b = BaseExcitation {
            x_amplitude_m: 0.02,
            x_frequency_hz: 1.5,
            x_phase_rad: 0.4,
            y_amplitude_m: 0.01,
            y_frequency_hz: 3.0,
            y_phase_rad: -0.2,
        };
        let h = 1e-5;
        for i in 0..100 {
            let t = i as f64 * 0.037;
            let (m, p, q) = (b.at(t), b.at(t - h), b.at(t + h));
            for ax in 0..2 {
                let v = (q.position_m[ax] - p.position_m[ax]) / (2.0 * h);
                let a = (q.position_m[ax] - 2.0 * m.position_m[ax] + p.position_m[ax]) / (h * h);
                assert!((v - m.velocity_mps[ax]).abs() < 1e-8);
                assert!(
                    (a - m.accel_mps2[ax]).abs() < 1e-4,
                    "{a} {:?}",
                    m.accel_mps2
                );
            }
        }
        assert!(BaseExcitation::default().is_still());
        assert_eq!(BaseExcitation::default().at(1.0), PivotMotion::default());
    }
}
