//! Real-time pacing by board time: the one clock behind `--realtime` replays
//! (`mcap:`) and `rig mock-board`'s paced loops.

use std::time::{Duration, Instant};

/// Maps board time to wall time: the first board time asked about is due at
/// once, each later one that many µs of board time after it. A board time
/// before the first is due at once.
#[derive(Debug, Clone, Default)]
pub struct Pacer {
    origin: Option<(Instant, u64)>,
}

impl Pacer {
    /// A clock that starts at the first board time asked about.
    pub fn new() -> Self {
        Self::default()
    }

    /// Wall time left until `board_time_us` is due; zero once it is.
    pub fn wait_for(&mut self, board_time_us: u64) -> Duration {
        let (wall0, board0) = *self
            .origin
            .get_or_insert_with(|| (Instant::now(), board_time_us));
        let due = wall0 + Duration::from_micros(board_time_us.saturating_sub(board0));
        due.saturating_duration_since(Instant::now())
    }

    /// Sleeps until `board_time_us` is due, but at most `max`: true when it
    /// is due, false when `max` ran out first.
    pub fn sleep_until(&mut self, board_time_us: u64, max: Duration) -> bool {
        let wait = self.wait_for(board_time_us);
        if wait > max {
            std::thread::sleep(max);
            return false;
        }
        if !wait.is_zero() {
            std::thread::sleep(wait);
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paces_by_board_time_from_the_first() {
        let mut p = Pacer::new();
        let t0 = Instant::now();
        assert_eq!(p.wait_for(5_000_000), Duration::ZERO);
        assert!(p.wait_for(5_050_000) > Duration::from_millis(40));
        assert_eq!(p.wait_for(1_000), Duration::ZERO, "before the first: due");
        assert!(!p.sleep_until(6_000_000, Duration::from_millis(5)));
        assert!(p.sleep_until(5_030_000, Duration::from_secs(1)));
        let elapsed = t0.elapsed();
        assert!(elapsed >= Duration::from_millis(30), "{elapsed:?}");
    }
}
