//! The knee-angle estimator: eq. 5 extrapolation, eq. 8 as atan2, the hip angle,
//! and the per-sample validity decision.
//!
//! One branch-free kernel computes a sample (the crate's own
//! [`atan2`](crate::angle::atan2), `√(x² + y²)` for the lengths, the reason
//! by selects in the decision's order); [`KneeEstimator::estimate`] runs it
//! per sample and [`crate::batch`] over columns, with the same bits. A sample
//! whose knee or hip vector is not in the normal range (`|t| + |r|` outside
//! [1e-150, 1e150], not finite, or zero) takes an exact branch instead:
//! vectors rescaled before any product, lengths by `hypot`.

use serde::{Deserialize, Serialize};

use std::f64::consts::PI;

use crate::angle::{atan2, wrap_pi, wrap_sum_pi};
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

    /// The batch path's one-byte code of this reason (see [`reason`]):
    /// 1 + its index in [`Invalid::KINDS`].
    pub fn code(&self) -> u8 {
        match self {
            Invalid::MissingChannel { .. } => reason::MISSING_CHANNEL,
            Invalid::NonFinite { .. } => reason::NON_FINITE,
            Invalid::Overrange { .. } => reason::OVERRANGE,
            Invalid::LowSpecificForce { .. } => reason::LOW_SPECIFIC_FORCE,
            Invalid::LengthMismatch { .. } => reason::LENGTH_MISMATCH,
        }
    }

    /// The key of a batch reason code (`None` for 0, valid, and unknown codes).
    pub fn kind_of_code(code: u8) -> Option<&'static str> {
        Self::KINDS.get(usize::from(code).checked_sub(1)?).copied()
    }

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
    knee_angle_unscaled(t1, r1, t2, r2)
}

/// [`knee_angle_rad`] for vectors in the normal range (no rescaling).
#[inline(always)]
fn knee_angle_unscaled(t1: f64, r1: f64, t2: f64, r2: f64) -> f64 {
    let (cross, dot) = cross_dot([t1, r1], [t2, r2]);
    not_minus_pi(atan2(cross, dot))
}

/// The cross and dot products whose atan2 is ψ (eq. 8).
#[inline(always)]
pub(crate) fn cross_dot(upper: [f64; 2], lower: [f64; 2]) -> (f64, f64) {
    let ([t1, r1], [t2, r2]) = (upper, lower);
    // In the basis (z, y) the vector's angle is φ − θi + π/2, so ψ = θ2 − θ1 is
    // the angle turning the lower-frame vector (r2, t2) onto the upper-frame one.
    (r2 * t1 - t2 * r1, r1 * r2 + t1 * t2)
}

/// True when a vector is in the normal range of the fast path:
/// `|t| + |r|` within [1e-150, 1e150] (false for NaN, infinite and zero
/// vectors). Every channel enters a knee vector with a non-zero weight, so a
/// channel that is not finite makes this false too.
#[inline(always)]
pub(crate) fn in_range(v: [f64; 2]) -> bool {
    let s = v[0].abs() + v[1].abs();
    (SMALL..=LARGE).contains(&s)
}

/// ψ, θ1 and θ2 as reported for a fast-path sample with reason `code`: NaN
/// when a channel is missing (no channel is non-finite on the fast path).
#[inline(always)]
pub(crate) fn angles_for(code: u8, psi: f64, theta1: f64) -> (f64, f64, f64) {
    let theta2 = wrap_sum_pi(theta1, psi);
    if code == reason::MISSING_CHANNEL {
        (f64::NAN, f64::NAN, f64::NAN)
    } else {
        (psi, theta1, theta2)
    }
}

/// [`atan2`]'s −π (a −0.0 numerator) as π, the documented (−π, π].
#[inline(always)]
pub(crate) fn not_minus_pi(a: f64) -> f64 {
    if a == -PI {
        PI
    } else {
        a
    }
}

/// Below this (and above its inverse) a vector's components are rescaled
/// before products are taken; between them every product and sum of squares
/// stays a normal f64.
const SMALL: f64 = 1e-150;
const LARGE: f64 = 1e150;

/// True when a vector needs [`rescaled`]: its largest component is finite
/// and outside [1e-150, 1e150], but not zero.
#[inline(always)]
fn out_of_range(v: [f64; 2]) -> bool {
    let m = v[0].abs().max(v[1].abs());
    (m > LARGE && m < f64::INFINITY) || (m > 0.0 && m < SMALL)
}

/// A vector whose largest component lies outside [1e-150, 1e150] divided by that
/// component: the direction is unchanged, and the products in
/// [`knee_angle_rad`] can neither overflow (`inf − inf = NaN` for huge finite
/// input) nor underflow to `atan2(0, 0)`. Vectors in the normal range are
/// returned bit for bit.
fn rescaled(v: [f64; 2]) -> (f64, f64) {
    if out_of_range(v) {
        let m = v[0].abs().max(v[1].abs());
        (v[0] / m, v[1] / m)
    } else {
        (v[0], v[1])
    }
}

/// θ1 from the specific force at the hip pivot, `(tangential, radial)` in the
/// upper frame: there it is gravity alone, `g·Y`, so `t = g sin θ1`, `r = −g cos θ1`.
pub fn hip_angle_rad(hip: [f64; 2]) -> f64 {
    // atan2 returns −π for a tangential −0.0; wrap to the documented (−π, π].
    not_minus_pi(atan2(hip[0], -hip[1]))
}

/// The length of a vector in the normal range (see [`out_of_range`]):
/// `√(x² + y²)`, within one rounding of `hypot` there.
#[inline(always)]
pub(crate) fn norm(v: [f64; 2]) -> f64 {
    (v[0] * v[0] + v[1] * v[1]).sqrt()
}

/// Reason codes of the batch path, one byte per sample: 0 is valid, `k` is
/// [`Invalid::KINDS`]`[k − 1]` (see [`Invalid::code`]).
pub mod reason {
    /// A valid sample.
    pub const VALID: u8 = 0;
    /// [`Invalid::MissingChannel`](super::Invalid::MissingChannel).
    pub const MISSING_CHANNEL: u8 = 1;
    /// [`Invalid::NonFinite`](super::Invalid::NonFinite).
    pub const NON_FINITE: u8 = 2;
    /// [`Invalid::Overrange`](super::Invalid::Overrange).
    pub const OVERRANGE: u8 = 3;
    /// [`Invalid::LowSpecificForce`](super::Invalid::LowSpecificForce).
    pub const LOW_SPECIFIC_FORCE: u8 = 4;
    /// [`Invalid::LengthMismatch`](super::Invalid::LengthMismatch).
    pub const LENGTH_MISMATCH: u8 = 5;
}

/// What the branch-free kernel computes for one sample: everything of a
/// [`KneeEstimate`] but the reason's details, which [`KneeEstimator::estimate`]
/// adds from these fields.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Lane {
    pub psi_rad: f64,
    pub theta1_rad: f64,
    pub theta2_rad: f64,
    pub upper: [f64; 2],
    pub lower: [f64; 2],
    pub upper_len: f64,
    pub lower_len: f64,
    pub hip_len: f64,
    pub code: u8,
    /// A knee or hip vector outside the normal range (or not finite, or
    /// zero): the lane's numbers are not to be used;
    /// [`KneeEstimator::estimate_extreme`] computes the sample.
    pub extreme: bool,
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
        let lane = self.lane(&sample.accel_mps2, sample.overrange, sample.missing);
        if lane.extreme {
            return self.estimate_extreme(sample);
        }
        let invalid = match lane.code {
            reason::VALID => None,
            reason::MISSING_CHANNEL => Some(Invalid::MissingChannel {
                channel: first_channel(sample.missing),
            }),
            reason::NON_FINITE => Some(Invalid::NonFinite {
                channel: sample
                    .accel_mps2
                    .iter()
                    .position(|v| !v.is_finite())
                    .map_or(0, |i| (i + 1) as u8),
            }),
            reason::OVERRANGE => Some(Invalid::Overrange {
                channel: first_channel(sample.overrange),
            }),
            reason::LOW_SPECIFIC_FORCE => {
                Some(if lane.upper_len < self.config.min_specific_force_mps2 {
                    Invalid::LowSpecificForce {
                        bar: Bar::Upper,
                        magnitude_mps2: lane.upper_len,
                    }
                } else {
                    Invalid::LowSpecificForce {
                        bar: Bar::Lower,
                        magnitude_mps2: lane.lower_len,
                    }
                })
            }
            _ => Some(Invalid::LengthMismatch {
                upper_mps2: lane.upper_len,
                lower_mps2: lane.lower_len,
            }),
        };
        KneeEstimate {
            psi_rad: lane.psi_rad,
            theta1_rad: lane.theta1_rad,
            theta2_rad: lane.theta2_rad,
            knee_upper_mps2: lane.upper,
            knee_lower_mps2: lane.lower,
            hip_specific_force_mps2: lane.hip_len,
            invalid,
        }
    }

    /// The branch-free kernel shared by [`KneeEstimator::estimate`] and the
    /// batch path ([`crate::batch`]): the same operations in the same order,
    /// hence the same bits, whether the compiler vectorises the loop or not.
    #[inline(always)]
    pub(crate) fn lane(&self, a: &[f64; N_CHANNELS], overrange: u8, missing: u8) -> Lane {
        let [upper, lower, hip] = self.vectors(a);
        let extreme = !(in_range(upper) & in_range(lower) & in_range(hip));
        let (cross, dot) = cross_dot(upper, lower);
        let psi = not_minus_pi(atan2(cross, dot));
        let theta1 = not_minus_pi(atan2(hip[0], -hip[1]));
        let upper_len = norm(upper);
        let lower_len = norm(lower);
        let code = self.decide(upper_len, lower_len, overrange, missing);
        let (psi_rad, theta1_rad, theta2_rad) = angles_for(code, psi, theta1);
        Lane {
            psi_rad,
            theta1_rad,
            theta2_rad,
            upper,
            lower,
            upper_len,
            lower_len,
            hip_len: norm(hip),
            code,
            extreme,
        }
    }

    /// Eq. 5: the upper and lower knee vectors and the upper bar's hip
    /// vector, each `(tangential, radial)` in its bar frame.
    #[inline(always)]
    pub(crate) fn vectors(&self, a: &[f64; N_CHANNELS]) -> [[f64; 2]; 3] {
        // Each bar's (tangential, radial) pair from its near and far site,
        // channels from the one layout table (ICD section 2).
        const S1: (usize, usize) = Site::S1.channels();
        const S2: (usize, usize) = Site::S2.channels();
        const S3: (usize, usize) = Site::S3.channels();
        const S4: (usize, usize) = Site::S4.channels();
        let apply = |w: (f64, f64), near: usize, far: usize| w.0 * a[near] + w.1 * a[far];
        [
            [
                apply(self.upper_knee, S3.0, S4.0),
                apply(self.upper_knee, S3.1, S4.1),
            ],
            [
                apply(self.lower_knee, S1.0, S2.0),
                apply(self.lower_knee, S1.1, S2.1),
            ],
            [
                apply(self.upper_hip, S3.0, S4.0),
                apply(self.upper_hip, S3.1, S4.1),
            ],
        ]
    }

    /// The reason code of a sample in the normal range (all channels finite,
    /// every vector component within [1e-150, 1e150], so lengths and angles
    /// are finite): the per-sample decision's order, lowest priority first,
    /// each test overriding the ones below it.
    #[inline(always)]
    pub(crate) fn decide(&self, upper_len: f64, lower_len: f64, overrange: u8, missing: u8) -> u8 {
        let cfg = &self.config;
        let tol =
            cfg.length_tolerance_mps2 + cfg.length_tolerance_rel * 0.5 * (upper_len + lower_len);
        // Written so that a NaN tolerance refuses rather than passes.
        #[allow(clippy::neg_cmp_op_on_partial_ord)]
        let mut code = if !((upper_len - lower_len).abs() <= tol) {
            reason::LENGTH_MISMATCH
        } else {
            reason::VALID
        };
        let min = cfg.min_specific_force_mps2;
        if upper_len < min || lower_len < min {
            code = reason::LOW_SPECIFIC_FORCE;
        }
        if overrange != 0 {
            code = reason::OVERRANGE;
        }
        if missing != 0 {
            code = reason::MISSING_CHANNEL;
        }
        code
    }

    /// A sample off the fast path ([`in_range`] false for a vector: channels
    /// not finite or near `f64::MAX`, exact free fall): the full per-sample
    /// decision, vectors rescaled before any product, lengths by `hypot`.
    pub(crate) fn estimate_extreme(&self, sample: &AccelSample) -> KneeEstimate {
        let [upper, lower, hip_v] = self.vectors(&sample.accel_mps2);
        let hip = rescaled(hip_v);
        let psi_rad = knee_angle_rad(upper, lower);
        let theta1_rad = hip_angle_rad([hip.0, hip.1]);
        let mut est = KneeEstimate {
            psi_rad,
            theta1_rad,
            theta2_rad: wrap_pi(theta1_rad + psi_rad),
            knee_upper_mps2: upper,
            knee_lower_mps2: lower,
            hip_specific_force_mps2: hip_v[0].hypot(hip_v[1]),
            invalid: None,
        };
        est.invalid = self.check(sample, upper, lower);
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

/// The 1-based number of the lowest set bit of a non-zero channel mask.
fn first_channel(mask: u8) -> u8 {
    (mask.trailing_zeros() + 1) as u8
}

/// Batch API: one estimate per sample.
pub fn estimate_batch(estimator: &KneeEstimator, samples: &[AccelSample]) -> Vec<KneeEstimate> {
    samples.iter().map(|s| estimator.estimate(s)).collect()
}
