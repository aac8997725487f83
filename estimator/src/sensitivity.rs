//! Sensitivity coefficients of eq. 9 (Willemsen, Frigo & Boom 1991): how much
//! knee angle one unit of error on one source costs, at one sample and along a
//! motion (the paper's Figs. 6–8).
//!
//! The twelve error sources are the eight channels `a1 … a8` and the four site
//! distances `s1 … s4`, in that order ([`SOURCE_NAMES`]). Their signs:
//!
//! * a channel error is the reading minus the true specific force, m/s²
//!   (a bias adds to the reading);
//! * a site error is the **true distance minus the rig file's**, m — the
//!   board file's `distance_error` — with the readings those of the true
//!   geometry and the estimator using the rig file's distance.
//!
//! With these signs the knee error `ψ̂ − ψ` is, to first order, `Σ_k S_k e_k`
//! over the sources (eq. 9). For a site this makes `S_sj = −∂ψ/∂s_j`, where
//! `∂ψ/∂s_j` is the partial derivative of the estimator's formula in the
//! distance it is given: the paper's "+1 mm on the distance" is a distance
//! error of −1 mm.
//!
//! * [`analytic`]: closed form from eq. 5 and the atan2 form of eq. 8, the
//!   paper's appendix A1–A12 (derivation in `docs/error-analysis.md`);
//! * [`Numeric`]: by perturbation through the estimator itself, as the paper
//!   did (+1 m/s² on a channel, +1 mm on a distance, [`Perturbation::PAPER`]);
//! * [`series`] over many samples (valid ones only) and
//!   [`SensitivitySeries::summary`], the mean and std per unit error of Fig. 8.
//!
//! The same coefficients of θ1 (the hip angle) come along; θ1 does not depend
//! on the lower bar, so its `a1 … a4` and `s1`, `s2` entries are zero.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::angle::wrap_pi;
use crate::knee::{Invalid, KneeEstimate, KneeEstimator};
use crate::types::{AccelSample, Geometry, GeometryError, Site, N_CHANNELS};

/// Number of error sources: eight channels, four site distances.
pub const N_SOURCES: usize = N_CHANNELS + 4;

/// Names of the error sources in coefficient order: `a1 … a8`, `s1 … s4`.
pub const SOURCE_NAMES: [&str; N_SOURCES] = [
    "a1", "a2", "a3", "a4", "a5", "a6", "a7", "a8", "s1", "s2", "s3", "s4",
];

/// Index of an error source by name (`"a1"` → 0, `"s4"` → 11).
pub fn source_index(name: &str) -> Option<usize> {
    SOURCE_NAMES.iter().position(|n| *n == name)
}

/// One angle's sensitivity to the twelve error sources.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Coefficients {
    /// Angle error per unit channel error, `a1 … a8`, rad per m/s².
    pub channel_rad_per_mps2: [f64; N_CHANNELS],
    /// Angle error per unit site-distance error (true minus rig file),
    /// `s1 … s4`, rad per m.
    pub site_rad_per_m: [f64; 4],
}

impl Coefficients {
    /// The twelve coefficients in [`SOURCE_NAMES`] order.
    pub fn to_array(&self) -> [f64; N_SOURCES] {
        let mut out = [0.0; N_SOURCES];
        out[..N_CHANNELS].copy_from_slice(&self.channel_rad_per_mps2);
        out[N_CHANNELS..].copy_from_slice(&self.site_rad_per_m);
        out
    }

    /// The inverse of [`Coefficients::to_array`].
    pub fn from_array(values: [f64; N_SOURCES]) -> Self {
        let mut c = Self::default();
        c.channel_rad_per_mps2
            .copy_from_slice(&values[..N_CHANNELS]);
        c.site_rad_per_m.copy_from_slice(&values[N_CHANNELS..]);
        c
    }

    fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

/// The sensitivities of the knee angle ψ and the hip angle θ1 at one sample.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Sensitivity {
    /// Of ψ (the knee angle).
    pub psi: Coefficients,
    /// Of θ1 (the hip angle).
    pub theta1: Coefficients,
}

/// Eq. 5 along one axis of one bar, written in site *distances* from the knee
/// (`s_near < s_far` on either bar): the value at distance `target_m` from the
/// knee (0 for the knee, `L1` for the hip) is `w_near·x_near + w_far·x_far`,
/// and its partial derivatives in the two distances. Returns
/// `(w_near, w_far, ∂/∂s_near, ∂/∂s_far)`.
///
/// With `d = s_far − s_near`, `Δ = x_far − x_near`:
/// `x(λ) = x_near + (λ − s_near)·Δ/d`, so `∂x/∂s_near = Δ·(λ − s_far)/d²` and
/// `∂x/∂s_far = −Δ·(λ − s_near)/d²`. At λ = 0 the weights are eq. 5's
/// `s_far/d` and `−s_near/d`, the same on both bars (the upper bar's signed
/// positions `−s` cancel in the ratio).
fn extrapolation_partials(
    s_near_m: f64,
    s_far_m: f64,
    target_m: f64,
    x_near: f64,
    x_far: f64,
) -> (f64, f64, f64, f64) {
    let (w_near, w_far) = crate::knee::extrapolation_weights(s_near_m, s_far_m, target_m);
    let d = s_far_m - s_near_m;
    let slope = (x_far - x_near) / (d * d);
    (
        w_near,
        w_far,
        slope * (target_m - s_far_m),
        -slope * (target_m - s_near_m),
    )
}

/// One bar's extrapolated vector `(t, r)` with the partials of its two
/// components in the near and far site distances.
struct BarPartials {
    /// Weights of the near and far channel (the same for t and r).
    w: (f64, f64),
    /// The extrapolated `(t, r)`.
    v: (f64, f64),
    /// `∂(t, r)/∂s_near`.
    d_near: (f64, f64),
    /// `∂(t, r)/∂s_far`.
    d_far: (f64, f64),
}

fn bar_partials(
    geometry: &Geometry,
    a: &[f64; N_CHANNELS],
    near: Site,
    far: Site,
    target_m: f64,
) -> BarPartials {
    let (sn, sf) = (
        geometry.site_distance_m(near),
        geometry.site_distance_m(far),
    );
    let ((tn, rn), (tf, rf)) = (near.channels(), far.channels());
    let (wn, wf, dtn, dtf) = extrapolation_partials(sn, sf, target_m, a[tn], a[tf]);
    let (_, _, drn, drf) = extrapolation_partials(sn, sf, target_m, a[rn], a[rf]);
    BarPartials {
        w: (wn, wf),
        v: (wn * a[tn] + wf * a[tf], wn * a[rn] + wf * a[rf]),
        d_near: (dtn, drn),
        d_far: (dtf, drf),
    }
}

/// Fill `out` with the coefficients of an angle that depends on one bar's
/// vector through `grad = (∂angle/∂t, ∂angle/∂r)`.
fn chain(out: &mut Coefficients, bar: &BarPartials, grad: (f64, f64), near: Site, far: Site) {
    let ((tn, rn), (tf, rf)) = (near.channels(), far.channels());
    let c = &mut out.channel_rad_per_mps2;
    c[tn] += grad.0 * bar.w.0;
    c[tf] += grad.0 * bar.w.1;
    c[rn] += grad.1 * bar.w.0;
    c[rf] += grad.1 * bar.w.1;
    // The site error is true minus rig file: the estimator's distance moves by
    // −e, hence the minus sign.
    let dot = |d: (f64, f64)| grad.0 * d.0 + grad.1 * d.1;
    out.site_rad_per_m[near as usize] -= dot(bar.d_near);
    out.site_rad_per_m[far as usize] -= dot(bar.d_far);
}

/// The analytic sensitivities (appendix A1–A12) of ψ and θ1 at one sample,
/// evaluated at its readings on the estimator's geometry. `Err` with the
/// estimator's reason when the sample is not valid.
///
/// Eq. 8's `ψ = atan2(r_l·t_u − t_l·r_u, r_u·r_l + t_u·t_l)` (`(t_u, r_u)` the
/// upper, `(t_l, r_l)` the lower knee vector) is `φ_u − φ_l` with
/// `φ = atan2(t, r)` of each vector, so `∂ψ/∂(t_u, r_u) = (r_u, −t_u)/|u|²` and
/// `∂ψ/∂(t_l, r_l) = (−r_l, t_l)/|l|²`; θ1 = atan2(t_h, −r_h) of the hip vector
/// gives `∂θ1/∂(t_h, r_h) = (−r_h, t_h)/|h|²`. Each is chained with eq. 5's
/// weights (channels) and the weights' derivatives (sites).
pub fn analytic(estimator: &KneeEstimator, sample: &AccelSample) -> Result<Sensitivity, Invalid> {
    let est = estimator.estimate(sample);
    if let Some(why) = est.invalid {
        return Err(why);
    }
    Ok(analytic_unchecked(estimator.geometry(), &sample.accel_mps2))
}

fn analytic_unchecked(geometry: &Geometry, a: &[f64; N_CHANNELS]) -> Sensitivity {
    let mut out = Sensitivity::default();
    // φ = atan2(t, r) of a vector turns at ∂φ/∂(t, r) = (r, −t)/|v|². ψ is
    // φ_u − φ_l; θ1 = atan2(t_h, −r_h) = π − φ_h, hence the signs.
    let l1 = geometry.upper_length_m();
    let terms = [
        (false, Site::S3, Site::S4, 0.0, 1.0),
        (false, Site::S1, Site::S2, 0.0, -1.0),
        (true, Site::S3, Site::S4, l1, -1.0),
    ];
    for (is_theta1, near, far, target_m, sign) in terms {
        let bar = bar_partials(geometry, a, near, far, target_m);
        let (t, r) = bar.v;
        let n = t * t + r * r;
        let coefficients = if is_theta1 {
            &mut out.theta1
        } else {
            &mut out.psi
        };
        chain(coefficients, &bar, (sign * r / n, -sign * t / n), near, far);
    }
    out
}

/// Step sizes of the perturbation method.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Perturbation {
    /// Added to one channel, m/s² (the paper: 1).
    pub accel_mps2: f64,
    /// Added to one site distance in the estimator's geometry, m (the paper: 1e-3).
    pub distance_m: f64,
    /// `false`: one-sided, `[ψ(x + h) − ψ(x)]/h` (the paper); `true`: central,
    /// `[ψ(x + h) − ψ(x − h)]/2h`, whose error is of second order in `h`.
    pub central: bool,
}

impl Perturbation {
    /// The paper's: +1 m/s² on a channel, +1 mm on a site distance, one-sided.
    /// Its error is of first order in the step: a near channel's 1 m/s² moves
    /// the knee vector by 1.5 m/s², some 15 % of `|K| ≈ g`, and the result
    /// may differ from the derivative by up to `½·w²h/(|K| − |w|h)²`, 11 % of
    /// a near channel's coefficient at `|K| = g` (docs/error-analysis.md).
    pub const PAPER: Perturbation = Perturbation {
        accel_mps2: 1.0,
        distance_m: 1e-3,
        central: false,
    };

    /// The paper's step sizes, differenced centrally: the first-order error
    /// cancels; the rest is at most `|w|³h²/(3(|K| − |w|h)³)`, 1.3 % of a near
    /// channel's coefficient at `|K| = g`.
    pub const PAPER_CENTRAL: Perturbation = Perturbation {
        accel_mps2: 1.0,
        distance_m: 1e-3,
        central: true,
    };
}

/// Why a perturbation method could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SensitivityError {
    /// A step is not a finite positive number.
    #[error("perturbation step {field} = {value}: must be a finite number greater than zero")]
    BadStep {
        /// `accel_mps2` or `distance_m`.
        field: &'static str,
        /// The value given.
        value: f64,
    },
    /// Neither `s + h` nor `s − h` makes a valid geometry for this site.
    #[error("site {site}: no valid geometry with its distance moved by ±{step_m} m ({source})")]
    SiteStep {
        /// `s1 … s4`.
        site: &'static str,
        /// The step tried.
        step_m: f64,
        /// What the geometry check said about `s + h`.
        source: GeometryError,
    },
}

/// One point of a two-point difference: an estimator and the error value
/// (in the source's unit) it represents.
#[derive(Debug, Clone, Copy, PartialEq)]
struct SitePoint {
    estimator: KneeEstimator,
    error_m: f64,
}

/// The perturbation method: precomputed estimators whose geometry has one site
/// distance moved, so that [`Numeric::at`] allocates nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct Numeric {
    base: KneeEstimator,
    perturbation: Perturbation,
    /// Per site, the two points of its difference `(p, q)`:
    /// `S = [ψ(p) − ψ(q)]/(e_p − e_q)`.
    sites: [(SitePoint, SitePoint); 4],
}

fn with_site(geometry: &Geometry, site: Site, distance_m: f64) -> Result<Geometry, GeometryError> {
    let mut s = Site::ALL.map(|x| geometry.site_distance_m(x));
    s[site as usize] = distance_m;
    Geometry::new(
        geometry.upper_length_m(),
        geometry.lower_length_m(),
        s[0],
        s[1],
        s[2],
        s[3],
    )
}

impl Numeric {
    /// The method for `estimator` (its geometry is the rig file's) with the
    /// given steps. A site whose distance cannot grow by `h` (it would leave
    /// its bar or meet the other site) is differenced at `s − h` instead.
    pub fn new(
        estimator: KneeEstimator,
        perturbation: Perturbation,
    ) -> Result<Self, SensitivityError> {
        for (field, value) in [
            ("accel_mps2", perturbation.accel_mps2),
            ("distance_m", perturbation.distance_m),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(SensitivityError::BadStep { field, value });
            }
        }
        let geometry = *estimator.geometry();
        let config = *estimator.config();
        let h = perturbation.distance_m;
        let base = SitePoint {
            estimator,
            error_m: 0.0,
        };
        let mut sites = [(base, base); 4];
        for site in Site::ALL {
            let s = geometry.site_distance_m(site);
            // The estimator's distance s + δ is a distance error of −δ.
            let point = |delta: f64| {
                with_site(&geometry, site, s + delta).map(|g| SitePoint {
                    estimator: KneeEstimator::new(g, config),
                    error_m: -delta,
                })
            };
            let plus = point(h);
            let minus = point(-h);
            sites[site as usize] = match (plus, minus, perturbation.central) {
                (Ok(p), Ok(m), true) => (p, m),
                (Ok(p), _, _) => (p, base),
                (Err(_), Ok(m), _) => (base, m),
                (Err(source), Err(_), _) => {
                    return Err(SensitivityError::SiteStep {
                        site: SOURCE_NAMES[N_CHANNELS + site as usize],
                        step_m: h,
                        source,
                    })
                }
            };
        }
        Ok(Self {
            base: estimator,
            perturbation,
            sites,
        })
    }

    /// The steps in use.
    pub fn perturbation(&self) -> &Perturbation {
        &self.perturbation
    }

    /// The sensitivities of ψ and θ1 by perturbation at one sample; `Err`
    /// with the estimator's reason when the unperturbed sample is not valid.
    /// Perturbed samples are used even when the estimator would refuse them
    /// (a 1 m/s² step can trip the A4 length check): only their angles count.
    pub fn at(&self, sample: &AccelSample) -> Result<Sensitivity, Invalid> {
        let est = self.base.estimate(sample);
        if let Some(why) = est.invalid {
            return Err(why);
        }
        Ok(self.at_valid(sample, &est))
    }

    fn at_valid(&self, sample: &AccelSample, est: &KneeEstimate) -> Sensitivity {
        let mut out = Sensitivity::default();
        let diff = |p: &KneeEstimate, q: &KneeEstimate, de: f64| {
            (
                wrap_pi(p.psi_rad - q.psi_rad) / de,
                wrap_pi(p.theta1_rad - q.theta1_rad) / de,
            )
        };
        let h = self.perturbation.accel_mps2;
        for i in 0..N_CHANNELS {
            let moved = |delta: f64| {
                let mut s = *sample;
                s.accel_mps2[i] += delta;
                self.base.estimate(&s)
            };
            let (psi, theta1) = if self.perturbation.central {
                diff(&moved(h), &moved(-h), 2.0 * h)
            } else {
                diff(&moved(h), est, h)
            };
            out.psi.channel_rad_per_mps2[i] = psi;
            out.theta1.channel_rad_per_mps2[i] = theta1;
        }
        for (j, (p, q)) in self.sites.iter().enumerate() {
            let at = |point: &SitePoint| {
                if point.error_m == 0.0 {
                    *est
                } else {
                    point.estimator.estimate(sample)
                }
            };
            let (psi, theta1) = diff(&at(p), &at(q), p.error_m - q.error_m);
            out.psi.site_rad_per_m[j] = psi;
            out.theta1.site_rad_per_m[j] = theta1;
        }
        out
    }
}

/// Both sensitivities at one valid sample of a series.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SensitivityPoint {
    /// Index of the sample in the input.
    pub index: usize,
    /// The estimated knee angle there, rad.
    pub psi_rad: f64,
    /// The estimated hip angle there, rad.
    pub theta1_rad: f64,
    /// Closed form (appendix A1–A12).
    pub analytic: Sensitivity,
    /// By perturbation.
    pub numeric: Sensitivity,
}

/// The sensitivities along a motion (the paper's Figs. 6 and 7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensitivitySeries {
    /// One point per valid sample, in input order.
    pub points: Vec<SensitivityPoint>,
    /// Samples skipped, per reason key ([`Invalid::kind`]); only reasons that
    /// occurred are present.
    pub skipped: BTreeMap<String, usize>,
}

/// Sensitivities at every valid sample of `samples`; invalid samples are
/// skipped and counted by reason.
pub fn series(
    estimator: &KneeEstimator,
    perturbation: Perturbation,
    samples: &[AccelSample],
) -> Result<SensitivitySeries, SensitivityError> {
    let numeric = Numeric::new(*estimator, perturbation)?;
    let mut out = SensitivitySeries {
        points: Vec::with_capacity(samples.len()),
        skipped: BTreeMap::new(),
    };
    for (index, sample) in samples.iter().enumerate() {
        let est = estimator.estimate(sample);
        let point = match est.invalid {
            Some(why) => Err(why.kind()),
            None => {
                let p = SensitivityPoint {
                    index,
                    psi_rad: est.psi_rad,
                    theta1_rad: est.theta1_rad,
                    analytic: analytic_unchecked(estimator.geometry(), &sample.accel_mps2),
                    numeric: numeric.at_valid(sample, &est),
                };
                let finite = [p.analytic, p.numeric]
                    .iter()
                    .all(|s| s.psi.is_finite() && s.theta1.is_finite());
                // Finite readings whose products overflow: not a number to average.
                if finite {
                    Ok(p)
                } else {
                    Err("non_finite")
                }
            }
        };
        match point {
            Ok(p) => out.points.push(p),
            Err(kind) => *out.skipped.entry(kind.to_string()).or_default() += 1,
        }
    }
    Ok(out)
}

/// The analytic sensitivities of ψ alone at every valid sample, with the
/// skipped samples counted by reason — what an error budget needs, without
/// the perturbation method's 20 extra estimates per sample.
pub fn analytic_psi_series(
    estimator: &KneeEstimator,
    samples: &[AccelSample],
) -> (Vec<Coefficients>, BTreeMap<String, usize>) {
    let mut out = Vec::with_capacity(samples.len());
    let mut skipped = BTreeMap::new();
    for sample in samples {
        let kind = match estimator.estimate(sample).invalid {
            Some(why) => why.kind(),
            None => {
                let s = analytic_unchecked(estimator.geometry(), &sample.accel_mps2);
                if s.psi.is_finite() {
                    out.push(s.psi);
                    continue;
                }
                "non_finite"
            }
        };
        *skipped.entry(kind.to_string()).or_default() += 1;
    }
    (out, skipped)
}

/// Mean and std over the valid samples of one source's coefficient
/// (population std, `1/N`), analytic and by perturbation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PerUnit {
    /// Mean of the analytic coefficient.
    pub analytic_mean: f64,
    /// Std of the analytic coefficient.
    pub analytic_std: f64,
    /// Mean of the perturbation coefficient.
    pub numeric_mean: f64,
    /// Std of the perturbation coefficient.
    pub numeric_std: f64,
}

/// The paper's Fig. 8: the knee error per unit error of each source, mean
/// and std over the motion, in rad per m/s² (`a1 … a8`) and rad per m
/// (`s1 … s4`; site error = true distance minus the rig file's).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SensitivitySummary {
    /// Samples averaged over.
    pub valid_samples: usize,
    /// Samples skipped, per reason.
    pub skipped: BTreeMap<String, usize>,
    /// Of ψ, keyed `a1 … a8`, `s1 … s4`. Empty when no sample was valid.
    pub per_unit: BTreeMap<String, PerUnit>,
    /// The same for θ1.
    pub theta1_per_unit: BTreeMap<String, PerUnit>,
}

/// Mean and population std of a sequence; `None` when it is empty.
pub(crate) fn mean_std(values: impl Iterator<Item = f64> + Clone) -> Option<(f64, f64)> {
    let n = values.clone().count();
    if n == 0 {
        return None;
    }
    let mean = values.clone().sum::<f64>() / n as f64;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n as f64;
    Some((mean, var.sqrt()))
}

impl SensitivitySeries {
    /// Fig. 8 over the valid samples.
    pub fn summary(&self) -> SensitivitySummary {
        let table = |pick: fn(&Sensitivity) -> &Coefficients| {
            let mut map = BTreeMap::new();
            for (k, name) in SOURCE_NAMES.iter().enumerate() {
                let of = |s: fn(&SensitivityPoint) -> &Sensitivity| {
                    mean_std(self.points.iter().map(move |p| pick(s(p)).to_array()[k]))
                };
                if let (Some(a), Some(n)) = (of(|p| &p.analytic), of(|p| &p.numeric)) {
                    map.insert(
                        name.to_string(),
                        PerUnit {
                            analytic_mean: a.0,
                            analytic_std: a.1,
                            numeric_mean: n.0,
                            numeric_std: n.1,
                        },
                    );
                }
            }
            map
        };
        SensitivitySummary {
            valid_samples: self.points.len(),
            skipped: self.skipped.clone(),
            per_unit: table(|s| &s.psi),
            theta1_per_unit: table(|s| &s.theta1),
        }
    }
}
