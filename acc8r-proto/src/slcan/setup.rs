//! The SLCAN adapter's open handshake (`C`, `Sn`, optionally `Z1`/`Z0`,
//! `O`) as a sans-io state machine: bytes from the adapter and the time
//! elapsed since the last command was written go in; the bytes to write, the
//! state and the outcome come out. It owns no port and reads no clock. The
//! close needs no machine: write [`CLOSE`], wait for nothing.
//!
//! # The open handshake
//!
//! 1. `C\r`: close the channel, in case a previous program left it open.
//!    Any reply, a refusal (BELL, which adapters send when the channel was
//!    already closed) or none is accepted ([`SlcanSetup::close_reply`]).
//! 2. `Sn\r`: the bus bit rate ([`SetupConfig::bitrate`]). A refusal or no
//!    reply fails the handshake.
//! 3. `Z1\r` or `Z0\r`, only if [`SetupConfig::timestamps`] asks for it; a
//!    refusal or no reply is accepted (not every adapter has timestamps) and
//!    kept in [`SlcanSetup::timestamps_reply`].
//! 4. `O\r`: open the channel. A refusal fails the handshake; no reply is
//!    accepted only if frames arrived instead.
//!
//! Adapters acknowledge differently: an empty line (`\r`), or `z\r` / `Z\r`
//! (as for a transmitted frame); any of them counts as accepted, BELL as
//! refused. `\n` is ignored. The replies to steps 1–3 go through a line
//! decoder of their own ([`SlcanSetup::setup_stats`]), so a refused `C` is not
//! a problem of the run. From `O` on, the running [`SlcanDecoder`] reads the
//! stream (it starts on a line: the channel was closed, nothing was in
//! flight), counting every BELL as `adapter_error`; its events (frames that
//! arrive before or instead of the acknowledgement, problems, replies) are
//! handed out by [`SlcanSetup::poll_event`], and once the channel is open the
//! caller carries on with [`SlcanSetup::into_decoder`].
//!
//! Within one [`push`](SlcanSetup::push), the first acknowledgement or
//! refusal answers the command waited for; later lines of the same push
//! before `O` are consumed without effect. A command's reply times out when a
//! push reports at least [`SetupConfig::reply_timeout`] elapsed since the
//! command was written without one.
//!
//! ```
//! use std::time::Duration;
//! use acc8r_proto::slcan::{Reply, SetupConfig, SetupState, SlcanSetup};
//!
//! let mut setup = SlcanSetup::open(SetupConfig::default()); // S8, 500 ms
//! let ms = Duration::from_millis;
//! assert_eq!(setup.poll_transmit(), Some(&b"C\r"[..]));
//! setup.push(b"\x07", ms(2)); // already closed: refused, accepted anyway
//! assert_eq!(setup.poll_transmit(), Some(&b"S8\r"[..]));
//! setup.push(b"\r", ms(1));
//! assert_eq!(setup.poll_transmit(), Some(&b"O\r"[..]));
//! setup.push(b"z\rt1200\r", ms(1)); // the acknowledgement, then a frame
//! assert_eq!(setup.state(), SetupState::Open);
//! assert_eq!(setup.close_reply(), Some(Some(Reply::Refused)));
//! let mut frames = 0;
//! while let Some(e) = setup.poll_event() {
//!     if matches!(e, acc8r_proto::SlcanEvent::Frame { .. }) {
//!         frames += 1;
//!     }
//! }
//! assert_eq!(frames, 1);
//! let running = setup.into_decoder(); // reads the stream from here on
//! assert!(running.stats().is_clean());
//! ```

use std::collections::VecDeque;
use std::fmt;
use std::time::Duration;

use super::{Bitrate, SlcanDecoder, SlcanEvent, CLOSE, OPEN, TIMESTAMPS_OFF, TIMESTAMPS_ON};
use crate::stats::DecodeStats;

/// How long to wait for each reply by default.
pub const DEFAULT_REPLY_TIMEOUT: Duration = Duration::from_millis(500);

/// Settings of the open handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SetupConfig {
    /// CAN bus bit rate (`Sn`). Default `S8`, 1 Mbit/s.
    pub bitrate: Bitrate,
    /// `Some(true)` sends `Z1` (adapter timestamps on), `Some(false)` `Z0`,
    /// `None` (default) neither.
    pub timestamps: Option<bool>,
    /// How long to wait for each reply. Default 500 ms.
    pub reply_timeout: Duration,
}

impl Default for SetupConfig {
    fn default() -> Self {
        Self {
            bitrate: Bitrate::S8,
            timestamps: None,
            reply_timeout: DEFAULT_REPLY_TIMEOUT,
        }
    }
}

/// A command of the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum SetupStep {
    /// `C`: close the channel.
    Close,
    /// `Sn`: the bus bit rate.
    Bitrate,
    /// `Z1` / `Z0`: adapter timestamps.
    Timestamps,
    /// `O`: open the channel.
    Open,
}

/// How the adapter answered a command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Reply {
    /// `\r`, `z\r` or `Z\r`.
    Accepted,
    /// BELL (0x07).
    Refused,
}

/// Where the handshake is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetupState {
    /// A command waits in [`SlcanSetup::poll_transmit`].
    Sending(SetupStep),
    /// The command was handed out; waiting for the adapter's reply.
    Waiting(SetupStep),
    /// The channel is open: carry on with [`SlcanSetup::into_decoder`].
    Open,
    /// The adapter refused a command that must succeed, or did not answer it.
    Failed(SetupError),
}

/// Why the open handshake failed. The messages say what to check; a caller
/// prefixes the adapter's name (and may add the serial baud rate to a
/// timeout with [`SetupError::at_serial_baud`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SetupError {
    /// BELL in reply to `Sn`.
    BitrateRefused(Bitrate),
    /// No reply to `Sn` in time.
    BitrateNoReply {
        /// The bit rate asked for.
        bitrate: Bitrate,
        /// How long the handshake waited.
        timeout: Duration,
    },
    /// BELL in reply to `O`.
    OpenRefused,
    /// Neither a reply to `O` nor a frame in time.
    OpenNoReply {
        /// How long the handshake waited.
        timeout: Duration,
    },
}

impl SetupError {
    /// True when the adapter did not answer (rather than refused).
    pub fn is_timeout(&self) -> bool {
        matches!(
            self,
            SetupError::BitrateNoReply { .. } | SetupError::OpenNoReply { .. }
        )
    }

    /// The message, with the serial baud rate the adapter's port was opened
    /// at (if known) in the question a [`BitrateNoReply`](Self::BitrateNoReply)
    /// asks: "…: is it an SLCAN adapter, at 921600 baud?". The other messages
    /// are the [`Display`](fmt::Display) ones.
    pub fn at_serial_baud(self, baud: Option<u32>) -> impl fmt::Display {
        AtBaud { error: self, baud }
    }

    fn write(&self, f: &mut fmt::Formatter<'_>, baud: Option<u32>) -> fmt::Result {
        match *self {
            SetupError::BitrateRefused(b) => write!(
                f,
                "refused S{} ({} bit/s): is the channel held open by another program, or is that bit rate unsupported?",
                b as u8,
                b.bps()
            ),
            SetupError::BitrateNoReply { bitrate, timeout } => write!(
                f,
                "did not answer S{} within {timeout:?}: is it an SLCAN adapter{}?",
                bitrate as u8,
                Baud(baud)
            ),
            SetupError::OpenRefused => f.write_str(
                "refused O (open the channel): was the bit rate accepted, and is the channel not already open?",
            ),
            SetupError::OpenNoReply { timeout } => {
                write!(f, "did not answer O (open the channel) within {timeout:?}")
            }
        }
    }
}

impl fmt::Display for SetupError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.write(f, None)
    }
}

/// [`SetupError::at_serial_baud`].
struct AtBaud {
    error: SetupError,
    baud: Option<u32>,
}

impl fmt::Display for AtBaud {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.error.write(f, self.baud)
    }
}

/// `, at N baud`, or nothing.
struct Baud(Option<u32>);

impl fmt::Display for Baud {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.0 {
            Some(b) => write!(f, ", at {b} baud"),
            None => Ok(()),
        }
    }
}

impl std::error::Error for SetupError {}

/// The open handshake, sans-io. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct SlcanSetup {
    config: SetupConfig,
    state: SetupState,
    command: [u8; 3],
    command_len: usize,
    /// Reads the replies to `C`, `Sn` and `Z`.
    setup_lines: SlcanDecoder,
    /// The running decoder, from `O` on.
    lines: SlcanDecoder,
    /// The running decoder's events, for `poll_event`.
    events: VecDeque<SlcanEvent>,
    frames_seen: u64,
    close_reply: Option<Option<Reply>>,
    timestamps_reply: Option<Option<Reply>>,
}

impl SlcanSetup {
    /// The open handshake, starting with `C\r`.
    pub fn open(config: SetupConfig) -> Self {
        let mut s = Self {
            config,
            state: SetupState::Sending(SetupStep::Close),
            command: [0; 3],
            command_len: 0,
            setup_lines: SlcanDecoder::at_line_boundary(),
            lines: SlcanDecoder::at_line_boundary(),
            events: VecDeque::new(),
            frames_seen: 0,
            close_reply: None,
            timestamps_reply: None,
        };
        s.enter(SetupStep::Close);
        s
    }

    /// The settings.
    pub fn config(&self) -> &SetupConfig {
        &self.config
    }

    /// Where the handshake is.
    pub fn state(&self) -> SetupState {
        self.state
    }

    /// The bytes to write to the adapter next, if a command is due. Once
    /// handed out the command counts as written: report the time since then
    /// with each [`push`](Self::push).
    pub fn poll_transmit(&mut self) -> Option<&[u8]> {
        if self.command_len == 0 {
            return None;
        }
        let n = std::mem::take(&mut self.command_len);
        if let SetupState::Sending(step) = self.state {
            self.state = SetupState::Waiting(step);
        }
        Some(&self.command[..n])
    }

    /// How long after writing the awaited command to give up on its reply
    /// ([`SetupConfig::reply_timeout`]); `None` when nothing is awaited.
    pub fn reply_timeout(&self) -> Option<Duration> {
        matches!(self.state, SetupState::Waiting(_)).then_some(self.config.reply_timeout)
    }

    /// Feeds bytes read from the adapter (none for a read that timed out),
    /// with the time elapsed since the awaited command was written.
    pub fn push(&mut self, bytes: &[u8], elapsed: Duration) {
        let step = match self.state {
            SetupState::Sending(step) | SetupState::Waiting(step) => step,
            SetupState::Open | SetupState::Failed(_) => {
                self.run(bytes);
                return;
            }
        };
        let reply = if step == SetupStep::Open {
            self.run(bytes)
        } else {
            let mut reply = None;
            self.setup_lines.push_with(bytes, &mut |e| {
                reply = reply.or_else(|| reply_of(&e));
            });
            reply
        };
        let waiting = matches!(self.state, SetupState::Waiting(_));
        if reply.is_none() && !(waiting && elapsed >= self.config.reply_timeout) {
            return;
        }
        self.answered(step, reply);
    }

    /// The running decoder's next event from the wait for `O` on (frames,
    /// problems, replies; the acknowledgement too, already used). Hand the
    /// frames to the CAN decoder.
    pub fn poll_event(&mut self) -> Option<SlcanEvent> {
        self.events.pop_front()
    }

    /// The reply to the opening `C`: `None` before it was decided,
    /// `Some(None)` when nothing answered in time.
    pub fn close_reply(&self) -> Option<Option<Reply>> {
        self.close_reply
    }

    /// The reply to `Z1`/`Z0`, when [`SetupConfig::timestamps`] asked for one.
    pub fn timestamps_reply(&self) -> Option<Option<Reply>> {
        self.timestamps_reply
    }

    /// Frames the running decoder has seen since `O` was written.
    pub fn frames_seen(&self) -> u64 {
        self.frames_seen
    }

    /// The totals of the line decoder that read the replies to `C`, `Sn` and
    /// `Z` (not problems of the run).
    pub fn setup_stats(&self) -> &DecodeStats {
        self.setup_lines.stats()
    }

    /// The running decoder, started when `O` was written: positions in its
    /// stats are byte offsets from the first byte after `O`.
    pub fn decoder(&self) -> &SlcanDecoder {
        &self.lines
    }

    /// Takes the running decoder, to read the stream from here on (events
    /// still in [`poll_event`](Self::poll_event) are not in it).
    pub fn into_decoder(self) -> SlcanDecoder {
        self.lines
    }

    /// Feeds the running decoder; returns the first acknowledgement or
    /// refusal among its events.
    fn run(&mut self, bytes: &[u8]) -> Option<Reply> {
        let Self {
            lines,
            events,
            frames_seen,
            ..
        } = self;
        let mut reply = None;
        lines.push_with(bytes, &mut |e| {
            if matches!(e, SlcanEvent::Frame { .. }) {
                *frames_seen += 1;
            }
            reply = reply.or_else(|| reply_of(&e));
            events.push_back(e);
        });
        reply
    }

    /// `step` was answered with `reply` (`None`: timed out).
    fn answered(&mut self, step: SetupStep, reply: Option<Reply>) {
        let bitrate = self.config.bitrate;
        let timeout = self.config.reply_timeout;
        match (step, reply) {
            (SetupStep::Close, _) => {
                self.close_reply = Some(reply);
                self.enter(SetupStep::Bitrate);
            }
            (SetupStep::Bitrate, Some(Reply::Accepted)) => match self.config.timestamps {
                Some(_) => self.enter(SetupStep::Timestamps),
                None => self.enter(SetupStep::Open),
            },
            (SetupStep::Bitrate, Some(Reply::Refused)) => {
                self.fail(SetupError::BitrateRefused(bitrate));
            }
            (SetupStep::Bitrate, None) => {
                self.fail(SetupError::BitrateNoReply { bitrate, timeout });
            }
            (SetupStep::Timestamps, _) => {
                self.timestamps_reply = Some(reply);
                self.enter(SetupStep::Open);
            }
            (SetupStep::Open, Some(Reply::Accepted)) => self.state = SetupState::Open,
            (SetupStep::Open, None) if self.frames_seen > 0 => self.state = SetupState::Open,
            (SetupStep::Open, Some(Reply::Refused)) => self.fail(SetupError::OpenRefused),
            (SetupStep::Open, None) => self.fail(SetupError::OpenNoReply { timeout }),
        }
    }

    fn fail(&mut self, error: SetupError) {
        self.state = SetupState::Failed(error);
        self.command_len = 0;
    }

    /// Queues the command of `step`.
    fn enter(&mut self, step: SetupStep) {
        let bitrate = self.config.bitrate.command();
        let command: &[u8] = match step {
            SetupStep::Close => CLOSE,
            SetupStep::Bitrate => &bitrate,
            SetupStep::Timestamps if self.config.timestamps == Some(true) => TIMESTAMPS_ON,
            SetupStep::Timestamps => TIMESTAMPS_OFF,
            SetupStep::Open => {
                // The channel is closed, so nothing is in flight: the running
                // decoder starts on a line.
                self.lines = SlcanDecoder::at_line_boundary();
                self.events.clear();
                self.frames_seen = 0;
                OPEN
            }
        };
        self.command[..command.len()].copy_from_slice(command);
        self.command_len = command.len();
        self.state = SetupState::Sending(step);
    }
}

/// An acknowledgement or a refusal.
fn reply_of(e: &SlcanEvent) -> Option<Reply> {
    match e {
        SlcanEvent::Accepted | SlcanEvent::Transmitted { .. } => Some(Reply::Accepted),
        SlcanEvent::Refused => Some(Reply::Refused),
        _ => None,
    }
}

#[allow(clippy::unwrap_used)]
#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::CanFrame;
    use crate::stats::ProblemKind;

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    /// Takes the due command as text.
    fn sent(s: &mut SlcanSetup) -> String {
        String::from_utf8(s.poll_transmit().unwrap_or_default().to_vec()).unwrap()
    }

    fn events(s: &mut SlcanSetup) -> Vec<SlcanEvent> {
        std::iter::from_fn(|| s.poll_event()).collect()
    }

    #[test]
    fn every_acknowledgement_form_is_accepted() {
        for (ack_c, ack_s, ack_o) in [
            (&b"\r"[..], &b"\r"[..], &b"\r"[..]),
            (b"z\r", b"Z\r", b"z\r"),
            (b"\r\n", b"\r\n", b"\r\n"),
            (b"\x07", b"Z\r", b"Z\r"),
        ] {
            let mut s = SlcanSetup::open(SetupConfig::default());
            assert_eq!(s.state(), SetupState::Sending(SetupStep::Close));
            assert_eq!(s.reply_timeout(), None);
            assert_eq!(sent(&mut s), "C\r");
            assert_eq!(s.state(), SetupState::Waiting(SetupStep::Close));
            assert_eq!(s.reply_timeout(), Some(DEFAULT_REPLY_TIMEOUT));
            assert_eq!(s.poll_transmit(), None, "a command is handed out once");
            s.push(ack_c, ms(1));
            assert_eq!(sent(&mut s), "S8\r");
            // An acknowledgement split over two reads.
            let cut = ack_s.iter().rposition(|&b| b == b'\r').unwrap();
            let (a, b) = ack_s.split_at(cut);
            s.push(a, ms(1));
            assert_eq!(s.state(), SetupState::Waiting(SetupStep::Bitrate));
            s.push(b, ms(2));
            assert_eq!(sent(&mut s), "O\r");
            s.push(ack_o, ms(1));
            assert_eq!(s.state(), SetupState::Open, "{ack_c:?} {ack_s:?} {ack_o:?}");
            let refused = ack_c == b"\x07";
            let want = Some(if refused {
                Reply::Refused
            } else {
                Reply::Accepted
            });
            assert_eq!(s.close_reply(), Some(want));
            assert_eq!(s.timestamps_reply(), None);
            // A refused `C` is counted by the setup decoder, not the run's.
            assert_eq!(
                s.setup_stats().count(ProblemKind::AdapterError),
                u64::from(refused)
            );
            assert!(s.decoder().stats().is_clean());
            assert_eq!(s.poll_transmit(), None);
        }
    }

    #[test]
    fn the_close_reply_may_time_out() {
        let mut s = SlcanSetup::open(SetupConfig::default());
        sent(&mut s);
        s.push(b"", ms(200));
        s.push(b"", ms(499));
        assert_eq!(s.state(), SetupState::Waiting(SetupStep::Close));
        s.push(b"", ms(500));
        assert_eq!(s.close_reply(), Some(None));
        assert_eq!(sent(&mut s), "S8\r");
    }

    #[test]
    fn the_bit_rate_must_be_accepted() {
        let config = SetupConfig {
            bitrate: Bitrate::S6,
            ..SetupConfig::default()
        };
        let mut s = SlcanSetup::open(config);
        sent(&mut s);
        s.push(b"\r", ms(1));
        assert_eq!(sent(&mut s), "S6\r");
        s.push(b"\x07", ms(1));
        let failed = SetupState::Failed(SetupError::BitrateRefused(Bitrate::S6));
        assert_eq!(s.state(), failed);
        assert!(!SetupError::BitrateRefused(Bitrate::S6).is_timeout());
        assert_eq!(s.poll_transmit(), None);
        s.push(b"\r", ms(1));
        assert_eq!(s.state(), failed, "a failed handshake stays failed");

        let mut s = SlcanSetup::open(config);
        sent(&mut s);
        s.push(b"\r", ms(1));
        sent(&mut s);
        // A frame line is no reply.
        s.push(b"t1200\r", ms(100));
        assert_eq!(s.state(), SetupState::Waiting(SetupStep::Bitrate));
        s.push(b"", ms(600));
        let e = SetupError::BitrateNoReply {
            bitrate: Bitrate::S6,
            timeout: DEFAULT_REPLY_TIMEOUT,
        };
        assert_eq!(s.state(), SetupState::Failed(e));
        assert!(e.is_timeout());
        assert_eq!(
            e.to_string(),
            "did not answer S6 within 500ms: is it an SLCAN adapter?"
        );
        assert_eq!(
            e.at_serial_baud(Some(921_600)).to_string(),
            "did not answer S6 within 500ms: is it an SLCAN adapter, at 921600 baud?"
        );
        assert_eq!(e.at_serial_baud(None).to_string(), e.to_string());
        let refused = SetupError::OpenRefused;
        assert_eq!(
            refused.at_serial_baud(Some(921_600)).to_string(),
            refused.to_string(),
            "only the timeout asks about the baud rate"
        );
    }

    #[test]
    fn timestamps_are_asked_for_only_when_configured() {
        for (on, reply, want) in [
            (true, &b"\r"[..], Some(Reply::Accepted)),
            (false, b"\x07", Some(Reply::Refused)),
            (true, b"", None),
        ] {
            let mut s = SlcanSetup::open(SetupConfig {
                timestamps: Some(on),
                ..SetupConfig::default()
            });
            sent(&mut s);
            s.push(b"\r", ms(1));
            sent(&mut s);
            s.push(b"\r", ms(1));
            assert_eq!(sent(&mut s), if on { "Z1\r" } else { "Z0\r" });
            s.push(reply, ms(if reply.is_empty() { 501 } else { 1 }));
            assert_eq!(s.timestamps_reply(), Some(want));
            assert_eq!(sent(&mut s), "O\r", "a refusal is accepted");
        }
    }

    fn at_open() -> SlcanSetup {
        let mut s = SlcanSetup::open(SetupConfig::default());
        sent(&mut s);
        s.push(b"\r", ms(1));
        sent(&mut s);
        s.push(b"\r", ms(1));
        assert_eq!(sent(&mut s), "O\r");
        s
    }

    #[test]
    fn open_without_acknowledgement_needs_frames() {
        // Frames instead of an acknowledgement: open once the reply is overdue.
        let mut s = at_open();
        s.push(b"t1200\rt1211A", ms(10));
        assert_eq!(s.state(), SetupState::Waiting(SetupStep::Open));
        s.push(b"A\r", ms(500));
        assert_eq!(s.state(), SetupState::Open);
        assert_eq!(s.frames_seen(), 2);
        let frames: Vec<_> = events(&mut s)
            .into_iter()
            .filter_map(|e| match e {
                SlcanEvent::Frame { frame, .. } => Some(frame),
                _ => None,
            })
            .collect();
        assert_eq!(
            frames,
            [
                CanFrame::new(0x120, &[]).unwrap(),
                CanFrame::new(0x121, &[0xAA]).unwrap()
            ]
        );
        // Nothing at all.
        let mut s = at_open();
        s.push(b"", ms(500));
        let e = SetupError::OpenNoReply {
            timeout: DEFAULT_REPLY_TIMEOUT,
        };
        assert_eq!(s.state(), SetupState::Failed(e));
        assert_eq!(
            e.to_string(),
            "did not answer O (open the channel) within 500ms"
        );
        // A refusal, even with frames: BELL is counted as the run's adapter_error.
        let mut s = at_open();
        s.push(b"t1200\r\x07", ms(1));
        assert_eq!(s.state(), SetupState::Failed(SetupError::OpenRefused));
        assert_eq!(s.decoder().stats().count(ProblemKind::AdapterError), 1);
        let ev = events(&mut s);
        assert!(matches!(ev[0], SlcanEvent::Frame { .. }));
        assert!(matches!(ev[1], SlcanEvent::Problem(p) if p.kind == ProblemKind::AdapterError));
        assert_eq!(ev[2], SlcanEvent::Refused);
    }

    #[test]
    fn the_running_decoder_goes_on_after_open() {
        let mut s = at_open();
        s.push(b"\rt12", ms(1));
        assert_eq!(s.state(), SetupState::Open);
        assert_eq!(events(&mut s), [SlcanEvent::Accepted]);
        let mut d = s.into_decoder();
        d.push(b"01FF\r");
        let got: Vec<_> = std::iter::from_fn(|| d.poll()).collect();
        assert_eq!(
            got,
            [SlcanEvent::Frame {
                frame: CanFrame::new(0x120, &[0xFF]).unwrap(),
                timestamp_ms: None
            }]
        );
        // Positions count from the first byte after `O`.
        assert_eq!(d.stats().consumed, 9);
    }

    #[test]
    fn later_lines_of_the_same_read_answer_nothing() {
        // As the driver did: the read that brought C's reply also brought a
        // second acknowledgement; it is consumed, S8 still waits for its own.
        let mut s = SlcanSetup::open(SetupConfig::default());
        sent(&mut s);
        s.push(b"\r\r", ms(1));
        assert_eq!(sent(&mut s), "S8\r");
        assert_eq!(s.state(), SetupState::Waiting(SetupStep::Bitrate));
        s.push(b"", ms(10));
        assert_eq!(s.state(), SetupState::Waiting(SetupStep::Bitrate));
    }
}
