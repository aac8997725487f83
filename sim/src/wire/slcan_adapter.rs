//! The simulated SLCAN (Lawicel) adapter between the CAN bus and the host's
//! serial line, a stage of the [wire](super) of its own: see [`SlcanAdapter`].

use acc8r_proto::frame::CanFrame;
use acc8r_proto::slcan::{self, Bitrate, SlcanDecoder, SlcanEvent};

/// Longest host command line the simulated SLCAN adapter takes, CR excluded;
/// a longer one is refused.
pub const MAX_SLCAN_COMMAND_LEN: usize = 32;
/// The adapter's `V` reply (without CR).
pub const SLCAN_VERSION_REPLY: &[u8] = b"V1010";
/// The adapter's `N` reply (without CR).
pub const SLCAN_SERIAL_REPLY: &[u8] = b"NA8R0";
/// The SLCAN error reply, BELL.
pub const SLCAN_BELL: u8 = 0x07;

/// The bus's bit rate: 1 Mbit/s (ICD section 4).
const BUS_BITRATE: Bitrate = Bitrate::S8;

/// The digit of the `Sn` command that sets [`BUS_BITRATE`].
fn bus_rate_digit() -> u8 {
    BUS_BITRATE.command()[1]
}

/// The host commands one [`SlcanAdapter::receive`] answered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct AdapterReplies {
    /// Commands accepted (answered with CR, after any reply text).
    pub accepted: u64,
    /// Commands refused (answered with BELL).
    pub refused: u64,
}

/// The simulated SLCAN adapter: CAN frames in, the host's lines out
/// ([`SlcanAdapter::forward`]); host bytes in, replies and the frames for the
/// bus out ([`SlcanAdapter::receive`]).
///
/// It starts closed, as an adapter does after power-up, at the bus's
/// 1 Mbit/s, and forwards frames only while its channel is open at that rate.
///
/// # Host commands
///
/// Host lines end with CR (LF is ignored). Accepted commands are answered with
/// CR, refused or unknown ones with BELL (0x07):
///
/// | command | effect |
/// |---------|--------|
/// | (empty) | nothing (hosts send a few CRs to clear the adapter) |
/// | `C` | close the channel (accepted when already closed) |
/// | `O`, `L` | open (`L`: listen only, the same here); refused when open |
/// | `S0`…`S8` | bit rate 10 k…1 Mbit/s; refused when open. The bus runs at 1 Mbit/s (`S8`, the power-up setting here): at any other rate the adapter receives nothing |
/// | `sxxyy` | custom bit timing: accepted when closed, and then nothing is received |
/// | `Z0`, `Z1` | timestamps off / on: frames then end with the adapter's ms counter (bus time in ms, modulo 60 000) |
/// | `V` | `V1010` then CR |
/// | `N` | `NA8R0` then CR |
/// | `F` | `F00` then CR when open; refused when closed |
/// | `Mxxxxxxxx`, `mxxxxxxxx` | acceptance code / mask: accepted and ignored |
/// | `Un` | adapter UART rate: accepted and ignored |
/// | `tIIIL…`, `TIIIIIIIIL…`, `rIIIL`, `RIIIIIIIIL` | transmit: `z` / `Z` then CR when open and well formed, else refused; the frame goes to the bus |
///
/// A line longer than [`MAX_SLCAN_COMMAND_LEN`] is refused at its CR.
#[derive(Debug, Clone)]
pub struct SlcanAdapter {
    open: bool,
    /// The digit of the last `Sn` command; `None`: custom bit timing (`s`).
    rate_digit: Option<u8>,
    timestamps: bool,
    line: Vec<u8>,
    overflow: bool,
}

impl Default for SlcanAdapter {
    fn default() -> Self {
        Self::new()
    }
}

impl SlcanAdapter {
    /// An adapter after power-up: closed, 1 Mbit/s, no timestamps.
    pub fn new() -> Self {
        Self {
            open: false,
            rate_digit: Some(bus_rate_digit()),
            timestamps: false,
            line: Vec::with_capacity(MAX_SLCAN_COMMAND_LEN),
            overflow: false,
        }
    }

    /// True while the channel is open.
    pub fn is_open(&self) -> bool {
        self.open
    }

    /// Opens or closes the channel, as `O` / `C` would but without a reply.
    pub fn set_open(&mut self, open: bool) {
        self.open = open;
    }

    /// True when frames on the bus reach the host: the channel is open at
    /// the bus's 1 Mbit/s.
    pub fn forwards(&self) -> bool {
        self.open && self.rate_digit == Some(bus_rate_digit())
    }

    /// Appends the line the host reads for `frame`, received at bus time
    /// `bus_time_us` (the timestamp, when on, is its ms modulo 60 000). False,
    /// with nothing appended, when the adapter does not forward
    /// ([`SlcanAdapter::forwards`]) or the frame has no SLCAN form.
    pub fn forward(&self, frame: &CanFrame, bus_time_us: u64, out: &mut Vec<u8>) -> bool {
        if !self.forwards() {
            return false;
        }
        let ts = self
            .timestamps
            .then_some(((bus_time_us / 1000) % 60_000) as u16);
        let start = out.len();
        let ok = slcan::encode_frame(frame, ts, out).is_ok();
        if !ok {
            out.truncate(start);
        }
        ok
    }

    /// Takes bytes the host sent: each CR-ended command is carried out and
    /// answered in `replies`; the frames the host transmits are appended to
    /// `to_bus`. Never fails: bad input is refused with BELL.
    pub fn receive(
        &mut self,
        bytes: &[u8],
        replies: &mut Vec<u8>,
        to_bus: &mut Vec<CanFrame>,
    ) -> AdapterReplies {
        let mut counts = AdapterReplies::default();
        for &b in bytes {
            match b {
                b'\r' => {
                    let line = std::mem::take(&mut self.line);
                    let accepted =
                        !std::mem::take(&mut self.overflow) && self.command(&line, replies, to_bus);
                    if accepted {
                        replies.push(b'\r');
                        counts.accepted += 1;
                    } else {
                        replies.push(SLCAN_BELL);
                        counts.refused += 1;
                    }
                    self.line = line;
                    self.line.clear();
                }
                b'\n' => {}
                _ if self.line.len() < MAX_SLCAN_COMMAND_LEN => self.line.push(b),
                _ => self.overflow = true,
            }
        }
        counts
    }

    /// Carries out one command line; true (with any reply text in `out`)
    /// when accepted.
    fn command(&mut self, line: &[u8], out: &mut Vec<u8>, to_bus: &mut Vec<CanFrame>) -> bool {
        let open = self.open;
        let hex = |s: &[u8]| s.iter().all(u8::is_ascii_hexdigit);
        match line {
            [] => {}
            [b'C'] => self.open = false,
            [b'O' | b'L'] if !open => self.open = true,
            [b'S', d @ b'0'..=b'8'] if !open => self.rate_digit = Some(*d),
            [b's', rest @ ..] if !open && rest.len() == 4 && hex(rest) => self.rate_digit = None,
            [b'Z', d @ (b'0' | b'1')] => self.timestamps = *d == b'1',
            [b'V'] => out.extend_from_slice(SLCAN_VERSION_REPLY),
            [b'N'] => out.extend_from_slice(SLCAN_SERIAL_REPLY),
            [b'F'] if open => out.extend_from_slice(b"F00"),
            [b'M' | b'm', rest @ ..] if rest.len() == 8 && hex(rest) => {}
            [b'U', b'0'..=b'9'] => {}
            [b't' | b'T' | b'r' | b'R', ..] if open => match parse_host_frame(line) {
                Some(frame) => {
                    out.push(if frame.extended { b'Z' } else { b'z' });
                    to_bus.push(frame);
                }
                None => return false,
            },
            _ => return false,
        }
        true
    }
}

/// A host's transmit line, parsed as the adapter would (the SLCAN frame syntax
/// is the same both ways).
fn parse_host_frame(line: &[u8]) -> Option<CanFrame> {
    let mut decoder = SlcanDecoder::at_line_boundary();
    let mut frame = None;
    let mut on = |e| {
        if let SlcanEvent::Frame { frame: f, .. } = e {
            frame = Some(f);
        }
    };
    decoder.push_with(line, &mut on);
    decoder.push_with(b"\r", &mut on);
    frame
}
