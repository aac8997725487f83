//! The simulated board on the wire, sans-io: [`BoardWire`] turns the
//! [`Simulation`]'s samples into the exact bytes an ACC8-R link carries (or,
//! on CAN, the exact frames), takes the host's bytes back, and injects seeded,
//! counted faults.
//!
//! It does no I/O and keeps no clock of its own: the caller asks for one
//! sample tick at a time and paces the calls against
//! [`BoardWire::next_board_time_us`] (`rig mock-board` writes the bytes to a
//! pseudo-terminal, or sends the frames on a SocketCAN interface, in real
//! time), or runs as fast as it likes. The same configuration, seed, faults
//! and host input give bit-identical bytes and frames.
//!
//! # Stages
//!
//! Each sample tick goes down one pipeline, a module each:
//!
//! | stage | module | does |
//! |-------|--------|------|
//! | board scheduling | `schedule` | takes the sample (seq, board time, truth); says when STATUS and TIME are due; START / STOP / SET_RATE, the streaming state, rate changes |
//! | per-link framing | `framing` | the tick's UART packets (STATUS, SAMPLE) or CAN frames (STATUS, TIME, ACC_A/B/C), in ICD order |
//! | SLCAN adapter | `slcan_adapter` | [`Link::Slcan`] only: a [`SlcanAdapter`]: CAN frames in, the host's lines out; host commands in, replies and frames for the bus out |
//! | fault injection | `faults` | one stage for every unit of transmission (a byte frame with its delimiter, or a CAN frame): drop, truncate, corrupt; garbage, reorder, disconnect |
//!
//! # Pulling ticks
//!
//! [`BoardWire::pull`] is the whole interface for a caller that runs the
//! simulated board through the real decoders in memory: each call takes the
//! next sample tick and returns what the link carried for it
//! ([`WireData::Bytes`] on UART and SLCAN, [`WireData::Frames`] on CAN) with
//! the [`Tick`]: the sample as the board numbered it, its truth
//! ([`PendulumState`]) and the simulation's true time of the tick, to stamp
//! host time with and to match truth to decoded samples by `seq`. What the
//! host sends (START / STOP / SET_RATE packets, SLCAN `C`, `S8`, `O` and
//! frames) goes in through [`BoardWire::push_host`]; replies it causes (the
//! adapter's CR or BELL) come out first in the next pull's bytes. `None` once
//! the board has disconnected.
//!
//! ```
//! use std::collections::BTreeMap;
//!
//! use acc8r_proto::uart::{self, UartDecoder, UartEvent};
//! use acc8r_proto::{Command, RawSample};
//! use sim::wire::{BoardWire, Faults, Link, WireData};
//! use sim::{MockConfig, Scenario, Simulation};
//!
//! let config = MockConfig::new(Scenario::parse("free-swing")?);
//! let mut wire = BoardWire::new(&config, Link::Uart, Faults::none())?;
//! // The host sends START (the UART streams from power-up anyway).
//! let mut start = Vec::new();
//! uart::encode_command(&Command::Start, &mut start);
//! wire.push_host(WireData::Bytes(&start));
//!
//! let mut decoder = UartDecoder::new();
//! let mut decoded: Vec<(f64, RawSample)> = Vec::new();
//! let mut truth_by_seq = BTreeMap::new();
//! for _ in 0..1000 {
//!     let Some(out) = wire.pull() else { break };
//!     // Host time: the simulation's true time of the tick.
//!     let host_time_s = out.tick.true_time_s;
//!     decoder.push(out.data.bytes());
//!     while let Some(e) = decoder.poll() {
//!         if let UartEvent::Sample(s) = e {
//!             decoded.push((host_time_s, s));
//!         }
//!     }
//!     truth_by_seq.insert(out.tick.sample.seq, out.tick.truth);
//! }
//! assert!(decoder.stats().is_clean());
//!
//! // The simulation's own samples come back from the bytes, in order, each
//! // with its true time and, by seq, its truth.
//! let mut sim = Simulation::new(&config)?;
//! assert_eq!(decoded.len(), 1000);
//! for (host_time_s, s) in &decoded {
//!     let (raw, truth) = sim.next_sample();
//!     assert_eq!(*s, raw);
//!     assert_eq!(truth_by_seq[&s.seq], truth);
//!     assert!((host_time_s - s.board_time_us as f64 * 1e-6).abs() < 1e-9);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! [`BoardWire::next_sample`], [`BoardWire::next_frames`] and
//! [`BoardWire::receive`] do the same into buffers of the caller's (what
//! `rig mock-board` uses).
//!
//! # Links
//!
//! * [`Link::Uart`] (ICD section 5): one SAMPLE packet per sample and a STATUS
//!   packet with the first sample at or after each whole second of board time
//!   (STATUS first). The stream opens with one idle 0x00 delimiter so a decoder
//!   is in sync from the first packet. The host's bytes are decoded with
//!   [`UartDecoder`](acc8r_proto::UartDecoder) (from a packet boundary): START
//!   resumes the stream, STOP halts it, SET_RATE changes the rate at the next
//!   sample. MOTOR_CMD goes to the simulated drive in `driven` (see below);
//!   other valid packets (MOTOR_CMD without a drive, board → host types) are
//!   counted and ignored.
//! * [`Link::Slcan`] (ICD section 4 through a Lawicel adapter): per sample,
//!   ACC_A, ACC_B, ACC_C as `tIIILDD…\r` lines; with the first sample at or
//!   after each whole second (the very first sample included) a STATUS frame
//!   and a TIME frame before them. The stream opens with one CR. The
//!   [simulated adapter](SlcanAdapter) answers the host's commands and
//!   forwards frames only while its channel is open at the bus's 1 Mbit/s.
//!   It starts closed, as an adapter does after power-up, unless
//!   [`BoardWire::set_channel_open`] says otherwise. Of the frames the host
//!   transmits, only the drive listens: MOTOR_CMD (0x140) in `driven` (the
//!   board takes no CAN commands).
//! * [`Link::Can`] (ICD section 4 on the bus itself): the same frames as
//!   SLCAN, in the same order (STATUS, TIME, then ACC_A/B/C), as
//!   [`CanFrame`]s, for a caller that puts them on a CAN interface. There is
//!   no adapter and no board command: the board always streams on CAN
//!   (START/STOP/SET_RATE are UART packets); host bytes are ignored, and of
//!   the host's frames ([`BoardWire::push_host`]) only MOTOR_CMD is taken,
//!   by the drive in `driven`. The frames are generated by the same code as the SLCAN lines,
//!   before the line encoding, with the same fault generators.
//!
//! # The hip drive
//!
//! In the `driven` scenario the simulation has a hip drive
//! ([`crate::drive`]). Each tick then ends with its MOTOR_FB (a UART packet,
//! or a CAN frame / SLCAN line after ACC_A/B/C), through the fault stage like
//! any unit (a fault on it does not mark the sample damaged). MOTOR_CMD from
//! the host — UART packets, SLCAN `t140…` lines through the adapter while its
//! channel is open, CAN frames through [`BoardWire::push_host`] — reach the
//! drive and take effect at the next sample instant. [`WireStats`] counts
//! both. A SET_RATE is refused there (the rebuilt simulation could not replay
//! the commands).
//!
//! # The board's clock
//!
//! Sample `k` at rate `fs` has board time `round(k / fs · 10⁶)` µs, as in the
//! [`Simulation`]. Neither STOP nor a closed SLCAN channel stops the clock: the
//! samples are taken and numbered, just not sent (the ICD: "`seq` and board
//! time run on regardless"), so a host sees a sequence gap.
//!
//! A SET_RATE (in the ICD's range, [`MIN_RATE_HZ`](acc8r_proto::icd::MIN_RATE_HZ)–[`MAX_RATE_HZ`](acc8r_proto::icd::MAX_RATE_HZ)
//! Hz, else refused)
//! takes effect at the next sample: it comes one new period after the last
//! one and the period stays the new one. The simulation cannot change its
//! rate in flight, so the wire builds a new [`Simulation`] at the new rate
//! (same configuration and seed) and runs it, unsent, up to the current board
//! time. **Limitations**: that costs the simulation of the whole run so far
//! again, at the new rate (in a release build about 1.4 ms per simulated
//! second at 500 Hz, four times that at 2000 Hz: a rate change an hour into a
//! run stalls the stream for seconds, and a real-time writer then catches
//! up); the noise after the change is another realisation; and the rig's
//! motion continues at the nearest instant on the new sample grid, so it may
//! jump by up to half a new sample period ([`Tick::true_time_s`] is that
//! instant, and from then on differs from the board time by the same amount).
//!
//! # ICD points this model decides
//!
//! * STOP halts everything the board sends, STATUS included; START resumes it
//!   and STATUS keeps its whole-second schedule.
//! * A refused SET_RATE (outside the ICD's range, or a rate the simulated
//!   board model cannot run) leaves the rate as it was and increments the
//!   STATUS error counter (wrapping at 256); the state byte is always 1
//!   (running).
//! * Board → host bytes while stopped are none at all: the UART idles.
//!
//! # Faults
//!
//! [`Faults`] are data, decided by ChaCha8 generators seeded from the
//! simulation's seed (one stream per kind, none shared with the noise), so a
//! run reproduces and turning one kind on does not move where another hits.
//! Every injection is counted in [`FaultCounters`]. A "frame" below is one
//! UART packet with its delimiter, one SLCAN line with its CR, or one CAN
//! frame. Faults touch only the board's stream, not the adapter's replies.
//! What each fault does on [`Link::Can`] is in [CAN faults](#can-faults).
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
//! * `garbage_prob`: before a sample's frames, a burst of 1–[`MAX_GARBAGE_LEN`]
//!   random bytes followed by a delimiter. It never forms a valid UART packet
//!   (a burst that happens to would have its first byte set to 0xFF, a COBS
//!   overrun) and is always an unparsable SLCAN line (its first byte is a
//!   control or non-ASCII byte), so a decoder counts exactly one problem for
//!   each burst.
//! * `reorder_frames`: ACC_A/B/C of each sample in a random order (the ICD
//!   allows any order within a sample). The UART has one packet per sample:
//!   nothing to reorder there.
//! * `disconnect_after_s`: from the first sample due at or after this board
//!   time, the board is gone: [`BoardWire::pull`], [`BoardWire::next_sample`]
//!   and [`BoardWire::next_frames`] return `None` and input is ignored.
//!
//! None of these can make a decoder yield a wrong sample: a UART packet is
//! checked by its CRC and length, and an SLCAN frame hit by a fault does not
//! parse. [`Tick::damaged`] marks the samples whose own frames were hit.
//!
//! # CAN faults
//!
//! On [`Link::Can`] the faults act on whole frames, as a host on a CAN bus
//! can see them. The bus's own CRC means a receiver never gets a frame with
//! flipped bits, and an ICD frame carries no checksum of its own, so a
//! payload changed in place would be an undetectable wrong value; every fault
//! that damages a frame therefore also gives it a wrong DLC, which the
//! decoder counts (`bad_dlc`) and discards:
//!
//! * `drop_frame_prob`: each frame is left out (the same draws as SLCAN: with
//!   the same seed, the same frames are dropped on both links).
//! * `truncate_prob`: each frame of n ≥ 2 bytes is sent with only its first
//!   1…n−1 bytes (DLC 1…n−1).
//! * `corrupt_byte_prob`: each payload byte sent is XORed with a random
//!   non-zero value (bit flips); a frame with any byte hit is also sent with a
//!   wrong DLC, drawn from 0…8 without the right one (bytes past the new DLC
//!   are not sent; they still count as corrupted).
//! * `garbage_prob`: before a sample's frames, a burst of 1–[`MAX_GARBAGE_FRAMES`]
//!   data frames with identifiers the frame map does not know (11-bit, or
//!   29-bit one time in four), random DLC and payload: one `unknown_id` each.
//! * `reorder_frames`: as on SLCAN.
//! * `disconnect_after_s`: the board stops sending (an interface does not go
//!   away with a node).

use std::fmt;

use acc8r_proto::can::{CanDecoder, CanEvent, CanLayout, CanSetupError};
use acc8r_proto::frame::CanFrame;
use acc8r_proto::stats::DecodeStats;
use acc8r_proto::{BoardStatus, RawSample};
use estimator::PendulumState;

use super::{MockConfig, MockError, Simulation};

mod faults;
mod framing;
mod schedule;
mod slcan_adapter;

pub use faults::{FaultCounters, Faults, MAX_GARBAGE_FRAMES, MAX_GARBAGE_LEN};
pub use slcan_adapter::{
    AdapterReplies, SlcanAdapter, MAX_SLCAN_COMMAND_LEN, SLCAN_BELL, SLCAN_SERIAL_REPLY,
    SLCAN_VERSION_REPLY,
};

use faults::FaultStage;
use framing::{Downstream, Framing, Out};
use schedule::Schedule;

/// Which link the board talks over.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Link {
    /// The UART: COBS packets (ICD section 5).
    Uart,
    /// The CAN frames of ICD section 4 through a serial SLCAN (Lawicel) adapter.
    Slcan,
    /// The CAN frames of ICD section 4 as frames, for a CAN interface
    /// ([`BoardWire::next_frames`]).
    Can,
}

impl Link {
    /// The names [`Link::parse`] takes.
    pub const NAMES: [&'static str; 3] = ["uart", "slcan", "can"];

    /// `uart`, `slcan` or `can`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "uart" => Some(Link::Uart),
            "slcan" => Some(Link::Slcan),
            "can" => Some(Link::Can),
            _ => None,
        }
    }

    /// The link's name, as [`Link::parse`] takes it.
    pub fn name(self) -> &'static str {
        match self {
            Link::Uart => "uart",
            Link::Slcan => "slcan",
            Link::Can => "can",
        }
    }

    /// The byte that ends a frame: 0x00 (UART) or CR (SLCAN); `None` on CAN,
    /// whose frames are not bytes.
    pub fn delimiter(self) -> Option<u8> {
        framing::byte_noise(self).map(faults::ByteNoise::delimiter)
    }

    /// True for [`Link::Can`]: the wire yields [`CanFrame`]s
    /// ([`BoardWire::next_frames`]), not bytes ([`BoardWire::next_sample`]).
    pub fn carries_frames(self) -> bool {
        self == Link::Can
    }
}

impl fmt::Display for Link {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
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
    /// TIME frames put on the link (SLCAN, CAN).
    pub time_sent: u64,
    /// Bytes to the host: the stream, faults and adapter replies (UART,
    /// SLCAN; zero on CAN).
    pub bytes: u64,
    /// CAN frames put on the bus ([`Link::Can`]): the board's, the faulty and
    /// the garbage ones; dropped ones not.
    pub frames: u64,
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
    /// MOTOR_CMD messages from the host handed to the simulated drive
    /// (`driven`; elsewhere they count as ignored packets).
    pub motor_commands: u64,
    /// MOTOR_FB messages put on the link (faults aside).
    pub motor_feedback_sent: u64,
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
    /// The simulation's time of the sample instant (that of `truth`), s:
    /// `board_time_us · 10⁻⁶` up to a rate change, and from one on offset
    /// from it by less than half a sample period (see
    /// [the board's clock](self#the-boards-clock)).
    pub true_time_s: f64,
    /// The link carried it (the UART was streaming, the SLCAN channel open at
    /// 1 Mbit/s; always on CAN), faults aside. False too when the sample was
    /// asked for with the other method than the link's (bytes from a CAN
    /// wire, frames from a byte wire).
    pub sent: bool,
    /// A fault hit one of its own frames (see [`FaultCounters::damaged_samples`]).
    pub damaged: bool,
}

/// Bytes or CAN frames on the wire, either way: what a tick put on the link
/// ([`TickOutput::data`]) or what the host sends ([`BoardWire::push_host`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum WireData<'a> {
    /// Bytes ([`Link::Uart`], [`Link::Slcan`]).
    Bytes(&'a [u8]),
    /// CAN frames ([`Link::Can`]).
    Frames(&'a [CanFrame]),
}

impl<'a> WireData<'a> {
    /// The bytes; empty for frames.
    pub fn bytes(&self) -> &'a [u8] {
        match self {
            WireData::Bytes(b) => b,
            WireData::Frames(_) => &[],
        }
    }

    /// The frames; empty for bytes.
    pub fn frames(&self) -> &'a [CanFrame] {
        match self {
            WireData::Frames(f) => f,
            WireData::Bytes(_) => &[],
        }
    }

    /// True when there is nothing.
    pub fn is_empty(&self) -> bool {
        self.bytes().is_empty() && self.frames().is_empty()
    }
}

/// One sample tick from [`BoardWire::pull`]: the sample and what the link
/// carried.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickOutput<'a> {
    /// The sample, its truth and true time, whether it was sent or damaged.
    pub tick: Tick,
    /// Replies to the host's input since the last pull, then the tick's
    /// stream, faults applied: bytes on UART and SLCAN, frames on CAN.
    /// Empty when nothing was sent (stopped, channel closed).
    pub data: WireData<'a>,
}

/// What [`BoardWire::pull`] hands out, kept between calls.
#[derive(Debug, Clone, Default)]
struct Outbox {
    bytes: Vec<u8>,
    frames: Vec<CanFrame>,
    /// The contents went out with the last pull.
    delivered: bool,
}

impl Outbox {
    /// Empties it if its contents went out.
    fn reuse(&mut self) {
        if std::mem::take(&mut self.delivered) {
            self.bytes.clear();
            self.frames.clear();
        }
    }
}

/// The simulated board's byte stream (or frame stream, on CAN). See the
/// [module docs](self).
#[derive(Debug, Clone)]
pub struct BoardWire {
    link: Link,
    schedule: Schedule,
    framing: Framing,
    adapter: SlcanAdapter,
    faults: FaultStage,
    disconnected: bool,
    stats: WireStats,
    outbox: Outbox,
    /// Decodes the host's CAN frames (SLCAN, CAN) for MOTOR_CMD.
    host_frames: CanDecoder,
}

impl BoardWire {
    /// A board running `config` (validated as by [`Simulation::new`]) on
    /// `link` with `faults`. The UART streams from the start; the SLCAN
    /// adapter starts closed; CAN always streams.
    pub fn new(config: &MockConfig, link: Link, faults: Faults) -> Result<Self, WireError> {
        let faults = FaultStage::new(faults, config.seed)?;
        Ok(Self {
            link,
            schedule: Schedule::new(config)?,
            framing: Framing::new(link)?,
            adapter: SlcanAdapter::new(),
            faults,
            disconnected: false,
            stats: WireStats::default(),
            outbox: Outbox::default(),
            host_frames: CanDecoder::with_defaults(CanLayout::acc8r()?),
        })
    }

    /// The link.
    pub fn link(&self) -> Link {
        self.link
    }

    /// The faults in force.
    pub fn faults(&self) -> &Faults {
        self.faults.faults()
    }

    /// Changes the faults from the next sample on (the generators run on, so
    /// the run still reproduces). Refused, leaving them as they were, if out
    /// of range.
    pub fn set_faults(&mut self, faults: Faults) -> Result<(), WireError> {
        self.faults.set_faults(faults)
    }

    /// Opens or closes the simulated SLCAN adapter's channel, as `O` / `C`
    /// would but without a reply (to start a run with the channel open). No
    /// effect on the UART or CAN.
    pub fn set_channel_open(&mut self, open: bool) {
        self.adapter.set_open(open);
    }

    /// True while the SLCAN adapter's channel is open.
    pub fn is_channel_open(&self) -> bool {
        self.adapter.is_open()
    }

    /// The simulated SLCAN adapter (used on [`Link::Slcan`] only).
    pub fn adapter(&self) -> &SlcanAdapter {
        &self.adapter
    }

    /// True while the UART streams (not stopped by STOP).
    pub fn is_streaming(&self) -> bool {
        self.schedule.is_streaming()
    }

    /// True once the board has disconnected (`disconnect_after_s`).
    pub fn is_disconnected(&self) -> bool {
        self.disconnected
    }

    /// The sample rate in force, Hz (a SET_RATE shows here from the next sample).
    pub fn fs_hz(&self) -> u16 {
        self.schedule.fs_hz()
    }

    /// Sequence number of the next sample.
    pub fn next_seq(&self) -> u64 {
        self.schedule.next_seq()
    }

    /// Board time of the next sample, µs: when it is due, counted from the
    /// first sample.
    pub fn next_board_time_us(&self) -> u64 {
        self.schedule.next_board_time_us()
    }

    /// The STATUS the board sends now.
    pub fn status(&self) -> BoardStatus {
        self.schedule.status()
    }

    /// The simulation producing the samples (rebuilt at each rate change).
    pub fn simulation(&self) -> &Simulation {
        self.schedule.simulation()
    }

    /// What the board did so far.
    pub fn stats(&self) -> &WireStats {
        &self.stats
    }

    /// What the decoder of the host's UART bytes counted (garbage, bad CRCs…).
    pub fn command_stats(&self) -> &DecodeStats {
        self.schedule.command_stats()
    }

    /// Takes the next sample tick and returns what the link carried for it
    /// (see [Pulling ticks](self#pulling-ticks)): the replies to host input
    /// since the last pull, then STATUS (and TIME) when due and the sample's
    /// frames, faults applied, as bytes on UART and SLCAN or frames on CAN.
    /// `None` once the board has disconnected.
    pub fn pull(&mut self) -> Option<TickOutput<'_>> {
        self.outbox.reuse();
        self.outbox.delivered = true;
        let tick = if self.link.carries_frames() {
            let mut frames = std::mem::take(&mut self.outbox.frames);
            let tick = self.step(Out::Frames(&mut frames));
            self.outbox.frames = frames;
            tick
        } else {
            let mut bytes = std::mem::take(&mut self.outbox.bytes);
            let tick = self.step(Out::Bytes(&mut bytes));
            self.outbox.bytes = bytes;
            tick
        }?;
        let data = if self.link.carries_frames() {
            WireData::Frames(&self.outbox.frames)
        } else {
            WireData::Bytes(&self.outbox.bytes)
        };
        Some(TickOutput { tick, data })
    }

    /// Takes what the host sent: bytes on UART and SLCAN (as
    /// [`BoardWire::receive`]; the replies come out first in the next
    /// [`BoardWire::pull`]). Frames, and bytes on CAN, are ignored: the board
    /// takes no commands on CAN. Never fails: bad input is counted.
    pub fn push_host(&mut self, input: WireData<'_>) {
        self.outbox.reuse();
        match input {
            WireData::Bytes(bytes) => {
                let mut replies = std::mem::take(&mut self.outbox.bytes);
                self.receive(bytes, &mut replies);
                self.outbox.bytes = replies;
            }
            WireData::Frames(frames) if self.link == Link::Can && !self.disconnected => {
                self.host_frames_to_bus(frames)
            }
            WireData::Frames(_) => {}
        }
    }

    /// Frames the host put on the bus: MOTOR_CMD goes to the simulated drive;
    /// nothing else on the bus listens.
    fn host_frames_to_bus(&mut self, frames: &[CanFrame]) {
        let mut commands = Vec::new();
        for f in frames {
            self.host_frames.push_with(f, None, &mut |e| {
                if let CanEvent::MotorCommand(c) = e {
                    commands.push(c);
                }
            });
        }
        for c in commands {
            self.schedule.motor_command(c, &mut self.stats);
        }
    }

    /// Takes the next sample and appends the bytes the link carries for it
    /// to `out`: STATUS (and TIME) when due, the sample's frames, with the
    /// faults applied. `None`, with nothing appended, once the board has
    /// disconnected.
    ///
    /// For the byte links ([`Link::Uart`], [`Link::Slcan`]); on [`Link::Can`]
    /// use [`BoardWire::next_frames`]: here the sample is taken, nothing is
    /// appended and the tick says `sent: false`.
    pub fn next_sample(&mut self, out: &mut Vec<u8>) -> Option<Tick> {
        self.step(Out::Bytes(out))
    }

    /// Takes the next sample and appends the CAN frames the board sends for
    /// it to `out`: STATUS and TIME when due, ACC_A/B/C, with the faults
    /// applied (see [CAN faults](self#can-faults)). `None`, with nothing
    /// appended, once the board has disconnected.
    ///
    /// For [`Link::Can`]; on a byte link the sample is taken, nothing is
    /// appended and the tick says `sent: false`.
    pub fn next_frames(&mut self, out: &mut Vec<CanFrame>) -> Option<Tick> {
        self.step(Out::Frames(out))
    }

    /// Takes bytes the host sent. UART: START, STOP and SET_RATE packets are
    /// carried out (SET_RATE at the next sample). SLCAN: each CR-ended command
    /// is answered in `out`. CAN: ignored (the board takes no commands on
    /// CAN). Never fails: bad input is counted.
    pub fn receive(&mut self, bytes: &[u8], out: &mut Vec<u8>) {
        if self.disconnected {
            return;
        }
        let start = out.len();
        match self.link {
            Link::Uart => self.schedule.receive_uart(bytes, &mut self.stats),
            Link::Slcan => {
                let mut to_bus = Vec::new();
                let r = self.adapter.receive(bytes, out, &mut to_bus);
                self.stats.commands += r.accepted;
                self.stats.rejected_commands += r.refused;
                self.host_frames_to_bus(&to_bus);
            }
            Link::Can => {}
        }
        self.stats.bytes += (out.len() - start) as u64;
    }

    /// True when the link carries the board's frames now.
    fn carrying(&self) -> bool {
        match self.link {
            Link::Uart => self.schedule.is_streaming(),
            Link::Slcan => self.adapter.forwards(),
            Link::Can => true,
        }
    }

    /// One sample tick, its output to `out`.
    fn step(&mut self, mut out: Out<'_>) -> Option<Tick> {
        if self.disconnected {
            return None;
        }
        if self
            .faults
            .disconnects_at(self.schedule.next_board_time_us())
        {
            self.disconnected = true;
            return None;
        }
        let tick = self.schedule.take(&mut self.stats);
        let sent = self.carrying() && out.fits(self.link);
        let start = out.len();
        let mut damaged = false;
        if sent {
            let mut down = Downstream {
                faults: &mut self.faults,
                adapter: &self.adapter,
                stats: &mut self.stats,
            };
            damaged = self.framing.put(&tick, &mut out, &mut down);
            self.stats.samples_sent += 1;
            if damaged {
                self.stats.faults.damaged_samples += 1;
            }
        }
        let added = (out.len() - start) as u64;
        match out {
            Out::Bytes(_) => self.stats.bytes += added,
            Out::Frames(_) => self.stats.frames += added,
        }
        Some(Tick {
            sample: tick.sample,
            truth: tick.truth,
            true_time_s: tick.true_time_s,
            sent,
            damaged,
        })
    }
}

#[cfg(test)]
mod tests;
