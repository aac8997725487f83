//! The dynamic refinement: site distances and off-axis offsets of the four
//! sites (and the upper bar's absolute misalignment) from a free swing,
//! with the resolver as reference.
//!
//! # Model
//!
//! The channels are first corrected with the static fit (bias, gain,
//! misalignment), giving each site's body-frame specific force in the
//! bars' fitted frames. With the pivot still, a point of the upper bar at
//! `(ρ, q)` from the hip (`ρ` along the bar's axis, `q` along its tangential
//! axis) feels
//!
//! ```text
//! tangential  g sin θ1 + ρ θ̈1 − q θ̇1²
//! radial     −g cos θ1 − ρ θ̇1² − q θ̈1
//! ```
//!
//! and a point of the lower bar at `(r, q)` from the knee feels the knee's
//! acceleration `K̈ = L1 (θ̈1 y1 − θ̇1² u1) + κ (−θ̈1 u1 − θ̇1² y1)` plus
//! `r (θ̈2 y2 − θ̇2² u2) + q (−θ̈2 u2 − θ̇2² y2)` and gravity; `κ` is the
//! knee's distance from the upper frame's axis — nonzero exactly when the
//! static fit's gauge (mean upper misalignment zero) is not the true one, so
//! the swing finds the upper bar's absolute misalignment `δ = −asin(κ/L1)`.
//! With θ, θ̇, θ̈ known all of this is linear in the nine unknowns
//! `(ρ3, q3, ρ4, q4, κ, r1, q1, r2, q2)`: the tangential `r θ̈` and
//! centripetal `r θ̇²` terms carry the distances, their crossed partners the
//! offsets.
//!
//! θ1 comes from the accelerometers themselves: the hip is the point of the
//! upper bar without dynamic terms, so solving the upper bar's four readings
//! for `(g sin θ1, −g cos θ1, θ̈1, θ̇1²)` with the current `(ρ, q)` gives θ1
//! (not θ̈1 or θ̇1², whose scale would make the distances unobservable: those
//! come from differentiating θ1). θ2 = θ1 + raw resolver + zero offset. The
//! channels lag the resolver by the anti-alias filter's delay; the fit finds
//! that delay (golden section on the residual) and shifts the channels by
//! it. θ1 and the fitted geometry are iterated until they agree. The angles
//! are low-passed (zero-phase, fourth-order Butterworth run forward and
//! backward, default 8 Hz: flat to 10⁻³ below 3 Hz, where a swing's content
//! lies) before differentiating; the readings are not filtered (a filter
//! does not commute with the model's sines; their noise averages out).

use estimator::angle::unwrap_in_place;
use estimator::forward::{body_axes, Vec2};
use estimator::{filtfilt, Butterworth, Geometry, Site, G_MPS2};
use nalgebra::{DMatrix, DVector, Matrix4, Vector4};
use serde::{Deserialize, Serialize};

use crate::file::{unmix, ChannelCal};
use crate::{CalibError, Sample};

/// Settings of the dynamic fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SwingConfig {
    /// Zero-phase low-pass of the angles before differentiating, Hz (default 8).
    pub lowpass_hz: f64,
    /// Largest channel delay searched, s (default 0.02).
    pub max_delay_s: f64,
    /// Dropped at each end (filter transients), s (default 1).
    pub edge_s: f64,
    /// Smallest rms of θ̈1 over the swing, rad/s² (default 2): below it
    /// the swing is too gentle to see the geometry.
    pub min_alpha_rms_radps2: f64,
    /// Largest rms residual accepted, m/s² (default 0.15; the residual is mostly the noise of the twice-differentiated angles, about 0.08 m/s² on the simulated board).
    pub max_rms_residual_mps2: f64,
}

impl Default for SwingConfig {
    fn default() -> Self {
        Self {
            lowpass_hz: 8.0,
            max_delay_s: 0.02,
            edge_s: 1.0,
            min_alpha_rms_radps2: 2.0,
            max_rms_residual_mps2: 0.15,
        }
    }
}

/// One site's refined geometry in the true bar frame (upper bar) or the
/// lower bar's fitted frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SiteFit {
    /// Distance from the knee, m.
    pub distance_m: f64,
    /// Offset along the tangential axis, m.
    pub offset_m: f64,
    /// σ of the distance, m.
    pub distance_sigma_m: f64,
    /// σ of the offset, m.
    pub offset_sigma_m: f64,
}

/// The dynamic fit's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SwingFit {
    /// Sites `s1..s4`.
    pub sites: [SiteFit; 4],
    /// The upper bar's common misalignment the static fit could not see,
    /// rad: add it to every upper channel's misalignment and to the
    /// resolver zero.
    pub upper_rotation_rad: f64,
    /// Its σ, rad.
    pub upper_rotation_sigma_rad: f64,
    /// Delay of the channels behind the resolver, s.
    pub delay_s: f64,
    /// Rms residual, m/s².
    pub rms_residual_mps2: f64,
    /// Samples used.
    pub samples: usize,
    /// Outer iterations (θ1 ↔ geometry).
    pub iterations: usize,
}

/// Channel indices `(t, r)` of the sites in fit order S3, S4, S1, S2.
const ORDER: [Site; 4] = [Site::S3, Site::S4, Site::S1, Site::S2];

struct Prepared {
    dt_s: f64,
    /// Body-frame (t, r) per site S1..S4, per sample.
    body: Vec<[(f64, f64); 4]>,
    /// Unwrapped raw resolver angle.
    psi_raw: Vec<f64>,
}

/// Catmull–Rom value of `y` at fractional index `x`.
fn interp(y: &[f64], x: f64) -> f64 {
    let n = y.len();
    let i = (x.floor().max(0.0) as usize).min(n.saturating_sub(2));
    let u = x - i as f64;
    let at = |k: isize| y[(i as isize + k).clamp(0, n as isize - 1) as usize];
    let (p0, p1, p2, p3) = (at(-1), at(0), at(1), at(2));
    p1 + 0.5
        * u
        * (p2 - p0 + u * (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3 + u * (3.0 * (p1 - p2) + p3 - p0)))
}

fn deriv(y: &[f64], dt: f64) -> Vec<f64> {
    let n = y.len();
    (0..n)
        .map(|i| {
            let (a, b) = (i.saturating_sub(1), (i + 1).min(n - 1));
            (y[b] - y[a]) / ((b - a).max(1) as f64 * dt)
        })
        .collect()
}

/// The hip-relative geometry of the upper sites `(ρ, q)` S3, S4.
type Upper = [(f64, f64); 2];

fn theta1_series(body: &[[(f64, f64); 4]], upper: &Upper) -> Option<Vec<f64>> {
    // Rows t3, t4, r3, r4; unknowns (T_h, R_h, θ̈, θ̇²).
    let (p3, p4) = (upper[0], upper[1]);
    let m = Matrix4::new(
        1.0, 0.0, p3.0, -p3.1, //
        1.0, 0.0, p4.0, -p4.1, //
        0.0, 1.0, -p3.1, -p3.0, //
        0.0, 1.0, -p4.1, -p4.0,
    )
    .try_inverse()?;
    let mut th: Vec<f64> = body
        .iter()
        .map(|b| {
            let x = m * Vector4::new(b[2].0, b[3].0, b[2].1, b[3].1);
            x[0].atan2(-x[1])
        })
        .collect();
    unwrap_in_place(&mut th);
    Some(th)
}

struct Linear {
    x: DVector<f64>,
    cov: DMatrix<f64>,
    rss: f64,
    n: usize,
    alpha_rms: f64,
}

/// Builds and solves the nine-unknown problem for channel delay `delay_s`.
fn solve(
    p: &Prepared,
    upper: &Upper,
    z: f64,
    l1: f64,
    delay_s: f64,
    cfg: &SwingConfig,
    fs: f64,
) -> Option<Linear> {
    let n = p.body.len();
    let shift = delay_s / p.dt_s;
    let design = Butterworth::lowpass(4, cfg.lowpass_hz, fs).ok()?;
    // Shifted site signals (not filtered: a filter does not commute with
    // the sines of the model, and their noise averages out).
    let mut sig: Vec<Vec<f64>> = Vec::with_capacity(8);
    for s in 0..4 {
        for c in 0..2 {
            let raw: Vec<f64> = p
                .body
                .iter()
                .map(|b| if c == 0 { b[s].0 } else { b[s].1 })
                .collect();
            let shifted: Vec<f64> = (0..n).map(|k| interp(&raw, k as f64 + shift)).collect();
            sig.push(shifted);
        }
    }
    let body: Vec<[(f64, f64); 4]> = (0..n)
        .map(|k| std::array::from_fn(|s| (sig[2 * s][k], sig[2 * s + 1][k])))
        .collect();
    let th1 = theta1_series(&body, upper)?;
    let th1 = filtfilt(&design, &th1);
    let psi = filtfilt(&design, &p.psi_raw);
    let w1 = deriv(&th1, p.dt_s);
    let a1 = deriv(&w1, p.dt_s);
    let wp = deriv(&psi, p.dt_s);
    let ap = deriv(&wp, p.dt_s);
    let edge = ((cfg.edge_s / p.dt_s) as usize).max(3);
    if n <= 2 * edge + 10 {
        return None;
    }
    let mut ata = DMatrix::<f64>::zeros(9, 9);
    let mut atb = DVector::<f64>::zeros(9);
    let mut btb = 0.0;
    let mut rows = 0usize;
    let mut alpha2 = 0.0;
    let mut add = |row: [f64; 9], y: f64| {
        for i in 0..9 {
            if row[i] == 0.0 {
                continue;
            }
            atb[i] += row[i] * y;
            for j in 0..9 {
                ata[(i, j)] += row[i] * row[j];
            }
        }
        btb += y * y;
        rows += 1;
    };
    for k in edge..n - edge {
        let (t1, om1, al1) = (th1[k], w1[k], a1[k]);
        let t2 = t1 + psi[k] + z;
        let om2 = om1 + wp[k];
        let al2 = al1 + ap[k];
        let (ww1, ww2) = (om1 * om1, om2 * om2);
        alpha2 += al1 * al1;
        let (y1, u1) = body_axes(t1);
        let (y2, u2) = body_axes(t2);
        let b = &body[k];
        // Upper sites S3 (index 2), S4 (3): unknown columns 0..4.
        for (j, s) in [2usize, 3].into_iter().enumerate() {
            let mut row = [0.0; 9];
            row[2 * j] = al1;
            row[2 * j + 1] = -ww1;
            add(row, b[s].0 - G_MPS2 * t1.sin());
            let mut row = [0.0; 9];
            row[2 * j] = -ww1;
            row[2 * j + 1] = -al1;
            add(row, b[s].1 + G_MPS2 * t1.cos());
        }
        // Knee acceleration terms.
        let k_l1: Vec2 = (y1 * al1 - u1 * ww1) * l1;
        let k_kappa: Vec2 = u1 * (-al1) - y1 * ww1;
        for (j, s) in [0usize, 1].into_iter().enumerate() {
            let mut row = [0.0; 9];
            row[4] = k_kappa.dot(&y2);
            row[5 + 2 * j] = al2;
            row[6 + 2 * j] = -ww2;
            add(row, b[s].0 - G_MPS2 * t2.sin() - k_l1.dot(&y2));
            let mut row = [0.0; 9];
            row[4] = k_kappa.dot(&u2);
            row[5 + 2 * j] = -ww2;
            row[6 + 2 * j] = -al2;
            add(row, b[s].1 + G_MPS2 * t2.cos() - k_l1.dot(&u2));
        }
    }
    let samples = n - 2 * edge;
    // Scaled solve.
    let d: Vec<f64> = (0..9)
        .map(|i| 1.0 / ata[(i, i)].max(1e-300).sqrt())
        .collect();
    let mut s = ata.clone();
    for i in 0..9 {
        for j in 0..9 {
            s[(i, j)] *= d[i] * d[j];
        }
    }
    let inv = s.try_inverse()?;
    let mut cov = inv.clone();
    for i in 0..9 {
        for j in 0..9 {
            cov[(i, j)] = inv[(i, j)] * d[i] * d[j];
        }
    }
    let x = &cov * &atb;
    let rss = (btb - 2.0 * x.dot(&atb) + (x.transpose() * &ata * &x)[(0, 0)]).max(0.0);
    let dof = rows.saturating_sub(9).max(1);
    cov *= rss / dof as f64;
    Some(Linear {
        x,
        cov,
        rss,
        n: rows,
        alpha_rms: (alpha2 / samples as f64).sqrt(),
    })
    .filter(|l| l.n > 0)
}

/// Refines the site geometry from a free swing. `channels` and
/// `resolver_zero_rad` are the static fit's (its gauge), `nominal` the rig.
pub fn fit_swing(
    samples: &[Sample],
    channels: &[ChannelCal; 8],
    resolver_zero_rad: f64,
    nominal: &Geometry,
    cfg: &SwingConfig,
) -> Result<SwingFit, CalibError> {
    let usable: Vec<&Sample> = samples
        .iter()
        .filter(|s| s.resolver_rad.is_some() && s.overrange == 0)
        .collect();
    if usable.len() < 1000 || usable.len() * 100 < samples.len() * 95 {
        return Err(CalibError::Swing {
            message: format!(
                "the swing recording has {} usable samples of {} (resolver faults or overrange drop the rest): it needs at least 1000 and 95 %; record the swing again",
                usable.len(),
                samples.len()
            ),
        });
    }
    let dt_s = (usable[usable.len() - 1].t_s - usable[0].t_s) / (usable.len() - 1) as f64;
    let fs = 1.0 / dt_s;
    if !(fs.is_finite() && fs > 4.0 * cfg.lowpass_hz) {
        return Err(CalibError::Swing {
            message: format!(
                "the swing's sample rate {fs:.1} Hz is too low for a {} Hz low-pass",
                cfg.lowpass_hz
            ),
        });
    }
    let body: Vec<[(f64, f64); 4]> = usable
        .iter()
        .map(|s| {
            std::array::from_fn(|i| {
                let (t, r) = Site::ALL[i].channels();
                unmix(s.accel_mps2[t], s.accel_mps2[r], &channels[t], &channels[r])
            })
        })
        .collect();
    let mut psi_raw: Vec<f64> = usable.iter().filter_map(|s| s.resolver_rad).collect();
    unwrap_in_place(&mut psi_raw);
    let p = Prepared {
        dt_s,
        body,
        psi_raw,
    };
    let l1 = nominal.upper_length_m();
    let mut upper: Upper = [Site::S3, Site::S4].map(|s| (l1 - nominal.site_distance_m(s), 0.0));
    let too_short = || {
        CalibError::Swing {
        message: "the swing recording is too short or its geometry cannot be solved: record at least 10 s of free swing".into(),
    }
    };
    let run = |u: &Upper, d: f64| solve(&p, u, resolver_zero_rad, l1, d, cfg, fs);
    let to_upper = |l: &Linear| -> Upper { [(l.x[0], l.x[1]), (l.x[2], l.x[3])] };
    let flat = |u: &Upper| [u[0].0, u[0].1, u[1].0, u[1].1];
    let from_flat = |v: [f64; 4]| -> Upper { [(v[0], v[1]), (v[2], v[3])] };
    let mut delay = 0.0;
    let mut last: Option<Linear> = None;
    let mut iterations = 0;
    for round in 0..3 {
        // Golden-section search of the delay on the residual.
        let f = |d: f64| run(&upper, d).map_or(f64::INFINITY, |l| l.rss);
        delay = estimator::search::golden_section_min(f, 0.0, cfg.max_delay_s, 2e-6);
        // θ1 depends on the upper geometry, the fit of the upper geometry on
        // θ1: Newton on the fixed point u = fit(θ1(u)), Jacobian by differences.
        for _ in 0..8 {
            iterations += 1;
            let lin = run(&upper, delay).ok_or_else(too_short)?;
            let u0 = flat(&upper);
            let f0 = flat(&to_upper(&lin));
            let r0: Vec<f64> = (0..4).map(|i| f0[i] - u0[i]).collect();
            let change = r0.iter().fold(0.0f64, |m, x| m.max(x.abs()));
            last = Some(lin);
            if change < 1e-8 {
                break;
            }
            let h = 1e-5;
            let mut jac = nalgebra::Matrix4::<f64>::zeros();
            for c in 0..4 {
                let mut u = u0;
                u[c] += h;
                let l = run(&from_flat(u), delay).ok_or_else(too_short)?;
                let fu = flat(&to_upper(&l));
                for r in 0..4 {
                    jac[(r, c)] = ((fu[r] - u[r]) - r0[r]) / h;
                }
            }
            let step = jac
                .try_inverse()
                .map(|inv| inv * Vector4::new(r0[0], r0[1], r0[2], r0[3]))
                .map(|s| [-s[0], -s[1], -s[2], -s[3]])
                .unwrap_or([r0[0], r0[1], r0[2], r0[3]]);
            upper = from_flat(std::array::from_fn(|i| u0[i] + step[i]));
        }
        if round > 0 && last.is_some() {
            // A second delay search at the converged geometry is enough.
            break;
        }
    }
    if let Some(lin) = &last {
        if lin.alpha_rms < cfg.min_alpha_rms_radps2 {
            return Err(CalibError::Swing {
                message: format!(
                    "the swing moves too little to see the site geometry (rms θ̈1 {:.2} rad/s², at least {} needed): release the rig from a larger angle",
                    lin.alpha_rms, cfg.min_alpha_rms_radps2
                ),
            });
        }
    }
    let lin = last.ok_or_else(|| CalibError::Swing {
        message: "no swing fit".into(),
    })?;
    let rms = (lin.rss / lin.n as f64).sqrt();
    if rms > cfg.max_rms_residual_mps2 {
        return Err(CalibError::Residuals {
            message: format!(
                "the swing fit's rms residual is {rms:.4} m/s², beyond the limit {:.4} m/s²: the swing may not be free (a pivot that moves, a hand on the rig) or the static calibration is not this board's; record it again (or pass --force)",
                cfg.max_rms_residual_mps2
            ),
        });
    }
    let x = &lin.x;
    let sd = |i: usize| lin.cov[(i, i)].max(0.0).sqrt();
    let kappa = x[4];
    if kappa.abs() >= 0.2 * l1 {
        return Err(CalibError::Swing {
            message: format!("the swing puts the knee {kappa:.4} m off the upper bar's axis: the static calibration does not fit this swing"),
        });
    }
    let delta = -(kappa / l1).asin();
    let k = ((l1 * l1 - kappa * kappa).sqrt(), kappa);
    let u1 = (k.0 / l1, k.1 / l1);
    let y1 = (-u1.1, u1.0);
    let mut sites = [SiteFit {
        distance_m: 0.0,
        offset_m: 0.0,
        distance_sigma_m: 0.0,
        offset_sigma_m: 0.0,
    }; 4];
    for (j, site) in ORDER.iter().enumerate() {
        let (col_r, col_q) = (
            if j < 2 { 2 * j } else { 5 + 2 * (j - 2) },
            if j < 2 { 2 * j + 1 } else { 6 + 2 * (j - 2) },
        );
        sites[*site as usize] = if j < 2 {
            let (rho, q) = (x[col_r], x[col_q]);
            let d = (rho - k.0, q - k.1);
            SiteFit {
                distance_m: -(d.0 * u1.0 + d.1 * u1.1),
                offset_m: d.0 * y1.0 + d.1 * y1.1,
                distance_sigma_m: sd(col_r),
                offset_sigma_m: (sd(col_q).powi(2) + (rho / l1 * sd(4)).powi(2)).sqrt(),
            }
        } else {
            SiteFit {
                distance_m: x[col_r],
                offset_m: x[col_q],
                distance_sigma_m: sd(col_r),
                offset_sigma_m: sd(col_q),
            }
        };
    }
    Ok(SwingFit {
        sites,
        upper_rotation_rad: delta,
        upper_rotation_sigma_rad: sd(4) / l1,
        delay_s: delay,
        rms_residual_mps2: rms,
        samples: lin.n / 8,
        iterations,
    })
}
