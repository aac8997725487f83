//! What the sensors truly feel: the specific force along each channel's true
//! axis at its true site, when the rig departs from the estimator's model.
//!
//! [`estimator::forward::ideal_channels`] is the forward model the estimator
//! inverts: rigid bars in the plane, a fixed pivot, sites on the centre line at
//! the rig file's distances, axes exactly tangential and radial. The simulator
//! uses it unchanged while the board file and the rig file's `[dynamics.base]`
//! leave every departure at zero ([`SensorTruth::is_ideal`]), so a default
//! board gives the same samples, bit for bit, as before these departures
//! existed. Otherwise [`SensorTruth::channels`] computes the readings from the
//! positions of the sites in three dimensions, differentiated twice exactly
//! (forward-mode automatic differentiation, [`Jet`]).
//!
//! # Geometry in three dimensions
//!
//! Inertial X (horizontal) and Y (up) span the swing plane; `n = X × Y` is
//! out of it. Bar `i` at angle `θi` has `u_i = (sin θi, −cos θi, 0)` and
//! `y_i = (cos θi, sin θi, 0)`. Its out-of-plane motion ([`BarTilt`]) turns it
//! first by the abduction `α(t)` about `y_i` through its proximal joint, then
//! by the axial rotation `ρ(t)` about its own long axis:
//!
//! ```text
//! u_b = cos α u_i + sin α n                    (the bar's long axis, radial)
//! n'  = cos α n − sin α u_i
//! y_b = cos ρ y_i + sin ρ n'                   (the tangential axis)
//! ```
//!
//! The pivot is at `P(t)` ([`crate::BaseExcitation`]), the knee at
//! `K = P + L1 u_b1`. A site at true distance `s + e` from the knee
//! (`distance_error` `e`), off the centre line by `q` (`offset`) along the
//! tangential axis and displaced along the bar by `d(t)` (vibration and bursts)
//! is at
//!
//! ```text
//! upper bar:  p = P + (L1 − (s + e) + d) u_b1 + q y_b1
//! lower bar:  p = K + (s + e + Δ(ψ) + d) u_b2 + q y_b2,   Δ(ψ) = c ψ²
//! ```
//!
//! (`Δ` the knee's sliding centre of rotation, [`crate::board::KneeModel`]) and feels the
//! specific force `f = p̈ + g Y`. A channel reads `f·e` on its true axis:
//! tangential `e = cos γ y_b − sin γ u_b`, radial `e = cos γ u_b + sin γ y_b`
//! (the nominal axis turned counter-clockwise by the misalignment `γ` in the
//! bar's sensor plane).
//!
//! # What each departure adds (planar cases, by hand)
//!
//! * A still pivot accelerating at `P̈` adds `P̈·y_i` to a tangential and
//!   `P̈·u_i` to a radial reading ([`channels_with_pivot`]).
//! * An offset `q` on a rigid bar: `d²(q y_i)/dt² = q(−θ̈ u_i − θ̇² y_i)`, so
//!   the tangential reading gains `−q θ̇²` and the radial `−q θ̈`.
//! * A displacement `d(t)` along the bar: `d̈` on the radial reading, the
//!   Coriolis term `2 ḋ θ̇` on the tangential, and the rigid-body terms of the
//!   site's new distance (`d θ̈` tangential, `−d θ̇²` radial). For the
//!   vibration `d = A sin(2πνt + φ)`, `d̈ = −A(2πν)² sin(2πνt + φ)`: 8.9 m/s²
//!   of amplitude for the paper's 1 mm at 15 Hz.
//! * Misalignment `γ` on a bar reading `(t, r)`: tangential
//!   `t cos γ − r sin γ`, radial `r cos γ + t sin γ`.
//! * A constant abduction `α` of a bar: its radial axis leaves the plane, the
//!   radial reading becomes `cos α (f·u_i) + sin α (f·n)` — scaled by `cos α`
//!   and picking up the out-of-plane component (the paper's eq. 14), which
//!   the out-of-plane motion itself produces when `α` or `ρ` change in time.
//!
//! The truth the simulator reports stays the planar state (`θ1`, `θ2` and
//! their rates, from the planar dynamics); the departures are kinematic and do
//! not feed back into the dynamics.

use std::f64::consts::TAU;
use std::ops::{Add, Mul, Sub};

use estimator::forward::{body_axes, ideal_channels, ideal_channels_with, BarTrig};
use estimator::{channel_layout, Axis, Bar, Geometry, PendulumState, Site, G_MPS2, N_CHANNELS};

use crate::board::{BarTilt, BoardModel, BoardModelError, ImpactModel, SiteModel};
use crate::dynamics::{BaseExcitation, PivotMotion};

/// A value with its first and second time derivatives, for exact
/// accelerations of composed motions (forward-mode automatic differentiation
/// to second order).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Jet {
    /// Value.
    pub v: f64,
    /// First derivative.
    pub d: f64,
    /// Second derivative.
    pub dd: f64,
}

impl Jet {
    /// A jet from its value and derivatives.
    pub const fn new(v: f64, d: f64, dd: f64) -> Self {
        Self { v, d, dd }
    }

    /// A constant.
    pub const fn constant(v: f64) -> Self {
        Self { v, d: 0.0, dd: 0.0 }
    }

    /// `(sin, cos)` of the jet, from one `sin_cos` of its value.
    pub fn sin_cos(self) -> (Self, Self) {
        let (s, c) = self.v.sin_cos();
        (
            Self::new(s, c * self.d, c * self.dd - s * self.d * self.d),
            Self::new(c, -s * self.d, -s * self.dd - c * self.d * self.d),
        )
    }

    /// `sin` of the jet.
    pub fn sin(self) -> Self {
        self.sin_cos().0
    }

    /// `cos` of the jet.
    pub fn cos(self) -> Self {
        self.sin_cos().1
    }

    /// `exp` of the jet.
    pub fn exp(self) -> Self {
        let e = self.v.exp();
        Self::new(e, e * self.d, e * (self.dd + self.d * self.d))
    }

    /// `A sin(2π f t + φ)` as a jet in `t`.
    pub fn sine(amplitude: f64, frequency_hz: f64, phase_rad: f64, t_s: f64) -> Self {
        let w = TAU * frequency_hz;
        Self::new(w * t_s + phase_rad, w, 0.0).sin() * amplitude
    }
}

impl Add for Jet {
    type Output = Jet;
    fn add(self, o: Jet) -> Jet {
        Jet::new(self.v + o.v, self.d + o.d, self.dd + o.dd)
    }
}

impl Sub for Jet {
    type Output = Jet;
    fn sub(self, o: Jet) -> Jet {
        Jet::new(self.v - o.v, self.d - o.d, self.dd - o.dd)
    }
}

impl Mul for Jet {
    type Output = Jet;
    fn mul(self, o: Jet) -> Jet {
        Jet::new(
            self.v * o.v,
            self.d * o.v + self.v * o.d,
            self.dd * o.v + 2.0 * self.d * o.d + self.v * o.dd,
        )
    }
}

impl Mul<f64> for Jet {
    type Output = Jet;
    fn mul(self, k: f64) -> Jet {
        Jet::new(self.v * k, self.d * k, self.dd * k)
    }
}

/// A vector in three dimensions whose components are jets.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct V3([Jet; 3]);

impl V3 {
    fn scale(self, k: Jet) -> V3 {
        V3(self.0.map(|c| c * k))
    }
    fn value(&self) -> [f64; 3] {
        self.0.map(|c| c.v)
    }
    fn second(&self) -> [f64; 3] {
        self.0.map(|c| c.dd)
    }
}

impl Add for V3 {
    type Output = V3;
    fn add(self, o: V3) -> V3 {
        V3([self.0[0] + o.0[0], self.0[1] + o.0[1], self.0[2] + o.0[2]])
    }
}

fn dot(a: &[f64; 3], b: &[f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// The eight ideal channels with the pivot accelerating at `pivot_accel_mps2`:
/// [`ideal_channels`] plus `P̈` on each axis (every point of the rig shares
/// the pivot's acceleration; the relative motion is unchanged). The forward
/// model of a rig on a moving base, in closed form.
pub fn channels_with_pivot(
    geometry: &Geometry,
    state: &PendulumState,
    pivot_accel_mps2: [f64; 2],
) -> [f64; N_CHANNELS] {
    let mut out = ideal_channels(geometry, state);
    let [ax, ay] = pivot_accel_mps2;
    for (i, o) in out.iter_mut().enumerate() {
        if let Some((site, axis)) = channel_layout(i) {
            let theta = match site.bar() {
                Bar::Upper => state.theta1_rad,
                Bar::Lower => state.theta2_rad,
            };
            let (y, z) = body_axes(theta);
            let e = match axis {
                Axis::Tangential => y,
                Axis::Radial => z,
            };
            *o += ax * e.x + ay * e.y;
        }
    }
    out
}

/// Peak of the burst envelope `(s/τ)e^(1 − s/τ)` is 1 at `s = τ`; past `40τ`
/// it is below 1e-15 and the burst is dropped.
const BURST_SPAN_DECAYS: f64 = 40.0;

/// The sensors' true mounting and the model violations, resolved against a
/// geometry: what [`SensorTruth::channels`] needs at every instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorTruth {
    upper_length_m: f64,
    /// True distance of each site from the knee, m.
    distance_m: [f64; 4],
    sites: [SiteModel; 4],
    /// `(sin γ, cos γ)` of each channel's misalignment `γ`.
    misalignment_sin_cos: [(f64, f64); N_CHANNELS],
    upper: BarTilt,
    lower: BarTilt,
    slide_m_per_rad2: f64,
    impacts: ImpactModel,
    base: BaseExcitation,
    ideal: bool,
}

impl SensorTruth {
    /// The truth for `board` on `geometry` with the pivot moving as `base`.
    /// Refuses a distance error that takes a site off its bar (or past the
    /// knee).
    pub fn new(
        geometry: &Geometry,
        board: &BoardModel,
        base: &BaseExcitation,
    ) -> Result<Self, BoardModelError> {
        let mut distance_m = [0.0; 4];
        for (i, site) in Site::ALL.into_iter().enumerate() {
            let s = geometry.site_distance_m(site) + board.sites[i].distance_error_m;
            let length = match site.bar() {
                Bar::Upper => geometry.upper_length_m(),
                Bar::Lower => geometry.lower_length_m(),
            };
            if !(s > 0.0 && s <= length) {
                return Err(BoardModelError::Invalid {
                    key: format!("sites.s{}.distance_error", i + 1),
                    value: board.sites[i].distance_error_m,
                    reason: "takes the true site off its bar (the distance from the knee must stay in (0, bar length])",
                });
            }
            distance_m[i] = s;
        }
        let misalignment_rad = board.channels.map(|c| c.misalignment_rad);
        let ideal = board.sites.iter().all(|s| *s == SiteModel::default())
            && misalignment_rad.iter().all(|&g| g == 0.0)
            && board.out_of_plane.upper.is_planar()
            && board.out_of_plane.lower.is_planar()
            && board.knee.slide_coefficient_m_per_rad2 == 0.0
            && base.is_still();
        Ok(Self {
            upper_length_m: geometry.upper_length_m(),
            distance_m,
            sites: board.sites,
            misalignment_sin_cos: misalignment_rad.map(f64::sin_cos),
            upper: board.out_of_plane.upper,
            lower: board.out_of_plane.lower,
            slide_m_per_rad2: board.knee.slide_coefficient_m_per_rad2,
            impacts: board.impacts,
            base: *base,
            ideal,
        })
    }

    /// True when nothing departs from the estimator's model: the readings are
    /// [`ideal_channels`] exactly.
    pub fn is_ideal(&self) -> bool {
        self.ideal
    }

    /// Fastest rate of any prescribed motion here, rad/s (vibrations, bursts,
    /// out-of-plane motion, the base): the integration step must resolve it.
    pub fn fastest_rate_per_s(&self) -> f64 {
        let mut w: f64 = self.base.max_angular_frequency_radps();
        for s in &self.sites {
            if s.vibration_amplitude_m != 0.0 {
                w = w.max(TAU * s.vibration_frequency_hz);
            }
            if s.burst_amplitude_m != 0.0 && self.impacts.first_s.is_some() {
                w = w.max(TAU * s.burst_frequency_hz + 1.0 / s.burst_decay_s);
            }
        }
        for t in [&self.upper, &self.lower] {
            if !t.is_planar() {
                w = w.max(TAU * t.frequency_hz);
            }
        }
        w
    }

    /// The eight channels' true specific forces, m/s², at true time `t_s` and
    /// planar state `state` (angles, rates and accelerations).
    pub fn channels(
        &self,
        geometry: &Geometry,
        state: &PendulumState,
        t_s: f64,
    ) -> [f64; N_CHANNELS] {
        self.channels_with(geometry, state, t_s, &BarTrig::of(state))
    }

    /// [`channels`](Self::channels) with the angles' sines and cosines given
    /// (`trig` must be `BarTrig::of(state)`); the ideal rig then takes no
    /// trigonometry of its own.
    pub fn channels_with(
        &self,
        geometry: &Geometry,
        state: &PendulumState,
        t_s: f64,
        trig: &BarTrig,
    ) -> [f64; N_CHANNELS] {
        if self.ideal {
            return ideal_channels_with(geometry, state, trig);
        }
        let pivot = self.base.at(t_s);
        let th1 = Jet::new(state.theta1_rad, state.omega1_radps, state.alpha1_radps2);
        let th2 = Jet::new(state.theta2_rad, state.omega2_radps, state.alpha2_radps2);
        let upper = bar_frame(th1, &self.upper, t_s);
        let lower = bar_frame(th2, &self.lower, t_s);
        let p = pivot_jet(&pivot);
        let knee = p + upper.u.scale(Jet::constant(self.upper_length_m));
        let psi = th2 - th1;
        let slide = psi * psi * self.slide_m_per_rad2;
        let mut out = [0.0; N_CHANNELS];
        for (i, site) in Site::ALL.into_iter().enumerate() {
            let m = &self.sites[i];
            let d = self.displacement(m, t_s);
            let (origin, frame, along) = match site.bar() {
                Bar::Upper => (
                    p,
                    &upper,
                    d + Jet::constant(self.upper_length_m - self.distance_m[i]),
                ),
                Bar::Lower => (knee, &lower, d + slide + Jet::constant(self.distance_m[i])),
            };
            let pos = origin + frame.u.scale(along) + frame.y.scale(Jet::constant(m.offset_m));
            let mut f = pos.second();
            f[1] += G_MPS2;
            let (yb, ub) = (frame.y.value(), frame.u.value());
            let (ct, cr) = site.channels();
            for (ch, axis) in [(ct, Axis::Tangential), (cr, Axis::Radial)] {
                let Some(o) = out.get_mut(ch) else { continue };
                let (sg, cg) = self.misalignment_sin_cos[ch];
                let e: [f64; 3] = match axis {
                    Axis::Tangential => std::array::from_fn(|k| cg * yb[k] - sg * ub[k]),
                    Axis::Radial => std::array::from_fn(|k| cg * ub[k] + sg * yb[k]),
                };
                *o = dot(&f, &e);
            }
        }
        out
    }

    /// The site's displacement along its bar at `t_s`: vibration plus the
    /// bursts of every impact within reach.
    fn displacement(&self, m: &SiteModel, t_s: f64) -> Jet {
        let mut d = Jet::default();
        if m.vibration_amplitude_m != 0.0 {
            d = Jet::sine(
                m.vibration_amplitude_m,
                m.vibration_frequency_hz,
                m.vibration_phase_rad,
                t_s,
            );
        }
        if m.burst_amplitude_m != 0.0 && m.burst_decay_s > 0.0 {
            let tau = m.burst_decay_s;
            let w = TAU * m.burst_frequency_hz;
            for t_j in self
                .impacts
                .times_between(t_s - BURST_SPAN_DECAYS * tau, t_s)
            {
                let s = Jet::new(t_s - t_j, 1.0, 0.0);
                let envelope = s * (Jet::constant(1.0) - s * (1.0 / tau)).exp() * (1.0 / tau);
                d = d + envelope * (s * w).sin() * m.burst_amplitude_m;
            }
        }
        d
    }
}

/// A bar's long axis `u_b` and tangential axis `y_b` as jets.
struct Frame {
    u: V3,
    y: V3,
}

fn bar_frame(theta: Jet, tilt: &BarTilt, t_s: f64) -> Frame {
    let (s, c) = theta.sin_cos();
    let zero = Jet::default();
    let u = V3([s, zero - c, zero]);
    let y = V3([c, s, zero]);
    if tilt.is_planar() {
        return Frame { u, y };
    }
    let n = V3([zero, zero, Jet::constant(1.0)]);
    let alpha = Jet::constant(tilt.abduction_rad)
        + Jet::sine(
            tilt.abduction_amplitude_rad,
            tilt.frequency_hz,
            tilt.abduction_phase_rad,
            t_s,
        );
    let rho = Jet::constant(tilt.rotation_rad)
        + Jet::sine(
            tilt.rotation_amplitude_rad,
            tilt.frequency_hz,
            tilt.rotation_phase_rad,
            t_s,
        );
    let (sa, ca) = alpha.sin_cos();
    let (sr, cr) = rho.sin_cos();
    let ub = u.scale(ca) + n.scale(sa);
    let n1 = n.scale(ca) + u.scale(zero - sa);
    let yb = y.scale(cr) + n1.scale(sr);
    Frame { u: ub, y: yb }
}

fn pivot_jet(p: &PivotMotion) -> V3 {
    V3([
        Jet::new(p.position_m[0], p.velocity_mps[0], p.accel_mps2[0]),
        Jet::new(p.position_m[1], p.velocity_mps[1], p.accel_mps2[1]),
        Jet::default(),
    ])
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::board::{KneeModel, OutOfPlaneModel};
    use rand::{Rng, SeedableRng};

    const G: f64 = G_MPS2;

    fn random_state(rng: &mut impl Rng) -> PendulumState {
        PendulumState {
            theta1_rad: rng.random_range(-2.0..2.0),
            theta2_rad: rng.random_range(-2.0..2.0),
            omega1_radps: rng.random_range(-4.0..4.0),
            omega2_radps: rng.random_range(-4.0..4.0),
            alpha1_radps2: rng.random_range(-20.0..20.0),
            alpha2_radps2: rng.random_range(-20.0..20.0),
        }
    }

    fn truth(board: &BoardModel) -> SensorTruth {
        SensorTruth::new(&Geometry::nominal(), board, &BaseExcitation::default()).unwrap()
    }

    /// The general (three-dimensional) path even where the ideal one applies.
    fn forced_general(board: &BoardModel, base: &BaseExcitation) -> SensorTruth {
        let mut t = SensorTruth::new(&Geometry::nominal(), board, base).unwrap();
        t.ideal = false;
        t
    }

    #[test]
    fn jets_differentiate_like_finite_differences() {
        // f(t) = exp(sin(2t)) · cos(t²) · 3, by central differences.
        let f = |t: f64| (2.0 * t).sin().exp() * (t * t).cos() * 3.0;
        let h = 1e-4;
        for i in 0..50 {
            let t = -1.0 + i as f64 * 0.043;
            let x = Jet::new(t, 1.0, 0.0);
            let j = ((x * 2.0).sin().exp() * (x * x).cos()) * 3.0;
            let d = (f(t + h) - f(t - h)) / (2.0 * h);
            let dd = (f(t + h) - 2.0 * f(t) + f(t - h)) / (h * h);
            assert!((j.v - f(t)).abs() < 1e-14);
            assert!((j.d - d).abs() < 1e-6, "{} vs {d}", j.d);
            assert!((j.dd - dd).abs() < 1e-4, "{} vs {dd}", j.dd);
        }
    }

    #[test]
    fn general_path_reduces_to_the_ideal_forward_model() {
        let t = forced_general(&BoardModel::default(), &BaseExcitation::default());
        let g = Geometry::nominal();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..500 {
            let s = random_state(&mut rng);
            let (a, b) = (t.channels(&g, &s, 0.3), ideal_channels(&g, &s));
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-12, "{a:?} vs {b:?}");
            }
        }
        assert!(truth(&BoardModel::default()).is_ideal());
    }

    #[test]
    fn moving_pivot_adds_its_acceleration_on_every_axis() {
        // By hand, hanging at rest: tangential y = (1, 0) reads ẍ, radial
        // z = (0, −1) reads −(g + ÿ).
        let g = Geometry::nominal();
        let rest = PendulumState::default();
        let f = channels_with_pivot(&g, &rest, [0.7, -1.3]);
        assert_eq!(
            f,
            [
                0.7,
                0.7,
                -(G - 1.3),
                -(G - 1.3),
                0.7,
                0.7,
                -(G - 1.3),
                -(G - 1.3)
            ]
        );
        // The three-dimensional path agrees with the closed form anywhere.
        let base = BaseExcitation {
            x_amplitude_m: 0.02,
            x_frequency_hz: 2.0,
            x_phase_rad: 0.1,
            y_amplitude_m: 0.01,
            y_frequency_hz: 3.0,
            y_phase_rad: 0.0,
        };
        let t = SensorTruth::new(&g, &BoardModel::default(), &base).unwrap();
        assert!(!t.is_ideal());
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        for k in 0..200 {
            let s = random_state(&mut rng);
            let time = k as f64 * 0.013;
            let a = t.channels(&g, &s, time);
            let b = channels_with_pivot(&g, &s, base.at(time).accel_mps2);
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-11);
            }
        }
    }

    #[test]
    fn offset_adds_the_lateral_points_rigid_body_terms() {
        // q along y_i on a rigid bar: tangential −q θ̇², radial −q θ̈.
        let mut board = BoardModel::default();
        let q = [0.004, -0.002, 0.003, 0.005];
        for (s, q) in board.sites.iter_mut().zip(q) {
            s.offset_m = q;
        }
        let t = truth(&board);
        let g = Geometry::nominal();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for _ in 0..200 {
            let s = random_state(&mut rng);
            let (a, b) = (t.channels(&g, &s, 0.0), ideal_channels(&g, &s));
            for site in Site::ALL {
                let qi = q[site as usize];
                let (w, al) = match site.bar() {
                    Bar::Upper => (s.omega1_radps, s.alpha1_radps2),
                    Bar::Lower => (s.omega2_radps, s.alpha2_radps2),
                };
                let (ct, cr) = site.channels();
                assert!((a[ct] - b[ct] - (-qi * w * w)).abs() < 1e-12);
                assert!((a[cr] - b[cr] - (-qi * al)).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn distance_error_reads_the_true_geometry() {
        // The readings are those of a rig whose sites are where they truly are.
        let e = [0.003, -0.004, 0.002, -0.001];
        let mut board = BoardModel::default();
        for (s, e) in board.sites.iter_mut().zip(e) {
            s.distance_error_m = e;
        }
        let nominal = Geometry::nominal();
        let true_geometry =
            Geometry::new(0.4, 0.4, 0.1 + e[0], 0.3 + e[1], 0.1 + e[2], 0.3 + e[3]).unwrap();
        let t = truth(&board);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        for _ in 0..200 {
            let s = random_state(&mut rng);
            let (a, b) = (
                t.channels(&nominal, &s, 0.0),
                ideal_channels(&true_geometry, &s),
            );
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-12);
            }
        }
        // Off the bar is refused, naming the key.
        board.sites[3].distance_error_m = 0.2;
        let err = SensorTruth::new(&nominal, &board, &BaseExcitation::default()).unwrap_err();
        assert!(err.to_string().contains("sites.s4.distance_error"), "{err}");
    }

    #[test]
    fn misalignment_turns_each_axis_counter_clockwise() {
        let gam = [0.01, -0.02, 0.03, 0.015, -0.01, 0.025, -0.03, 0.005];
        let mut board = BoardModel::default();
        for (c, g) in board.channels.iter_mut().zip(gam) {
            c.misalignment_rad = g;
        }
        let t = truth(&board);
        let g = Geometry::nominal();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        for _ in 0..200 {
            let s = random_state(&mut rng);
            let (a, b) = (t.channels(&g, &s, 0.0), ideal_channels(&g, &s));
            for site in Site::ALL {
                let (ct, cr) = site.channels();
                let (tb, rb) = (b[ct], b[cr]);
                let want_t = tb * gam[ct].cos() - rb * gam[ct].sin();
                let want_r = rb * gam[cr].cos() + tb * gam[cr].sin();
                assert!((a[ct] - want_t).abs() < 1e-12 && (a[cr] - want_r).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn vibration_along_the_bar_adds_its_acceleration_to_the_radial_reading() {
        // The paper's 1 mm at 15 Hz on S3, hanging at rest: the radial
        // reading gains d̈ = −A(2πν)² sin(2πνt + φ) (8.88 m/s² of amplitude),
        // the tangential nothing.
        let (a_m, nu, phi) = (1e-3, 15.0, 0.4);
        let mut board = BoardModel::default();
        board.sites[2].vibration_amplitude_m = a_m;
        board.sites[2].vibration_frequency_hz = nu;
        board.sites[2].vibration_phase_rad = phi;
        let t = truth(&board);
        let g = Geometry::nominal();
        let w = TAU * nu;
        assert!((a_m * w * w - 8.883).abs() < 1e-3);
        let rest = PendulumState::default();
        let (ct, cr) = Site::S3.channels();
        for k in 0..100 {
            let time = k as f64 * 1.7e-3;
            let f = t.channels(&g, &rest, time);
            let want = -G - a_m * w * w * (w * time + phi).sin();
            assert!((f[cr] - want).abs() < 1e-12, "{} vs {want}", f[cr]);
            assert!(f[ct].abs() < 1e-12);
        }
        // In motion: the Coriolis 2ḋθ̇ and the moved site's d·θ̈ (tangential),
        // d̈ − d·θ̇² (radial), on top of the ideal readings.
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(6);
        for k in 0..200 {
            let s = random_state(&mut rng);
            let time = k as f64 * 3.1e-3;
            let (d, dd, ddd) = (
                a_m * (w * time + phi).sin(),
                a_m * w * (w * time + phi).cos(),
                -a_m * w * w * (w * time + phi).sin(),
            );
            let (a, b) = (t.channels(&g, &s, time), ideal_channels(&g, &s));
            let (w1, al1) = (s.omega1_radps, s.alpha1_radps2);
            assert!((a[ct] - b[ct] - (2.0 * dd * w1 + d * al1)).abs() < 1e-11);
            assert!((a[cr] - b[cr] - (ddd - d * w1 * w1)).abs() < 1e-11);
        }
    }

    #[test]
    fn bursts_ring_down_after_each_impact() {
        // Closed form Δr(s) = B (s/τ) e^(1 − s/τ) sin(2πν s), second
        // derivative by central differences here, hanging at rest on S1.
        let (b_m, nu, tau) = (5e-4, 40.0, 0.02);
        let mut board = BoardModel::default();
        board.sites[0].burst_amplitude_m = b_m;
        board.sites[0].burst_frequency_hz = nu;
        board.sites[0].burst_decay_s = tau;
        board.impacts = ImpactModel {
            first_s: Some(1.0),
            period_s: 0.05,
            count: 3,
        };
        let t = truth(&board);
        let g = Geometry::nominal();
        let shape = |s: f64| {
            if s < 0.0 {
                0.0
            } else {
                b_m * (s / tau) * (1.0 - s / tau).exp() * (TAU * nu * s).sin()
            }
        };
        let total = |time: f64| {
            (0..3)
                .map(|j| shape(time - 1.0 - 0.05 * j as f64))
                .sum::<f64>()
        };
        let h = 1e-6;
        let (_, cr) = Site::S1.channels();
        let rest = PendulumState::default();
        let mut peak: f64 = 0.0;
        for k in 0..2000 {
            let time = 0.9 + k as f64 * 7.7e-4;
            let want = -G + (total(time + h) - 2.0 * total(time) + total(time - h)) / (h * h);
            let got = t.channels(&g, &rest, time)[cr];
            // Away from the impact instants, where the acceleration jumps.
            let near = (0..3).any(|j| (time - 1.0 - 0.05 * j as f64).abs() < 2.0 * h);
            if !near {
                assert!((got - want).abs() < 1e-4, "t {time}: {got} vs {want}");
            }
            peak = peak.max((got + G).abs());
            if time < 1.0 {
                assert_eq!(got, -G);
            }
        }
        assert!(peak > 1.0, "the bursts must show: {peak}");
        assert_eq!(
            board.impacts.times_between(0.0, 10.0).collect::<Vec<_>>(),
            [1.0, 1.05, 1.1]
        );
    }

    #[test]
    fn sliding_knee_moves_the_lower_sites_with_psi() {
        // Δ(ψ) = cψ²: the lower sites gain, on top of the ideal readings,
        // tangential 2Δ̇θ̇2 + Δθ̈2 and radial Δ̈ − Δθ̇2², with Δ̇ = 2cψψ̇ and
        // Δ̈ = 2c(ψ̇² + ψψ̈); the upper sites nothing.
        let c = 0.01;
        let board = BoardModel {
            knee: KneeModel {
                slide_coefficient_m_per_rad2: c,
            },
            ..BoardModel::default()
        };
        let t = truth(&board);
        let g = Geometry::nominal();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        for _ in 0..200 {
            let s = random_state(&mut rng);
            let (psi, dpsi, ddpsi) = (
                s.theta2_rad - s.theta1_rad,
                s.omega2_radps - s.omega1_radps,
                s.alpha2_radps2 - s.alpha1_radps2,
            );
            let (d, dd, ddd) = (
                c * psi * psi,
                2.0 * c * psi * dpsi,
                2.0 * c * (dpsi * dpsi + psi * ddpsi),
            );
            let (a, b) = (t.channels(&g, &s, 0.0), ideal_channels(&g, &s));
            let (w2, al2) = (s.omega2_radps, s.alpha2_radps2);
            for site in [Site::S1, Site::S2] {
                let (ct, cr) = site.channels();
                assert!((a[ct] - b[ct] - (2.0 * dd * w2 + d * al2)).abs() < 1e-11);
                assert!((a[cr] - b[cr] - (ddd - d * w2 * w2)).abs() < 1e-11);
            }
            for site in [Site::S3, Site::S4] {
                let (ct, cr) = site.channels();
                assert!((a[ct] - b[ct]).abs() < 1e-12 && (a[cr] - b[cr]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn out_of_plane_tilt_scales_the_readings_and_adds_the_normal_component() {
        // The paper's worst case, 5° of abduction on the upper bar and 10° of
        // axial rotation on the lower, held still at a pose: only gravity,
        // g·Y. Upper radial axis cos α u + sin α n reads −g cos α cos θ1;
        // lower tangential axis cos ρ y + sin ρ n reads g cos ρ sin θ2.
        let (al, rho) = (5f64.to_radians(), 10f64.to_radians());
        let board = BoardModel {
            out_of_plane: OutOfPlaneModel {
                upper: BarTilt {
                    abduction_rad: al,
                    ..BarTilt::default()
                },
                lower: BarTilt {
                    rotation_rad: rho,
                    ..BarTilt::default()
                },
            },
            ..BoardModel::default()
        };
        let t = truth(&board);
        let g = Geometry::nominal();
        let (th1, th2) = (0.4, 0.9);
        let pose = PendulumState {
            theta1_rad: th1,
            theta2_rad: th2,
            ..PendulumState::default()
        };
        let f = t.channels(&g, &pose, 0.0);
        let want = [
            G * rho.cos() * th2.sin(),
            G * rho.cos() * th2.sin(),
            -G * th2.cos(),
            -G * th2.cos(),
            G * th1.sin(),
            G * th1.sin(),
            -G * al.cos() * th1.cos(),
            -G * al.cos() * th1.cos(),
        ];
        for (x, y) in f.iter().zip(&want) {
            assert!((x - y).abs() < 1e-12, "{f:?} vs {want:?}");
        }
        // Both on one bar: the rotation's tangential axis leans on the
        // abducted long axis, cos ρ y + sin ρ (cos α n − sin α u), so it reads
        // g cos ρ sin θ + g sin ρ sin α cos θ.
        let board = BoardModel {
            out_of_plane: OutOfPlaneModel {
                upper: BarTilt {
                    abduction_rad: al,
                    rotation_rad: rho,
                    ..BarTilt::default()
                },
                ..OutOfPlaneModel::default()
            },
            ..BoardModel::default()
        };
        let f = truth(&board).channels(&g, &pose, 0.0);
        let want_t = G * rho.cos() * th1.sin() + G * rho.sin() * al.sin() * th1.cos();
        assert!((f[4] - want_t).abs() < 1e-12, "{} vs {want_t}", f[4]);
        // An abduction that swings, hanging: the site at ℓ from the hip moves
        // on a circle out of the plane; its radial reading is −ℓα̇² − g cos α
        // and its tangential reading 0.
        let (a0, aa, fq) = (0.05, 0.1, 1.5);
        let board = BoardModel {
            out_of_plane: OutOfPlaneModel {
                upper: BarTilt {
                    abduction_rad: a0,
                    abduction_amplitude_rad: aa,
                    frequency_hz: fq,
                    ..BarTilt::default()
                },
                ..OutOfPlaneModel::default()
            },
            ..BoardModel::default()
        };
        let t = truth(&board);
        let w = TAU * fq;
        for k in 0..100 {
            let time = k as f64 * 0.011;
            let alpha = a0 + aa * (w * time).sin();
            let dalpha = aa * w * (w * time).cos();
            let f = t.channels(&g, &PendulumState::default(), time);
            for (site, ell) in [(Site::S3, 0.3), (Site::S4, 0.1)] {
                let (ct, cr) = site.channels();
                let want = -ell * dalpha * dalpha - G * alpha.cos();
                assert!((f[cr] - want).abs() < 1e-12, "{} vs {want}", f[cr]);
                assert!(f[ct].abs() < 1e-12);
            }
        }
    }
}
