//! The sample clock: board-time increments, missing samples, host receive
//! times, and the board clock's rate against the host's.
//!
//! * Board-time jitter: the standard deviation of the increments of board
//!   time between consecutive samples (sequence step 1), µs; their largest
//!   departure from the nominal period `1/fs`.
//! * Missing samples: the sum of the sequence gaps (`seq − last − 1`);
//!   sequence numbers that go back or repeat are counted apart.
//! * Host receive jitter: the standard deviation of the increments of host
//!   time between consecutive samples, µs (a host that reads in bursts
//!   shows its burst period here, not the board's).
//! * Drift: the least-squares slope `b` of board time against host time
//!   over the record, `drift_ppm = (b − 1)·10⁶`: positive when the board's
//!   clock runs fast. A white timing noise of `σ` on `n` points over a span
//!   `T` leaves an uncertainty of about `√12·σ/(T·√n)` on the slope.

use serde::{Deserialize, Serialize};

use crate::stats::{LineFit, Moments};

/// `a − b` exactly in integers, then as a float (ns since the epoch do not
/// fit a float's mantissa).
fn diff(a: u64, b: u64) -> f64 {
    (i128::from(a) - i128::from(b)) as f64
}

/// Streaming timing statistics.
#[derive(Debug, Clone)]
pub struct Timing {
    nominal_period_us: f64,
    last: Option<(u64, u64, Option<u64>)>,
    first: Option<(u64, Option<u64>)>,
    samples: u64,
    missing: u64,
    out_of_order: u64,
    board: Moments,
    board_dev_max: f64,
    host: Moments,
    fit: LineFit,
}

/// What [`Timing`] found.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TimingFigures {
    /// Samples seen.
    pub samples: u64,
    /// Samples missing (sequence gaps).
    pub missing_samples: u64,
    /// Sequence numbers that went back or repeated.
    pub out_of_order: u64,
    /// Nominal period `1/fs`, µs.
    pub nominal_period_us: f64,
    /// Mean board-time increment, µs.
    pub board_period_mean_us: f64,
    /// Standard deviation of the board-time increments, µs.
    pub board_jitter_us: f64,
    /// Largest |increment − nominal period|, µs.
    pub board_max_deviation_us: f64,
    /// Samples with a host receive time.
    pub host_samples: u64,
    /// Mean host-time increment, µs (`None` without host time).
    pub host_period_mean_us: Option<f64>,
    /// Standard deviation of the host-time increments, µs.
    pub host_jitter_us: Option<f64>,
    /// Board clock against host clock, ppm (`None` without host time).
    pub drift_ppm: Option<f64>,
    /// Board time from the first to the last sample, s.
    pub span_s: f64,
}

impl Timing {
    /// Statistics for a board sampling at `fs_hz`.
    pub fn new(fs_hz: f64) -> Self {
        Self {
            nominal_period_us: 1e6 / fs_hz,
            last: None,
            first: None,
            samples: 0,
            missing: 0,
            out_of_order: 0,
            board: Moments::new(),
            board_dev_max: 0.0,
            host: Moments::new(),
            fit: LineFit::default(),
        }
    }

    /// One sample: its sequence number, board time (µs) and host receive
    /// time (ns), if any.
    pub fn push(&mut self, seq: u64, board_time_us: u64, host_time_ns: Option<u64>) {
        self.samples += 1;
        let (b0, h0) = *self.first.get_or_insert((board_time_us, host_time_ns));
        if let Some((s, b, h)) = self.last {
            if seq <= s {
                self.out_of_order += 1;
            } else {
                self.missing += seq - s - 1;
                if seq == s + 1 {
                    let db = diff(board_time_us, b);
                    self.board.push(db);
                    self.board_dev_max =
                        self.board_dev_max.max((db - self.nominal_period_us).abs());
                    if let (Some(h), Some(hn)) = (h, host_time_ns) {
                        self.host.push(diff(hn, h) * 1e-3);
                    }
                }
            }
        }
        if let (Some(h0), Some(h)) = (h0, host_time_ns) {
            // Seconds since the first sample: small numbers, exact slopes.
            let x = diff(h, h0) * 1e-9;
            let y = diff(board_time_us, b0) * 1e-6;
            self.fit.push(x, y);
        }
        self.last = Some((seq, board_time_us, host_time_ns));
    }

    /// The figures so far.
    pub fn figures(&self) -> TimingFigures {
        let span_s = match (self.first, self.last) {
            (Some((b0, _)), Some((_, b, _))) => diff(b, b0) * 1e-6,
            _ => 0.0,
        };
        let host = (self.host.n > 0).then_some(self.host);
        TimingFigures {
            samples: self.samples,
            missing_samples: self.missing,
            out_of_order: self.out_of_order,
            nominal_period_us: self.nominal_period_us,
            board_period_mean_us: self.board.mean(),
            board_jitter_us: if self.board.n >= 2 {
                self.board.std()
            } else {
                0.0
            },
            board_max_deviation_us: self.board_dev_max,
            host_samples: self.fit.n,
            host_period_mean_us: host.map(|h| h.mean()),
            host_jitter_us: host.map(|h| if h.n >= 2 { h.std() } else { 0.0 }),
            drift_ppm: self.fit.slope().map(|b| (b - 1.0) * 1e6),
            span_s,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaps_jitter_and_drift() {
        // A board 50 ppm fast at 500 Hz: sample k at board time 2000k µs,
        // received at true time 2000k/(1 + 50e-6) µs; sample 10 lost.
        let mut t = Timing::new(500.0);
        for k in 0..20_000u64 {
            if k == 10 {
                continue;
            }
            let host_ns = (2e6 * k as f64 / (1.0 + 50e-6)).round() as u64;
            t.push(k, 2000 * k, Some(1_700_000_000_000_000_000 + host_ns));
        }
        let f = t.figures();
        assert_eq!(
            (f.samples, f.missing_samples, f.out_of_order),
            (19_999, 1, 0)
        );
        assert_eq!(f.board_jitter_us, 0.0);
        assert!((f.drift_ppm.unwrap_or(0.0) - 50.0).abs() < 0.01, "{f:?}");
        assert!(f.host_jitter_us.unwrap_or(1.0) < 0.01);
        let mut t = Timing::new(500.0);
        t.push(5, 0, None);
        t.push(5, 2000, None);
        assert_eq!(t.figures().out_of_order, 1);
        assert_eq!(t.figures().drift_ppm, None);
    }
}
