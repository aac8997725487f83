//! Command-line definitions (clap). Only `main` turns outcomes into exit codes.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand};

use crate::error::UsageError;
use crate::verdict::Limits;

/// The pendulum rig: record, estimate and validate accelerometer knee angles.
#[derive(Debug, Parser)]
#[command(name = "rig", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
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
    MockBoard(crate::mock_board::MockBoardArgs),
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
    /// `slcan:`: the CAN bus bit rate the adapter is set to, bit/s.
    #[arg(long, value_name = "BPS", default_value_t = 1_000_000)]
    pub bitrate: u32,
    /// CAN sources: also log every raw frame received, in `candump -L` format.
    #[arg(long, value_name = "FILE")]
    pub candump_out: Option<PathBuf>,
    /// How long to record, s of board time.
    #[arg(long, value_name = "S")]
    pub duration: f64,
    /// Seed of the simulation (simulated sources).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Rig file (TOML); the nominal rig without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Board file (TOML): the true errors of the simulated board (simulated sources only).
    #[arg(long, value_name = "FILE")]
    pub board: Option<PathBuf>,
    /// Sample rate of the simulated board, Hz (100 to 2000).
    #[arg(long, value_name = "HZ", default_value_t = 500.0)]
    pub rate: f64,
    /// free-swing: upper bar angle of the release pose, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 30.0)]
    pub theta1_deg: f64,
    /// free-swing: knee angle of the release pose, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 20.0)]
    pub psi_deg: f64,
    /// forced: frequency of the hip sine, Hz.
    #[arg(long, value_name = "HZ", default_value_t = 1.0)]
    pub sine_hz: f64,
    /// forced: amplitude of the hip sine, degrees.
    #[arg(long, value_name = "DEG", default_value_t = 20.0)]
    pub sine_amplitude_deg: f64,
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
    /// A CSV with a `reference` column, or a recording.
    pub input: PathBuf,
    /// Rig file (TOML). For a recording, overrides the one stored in it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Write the validation as JSON (radians).
    #[arg(long, value_name = "FILE")]
    pub json: Option<PathBuf>,
    /// Zero-phase low-pass cutoff, Hz.
    #[arg(long, value_name = "HZ", default_value_t = crate::validate::DEFAULT_LOWPASS_HZ)]
    pub lowpass_hz: f64,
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
