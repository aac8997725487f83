//! # calib — calibration of the ACC8-R board on the rig
//!
//! Pure math, no I/O: `rig calibrate` reads the recordings and writes the
//! file; this crate finds the rest poses ([`rest`]), fits every channel's
//! bias, gain and misalignment and the resolver zero ([`fit`]), refines the
//! sites' distances and offsets from a free swing ([`dynamic`]), and holds the
//! calibration file and its application to samples ([`file`]). The model, the
//! procedure and what the fits cannot separate are in docs/calibration.md.
//!
//! ```
//! use calib::{Calibration, ChannelCal};
//! use estimator::{AccelSample, Geometry};
//!
//! // A channel that reads 1 % high with a 0.05 m/s² offset, corrected.
//! let mut cal = calib::nominal_calibration(&Geometry::nominal(), "board");
//! let mut ch = cal.channels.to_array();
//! ch[0] = ChannelCal { bias_mps2: 0.05, gain: 1.01, ..ChannelCal::nominal() };
//! cal.channels = calib::Channels::from_array(ch);
//! let c = cal.corrector(&Geometry::nominal()).unwrap();
//! let mut raw = [0.0; 8];
//! raw[0] = 0.05 + 1.01 * 2.0;
//! assert!((c.correct(&AccelSample::new(raw)).accel_mps2[0] - 2.0).abs() < 1e-12);
//! ```

pub mod dynamic;
pub mod file;
pub mod fit;
pub mod rest;

pub use dynamic::{fit_swing, SiteFit, SwingConfig, SwingFit};
pub use file::{
    rig_identity, Calibration, ChannelCal, Channels, Corrector, Identity, Provenance, SiteCal,
    Sites, Used, FORMAT,
};
pub use fit::{check_residuals, fit_static, FitConfig, StaticFit};
pub use rest::{find_poses, Pose, Poses, Rejected, RestConfig};

use estimator::{Bar, Geometry, Site, N_CHANNELS};
use serde::{Deserialize, Serialize};

/// One sample as calibration sees it: nominal specific force (counts · g /
/// 4096), the raw resolver angle, and the hip angle when the drive reported it.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// Board time from the first sample, s.
    pub t_s: f64,
    /// Nominal specific force per channel, m/s².
    pub accel_mps2: [f64; N_CHANNELS],
    /// Bit `n`: channel `n + 1` overrange.
    pub overrange: u8,
    /// Raw resolver angle, rad (no zero offset); `None` on a resolver fault.
    pub resolver_rad: Option<f64>,
    /// Hip angle θ1 from the drive, rad, when recorded.
    pub hip_rad: Option<f64>,
}

/// Why a calibration could not be made or used. Every message names the
/// problem and what to do.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CalibError {
    /// The poses cannot determine a parameter (too few, too alike).
    #[error("{message}")]
    Unidentifiable {
        /// What and what to add.
        message: String,
    },
    /// A channel is stuck or saturated.
    #[error("{message}")]
    Channel {
        /// Which and where.
        message: String,
    },
    /// The fit did not converge.
    #[error("{message}")]
    NotConverged {
        /// Details.
        message: String,
    },
    /// Residuals beyond the limit.
    #[error("{message}")]
    Residuals {
        /// Where.
        message: String,
    },
    /// The swing recording cannot refine the geometry.
    #[error("{message}")]
    Swing {
        /// Why.
        message: String,
    },
    /// A calibration file that does not parse or holds bad values.
    #[error("calibration file {origin}: {message}")]
    File {
        /// The file.
        origin: String,
        /// What is wrong (with the key, line and column where known).
        message: String,
    },
    /// A calibration file made on another rig.
    #[error("the calibration was made on another rig ({file}); this rig is {here}: calibrate this rig, or give the rig file it was made with")]
    OtherRig {
        /// The file's rig.
        file: String,
        /// This rig.
        here: String,
    },
    /// A calibration file made for another board.
    #[error("the calibration is for another board ({file}); this recording's board is {here}: calibrate this board")]
    OtherBoard {
        /// The file's board.
        file: String,
        /// This board.
        here: String,
    },
}

/// The gauge, in words, as stored in the file.
pub fn gauge_text(hip_from_feedback: bool, swing: bool) -> String {
    let upper = if hip_from_feedback {
        "upper-bar misalignments absolute (hip angle from the drive)"
    } else if swing {
        "upper-bar misalignments absolute (their common part found from the swing)"
    } else {
        "mean upper-bar misalignment fixed at 0 (hip angle not recorded, no swing): a common upper misalignment is indistinguishable from an offset of θ1"
    };
    format!(
        "{upper}; mean lower-bar misalignment fixed at 0, the resolver zero absorbs it (indistinguishable, always); gains relative to 9.80665 m/s²"
    )
}

/// A calibration that changes nothing: nominal channels, the rig's
/// distances, no offsets.
pub fn nominal_calibration(nominal: &Geometry, board: &str) -> Calibration {
    Calibration {
        format: FORMAT,
        resolver_zero_offset_rad: 0.0,
        identity: Identity {
            board: board.to_owned(),
            rig: rig_identity(nominal),
        },
        channels: Channels::from_array([ChannelCal::nominal(); N_CHANNELS]),
        sites: Sites::from_array(Site::ALL.map(|s| SiteCal {
            distance_m: nominal.site_distance_m(s),
            offset_m: 0.0,
            distance_sigma_m: 0.0,
            offset_sigma_m: 0.0,
        })),
        provenance: Provenance {
            gauge: gauge_text(false, false),
            ..Provenance::new(String::new(), String::new(), Vec::new())
        },
    }
}

/// Assembles the calibration from the static fit and, if any, the swing
/// fit: the swing's upper rotation is added to the upper channels'
/// misalignments and to the resolver zero (docs/calibration.md).
/// `provenance.gauge` and the fit figures are filled in here.
pub fn assemble(
    nominal: &Geometry,
    board: &str,
    fit: &StaticFit,
    swing: Option<&SwingFit>,
    mut provenance: Provenance,
) -> Calibration {
    let mut channels = fit.channels;
    let mut zero = fit.resolver_zero_rad;
    let mut sites = nominal_calibration(nominal, board).sites.to_array();
    if let Some(s) = swing {
        for (ch, c) in channels.iter_mut().enumerate() {
            if estimator::channel_layout(ch).is_some_and(|(site, _)| site.bar() == Bar::Upper) {
                c.misalignment_rad += s.upper_rotation_rad;
                c.misalignment_sigma_rad =
                    c.misalignment_sigma_rad.hypot(s.upper_rotation_sigma_rad);
            }
        }
        zero = estimator::angle::wrap_pi(zero + s.upper_rotation_rad);
        for (i, site) in sites.iter_mut().enumerate() {
            let f = s.sites[i];
            *site = SiteCal {
                distance_m: f.distance_m,
                offset_m: f.offset_m,
                distance_sigma_m: f.distance_sigma_m,
                offset_sigma_m: f.offset_sigma_m,
            };
        }
    }
    let (worst, _, _) = fit.max_residual();
    provenance.poses = fit.residuals_mps2.len();
    provenance.hip_from_feedback = fit.hip_from_feedback;
    provenance.static_rms_residual_mps2 = fit.rms_residual_mps2;
    provenance.static_max_residual_mps2 = worst;
    provenance.pose_rms_residual_mps2 = fit.pose_rms_mps2();
    provenance.resolver_zero_sigma_rad = fit.resolver_zero_sigma_rad;
    provenance.swing_rms_residual_mps2 = swing.map(|s| s.rms_residual_mps2);
    provenance.swing_delay_s = swing.map(|s| s.delay_s);
    provenance.gauge = gauge_text(fit.hip_from_feedback, swing.is_some());
    Calibration {
        format: FORMAT,
        resolver_zero_offset_rad: zero,
        identity: Identity {
            board: board.to_owned(),
            rig: rig_identity(nominal),
        },
        channels: Channels::from_array(channels),
        sites: Sites::from_array(sites),
        provenance,
    }
}

#[cfg(test)]
mod tests;
