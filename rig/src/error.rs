//! The one error type `main` maps to exit code 2: a usage error found after
//! the command line parsed (a flag's value out of range, a flag that does not
//! apply to the chosen source, an unknown backend or scenario). Clap's own
//! parse errors exit 2 by themselves; every other error exits 1.

/// A usage error: the command line asks for something that cannot be done.
/// The message names the flag.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct UsageError(pub String);

impl UsageError {
    /// A usage error with this message (name the flag in it).
    pub fn new(message: impl Into<String>) -> Self {
        Self(message.into())
    }
}

/// True when `e`, or an error it wraps, is a [`UsageError`].
pub fn is_usage(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.is::<UsageError>())
}

/// `value` of `flag` as a positive, finite number (seconds, hertz).
pub fn positive(flag: &str, value: f64, what: &str) -> Result<f64, UsageError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(UsageError::new(format!(
            "{flag} {}: must be a positive {what}",
            crate::text::num(value)
        )))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use anyhow::Context;

    #[test]
    fn found_through_context() {
        let e: anyhow::Error = UsageError::new("--x 0: bad").into();
        assert!(is_usage(&e));
        let wrapped = Err::<(), _>(e).context("while recording").unwrap_err();
        assert!(is_usage(&wrapped));
        assert!(!is_usage(&anyhow::anyhow!("cannot open file")));
    }

    #[test]
    fn positive_refuses_zero_nan_and_infinity() {
        assert_eq!(positive("--duration", 2.5, "number of seconds"), Ok(2.5));
        for bad in [0.0, -1.0, f64::NAN, f64::INFINITY] {
            let e = positive("--duration", bad, "number of seconds").unwrap_err();
            assert!(e.0.starts_with("--duration "), "{e}");
        }
    }
}
