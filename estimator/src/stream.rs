//! The streaming API: one call per sample, no allocation, optional causal
//! low-pass of ψ for live use.

use crate::angle::wrap_pi;
use crate::filter::{Butterworth, CausalFilter};
use crate::knee::{KneeEstimate, KneeEstimator};
use crate::types::AccelSample;

/// What the streaming estimator returns for each sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamOutput {
    /// The unfiltered per-sample estimate.
    pub estimate: KneeEstimate,
    /// ψ through the causal low-pass, rad in (−π, π]; `None` when this sample
    /// is invalid or no filter is configured. The filter runs on the unwrapped
    /// angle and skips invalid samples (it holds its state across them).
    pub filtered_psi_rad: Option<f64>,
}

/// A per-sample estimator with an optional causal Butterworth on ψ.
#[derive(Debug, Clone)]
pub struct StreamingEstimator {
    estimator: KneeEstimator,
    filter: Option<CausalFilter>,
    last_unwrapped: Option<f64>,
}

impl StreamingEstimator {
    /// Without a filter.
    pub fn new(estimator: KneeEstimator) -> Self {
        Self {
            estimator,
            filter: None,
            last_unwrapped: None,
        }
    }

    /// With a causal low-pass on ψ (e.g. the paper's 5 Hz).
    pub fn with_lowpass(estimator: KneeEstimator, design: Butterworth) -> Self {
        Self {
            estimator,
            filter: Some(CausalFilter::new(design)),
            last_unwrapped: None,
        }
    }

    /// Process one sample.
    pub fn update(&mut self, sample: &AccelSample) -> StreamOutput {
        let estimate = self.estimator.estimate(sample);
        let filtered_psi_rad = match (&mut self.filter, estimate.valid_psi_rad()) {
            (Some(f), Some(psi)) => {
                let unwrapped = match self.last_unwrapped {
                    Some(prev) => prev + wrap_pi(psi - prev),
                    None => psi,
                };
                self.last_unwrapped = Some(unwrapped);
                Some(wrap_pi(f.step(unwrapped)))
            }
            _ => None,
        };
        StreamOutput {
            estimate,
            filtered_psi_rad,
        }
    }

    /// The underlying per-sample estimator.
    pub fn estimator(&self) -> &KneeEstimator {
        &self.estimator
    }
}
