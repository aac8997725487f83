//! The report's sensitivity and error-budget summaries (the paper's error
//! analysis, eqs. 9–13; docs/error-analysis.md), computed for the
//! recording: its motion, the geometry and estimator it was analysed with
//! (`--rig`, else the stored rig file; the calibration's geometry when one
//! applies) and its board.
//!
//! * Sensitivity: `estimator::sensitivity::series` along the recording's
//!   samples — per source `a1 … a8` (rad per m/s²) and `s1 … s4` (rad per
//!   m), mean and std of ψ's coefficient over the valid samples, closed
//!   form and by central differences (the paper's Fig. 8, as
//!   `rig sensitivity` prints it).
//! * Budget: `estimator::budget` with an error specification made from
//!   what the recording says about its errors ([`spec_of`]): for a
//!   simulated board without a calibration, the board file's bias (mean),
//!   output noise (std: `noise_density·√ENBW`, the extra white noise and
//!   1 LSB²/12 of quantisation) and site distance errors (mean); with a
//!   calibration, the calibration's σ of each bias and distance (the
//!   biases and distances it corrected are then known to that σ) plus the
//!   simulated board's noise. The board's errors outside eq. 9's additive
//!   model (gain, misalignment, vibration, out-of-plane motion, …) are
//!   named, not budgeted. A recording from hardware without a calibration
//!   has no specification: the sensitivities alone are shown.
//!
//! The samples are the recording's `/acc8r/sample` messages, seen in the
//! report's reading pass ([`Collector::see`]): up to [`MAX_SAMPLES`] every
//! one of them, beyond that a deterministic uniform thinning (every
//! `every`-th sample, `every` a power of two) that keeps between
//! [`MAX_SAMPLES`] and twice as many — these are summaries of coefficients
//! along the motion (a mean and a std each), not the knee error, which the
//! validation computes on every sample. The report says how many were used.

use std::collections::BTreeMap;
use std::path::Path;

use acc8r_proto::RawSample;
use anyhow::Result;
use estimator::budget::{Budget, ErrorSpec, SourceSpec};
use estimator::sensitivity::{self, Perturbation, SensitivitySummary, SOURCE_NAMES};
use estimator::{AccelSample, KneeEstimator};
use serde::Serialize;
use sim::BoardModel;

use crate::calfile::{self, Loaded};
use crate::mcap_read::Event;
use crate::recording::{parse_message, RunMeta, SampleMsg, META_RUN, TOPIC_SAMPLE};

/// Samples used in full; longer recordings are thinned to between this
/// and twice as many.
pub const MAX_SAMPLES: usize = 1 << 15;

/// The recording's samples kept for the summaries, collected in the
/// reading pass.
#[derive(Debug, Default)]
pub struct Collector {
    seen: u64,
    every: u64,
    kept: Vec<RawSample>,
}

impl Collector {
    /// Looks at one record of the reading pass; keeps every `every`-th
    /// sample message (parsing only those).
    pub fn see(&mut self, ev: &Event<'_>) {
        let Event::Message {
            topic: TOPIC_SAMPLE,
            data,
            ..
        } = ev
        else {
            return;
        };
        let every = self.every.max(1);
        if self.seen.is_multiple_of(every) {
            // An invalid message fails the validation's own reading; here
            // it is only not kept.
            if let Ok(m) = parse_message::<SampleMsg>(data) {
                self.kept.push(m.raw());
            }
            if self.kept.len() >= 2 * MAX_SAMPLES {
                self.kept = self.kept.iter().step_by(2).copied().collect();
                self.every = every * 2;
            }
        }
        self.seen += 1;
    }
}

/// One source of the error specification and where it came from.
#[derive(Debug, Clone, Serialize)]
pub struct SpecRow {
    /// `a1 … s4`.
    pub source: String,
    /// Mean (m/s² or m).
    pub mean: f64,
    /// Standard deviation (m/s² or m).
    pub std: f64,
    /// Unit.
    pub unit: String,
    /// What the figures are.
    pub from: String,
}

/// The summaries of one recording.
#[derive(Debug, Clone, Serialize)]
pub struct ErrorAnalysis {
    /// Sample messages in the recording.
    pub samples_seen: u64,
    /// Samples the summaries are over (before the estimator's validity).
    pub samples_used: usize,
    /// Every how many samples one was used (1: all).
    pub every: u64,
    /// The rig the estimator was set up with.
    pub rig: String,
    /// The calibration applied (channels, sites, geometry), if any.
    pub calibration: Option<String>,
    /// The numeric method.
    pub perturbation: String,
    /// The sensitivities (ψ and θ1), `None` without a valid sample.
    pub sensitivity: Option<SensitivitySummary>,
    /// The error specification and its origin, empty without one.
    pub spec: Vec<SpecRow>,
    /// Where the specification came from, or why there is none.
    pub spec_origin: String,
    /// The predicted knee error, `None` without a specification.
    pub budget: Option<Budget>,
    /// Board errors the first-order budget leaves out.
    pub not_covered: Vec<String>,
    /// What could not be computed, in words.
    pub notes: Vec<String>,
}

/// The summaries of the samples `c` collected, for the recording `name`
/// whose metadata records are `meta`, analysed with `rig` and `cal`
/// overrides as the validation was.
pub fn analyse(
    c: Collector,
    meta: &BTreeMap<String, BTreeMap<String, String>>,
    rig_path: Option<&Path>,
    cal_path: Option<&Path>,
    name: &str,
) -> ErrorAnalysis {
    let mut out = ErrorAnalysis {
        samples_seen: c.seen,
        samples_used: c.kept.len(),
        every: c.every.max(1),
        rig: String::new(),
        calibration: None,
        perturbation: "central differences, +1 m/s² per channel, +1 mm per site".into(),
        sensitivity: None,
        spec: Vec::new(),
        spec_origin: String::new(),
        budget: None,
        not_covered: Vec::new(),
        notes: Vec::new(),
    };
    if let Err(e) = fill(&mut out, &c.kept, meta, rig_path, cal_path, name) {
        out.notes.push(format!("not computed: {e:#}"));
    }
    out
}

fn fill(
    out: &mut ErrorAnalysis,
    raw: &[RawSample],
    meta: &BTreeMap<String, BTreeMap<String, String>>,
    rig_path: Option<&Path>,
    cal_path: Option<&Path>,
    name: &str,
) -> Result<()> {
    let run = match meta.get(META_RUN) {
        Some(m) => RunMeta::from_metadata(m, name)?,
        None => RunMeta::default(),
    };
    let (rig, rig_note, config) = crate::commands::recording_rig(&run, name, rig_path)?;
    out.rig = rig_note;
    let loaded = match (cal_path, meta.get(calfile::META_CALIBRATION)) {
        (Some(p), _) => Some(Loaded::load(p)?),
        (None, Some(entries)) => Some(Loaded::from_entries(entries, name)?),
        (None, None) => None,
    };
    let cal = loaded
        .as_ref()
        .map(|l| l.applied(&calfile::recording_board(&run), &rig.geometry))
        .transpose()?;
    out.calibration = cal.as_ref().map(|c| c.note.clone());
    let geometry = cal
        .as_ref()
        .map_or(rig.geometry, |c| c.corrector.geometry());
    let est = KneeEstimator::new(geometry, config);
    let samples: Vec<AccelSample> = raw
        .iter()
        .map(|r| crate::pipeline::accel(r, cal.as_ref()))
        .collect();
    let series = sensitivity::series(&est, Perturbation::PAPER_CENTRAL, &samples)?;
    if series.points.is_empty() {
        out.notes
            .push("no valid sample: no sensitivity and no budget".into());
        return Ok(());
    }
    out.sensitivity = Some(series.summary());

    let board = board_of(&run)?;
    let (spec, origin) = spec_of(board.as_ref(), loaded.as_ref().map(|l| &l.cal));
    out.spec_origin = if board.is_some() && run.board_toml.is_none() {
        origin.replace(
            "the simulated board file",
            "the simulated default board (no board file)",
        )
    } else {
        origin
    };
    if let Some(b) = &board {
        out.not_covered = not_covered(b, loaded.is_some());
    }
    let Some(spec) = spec else {
        return Ok(());
    };
    out.spec = rows(&spec, board.is_some(), loaded.is_some());
    let model = spec.validate()?;
    out.budget = model.predict(series.points.iter().map(|p| &p.analytic.psi));
    Ok(())
}

/// The simulated board of a recording: its stored board file, else the
/// default board of a `mock` source; `None` for hardware.
fn board_of(run: &RunMeta) -> Result<Option<BoardModel>> {
    if let Some(text) = &run.board_toml {
        return Ok(Some(BoardModel::from_toml_str(text).map_err(|e| {
            anyhow::anyhow!("the recording's board file: {e}")
        })?));
    }
    Ok(run
        .source
        .as_deref()
        .is_some_and(|s| s.starts_with("mock"))
        .then(BoardModel::default))
}

/// Standard deviation of one count's rounding, m/s²: `LSB/√12`.
fn quantisation_std_mps2() -> f64 {
    estimator::G_MPS2 / acc8r_proto::icd::NOMINAL_LSB_PER_G / 12f64.sqrt()
}

/// Output noise of a simulated channel, m/s²: anti-alias-filtered white
/// noise, the extra white noise after sampling and the quantisation.
fn channel_noise_std_mps2(b: &BoardModel, i: usize) -> f64 {
    let filtered = b.output_noise_std_mps2(i).unwrap_or(0.0);
    let white = b.channels[i].white_std_mps2;
    (filtered * filtered + white * white + quantisation_std_mps2().powi(2)).sqrt()
}

/// The error specification the recording implies, and its origin in words.
pub fn spec_of(
    board: Option<&BoardModel>,
    cal: Option<&calib::Calibration>,
) -> (Option<ErrorSpec>, String) {
    let mut spec = ErrorSpec::default();
    match (board, cal) {
        (None, None) => (
            None,
            "none: a recording from hardware without a calibration gives no error specification (`rig budget --spec` takes one)".into(),
        ),
        (Some(b), None) => {
            for (i, ch) in b.channels.iter().enumerate() {
                spec.channels.insert(
                    SOURCE_NAMES[i].into(),
                    SourceSpec {
                        mean: ch.bias_mps2,
                        std: channel_noise_std_mps2(b, i),
                    },
                );
            }
            for (j, s) in b.sites.iter().enumerate() {
                spec.sites.insert(
                    SOURCE_NAMES[8 + j].into(),
                    SourceSpec {
                        mean: s.distance_error_m,
                        std: 0.0,
                    },
                );
            }
            (
                Some(spec),
                "the simulated board file, no calibration: channel bias (mean) and output noise (std), site distance error (mean)".into(),
            )
        }
        (b, Some(c)) => {
            for (i, ch) in c.channels.to_array().iter().enumerate() {
                let noise = b.map_or(0.0, |b| channel_noise_std_mps2(b, i));
                spec.channels.insert(
                    SOURCE_NAMES[i].into(),
                    SourceSpec {
                        mean: 0.0,
                        std: (ch.bias_sigma_mps2.powi(2) + noise * noise).sqrt(),
                    },
                );
            }
            for (j, s) in c.sites.to_array().iter().enumerate() {
                spec.sites.insert(
                    SOURCE_NAMES[8 + j].into(),
                    SourceSpec {
                        mean: 0.0,
                        std: s.distance_sigma_m,
                    },
                );
            }
            (
                Some(spec),
                if b.is_some() {
                    "the calibration's uncertainties (σ of each bias and distance it corrected) with the simulated board's output noise"
                } else {
                    "the calibration's uncertainties (σ of each bias and distance it corrected); sensor noise not included (no board file)"
                }
                .into(),
            )
        }
    }
}

fn rows(spec: &ErrorSpec, board: bool, cal: bool) -> Vec<SpecRow> {
    let from_ch = match (board, cal) {
        (_, false) => "board bias; output noise",
        (true, true) => "calibration σ of the bias ⊕ board output noise",
        (false, true) => "calibration σ of the bias",
    };
    let from_site = if cal {
        "calibration σ of the distance"
    } else {
        "board distance error"
    };
    let mut out = Vec::new();
    for (k, s) in &spec.channels {
        out.push(SpecRow {
            source: k.clone(),
            mean: s.mean,
            std: s.std,
            unit: "m/s²".into(),
            from: from_ch.into(),
        });
    }
    for (k, s) in &spec.sites {
        out.push(SpecRow {
            source: k.clone(),
            mean: s.mean,
            std: s.std,
            unit: "m".into(),
            from: from_site.into(),
        });
    }
    out
}

/// The simulated board's errors outside eq. 9's additive model (or, with
/// a calibration, not described by its σ), named for the report.
fn not_covered(b: &BoardModel, calibrated: bool) -> Vec<String> {
    let mut out = Vec::new();
    let mut any = |what: &str, keys: Vec<String>| {
        if !keys.is_empty() {
            out.push(format!("{what}: {}", keys.join(", ")));
        }
    };
    let ch = |f: &dyn Fn(&sim::board::ChannelModel) -> bool| -> Vec<String> {
        b.channels
            .iter()
            .enumerate()
            .filter(|(_, c)| f(c))
            .map(|(i, _)| SOURCE_NAMES[i].to_string())
            .collect()
    };
    let site = |f: &dyn Fn(&sim::board::SiteModel) -> bool| -> Vec<String> {
        b.sites
            .iter()
            .enumerate()
            .filter(|(_, s)| f(s))
            .map(|(j, _)| SOURCE_NAMES[8 + j].to_string())
            .collect()
    };
    if !calibrated {
        any("gain ≠ 1 (multiplicative)", ch(&|c| c.gain != 1.0));
        any("misalignment", ch(&|c| c.misalignment_rad != 0.0));
        any(
            "site offset off the centre line",
            site(&|s| s.offset_m != 0.0),
        );
    }
    any(
        "bias random walk",
        ch(&|c| c.bias_random_walk_mps2_rts != 0.0),
    );
    any("stuck channel", ch(&|c| c.stuck_at_counts.is_some()));
    any(
        "site vibration or impact bursts",
        site(&|s| s.vibration_amplitude_m != 0.0 || s.burst_amplitude_m != 0.0),
    );
    if !(b.out_of_plane.upper.is_planar() && b.out_of_plane.lower.is_planar()) {
        out.push("out-of-plane motion of the bars".into());
    }
    if b.adc.channel_skew_s != 0.0 {
        out.push("ADC channel skew".into());
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample_event(i: u64) -> Vec<u8> {
        serde_json::to_vec(&serde_json::json!({
            "seq": i, "board_time_us": i * 500,
            "counts": [0, 0, 4096, 4096, 0, 0, 4096, 4096],
            "resolver": 0, "flags": 0
        }))
        .unwrap()
    }

    #[test]
    fn collector_keeps_a_uniform_thinning_in_bounded_memory() {
        let mut c = Collector::default();
        let n = 5 * MAX_SAMPLES as u64 + 3;
        for i in 0..n {
            let d = sample_event(i);
            c.see(&Event::Message {
                topic: TOPIC_SAMPLE,
                data: &d,
                number: i,
                offset: 0,
                log_time_ns: 0,
                channel_id: 1,
            });
        }
        assert_eq!(c.seen, n);
        // 5·M samples: thinned twice (at 2·M and again), every 4th kept.
        assert_eq!(c.every, 4);
        assert_eq!(c.kept.len() as u64, n.div_ceil(4));
        assert!(c.kept.len() >= MAX_SAMPLES && c.kept.len() < 2 * MAX_SAMPLES);
        assert!(c
            .kept
            .iter()
            .enumerate()
            .all(|(k, r)| r.seq == 4 * k as u64));
    }

    #[test]
    fn board_spec_is_bias_noise_and_distance_error() {
        let mut b = BoardModel::default();
        b.channels[2].bias_mps2 = 0.05;
        b.sites[1].distance_error_m = -2e-3;
        let (spec, origin) = spec_of(Some(&b), None);
        let spec = spec.unwrap();
        assert!(origin.contains("board"));
        assert_eq!(spec.channels["a3"].mean, 0.05);
        assert_eq!(spec.sites["s2"].mean, -2e-3);
        // Noise: density·√(ENBW) with ENBW = fc·(π/4)/sin(π/4), ⊕ LSB/√12.
        let fc = b.anti_alias_cutoff_hz;
        let enbw = fc * std::f64::consts::FRAC_PI_4 / std::f64::consts::FRAC_PI_4.sin();
        let dens = b.channels[0].noise_density_mps2_rthz;
        let lsb = 9.80665 / 4096.0;
        let want = ((dens * dens * enbw) + lsb * lsb / 12.0).sqrt();
        assert!((spec.channels["a1"].std - want).abs() < 1e-12 * want);
        assert_eq!(spec_of(None, None).0, None);
    }
}
