//! The simulated ACC8-R board: what turns true specific forces into ICD counts.
//!
//! # Signal chain of one accelerometer channel
//!
//! 1. The true specific force along the channel's true axis at its true site,
//!    m/s², at the true state (angles, rates and accelerations): the shared
//!    forward model [`estimator::forward::ideal_channels`] while nothing
//!    departs from it, otherwise [`crate::truth::SensorTruth`] (misalignment,
//!    site distance error and offset, vibration and bursts, out-of-plane
//!    motion, a sliding knee, a moving pivot).
//! 2. Gain and bias: `value · gain + bias` ([`ChannelModel`]).
//! 3. White noise of one-sided amplitude spectral density `noise_density`,
//!    m/s²/√Hz, added to the continuous signal. The simulator holds it
//!    piecewise constant over each fine integration step `h` with standard
//!    deviation `noise_density / √(2h)`: a piecewise-constant sequence of
//!    variance `σ²` has a two-sided density `σ²h` at low frequency, one-sided
//!    `2σ²h = noise_density²`. Over a bandwidth `B` its rms is
//!    `noise_density · √B`.
//! 4. An analog anti-alias low-pass, a second-order Butterworth at
//!    `anti_alias_cutoff_hz` (default 40 Hz): `x'' + √2 ωc x' + ωc² x = ωc² u`,
//!    integrated with the pendulum at the fine step. Its low-frequency group
//!    delay is `√2/ωc` (5.63 ms at 40 Hz) — the counts lag the truth by that —
//!    and its equivalent noise bandwidth is `fc · (π/4)/sin(π/4) ≈ 1.1107 fc`, so
//!    a static channel's noise has standard deviation
//!    `noise_density · √(1.1107 fc)` (1.63 mm/s², 0.68 LSB, with the defaults).
//! 5. Sampling: channel `a(i+1)` at `k/fs + i·channel_skew_s` of board time
//!    ([`AdcModel`]; the filter output between fine steps by cubic Hermite
//!    interpolation on `x` and `x'`); board time runs `1 + drift_ppm·1e-6`
//!    times true time ([`ClockModel`]).
//! 6. After sampling: the bias random walk `b_k = b_{k−1} + σ_rw·√(1/fs)·z_k`
//!    (`b_0 = 0`, so `Var b_k = σ_rw²·t_k`; the walk is slow beside the
//!    filter, so adding it after the filter rather than before changes
//!    nothing measurable) and white noise of standard deviation `white_std`
//!    per sample (one-sided density `white_std·√(2/fs)`, flat to Nyquist).
//! 7. Quantisation at the nominal 4096 LSB/g:
//!    `counts = round(value / g · 4096)`, saturating at −32768 and +32767; a
//!    channel at a rail gets its overrange flag (bits 0–7 of the UART flags).
//!    A stuck channel (`stuck_at`) reports its fixed counts instead, with
//!    the overrange flag when they are a rail's.
//!
//! The resolver reads the true knee angle at `k/fs` with no filter and no
//! noise: at shaft angle `φ = ψ − zero_offset` it reads
//! `φ + A sin(nφ + p)` (harmonic error, default none), quantised to `2^bits`
//! steps per turn (default 16 bits) in the ICD's 16-bit field:
//! `counts = (round(φ'/2π · 2^bits) mod 2^bits) · 2^(16 − bits)`, so that the
//! ICD's `angle = counts · 2π/65536 + zero_offset` recovers ψ within half a
//! step plus the harmonic.
//!
//! # Board file
//!
//! A TOML file, every key optional, unknown keys refused. It describes the
//! simulated board and everything else about the simulated truth that the
//! estimator does not know: the sensors' true mounting and the paper's model
//! violations. With nothing beyond `bias`, `gain`, `noise_density` and
//! `zero_offset` set, the samples are bit-identical to what they were before
//! the other keys existed.
//!
//! ```toml
//! [channels.a3]             # any of a1..a8
//! bias = 0.02               # m/s², added after the gain
//! gain = 1.01               # dimensionless, > 0
//! noise_density = 2.45e-4   # m/s²/√Hz, ≥ 0, before the anti-alias filter
//! misalignment = 0.0        # rad, in-plane turn of the sensitive axis (counter-clockwise)
//! white_std = 0.0           # m/s², extra white noise per sample, after sampling
//! bias_random_walk = 0.0    # m/s² per √s: the bias wanders with std σ·√t
//! stuck_at = -4096          # counts: a stuck channel always reports these (absent: working)
//!
//! [sites.s3]                # any of s1..s4
//! distance_error = 0.0      # m, true distance from the knee minus the rig file's
//! offset = 0.0              # m, true site off the centre line, towards the tangential axis
//! vibration_amplitude = 0.0 # m, non-rigid mounting: Δr = A sin(2πνt + φ) along the bar
//! vibration_frequency_hz = 0.0
//! vibration_phase = 0.0     # rad
//! burst_amplitude = 0.0     # m, peak of Δr = B (s/τ) e^(1−s/τ) sin(2πν_b s) after each impact
//! burst_frequency_hz = 0.0
//! burst_decay_s = 0.0       # τ, s (> 0 when burst_amplitude is set)
//!
//! [impacts]                 # when the bursts are excited
//! first_s = 4.0             # s, the first impact (none without this key)
//! period_s = 0.0            # s between impacts, 0 = a single impact
//! count = 0                 # number of impacts, 0 = no limit
//!
//! [clock]
//! drift_ppm = 0.0           # board time runs (1 + drift_ppm·1e-6) × true time, |·| ≤ 10⁴
//!
//! [adc]
//! channel_skew_s = 0.0      # s, channel a(i+1) converted at k/fs + i·skew; 7·skew < 1/fs
//!
//! [resolver]
//! zero_offset = 0.3         # rad
//! bits = 16                 # resolution, 1..16 bits per turn
//! harmonic_amplitude_rad = 0.0
//! harmonic_order = 0        # n, cycles per turn
//! harmonic_phase_rad = 0.0
//!
//! [out_of_plane.upper]      # and [out_of_plane.lower]; each angle β0 + βA sin(2πft + φ)
//! abduction = 0.0           # rad, the bar turned out of the plane about its tangential axis
//! abduction_amplitude = 0.0 # rad
//! abduction_phase = 0.0     # rad
//! rotation = 0.0            # rad, the bar turned about its own long axis
//! rotation_amplitude = 0.0  # rad
//! rotation_phase = 0.0      # rad
//! frequency_hz = 0.0
//!
//! [knee]
//! slide_coefficient = 0.0   # m/rad², the lower bar's sites sit Δ(ψ) = c·ψ² further out
//!
//! [drive]                   # the hip drive of the `driven` scenario (crate::drive)
//! bandwidth_hz = 20.0       # position loop, 0 < · ≤ 200
//! damping_ratio = 1.0       # position loop, 0 < · ≤ 10
//! torque_limit_nm = 20.0    # N·m, > 0
//! fault_at_s = 3.0          # s of board time: the drive reports a fault and disables (none without this key)
//! samples_stop_at_s = 3.0   # s of board time: the board's samples stop, the drive's MOTOR_FB goes on (none without it)
//! ```
//!
//! Displacements along a bar (`vibration_*`, `burst_*`, the knee's slide) are
//! along its radial axis `z_i`, away from the hip. The equations of each
//! departure are in [`crate::truth`].

use std::f64::consts::{FRAC_PI_4, SQRT_2, TAU};

use acc8r_proto::icd::{NOMINAL_LSB_PER_G, RESOLVER_COUNTS_PER_REV};
use estimator::{G_MPS2, N_CHANNELS};
use serde::{Deserialize, Serialize};
use toml::Spanned;

use crate::drive::DriveModel;

/// Default white-noise density of each channel, m/s²/√Hz (25 µg/√Hz).
pub const DEFAULT_NOISE_DENSITY_MPS2_RTHZ: f64 = 2.45e-4;
/// Default anti-alias cut-off (−3 dB), Hz.
pub const DEFAULT_ANTI_ALIAS_CUTOFF_HZ: f64 = 40.0;
/// Default resolver mechanical zero offset, rad.
pub const DEFAULT_RESOLVER_ZERO_OFFSET_RAD: f64 = 0.3;

/// Default resolver resolution, bits per revolution (the ICD field's width).
pub const DEFAULT_RESOLVER_BITS: u32 = 16;
/// Largest clock drift accepted, ppm (1 %).
pub const MAX_CLOCK_DRIFT_PPM: f64 = 1e4;

/// One accelerometer channel's errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChannelModel {
    /// Scale factor on the true specific force (1 = nominal).
    pub gain: f64,
    /// Offset added after the gain, m/s².
    pub bias_mps2: f64,
    /// White-noise amplitude spectral density (one-sided), m/s²/√Hz, on the
    /// analog signal before the anti-alias filter.
    pub noise_density_mps2_rthz: f64,
    /// In-plane turn of the sensitive axis, rad, counter-clockwise (in the
    /// bar's sensor plane) from its nominal direction.
    #[serde(default)]
    pub misalignment_rad: f64,
    /// Extra white noise per sample, m/s² (standard deviation), added after
    /// sampling (not filtered).
    #[serde(default)]
    pub white_std_mps2: f64,
    /// Bias random walk, m/s² per √s: the bias wanders from `bias_mps2` with
    /// standard deviation `σ·√t` after `t` seconds.
    #[serde(default)]
    pub bias_random_walk_mps2_rts: f64,
    /// A stuck channel: it always reports these counts, whatever it feels
    /// (`None`: a working channel). At a rail it also has its overrange flag.
    #[serde(default)]
    pub stuck_at_counts: Option<i16>,
}

impl Default for ChannelModel {
    fn default() -> Self {
        Self {
            gain: 1.0,
            bias_mps2: 0.0,
            noise_density_mps2_rthz: DEFAULT_NOISE_DENSITY_MPS2_RTHZ,
            misalignment_rad: 0.0,
            white_std_mps2: 0.0,
            bias_random_walk_mps2_rts: 0.0,
            stuck_at_counts: None,
        }
    }
}

/// The resolver's errors.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResolverModel {
    /// Mechanical zero offset, rad: the ψ at which the resolver reads 0 counts.
    pub zero_offset_rad: f64,
    /// Resolution, bits per revolution, 1 to 16: the reading is quantised to
    /// `2^bits` steps and reported in the ICD's 16-bit field (the low
    /// `16 − bits` bits zero).
    #[serde(default = "default_resolver_bits")]
    pub bits: u32,
    /// Amplitude of the harmonic error, rad: the resolver reads
    /// `φ + A sin(n φ + phase)` at shaft angle `φ = ψ − zero_offset`.
    #[serde(default)]
    pub harmonic_amplitude_rad: f64,
    /// Order `n` of the harmonic error (cycles per revolution).
    #[serde(default)]
    pub harmonic_order: u32,
    /// Phase of the harmonic error, rad.
    #[serde(default)]
    pub harmonic_phase_rad: f64,
}

fn default_resolver_bits() -> u32 {
    DEFAULT_RESOLVER_BITS
}

impl Default for ResolverModel {
    fn default() -> Self {
        Self {
            zero_offset_rad: DEFAULT_RESOLVER_ZERO_OFFSET_RAD,
            bits: DEFAULT_RESOLVER_BITS,
            harmonic_amplitude_rad: 0.0,
            harmonic_order: 0,
            harmonic_phase_rad: 0.0,
        }
    }
}

impl ResolverModel {
    /// The resolver's counts for knee angle `psi_rad`, with its resolution
    /// and harmonic error ([`resolver_counts`] when both are nominal).
    pub fn counts(&self, psi_rad: f64) -> u16 {
        let phi = psi_rad - self.zero_offset_rad;
        let phi = if self.harmonic_amplitude_rad == 0.0 {
            phi
        } else {
            phi + self.harmonic_amplitude_rad
                * (f64::from(self.harmonic_order) * phi + self.harmonic_phase_rad).sin()
        };
        quantise_turn(phi, self.bits)
    }
}

/// One sensor site's errors and mounting (`[sites.s1]` … `[sites.s4]`).
/// Displacements along the bar are along its radial axis `z_i = u_i`
/// (away from the hip on both bars).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct SiteModel {
    /// True distance from the knee minus the rig file's, m.
    pub distance_error_m: f64,
    /// True site off the bar's centre line, m, along the tangential axis `y_i`.
    pub offset_m: f64,
    /// A non-rigid mounting: the site vibrates along the bar,
    /// `Δr = A sin(2π ν t + φ)`; amplitude `A`, m.
    pub vibration_amplitude_m: f64,
    /// Vibration frequency `ν`, Hz.
    pub vibration_frequency_hz: f64,
    /// Vibration phase `φ` at `t = 0`, rad.
    pub vibration_phase_rad: f64,
    /// Burst excited at each impact ([`ImpactModel`]): after an impact at
    /// `t_j`, `Δr = B (s/τ) e^(1 − s/τ) sin(2π ν_b s)` with `s = t − t_j`; the
    /// envelope's peak `B`, m, reached `τ` after the impact.
    pub burst_amplitude_m: f64,
    /// Burst ring frequency `ν_b`, Hz.
    pub burst_frequency_hz: f64,
    /// Burst envelope time constant `τ`, s.
    pub burst_decay_s: f64,
}

/// The board's clock (`[clock]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ClockModel {
    /// Board time runs `(1 + drift_ppm·1e-6)` × true time: the board samples
    /// at `k/fs` of its own time, which is `k/(fs·(1 + drift))` of true time.
    pub drift_ppm: f64,
}

impl ClockModel {
    /// Board seconds per true second, `1 + drift_ppm·1e-6`.
    pub fn rate(&self) -> f64 {
        1.0 + self.drift_ppm * 1e-6
    }
}

/// The multiplexed ADC (`[adc]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct AdcModel {
    /// Sampling skew, s of board time: channel `a(i+1)` of sample `k` is
    /// converted at `k/fs + i·skew` (a1 at `k/fs`); the scan of all eight
    /// must fit in one sample period, `7·skew < 1/fs`. The resolver is read
    /// at `k/fs`.
    pub channel_skew_s: f64,
}

/// One bar's motion out of the swing plane (`[out_of_plane.upper]`,
/// `[out_of_plane.lower]`), each angle `β(t) = β0 + βA sin(2π f t + φ)`.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct BarTilt {
    /// Abduction `α0`, rad: the bar turned out of the plane about its
    /// tangential axis through its proximal joint (hip or knee).
    pub abduction_rad: f64,
    /// Sinusoidal part of the abduction, rad.
    pub abduction_amplitude_rad: f64,
    /// Phase of the abduction's sinusoidal part, rad.
    pub abduction_phase_rad: f64,
    /// Axial rotation `ρ0`, rad: the bar turned about its own long axis.
    pub rotation_rad: f64,
    /// Sinusoidal part of the rotation, rad.
    pub rotation_amplitude_rad: f64,
    /// Phase of the rotation's sinusoidal part, rad.
    pub rotation_phase_rad: f64,
    /// Frequency of both sinusoidal parts, Hz.
    pub frequency_hz: f64,
}

impl BarTilt {
    /// True when the bar stays in the plane.
    pub fn is_planar(&self) -> bool {
        self.abduction_rad == 0.0
            && self.abduction_amplitude_rad == 0.0
            && self.rotation_rad == 0.0
            && self.rotation_amplitude_rad == 0.0
    }
}

/// Out-of-plane motion of the bars (`[out_of_plane]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct OutOfPlaneModel {
    /// The upper bar (θ1).
    pub upper: BarTilt,
    /// The lower bar (θ2).
    pub lower: BarTilt,
}

/// A knee that is not a perfect hinge (`[knee]`).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct KneeModel {
    /// The centre of rotation slides along the lower bar with the knee angle:
    /// the lower bar's sites sit `Δ(ψ) = c·ψ²` further along it than on a
    /// hinge; `c`, m/rad².
    pub slide_coefficient_m_per_rad2: f64,
}

/// When impacts excite the sites' bursts (`[impacts]`): at `first_s`, then
/// every `period_s` (0: once), `count` of them (0: no limit).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default)]
pub struct ImpactModel {
    /// Time of the first impact, s of true time; `None`: no impacts.
    pub first_s: Option<f64>,
    /// Time between impacts, s; 0 for a single impact.
    pub period_s: f64,
    /// Number of impacts; 0 for no limit (with a period).
    pub count: u32,
}

impl ImpactModel {
    /// Times of the impacts in `[from_s, to_s]`, in order.
    pub fn times_between(&self, from_s: f64, to_s: f64) -> impl Iterator<Item = f64> {
        let (first, period, count) = (self.first_s, self.period_s, self.count);
        let (k0, k1) = match first {
            None => (1, 0),
            Some(_) if to_s < from_s => (1, 0),
            Some(t0) if period > 0.0 => {
                let k0 = ((from_s - t0) / period).ceil().max(0.0);
                let mut k1 = ((to_s - t0) / period).floor();
                if count > 0 {
                    k1 = k1.min(f64::from(count) - 1.0);
                }
                (k0 as u64, if k1 < 0.0 { 0 } else { k1 as u64 + 1 })
            }
            Some(t0) => (0, u64::from((from_s..=to_s).contains(&t0))),
        };
        let t0 = first.unwrap_or(0.0);
        (k0..k1.max(k0)).map(move |k| t0 + k as f64 * period)
    }
}

/// The simulated board: per-channel errors, the resolver, the anti-alias
/// filter, the ADC and clock; and the sensors' true mounting and the model
/// violations the estimator does not know about (module docs).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BoardModel {
    /// Channels `a1..a8` (index 0 is `a1`).
    pub channels: [ChannelModel; N_CHANNELS],
    /// The knee resolver.
    pub resolver: ResolverModel,
    /// Anti-alias (second-order Butterworth) cut-off, Hz; at most the sample rate.
    pub anti_alias_cutoff_hz: f64,
    /// Sites `s1..s4` (index 0 is `s1`).
    #[serde(default)]
    pub sites: [SiteModel; 4],
    /// The board clock.
    #[serde(default)]
    pub clock: ClockModel,
    /// The multiplexed ADC.
    #[serde(default)]
    pub adc: AdcModel,
    /// Out-of-plane motion of the bars.
    #[serde(default)]
    pub out_of_plane: OutOfPlaneModel,
    /// The knee's departure from a hinge.
    #[serde(default)]
    pub knee: KneeModel,
    /// Impacts that excite the sites' bursts.
    #[serde(default)]
    pub impacts: ImpactModel,
    /// The hip drive (used by the `driven` scenario).
    #[serde(default)]
    pub drive: DriveModel,
}

impl Default for BoardModel {
    fn default() -> Self {
        Self {
            channels: [ChannelModel::default(); N_CHANNELS],
            resolver: ResolverModel::default(),
            anti_alias_cutoff_hz: DEFAULT_ANTI_ALIAS_CUTOFF_HZ,
            sites: [SiteModel::default(); 4],
            clock: ClockModel::default(),
            adc: AdcModel::default(),
            out_of_plane: OutOfPlaneModel::default(),
            knee: KneeModel::default(),
            impacts: ImpactModel::default(),
            drive: DriveModel::default(),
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

/// What a real-valued key must be (board file, [`BoardModel::validate`] and
/// the scenarios' parameters), with the reason given when it is not.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Rule {
    Finite,
    Positive,
    NonNegative,
    Drift,
}

impl Rule {
    pub(crate) fn check(self, value: f64) -> Result<(), &'static str> {
        match self {
            Rule::Finite if value.is_finite() => Ok(()),
            Rule::Finite => Err("must be a finite number"),
            Rule::Positive if value.is_finite() && value > 0.0 => Ok(()),
            Rule::Positive => Err("must be a finite number greater than zero"),
            Rule::NonNegative if value.is_finite() && value >= 0.0 => Ok(()),
            Rule::NonNegative => Err("must be a finite number, zero or more"),
            Rule::Drift if value.is_finite() && value.abs() <= MAX_CLOCK_DRIFT_PPM => Ok(()),
            Rule::Drift => Err("must be a finite number from −10000 to 10000 ppm"),
        }
    }
}

/// An integer key's range and what it must be.
#[derive(Debug, Clone, Copy)]
struct IntRule(i64, i64, &'static str);

const GAIN_RULE: Rule = Rule::Positive;
const BIAS_RULE: Rule = Rule::Finite;
const NOISE_RULE: Rule = Rule::NonNegative;
const ZERO_OFFSET_RULE: Rule = Rule::Finite;
const BITS_RULE: IntRule = IntRule(1, 16, "must be a whole number of bits from 1 to 16");
const ORDER_RULE: IntRule = IntRule(0, 1000, "must be a whole number from 0 to 1000");
const STUCK_RULE: IntRule = IntRule(
    i16::MIN as i64,
    i16::MAX as i64,
    "must be a whole number of counts from −32768 to 32767",
);
const COUNT_RULE: IntRule = IntRule(0, u32::MAX as i64, "must be a whole number, zero or more");

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct BoardFile {
    #[serde(default)]
    channels: ChannelsFile,
    #[serde(default)]
    resolver: ResolverFile,
    #[serde(default)]
    sites: SitesFile,
    #[serde(default)]
    clock: ClockFile,
    #[serde(default)]
    adc: AdcFile,
    #[serde(default)]
    out_of_plane: OutOfPlaneFile,
    #[serde(default)]
    knee: KneeFile,
    #[serde(default)]
    impacts: ImpactsFile,
    #[serde(default)]
    drive: DriveFile,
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
    misalignment: Option<Spanned<f64>>,
    white_std: Option<Spanned<f64>>,
    bias_random_walk: Option<Spanned<f64>>,
    stuck_at: Option<Spanned<i64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ResolverFile {
    zero_offset: Option<Spanned<f64>>,
    bits: Option<Spanned<i64>>,
    harmonic_amplitude_rad: Option<Spanned<f64>>,
    harmonic_order: Option<Spanned<i64>>,
    harmonic_phase_rad: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SitesFile {
    s1: Option<SiteFile>,
    s2: Option<SiteFile>,
    s3: Option<SiteFile>,
    s4: Option<SiteFile>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct SiteFile {
    distance_error: Option<Spanned<f64>>,
    offset: Option<Spanned<f64>>,
    vibration_amplitude: Option<Spanned<f64>>,
    vibration_frequency_hz: Option<Spanned<f64>>,
    vibration_phase: Option<Spanned<f64>>,
    burst_amplitude: Option<Spanned<f64>>,
    burst_frequency_hz: Option<Spanned<f64>>,
    burst_decay_s: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ClockFile {
    drift_ppm: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct AdcFile {
    channel_skew_s: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct OutOfPlaneFile {
    upper: Option<BarTiltFile>,
    lower: Option<BarTiltFile>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct BarTiltFile {
    abduction: Option<Spanned<f64>>,
    abduction_amplitude: Option<Spanned<f64>>,
    abduction_phase: Option<Spanned<f64>>,
    rotation: Option<Spanned<f64>>,
    rotation_amplitude: Option<Spanned<f64>>,
    rotation_phase: Option<Spanned<f64>>,
    frequency_hz: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct KneeFile {
    slide_coefficient: Option<Spanned<f64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct ImpactsFile {
    first_s: Option<Spanned<f64>>,
    period_s: Option<Spanned<f64>>,
    count: Option<Spanned<i64>>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct DriveFile {
    bandwidth_hz: Option<Spanned<f64>>,
    damping_ratio: Option<Spanned<f64>>,
    torque_limit_nm: Option<Spanned<f64>>,
    fault_at_s: Option<Spanned<f64>>,
    samples_stop_at_s: Option<Spanned<f64>>,
}

/// Line and column (both from 1) of byte `offset` in `text`: where a TOML
/// value's span starts, for messages (board files here, rig files in `rig`).
pub fn line_column(text: &str, offset: usize) -> (usize, usize) {
    let before = text.get(..offset).unwrap_or(text);
    let line = before.matches('\n').count() + 1;
    let column = before.rsplit('\n').next().map_or(0, |l| l.chars().count()) + 1;
    (line, column)
}

/// Every real-valued key of the board model: its file key, rule and place.
/// One table for parsing and for [`BoardModel::validate`], so the two cannot
/// disagree.
fn real_keys(m: &mut BoardModel) -> Vec<(String, Rule, &mut f64)> {
    let mut out: Vec<(String, Rule, &mut f64)> = Vec::new();
    for (i, c) in m.channels.iter_mut().enumerate() {
        let n = i + 1;
        out.push((format!("channels.a{n}.bias"), BIAS_RULE, &mut c.bias_mps2));
        out.push((format!("channels.a{n}.gain"), GAIN_RULE, &mut c.gain));
        out.push((
            format!("channels.a{n}.noise_density"),
            NOISE_RULE,
            &mut c.noise_density_mps2_rthz,
        ));
        out.push((
            format!("channels.a{n}.misalignment"),
            Rule::Finite,
            &mut c.misalignment_rad,
        ));
        out.push((
            format!("channels.a{n}.white_std"),
            Rule::NonNegative,
            &mut c.white_std_mps2,
        ));
        out.push((
            format!("channels.a{n}.bias_random_walk"),
            Rule::NonNegative,
            &mut c.bias_random_walk_mps2_rts,
        ));
    }
    let r = &mut m.resolver;
    out.push((
        "resolver.zero_offset".into(),
        ZERO_OFFSET_RULE,
        &mut r.zero_offset_rad,
    ));
    out.push((
        "resolver.harmonic_amplitude_rad".into(),
        Rule::Finite,
        &mut r.harmonic_amplitude_rad,
    ));
    out.push((
        "resolver.harmonic_phase_rad".into(),
        Rule::Finite,
        &mut r.harmonic_phase_rad,
    ));
    for (i, st) in m.sites.iter_mut().enumerate() {
        let n = i + 1;
        let k = |name: &str| format!("sites.s{n}.{name}");
        out.push((k("distance_error"), Rule::Finite, &mut st.distance_error_m));
        out.push((k("offset"), Rule::Finite, &mut st.offset_m));
        out.push((
            k("vibration_amplitude"),
            Rule::Finite,
            &mut st.vibration_amplitude_m,
        ));
        out.push((
            k("vibration_frequency_hz"),
            Rule::NonNegative,
            &mut st.vibration_frequency_hz,
        ));
        out.push((
            k("vibration_phase"),
            Rule::Finite,
            &mut st.vibration_phase_rad,
        ));
        out.push((
            k("burst_amplitude"),
            Rule::Finite,
            &mut st.burst_amplitude_m,
        ));
        out.push((
            k("burst_frequency_hz"),
            Rule::NonNegative,
            &mut st.burst_frequency_hz,
        ));
        out.push((k("burst_decay_s"), Rule::NonNegative, &mut st.burst_decay_s));
    }
    out.push((
        "clock.drift_ppm".into(),
        Rule::Drift,
        &mut m.clock.drift_ppm,
    ));
    out.push((
        "adc.channel_skew_s".into(),
        Rule::NonNegative,
        &mut m.adc.channel_skew_s,
    ));
    for (bar, t) in [
        ("upper", &mut m.out_of_plane.upper),
        ("lower", &mut m.out_of_plane.lower),
    ] {
        let k = |name: &str| format!("out_of_plane.{bar}.{name}");
        out.push((k("abduction"), Rule::Finite, &mut t.abduction_rad));
        out.push((
            k("abduction_amplitude"),
            Rule::Finite,
            &mut t.abduction_amplitude_rad,
        ));
        out.push((
            k("abduction_phase"),
            Rule::Finite,
            &mut t.abduction_phase_rad,
        ));
        out.push((k("rotation"), Rule::Finite, &mut t.rotation_rad));
        out.push((
            k("rotation_amplitude"),
            Rule::Finite,
            &mut t.rotation_amplitude_rad,
        ));
        out.push((k("rotation_phase"), Rule::Finite, &mut t.rotation_phase_rad));
        out.push((k("frequency_hz"), Rule::NonNegative, &mut t.frequency_hz));
    }
    out.push((
        "knee.slide_coefficient".into(),
        Rule::Finite,
        &mut m.knee.slide_coefficient_m_per_rad2,
    ));
    out.push((
        "impacts.period_s".into(),
        Rule::NonNegative,
        &mut m.impacts.period_s,
    ));
    out
}

/// The file's value for each key of [`real_keys`], in the same order.
fn real_values(f: &BoardFile) -> Vec<&Option<Spanned<f64>>> {
    const NONE: &Option<Spanned<f64>> = &None;
    let mut out = Vec::new();
    let c = &f.channels;
    for ch in [&c.a1, &c.a2, &c.a3, &c.a4, &c.a5, &c.a6, &c.a7, &c.a8] {
        match ch {
            Some(ch) => out.extend([
                &ch.bias,
                &ch.gain,
                &ch.noise_density,
                &ch.misalignment,
                &ch.white_std,
                &ch.bias_random_walk,
            ]),
            None => out.extend([NONE; 6]),
        }
    }
    let r = &f.resolver;
    out.extend([
        &r.zero_offset,
        &r.harmonic_amplitude_rad,
        &r.harmonic_phase_rad,
    ]);
    let st = &f.sites;
    for site in [&st.s1, &st.s2, &st.s3, &st.s4] {
        match site {
            Some(x) => out.extend([
                &x.distance_error,
                &x.offset,
                &x.vibration_amplitude,
                &x.vibration_frequency_hz,
                &x.vibration_phase,
                &x.burst_amplitude,
                &x.burst_frequency_hz,
                &x.burst_decay_s,
            ]),
            None => out.extend([NONE; 8]),
        }
    }
    out.push(&f.clock.drift_ppm);
    out.push(&f.adc.channel_skew_s);
    for bar in [&f.out_of_plane.upper, &f.out_of_plane.lower] {
        match bar {
            Some(t) => out.extend([
                &t.abduction,
                &t.abduction_amplitude,
                &t.abduction_phase,
                &t.rotation,
                &t.rotation_amplitude,
                &t.rotation_phase,
                &t.frequency_hz,
            ]),
            None => out.extend([NONE; 7]),
        }
    }
    out.push(&f.knee.slide_coefficient);
    out.push(&f.impacts.period_s);
    out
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
        let invalid = |key: String, value: f64, start: usize, reason| {
            let (line, column) = line_column(text, start);
            BoardFileError::Invalid {
                key,
                value,
                line,
                column,
                reason,
            }
        };
        let mut model = Self::default();
        let values = real_values(&file);
        for ((key, rule, dst), v) in real_keys(&mut model).into_iter().zip(values) {
            if let Some(s) = v {
                let value = *s.get_ref();
                rule.check(value)
                    .map_err(|reason| invalid(key, value, s.span().start, reason))?;
                *dst = value;
            }
        }
        let int = |key: &str, v: &Option<Spanned<i64>>, IntRule(lo, hi, reason): IntRule| {
            v.as_ref()
                .map(|s| {
                    let value = *s.get_ref();
                    if (lo..=hi).contains(&value) {
                        Ok(value as u32)
                    } else {
                        Err(invalid(
                            key.to_owned(),
                            value as f64,
                            s.span().start,
                            reason,
                        ))
                    }
                })
                .transpose()
        };
        if let Some(b) = int("resolver.bits", &file.resolver.bits, BITS_RULE)? {
            model.resolver.bits = b;
        }
        if let Some(n) = int(
            "resolver.harmonic_order",
            &file.resolver.harmonic_order,
            ORDER_RULE,
        )? {
            model.resolver.harmonic_order = n;
        }
        if let Some(n) = int("impacts.count", &file.impacts.count, COUNT_RULE)? {
            model.impacts.count = n;
        }
        let c = &file.channels;
        for (i, ch) in [&c.a1, &c.a2, &c.a3, &c.a4, &c.a5, &c.a6, &c.a7, &c.a8]
            .into_iter()
            .enumerate()
        {
            let Some(stuck) = ch.as_ref().and_then(|ch| ch.stuck_at.as_ref()) else {
                continue;
            };
            let IntRule(lo, hi, reason) = STUCK_RULE;
            let value = *stuck.get_ref();
            if !(lo..=hi).contains(&value) {
                return Err(invalid(
                    format!("channels.a{}.stuck_at", i + 1),
                    value as f64,
                    stuck.span().start,
                    reason,
                ));
            }
            model.channels[i].stuck_at_counts = Some(value as i16);
        }
        let d = &file.drive;
        for (v, dst) in [
            (&d.bandwidth_hz, &mut model.drive.bandwidth_hz),
            (&d.damping_ratio, &mut model.drive.damping_ratio),
            (&d.torque_limit_nm, &mut model.drive.torque_limit_nm),
        ] {
            if let Some(s) = v {
                *dst = *s.get_ref();
            }
        }
        model.drive.fault_at_s = d.fault_at_s.as_ref().map(|s| *s.get_ref());
        model.drive.samples_stop_at_s = d.samples_stop_at_s.as_ref().map(|s| *s.get_ref());
        if let Err((key, value, reason)) = model.drive.check() {
            let span = match key {
                "drive.bandwidth_hz" => &d.bandwidth_hz,
                "drive.damping_ratio" => &d.damping_ratio,
                "drive.torque_limit_nm" => &d.torque_limit_nm,
                "drive.samples_stop_at_s" => &d.samples_stop_at_s,
                _ => &d.fault_at_s,
            };
            let start = span.as_ref().map_or(0, |s| s.span().start);
            return Err(invalid(key.into(), value, start, reason));
        }
        if let Some(s) = &file.impacts.first_s {
            let value = *s.get_ref();
            Rule::NonNegative.check(value).map_err(|reason| {
                invalid("impacts.first_s".into(), value, s.span().start, reason)
            })?;
            model.impacts.first_s = Some(value);
        }
        Ok(model)
    }

    /// Check every value (the simulator also checks the cut-off and the ADC
    /// skew against `fs`, and the true sites against the geometry).
    pub fn validate(&self) -> Result<(), BoardModelError> {
        let mut copy = *self;
        for (key, rule, value) in real_keys(&mut copy) {
            let value = *value;
            rule.check(value)
                .map_err(|reason| BoardModelError::Invalid { key, value, reason })?;
        }
        let int = |key: &str, value: u32, IntRule(lo, hi, reason): IntRule| {
            if (lo..=hi).contains(&i64::from(value)) {
                Ok(())
            } else {
                Err(BoardModelError::Invalid {
                    key: key.to_owned(),
                    value: f64::from(value),
                    reason,
                })
            }
        };
        int("resolver.bits", self.resolver.bits, BITS_RULE)?;
        int(
            "resolver.harmonic_order",
            self.resolver.harmonic_order,
            ORDER_RULE,
        )?;
        if let Some(t) = self.impacts.first_s {
            Rule::NonNegative
                .check(t)
                .map_err(|reason| BoardModelError::Invalid {
                    key: "impacts.first_s".into(),
                    value: t,
                    reason,
                })?;
        }
        for (i, st) in self.sites.iter().enumerate() {
            if st.burst_amplitude_m != 0.0 && st.burst_decay_s <= 0.0 {
                return Err(BoardModelError::Invalid {
                    key: format!("sites.s{}.burst_decay_s", i + 1),
                    value: st.burst_decay_s,
                    reason: "must be greater than zero when the site has a burst_amplitude",
                });
            }
        }
        self.drive
            .check()
            .map_err(|(key, value, reason)| BoardModelError::Invalid {
                key: key.to_owned(),
                value,
                reason,
            })?;
        Rule::Positive
            .check(self.anti_alias_cutoff_hz)
            .map_err(|reason| BoardModelError::Invalid {
                key: "anti_alias_cutoff_hz".to_owned(),
                value: self.anti_alias_cutoff_hz,
                reason,
            })?;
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
            let mut v = format!(
                "gain {} · bias {} m/s² · noise {} m/s²/√Hz",
                c.gain, c.bias_mps2, c.noise_density_mps2_rthz
            );
            if c.misalignment_rad != 0.0 {
                v += &format!(" · misalignment {} rad", c.misalignment_rad);
            }
            if c.white_std_mps2 != 0.0 {
                v += &format!(" · white {} m/s²", c.white_std_mps2);
            }
            if c.bias_random_walk_mps2_rts != 0.0 {
                v += &format!(" · bias walk {} m/s²/√s", c.bias_random_walk_mps2_rts);
            }
            if let Some(stuck) = c.stuck_at_counts {
                v += &format!(" · stuck at {stuck} counts");
            }
            out.push((format!("board.channels.a{}", i + 1), v));
        }
        // The newer errors only when set, so a default board's details read
        // as they always have.
        let defaults = Self::default();
        let r = &self.resolver;
        if (r.bits, r.harmonic_amplitude_rad) != (DEFAULT_RESOLVER_BITS, 0.0) {
            out.push((
                "board.resolver".to_owned(),
                format!(
                    "{} bits · harmonic {} rad × sin({}φ + {} rad)",
                    r.bits, r.harmonic_amplitude_rad, r.harmonic_order, r.harmonic_phase_rad
                ),
            ));
        }
        for (i, st) in self.sites.iter().enumerate() {
            if *st != SiteModel::default() {
                out.push((format!("board.sites.s{}", i + 1), format!("{st:?}")));
            }
        }
        if self.clock != defaults.clock {
            out.push((
                "board.clock.drift_ppm".to_owned(),
                format!("{}", self.clock.drift_ppm),
            ));
        }
        if self.adc != defaults.adc {
            out.push((
                "board.adc.channel_skew_s".to_owned(),
                format!("{}", self.adc.channel_skew_s),
            ));
        }
        if self.out_of_plane != defaults.out_of_plane {
            out.push((
                "board.out_of_plane".to_owned(),
                format!("{:?}", self.out_of_plane),
            ));
        }
        if self.knee != defaults.knee {
            out.push((
                "board.knee.slide_coefficient".to_owned(),
                format!("{}", self.knee.slide_coefficient_m_per_rad2),
            ));
        }
        if self.impacts != defaults.impacts {
            out.push(("board.impacts".to_owned(), format!("{:?}", self.impacts)));
        }
        if self.drive != defaults.drive {
            out.push(("board.drive".to_owned(), format!("{:?}", self.drive)));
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
    quantise_turn(psi_rad - zero_offset_rad, DEFAULT_RESOLVER_BITS)
}

/// Shaft angle `phi_rad` quantised to `2^bits` steps per turn, in the ICD's
/// 16-bit field: `(round(φ/2π · 2^bits) mod 2^bits) · 2^(16 − bits)`.
/// `bits` is clamped to 1..=16; a non-finite angle reads 0.
pub fn quantise_turn(phi_rad: f64, bits: u32) -> u16 {
    let bits = bits.clamp(1, 16);
    let steps = if bits == 16 {
        RESOLVER_COUNTS_PER_REV
    } else {
        f64::from(1u32 << bits)
    };
    let c = (phi_rad.rem_euclid(TAU) / TAU * steps).round();
    if c.is_finite() {
        // c ∈ [0, 2^bits]; 2^bits is one full turn, i.e. 0.
        (((c as u32) % (1u32 << bits)) << (16 - bits)) as u16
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
    fn every_real_key_is_read_from_its_own_place_in_the_file() {
        // real_keys (the model) and real_values (the file) must list the
        // same keys in the same order. Setting each key alone to NaN (which
        // every rule refuses) must be refused under that key's name, and
        // setting it to a valid value must change exactly that field.
        let mut model = BoardModel::default();
        let keys: Vec<(String, Rule)> = real_keys(&mut model)
            .into_iter()
            .map(|(k, r, _)| (k, r))
            .collect();
        assert_eq!(keys.len(), real_values(&BoardFile::default()).len());
        for (i, (key, rule)) in keys.iter().enumerate() {
            let msg = BoardModel::from_toml_str(&format!("{key} = nan\n"))
                .unwrap_err()
                .to_string();
            assert!(msg.contains(&format!("{key} = NaN")), "{key}: {msg}");
            let value = match rule {
                Rule::Drift => 12.5,
                _ => 0.625,
            };
            let mut parsed = BoardModel::from_toml_str(&format!("{key} = {value}\n")).unwrap();
            let fields: Vec<f64> = real_keys(&mut parsed)
                .into_iter()
                .map(|(_, _, v)| *v)
                .collect();
            let defaults: Vec<f64> = real_keys(&mut BoardModel::default())
                .into_iter()
                .map(|(_, _, v)| *v)
                .collect();
            for (j, (f, d)) in fields.iter().zip(&defaults).enumerate() {
                if j == i {
                    assert_eq!(*f, value, "{key}");
                } else {
                    assert_eq!(f, d, "{key} changed {}", keys[j].0);
                }
            }
        }
    }

    #[test]
    fn stuck_at_is_read_and_checked() {
        let b = BoardModel::from_toml_str("[channels.a4]\nstuck_at = -4096\n").unwrap();
        assert_eq!(b.channels[3].stuck_at_counts, Some(-4096));
        assert_eq!(b.channels[2].stuck_at_counts, None);
        let err = BoardModel::from_toml_str("[channels.a2]\n\nstuck_at = 40000\n")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("channels.a2.stuck_at") && err.contains("line 3"),
            "{err}"
        );
        assert!(BoardModel::from_toml_str("[channels.a2]\nstuck_at = 1.5\n").is_err());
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
