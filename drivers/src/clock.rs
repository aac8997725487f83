//! Host time and real-time pacing, written once for every source and tool
//! that needs them.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

/// Host time now: ns since the Unix epoch (0 if the clock is before it).
pub fn host_time_ns() -> u64 {
    system_time_ns(SystemTime::now())
}

/// A [`SystemTime`] as ns since the Unix epoch (0 before it, saturating far after).
pub fn system_time_ns(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH)
        .map(|d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX))
        .unwrap_or(0)
}

/// `now + timeout`, or far in the future when that overflows.
pub fn deadline_after(timeout: Duration) -> Instant {
    let now = Instant::now();
    now.checked_add(timeout)
        .unwrap_or_else(|| now + Duration::from_secs(86_400 * 365))
}

/// Real-time pacing of a stream that carries its own clock (a log's
/// timestamps, board time, a simulated board's schedule): item `t` of the
/// stream is due at `wall₀ + (t − t₀)`, where `(wall₀, t₀)` is the wall
/// clock and stream time of the first item.
/// Stream times that go backwards are due at once.
///
/// ```
/// use std::time::Duration;
/// use drivers::clock::Pacer;
///
/// let mut pacer = Pacer::new();
/// assert!(pacer.wait(1_000_000, Duration::ZERO)); // the first item is due at once
/// // 50 ms of stream time later, but only 1 ms to wait: not yet due.
/// assert!(!pacer.wait(51_000_000, Duration::from_millis(1)));
/// ```
#[derive(Debug, Clone, Copy, Default)]
pub struct Pacer {
    origin: Option<(Instant, u64)>,
}

impl Pacer {
    /// A pacer whose origin is the first stream time it is asked about.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets the origin (the next item is due at once).
    pub fn reset(&mut self) {
        self.origin = None;
    }

    /// When stream time `t_ns` is due on the monotonic clock.
    pub fn due(&mut self, t_ns: u64) -> Instant {
        let (wall0, t0) = *self.origin.get_or_insert((Instant::now(), t_ns));
        wall0
            .checked_add(Duration::from_nanos(t_ns.saturating_sub(t0)))
            .unwrap_or(wall0)
    }

    /// Sleeps until stream time `t_ns` is due, but at most `timeout`. True
    /// when it is due (go ahead), false when the timeout ran out first (try
    /// again later).
    pub fn wait(&mut self, t_ns: u64, timeout: Duration) -> bool {
        let due = self.due(t_ns);
        let now = Instant::now();
        if due <= now {
            return true;
        }
        let wait = due - now;
        if wait > timeout {
            std::thread::sleep(timeout);
            return false;
        }
        std::thread::sleep(wait);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_helpers() {
        assert_eq!(system_time_ns(UNIX_EPOCH), 0);
        assert_eq!(
            system_time_ns(UNIX_EPOCH + Duration::from_nanos(1_700_000_000_123_456_789)),
            1_700_000_000_123_456_789
        );
        assert!(host_time_ns() > 1_600_000_000_000_000_000);
        let _ = deadline_after(Duration::MAX);
    }

    #[test]
    fn pacer_waits_by_stream_time() {
        let mut p = Pacer::new();
        let t0 = Instant::now();
        assert!(p.wait(5_000_000_000, Duration::from_secs(1)));
        assert!(
            t0.elapsed() < Duration::from_millis(500),
            "first is due at once"
        );
        // 30 ms later in stream time, with room to wait: waits about 30 ms.
        assert!(p.wait(5_030_000_000, Duration::from_secs(1)));
        let dt = t0.elapsed();
        assert!(dt >= Duration::from_millis(29), "{dt:?}");
        // Backwards: at once.
        assert!(p.wait(1, Duration::ZERO));
        // Far ahead with a short timeout: not due, and only the timeout slept.
        let t1 = Instant::now();
        assert!(!p.wait(9_000_000_000, Duration::from_millis(5)));
        assert!(t1.elapsed() < Duration::from_millis(500));
        // After a reset the next item is the new origin: due at once.
        p.reset();
        assert!(p.wait(20_000_000_000, Duration::ZERO));
    }
}
