//! The calibration file (TOML) and applying it to samples.
//!
//! ```toml
//! format = 1
//! resolver_zero_offset_rad = 0.3012
//!
//! [identity]
//! board = "sim-board sha256:3f2a…"   # whose channels these are
//! rig = "upper 0.4 m, lower 0.4 m, sites 0.1 0.3 0.1 0.3 m"
//!
//! [channels.a1]                       # a1..a8, all eight
//! bias_mps2 = 0.31
//! gain = 1.012
//! misalignment_rad = -0.013
//! bias_sigma_mps2 = 1e-5              # one standard deviation, from the fit's covariance
//! gain_sigma = 2e-6
//! misalignment_sigma_rad = 3e-6
//!
//! [sites.s1]                          # s1..s4, all four
//! distance_m = 0.1021                 # from the knee along the bar
//! offset_m = 0.0019                   # off the centre line, along the tangential axis
//! distance_sigma_m = 4e-5             # 0 when the site was not refined from a swing
//! offset_sigma_m = 4e-5
//!
//! [provenance]
//! date = "2026-12-16T05:40:00Z"
//! software = "rig 0.1.0"
//! …
//! ```
//!
//! Applying it ([`Corrector`]): per site, bias and gain undone on both
//! channels and the two misaligned axes solved back to the site's body axes
//! (a 2×2 system); per bar, the two sites' four readings mapped to what
//! sensors on the centre line at the calibrated distances would read (a
//! 4×4 linear map, exact for a rigid bar: an offset `q` adds `−q θ̇²` to the
//! tangential and `−q θ̈` to the radial reading, and the bar's four readings
//! determine both). The estimator then runs unchanged on the corrected
//! samples with [`Corrector::geometry`].

use estimator::{AccelSample, Bar, Geometry, Site, N_CHANNELS};
use nalgebra::{Matrix4, Vector4};
use serde::{Deserialize, Serialize};

use crate::CalibError;

/// The calibration file's format number.
pub const FORMAT: u32 = 1;

/// One channel's calibration: it reads `bias + gain · (f · e)`, `e` its
/// nominal axis turned counter-clockwise by `misalignment`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelCal {
    /// Offset, m/s².
    pub bias_mps2: f64,
    /// Scale factor (1 = nominal 4096 LSB/g).
    pub gain: f64,
    /// In-plane turn of the sensitive axis, rad (gauge: docs/calibration.md).
    pub misalignment_rad: f64,
    /// Standard deviation of `bias_mps2`.
    pub bias_sigma_mps2: f64,
    /// Standard deviation of `gain`.
    pub gain_sigma: f64,
    /// Standard deviation of `misalignment_rad`.
    pub misalignment_sigma_rad: f64,
}

impl ChannelCal {
    /// A nominal channel: no bias, unit gain, no misalignment.
    pub fn nominal() -> Self {
        Self {
            bias_mps2: 0.0,
            gain: 1.0,
            misalignment_rad: 0.0,
            bias_sigma_mps2: 0.0,
            gain_sigma: 0.0,
            misalignment_sigma_rad: 0.0,
        }
    }
}

/// One site's geometry.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SiteCal {
    /// Distance from the knee along the bar, m.
    pub distance_m: f64,
    /// Off the centre line along the bar's tangential axis, m.
    pub offset_m: f64,
    /// Standard deviation of `distance_m` (0: not refined, the rig file's).
    pub distance_sigma_m: f64,
    /// Standard deviation of `offset_m`.
    pub offset_sigma_m: f64,
}

/// The eight channels by name.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct Channels {
    pub a1: ChannelCal,
    pub a2: ChannelCal,
    pub a3: ChannelCal,
    pub a4: ChannelCal,
    pub a5: ChannelCal,
    pub a6: ChannelCal,
    pub a7: ChannelCal,
    pub a8: ChannelCal,
}

impl Channels {
    /// As an array, `a1` first.
    pub fn to_array(&self) -> [ChannelCal; N_CHANNELS] {
        [
            self.a1, self.a2, self.a3, self.a4, self.a5, self.a6, self.a7, self.a8,
        ]
    }

    /// From an array, `a1` first.
    pub fn from_array(a: [ChannelCal; N_CHANNELS]) -> Self {
        let [a1, a2, a3, a4, a5, a6, a7, a8] = a;
        Self {
            a1,
            a2,
            a3,
            a4,
            a5,
            a6,
            a7,
            a8,
        }
    }
}

/// The four sites by name.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
#[allow(missing_docs)]
pub struct Sites {
    pub s1: SiteCal,
    pub s2: SiteCal,
    pub s3: SiteCal,
    pub s4: SiteCal,
}

impl Sites {
    /// As an array, `s1` first.
    pub fn to_array(&self) -> [SiteCal; 4] {
        [self.s1, self.s2, self.s3, self.s4]
    }

    /// From an array, `s1` first.
    pub fn from_array(a: [SiteCal; 4]) -> Self {
        let [s1, s2, s3, s4] = a;
        Self { s1, s2, s3, s4 }
    }
}

/// Whose calibration this is: a file for another board or rig is refused.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Identity {
    /// The board (the ICD has no serial number: the simulated board's file
    /// hash, or what the user named it).
    pub board: String,
    /// The rig's nominal geometry ([`rig_identity`]).
    pub rig: String,
}

/// A recording the calibration was computed from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Used {
    /// File name as given.
    pub file: String,
    /// SHA-256 of its bytes, hex.
    pub sha256: String,
    /// `static` or `swing`.
    pub role: String,
}

/// How the calibration was made.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Provenance {
    /// UTC date and time, ISO 8601.
    pub date: String,
    /// `rig VERSION`.
    pub software: String,
    /// The recordings used.
    pub recordings: Vec<Used>,
    /// Rest poses fitted.
    pub poses: usize,
    /// Whether the hip angle of each pose came from the drive's feedback
    /// (else it was solved with the upper bar's channels).
    pub hip_from_feedback: bool,
    /// Rms of the static fit's residuals, m/s².
    pub static_rms_residual_mps2: f64,
    /// Largest static residual, m/s².
    pub static_max_residual_mps2: f64,
    /// Rms residual per pose, m/s², pose 1 first.
    pub pose_rms_residual_mps2: Vec<f64>,
    /// Standard deviation of the resolver zero offset.
    pub resolver_zero_sigma_rad: f64,
    /// Rms residual of the dynamic fit, m/s² (none without a swing).
    pub swing_rms_residual_mps2: Option<f64>,
    /// Delay of the channels behind the resolver found in the swing, s.
    pub swing_delay_s: Option<f64>,
    /// Residual limits were overridden with `--force`.
    pub forced: bool,
    /// What the fit cannot separate, in words.
    pub gauge: String,
}

impl Provenance {
    /// Provenance of a new calibration; the fit figures are filled in by
    /// [`crate::assemble`].
    pub fn new(date: String, software: String, recordings: Vec<Used>) -> Self {
        Self {
            date,
            software,
            recordings,
            poses: 0,
            hip_from_feedback: false,
            static_rms_residual_mps2: 0.0,
            static_max_residual_mps2: 0.0,
            pose_rms_residual_mps2: Vec::new(),
            resolver_zero_sigma_rad: 0.0,
            swing_rms_residual_mps2: None,
            swing_delay_s: None,
            forced: false,
            gauge: String::new(),
        }
    }
}

/// A calibration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// [`FORMAT`].
    pub format: u32,
    /// Resolver zero: `ψ = raw + offset`, rad.
    pub resolver_zero_offset_rad: f64,
    /// Board and rig.
    pub identity: Identity,
    /// Channels `a1..a8`.
    pub channels: Channels,
    /// Sites `s1..s4`.
    pub sites: Sites,
    /// How it was made.
    pub provenance: Provenance,
}

/// The identity of a rig: its nominal geometry, printed.
pub fn rig_identity(g: &Geometry) -> String {
    let s = |site| g.site_distance_m(site);
    format!(
        "upper {} m, lower {} m, sites {} {} {} {} m",
        g.upper_length_m(),
        g.lower_length_m(),
        s(Site::S1),
        s(Site::S2),
        s(Site::S3),
        s(Site::S4)
    )
}

impl Calibration {
    /// Parses and checks a calibration file's text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Self, CalibError> {
        let cal: Calibration = toml::from_str(text).map_err(|e| CalibError::File {
            origin: origin.to_owned(),
            message: e.to_string(),
        })?;
        cal.check().map_err(|message| CalibError::File {
            origin: origin.to_owned(),
            message,
        })?;
        Ok(cal)
    }

    /// The file's text.
    pub fn to_toml(&self) -> Result<String, CalibError> {
        toml::to_string(self).map_err(|e| CalibError::File {
            origin: "calibration".into(),
            message: e.to_string(),
        })
    }

    fn check(&self) -> Result<(), String> {
        if self.format != FORMAT {
            return Err(format!(
                "format = {}: this software reads format {FORMAT}",
                self.format
            ));
        }
        let finite = |key: String, v: f64| {
            if v.is_finite() {
                Ok(())
            } else {
                Err(format!("{key} = {v}: must be a finite number"))
            }
        };
        finite(
            "resolver_zero_offset_rad".into(),
            self.resolver_zero_offset_rad,
        )?;
        for (i, c) in self.channels.to_array().iter().enumerate() {
            let k = |name: &str| format!("channels.a{}.{name}", i + 1);
            finite(k("bias_mps2"), c.bias_mps2)?;
            finite(k("misalignment_rad"), c.misalignment_rad)?;
            if !(c.gain.is_finite() && c.gain > 0.5 && c.gain < 2.0) {
                return Err(format!(
                    "{} = {}: must lie between 0.5 and 2",
                    k("gain"),
                    c.gain
                ));
            }
            if c.misalignment_rad.abs() > 0.5 {
                return Err(format!(
                    "{} = {}: more than 0.5 rad is not a misalignment",
                    k("misalignment_rad"),
                    c.misalignment_rad
                ));
            }
        }
        for (i, s) in self.sites.to_array().iter().enumerate() {
            let k = |name: &str| format!("sites.s{}.{name}", i + 1);
            if !(s.distance_m.is_finite() && s.distance_m > 0.0) {
                return Err(format!(
                    "{} = {}: must be a positive distance",
                    k("distance_m"),
                    s.distance_m
                ));
            }
            if !(s.offset_m.is_finite() && s.offset_m.abs() < 0.05) {
                return Err(format!(
                    "{} = {}: must be within ±0.05 m",
                    k("offset_m"),
                    s.offset_m
                ));
            }
        }
        Ok(())
    }

    /// Refuses a calibration made for another board or rig.
    pub fn check_identity(&self, board: &str, geometry: &Geometry) -> Result<(), CalibError> {
        let rig = rig_identity(geometry);
        if self.identity.rig != rig {
            return Err(CalibError::OtherRig {
                file: self.identity.rig.clone(),
                here: rig,
            });
        }
        if self.identity.board != board {
            return Err(CalibError::OtherBoard {
                file: self.identity.board.clone(),
                here: board.to_owned(),
            });
        }
        Ok(())
    }

    /// The corrector for samples of the rig whose nominal geometry is `nominal`.
    pub fn corrector(&self, nominal: &Geometry) -> Result<Corrector, CalibError> {
        let sites = self.sites.to_array();
        let g = Geometry::new(
            nominal.upper_length_m(),
            nominal.lower_length_m(),
            sites[0].distance_m,
            sites[1].distance_m,
            sites[2].distance_m,
            sites[3].distance_m,
        )
        .map_err(|e| CalibError::File {
            origin: "calibration".into(),
            message: format!("the calibrated site distances do not make a rig: {e}"),
        })?;
        let offsets = sites.map(|s| s.offset_m);
        Ok(Corrector::new(self.channels.to_array(), g, offsets))
    }
}

/// Applies channel corrections and site offsets to samples ([`Calibration::corrector`]).
#[derive(Debug, Clone)]
pub struct Corrector {
    channels: [ChannelCal; N_CHANNELS],
    geometry: Geometry,
    /// Per bar (upper, lower): the map from the four body-frame readings
    /// `(t_near, t_far, r_near, r_far)` to the on-line readings.
    bar_maps: [Matrix4<f64>; 2],
}

/// The two sites of a bar, near the knee first.
pub(crate) fn bar_sites(bar: Bar) -> [Site; 2] {
    match bar {
        Bar::Upper => [Site::S3, Site::S4],
        Bar::Lower => [Site::S1, Site::S2],
    }
}

/// The 4×4 map of one bar: readings at `(r_i, q_i)` → readings on the line
/// at `r_i`, for a rigid bar.
pub(crate) fn offset_map(r: [f64; 2], q: [f64; 2]) -> Option<Matrix4<f64>> {
    // Unknowns x = (T0, R0, θ̈, θ̇²); rows t_near, t_far, r_near, r_far.
    let m = Matrix4::new(
        1.0, 0.0, r[0], -q[0], //
        1.0, 0.0, r[1], -q[1], //
        0.0, 1.0, -q[0], -r[0], //
        0.0, 1.0, -q[1], -r[1],
    );
    let n = Matrix4::new(
        1.0, 0.0, r[0], 0.0, //
        1.0, 0.0, r[1], 0.0, //
        0.0, 1.0, 0.0, -r[0], //
        0.0, 1.0, 0.0, -r[1],
    );
    Some(n * m.try_inverse()?)
}

/// Body-frame `(tangential, radial)` specific force at a site from its two
/// readings with bias, gain and misalignment undone.
pub(crate) fn unmix(t: f64, r: f64, ct: &ChannelCal, cr: &ChannelCal) -> (f64, f64) {
    let u = (t - ct.bias_mps2) / ct.gain;
    let v = (r - cr.bias_mps2) / cr.gain;
    // u = cos γt fy − sin γt fz ; v = sin γr fy + cos γr fz.
    let (st, ctg) = ct.misalignment_rad.sin_cos();
    let (sr, crg) = cr.misalignment_rad.sin_cos();
    let det = ctg * crg + st * sr;
    ((crg * u + st * v) / det, (ctg * v - sr * u) / det)
}

impl Corrector {
    /// From channel calibrations, the calibrated geometry and the site offsets.
    pub fn new(
        channels: [ChannelCal; N_CHANNELS],
        geometry: Geometry,
        offsets_m: [f64; 4],
    ) -> Self {
        let map = |bar: Bar| {
            let s = bar_sites(bar);
            let r = s.map(|x| geometry.site_r_m(x));
            let q = s.map(|x| offsets_m[x as usize]);
            // The sites of a bar differ (Geometry checks), so M is regular
            // for any offsets much smaller than their spacing.
            offset_map(r, q).unwrap_or_else(Matrix4::identity)
        };
        Self {
            channels,
            geometry,
            bar_maps: [map(Bar::Upper), map(Bar::Lower)],
        }
    }

    /// The geometry to give the estimator: the calibrated site distances.
    pub fn geometry(&self) -> Geometry {
        self.geometry
    }

    /// Corrected specific force per channel from the nominal conversion
    /// (counts · g / 4096); the overrange and missing masks are kept, and a
    /// channel whose bar has a missing or overrange channel is left
    /// uncorrected (the estimator refuses the sample anyway).
    pub fn correct(&self, nominal: &AccelSample) -> AccelSample {
        let mut out = *nominal;
        let bad = nominal.overrange | nominal.missing;
        for (k, bar) in [Bar::Upper, Bar::Lower].into_iter().enumerate() {
            let sites = bar_sites(bar);
            let idx: Vec<(usize, usize)> = sites.iter().map(|s| s.channels()).collect();
            if idx.iter().any(|&(t, r)| bad & (1 << t | 1 << r) != 0) {
                continue;
            }
            let mut body = [(0.0, 0.0); 2];
            for (b, &(t, r)) in body.iter_mut().zip(&idx) {
                *b = unmix(
                    nominal.accel_mps2[t],
                    nominal.accel_mps2[r],
                    &self.channels[t],
                    &self.channels[r],
                );
            }
            let x = Vector4::new(body[0].0, body[1].0, body[0].1, body[1].1);
            let y = self.bar_maps[k] * x;
            out.accel_mps2[idx[0].0] = y[0];
            out.accel_mps2[idx[1].0] = y[1];
            out.accel_mps2[idx[0].1] = y[2];
            out.accel_mps2[idx[1].1] = y[3];
        }
        out
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn unmix_inverts_the_board_model() {
        // The simulator's channel model (sim::truth): tangential reads
        // cos γ fy − sin γ fz, radial cos γ fz + sin γ fy, then gain and bias.
        let (fy, fz) = (3.2, -8.1);
        let ct = ChannelCal {
            bias_mps2: 0.4,
            gain: 1.02,
            misalignment_rad: 0.03,
            ..ChannelCal::nominal()
        };
        let cr = ChannelCal {
            bias_mps2: -0.2,
            gain: 0.985,
            misalignment_rad: -0.025,
            ..ChannelCal::nominal()
        };
        let (gt, gr) = (ct.misalignment_rad, cr.misalignment_rad);
        let t = ct.bias_mps2 + ct.gain * (gt.cos() * fy - gt.sin() * fz);
        let r = cr.bias_mps2 + cr.gain * (gr.cos() * fz + gr.sin() * fy);
        let (y, z) = unmix(t, r, &ct, &cr);
        assert!((y - fy).abs() < 1e-12 && (z - fz).abs() < 1e-12);
    }

    #[test]
    fn offset_map_removes_the_offset_terms_of_a_rigid_bar() {
        // Rigid-bar kinematics by hand: a site at (r, q) reads
        // t = T0 + r θ̈ − q θ̇², radial R0 − r θ̇² − q θ̈.
        let (t0, r0, al, w) = (1.5, -9.0, 7.0, 4.0);
        let r = [0.1, 0.3];
        let q = [0.002, -0.0015];
        let m = offset_map(r, q).unwrap();
        let x = Vector4::new(
            t0 + r[0] * al - q[0] * w,
            t0 + r[1] * al - q[1] * w,
            r0 - r[0] * w - q[0] * al,
            r0 - r[1] * w - q[1] * al,
        );
        let y = m * x;
        let want = [t0 + r[0] * al, t0 + r[1] * al, r0 - r[0] * w, r0 - r[1] * w];
        for i in 0..4 {
            assert!((y[i] - want[i]).abs() < 1e-12, "{i}");
        }
    }
}
