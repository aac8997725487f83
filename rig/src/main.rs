//! `rig`: record, estimate, validate and recover. Only this function chooses
//! exit codes: 0 passed, 1 hard failure, 2 usage (clap, or a [`UsageError`]
//! found after parsing), 3 accuracy outside limits, 4 data quality below
//! limits. Nothing here or below prints with `println!`/`eprintln!`: a closed
//! standard output ends the output quietly, a full one is exit 1, and
//! diagnostics are dropped when standard error is closed ([`rig::output`]).
//!
//! [`UsageError`]: rig::error::UsageError

use std::process::ExitCode;

use rig::cli::{self, Command, NotACommand};
use rig::verdict::Outcome;
use rig::{
    analysis, calibrate, characterise, commands, diag, drive, error, error_table, mock_board,
    output, record, recover, run, signal,
};

fn main() -> ExitCode {
    let cli = match cli::parse() {
        Ok(cli) => cli,
        Err(not) => return not_a_command(&not),
    };
    let result = match &cli.command {
        Command::Record(a) => record::record(a, &signal::stop_flag()),
        Command::Estimate(a) => commands::estimate(a),
        Command::Validate(a) => commands::validate_cmd(a),
        Command::MockBoard(a) => mock_board::run(a, &signal::stop_flag()).map(|()| Outcome::Ok),
        Command::Sensitivity(a) => analysis::sensitivity_cmd(a),
        Command::Budget(a) => analysis::budget_cmd(a),
        Command::Recover(a) => recover::run(a),
        Command::ErrorTable(a) => error_table::error_table_cmd(a),
        Command::Run(a) => run::run(a, &signal::stop_flag()),
        Command::Calibrate(a) => calibrate::calibrate_cmd(a),
        Command::Characterise(a) => characterise::characterise_cmd(a),
        Command::Report(a) => commands::report_cmd(a),
        Command::Drive(a) => drive::drive_cmd(a, &signal::stop_flag()),
    };
    match result {
        Ok(Outcome::Ok) => ExitCode::SUCCESS,
        Ok(Outcome::AccuracyFailed) => ExitCode::from(3),
        Ok(Outcome::DataQualityFailed) => ExitCode::from(4),
        Err(e) => {
            diag!("rig: error: {e:#}");
            ExitCode::from(if error::is_usage(&e) { 2 } else { 1 })
        }
    }
}

/// Help and version (standard output, exit 0; exit 1 when it cannot be
/// written) and clap's usage errors (standard error, exit 2).
fn not_a_command(not: &NotACommand) -> ExitCode {
    match not {
        NotACommand::Usage(text) => {
            diag!("{}", text.trim_end());
            ExitCode::from(2)
        }
        NotACommand::Text(text) => match output::print(text) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                diag!("rig: error: {e:#}");
                ExitCode::FAILURE
            }
        },
    }
}
