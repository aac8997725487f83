//! The forward model: pendulum state → the eight ideal channel readings.
//!
//! Kinematics of two rigid bars in the vertical plane (ICD section 2): hip at
//! the origin, `u_i = (sin θi, −cos θi)`, tangential axis `y_i = (cos θi, sin θi)`
//! (`u_i` turned +90°). A point at signed position `r` on bar `i` (origin at the
//! knee, along `u_i`) accelerates as
//!
//! * upper bar: `(L1 + r)(θ̈1 y1 − θ̇1² z1)`;
//! * lower bar: `L1(θ̈1 y1 − θ̇1² z1) + r(θ̈2 y2 − θ̇2² z2)`;
//!
//! and an accelerometer reads the specific force `f = R̈ + g·Y` on its axis.

use std::ops::{Add, Mul, Sub};

use crate::types::{channel_layout, Axis, Bar, Geometry, PendulumState, Site, G_MPS2, N_CHANNELS};

/// A vector in the plane of motion (inertial X, Y or a body frame), in the
/// unit of whatever it holds. Two components need no linear-algebra crate,
/// which keeps `estimator` (and the codec crate that builds on it) free of one.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Vec2 {
    /// First component.
    pub x: f64,
    /// Second component.
    pub y: f64,
}

impl Vec2 {
    /// A vector from its components.
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }

    /// The dot product.
    pub fn dot(&self, other: &Self) -> f64 {
        self.x * other.x + self.y * other.y
    }
}

impl Add for Vec2 {
    type Output = Vec2;
    fn add(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x + o.x, self.y + o.y)
    }
}

impl Sub for Vec2 {
    type Output = Vec2;
    fn sub(self, o: Vec2) -> Vec2 {
        Vec2::new(self.x - o.x, self.y - o.y)
    }
}

impl Mul<f64> for Vec2 {
    type Output = Vec2;
    fn mul(self, k: f64) -> Vec2 {
        Vec2::new(self.x * k, self.y * k)
    }
}

/// Unit vectors `(y_i, z_i)` (tangential, radial) of a bar at angle `theta_rad`.
pub fn body_axes(theta_rad: f64) -> (Vec2, Vec2) {
    axes_of(theta_rad.sin_cos())
}

/// [`body_axes`] from the angle's `(sin, cos)`.
fn axes_of((s, c): (f64, f64)) -> (Vec2, Vec2) {
    (Vec2::new(c, s), Vec2::new(s, -c))
}

/// The `(sin, cos)` of both bar angles of a state, computed once and shared
/// by whoever needs them at that state (the simulator's dynamics and this
/// forward model take them from one `sin_cos` per angle per evaluation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BarTrig {
    /// `θ1.sin_cos()`.
    pub theta1: (f64, f64),
    /// `θ2.sin_cos()`.
    pub theta2: (f64, f64),
}

impl BarTrig {
    /// The sines and cosines of `state`'s angles.
    pub fn of(state: &PendulumState) -> Self {
        Self {
            theta1: state.theta1_rad.sin_cos(),
            theta2: state.theta2_rad.sin_cos(),
        }
    }
}

/// Specific force in the inertial frame (X, Y), m/s², at signed position `r_m`
/// on `bar` (origin at the knee; upper bar `r ∈ [−L1, 0]`).
pub fn specific_force_inertial(
    geometry: &Geometry,
    state: &PendulumState,
    bar: Bar,
    r_m: f64,
) -> Vec2 {
    let l1 = geometry.upper_length_m();
    let (y1, z1) = body_axes(state.theta1_rad);
    let upper_unit = y1 * state.alpha1_radps2 - z1 * (state.omega1_radps * state.omega1_radps);
    let accel = match bar {
        Bar::Upper => upper_unit * (l1 + r_m),
        Bar::Lower => {
            let (y2, z2) = body_axes(state.theta2_rad);
            upper_unit * l1
                + (y2 * state.alpha2_radps2 - z2 * (state.omega2_radps * state.omega2_radps)) * r_m
        }
    };
    accel + Vec2::new(0.0, G_MPS2)
}

/// Specific force at `r_m` on `bar` in that bar's body frame, `(tangential, radial)`, m/s².
pub fn specific_force_body(
    geometry: &Geometry,
    state: &PendulumState,
    bar: Bar,
    r_m: f64,
) -> (f64, f64) {
    let f = specific_force_inertial(geometry, state, bar, r_m);
    let theta = match bar {
        Bar::Upper => state.theta1_rad,
        Bar::Lower => state.theta2_rad,
    };
    let (y, z) = body_axes(theta);
    (f.dot(&y), f.dot(&z))
}

/// The eight ideal channel readings `a1..a8`, m/s², of a perfect board on `geometry`.
pub fn ideal_channels(geometry: &Geometry, state: &PendulumState) -> [f64; N_CHANNELS] {
    ideal_channels_with(geometry, state, &BarTrig::of(state))
}

/// [`ideal_channels`] with the angles' sines and cosines given (`trig` must
/// be `BarTrig::of(state)`): no trigonometry of its own. The arithmetic is
/// [`specific_force_body`]'s, operation for operation, so the channels are
/// bit for bit those of [`ideal_channels`] (tested).
pub fn ideal_channels_with(
    geometry: &Geometry,
    state: &PendulumState,
    trig: &BarTrig,
) -> [f64; N_CHANNELS] {
    let l1 = geometry.upper_length_m();
    let (y1, z1) = axes_of(trig.theta1);
    let (y2, z2) = axes_of(trig.theta2);
    let upper_unit = y1 * state.alpha1_radps2 - z1 * (state.omega1_radps * state.omega1_radps);
    let lower_unit = y2 * state.alpha2_radps2 - z2 * (state.omega2_radps * state.omega2_radps);
    let mut out = [0.0; N_CHANNELS];
    let mut site_values = [(0.0, 0.0); 4];
    for site in Site::ALL {
        let r_m = geometry.site_r_m(site);
        let (accel, y, z) = match site.bar() {
            Bar::Upper => (upper_unit * (l1 + r_m), y1, z1),
            Bar::Lower => (upper_unit * l1 + lower_unit * r_m, y2, z2),
        };
        let f = accel + Vec2::new(0.0, G_MPS2);
        site_values[site as usize] = (f.dot(&y), f.dot(&z));
    }
    for (i, o) in out.iter_mut().enumerate() {
        // channel_layout covers 0..8 by construction.
        if let Some((site, axis)) = channel_layout(i) {
            let (t, r) = site_values[site as usize];
            *o = match axis {
                Axis::Tangential => t,
                Axis::Radial => r,
            };
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shared-trigonometry form is the per-site vector form, bit for
    /// bit, over states with large and small angles, rates and accelerations.
    #[test]
    fn ideal_channels_with_shared_trig_equal_the_per_site_form() {
        let geometry = Geometry::nominal();
        let mut x = 0x2545_F491_4F6C_DD1Du64;
        let mut next = || {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            (x >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0
        };
        for k in 0..20_000 {
            let scale = [1e-9, 1.0, 7.0, 300.0][k % 4];
            let state = PendulumState {
                theta1_rad: next() * scale,
                theta2_rad: next() * scale,
                omega1_radps: next() * scale,
                omega2_radps: next() * scale,
                alpha1_radps2: next() * scale * 10.0,
                alpha2_radps2: next() * scale * 10.0,
            };
            let mut reference = [0.0; N_CHANNELS];
            for (i, r) in reference.iter_mut().enumerate() {
                let (site, axis) = channel_layout(i).unwrap_or((Site::ALL[0], Axis::Radial));
                let (t, rad) =
                    specific_force_body(&geometry, &state, site.bar(), geometry.site_r_m(site));
                *r = match axis {
                    Axis::Tangential => t,
                    Axis::Radial => rad,
                };
            }
            let got = ideal_channels(&geometry, &state);
            assert_eq!(
                got.map(f64::to_bits),
                reference.map(f64::to_bits),
                "{state:?}"
            );
        }
    }
}
