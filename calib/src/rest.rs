//! Rest intervals found in a recording and averaged into poses.
//!
//! A window of [`RestConfig::window_s`] is still when every channel's
//! standard deviation is at most [`RestConfig::max_accel_std_mps2`] and the
//! resolver moves less than [`RestConfig::max_resolver_range_rad`] in it.
//! Consecutive still windows make a candidate interval; its first and last
//! [`RestConfig::trim_s`] are dropped (the anti-alias filter and the rig
//! settle), and what is left must last [`RestConfig::min_duration_s`]. A
//! candidate whose channel means drift by more than
//! [`RestConfig::max_drift_mps2`] between its first and last window moved
//! slowly (a creeping fixture, a hand on the rig): it is rejected with that
//! reason rather than averaged.

use estimator::angle::{circular_mean, wrap_pi};
use estimator::N_CHANNELS;
use serde::{Deserialize, Serialize};

use crate::Sample;

/// Thresholds of the rest detection.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RestConfig {
    /// Length of the stillness windows, s (default 0.1).
    pub window_s: f64,
    /// Largest per-channel standard deviation in a still window, m/s²
    /// (default 0.01, about 1 mg: six times a good board's 1.6 mm/s² noise).
    pub max_accel_std_mps2: f64,
    /// Largest resolver range in a still window, rad (default 0.002).
    pub max_resolver_range_rad: f64,
    /// Dropped at each end of an interval, s (default 0.15).
    pub trim_s: f64,
    /// Shortest pose after trimming, s (default 1.0).
    pub min_duration_s: f64,
    /// Largest drift of a channel's window mean across a pose, m/s²
    /// (default 0.005, 0.5 mg).
    pub max_drift_mps2: f64,
}

impl Default for RestConfig {
    fn default() -> Self {
        Self {
            window_s: 0.1,
            max_accel_std_mps2: 0.01,
            max_resolver_range_rad: 0.002,
            trim_s: 0.15,
            min_duration_s: 1.0,
            max_drift_mps2: 0.005,
        }
    }
}

/// One rest pose: the averages of a still interval.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Pose number, from 1, in time order.
    pub number: usize,
    /// First sample used, s.
    pub start_s: f64,
    /// Last sample used, s.
    pub end_s: f64,
    /// Samples averaged.
    pub samples: usize,
    /// Mean of each channel's nominal specific force, m/s².
    pub accel_mps2: [f64; N_CHANNELS],
    /// Standard deviation of each channel over the pose, m/s².
    pub accel_std_mps2: [f64; N_CHANNELS],
    /// Circular mean of the raw resolver angle (no zero offset), rad.
    pub resolver_rad: f64,
    /// The hip angle θ1 from the drive's feedback, when it was recorded, rad.
    pub hip_rad: Option<f64>,
    /// Bit `n`: channel `n + 1` was overrange in some sample of the pose.
    pub overrange: u8,
}

/// A still interval that was not made a pose, and why.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Rejected {
    /// Start, s.
    pub start_s: f64,
    /// End, s.
    pub end_s: f64,
    /// Why.
    pub reason: String,
}

/// The poses of a recording and the intervals turned down.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Poses {
    /// Poses, in time order.
    pub poses: Vec<Pose>,
    /// Candidate intervals rejected.
    pub rejected: Vec<Rejected>,
}

/// Mean and standard deviation of channel `ch` over `samples`.
fn mean_std(samples: &[Sample], ch: usize) -> (f64, f64) {
    let n = samples.len().max(1) as f64;
    let mean = samples.iter().map(|s| s.accel_mps2[ch]).sum::<f64>() / n;
    let var = samples
        .iter()
        .map(|s| (s.accel_mps2[ch] - mean).powi(2))
        .sum::<f64>()
        / n;
    (mean, var.sqrt())
}

fn still(window: &[Sample], cfg: &RestConfig) -> bool {
    if window.len() < 3 {
        return false;
    }
    let Some(r0) = window[0].resolver_rad else {
        return false;
    };
    let mut lo = 0.0f64;
    let mut hi = 0.0f64;
    for s in window {
        let Some(r) = s.resolver_rad else {
            return false;
        };
        let d = wrap_pi(r - r0);
        lo = lo.min(d);
        hi = hi.max(d);
    }
    hi - lo <= cfg.max_resolver_range_rad
        && (0..N_CHANNELS).all(|ch| mean_std(window, ch).1 <= cfg.max_accel_std_mps2)
}

/// Finds the rest poses of a run (samples in time order).
pub fn find_poses(samples: &[Sample], cfg: &RestConfig) -> Poses {
    let mut out = Poses::default();
    // Window boundaries by time.
    let mut windows: Vec<(usize, usize, bool)> = Vec::new();
    let mut i = 0;
    while i < samples.len() {
        let t0 = samples[i].t_s;
        let mut j = i;
        while j < samples.len() && samples[j].t_s < t0 + cfg.window_s {
            j += 1;
        }
        windows.push((i, j, still(&samples[i..j], cfg)));
        i = j.max(i + 1);
    }
    let mut w = 0;
    while w < windows.len() {
        if !windows[w].2 {
            w += 1;
            continue;
        }
        let first = w;
        while w < windows.len() && windows[w].2 {
            w += 1;
        }
        let (a, b) = (windows[first].0, windows[w - 1].1);
        let (t_a, t_b) = (samples[a].t_s, samples[b - 1].t_s);
        let used: Vec<Sample> = samples[a..b]
            .iter()
            .filter(|s| s.t_s >= t_a + cfg.trim_s && s.t_s <= t_b - cfg.trim_s)
            .copied()
            .collect();
        let (Some(s0), Some(s1)) = (used.first(), used.last()) else {
            continue;
        };
        if s1.t_s - s0.t_s < cfg.min_duration_s {
            // Short still moments (the turning points of a swing) are not
            // poses; report only those that were nearly long enough.
            if t_b - t_a >= 0.5 * cfg.min_duration_s {
                out.rejected.push(Rejected {
                    start_s: t_a,
                    end_s: t_b,
                    reason: format!(
                        "still for {:.2} s, shorter than the {:.2} s a pose needs after trimming {:.2} s at each end",
                        t_b - t_a,
                        cfg.min_duration_s,
                        cfg.trim_s
                    ),
                });
            }
            continue;
        }
        // Drift between the first and the last window of what is used.
        let n_w = used
            .iter()
            .take_while(|s| s.t_s < s0.t_s + cfg.window_s)
            .count()
            .max(1);
        let head = &used[..n_w];
        let tail = &used[used.len() - n_w..];
        let drift = (0..N_CHANNELS)
            .map(|ch| (ch, (mean_std(tail, ch).0 - mean_std(head, ch).0).abs()))
            .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
        if drift.1 > cfg.max_drift_mps2 {
            out.rejected.push(Rejected {
                start_s: s0.t_s,
                end_s: s1.t_s,
                reason: format!(
                    "disturbed by motion: channel a{} drifts {:.4} m/s² ({:.2} mg) across the interval, more than {:.4} m/s²; hold the pose still and record it again",
                    drift.0 + 1,
                    drift.1,
                    drift.1 / estimator::G_MPS2 * 1e3,
                    cfg.max_drift_mps2
                ),
            });
            continue;
        }
        let mut accel_mps2 = [0.0; N_CHANNELS];
        let mut accel_std_mps2 = [0.0; N_CHANNELS];
        for ch in 0..N_CHANNELS {
            (accel_mps2[ch], accel_std_mps2[ch]) = mean_std(&used, ch);
        }
        let resolver_rad = circular_mean(used.iter().filter_map(|s| s.resolver_rad)).unwrap_or(0.0);
        let hips: Vec<f64> = used.iter().filter_map(|s| s.hip_rad).collect();
        let hip_rad = (hips.len() == used.len())
            .then(|| circular_mean(hips))
            .flatten();
        out.poses.push(Pose {
            number: out.poses.len() + 1,
            start_s: s0.t_s,
            end_s: s1.t_s,
            samples: used.len(),
            accel_mps2,
            accel_std_mps2,
            resolver_rad,
            hip_rad,
            overrange: used.iter().fold(0, |m, s| m | s.overrange),
        });
    }
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn sample(t_s: f64, a: f64, r: f64) -> Sample {
        Sample {
            t_s,
            accel_mps2: [a; N_CHANNELS],
            overrange: 0,
            resolver_rad: Some(r),
            hip_rad: None,
        }
    }

    #[test]
    fn finds_two_rests_around_a_move_and_rejects_a_creep() {
        let fs = 500.0;
        let mut s = Vec::new();
        for k in 0..(10.0 * fs) as usize {
            let t = k as f64 / fs;
            // Tiny alternating noise so stillness is not exact.
            let n = if k % 2 == 0 { 1e-3 } else { -1e-3 };
            let (a, r) = match t {
                t if t < 2.0 => (1.0, 0.1),
                t if t < 3.0 => (1.0 + 3.0 * (t - 2.0), 0.1 + (t - 2.0)),
                t if t < 5.5 => (4.0, 1.1),
                t if t < 6.5 => (4.0 + 2.0 * (t - 5.5), 1.1 + (t - 5.5)),
                // A creep: 4 mm/s² per second, too slow for the window test.
                _ => (6.0 + 4e-3 * (t - 6.5), 2.1),
            };
            s.push(sample(t, a + n, r));
        }
        let p = find_poses(&s, &RestConfig::default());
        assert_eq!(p.poses.len(), 2, "{p:?}");
        assert!((p.poses[0].accel_mps2[0] - 1.0).abs() < 1e-3);
        assert!((p.poses[1].resolver_rad - 1.1).abs() < 1e-9);
        assert!(p.poses[0].start_s >= 0.15 - 1e-9 && p.poses[0].end_s <= 2.0);
        assert_eq!(p.rejected.len(), 1, "{p:?}");
        assert!(p.rejected[0].reason.contains("disturbed by motion"));
    }
}
