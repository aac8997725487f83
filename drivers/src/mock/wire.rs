//! The simulated board on the wire, sans-io: [`BoardWire`] turns the
//! [`Simulation`]'s samples into the exact bytes an ACC8-R link carries, takes
//! the host's bytes back, and injects seeded, counted faults.
//!
//! It does no I/O and keeps no clock of its own: the caller asks for one
//! sample at a time ([`BoardWire::next_sample`]) and paces the calls against
//! [`BoardWire::next_board_time_us`] (`rig mock-board` writes the bytes to a
//! pseudo-terminal in real time). The same configuration, seed, faults and
//! host input give the same bytes.
//!
//! # Links
//!
//! * [`Link::Uart`] (ICD section 5): one SAMPLE packet per sample and a STATUS
//!   packet with the first sample at or after each whole second of board time
//!   (STATUS first). The stream opens with one idle 0x00 delimiter so a decoder
//!   is in sync from the first packet. The host's bytes are decoded with
//!   [`UartDecoder`] (from a packet boundary): START resumes the stream, STOP
//!   halts it, SET_RATE changes the rate at the next sample. Other valid
//!   packets (MOTOR_CMD, board → host types) are counted and ignored.
//! * [`Link::Slcan`] (ICD section 4 through a Lawicel adapter): per sample,
//!   ACC_A, ACC_B, ACC_C as `tIIILDD…\r` lines; with the first sample at or
//!   after each whole second (the very first sample included) a STATUS frame
//!   and a TIME frame before them. The simulated adapter answers the host's
//!   commands (below) and forwards frames only while its channel is open at
//!   the bus's 1 Mbit/s. It starts closed, as an adapter does after power-up,
//!   unless [`BoardWire::set_channel_open`] says otherwise.
//!
//! # The board's clock
//!
//! Sample `k` at rate `fs` has board time `round(k / fs · 10⁶)` µs, as in the
//! [`Simulation`]. Neither STOP nor a closed SLCAN channel stops the clock: the
//! samples are taken and numbered, just not sent (the ICD: "`seq` and board
//! time run on regardless"), so a host sees a sequence gap.
//!
//! A SET_RATE (100–2000 Hz, else refused) takes effect at the next sample: it
//! comes one new period after the last one and the period stays the new one.
//! The simulation cannot change its rate in flight, so the wire builds a new
//! [`Simulation`] at the new rate (same configuration and seed) and runs it,
//! unsent, up to the current board time. **Limitations**: that costs the
//! simulation of the whole run so far again, at the new rate (in a release
//! build about 1.4 ms per simulated second at 500 Hz, four times that at
//! 2000 Hz: a rate change an hour into a run stalls the stream for seconds,
//! and a real-time writer then catches up); the noise
//! after the change is another realisation; and the rig's motion continues at
//! the nearest instant on the new sample grid, so it may jump by up to half a
//! new sample period.
//!
//! # ICD points this model decides
//!
//! * STOP halts everything the board sends, STATUS included; START resumes it
//!   and STATUS keeps its whole-second schedule.
//! * A refused SET_RATE (outside 100–2000 Hz, or a rate the simulated board
//!   model cannot run) leaves the rate as it was and increments the STATUS
//!   error counter (wrapping at 256); the state byte is always 1 (running).
//! * Board → host bytes while stopped are none at all: the UART idles.
//!
//! # The SLCAN adapter
//!
//! Host lines end with CR (LF is ignored). Accepted commands are answered with
//! CR, refused or unknown ones with BELL (0x07):
//!
//! | command | effect |
//! |---------|--------|
//! | (empty) | nothing (hosts send a few CRs to clear the adapter) |
//! | `C` | close the channel (accepted when already closed) |
//! | `O`, `L` | open (`L`: listen only, the same here); refused when open |
//! | `S0`…`S8` | bit rate 10 k…1 Mbit/s; refused when open. The bus runs at 1 Mbit/s (`S8`, the power-up setting here): at any other rate the adapter receives nothing |
//! | `sxxyy` | custom bit timing: accepted when closed, and then nothing is received |
//! | `Z0`, `Z1` | timestamps off / on: frames then end with the adapter's ms counter (board time in ms, modulo 60 000) |
//! | `V` | `V1010` then CR |
//! | `N` | `NA8R0` then CR |
//! | `F` | `F00` then CR when open; refused when closed |
//! | `Mxxxxxxxx`, `mxxxxxxxx` | acceptance code / mask: accepted and ignored |
//! | `Un` | adapter UART rate: accepted and ignored |
//! | `tIIIL…`, `TIIIIIIIIL…`, `rIIIL`, `RIIIIIIIIL` | transmit: `z` / `Z` then CR when open and well formed, else refused. Nothing on the bus listens (the board takes no CAN commands) |
//!
//! # Faults
//!
//! [`Faults`] are data, decided by ChaCha8 generators seeded from the
//! simulation's seed (one stream per kind, none shared with the noise), so a
//! run reproduces and turning one kind on does not move where another hits.
//! Every injection is counted in [`FaultCounters`]. A "frame" below is one
//! UART packet with its delimiter or one SLCAN line with its CR. Faults touch
//! only the board's stream, not the adapter's replies.
//!
//! * `drop_frame_prob`: each frame is left out.
//! * `truncate_prob`: each frame is cut after a random 1…n−1 of its n bytes
//!   and its delimiter is sent right after.
//! * `corrupt_byte_prob`: each byte written is corrupted. On the UART it is
//!   XORed with a random non-zero value (a 0x00 can appear and split a packet,
//!   a delimiter can vanish and merge two). SLCAN carries no checksum, so a hex
//!   digit turned into another one would be an undetectable wrong value; the
//!   model replaces the byte with one that is not a hex digit, CR, LF or BELL,
//!   a bit error a host can see.
//! * `garbage_prob`: before a sample's frames, a burst of 1–24 random bytes
//!   followed by a delimiter. It never forms a valid UART packet (a burst that
//!   happens to would have its first byte set to 0xFF, a COBS overrun) and is
//!   always an unparsable SLCAN line (its first byte is a control or non-ASCII
//!   byte), so a decoder counts exactly one problem for each burst.
//! * `reorder_frames`: ACC_A/B/C of each sample in a random order (the ICD
//!   allows any order within a sample). The UART has one packet per sample:
//!   nothing to reorder there.
//! * `disconnect_after_s`: from the first sample due at or after this board
//!   time, the board is gone: [`BoardWire::next_sample`] returns `None` and
//!   input is ignored.
//!
//! None of these can make a decoder yield a wrong sample: a UART packet is
//! checked by its CRC and length, and an SLCAN frame hit by a fault does not
//! parse. [`Tick::damaged`] marks the samples whose own frames were hit.
//!
//! ```
//! use drivers::mock::wire::{BoardWire, Faults, Link};
//! use drivers::mock::{MockConfig, Scenario, Simulation};
//! use drivers::proto::uart::{self, UartEvent};
//!
//! let config = MockConfig::new(Scenario::parse("free-swing")?);
//! let mut wire = BoardWire::new(&config, Link::Uart, Faults::none())?;
//! let mut bytes = Vec::new();
//! for _ in 0..10 {
//!     wire.next_sample(&mut bytes);
//! }
//! let (events, stats) = uart::decode_all(&bytes);
//! let mut sim = Simulation::new(&config)?;
//! let decoded: Vec<_> = events.iter().filter_map(|e| match e {
//!     UartEvent::Sample(s) => Some(*s),
//!     _ => None,
//! }).collect();
//! let expected: Vec<_> = (0..10).map(|_| sim.next_sample().0).collect();
//! assert_eq!(decoded, expected);
//! assert!(stats.is_clean());
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use std::fmt;

use estimator::{PendulumState, RawSample};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{MockConfig, MockError, Simulation, MOCK_FIRMWARE};
use crate::proto::can::{CanEncoder, CanLayout, CanSetupError};
use crate::proto::cobs;
use crate::proto::crc::crc16_ccitt_false;
use crate::proto::frame::CanFrame;
use crate::proto::slcan::{self, Bitrate, SlcanDecoder, SlcanEvent};
use crate::proto::stats::DecodeStats;
use crate::proto::uart::{self, UartDecoder, UartEvent};
use crate::source::{BoardStatus, Command};

/// Longest garbage burst, bytes (delimiter excluded): below the longest UART
/// frame and SLCAN line, so a burst is never `oversize`.
pub const MAX_GARBAGE_LEN: usize = 24;
/// Longest host command line the simulated SLCAN adapter takes, CR excluded;
/// a longer one is refused.
pub const MAX_SLCAN_COMMAND_LEN: usize = 32;
/// The adapter's `V` reply (without CR).
pub const SLCAN_VERSION_REPLY: &[u8] = b"V1010";
/// The adapter's `N` reply (without CR).
pub const SLCAN_SERIAL_REPLY: &[u8] = b"NA8R0";
/// The SLCAN error reply, BELL.
pub const SLCAN_BELL: u8 = 0x07;
/// Lowest rate SET_RATE accepts, Hz (ICD section 1).
pub const MIN_RATE_HZ: u16 = 100;
/// Highest rate SET_RATE accepts, Hz (ICD section 1).
pub const MAX_RATE_HZ: u16 = 2000;

const US_PER_S: u64 = 1_000_000;

/// Which link the board talks over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Link {
    /// The UART: COBS packets (ICD section 5).
    Uart,
    /// The CAN frames of ICD section 4 through a serial SLCAN (Lawicel) adapter.
    Slcan,
}

impl Link {
    /// The names [`Link::parse`] takes.
    pub const NAMES: [&'static str; 2] = ["uart", "slcan"];

    /// `uart` or `slcan`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "uart" => Some(Link::Uart),
            "slcan" => Some(Link::Slcan),
            _ => None,
        }
    }

    /// The link's name, as [`Link::parse`] takes it.
    pub fn name(self) -> &'static str {
        match self {
            Link::Uart => "uart",
            Link::Slcan => "slcan",
        }
    }

    /// The byte that ends a frame: 0x00 (UART) or CR (SLCAN).
    pub fn delimiter(self) -> u8 {
        match self {
            Link::Uart => 0x00,
            Link::Slcan => b'\r',
        }
    }
}

impl fmt::Display for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// Faults to inject (see the [module docs](self)). Probabilities are from 0 to
/// 1; the default injects nothing.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Faults {
    /// Probability that each byte of the board's stream is corrupted.
    pub corrupt_byte_prob: f64,
    /// Probability that each frame (UART packet, SLCAN line) is dropped.
    pub drop_frame_prob: f64,
    /// Send each sample's ACC_A/B/C in a random order (SLCAN only).
    pub reorder_frames: bool,
    /// Probability that each frame is truncated.
    pub truncate_prob: f64,
    /// Probability that a garbage burst precedes each sample's frames.
    pub garbage_prob: f64,
    /// The board disconnects at this board time, s.
    pub disconnect_after_s: Option<f64>,
}

impl Faults {
    /// No faults.
    pub fn none() -> Self {
        Self::default()
    }

    /// True when nothing is injected.
    pub fn is_none(&self) -> bool {
        *self == Self::none()
    }

    /// Checks every probability is in 0..=1 and the disconnect time is a
    /// finite number of seconds, zero or more.
    pub fn validate(&self) -> Result<(), WireError> {
        for (name, p) in [
            ("corrupt_byte_prob", self.corrupt_byte_prob),
            ("drop_frame_prob", self.drop_frame_prob),
            ("truncate_prob", self.truncate_prob),
            ("garbage_prob", self.garbage_prob),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return Err(WireError::Fault {
                    name,
                    value: p,
                    reason: "a probability from 0 to 1",
                });
            }
        }
        if let Some(s) = self.disconnect_after_s {
            if !(s.is_finite() && s >= 0.0) {
                return Err(WireError::Fault {
                    name: "disconnect_after_s",
                    value: s,
                    reason: "a finite number of seconds, zero or more",
                });
            }
        }
        Ok(())
    }
}

/// What the faults did, to compare with what a decoder counted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FaultCounters {
    /// Bytes corrupted.
    pub corrupted_bytes: u64,
    /// Frames with at least one corrupted byte (delimiter included).
    pub corrupted_frames: u64,
    /// Frames dropped.
    pub dropped_frames: u64,
    /// Frames truncated.
    pub truncated_frames: u64,
    /// Samples whose ACC frames went out in another order than A, B, C.
    pub reordered_samples: u64,
    /// Garbage bursts (each followed by a delimiter).
    pub garbage_bursts: u64,
    /// Garbage bytes, delimiters excluded.
    pub garbage_bytes: u64,
    /// Samples sent with at least one of their own frames dropped, truncated
    /// or corrupted (UART: the SAMPLE packet; SLCAN: ACC_A, ACC_B or ACC_C).
    /// A corrupted delimiter can also cost the *next* frame, which this does
    /// not count.
    pub damaged_samples: u64,
}

/// What the board did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WireStats {
    /// Samples taken (sent or not).
    pub samples: u64,
    /// Samples put on the link (faults aside): not while the UART is stopped
    /// or the SLCAN channel closed.
    pub samples_sent: u64,
    /// STATUS packets or frames put on the link.
    pub status_sent: u64,
    /// TIME frames put on the link (SLCAN).
    pub time_sent: u64,
    /// Bytes to the host: the stream, faults and adapter replies.
    pub bytes: u64,
    /// Host commands carried out (UART START, STOP, SET_RATE; SLCAN commands
    /// answered with CR).
    pub commands: u64,
    /// Host commands refused (SET_RATE out of range; SLCAN commands answered
    /// with BELL).
    pub rejected_commands: u64,
    /// Valid UART packets from the host the board does not act on.
    pub ignored_packets: u64,
    /// Sample rate changes carried out.
    pub rate_changes: u64,
    /// Faults injected.
    pub faults: FaultCounters,
}

/// Why a wire could not be set up.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    /// The simulation's configuration is wrong.
    #[error(transparent)]
    Mock(#[from] MockError),
    /// The built-in CAN frame map did not compile.
    #[error(transparent)]
    Can(#[from] CanSetupError),
    /// A fault setting is out of range.
    #[error("fault {name} = {value}: must be {reason}")]
    Fault {
        /// The setting.
        name: &'static str,
        /// Its value.
        value: f64,
        /// What it must be.
        reason: &'static str,
    },
}

/// One sample the board took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tick {
    /// The sample as the board numbered it (`seq` and board time unwrapped).
    pub sample: RawSample,
    /// The true pendulum state at the sample instant.
    pub truth: PendulumState,
    /// The link carried it (the UART was streaming, the SLCAN channel open at
    /// 1 Mbit/s), faults aside.
    pub sent: bool,
    /// A fault hit one of its own frames (see [`FaultCounters::damaged_samples`]).
    pub damaged: bool,
}

/// One ChaCha8 stream per fault kind.
#[derive(Debug, Clone)]
struct FaultRngs {
    corrupt: ChaCha8Rng,
    drop: ChaCha8Rng,
    truncate: ChaCha8Rng,
    garbage: ChaCha8Rng,
    reorder: ChaCha8Rng,
}

impl FaultRngs {
    /// Streams 1–5 of the seed (the simulation's noise uses stream 0).
    fn new(seed: u64) -> Self {
        let stream = |n: u64| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            rng.set_stream(n);
            rng
        };
        Self {
            corrupt: stream(1),
            drop: stream(2),
            truncate: stream(3),
            garbage: stream(4),
            reorder: stream(5),
        }
    }
}

/// The simulated SLCAN adapter's state.
#[derive(Debug, Clone)]
struct Adapter {
    open: bool,
    /// `None`: custom bit timing (`s` command).
    bitrate: Option<Bitrate>,
    timestamps: bool,
    line: Vec<u8>,
    overflow: bool,
}

/// A rate change waiting for the next sample: the new rate and its simulation.
#[derive(Debug, Clone)]
struct PendingRate {
    fs_hz: u16,
    sim: Simulation,
}

/// The simulated board's byte stream. See the [module docs](self).
#[derive(Debug, Clone)]
pub struct BoardWire {
    config: MockConfig,
    sim: Simulation,
    link: Link,
    faults: Faults,
    rng: FaultRngs,
    fs_hz: u16,
    /// The current rate's first sample is numbered from this one…
    epoch_seq: u64,
    /// …whose board time this is.
    epoch_us: u64,
    next_seq: u64,
    last_time_us: u64,
    pending: Option<PendingRate>,
    next_heartbeat_us: u64,
    synced: bool,
    disconnected: bool,
    streaming: bool,
    commands: UartDecoder,
    adapter: Adapter,
    can: CanEncoder,
    error_count: u8,
    scratch: Vec<u8>,
    stats: WireStats,
}

impl BoardWire {
    /// A board running `config` (validated as by [`Simulation::new`]) on
    /// `link` with `faults`. The UART streams from the start; the SLCAN
    /// adapter starts closed.
    pub fn new(config: &MockConfig, link: Link, faults: Faults) -> Result<Self, WireError> {
        faults.validate()?;
        let sim = Simulation::new(config)?;
        let fs_hz = sim.fs_hz() as u16;
        let can = CanEncoder::new(CanLayout::acc8r()?);
        Ok(Self {
            config: config.clone(),
            sim,
            link,
            faults,
            rng: FaultRngs::new(config.seed),
            fs_hz,
            epoch_seq: 0,
            epoch_us: 0,
            next_seq: 0,
            last_time_us: 0,
            pending: None,
            next_heartbeat_us: 0,
            synced: false,
            disconnected: false,
            streaming: true,
            commands: UartDecoder::at_packet_boundary(),
            adapter: Adapter {
                open: false,
                bitrate: Some(Bitrate::S8),
                timestamps: false,
                line: Vec::with_capacity(MAX_SLCAN_COMMAND_LEN),
                overflow: false,
            },
            can,
            error_count: 0,
            scratch: Vec::with_capacity(64),
            stats: WireStats::default(),
        })
    }

    /// The link.
    pub fn link(&self) -> Link {
        self.link
    }

    /// The faults in force.
    pub fn faults(&self) -> &Faults {
        &self.faults
    }

    /// Changes the faults from the next sample on (the generators run on, so
    /// the run still reproduces). Refused, leaving them as they were, if out
    /// of range.
    pub fn set_faults(&mut self, faults: Faults) -> Result<(), WireError> {
        faults.validate()?;
        self.faults = faults;
        Ok(())
    }

    /// Opens or closes the simulated SLCAN adapter's channel, as `O` / `C`
    /// would but without a reply (to start a run with the channel open). No
    /// effect on the UART.
    pub fn set_channel_open(&mut self, open: bool) {
        self.adapter.open = open;
    }

    /// True while the SLCAN adapter's channel is open.
    pub fn is_channel_open(&self) -> bool {
        self.adapter.open
    }

    /// True while the UART streams (not stopped by STOP).
    pub fn is_streaming(&self) -> bool {
        self.streaming
    }

    /// True once the board has disconnected (`disconnect_after_s`).
    pub fn is_disconnected(&self) -> bool {
        self.disconnected
    }

    /// The sample rate in force, Hz (a SET_RATE shows here from the next sample).
    pub fn fs_hz(&self) -> u16 {
        self.fs_hz
    }

    /// Sequence number of the next sample.
    pub fn next_seq(&self) -> u64 {
        self.next_seq
    }

    /// Board time of the next sample, µs: when it is due, counted from the
    /// first sample.
    pub fn next_board_time_us(&self) -> u64 {
        match &self.pending {
            Some(p) if self.next_seq > 0 => self.last_time_us + offset_us(1, f64::from(p.fs_hz)),
            _ => self.epoch_us + offset_us(self.next_seq - self.epoch_seq, f64::from(self.fs_hz)),
        }
    }

    /// The STATUS the board sends now.
    pub fn status(&self) -> BoardStatus {
        BoardStatus {
            fw_major: MOCK_FIRMWARE.0,
            fw_minor: MOCK_FIRMWARE.1,
            fs_hz: self.fs_hz,
            state: 1,
            error_count: self.error_count,
        }
    }

    /// The simulation producing the samples (rebuilt at each rate change).
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    /// What the board did so far.
    pub fn stats(&self) -> &WireStats {
        &self.stats
    }

    /// What the decoder of the host's UART bytes counted (garbage, bad CRCs…).
    pub fn command_stats(&self) -> &DecodeStats {
        self.commands.stats()
    }

    /// Takes the next sample and appends what the link carries for it to
    /// `out`: STATUS (and TIME) when due, the sample's frames, with the faults
    /// applied. `None`, with nothing appended, once the board has disconnected.
    pub fn next_sample(&mut self, out: &mut Vec<u8>) -> Option<Tick> {
        if self.disconnected {
            return None;
        }
        let t_us = self.next_board_time_us();
        if let Some(d) = self.faults.disconnect_after_s {
            if t_us as f64 >= d * 1e6 {
                self.disconnected = true;
                return None;
            }
        }
        self.apply_pending_rate();
        let (mut sample, truth) = self.sim.next_sample();
        sample.seq = self.next_seq;
        sample.board_time_us = t_us;
        self.next_seq += 1;
        self.last_time_us = t_us;
        self.stats.samples += 1;

        let heartbeat = t_us >= self.next_heartbeat_us;
        if heartbeat {
            self.next_heartbeat_us = (t_us / US_PER_S + 1) * US_PER_S;
        }
        let sent = self.carrying();
        let start = out.len();
        let mut damaged = false;
        if sent {
            if !self.synced {
                out.push(self.link.delimiter());
                self.synced = true;
            }
            self.maybe_garbage(out);
            match self.link {
                Link::Uart => {
                    if heartbeat {
                        let mut pkt = std::mem::take(&mut self.scratch);
                        pkt.clear();
                        uart::encode_status(&self.status(), &mut pkt);
                        self.put_frame(&pkt, out);
                        self.scratch = pkt;
                        self.stats.status_sent += 1;
                    }
                    let mut pkt = std::mem::take(&mut self.scratch);
                    pkt.clear();
                    uart::encode_sample(&sample, &mut pkt);
                    damaged = self.put_frame(&pkt, out);
                    self.scratch = pkt;
                }
                Link::Slcan => damaged = self.put_can_sample(&sample, heartbeat, out),
            }
            self.stats.samples_sent += 1;
            if damaged {
                self.stats.faults.damaged_samples += 1;
            }
        }
        self.stats.bytes += (out.len() - start) as u64;
        Some(Tick {
            sample,
            truth,
            sent,
            damaged,
        })
    }

    /// Takes bytes the host sent. UART: START, STOP and SET_RATE packets are
    /// carried out (SET_RATE at the next sample). SLCAN: each CR-ended command
    /// is answered in `out`. Never fails: bad input is counted.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        if self.disconnected {
            return;
        }
        let start = out.len();
        match self.link {
            Link::Uart => {
                let mut packets = Vec::new();
                self.commands.push(bytes, &mut |e| match e {
                    UartEvent::Command(c) => packets.push(Some(c)),
                    UartEvent::Problem(_) => {}
                    _ => packets.push(None),
                });
                for p in packets {
                    match p {
                        Some(c) => self.command(c),
                        None => self.stats.ignored_packets += 1,
                    }
                }
            }
            Link::Slcan => {
                for &b in bytes {
                    self.adapter_byte(b, out);
                }
            }
        }
        self.stats.bytes += (out.len() - start) as u64;
    }

    /// True when the link carries the board's frames now.
    fn carrying(&self) -> bool {
        match self.link {
            Link::Uart => self.streaming,
            Link::Slcan => self.adapter.open && self.adapter.bitrate == Some(Bitrate::S8),
        }
    }

    fn command(&mut self, command: Command) {
        match command {
            Command::Start => self.streaming = true,
            Command::Stop => self.streaming = false,
            Command::SetRate { fs_hz } => {
                if fs_hz == self.fs_hz {
                    self.pending = None;
                } else if !(MIN_RATE_HZ..=MAX_RATE_HZ).contains(&fs_hz) {
                    return self.reject_rate();
                } else {
                    let mut config = self.config.clone();
                    config.fs_hz = f64::from(fs_hz);
                    match Simulation::new(&config) {
                        Ok(sim) => self.pending = Some(PendingRate { fs_hz, sim }),
                        Err(_) => return self.reject_rate(),
                    }
                }
            }
        }
        self.stats.commands += 1;
    }

    fn reject_rate(&mut self) {
        self.stats.rejected_commands += 1;
        self.error_count = self.error_count.wrapping_add(1);
    }

    /// Switches to a pending rate: the new simulation is run, unsent, up to
    /// the board time of the sample about to be taken.
    fn apply_pending_rate(&mut self) {
        let Some(PendingRate { fs_hz, mut sim }) = self.pending.take() else {
            return;
        };
        let t_us = self.next_board_time_us_at(fs_hz);
        let skip = (t_us as f64 * 1e-6 * f64::from(fs_hz)).round() as u64;
        for _ in 0..skip {
            sim.next_sample();
        }
        if self.next_seq > 0 {
            self.epoch_seq = self.next_seq - 1;
            self.epoch_us = self.last_time_us;
        }
        self.sim = sim;
        self.fs_hz = fs_hz;
        self.config.fs_hz = f64::from(fs_hz);
        self.stats.rate_changes += 1;
    }

    fn next_board_time_us_at(&self, fs_hz: u16) -> u64 {
        if self.next_seq == 0 {
            0
        } else {
            self.last_time_us + offset_us(1, f64::from(fs_hz))
        }
    }

    /// STATUS and TIME (when due) and the sample's ACC frames, as SLCAN lines.
    /// True when a fault hit an ACC frame.
    fn put_can_sample(&mut self, sample: &RawSample, heartbeat: bool, out: &mut Vec<u8>) -> bool {
        let ts = self
            .adapter
            .timestamps
            .then_some(((sample.board_time_us / 1000) % 60_000) as u16);
        if heartbeat {
            if let Ok(status) = self.can.encode_status(&self.status()) {
                self.put_can_frame(&status, ts, out);
                self.stats.status_sent += 1;
            }
            let time = self.can.encode_time(sample.seq, sample.board_time_us);
            self.put_can_frame(&time, ts, out);
            self.stats.time_sent += 1;
        }
        let Ok(frames) = self.can.encode_sample(sample) else {
            return false;
        };
        let mut order = [0usize, 1, 2];
        if self.faults.reorder_frames {
            for i in (1..order.len()).rev() {
                let j = self.rng.reorder.random_range(0..=i);
                order.swap(i, j);
            }
            if order != [0, 1, 2] {
                self.stats.faults.reordered_samples += 1;
            }
        }
        let mut damaged = false;
        for i in order {
            damaged |= self.put_can_frame(&frames[i], ts, out);
        }
        damaged
    }

    fn put_can_frame(&mut self, frame: &CanFrame, ts: Option<u16>, out: &mut Vec<u8>) -> bool {
        let mut line = std::mem::take(&mut self.scratch);
        line.clear();
        let damaged = match slcan::encode_frame(frame, ts, &mut line) {
            Ok(()) => self.put_frame(&line, out),
            Err(_) => false,
        };
        self.scratch = line;
        damaged
    }

    /// Appends one encoded frame (delimiter last) with drop, truncation and
    /// corruption applied. True when a fault hit it.
    fn put_frame(&mut self, encoded: &[u8], out: &mut Vec<u8>) -> bool {
        let Some((&delimiter, body)) = encoded.split_last() else {
            return false;
        };
        let f = self.faults;
        let drop = f.drop_frame_prob > 0.0 && self.rng.drop.random_bool(f.drop_frame_prob);
        let cut = if f.truncate_prob > 0.0
            && self.rng.truncate.random_bool(f.truncate_prob)
            && body.len() >= 2
        {
            Some(self.rng.truncate.random_range(1..body.len()))
        } else {
            None
        };
        if drop {
            self.stats.faults.dropped_frames += 1;
            return true;
        }
        let body = match cut {
            Some(n) => {
                self.stats.faults.truncated_frames += 1;
                &body[..n]
            }
            None => body,
        };
        let start = out.len();
        out.extend_from_slice(body);
        out.push(delimiter);
        let mut corrupted = false;
        if f.corrupt_byte_prob > 0.0 {
            let rng = &mut self.rng.corrupt;
            for b in &mut out[start..] {
                if rng.random_bool(f.corrupt_byte_prob) {
                    *b = match self.link {
                        Link::Uart => *b ^ rng.random_range(1..=255u8),
                        Link::Slcan => pick_byte(rng, is_slcan_noise, u16::from(*b)),
                    };
                    self.stats.faults.corrupted_bytes += 1;
                    corrupted = true;
                }
            }
        }
        if corrupted {
            self.stats.faults.corrupted_frames += 1;
        }
        cut.is_some() || corrupted
    }

    /// A garbage burst and its delimiter, with probability `garbage_prob`.
    fn maybe_garbage(&mut self, out: &mut Vec<u8>) {
        let p = self.faults.garbage_prob;
        if !(p > 0.0 && self.rng.garbage.random_bool(p)) {
            return;
        }
        let rng = &mut self.rng.garbage;
        let n = rng.random_range(1..=MAX_GARBAGE_LEN);
        let start = out.len();
        match self.link {
            Link::Uart => {
                for _ in 0..n {
                    out.push(rng.random_range(1..=255u8));
                }
                if is_valid_uart_frame(&out[start..]) {
                    out[start] = 0xFF; // a COBS code running past the end
                }
            }
            Link::Slcan => {
                out.push(pick_byte(rng, is_slcan_garbage_head, 0x100));
                for _ in 1..n {
                    out.push(pick_byte(rng, is_slcan_garbage_byte, 0x100));
                }
            }
        }
        out.push(self.link.delimiter());
        self.stats.faults.garbage_bursts += 1;
        self.stats.faults.garbage_bytes += n as u64;
    }

    fn adapter_byte(&mut self, b: u8, out: &mut Vec<u8>) {
        match b {
            b'\r' => {
                let line = std::mem::take(&mut self.adapter.line);
                if std::mem::take(&mut self.adapter.overflow) {
                    self.refuse(out);
                } else {
                    self.adapter_command(&line, out);
                }
                self.adapter.line = line;
                self.adapter.line.clear();
            }
            b'\n' => {}
            _ if self.adapter.line.len() < MAX_SLCAN_COMMAND_LEN => self.adapter.line.push(b),
            _ => self.adapter.overflow = true,
        }
    }

    fn refuse(&mut self, out: &mut Vec<u8>) {
        out.push(SLCAN_BELL);
        self.stats.rejected_commands += 1;
    }

    fn accept(&mut self, reply: &[u8], out: &mut Vec<u8>) {
        out.extend_from_slice(reply);
        out.push(b'\r');
        self.stats.commands += 1;
    }

    fn adapter_command(&mut self, line: &[u8], out: &mut Vec<u8>) {
        let open = self.adapter.open;
        let hex = |s: &[u8]| s.iter().all(u8::is_ascii_hexdigit);
        match line {
            [] => self.accept(b"", out),
            [b'C'] => {
                self.adapter.open = false;
                self.accept(b"", out);
            }
            [b'O' | b'L'] if !open => {
                self.adapter.open = true;
                self.accept(b"", out);
            }
            [b'S', d @ b'0'..=b'8'] if !open => {
                self.adapter.bitrate = bitrate_for_digit(*d - b'0');
                self.accept(b"", out);
            }
            [b's', rest @ ..] if !open && rest.len() == 4 && hex(rest) => {
                self.adapter.bitrate = None;
                self.accept(b"", out);
            }
            [b'Z', d @ (b'0' | b'1')] => {
                self.adapter.timestamps = *d == b'1';
                self.accept(b"", out);
            }
            [b'V'] => self.accept(SLCAN_VERSION_REPLY, out),
            [b'N'] => self.accept(SLCAN_SERIAL_REPLY, out),
            [b'F'] if open => self.accept(b"F00", out),
            [b'M' | b'm', rest @ ..] if rest.len() == 8 && hex(rest) => self.accept(b"", out),
            [b'U', b'0'..=b'9'] => self.accept(b"", out),
            [b't' | b'T' | b'r' | b'R', ..] if open => match parse_host_frame(line) {
                Some(frame) if frame.extended => self.accept(b"Z", out),
                Some(_) => self.accept(b"z", out),
                None => self.refuse(out),
            },
            _ => self.refuse(out),
        }
    }
}

/// `round(n / fs · 10⁶)`, as the [`Simulation`] computes board time.
fn offset_us(n: u64, fs_hz: f64) -> u64 {
    ((n as f64 / fs_hz) * 1e6).round() as u64
}

fn bitrate_for_digit(d: u8) -> Option<Bitrate> {
    Some(match d {
        0 => Bitrate::S0,
        1 => Bitrate::S1,
        2 => Bitrate::S2,
        3 => Bitrate::S3,
        4 => Bitrate::S4,
        5 => Bitrate::S5,
        6 => Bitrate::S6,
        7 => Bitrate::S7,
        8 => Bitrate::S8,
        _ => return None,
    })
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
    decoder.push(line, &mut on);
    decoder.push(b"\r", &mut on);
    frame
}

/// True when `encoded` (no delimiter) is a COBS frame holding a packet with a
/// valid CRC.
fn is_valid_uart_frame(encoded: &[u8]) -> bool {
    let mut buf = [0u8; MAX_GARBAGE_LEN + 1];
    match cobs::decode(encoded, &mut buf) {
        Ok(n) if n >= 3 => {
            crc16_ccitt_false(&buf[..n - 2]) == u16::from_le_bytes([buf[n - 2], buf[n - 1]])
        }
        _ => false,
    }
}

/// A byte that replaces an SLCAN byte: no hex digit, CR, LF or BELL.
fn is_slcan_noise(b: u8) -> bool {
    !b.is_ascii_hexdigit() && is_slcan_garbage_byte(b)
}

/// Any byte of an SLCAN garbage burst: no CR, LF or BELL.
fn is_slcan_garbage_byte(b: u8) -> bool {
    !matches!(b, b'\r' | b'\n' | SLCAN_BELL)
}

/// The first byte of an SLCAN garbage burst: a control or non-ASCII byte, so
/// the line is never a frame or a reply.
fn is_slcan_garbage_head(b: u8) -> bool {
    is_slcan_garbage_byte(b) && !(0x20..=0x7E).contains(&b)
}

/// A uniformly drawn byte satisfying `allowed`, other than `except` (pass a
/// value above 0xFF to exclude none).
fn pick_byte(rng: &mut ChaCha8Rng, allowed: fn(u8) -> bool, except: u16) -> u8 {
    let ok = |b: &u8| allowed(*b) && u16::from(*b) != except;
    let n = (0..=255u8).filter(ok).count();
    if n == 0 {
        return 0;
    }
    let i = rng.random_range(0..n);
    (0..=255u8).filter(ok).nth(i).unwrap_or(0)
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::mock::Scenario;
    use crate::proto::can::{BoardTimeSource, CanDecoder, CanEvent};
    use crate::proto::stats::ProblemKind::{self, *};
    use std::collections::BTreeMap;

    fn config() -> MockConfig {
        MockConfig::new(Scenario::parse("free-swing").unwrap())
    }

    fn clean_samples(config: &MockConfig, n: usize) -> Vec<RawSample> {
        let mut sim = Simulation::new(config).unwrap();
        (0..n).map(|_| sim.next_sample().0).collect()
    }

    /// Runs 5 clean samples, `n` with `faults`, then 5 clean ones again (so
    /// every loss lies between two good samples and shows as a gap).
    fn run(wire: &mut BoardWire, faults: Faults, n: usize) -> (Vec<u8>, Vec<Tick>) {
        let mut bytes = Vec::new();
        let mut ticks = Vec::new();
        for (f, n) in [(Faults::none(), 5), (faults, n), (Faults::none(), 5)] {
            wire.set_faults(f).unwrap();
            for _ in 0..n {
                ticks.extend(wire.next_sample(&mut bytes));
            }
        }
        (bytes, ticks)
    }

    /// What the proto decoders made of a stream.
    #[derive(Debug, Default)]
    struct Decoded {
        samples: Vec<RawSample>,
        /// Each STATUS with the number of samples decoded before it.
        statuses: Vec<(usize, BoardStatus)>,
        times: Vec<(u64, u64)>,
        time_sources: Vec<BoardTimeSource>,
        replies: Vec<String>,
        uart: Option<DecodeStats>,
        slcan: Option<DecodeStats>,
        can: Option<DecodeStats>,
    }

    impl Decoded {
        /// Problem occurrences of these kinds, all decoders together.
        fn events(&self, kinds: &[ProblemKind]) -> u64 {
            [&self.uart, &self.slcan, &self.can]
                .into_iter()
                .flatten()
                .map(|s| kinds.iter().map(|&k| s.get(k).events).sum::<u64>())
                .sum()
        }

        /// Samples the sample decoder (UART or CAN) counted as lost.
        fn lost(&self) -> u64 {
            self.uart
                .as_ref()
                .or(self.can.as_ref())
                .map_or(0, DecodeStats::lost_samples)
        }

        fn all_clean(&self) -> bool {
            [&self.uart, &self.slcan, &self.can]
                .into_iter()
                .flatten()
                .all(DecodeStats::is_clean)
        }
    }

    fn decode_uart(bytes: &[u8]) -> Decoded {
        let (events, stats) = uart::decode_all(bytes);
        let mut d = Decoded::default();
        for e in events {
            match e {
                UartEvent::Sample(s) => d.samples.push(s),
                UartEvent::Status(s) => d.statuses.push((d.samples.len(), s)),
                _ => {}
            }
        }
        d.uart = Some(stats);
        d
    }

    fn on_can(e: CanEvent, d: &mut Decoded) {
        match e {
            CanEvent::Sample(s) => {
                d.samples.push(s.raw);
                d.time_sources.push(s.board_time);
            }
            CanEvent::Status(s) => d.statuses.push((d.samples.len(), s)),
            CanEvent::BoardTime {
                seq, board_time_us, ..
            } => d.times.push((seq, board_time_us)),
            _ => {}
        }
    }

    /// SLCAN lines through proto's SLCAN decoder, frames through its CAN decoder.
    fn decode_slcan(bytes: &[u8]) -> Decoded {
        let (events, slcan_stats) = slcan::decode_all(bytes);
        let mut can = CanDecoder::with_defaults(CanLayout::acc8r().unwrap());
        let mut d = Decoded::default();
        let mut got = Vec::new();
        for e in events {
            match e {
                SlcanEvent::Frame { frame, .. } => can.push(&frame, None, &mut |e| got.push(e)),
                SlcanEvent::Reply(r) => d.replies.push(r.as_str().to_owned()),
                _ => {}
            }
        }
        can.finish(&mut |e| got.push(e));
        for e in got {
            on_can(e, &mut d);
        }
        d.slcan = Some(slcan_stats);
        d.can = Some(*can.stats());
        d
    }

    /// An SLCAN board whose adapter the host has opened.
    fn slcan_wire(config: &MockConfig) -> BoardWire {
        let mut wire = BoardWire::new(config, Link::Slcan, Faults::none()).unwrap();
        let mut replies = Vec::new();
        wire.receive(b"C\rS8\rO\r", &mut replies);
        assert_eq!(replies, b"\r\r\r");
        wire
    }

    /// Every decoded sample equals the board's sample with its `seq` and was
    /// sent undamaged; none comes twice. Returns them by seq.
    fn check_no_wrong_sample(d: &Decoded, ticks: &[Tick]) -> BTreeMap<u64, RawSample> {
        let by_seq: BTreeMap<u64, &Tick> = ticks.iter().map(|t| (t.sample.seq, t)).collect();
        let mut got = BTreeMap::new();
        for s in &d.samples {
            let t = by_seq
                .get(&s.seq)
                .unwrap_or_else(|| panic!("seq {} never taken", s.seq));
            assert_eq!(*s, t.sample, "wrong sample");
            assert!(
                t.sent && !t.damaged,
                "seq {}: a damaged sample got through",
                s.seq
            );
            assert!(got.insert(s.seq, *s).is_none(), "seq {} twice", s.seq);
        }
        got
    }

    fn faults(f: impl FnOnce(&mut Faults)) -> Faults {
        let mut faults = Faults::none();
        f(&mut faults);
        faults
    }

    #[test]
    fn uart_bytes_decode_to_the_simulation_samples() {
        let config = config();
        let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
        let (bytes, ticks) = run(&mut wire, Faults::none(), 1240);
        let expected = clean_samples(&config, 1250);
        let d = decode_uart(&bytes);
        assert!(d.all_clean(), "{:?}", d.uart);
        assert_eq!(d.samples, expected);
        assert_eq!(ticks.iter().map(|t| t.sample).collect::<Vec<_>>(), expected);
        assert!(ticks.iter().all(|t| t.sent && !t.damaged));
        // STATUS before samples 0, 500 and 1000, at 500 Hz.
        assert_eq!(
            d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
            [0, 500, 1000]
        );
        assert!(d.statuses.iter().all(|(_, s)| *s == wire.status()));
        assert_eq!((wire.status().fs_hz, wire.status().state), (500, 1));
        // One idle delimiter, then 31 bytes per SAMPLE and 11 per STATUS.
        assert_eq!(bytes.len(), 1 + 1250 * 31 + 3 * 11);
        assert_eq!(bytes[0], 0);
        let s = wire.stats();
        assert_eq!((s.samples, s.samples_sent, s.status_sent), (1250, 1250, 3));
        assert_eq!(s.bytes, bytes.len() as u64);
        assert_eq!(s.faults, FaultCounters::default());
        assert_eq!(wire.next_board_time_us(), 2_500_000);
    }

    #[test]
    fn slcan_lines_decode_to_the_simulation_samples() {
        let config = config();
        let mut wire = slcan_wire(&config);
        let (bytes, ticks) = run(&mut wire, Faults::none(), 1240);
        assert!(
            bytes.starts_with(b"\rt12F"),
            "STATUS first: {:?}",
            &bytes[..8]
        );
        let expected = clean_samples(&config, 1250);
        let d = decode_slcan(&bytes);
        assert!(d.all_clean(), "{:?} {:?}", d.slcan, d.can);
        assert_eq!(d.samples, expected);
        assert!(ticks.iter().all(|t| t.sent));
        assert_eq!(
            d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
            [0, 500, 1000]
        );
        assert_eq!(d.times, [(0, 0), (500, 1_000_000), (1000, 2_000_000)]);
        assert_eq!(d.time_sources[0], BoardTimeSource::Measured);
        assert_eq!(d.time_sources[1], BoardTimeSource::Extrapolated);
        assert_eq!(d.time_sources[500], BoardTimeSource::Measured);
        let lines: Vec<&[u8]> = bytes[1..].split(|&b| b == b'\r').take(5).collect();
        // STATUS: fw 1.0, 500 Hz = F4 01, running, no errors.
        assert_eq!(lines[0], b"t12F80100F40101000000");
        // TIME of sample 0: board time 0.
        assert_eq!(
            lines[1],
            b"t1238"
                .iter()
                .chain(&[b'0'; 16])
                .copied()
                .collect::<Vec<_>>()
        );
        let ids: Vec<&[u8]> = lines[2..].iter().map(|l| &l[..5]).collect();
        assert_eq!(ids, [b"t1208", b"t1218", b"t1228"]);
        assert!(lines.iter().all(|l| l.len() == 21));
        let s = wire.stats();
        assert_eq!((s.samples_sent, s.status_sent, s.time_sent), (1250, 3, 3));
        assert_eq!(s.commands, 3);
    }

    #[test]
    fn same_seed_and_faults_give_the_same_bytes() {
        let all = Faults {
            corrupt_byte_prob: 1e-3,
            drop_frame_prob: 0.01,
            reorder_frames: true,
            truncate_prob: 0.01,
            garbage_prob: 0.01,
            disconnect_after_s: None,
        };
        for link in [Link::Uart, Link::Slcan] {
            let bytes = |seed: u64| {
                let config = MockConfig { seed, ..config() };
                let mut wire = BoardWire::new(&config, link, all).unwrap();
                wire.set_channel_open(true);
                let mut out = Vec::new();
                for _ in 0..600 {
                    wire.next_sample(&mut out);
                }
                (out, *wire.stats())
            };
            let (a, sa) = bytes(7);
            let (b, sb) = bytes(7);
            assert_eq!(a, b, "{link}");
            assert_eq!(sa, sb);
            assert!(sa.faults.corrupted_bytes > 0 && sa.faults.garbage_bursts > 0);
            assert_ne!(a, bytes(8).0, "{link}");
        }
    }

    #[test]
    fn stop_halts_and_start_resumes_with_seq_running_on() {
        let config = config();
        let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
        let mut bytes = Vec::new();
        let mut ticks = Vec::new();
        let mut cmd = Vec::new();
        for _ in 0..600 {
            ticks.extend(wire.next_sample(&mut bytes));
        }
        uart::encode_command(&Command::Stop, &mut cmd);
        let mut none = Vec::new();
        wire.receive(&cmd, &mut none);
        assert!(!wire.is_streaming());
        let before = bytes.len();
        for _ in 0..700 {
            ticks.extend(wire.next_sample(&mut bytes));
        }
        assert_eq!(
            bytes.len(),
            before,
            "nothing at all while stopped, STATUS included"
        );
        cmd.clear();
        uart::encode_command(&Command::Start, &mut cmd);
        // Fed byte by byte: the same.
        for b in &cmd {
            wire.receive(std::slice::from_ref(b), &mut none);
        }
        assert!(wire.is_streaming() && none.is_empty());
        for _ in 0..700 {
            ticks.extend(wire.next_sample(&mut bytes));
        }
        let d = decode_uart(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let unsent = ticks.iter().filter(|t| !t.sent).count() as u64;
        assert_eq!(unsent, 700);
        assert_eq!(got.len(), 1300);
        let stats = d.uart.unwrap();
        assert_eq!(stats.count(SeqGap), unsent);
        assert_eq!(stats.get(SeqGap).events, 1);
        assert_eq!(stats.total_events(), 1, "{stats}");
        // The clock ran on: sample 1300 at 2.6 s, the same as a board never stopped.
        assert_eq!(got[&1300].board_time_us, 2_600_000);
        assert_eq!(got[&1300], clean_samples(&config, 1301)[1300]);
        // STATUS at 0 and 1 s, then 3 s (2 s fell in the stop).
        assert_eq!(
            d.statuses.iter().map(|(i, _)| *i).collect::<Vec<_>>(),
            [0, 500, 800]
        );
        assert_eq!(wire.stats().commands, 2);
    }

    #[test]
    fn set_rate_changes_the_sample_spacing_at_the_next_sample() {
        let config = config();
        let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
        let mut bytes = Vec::new();
        let mut ticks = Vec::new();
        for _ in 0..300 {
            ticks.extend(wire.next_sample(&mut bytes));
        }
        let mut cmd = Vec::new();
        uart::encode_command(&Command::SetRate { fs_hz: 1000 }, &mut cmd);
        uart::encode_command(&Command::SetRate { fs_hz: 50 }, &mut cmd); // refused
        let mut none = Vec::new();
        wire.receive(&cmd, &mut none);
        assert_eq!(wire.fs_hz(), 500, "not before the next sample");
        assert_eq!(wire.next_board_time_us(), 598_000 + 1000);
        for _ in 0..1500 {
            ticks.extend(wire.next_sample(&mut bytes));
        }
        assert_eq!(wire.fs_hz(), 1000);
        let times: Vec<u64> = ticks.iter().map(|t| t.sample.board_time_us).collect();
        assert!(times[..300].windows(2).all(|w| w[1] - w[0] == 2000));
        assert!(times[299..].windows(2).all(|w| w[1] - w[0] == 1000));
        assert_eq!(times[300], 599_000);
        assert!(ticks
            .iter()
            .enumerate()
            .all(|(i, t)| t.sample.seq == i as u64));
        // The motion carries on: the sample at 0.599 s is the one a 1000 Hz
        // board (same seed) takes at that instant.
        let fast = clean_samples(
            &MockConfig {
                fs_hz: 1000.0,
                ..config.clone()
            },
            700,
        );
        assert_eq!(ticks[300].sample.counts, fast[599].counts);
        assert_eq!(ticks[300].sample.resolver, fast[599].resolver);
        let d = decode_uart(&bytes);
        check_no_wrong_sample(&d, &ticks);
        assert!(d.all_clean(), "{:?}", d.uart);
        assert_eq!(d.samples.len(), 1800);
        // STATUS: 500 Hz at 0 s, 1000 Hz from 1 s on, with the refusal counted.
        let st: Vec<(usize, u16, u8)> = d
            .statuses
            .iter()
            .map(|(i, s)| (*i, s.fs_hz, s.error_count))
            .collect();
        assert_eq!(
            st,
            [(0, 500, 0), (300 + 401, 1000, 1), (300 + 1401, 1000, 1)]
        );
        let s = wire.stats();
        assert_eq!((s.commands, s.rejected_commands, s.rate_changes), (1, 1, 1));
        // The rate in force again: nothing to do.
        cmd.clear();
        uart::encode_command(&Command::SetRate { fs_hz: 1000 }, &mut cmd);
        wire.receive(&cmd, &mut none);
        wire.next_sample(&mut bytes);
        assert_eq!(wire.stats().rate_changes, 1);
    }

    #[test]
    fn set_rate_before_the_first_sample() {
        let config = config();
        let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
        let mut cmd = Vec::new();
        uart::encode_command(&Command::SetRate { fs_hz: 200 }, &mut cmd);
        wire.receive(&cmd, &mut Vec::new());
        assert_eq!(wire.next_board_time_us(), 0);
        let mut bytes = Vec::new();
        let ticks: Vec<Tick> = (0..400)
            .filter_map(|_| wire.next_sample(&mut bytes))
            .collect();
        let slow = clean_samples(
            &MockConfig {
                fs_hz: 200.0,
                ..config
            },
            400,
        );
        assert_eq!(ticks.iter().map(|t| t.sample).collect::<Vec<_>>(), slow);
        let d = decode_uart(&bytes);
        assert_eq!(d.samples, slow);
        assert_eq!(d.statuses[0].1.fs_hz, 200);
    }

    #[test]
    fn uart_drops_show_as_lost_samples() {
        let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
        let (bytes, ticks) = run(&mut wire, faults(|f| f.drop_frame_prob = 0.02), 3000);
        let d = decode_uart(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.dropped_frames > 30, "{f:?}");
        let stats = d.uart.unwrap();
        assert_eq!(stats.count(SeqGap), f.damaged_samples);
        assert_eq!(stats.lost_samples(), f.damaged_samples);
        assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
        // A dropped STATUS costs no sample.
        let statuses_dropped = f.dropped_frames - f.damaged_samples;
        assert_eq!(d.statuses.len() as u64, 7 - statuses_dropped);
    }

    #[test]
    fn uart_truncation_is_counted() {
        let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
        let (bytes, ticks) = run(&mut wire, faults(|f| f.truncate_prob = 0.02), 3000);
        let d = decode_uart(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.truncated_frames > 30, "{f:?}");
        assert_eq!(
            d.events(&[CobsError, Truncated, CrcMismatch, BadLength]),
            f.truncated_frames,
            "{:?}",
            d.uart
        );
        assert_eq!(d.lost(), f.damaged_samples);
        assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
    }

    #[test]
    fn uart_garbage_is_counted_and_costs_no_sample() {
        let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
        let (bytes, ticks) = run(&mut wire, faults(|f| f.garbage_prob = 0.05), 3000);
        let d = decode_uart(&bytes);
        check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.garbage_bursts > 100, "{f:?}");
        assert_eq!(
            d.events(&[CobsError, Truncated, CrcMismatch]),
            f.garbage_bursts
        );
        let stats = d.uart.unwrap();
        assert_eq!(stats.total_events(), f.garbage_bursts, "{stats}");
        assert_eq!(d.samples.len(), 3010);
    }

    #[test]
    fn uart_corruption_is_caught() {
        let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
        let (bytes, ticks) = run(&mut wire, faults(|f| f.corrupt_byte_prob = 5e-4), 5000);
        let d = decode_uart(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.corrupted_frames > 30, "{f:?}");
        let framing = d.events(&[CobsError, Truncated, CrcMismatch, Oversize, BadLength]);
        assert!(framing >= f.corrupted_frames / 2, "{framing} for {f:?}");
        // Every loss is counted; a lost delimiter can take the next packet along.
        assert_eq!(got.len() as u64 + d.lost(), 5010);
        assert!(d.lost() >= f.damaged_samples, "{f:?} {:?}", d.uart);
        assert!(d.lost() <= 2 * f.corrupted_frames, "{f:?} {:?}", d.uart);
    }

    #[test]
    fn reordering_is_legal_and_costs_nothing() {
        let config = config();
        let reorder = faults(|f| f.reorder_frames = true);
        let mut wire = slcan_wire(&config);
        let (bytes, _) = run(&mut wire, reorder, 1000);
        let d = decode_slcan(&bytes);
        assert!(d.all_clean(), "{:?}", d.can);
        assert_eq!(d.samples, clean_samples(&config, 1010));
        // 5 of the 6 orders move something.
        let n = wire.stats().faults.reordered_samples;
        assert!((760..=900).contains(&n), "{n}");
        // The UART has nothing to reorder.
        let mut uart_wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
        run(&mut uart_wire, reorder, 100);
        assert_eq!(uart_wire.stats().faults.reordered_samples, 0);
    }

    #[test]
    fn slcan_drops_show_as_lost_samples() {
        let mut wire = slcan_wire(&config());
        let (bytes, ticks) = run(&mut wire, faults(|f| f.drop_frame_prob = 0.01), 3000);
        let d = decode_slcan(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.dropped_frames > 50, "{f:?}");
        assert_eq!(d.lost(), f.damaged_samples, "{:?}", d.can);
        assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
        assert!(d.slcan.unwrap().is_clean());
    }

    #[test]
    fn slcan_truncation_is_counted() {
        let mut wire = slcan_wire(&config());
        let (bytes, ticks) = run(&mut wire, faults(|f| f.truncate_prob = 0.01), 3000);
        let d = decode_slcan(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.truncated_frames > 50, "{f:?}");
        assert_eq!(d.events(&[BadLine, BadLength]), f.truncated_frames);
        assert_eq!(d.lost(), f.damaged_samples);
        assert_eq!(got.len() as u64 + f.damaged_samples, 3010);
    }

    #[test]
    fn slcan_garbage_is_counted_and_costs_no_sample() {
        let mut wire = slcan_wire(&config());
        let (bytes, ticks) = run(&mut wire, faults(|f| f.garbage_prob = 0.05), 3000);
        let d = decode_slcan(&bytes);
        check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.garbage_bursts > 100, "{f:?}");
        assert_eq!(d.events(&[BadLine]), f.garbage_bursts);
        assert_eq!(d.slcan.unwrap().total_events(), f.garbage_bursts);
        assert!(d.can.unwrap().is_clean());
        assert!(d.replies.is_empty());
        assert_eq!(d.samples.len(), 3010);
    }

    #[test]
    fn slcan_corruption_is_caught() {
        let mut wire = slcan_wire(&config());
        let (bytes, ticks) = run(&mut wire, faults(|f| f.corrupt_byte_prob = 5e-4), 3000);
        let d = decode_slcan(&bytes);
        let got = check_no_wrong_sample(&d, &ticks);
        let f = wire.stats().faults;
        assert!(f.corrupted_frames > 30, "{f:?}");
        let seen = d.events(&[BadLine, BadLength, BadDlc, Oversize]) + d.replies.len() as u64;
        assert!(seen >= f.corrupted_frames / 2, "{seen} for {f:?}");
        assert_eq!(got.len() as u64 + d.lost(), 3010);
        assert!(d.lost() >= f.damaged_samples, "{f:?} {:?}", d.can);
        assert!(d.lost() <= 2 * f.corrupted_frames, "{f:?} {:?}", d.can);
    }

    #[test]
    fn all_faults_together_never_yield_a_wrong_sample() {
        let all = Faults {
            corrupt_byte_prob: 2e-3,
            drop_frame_prob: 0.02,
            reorder_frames: true,
            truncate_prob: 0.02,
            garbage_prob: 0.05,
            disconnect_after_s: None,
        };
        for seed in 0..3 {
            let config = MockConfig { seed, ..config() };
            let mut wire = BoardWire::new(&config, Link::Uart, Faults::none()).unwrap();
            let (bytes, ticks) = run(&mut wire, all, 4000);
            let d = decode_uart(&bytes);
            let got = check_no_wrong_sample(&d, &ticks);
            assert_eq!(got.len() as u64 + d.lost(), 4010);
            assert!(got.len() > 3000, "{}", got.len());
            let mut wire = slcan_wire(&config);
            let (bytes, ticks) = run(&mut wire, all, 4000);
            let d = decode_slcan(&bytes);
            let got = check_no_wrong_sample(&d, &ticks);
            assert_eq!(got.len() as u64 + d.lost(), 4010);
            assert!(got.len() > 2500, "{}", got.len());
        }
    }

    #[test]
    fn disconnect_ends_the_stream() {
        let faults = faults(|f| f.disconnect_after_s = Some(1.5));
        let mut wire = BoardWire::new(&config(), Link::Uart, faults).unwrap();
        let mut bytes = Vec::new();
        let n = (0..2000)
            .map_while(|_| wire.next_sample(&mut bytes))
            .count();
        assert_eq!(n, 750);
        assert!(wire.is_disconnected());
        let len = bytes.len();
        assert!(wire.next_sample(&mut bytes).is_none());
        let mut cmd = Vec::new();
        uart::encode_command(&Command::Stop, &mut cmd);
        wire.receive(&cmd, &mut bytes);
        assert_eq!(bytes.len(), len);
        assert!(wire.is_streaming(), "input ignored once gone");
        assert_eq!(decode_uart(&bytes).samples.len(), 750);
    }

    #[test]
    fn slcan_adapter_commands() {
        let config = config();
        let mut wire = BoardWire::new(&config, Link::Slcan, Faults::none()).unwrap();
        let mut out = Vec::new();
        // Closed after power-up: samples are taken, nothing is sent.
        for _ in 0..10 {
            assert!(!wire.next_sample(&mut out).unwrap().sent);
        }
        assert!(out.is_empty());
        let ask = |wire: &mut BoardWire, cmd: &[u8]| {
            let mut out = Vec::new();
            wire.receive(cmd, &mut out);
            out
        };
        assert_eq!(ask(&mut wire, b"\r\r"), b"\r\r");
        assert_eq!(ask(&mut wire, b"V\r"), b"V1010\r");
        assert_eq!(ask(&mut wire, b"N\r"), b"NA8R0\r");
        assert_eq!(ask(&mut wire, b"F\r"), [SLCAN_BELL], "closed");
        assert_eq!(ask(&mut wire, b"X\r"), [SLCAN_BELL]);
        assert_eq!(ask(&mut wire, b"S9\r"), [SLCAN_BELL]);
        assert_eq!(ask(&mut wire, b"t1400\r"), [SLCAN_BELL], "closed");
        assert_eq!(ask(&mut wire, &[b'M'; 40]), b"");
        assert_eq!(ask(&mut wire, b"\r"), [SLCAN_BELL], "too long");
        // Wrong bit rate: open, but nothing arrives.
        assert_eq!(ask(&mut wire, b"C\r\nS4\r\nO\r\n"), b"\r\r\r");
        assert!(wire.is_channel_open());
        assert!(!wire.next_sample(&mut out).unwrap().sent);
        assert!(out.is_empty());
        assert_eq!(ask(&mut wire, b"O\r"), [SLCAN_BELL], "already open");
        assert_eq!(ask(&mut wire, b"S8\r"), [SLCAN_BELL], "open");
        assert_eq!(ask(&mut wire, b"F\r"), b"F00\r");
        assert_eq!(ask(&mut wire, b"t14021122\r"), b"z\r");
        assert_eq!(ask(&mut wire, b"T000001400\r"), b"Z\r");
        assert_eq!(ask(&mut wire, b"t14\r"), [SLCAN_BELL]);
        // Custom bit timing receives nothing either.
        assert_eq!(ask(&mut wire, b"C\rs031C\rO\r"), b"\r\r\r");
        assert!(!wire.next_sample(&mut out).unwrap().sent);
        // 1 Mbit/s with timestamps.
        assert_eq!(ask(&mut wire, b"C\rS8\rZ1\rO\r"), b"\r\r\r\r");
        let tick = wire.next_sample(&mut out).unwrap();
        assert!(tick.sent);
        assert_eq!(tick.sample.seq, 12);
        let (events, stats) = slcan::decode_all(&out);
        assert!(stats.is_clean(), "{stats}");
        let ts: Vec<Option<u16>> = events
            .iter()
            .filter_map(|e| match e {
                SlcanEvent::Frame { timestamp_ms, .. } => Some(*timestamp_ms),
                _ => None,
            })
            .collect();
        assert_eq!(ts, [Some(24); 3], "board time 24 ms; no heartbeat due");
        assert_eq!(ask(&mut wire, b"C\r"), b"\r");
        assert_eq!(
            ask(&mut wire, b"C\r"),
            b"\r",
            "closing a closed channel is fine"
        );
        assert_eq!(wire.stats().rejected_commands, 8);
    }

    #[test]
    fn host_garbage_is_harmless() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for link in [Link::Uart, Link::Slcan] {
            let mut wire = BoardWire::new(&config(), link, Faults::none()).unwrap();
            let mut out = Vec::new();
            for _ in 0..200 {
                let n = rng.random_range(0..64);
                let junk: Vec<u8> = (0..n).map(|_| rng.random()).collect();
                wire.receive(&junk, &mut out);
                wire.next_sample(&mut out);
            }
            assert_eq!(wire.stats().samples, 200);
        }
        // UART: garbage, a MOTOR_CMD and a board → host packet: counted, not obeyed.
        let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
        let mut input = vec![0x55, 0x13, 0x00];
        uart::encode_packet(
            uart::packet_type::MOTOR_CMD,
            &[1, 0, 0, 0, 0, 0],
            &mut input,
        );
        uart::encode_status(&wire.status(), &mut input);
        wire.receive(&input, &mut Vec::new());
        assert!(wire.is_streaming());
        assert_eq!(wire.stats().ignored_packets, 2);
        assert_eq!(wire.command_stats().total_events(), 1);
    }

    #[test]
    fn bad_settings_are_refused() {
        for bad in [
            faults(|f| f.corrupt_byte_prob = -0.1),
            faults(|f| f.drop_frame_prob = 1.5),
            faults(|f| f.garbage_prob = f64::NAN),
            faults(|f| f.disconnect_after_s = Some(f64::INFINITY)),
        ] {
            let err = BoardWire::new(&config(), Link::Uart, bad).unwrap_err();
            assert!(err.to_string().contains("fault"), "{err}");
        }
        let slow = MockConfig {
            fs_hz: 50.0,
            ..config()
        };
        assert!(BoardWire::new(&slow, Link::Uart, Faults::none()).is_err());
        let mut wire = BoardWire::new(&config(), Link::Uart, Faults::none()).unwrap();
        let cut = faults(|f| f.truncate_prob = 1.0);
        assert!(wire.set_faults(cut).is_ok());
        assert!(wire
            .set_faults(Faults {
                truncate_prob: 2.0,
                ..cut
            })
            .is_err());
        assert_eq!(wire.faults().truncate_prob, 1.0);
        assert_eq!(Link::parse("slcan"), Some(Link::Slcan));
        assert_eq!(Link::parse("can"), None);
        assert!(Link::NAMES
            .iter()
            .all(|n| Link::parse(n).map(Link::name) == Some(*n)));
    }
}
