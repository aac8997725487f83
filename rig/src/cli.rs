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
    Record(RecordArgs),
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
    /// Source: `mock:free-swing` or `mock:forced` (the simulated rig),
    /// `serial:PATH` (the board's UART), `slcan:PATH` (a SLCAN adapter),
    /// `can:IFACE` (SocketCAN), `candump:FILE` (replay a `candump -L` log), or
    /// `mcap:FILE` (replay a recording's raw samples).
    #[arg(long)]
    pub source: String,
    /// File sources: pace by board time instead of running as fast as possible.
    #[arg(long)]
    pub realtime: bool,
    /// `serial:` and `slcan:`: the serial line's baud rate (default 921600).
    #[arg(long, value_name = "BAUD")]
    pub baud: Option<u32>,
    /// `slcan:`: the CAN bus bit rate the adapter is set to, bit/s (default 1000000).
    #[arg(long, value_name = "BPS")]
    pub bitrate: Option<u32>,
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
    /// Output recording.
    #[arg(long, value_name = "FILE.mcap")]
    pub out: PathBuf,
    /// Validate the recording after writing it (reads the file back) and print the result.
    #[arg(long)]
    pub validate: bool,
    /// With --validate: also write the validation as JSON.
    #[arg(long, value_name = "FILE", requires = "validate")]
    pub json: Option<PathBuf>,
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
    /// Zero-phase low-pass cutoff, Hz (default 5, the paper's).
    #[arg(long, value_name = "HZ")]
    pub lowpass_hz: Option<f64>,
    /// Use the complete part of a truncated recording (exit code 4 marks it).
    #[arg(long)]
    pub recover: bool,
    /// Acceptance limits.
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
    /// What the rig does: free-swing or forced.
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
            baud: self.baud,
            bitrate_bps: self.bitrate,
            candump_out: self.candump_out.is_some(),
            seed: self.seed,
            rate_hz: self.rate,
            board: self.board.clone(),
            theta1_deg: self.theta1_deg,
            psi_deg: self.psi_deg,
            sine_hz: self.sine_hz,
            sine_amplitude_deg: self.sine_amplitude_deg,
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
