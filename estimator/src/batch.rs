//! The batch path: knee angles over columns (structure of arrays), for
//! offline analysis of whole recordings.
//!
//! [`KneeEstimator::estimate_columns`] reads the eight channels as eight
//! slices and writes ψ, θ1, θ2 and a one-byte reason code ([`reason`]) into
//! four output slices. Its inner loop is the kernel of
//! [`KneeEstimator::estimate`] without branches or calls, which the compiler
//! vectorises; the result is **bit for bit** the per-sample result (the same
//! IEEE operations in the same order; `tests/properties.rs`
//! `batch_columns_equal_streaming` holds it to that). Samples whose knee or
//! hip vector lies outside the normal range (`|t| + |r|` beyond 1e150 or
//! below 1e-150, not finite, or exactly zero: never seen from a real board
//! but for exact free fall) are recomputed one by one through the per-sample
//! path's exact branch, found per block of 64.
//!
//! The kernel is compiled for the build's target (SSE2 on x86-64: two lanes)
//! and again for AVX2 + FMA (four lanes) and AVX-512 (eight lanes, 32
//! registers); [`Kernel::detect`] picks the widest the CPU has at run time,
//! so the workspace needs no `target-cpu`. All kernels give the same bits
//! (Rust never fuses `a·b + c` into an FMA by itself); `tests/batch_kernels.rs`
//! runs every kernel the machine supports, and the portable one everywhere,
//! against the per-sample path. Throughput per CPU-second on the
//! development VM (docs/benchmarks.md): portable 54 M samples/s, AVX2 102 M,
//! AVX-512 157 M.
//!
//! ```
//! use estimator::batch::{AngleColumns, ChannelColumns};
//! use estimator::{forward, EstimatorConfig, Geometry, KneeEstimator, PendulumState};
//!
//! let g = Geometry::nominal();
//! let state = PendulumState { theta1_rad: 0.3, theta2_rad: 0.8, ..Default::default() };
//! let a = forward::ideal_channels(&g, &state);
//! let columns: Vec<Vec<f64>> = (0..8).map(|c| vec![a[c]; 3]).collect();
//! let input = ChannelColumns {
//!     accel_mps2: std::array::from_fn(|c| columns[c].as_slice()),
//!     overrange: &[0; 3],
//!     missing: &[0; 3],
//! };
//! let (mut psi, mut th1, mut th2, mut reason) = ([0.0; 3], [0.0; 3], [0.0; 3], [9u8; 3]);
//! KneeEstimator::new(g, EstimatorConfig::default())
//!     .estimate_columns(&input, &mut AngleColumns {
//!         psi_rad: &mut psi, theta1_rad: &mut th1, theta2_rad: &mut th2, reason: &mut reason,
//!     })
//!     .expect("equal column lengths");
//! assert!((psi[2] - 0.5).abs() < 1e-12 && reason == [0; 3]);
//! ```

use crate::angle::atan2;
pub use crate::knee::reason;
use crate::knee::{angles_for, cross_dot, in_range, norm, not_minus_pi, KneeEstimator};
use crate::types::{AccelSample, N_CHANNELS};

/// The input columns: `accel_mps2[c][i]` is channel `a(c+1)` of sample `i`,
/// m/s²; `overrange[i]`, `missing[i]` its masks as in [`AccelSample`].
#[derive(Debug, Clone, Copy)]
pub struct ChannelColumns<'a> {
    /// One slice per channel, all of the same length.
    pub accel_mps2: [&'a [f64]; N_CHANNELS],
    /// Bit `n` set: channel `n + 1` was overrange.
    pub overrange: &'a [u8],
    /// Bit `n` set: channel `n + 1` is missing.
    pub missing: &'a [u8],
}

impl ChannelColumns<'_> {
    /// Number of samples (the length of channel 1's column).
    pub fn len(&self) -> usize {
        self.accel_mps2[0].len()
    }

    /// True when there are no samples.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Sample `i` as an [`AccelSample`] (`None` past the end).
    pub fn sample(&self, i: usize) -> Option<AccelSample> {
        let mut accel_mps2 = [0.0; N_CHANNELS];
        for (c, col) in self.accel_mps2.iter().enumerate() {
            accel_mps2[c] = *col.get(i)?;
        }
        Some(AccelSample {
            accel_mps2,
            overrange: *self.overrange.get(i)?,
            missing: *self.missing.get(i)?,
        })
    }
}

/// The output columns, each as long as the input.
#[derive(Debug)]
pub struct AngleColumns<'a> {
    /// ψ, rad in (−π, π]; NaN where the reason is missing or non-finite.
    pub psi_rad: &'a mut [f64],
    /// θ1, rad in (−π, π] (NaN as ψ).
    pub theta1_rad: &'a mut [f64],
    /// θ2 = θ1 + ψ wrapped, rad in (−π, π] (NaN as ψ).
    pub theta2_rad: &'a mut [f64],
    /// [`reason::VALID`] (0) or the code of the first reason found
    /// ([`Invalid::code`](crate::Invalid::code)).
    pub reason: &'a mut [u8],
}

/// Columns of unequal length.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("batch column {column} has {len} entries, channel a1 has {expected}")]
pub struct ColumnLengthError {
    /// The column that differs, e.g. `accel_mps2[3]` or `psi_rad`.
    pub column: String,
    /// Its length.
    pub len: usize,
    /// The length of channel a1's column.
    pub expected: usize,
}

/// Samples per block; a block with an out-of-range sample is revisited.
const BLOCK: usize = 64;

impl KneeEstimator {
    /// ψ, θ1, θ2 and the reason code of every sample of `input` into `out`,
    /// equal bit for bit to [`KneeEstimator::estimate`] on each sample (see
    /// the [module docs](crate::batch)). Allocates nothing. Returns the
    /// number of samples; all columns must have the same length.
    pub fn estimate_columns(
        &self,
        input: &ChannelColumns<'_>,
        out: &mut AngleColumns<'_>,
    ) -> Result<usize, ColumnLengthError> {
        self.estimate_columns_with(Kernel::detect(), input, out)
    }

    /// [`KneeEstimator::estimate_columns`] through a chosen [`Kernel`]
    /// (tests and benches compare them); a kernel this CPU does not support
    /// runs as [`Kernel::Portable`]. Every kernel gives the same bits.
    pub fn estimate_columns_with(
        &self,
        kernel: Kernel,
        input: &ChannelColumns<'_>,
        out: &mut AngleColumns<'_>,
    ) -> Result<usize, ColumnLengthError> {
        let n = input.len();
        // The column's name is built only for the error.
        let check = |column: &dyn Fn() -> String, len: usize| {
            if len == n {
                Ok(())
            } else {
                Err(ColumnLengthError {
                    column: column(),
                    len,
                    expected: n,
                })
            }
        };
        for (c, col) in input.accel_mps2.iter().enumerate() {
            check(&|| format!("accel_mps2[{c}]"), col.len())?;
        }
        check(&|| "overrange".into(), input.overrange.len())?;
        check(&|| "missing".into(), input.missing.len())?;
        check(&|| "psi_rad".into(), out.psi_rad.len())?;
        check(&|| "theta1_rad".into(), out.theta1_rad.len())?;
        check(&|| "theta2_rad".into(), out.theta2_rad.len())?;
        check(&|| "reason".into(), out.reason.len())?;
        kernel.supported_or_portable().run(self, input, out);
        Ok(n)
    }

    /// Every block of `input` through [`KneeEstimator::block`], then the
    /// out-of-range samples of the blocks that have some one by one. Inlined
    /// into each kernel, which compiles it for its instruction set.
    #[inline(always)]
    fn columns(&self, input: &ChannelColumns<'_>, out: &mut AngleColumns<'_>) {
        let n = input.len();
        let mut start = 0;
        while start < n {
            let end = (start + BLOCK).min(n);
            let block = start..end;
            let ch: [&[f64]; N_CHANNELS] =
                std::array::from_fn(|c| &input.accel_mps2[c][block.clone()]);
            let extreme = self.block(
                &ch,
                &input.overrange[block.clone()],
                &input.missing[block.clone()],
                &mut out.psi_rad[block.clone()],
                &mut out.theta1_rad[block.clone()],
                &mut out.theta2_rad[block.clone()],
                &mut out.reason[block.clone()],
            );
            if extreme {
                for i in block {
                    let Some(s) = input.sample(i) else { continue };
                    if self.lane(&s.accel_mps2, s.overrange, s.missing).extreme {
                        let e = self.estimate_extreme(&s);
                        out.psi_rad[i] = e.psi_rad;
                        out.theta1_rad[i] = e.theta1_rad;
                        out.theta2_rad[i] = e.theta2_rad;
                        out.reason[i] = e.invalid.map_or(reason::VALID, |r| r.code());
                    }
                }
            }
            start = end;
        }
    }

    /// One block through the branch-free kernel; true when a sample in it
    /// needs the out-of-range path.
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn block(
        &self,
        ch: &[&[f64]; N_CHANNELS],
        overrange: &[u8],
        missing: &[u8],
        psi: &mut [f64],
        theta1: &mut [f64],
        theta2: &mut [f64],
        code: &mut [u8],
    ) -> bool {
        let len = psi.len().min(BLOCK);
        let (overrange, missing) = (&overrange[..len], &missing[..len]);
        let (psi, theta1, theta2, code) = (
            &mut psi[..len],
            &mut theta1[..len],
            &mut theta2[..len],
            &mut code[..len],
        );
        let ch: [&[f64]; N_CHANNELS] = std::array::from_fn(|c| &ch[c][..len]);
        // Three short loops rather than one long one: each vectorises, and
        // the out-of-order core overlaps the divisions of many iterations.
        let mut cross = [0.0; BLOCK];
        let mut dot = [0.0; BLOCK];
        let mut hip_t = [0.0; BLOCK];
        let mut hip_r = [0.0; BLOCK];
        let mut upper_len = [0.0; BLOCK];
        let mut lower_len = [0.0; BLOCK];
        let mut in_range_all = true;
        for i in 0..len {
            let a = [
                ch[0][i], ch[1][i], ch[2][i], ch[3][i], ch[4][i], ch[5][i], ch[6][i], ch[7][i],
            ];
            let [upper, lower, hip] = self.vectors(&a);
            in_range_all &= in_range(upper) & in_range(lower) & in_range(hip);
            (cross[i], dot[i]) = cross_dot(upper, lower);
            hip_t[i] = hip[0];
            hip_r[i] = -hip[1];
            upper_len[i] = norm(upper);
            lower_len[i] = norm(lower);
        }
        for i in 0..len {
            psi[i] = not_minus_pi(atan2(cross[i], dot[i]));
        }
        for i in 0..len {
            theta1[i] = not_minus_pi(atan2(hip_t[i], hip_r[i]));
        }
        for i in 0..len {
            let c = self.decide(upper_len[i], lower_len[i], overrange[i], missing[i]);
            (psi[i], theta1[i], theta2[i]) = angles_for(c, psi[i], theta1[i]);
            code[i] = c;
        }
        !in_range_all
    }
}

/// The instruction sets [`KneeEstimator::estimate_columns`] can run on.
///
/// The workspace is built for the baseline x86-64 (SSE2, two f64 lanes); the
/// kernel is compiled a second time with AVX2 and FMA enabled (four lanes)
/// and chosen at run time by [`Kernel::detect`]. The same IEEE operations run
/// in the same order in both (Rust never contracts `a·b + c` into an FMA on
/// its own), so the results are the same bits; the tests run every kernel the
/// machine supports and the portable one everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kernel {
    /// The build's target features only (SSE2 on x86-64); runs everywhere.
    Portable,
    /// x86-64 with AVX2 and FMA (Haswell, Zen and later).
    Avx2Fma,
    /// x86-64 with AVX-512 F, DQ, VL and BW (eight lanes, 32 registers:
    /// Skylake-SP, Ice Lake, Sapphire Rapids, Zen 4 and later).
    Avx512,
}

impl Kernel {
    /// Every kernel, portable first.
    pub const ALL: [Kernel; 3] = [Kernel::Portable, Kernel::Avx2Fma, Kernel::Avx512];

    /// The fastest kernel this CPU supports (the detection is cached by the
    /// standard library: a few loads after the first call).
    pub fn detect() -> Kernel {
        if Kernel::Avx512.is_supported() {
            Kernel::Avx512
        } else if Kernel::Avx2Fma.is_supported() {
            Kernel::Avx2Fma
        } else {
            Kernel::Portable
        }
    }

    /// True when this CPU can run the kernel.
    pub fn is_supported(self) -> bool {
        match self {
            Kernel::Portable => true,
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma => {
                std::arch::is_x86_feature_detected!("avx2")
                    && std::arch::is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 => {
                Kernel::Avx2Fma.is_supported()
                    && std::arch::is_x86_feature_detected!("avx512f")
                    && std::arch::is_x86_feature_detected!("avx512dq")
                    && std::arch::is_x86_feature_detected!("avx512vl")
                    && std::arch::is_x86_feature_detected!("avx512bw")
            }
            #[cfg(not(target_arch = "x86_64"))]
            Kernel::Avx2Fma | Kernel::Avx512 => false,
        }
    }

    /// Its name as benches and docs give it.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::Portable => "portable",
            Kernel::Avx2Fma => "avx2_fma",
            Kernel::Avx512 => "avx512",
        }
    }

    /// `self` when supported, else [`Kernel::Portable`].
    fn supported_or_portable(self) -> Kernel {
        if self.is_supported() {
            self
        } else {
            Kernel::Portable
        }
    }

    /// Runs the columns through this kernel; `self` must be supported.
    fn run(
        self,
        estimator: &KneeEstimator,
        input: &ChannelColumns<'_>,
        out: &mut AngleColumns<'_>,
    ) {
        match self {
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx2Fma if self.is_supported() => {
                // SAFETY: the only requirement of a `#[target_feature]`
                // function is that the CPU has those features, checked on the
                // line above (`is_supported`: avx2 and fma detected).
                #[allow(unsafe_code)]
                unsafe {
                    columns_avx2_fma(estimator, input, out)
                }
            }
            #[cfg(target_arch = "x86_64")]
            Kernel::Avx512 if self.is_supported() => {
                // SAFETY: as above, the CPU has every feature the function
                // enables (`is_supported`).
                #[allow(unsafe_code)]
                unsafe {
                    columns_avx512(estimator, input, out)
                }
            }
            _ => estimator.columns(input, out),
        }
    }
}

/// `fn $name`: [`KneeEstimator::columns`] compiled with the target features
/// `$features` (the whole kernel is `#[inline(always)]`, so all of it is).
macro_rules! kernel_with_features {
    ($(#[$doc:meta])* $name:ident, $features:literal) => {
        $(#[$doc])*
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = $features)]
        fn $name(estimator: &KneeEstimator, input: &ChannelColumns<'_>, out: &mut AngleColumns<'_>) {
            estimator.columns(input, out);
        }
    };
}

kernel_with_features!(
    /// The kernel for AVX2 and FMA.
    columns_avx2_fma,
    "avx2,fma"
);
kernel_with_features!(
    /// The kernel for AVX-512 (with AVX2 and FMA).
    columns_avx512,
    "avx2,fma,avx512f,avx512dq,avx512vl,avx512bw"
);

/// Owned columns, built from samples (a convenience for callers that have
/// [`AccelSample`]s; a reader can fill the vectors directly).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SampleColumns {
    /// One vector per channel.
    pub accel_mps2: [Vec<f64>; N_CHANNELS],
    /// Overrange masks.
    pub overrange: Vec<u8>,
    /// Missing masks.
    pub missing: Vec<u8>,
}

impl SampleColumns {
    /// The columns of `samples`.
    pub fn from_samples(samples: &[AccelSample]) -> Self {
        let mut out = Self::default();
        for s in samples {
            out.push(s);
        }
        out
    }

    /// Appends one sample.
    pub fn push(&mut self, s: &AccelSample) {
        for (col, v) in self.accel_mps2.iter_mut().zip(s.accel_mps2) {
            col.push(v);
        }
        self.overrange.push(s.overrange);
        self.missing.push(s.missing);
    }

    /// Borrowed view for [`KneeEstimator::estimate_columns`].
    pub fn columns(&self) -> ChannelColumns<'_> {
        ChannelColumns {
            accel_mps2: std::array::from_fn(|c| self.accel_mps2[c].as_slice()),
            overrange: &self.overrange,
            missing: &self.missing,
        }
    }
}

/// Owned output columns.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Angles {
    /// ψ, rad.
    pub psi_rad: Vec<f64>,
    /// θ1, rad.
    pub theta1_rad: Vec<f64>,
    /// θ2, rad.
    pub theta2_rad: Vec<f64>,
    /// Reason codes ([`reason`]).
    pub reason: Vec<u8>,
}

impl Angles {
    /// Zeroed columns for `n` samples.
    pub fn zeroed(n: usize) -> Self {
        Self {
            psi_rad: vec![0.0; n],
            theta1_rad: vec![0.0; n],
            theta2_rad: vec![0.0; n],
            reason: vec![0; n],
        }
    }

    /// Mutable view for [`KneeEstimator::estimate_columns`].
    pub fn columns_mut(&mut self) -> AngleColumns<'_> {
        AngleColumns {
            psi_rad: &mut self.psi_rad,
            theta1_rad: &mut self.theta1_rad,
            theta2_rad: &mut self.theta2_rad,
            reason: &mut self.reason,
        }
    }
}

/// Every sample of `input` through [`KneeEstimator::estimate_columns`] into
/// new columns.
pub fn estimate_columns(
    estimator: &KneeEstimator,
    input: &ChannelColumns<'_>,
) -> Result<Angles, ColumnLengthError> {
    let mut out = Angles::zeroed(input.len());
    estimator.estimate_columns(input, &mut out.columns_mut())?;
    Ok(out)
}
