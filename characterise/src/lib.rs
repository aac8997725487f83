//! # characterise — how quiet and how stable is each channel, how steady the clock
//!
//! The numerics of `rig characterise` (docs/characterisation.md), on a
//! recording of the rig at rest. Pure math: no I/O, no clock, no threads;
//! everything streams sample by sample in memory bounded independently of
//! the record's length.
//!
//! * [`welch`]: Welch power spectral density (Hann, 50 % overlap, one-sided,
//!   density scaling), segments averaged as they arrive; the noise density
//!   over a band ([`welch::Psd::band`]).
//! * [`allan`]: overlapping Allan deviation at octave-spaced τ with
//!   confidence intervals from equivalent degrees of freedom, as a cascade
//!   of decimated phase buffers.
//! * [`fit`]: white noise (`−½` slope at τ = 1 s), bias instability (the
//!   Allan floor over 0.664) and rate random walk (`+½` slope at τ = 3 s).
//! * [`stats`]: moments, a straight-line fit, runs of one value.
//! * [`timing`]: board-time jitter, missing samples, host receive jitter,
//!   board clock against host clock in ppm.
//! * [`ChannelAnalyser`]: all of it for one channel, with the stuck and
//!   saturated checks; [`noisier_than_siblings`] compares channels.
//!
//! Memory per channel with the defaults at `fs`: the Welch segment
//! (`n = 2^⌈log2 4fs⌉` samples: 2048 at 500 Hz, 8192 at 2 kHz) three times
//! over (ring, FFT input, window) plus `n/2 + 1` accumulated bins, and the
//! Allan cascade's at most 135 KiB: under 0.4 MiB per channel at 2 kHz,
//! whatever the duration ([`ChannelAnalyser::memory_bytes`]).
//!
//! ```
//! use characterise::{ChannelAnalyser, ChannelConfig};
//!
//! let cfg = ChannelConfig::new(500.0);
//! let mut ch = ChannelAnalyser::new(&cfg);
//! for k in 0..20_000 {
//!     // A deterministic stand-in for noise: ±1 mm/s² alternating.
//!     let s = if k % 2 == 0 { 1 } else { -1 };
//!     ch.push(f64::from(s) * 1e-3, i64::from(s), false);
//! }
//! let f = ch.finish();
//! assert!((f.std - 1e-3).abs() < 1e-6);
//! assert!(!f.stuck && f.at_rail == 0);
//! ```

pub mod allan;
pub mod fit;
pub mod stats;
pub mod timing;
pub mod welch;

use realfft::RealFftPlanner;
use serde::{Deserialize, Serialize};

/// The FFT planner channels share ([`ChannelAnalyser::with_planner`]).
pub type FftPlanner = RealFftPlanner<f64>;

pub use allan::{AllanCascade, AllanPoint, NoiseType};
pub use fit::{allan_floor, fit_noise_terms, AllanFloor, NoiseFit, FLICKER_FLOOR_FACTOR};
pub use stats::{LineFit, Moments, Runs};
pub use timing::{Timing, TimingFigures};
pub use welch::{default_segment_len, BandDensity, Psd, Welch};

/// How one channel is analysed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ChannelConfig {
    /// Sample rate, Hz.
    pub fs_hz: f64,
    /// Welch segment length, samples.
    pub segment_len: usize,
    /// Band the noise density is averaged over, Hz.
    pub band_hz: (f64, f64),
    /// Allan τ up to this fraction of the record (0.1: a tenth).
    pub allan_max_fraction: f64,
    /// Noise terms fitted from this τ up, s.
    pub fit_tau_min_s: f64,
    /// A run of one raw value at least this long marks the channel stuck, samples.
    pub stuck_run_samples: u64,
    /// Allan lag cap ([`allan::DEFAULT_LAG_CAP`]).
    pub allan_lag_cap: u64,
}

/// Default noise band, Hz: well below a 40 Hz anti-alias filter (its power
/// response is within 0.4 % of 1 up to 10 Hz) and above the slow bias
/// wander.
pub const DEFAULT_BAND_HZ: (f64, f64) = (1.0, 10.0);
/// Default shortest τ of the noise-term fit, s.
pub const DEFAULT_FIT_TAU_MIN_S: f64 = 0.1;
/// Default run that marks a channel stuck, s.
pub const DEFAULT_STUCK_RUN_S: f64 = 1.0;

impl ChannelConfig {
    /// The defaults at `fs_hz` (segment of [`default_segment_len`], band
    /// [`DEFAULT_BAND_HZ`], τ to a tenth of the record, fit from 0.1 s, stuck
    /// after one second of one value).
    pub fn new(fs_hz: f64) -> Self {
        Self {
            fs_hz,
            segment_len: default_segment_len(fs_hz),
            band_hz: DEFAULT_BAND_HZ,
            allan_max_fraction: 0.1,
            fit_tau_min_s: DEFAULT_FIT_TAU_MIN_S,
            stuck_run_samples: ((DEFAULT_STUCK_RUN_S * fs_hz).round() as u64).max(2),
            allan_lag_cap: allan::DEFAULT_LAG_CAP,
        }
    }
}

/// Streaming analysis of one channel.
#[derive(Debug)]
pub struct ChannelAnalyser {
    config: ChannelConfig,
    moments: Moments,
    welch: Welch,
    allan: AllanCascade,
    runs: Runs,
    at_rail: u64,
}

/// What [`ChannelAnalyser`] found, in the unit of the values pushed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ChannelFigures {
    /// Samples.
    pub samples: u64,
    /// Mean.
    pub mean: f64,
    /// Standard deviation.
    pub std: f64,
    /// Smallest value.
    pub min: f64,
    /// Largest value.
    pub max: f64,
    /// The Welch PSD (`segments == 0` when the record is shorter than a segment).
    pub psd: Psd,
    /// Mean density over the configured band.
    pub band: Option<BandDensity>,
    /// Overlapping Allan deviation, τ from one sample to the configured fraction.
    pub allan: Vec<AllanPoint>,
    /// Fitted noise terms.
    pub fit: Option<NoiseFit>,
    /// The Allan floor.
    pub floor: Option<AllanFloor>,
    /// Longest run of one raw value, samples.
    pub longest_run: u64,
    /// Its raw value.
    pub longest_run_value: Option<i64>,
    /// Samples equal to the one before.
    pub repeats: u64,
    /// Samples at a rail (saturated).
    pub at_rail: u64,
    /// The longest run reached [`ChannelConfig::stuck_run_samples`].
    pub stuck: bool,
}

impl ChannelAnalyser {
    /// A channel analysed as `config` says.
    pub fn new(config: &ChannelConfig) -> Self {
        Self::with_planner(config, &mut RealFftPlanner::new())
    }

    /// As [`ChannelAnalyser::new`], sharing an FFT planner between channels.
    pub fn with_planner(config: &ChannelConfig, planner: &mut RealFftPlanner<f64>) -> Self {
        Self {
            config: *config,
            moments: Moments::new(),
            welch: Welch::with_planner(config.fs_hz, config.segment_len, planner),
            allan: AllanCascade::with_lag_cap(1.0 / config.fs_hz, config.allan_lag_cap),
            runs: Runs::default(),
            at_rail: 0,
        }
    }

    /// Memory this analyser may hold at most, bytes (its buffers; the
    /// shared FFT plan aside).
    pub fn memory_bytes(&self) -> usize {
        let n = self.welch.segment_len();
        (3 * n + 2 * (n / 2 + 1)) * 8 + self.allan.max_memory_bytes()
    }

    /// One sample: its value (SI), its raw reading (for the stuck check) and
    /// whether it is at a rail.
    pub fn push(&mut self, value: f64, raw: i64, at_rail: bool) {
        self.moments.push(value);
        self.welch.push(value);
        self.allan.push(value);
        self.runs.push(raw);
        self.at_rail += u64::from(at_rail);
    }

    /// The figures (the analyser can go on taking samples).
    pub fn finish(&self) -> ChannelFigures {
        let c = &self.config;
        let psd = self.welch.psd();
        let band = psd.band(c.band_hz.0, c.band_hz.1);
        let allan = self.allan.curve(c.allan_max_fraction);
        let fit = fit_noise_terms(&allan, c.fit_tau_min_s);
        let floor = allan_floor(&allan);
        ChannelFigures {
            samples: self.moments.n,
            mean: self.moments.mean(),
            std: self.moments.std(),
            min: self.moments.min,
            max: self.moments.max,
            psd,
            band,
            allan,
            fit,
            floor,
            longest_run: self.runs.longest,
            longest_run_value: self.runs.longest_value,
            repeats: self.runs.repeats,
            at_rail: self.at_rail,
            stuck: self.runs.longest >= c.stuck_run_samples,
        }
    }
}

/// For each channel, whether its noise density exceeds `factor` times the
/// median of the others' (channels without a density, `None`, are neither
/// judged nor counted among the others).
pub fn noisier_than_siblings(densities: &[Option<f64>], factor: f64) -> Vec<bool> {
    (0..densities.len())
        .map(|i| {
            let Some(d) = densities[i] else { return false };
            let mut others: Vec<f64> = densities
                .iter()
                .enumerate()
                .filter(|&(j, _)| j != i)
                .filter_map(|(_, v)| *v)
                .collect();
            if others.is_empty() {
                return false;
            }
            others.sort_by(f64::total_cmp);
            let k = others.len();
            let median = if k % 2 == 1 {
                others[k / 2]
            } else {
                0.5 * (others[k / 2 - 1] + others[k / 2])
            };
            d > factor * median
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn siblings() {
        let d = [Some(1.0), Some(1.1), Some(0.9), Some(5.0), None, Some(1.0)];
        assert_eq!(
            noisier_than_siblings(&d, 2.0),
            [false, false, false, true, false, false]
        );
        assert_eq!(noisier_than_siblings(&[Some(3.0)], 2.0), [false]);
    }
}
