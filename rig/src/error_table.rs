//! `rig error-table`: the error table of Willemsen, Frigo & Boom (1991)
//! reproduced on the simulated rig (docs/error-table.md has the table, the
//! settings and the reasoning).
//!
//! Each row breaks one of the estimator's model assumptions through the
//! simulator's board file (built here as TOML and parsed as `--board`
//! would parse it; docs/simulation.md), runs the same motion in process
//! ([`sim::Simulation`]; the default board's noise, seeded by `--seed`),
//! estimates every sample as `rig validate` does ([`pipeline::analyze_raw`])
//! and measures the knee error with the validation's statistics
//! ([`validate()`](crate::validate::validate)).
//!
//! * Reference: the simulator's true ψ, delayed by the anti-alias filter's
//!   known low-frequency delay `√2/ωc` (5.63 ms) — a fixed, physical
//!   compensation, so that no fitted delay can absorb part of an error.
//! * Window: the free swing, from its release to [`MOTION_END_S`]; raw
//!   errors, and after the validation's 5 Hz zero-phase low-pass of both
//!   signals.
//! * Estimator: the defaults with the A4 length check off
//!   (`length_tolerance_mps2 = ∞`), so that the table measures what a
//!   violation costs rather than what the check drops; each row reports the
//!   fraction the default check would refuse.
//! * Differences: the ω²r row is the difference between two estimated runs
//!   (with and without the rotation), and "what a 5 Hz low-pass of the
//!   channels leaves" is measured against the baseline run filtered alike.

use std::collections::BTreeMap;
use std::f64::consts::{FRAC_PI_2, TAU};
use std::fmt::Write as _;

use anyhow::{anyhow, bail, Result};
use estimator::angle::wrap_pi;
use estimator::{
    filtfilt, AccelSample, Butterworth, EstimatorConfig, Geometry, KneeEstimate, KneeEstimator,
    PendulumState, Phase, G_MPS2, N_CHANNELS,
};
use serde::Serialize;
use sim::{BoardModel, FreeSwingParams, MockConfig, Scenario, Simulation};

use crate::cli::ErrorTableArgs;
use crate::pipeline;
use crate::validate::{interp_hermite, validate, Stats, ValidationOptions, DEFAULT_LOWPASS_HZ};
use crate::verdict::Outcome;

/// The motion every row runs: a free swing released from θ1 = 20°, ψ = 45°
/// (knee rates up to about 7 rad/s, as in the swing phase of walking).
pub const RELEASE_THETA1_DEG: f64 = 20.0;
/// Knee angle of the release pose, degrees.
pub const RELEASE_PSI_DEG: f64 = 45.0;
/// Length of each run, s (rest, move, hold, then 8 s of free swing).
pub const RUN_S: f64 = 12.0;
/// The statistics are taken over the free swing from its release (4 s)
/// to this time, s: the last second is left out, where the zero-phase
/// low-passes have no future to look at.
pub const MOTION_END_S: f64 = 11.0;
/// The name of that window.
pub const MOTION_PHASE: &str = "free-swing";
/// First impact (bursts), s, and the time between impacts (a 1 s stride).
const FIRST_IMPACT_S: f64 = 4.5;
const IMPACT_PERIOD_S: f64 = 1.0;

/// How the paper states a figure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum PaperKind {
    /// "± x": the error stays within x (compared with our largest |error|).
    PlusMinus,
    /// "≈ x".
    About,
    /// "< x".
    LessThan,
    /// "x or more".
    AtLeast,
}

impl PaperKind {
    /// Whether `ours` lands within a factor of two of the paper's `paper`,
    /// read as the paper states it: ± and ≈ between `paper/2` and
    /// `2·paper`; "< x" below `2x`; "x or more" at least `x/2`.
    pub fn within_factor_two(self, paper: f64, ours: f64) -> bool {
        match self {
            Self::PlusMinus | Self::About => ours >= paper / 2.0 && ours <= 2.0 * paper,
            Self::LessThan => ours < 2.0 * paper,
            Self::AtLeast => ours >= paper / 2.0,
        }
    }

    fn symbol(self) -> &'static str {
        match self {
            Self::PlusMinus => "±",
            Self::About => "≈",
            Self::LessThan => "<",
            Self::AtLeast => "≥",
        }
    }
}

/// Largest, 95th-percentile and rms |error| of one measure, rad.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Figures {
    /// Largest |error|.
    pub max_abs: f64,
    /// Nearest-rank 95th percentile of |error|.
    pub p95_abs: f64,
    /// Root mean square.
    pub rms: f64,
}

impl From<Stats> for Figures {
    fn from(s: Stats) -> Self {
        Self {
            max_abs: s.max_abs,
            p95_abs: s.p95_abs,
            rms: s.rms,
        }
    }
}

/// The floor every row sits on: the default board, no violation, the same
/// motion and measures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Baseline {
    /// The delay-compensated error, raw, over the motion.
    pub raw: Figures,
    /// The same after the validation's 5 Hz zero-phase low-pass.
    pub lowpass: Figures,
    /// Fraction of the motion's samples the default A4 length check refuses.
    pub a4_refused_fraction: f64,
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// The paper's source of error.
    pub name: String,
    /// The paper's figure, rad.
    pub paper_rad: f64,
    /// How the paper states it.
    pub paper_kind: PaperKind,
    /// The paper's wording.
    pub paper: String,
    /// Our figure, rad (see `ours_measure`).
    pub ours_rad: f64,
    /// What `ours_rad` is.
    pub ours_measure: String,
    /// Whether `ours_rad` lands within a factor of two of the paper's
    /// figure as the paper states it ([`PaperKind::within_factor_two`]).
    pub within_factor_two: bool,
    /// The delay-compensated error, raw, over the motion (for the ω²r row,
    /// the difference the rotation makes).
    pub raw: Figures,
    /// The same after the validation's 5 Hz zero-phase low-pass.
    pub lowpass: Figures,
    /// Further figures of this row, rad (keys say what they are).
    pub extra: BTreeMap<String, f64>,
    /// Fraction of the motion's samples the default A4 length check refuses.
    pub a4_refused_fraction: f64,
    /// The simulation's settings: the board file that ran (TOML).
    pub board: String,
    /// What the settings stand for.
    pub settings: String,
}

/// The whole table.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ErrorTable {
    /// Rows, in the paper's order.
    pub rows: Vec<Row>,
    /// The default board with no violation.
    pub baseline: Baseline,
    /// The motion and how errors are measured.
    pub motion: BTreeMap<String, serde_json::Value>,
    /// Seed of the board's noise.
    pub seed: u64,
}

/// A board file as a TOML table, built key by key.
#[derive(Debug, Clone, Default)]
struct BoardFile(toml::Table);

impl BoardFile {
    fn set(mut self, section: &str, key: &str, value: f64) -> Self {
        let mut table = &mut self.0;
        for part in section.split('.') {
            table = table
                .entry(part)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()))
                .as_table_mut()
                .expect("board sections are tables");
        }
        table.insert(key.to_owned(), toml::Value::Float(value));
        self
    }

    fn merge(mut self, other: &BoardFile) -> Self {
        fn merge_into(dst: &mut toml::Table, src: &toml::Table) {
            for (k, v) in src {
                match (dst.get_mut(k), v) {
                    (Some(toml::Value::Table(d)), toml::Value::Table(s)) => merge_into(d, s),
                    _ => {
                        dst.insert(k.clone(), v.clone());
                    }
                }
            }
        }
        merge_into(&mut self.0, &other.0);
        self
    }

    fn text(&self) -> String {
        toml::to_string(&self.0).unwrap_or_default()
    }

    /// The board model, parsed from the text as `--board` would parse it.
    fn model(&self) -> Result<BoardModel> {
        BoardModel::from_toml_str(&self.text()).map_err(|e| anyhow!("error-table board: {e}"))
    }
}

const SITES: [&str; 4] = ["sites.s1", "sites.s2", "sites.s3", "sites.s4"];

/// Non-rigid mountings: every site vibrates 1 mm at 15 Hz along its bar
/// (phases a quarter period apart), and rings with a 1 mm burst at 25 Hz,
/// peaking 10 ms after each impact, once a second.
fn rigid_body_board() -> BoardFile {
    rigid_body_part(true).merge(&rigid_body_part(false))
}

/// Only the continuous vibration, or only the bursts, of [`rigid_body_board`].
fn rigid_body_part(vibration: bool) -> BoardFile {
    let mut b = BoardFile::default();
    if !vibration {
        b = b
            .set("impacts", "first_s", FIRST_IMPACT_S)
            .set("impacts", "period_s", IMPACT_PERIOD_S);
    }
    for (i, s) in SITES.iter().enumerate() {
        b = if vibration {
            b.set(s, "vibration_amplitude", 1e-3)
                .set(s, "vibration_frequency_hz", 15.0)
                .set(s, "vibration_phase", i as f64 * FRAC_PI_2)
        } else {
            b.set(s, "burst_amplitude", 1e-3)
                .set(s, "burst_frequency_hz", 25.0)
                .set(s, "burst_decay_s", 0.010)
        };
    }
    b
}

/// The knee's centre of rotation slides `Δ = c ψ²` along the lower bar, c =
/// 1 cm/rad² (1 cm at 1 rad of flexion).
fn knee_slide_board() -> BoardFile {
    BoardFile::default().set("knee", "slide_coefficient", 0.01)
}

/// Each mounting slides ±2 mm along its bar at 1 Hz (phases a quarter
/// period apart).
fn mount_slide_board() -> BoardFile {
    let mut b = BoardFile::default();
    for (i, s) in SITES.iter().enumerate() {
        b = b
            .set(s, "vibration_amplitude", 2e-3)
            .set(s, "vibration_frequency_hz", 1.0)
            .set(s, "vibration_phase", i as f64 * FRAC_PI_2);
    }
    b
}

/// Fixation and non-hinge: both of the above.
fn fixation_board() -> BoardFile {
    knee_slide_board().merge(&mount_slide_board())
}

/// The paper's worst case out of the plane: the upper bar abducted and
/// rotated about its axis by 5°, the lower by 10° (with `rotation`), or
/// only abducted.
fn out_of_plane_board(rotation: bool) -> BoardFile {
    let mut b = BoardFile::default();
    for (bar, deg) in [("out_of_plane.upper", 5f64), ("out_of_plane.lower", 10f64)] {
        b = b.set(bar, "abduction", deg.to_radians());
        if rotation {
            b = b.set(bar, "rotation", deg.to_radians());
        }
    }
    b
}

/// Peak rate of the bars' axial rotation, rad/s, and its amplitude, rad.
const AXIAL_RATE_RADPS: f64 = 1.0;
const AXIAL_AMPLITUDE_RAD: f64 = 0.05;
/// How far the sites sit off the bars' axes, m.
const AXIAL_RADIUS_M: f64 = 0.1;

/// The lower bar (the shank) rotates about its own long axis,
/// `ρ = ρA sin 2πft` with `ρA·2πf = 1 rad/s`.
fn axial_rotation_board() -> BoardFile {
    let f = AXIAL_RATE_RADPS / (TAU * AXIAL_AMPLITUDE_RAD);
    BoardFile::default()
        .set(
            "out_of_plane.lower",
            "rotation_amplitude",
            AXIAL_AMPLITUDE_RAD,
        )
        .set("out_of_plane.lower", "frequency_hz", f)
}

/// The lower bar's sites 0.1 m off its axis.
fn off_axis_board() -> BoardFile {
    BoardFile::default()
        .set("sites.s1", "offset", AXIAL_RADIUS_M)
        .set("sites.s2", "offset", AXIAL_RADIUS_M)
}

/// The distances measured from a knee centre 5 mm proximal of the true
/// one: the lower sites are truly 5 mm closer, the upper 5 mm further.
fn distances_board() -> BoardFile {
    BoardFile::default()
        .set("sites.s1", "distance_error", -5e-3)
        .set("sites.s2", "distance_error", -5e-3)
        .set("sites.s3", "distance_error", 5e-3)
        .set("sites.s4", "distance_error", 5e-3)
}

/// The motion of every row.
fn scenario() -> Scenario {
    Scenario::FreeSwing(FreeSwingParams {
        theta1_rad: RELEASE_THETA1_DEG.to_radians(),
        psi_rad: RELEASE_PSI_DEG.to_radians(),
        ..FreeSwingParams::default()
    })
}

/// One simulated run, estimated.
struct Run {
    t_s: Vec<f64>,
    estimates: Vec<KneeEstimate>,
    /// The true ψ delayed by the anti-alias delay (`None` before it exists).
    reference: Vec<Option<f64>>,
    phases: Vec<Phase>,
    /// Refused by the default A4 check, within the motion.
    refused_in_motion: usize,
    in_motion: usize,
    samples: Vec<AccelSample>,
    /// The true state at each sample.
    truth: Vec<PendulumState>,
    geometry: Geometry,
    config: EstimatorConfig,
    fs_hz: f64,
}

/// The estimator settings of the table: the defaults with the A4 length
/// check off.
fn table_config() -> EstimatorConfig {
    EstimatorConfig {
        length_tolerance_mps2: f64::INFINITY,
        ..EstimatorConfig::default()
    }
}

fn simulate(board: &BoardFile, seed: u64) -> Result<Run> {
    let config = MockConfig {
        seed,
        board: board.model()?,
        duration_s: Some(RUN_S),
        status_interval_s: None,
        ..MockConfig::new(scenario())
    };
    let mut sim = Simulation::new(&config).map_err(|e| anyhow!("error-table simulation: {e}"))?;
    let fs_hz = sim.fs_hz();
    let n = (RUN_S * fs_hz).round() as usize;
    let (mut raw, mut truth, mut t_true) = (
        Vec::with_capacity(n),
        Vec::with_capacity(n),
        Vec::with_capacity(n),
    );
    for _ in 0..n {
        t_true.push(sim.true_time_s());
        let (r, state) = sim.next_sample();
        raw.push(r);
        truth.push(state);
    }
    // Not wrapped, so that it interpolates smoothly.
    let psi: Vec<f64> = truth.iter().map(|s| s.theta2_rad - s.theta1_rad).collect();
    let delay_s = sim.board().anti_alias_delay_s();
    let phases = sim.phases();
    let geometry = config.geometry;
    let est_config = table_config();
    let run = pipeline::analyze_raw(&raw, geometry, est_config, &phases);
    let reference = t_true
        .iter()
        .map(|&t| interp_hermite(&t_true, &psi, t - delay_s, None).map(wrap_pi))
        .collect();
    let strict = KneeEstimator::new(geometry, EstimatorConfig::default());
    let samples: Vec<AccelSample> = raw.iter().map(|r| r.to_accel_nominal()).collect();
    let motion = motion_phase(&phases)?;
    let inside: Vec<usize> = (0..n).filter(|&i| motion.contains(run.t_s[i])).collect();
    let refused_in_motion = inside
        .iter()
        .filter(|&&i| !strict.estimate(&samples[i]).is_valid())
        .count();
    Ok(Run {
        t_s: run.t_s,
        estimates: run.estimates,
        reference,
        phases,
        refused_in_motion,
        in_motion: inside.len(),
        samples,
        truth,
        geometry,
        config: est_config,
        fs_hz,
    })
}

/// The window the statistics are taken over: the scenario's free swing,
/// ended at [`MOTION_END_S`].
fn motion_phase(phases: &[Phase]) -> Result<Phase> {
    let p = phases
        .iter()
        .find(|p| p.name == MOTION_PHASE)
        .ok_or_else(|| anyhow!("the scenario has no {MOTION_PHASE} phase"))?;
    Ok(Phase {
        end_s: Some(MOTION_END_S),
        ..p.clone()
    })
}

/// Raw and low-passed figures of `estimates` against `reference` over the motion.
fn measure(
    t_s: &[f64],
    estimates: &[KneeEstimate],
    reference: &[Option<f64>],
    phases: &[Phase],
) -> Result<(Figures, Figures)> {
    let window = [motion_phase(phases)?];
    let v = validate(
        t_s,
        estimates,
        reference,
        &window,
        &ValidationOptions::default(),
    );
    let p = v
        .phases
        .get(MOTION_PHASE)
        .ok_or_else(|| anyhow!("no {MOTION_PHASE} phase in the validation"))?;
    match (p.raw, p.lowpass) {
        (Some(raw), Some(lp)) => Ok((raw.into(), lp.into())),
        _ => bail!("no valid sample in the {MOTION_PHASE} phase"),
    }
}

impl Run {
    fn figures(&self) -> Result<(Figures, Figures)> {
        measure(&self.t_s, &self.estimates, &self.reference, &self.phases)
    }

    /// The estimates after a 5 Hz zero-phase low-pass of every channel
    /// (before the estimator instead of after it).
    fn channels_lowpassed(&self) -> Result<Vec<KneeEstimate>> {
        let design =
            Butterworth::lowpass(2, DEFAULT_LOWPASS_HZ, self.fs_hz).map_err(|e| anyhow!("{e}"))?;
        let mut filtered = self.samples.clone();
        for ch in 0..N_CHANNELS {
            let x: Vec<f64> = self.samples.iter().map(|s| s.accel_mps2[ch]).collect();
            for (s, y) in filtered.iter_mut().zip(filtfilt(&design, &x)) {
                s.accel_mps2[ch] = y;
            }
        }
        let est = KneeEstimator::new(self.geometry, self.config);
        Ok(filtered.iter().map(|s| est.estimate(s)).collect())
    }

    /// The largest magnitudes of the true motion within the window, and
    /// the smallest and largest knee specific force `|f_K|`.
    fn motion_figures(&self) -> Result<BTreeMap<String, f64>> {
        let window = motion_phase(&self.phases)?;
        let l1 = self.geometry.upper_length_m();
        let mut m: BTreeMap<String, f64> = BTreeMap::new();
        let mut knee_min = f64::INFINITY;
        let mut put = |k: &str, v: f64| {
            let e = m.entry(k.to_owned()).or_insert(0.0);
            *e = e.max(v.abs());
        };
        for (t, s) in self.t_s.iter().zip(&self.truth) {
            if !window.contains(*t) {
                continue;
            }
            put("max_abs_psi_rad", s.theta2_rad - s.theta1_rad);
            put("max_abs_psi_rate_radps", s.omega2_radps - s.omega1_radps);
            put("max_abs_theta1_rad", s.theta1_rad);
            put("max_abs_theta1_rate_radps", s.omega1_radps);
            put("max_abs_theta2_rate_radps", s.omega2_radps);
            put("max_abs_theta1_accel_radps2", s.alpha1_radps2);
            put("max_abs_theta2_accel_radps2", s.alpha2_radps2);
            // The knee: L1 (θ̈1 y1 − θ̇1² u1) + g Y.
            let (sn, cs) = s.theta1_rad.sin_cos();
            let (a_t, a_r) = (l1 * s.alpha1_radps2, -l1 * s.omega1_radps.powi(2));
            let fx = a_t * cs + a_r * sn;
            let fy = a_t * sn - a_r * cs + G_MPS2;
            let f = fx.hypot(fy);
            put("max_knee_specific_force_mps2", f);
            knee_min = knee_min.min(f);
        }
        m.insert("min_knee_specific_force_mps2".into(), knee_min);
        Ok(m)
    }

    fn refused_fraction(&self) -> f64 {
        self.refused_in_motion as f64 / self.in_motion.max(1) as f64
    }
}

/// What a row is before it is measured.
struct Spec {
    name: &'static str,
    paper_rad: f64,
    paper_kind: PaperKind,
    paper: &'static str,
    settings: &'static str,
}

/// Which of a run's figures is a row's own, and how it is described.
#[derive(Clone, Copy)]
enum Pick {
    RawMax,
    LowpassMax,
}

impl Pick {
    fn of(self, (raw, lowpass): (Figures, Figures)) -> f64 {
        match self {
            Self::RawMax => raw.max_abs,
            Self::LowpassMax => lowpass.max_abs,
        }
    }

    fn measure(self) -> &'static str {
        match self {
            Self::RawMax => RAW_MAX,
            Self::LowpassMax => LOWPASS_MAX,
        }
    }
}

/// Simulates `board` and makes the row of `spec` from the figure `pick`
/// names; the run is returned for the row's further figures.
fn measured_row(spec: &Spec, board: &BoardFile, seed: u64, pick: Pick) -> Result<(Row, Run)> {
    let run = simulate(board, seed)?;
    let figures = run.figures()?;
    let row = row_of(spec, pick.of(figures), pick.measure(), figures, &run, board);
    Ok((row, run))
}

/// The low-passed largest |error| of `board` alone (a part of a row).
fn lowpass_max(board: &BoardFile, seed: u64) -> Result<f64> {
    Ok(simulate(board, seed)?.figures()?.1.max_abs)
}

fn row_of(
    spec: &Spec,
    ours_rad: f64,
    ours_measure: &str,
    (raw, lowpass): (Figures, Figures),
    run: &Run,
    board: &BoardFile,
) -> Row {
    Row {
        name: spec.name.to_owned(),
        paper_rad: spec.paper_rad,
        paper_kind: spec.paper_kind,
        paper: spec.paper.to_owned(),
        ours_rad,
        ours_measure: ours_measure.to_owned(),
        within_factor_two: spec.paper_kind.within_factor_two(spec.paper_rad, ours_rad),
        raw,
        lowpass,
        extra: BTreeMap::new(),
        a4_refused_fraction: run.refused_fraction(),
        board: board.text(),
        settings: spec.settings.to_owned(),
    }
}

const RAW_MAX: &str =
    "max |error| over the free swing, raw (delay-compensated, against the true ψ)";
const LOWPASS_MAX: &str =
    "max |error| over the free swing after the 5 Hz zero-phase low-pass (delay-compensated, against the true ψ)";
const DIFF_MAX: &str = "max |ψ̂(rotating) − ψ̂(not rotating)| over the free swing, raw: what the rotation adds, the sites off-axis in both runs";

/// Runs every row. Deterministic from `seed` (the board's noise).
pub fn error_table(seed: u64) -> Result<ErrorTable> {
    let mut rows = Vec::new();
    let base = simulate(&BoardFile::default(), seed)?;
    // The 5 Hz low-pass of the channels also takes the motion's own
    // harmonics above a few Hz: what it leaves of a violation is measured
    // against the baseline run filtered the same way.
    let base_pre: Vec<Option<f64>> = base
        .channels_lowpassed()?
        .iter()
        .map(|e| e.valid_psi_rad())
        .collect();

    // Rigid-body violation at high frequency.
    let spec = Spec {
        name: "rigid-body violation, high frequency (mountings not rigid)",
        paper_rad: 1.0,
        paper_kind: PaperKind::AtLeast,
        paper: "vibrations of about 1 mm give errors of one radian or more",
        settings: "every site vibrates 1 mm at 15 Hz along its bar (phases 90° apart) and rings with a 1 mm, 25 Hz burst peaking 10 ms after each impact, one impact a second from 4.5 s",
    };
    let channels_lowpassed = |run: &Run| -> Result<f64> {
        let pre = run.channels_lowpassed()?;
        Ok(measure(&run.t_s, &pre, &base_pre, &run.phases)?.0.max_abs)
    };
    let (mut r, run) = measured_row(&spec, &rigid_body_board(), seed, Pick::RawMax)?;
    let lp = r.lowpass.max_abs;
    r.extra.insert("lowpass_angle_max_abs".into(), lp);
    r.extra
        .insert("lowpass_channels_max_abs".into(), channels_lowpassed(&run)?);
    for (key, vibration) in [("vibration_only", true), ("bursts_only", false)] {
        let part = simulate(&rigid_body_part(vibration), seed)?;
        let (p_raw, p_lp) = part.figures()?;
        r.extra.insert(format!("{key}_raw_max_abs"), p_raw.max_abs);
        r.extra
            .insert(format!("{key}_lowpass_angle_max_abs"), p_lp.max_abs);
        r.extra.insert(
            format!("{key}_lowpass_channels_max_abs"),
            channels_lowpassed(&part)?,
        );
    }
    rows.push(r);

    // Fixation and non-hinge, low frequency.
    let spec = Spec {
        name: "fixation and non-hinge, low frequency",
        paper_rad: 0.03,
        paper_kind: PaperKind::PlusMinus,
        paper: "±0.03 rad",
        settings: "the knee's centre of rotation slides Δ = 0.01 m/rad²·ψ² along the lower bar; every mounting slides ±2 mm along its bar at 1 Hz (phases 90° apart)",
    };
    let (mut r, _) = measured_row(&spec, &fixation_board(), seed, Pick::LowpassMax)?;
    for (key, part) in [
        ("knee_slide_only", knee_slide_board()),
        ("mount_slide_only", mount_slide_board()),
    ] {
        r.extra
            .insert(format!("{key}_lowpass_max_abs"), lowpass_max(&part, seed)?);
    }
    rows.push(r);

    // The 2-D assumption.
    let spec = Spec {
        name: "2-D assumption (out-of-plane motion 5° upper, 10° lower)",
        paper_rad: 0.04,
        paper_kind: PaperKind::PlusMinus,
        paper: "±0.04 rad",
        settings: "upper bar abducted 5° and rotated 5° about its axis, lower bar 10° and 10°, held throughout the swing",
    };
    let (mut r, _) = measured_row(&spec, &out_of_plane_board(true), seed, Pick::LowpassMax)?;
    r.extra.insert(
        "abduction_only_lowpass_max_abs".into(),
        lowpass_max(&out_of_plane_board(false), seed)?,
    );
    rows.push(r);

    // ω²r: the shank's axial rotation at 1 rad/s, its sites 0.1 m off the
    // axis, against the same run without the rotation.
    let spec = Spec {
        name: "ω²r for 1 rad/s at 0.1 m (rotation of the segments)",
        paper_rad: 0.01,
        paper_kind: PaperKind::LessThan,
        paper: "< 0.01 rad",
        settings: "the lower bar rotates about its long axis, ρ = 0.05 rad·sin(2π·3.18 Hz·t) (peak rate 1 rad/s), its sites 0.1 m off the axis; compared with the same run without the rotation",
    };
    let off_axis = off_axis_board();
    let board = off_axis.clone().merge(&axial_rotation_board());
    let run = simulate(&board, seed)?;
    let still = simulate(&off_axis, seed)?;
    let twin: Vec<Option<f64>> = still.estimates.iter().map(|e| e.valid_psi_rad()).collect();
    let diff = measure(&run.t_s, &run.estimates, &twin, &run.phases)?;
    let mut r = row_of(&spec, diff.0.max_abs, DIFF_MAX, diff, &run, &board);
    let (off_raw, off_lp) = still.figures()?;
    r.extra
        .insert("off_axis_alone_raw_max_abs".into(), off_raw.max_abs);
    r.extra
        .insert("off_axis_alone_lowpass_max_abs".into(), off_lp.max_abs);
    r.extra.insert(
        "predicted_peak".into(),
        AXIAL_RATE_RADPS.powi(2) * AXIAL_RADIUS_M / G_MPS2,
    );
    rows.push(r);

    // Average distances.
    let spec = Spec {
        name: "use of average distances",
        paper_rad: 0.01,
        paper_kind: PaperKind::About,
        paper: "≈ 0.01 rad",
        settings: "the site distances measured from a knee centre 5 mm off the true one: s1, s2 truly 5 mm closer to the knee than the rig file says, s3, s4 5 mm further",
    };
    rows.push(measured_row(&spec, &distances_board(), seed, Pick::LowpassMax)?.0);

    // The total: the low-frequency violations in one run.
    let spec = Spec {
        name: "total (low frequency)",
        paper_rad: 0.07,
        paper_kind: PaperKind::PlusMinus,
        paper: "±0.07 rad",
        settings: "the fixation and non-hinge, 2-D and distance rows' settings and the axial rotation, in one run (sites on the axis: see the doc)",
    };
    let board = fixation_board()
        .merge(&out_of_plane_board(true))
        .merge(&distances_board())
        .merge(&axial_rotation_board());
    rows.push(measured_row(&spec, &board, seed, Pick::LowpassMax)?.0);

    let (raw, lowpass) = base.figures()?;
    let baseline = Baseline {
        raw,
        lowpass,
        a4_refused_fraction: base.refused_fraction(),
    };
    let run = base;

    let mut motion = BTreeMap::new();
    motion.insert(
        "scenario".into(),
        serde_json::json!(format!(
            "free-swing released from θ1 = {RELEASE_THETA1_DEG}°, ψ = {RELEASE_PSI_DEG}°"
        )),
    );
    motion.insert("duration_s".into(), serde_json::json!(RUN_S));
    motion.insert("window_end_s".into(), serde_json::json!(MOTION_END_S));
    for (k, v) in run.motion_figures()? {
        motion.insert(k, serde_json::json!(v));
    }
    motion.insert("phase".into(), serde_json::json!(MOTION_PHASE));
    motion.insert("sample_rate_hz".into(), serde_json::json!(run.fs_hz));
    motion.insert(
        "reference".into(),
        serde_json::json!("the simulator's true ψ, delayed by the anti-alias filter's √2/ωc"),
    );
    motion.insert("lowpass_hz".into(), serde_json::json!(DEFAULT_LOWPASS_HZ));
    motion.insert(
        "estimator".into(),
        serde_json::json!("defaults, A4 length check off"),
    );
    Ok(ErrorTable {
        rows,
        baseline,
        motion,
        seed,
    })
}

/// The table for people.
pub fn human(t: &ErrorTable) -> String {
    let mut out = String::new();
    let _ = writeln!(
        out,
        "the paper's error table on the simulated rig (seed {}): a free swing released from θ1 = {}°, ψ = {}°, errors from the release to {} s",
        t.seed, RELEASE_THETA1_DEG, RELEASE_PSI_DEG, MOTION_END_S
    );
    let _ = writeln!(
        out,
        "  {:<58} {:>10} {:>9} {:>9} {:>9}  A4 refuses",
        "source of error", "paper", "ours", "raw max", "5 Hz max"
    );
    for r in &t.rows {
        let _ = writeln!(
            out,
            "  {:<58} {:>10} {:>9.4} {:>9.4} {:>9.4}  {:>5.1} %{}",
            r.name,
            format!("{}{:.2}", r.paper_kind.symbol(), r.paper_rad),
            r.ours_rad,
            r.raw.max_abs,
            r.lowpass.max_abs,
            100.0 * r.a4_refused_fraction,
            if r.within_factor_two {
                ""
            } else {
                "  (more than a factor of two off: docs/error-table.md)"
            }
        );
        for (k, v) in &r.extra {
            let _ = writeln!(out, "      {k}: {v:.4}");
        }
    }
    let b = &t.baseline;
    let _ = writeln!(
        out,
        "  {:<58} {:>10} {:>9} {:>9.4} {:>9.4}  {:>5.1} %",
        "baseline (default board, no violation)",
        "—",
        "",
        b.raw.max_abs,
        b.lowpass.max_abs,
        100.0 * b.a4_refused_fraction
    );
    let _ = writeln!(
        out,
        "  (rad; ours: the row's measure, in --json as ours_measure)"
    );
    out
}

/// `rig error-table`.
pub fn error_table_cmd(args: &ErrorTableArgs) -> Result<Outcome> {
    let t = error_table(args.seed)?;
    crate::output::print(&human(&t))?;
    if let Some(path) = &args.json {
        crate::output::write_whole(path, &(serde_json::to_string_pretty(&t)? + "\n"))?;
    }
    Ok(Outcome::Ok)
}
