//! From raw samples to what validation needs: nominal calibration, the
//! estimator, the resolver zero offset from the rest phase, the reference.
//!
//! Without a calibration: counts → m/s² by the nominal ICD scale
//! (`counts / 4096 · g`), and the resolver zero offset is the circular mean of
//! `estimate − resolver` over the valid samples of the rest phase at the start
//! of the run (the scenario's `rest` phase, else the first 2 s). With one
//! ([`crate::calfile::Applied`]): the nominal values corrected per channel and
//! site, the calibrated geometry, and the calibration's resolver zero.
//!
//! [`analyze_raw`] does it on a whole run in memory; [`Ingest`] one sample
//! at a time (holding only the rest phase), with the same results.

use acc8r_proto::RawSample;
use estimator::angle::{circular_mean, wrap_pi};
use estimator::{EstimatorConfig, Geometry, KneeEstimate, KneeEstimator};
use serde::Serialize;

use estimator::Phase;

use crate::calfile::Applied;

/// Rest interval assumed when the source does not say, s.
pub const DEFAULT_REST_S: (f64, f64) = (0.0, 2.0);

/// The resolver zero offset as found from the rest phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ResolverZero {
    /// Offset added to the raw resolver angle, rad.
    pub offset_rad: f64,
    /// Samples it was averaged over.
    pub samples: usize,
    /// Rest interval used, s.
    pub rest_start_s: f64,
    /// Rest interval end, s.
    pub rest_end_s: f64,
    /// Std of `estimate − resolver` over the rest samples, rad: large values
    /// mean the rig was not at rest. From a calibration: its σ.
    pub spread_rad: f64,
    /// The offset is a calibration's (no rest samples were used).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub from_calibration: bool,
}

impl ResolverZero {
    /// The zero offset of a calibration.
    pub fn of_calibration(cal: &Applied) -> Self {
        Self {
            offset_rad: cal.zero_offset_rad,
            samples: 0,
            rest_start_s: 0.0,
            rest_end_s: 0.0,
            spread_rad: cal.zero_sigma_rad,
            from_calibration: true,
        }
    }
}

/// The rest interval of a run: its `rest` phase, else [`DEFAULT_REST_S`].
pub fn rest_interval(phases: &[Phase]) -> (f64, f64) {
    phases
        .iter()
        .find(|p| p.name == "rest")
        .map(|p| (p.start_s, p.end_s.unwrap_or(p.start_s + DEFAULT_REST_S.1)))
        .unwrap_or(DEFAULT_REST_S)
}

/// When a source does not name its phases (hardware, a board joined mid-run),
/// the rest interval is found from the data: it starts at the first sample and
/// ends 0.1 s before ψ or θ1 first departs by more than 0.01 rad (about 25
/// times the per-sample noise of a good board) from their mean over the first
/// 0.25 s, and lasts at most [`DEFAULT_REST_S`]. `None` when the run does not
/// start with at least 0.5 s at rest.
pub fn detect_rest(t_s: &[f64], estimates: &[KneeEstimate]) -> Option<(f64, f64)> {
    const THRESHOLD_RAD: f64 = 0.01;
    let t0 = *t_s.first()?;
    let head: Vec<&KneeEstimate> = (0..t_s.len().min(estimates.len()))
        .filter(|&i| t_s[i] < t0 + 0.25 && estimates[i].is_valid())
        .map(|i| &estimates[i])
        .collect();
    let psi0 = circular_mean(head.iter().map(|e| e.psi_rad))?;
    let th0 = circular_mean(head.iter().map(|e| e.theta1_rad))?;
    let cap = t0 + DEFAULT_REST_S.1 - DEFAULT_REST_S.0;
    let mut end = cap;
    for i in 0..t_s.len().min(estimates.len()) {
        if t_s[i] >= cap {
            break;
        }
        let e = &estimates[i];
        if e.is_valid()
            && (wrap_pi(e.psi_rad - psi0).abs() > THRESHOLD_RAD
                || wrap_pi(e.theta1_rad - th0).abs() > THRESHOLD_RAD)
        {
            end = t_s[i] - 0.1;
            break;
        }
    }
    (end - t0 >= 0.5).then_some((t0, end))
}

/// The rest interval of a run: the source's `rest` phase, else the one found
/// by [`detect_rest`], else [`DEFAULT_REST_S`].
pub fn rest_interval_of_run(
    phases: &[Phase],
    t_s: &[f64],
    estimates: &[KneeEstimate],
) -> (f64, f64) {
    if phases.iter().any(|p| p.name == "rest") {
        return rest_interval(phases);
    }
    detect_rest(t_s, estimates).unwrap_or(DEFAULT_REST_S)
}

/// Circular mean of `estimate − raw resolver angle` over valid, fault-free
/// samples with `t` in `[start, end)`.
pub fn resolver_zero(
    t_s: &[f64],
    estimates: &[KneeEstimate],
    raw: &[RawSample],
    rest: (f64, f64),
) -> Option<ResolverZero> {
    let diffs: Vec<f64> = (0..t_s.len().min(estimates.len()).min(raw.len()))
        .filter(|&i| t_s[i] >= rest.0 && t_s[i] < rest.1)
        .filter(|&i| estimates[i].is_valid() && !raw[i].resolver_fault())
        .map(|i| wrap_pi(estimates[i].psi_rad - raw[i].resolver_raw_rad()))
        .collect();
    let offset_rad = circular_mean(diffs.iter().copied())?;
    let spread = (diffs
        .iter()
        .map(|d| wrap_pi(d - offset_rad).powi(2))
        .sum::<f64>()
        / diffs.len() as f64)
        .sqrt();
    Some(ResolverZero {
        offset_rad,
        samples: diffs.len(),
        rest_start_s: rest.0,
        rest_end_s: rest.1,
        spread_rad: spread,
        from_calibration: false,
    })
}

/// A raw sample in m/s²: nominal, corrected by the calibration if any.
pub fn accel(raw: &RawSample, cal: Option<&Applied>) -> estimator::AccelSample {
    let nominal = raw.to_accel_nominal();
    cal.map_or(nominal, |c| c.corrector.correct(&nominal))
}

/// Reference knee angle of a raw sample: `None` on a resolver fault.
pub fn reference_rad(raw: &RawSample, zero_offset_rad: f64) -> Option<f64> {
    (!raw.resolver_fault()).then(|| wrap_pi(raw.resolver_raw_rad() + zero_offset_rad))
}

/// Sequence-number accounting of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct SequenceCheck {
    /// Samples missing between the first and the last sequence number.
    pub lost: u64,
    /// Samples whose sequence number did not increase.
    pub repeated_or_backwards: u64,
}

impl SequenceCheck {
    /// Accounts for a sample numbered `seq` that came after one numbered
    /// `prev` (a whole run, or a recording as it is made).
    pub fn next(&mut self, prev: u64, seq: u64) {
        if seq > prev {
            self.lost += seq - prev - 1;
        } else {
            self.repeated_or_backwards += 1;
        }
    }
}

/// Count sequence gaps and repeats.
pub fn check_sequence(raw: &[RawSample]) -> SequenceCheck {
    let mut c = SequenceCheck::default();
    for w in raw.windows(2) {
        c.next(w[0].seq, w[1].seq);
    }
    c
}

/// A run of raw samples, estimated.
#[derive(Debug, Clone)]
pub struct RawRun {
    /// Board time from the first sample, s.
    pub t_s: Vec<f64>,
    /// Per-sample estimates.
    pub estimates: Vec<KneeEstimate>,
    /// Reference (`None` on resolver faults or when no zero offset could be found).
    pub reference_rad: Vec<Option<f64>>,
    /// The zero offset used.
    pub zero: Option<ResolverZero>,
    /// Sequence accounting.
    pub sequence: SequenceCheck,
}

/// Estimate every sample of a raw run with nominal calibration and derive the reference.
pub fn analyze_raw(
    raw: &[RawSample],
    geometry: Geometry,
    config: EstimatorConfig,
    phases: &[Phase],
) -> RawRun {
    analyze_raw_with(raw, geometry, config, phases, None)
}

/// [`analyze_raw`], with a calibration when one is given: corrected samples,
/// its geometry, its resolver zero.
pub fn analyze_raw_with(
    raw: &[RawSample],
    geometry: Geometry,
    config: EstimatorConfig,
    phases: &[Phase],
    cal: Option<&Applied>,
) -> RawRun {
    let geometry = cal.map_or(geometry, |c| c.corrector.geometry());
    let estimator = KneeEstimator::new(geometry, config);
    let t0 = raw.first().map(|r| r.board_time_us).unwrap_or(0);
    let t_s: Vec<f64> = raw
        .iter()
        .map(|r| r.board_time_us.saturating_sub(t0) as f64 * 1e-6)
        .collect();
    let estimates: Vec<KneeEstimate> = raw
        .iter()
        .map(|r| estimator.estimate(&accel(r, cal)))
        .collect();
    let zero = match cal {
        Some(c) => Some(ResolverZero::of_calibration(c)),
        None => resolver_zero(
            &t_s,
            &estimates,
            raw,
            rest_interval_of_run(phases, &t_s, &estimates),
        ),
    };
    let reference_rad = raw
        .iter()
        .map(|r| zero.and_then(|z| reference_rad(r, z.offset_rad)))
        .collect();
    RawRun {
        t_s,
        estimates,
        reference_rad,
        zero,
        sequence: check_sequence(raw),
    }
}

/// Samples an [`Ingest`] holds at most while it waits for the rest phase to
/// end (33 s at 2 kHz): a longer rest phase is cut there.
pub const MAX_HELD: usize = 1 << 16;

/// One sample out of an [`Ingest`]: as [`analyze_raw`] would give it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ingested {
    /// Its index in the run, from 0.
    pub index: u64,
    /// Board time from the first sample, µs.
    pub t_rel_us: u64,
    /// The same, s.
    pub t_s: f64,
    /// The raw sample.
    pub raw: RawSample,
    /// Its estimate.
    pub estimate: KneeEstimate,
    /// Its reference (`None` on a resolver fault or without a zero offset).
    pub reference_rad: Option<f64>,
    /// The run's resolver zero offset (`None`: none could be found).
    pub zero_offset_rad: Option<f64>,
}

/// [`analyze_raw`] one sample at a time, in bounded memory: samples are
/// held until the rest phase is over (the run's `rest` phase, else the
/// first [`DEFAULT_REST_S`] in which [`detect_rest`] looks), the resolver
/// zero is found from them, and from then on each sample goes out as it
/// comes, with its reference.
#[derive(Debug)]
pub struct Ingest {
    estimator: KneeEstimator,
    cal: Option<Applied>,
    phases: Vec<Phase>,
    /// The zero is found once a sample this late (s) arrives.
    zero_after_s: f64,
    t0: Option<u64>,
    held: Vec<(u64, RawSample, KneeEstimate)>,
    zero: Option<Option<ResolverZero>>,
    sequence: SequenceCheck,
    last_seq: Option<u64>,
    count: u64,
}

impl Ingest {
    /// For a run on `geometry` with `config`, whose source named `phases`.
    pub fn new(geometry: Geometry, config: EstimatorConfig, phases: &[Phase]) -> Self {
        Self::with_calibration(geometry, config, phases, None)
    }

    /// [`Ingest::new`], with a calibration when one is given: corrected
    /// samples, its geometry, its resolver zero (no rest phase is waited for).
    pub fn with_calibration(
        geometry: Geometry,
        config: EstimatorConfig,
        phases: &[Phase],
        cal: Option<Applied>,
    ) -> Self {
        let geometry = cal.as_ref().map_or(geometry, |c| c.corrector.geometry());
        let zero = cal.as_ref().map(|c| Some(ResolverZero::of_calibration(c)));
        let zero_after_s = if phases.iter().any(|p| p.name == "rest") {
            rest_interval(phases).1
        } else {
            DEFAULT_REST_S.1
        };
        Self {
            estimator: KneeEstimator::new(geometry, config),
            cal,
            phases: phases.to_vec(),
            zero_after_s,
            t0: None,
            held: Vec::new(),
            zero,
            sequence: SequenceCheck::default(),
            last_seq: None,
            count: 0,
        }
    }

    /// The next raw sample; what is ready goes to `out`.
    pub fn push(
        &mut self,
        raw: RawSample,
        out: &mut dyn FnMut(Ingested) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let t0 = *self.t0.get_or_insert(raw.board_time_us);
        let t_rel_us = raw.board_time_us.saturating_sub(t0);
        if let Some(prev) = self.last_seq {
            self.sequence.next(prev, raw.seq);
        }
        self.last_seq = Some(raw.seq);
        let estimate = self.estimator.estimate(&accel(&raw, self.cal.as_ref()));
        match self.zero {
            Some(zero) => self.emit(t_rel_us, raw, estimate, zero, out),
            None => {
                self.held.push((t_rel_us, raw, estimate));
                if t_rel_us as f64 * 1e-6 >= self.zero_after_s || self.held.len() >= MAX_HELD {
                    self.find_zero(out)?;
                }
                Ok(())
            }
        }
    }

    fn emit(
        &mut self,
        t_rel_us: u64,
        raw: RawSample,
        estimate: KneeEstimate,
        zero: Option<ResolverZero>,
        out: &mut dyn FnMut(Ingested) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let index = self.count;
        self.count += 1;
        out(Ingested {
            index,
            t_rel_us,
            t_s: t_rel_us as f64 * 1e-6,
            raw,
            estimate,
            reference_rad: zero.and_then(|z| reference_rad(&raw, z.offset_rad)),
            zero_offset_rad: zero.map(|z| z.offset_rad),
        })
    }

    /// Finds the zero from the held samples (but the one that ended the
    /// rest phase, which is not in it) and lets them all out.
    fn find_zero(
        &mut self,
        out: &mut dyn FnMut(Ingested) -> anyhow::Result<()>,
    ) -> anyhow::Result<()> {
        let held = std::mem::take(&mut self.held);
        let t: Vec<f64> = held.iter().map(|h| h.0 as f64 * 1e-6).collect();
        let est: Vec<KneeEstimate> = held.iter().map(|h| h.2).collect();
        let raw: Vec<RawSample> = held.iter().map(|h| h.1).collect();
        let zero = resolver_zero(&t, &est, &raw, rest_interval_of_run(&self.phases, &t, &est));
        self.zero = Some(zero);
        for (t_rel_us, raw, estimate) in held {
            self.emit(t_rel_us, raw, estimate, zero, out)?;
        }
        Ok(())
    }

    /// The zero offset, once found (`Some(None)`: none could be).
    pub fn zero(&self) -> Option<Option<ResolverZero>> {
        self.zero
    }

    /// Lets out what is still held; the run's zero and sequence accounting.
    pub fn finish(
        mut self,
        out: &mut dyn FnMut(Ingested) -> anyhow::Result<()>,
    ) -> anyhow::Result<(Option<ResolverZero>, SequenceCheck)> {
        if self.zero.is_none() {
            self.find_zero(out)?;
        }
        Ok((self.zero.flatten(), self.sequence))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sequence_gaps() {
        let mk = |seq| RawSample {
            seq,
            board_time_us: 0,
            counts: [0; 8],
            resolver: 0,
            flags: 0,
        };
        let c = check_sequence(&[mk(0), mk(1), mk(5), mk(5), mk(6)]);
        assert_eq!(
            c,
            SequenceCheck {
                lost: 3,
                repeated_or_backwards: 1
            }
        );
    }

    #[test]
    fn reference_refuses_faults() {
        let r = RawSample {
            seq: 0,
            board_time_us: 0,
            counts: [0; 8],
            resolver: 16384,
            flags: acc8r_proto::flags::LOT,
        };
        assert_eq!(reference_rad(&r, 0.0), None);
        let r = RawSample { flags: 0, ..r };
        assert!(
            (reference_rad(&r, 0.1).unwrap() - (std::f64::consts::FRAC_PI_2 + 0.1)).abs() < 1e-12
        );
    }

    #[test]
    fn ingest_is_analyze_raw_one_sample_at_a_time() {
        // A run that starts at rest and then moves, with a resolver fault.
        let geometry = Geometry::nominal();
        let config = EstimatorConfig::default();
        let raws: Vec<RawSample> = (0..3000u64)
            .map(|k| {
                let moving = k > 1500;
                let a = if moving {
                    (k as f64 * 0.01).sin() * 0.3
                } else {
                    0.0
                };
                let mut counts = [0i16; 8];
                // Gravity along the bars, a little tilt when moving.
                for (i, c) in counts.iter_mut().enumerate() {
                    *c = if i % 4 < 2 { (4096.0 * a) as i16 } else { 4096 };
                }
                RawSample {
                    seq: k,
                    board_time_us: 5_000_000 + 2000 * k,
                    counts,
                    resolver: (10_000.0 + 2000.0 * a) as u16,
                    flags: if k == 2222 {
                        acc8r_proto::flags::LOT
                    } else {
                        0
                    },
                }
            })
            .collect();
        for phases in [
            vec![],
            vec![Phase {
                name: "rest".into(),
                start_s: 0.0,
                end_s: Some(1.5),
            }],
        ] {
            let want = analyze_raw(&raws, geometry, config, &phases);
            let mut ingest = Ingest::new(geometry, config, &phases);
            let mut got = Vec::new();
            for r in &raws {
                ingest
                    .push(*r, &mut |s| {
                        got.push(s);
                        Ok(())
                    })
                    .unwrap();
            }
            let (zero, sequence) = ingest
                .finish(&mut |s| {
                    got.push(s);
                    Ok(())
                })
                .unwrap();
            assert_eq!(zero, want.zero);
            assert_eq!(sequence, want.sequence);
            assert_eq!(got.len(), raws.len());
            for (i, s) in got.iter().enumerate() {
                assert_eq!(s.index, i as u64);
                assert_eq!(s.t_s, want.t_s[i]);
                assert_eq!(s.estimate, want.estimates[i]);
                assert_eq!(s.reference_rad, want.reference_rad[i]);
            }
        }
    }
}
