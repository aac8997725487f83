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
    let (s, c) = theta_rad.sin_cos();
    (Vec2::new(c, s), Vec2::new(s, -c))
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
    let mut out = [0.0; N_CHANNELS];
    let mut site_values = [(0.0, 0.0); 4];
    for site in Site::ALL {
        site_values[site as usize] =
            specific_force_body(geometry, state, site.bar(), geometry.site_r_m(site));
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
