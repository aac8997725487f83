//! The progress display of `rig run` on a terminal (indicatif, on standard
//! error): phase, elapsed and left (board time), samples, the live knee
//! error against the resolver (rms over the last second), lost samples and
//! decode problems. None when standard error is not a terminal, nor with
//! `--json` (the events go to standard output instead). It lives in
//! [`crate::progress`] with the display of `rig record` and `rig validate`.

pub use crate::progress::{LiveError, Progress, Shown};
