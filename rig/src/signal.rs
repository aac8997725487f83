//! The one signal handler of the `rig` binary: Ctrl-C, SIGTERM and SIGHUP set
//! a flag that `rig record` and `rig mock-board` look at, so both stop
//! cleanly (a finished recording, a closed port). Installed once, the first
//! time a command asks for [`stop_flag`]; other commands keep the default
//! action (the process ends).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Once};

/// Set by the signal handler.
static SIGNALLED: AtomicBool = AtomicBool::new(false);
static HANDLER: Once = Once::new();

/// What stops a run from outside.
#[derive(Debug, Clone)]
pub enum StopFlag {
    /// The process's signal handler ([`stop_flag`]).
    Signal,
    /// A flag of the caller's (tests, embedding).
    Flag(Arc<AtomicBool>),
}

impl StopFlag {
    /// True once the run should stop.
    pub fn is_set(&self) -> bool {
        match self {
            StopFlag::Signal => SIGNALLED.load(Ordering::SeqCst),
            StopFlag::Flag(f) => f.load(Ordering::SeqCst),
        }
    }
}

/// Installs the handler (once per process) and returns the flag it sets,
/// cleared for a new run. Without a handler (the platform refused) the
/// process ends on Ctrl-C as usual, which a warning says.
pub fn stop_flag() -> StopFlag {
    HANDLER.call_once(|| {
        if let Err(e) = ctrlc::set_handler(|| SIGNALLED.store(true, Ordering::SeqCst)) {
            crate::diag!(
                "rig: warning: cannot catch Ctrl-C ({e}); it will end the process at once"
            );
        }
    });
    SIGNALLED.store(false, Ordering::SeqCst);
    StopFlag::Signal
}
