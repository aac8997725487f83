//! `rig`: record, estimate and validate. Only this function chooses exit codes:
//! 0 passed, 1 hard failure, 2 usage (clap), 3 accuracy outside limits,
//! 4 data quality below limits.

use std::process::ExitCode;

use clap::Parser;
use rig::cli::{Cli, Command};
use rig::commands::{self, Outcome};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Record(a) => commands::record(a),
        Command::Estimate(a) => commands::estimate(a),
        Command::Validate(a) => commands::validate_cmd(a),
        Command::MockBoard(a) => rig::mock_board::run(a).map(|()| Outcome::Ok),
    };
    match result {
        Ok(Outcome::Ok) => ExitCode::SUCCESS,
        Ok(Outcome::AccuracyFailed) => ExitCode::from(3),
        Ok(Outcome::DataQualityFailed) => ExitCode::from(4),
        Err(e) => {
            eprintln!("rig: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
