//! The static fit: bias, gain and misalignment of every channel, the hip
//! angle of every pose (unless the drive reported it) and the resolver zero
//! offset, from the rest poses, by Gauss–Newton least squares.
//!
//! # Model
//!
//! At rest a site feels gravity alone, `f = g·Y`: on a bar at absolute angle
//! θ (ICD section 2: `y = (cos θ, sin θ)`, `z = u = (sin θ, −cos θ)`) its
//! tangential axis reads `g sin θ`, its radial axis `−g cos θ`. A channel
//! with bias `b`, gain `k` and its axis turned by `γ` reads
//!
//! ```text
//! tangential  m = b + k g sin(θ + γ)
//! radial      m = b − k g cos(θ + γ)
//! ```
//!
//! — the issue's `b + A sin θ + B cos θ` with `k = √(A²+B²)/g` and `γ` the
//! angle of `(A, B)` against the nominal axis. The upper bar's angle is the
//! hip angle θ1 of the pose; the lower bar's is `θ1 + ψ`, `ψ = raw + z` with
//! the resolver's raw angle and its zero offset `z`.
//!
//! # What the poses cannot separate (the gauge)
//!
//! * Without the hip angle, a misalignment common to the four upper-bar
//!   channels is the same as an offset of every pose's θ1: the fit fixes the
//!   mean upper misalignment at zero. The dynamic refinement from a swing
//!   finds it ([`crate::dynamic`]); with the drive's hip angle it is
//!   determined here.
//! * A misalignment common to the four lower-bar channels is the same as an
//!   offset of the resolver zero, always (the resolver is the lower bar's only
//!   angle reference): the fit fixes the mean lower misalignment at zero and
//!   `z` absorbs it. The knee angle is unaffected: estimate and reference shift
//!   together.
//! * Gravity's magnitude: every gain is relative to standard gravity
//!   9.80665 m/s²; local gravity differs by up to ±0.3 %, common to all gains
//!   (it cancels in the knee angle, an atan2). A tilt `β` of the rig out of
//!   the vertical plane scales every gain by `cos β` (2° → 0.06 %).

use estimator::angle::{circular_mean, wrap_pi};
use estimator::{channel_layout, Axis, Bar, G_MPS2, N_CHANNELS};
use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};

use crate::file::ChannelCal;
use crate::rest::Pose;
use crate::CalibError;

/// Limits of the static fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FitConfig {
    /// Largest condition number of one bar's `[1, sin θ, cos θ]` design over
    /// the poses (columns scaled to unit length) before the poses are called
    /// too alike (default 25).
    pub max_bar_condition: f64,
    /// Largest residual of a channel in a pose, m/s² (default 0.02, 2 mg).
    pub max_residual_mps2: f64,
    /// Gauss–Newton iterations before giving up (default 50).
    pub max_iterations: usize,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            max_bar_condition: 25.0,
            max_residual_mps2: 0.02,
            max_iterations: 50,
        }
    }
}

/// The static fit's result.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StaticFit {
    /// Channels `a1..a8`.
    pub channels: [ChannelCal; N_CHANNELS],
    /// Resolver zero offset, rad.
    pub resolver_zero_rad: f64,
    /// Its σ, rad.
    pub resolver_zero_sigma_rad: f64,
    /// θ1 of each pose, rad (fitted, or the drive's).
    pub theta1_rad: Vec<f64>,
    /// The hip angles came from the drive.
    pub hip_from_feedback: bool,
    /// Residual (measured − model) per pose and channel, m/s².
    pub residuals_mps2: Vec<[f64; N_CHANNELS]>,
    /// Rms of all residuals, m/s².
    pub rms_residual_mps2: f64,
    /// Degrees of freedom (observations − parameters).
    pub dof: usize,
    /// Condition number of the scaled Jacobian at the solution.
    pub condition: f64,
    /// Iterations used.
    pub iterations: usize,
}

impl StaticFit {
    /// Rms residual of each pose, m/s².
    pub fn pose_rms_mps2(&self) -> Vec<f64> {
        self.residuals_mps2
            .iter()
            .map(|r| (r.iter().map(|x| x * x).sum::<f64>() / N_CHANNELS as f64).sqrt())
            .collect()
    }

    /// Largest residual and where: `(value, pose number, channel number)`.
    pub fn max_residual(&self) -> (f64, usize, usize) {
        let mut best = (0.0, 0, 0);
        for (p, r) in self.residuals_mps2.iter().enumerate() {
            for (c, x) in r.iter().enumerate() {
                if x.abs() > best.0 {
                    best = (x.abs(), p + 1, c + 1);
                }
            }
        }
        best
    }
}

/// Phase of a channel's reading: tangential `sin(θ+γ)`, radial `−cos(θ+γ) = sin(θ+γ−π/2)`.
fn axis_phase(ch: usize) -> f64 {
    match channel_layout(ch).map(|(_, a)| a) {
        Some(Axis::Radial) => -std::f64::consts::FRAC_PI_2,
        _ => 0.0,
    }
}

fn bar_of(ch: usize) -> Bar {
    channel_layout(ch).map_or(Bar::Upper, |(s, _)| s.bar())
}

/// Channels of a bar, in index order.
fn bar_channels(bar: Bar) -> Vec<usize> {
    (0..N_CHANNELS).filter(|&c| bar_of(c) == bar).collect()
}

/// Nominal bar angle of a pose from its mean readings: `atan2(Σt, −Σr)`.
fn nominal_angle(pose: &Pose, bar: Bar) -> f64 {
    let (mut t, mut r) = (0.0, 0.0);
    for c in bar_channels(bar) {
        match channel_layout(c).map(|(_, a)| a) {
            Some(Axis::Tangential) => t += pose.accel_mps2[c],
            _ => r += pose.accel_mps2[c],
        }
    }
    t.atan2(-r)
}

fn fmt_deg(a: f64) -> String {
    format!("{:.0}°", wrap_pi(a).to_degrees())
}

/// Checks that the angles `angles` (one per pose) of `bar` can determine a
/// bias, a gain and a misalignment; the error names the poses and what to add.
fn check_bar(
    bar: Bar,
    angles: &[f64],
    numbers: &[usize],
    cfg: &FitConfig,
) -> Result<(), CalibError> {
    let name = match bar {
        Bar::Upper => "upper",
        Bar::Lower => "lower",
    };
    let mut x = DMatrix::zeros(angles.len(), 3);
    for (i, a) in angles.iter().enumerate() {
        x[(i, 0)] = 1.0;
        x[(i, 1)] = a.sin();
        x[(i, 2)] = a.cos();
    }
    for j in 0..3 {
        let n = x.column(j).norm();
        if n > 0.0 {
            x.column_mut(j).scale_mut(1.0 / n);
        }
    }
    let sv = x.clone().svd(false, false).singular_values;
    let (hi, lo) = (sv.max(), sv.min());
    let condition = if angles.len() < 3 || lo <= hi * 1e-12 {
        f64::INFINITY
    } else {
        hi / lo
    };
    if condition <= cfg.max_bar_condition {
        return Ok(());
    }
    // Suggest the middles of the two widest gaps between the angles held.
    let mut sorted: Vec<f64> = angles
        .iter()
        .map(|a| a.rem_euclid(std::f64::consts::TAU))
        .collect();
    sorted.sort_by(f64::total_cmp);
    let mut gaps: Vec<(f64, f64)> = (0..sorted.len())
        .map(|i| {
            let a = sorted[i];
            let b = if i + 1 < sorted.len() {
                sorted[i + 1]
            } else {
                sorted[0] + std::f64::consts::TAU
            };
            (b - a, a + (b - a) / 2.0)
        })
        .collect();
    gaps.sort_by(|a, b| b.0.total_cmp(&a.0));
    let suggest: Vec<String> = if gaps.len() == 1 {
        let a = sorted[0];
        vec![fmt_deg(a + 2.0), fmt_deg(a - 2.0)]
    } else {
        gaps.iter()
            .take(2)
            .map(|g| {
                // In a wide gap, a third of the way in from each side.
                if g.0 > std::f64::consts::PI {
                    fmt_deg(g.1 - g.0 / 6.0)
                } else {
                    fmt_deg(g.1)
                }
            })
            .collect()
    };
    let held: Vec<String> = angles
        .iter()
        .zip(numbers)
        .map(|(a, n)| format!("pose {n} {}", fmt_deg(*a)))
        .collect();
    let how = match bar {
        Bar::Upper => "turn the upper bar with the hip drive",
        Bar::Lower => {
            "the lower bar's angle is θ1 + ψ: change the knee angle with the fixture, or θ1"
        }
    };
    Err(CalibError::Unidentifiable {
        message: format!(
            "the poses cannot determine the {name} bar's bias, gain and misalignment: it is held at {} ({}; condition number {}, limit {}); add poses with the {name} bar at about {} ({how})",
            if angles.len() < 3 { "fewer than three angles".to_string() } else { "angles too alike".to_string() },
            held.join(", "),
            if condition.is_finite() { format!("{condition:.0}") } else { "infinite".into() },
            cfg.max_bar_condition,
            suggest.join(" and "),
        ),
    })
}

/// Refuses a stuck or saturated channel.
fn check_channels(poses: &[Pose]) -> Result<(), CalibError> {
    for p in poses {
        if p.overrange != 0 {
            let ch = p.overrange.trailing_zeros() + 1;
            return Err(CalibError::Channel {
                message: format!(
                    "channel a{ch} is saturated (overrange) in pose {} ({:.2}–{:.2} s): a channel at its rails cannot be calibrated; check its wiring and the board's range",
                    p.number, p.start_s, p.end_s
                ),
            });
        }
    }
    for ch in 0..N_CHANNELS {
        let all_flat = poses.iter().all(|p| p.accel_std_mps2[ch] == 0.0);
        let (lo, hi) = poses
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), p| {
                (lo.min(p.accel_mps2[ch]), hi.max(p.accel_mps2[ch]))
            });
        // Poses that pass the bar checks turn every axis through well over
        // 0.2 g; a live channel also shows its noise.
        if all_flat || hi - lo < 0.05 * G_MPS2 {
            return Err(CalibError::Channel {
                message: format!(
                    "channel a{} is stuck: it reads {} in every pose (range {:.4} m/s² over {} poses{}); check the sensor and its connection",
                    ch + 1,
                    if all_flat { "exactly the same value" } else { "nearly the same" },
                    hi - lo,
                    poses.len(),
                    if all_flat { ", no noise at all" } else { "" }
                ),
            });
        }
    }
    Ok(())
}

/// Parameter layout of the joint problem.
struct Layout {
    /// Free misalignment columns per channel: `(column, coefficient)` pairs.
    gamma: [Vec<(usize, f64)>; N_CHANNELS],
    n_gamma: usize,
    z: usize,
    theta0: Option<usize>,
    n: usize,
}

impl Layout {
    fn new(n_poses: usize, hip_known: bool) -> Self {
        let mut gamma: [Vec<(usize, f64)>; N_CHANNELS] = Default::default();
        let mut col = 16;
        for bar in [Bar::Upper, Bar::Lower] {
            let chans = bar_channels(bar);
            let gauge = bar == Bar::Lower || !hip_known;
            let free = if gauge { chans.len() - 1 } else { chans.len() };
            for (i, &c) in chans.iter().enumerate() {
                if i < free {
                    gamma[c].push((col + i, 1.0));
                } else {
                    // γ_last = −Σ γ_others (the gauge: mean misalignment zero).
                    for j in 0..free {
                        gamma[c].push((col + j, -1.0));
                    }
                }
            }
            col += free;
        }
        let n_gamma = col - 16;
        let z = col;
        let theta0 = (!hip_known).then_some(z + 1);
        let n = z + 1 + if hip_known { 0 } else { n_poses };
        Self {
            gamma,
            n_gamma,
            z,
            theta0,
            n,
        }
    }

    fn gamma_of(&self, x: &DVector<f64>, ch: usize) -> f64 {
        self.gamma[ch].iter().map(|&(c, k)| k * x[c]).sum()
    }
}

/// Fits the poses. Needs at least four poses, and per bar angles that
/// [`FitConfig::max_bar_condition`] accepts.
pub fn fit_static(poses: &[Pose], cfg: &FitConfig) -> Result<StaticFit, CalibError> {
    let numbers: Vec<usize> = poses.iter().map(|p| p.number).collect();
    if poses.len() < 4 {
        return Err(CalibError::Unidentifiable {
            message: format!(
                "{} rest pose{} found; the static fit needs at least 4 (better 6 or more), with both bars at three or more clearly different angles: hold the rig still for 2 s in each pose",
                poses.len(),
                if poses.len() == 1 { "" } else { "s" }
            ),
        });
    }
    let hip_known = poses.iter().all(|p| p.hip_rad.is_some());
    // Starting point: nominal angles.
    let theta1: Vec<f64> = poses
        .iter()
        .map(|p| p.hip_rad.unwrap_or_else(|| nominal_angle(p, Bar::Upper)))
        .collect();
    let theta2: Vec<f64> = poses.iter().map(|p| nominal_angle(p, Bar::Lower)).collect();
    check_bar(Bar::Upper, &theta1, &numbers, cfg)?;
    check_bar(Bar::Lower, &theta2, &numbers, cfg)?;
    check_channels(poses)?;
    let z0 = circular_mean(
        poses
            .iter()
            .zip(theta1.iter().zip(&theta2))
            .map(|(p, (t1, t2))| wrap_pi(t2 - t1 - p.resolver_rad)),
    )
    .unwrap_or(0.0);

    let lay = Layout::new(poses.len(), hip_known);
    let n_obs = poses.len() * N_CHANNELS;
    if n_obs <= lay.n {
        return Err(CalibError::Unidentifiable {
            message: format!(
                "{} poses give {n_obs} readings for {} unknowns: add poses",
                poses.len(),
                lay.n
            ),
        });
    }
    let mut x = DVector::zeros(lay.n);
    for ch in 0..N_CHANNELS {
        x[8 + ch] = 1.0;
    }
    x[lay.z] = z0;
    if let Some(t0) = lay.theta0 {
        for (p, t) in theta1.iter().enumerate() {
            x[t0 + p] = *t;
        }
    }
    let theta_of = |x: &DVector<f64>, p: usize| match lay.theta0 {
        Some(t0) => x[t0 + p],
        None => theta1[p],
    };
    let eval = |x: &DVector<f64>, jac: bool| -> (DVector<f64>, DMatrix<f64>) {
        let mut r = DVector::zeros(n_obs);
        let mut j = DMatrix::zeros(if jac { n_obs } else { 0 }, lay.n);
        for (p, pose) in poses.iter().enumerate() {
            for ch in 0..N_CHANNELS {
                let row = p * N_CHANNELS + ch;
                let lower = bar_of(ch) == Bar::Lower;
                let mut arg = theta_of(x, p) + lay.gamma_of(x, ch) + axis_phase(ch);
                if lower {
                    arg += pose.resolver_rad + x[lay.z];
                }
                let (s, c) = arg.sin_cos();
                let (b, k) = (x[ch], x[8 + ch]);
                r[row] = pose.accel_mps2[ch] - (b + k * G_MPS2 * s);
                if jac {
                    let d = k * G_MPS2 * c;
                    j[(row, ch)] = 1.0;
                    j[(row, 8 + ch)] = G_MPS2 * s;
                    for &(col, coef) in &lay.gamma[ch] {
                        j[(row, col)] += coef * d;
                    }
                    if lower {
                        j[(row, lay.z)] = d;
                    }
                    if let Some(t0) = lay.theta0 {
                        j[(row, t0 + p)] = d;
                    }
                }
            }
        }
        (r, j)
    };

    let mut iterations = 0;
    let mut converged = false;
    let mut lambda = 1e-6;
    let (mut r, mut j) = eval(&x, true);
    let mut cost = r.norm_squared();
    while iterations < cfg.max_iterations {
        iterations += 1;
        // Levenberg–Marquardt step on the normal equations, scaled.
        let jtj = j.transpose() * &j;
        let g = j.transpose() * &r;
        let mut a = jtj.clone();
        for i in 0..lay.n {
            a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
        }
        let Some(step) = a.lu().solve(&g) else {
            break;
        };
        let x_new = &x + &step;
        let (r_new, _) = eval(&x_new, false);
        let cost_new = r_new.norm_squared();
        if cost_new <= cost {
            let small = step.amax() < 1e-12 || (cost - cost_new) <= 1e-14 * cost.max(1e-300);
            x = x_new;
            (r, j) = eval(&x, true);
            cost = cost_new;
            lambda = (lambda / 10.0).max(1e-12);
            if small {
                converged = true;
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e8 {
                // No step lowers the cost: at a minimum to rounding.
                converged = true;
                break;
            }
        }
    }
    if !converged {
        return Err(CalibError::NotConverged {
            message: format!(
                "the static fit did not converge in {iterations} iterations (rms residual {:.4} m/s²): the poses may not be rest poses of this rig; check the rig file and record the poses again",
                (cost / n_obs as f64).sqrt()
            ),
        });
    }

    // Covariance from the scaled Jacobian.
    let mut scale = DVector::zeros(lay.n);
    let mut js = j.clone();
    for c in 0..lay.n {
        let n = j.column(c).norm();
        scale[c] = if n > 0.0 { 1.0 / n } else { 1.0 };
        js.column_mut(c).scale_mut(scale[c]);
    }
    let svd = js.svd(false, true);
    let sv = &svd.singular_values;
    let condition = sv.max() / sv.min().max(f64::MIN_POSITIVE);
    if !condition.is_finite() || condition > 1e8 {
        return Err(CalibError::Unidentifiable {
            message: format!(
                "the poses leave a combination of parameters undetermined (condition number {condition:.2e}); add poses with both bars at new angles"
            ),
        });
    }
    let dof = n_obs - lay.n;
    let s2 = cost / dof as f64;
    let vt = svd.v_t.as_ref().ok_or_else(|| CalibError::NotConverged {
        message: "singular value decomposition failed".into(),
    })?;
    // Cov(xs) = s² V Σ⁻² Vᵀ; x = scale ∘ xs.
    let mut cov = DMatrix::<f64>::zeros(lay.n, lay.n);
    for k in 0..sv.len() {
        let w = s2 / (sv[k] * sv[k]);
        let v = vt.row(k);
        for a in 0..lay.n {
            for b in 0..lay.n {
                cov[(a, b)] += w * v[a] * v[b] * scale[a] * scale[b];
            }
        }
    }
    let mut channels = [ChannelCal::nominal(); N_CHANNELS];
    for (ch, c) in channels.iter_mut().enumerate() {
        let gv: f64 = lay.gamma[ch]
            .iter()
            .flat_map(|&(a, ka)| lay.gamma[ch].iter().map(move |&(b, kb)| (a, ka, b, kb)))
            .map(|(a, ka, b, kb)| ka * kb * cov[(a, b)])
            .sum();
        *c = ChannelCal {
            bias_mps2: x[ch],
            gain: x[8 + ch],
            misalignment_rad: lay.gamma_of(&x, ch),
            bias_sigma_mps2: cov[(ch, ch)].max(0.0).sqrt(),
            gain_sigma: cov[(8 + ch, 8 + ch)].max(0.0).sqrt(),
            misalignment_sigma_rad: gv.max(0.0).sqrt(),
        };
    }
    let _ = lay.n_gamma;
    let residuals_mps2 = (0..poses.len())
        .map(|p| {
            let mut a = [0.0; N_CHANNELS];
            for (ch, v) in a.iter_mut().enumerate() {
                *v = r[p * N_CHANNELS + ch];
            }
            a
        })
        .collect();
    Ok(StaticFit {
        channels,
        resolver_zero_rad: wrap_pi(x[lay.z]),
        resolver_zero_sigma_rad: cov[(lay.z, lay.z)].max(0.0).sqrt(),
        theta1_rad: (0..poses.len()).map(|p| wrap_pi(theta_of(&x, p))).collect(),
        hip_from_feedback: hip_known,
        residuals_mps2,
        rms_residual_mps2: (cost / n_obs as f64).sqrt(),
        dof,
        condition,
        iterations,
    })
}

/// Refuses a fit whose largest residual exceeds the limit, naming the pose.
pub fn check_residuals(fit: &StaticFit, poses: &[Pose], cfg: &FitConfig) -> Result<(), CalibError> {
    let (worst, pose, ch) = fit.max_residual();
    if worst > cfg.max_residual_mps2 {
        let p = poses.iter().find(|p| p.number == pose);
        return Err(CalibError::Residuals {
            message: format!(
                "the static fit's largest residual is {worst:.4} m/s² ({:.2} mg) on channel a{ch} in pose {pose}{}, beyond the limit {:.4} m/s²: that pose was probably disturbed, or the rig is not the one in the rig file; record it again (or pass --force to keep this calibration)",
                worst / G_MPS2 * 1e3,
                p.map(|p| format!(" ({:.2}–{:.2} s)", p.start_s, p.end_s)).unwrap_or_default(),
                cfg.max_residual_mps2
            ),
        });
    }
    Ok(())
}
