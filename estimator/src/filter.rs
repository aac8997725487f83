//! Butterworth low-pass filters as cascades of second-order sections: a causal
//! one for live use and a zero-phase (forward–backward) one for offline
//! validation. Designed by the bilinear transform with pre-warping, so the
//! causal filter's gain at the cutoff is exactly 1/√2.

use std::f64::consts::PI;

/// Highest supported order (4 second-order sections).
pub const MAX_ORDER: usize = 8;
const MAX_SECTIONS: usize = MAX_ORDER.div_ceil(2);

/// Why a filter could not be designed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FilterError {
    /// Order outside 1..=MAX_ORDER.
    #[error("filter order {0} unsupported: use 1 to {MAX_ORDER}")]
    Order(usize),
    /// Cutoff not in (0, fs/2).
    #[error(
        "cutoff {cutoff_hz} Hz must lie strictly between 0 and half the sample rate {fs_hz} Hz"
    )]
    Cutoff {
        /// Requested cutoff.
        cutoff_hz: f64,
        /// Sample rate.
        fs_hz: f64,
    },
}

/// One second-order section `(b0 + b1 z⁻¹ + b2 z⁻²)/(1 + a1 z⁻¹ + a2 z⁻²)`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Biquad {
    /// Numerator.
    pub b: [f64; 3],
    /// Denominator `a1, a2` (a0 = 1).
    pub a: [f64; 2],
}

/// A digital Butterworth low-pass design: up to four sections, stored inline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Butterworth {
    sections: [Biquad; MAX_SECTIONS],
    n_sections: usize,
    order: usize,
    cutoff_hz: f64,
    fs_hz: f64,
}

impl Butterworth {
    /// Design an `order`-th order low-pass with −3 dB at `cutoff_hz` for samples at `fs_hz`.
    pub fn lowpass(order: usize, cutoff_hz: f64, fs_hz: f64) -> Result<Self, FilterError> {
        if order == 0 || order > MAX_ORDER {
            return Err(FilterError::Order(order));
        }
        if !(cutoff_hz > 0.0 && fs_hz.is_finite() && cutoff_hz < fs_hz / 2.0) {
            return Err(FilterError::Cutoff { cutoff_hz, fs_hz });
        }
        let k = (PI * cutoff_hz / fs_hz).tan();
        let k2 = k * k;
        let mut sections = [Biquad::default(); MAX_SECTIONS];
        let mut n_sections = 0;
        for j in 0..order / 2 {
            // Analog pole pair s² + 2 sin(φ) s + 1 with φ = π(2j+1)/(2n).
            let c = 2.0 * (PI * (2 * j + 1) as f64 / (2 * order) as f64).sin();
            let d = 1.0 + c * k + k2;
            let b0 = k2 / d;
            sections[n_sections] = Biquad {
                b: [b0, 2.0 * b0, b0],
                a: [2.0 * (k2 - 1.0) / d, (1.0 - c * k + k2) / d],
            };
            n_sections += 1;
        }
        if order % 2 == 1 {
            let d = 1.0 + k;
            sections[n_sections] = Biquad {
                b: [k / d, k / d, 0.0],
                a: [(k - 1.0) / d, 0.0],
            };
            n_sections += 1;
        }
        Ok(Self {
            sections,
            n_sections,
            order,
            cutoff_hz,
            fs_hz,
        })
    }

    /// The sections in cascade order.
    pub fn sections(&self) -> &[Biquad] {
        &self.sections[..self.n_sections]
    }

    /// Filter order.
    pub fn order(&self) -> usize {
        self.order
    }

    /// −3 dB frequency, Hz.
    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// Sample rate the filter was designed for, Hz.
    pub fn fs_hz(&self) -> f64 {
        self.fs_hz
    }

    /// Magnitude of the frequency response at `f_hz`, evaluated from the sections.
    pub fn gain_at(&self, f_hz: f64) -> f64 {
        let w = 2.0 * PI * f_hz / self.fs_hz;
        let (c1, s1, c2, s2) = (w.cos(), w.sin(), (2.0 * w).cos(), (2.0 * w).sin());
        self.sections().iter().fold(1.0, |g, sec| {
            let num = (
                sec.b[0] + sec.b[1] * c1 + sec.b[2] * c2,
                -sec.b[1] * s1 - sec.b[2] * s2,
            );
            let den = (
                1.0 + sec.a[0] * c1 + sec.a[1] * c2,
                -sec.a[0] * s1 - sec.a[1] * s2,
            );
            g * (num.0.hypot(num.1) / den.0.hypot(den.1))
        })
    }

    /// Group delay near DC, s: the lag of slow signals through the causal filter,
    /// computed numerically from the phase of the sections.
    pub fn dc_group_delay_s(&self) -> f64 {
        let df = self.cutoff_hz * 1e-4;
        let phase = |f: f64| {
            let w = 2.0 * PI * f / self.fs_hz;
            self.sections().iter().fold(0.0, |p, sec| {
                let num = (
                    sec.b[0] + sec.b[1] * w.cos() + sec.b[2] * (2.0 * w).cos(),
                    -sec.b[1] * w.sin() - sec.b[2] * (2.0 * w).sin(),
                );
                let den = (
                    1.0 + sec.a[0] * w.cos() + sec.a[1] * (2.0 * w).cos(),
                    -sec.a[0] * w.sin() - sec.a[1] * (2.0 * w).sin(),
                );
                p + num.1.atan2(num.0) - den.1.atan2(den.0)
            })
        };
        -(phase(df) - phase(0.0)) / (2.0 * PI * df)
    }
}

/// A running causal filter: fixed-size state, no allocation per sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CausalFilter {
    design: Butterworth,
    state: [[f64; 2]; MAX_SECTIONS],
    primed: bool,
}

impl CausalFilter {
    /// A filter that starts in steady state at its first input (no start-up transient).
    pub fn new(design: Butterworth) -> Self {
        Self {
            design,
            state: [[0.0; 2]; MAX_SECTIONS],
            primed: false,
        }
    }

    /// Put every section in the steady state for a constant input `x0`.
    pub fn reset_to(&mut self, x0: f64) {
        for (sec, st) in self.design.sections().iter().zip(self.state.iter_mut()) {
            // Each section has unit DC gain, so its output is x0 too (DF-II transposed).
            st[1] = (sec.b[2] - sec.a[1]) * x0;
            st[0] = (sec.b[1] - sec.a[0]) * x0 + st[1];
        }
        self.primed = true;
    }

    /// Filter one value. A non-finite input is passed through as NaN and leaves
    /// the state untouched, so one bad sample does not poison the filter.
    pub fn step(&mut self, x: f64) -> f64 {
        if !x.is_finite() {
            return f64::NAN;
        }
        if !self.primed {
            self.reset_to(x);
        }
        let mut v = x;
        for (sec, st) in self.design.sections().iter().zip(self.state.iter_mut()) {
            let y = sec.b[0] * v + st[0];
            st[0] = sec.b[1] * v - sec.a[0] * y + st[1];
            st[1] = sec.b[2] * v - sec.a[1] * y;
            v = y;
        }
        v
    }

    /// The design.
    pub fn design(&self) -> &Butterworth {
        &self.design
    }
}

/// Zero-phase filtering: forward then backward, as `scipy.signal.sosfiltfilt`
/// with odd extension. The magnitude response is the design's squared (so −6 dB
/// at the cutoff) and the phase is zero. The signal is padded at both ends by
/// an odd reflection of six periods of the cutoff (at most `len − 1`),
/// and each pass starts in steady state, so edges have little transient.
/// Input must be finite (the caller bridges gaps); non-finite input gives NaN output.
pub fn filtfilt(design: &Butterworth, x: &[f64]) -> Vec<f64> {
    let n = x.len();
    if n == 0 {
        return Vec::new();
    }
    if n == 1 {
        return x.to_vec();
    }
    let pad = ((6.0 * design.fs_hz() / design.cutoff_hz()).ceil() as usize)
        .max(3 * (2 * design.sections().len() + 1))
        .min(n - 1);
    let mut ext = Vec::with_capacity(n + 2 * pad);
    let (first, last) = (x[0], x[n - 1]);
    ext.extend((1..=pad).rev().map(|i| 2.0 * first - x[i]));
    ext.extend_from_slice(x);
    ext.extend((1..=pad).map(|i| 2.0 * last - x[n - 1 - i]));
    let mut f = CausalFilter::new(*design);
    f.reset_to(ext[0]);
    for v in ext.iter_mut() {
        *v = f.step(*v);
    }
    let mut b = CausalFilter::new(*design);
    b.reset_to(ext[ext.len() - 1]);
    for v in ext.iter_mut().rev() {
        *v = b.step(*v);
    }
    ext[pad..pad + n].to_vec()
}

/// Magnitude of the analog `order`-th order Butterworth at `f_hz`: `1/√(1+(f/fc)^{2n})`.
pub fn analog_butterworth_gain(order: usize, cutoff_hz: f64, f_hz: f64) -> f64 {
    1.0 / (1.0 + (f_hz / cutoff_hz).powi(2 * order as i32)).sqrt()
}

/// Low-frequency group delay of the analog `order`-th order Butterworth, s:
/// `Σ_k sin θk / ωc` over its poles `p_k = −sin θk + j cos θk`, e.g. `√2/ωc`
/// for order 2 (5.63 ms at 40 Hz).
pub fn analog_butterworth_delay_s(order: usize, cutoff_hz: f64) -> f64 {
    let wc = 2.0 * PI * cutoff_hz;
    (0..order)
        .map(|k| (PI * (2 * k + 1) as f64 / (2 * order) as f64).sin() / wc)
        .sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(f_hz: f64, fs: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| (2.0 * PI * f_hz * i as f64 / fs).sin())
            .collect()
    }

    fn rms(x: &[f64]) -> f64 {
        (x.iter().map(|v| v * v).sum::<f64>() / x.len() as f64).sqrt()
    }

    #[test]
    fn gain_at_cutoff_is_minus_3db() {
        for order in 1..=MAX_ORDER {
            let f = Butterworth::lowpass(order, 5.0, 500.0).unwrap();
            assert!(
                (f.gain_at(5.0) - std::f64::consts::FRAC_1_SQRT_2).abs() < 1e-12,
                "order {order}"
            );
            assert!((f.gain_at(0.0) - 1.0).abs() < 1e-12);
        }
    }

    #[test]
    fn causal_filter_matches_its_response() {
        // A steady sine comes out with the amplitude |H(f)| predicts.
        let fs = 500.0;
        let f = Butterworth::lowpass(2, 5.0, fs).unwrap();
        for f_hz in [1.0, 5.0, 20.0] {
            let x = sine(f_hz, fs, 20_000);
            let mut c = CausalFilter::new(f);
            c.reset_to(0.0);
            let y: Vec<f64> = x.iter().map(|&v| c.step(v)).collect();
            let tail = &y[10_000..];
            let want = f.gain_at(f_hz) / std::f64::consts::SQRT_2;
            assert!(
                (rms(tail) - want).abs() < 1e-3 * want.max(1e-3),
                "{f_hz} Hz: {} vs {want}",
                rms(tail)
            );
        }
    }

    #[test]
    fn filtfilt_is_zero_phase_with_squared_gain() {
        let fs = 500.0;
        let f = Butterworth::lowpass(2, 5.0, fs).unwrap();
        for f_hz in [1.0, 5.0, 10.0] {
            let x = sine(f_hz, fs, 10_000);
            let y = filtfilt(&f, &x);
            let g = f.gain_at(f_hz).powi(2);
            // Away from the edges y = g·x exactly (zero phase).
            let worst = x[2000..8000]
                .iter()
                .zip(&y[2000..8000])
                .map(|(a, b)| (g * a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-6, "{f_hz} Hz: worst {worst}");
        }
    }

    #[test]
    fn filtfilt_keeps_constants_and_ramps_at_edges() {
        let f = Butterworth::lowpass(2, 5.0, 500.0).unwrap();
        let x: Vec<f64> = (0..3000).map(|i| 0.3 + 1e-3 * i as f64).collect();
        let y = filtfilt(&f, &x);
        for (a, b) in x.iter().zip(&y) {
            assert!((a - b).abs() < 1e-9);
        }
    }

    #[test]
    fn digital_delay_matches_analog_at_high_rate() {
        let f = Butterworth::lowpass(2, 40.0, 100_000.0).unwrap();
        let want = 2f64.sqrt() / (2.0 * PI * 40.0);
        assert!((f.dc_group_delay_s() - want).abs() < 1e-3 * want);
        assert!((analog_butterworth_delay_s(2, 40.0) - want).abs() < 1e-12);
    }

    #[test]
    fn bad_designs_are_refused() {
        assert!(Butterworth::lowpass(0, 5.0, 500.0).is_err());
        assert!(Butterworth::lowpass(9, 5.0, 500.0).is_err());
        assert!(Butterworth::lowpass(2, 250.0, 500.0).is_err());
        assert!(Butterworth::lowpass(2, f64::NAN, 500.0).is_err());
        assert!(Butterworth::lowpass(2, -1.0, 500.0).is_err());
    }
}
