//! `rig record`'s watch on a source that sends garbage, or nothing: no
//! decoded sample for `--stall-timeout` ends the recording (exit 4, the
//! decode-problem counts in the message); while waiting, a warning says what
//! did arrive (bytes, packets, problems by kind). Also the words for a
//! recording that got no sample at all.

use std::time::{Duration, Instant};

use acc8r_proto::stats::PositionUnit;
use acc8r_proto::{DecodeStats, ProblemKind};
use drivers::{Layer, Source};

use crate::text::num;

/// `--stall-timeout` unless given, s.
pub const DEFAULT_STALL_TIMEOUT_S: f64 = 2.0;
/// Silence is reported at most this often (and at least once before the
/// stall ends the recording).
const WARN_EVERY: Duration = Duration::from_secs(5);
/// The decode totals are marked this often while samples flow, so that a
/// warning can say what arrived since (about) the last sample.
const MARK_EVERY: Duration = Duration::from_secs(1);

/// The watch.
#[derive(Debug)]
pub struct StallWatch {
    timeout: Duration,
    warn_every: Duration,
    last_sample: Instant,
    last_warn: Instant,
    mark: Vec<(Layer, DecodeStats)>,
    mark_at: Instant,
}

impl StallWatch {
    /// A watch ending the recording after `timeout_s` without a sample.
    pub fn new(timeout_s: f64) -> Self {
        let timeout = Duration::try_from_secs_f64(timeout_s).unwrap_or(Duration::MAX);
        let now = Instant::now();
        Self {
            timeout,
            warn_every: WARN_EVERY.min(timeout / 2),
            last_sample: now,
            last_warn: now,
            mark: Vec::new(),
            mark_at: now,
        }
    }

    /// A sample arrived.
    pub fn sample(&mut self, source: &dyn Source) {
        let now = Instant::now();
        self.last_sample = now;
        if now.duration_since(self.mark_at) >= MARK_EVERY {
            self.mark = source.decode_stats();
            self.mark_at = now;
        }
    }

    /// Anything else, or nothing, arrived: warns (now and then) while no
    /// sample comes; `Some(message)` once the timeout has passed.
    pub fn check(&mut self, source: &dyn Source, name: &str) -> Option<String> {
        let now = Instant::now();
        let quiet = now.duration_since(self.last_sample);
        if quiet >= self.timeout {
            return Some(format!(
                "no sample from {name} for {} s (--stall-timeout): the recording ends here; \
                 since the last sample {}",
                num((quiet.as_secs_f64() * 10.0).round() / 10.0),
                arrivals(&since(&source.decode_stats(), &self.mark))
            ));
        }
        if quiet >= self.warn_every && now.duration_since(self.last_warn) >= self.warn_every {
            self.last_warn = now;
            crate::diag!(
                "rig record: warning: no sample from {name} for {} s; since the last sample {}",
                num((quiet.as_secs_f64() * 10.0).round() / 10.0),
                arrivals(&since(&source.decode_stats(), &self.mark))
            );
        }
        None
    }
}

/// `now − mark`, per layer (a layer absent from `mark` counts from zero).
fn since(now: &[(Layer, DecodeStats)], mark: &[(Layer, DecodeStats)]) -> Vec<(Layer, Delta)> {
    now.iter()
        .map(|(layer, s)| {
            let m = mark.iter().find(|(l, _)| l == layer).map(|(_, m)| m);
            let problems = s
                .iter()
                .map(|(kind, c)| {
                    let before = m.map_or(0, |m| m.count(kind));
                    (kind, c.count.saturating_sub(before))
                })
                .filter(|(_, n)| *n > 0)
                .collect();
            (
                *layer,
                Delta {
                    unit: s.unit,
                    consumed: s.consumed - m.map_or(0, |m| m.consumed.min(s.consumed)),
                    frames: s.frames - m.map_or(0, |m| m.frames.min(s.frames)),
                    samples: s.samples - m.map_or(0, |m| m.samples.min(s.samples)),
                    problems,
                },
            )
        })
        .collect()
}

/// What a decoder took in over some time.
#[derive(Debug, Clone)]
struct Delta {
    unit: PositionUnit,
    consumed: u64,
    frames: u64,
    samples: u64,
    problems: Vec<(ProblemKind, u64)>,
}

/// What arrived, per layer, in words: "uart: 600000 bytes in 0 packets,
/// 0 samples; problems cobs_error 12, crc_mismatch 3".
fn arrivals(layers: &[(Layer, Delta)]) -> String {
    if layers.is_empty() {
        return "nothing arrived".into();
    }
    layers
        .iter()
        .map(|(layer, d)| {
            let taken = match (layer, d.unit) {
                (Layer::Can | Layer::Link, _) | (_, PositionUnit::Frame) => {
                    format!("{} frames", d.consumed)
                }
                (Layer::Candump | Layer::Slcan, _) => {
                    format!("{} bytes in {} lines", d.consumed, d.frames)
                }
                _ => format!("{} bytes in {} packets", d.consumed, d.frames),
            };
            let problems = if d.problems.is_empty() {
                "no decode problems".to_string()
            } else {
                let kinds: Vec<String> = d
                    .problems
                    .iter()
                    .map(|(k, n)| format!("{} {n}", k.name()))
                    .collect();
                format!("problems {}", kinds.join(", "))
            };
            format!(
                "{}: {taken}, {} samples; {problems}",
                layer.name(),
                d.samples
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// Why a recording got no sample, from its decoders' totals: nothing
/// arrived; not a `candump -L` log; no CAN TIME frame (board time unknown);
/// else what arrived and the problems by kind.
pub fn why_no_samples(decode: &[(Layer, DecodeStats)]) -> String {
    let all = since(decode, &[]);
    let get = |want: Layer| decode.iter().find(|(l, _)| *l == want).map(|(_, s)| s);
    let nothing = decode.iter().all(|(_, s)| s.consumed == 0);
    let reason = if nothing {
        "the source delivered nothing (0 bytes)".to_string()
    } else if let (Some(cd), can) = (get(Layer::Candump), get(Layer::Can)) {
        let bad = cd.count(ProblemKind::BadLine)
            + cd.count(ProblemKind::Oversize)
            + cd.count(ProblemKind::Truncated);
        let good = can.map_or(0, |c| c.consumed);
        if good == 0 {
            format!(
                "not candump -L format: none of its {} lines is a `(time) iface id#data` frame \
                 ({bad} unreadable)",
                cd.frames
            )
        } else if can.is_some_and(|c| c.count(ProblemKind::NoBoardTime) > 0) {
            no_time(can)
        } else {
            "no sample decoded".to_string()
        }
    } else if get(Layer::Can).is_some_and(|c| c.count(ProblemKind::NoBoardTime) > 0) {
        no_time(get(Layer::Can))
    } else {
        "no sample decoded".to_string()
    };
    format!("{reason}; {}", arrivals(&all))
}

fn no_time(can: Option<&DecodeStats>) -> String {
    format!(
        "no TIME frames: board time unknown ({} assembled samples had no board time and were \
         dropped)",
        can.map_or(0, |c| c.count(ProblemKind::NoBoardTime))
    )
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use acc8r_proto::stats::Detail;

    #[test]
    fn reasons_for_no_sample() {
        let empty = [(Layer::Uart, DecodeStats::new(PositionUnit::Byte))];
        assert!(why_no_samples(&empty).starts_with("the source delivered nothing"));
        let mut cd = DecodeStats::new(PositionUnit::Line);
        cd.consumed = 500;
        cd.frames = 20;
        cd.record(ProblemKind::BadLine, 20, 1, Detail::None);
        let plain = [
            (Layer::Candump, cd),
            (Layer::Can, DecodeStats::new(PositionUnit::Frame)),
        ];
        let w = why_no_samples(&plain);
        assert!(
            w.starts_with("not candump -L format") && w.contains("bad_line 20"),
            "{w}"
        );
        let mut can = DecodeStats::new(PositionUnit::Frame);
        can.consumed = 300;
        can.frames = 300;
        can.record(ProblemKind::NoBoardTime, 100, 3, Detail::None);
        let w = why_no_samples(&[(Layer::Candump, cd), (Layer::Can, can)]);
        assert!(w.starts_with("no TIME frames: board time unknown"), "{w}");
    }
}
