//! Command-line definitions: every clap type of the binary lives here, with
//! the conversions from flags to the library's checked values (a
//! [`SourceSpec`], [`Limits`], [`Faults`]). A value that parses but cannot be
//! used is a [`UsageError`] naming the flag. Only `main` turns outcomes and
//! errors into exit codes.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};
use sim::wire::{Faults, WireError};

use crate::error::{positive, UsageError};
use crate::spec::{self, BoardLink, SimSpec, SourceFlags, SourceSpec};
use crate::verdict::Limits;

/// The longest `--duration`, s: 7 days.
pub const MAX_DURATION_S: f64 = 7.0 * 86_400.0;

/// The pendulum rig: record, estimate and validate accelerometer knee angles.
#[derive(Debug, Parser)]
#[command(name = "rig", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// A command line that is not a command to run, rendered by clap.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NotACommand {
    /// `--help`, `--version`: for standard output (exit 0).
    Text(String),
    /// A usage error: for standard error (exit 2).
    Usage(String),
}

/// The command line of this process, parsed; help, version and usage
/// errors are handed back as text (never printed here: `main` writes them
/// without panicking on a closed stream).
pub fn parse() -> Result<Cli, NotACommand> {
    Cli::try_parse().map_err(|e| {
        let text = e.render().to_string();
        if e.use_stderr() {
            NotACommand::Usage(text)
        } else {
            NotACommand::Text(text)
        }
    })
}

/// Subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Record a run from a source into an MCAP file.
    Record(Box<RecordArgs>),
    /// Estimate the knee angle of every sample of a CSV or MCAP input.
    Estimate(EstimateArgs),
    /// Validate the estimate against the reference (resolver) of a CSV or MCAP input.
    Validate(ValidateArgs),
    /// Run a simulated ACC8-R board on a new pseudo-terminal (prints its path first).
    MockBoard(MockBoardArgs),
    /// Sensitivity of the knee angle to each channel and site distance
    /// along a motion (the paper's eq. 9, Figs. 6–8).
    Sensitivity(SensitivityArgs),
    /// Predicted knee-angle error of a board from its error specification
    /// along a motion (the paper's eqs. 11–13).
    Budget(BudgetArgs),
    /// Make a recording that was cut short (a killed `rig record` leaves
    /// `FILE.partial`; a full disk; a truncated copy) whole: a clean, indexed
    /// MCAP file of everything complete in it.
    Recover(RecoverArgs),
    /// The paper's error table (one row per model violation) reproduced on
    /// the simulated rig, the paper's figure beside ours.
    ErrorTable(ErrorTableArgs),
    /// Run a test plan (TOML) on the rig: phases, measurements against their
    /// limits, one recording, a run record and a verdict (docs/sequencer.md).
    Run(RunArgs),
    /// Calibrate the board from a recording of rest poses (and a free
    /// swing): per-channel bias, gain and misalignment, the resolver zero,
    /// the site distances and offsets; writes the calibration file.
    Calibrate(CalibrateArgs),
    /// Characterise a board from a recording at rest: per channel noise
    /// density, Allan deviation, bias instability and random walk, stuck or
    /// saturated channels, the resolver, sample timing and clock drift,
    /// against a datasheet.
    Characterise(CharacteriseArgs),
    /// The acceptance report of a recording or a run folder: one
    /// self-contained HTML file with the paper's figures, Markdown and JSON
    /// beside it, byte-identical when regenerated (docs/reports.md).
    Report(ReportArgs),
    /// Command the hip drive (MOTOR_CMD at the sample rate, within the rig
    /// file's `[safety]` limits) for a while, then disable it.
    Drive(DriveArgs),
}

/// The link settings of `serial:` and `slcan:` sources, shared by the
/// commands that open a real board.
#[derive(Debug, Clone, Default, Args)]
pub struct LineArgs {
    /// `serial:` and `slcan:`: the serial line's baud rate (default 921600).
    #[arg(long, value_name = "BAUD")]
    pub baud: Option<u32>,
    /// `slcan:`: the CAN bus bit rate the adapter is set to, bit/s (default 1000000).
    #[arg(long, value_name = "BPS")]
    pub bitrate: Option<u32>,
}

/// `rig drive`.
#[derive(Debug, Args)]
pub struct DriveArgs {
    /// Source with a link to the drive: `mock:driven` (the simulated rig),
    /// `serial:PATH`, `slcan:PATH` or `can:IFACE`.
    #[arg(long)]
    pub source: String,
    /// `position` (θ1), `torque` or `disabled`.
    #[arg(
        long,
        value_name = "position|torque|disabled",
        default_value = "position"
    )]
    pub mode: String,
    /// Position mode: θ1 setpoint (or the sine's amplitude), degrees.
    #[arg(long, value_name = "DEG")]
    pub setpoint_deg: Option<f64>,
    /// Torque mode: hip torque, N·m.
    #[arg(long, value_name = "NM")]
    pub torque_nm: Option<f64>,
    /// Position mode: a sine of this frequency, Hz, instead of a hold.
    #[arg(long, value_name = "HZ")]
    pub sine_hz: Option<f64>,
    /// Position mode: the hold's setpoint is reached along a minimum-jerk
    /// ramp of this long, s.
    #[arg(long, value_name = "S", default_value_t = 0.5)]
    pub ramp_s: f64,
    /// How long to command the drive, s of board time (then it is disabled).
    #[arg(long, value_name = "S")]
    pub duration: f64,
    /// Rig file (TOML): its `[safety]` limits apply; the nominal rig (default limits) without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Serial line and CAN bus settings of the real sources.
    #[command(flatten)]
    pub line: LineArgs,
    /// Simulated sources: seed (default 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Simulated sources: board file (TOML; `[drive]` sets the simulated drive).
    #[arg(long, value_name = "FILE")]
    pub board: Option<PathBuf>,
    /// Simulated sources: sample rate, Hz (default 500).
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// Simulated sources: `uart` (default), `slcan`, `can` or `none`.
    #[arg(long, value_name = "uart|slcan|can|none")]
    pub mock_link: Option<String>,
}

impl DriveArgs {
    /// The source `--source` and its flags name, checked.
    pub fn source_spec(&self) -> Result<SourceSpec, UsageError> {
        let flags = SourceFlags {
            realtime: false,
            baud: self.line.baud,
            bitrate_bps: self.line.bitrate,
            candump_out: false,
            seed: self.seed,
            rate_hz: self.rate,
            board: self.board.clone(),
            theta1_deg: None,
            psi_deg: None,
            sine_hz: None,
            sine_amplitude_deg: None,
            knee_free: false,
            mock_link: self.mock_link.clone(),
            faults: Faults::none(),
        };
        SourceSpec::parse(&self.source, &flags)
    }

    /// The motion the flags ask for and `--duration`, s, checked.
    pub fn motion(&self) -> Result<(crate::drive::Motion, f64), UsageError> {
        use crate::drive::Motion;
        let duration_s = positive("--duration", self.duration, "number of seconds")?;
        let only = |flag: &str, given: bool, mode: &str| {
            if given {
                Err(UsageError::new(format!(
                    "{flag} does not apply to --mode {mode}"
                )))
            } else {
                Ok(())
            }
        };
        let finite = |flag: &str, v: f64| {
            if v.is_finite() {
                Ok(v)
            } else {
                Err(UsageError::new(format!(
                    "{flag} {v}: must be a finite number"
                )))
            }
        };
        let motion = match self.mode.as_str() {
            "position" => {
                only("--torque-nm", self.torque_nm.is_some(), "position")?;
                let deg = self
                    .setpoint_deg
                    .ok_or_else(|| UsageError::new("--mode position needs --setpoint-deg"))?;
                let theta1_rad = finite("--setpoint-deg", deg)?.to_radians();
                match self.sine_hz {
                    Some(f) => Motion::Sine {
                        amplitude_rad: theta1_rad,
                        frequency_hz: positive("--sine-hz", f, "frequency in Hz")?,
                    },
                    None => Motion::Hold {
                        theta1_rad,
                        ramp_s: if self.ramp_s == 0.0 {
                            0.0
                        } else {
                            positive("--ramp-s", self.ramp_s, "number of seconds")?
                        },
                    },
                }
            }
            "torque" => {
                only("--setpoint-deg", self.setpoint_deg.is_some(), "torque")?;
                only("--sine-hz", self.sine_hz.is_some(), "torque")?;
                let q = self
                    .torque_nm
                    .ok_or_else(|| UsageError::new("--mode torque needs --torque-nm"))?;
                Motion::Torque {
                    torque_nm: finite("--torque-nm", q)?,
                }
            }
            "disabled" => {
                only("--setpoint-deg", self.setpoint_deg.is_some(), "disabled")?;
                only("--torque-nm", self.torque_nm.is_some(), "disabled")?;
                Motion::Disabled
            }
            other => {
                return Err(UsageError::new(format!(
                    "--mode {other}: must be position, torque or disabled"
                )))
            }
        };
        Ok((motion, duration_s))
    }
}

/// `rig run`.
#[derive(Debug, Args)]
pub struct RunArgs {
    /// The test plan (TOML), e.g. `fixtures/plans/acceptance.toml`.
    pub plan: PathBuf,
    /// Source: `mock` (the simulated rig, moved by the plan), `serial:PATH`,
    /// `slcan:PATH` or `can:IFACE`.
    #[arg(long)]
    pub source: String,
    /// Rig file (TOML); the nominal rig without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// `--source mock`: board file (TOML), the true errors of the simulated board.
    #[arg(long, value_name = "FILE")]
    pub board: Option<PathBuf>,
    /// `--source mock`: seed of the simulation (default 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Calibration file (`rig calibrate`): applied to every sample (channels
    /// and sites corrected, its resolver zero), stored in the recording.
    #[arg(long, value_name = "FILE")]
    pub cal: Option<PathBuf>,
    /// `--source mock`: pace the simulated rig by the wall clock, so a person can watch.
    #[arg(long)]
    pub realtime: bool,
    /// The rig has no hip drive: no MOTOR_CMD is sent; static poses are set
    /// by the operator at a prompt (standard input must be a terminal);
    /// free swings and forced motion are refused.
    #[arg(long)]
    pub no_drive: bool,
    /// Serial line and CAN bus settings of the real sources.
    #[command(flatten)]
    pub line: LineArgs,
    /// Output directory: run.json, events.jsonl, recording.mcap (created; must not hold a run).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Device under test, for the run record.
    #[arg(long, value_name = "ID")]
    pub dut: Option<String>,
    /// Test station, for the run record.
    #[arg(long, value_name = "ID")]
    pub station: Option<String>,
    /// Operator, for the run record.
    #[arg(long, value_name = "NAME")]
    pub operator: Option<String>,
    /// Print the events as JSON lines on standard output (no progress
    /// display; the summary goes to standard error).
    #[arg(long)]
    pub json: bool,
}

/// `rig calibrate`.
#[derive(Debug, Args)]
pub struct CalibrateArgs {
    /// Recording of rest poses (e.g. `mock:static-poses`): at least 4, better
    /// 6 or more, both bars at clearly different angles, 2 s still each.
    pub input: PathBuf,
    /// Recording of a free swing: refines the site distances and offsets and
    /// the upper bar's common misalignment.
    #[arg(long, value_name = "FILE.mcap")]
    pub swing: Option<PathBuf>,
    /// Rig file (TOML); the one stored in the recording without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// The calibration file to write.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
    /// Keep a calibration whose residuals exceed the limits.
    #[arg(long)]
    pub force: bool,
    /// Also write the calibration report as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// A separate validation recording: its knee accuracy before and after
    /// calibration is reported.
    #[arg(long, value_name = "FILE.mcap")]
    pub check: Option<PathBuf>,
}

/// `rig characterise`.
#[derive(Debug, Args)]
pub struct CharacteriseArgs {
    /// A recording of the rig at rest (e.g. `rig record --source mock:rest`).
    pub input: PathBuf,
    /// Datasheet (TOML) the channels and the clock are judged against;
    /// without it only stuck, saturated and noisy-beside-siblings fail.
    #[arg(long, value_name = "DATASHEET.toml")]
    pub spec: Option<PathBuf>,
    /// Write the figures as JSON.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Write spectra and Allan plots (SVG), the JSON and the summary into this folder.
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Use the complete part of a truncated recording (exit code 4 marks it).
    #[arg(long)]
    pub recover: bool,
}

/// `rig recover`.
#[derive(Debug, Args)]
pub struct RecoverArgs {
    /// The recording cut short, e.g. `run.mcap.partial`.
    pub input: PathBuf,
    /// The recovered recording (written under a temporary name, renamed when complete).
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
}

/// `rig record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    /// Source: `mock:free-swing`, `mock:forced`, `mock:static-poses` or `mock:rest` (the simulated rig),
    /// `serial:PATH` (the board's UART), `slcan:PATH` (a SLCAN adapter),
    /// `can:IFACE` (SocketCAN), `candump:FILE` (replay a `candump -L` log), or
    /// `mcap:FILE` (replay a recording's raw samples).
    #[arg(long)]
    pub source: String,
    /// File sources: pace by board time instead of running as fast as possible.
    #[arg(long)]
    pub realtime: bool,
    /// Serial line and CAN bus settings of the real sources.
    #[command(flatten)]
    pub line: LineArgs,
    /// CAN sources: also log every raw frame received, in `candump -L` format.
    #[arg(long, value_name = "FILE")]
    pub candump_out: Option<PathBuf>,
    /// How long to record, s of board time.
    #[arg(long, value_name = "S")]
    pub duration: f64,
    /// Simulated sources: seed of the simulation (default 1).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Rig file (TOML); the nominal rig without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Simulated sources: board file (TOML), the true errors of the simulated board.
    #[arg(long, value_name = "FILE")]
    pub board: Option<PathBuf>,
    /// Calibration file (TOML, from `rig calibrate`): channels and sites
    /// corrected, its resolver zero used. Stored in the recording
    /// (`rig.calibration`).
    #[arg(long, value_name = "FILE")]
    pub cal: Option<PathBuf>,
    /// Simulated sources: sample rate of the board, Hz (100 to 2000; default 500).
    #[arg(long, value_name = "HZ")]
    pub rate: Option<f64>,
    /// mock:free-swing: upper bar angle of the release pose, degrees (default 30).
    #[arg(long, value_name = "DEG")]
    pub theta1_deg: Option<f64>,
    /// mock:free-swing: knee angle of the release pose, degrees (default 20).
    #[arg(long, value_name = "DEG")]
    pub psi_deg: Option<f64>,
    /// mock:forced: frequency of the hip sine, Hz (default 1).
    #[arg(long, value_name = "HZ")]
    pub sine_hz: Option<f64>,
    /// mock:forced: amplitude of the hip sine, degrees (default 20).
    #[arg(long, value_name = "DEG")]
    pub sine_amplitude_deg: Option<f64>,
    /// End the recording (exit 4) when no sample has been decoded for this
    /// long, s (default 2): a board that sends garbage, or nothing. File
    /// sources (candump:, mcap:) end at their end unless this is given.
    #[arg(long, value_name = "S")]
    pub stall_timeout: Option<f64>,
    /// mock:static-poses: no knee fixture, the lower bar hangs plumb in
    /// every pose (a set of poses that cannot calibrate it).
    #[arg(long)]
    pub knee_free: bool,
    /// Output recording.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Validate the recording after writing it (reads the file back) and print the result.
    #[arg(long)]
    pub validate: bool,
    /// With --validate: also write the validation as JSON.
    #[arg(long, value_name = "FILE", requires = "validate")]
    pub json: Option<PathBuf>,
    /// Print progress and events as JSON lines on standard output (no
    /// display; everything else the command prints goes to standard
    /// error). An output file that is standard output is refused.
    #[arg(long)]
    pub progress_json: bool,
    /// Acceptance limits used with --validate.
    #[command(flatten)]
    pub limits: LimitArgs,
    /// Simulated sources: how the simulated board reaches rig — `uart`
    /// (default), `slcan` or `can` through the real decoders, or `none`
    /// (the simulation's samples directly, no decoder).
    #[arg(long, value_name = "uart|slcan|can|none")]
    pub mock_link: Option<String>,
    /// Simulated sources: faults injected on the simulated link.
    #[command(flatten)]
    pub fault_args: FaultArgs,
}

/// `rig sensitivity`.
#[derive(Debug, Args)]
pub struct SensitivityArgs {
    /// The motion: a recording, or a CSV (`t`, `a1`…`a8` in m/s²).
    pub input: PathBuf,
    /// Rig file (TOML). For a recording, overrides the one stored in it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Write the summary as JSON (`per_unit`: a1…a8 in rad per m/s², s1…s4 in rad per m).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Numeric sensitivities by the paper's one-sided differences (+1 m/s²,
    /// +1 mm) instead of central differences of the same steps.
    #[arg(long)]
    pub one_sided: bool,
}

/// `rig budget`.
#[derive(Debug, Args)]
pub struct BudgetArgs {
    /// Error specification (TOML): `[channels.a1] mean, std` (m/s²),
    /// `[sites.s1] mean, std` (m), optional `[correlation] "a1,a3" = 0.5`.
    #[arg(long, value_name = "FILE")]
    pub spec: PathBuf,
    /// The motion: a recording, or a CSV (`t`, `a1`…`a8` in m/s²).
    pub input: PathBuf,
    /// Rig file (TOML). For a recording, overrides the one stored in it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Write the prediction as JSON (`predicted`: mean and std, rad).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
}

/// `rig estimate`.
#[derive(Debug, Args)]
pub struct EstimateArgs {
    /// Rig file (TOML). For an MCAP input the recording's own rig file is used without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Input: a CSV (`t`, `a1`…`a8`, optional `reference`) or a recording.
    #[arg(long, value_name = "FILE")]
    pub input: PathBuf,
    /// Output CSV: `t,knee,valid[,reference,error]`.
    #[arg(long, value_name = "FILE.csv")]
    pub output: PathBuf,
    /// Calibration file (TOML, from `rig calibrate`): channels and sites
    /// corrected, its resolver zero used. For a recording, overrides the
    /// one stored in it.
    #[arg(long, value_name = "FILE")]
    pub cal: Option<PathBuf>,

    /// Use the complete part of a truncated recording.
    #[arg(long)]
    pub recover: bool,
}

/// `rig validate`.
#[derive(Debug, Args)]
pub struct ValidateArgs {
    /// CSVs with a `reference` column, or recordings: several are validated
    /// in parallel, each with its own report, then a summary table.
    #[arg(required = true, num_args = 1.., value_name = "FILE")]
    pub inputs: Vec<PathBuf>,
    /// Rig file (TOML). For a recording, overrides the one stored in it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Write the validation as JSON (radians); with several inputs, a JSON
    /// array of one object per input, in the order given.
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Calibration file (TOML, from `rig calibrate`): channels and sites
    /// corrected, its resolver zero used. For a recording, overrides the
    /// one stored in it.
    #[arg(long, value_name = "FILE")]
    pub cal: Option<PathBuf>,
    /// Zero-phase low-pass cutoff, Hz (default 5, the paper's).
    #[arg(long, value_name = "HZ")]
    pub lowpass_hz: Option<f64>,
    /// Use the complete part of a truncated recording (exit code 4 marks it).
    #[arg(long)]
    pub recover: bool,
    /// Also write the acceptance report (report.html, report.md,
    /// report.json) into this folder (docs/reports.md).
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Print progress and events as JSON lines on standard output (no
    /// display; the reports go to standard error). A `--json` that is
    /// standard output is refused.
    #[arg(long)]
    pub progress_json: bool,
    /// Acceptance limits.
    #[command(flatten)]
    pub limits: LimitArgs,
}

/// `rig report`.
#[derive(Debug, Args)]
pub struct ReportArgs {
    /// A recording, or a run folder holding `recording.mcap` (`rig run --out`).
    pub input: PathBuf,
    /// Output folder: report.html, report.md, report.json (created).
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,
    /// Rig file (TOML): overrides the one stored in the recording.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Calibration file (TOML, from `rig calibrate`): channels and sites
    /// corrected, its resolver zero used, as `rig validate --cal` does.
    /// Overrides the one stored in the recording; the report names it.
    #[arg(long, value_name = "FILE")]
    pub cal: Option<PathBuf>,
    /// Zero-phase low-pass cutoff, Hz (default: the plan's, else 5).
    #[arg(long, value_name = "HZ")]
    pub lowpass_hz: Option<f64>,
    /// Use the complete part of a truncated recording.
    #[arg(long)]
    pub recover: bool,
    /// Limits for a recording made without a plan (`rig validate`'s).
    #[command(flatten)]
    pub limits: LimitArgs,
}

/// Acceptance limits: exit code 3 (accuracy) or 4 (data quality) when exceeded.
#[derive(Debug, Args, Clone, Copy)]
pub struct LimitArgs {
    /// Largest acceptable rms knee error, rad: delay-compensated and low-passed,
    /// whole run (0.05 rad is what closed-loop stimulation needs).
    #[arg(long, value_name = "RAD", default_value_t = Limits::DEFAULT.max_rms_rad)]
    pub max_rms_rad: f64,
    /// Largest acceptable fraction of samples excluded from validation.
    #[arg(long, value_name = "FRACTION", default_value_t = Limits::DEFAULT.max_excluded_fraction)]
    pub max_excluded_fraction: f64,
    /// Largest acceptable fraction of samples lost (sequence gaps).
    #[arg(long, value_name = "FRACTION", default_value_t = Limits::DEFAULT.max_lost_fraction)]
    pub max_lost_fraction: f64,
}

/// `rig mock-board`: a simulated board on a new pseudo-terminal.
#[derive(Debug, Clone, Args)]
pub struct MockBoardArgs {
    /// Link: `uart` (COBS packets, ICD section 5, on a pty), `slcan` (the CAN
    /// frames of section 4 through a simulated SLCAN adapter on a pty, closed
    /// until the host sends `O`) or `can:IFACE` (the CAN frames sent on the
    /// SocketCAN interface IFACE, e.g. `can:vcan0`; Linux).
    #[arg(long, value_name = "uart|slcan|can:IFACE", default_value = "uart", value_parser = BoardLink::parse)]
    pub link: BoardLink,
    /// What the rig does: free-swing, forced or rest.
    #[arg(long, value_name = "NAME", default_value = "free-swing")]
    pub scenario: String,
    /// Seed of the simulation's noise and of the faults.
    #[arg(long, default_value_t = spec::DEFAULT_SEED)]
    pub seed: u64,
    /// Sample rate at power-up, Hz (100 to 2000; SET_RATE changes it on the UART).
    #[arg(long, value_name = "HZ", default_value_t = sim::DEFAULT_FS_HZ)]
    pub rate: f64,
    /// Produce samples as fast as the reader takes them instead of in real time.
    #[arg(long)]
    pub as_fast_as_possible: bool,
    /// Stop after this many seconds of board time; runs until Ctrl-C without it.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Paced: when the board falls more than this far behind its schedule
    /// (its process was not run: a loaded or emulated machine), it goes on
    /// from now instead of sending the missed samples in a burst; board time
    /// then runs slower than the wall clock. Default: catch up at once.
    #[arg(long, value_name = "MS")]
    pub max_lag_ms: Option<f64>,
    /// Rig file (TOML): geometry and dynamics; the nominal rig without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Board file (TOML): the simulated board's true errors.
    #[arg(long, value_name = "FILE")]
    pub board: Option<PathBuf>,
    /// SLCAN: start with the adapter's channel open (as if the host had sent `O`).
    #[arg(long)]
    pub slcan_open: bool,
    /// Faults injected on the wire.
    #[command(flatten)]
    pub fault_args: FaultArgs,
}

/// Faults injected on the simulated board's wire (`rig mock-board`, and
/// `rig record --source mock:` over a `--mock-link`).
#[derive(Debug, Clone, Copy, Default, Args)]
pub struct FaultArgs {
    /// Fault: probability that each byte of the stream is corrupted (CAN:
    /// each payload byte's bits flipped, and the frame sent with a wrong DLC).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub corrupt_prob: f64,
    /// Fault: probability that each packet (UART) or frame (SLCAN, CAN) is dropped.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub drop_prob: f64,
    /// Fault: send each sample's ACC_A/B/C frames in a random order (SLCAN, CAN).
    #[arg(long)]
    pub reorder: bool,
    /// Fault: probability that each packet or frame is cut short (CAN: fewer
    /// data bytes, a shorter DLC).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub truncate_prob: f64,
    /// Fault: probability of a burst of garbage bytes before each sample (CAN:
    /// 1 to 4 frames with identifiers the frame map does not know).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub garbage_prob: f64,
    /// Fault: the board vanishes after this many seconds of board time (the
    /// port is closed at once).
    #[arg(long, value_name = "S")]
    pub disconnect_after: Option<f64>,
}

impl FaultArgs {
    /// The faults the flags ask for, as given.
    pub fn faults(&self) -> Faults {
        Faults {
            corrupt_byte_prob: self.corrupt_prob,
            drop_frame_prob: self.drop_prob,
            reorder_frames: self.reorder,
            truncate_prob: self.truncate_prob,
            garbage_prob: self.garbage_prob,
            disconnect_after_s: self.disconnect_after,
        }
    }

    /// The faults, checked; a value out of range names its flag.
    pub fn checked_faults(&self) -> Result<Faults, UsageError> {
        let faults = self.faults();
        match faults.validate() {
            Err(WireError::Fault {
                name,
                value,
                reason,
            }) => {
                let flag = match name {
                    "corrupt_byte_prob" => "--corrupt-prob",
                    "drop_frame_prob" => "--drop-prob",
                    "truncate_prob" => "--truncate-prob",
                    "garbage_prob" => "--garbage-prob",
                    "disconnect_after_s" => "--disconnect-after",
                    other => other,
                };
                Err(UsageError::new(format!("{flag} {value}: must be {reason}")))
            }
            Err(other) => Err(UsageError::new(other.to_string())),
            Ok(()) => Ok(faults),
        }
    }
}

impl RecordArgs {
    /// The source `--source` and its flags name, checked.
    pub fn source_spec(&self) -> Result<SourceSpec, UsageError> {
        let flags = SourceFlags {
            realtime: self.realtime,
            baud: self.line.baud,
            bitrate_bps: self.line.bitrate,
            candump_out: self.candump_out.is_some(),
            seed: self.seed,
            rate_hz: self.rate,
            board: self.board.clone(),
            theta1_deg: self.theta1_deg,
            psi_deg: self.psi_deg,
            sine_hz: self.sine_hz,
            sine_amplitude_deg: self.sine_amplitude_deg,
            knee_free: self.knee_free,
            mock_link: self.mock_link.clone(),
            faults: self.fault_args.checked_faults()?,
        };
        SourceSpec::parse(&self.source, &flags)
    }

    /// `--duration`, checked: a positive number of seconds, at most
    /// [`MAX_DURATION_S`] (7 days).
    pub fn duration_s(&self) -> Result<f64, UsageError> {
        let d = positive("--duration", self.duration, "number of seconds")?;
        if d > MAX_DURATION_S {
            return Err(UsageError::new(format!(
                "--duration {}: at most {} s (7 days) can be recorded in one file",
                crate::text::num(d),
                crate::text::num(MAX_DURATION_S)
            )));
        }
        Ok(d)
    }

    /// `--stall-timeout`, checked: a positive number of seconds (default 2).
    pub fn stall_timeout_s(&self) -> Result<f64, UsageError> {
        match self.stall_timeout {
            Some(s) => positive("--stall-timeout", s, "number of seconds"),
            None => Ok(crate::stall::DEFAULT_STALL_TIMEOUT_S),
        }
    }
}

impl LimitArgs {
    /// The limits, checked.
    pub fn limits(&self) -> Result<Limits, UsageError> {
        Limits::new(
            self.max_rms_rad,
            self.max_excluded_fraction,
            self.max_lost_fraction,
        )
    }
}

impl MockBoardArgs {
    /// The simulation the flags describe, checked (the scenario by name with
    /// its default parameters).
    pub fn sim_spec(&self) -> Result<SimSpec, UsageError> {
        Ok(SimSpec {
            scenario: spec::scenario(&self.scenario)
                .map_err(|e| UsageError::new(format!("--scenario {}: {e}", self.scenario)))?,
            seed: self.seed,
            rate_hz: spec::rate_hz("--rate", self.rate)?,
            board: self.board.clone(),
            // mock-board serves its own --link; these are record's.
            link: crate::sim_source::MockLink::default(),
            faults: Faults::default(),
        })
    }

    /// `--duration`, checked: a positive number of seconds, when given.
    pub fn duration_s(&self) -> Result<Option<f64>, UsageError> {
        self.duration
            .map(|d| positive("--duration", d, "number of seconds"))
            .transpose()
    }

    /// `--max-lag-ms`, checked: a positive number of milliseconds, when given.
    pub fn max_lag(&self) -> Result<Option<std::time::Duration>, UsageError> {
        self.max_lag_ms
            .map(|ms| {
                positive("--max-lag-ms", ms, "number of milliseconds")
                    .map(|ms| std::time::Duration::from_secs_f64(ms * 1e-3))
            })
            .transpose()
    }

    /// The faults the flags ask for, as given.
    pub fn faults(&self) -> Faults {
        self.fault_args.faults()
    }

    /// The faults, checked; a value out of range names its flag.
    pub fn checked_faults(&self) -> Result<Faults, UsageError> {
        self.fault_args.checked_faults()
    }
}

/// `rig error-table`.
#[derive(Debug, Args)]
pub struct ErrorTableArgs {
    /// Write the table as JSON (`rows`: name, paper_rad, ours_rad, …; rad).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Seed of the simulated board's noise.
    #[arg(long, default_value_t = spec::DEFAULT_SEED)]
    pub seed: u64,
}
