//! The simulated ACC8-R board: what turns true specific forces into ICD counts.
//!
//! # Signal chain of one accelerometer channel
//!
//! 1. The true specific force along the channel's axis, m/s², from the shared
//!    forward model [`estimator::forward::ideal_channels`] at the true state
//!    (angles, rates and accelerations).
//! 2. Gain and bias: `value · gain + bias` ([`ChannelModel`]).
//! 3. White noise of one-sided amplitude spectral density `noise_density`,
//!    m/s²/√Hz, added to the continuous signal. The simulator holds it
//!    piecewise constant over each fine integration step `h` with standard
//!    deviation `noise_density / √(2h)`, so its density below the cut-off is the
//!    given one.
//! 4. An analog anti-alias low-pass, a second-order Butterworth at
//!    `anti_alias_cutoff_hz` (default 40 Hz): `x'' + √2 ωc x' + ωc² x = ωc² u`,
//!    integrated with the pendulum at the fine step. Its low-frequency group
//!    delay is `√2/ωc` (5.63 ms at 40 Hz) — the counts lag the truth by that —
//!    and its equivalent noise bandwidth is `fc · (π/4)/sin(π/4) ≈ 1.1107 fc`, so
//!    a static channel's noise has standard deviation
//!    `noise_density · √(1.1107 fc)` (1.63 mm/s², 0.68 LSB, with the defaults).
//! 5. Sampling at `fs` and quantisation at the nominal 4096 LSB/g:
//!    `counts = round(value / g · 4096)`, saturating at −32768 and +32767; a
//!    channel at a rail gets its overrange flag (bits 0–7 of the UART flags).
//!
//! The resolver reads the true knee angle with no filter and no noise:
//! `counts = round((ψ − zero_offset) / 2π · 65536) mod 65536`, so that the ICD's
//! `angle = counts · 2π/65536 + zero_offset` recovers ψ within half an LSB.
//!
//! Errors are data ([`BoardModel`]) so that misalignment, site errors or
//! sampling skew can be added as fields later.
//!
//! # Board file
//!
//! A TOML file, every key optional, unknown keys refused:
//!
//! ```toml
//! [channels.a3]        # any of a1..a8
//! bias = 0.02          # m/s², added after the gain
//! gain = 1.01          # dimensionless, > 0
//! noise_density = 2.45e-4   # m/s²/√Hz, ≥ 0
//!
//! [resolver]
//! zero_offset = 0.3    # rad
//! ```

use std::f64::consts::{FRAC_PI_4, SQRT_2, TAU};

use acc8r_proto::icd::{NOMINAL_LSB_PER_G, RESOLVER_COUNTS_PER_REV};
use estimator::{G_MPS2, N_CHANNELS};
use serde::{Deserialize, Serialize};
use toml::Spanned;

/// Default white-noise density of each channel, m/s²/√Hz (25 µg/√Hz).
pub const DEFAULT_NOISE_DENSITY_MPS2_RTHZ: f64 = 2.45e-4;
/// Default anti-alias cut-off (−3 dB), Hz.
pub const DEFAULT_ANTI_ALIAS_CUTOFF_HZ: f64 = 40.0;
/// Default resolver mechanical zero offset, rad.
pub const DEFAULT_RESOLVER_ZERO_OFFSET_RAD: f64 = 0.3;

/// One accelerometer channel's errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChannelModel {
    /// Scale factor on the true specific force (1 = nominal).
    pub gain: f64,
    /// Offset added after the gain, m/s².
    pub bias_mps2: f64,
    /// White-noise amplitude spectral density (one-sided), m/s²/√Hz.
    pub noise_density_mps2_rthz: f64,
}

impl Default for ChannelModel {
    fn default() -> Self {
        Self {
            gain: 1.0,
            bias_mps2: 0.0,
            noise_density_mps2_rthz: DEFAULT_NOISE_DENSITY_MPS2_RTHZ,
        }
    }
}

/// The resolver's errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResolverModel {
    /// Mechanical zero offset, rad: the ψ at which the resolver reads 0 counts.
    pub zero_offset_rad: f64,
}

impl Default for ResolverModel {
    fn default() -> Self {
        Self {
            zero_offset_rad: DEFAULT_RESOLVER_ZERO_OFFSET_RAD,
        }
    }
}

/// The simulated board: per-channel errors, the resolver, the anti-alias filter.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoardModel {
    /// Channels `a1..a8` (index 0 is `a1`).
    pub channels: [ChannelModel; N_CHANNELS],
    /// The knee resolver.
    pub resolver: ResolverModel,
    /// Anti-alias (second-order Butterworth) cut-off, Hz; at most the sample rate.
    pub anti_alias_cutoff_hz: f64,
}

impl Default for BoardModel {
    fn default() -> Self {
        Self {
            channels: [ChannelModel::default(); N_CHANNELS],
            resolver: ResolverModel::default(),
            anti_alias_cutoff_hz: DEFAULT_ANTI_ALIAS_CUTOFF_HZ,
        }
    }
}

/// Why a board model was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoardModelError {
    /// A value is out of range.
    #[error("board {key} = {value}: {reason}")]
    Invalid {
        /// Key, e.g. `channels.a3.gain` or `anti_alias_cutoff_hz`.
        key: String,
        /// The value found.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
}

/// Why a board file was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoardFileError {
    /// Not TOML, a wrong type, or an unknown key or table. The message is the
    /// toml crate's, with the line, column and key.
    #[error("board file: {0}")]
    Parse(#[from] toml::de::Error),
    /// A value parsed but is out of range.
    #[error("board file line {line}, column {column}: {key} = {value}: {reason}")]
    Invalid {
        /// Key, e.g. `channels.a3.gain`.
        key: String,
        /// The value found.
        value: f64,
        /// Line, from 1.
        line: usize,
        /// Column, from 1 (characters).
        column: usize,
        /// What it must be.
        reason: &'static str,
    },
}

#[derive(Debug, Clone, Copy)]
enum Rule {
    Finite,
    Positive,
    NonNegative,
}

impl Rule {
    fn check(self, value: f64) -> Result<(), &'static str> {
        match self {
            Rule::Finite if value.is_finite() => Ok(()),
            Rule::Finite => Err("must be a finite number"),
            Rule::Positive if value.is_finite() && value > 0.0 => Ok(()),
            Rule::Positive => Err("must be a finite number greater than zero"),
            Rule::NonNegative if value.is_finite() && value >= 0.0 => Ok(()),
            Rule::NonNegative => Err("must be a finite number, zero or more"),
        }
    }
}

const GAIN_RULE: Rule = Rule::Positive;
const BIAS_RULE: Rule = Rule::Finite;
const NOISE_RULE: Rule = Rule::NonNegative;
const ZERO_OFFSET_RULE: Rule = Rule::Finite;

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoardFile {
    #[serde(default)]
    channels: ChannelsFile,
    #[serde(default)]
    resolver: ResolverFile,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChannelsFile {
    a1: Option<ChannelFile>,
    a2: Option<ChannelFile>,
    a3: Option<ChannelFile>,
    a4: Option<ChannelFile>,
    a5: Option<ChannelFile>,
    a6: Option<ChannelFile>,
    a7: Option<ChannelFile>,
    a8: Option<ChannelFile>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ChannelFile {
    bias: Option<Spanned<f64>>,
    gain: Option<Spanned<f64>>,
    noise_density: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResolverFile {
    zero_offset: Option<Spanned<f64>>,
}

/// Line and column (both from 1) of byte `offset` in `text`: where a TOML
/// value's span starts, for messages (board files here, rig files in `rig`).
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

impl BoardModel {
    /// The default board with every channel's noise off (gain 1, bias 0).
    pub fn noise_free() -> Self {
        let mut b = Self::default();
        for c in &mut b.channels {
            c.noise_density_mps2_rthz = 0.0;
        }
        b
    }

    /// Parse a board file (see the module docs); missing keys keep their defaults.
    pub fn from_toml_str(text: &str) -> Result<Self, BoardFileError> {
        let file: BoardFile = toml::from_str(text)?;
        let mut model = Self::default();
        let take = |key: String, v: &Option<Spanned<f64>>, rule: Rule, dst: &mut f64| {
            if let Some(s) = v {
                let value = *s.get_ref();
                if let Err(reason) = rule.check(value) {
                    let (line, column) = line_column(text, s.span().start);
                    return Err(BoardFileError::Invalid {
                        key,
                        value,
                        line,
                        column,
                        reason,
                    });
                }
                *dst = value;
            }
            Ok(())
        };
        let c = &file.channels;
        let files = [&c.a1, &c.a2, &c.a3, &c.a4, &c.a5, &c.a6, &c.a7, &c.a8];
        for (i, (f, m)) in files.iter().zip(model.channels.iter_mut()).enumerate() {
            if let Some(f) = f {
                let n = i + 1;
                take(
                    format!("channels.a{n}.bias"),
                    &f.bias,
                    BIAS_RULE,
                    &mut m.bias_mps2,
                )?;
                take(
                    format!("channels.a{n}.gain"),
                    &f.gain,
                    GAIN_RULE,
                    &mut m.gain,
                )?;
                take(
                    format!("channels.a{n}.noise_density"),
                    &f.noise_density,
                    NOISE_RULE,
                    &mut m.noise_density_mps2_rthz,
                )?;
            }
        }
        take(
            "resolver.zero_offset".to_owned(),
            &file.resolver.zero_offset,
            ZERO_OFFSET_RULE,
            &mut model.resolver.zero_offset_rad,
        )?;
        Ok(model)
    }

    /// Check every value (the simulator also checks the cut-off against `fs`).
    pub fn validate(&self) -> Result<(), BoardModelError> {
        let check = |key: String, value: f64, rule: Rule| {
            rule.check(value)
                .map_err(|reason| BoardModelError::Invalid { key, value, reason })
        };
        for (i, c) in self.channels.iter().enumerate() {
            let n = i + 1;
            check(format!("channels.a{n}.gain"), c.gain, GAIN_RULE)?;
            check(format!("channels.a{n}.bias"), c.bias_mps2, BIAS_RULE)?;
            check(
                format!("channels.a{n}.noise_density"),
                c.noise_density_mps2_rthz,
                NOISE_RULE,
            )?;
        }
        check(
            "resolver.zero_offset".to_owned(),
            self.resolver.zero_offset_rad,
            ZERO_OFFSET_RULE,
        )?;
        check(
            "anti_alias_cutoff_hz".to_owned(),
            self.anti_alias_cutoff_hz,
            Rule::Positive,
        )?;
        Ok(())
    }

    /// Low-frequency group delay of the anti-alias filter, s: `√2/ωc`.
    pub fn anti_alias_delay_s(&self) -> f64 {
        SQRT_2 / (TAU * self.anti_alias_cutoff_hz)
    }

    /// Equivalent noise bandwidth of the anti-alias filter, Hz: `fc·(π/4)/sin(π/4)`.
    pub fn anti_alias_enbw_hz(&self) -> f64 {
        self.anti_alias_cutoff_hz * FRAC_PI_4 / FRAC_PI_4.sin()
    }

    /// Standard deviation of channel `index`'s output noise before quantisation,
    /// m/s²: `noise_density · √ENBW`. `None` past the last channel.
    pub fn output_noise_std_mps2(&self, index: usize) -> Option<f64> {
        self.channels
            .get(index)
            .map(|c| c.noise_density_mps2_rthz * self.anti_alias_enbw_hz().sqrt())
    }

    /// A summary as `key → value` pairs for a source's details (keys prefixed `board.`).
    pub fn details(&self) -> Vec<(String, String)> {
        let mut out = vec![
            (
                "board.anti_alias_cutoff_hz".to_owned(),
                format!("{}", self.anti_alias_cutoff_hz),
            ),
            (
                "board.resolver.zero_offset_rad".to_owned(),
                format!("{}", self.resolver.zero_offset_rad),
            ),
        ];
        for (i, c) in self.channels.iter().enumerate() {
            out.push((
                format!("board.channels.a{}", i + 1),
                format!(
                    "gain {} · bias {} m/s² · noise {} m/s²/√Hz",
                    c.gain, c.bias_mps2, c.noise_density_mps2_rthz
                ),
            ));
        }
        out
    }
}

/// Lowest accelerometer count (negative rail).
pub const COUNTS_MIN: i16 = i16::MIN;
/// Highest accelerometer count (positive rail).
pub const COUNTS_MAX: i16 = i16::MAX;

/// Quantise a specific force, m/s², to counts at the nominal 4096 LSB/g;
/// `(counts, overrange)`, overrange when the value is at or beyond a rail (or
/// not a number, which reads 0).
pub fn quantise_accel(value_mps2: f64) -> (i16, bool) {
    let c = (value_mps2 / G_MPS2 * NOMINAL_LSB_PER_G).round();
    if c.is_nan() {
        (0, true)
    } else if c <= f64::from(COUNTS_MIN) {
        (COUNTS_MIN, true)
    } else if c >= f64::from(COUNTS_MAX) {
        (COUNTS_MAX, true)
    } else {
        (c as i16, false)
    }
}

/// Resolver counts for knee angle `psi_rad`: `round((ψ − zero_offset)/2π · 65536) mod 65536`.
pub fn resolver_counts(psi_rad: f64, zero_offset_rad: f64) -> u16 {
    let c = ((psi_rad - zero_offset_rad).rem_euclid(TAU) / TAU * RESOLVER_COUNTS_PER_REV).round();
    if c.is_finite() {
        // c ∈ [0, 65536]; 65536 is one full turn, i.e. 0.
        ((c as u32) % 65536) as u16
    } else {
        0
    }
}

/// The ICD's decoding of resolver counts: `counts · 2π/65536 + zero_offset`, rad.
pub fn resolver_angle_rad(counts: u16, zero_offset_rad: f64) -> f64 {
    f64::from(counts) * TAU / RESOLVER_COUNTS_PER_REV + zero_offset_rad
}

/// Right-hand side of the anti-alias filter `x'' + √2 ωc x' + ωc² x = ωc² u`
/// as `(x', v')` for state `(x, v = x')`.
#[inline]
pub(crate) fn anti_alias_derivative(wc: f64, x: f64, v: f64, u: f64) -> (f64, f64) {
    (v, wc * (wc * (u - x) - SQRT_2 * v))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::ode::rk4_step;
    use std::f64::consts::PI;

    #[test]
    fn file_sets_values_and_keeps_defaults() {
        let text = "[channels.a3]\nbias = 0.02\ngain = 1\n\n[channels.a8]\nnoise_density = 0.0\n\n[resolver]\nzero_offset = -1.25\n";
        let b = BoardModel::from_toml_str(text).unwrap();
        assert_eq!(b.channels[2].bias_mps2, 0.02);
        assert_eq!(b.channels[2].gain, 1.0);
        assert_eq!(
            b.channels[2].noise_density_mps2_rthz,
            DEFAULT_NOISE_DENSITY_MPS2_RTHZ
        );
        assert_eq!(b.channels[7].noise_density_mps2_rthz, 0.0);
        assert_eq!(b.channels[0], ChannelModel::default());
        assert_eq!(b.resolver.zero_offset_rad, -1.25);
        assert_eq!(
            BoardModel::from_toml_str("").unwrap(),
            BoardModel::default()
        );
        let inline = BoardModel::from_toml_str("channels.a1 = { gain = 0.98 }\n").unwrap();
        assert_eq!(inline.channels[0].gain, 0.98);
    }

    #[test]
    fn unknown_keys_and_tables_name_the_key_and_line() {
        let err = BoardModel::from_toml_str("[channels.a2]\nbias = 0.0\ngian = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("gian") && err.contains("line 3"), "{err}");
        let err = BoardModel::from_toml_str("\n[channels.a9]\ngain = 1.0\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("a9") && err.contains("line 2"), "{err}");
        let err = BoardModel::from_toml_str("[resolver]\noffset = 0.1\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("offset") && err.contains("line 2"), "{err}");
        let err = BoardModel::from_toml_str("[anti_alias]\ncutoff_hz = 10\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("anti_alias"), "{err}");
        let err = BoardModel::from_toml_str("[channels.a1]\ngain = \"one\"\n")
            .unwrap_err()
            .to_string();
        assert!(err.contains("line 2"), "{err}");
    }

    #[test]
    fn out_of_range_values_name_the_key_and_line() {
        let cases = [
            (
                "[channels.a3]\nbias = 0.0\n  gain = 0.0\n",
                "channels.a3.gain",
                3,
                10,
            ),
            ("[channels.a1]\ngain = -2\n", "channels.a1.gain", 2, 8),
            (
                "[channels.a5]\nnoise_density = -1e-4\n",
                "channels.a5.noise_density",
                2,
                17,
            ),
            ("[channels.a6]\nbias = nan\n", "channels.a6.bias", 2, 8),
            (
                "[resolver]\nzero_offset = inf\n",
                "resolver.zero_offset",
                2,
                15,
            ),
        ];
        for (text, key, line, column) in cases {
            match BoardModel::from_toml_str(text) {
                Err(e @ BoardFileError::Invalid { .. }) => {
                    let msg = e.to_string();
                    assert!(
                        msg.contains(key) && msg.contains(&format!("line {line}, column {column}")),
                        "{msg}"
                    );
                }
                other => panic!("{text:?}: {other:?}"),
            }
        }
    }

    #[test]
    fn validate_catches_programmatic_errors() {
        let mut b = BoardModel::default();
        assert!(b.validate().is_ok());
        b.channels[4].gain = 0.0;
        assert!(b
            .validate()
            .unwrap_err()
            .to_string()
            .contains("channels.a5.gain"));
        let b = BoardModel {
            anti_alias_cutoff_hz: f64::NAN,
            ..Default::default()
        };
        assert!(b
            .validate()
            .unwrap_err()
            .to_string()
            .contains("anti_alias_cutoff_hz"));
    }

    #[test]
    fn quantisation_and_rails() {
        assert_eq!(quantise_accel(-G_MPS2), (-4096, false));
        assert_eq!(quantise_accel(0.5 * G_MPS2 / 4096.0 * 0.999), (0, false));
        assert_eq!(quantise_accel(8.0 * G_MPS2), (i16::MAX, true));
        assert_eq!(quantise_accel(7.9997 * G_MPS2), (32767, true));
        assert_eq!(quantise_accel(7.9995 * G_MPS2), (32766, false));
        assert_eq!(quantise_accel(-8.0 * G_MPS2), (i16::MIN, true));
        assert_eq!(quantise_accel(-1e9), (i16::MIN, true));
        assert_eq!(quantise_accel(f64::NAN), (0, true));
    }

    #[test]
    fn resolver_counts_round_trip_within_half_an_lsb() {
        let lsb = TAU / 65536.0;
        for i in 0..10_000 {
            let psi = -7.0 + i as f64 * 1.4e-3;
            let back = resolver_angle_rad(resolver_counts(psi, 0.3), 0.3);
            let err = estimator::angle::wrap_pi(back - psi);
            assert!(err.abs() <= 0.5 * lsb * (1.0 + 1e-9), "ψ {psi}: {err}");
        }
        assert_eq!(resolver_counts(0.3, 0.3), 0);
        assert_eq!(resolver_counts(0.3 - 1e-12, 0.3), 0);
        assert_eq!(resolver_counts(0.3 + PI / 2.0, 0.3), 16384);
        assert_eq!(resolver_counts(f64::NAN, 0.3), 0);
    }

    #[test]
    fn anti_alias_filter_matches_the_analog_response() {
        // Drive the filter ODE with a sine through the same RK4 step the
        // simulator uses; in steady state it must follow |H| sin(ωt + φ) with
        // H(jω) = 1/(1 − x² + j√2x), x = f/fc.
        let fc = 40.0;
        let wc = TAU * fc;
        let h = 2e-4;
        for f in [1.0, 10.0, 40.0] {
            let w = TAU * f;
            let x = f / fc;
            let gain = 1.0 / (1.0 + x.powi(4)).sqrt();
            let phase = -(SQRT_2 * x).atan2(1.0 - x * x);
            let mut y = [0.0, 0.0];
            let mut worst: f64 = 0.0;
            for k in 0..20_000 {
                let t = k as f64 * h;
                y = rk4_step(t, &y, h, |t, y| {
                    let (a, b) = anti_alias_derivative(wc, y[0], y[1], (w * t).sin());
                    [a, b]
                });
                if k > 10_000 {
                    let want = gain * (w * (t + h) + phase).sin();
                    worst = worst.max((y[0] - want).abs());
                }
            }
            assert!(worst < 1e-5, "{f} Hz: worst {worst}");
        }
        // The slow-signal delay is √2/ωc (5.63 ms at 40 Hz).
        let b = BoardModel::default();
        assert!((b.anti_alias_delay_s() - 5.627e-3).abs() < 1e-6);
        assert!((b.anti_alias_enbw_hz() / 40.0 - 1.1107).abs() < 1e-4);
    }
}
