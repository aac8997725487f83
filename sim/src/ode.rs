//! A fixed-step classical Runge–Kutta (RK4) step over a fixed-size state.

/// One classical RK4 step of `dy/dt = f(t, y)` from `(t_s, y)` over `h_s`.
///
/// `f` is evaluated four times, at `t`, twice at `t + h/2` and at `t + h`.
/// Inputs that are piecewise constant over the step (the board noise) are
/// captured by the closure and are the same at every stage.
pub(crate) fn rk4_step<const N: usize>(
    t_s: f64,
    y: &[f64; N],
    h_s: f64,
    mut f: impl FnMut(f64, &[f64; N]) -> [f64; N],
) -> [f64; N] {
    let axpy = |y: &[f64; N], k: &[f64; N], a: f64| {
        let mut out = *y;
        for (o, k) in out.iter_mut().zip(k) {
            *o += a * k;
        }
        out
    };
    let k1 = f(t_s, y);
    let k2 = f(t_s + 0.5 * h_s, &axpy(y, &k1, 0.5 * h_s));
    let k3 = f(t_s + 0.5 * h_s, &axpy(y, &k2, 0.5 * h_s));
    let k4 = f(t_s + h_s, &axpy(y, &k3, h_s));
    let mut out = *y;
    for i in 0..N {
        out[i] += h_s / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn harmonic_oscillator_is_fourth_order() {
        // y'' = −y from (1, 0): after t = 1 the exact state is (cos 1, −sin 1).
        // Halving h must cut the error by about 2⁴ = 16.
        let err = |n: usize| {
            let h = 1.0 / n as f64;
            let mut y = [1.0, 0.0];
            for i in 0..n {
                y = rk4_step(i as f64 * h, &y, h, |_, y| [y[1], -y[0]]);
            }
            ((y[0] - 1f64.cos()).powi(2) + (y[1] + 1f64.sin()).powi(2)).sqrt()
        };
        let ratio = err(20) / err(40);
        assert!((ratio - 16.0).abs() < 1.5, "error ratio {ratio}");
    }

    #[test]
    fn time_dependent_input_uses_stage_times() {
        // For y' = f(t) RK4 is Simpson's rule, exact for cubics: y' = 4t³ from 0
        // to 2 gives 16 whatever the step.
        let mut y = [0.0];
        let h = 0.5;
        for i in 0..4 {
            y = rk4_step(i as f64 * h, &y, h, |t, _| [4.0 * t * t * t]);
        }
        assert!((y[0] - 16.0).abs() < 1e-12, "{}", y[0]);
    }
}
