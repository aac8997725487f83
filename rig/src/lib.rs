//! # rig — the pendulum rig's command-line tool, as a library
//!
//! Recording ([`recording`]), the rig file ([`config`]), CSV I/O ([`csvio`]),
//! the processing chain ([`pipeline`]), validation ([`validate`]) and reports
//! ([`report`]) against the limits ([`verdict`]). The `rig` binary is a thin
//! `main` over [`commands`]; [`error`] holds the usage error it maps to exit
//! code 2.

pub mod cli;
pub mod commands;
pub mod config;
pub mod csvio;
pub mod error;
pub mod link;
pub mod mock_board;
pub mod pipeline;
pub mod recording;
pub mod replay;
pub mod report;
pub mod sim_source;
pub mod sources;
pub mod validate;
pub mod verdict;
