//! An error budget by eqs. 11–13 of Willemsen, Frigo & Boom 1991: from an
//! error specification (mean and std per source, optional correlations) and
//! the sensitivity coefficients along a motion ([`crate::sensitivity`]), the
//! predicted knee error.
//!
//! Per sample `n`, with sensitivities `S_in` (eq. 9), means `μ_i`, stds `σ_i`
//! and correlations `ρ_ij` (`ρ_ii = 1`), first-order propagation gives
//!
//! * mean `m_n = Σ_i S_in·μ_i`,
//! * variance `v_n = Σ_i Σ_j S_in·S_jn·ρ_ij·σ_i·σ_j`.
//!
//! Over a motion of `N` samples, the knee error of a sample drawn at random
//! from the motion has (law of total variance, `1/N` averages)
//!
//! * mean `M = (1/N)·Σ_n m_n`,
//! * variance `V = (1/N)·Σ_n v_n + (1/N)·Σ_n (m_n − M)²`,
//!
//! the first term the random part (noise, and the spread of random biases
//! over boards), the second the systematic part (a fixed error whose cost
//! changes along the motion). `std = √V`. For white noise this is the std of
//! the knee error over the recording that `rig validate` measures.
//!
//! Sign conventions are those of [`crate::sensitivity`]: a channel error is
//! the reading minus the truth (m/s²), a site error the true distance minus
//! the rig file's (m).
//!
//! The specification ([`ErrorSpec`]) is plain serde with unknown keys
//! refused; reading TOML is the caller's business.
//! [`ErrorSpec::validate`] checks names, signs and the correlations (each in
//! [−1, 1], together positive semi-definite) and gives an [`ErrorModel`].
//!
//! ```toml
//! [channels.a1]      # any of a1 … a8, m/s²
//! mean = 0.0
//! std = 0.02
//! [sites.s1]         # any of s1 … s4, m (true distance minus the rig file's)
//! mean = 0.0
//! std = 0.001
//! [correlation]      # any two different sources
//! "a1,a3" = 0.5
//! ```

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::sensitivity::{mean_std, source_index, Coefficients, N_SOURCES, SOURCE_NAMES};
use crate::types::N_CHANNELS;

/// Mean and std of one error source, in the unit of its table (m/s² for
/// `channels`, m for `sites`). Both default to 0.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SourceSpec {
    /// Mean error (a bias; for a site, true distance minus the rig file's).
    #[serde(default)]
    pub mean: f64,
    /// Standard deviation of the error, ≥ 0.
    #[serde(default)]
    pub std: f64,
}

/// An error specification as written in a spec file (see the module docs).
/// Deserialize it with any serde format, then [`ErrorSpec::validate`] it.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ErrorSpec {
    /// Per channel, keyed `a1 … a8`, m/s².
    #[serde(default)]
    pub channels: BTreeMap<String, SourceSpec>,
    /// Per site distance, keyed `s1 … s4`, m.
    #[serde(default)]
    pub sites: BTreeMap<String, SourceSpec>,
    /// Correlation coefficients keyed `"x,y"` with two different sources.
    #[serde(default)]
    pub correlation: BTreeMap<String, f64>,
}

/// Why a specification was refused. Every variant names the offending key as
/// a dotted path (`channels.a1.std`, `correlation."a1,a3"`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    /// A table key that is not one of its sources.
    #[error("{key}: not a {what} name (expected one of {expected})")]
    UnknownSource {
        /// The key.
        key: String,
        /// `channel` or `site`.
        what: &'static str,
        /// The names allowed there.
        expected: &'static str,
    },
    /// A mean that is NaN or infinite.
    #[error("{key} = {value}: must be a finite number")]
    NonFinite {
        /// The key.
        key: String,
        /// The value found.
        value: f64,
    },
    /// A std that is negative, NaN or infinite.
    #[error("{key} = {value}: a standard deviation must be a finite number ≥ 0")]
    BadStd {
        /// The key.
        key: String,
        /// The value found.
        value: f64,
    },
    /// A correlation key that is not two different sources.
    #[error("{key}: expected two different error sources separated by a comma, such as \"a1,a3\" (sources a1 … a8, s1 … s4)")]
    BadPair {
        /// The key.
        key: String,
    },
    /// Two correlation keys for the same pair (`"a1,a3"` and `"a3,a1"`).
    #[error("{key} and {other} set the same pair")]
    DuplicatePair {
        /// The later key.
        key: String,
        /// The earlier one.
        other: String,
    },
    /// A correlation outside [−1, 1] (or not a number).
    #[error("{key} = {value}: a correlation must lie in [-1, 1]")]
    CorrelationRange {
        /// The key.
        key: String,
        /// The value found.
        value: f64,
    },
    /// The correlations cannot all hold at once: their matrix has a negative
    /// eigenvalue.
    #[error("the correlations {} are not positive semi-definite together (no joint distribution has them; the matrix of the sources up to {up_to} fails)", keys.join(", "))]
    NotPositiveSemiDefinite {
        /// The correlation keys among the sources up to `up_to`.
        keys: Vec<String>,
        /// The first source (in `a1 … s4` order) whose leading correlation
        /// matrix is not positive semi-definite.
        up_to: &'static str,
    },
}

/// A validated error model: per source mean and std, and the correlation
/// matrix, in [`SOURCE_NAMES`] order.
#[derive(Debug, Clone, PartialEq)]
pub struct ErrorModel {
    mean: [f64; N_SOURCES],
    std: [f64; N_SOURCES],
    correlation: [[f64; N_SOURCES]; N_SOURCES],
}

fn correlation_key(key: &str) -> String {
    format!("correlation.\"{key}\"")
}

impl ErrorSpec {
    /// Check names, numbers and correlations; the resolved model.
    pub fn validate(&self) -> Result<ErrorModel, SpecError> {
        let mut model = ErrorModel {
            mean: [0.0; N_SOURCES],
            std: [0.0; N_SOURCES],
            correlation: [[0.0; N_SOURCES]; N_SOURCES],
        };
        for i in 0..N_SOURCES {
            model.correlation[i][i] = 1.0;
        }
        model.read_table(
            "channels",
            &self.channels,
            "channel",
            "a1 … a8",
            0..N_CHANNELS,
        )?;
        model.read_table(
            "sites",
            &self.sites,
            "site",
            "s1 … s4",
            N_CHANNELS..N_SOURCES,
        )?;
        // Which key set each pair, to name duplicates and the PSD culprits.
        let mut set_by: BTreeMap<(usize, usize), &str> = BTreeMap::new();
        for (pair, &rho) in &self.correlation {
            let key = correlation_key(pair);
            let parsed = pair.split_once(',').and_then(|(x, y)| {
                let (i, j) = (source_index(x.trim())?, source_index(y.trim())?);
                (i != j).then_some((i.min(j), i.max(j)))
            });
            let Some((i, j)) = parsed else {
                return Err(SpecError::BadPair { key });
            };
            if let Some(other) = set_by.insert((i, j), pair) {
                return Err(SpecError::DuplicatePair {
                    key,
                    other: correlation_key(other),
                });
            }
            #[allow(clippy::manual_range_contains)] // NaN must fail too
            if !(rho >= -1.0 && rho <= 1.0) {
                return Err(SpecError::CorrelationRange { key, value: rho });
            }
            model.correlation[i][j] = rho;
            model.correlation[j][i] = rho;
        }
        if let Some(failing) = first_not_psd(&model.correlation) {
            return Err(SpecError::NotPositiveSemiDefinite {
                keys: set_by
                    .iter()
                    .filter(|((_, j), _)| *j <= failing)
                    .map(|(_, key)| correlation_key(key))
                    .collect(),
                up_to: SOURCE_NAMES[failing],
            });
        }
        Ok(model)
    }
}

/// Pivots below this (in a correlation matrix, entries ≤ 1) count as zero.
const PSD_PIVOT_TOL: f64 = 1e-10;
/// Against a zero pivot, an off-diagonal Schur entry must be below this
/// (≥ √PSD_PIVOT_TOL, the largest a PSD matrix with a pivot at the tolerance
/// can have).
const PSD_OFFDIAG_TOL: f64 = 1e-5;

/// Row-by-row Cholesky of a symmetric matrix, allowing zero pivots: `None`
/// when it is positive semi-definite, otherwise the smallest `k` whose
/// leading `(k+1)×(k+1)` block is not.
fn first_not_psd(c: &[[f64; N_SOURCES]; N_SOURCES]) -> Option<usize> {
    let mut l = [[0.0; N_SOURCES]; N_SOURCES];
    for i in 0..N_SOURCES {
        for k in 0..i {
            let v = c[i][k] - (0..k).map(|m| l[i][m] * l[k][m]).sum::<f64>();
            if l[k][k] == 0.0 {
                // A zero pivot: on a PSD matrix the rest of its column is zero.
                if v.abs() > PSD_OFFDIAG_TOL {
                    return Some(i);
                }
                l[i][k] = 0.0;
            } else {
                l[i][k] = v / l[k][k];
            }
        }
        let d = c[i][i] - (0..i).map(|m| l[i][m] * l[i][m]).sum::<f64>();
        if d < -PSD_PIVOT_TOL {
            return Some(i);
        }
        l[i][i] = if d <= PSD_PIVOT_TOL { 0.0 } else { d.sqrt() };
    }
    None
}

/// Mean and std of a knee error, rad. Serialised as `{"mean", "std"}`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Predicted {
    /// Mean, rad.
    #[serde(rename = "mean")]
    pub mean_rad: f64,
    /// Standard deviation, rad.
    #[serde(rename = "std")]
    pub std_rad: f64,
}

/// The predicted knee error over a motion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Budget {
    /// Samples (valid, with sensitivities) the prediction is over.
    pub samples: usize,
    /// Mean `M` and std `√V` of the knee error over the motion.
    pub predicted: Predicted,
    /// `√((1/N)·Σ v_n)`: the part from the sources' spread.
    pub random_std_rad: f64,
    /// `√((1/N)·Σ (m_n − M)²)`: the part from the sources' means, as their
    /// cost changes along the motion.
    pub systematic_std_rad: f64,
    /// Each source with a non-zero mean or std on its own (its correlations
    /// ignored), keyed `a1 … s4`: what it costs alone.
    pub per_source: BTreeMap<String, Predicted>,
}

impl ErrorModel {
    /// Means and stds of one table of the spec, whose sources are `range`.
    fn read_table(
        &mut self,
        table: &str,
        map: &BTreeMap<String, SourceSpec>,
        what: &'static str,
        expected: &'static str,
        range: std::ops::Range<usize>,
    ) -> Result<(), SpecError> {
        for (name, spec) in map {
            let key = format!("{table}.{name}");
            let index = match source_index(name) {
                Some(i) if range.contains(&i) => i,
                _ => {
                    return Err(SpecError::UnknownSource {
                        key,
                        what,
                        expected,
                    })
                }
            };
            if !spec.mean.is_finite() {
                return Err(SpecError::NonFinite {
                    key: format!("{key}.mean"),
                    value: spec.mean,
                });
            }
            if !(spec.std.is_finite() && spec.std >= 0.0) {
                return Err(SpecError::BadStd {
                    key: format!("{key}.std"),
                    value: spec.std,
                });
            }
            self.mean[index] = spec.mean;
            self.std[index] = spec.std;
        }
        Ok(())
    }

    /// Mean error per source, in [`SOURCE_NAMES`] order (m/s², then m).
    pub fn mean(&self) -> &[f64; N_SOURCES] {
        &self.mean
    }

    /// Std per source, in [`SOURCE_NAMES`] order (m/s², then m).
    pub fn std(&self) -> &[f64; N_SOURCES] {
        &self.std
    }

    /// Correlation of sources `i` and `j` (1 on the diagonal).
    pub fn correlation(&self, i: usize, j: usize) -> f64 {
        self.correlation[i][j]
    }

    /// The knee (or hip) error predicted at one sample from its
    /// sensitivities: `m = Σ S_i μ_i`, `std = √(Σ_ij S_i S_j ρ_ij σ_i σ_j)`.
    pub fn sample_error(&self, sensitivity: &Coefficients) -> Predicted {
        let (mean, var) = self.mean_var(&sensitivity.to_array());
        Predicted {
            mean_rad: mean,
            std_rad: var.sqrt(),
        }
    }

    fn mean_var(&self, s: &[f64; N_SOURCES]) -> (f64, f64) {
        let mean = s.iter().zip(&self.mean).map(|(s, m)| s * m).sum();
        let x: [f64; N_SOURCES] = std::array::from_fn(|i| s[i] * self.std[i]);
        let mut var = 0.0;
        for i in 0..N_SOURCES {
            for j in 0..N_SOURCES {
                var += x[i] * x[j] * self.correlation[i][j];
            }
        }
        // ρ is positive semi-definite; only rounding can go below zero.
        (mean, var.max(0.0))
    }

    /// The budget over a motion from the sensitivities at its samples (use
    /// the ψ coefficients for the knee). `None` for an empty motion.
    pub fn predict<'a>(
        &self,
        sensitivities: impl IntoIterator<Item = &'a Coefficients>,
    ) -> Option<Budget> {
        let rows: Vec<[f64; N_SOURCES]> = sensitivities.into_iter().map(|c| c.to_array()).collect();
        let per_sample: Vec<(f64, f64)> = rows.iter().map(|s| self.mean_var(s)).collect();
        let (mean, systematic) = mean_std(per_sample.iter().map(|p| p.0))?;
        let random_var = per_sample.iter().map(|p| p.1).sum::<f64>() / rows.len() as f64;
        let mut per_source = BTreeMap::new();
        for (k, name) in SOURCE_NAMES.iter().enumerate() {
            let (mu, sigma) = (self.mean[k], self.std[k]);
            if mu == 0.0 && sigma == 0.0 {
                continue;
            }
            let s = rows.iter().map(|r| r[k]);
            let (s_mean, s_std) = mean_std(s.clone())?;
            let mean_square = s.map(|v| v * v).sum::<f64>() / rows.len() as f64;
            per_source.insert(
                name.to_string(),
                Predicted {
                    mean_rad: s_mean * mu,
                    std_rad: (mean_square * sigma * sigma + (s_std * mu).powi(2)).sqrt(),
                },
            );
        }
        Some(Budget {
            samples: rows.len(),
            predicted: Predicted {
                mean_rad: mean,
                std_rad: (random_var + systematic * systematic).sqrt(),
            },
            random_std_rad: random_var.sqrt(),
            systematic_std_rad: systematic,
            per_source,
        })
    }
}
