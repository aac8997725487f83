//! `rig`: record, estimate and validate. Only this function chooses exit codes:
//! 0 passed, 1 hard failure, 2 usage (clap, or a [`UsageError`] found after
//! parsing), 3 accuracy outside limits, 4 data quality below limits.
//!
//! [`UsageError`]: rig::error::UsageError

use std::process::ExitCode;

use clap::Parser;
use rig::cli::{Cli, Command};
use rig::verdict::Outcome;
use rig::{analysis, commands, error, error_table, mock_board, record, signal};

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Record(a) => record::record(a, &signal::stop_flag()),
        Command::Estimate(a) => commands::estimate(a),
        Command::Validate(a) => commands::validate_cmd(a),
        Command::MockBoard(a) => mock_board::run(a, &signal::stop_flag()).map(|()| Outcome::Ok),
        Command::Sensitivity(a) => analysis::sensitivity_cmd(a),
        Command::Budget(a) => analysis::budget_cmd(a),
        Command::ErrorTable(a) => error_table::error_table_cmd(a),
    };
    match result {
        Ok(Outcome::Ok) => ExitCode::SUCCESS,
        Ok(Outcome::AccuracyFailed) => ExitCode::from(3),
        Ok(Outcome::DataQualityFailed) => ExitCode::from(4),
        Err(e) => {
            eprintln!("rig: error: {e:#}");
            ExitCode::from(if error::is_usage(&e) { 2 } else { 1 })
        }
    }
}
