//! # estimator — the knee angle from eight accelerometers
//!
//! Pure math, no I/O, no clock, no threads. The method is Willemsen, Frigo &
//! Boom, "Lower extremity angle measurement with accelerometers — error and
//! sensitivity analysis", IEEE Trans. Biomed. Eng. 38 (1991):
//!
//! * eq. 5: each bar's specific force is linear along the bar, so two sites
//!   extrapolate it to the knee ([`knee::extrapolate_to_knee`]);
//! * eq. 8: both bars see the same knee vector in frames turned by ψ; ψ is the
//!   atan2 of their cross and dot products ([`knee::knee_angle_rad`]);
//! * extrapolating the upper bar to the hip pivot leaves gravity alone, which
//!   gives θ1 ([`knee::hip_angle_rad`]);
//! * appendix A4: both knee vectors have the same length on a rigid hinge,
//!   a self-check of every sample ([`knee::Invalid::LengthMismatch`]).
//!
//! The paper's error analysis sits on top: [`sensitivity`] gives the
//! coefficients of eq. 9 (analytic, appendix A1–A12, and by perturbation) at a
//! sample and along a motion (Figs. 6–8), and [`budget`] turns an error
//! specification into the predicted knee error by eqs. 11–13
//! (docs/error-analysis.md).
//!
//! [`batch`] is the same estimate over columns of samples (structure of
//! arrays), vectorised (SSE2, or AVX2 / AVX-512 chosen at run time,
//! [`batch::Kernel`]) and equal bit for bit to the per-sample path.
//!
//! The forward model ([`forward::ideal_channels`]) sits beside its inverse so
//! that `estimate(forward(state)) = ψ(state)` is tested here.
//!
//! ```
//! use estimator::{forward, AccelSample, EstimatorConfig, Geometry, KneeEstimator, PendulumState};
//!
//! let geometry = Geometry::nominal();
//! let state = PendulumState {
//!     theta1_rad: 0.5, theta2_rad: 0.9, omega1_radps: 1.2, omega2_radps: -0.4,
//!     alpha1_radps2: -3.0, alpha2_radps2: 5.0,
//! };
//! let channels = forward::ideal_channels(&geometry, &state);
//! let est = KneeEstimator::new(geometry, EstimatorConfig::default())
//!     .estimate(&AccelSample::new(channels));
//! assert!(est.is_valid());
//! assert!((est.psi_rad - 0.4).abs() < 1e-12);
//! assert!((est.theta1_rad - 0.5).abs() < 1e-12);
//! ```

pub mod angle;
pub mod batch;
pub mod budget;
pub mod filter;
pub mod forward;
pub mod knee;
pub mod search;
pub mod sensitivity;
pub mod stream;
pub mod types;

pub use filter::{filtfilt, Butterworth, CausalFilter, FilterError};
pub use knee::{estimate_batch, EstimatorConfig, Invalid, KneeEstimate, KneeEstimator};
pub use stream::{StreamOutput, StreamingEstimator};
pub use types::*;
