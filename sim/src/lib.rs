//! The simulated rig: a compound double pendulum and a simulated ACC8-R board,
//! with the board's wire side. The `rig` crate puts it behind its `Source`
//! trait (`mock:free-swing`, `mock:forced`, `mock:static-poses`, `mock:rest`, `mock:driven`) and serves its wire on a
//! pseudo-terminal or CAN interface (`rig mock-board`).
//!
//! # Layers
//!
//! * [`dynamics`]: the rigid-body model (Lagrange equations of a compound
//!   double pendulum with viscous and Coulomb friction at both joints, a hip
//!   torque and an optionally moving pivot), RK4.
//! * [`scenario`]: what the rig does — a kinematic move, hold and release
//!   (`free-swing`) or a hip driven along a sine by a position servo or a
//!   torque source (`forced`), or moved by the host through the hip drive
//!   (`driven`) — and its named phases.
//! * [`drive`]: the simulated hip drive (ICD section 6): position and torque
//!   modes, its 50 ms command watchdog, an injectable fault, MOTOR_FB at fs;
//!   [`Simulation::command_drive`] in, [`Simulation::last_drive_feedback`] out.
//! * [`truth`]: what the sensors truly feel where the rig departs from the
//!   estimator's model (site errors, misalignment, vibration, out-of-plane
//!   motion, a sliding knee, a moving pivot).
//! * [`board`]: per-channel gain, bias, noise and bias walk, the analog
//!   anti-alias filter, the multiplexed ADC's skew, the clock's drift,
//!   quantisation and saturation; the resolver; the board file.
//! * [`Simulation`]: all of it integrated together at a fine step `h` (at most
//!   `1/(10 fs)`, smaller when the anti-alias filter, the servo, the pendulum,
//!   the friction or a prescribed vibration need it), producing one
//!   [`RawSample`] and the true [`PendulumState`] at each sample instant
//!   `t_k = k/fs` of board time.
//!   It never blocks and runs as fast as the machine allows: the simulation
//!   owns its clock.
//! * [`wire`]: the board on the wire, sans-io: the exact UART bytes, SLCAN
//!   lines or CAN frames of each sample, the host's commands, a simulated
//!   SLCAN adapter and seeded, counted fault injection.
//!
//! # Integration
//!
//! One RK4 step advances the state `[θ1, θ2, θ̇1, θ̇2, (x_i, x'_i) for the eight
//! filters]`. At every stage the pendulum state and its accelerations (from the
//! dynamics, or the prescribed path while the rig is held) give the true specific
//! forces via [`estimator::forward::ideal_channels`] — the forward model the
//! estimator inverts — or, where the board file or a moving pivot departs
//! from it, via [`truth::SensorTruth`]; they drive the filters. Noise is
//! constant over a step.
//! A step is split at a regime switch (the release of `free-swing`), so the
//! dynamics start exactly from the held state. The filters start in steady state
//! for the initial (constant) input, with their noise drawn from its stationary
//! distribution, so there is no start-up transient.
//!
//! # Determinism
//!
//! The noise comes from a ChaCha8 generator seeded with [`MockConfig::seed`]:
//! the same configuration and seed give bit-identical samples. Eight normal
//! deviates are drawn per fine step whatever the densities (none when every
//! density is zero), so one channel's noise does not depend on another's
//! setting. The per-sample noise (white
//! noise after sampling, the bias walk) comes from stream 6 of the same seed,
//! sixteen deviates per sample whenever any channel has either, so switching
//! it on leaves the analog noise (stream 0) as it was; the wire's faults draw
//! from streams 1–5 ([`wire::Faults`]), so none shares another's bits.
//!
//! # Time alignment
//!
//! The counts of sample `k` are the anti-alias filter's output at `t_k`; the
//! truth is the state at `t_k`. Slow signals therefore reach the counts
//! [`BoardModel::anti_alias_delay_s`] (5.63 ms at 40 Hz) after the truth: a
//! validation comparing the two must allow for it. With an ADC skew channel
//! `a(i+1)` is the filter's output `i·channel_skew_s` later. With clock drift
//! `t_k = k/fs` is board time, and the sample is taken (and its truth is) at
//! true time `k/(fs·(1 + drift))` ([`Simulation::true_time_s`]).
//!
//! ```
//! use sim::{MockConfig, Scenario, Simulation};
//!
//! let config = MockConfig::new(Scenario::parse("free-swing")?);
//! let mut sim = Simulation::new(&config)?;
//! let (raw, truth) = sim.next_sample();
//! assert_eq!((raw.seq, raw.board_time_us), (0, 0));
//! // Hanging at rest, the radial channels point down and read −g = −4096 counts.
//! assert!((raw.counts[2] + 4096).abs() <= 4);
//! assert_eq!(truth.theta1_rad, 0.0);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod board;
pub mod drive;
pub mod dynamics;
mod ode;
pub mod scenario;
pub mod truth;
pub mod wire;

use acc8r_proto::icd::{rate_allowed, MAX_RATE_HZ, MIN_RATE_HZ};
use acc8r_proto::{MotorCommand, MotorFeedback, RawSample};
use estimator::forward::BarTrig;
use estimator::{Geometry, PendulumState, Phase, N_CHANNELS};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

pub use board::{
    AdcModel, BarTilt, BoardFileError, BoardModel, BoardModelError, ChannelModel, ClockModel,
    ImpactModel, KneeModel, OutOfPlaneModel, ResolverModel, SiteModel,
};
pub use drive::{Drive, DriveModel, DriveStats, WATCHDOG_US};
pub use dynamics::{
    BaseExcitation, Dynamics, DynamicsError, DynamicsSpec, PivotMotion, PowerBalance,
};
pub use scenario::{
    ForcedParams, FreeSwingParams, HipDrive, HipServo, Scenario, ScenarioError, StaticPosesParams,
    CALIBRATION_POSES, SCENARIO_NAMES,
};
pub use truth::{channels_with_pivot, SensorTruth};

use scenario::Regime;

/// Default sample rate, Hz.
pub const DEFAULT_FS_HZ: f64 = 500.0;
/// Fewest fine integration steps per sample. One: the step is set by
/// accuracy alone, `rate · h ≤ MAX_RATE_STEP` for the fastest rate in the
/// system (3 steps a sample for the default board at 500 Hz, where the 40 Hz
/// anti-alias filter is the fastest rate). It was 10 until issue 14, a margin
/// with no accuracy reason (the error against a reference integration is
/// tested and stated in docs/simulation.md).
pub const MIN_SUBSTEPS: u32 = 1;
/// Most fine steps per sample the simulator accepts (a stiffer configuration is refused).
pub const MAX_SUBSTEPS: u32 = 2000;
/// The fine step keeps `rate · h` at most this for the fastest rate in the
/// system (anti-alias `ωc`, servo, pendulum): RK4 is then accurate to ~1e-5.
pub const MAX_RATE_STEP: f64 = 0.2;
/// Firmware version the simulated board reports.
pub const MOCK_FIRMWARE: (u8, u8) = (1, 0);

const N_STATE: usize = 4 + 2 * N_CHANNELS;

/// The ChaCha8 stream of [`MockConfig::seed`] each generator draws from, in
/// one place so that no two share one (shared, one generator's draws would
/// repeat another's bits).
pub(crate) mod rng_stream {
    /// The analog noise, eight deviates per fine step ([`super::Simulation`]).
    pub const ANALOG_NOISE: u64 = 0;
    /// The wire's fault kinds ([`crate::wire::Faults`]): corruption, drops,
    /// truncation, garbage, reordering.
    pub const FAULT_CORRUPT: u64 = 1;
    /// See [`FAULT_CORRUPT`].
    pub const FAULT_DROP: u64 = 2;
    /// See [`FAULT_CORRUPT`].
    pub const FAULT_TRUNCATE: u64 = 3;
    /// See [`FAULT_CORRUPT`].
    pub const FAULT_GARBAGE: u64 = 4;
    /// See [`FAULT_CORRUPT`].
    pub const FAULT_REORDER: u64 = 5;
    /// The per-sample noise: white noise after sampling and the bias walk.
    pub const SAMPLE_NOISE: u64 = 6;
    /// Every stream above.
    #[cfg(test)]
    pub const ALL: [u64; 7] = [
        ANALOG_NOISE,
        FAULT_CORRUPT,
        FAULT_DROP,
        FAULT_TRUNCATE,
        FAULT_GARBAGE,
        FAULT_REORDER,
        SAMPLE_NOISE,
    ];

    /// The generator of `stream` for `seed`.
    pub fn generator(seed: u64, stream: u64) -> rand_chacha::ChaCha8Rng {
        use rand::SeedableRng;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        rng
    }
}

/// Everything that defines a simulated run.
#[derive(Debug, Clone, PartialEq)]
pub struct MockConfig {
    /// What the rig does.
    pub scenario: Scenario,
    /// Noise seed.
    pub seed: u64,
    /// Sample rate, Hz: a whole number in the ICD's range
    /// ([`MIN_RATE_HZ`]–[`MAX_RATE_HZ`]).
    pub fs_hz: f64,
    /// Rig geometry (bar lengths, sensor sites).
    pub geometry: Geometry,
    /// Mass properties and damping; defaults filled from the geometry.
    pub dynamics: DynamicsSpec,
    /// The board's errors.
    pub board: BoardModel,
    /// A source built on it ends its stream after this many seconds of
    /// samples (`round(duration · fs)` samples); `None` streams for ever, like
    /// a board. The [`Simulation`] itself never ends.
    pub duration_s: Option<f64>,
    /// A source built on it emits a STATUS heartbeat every this many seconds
    /// of board time (first before sample 0), like the ICD's 1 Hz STATUS;
    /// `None` for none. ([`wire`] keeps the ICD's own schedule.)
    pub status_interval_s: Option<f64>,
}

impl MockConfig {
    /// Defaults for `scenario`: seed 0, 500 Hz, nominal geometry, default
    /// dynamics and board, endless, 1 Hz status.
    pub fn new(scenario: Scenario) -> Self {
        Self {
            scenario,
            seed: 0,
            fs_hz: DEFAULT_FS_HZ,
            geometry: Geometry::nominal(),
            dynamics: DynamicsSpec::default(),
            board: BoardModel::default(),
            duration_s: None,
            status_interval_s: Some(1.0),
        }
    }
}

impl Default for MockConfig {
    fn default() -> Self {
        Self::new(Scenario::FreeSwing(FreeSwingParams::default()))
    }
}

/// Why a simulated run could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MockError {
    /// Bad scenario name or parameter.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// Bad mass properties or damping.
    #[error(transparent)]
    Dynamics(#[from] DynamicsError),
    /// Bad board model.
    #[error(transparent)]
    Board(#[from] BoardModelError),
    /// Sample rate not a whole number in range.
    #[error(
        "sample rate {fs_hz} Hz: must be a whole number of Hz from {MIN_RATE_HZ} to {MAX_RATE_HZ} (ICD section 1)"
    )]
    SampleRate {
        /// The rate given.
        fs_hz: f64,
    },
    /// Anti-alias cut-off above the sample rate.
    #[error(
        "board anti_alias_cutoff_hz = {cutoff_hz} Hz: must not exceed the sample rate {fs_hz} Hz"
    )]
    AntiAliasCutoff {
        /// The cut-off.
        cutoff_hz: f64,
        /// The sample rate.
        fs_hz: f64,
    },
    /// A time setting is not a finite non-negative (duration) or positive (status) number.
    #[error("{key} = {value} s: must be a finite number of seconds, {reason}")]
    Time {
        /// `duration_s` or `status_interval_s`.
        key: &'static str,
        /// The value found.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
    /// The configuration is too stiff for the fixed-step integrator.
    #[error(
        "the configuration needs {substeps} integration steps per sample (fastest rate {rate_per_s:.0} 1/s), more than {MAX_SUBSTEPS}: check the dynamics' inertias, the servo bandwidth, the Coulomb regularisation velocity and the board's vibration, burst and base frequencies"
    )]
    TooStiff {
        /// Steps per sample it would need.
        substeps: f64,
        /// The fastest rate, 1/s.
        rate_per_s: f64,
    },
}

/// Fine steps whose analog-noise deviates [`NoiseBlock`] draws at once.
const NOISE_BLOCK_STEPS: usize = 64;

/// Standard normal deviates for the fine steps, eight a step, drawn from
/// the generator [`NOISE_BLOCK_STEPS`] steps at a time in one tight loop and
/// handed out in the order drawn: the same numbers, in the same order, as
/// drawing eight at every step (the generator draws nothing else after
/// `initialise`), so the samples do not depend on the block size (tested).
#[derive(Debug, Clone)]
struct NoiseBlock {
    z: Vec<[f64; N_CHANNELS]>,
    next: usize,
}

impl NoiseBlock {
    fn new() -> Self {
        Self {
            z: Vec::new(),
            next: 0,
        }
    }

    /// The next step's eight deviates.
    fn next(&mut self, rng: &mut ChaCha8Rng) -> [f64; N_CHANNELS] {
        self.next_of(rng, NOISE_BLOCK_STEPS)
    }

    fn next_of(&mut self, rng: &mut ChaCha8Rng, block_steps: usize) -> [f64; N_CHANNELS] {
        if self.next == self.z.len() {
            self.z.clear();
            self.z.resize(block_steps, [0.0; N_CHANNELS]);
            for z in self.z.iter_mut().flatten() {
                *z = rng.sample(StandardNormal);
            }
            self.next = 0;
        }
        self.next += 1;
        self.z[self.next - 1]
    }
}

/// Cubic Hermite interpolation at fraction `s` of a step of `h` between
/// `(x0, x0')` and `(x1, x1')`.
fn hermite((x0, v0): (f64, f64), (x1, v1): (f64, f64), h: f64, s: f64) -> f64 {
    let (s2, s3) = (s * s, s * s * s);
    (2.0 * s3 - 3.0 * s2 + 1.0) * x0
        + (s3 - 2.0 * s2 + s) * h * v0
        + (3.0 * s2 - 2.0 * s3) * x1
        + (s3 - s2) * h * v1
}

/// `fs_hz` as a whole number of Hz the board takes (the ICD's range), or
/// `None`.
fn icd_rate_hz(fs_hz: f64) -> Option<u16> {
    let whole = fs_hz.fract() == 0.0 && (0.0..=f64::from(u16::MAX)).contains(&fs_hz);
    whole.then_some(fs_hz as u16).filter(|&hz| rate_allowed(hz))
}

/// The simulated rig and board, sample by sample. Deterministic from its seed.
#[derive(Debug, Clone)]
pub struct Simulation {
    scenario: Scenario,
    geometry: Geometry,
    dynamics: Dynamics,
    board: BoardModel,
    servo: Option<HipServo>,
    /// The hip drive (`driven` only).
    drive: Option<Drive>,
    /// MOTOR_FB of the last sample (`driven` only).
    last_feedback: Option<MotorFeedback>,
    seed: u64,
    fs_hz: f64,
    substeps: u32,
    h_s: f64,
    wc_radps: f64,
    breakpoints_s: Vec<f64>,
    noise_step_std: [f64; N_CHANNELS],
    /// Any channel has a noise density: the fine steps draw noise.
    analog_noise: bool,
    rng: ChaCha8Rng,
    /// The analog noise's deviates, drawn from `rng` in blocks.
    noise: NoiseBlock,
    y: [f64; N_STATE],
    index: u64,
    last_hip_torque_nm: f64,
    truth: SensorTruth,
    /// True samples per true second, `fs · (1 + drift)`.
    fs_true_hz: f64,
    /// Each channel's conversion instant after `t_k`, in fine steps `h` of
    /// true time.
    skew_offset_steps: [f64; N_CHANNELS],
    /// White noise per sample and the bias walk's step, m/s², per channel.
    sample_white_std: [f64; N_CHANNELS],
    walk_step_std: [f64; N_CHANNELS],
    /// The per-sample noise's own stream ([`rng_stream::SAMPLE_NOISE`]), so
    /// that the analog noise is the same whether it is on or not.
    sample_rng: ChaCha8Rng,
    /// Each channel's bias walk so far, m/s².
    walk_mps2: [f64; N_CHANNELS],
}

impl Simulation {
    /// Validate `config` and set up the run at t = 0.
    pub fn new(config: &MockConfig) -> Result<Self, MockError> {
        Self::with_min_substeps(config, MIN_SUBSTEPS)
    }

    /// [`Simulation::new`] with at least `min_substeps` fine steps a sample
    /// (the tests' fine-step reference runs).
    fn with_min_substeps(config: &MockConfig, min_substeps: u32) -> Result<Self, MockError> {
        let fs_hz = config.fs_hz;
        if icd_rate_hz(fs_hz).is_none() {
            return Err(MockError::SampleRate { fs_hz });
        }
        config.scenario.validate()?;
        let dynamics = config.dynamics.resolve(&config.geometry)?;
        config.board.validate()?;
        let cutoff_hz = config.board.anti_alias_cutoff_hz;
        if cutoff_hz > fs_hz {
            return Err(MockError::AntiAliasCutoff { cutoff_hz, fs_hz });
        }
        if let Some(d) = config.duration_s {
            if !(d.is_finite() && d >= 0.0) {
                return Err(MockError::Time {
                    key: "duration_s",
                    value: d,
                    reason: "zero or more",
                });
            }
        }
        if let Some(s) = config.status_interval_s {
            if !(s.is_finite() && s > 0.0) {
                return Err(MockError::Time {
                    key: "status_interval_s",
                    value: s,
                    reason: "greater than zero",
                });
            }
        }
        let truth = SensorTruth::new(&config.geometry, &config.board, dynamics.base())?;
        let clock_rate = config.board.clock.rate();
        let skew_s = config.board.adc.channel_skew_s;
        if 7.0 * skew_s >= 1.0 / fs_hz {
            return Err(MockError::Board(BoardModelError::Invalid {
                key: "adc.channel_skew_s".to_owned(),
                value: skew_s,
                reason:
                    "the scan of all eight channels must fit in one sample period (7·skew < 1/fs)",
            }));
        }
        let servo = match &config.scenario {
            Scenario::Forced(p) if p.hip_drive == HipDrive::Servo => {
                Some(HipServo::new(p, &dynamics))
            }
            _ => None,
        };
        let drive = match &config.scenario {
            Scenario::Driven => Some(Drive::new(config.board.drive, &dynamics)),
            _ => None,
        };
        let wc_radps = std::f64::consts::TAU * cutoff_hz;
        let rate_per_s = wc_radps
            .max(dynamics.max_linear_frequency_radps())
            .max(servo.map_or(0.0, |s| s.fastest_rate_per_s(&dynamics)))
            .max(
                drive
                    .as_ref()
                    .map_or(0.0, |d| d.servo().fastest_rate_per_s(&dynamics)),
            )
            .max(dynamics.fastest_damping_rate_per_s())
            .max(truth.fastest_rate_per_s());
        let needed = (rate_per_s / (MAX_RATE_STEP * fs_hz))
            .ceil()
            .max(f64::from(min_substeps));
        if needed.is_nan() || needed > f64::from(MAX_SUBSTEPS) {
            return Err(MockError::TooStiff {
                substeps: needed,
                rate_per_s,
            });
        }
        let substeps = needed as u32;
        let fs_true_hz = fs_hz * clock_rate;
        let h_s = 1.0 / (fs_true_hz * f64::from(substeps));
        let mut noise_step_std = [0.0; N_CHANNELS];
        for (s, c) in noise_step_std.iter_mut().zip(&config.board.channels) {
            *s = c.noise_density_mps2_rthz / (2.0 * h_s).sqrt();
        }
        let channels = &config.board.channels;
        let skew_offset_steps = std::array::from_fn(|i| i as f64 * skew_s / clock_rate / h_s);
        let sample_white_std = std::array::from_fn(|i| channels[i].white_std_mps2);
        let walk_step_std =
            std::array::from_fn(|i| channels[i].bias_random_walk_mps2_rts / fs_true_hz.sqrt());
        let sample_rng = rng_stream::generator(config.seed, rng_stream::SAMPLE_NOISE);
        let mut sim = Self {
            scenario: config.scenario,
            geometry: config.geometry,
            dynamics,
            board: config.board,
            servo,
            drive,
            last_feedback: None,
            seed: config.seed,
            fs_hz,
            substeps,
            h_s,
            wc_radps,
            breakpoints_s: config.scenario.breakpoints_s(),
            noise_step_std,
            analog_noise: noise_step_std.iter().any(|&s| s != 0.0),
            rng: rng_stream::generator(config.seed, rng_stream::ANALOG_NOISE),
            noise: NoiseBlock::new(),
            y: [0.0; N_STATE],
            index: 0,
            last_hip_torque_nm: 0.0,
            truth,
            fs_true_hz,
            skew_offset_steps,
            sample_white_std,
            walk_step_std,
            sample_rng,
            walk_mps2: [0.0; N_CHANNELS],
        };
        sim.initialise();
        Ok(sim)
    }

    /// Pendulum at the scenario's initial state; each filter at steady state for
    /// its initial input plus a draw from its stationary noise distribution
    /// (`x` with variance `density²·ENBW`, `x'` with `ωc²` times that, uncorrelated).
    fn initialise(&mut self) {
        let s0 = self.scenario.initial_state();
        self.y[..4].copy_from_slice(&[
            s0.theta1_rad,
            s0.theta2_rad,
            s0.omega1_radps,
            s0.omega2_radps,
        ]);
        let regime = self.scenario.regime(0.0);
        let (state, _) = self.state_at(0.0, &self.y, regime);
        let f = self.truth.channels(&self.geometry, &state, 0.0);
        let enbw_hz = self.board.anti_alias_enbw_hz();
        for (i, (c, f)) in self.board.channels.iter().zip(&f).enumerate() {
            let u0 = c.gain * f + c.bias_mps2;
            let sigma = c.noise_density_mps2_rthz * enbw_hz.sqrt();
            let n1: f64 = self.rng.sample(StandardNormal);
            let n2: f64 = self.rng.sample(StandardNormal);
            self.y[4 + 2 * i] = u0 + sigma * n1;
            self.y[5 + 2 * i] = self.wc_radps * sigma * n2;
        }
    }

    /// Hip torque at `t_s` and joint state `s`, N·m (the servo, the torque
    /// source, or none).
    fn hip_torque_nm(&self, t_s: f64, s: &PendulumState) -> f64 {
        match (&self.servo, &self.scenario) {
            (Some(servo), Scenario::Forced(p)) => servo.torque_nm(p.reference(t_s), s),
            (None, Scenario::Forced(p)) if p.hip_drive == HipDrive::Torque => {
                p.drive_torque_nm(t_s)
            }
            (None, Scenario::Driven) => self.drive.as_ref().map_or(0.0, |d| d.torque_nm(t_s, s)),
            _ => 0.0,
        }
    }

    /// The full pendulum state (with accelerations) and hip torque at `t_s`.
    fn state_at(&self, t_s: f64, y: &[f64; N_STATE], regime: Regime) -> (PendulumState, f64) {
        let (s, tau, _) = self.state_and_trig_at(t_s, y, regime);
        (s, tau)
    }

    /// [`state_at`](Self::state_at) with the sines and cosines of the
    /// state's angles, computed once (the dynamics use them, and the forward
    /// model is handed the same).
    fn state_and_trig_at(
        &self,
        t_s: f64,
        y: &[f64; N_STATE],
        regime: Regime,
    ) -> (PendulumState, f64, BarTrig) {
        match regime {
            Regime::Prescribed => {
                let s = self.scenario.prescribed(t_s);
                (s, 0.0, BarTrig::of(&s))
            }
            Regime::Dynamic => {
                let s = dynamics::joint_state(&y[..4]);
                let trig = BarTrig::of(&s);
                let tau = self.hip_torque_nm(t_s, &s);
                let pivot = self.dynamics.base().at(t_s).accel_mps2;
                let (alpha1_radps2, alpha2_radps2) =
                    self.dynamics.accelerations_with_trig(&s, tau, pivot, &trig);
                let s = PendulumState {
                    alpha1_radps2,
                    alpha2_radps2,
                    ..s
                };
                (s, tau, trig)
            }
        }
    }

    fn derivative(
        &self,
        t_s: f64,
        y: &[f64; N_STATE],
        regime: Regime,
        noise: &[f64; N_CHANNELS],
    ) -> [f64; N_STATE] {
        let (s, _, trig) = self.state_and_trig_at(t_s, y, regime);
        let f = self.truth.channels_with(&self.geometry, &s, t_s, &trig);
        let mut dy = [0.0; N_STATE];
        dy[0] = s.omega1_radps;
        dy[1] = s.omega2_radps;
        dy[2] = s.alpha1_radps2;
        dy[3] = s.alpha2_radps2;
        for (i, ((c, f), n)) in self.board.channels.iter().zip(&f).zip(noise).enumerate() {
            let u = c.gain * f + c.bias_mps2 + n;
            let (dx, dv) =
                board::anti_alias_derivative(self.wc_radps, y[4 + 2 * i], y[5 + 2 * i], u);
            dy[4 + 2 * i] = dx;
            dy[5 + 2 * i] = dv;
        }
        dy
    }

    /// Integrate over `[ta, tb]`, which must not contain a regime switch.
    fn integrate(&mut self, ta: f64, tb: f64, noise: &[f64; N_CHANNELS]) {
        let regime = self.scenario.regime(0.5 * (ta + tb));
        let y = ode::rk4_step(ta, &self.y, tb - ta, |t, y| {
            self.derivative(t, y, regime, noise)
        });
        self.y = y;
        if regime == Regime::Prescribed {
            // Keep the pendulum exactly on its prescribed path (not the RK4 integral of it).
            let s = self.scenario.prescribed(tb);
            self.y[..4].copy_from_slice(&[
                s.theta1_rad,
                s.theta2_rad,
                s.omega1_radps,
                s.omega2_radps,
            ]);
        }
    }

    /// One fine step `[t0, t1]` with one noise draw, split at regime switches.
    fn fine_step(&mut self, t0: f64, t1: f64) {
        let mut noise = [0.0; N_CHANNELS];
        // Nothing else draws from this generator after `initialise`, so with
        // every density zero the draws, all multiplied by zero, can go.
        if self.analog_noise {
            let z = self.noise.next(&mut self.rng);
            for ((n, s), z) in noise.iter_mut().zip(&self.noise_step_std).zip(z) {
                *n = s * z;
            }
        }
        let mut ta = t0;
        for i in 0..self.breakpoints_s.len() {
            let b = self.breakpoints_s[i];
            if b > ta && b < t1 {
                self.integrate(ta, b, &noise);
                ta = b;
            }
        }
        self.integrate(ta, t1, &noise);
    }

    /// The sample at the current instant `t_k = k/fs` of board time and the
    /// true state there; then advance to the next instant. With an ADC skew
    /// the channels are converted later in the sample period (their filter
    /// outputs interpolated within the fine step by cubic Hermite on `x` and
    /// `x'`); the resolver and the truth are at `t_k`.
    pub fn next_sample(&mut self) -> (RawSample, PendulumState) {
        let k = self.index;
        let t = self.true_time_s();
        let board_us = (self.time_s() * 1e6).round() as u64;
        if let Some(d) = &mut self.drive {
            d.tick(board_us, t);
        }
        let (truth, tau) = self.state_at(t, &self.y, self.scenario.regime(t));
        self.last_hip_torque_nm = tau;
        self.last_feedback = self.drive.as_mut().map(|d| d.feedback(&truth));
        let resolver = self
            .board
            .resolver
            .counts(truth.theta2_rad - truth.theta1_rad);
        let skewed = self.board.adc.channel_skew_s != 0.0;
        let mut value = [0.0; N_CHANNELS];
        if !skewed {
            for (i, v) in value.iter_mut().enumerate() {
                *v = self.y[4 + 2 * i];
            }
        }
        let n = f64::from(self.substeps);
        let kf = k as f64;
        for j in 0..self.substeps {
            let t0 = (kf + f64::from(j) / n) / self.fs_true_hz;
            let t1 = (kf + f64::from(j + 1) / n) / self.fs_true_hz;
            let before = self.y;
            self.fine_step(t0, t1);
            if skewed {
                let (ja, jb) = (f64::from(j), f64::from(j + 1));
                for (i, v) in value.iter_mut().enumerate() {
                    let steps = self.skew_offset_steps[i];
                    if steps >= ja && (steps < jb || j + 1 == self.substeps) {
                        *v = hermite(
                            (before[4 + 2 * i], before[5 + 2 * i]),
                            (self.y[4 + 2 * i], self.y[5 + 2 * i]),
                            self.h_s,
                            (steps - ja).min(1.0),
                        );
                    }
                }
            }
        }
        if self.sample_white_std.iter().any(|&s| s != 0.0)
            || self.walk_step_std.iter().any(|&s| s != 0.0)
        {
            // Sixteen deviates per sample whatever the settings: eight white,
            // eight walk steps. The walk of sample k is the sum of k steps.
            let mut z = [0.0f64; 2 * N_CHANNELS];
            for z in &mut z {
                *z = self.sample_rng.sample(StandardNormal);
            }
            for i in 0..N_CHANNELS {
                value[i] += self.walk_mps2[i] + self.sample_white_std[i] * z[i];
                self.walk_mps2[i] += self.walk_step_std[i] * z[N_CHANNELS + i];
            }
        }
        let mut counts = [0i16; N_CHANNELS];
        let mut flags = 0u16;
        for (i, (c, v)) in counts.iter_mut().zip(value).enumerate() {
            let (q, over) = match self.board.channels[i].stuck_at_counts {
                Some(stuck) => (
                    stuck,
                    stuck == board::COUNTS_MIN || stuck == board::COUNTS_MAX,
                ),
                None => board::quantise_accel(v),
            };
            *c = q;
            if over {
                flags |= 1 << i;
            }
        }
        let raw = RawSample {
            seq: k,
            board_time_us: board_us,
            counts,
            resolver,
            flags,
        };
        self.index += 1;
        (raw, truth)
    }

    /// Time of the next sample, s of true time (simulation time): its board
    /// time [`Simulation::time_s`] over `1 + drift`.
    pub fn true_time_s(&self) -> f64 {
        self.index as f64 / self.fs_true_hz
    }

    /// The sensors' truth model in use.
    pub fn sensor_truth(&self) -> &SensorTruth {
        &self.truth
    }

    /// Time of the next sample, s of board time (`k/fs`; true time too
    /// unless the board clock drifts).
    pub fn time_s(&self) -> f64 {
        self.index as f64 / self.fs_hz
    }

    /// Sequence number of the next sample (= samples produced so far).
    pub fn next_seq(&self) -> u64 {
        self.index
    }

    /// Sample rate, Hz.
    pub fn fs_hz(&self) -> f64 {
        self.fs_hz
    }

    /// Fine integration steps per sample.
    pub fn substeps(&self) -> u32 {
        self.substeps
    }

    /// Fine integration step, s.
    pub fn fine_step_s(&self) -> f64 {
        self.h_s
    }

    /// The noise seed.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The scenario.
    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// The run's phases.
    pub fn phases(&self) -> Vec<Phase> {
        self.scenario.phases()
    }

    /// The rig geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The resolved dynamics.
    pub fn dynamics(&self) -> &Dynamics {
        &self.dynamics
    }

    /// The board model.
    pub fn board(&self) -> &BoardModel {
        &self.board
    }

    /// The hip servo (`forced` only).
    pub fn hip_servo(&self) -> Option<&HipServo> {
        self.servo.as_ref()
    }

    /// The simulated hip drive (`driven` only).
    pub fn drive(&self) -> Option<&Drive> {
        self.drive.as_ref()
    }

    /// A MOTOR_CMD from the host for the simulated drive: it takes effect at
    /// the next sample instant ([`crate::drive`]). False (and ignored) when
    /// the scenario has no drive.
    pub fn command_drive(&mut self, command: MotorCommand) -> bool {
        match &mut self.drive {
            Some(d) => {
                d.receive(command);
                true
            }
            None => false,
        }
    }

    /// The drive's MOTOR_FB for the last sample (`None` without a drive or
    /// before the first sample).
    pub fn last_drive_feedback(&self) -> Option<MotorFeedback> {
        self.last_feedback
    }

    /// Hip torque at the last sample's instant, N·m (0 when nothing drives the hip).
    pub fn last_hip_torque_nm(&self) -> f64 {
        self.last_hip_torque_nm
    }

    /// Everything about the run as `key → value` pairs (a source's details).
    pub fn details(&self) -> Vec<(String, String)> {
        let mut out = vec![
            ("seed".to_owned(), self.seed.to_string()),
            ("scenario".to_owned(), self.scenario.name().to_owned()),
        ];
        out.extend(self.scenario.details());
        out.push(("fs_hz".to_owned(), format!("{}", self.fs_hz)));
        out.push((
            "integrator".to_owned(),
            format!(
                "RK4, {} steps per sample, h = {:e} s",
                self.substeps, self.h_s
            ),
        ));
        let g = &self.geometry;
        out.push((
            "geometry".to_owned(),
            format!(
                "L1 {} m · L2 {} m · s1..s4 {} {} {} {} m",
                g.upper_length_m(),
                g.lower_length_m(),
                g.site_distance_m(estimator::Site::S1),
                g.site_distance_m(estimator::Site::S2),
                g.site_distance_m(estimator::Site::S3),
                g.site_distance_m(estimator::Site::S4)
            ),
        ));
        let d = &self.dynamics;
        for (k, v) in [
            ("upper_mass_kg", d.upper_mass_kg()),
            ("lower_mass_kg", d.lower_mass_kg()),
            ("upper_com_m", d.upper_com_m()),
            ("lower_com_m", d.lower_com_m()),
            ("upper_inertia_kgm2", d.upper_inertia_kgm2()),
            ("lower_inertia_kgm2", d.lower_inertia_kgm2()),
            ("hip_damping_nms", d.hip_damping_nms()),
            ("knee_damping_nms", d.knee_damping_nms()),
        ] {
            out.push((format!("dynamics.{k}"), format!("{v}")));
        }
        if d.hip_coulomb_nm() != 0.0 || d.knee_coulomb_nm() != 0.0 {
            for (k, v) in [
                ("hip_coulomb_nm", d.hip_coulomb_nm()),
                ("knee_coulomb_nm", d.knee_coulomb_nm()),
                ("coulomb_velocity_radps", d.coulomb_velocity_radps()),
            ] {
                out.push((format!("dynamics.{k}"), format!("{v}")));
            }
        }
        let b = d.base();
        if !b.is_still() {
            out.push((
                "dynamics.base".to_owned(),
                format!(
                    "x {} m at {} Hz, phase {} rad · y {} m at {} Hz, phase {} rad",
                    b.x_amplitude_m,
                    b.x_frequency_hz,
                    b.x_phase_rad,
                    b.y_amplitude_m,
                    b.y_frequency_hz,
                    b.y_phase_rad
                ),
            ));
        }
        if let Some(d) = &self.drive {
            let s = d.servo();
            out.push((
                "drive".to_owned(),
                format!(
                    "position PD Kp {:.1} N·m/rad · Kd {:.2} N·m·s/rad · limit {} N·m · watchdog 50 ms",
                    s.kp_nm_per_rad, s.kd_nms_per_rad, s.torque_limit_nm
                ),
            ));
        }
        if let Some(s) = &self.servo {
            out.push((
                "servo".to_owned(),
                format!(
                    "PD Kp {:.1} N·m/rad · Kd {:.2} N·m·s/rad · limit {} N·m",
                    s.kp_nm_per_rad, s.kd_nms_per_rad, s.torque_limit_nm
                ),
            ));
        }
        out.extend(self.board.details());
        out
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use estimator::forward::ideal_channels;
    use estimator::{angle::wrap_pi, G_MPS2};
    use std::f64::consts::{PI, SQRT_2, TAU};

    const LSB_MPS2: f64 = G_MPS2 / 4096.0;

    fn free_swing(f: impl FnOnce(&mut FreeSwingParams)) -> MockConfig {
        let mut p = FreeSwingParams::default();
        f(&mut p);
        MockConfig::new(Scenario::FreeSwing(p))
    }

    fn run(config: &MockConfig, n: usize) -> Vec<(RawSample, PendulumState)> {
        let mut sim = Simulation::new(config).unwrap();
        (0..n).map(|_| sim.next_sample()).collect()
    }

    fn std_dev(x: impl Iterator<Item = f64> + Clone) -> f64 {
        let n = x.clone().count() as f64;
        let mean = x.clone().sum::<f64>() / n;
        (x.map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
    }

    #[test]
    fn every_generator_draws_from_its_own_stream() {
        // The per-sample noise once shared stream 1 with the wire's byte
        // corruption: a white-noise board with corruption on drew both from
        // the same bits.
        let all = rng_stream::ALL;
        for (i, a) in all.iter().enumerate() {
            for b in &all[i + 1..] {
                assert_ne!(a, b, "two generators share stream {a}");
            }
        }
        let config = MockConfig {
            board: BoardModel::from_toml_str("[channels.a1]\nwhite_std = 0.1\n").unwrap(),
            ..MockConfig::default()
        };
        use rand::RngCore;
        let mut sample = Simulation::new(&config).unwrap().sample_rng;
        let mut corrupt = rng_stream::generator(config.seed, rng_stream::FAULT_CORRUPT);
        assert_ne!(sample.next_u64(), corrupt.next_u64());
    }

    /// The step is set by accuracy alone: `rate · h ≤ MAX_RATE_STEP` for the
    /// fastest rate, and no finer. (Until issue 14 it was also at most a tenth
    /// of the sample period, a margin with no accuracy reason; the error this
    /// step makes is bounded against a fine reference in
    /// `fewer_steps_stay_within_the_rk4_error_bound_of_a_fine_reference`.)
    #[test]
    fn step_is_as_fine_as_the_fastest_rate_needs() {
        let wc = TAU * board::DEFAULT_ANTI_ALIAS_CUTOFF_HZ;
        for fs in [100.0, 500.0, 2000.0] {
            for scenario in ["free-swing", "forced"] {
                let config = MockConfig {
                    fs_hz: fs,
                    ..MockConfig::new(Scenario::parse(scenario).unwrap())
                };
                let sim = Simulation::new(&config).unwrap();
                let n = f64::from(sim.substeps());
                assert!(sim.fine_step_s() * wc <= MAX_RATE_STEP);
                assert!((sim.fine_step_s() * n * fs - 1.0).abs() < 1e-12);
                if scenario == "free-swing" {
                    // The filter is the fastest rate (the pendulum's modes are
                    // below 12 rad/s): one step fewer would be too coarse.
                    assert!(
                        n == 1.0 || wc / (fs * (n - 1.0)) > MAX_RATE_STEP,
                        "fs {fs}: {n}"
                    );
                }
            }
        }
        // 2π·40 Hz / (0.2 · 500 Hz) = 2.51 → 3.
        assert_eq!(
            Simulation::new(&MockConfig::default()).unwrap().substeps(),
            (wc / (MAX_RATE_STEP * DEFAULT_FS_HZ)).ceil() as u32
        );
    }

    /// Noise off, the default rig and free swing at 500 Hz: the filter outputs
    /// and the pendulum state at every sample of the default step (3 a sample,
    /// `z = ωc·h = 0.168`) against a reference with 8× finer steps. RK4's
    /// local error on the filter, a linear system driven by the slowly varying
    /// specific force, is at most `z⁵/120` of the state's scale per step and
    /// the filter forgets it with time constant `√2/ωc` (`√2/z` steps), so the
    /// output error is below `√2·z⁴/120 · |x|` ≈ 9.3e-6·|x|: with |x| ≤ 2g
    /// about 1.8e-4 m/s², 0.08 ADC count. The pendulum (fastest mode
    /// ω = 11.4 rad/s, `ωh` = 0.0076) gains a phase error of at most
    /// `ωT·(ωh)⁴/120` over `T`, 3e-11 rad over 10 s; the bound checked is
    /// 1e-9 rad. Halving the step must cut the filter error by about 2⁴.
    #[test]
    fn fewer_steps_stay_within_the_rk4_error_bound_of_a_fine_reference() {
        let mut board = BoardModel::default();
        for c in &mut board.channels {
            c.noise_density_mps2_rthz = 0.0;
        }
        let config = MockConfig {
            board,
            ..MockConfig::default()
        };
        let errors = |min_substeps: u32| {
            let mut sim = Simulation::with_min_substeps(&config, min_substeps).unwrap();
            let fine = sim.substeps() * 8;
            let mut reference = Simulation::with_min_substeps(&config, fine).unwrap();
            assert_eq!(reference.substeps(), fine);
            let (mut filter, mut angle) = (0.0f64, 0.0f64);
            for _ in 0..5000 {
                sim.next_sample();
                reference.next_sample();
                for i in 0..N_CHANNELS {
                    filter = filter.max((sim.y[4 + 2 * i] - reference.y[4 + 2 * i]).abs());
                }
                for i in 0..2 {
                    angle = angle.max((sim.y[i] - reference.y[i]).abs());
                }
            }
            (sim.substeps(), filter, angle)
        };
        let (n, filter, angle) = errors(MIN_SUBSTEPS);
        assert_eq!(n, 3);
        let z = TAU * board::DEFAULT_ANTI_ALIAS_CUTOFF_HZ / (DEFAULT_FS_HZ * f64::from(n));
        let bound = SQRT_2 * z.powi(4) / 120.0 * 2.0 * G_MPS2;
        assert!(
            filter < bound,
            "filter error {filter:e} m/s², bound {bound:e}"
        );
        assert!(angle < 1e-9, "angle error {angle:e} rad");
        let (_, half, _) = errors(2 * n);
        let ratio = filter / half;
        assert!(
            (10.0..24.0).contains(&ratio),
            "error ratio {ratio} ({filter:e} / {half:e})"
        );
    }

    #[test]
    fn noise_free_board_at_rest_reads_minus_g_on_radial_axes() {
        let config = MockConfig {
            board: BoardModel::noise_free(),
            ..MockConfig::default()
        };
        for (raw, truth) in run(&config, 1000) {
            // Hanging at rest: z = (0, −1) reads −g, y = (1, 0) reads 0.
            assert_eq!(
                raw.counts,
                [0, 0, -4096, -4096, 0, 0, -4096, -4096],
                "seq {}",
                raw.seq
            );
            assert_eq!(raw.flags, 0);
            assert_eq!(truth, PendulumState::default());
            // ψ = 0 with a zero offset of 0.3 rad: round(−0.3/2π · 65536) mod 65536.
            assert_eq!(raw.resolver, (65536 - 3129) as u16);
        }
    }

    #[test]
    fn held_pose_reads_gravity_components() {
        let config = MockConfig {
            board: BoardModel::noise_free(),
            ..MockConfig::default()
        };
        let samples = run(&config, 2000);
        let (t1, t2) = (30f64.to_radians(), 50f64.to_radians());
        // At angle θ the tangential axis (cos θ, sin θ) reads g sin θ and the
        // radial axis (sin θ, −cos θ) reads −g cos θ.
        let c = |x: f64| (x * 4096.0).round() as i16;
        let want = [
            c(t2.sin()),
            c(t2.sin()),
            c(-t2.cos()),
            c(-t2.cos()),
            c(t1.sin()),
            c(t1.sin()),
            c(-t1.cos()),
            c(-t1.cos()),
        ];
        assert_eq!(want, [3138, 3138, -2633, -2633, 2048, 2048, -3547, -3547]);
        // Held from 3 s to 4 s; the filter has settled 0.3 s in.
        for (raw, truth) in &samples[1650..2000] {
            assert_eq!(raw.counts, want, "seq {}", raw.seq);
            assert!(
                (truth.theta1_rad - t1).abs() < 1e-15
                    && (truth.psi_rad() - 20f64.to_radians()).abs() < 1e-15
            );
        }
    }

    #[test]
    fn move_is_smooth_and_release_starts_from_the_held_state() {
        let config = MockConfig {
            board: BoardModel::noise_free(),
            ..MockConfig::default()
        };
        let samples = run(&config, 2100);
        let (_, at_release) = samples[2000];
        assert_eq!(at_release.theta1_rad, 30f64.to_radians());
        assert_eq!(at_release.omega1_radps, 0.0);
        // Released from rest, gravity pulls θ1 back: θ̈1 < 0.
        assert!(at_release.alpha1_radps2 < -1.0);
        // And the motion continues smoothly: θ1 decreases, starting quadratically.
        let (_, s) = samples[2010];
        let dt = 10.0 / 500.0;
        let want = at_release.theta1_rad + 0.5 * at_release.alpha1_radps2 * dt * dt;
        assert!(
            (s.theta1_rad - want).abs() < 2e-4,
            "{} vs {want}",
            s.theta1_rad
        );
    }

    #[test]
    fn static_noise_matches_density_times_root_enbw() {
        // Ten times the default density so that quantisation (q²/12) is a small
        // correction. 50 s at rest: the filtered noise is correlated over about
        // 4 samples (∫ρ² dτ = 0.34/fc), so the estimate's scatter is ≈ 0.9 %.
        let mut config = free_swing(|p| p.rest_s = 60.0);
        for c in &mut config.board.channels {
            c.noise_density_mps2_rthz = 2.45e-3;
        }
        let samples = run(&config, 25_000);
        let enbw = 40.0 * (PI / 4.0) / (PI / 4.0).sin();
        let sigma = 2.45e-3 * enbw.sqrt() / LSB_MPS2;
        let want = (sigma * sigma + 1.0 / 12.0).sqrt();
        for ch in 0..8 {
            let got = std_dev(samples.iter().map(|(r, _)| f64::from(r.counts[ch])));
            assert!(
                (got / want - 1.0).abs() < 0.04,
                "ch{}: {got} LSB vs {want}",
                ch + 1
            );
        }
        // The default density: 0.68 LSB of noise, 0.74 LSB with quantisation.
        let config = free_swing(|p| p.rest_s = 60.0);
        let samples = run(&config, 25_000);
        let sigma = 2.45e-4 * enbw.sqrt() / LSB_MPS2;
        let want = (sigma * sigma + 1.0 / 12.0).sqrt();
        let pooled: Vec<f64> = (0..8)
            .map(|ch| std_dev(samples.iter().map(|(r, _)| f64::from(r.counts[ch]))))
            .collect();
        for (ch, got) in pooled.iter().enumerate() {
            assert!(
                (got / want - 1.0).abs() < 0.1,
                "ch{}: {got} LSB vs {want}",
                ch + 1
            );
        }
    }

    #[test]
    fn noise_is_white_below_the_cutoff() {
        // Averages of m consecutive samples (m/fs ≫ the filter's memory) have
        // variance density²/2 / (m/fs) (one-sided density D², i.e. D²/2 two-sided).
        let mut config = free_swing(|p| p.rest_s = 100.0);
        for c in &mut config.board.channels {
            c.noise_density_mps2_rthz = 2.45e-3;
        }
        let samples = run(&config, 40_000);
        let m = 50;
        let mut means = Vec::new();
        for ch in 0..8 {
            for block in samples.chunks(m) {
                means.push(
                    block
                        .iter()
                        .map(|(r, _)| f64::from(r.counts[ch]) * LSB_MPS2)
                        .sum::<f64>()
                        / m as f64,
                );
            }
        }
        // Remove each channel's mean before pooling.
        let per = means.len() / 8;
        let mut dev = Vec::new();
        for ch in 0..8 {
            let s = &means[ch * per..(ch + 1) * per];
            let mu = s.iter().sum::<f64>() / per as f64;
            dev.extend(s.iter().map(|v| v - mu));
        }
        let got = (dev.iter().map(|v| v * v).sum::<f64>() / dev.len() as f64).sqrt();
        let want = (2.45e-3f64.powi(2) / 2.0 / (m as f64 / 500.0)).sqrt();
        assert!((got / want - 1.0).abs() < 0.08, "{got} vs {want}");
    }

    #[test]
    fn counts_lag_the_truth_by_the_anti_alias_delay() {
        // Forced motion, noise-free board: regress (truth − counts) on the
        // truth's rate; the slope is the low-frequency group delay √2/ωc.
        let config = MockConfig {
            board: BoardModel::noise_free(),
            ..MockConfig::new(Scenario::parse("forced").unwrap())
        };
        let samples = run(&config, 7000);
        let geometry = Geometry::nominal();
        let ideal: Vec<[f64; 8]> = samples
            .iter()
            .map(|(_, s)| ideal_channels(&geometry, s))
            .collect();
        let dt = 1.0 / 500.0;
        let (mut num, mut den) = (0.0, 0.0);
        for k in 2000..6999 {
            for (ch, x) in ideal[k].iter().enumerate() {
                let rate = (ideal[k + 1][ch] - ideal[k - 1][ch]) / (2.0 * dt);
                let y = f64::from(samples[k].0.counts[ch]) * LSB_MPS2;
                num += (x - y) * rate;
                den += rate * rate;
            }
        }
        let tau = num / den;
        let want = SQRT_2 / (TAU * 40.0);
        assert!((tau / want - 1.0).abs() < 0.01, "delay {tau} s vs {want} s");
    }

    #[test]
    fn noise_blocks_hand_out_the_deviates_of_one_draw_a_step() {
        // Any block size gives the sequence of drawing eight a step.
        let mut one_by_one = rng_stream::generator(9, rng_stream::ANALOG_NOISE);
        let want: Vec<[f64; N_CHANNELS]> = (0..1000)
            .map(|_| std::array::from_fn(|_| one_by_one.sample(StandardNormal)))
            .collect();
        for block in [1, 7, NOISE_BLOCK_STEPS] {
            let mut rng = rng_stream::generator(9, rng_stream::ANALOG_NOISE);
            let mut noise = NoiseBlock::new();
            let got: Vec<_> = (0..1000).map(|_| noise.next_of(&mut rng, block)).collect();
            assert_eq!(got, want, "block of {block}");
        }
    }

    #[test]
    fn same_seed_same_samples_other_seed_other_noise() {
        let a = run(
            &MockConfig {
                seed: 42,
                ..MockConfig::default()
            },
            3000,
        );
        let b = run(
            &MockConfig {
                seed: 42,
                ..MockConfig::default()
            },
            3000,
        );
        assert_eq!(a, b);
        let c = run(
            &MockConfig {
                seed: 43,
                ..MockConfig::default()
            },
            3000,
        );
        let differing = a
            .iter()
            .zip(&c)
            .filter(|(x, y)| x.0.counts != y.0.counts)
            .count();
        assert!(differing > 1000, "only {differing} samples differ");
        // The truth does not depend on the noise.
        assert!(a.iter().zip(&c).all(|(x, y)| x.1 == y.1));
    }

    #[test]
    fn rails_set_the_overrange_flags() {
        let mut board = BoardModel::noise_free();
        board.channels[0].bias_mps2 = 100.0; // +10.2 g
        board.channels[1].bias_mps2 = -100.0;
        board.channels[6].gain = 9.0; // −9 g radial at rest
        let config = MockConfig {
            board,
            ..MockConfig::default()
        };
        for (raw, _) in run(&config, 200) {
            assert_eq!(raw.counts[0], i16::MAX);
            assert_eq!(raw.counts[1], i16::MIN);
            assert_eq!(raw.counts[6], i16::MIN);
            assert_eq!(raw.flags, 0b0100_0011);
            assert!(raw.overrange(0) && raw.overrange(1) && raw.overrange(6) && !raw.overrange(2));
        }
    }

    #[test]
    fn gain_and_bias_apply_to_the_true_specific_force() {
        let mut board = BoardModel::noise_free();
        board.channels[3].gain = 1.1;
        board.channels[4].bias_mps2 = 0.5;
        let config = MockConfig {
            board,
            ..MockConfig::default()
        };
        let (raw, _) = run(&config, 10)[9];
        assert_eq!(raw.counts[3], (-1.1f64 * 4096.0).round() as i16);
        assert_eq!(raw.counts[4], (0.5 / LSB_MPS2).round() as i16);
    }

    #[test]
    fn forced_scenario_tracks_the_sine() {
        let config = MockConfig {
            board: BoardModel::noise_free(),
            ..MockConfig::new(Scenario::parse("forced").unwrap())
        };
        let params = ForcedParams::default();
        let mut sim = Simulation::new(&config).unwrap();
        let (mut worst, mut max_torque, mut max_psi): (f64, f64, f64) = (0.0, 0.0, 0.0);
        for _ in 0..10_000 {
            let t = sim.time_s();
            let (_, s) = sim.next_sample();
            max_torque = max_torque.max(sim.last_hip_torque_nm().abs());
            if t >= 3.0 {
                worst = worst.max((s.theta1_rad - params.reference(t).0).abs());
                max_psi = max_psi.max(s.psi_rad().abs());
            }
        }
        // Needed hip torque ≲ a·A·ω² + (m1c1 + m2L1)g·sin A + knee reaction
        // ≈ 2.9 + 2.0 + 2 N·m; over Kp ≈ 3370 N·m/rad that is ≈ 2 mrad.
        assert!(worst < 5e-3, "worst θ1 error {worst} rad");
        assert!(
            max_torque < params.torque_limit_nm,
            "servo saturated: {max_torque} N·m"
        );
        // The knee is free: the lower bar swings relative to the upper one.
        assert!(max_psi > 0.1, "ψ stayed within {max_psi} rad");
    }

    #[test]
    fn resolver_reads_psi_within_half_an_lsb() {
        for (raw, truth) in run(&MockConfig::default(), 5000) {
            let decoded = f64::from(raw.resolver) * TAU / 65536.0 + 0.3;
            let err = wrap_pi(decoded - (truth.theta2_rad - truth.theta1_rad));
            assert!(
                err.abs() <= PI / 65536.0 * (1.0 + 1e-9),
                "seq {}: {err}",
                raw.seq
            );
        }
    }

    #[test]
    fn energy_is_conserved_in_the_undamped_free_swing() {
        let config = MockConfig {
            dynamics: DynamicsSpec::undamped(),
            board: BoardModel::noise_free(),
            ..MockConfig::default()
        };
        let mut sim = Simulation::new(&config).unwrap();
        let dynamics = *sim.dynamics();
        let mut e0 = None;
        let mut worst: f64 = 0.0;
        for _ in 0..7000 {
            let t = sim.time_s();
            let (_, s) = sim.next_sample();
            if t >= 4.0 {
                let e = dynamics.energy_j(&s);
                let e0 = *e0.get_or_insert(e);
                worst = worst.max((e - e0).abs() / e0);
            }
        }
        assert!(worst < 1e-6, "relative energy drift {worst}");
    }

    #[test]
    fn torque_drive_with_friction_and_base_keeps_the_power_balance() {
        // A simulated run (the Simulation, not the dynamics alone): the torque
        // source, dry and viscous friction at both joints and a shaking pivot.
        // The energy relative to the pivot must change by the integral of the
        // power balance, taken here by Simpson's rule over the samples.
        let params = ForcedParams {
            hip_drive: HipDrive::Torque,
            torque_amplitude_nm: 0.6,
            frequency_hz: 0.8,
            rest_s: 0.5,
            ..ForcedParams::default()
        };
        let config = MockConfig {
            dynamics: DynamicsSpec {
                hip_coulomb_nm: Some(0.01),
                knee_coulomb_nm: Some(0.008),
                coulomb_velocity_radps: Some(0.05),
                base: Some(BaseExcitation {
                    x_amplitude_m: 0.01,
                    x_frequency_hz: 1.3,
                    y_amplitude_m: 0.005,
                    y_frequency_hz: 2.1,
                    ..Default::default()
                }),
                ..DynamicsSpec::default()
            },
            board: BoardModel::noise_free(),
            ..MockConfig::new(Scenario::Forced(params))
        };
        let mut sim = Simulation::new(&config).unwrap();
        assert!(sim.hip_servo().is_none());
        let dy = *sim.dynamics();
        let n = 5001; // odd: Simpson over 10 s at 500 Hz
        let mut energy = Vec::with_capacity(n);
        let mut power = Vec::with_capacity(n);
        let mut terms = [0.0f64; 4];
        for _ in 0..n {
            let t = sim.time_s();
            let (_, s) = sim.next_sample();
            let tau = sim.last_hip_torque_nm();
            assert_eq!(tau, params.drive_torque_nm(t), "a pure torque source");
            let p = dy.power_balance(&s, tau, dy.base().at(t).accel_mps2);
            for (acc, v) in terms
                .iter_mut()
                .zip([p.drive_w, p.viscous_w, p.coulomb_w, p.base_w])
            {
                *acc += v.abs() / 500.0;
            }
            energy.push(dy.energy_j(&s));
            power.push(p.total_w());
        }
        // Each term must do work worth checking.
        assert!(terms.iter().all(|&w| w > 1e-3), "{terms:?}");
        let h = 1.0 / 500.0;
        let mut integral = 0.0;
        for k in (0..n - 1).step_by(2) {
            integral += h / 3.0 * (power[k] + 4.0 * power[k + 1] + power[k + 2]);
        }
        let de = energy[n - 1] - energy[0];
        let moved: f64 = terms.iter().sum();
        assert!(
            (de - integral).abs() < 1e-8 * moved,
            "ΔE {de} J vs ∫P dt {integral} J (work moved {moved} J)"
        );
    }

    #[test]
    fn sample_numbering_and_board_time() {
        let config = MockConfig {
            fs_hz: 300.0,
            ..MockConfig::default()
        };
        for (k, (raw, _)) in run(&config, 1000).iter().enumerate() {
            assert_eq!(raw.seq, k as u64);
            assert_eq!(raw.board_time_us, (k as f64 * 1e6 / 300.0).round() as u64);
        }
    }

    #[test]
    fn bad_configurations_are_errors_not_panics() {
        let bad = [
            MockConfig {
                fs_hz: 50.0,
                ..MockConfig::default()
            },
            MockConfig {
                fs_hz: 2001.0,
                ..MockConfig::default()
            },
            MockConfig {
                fs_hz: 500.5,
                ..MockConfig::default()
            },
            MockConfig {
                fs_hz: f64::NAN,
                ..MockConfig::default()
            },
            MockConfig {
                duration_s: Some(-1.0),
                ..MockConfig::default()
            },
            MockConfig {
                status_interval_s: Some(0.0),
                ..MockConfig::default()
            },
            MockConfig {
                dynamics: DynamicsSpec {
                    upper_mass_kg: Some(-1.0),
                    ..Default::default()
                },
                ..MockConfig::default()
            },
            // A 1 pm pendulum: ω² = g/(2c) ≈ 5e12 s⁻², far too stiff to integrate.
            MockConfig {
                dynamics: DynamicsSpec {
                    lower_com_m: Some(1e-12),
                    lower_inertia_kgm2: Some(1e-24),
                    ..Default::default()
                },
                ..MockConfig::default()
            },
            MockConfig {
                board: BoardModel {
                    anti_alias_cutoff_hz: 0.0,
                    ..Default::default()
                },
                ..MockConfig::default()
            },
            MockConfig {
                board: BoardModel {
                    anti_alias_cutoff_hz: 600.0,
                    ..Default::default()
                },
                ..MockConfig::default()
            },
            free_swing(|p| p.theta1_rad = f64::INFINITY),
        ];
        for config in &bad {
            let err = Simulation::new(config).unwrap_err();
            assert!(!err.to_string().is_empty());
        }
        let msg = Simulation::new(&bad[0]).unwrap_err().to_string();
        assert!(msg.contains("50") && msg.contains("100 to 2000"), "{msg}");
    }
}
