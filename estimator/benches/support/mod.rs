//! What the estimator bench and `examples/estimator_throughput.rs` share:
//! the swing they estimate and the plain loop they compare with.

use std::f64::consts::PI;

use estimator::knee::extrapolate_to_knee;
use estimator::{forward, AccelSample, Geometry, PendulumState, Site};

/// Samples per pass.
pub const N: usize = 10_000;
/// Their rate, Hz.
pub const FS_HZ: f64 = 500.0;

/// 20 s of a swinging rig at 500 Hz, ψ crossing ±π.
pub fn samples() -> Vec<AccelSample> {
    let g = Geometry::nominal();
    (0..N)
        .map(|i| {
            let t = i as f64 / FS_HZ;
            let (w1, w2) = (2.0 * PI * 0.5, 2.0 * PI * 0.2);
            let s = PendulumState {
                theta1_rad: 1.2 * (w1 * t).sin(),
                theta2_rad: 1.2 * (w1 * t).sin() + 0.5 + 3.0 * (w2 * t).sin(),
                omega1_radps: 1.2 * w1 * (w1 * t).cos(),
                omega2_radps: 1.2 * w1 * (w1 * t).cos() + 3.0 * w2 * (w2 * t).cos(),
                alpha1_radps2: -1.2 * w1 * w1 * (w1 * t).sin(),
                alpha2_radps2: -1.2 * w1 * w1 * (w1 * t).sin() - 3.0 * w2 * w2 * (w2 * t).sin(),
            };
            AccelSample::new(forward::ideal_channels(&g, &s))
        })
        .collect()
}

/// The peer of the 2× target: eq. 5 and eq. 8 in a plain loop with the
/// platform's atan2 and no validity decision; the sum of ψ.
pub fn plain_loop(g: &Geometry, data: &[AccelSample]) -> f64 {
    let r: Vec<f64> = Site::ALL.iter().map(|&s| g.site_r_m(s)).collect();
    let mut acc = 0.0;
    for x in data {
        let a = &x.accel_mps2;
        let lt = extrapolate_to_knee(a[0], r[0], a[1], r[1]);
        let lr = extrapolate_to_knee(a[2], r[0], a[3], r[1]);
        let ut = extrapolate_to_knee(a[4], r[2], a[5], r[3]);
        let ur = extrapolate_to_knee(a[6], r[2], a[7], r[3]);
        acc += (lr * ut - lt * ur).atan2(ur * lr + ut * lt);
    }
    acc
}
