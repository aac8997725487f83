//! The sans-io sample assembler: frames with their receive times in, samples
//! (with where their board time came from), TIME, STATUS, motor frames and
//! counted problems out. See the [parent module](super) for the rules.

use std::collections::VecDeque;

use estimator::N_CHANNELS;
use serde::{Deserialize, Serialize};

use super::layout::{CanLayout, CanSetupError, Route, Target};
use super::DEFAULT_FS_HZ;
use crate::bits::FrameWords;
use crate::frame::{CanFrame, FrameKind};
use crate::icd::{
    check_status, rate_allowed, BoardStatus, MotorCommand, MotorFeedback, MotorMode, RawSample,
};
use crate::queued::queued_form;
use crate::stats::{DecodeStats, Detail, PositionUnit, Problem, ProblemKind};

/// Decoder settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct CanConfig {
    /// Sample rate used to extrapolate board time until a valid STATUS frame
    /// gives the real one, Hz.
    pub nominal_fs_hz: f64,
    /// Samples held back while waiting for the first TIME frame; beyond this
    /// the oldest are dropped as `no_board_time`. 0 drops them all.
    pub max_samples_awaiting_time: usize,
}

impl Default for CanConfig {
    fn default() -> Self {
        Self {
            nominal_fs_hz: DEFAULT_FS_HZ,
            max_samples_awaiting_time: 4096,
        }
    }
}

/// Where a sample's board time came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BoardTimeSource {
    /// From a TIME frame with the sample's own `seq`.
    Measured,
    /// From the latest TIME frame plus the `seq` difference × 1/fs.
    Extrapolated,
}

/// An assembled sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct CanSample {
    /// The sample, `seq` unwrapped; `board_time_us` as `board_time` says.
    pub raw: RawSample,
    /// Whether `raw.board_time_us` was measured or extrapolated.
    pub board_time: BoardTimeSource,
    /// Host time passed with the frame that completed the sample.
    pub host_time_ns: Option<u64>,
}

/// What the decoder hands out, in order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CanEvent {
    /// A complete sample.
    Sample(CanSample),
    /// A TIME frame: the board time of sample `seq` (both unwrapped).
    BoardTime {
        /// Unwrapped sequence number of the sample it belongs to.
        seq: u64,
        /// Unwrapped board time, µs.
        board_time_us: u64,
        /// Host time passed with the frame.
        host_time_ns: Option<u64>,
    },
    /// A STATUS frame.
    Status(BoardStatus),
    /// A MOTOR_FB frame (`counter` is `Some`).
    MotorFeedback(MotorFeedback),
    /// A MOTOR_CMD frame (for the simulated drive).
    MotorCommand(MotorCommand),
    /// A problem, already counted in the decoder's [`DecodeStats`].
    Problem(Problem),
}

/// A problem as the decoder hands it out.
impl From<Problem> for CanEvent {
    fn from(p: Problem) -> Self {
        CanEvent::Problem(p)
    }
}

/// The sample being assembled (or the last one finished).
#[derive(Debug, Clone, Copy)]
struct Assembly {
    seq: u64,
    got: u8,
    poisoned: bool,
    done: bool,
    frames: [[u8; 8]; 3],
}

#[derive(Debug, Clone, Copy)]
struct TimeRef {
    seq: u64,
    time_us: u64,
}

/// The sans-io CAN sample assembler. See the [module docs](self).
///
/// Positions in its [`DecodeStats`] are frame indices (0 for the first frame
/// pushed).
#[derive(Debug, Clone)]
pub struct CanDecoder {
    layout: CanLayout,
    config: CanConfig,
    stats: DecodeStats,
    fs_hz: f64,
    current: Option<Assembly>,
    previous: Option<Assembly>,
    time_ref: Option<TimeRef>,
    awaiting: VecDeque<(RawSample, Option<u64>)>,
    /// Events `push` found, waiting for `poll`.
    pending: VecDeque<CanEvent>,
}

impl CanDecoder {
    /// A decoder for `layout`.
    pub fn new(layout: CanLayout, config: CanConfig) -> Result<Self, CanSetupError> {
        if !(config.nominal_fs_hz.is_finite() && config.nominal_fs_hz > 0.0) {
            return Err(CanSetupError::BadNominalRate(config.nominal_fs_hz));
        }
        Ok(Self::build(layout, config))
    }

    /// A decoder for `layout` with [`CanConfig::default`] (500 Hz nominal).
    pub fn with_defaults(layout: CanLayout) -> Self {
        Self::build(layout, CanConfig::default())
    }

    fn build(layout: CanLayout, config: CanConfig) -> Self {
        Self {
            layout,
            config,
            stats: DecodeStats::new(PositionUnit::Frame),
            fs_hz: config.nominal_fs_hz,
            current: None,
            previous: None,
            time_ref: None,
            awaiting: VecDeque::new(),
            pending: VecDeque::new(),
        }
    }

    /// Starts again, for a new stream: the same layout and settings, nothing
    /// of the old stream kept (totals, samples in assembly, board-time
    /// reference, the sample rate a STATUS set, queued events).
    pub fn reset(&mut self) {
        *self = Self::build(self.layout.clone(), self.config);
    }

    /// Totals so far.
    pub fn stats(&self) -> &DecodeStats {
        &self.stats
    }

    /// The sample rate in use for extrapolation, Hz.
    pub fn fs_hz(&self) -> f64 {
        self.fs_hz
    }

    /// The layout.
    pub fn layout(&self) -> &CanLayout {
        &self.layout
    }

    /// Feeds one frame with its host receive time (ns, on whatever clock the
    /// caller uses; the decoder never reads a clock), if known. The events it
    /// completes wait, in order, for [`poll`](Self::poll). Gives exactly the
    /// events of [`push_with`](Self::push_with).
    pub fn push(&mut self, frame: &CanFrame, host_time_ns: Option<u64>) {
        let mut pending = std::mem::take(&mut self.pending);
        self.push_with(frame, host_time_ns, &mut |e| pending.push_back(e));
        self.pending = pending;
    }

    queued_form!(CanEvent);

    /// Feeds one frame with its host receive time, if known.
    ///
    /// The hot-path form of [`push`](Self::push): events go straight to
    /// `out` as they are found, nothing is queued or allocated. Events still
    /// queued by `push` go to `out` first, so the forms may be mixed.
    pub fn push_with(
        &mut self,
        frame: &CanFrame,
        host_time_ns: Option<u64>,
        out: &mut impl FnMut(CanEvent),
    ) {
        self.drain_pending(out);
        let at = self.stats.consumed;
        self.stats.consumed += 1;
        self.stats.frames += 1;
        let id = Detail::Id {
            id: frame.id,
            extended: frame.extended,
        };
        if frame.kind == FrameKind::Error {
            return self.stats.report(ProblemKind::ErrorFrame, 1, at, id, out);
        }
        let Some((route, dlc)) = self.layout.route(frame.id, frame.extended) else {
            return self.stats.report(ProblemKind::UnknownId, 1, at, id, out);
        };
        if frame.kind == FrameKind::Remote {
            return self.stats.report(ProblemKind::RemoteFrame, 1, at, id, out);
        }
        if frame.len != dlc {
            let detail = Detail::Length {
                expected: u32::from(dlc),
                found: u32::from(frame.len),
            };
            return self.stats.report(ProblemKind::BadDlc, 1, at, detail, out);
        }
        let mut data = [0u8; 8];
        let n = usize::from(dlc);
        data[..n].copy_from_slice(&frame.data[..n]);
        match route {
            Route::Acc(part) => self.acc(part, data, at, host_time_ns, out),
            Route::Time => self.time(data, at, host_time_ns, out),
            Route::Status => self.status(data, at, out),
            Route::MotorCommand => self.motor_command(data, at, out),
            Route::MotorFeedback => self.motor_feedback(data, out),
        }
    }

    /// Ends the stream: an open incomplete sample is counted as `truncated`,
    /// samples still waiting for a TIME frame as `no_board_time`.
    ///
    /// The callback form of [`finish`](Self::finish); events still queued by
    /// `push` go to `out` first.
    pub fn finish_with(&mut self, out: &mut impl FnMut(CanEvent)) {
        self.drain_pending(out);
        let at = self.stats.consumed;
        if let Some(cur) = self.current.as_mut() {
            if !cur.done {
                cur.done = true;
                let detail = Detail::Seq {
                    previous: cur.seq,
                    wire: cur.seq % self.seq_modulus(),
                };
                self.stats
                    .report(ProblemKind::Truncated, 1, at, detail, out);
            }
        }
        if !self.awaiting.is_empty() {
            let n = self.awaiting.len() as u64;
            self.awaiting.clear();
            self.stats
                .report(ProblemKind::NoBoardTime, n, at, Detail::None, out);
        }
    }

    fn seq_modulus(&self) -> u64 {
        1u64 << self.layout.acc[0].seq.bits()
    }

    /// The unwrapped value congruent to `raw` nearest to `anchor`, not below zero.
    fn nearest(anchor: u64, raw: u64, modulus: u64) -> u64 {
        let d = (raw + modulus - anchor % modulus) % modulus;
        if d < modulus / 2 || anchor < modulus - d {
            anchor + d
        } else {
            anchor - (modulus - d)
        }
    }

    fn acc(
        &mut self,
        part: usize,
        data: [u8; 8],
        at: u64,
        host: Option<u64>,
        out: &mut impl FnMut(CanEvent),
    ) {
        let m = self.seq_modulus();
        let seq_raw = self.layout.acc[part].seq.read(&FrameWords::new(&data));
        let bit = 1u8 << part;
        let seq = match self.current {
            Some(mut cur) if cur.seq % m == seq_raw => {
                if cur.got & bit != 0 {
                    if cur.frames[part] == data {
                        self.stats
                            .report(ProblemKind::DuplicateFrame, 1, at, Detail::None, out);
                    } else {
                        self.stats
                            .report(ProblemKind::ConflictingFrame, 1, at, Detail::None, out);
                        cur.poisoned = true;
                        self.current = Some(cur);
                    }
                    return;
                }
                cur.got |= bit;
                cur.frames[part] = data;
                if cur.got == 0b111 {
                    cur.done = true;
                    self.current = Some(cur);
                    if cur.poisoned {
                        let detail = Detail::Seq {
                            previous: cur.seq,
                            wire: seq_raw,
                        };
                        self.stats
                            .report(ProblemKind::IncompleteSample, 1, at, detail, out);
                    } else {
                        let raw = self.assemble(&cur);
                        self.emit(raw, host, at, out);
                    }
                } else {
                    self.current = Some(cur);
                }
                return;
            }
            Some(cur) => {
                // A late identical copy of the previous sample's frame.
                if let Some(prev) = self.previous {
                    if prev.seq % m == seq_raw && prev.got & bit != 0 && prev.frames[part] == data {
                        return self.stats.report(
                            ProblemKind::DuplicateFrame,
                            1,
                            at,
                            Detail::None,
                            out,
                        );
                    }
                }
                let d = (seq_raw + m - cur.seq % m) % m;
                let detail = Detail::Seq {
                    previous: cur.seq,
                    wire: seq_raw,
                };
                if !cur.done {
                    self.stats
                        .report(ProblemKind::IncompleteSample, 1, at, detail, out);
                }
                if d > 1 {
                    self.stats
                        .report(ProblemKind::SeqGap, d - 1, at, detail, out);
                }
                self.previous = Some(cur);
                cur.seq + d
            }
            None => match self.time_ref {
                // The first ACC frame after a TIME frame: the TIME frame's
                // sample (and any after it) never came.
                Some(r) => {
                    let seq = Self::nearest(r.seq, seq_raw, m);
                    if seq > r.seq {
                        let detail = Detail::Seq {
                            previous: r.seq,
                            wire: seq_raw,
                        };
                        self.stats
                            .report(ProblemKind::SeqGap, seq - r.seq, at, detail, out);
                    }
                    seq
                }
                None => seq_raw,
            },
        };
        let mut frames = [[0u8; 8]; 3];
        frames[part] = data;
        self.current = Some(Assembly {
            seq,
            got: bit,
            poisoned: false,
            done: false,
            frames,
        });
    }

    fn assemble(&self, a: &Assembly) -> RawSample {
        let mut raw = RawSample {
            seq: a.seq,
            board_time_us: 0,
            counts: [0; N_CHANNELS],
            resolver: 0,
            flags: 0,
        };
        for (part, frame) in self.layout.acc.iter().zip(&a.frames) {
            let w = FrameWords::new(frame);
            for (field, target) in &part.fields {
                match *target {
                    Target::Channel(c) => raw.counts[c] = field.read_value(&w) as i16,
                    Target::Resolver => raw.resolver = field.read(&w) as u16,
                    Target::Flag(mask) => {
                        if field.read(&w) != 0 {
                            raw.flags |= mask;
                        }
                    }
                }
            }
        }
        raw
    }

    /// Board time of sample `seq` from reference `r`.
    fn time_for(&self, seq: u64, r: TimeRef) -> Option<(u64, BoardTimeSource)> {
        if seq == r.seq {
            return Some((r.time_us, BoardTimeSource::Measured));
        }
        let t = (r.time_us as f64 + (seq as f64 - r.seq as f64) * 1e6 / self.fs_hz).round();
        (t >= 0.0 && t < u64::MAX as f64).then_some((t as u64, BoardTimeSource::Extrapolated))
    }

    fn emit(
        &mut self,
        mut raw: RawSample,
        host: Option<u64>,
        at: u64,
        out: &mut impl FnMut(CanEvent),
    ) {
        match self.time_ref {
            Some(r) => match self.time_for(raw.seq, r) {
                Some((t, source)) => {
                    raw.board_time_us = t;
                    self.stats.samples += 1;
                    out(CanEvent::Sample(CanSample {
                        raw,
                        board_time: source,
                        host_time_ns: host,
                    }));
                }
                None => self.stats.report(
                    ProblemKind::NoBoardTime,
                    1,
                    at,
                    Detail::Seq {
                        previous: r.seq,
                        wire: raw.seq,
                    },
                    out,
                ),
            },
            None => {
                if self.awaiting.len() >= self.config.max_samples_awaiting_time {
                    if self.config.max_samples_awaiting_time > 0 {
                        self.awaiting.pop_front();
                    }
                    self.stats
                        .report(ProblemKind::NoBoardTime, 1, at, Detail::None, out);
                }
                if self.config.max_samples_awaiting_time > 0 {
                    self.awaiting.push_back((raw, host));
                }
            }
        }
    }

    fn time(&mut self, data: [u8; 8], at: u64, host: Option<u64>, out: &mut impl FnMut(CanEvent)) {
        let w = FrameWords::new(&data);
        let m = self.seq_modulus();
        let seq_raw = self.layout.time.seq.read(&w);
        let t_raw = self.layout.time.board_time.read(&w);
        let seq = match (self.current, self.time_ref) {
            (Some(c), _) => Self::nearest(c.seq, seq_raw, m),
            (None, Some(r)) => Self::nearest(r.seq, seq_raw, m),
            (None, None) => seq_raw,
        };
        let time_us = match self.time_ref {
            None => t_raw,
            Some(r) => {
                let period_us = 1e6 / self.fs_hz;
                let predicted = r.time_us as f64 + (seq as f64 - r.seq as f64) * period_us;
                let tm = 1u64 << self.layout.time.board_time.bits();
                let anchor = predicted.clamp(0.0, (u64::MAX / 2) as f64) as u64;
                let t = Self::nearest(anchor, t_raw, tm);
                if seq == r.seq && t == r.time_us {
                    return self.stats.report(
                        ProblemKind::DuplicateFrame,
                        1,
                        at,
                        Detail::None,
                        out,
                    );
                }
                let tolerance = (0.5 * period_us).max(1e-3 * (predicted - r.time_us as f64).abs());
                if (t as f64 - predicted).abs() > tolerance {
                    let detail = Detail::BoardTime {
                        previous_us: r.time_us,
                        found_us: t,
                        expected_us: Some(predicted.round().max(0.0) as u64),
                    };
                    self.stats
                        .report(ProblemKind::BoardTimeJump, 1, at, detail, out);
                }
                t
            }
        };
        let r = TimeRef { seq, time_us };
        self.time_ref = Some(r);
        out(CanEvent::BoardTime {
            seq,
            board_time_us: time_us,
            host_time_ns: host,
        });
        while let Some((raw, h)) = self.awaiting.pop_front() {
            self.emit(raw, h, at, out);
        }
    }

    fn status(&mut self, data: [u8; 8], at: u64, out: &mut impl FnMut(CanEvent)) {
        let w = FrameWords::new(&data);
        let l = &self.layout.status;
        let status = BoardStatus {
            fw_major: l.fw_major.read(&w) as u8,
            fw_minor: l.fw_minor.read(&w) as u8,
            fs_hz: l.sample_rate.read(&w) as u16,
            state: l.state.read(&w) as u8,
            error_count: l.error_count.read(&w) as u8,
        };
        check_status(&status, &mut self.stats, at, out);
        if rate_allowed(status.fs_hz) {
            self.fs_hz = f64::from(status.fs_hz);
        }
        out(CanEvent::Status(status));
    }

    fn motor_command(&mut self, data: [u8; 8], at: u64, out: &mut impl FnMut(CanEvent)) {
        let Some(l) = &self.layout.motor_command else {
            return;
        };
        let w = FrameWords::new(&data);
        let mode = l.mode.read(&w);
        let command = MotorCommand {
            mode: MotorMode::Disabled,
            counter: l.counter.read(&w) as u8,
            setpoint: l.setpoint.read_value(&w) as i32,
        };
        match MotorMode::from_u8(mode as u8) {
            Some(mode) => out(CanEvent::MotorCommand(MotorCommand { mode, ..command })),
            None => self.stats.report(
                ProblemKind::BadValue,
                1,
                at,
                Detail::Value(mode as i64),
                out,
            ),
        }
    }

    fn motor_feedback(&mut self, data: [u8; 8], out: &mut impl FnMut(CanEvent)) {
        let Some(l) = &self.layout.motor_feedback else {
            return;
        };
        let w = FrameWords::new(&data);
        let mut state = 0u8;
        for (field, bit) in [(l.enabled, 1u8), (l.fault, 2), (l.watchdog_tripped, 4)] {
            if field.read(&w) != 0 {
                state |= bit;
            }
        }
        out(CanEvent::MotorFeedback(MotorFeedback {
            hip_angle_urad: l.hip_angle.read_value(&w) as i32,
            hip_velocity_mradps: l.hip_velocity.read_value(&w) as i16,
            state,
            counter: Some(l.counter.read(&w) as u8),
        }));
    }
}
