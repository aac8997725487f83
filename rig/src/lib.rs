//! # rig — the pendulum rig's command-line tool, as a library
//!
//! The `rig` binary is a thin `main` over this library; only `main` chooses
//! exit codes. Modules, from the command line down:
//!
//! * [`cli`]: every clap type (`record`, `estimate`, `validate`,
//!   `mock-board`) and the conversions from flags to checked values;
//! * [`record`]: `rig record`, in steps on one session;
//!   [`commands`]: `rig estimate` and `rig validate`;
//!   [`recover`]: `rig recover`, a recording cut short made whole;
//!   [`mock_board`]: `rig mock-board`, the simulated board on a pty or CAN;
//!   [`analysis`]: `rig sensitivity` and `rig budget` (the paper's error analysis);
//!   [`error_table`]: `rig error-table` (the paper's error table, simulated);
//!   [`run`]: `rig run`, the test sequencer (plans, measurements, outcomes,
//!   the run record);
//!   [`calibrate`]: `rig calibrate` (the board's calibration file and
//!   report); [`calfile`]: calibration files loaded, stored in and found
//!   in recordings, checked against the board and rig;
//!   [`characterise`]: `rig characterise`, a board at rest against its
//!   datasheet (noise density, Allan deviation, bias stability, timing);
//! * [`spec`]: `--source` and `--link` parsed once into typed specs;
//!   [`sources`]: opening a source from its spec, and the simulated rig's
//!   configuration; [`sim_source`] (`mock:`) and [`replay`] (`mcap:`), the
//!   sources this crate implements;
//! * [`verdict`]: limits, verdicts and outcomes; [`report`]: the JSON and
//!   human reports; [`validate`]: the error statistics, in bounded memory
//!   ([`validate::SampleStore`]); [`pipeline`]: from raw samples to
//!   estimates and the reference, one sample at a time; [`timing`]: board-
//!   and host-time checks; [`input`]: a recording or CSV read once for
//!   `estimate` and `validate`, with its data-quality problems;
//! * [`recording`]: MCAP recordings (typed writers per topic, the `rig.run`
//!   [`recording::RunMeta`]); [`mcap_read`]: streaming, CRC-checked MCAP
//!   reading; [`config`]: the rig and board files (physical bounds);
//!   [`csvio`]: CSV input and output, a row at a time; [`link`]: the link
//!   budget; [`stall`]: `record`'s watch on a source that sends no sample;
//!   [`text`]: numbers and untrusted text, short, for messages;
//!   [`drive`]: the hip drive's host-side control and safety limits
//!   (`DriveGuard`, the rig file's `[safety]`), `rig drive`;
//! * [`output`]: standard output and error that never panic (a closed
//!   stdout ends quietly, [`diag!`] drops what stderr cannot take), output
//!   files written under a temporary or `.partial` name and renamed into
//!   place, an output that is an input refused;
//! * [`progress`]: progress on a terminal (`rig run`'s display, the live
//!   watch of `rig record` and `rig validate`) or as JSON lines on standard
//!   output (`--progress-json`);
//! * [`svg`]: small SVG line plots for report folders;
//! * [`error`]: the usage error `main` maps to exit code 2;
//!   [`signal`]: the one Ctrl-C handler (real-time pacing is
//!   `drivers::clock::Pacer`).

pub mod analysis;
pub mod calfile;
pub mod calibrate;
pub mod characterise;
pub mod cli;
pub mod commands;
pub mod config;
pub mod csvio;
pub mod drive;
pub mod error;
pub mod error_table;
pub mod input;
pub mod link;
pub mod mcap_read;
pub mod mock_board;
pub mod output;
pub mod pipeline;
pub mod progress;
pub mod record;
pub mod recording;
pub mod recover;
pub mod replay;
pub mod report;
pub mod run;
pub mod signal;
pub mod sim_source;
pub mod sources;
pub mod spec;
pub mod stall;
pub mod svg;
pub mod text;
pub mod timing;
pub mod validate;
pub mod verdict;
