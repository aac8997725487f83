//! `rig characterise FILE.mcap [--spec DATASHEET.toml] [--json FILE]
//! [--report DIR]`: is each channel as quiet and as stable as its datasheet
//! says, and is the sample clock steady? From a recording of the rig at rest
//! (docs/characterisation.md).
//!
//! The recording is read as a stream ([`recording::stream_recording`]) and
//! every sample goes straight into the [`characterise`] crate's analysers,
//! so an hour at 2 kHz takes the same memory as a minute (under 0.4 MiB per
//! channel plus one MCAP chunk). Per channel: mean, standard deviation,
//! offset from the reading expected at rest, noise density (Welch) over a
//! band, the overlapping Allan deviation with its intervals, bias
//! instability, the white-noise and rate-random-walk coefficients, and the
//! stuck, saturated and noisier-than-siblings flags; a verdict against the
//! datasheet ([`Datasheet`]). The resolver: its noise, the steps seen, its
//! fault flags. Timing: board-time jitter, missing samples, host receive
//! jitter, the board clock against the host's in ppm. Decode problems and
//! STATUS errors are counted.
//!
//! Outcome: a channel or the clock outside the datasheet, or a channel
//! flagged, is [`Outcome::AccuracyFailed`] (exit 3); a truncated recording
//! (with `--recover`) or more than [`Limits::DEFAULT`]'s lost fraction of
//! samples missing is [`Outcome::DataQualityFailed`] (exit 4), judged first.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Read;
use std::path::{Path, PathBuf};

use acc8r_proto::icd::flags;
use anyhow::{anyhow, bail, Result};
use characterise::{
    noisier_than_siblings, ChannelAnalyser, ChannelConfig, ChannelFigures, Timing, TimingFigures,
};
use estimator::{Geometry, PendulumState, G_MPS2, N_CHANNELS};
use serde::Deserialize;
use serde_json::{json, Value};

use crate::cli::CharacteriseArgs;
use crate::output::{self, Named};
use crate::recording::{self, RunMeta, SampleMsg, Streamed, META_RUN};
use crate::svg::{Axis, Plot, Series};
use crate::verdict::{Limits, Outcome};

/// m/s² per µg.
const MPS2_PER_UG: f64 = G_MPS2 * 1e-6;

/// A board's datasheet: the limits each channel and the clock are judged
/// against, and how the figures are made. Every key optional; unknown keys
/// refused. Example: `fixtures/datasheets/default.toml`.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Datasheet {
    /// What the datasheet is of.
    #[serde(default)]
    pub name: Option<String>,
    /// Per-channel limits.
    #[serde(default)]
    pub channels: ChannelLimits,
    /// Clock limits.
    #[serde(default)]
    pub clock: ClockLimits,
    /// How the figures are made.
    #[serde(default)]
    pub analysis: AnalysisSettings,
}

/// `[channels]`: the most each channel may show.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChannelLimits {
    /// Noise density over the band, µg/√Hz.
    pub noise_density_ug_rthz: Option<f64>,
    /// Bias instability (Allan floor / 0.664), µg.
    pub bias_instability_ug: Option<f64>,
    /// Rate random walk, µg/√s.
    pub random_walk_ug_rts: Option<f64>,
    /// |mean − the reading expected at rest|, mg.
    pub offset_mg: Option<f64>,
}

/// `[clock]`: the most the sample clock may show.
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ClockLimits {
    /// |board clock against host clock|, ppm.
    pub drift_ppm: Option<f64>,
    /// Board-time increment jitter (standard deviation), µs.
    pub jitter_us: Option<f64>,
}

/// `[analysis]`: how the figures are made (defaults in brackets).
#[derive(Debug, Clone, Copy, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalysisSettings {
    /// Band of the noise density, Hz (`[1, 10]`).
    pub band_hz: Option<[f64; 2]>,
    /// Welch segment, s (`2^⌈log2 4fs⌉` samples).
    pub segment_s: Option<f64>,
    /// Shortest τ of the noise-term fit, s (0.1).
    pub fit_tau_min_s: Option<f64>,
    /// One raw value for this long marks a channel stuck, s (1).
    pub stuck_run_s: Option<f64>,
    /// A channel noisier than this many times its siblings' median is
    /// flagged (3).
    pub sibling_factor: Option<f64>,
}

/// Default factor over the siblings' median noise density that flags a channel.
pub const DEFAULT_SIBLING_FACTOR: f64 = 3.0;

impl Datasheet {
    /// Parses a datasheet; `origin` names it in errors (with the line and
    /// key for TOML errors and unknown keys, the key for a bad value).
    pub fn parse(text: &str, origin: &str) -> Result<Self> {
        let d: Self = toml::from_str(text).map_err(|e| anyhow!("datasheet {origin}: {e}"))?;
        let c = &d.channels;
        let a = &d.analysis;
        let positive = [
            ("channels.noise_density_ug_rthz", c.noise_density_ug_rthz),
            ("channels.bias_instability_ug", c.bias_instability_ug),
            ("channels.random_walk_ug_rts", c.random_walk_ug_rts),
            ("channels.offset_mg", c.offset_mg),
            ("clock.drift_ppm", d.clock.drift_ppm),
            ("clock.jitter_us", d.clock.jitter_us),
            ("analysis.segment_s", a.segment_s),
            ("analysis.fit_tau_min_s", a.fit_tau_min_s),
            ("analysis.stuck_run_s", a.stuck_run_s),
            ("analysis.sibling_factor", a.sibling_factor),
        ];
        for (key, v) in positive {
            if let Some(v) = v {
                if !(v.is_finite() && v > 0.0) {
                    bail!("datasheet {origin}: {key} = {v}: must be a finite number greater than zero");
                }
            }
        }
        if let Some([lo, hi]) = a.band_hz {
            if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && hi > lo) {
                bail!("datasheet {origin}: analysis.band_hz = [{lo}, {hi}]: must be two frequencies, 0 < low < high");
            }
        }
        Ok(d)
    }

    /// Reads and parses a datasheet file.
    pub fn load(path: &Path) -> Result<Self> {
        let name = path.display().to_string();
        let text = std::fs::read_to_string(path)
            .map_err(|e| anyhow!("cannot read datasheet {name}: {}", output::io_cause(&e)))?;
        Self::parse(&text, &name)
    }

    /// The analysis configuration at `fs_hz`; a band at or above Nyquist is
    /// an error.
    pub fn channel_config(&self, fs_hz: f64) -> Result<ChannelConfig> {
        let mut c = ChannelConfig::new(fs_hz);
        let a = &self.analysis;
        if let Some([lo, hi]) = a.band_hz {
            c.band_hz = (lo, hi);
        }
        if c.band_hz.1 >= fs_hz / 2.0 {
            bail!(
                "noise band {}–{} Hz reaches the Nyquist frequency {} Hz of a {fs_hz} Hz recording: set analysis.band_hz lower",
                c.band_hz.0,
                c.band_hz.1,
                fs_hz / 2.0
            );
        }
        if let Some(s) = a.segment_s {
            c.segment_len = ((s * fs_hz).round() as usize).max(16);
        }
        if let Some(t) = a.fit_tau_min_s {
            c.fit_tau_min_s = t;
        }
        if let Some(s) = a.stuck_run_s {
            c.stuck_run_samples = ((s * fs_hz).round() as u64).max(2);
        }
        Ok(c)
    }
}

/// The resolver at rest: its noise, the steps it took, its fault flags.
#[derive(Debug, Clone, Default)]
struct ResolverStats {
    first: Option<u16>,
    moments: characterise::Moments,
    seen: Vec<u64>,
    gcd: u32,
    min_step: Option<u32>,
    last: Option<u16>,
    los: u64,
    dos: u64,
    lot: u64,
}

fn gcd(a: u32, b: u32) -> u32 {
    if b == 0 {
        a
    } else {
        gcd(b, a % b)
    }
}

impl ResolverStats {
    fn new() -> Self {
        Self {
            moments: characterise::Moments::new(),
            seen: vec![0; 1024],
            ..Self::default()
        }
    }

    fn push(&mut self, counts: u16, sample_flags: u16) {
        let first = *self.first.get_or_insert(counts);
        // Signed distance from the first reading, wrapped to half a turn.
        let d = i32::from(counts.wrapping_sub(first) as i16);
        self.moments
            .push(f64::from(d) * std::f64::consts::TAU / 65536.0);
        self.seen[usize::from(counts) / 64] |= 1 << (counts % 64);
        self.gcd = gcd(self.gcd, d.unsigned_abs());
        if let Some(last) = self.last {
            let step = u32::from((counts.wrapping_sub(last) as i16).unsigned_abs());
            if step > 0 {
                self.min_step = Some(self.min_step.map_or(step, |m| m.min(step)));
            }
        }
        self.last = Some(counts);
        self.los += u64::from(sample_flags & flags::LOS != 0);
        self.dos += u64::from(sample_flags & flags::DOS != 0);
        self.lot += u64::from(sample_flags & flags::LOT != 0);
    }

    /// The summary's resolver line.
    fn line(&self) -> String {
        let res = self.json();
        let step = match self.min_step {
            Some(c) => format!("smallest step {c} counts"),
            None if self.first.is_none() => "no reading".into(),
            None => "no step (every reading the same)".into(),
        };
        format!(
            "resolver: std {} counts, {} distinct readings, {step}, faults {}\n",
            res["std_counts"], res["distinct_counts"], res["faults"]
        )
    }

    fn json(&self) -> Value {
        let distinct: u32 = self.seen.iter().map(|w| w.count_ones()).sum();
        // The finest step seen says the resolution at least: steps of 2^k
        // counts (of 65536 per turn) mean 16 − k bits or fewer.
        let bits_seen = (self.gcd > 0).then(|| 16 - self.gcd.trailing_zeros().min(16));
        json!({
            "mean_deg": self.first.map(|f| f64::from(f) / 65536.0 * 360.0 + self.moments.mean().to_degrees()),
            "std_deg": finite(self.moments.std().to_degrees()),
            "std_counts": finite(self.moments.std() / std::f64::consts::TAU * 65536.0),
            "span_counts": finite((self.moments.max - self.moments.min) / std::f64::consts::TAU * 65536.0),
            "distinct_counts": distinct,
            "smallest_step_counts": self.min_step,
            "resolution_bits_seen": bits_seen,
            "faults": {"loss_of_signal": self.los, "degradation_of_signal": self.dos, "loss_of_tracking": self.lot},
        })
    }
}

/// `NaN`/∞ as JSON null.
fn finite(v: f64) -> Value {
    if v.is_finite() {
        json!(v)
    } else {
        Value::Null
    }
}

/// Everything found in a recording, before judging.
#[derive(Debug)]
pub struct Characterisation {
    /// The input's name.
    pub name: String,
    /// Sample rate used, Hz, and where it came from.
    pub fs_hz: f64,
    /// `rig.run` or `board time`.
    pub fs_origin: &'static str,
    /// The analysis configuration.
    pub config: ChannelConfig,
    /// Per channel.
    pub channels: Vec<ChannelFigures>,
    /// The reading each channel should have at rest, m/s².
    pub expected_mps2: [f64; N_CHANNELS],
    /// The clock.
    pub timing: TimingFigures,
    resolver: ResolverStats,
    /// Decode problems by `layer/kind`, summed counts.
    pub problems: BTreeMap<String, u64>,
    /// STATUS messages and the largest board error count among them.
    pub status: (u64, u64),
    /// Set when a truncated file was used (`--recover`).
    pub truncated: Option<String>,
    /// The recording's source, if it says.
    pub source: Option<String>,
    /// Memory the analysers held at most, bytes.
    pub analyser_bytes: usize,
}

/// The streaming state while reading.
struct Reader<'a> {
    datasheet: &'a Datasheet,
    fs_hz: Option<(f64, &'static str)>,
    pending: Vec<SampleMsg>,
    analysers: Option<(Vec<ChannelAnalyser>, Timing, ChannelConfig)>,
    resolver: ResolverStats,
    problems: BTreeMap<String, u64>,
    status: (u64, u64),
    source: Option<String>,
    name: &'a str,
}

/// Samples looked at to estimate the rate when the recording does not say it.
const RATE_PROBE: usize = 256;

impl Reader<'_> {
    fn start(&mut self, fs_hz: f64) -> Result<()> {
        let config = self.datasheet.channel_config(fs_hz)?;
        let mut planner = realfft_planner();
        let analysers = (0..N_CHANNELS)
            .map(|_| ChannelAnalyser::with_planner(&config, &mut planner))
            .collect();
        self.analysers = Some((analysers, Timing::new(fs_hz), config));
        for m in std::mem::take(&mut self.pending) {
            self.feed(&m);
        }
        Ok(())
    }

    fn feed(&mut self, m: &SampleMsg) {
        let Some((analysers, timing, _)) = self.analysers.as_mut() else {
            return;
        };
        let raw = m.raw();
        let accel = raw.to_accel_nominal();
        for (i, a) in analysers.iter_mut().enumerate() {
            let c = raw.counts[i];
            let rail = c == i16::MIN || c == i16::MAX || accel.overrange & (1 << i) != 0;
            a.push(accel.accel_mps2[i], i64::from(c), rail);
        }
        timing.push(m.seq, m.board_time_us, m.host_time_ns);
        self.resolver.push(raw.resolver, raw.flags);
    }

    fn sample(&mut self, m: SampleMsg) -> Result<()> {
        if self.analysers.is_some() {
            self.feed(&m);
            return Ok(());
        }
        self.pending.push(m);
        if let Some((fs, _)) = self.fs_hz {
            return self.start(fs);
        }
        if self.pending.len() >= RATE_PROBE {
            self.start_from_board_time()?;
        }
        Ok(())
    }

    fn start_from_board_time(&mut self) -> Result<()> {
        let mut steps: Vec<f64> = self
            .pending
            .windows(2)
            .filter(|w| w[1].seq == w[0].seq + 1 && w[1].board_time_us > w[0].board_time_us)
            .map(|w| (w[1].board_time_us - w[0].board_time_us) as f64)
            .collect();
        if steps.is_empty() {
            bail!(
                "{}: the recording does not say its sample rate and its samples' board times do not give it",
                self.name
            );
        }
        steps.sort_by(f64::total_cmp);
        let fs = 1e6 / steps[steps.len() / 2];
        self.fs_hz = Some((fs, "board time"));
        self.start(fs)
    }
}

fn realfft_planner() -> characterise::FftPlanner {
    characterise::FftPlanner::new()
}

/// Characterises the recording read from `reader` (named `name`).
pub fn characterise_stream(
    reader: impl Read,
    name: &str,
    datasheet: &Datasheet,
    recover: bool,
) -> Result<Characterisation> {
    let mut r = Reader {
        datasheet,
        fs_hz: None,
        pending: Vec::new(),
        analysers: None,
        resolver: ResolverStats::new(),
        problems: BTreeMap::new(),
        status: (0, 0),
        source: None,
        name,
    };
    let end = recording::stream_recording(reader, name, recover, |item| {
        match item {
            Streamed::Metadata(meta_name, entries) if meta_name == META_RUN => {
                let run = RunMeta::from_metadata(entries, name)?;
                r.source = run.source.clone();
                if r.fs_hz.is_none() {
                    if let Some(fs) = run.source_info.and_then(|i| i.sample_rate_hz) {
                        if fs.is_finite() && fs > 0.0 {
                            r.fs_hz = Some((fs, "rig.run"));
                        }
                    }
                }
            }
            Streamed::Metadata(..) => {}
            Streamed::Sample(_, m) => r.sample(m)?,
            Streamed::Problem(_, p) => {
                *r.problems
                    .entry(format!("{}/{}", p.layer, p.kind))
                    .or_default() += p.count;
            }
            Streamed::Status(_, s) => {
                r.status.0 += 1;
                r.status.1 = r.status.1.max(u64::from(s.error_count));
            }
        }
        Ok(())
    })?;
    if r.analysers.is_none() {
        if r.pending.len() < 2 {
            bail!("{name}: the recording holds fewer than two samples: nothing to characterise");
        }
        match r.fs_hz {
            Some((fs, _)) => r.start(fs)?,
            None => r.start_from_board_time()?,
        }
    }
    let (fs_hz, fs_origin) = r.fs_hz.unwrap_or((f64::NAN, "unknown"));
    let Some((analysers, timing, config)) = r.analysers else {
        bail!("{name}: no samples");
    };
    let expected_mps2 =
        estimator::forward::ideal_channels(&Geometry::nominal(), &PendulumState::default());
    let analyser_bytes = analysers.iter().map(ChannelAnalyser::memory_bytes).sum();
    Ok(Characterisation {
        name: name.to_owned(),
        fs_hz,
        fs_origin,
        config,
        channels: analysers.iter().map(ChannelAnalyser::finish).collect(),
        expected_mps2,
        timing: timing.figures(),
        resolver: r.resolver,
        problems: r.problems,
        status: r.status,
        truncated: end.truncated,
        source: r.source,
        analyser_bytes,
    })
}

/// One channel judged.
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelVerdict {
    /// Noisier than the siblings.
    pub noisier_than_siblings: bool,
    /// Why it fails; empty: it passes.
    pub reasons: Vec<String>,
}

impl Characterisation {
    /// Noise density of channel `i`, µg/√Hz.
    pub fn density_ug(&self, i: usize) -> Option<f64> {
        self.channels[i].band.map(|b| b.density_rthz / MPS2_PER_UG)
    }

    /// Each channel judged against `sheet` and its siblings.
    pub fn judge(&self, sheet: &Datasheet) -> Vec<ChannelVerdict> {
        let densities: Vec<Option<f64>> = (0..N_CHANNELS)
            .map(|i| self.density_ug(i).filter(|_| !self.channels[i].stuck))
            .collect();
        let factor = sheet
            .analysis
            .sibling_factor
            .unwrap_or(DEFAULT_SIBLING_FACTOR);
        let noisy = noisier_than_siblings(&densities, factor);
        let lim = &sheet.channels;
        (0..N_CHANNELS)
            .map(|i| {
                let f = &self.channels[i];
                let mut reasons = Vec::new();
                if f.stuck {
                    reasons.push(format!(
                        "stuck: {:.2} s of one reading ({} counts)",
                        f.longest_run as f64 / self.fs_hz,
                        f.longest_run_value.unwrap_or(0)
                    ));
                }
                if f.at_rail > 0 {
                    reasons.push(format!("saturated: {} samples at a rail", f.at_rail));
                }
                if noisy[i] {
                    reasons.push(format!(
                        "noisier than its siblings: {:.1} µg/√Hz, more than {factor}× their median",
                        densities[i].unwrap_or(f64::NAN)
                    ));
                }
                let mut over = |what: &str, value: Option<f64>, limit: Option<f64>, unit: &str| {
                    if let (Some(v), Some(l)) = (value, limit) {
                        if v > l {
                            reasons.push(format!(
                                "{what} {v:.2} {unit} above the datasheet's {l} {unit}"
                            ));
                        }
                    }
                };
                over(
                    "noise density",
                    self.density_ug(i),
                    lim.noise_density_ug_rthz,
                    "µg/√Hz",
                );
                over(
                    "bias instability",
                    f.floor.map(|b| b.bias_instability / MPS2_PER_UG),
                    lim.bias_instability_ug,
                    "µg",
                );
                over(
                    "rate random walk",
                    f.fit.map(|n| n.random_walk_k / MPS2_PER_UG),
                    lim.random_walk_ug_rts,
                    "µg/√s",
                );
                over(
                    "offset",
                    Some(((f.mean - self.expected_mps2[i]) / MPS2_PER_UG * 1e-3).abs()),
                    lim.offset_mg,
                    "mg",
                );
                ChannelVerdict {
                    noisier_than_siblings: noisy[i],
                    reasons,
                }
            })
            .collect()
    }

    /// Why the clock fails the datasheet; empty: it passes.
    pub fn judge_clock(&self, sheet: &Datasheet) -> Vec<String> {
        let mut out = Vec::new();
        if let (Some(d), Some(l)) = (self.timing.drift_ppm, sheet.clock.drift_ppm) {
            if d.abs() > l {
                out.push(format!("drift {d:.2} ppm beyond the datasheet's ±{l} ppm"));
            }
        }
        if let Some(l) = sheet.clock.jitter_us {
            if self.timing.board_jitter_us > l {
                out.push(format!(
                    "board-time jitter {:.3} µs above the datasheet's {l} µs",
                    self.timing.board_jitter_us
                ));
            }
        }
        out
    }

    /// Why the data cannot be trusted; empty: it can.
    pub fn data_quality(&self) -> Vec<String> {
        let mut out = Vec::new();
        if let Some(t) = &self.truncated {
            out.push(t.clone());
        }
        let t = &self.timing;
        let expected = t.samples + t.missing_samples;
        let lost = t.missing_samples as f64 / expected.max(1) as f64;
        if lost > Limits::DEFAULT.max_lost_fraction {
            out.push(format!(
                "{} samples missing ({:.3} % of {expected}), more than {} %",
                t.missing_samples,
                100.0 * lost,
                100.0 * Limits::DEFAULT.max_lost_fraction
            ));
        }
        out
    }

    /// The JSON report (module docs; docs/characterisation.md lists the keys).
    pub fn to_json(&self, sheet: &Datasheet, spec_origin: Option<&str>) -> Value {
        let verdicts = self.judge(sheet);
        let clock_reasons = self.judge_clock(sheet);
        let quality = self.data_quality();
        let ug = |v: f64| finite(v / MPS2_PER_UG);
        let mut root = serde_json::Map::new();
        root.insert("input".into(), json!(self.name));
        root.insert("source".into(), json!(self.source));
        root.insert("spec".into(), json!(spec_origin));
        root.insert("spec_name".into(), json!(sheet.name));
        root.insert("fs_hz".into(), json!(self.fs_hz));
        root.insert("fs_from".into(), json!(self.fs_origin));
        root.insert("samples".into(), json!(self.timing.samples));
        root.insert("duration_s".into(), json!(self.timing.span_s));
        root.insert(
            "noise_band_hz".into(),
            json!([self.config.band_hz.0, self.config.band_hz.1]),
        );
        root.insert(
            "welch_segment_samples".into(),
            json!(self.config.segment_len),
        );
        root.insert("fit_tau_min_s".into(), json!(self.config.fit_tau_min_s));
        for (i, (f, v)) in self.channels.iter().zip(&verdicts).enumerate() {
            let band = f.band;
            let adev: Vec<Value> = f
                .allan
                .iter()
                .map(|p| {
                    json!({"tau_s": p.tau_s, "adev_ug": ug(p.adev), "lo_ug": ug(p.adev_lo),
                           "hi_ug": ug(p.adev_hi), "edf": p.edf, "noise": p.noise})
                })
                .collect();
            let fit = f.fit;
            let entry = json!({
                "mean_mps2": finite(f.mean),
                "mean_counts": finite(f.mean / G_MPS2 * acc8r_proto::icd::NOMINAL_LSB_PER_G),
                "expected_mps2": self.expected_mps2[i],
                "offset_mg": finite((f.mean - self.expected_mps2[i]) / MPS2_PER_UG * 1e-3),
                "std_ug": ug(f.std),
                "min_mps2": finite(f.min),
                "max_mps2": finite(f.max),
                "noise_density_ug_rthz": band.map(|b| b.density_rthz / MPS2_PER_UG),
                "noise_band_used_hz": band.map(|b| [b.lo_hz, b.hi_hz]),
                "noise_band_bins": band.map(|b| b.bins),
                "welch_segments": f.psd.segments,
                "bias_instability_ug": f.floor.map(|b| b.bias_instability / MPS2_PER_UG),
                "allan_floor_ug": f.floor.map(|b| b.adev_min / MPS2_PER_UG),
                "allan_floor_tau_s": f.floor.map(|b| b.tau_s),
                "allan_floor_reached": f.floor.map(|b| !b.at_longest_tau),
                "random_walk": fit.map(|n| json!({"ug_rts": n.random_walk_k / MPS2_PER_UG,
                                                  "mps2_rts": n.random_walk_k})),
                "white_noise_ug_rthz": fit.map(|n| n.white_density_one_sided() / MPS2_PER_UG),
                "velocity_random_walk_mps_rts": fit.map(|n| n.white_n),
                "rate_random_walk_mps2_rts": fit.map(|n| n.random_walk_k),
                "fit_tau_s": fit.map(|n| [n.tau_lo_s, n.tau_hi_s]),
                "stuck": f.stuck,
                "longest_run_s": f.longest_run as f64 / self.fs_hz,
                "saturated": f.at_rail > 0,
                "at_rail_samples": f.at_rail,
                "noisier_than_siblings": v.noisier_than_siblings,
                "verdict": if v.reasons.is_empty() { "pass" } else { "fail" },
                "reasons": v.reasons,
                "adev": adev,
            });
            root.insert(format!("a{}", i + 1), entry);
        }
        let t = &self.timing;
        root.insert(
            "clock".into(),
            json!({
                "drift_ppm": t.drift_ppm,
                "jitter_us": t.board_jitter_us,
                "nominal_period_us": t.nominal_period_us,
                "board_period_mean_us": finite(t.board_period_mean_us),
                "board_max_deviation_us": t.board_max_deviation_us,
                "missing_samples": t.missing_samples,
                "out_of_order": t.out_of_order,
                "host_samples": t.host_samples,
                "host_period_mean_us": t.host_period_mean_us,
                "host_jitter_us": t.host_jitter_us,
                "verdict": if clock_reasons.is_empty() { "pass" } else { "fail" },
                "reasons": clock_reasons,
            }),
        );
        root.insert("resolver".into(), self.resolver.json());
        root.insert(
            "faults".into(),
            json!({"decode_problems": self.problems, "status_messages": self.status.0,
                   "status_max_error_count": self.status.1}),
        );
        root.insert("data_quality".into(), json!(quality));
        root.insert("truncated".into(), json!(self.truncated));
        root.insert("analyser_memory_bytes".into(), json!(self.analyser_bytes));
        let fails = verdicts.iter().any(|v| !v.reasons.is_empty()) || !clock_reasons.is_empty();
        let verdict = if !quality.is_empty() {
            "data_quality"
        } else if fails {
            "fail"
        } else {
            "pass"
        };
        root.insert("verdict".into(), json!(verdict));
        Value::Object(root)
    }

    /// The outcome: data quality first, then the datasheet.
    pub fn outcome(&self, sheet: &Datasheet) -> Outcome {
        if !self.data_quality().is_empty() {
            Outcome::DataQualityFailed
        } else if self.judge(sheet).iter().any(|v| !v.reasons.is_empty())
            || !self.judge_clock(sheet).is_empty()
        {
            Outcome::AccuracyFailed
        } else {
            Outcome::Ok
        }
    }

    /// The human report.
    pub fn human(&self, sheet: &Datasheet) -> String {
        let v = self.judge(sheet);
        let t = &self.timing;
        let mut s = format!(
            "rig characterise: {} — {} samples, {:.1} s at {} Hz ({}); noise band {}–{} Hz\n",
            self.name,
            t.samples,
            t.span_s,
            self.fs_hz,
            self.fs_origin,
            self.config.band_hz.0,
            self.config.band_hz.1
        );
        s += "chan   mean m/s²  offset mg  std µg  noise µg/√Hz  bias inst µg (τ s)  RRW µg/√s  verdict\n";
        for (i, (f, v)) in self.channels.iter().zip(&v).enumerate() {
            let nd = self.density_ug(i).map_or("-".into(), |d| format!("{d:.2}"));
            let bi = f.floor.map_or("-".into(), |b| {
                format!(
                    "{:.2} ({}{})",
                    b.bias_instability / MPS2_PER_UG,
                    b.tau_s,
                    if b.at_longest_tau {
                        ", not reached"
                    } else {
                        ""
                    }
                )
            });
            let rrw = f.fit.map_or("-".into(), |n| {
                format!("{:.2}", n.random_walk_k / MPS2_PER_UG)
            });
            s += &format!(
                "a{}  {:>11.5}  {:>9.2}  {:>6.1}  {:>12}  {:>18}  {:>9}  {}\n",
                i + 1,
                f.mean,
                (f.mean - self.expected_mps2[i]) / MPS2_PER_UG * 1e-3,
                f.std / MPS2_PER_UG,
                nd,
                bi,
                rrw,
                if v.reasons.is_empty() {
                    "pass".to_string()
                } else {
                    format!("FAIL: {}", v.reasons.join("; "))
                }
            );
        }
        let host = match (t.drift_ppm, t.host_jitter_us) {
            (Some(d), Some(j)) => {
                format!("board clock {d:+.3} ppm against host; host receive jitter {j:.2} µs")
            }
            _ => "no host time: drift not measured".into(),
        };
        s += &format!(
            "clock: period {:.3} µs (nominal {:.3}), jitter {:.3} µs, worst {:.3} µs; {} missing, {} out of order; {host}\n",
            t.board_period_mean_us,
            t.nominal_period_us,
            t.board_jitter_us,
            t.board_max_deviation_us,
            t.missing_samples,
            t.out_of_order
        );
        for r in self.judge_clock(sheet) {
            s += &format!("clock FAIL: {r}\n");
        }
        s += &self.resolver.line();
        if !self.problems.is_empty() {
            s += &format!("decode problems: {:?}\n", self.problems);
        }
        for q in self.data_quality() {
            s += &format!("DATA QUALITY: {q}\n");
        }
        s
    }

    /// The report folder's plots: `psd.svg` and `allan.svg`, as `(file, text)`.
    pub fn plots(&self, sheet: &Datasheet) -> Vec<(&'static str, String)> {
        let mut psd = Plot::new(
            &format!(
                "Noise spectral density (Welch, Hann, {} samples)",
                self.config.segment_len
            ),
            Axis::log("frequency (Hz)"),
            Axis::log("amplitude density (µg/√Hz)"),
        );
        // A stuck channel's spectrum is zero: drawn, it would take the log
        // axis down twenty decades. It is named in the legend only.
        let name = |i: usize, f: &ChannelFigures| {
            if f.stuck {
                format!("a{} (stuck)", i + 1)
            } else {
                format!("a{}", i + 1)
            }
        };
        for (i, f) in self.channels.iter().enumerate() {
            if f.stuck {
                psd = psd.series(Series::line(&name(i, f), Vec::new()));
                continue;
            }
            let pts = f
                .psd
                .freq_hz
                .iter()
                .zip(&f.psd.density)
                .skip(1)
                .map(|(&fr, &p)| (fr, p.sqrt() / MPS2_PER_UG))
                .collect();
            psd = psd.series(Series::line(&format!("a{}", i + 1), pts));
        }
        if let Some(l) = sheet.channels.noise_density_ug_rthz {
            let (lo, hi) = self.config.band_hz;
            psd = psd.series(
                Series::line("datasheet", vec![(lo, l), (hi, l)])
                    .dashed()
                    .color("black"),
            );
        }
        let mut allan = Plot::new(
            "Overlapping Allan deviation (68 % intervals)",
            Axis::log("averaging time τ (s)"),
            Axis::log("Allan deviation σ(τ) (µg)"),
        );
        for (i, f) in self.channels.iter().enumerate() {
            if f.stuck {
                allan = allan.series(Series::line(&name(i, f), Vec::new()));
                continue;
            }
            let pts = f
                .allan
                .iter()
                .map(|p| (p.tau_s, p.adev / MPS2_PER_UG))
                .collect();
            let err = f
                .allan
                .iter()
                .map(|p| (p.adev_lo / MPS2_PER_UG, p.adev_hi / MPS2_PER_UG))
                .collect();
            allan = allan.series(Series::line(&format!("a{}", i + 1), pts).with_errors(err));
        }
        vec![("psd.svg", psd.to_svg()), ("allan.svg", allan.to_svg())]
    }
}

/// Files the report folder gets.
pub const REPORT_FILES: [&str; 4] = [
    "psd.svg",
    "allan.svg",
    "characterisation.json",
    "summary.txt",
];

/// `rig characterise`.
pub fn characterise_cmd(args: &CharacteriseArgs) -> Result<Outcome> {
    let report_files: Vec<PathBuf> = args
        .report
        .iter()
        .flat_map(|d| REPORT_FILES.iter().map(move |f| d.join(f)))
        .collect();
    let mut outputs: Vec<Named<'_>> = Vec::new();
    if let Some(j) = &args.json {
        outputs.push(("--json".into(), j.as_path()));
    }
    for f in &report_files {
        outputs.push(("--report".into(), f.as_path()));
    }
    let mut inputs: Vec<Named<'_>> = vec![("the input".into(), args.input.as_path())];
    if let Some(s) = &args.spec {
        inputs.push(("--spec".into(), s.as_path()));
    }
    output::refuse_same_files(&inputs, &outputs)?;
    let sheet = match &args.spec {
        Some(p) => Datasheet::load(p)?,
        None => Datasheet::default(),
    };
    // Merge note (report branch): main's `input` keeps its opener private;
    // a regular file is read here (a pipe is not, on this branch).
    let name = args.input.display().to_string();
    let file = File::open(&args.input)
        .map_err(|e| anyhow!("cannot open {name}: {}", output::io_cause(&e)))?;
    let c = characterise_stream(
        std::io::BufReader::with_capacity(1 << 20, file),
        &name,
        &sheet,
        args.recover,
    )?;
    let spec_origin = args.spec.as_ref().map(|p| p.display().to_string());
    let json = c.to_json(&sheet, spec_origin.as_deref());
    let text = serde_json::to_string_pretty(&json)? + "\n";
    let human = c.human(&sheet);
    if let Some(j) = &args.json {
        output::write_whole(j, &text)?;
    }
    if let Some(dir) = &args.report {
        std::fs::create_dir_all(dir).map_err(|e| {
            anyhow!(
                "cannot create report folder {}: {}",
                dir.display(),
                output::io_cause(&e)
            )
        })?;
        for (file, svg) in c.plots(&sheet) {
            output::write_whole(&dir.join(file), &svg)?;
        }
        output::write_whole(&dir.join("characterisation.json"), &text)?;
        output::write_whole(&dir.join("summary.txt"), &human)?;
    }
    output::print(&human)?;
    Ok(c.outcome(&sheet))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resolver_line_says_what_is_true_without_a_step() {
        let mut r = ResolverStats::new();
        assert!(r.line().contains("no reading"), "{}", r.line());
        for _ in 0..5 {
            r.push(1000, 0);
        }
        let still = r.line();
        assert!(still.contains("1 distinct readings"), "{still}");
        assert!(
            still.contains("no step (every reading the same)"),
            "{still}"
        );
        assert!(!still.contains("null"), "{still}");
        r.push(1003, 0);
        r.push(1001, 0);
        assert!(r.line().contains("smallest step 2 counts"), "{}", r.line());
    }
}
