//! Welch's power spectral density, streaming.
//!
//! Segments of `n` samples (a power of two is fastest, any `n ≥ 4` works),
//! 50 % overlap (a new segment every `n/2` samples), each with its mean
//! removed (scipy's `detrend='constant'`) and a periodic Hann window
//! `w_i = ½(1 − cos(2πi/n))`. One-sided density scaling:
//!
//! ```text
//! P(f_k) = c_k · |Σ_i w_i x_i e^{−2πjik/n}|² / (fs · Σ_i w_i²),   f_k = k·fs/n,
//! c_k = 1 at k = 0 and k = n/2, 2 between,
//! ```
//!
//! averaged over the segments as they arrive, so memory is `O(n)` whatever
//! the record's length: the last `n` samples, the running sum of `n/2 + 1`
//! bins and the FFT's scratch. White noise of variance `σ²` sampled at `fs`
//! has `P = 2σ²/fs` everywhere but at DC and Nyquist.

use std::fmt;
use std::sync::Arc;

use realfft::num_complex::Complex;
use realfft::{RealFftPlanner, RealToComplex};
use serde::{Deserialize, Serialize};

/// Streaming Welch estimator of one signal.
pub struct Welch {
    fs_hz: f64,
    n: usize,
    hop: usize,
    window: Vec<f64>,
    window_power: f64,
    ring: Vec<f64>,
    pos: usize,
    pushed: u64,
    acc: Vec<f64>,
    segments: u64,
    fft: Arc<dyn RealToComplex<f64>>,
    input: Vec<f64>,
    output: Vec<Complex<f64>>,
    scratch: Vec<Complex<f64>>,
}

impl fmt::Debug for Welch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Welch")
            .field("fs_hz", &self.fs_hz)
            .field("n", &self.n)
            .field("segments", &self.segments)
            .finish_non_exhaustive()
    }
}

/// A one-sided power spectral density.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Psd {
    /// Bin frequencies `k·fs/n`, Hz, `k = 0..=n/2`.
    pub freq_hz: Vec<f64>,
    /// Density, (unit)²/Hz, one-sided.
    pub density: Vec<f64>,
    /// Segments averaged.
    pub segments: u64,
    /// Segment length, samples.
    pub segment_len: usize,
    /// Sample rate, Hz.
    pub fs_hz: f64,
}

/// The density averaged over a band.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BandDensity {
    /// Mean of the PSD bins in the band, (unit)²/Hz.
    pub psd: f64,
    /// Its square root, unit/√Hz.
    pub density_rthz: f64,
    /// Lowest bin frequency used, Hz.
    pub lo_hz: f64,
    /// Highest bin frequency used, Hz.
    pub hi_hz: f64,
    /// Bins averaged.
    pub bins: usize,
    /// Approximate equivalent degrees of freedom of `psd`: `2·K·bins·0.5`
    /// for `K` Hann segments at 50 % overlap (adjacent Hann bins and
    /// overlapping segments are each about half independent).
    pub edf: f64,
}

impl Psd {
    /// The mean density over the bins with `lo_hz ≤ f ≤ hi_hz` (`None` when
    /// no bin falls in the band or no segment was averaged).
    pub fn band(&self, lo_hz: f64, hi_hz: f64) -> Option<BandDensity> {
        if self.segments == 0 {
            return None;
        }
        let mut sum = 0.0;
        let (mut lo, mut hi, mut bins) = (f64::INFINITY, f64::NEG_INFINITY, 0usize);
        for (&f, &p) in self.freq_hz.iter().zip(&self.density) {
            if f >= lo_hz && f <= hi_hz {
                sum += p;
                lo = lo.min(f);
                hi = hi.max(f);
                bins += 1;
            }
        }
        (bins > 0).then(|| {
            let psd = sum / bins as f64;
            BandDensity {
                psd,
                density_rthz: psd.sqrt(),
                lo_hz: lo,
                hi_hz: hi,
                bins,
                edf: (self.segments as f64 * bins as f64).max(1.0),
            }
        })
    }
}

impl Welch {
    /// An estimator at `fs_hz` with segments of `n` samples (`n ≥ 4`, even).
    pub fn new(fs_hz: f64, n: usize) -> Self {
        Self::with_planner(fs_hz, n, &mut RealFftPlanner::new())
    }

    /// As [`Welch::new`], sharing `planner` (one FFT plan for many channels).
    pub fn with_planner(fs_hz: f64, n: usize, planner: &mut RealFftPlanner<f64>) -> Self {
        let n = n.max(4) & !1;
        let window: Vec<f64> = (0..n)
            .map(|i| 0.5 * (1.0 - (std::f64::consts::TAU * i as f64 / n as f64).cos()))
            .collect();
        let window_power = window.iter().map(|w| w * w).sum();
        let fft = planner.plan_fft_forward(n);
        let input = fft.make_input_vec();
        let output = fft.make_output_vec();
        let scratch = fft.make_scratch_vec();
        Self {
            fs_hz,
            n,
            hop: n / 2,
            window,
            window_power,
            ring: vec![0.0; n],
            pos: 0,
            pushed: 0,
            acc: vec![0.0; n / 2 + 1],
            segments: 0,
            fft,
            input,
            output,
            scratch,
        }
    }

    /// Segment length, samples.
    pub fn segment_len(&self) -> usize {
        self.n
    }

    /// One sample.
    pub fn push(&mut self, x: f64) {
        self.ring[self.pos] = x;
        self.pos += 1;
        if self.pos == self.n {
            self.pos = 0;
        }
        self.pushed += 1;
        if self.pushed >= self.n as u64
            && (self.pushed - self.n as u64).is_multiple_of(self.hop as u64)
        {
            self.segment();
        }
    }

    fn segment(&mut self) {
        // The ring's oldest sample is at `pos`.
        let (newer, older) = self.ring.split_at(self.pos);
        let mean = self.ring.iter().sum::<f64>() / self.n as f64;
        for ((dst, &x), &w) in self
            .input
            .iter_mut()
            .zip(older.iter().chain(newer))
            .zip(&self.window)
        {
            *dst = (x - mean) * w;
        }
        if self
            .fft
            .process_with_scratch(&mut self.input, &mut self.output, &mut self.scratch)
            .is_err()
        {
            // Lengths are the plan's own: cannot happen.
            return;
        }
        for (a, c) in self.acc.iter_mut().zip(&self.output) {
            *a += c.norm_sqr();
        }
        self.segments += 1;
    }

    /// Segments averaged so far.
    pub fn segments(&self) -> u64 {
        self.segments
    }

    /// The density so far (all zero with no complete segment).
    pub fn psd(&self) -> Psd {
        let half = self.n / 2;
        let k_segments = self.segments.max(1) as f64;
        let scale = 1.0 / (self.fs_hz * self.window_power * k_segments);
        let density = self
            .acc
            .iter()
            .enumerate()
            .map(|(k, &a)| {
                let c = if k == 0 || k == half { 1.0 } else { 2.0 };
                c * a * scale
            })
            .collect();
        Psd {
            freq_hz: (0..=half)
                .map(|k| k as f64 * self.fs_hz / self.n as f64)
                .collect(),
            density,
            segments: self.segments,
            segment_len: self.n,
            fs_hz: self.fs_hz,
        }
    }
}

/// The default segment length at `fs_hz`: the power of two at or above
/// `4·fs` (a resolution of 0.25 Hz or finer), at least 256.
pub fn default_segment_len(fs_hz: f64) -> usize {
    let want = (4.0 * fs_hz).ceil().max(256.0);
    if want.is_finite() && want < (1u64 << 24) as f64 {
        (want as usize).next_power_of_two()
    } else {
        1 << 24
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn a_sine_puts_its_power_in_its_bin() {
        // A sine of amplitude A has power A²/2; the Hann window spreads it
        // over a few bins whose sum times the bin width is that power.
        let (fs, n) = (100.0, 256);
        let mut w = Welch::new(fs, n);
        let f0 = 12.5; // bin 32 exactly
        for i in 0..10_000 {
            w.push(2.0 * (std::f64::consts::TAU * f0 * i as f64 / fs).sin());
        }
        let p = w.psd();
        let df = fs / n as f64;
        let total: f64 = p.density.iter().sum::<f64>() * df;
        // Parseval, with the window's power divided out: the tone's power.
        assert!((total - 2.0).abs() < 1e-9, "{total}");
        let peak = p
            .density
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(peak, 32);
        assert_eq!(p.segments, (10_000 - 256) / 128 + 1);
    }

    #[test]
    fn segment_length_default() {
        assert_eq!(default_segment_len(500.0), 2048);
        assert_eq!(default_segment_len(2000.0), 8192);
        assert_eq!(default_segment_len(10.0), 256);
    }
}
