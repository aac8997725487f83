//! Timing checks of a recording's samples, in file order, as they are read:
//! board time (monotonic, steps against the sample rate, duplicates, gaps)
//! and host time where recorded (monotonic, and its span against board
//! time's). Each problem kind is counted with its first position; the kinds
//! that make the figures untrustworthy are data-quality findings, judged
//! before accuracy.
//!
//! A step between two samples is compared with `Δseq · T`, `T` the sample
//! period (from the recording's sample rate, else the median of the first
//! [`LEARN_STEPS`] steps), within [`STEP_TOLERANCE`] of `T`:
//!
//! | kind | when | judged |
//! |---|---|---|
//! | `board_time_backwards` | board time decreases | yes |
//! | `board_time_duplicate` | board time repeats | yes |
//! | `board_time_step` | a step that is not `Δseq · T` (time moves, sequence does not; or a time gap with consecutive sequence numbers) | yes |
//! | `board_time_gap` | a step of `Δseq · T` with `Δseq > 1`: samples lost, counted by the sequence check | no (the lost fraction is) |
//! | `host_time_backwards` | host receive time decreases | yes |
//! | `host_clock_disagrees` | host and board spans differ by more than [`HOST_SPAN_TOLERANCE`] and [`HOST_SPAN_SLACK_S`] | yes |

use std::collections::BTreeMap;

use serde::Serialize;

use crate::text::num;

/// Steps used to learn the period when the recording does not state its rate.
pub const LEARN_STEPS: usize = 1000;
/// A step may differ from `Δseq · T` by this fraction of `T` (and at least 2 µs).
pub const STEP_TOLERANCE: f64 = 0.25;
/// Host and board spans may differ by this fraction of the board span …
pub const HOST_SPAN_TOLERANCE: f64 = 0.25;
/// … or by this much, s, whichever is more (a loaded host delivers late).
pub const HOST_SPAN_SLACK_S: f64 = 5.0;

/// Kinds whose occurrence fails data quality.
const JUDGED: [&str; 5] = [
    "board_time_backwards",
    "board_time_duplicate",
    "board_time_step",
    "host_time_backwards",
    "host_clock_disagrees",
];

/// One kind of timing problem: how often, and where first.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Tally {
    /// Occurrences.
    pub count: u64,
    /// Index of the first sample (file order, from 0) it occurred at.
    pub first_sample: u64,
    /// The first occurrence in words.
    pub first: String,
}

/// The timing of a recording, as judged.
#[derive(Debug, Clone, PartialEq, Default, Serialize)]
pub struct TimingReport {
    /// The sample period the steps were compared with, µs.
    pub period_us: Option<f64>,
    /// Where the period came from: `recording` (its sample rate) or `data`.
    pub period_from: Option<&'static str>,
    /// Problems by kind.
    pub kinds: BTreeMap<String, Tally>,
    /// Samples lost in the gaps (`board_time_gap`).
    pub gap_samples: u64,
    /// Board time from the first sample to the last, s.
    pub board_span_s: f64,
    /// Host time over the samples that carry it, s.
    pub host_span_s: Option<f64>,
}

impl TimingReport {
    /// The data-quality findings, in words.
    pub fn findings(&self) -> Vec<String> {
        JUDGED
            .iter()
            .filter_map(|k| self.kinds.get(*k).map(|t| (k, t)))
            .map(|(k, t)| {
                format!(
                    "timing: {} (first at sample {}: {})",
                    describe(k, t.count),
                    t.first_sample,
                    t.first
                )
            })
            .collect()
    }

    /// Timing that is reported but not judged (gaps: the lost fraction is).
    pub fn notes(&self) -> Vec<String> {
        self.kinds
            .get("board_time_gap")
            .map(|t| {
                format!(
                    "timing: {} holding {} lost samples (first at sample {}: {})",
                    describe("board_time_gap", t.count),
                    self.gap_samples,
                    t.first_sample,
                    t.first
                )
            })
            .into_iter()
            .collect()
    }
}

fn describe(kind: &str, count: u64) -> String {
    let times = if count == 1 {
        "once".to_string()
    } else {
        format!("{count} times")
    };
    match kind {
        "board_time_backwards" => format!("board time goes backwards {times}"),
        "board_time_duplicate" => format!("board time repeats {times}"),
        "board_time_step" => format!("board time steps off the sample rate {times}"),
        "board_time_gap" => format!("board time has {count} gaps"),
        "host_time_backwards" => format!("host time goes backwards {times}"),
        "host_clock_disagrees" => "host and board clocks disagree".to_string(),
        other => format!("{other} {times}"),
    }
}

#[derive(Debug, Clone, Copy)]
struct Step {
    index: u64,
    dseq: i128,
    dt_us: i128,
    prev_board_us: u64,
    board_us: u64,
}

/// The check, fed one sample at a time.
#[derive(Debug, Clone, Default)]
pub struct TimingCheck {
    period_us: Option<f64>,
    period_from: Option<&'static str>,
    learning: Vec<Step>,
    prev: Option<(u64, u64, Option<u64>)>,
    kinds: BTreeMap<String, Tally>,
    gap_samples: u64,
    index: u64,
    first_board_us: Option<u64>,
    last_board_us: u64,
    /// (board µs, host ns) of the first and the latest sample with host time.
    host_first: Option<(u64, u64)>,
    host_last: Option<(u64, u64)>,
}

impl TimingCheck {
    /// A check at the recording's sample rate, when it states one.
    pub fn new(sample_rate_hz: Option<f64>) -> Self {
        let period_us = sample_rate_hz
            .filter(|f| f.is_finite() && *f > 0.0)
            .map(|f| 1e6 / f);
        Self {
            period_us,
            period_from: period_us.map(|_| "recording"),
            ..Self::default()
        }
    }

    /// The next sample, in file order.
    pub fn push(&mut self, seq: u64, board_time_us: u64, host_time_ns: Option<u64>) {
        let index = self.index;
        self.index += 1;
        self.first_board_us.get_or_insert(board_time_us);
        self.last_board_us = board_time_us;
        if let Some((pseq, pboard, phost)) = self.prev {
            let step = Step {
                index,
                dseq: i128::from(seq) - i128::from(pseq),
                dt_us: i128::from(board_time_us) - i128::from(pboard),
                prev_board_us: pboard,
                board_us: board_time_us,
            };
            match self.period_us {
                Some(p) => self.classify(step, p),
                None => {
                    self.learning.push(step);
                    if self.learning.len() >= LEARN_STEPS {
                        self.learn();
                    }
                }
            }
            if let (Some(ph), Some(h)) = (phost, host_time_ns) {
                if h < ph {
                    self.tally(
                        "host_time_backwards",
                        index,
                        format!("{h} ns after {ph} ns"),
                    );
                }
            }
        }
        if let Some(h) = host_time_ns {
            self.host_first.get_or_insert((board_time_us, h));
            self.host_last = Some((board_time_us, h));
        }
        self.prev = Some((
            seq,
            board_time_us,
            host_time_ns.or(self.prev.and_then(|p| p.2)),
        ));
    }

    fn learn(&mut self) {
        let mut per: Vec<f64> = self
            .learning
            .iter()
            .filter(|s| s.dseq >= 1 && s.dt_us > 0)
            .map(|s| s.dt_us as f64 / s.dseq as f64)
            .collect();
        per.sort_by(f64::total_cmp);
        let period = per.get(per.len() / 2).copied();
        self.period_us = period;
        self.period_from = period.map(|_| "data");
        let steps = std::mem::take(&mut self.learning);
        for s in steps {
            match period {
                Some(p) => self.classify(s, p),
                None => self.classify_without_period(s),
            }
        }
    }

    fn classify_without_period(&mut self, s: Step) {
        if s.dt_us < 0 {
            self.backwards(s);
        } else if s.dt_us == 0 {
            self.duplicate(s);
        }
    }

    fn backwards(&mut self, s: Step) {
        self.tally(
            "board_time_backwards",
            s.index,
            format!("{} µs after {} µs", s.board_us, s.prev_board_us),
        );
    }

    fn duplicate(&mut self, s: Step) {
        self.tally(
            "board_time_duplicate",
            s.index,
            format!("{} µs again (sequence step {})", s.board_us, s.dseq),
        );
    }

    fn classify(&mut self, s: Step, period_us: f64) {
        if s.dt_us < 0 {
            return self.backwards(s);
        }
        if s.dt_us == 0 {
            return self.duplicate(s);
        }
        let tolerance = (STEP_TOLERANCE * period_us).max(2.0);
        let dt = s.dt_us as f64;
        if s.dseq <= 0 {
            return self.tally(
                "board_time_step",
                s.index,
                format!(
                    "board time advanced {} µs while the sequence number went back or repeated",
                    s.dt_us
                ),
            );
        }
        let expected = s.dseq as f64 * period_us;
        if (dt - expected).abs() > tolerance {
            return self.tally(
                "board_time_step",
                s.index,
                format!(
                    "{} µs after the previous sample where the sequence says {} µs",
                    s.dt_us,
                    num(expected)
                ),
            );
        }
        if s.dseq > 1 {
            self.gap_samples += (s.dseq - 1) as u64;
            self.tally(
                "board_time_gap",
                s.index,
                format!("{} µs, {} samples missing", s.dt_us, s.dseq - 1),
            );
        }
    }

    fn tally(&mut self, kind: &str, index: u64, first: String) {
        match self.kinds.get_mut(kind) {
            Some(t) => t.count += 1,
            None => {
                self.kinds.insert(
                    kind.to_string(),
                    Tally {
                        count: 1,
                        first_sample: index,
                        first,
                    },
                );
            }
        }
    }

    /// The report, once every sample has been pushed.
    pub fn finish(mut self) -> TimingReport {
        if self.period_us.is_none() {
            self.learn();
        }
        let board_span_s = self
            .first_board_us
            .map_or(0.0, |f| self.last_board_us.saturating_sub(f) as f64 * 1e-6);
        let host_span_s = match (self.host_first, self.host_last) {
            (Some((b0, h0)), Some((b1, h1))) if h1 != h0 || b1 != b0 => {
                let host = h1 as f64 * 1e-9 - h0 as f64 * 1e-9;
                let board = b1 as f64 * 1e-6 - b0 as f64 * 1e-6;
                if (host - board).abs() > (HOST_SPAN_TOLERANCE * board.abs()).max(HOST_SPAN_SLACK_S)
                {
                    self.tally(
                        "host_clock_disagrees",
                        0,
                        format!(
                            "{} s of host time for {} s of board time",
                            num(host),
                            num(board)
                        ),
                    );
                }
                Some(host)
            }
            _ => None,
        };
        TimingReport {
            period_us: self.period_us,
            period_from: self.period_from,
            kinds: self.kinds,
            gap_samples: self.gap_samples,
            board_span_s,
            host_span_s,
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn run(rate: Option<f64>, samples: &[(u64, u64)]) -> TimingReport {
        let mut c = TimingCheck::new(rate);
        for &(seq, t) in samples {
            c.push(seq, t, None);
        }
        c.finish()
    }

    #[test]
    fn a_clean_run_has_no_finding() {
        let s: Vec<(u64, u64)> = (0..3000).map(|k| (k, 1000 + 2000 * k)).collect();
        for rate in [Some(500.0), None] {
            let r = run(rate, &s);
            assert!(r.kinds.is_empty() && r.findings().is_empty(), "{r:?}");
            assert_eq!(r.period_us, Some(2000.0));
        }
    }

    #[test]
    fn each_kind_is_counted_with_its_first_position() {
        let mut s: Vec<(u64, u64)> = (0..100).map(|k| (k, 2000 * k)).collect();
        s[10].1 = s[9].1 - 5; // backwards (and the next step is long)
        s[20].1 = s[19].1; // duplicate
        s.remove(30); // a gap of one lost sample: not judged
        let r = run(Some(500.0), &s);
        assert_eq!(r.kinds["board_time_backwards"].first_sample, 10);
        assert_eq!(r.kinds["board_time_duplicate"].first_sample, 20);
        assert_eq!(r.kinds["board_time_gap"].count, 1);
        assert_eq!(r.gap_samples, 1);
        let f = r.findings().join("\n");
        assert!(
            f.contains("backwards once") && f.contains("repeats once"),
            "{f}"
        );
        assert!(!f.contains("gap"), "{f}");
        // A time gap with consecutive sequence numbers is a step off the rate.
        let mut s: Vec<(u64, u64)> = (0..100).map(|k| (k, 2000 * k)).collect();
        for x in s.iter_mut().skip(50) {
            x.1 += 7000;
        }
        let r = run(Some(500.0), &s);
        assert_eq!(r.kinds["board_time_step"].first_sample, 50);
    }

    #[test]
    fn host_time_going_back_or_disagreeing_is_found() {
        let mut c = TimingCheck::new(Some(500.0));
        for k in 0..10_000u64 {
            let host = if k == 5000 {
                1
            } else {
                1_000_000_000 + k * 1_000_000
            };
            c.push(k, 2000 * k, Some(host));
        }
        let r = c.finish();
        assert_eq!(r.kinds["host_time_backwards"].first_sample, 5000);
        // 10 s of host time for 20 s of board time.
        assert!(r.kinds.contains_key("host_clock_disagrees"), "{r:?}");
    }
}
