//! Running statistics in constant memory: moments, a straight-line fit,
//! runs of one value.

use serde::{Deserialize, Serialize};

/// Mean, standard deviation, minimum and maximum (Welford).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Moments {
    /// Values seen.
    pub n: u64,
    mean: f64,
    m2: f64,
    /// Smallest value (`+∞` when empty).
    pub min: f64,
    /// Largest value (`−∞` when empty).
    pub max: f64,
}

impl Moments {
    /// No values yet.
    pub fn new() -> Self {
        Self {
            min: f64::INFINITY,
            max: f64::NEG_INFINITY,
            ..Self::default()
        }
    }

    /// One value.
    pub fn push(&mut self, x: f64) {
        self.n += 1;
        let d = x - self.mean;
        self.mean += d / self.n as f64;
        self.m2 += d * (x - self.mean);
        self.min = self.min.min(x);
        self.max = self.max.max(x);
    }

    /// The mean (`NaN` when empty).
    pub fn mean(&self) -> f64 {
        if self.n == 0 {
            f64::NAN
        } else {
            self.mean
        }
    }

    /// The sample standard deviation (`n − 1`; `NaN` below two values).
    pub fn std(&self) -> f64 {
        if self.n < 2 {
            f64::NAN
        } else {
            (self.m2 / (self.n - 1) as f64).sqrt()
        }
    }
}

/// Least-squares line `y = a + b·x` from running centred sums (Welford's
/// co-moment), exact enough for `x` in ns over hours.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LineFit {
    /// Points seen.
    pub n: u64,
    mean_x: f64,
    mean_y: f64,
    sxx: f64,
    sxy: f64,
}

impl LineFit {
    /// One point.
    pub fn push(&mut self, x: f64, y: f64) {
        self.n += 1;
        let n = self.n as f64;
        let dx = x - self.mean_x;
        self.mean_x += dx / n;
        let dy = y - self.mean_y;
        self.mean_y += dy / n;
        self.sxx += dx * (x - self.mean_x);
        self.sxy += dx * (y - self.mean_y);
    }

    /// The slope `b` (`None` below two distinct `x`).
    pub fn slope(&self) -> Option<f64> {
        (self.n >= 2 && self.sxx > 0.0).then(|| self.sxy / self.sxx)
    }
}

/// The longest run of one value in a sequence of integers.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Runs {
    last: Option<i64>,
    current: u64,
    /// Longest run, values.
    pub longest: u64,
    /// The value of the longest run.
    pub longest_value: Option<i64>,
    /// Values equal to the one before.
    pub repeats: u64,
}

impl Runs {
    /// One value.
    pub fn push(&mut self, v: i64) {
        if self.last == Some(v) {
            self.current += 1;
            self.repeats += 1;
        } else {
            self.current = 1;
            self.last = Some(v);
        }
        if self.current > self.longest {
            self.longest = self.current;
            self.longest_value = Some(v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moments_line_and_runs() {
        let mut m = Moments::new();
        for x in [1.0, 2.0, 3.0, 4.0] {
            m.push(x);
        }
        assert_eq!((m.mean(), m.min, m.max), (2.5, 1.0, 4.0));
        assert!((m.std() - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let mut l = LineFit::default();
        for i in 0..100 {
            let x = 1.7e18 + i as f64 * 2e6;
            l.push(x - 1.7e18, 3.0 + 1.00005 * (x - 1.7e18));
        }
        assert!((l.slope().unwrap_or(0.0) - 1.00005).abs() < 1e-12);
        let mut r = Runs::default();
        for v in [1, 1, 2, 2, 2, 1] {
            r.push(v);
        }
        assert_eq!((r.longest, r.longest_value, r.repeats), (3, Some(2), 3));
    }
}
