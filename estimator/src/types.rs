//! The vocabulary types every crate shares: constants, the rig geometry, the
//! channel layout, raw and calibrated samples, the pendulum state.

use serde::{Deserialize, Serialize};

/// Standard gravity, m/s² (ICD section 2).
pub const G_MPS2: f64 = 9.80665;
/// Number of accelerometer channels on the ACC8-R board.
pub const N_CHANNELS: usize = 8;
/// Which bar a site sits on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Bar {
    /// Hip pivot to knee (bar 1, θ1).
    Upper,
    /// Knee to free end (bar 2, θ2).
    Lower,
}

/// The sensitive axis of a channel in its bar's body frame (ICD section 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Axis {
    /// `y_i`: the bar axis turned +90° (counter-clockwise).
    Tangential,
    /// `z_i = u_i`: along the bar, distal.
    Radial,
}

/// One of the four sensor sites S1..S4.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Site {
    /// Lower bar, near the knee.
    S1,
    /// Lower bar, far.
    S2,
    /// Upper bar, near the knee.
    S3,
    /// Upper bar, far.
    S4,
}

impl Site {
    /// All sites in order.
    pub const ALL: [Site; 4] = [Site::S1, Site::S2, Site::S3, Site::S4];

    /// The bar the site is on.
    pub fn bar(self) -> Bar {
        match self {
            Site::S1 | Site::S2 => Bar::Lower,
            Site::S3 | Site::S4 => Bar::Upper,
        }
    }

    /// Zero-based channel indices `(tangential, radial)` of this site, read
    /// off [`CHANNEL_LAYOUT`].
    pub const fn channels(self) -> (usize, usize) {
        let (mut t, mut r) = (usize::MAX, usize::MAX);
        let mut i = 0;
        while i < N_CHANNELS {
            let (site, axis) = CHANNEL_LAYOUT[i];
            if site as usize == self as usize {
                match axis {
                    Axis::Tangential => t = i,
                    Axis::Radial => r = i,
                }
            }
            i += 1;
        }
        (t, r)
    }
}

/// The board's channel layout (ICD section 2), the one place it is written:
/// entry `i` is the site and sensitive axis of channel `a(i+1)`.
pub const CHANNEL_LAYOUT: [(Site, Axis); N_CHANNELS] = [
    (Site::S1, Axis::Tangential),
    (Site::S2, Axis::Tangential),
    (Site::S1, Axis::Radial),
    (Site::S2, Axis::Radial),
    (Site::S3, Axis::Tangential),
    (Site::S4, Axis::Tangential),
    (Site::S3, Axis::Radial),
    (Site::S4, Axis::Radial),
];

/// Site and axis of zero-based channel `index` (0 is `a1`). `None` past 7.
pub fn channel_layout(index: usize) -> Option<(Site, Axis)> {
    CHANNEL_LAYOUT.get(index).copied()
}

/// Why a geometry was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GeometryError {
    /// A length or distance is not a finite positive number.
    #[error("{field} = {value} m: must be a finite number greater than zero")]
    NotPositive {
        /// Rig-file key of the offending value.
        field: &'static str,
        /// The value found.
        value: f64,
    },
    /// The two sites of one bar coincide, so eq. 5 cannot extrapolate.
    #[error("{near} and {far} are both {value} m: the two sites of a bar must differ (eq. 5 divides by their difference)")]
    EqualSites {
        /// Key of the near site.
        near: &'static str,
        /// Key of the far site.
        far: &'static str,
        /// The common value.
        value: f64,
    },
    /// A site lies beyond the end of its bar.
    #[error("{field} = {value} m lies beyond the bar ({bar_field} = {bar_length} m)")]
    OffBar {
        /// Key of the site.
        field: &'static str,
        /// Its distance from the knee.
        value: f64,
        /// Key of the bar length.
        bar_field: &'static str,
        /// The bar length.
        bar_length: f64,
    },
}

/// Rig geometry: bar lengths and site distances from the knee, metres
/// (rig file `[geometry]` and `[sites]`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Geometry {
    upper_length_m: f64,
    lower_length_m: f64,
    site_m: [f64; 4],
}

impl Geometry {
    /// Validated constructor. Site distances `s1..s4` are measured from the knee
    /// along the bar, away from the knee (ICD section 2); each must be positive
    /// and on its bar, and the two sites of a bar must differ.
    pub fn new(
        upper_length_m: f64,
        lower_length_m: f64,
        s1_m: f64,
        s2_m: f64,
        s3_m: f64,
        s4_m: f64,
    ) -> Result<Self, GeometryError> {
        let positive = |field: &'static str, value: f64| {
            if value.is_finite() && value > 0.0 {
                Ok(())
            } else {
                Err(GeometryError::NotPositive { field, value })
            }
        };
        positive("geometry.upper_length", upper_length_m)?;
        positive("geometry.lower_length", lower_length_m)?;
        positive("sites.s1", s1_m)?;
        positive("sites.s2", s2_m)?;
        positive("sites.s3", s3_m)?;
        positive("sites.s4", s4_m)?;
        for (field, value, bar_field, bar_length) in [
            ("sites.s1", s1_m, "geometry.lower_length", lower_length_m),
            ("sites.s2", s2_m, "geometry.lower_length", lower_length_m),
            ("sites.s3", s3_m, "geometry.upper_length", upper_length_m),
            ("sites.s4", s4_m, "geometry.upper_length", upper_length_m),
        ] {
            if value > bar_length {
                return Err(GeometryError::OffBar {
                    field,
                    value,
                    bar_field,
                    bar_length,
                });
            }
        }
        // Relative test: sites closer than 1 µm (or 1e-9 of the bar) are one site.
        let same = |a: f64, b: f64| (a - b).abs() <= 1e-6_f64.max(1e-9 * a.max(b));
        if same(s1_m, s2_m) {
            return Err(GeometryError::EqualSites {
                near: "sites.s1",
                far: "sites.s2",
                value: s1_m,
            });
        }
        if same(s3_m, s4_m) {
            return Err(GeometryError::EqualSites {
                near: "sites.s3",
                far: "sites.s4",
                value: s3_m,
            });
        }
        Ok(Self {
            upper_length_m,
            lower_length_m,
            site_m: [s1_m, s2_m, s3_m, s4_m],
        })
    }

    /// The nominal rig of the ICD: 0.40 m bars, sites at 0.10 m and 0.30 m.
    pub fn nominal() -> Self {
        Self {
            upper_length_m: 0.40,
            lower_length_m: 0.40,
            site_m: [0.10, 0.30, 0.10, 0.30],
        }
    }

    /// Hip pivot to knee, m.
    pub fn upper_length_m(&self) -> f64 {
        self.upper_length_m
    }

    /// Knee to the lower bar's end, m.
    pub fn lower_length_m(&self) -> f64 {
        self.lower_length_m
    }

    /// Distance of a site from the knee along its bar, m (always positive).
    pub fn site_distance_m(&self, site: Site) -> f64 {
        self.site_m[site as usize]
    }

    /// Signed position `r` of a site on the axis `u_i` of its bar, origin at the
    /// knee: `+s` on the lower bar, `−s` on the upper bar (ICD section 2).
    pub fn site_r_m(&self, site: Site) -> f64 {
        match site.bar() {
            Bar::Lower => self.site_distance_m(site),
            Bar::Upper => -self.site_distance_m(site),
        }
    }
}

impl Default for Geometry {
    fn default() -> Self {
        Self::nominal()
    }
}

/// Calibrated specific force along each channel's axis, m/s², with the ICD's
/// signs, plus which channels must not be trusted.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct AccelSample {
    /// Specific force along channel `a1..a8`'s sensitive axis, m/s².
    pub accel_mps2: [f64; N_CHANNELS],
    /// Bit `n` set: channel `n + 1` was overrange.
    pub overrange: u8,
    /// Bit `n` set: channel `n + 1` is missing.
    pub missing: u8,
}

impl AccelSample {
    /// A sample with every channel present and in range.
    pub fn new(accel_mps2: [f64; N_CHANNELS]) -> Self {
        Self {
            accel_mps2,
            overrange: 0,
            missing: 0,
        }
    }
}

/// Kinematic state of the double pendulum: absolute segment angles from straight
/// down (ICD section 2), their rates and accelerations.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct PendulumState {
    /// θ1, rad.
    pub theta1_rad: f64,
    /// θ2, rad.
    pub theta2_rad: f64,
    /// dθ1/dt, rad/s.
    pub omega1_radps: f64,
    /// dθ2/dt, rad/s.
    pub omega2_radps: f64,
    /// d²θ1/dt², rad/s².
    pub alpha1_radps2: f64,
    /// d²θ2/dt², rad/s².
    pub alpha2_radps2: f64,
}

impl PendulumState {
    /// Knee angle ψ = θ2 − θ1, wrapped to (−π, π].
    pub fn psi_rad(&self) -> f64 {
        crate::angle::wrap_pi(self.theta2_rad - self.theta1_rad)
    }

    /// Every field, in declaration order: θ1, θ2, ω1, ω2, α1, α2.
    pub fn values(&self) -> [f64; 6] {
        [
            self.theta1_rad,
            self.theta2_rad,
            self.omega1_radps,
            self.omega2_radps,
            self.alpha1_radps2,
            self.alpha2_radps2,
        ]
    }
}

/// A named interval of a run (simulated scenarios know theirs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Phase {
    /// `rest`, `move`, `hold`, `free-swing`, `forced`, …
    pub name: String,
    /// Start, s of board time from the first sample, inclusive.
    pub start_s: f64,
    /// End, s, exclusive; `None` for open-ended.
    pub end_s: Option<f64>,
}

impl Phase {
    /// True when `t_s` lies in the phase.
    pub fn contains(&self, t_s: f64) -> bool {
        t_s >= self.start_s && self.end_s.is_none_or(|e| t_s < e)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ICD's site table (section 2), 1-based channel numbers as it prints them.
    const ICD_TABLE: [(Site, usize, usize); 4] = [
        (Site::S1, 1, 3),
        (Site::S2, 2, 4),
        (Site::S3, 5, 7),
        (Site::S4, 6, 8),
    ];

    #[test]
    fn layout_matches_the_icd_table() {
        for (site, t, r) in ICD_TABLE {
            assert_eq!(site.channels(), (t - 1, r - 1), "{site:?}");
            assert_eq!(channel_layout(t - 1), Some((site, Axis::Tangential)));
            assert_eq!(channel_layout(r - 1), Some((site, Axis::Radial)));
        }
        assert_eq!(channel_layout(N_CHANNELS), None);
    }
}
