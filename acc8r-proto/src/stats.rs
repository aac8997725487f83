//! Counted decoding problems.
//!
//! Every decoder in this crate keeps a [`DecodeStats`]: per
//! [`ProblemKind`], how much went wrong and where it first did. Decoders also
//! hand each problem out as an event ([`Problem`]) at the point in the stream
//! where it was found, so a front end can log it with its position.
//!
//! Positions are absolute, counted from the start of the stream the decoder
//! was given, so they do not depend on how the input was chunked: a byte offset
//! for the UART and SLCAN decoders, a frame index for the CAN decoder and a
//! line number for the candump reader (see [`PositionUnit`]).

use std::fmt;

use serde::{Deserialize, Serialize};

/// What went wrong. The `count` of each kind is documented per variant: most
/// count occurrences, a few count bytes or samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProblemKind {
    /// Bytes before the first delimiter were discarded, since the stream may
    /// start mid-packet (count: bytes).
    GarbageBeforeSync,
    /// A frame grew past the longest valid packet or line without a delimiter;
    /// the rest of it up to the next delimiter was discarded (count: frames).
    Oversize,
    /// A UART frame was not valid COBS (count: frames).
    CobsError,
    /// A packet too short to hold type and CRC, or input that ended inside a
    /// packet, line or sample (count: occurrences).
    Truncated,
    /// A packet whose CRC did not match; dropped (count: packets).
    CrcMismatch,
    /// A packet with a valid CRC but a type the ICD does not define (count: packets).
    UnknownType,
    /// A packet with a valid CRC whose length is wrong for its type, or an
    /// SLCAN line whose length does not match its DLC (count: packets or lines).
    BadLength,
    /// A field outside the values the ICD defines (motor mode, STATUS sample
    /// rate); the message is dropped or, for STATUS, passed on as sent (count: messages).
    BadValue,
    /// Samples never seen: a forward step of the sequence number by more than
    /// one (count: lost samples).
    SeqGap,
    /// A sample with the same sequence number as the previous one; dropped
    /// (count: samples).
    SeqRepeat,
    /// The sequence number stepped backwards (board restart?); the sample is
    /// kept and numbered forward (count: occurrences).
    SeqBackward,
    /// Board time disagrees with the sequence number: it went backwards, stood
    /// still or moved by more than the sample clock allows (count: occurrences).
    BoardTimeJump,
    /// A CAN frame whose identifier is not in the frame map (count: frames).
    UnknownId,
    /// A CAN frame whose DLC differs from the DBC's, or is above 8 (count: frames).
    BadDlc,
    /// A remote (RTR) frame with an identifier of the map (count: frames).
    RemoteFrame,
    /// A CAN error frame (count: frames).
    ErrorFrame,
    /// An identical second copy of a frame of the current sample; ignored
    /// (count: frames).
    DuplicateFrame,
    /// A second, different frame for a part of a sample that already had one;
    /// the sample is discarded when still incomplete (count: frames).
    ConflictingFrame,
    /// A CAN sample whose frames did not all arrive (or contradicted each
    /// other); dropped, never completed from other samples (count: samples).
    IncompleteSample,
    /// A CAN sample dropped because no TIME frame ever gave it a board time
    /// (count: samples).
    NoBoardTime,
    /// A text line (SLCAN, candump) that does not parse (count: lines).
    BadLine,
    /// The SLCAN adapter answered with BELL (0x07), its error reply (count: replies).
    AdapterError,
    /// Valid input this decoder does not handle, e.g. CAN FD lines in a
    /// candump log (count: lines or frames).
    Unsupported,
}

impl ProblemKind {
    /// Number of kinds.
    pub const COUNT: usize = 23;

    /// Every kind, in declaration order.
    pub const ALL: [ProblemKind; Self::COUNT] = [
        ProblemKind::GarbageBeforeSync,
        ProblemKind::Oversize,
        ProblemKind::CobsError,
        ProblemKind::Truncated,
        ProblemKind::CrcMismatch,
        ProblemKind::UnknownType,
        ProblemKind::BadLength,
        ProblemKind::BadValue,
        ProblemKind::SeqGap,
        ProblemKind::SeqRepeat,
        ProblemKind::SeqBackward,
        ProblemKind::BoardTimeJump,
        ProblemKind::UnknownId,
        ProblemKind::BadDlc,
        ProblemKind::RemoteFrame,
        ProblemKind::ErrorFrame,
        ProblemKind::DuplicateFrame,
        ProblemKind::ConflictingFrame,
        ProblemKind::IncompleteSample,
        ProblemKind::NoBoardTime,
        ProblemKind::BadLine,
        ProblemKind::AdapterError,
        ProblemKind::Unsupported,
    ];

    /// The snake_case name used in reports and JSON (`crc_mismatch`, …).
    pub fn name(self) -> &'static str {
        match self {
            ProblemKind::GarbageBeforeSync => "garbage_before_sync",
            ProblemKind::Oversize => "oversize",
            ProblemKind::CobsError => "cobs_error",
            ProblemKind::Truncated => "truncated",
            ProblemKind::CrcMismatch => "crc_mismatch",
            ProblemKind::UnknownType => "unknown_type",
            ProblemKind::BadLength => "bad_length",
            ProblemKind::BadValue => "bad_value",
            ProblemKind::SeqGap => "seq_gap",
            ProblemKind::SeqRepeat => "seq_repeat",
            ProblemKind::SeqBackward => "seq_backward",
            ProblemKind::BoardTimeJump => "board_time_jump",
            ProblemKind::UnknownId => "unknown_id",
            ProblemKind::BadDlc => "bad_dlc",
            ProblemKind::RemoteFrame => "remote_frame",
            ProblemKind::ErrorFrame => "error_frame",
            ProblemKind::DuplicateFrame => "duplicate_frame",
            ProblemKind::ConflictingFrame => "conflicting_frame",
            ProblemKind::IncompleteSample => "incomplete_sample",
            ProblemKind::NoBoardTime => "no_board_time",
            ProblemKind::BadLine => "bad_line",
            ProblemKind::AdapterError => "adapter_error",
            ProblemKind::Unsupported => "unsupported",
        }
    }

    /// True for the kinds whose count is a number of samples that the board
    /// sent and the host did not get: [`SeqGap`](Self::SeqGap),
    /// [`IncompleteSample`](Self::IncompleteSample) and
    /// [`NoBoardTime`](Self::NoBoardTime). (A UART sample dropped for a bad CRC
    /// shows up as a `SeqGap` once the next good sample arrives.)
    pub fn is_sample_loss(self) -> bool {
        matches!(
            self,
            ProblemKind::SeqGap | ProblemKind::IncompleteSample | ProblemKind::NoBoardTime
        )
    }
}

impl fmt::Display for ProblemKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// What a decoder's positions count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PositionUnit {
    /// Byte offset from the start of the stream (0-based).
    Byte,
    /// Index of the CAN frame in the order frames were pushed (0-based).
    Frame,
    /// Line number (1-based).
    Line,
}

impl PositionUnit {
    fn word(self) -> &'static str {
        match self {
            PositionUnit::Byte => "byte",
            PositionUnit::Frame => "frame",
            PositionUnit::Line => "line",
        }
    }
}

/// Where a problem was found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Occurrence {
    /// Position in the stream, in the decoder's [`PositionUnit`]: for the UART
    /// decoder the offset of the first byte of the packet (or run of bytes)
    /// concerned, for the CAN decoder the index of the frame that revealed it.
    pub offset: u64,
    /// Number of samples the decoder had yielded before the problem, i.e. the
    /// index the next yielded sample gets.
    pub sample_index: u64,
}

/// The numbers behind one problem, for a log line that says what to check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Detail {
    /// Nothing more to say.
    None,
    /// CRC computed over the packet and CRC stored in it.
    Crc {
        /// Computed over `type · body`.
        computed: u16,
        /// Found in the packet.
        stored: u16,
    },
    /// A length (bytes, or a CAN DLC) that differs from the expected one.
    Length {
        /// What the ICD or DBC prescribes (for an oversize frame: the maximum).
        expected: u32,
        /// What arrived.
        found: u32,
    },
    /// A UART packet type byte.
    Type(u8),
    /// A CAN identifier.
    Id {
        /// The identifier.
        id: u32,
        /// 29-bit format.
        extended: bool,
    },
    /// A sequence-number step.
    Seq {
        /// The previous sample's unwrapped sequence number.
        previous: u64,
        /// The sequence number as it arrived on the wire.
        wire: u64,
    },
    /// A board-time step, µs (unwrapped).
    BoardTime {
        /// The previous reference's board time.
        previous_us: u64,
        /// The new board time.
        found_us: u64,
        /// What the sample clock predicted, when the decoder knows `fs`.
        expected_us: Option<u64>,
    },
    /// A field value outside its defined range.
    Value(i64),
}

/// One problem, as handed out when it is found.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct Problem {
    /// What went wrong.
    pub kind: ProblemKind,
    /// How much (see the kind's documentation: occurrences, bytes or samples).
    pub count: u64,
    /// Where.
    pub at: Occurrence,
    /// The numbers behind it.
    pub detail: Detail,
}

impl fmt::Display for Problem {
    /// E.g. `crc_mismatch ×1 at offset 1234 (after 40 samples): computed 0x1234, stored 0x5678`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} ×{} at offset {} (after {} samples)",
            self.kind, self.count, self.at.offset, self.at.sample_index
        )?;
        match self.detail {
            Detail::None => Ok(()),
            Detail::Crc { computed, stored } => {
                write!(f, ": computed 0x{computed:04X}, stored 0x{stored:04X}")
            }
            Detail::Length { expected, found } => {
                write!(f, ": expected length {expected}, found {found}")
            }
            Detail::Type(t) => write!(f, ": packet type 0x{t:02X}"),
            Detail::Id {
                id,
                extended: false,
            } => write!(f, ": id 0x{id:03X}"),
            Detail::Id { id, extended: true } => write!(f, ": extended id 0x{id:08X}"),
            Detail::Seq { previous, wire } => {
                write!(f, ": previous seq {previous}, wire seq {wire}")
            }
            Detail::BoardTime {
                previous_us,
                found_us,
                expected_us,
            } => {
                write!(f, ": board time {previous_us} µs -> {found_us} µs")?;
                match expected_us {
                    Some(e) => write!(f, " (expected {e} µs)"),
                    None => Ok(()),
                }
            }
            Detail::Value(v) => write!(f, ": value {v}"),
        }
    }
}

/// Totals for one kind of problem.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
pub struct ProblemCount {
    /// Sum of the problems' counts (occurrences, bytes or samples, per kind).
    pub count: u64,
    /// Number of separate occurrences (e.g. gaps, where `count` is lost samples).
    pub events: u64,
    /// The first occurrence, if any.
    pub first: Option<Occurrence>,
}

/// A decoder's totals: what it read, what it yielded, and every problem by kind.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct DecodeStats {
    /// What [`Occurrence::offset`] counts for this decoder.
    pub unit: PositionUnit,
    /// Input units consumed: bytes (UART, SLCAN, candump) or frames (CAN).
    pub consumed: u64,
    /// Delimited packets, frames or lines examined, good or bad.
    pub frames: u64,
    /// Samples yielded.
    pub samples: u64,
    problems: [ProblemCount; ProblemKind::COUNT],
}

impl DecodeStats {
    /// Empty totals for a decoder whose positions count `unit`.
    pub fn new(unit: PositionUnit) -> Self {
        Self {
            unit,
            consumed: 0,
            frames: 0,
            samples: 0,
            problems: [ProblemCount::default(); ProblemKind::COUNT],
        }
    }

    /// Adds a problem and returns it as an event. `count` of zero is recorded
    /// as one.
    pub fn record(
        &mut self,
        kind: ProblemKind,
        count: u64,
        offset: u64,
        detail: Detail,
    ) -> Problem {
        let at = Occurrence {
            offset,
            sample_index: self.samples,
        };
        let count = count.max(1);
        let slot = &mut self.problems[kind as usize];
        slot.count = slot.count.saturating_add(count);
        slot.events = slot.events.saturating_add(1);
        if slot.first.is_none() {
            slot.first = Some(at);
        }
        Problem {
            kind,
            count,
            at,
            detail,
        }
    }

    /// [`record`](Self::record), handing the problem to `out` as the
    /// decoder's event: the one way every decoder reports a problem.
    pub(crate) fn report<E: From<Problem>>(
        &mut self,
        kind: ProblemKind,
        count: u64,
        offset: u64,
        detail: Detail,
        out: &mut impl FnMut(E),
    ) {
        out(E::from(self.record(kind, count, offset, detail)));
    }

    /// Totals for one kind.
    pub fn get(&self, kind: ProblemKind) -> &ProblemCount {
        &self.problems[kind as usize]
    }

    /// The count for one kind (see [`ProblemKind`] for what it counts).
    pub fn count(&self, kind: ProblemKind) -> u64 {
        self.problems[kind as usize].count
    }

    /// The kinds that occurred, with their totals, in [`ProblemKind::ALL`] order.
    pub fn iter(&self) -> impl Iterator<Item = (ProblemKind, &ProblemCount)> + '_ {
        ProblemKind::ALL
            .iter()
            .map(|&k| (k, &self.problems[k as usize]))
            .filter(|(_, c)| c.events > 0)
    }

    /// Number of problem occurrences of every kind.
    pub fn total_events(&self) -> u64 {
        self.problems.iter().map(|c| c.events).sum()
    }

    /// True when nothing went wrong.
    pub fn is_clean(&self) -> bool {
        self.total_events() == 0
    }

    /// Samples the board sent that were not yielded, as far as the decoder can
    /// tell: the sum over the kinds for which [`ProblemKind::is_sample_loss`].
    pub fn lost_samples(&self) -> u64 {
        ProblemKind::ALL
            .iter()
            .filter(|k| k.is_sample_loss())
            .map(|&k| self.count(k))
            .sum()
    }
}

impl fmt::Display for DecodeStats {
    /// One line per problem kind that occurred, e.g.
    /// `crc_mismatch: 3 (first at byte 1234, after 40 samples)`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{} samples from {} frames", self.samples, self.frames)?;
        for (kind, c) in self.iter() {
            write!(f, "\n{kind}: {}", c.count)?;
            if c.events != c.count {
                write!(f, " in {} occurrences", c.events)?;
            }
            if let Some(first) = c.first {
                write!(
                    f,
                    " (first at {} {}, after {} samples)",
                    self.unit.word(),
                    first.offset,
                    first.sample_index
                )?;
            }
        }
        Ok(())
    }
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn all_is_complete_and_in_order() {
        for (i, k) in ProblemKind::ALL.iter().enumerate() {
            assert_eq!(*k as usize, i, "{k}");
        }
        let mut names: Vec<_> = ProblemKind::ALL.iter().map(|k| k.name()).collect();
        names.sort_unstable();
        names.dedup();
        assert_eq!(names.len(), ProblemKind::COUNT);
    }

    #[test]
    fn names_match_serde() {
        // toml is a dependency of this crate; it serializes the unit variant as its renamed string.
        #[derive(Serialize)]
        struct Wrap {
            k: ProblemKind,
        }
        for k in ProblemKind::ALL {
            let text = toml::to_string(&Wrap { k }).unwrap_or_default();
            assert_eq!(text.trim(), format!("k = \"{}\"", k.name()));
        }
    }

    #[test]
    fn record_keeps_first_and_sums() {
        let mut s = DecodeStats::new(PositionUnit::Byte);
        s.samples = 3;
        let d = Detail::Seq {
            previous: 9,
            wire: 15,
        };
        let p = s.record(ProblemKind::SeqGap, 5, 100, d);
        assert_eq!(
            p,
            Problem {
                kind: ProblemKind::SeqGap,
                count: 5,
                at: Occurrence {
                    offset: 100,
                    sample_index: 3
                },
                detail: d
            }
        );
        assert_eq!(
            p.to_string(),
            "seq_gap ×5 at offset 100 (after 3 samples): previous seq 9, wire seq 15"
        );
        s.samples = 7;
        s.record(ProblemKind::SeqGap, 2, 300, Detail::None);
        let c = s.get(ProblemKind::SeqGap);
        assert_eq!((c.count, c.events), (7, 2));
        assert_eq!(
            c.first,
            Some(Occurrence {
                offset: 100,
                sample_index: 3
            })
        );
        assert_eq!(s.lost_samples(), 7);
        assert!(!s.is_clean());
        let text = s.to_string();
        assert!(
            text.contains("seq_gap: 7 in 2 occurrences (first at byte 100, after 3 samples)"),
            "{text}"
        );
    }
}
