//! The knee-angle estimator: eq. 5 extrapolation, eq. 8 as atan2, the hip angle,
//! and the per-sample validity decision.

use serde::{Deserialize, Serialize};

use crate::angle::wrap_pi;
use crate::types::{AccelSample, Bar, Geometry, Site, N_CHANNELS};

/// Thresholds of the per-sample validity decision.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EstimatorConfig {
    /// A bar's extrapolated knee specific force below this makes ψ undefined
    /// (free fall), m/s². Default 1.0.
    pub min_specific_force_mps2: f64,
    /// Appendix A4: both bars' knee vectors have the same length on a rigid
    /// hinge. A sample is refused when the lengths differ by more than
    /// `length_tolerance_mps2 + length_tolerance_rel · mean length`.
    /// Default 0.5 m/s².
    pub length_tolerance_mps2: f64,
    /// Relative part of the length tolerance. Default 0.05.
    pub length_tolerance_rel: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self {
            min_specific_force_mps2: 1.0,
            length_tolerance_mps2: 0.5,
            length_tolerance_rel: 0.05,
        }
    }
}

/// Why a sample has no trustworthy knee angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "reason", rename_all = "snake_case")]
pub enum Invalid {
    /// A channel was not received (1-based channel number).
    MissingChannel {
        /// Channel number, 1..=8.
        channel: u8,
    },
    /// A channel is NaN or infinite (channel 0: finite channels whose
    /// extrapolation overflowed).
    NonFinite {
        /// Channel number, 1..=8, or 0 for an overflowed extrapolation.
        channel: u8,
    },
    /// A channel is at its rails or flagged overrange.
    Overrange {
        /// Channel number, 1..=8.
        channel: u8,
    },
    /// A bar's knee specific force is too small for a direction (free fall).
    LowSpecificForce {
        /// The bar whose vector was too short.
        bar: Bar,
        /// Its length, m/s².
        magnitude_mps2: f64,
    },
    /// The two knee vectors' lengths disagree (appendix A4 self-check).
    LengthMismatch {
        /// Upper bar's knee vector length, m/s².
        upper_mps2: f64,
        /// Lower bar's knee vector length, m/s².
        lower_mps2: f64,
    },
}

impl Invalid {
    /// All reason keys, in the order reports list them.
    pub const KINDS: [&'static str; 5] = [
        "missing_channel",
        "non_finite",
        "overrange",
        "low_specific_force",
        "length_mismatch",
    ];

    /// A stable key for counting and reports.
    pub fn kind(&self) -> &'static str {
        match self {
            Invalid::MissingChannel { .. } => "missing_channel",
            Invalid::NonFinite { .. } => "non_finite",
            Invalid::Overrange { .. } => "overrange",
            Invalid::LowSpecificForce { .. } => "low_specific_force",
            Invalid::LengthMismatch { .. } => "length_mismatch",
        }
    }
}

impl std::fmt::Display for Invalid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Invalid::MissingChannel { channel } => write!(f, "channel a{channel} missing"),
            Invalid::NonFinite { channel } => write!(f, "channel a{channel} not finite"),
            Invalid::Overrange { channel } => write!(f, "channel a{channel} overrange"),
            Invalid::LowSpecificForce { bar, magnitude_mps2 } => {
                write!(f, "{bar:?} bar knee specific force {magnitude_mps2:.3} m/s² too small (free fall)")
            }
            Invalid::LengthMismatch { upper_mps2, lower_mps2 } => write!(
                f,
                "knee vector lengths disagree: upper {upper_mps2:.3} m/s², lower {lower_mps2:.3} m/s²"
            ),
        }
    }
}

/// The estimate for one sample.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct KneeEstimate {
    /// Knee angle ψ, rad in (−π, π]; NaN when it could not be computed at all.
    /// Only meaningful when [`KneeEstimate::invalid`] is `None`.
    pub psi_rad: f64,
    /// Upper bar absolute angle θ1 from the hip extrapolation, rad in (−π, π].
    pub theta1_rad: f64,
    /// θ2 = θ1 + ψ, rad in (−π, π].
    pub theta2_rad: f64,
    /// Upper bar's knee specific force in its body frame `(tangential, radial)`, m/s².
    pub knee_upper_mps2: [f64; 2],
    /// Lower bar's knee specific force in its body frame `(tangential, radial)`, m/s².
    pub knee_lower_mps2: [f64; 2],
    /// Specific force extrapolated to the hip pivot, length, m/s² (≈ g on a rigid bar).
    pub hip_specific_force_mps2: f64,
    /// `None` when the sample is valid; otherwise the first reason found.
    pub invalid: Option<Invalid>,
}

impl KneeEstimate {
    /// True when ψ can be trusted.
    pub fn is_valid(&self) -> bool {
        self.invalid.is_none()
    }

    /// ψ when valid.
    pub fn valid_psi_rad(&self) -> Option<f64> {
        self.is_valid().then_some(self.psi_rad)
    }
}

/// Weights `(w_near, w_far)` of a linear extrapolation along a bar from sites at
/// `r_near`, `r_far` to `r_target`: `a(r_target) = w_near·a_near + w_far·a_far`.
/// At `r_target = 0` this is eq. 5: `(r2·a1 − r1·a2)/(r2 − r1)`.
pub fn extrapolation_weights(r_near_m: f64, r_far_m: f64, r_target_m: f64) -> (f64, f64) {
    let d = r_far_m - r_near_m;
    let w_far = (r_target_m - r_near_m) / d;
    (1.0 - w_far, w_far)
}

/// Eq. 5 for one axis: the specific force at the knee (`r = 0`) from two sites.
pub fn extrapolate_to_knee(a_near: f64, r_near_m: f64, a_far: f64, r_far_m: f64) -> f64 {
    (r_far_m * a_near - r_near_m * a_far) / (r_far_m - r_near_m)
}

/// Eq. 8 as atan2: ψ from the upper and lower knee vectors, each `(tangential, radial)`
/// in its own bar frame, wrapped to (−π, π]. Correct in every quadrant.
pub fn knee_angle_rad(upper: [f64; 2], lower: [f64; 2]) -> f64 {
    let (t1, r1) = rescaled(upper);
    let (t2, r2) = rescaled(lower);
    // In the basis (z, y) the vector's angle is φ − θi + π/2, so ψ = θ2 − θ1 is
    // the angle turning the lower-frame vector (r2, t2) onto the upper-frame one.
    let cross = r2 * t1 - t2 * r1;
    let dot = r1 * r2 + t1 * t2;
    wrap_pi(cross.atan2(dot))
}

/// A vector whose largest component lies outside [1e-150, 1e150] divided by that
/// component: the direction is unchanged, and the products in
/// [`knee_angle_rad`] can neither overflow (`inf − inf = NaN` for huge finite
/// input) nor underflow to `atan2(0, 0)`. Vectors in the normal range are
/// returned bit for bit.
fn rescaled(v: [f64; 2]) -> (f64, f64) {
    let m = v[0].abs().max(v[1].abs());
    if (m > 1e150 && m.is_finite()) || (m > 0.0 && m < 1e-150) {
        (v[0] / m, v[1] / m)
    } else {
        (v[0], v[1])
    }
}

/// θ1 from the specific force at the hip pivot, `(tangential, radial)` in the
/// upper frame: there it is gravity alone, `g·Y`, so `t = g sin θ1`, `r = −g cos θ1`.
pub fn hip_angle_rad(hip: [f64; 2]) -> f64 {
    // atan2 returns −π for a tangential −0.0; wrap to the documented (−π, π].
    wrap_pi(hip[0].atan2(-hip[1]))
}

/// The per-sample estimator for one geometry. Holds only precomputed weights:
/// [`KneeEstimator::estimate`] allocates nothing and is a pure function.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KneeEstimator {
    geometry: Geometry,
    config: EstimatorConfig,
    lower_knee: (f64, f64),
    upper_knee: (f64, f64),
    upper_hip: (f64, f64),
}

impl KneeEstimator {
    /// An estimator for `geometry` with the validity thresholds of `config`.
    pub fn new(geometry: Geometry, config: EstimatorConfig) -> Self {
        let r = |s| geometry.site_r_m(s);
        Self {
            geometry,
            config,
            lower_knee: extrapolation_weights(r(Site::S1), r(Site::S2), 0.0),
            upper_knee: extrapolation_weights(r(Site::S3), r(Site::S4), 0.0),
            upper_hip: extrapolation_weights(r(Site::S3), r(Site::S4), -geometry.upper_length_m()),
        }
    }

    /// The geometry this estimator was built for.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The validity thresholds.
    pub fn config(&self) -> &EstimatorConfig {
        &self.config
    }

    /// Estimate ψ, θ1, θ2 for one sample and decide whether it is valid.
    pub fn estimate(&self, sample: &AccelSample) -> KneeEstimate {
        let a = &sample.accel_mps2;
        // Each bar's (tangential, radial) pair from its near and far site,
        // channels from the one layout table (ICD section 2).
        const S1: (usize, usize) = Site::S1.channels();
        const S2: (usize, usize) = Site::S2.channels();
        const S3: (usize, usize) = Site::S3.channels();
        const S4: (usize, usize) = Site::S4.channels();
        let apply = |w: (f64, f64), near: usize, far: usize| w.0 * a[near] + w.1 * a[far];
        let lower = [
            apply(self.lower_knee, S1.0, S2.0),
            apply(self.lower_knee, S1.1, S2.1),
        ];
        let upper = [
            apply(self.upper_knee, S3.0, S4.0),
            apply(self.upper_knee, S3.1, S4.1),
        ];
        let hip = [
            apply(self.upper_hip, S3.0, S4.0),
            apply(self.upper_hip, S3.1, S4.1),
        ];
        let psi_rad = knee_angle_rad(upper, lower);
        let theta1_rad = hip_angle_rad(hip);
        let mut est = KneeEstimate {
            psi_rad,
            theta1_rad,
            theta2_rad: wrap_pi(theta1_rad + psi_rad),
            knee_upper_mps2: upper,
            knee_lower_mps2: lower,
            hip_specific_force_mps2: hip[0].hypot(hip[1]),
            invalid: None,
        };
        est.invalid = self.check(sample, upper, lower);
        // Finite channels whose extrapolation overflowed (|a| near f64::MAX):
        // a valid sample must never carry a non-finite angle.
        if est.invalid.is_none()
            && !(est.psi_rad.is_finite()
                && est.theta1_rad.is_finite()
                && est.theta2_rad.is_finite())
        {
            est.invalid = Some(Invalid::NonFinite { channel: 0 });
        }
        if matches!(
            est.invalid,
            Some(Invalid::NonFinite { .. } | Invalid::MissingChannel { .. })
        ) {
            est.psi_rad = f64::NAN;
            est.theta1_rad = f64::NAN;
            est.theta2_rad = f64::NAN;
        }
        est
    }

    fn check(&self, sample: &AccelSample, upper: [f64; 2], lower: [f64; 2]) -> Option<Invalid> {
        for i in 0..N_CHANNELS {
            let channel = (i + 1) as u8;
            if sample.missing >> i & 1 == 1 {
                return Some(Invalid::MissingChannel { channel });
            }
        }
        for i in 0..N_CHANNELS {
            if !sample.accel_mps2[i].is_finite() {
                return Some(Invalid::NonFinite {
                    channel: (i + 1) as u8,
                });
            }
        }
        for i in 0..N_CHANNELS {
            if sample.overrange >> i & 1 == 1 {
                return Some(Invalid::Overrange {
                    channel: (i + 1) as u8,
                });
            }
        }
        let upper_mps2 = upper[0].hypot(upper[1]);
        let lower_mps2 = lower[0].hypot(lower[1]);
        // Finite inputs can still overflow to infinity in the extrapolation.
        if !(upper_mps2.is_finite() && lower_mps2.is_finite()) {
            return Some(Invalid::NonFinite { channel: 0 });
        }
        let min = self.config.min_specific_force_mps2;
        if upper_mps2 < min {
            return Some(Invalid::LowSpecificForce {
                bar: Bar::Upper,
                magnitude_mps2: upper_mps2,
            });
        }
        if lower_mps2 < min {
            return Some(Invalid::LowSpecificForce {
                bar: Bar::Lower,
                magnitude_mps2: lower_mps2,
            });
        }
        let tol = self.config.length_tolerance_mps2
            + self.config.length_tolerance_rel * 0.5 * (upper_mps2 + lower_mps2);
        // Written so that a NaN tolerance refuses rather than passes.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        if !((upper_mps2 - lower_mps2).abs() <= tol) {
            return Some(Invalid::LengthMismatch {
                upper_mps2,
                lower_mps2,
            });
        }
        None
    }
}

/// Batch API: one estimate per sample.
pub fn estimate_batch(estimator: &KneeEstimator, samples: &[AccelSample]) -> Vec<KneeEstimate> {
    samples.iter().map(|s| estimator.estimate(s)).collect()
}
