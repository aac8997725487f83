//! `rig mock-board`: the simulated ACC8-R board on a pseudo-terminal, or on
//! a SocketCAN interface.
//!
//! The simulated rig ([`sim::Simulation`]) and the board's wire
//! ([`BoardWire`]: the exact ICD bytes, host commands, seeded faults) behind a
//! new pseudo-terminal, so that the real serial front ends (UART, SLCAN) can
//! be run against a board without hardware:
//!
//! ```text
//! $ rig mock-board --link uart --scenario free-swing --seed 3
//! /dev/pts/7
//! ```
//!
//! The first line of standard output is the path of the port to open (for
//! `can:IFACE`, the interface's name); nothing else goes to standard output.
//! Messages (commands the host sent, the totals at the end) go to standard
//! error.
//!
//! # `--link can:IFACE` (Linux)
//!
//! The board sends its CAN frames (ICD section 4: ACC_A/B/C per sample, TIME
//! with the first sample and then once a second, STATUS once a second)
//! directly on the SocketCAN interface IFACE (`vcan0`, `can0`), through a
//! send-only raw socket ([`drivers::transport::SocketCanSender`]); `rig
//! record --source can:IFACE` on the same interface receives them. The
//! interface is set up outside (`ip link add dev vcan0 type vcan && ip link
//! set up vcan0`). The frames are the SLCAN link's, made by the same code
//! ([`BoardWire::next_frames`]), and so are the faults, at frame level: see
//! [CAN faults](sim::wire#can-faults) (corruption flips payload
//! bits and gives the frame a wrong DLC, garbage is frames with unknown
//! identifiers). There is no host input on CAN: the board always streams.
//!
//! Opening fails, and the process exits 1, with a message that says why:
//! errno 19 (no interface IFACE) or errno 97 (this kernel has no CAN support).
//! Paced, a transmit queue that stays full (a real bus where no other node
//! acknowledges) costs whole samples, discarded and reported once, and
//! sending is retried 100 ms of board time later. With
//! `--as-fast-as-possible` the writer waits for room instead; but a CAN bus is
//! broadcast, so a slow *reader* exerts no back-pressure: its socket's
//! receive buffer overflows and the kernel drops frames for it. Use paced
//! mode where no frame may be lost.
//!
//! # Timing
//!
//! Each sample is written when its board time is due against a monotonic
//! clock started at the first sample ([`BoardWire::next_board_time_us`]); a
//! writer that falls behind catches up at once. In between, the host's bytes
//! are read and answered (UART START/STOP/SET_RATE, SLCAN adapter commands).
//! With `--as-fast-as-possible` samples are produced as fast as the
//! simulation runs and the reader takes them: the pty then blocks the writer,
//! which is the back-pressure wanted there.
//!
//! A dedicated thread does the blocking writes, so the main loop never waits
//! on a full pty and Ctrl-C is always honoured. When paced, the writer's
//! queue holds about [`REALTIME_QUEUE`] samples; beyond the pty's buffer and
//! that queue, samples nobody reads are discarded whole (like a UART with
//! nobody listening), counted and reported once. A host that opens the port
//! late first reads what the pty buffered (up to about 64 KiB, some seconds of
//! stream), then a sequence gap, then live data.
//!
//! # Ending
//!
//! * `--duration S`: after S s of board time; what is still queued or in the
//!   pty buffer is given up to [`DRAIN_TIMEOUT`] to be read, then the port is
//!   closed.
//! * `--disconnect-after S` (a fault): the board vanishes at S s of board time
//!   — the port is closed at once, unread bytes are lost, as on an unplug.
//! * Ctrl-C, SIGTERM or SIGHUP: stop at once and close the port.
//!
//! Closing the master side hangs up the pty: the reader's next read fails
//! (or, with `serialport`, reports a broken pipe) and the path disappears.
//! The slave side is held open by this process all along, without which the
//! master's I/O fails whenever no host has the port open.

use std::io::{self, Read, Write};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Once};
use std::thread;
use std::time::{Duration, Instant};

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use drivers::transport::CanFrameSink;
#[cfg(target_os = "linux")]
use drivers::transport::SocketCanSender;
use drivers::ErrorKind;
use serialport::{SerialPort, TTYPort};
use sim::wire::{BoardWire, Faults, Link, WireStats};
use sim::{BoardModel, MockConfig, Scenario, SCENARIO_NAMES};

use crate::config::RigConfig;

/// Samples the paced writer may queue ahead of the pty (8 s at 500 Hz, so a
/// reader or writer thread starved by a loaded machine loses nothing).
pub const REALTIME_QUEUE: usize = 4096;
/// How long the end of a `--duration` run waits for the reader to take the
/// bytes still queued or buffered in the pty.
pub const DRAIN_TIMEOUT: Duration = Duration::from_secs(2);
/// Chunks queued ahead of the pty with `--as-fast-as-possible`.
const FAST_QUEUE: usize = 16;
/// Chunk size with `--as-fast-as-possible`, bytes.
const FAST_CHUNK: usize = 4096;
/// With `--as-fast-as-possible`, the host's bytes are read every this many samples.
const FAST_INPUT_EVERY: u64 = 64;
/// Longest wait between two looks at the stop flag.
const POLL: Duration = Duration::from_millis(20);
/// CAN, paced: after a full transmit queue, samples are discarded without
/// trying for this much board time, µs.
pub const CAN_BACKOFF_US: u64 = 100_000;

/// The link of `rig mock-board`, as `--link` names it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum BoardLink {
    /// `uart`: COBS packets (ICD section 5) on a pseudo-terminal.
    Uart,
    /// `slcan`: the CAN frames through a simulated SLCAN adapter on a
    /// pseudo-terminal.
    Slcan,
    /// `can:IFACE`: the CAN frames on a SocketCAN interface (Linux).
    Can {
        /// The interface, e.g. `vcan0`.
        iface: String,
    },
}

impl BoardLink {
    /// Parses `uart`, `slcan` or `can:IFACE`.
    pub fn parse(s: &str) -> std::result::Result<Self, String> {
        match s {
            "uart" => Ok(BoardLink::Uart),
            "slcan" => Ok(BoardLink::Slcan),
            "can" => {
                Err("link `can` names no interface: write `can:IFACE`, e.g. `can:vcan0`".into())
            }
            _ => match s.strip_prefix("can:") {
                Some(iface) if !iface.is_empty() && !iface.contains(char::is_whitespace) => {
                    Ok(BoardLink::Can {
                        iface: iface.to_owned(),
                    })
                }
                Some(_) => Err(format!(
                    "link `{s}`: write `can:IFACE` with an interface name, e.g. `can:vcan0`"
                )),
                None => Err(format!("unknown link `{s}`: use uart, slcan or can:IFACE")),
            },
        }
    }

    /// The wire's link.
    pub fn wire_link(&self) -> Link {
        match self {
            BoardLink::Uart => Link::Uart,
            BoardLink::Slcan => Link::Slcan,
            BoardLink::Can { .. } => Link::Can,
        }
    }
}

impl std::fmt::Display for BoardLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            BoardLink::Can { iface } => write!(f, "can:{iface}"),
            other => f.write_str(other.wire_link().name()),
        }
    }
}

/// `rig mock-board`: a simulated board on a new pseudo-terminal.
#[derive(Debug, Clone, Args)]
pub struct MockBoardArgs {
    /// Link: `uart` (COBS packets, ICD section 5, on a pty), `slcan` (the CAN
    /// frames of section 4 through a simulated SLCAN adapter on a pty, closed
    /// until the host sends `O`) or `can:IFACE` (the CAN frames sent on the
    /// SocketCAN interface IFACE, e.g. `can:vcan0`; Linux).
    #[arg(long, value_name = "uart|slcan|can:IFACE", default_value = "uart", value_parser = BoardLink::parse)]
    pub link: BoardLink,
    /// What the rig does: free-swing or forced.
    #[arg(long, value_name = "NAME", default_value = "free-swing")]
    pub scenario: String,
    /// Seed of the simulation's noise and of the faults.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Sample rate at power-up, Hz (100 to 2000; SET_RATE changes it on the UART).
    #[arg(long, value_name = "HZ", default_value_t = 500.0)]
    pub rate: f64,
    /// Produce samples as fast as the reader takes them instead of in real time.
    #[arg(long)]
    pub as_fast_as_possible: bool,
    /// Stop after this many seconds of board time; runs until Ctrl-C without it.
    #[arg(long, value_name = "S")]
    pub duration: Option<f64>,
    /// Rig file (TOML): geometry and dynamics; the nominal rig without it.
    #[arg(long, value_name = "FILE")]
    pub rig: Option<PathBuf>,
    /// Board file (TOML): the simulated board's true errors.
    #[arg(long, value_name = "FILE")]
    pub board: Option<PathBuf>,
    /// SLCAN: start with the adapter's channel open (as if the host had sent `O`).
    #[arg(long)]
    pub slcan_open: bool,
    /// Fault: probability that each byte of the stream is corrupted (CAN:
    /// each payload byte's bits flipped, and the frame sent with a wrong DLC).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub corrupt_prob: f64,
    /// Fault: probability that each packet (UART) or frame (SLCAN, CAN) is dropped.
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub drop_prob: f64,
    /// Fault: send each sample's ACC_A/B/C frames in a random order (SLCAN, CAN).
    #[arg(long)]
    pub reorder: bool,
    /// Fault: probability that each packet or frame is cut short (CAN: fewer
    /// data bytes, a shorter DLC).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub truncate_prob: f64,
    /// Fault: probability of a burst of garbage bytes before each sample (CAN:
    /// 1 to 4 frames with identifiers the frame map does not know).
    #[arg(long, value_name = "P", default_value_t = 0.0)]
    pub garbage_prob: f64,
    /// Fault: the board vanishes after this many seconds of board time (the
    /// port is closed at once).
    #[arg(long, value_name = "S")]
    pub disconnect_after: Option<f64>,
}

impl MockBoardArgs {
    /// The faults the flags ask for.
    pub fn faults(&self) -> Faults {
        Faults {
            corrupt_byte_prob: self.corrupt_prob,
            drop_frame_prob: self.drop_prob,
            reorder_frames: self.reorder,
            truncate_prob: self.truncate_prob,
            garbage_prob: self.garbage_prob,
            disconnect_after_s: self.disconnect_after,
        }
    }

    /// The simulation the flags and files describe.
    pub fn mock_config(&self) -> Result<MockConfig> {
        let scenario = Scenario::parse(&self.scenario).map_err(|e| {
            anyhow!(
                "--scenario {}: {e} (known: {})",
                self.scenario,
                SCENARIO_NAMES.join(", ")
            )
        })?;
        let rig = RigConfig::load_or_nominal(self.rig.as_deref())?;
        let board = match &self.board {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("cannot read board file {}", path.display()))?;
                BoardModel::from_toml_str(&text)
                    .map_err(|e| anyhow!("board file {}: {e}", path.display()))?
            }
            None => BoardModel::default(),
        };
        Ok(MockConfig {
            scenario,
            seed: self.seed,
            fs_hz: self.rate,
            geometry: rig.geometry,
            dynamics: rig.dynamics,
            board,
            duration_s: None,
            status_interval_s: Some(1.0),
        })
    }

    /// A wire for these flags, checked.
    pub fn wire(&self) -> Result<BoardWire> {
        if let Some(d) = self.duration {
            if !(d.is_finite() && d > 0.0) {
                bail!("--duration {d}: must be a positive number of seconds");
            }
        }
        let config = self.mock_config()?;
        let mut wire = BoardWire::new(&config, self.link.wire_link(), self.faults())
            .map_err(|e| anyhow!("mock-board: {e}"))?;
        if self.slcan_open {
            if self.link != BoardLink::Slcan {
                bail!("--slcan-open needs --link slcan");
            }
            wire.set_channel_open(true);
        }
        Ok(wire)
    }
}

/// Why a run ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ending {
    /// `--duration` reached.
    Duration,
    /// The `--disconnect-after` fault.
    Disconnected,
    /// Ctrl-C, SIGTERM or SIGHUP (or the caller's stop flag).
    Stopped,
}

/// Set by the signal handler.
static SIGNALLED: AtomicBool = AtomicBool::new(false);
static HANDLER: Once = Once::new();

/// Runs `rig mock-board`: prints the port's path as the first line of
/// standard output, then serves the simulated board on it until the run ends.
pub fn run(args: &MockBoardArgs) -> Result<()> {
    HANDLER.call_once(|| {
        if let Err(e) = ctrlc::set_handler(|| SIGNALLED.store(true, Ordering::SeqCst)) {
            eprintln!("mock-board: warning: cannot catch Ctrl-C ({e}); kill the process to stop");
        }
    });
    SIGNALLED.store(false, Ordering::SeqCst);
    let stop = StopFlag::Signal;
    let (ending, stats) = serve(args, &stop, &mut |path| {
        let mut out = io::stdout().lock();
        writeln!(out, "{path}")?;
        out.flush()
    })?;
    eprintln!("mock-board: {}", summary(ending, &stats));
    Ok(())
}

/// What stops a run from outside.
#[derive(Debug, Clone)]
pub enum StopFlag {
    /// The process's signal handler ([`run`]).
    Signal,
    /// A flag of the caller's (tests, embedding).
    Flag(Arc<AtomicBool>),
}

impl StopFlag {
    fn is_set(&self) -> bool {
        match self {
            StopFlag::Signal => SIGNALLED.load(Ordering::SeqCst),
            StopFlag::Flag(f) => f.load(Ordering::SeqCst),
        }
    }
}

/// One line of totals.
pub fn summary(ending: Ending, s: &WireStats) -> String {
    let why = match ending {
        Ending::Duration => "duration reached",
        Ending::Disconnected => "disconnected (fault)",
        Ending::Stopped => "stopped",
    };
    let f = &s.faults;
    let volume = if s.frames > 0 {
        format!("{} frames", s.frames)
    } else {
        format!("{} bytes", s.bytes)
    };
    let garbage_frames = if f.garbage_frames > 0 {
        format!(" ({} frames)", f.garbage_frames)
    } else {
        String::new()
    };
    format!(
        "{why}: {} samples taken, {} sent, {volume}; {} host commands, {} refused; \
         faults: {} bytes corrupted in {} frames, {} frames dropped, {} truncated, \
         {} samples reordered, {} garbage bursts{garbage_frames}; {} samples damaged",
        s.samples,
        s.samples_sent,
        s.commands,
        s.rejected_commands,
        f.corrupted_bytes,
        f.corrupted_frames,
        f.dropped_frames,
        f.truncated_frames,
        f.reordered_samples,
        f.garbage_bursts,
        f.damaged_samples
    )
}

/// Serves the board described by `args` on a new pseudo-terminal (or, for
/// `can:IFACE`, on that interface): `announce` gets the port's path (the
/// interface's name) once it is ready; returns when the run ends (see the
/// [module docs](self)) with the board's totals. The library entry point
/// behind [`run`], which tests drive with their own stop flag.
pub fn serve(
    args: &MockBoardArgs,
    stop: &StopFlag,
    announce: &mut dyn FnMut(&str) -> io::Result<()>,
) -> Result<(Ending, WireStats)> {
    if let BoardLink::Can { iface } = &args.link {
        return serve_can(args, iface, stop, announce);
    }
    let mut wire = args.wire()?;
    let (master, slave) =
        TTYPort::pair().context("cannot open a pseudo-terminal pair for the mock board")?;
    let path = slave
        .name()
        .ok_or_else(|| anyhow!("the pseudo-terminal has no path"))?;
    let writer = master
        .try_clone_native()
        .context("cannot duplicate the pseudo-terminal's master")?;
    let mut port = Port::new(master, writer, args.as_fast_as_possible)?;
    announce(&path).context("cannot print the port's path")?;
    eprintln!(
        "mock-board: {} board on {path}: {} at {} Hz, seed {}{}; Ctrl-C to stop",
        args.link,
        args.scenario,
        wire.fs_hz(),
        args.seed,
        if args.as_fast_as_possible {
            ", as fast as possible"
        } else {
            ""
        }
    );
    let duration_us = args.duration.map(|d| (d * 1e6).round() as u64);
    let realtime = !args.as_fast_as_possible;
    let mut buf = Vec::with_capacity(2 * FAST_CHUNK);
    let mut input = [0u8; 256];
    let mut watch = Watch::new(&wire);
    let mut until_input = FAST_INPUT_EVERY;
    let start = Instant::now();
    let ending = loop {
        if stop.is_set() {
            break Ending::Stopped;
        }
        let due_us = wire.next_board_time_us();
        if duration_us.is_some_and(|d| due_us >= d) {
            break Ending::Duration;
        }
        if realtime {
            let due = start + Duration::from_micros(due_us);
            loop {
                let now = Instant::now();
                if now >= due || stop.is_set() {
                    break;
                }
                let n = port.read(&mut input, (due - now).min(POLL))?;
                if n > 0 {
                    wire.receive(&input[..n], &mut buf);
                    watch.report(&wire);
                    port.send(&mut buf, stop)?;
                }
            }
            if stop.is_set() {
                break Ending::Stopped;
            }
        }
        let Some(_tick) = wire.next_sample(&mut buf) else {
            break Ending::Disconnected;
        };
        watch.report(&wire);
        if realtime {
            port.send(&mut buf, stop)?;
        } else {
            until_input = until_input.saturating_sub(1);
            if buf.len() >= FAST_CHUNK || until_input == 0 {
                until_input = FAST_INPUT_EVERY;
                port.send(&mut buf, stop)?;
                let n = port.read(&mut input, Duration::ZERO)?;
                if n > 0 {
                    wire.receive(&input[..n], &mut buf);
                    watch.report(&wire);
                    port.send(&mut buf, stop)?;
                }
            }
        }
    };
    match ending {
        Ending::Duration => {
            port.send(&mut buf, stop)?;
            port.drain(&slave, stop);
        }
        Ending::Disconnected | Ending::Stopped => port.abort(),
    }
    drop(port);
    drop(slave);
    Ok((ending, *wire.stats()))
}

/// `serve` for `can:IFACE`: the frames on a SocketCAN interface.
#[cfg(target_os = "linux")]
fn serve_can(
    args: &MockBoardArgs,
    iface: &str,
    stop: &StopFlag,
    announce: &mut dyn FnMut(&str) -> io::Result<()>,
) -> Result<(Ending, WireStats)> {
    let mut wire = args.wire()?;
    let mut bus = SocketCanSender::open(iface, POLL)
        .map_err(|e| anyhow!("mock-board: cannot send on can:{iface}: {e}"))?;
    announce(iface).context("cannot print the interface's name")?;
    eprintln!(
        "mock-board: CAN board on {iface}: {} at {} Hz, seed {}{}; Ctrl-C to stop",
        args.scenario,
        wire.fs_hz(),
        args.seed,
        if args.as_fast_as_possible {
            ", as fast as possible"
        } else {
            ""
        }
    );
    let (ending, discarded) = send_frames(args, &mut wire, &mut bus, stop)?;
    if discarded > 0 {
        eprintln!(
            "mock-board: {discarded} samples discarded (or cut short) while the transmit queue of {iface} was full"
        );
    }
    Ok((ending, *wire.stats()))
}

/// The CAN board's loop: takes `wire`'s samples, paced or as fast as
/// possible as `args` say, and hands their frames to `bus` until the run
/// ends. A full transmit queue ([`ErrorKind::Bus`]) discards samples when
/// paced (then nothing is tried for [`CAN_BACKOFF_US`] of board time) and is
/// waited out otherwise; any other send error ends the run with it. Returns
/// why the run ended and the samples discarded.
pub fn send_frames(
    args: &MockBoardArgs,
    wire: &mut BoardWire,
    bus: &mut dyn CanFrameSink,
    stop: &StopFlag,
) -> Result<(Ending, u64)> {
    let duration_us = args.duration.map(|d| (d * 1e6).round() as u64);
    let realtime = !args.as_fast_as_possible;
    let mut frames = Vec::with_capacity(16);
    // Paced: samples discarded on a full transmit queue, and until when.
    let mut discarded = 0u64;
    let mut blocked_until_us = None;
    let start = Instant::now();
    let ending = 'run: loop {
        if stop.is_set() {
            break Ending::Stopped;
        }
        let due_us = wire.next_board_time_us();
        if duration_us.is_some_and(|d| due_us >= d) {
            break Ending::Duration;
        }
        if realtime {
            let due = start + Duration::from_micros(due_us);
            loop {
                let now = Instant::now();
                if now >= due || stop.is_set() {
                    break;
                }
                thread::sleep((due - now).min(POLL));
            }
            if stop.is_set() {
                break Ending::Stopped;
            }
        }
        frames.clear();
        if wire.next_frames(&mut frames).is_none() {
            break Ending::Disconnected;
        }
        if blocked_until_us.is_some_and(|t| due_us < t) {
            discarded += 1;
            continue;
        }
        blocked_until_us = None;
        for frame in &frames {
            loop {
                match bus.send_frame(frame) {
                    Ok(()) => break,
                    Err(e) if e.kind() == ErrorKind::Bus && realtime => {
                        if discarded == 0 {
                            eprintln!(
                                "mock-board: warning: {e}; discarding samples while the transmit queue is full"
                            );
                        }
                        discarded += 1;
                        blocked_until_us = Some(due_us + CAN_BACKOFF_US);
                        continue 'run;
                    }
                    Err(e) if e.kind() == ErrorKind::Bus => {
                        if stop.is_set() {
                            break 'run Ending::Stopped;
                        }
                        thread::sleep(Duration::from_millis(1));
                    }
                    Err(e) => return Err(anyhow!("mock-board: {e}")),
                }
            }
        }
    };
    Ok((ending, discarded))
}

/// `serve` for `can:IFACE` off Linux: SocketCAN does not exist.
#[cfg(not(target_os = "linux"))]
fn serve_can(
    _args: &MockBoardArgs,
    iface: &str,
    _stop: &StopFlag,
    _announce: &mut dyn FnMut(&str) -> io::Result<()>,
) -> Result<(Ending, WireStats)> {
    bail!("mock-board: --link can:{iface}: SocketCAN exists only on Linux; use --link slcan here")
}

/// Reports the board's state changes the host caused, on standard error.
#[derive(Debug)]
struct Watch {
    streaming: bool,
    open: bool,
    fs_hz: u16,
    rejected: u64,
}

impl Watch {
    fn new(wire: &BoardWire) -> Self {
        Self {
            streaming: wire.is_streaming(),
            open: wire.is_channel_open(),
            fs_hz: wire.fs_hz(),
            rejected: wire.stats().rejected_commands,
        }
    }

    fn report(&mut self, wire: &BoardWire) {
        let t = wire.next_board_time_us() as f64 * 1e-6;
        if wire.is_streaming() != self.streaming {
            self.streaming = wire.is_streaming();
            let what = if self.streaming { "START" } else { "STOP" };
            eprintln!("mock-board: {t:.3} s: host sent {what}");
        }
        if wire.is_channel_open() != self.open {
            self.open = wire.is_channel_open();
            let what = if self.open { "opened" } else { "closed" };
            eprintln!("mock-board: {t:.3} s: host {what} the SLCAN channel");
        }
        if wire.fs_hz() != self.fs_hz {
            self.fs_hz = wire.fs_hz();
            eprintln!("mock-board: {t:.3} s: sample rate now {} Hz", self.fs_hz);
        }
        let rejected = wire.stats().rejected_commands;
        if rejected != self.rejected {
            eprintln!(
                "mock-board: {t:.3} s: refused {} host command(s)",
                rejected - self.rejected
            );
            self.rejected = rejected;
        }
    }
}

/// The master side: reads here, writes through a thread that may block.
#[derive(Debug)]
struct Port {
    master: TTYPort,
    tx: Option<SyncSender<Vec<u8>>>,
    done: Receiver<io::Result<()>>,
    abort: Arc<AtomicBool>,
    /// Paced: discard what the queue cannot take instead of waiting.
    discard_when_full: bool,
    discarded_bytes: u64,
}

impl Port {
    fn new(master: TTYPort, mut writer: TTYPort, fast: bool) -> Result<Self> {
        writer
            .set_timeout(POLL)
            .context("cannot set the pseudo-terminal's write timeout")?;
        let (tx, rx) =
            mpsc::sync_channel::<Vec<u8>>(if fast { FAST_QUEUE } else { REALTIME_QUEUE });
        let (done_tx, done) = mpsc::channel();
        let abort = Arc::new(AtomicBool::new(false));
        let abort_w = abort.clone();
        thread::Builder::new()
            .name("mock-board-writer".into())
            .spawn(move || {
                let result = write_chunks(&mut writer, &rx, &abort_w);
                drop(writer);
                let _ = done_tx.send(result);
            })
            .context("cannot start the writer thread")?;
        Ok(Self {
            master,
            tx: Some(tx),
            done,
            abort,
            discard_when_full: !fast,
            discarded_bytes: 0,
        })
    }

    /// Reads what the host sent, waiting at most `timeout`; 0 when nothing came.
    fn read(&mut self, buf: &mut [u8], timeout: Duration) -> Result<usize> {
        self.master
            .set_timeout(timeout)
            .context("cannot set the pseudo-terminal's read timeout")?;
        match self.master.read(buf) {
            Ok(n) => Ok(n),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::TimedOut
                        | io::ErrorKind::WouldBlock
                        | io::ErrorKind::Interrupted
                ) =>
            {
                Ok(0)
            }
            Err(e) => Err(e).context("cannot read the host's bytes from the pseudo-terminal"),
        }
    }

    /// Hands `buf` (then emptied) to the writer. Paced, a full queue drops it
    /// (reported once); fast, it waits for room.
    fn send(&mut self, buf: &mut Vec<u8>, stop: &StopFlag) -> Result<()> {
        if buf.is_empty() {
            return Ok(());
        }
        let Some(tx) = &self.tx else {
            buf.clear();
            return Ok(());
        };
        let mut chunk = std::mem::replace(buf, Vec::with_capacity(buf.capacity()));
        loop {
            match tx.try_send(chunk) {
                Ok(()) => return Ok(()),
                Err(TrySendError::Full(c)) if self.discard_when_full => {
                    if self.discarded_bytes == 0 {
                        eprintln!(
                            "mock-board: warning: nobody is reading the port; discarding output \
                             (as a UART with nobody listening would)"
                        );
                    }
                    self.discarded_bytes += c.len() as u64;
                    return Ok(());
                }
                Err(TrySendError::Full(c)) => {
                    if stop.is_set() {
                        return Ok(());
                    }
                    chunk = c;
                    thread::sleep(Duration::from_millis(1));
                }
                Err(TrySendError::Disconnected(_)) => {
                    return match self.done.try_recv() {
                        Ok(Err(e)) => Err(e).context("cannot write to the pseudo-terminal"),
                        _ => Err(anyhow!("the pseudo-terminal's writer stopped")),
                    };
                }
            }
        }
    }

    /// Lets the writer finish and the reader take what the pty holds, for at
    /// most [`DRAIN_TIMEOUT`].
    fn drain(&mut self, slave: &TTYPort, stop: &StopFlag) {
        let deadline = Instant::now() + DRAIN_TIMEOUT;
        self.tx = None;
        let mut finished = false;
        while !finished && Instant::now() < deadline && !stop.is_set() {
            finished = self.done.recv_timeout(POLL).is_ok();
        }
        // The pty's input queue as the slave side sees it; zero several times
        // in a row, since bytes reach it from the master with a little delay.
        let mut empty_for = 0;
        while finished && empty_for < 5 && Instant::now() < deadline && !stop.is_set() {
            if slave.bytes_to_read().unwrap_or(0) == 0 {
                empty_for += 1;
            } else {
                empty_for = 0;
            }
            thread::sleep(Duration::from_millis(10));
        }
        self.abort();
    }

    /// Stops the writer (it gives up within [`POLL`] unless blocked in a write).
    fn abort(&mut self) {
        self.abort.store(true, Ordering::SeqCst);
        self.tx = None;
        let _ = self.done.recv_timeout(2 * POLL);
        if self.discarded_bytes > 0 {
            eprintln!(
                "mock-board: {} bytes discarded while nobody read the port",
                self.discarded_bytes
            );
        }
    }
}

/// The writer thread: every chunk written in full, waiting for the reader as
/// long as it takes, until the queue closes or `abort` is set.
fn write_chunks(
    writer: &mut TTYPort,
    rx: &Receiver<Vec<u8>>,
    abort: &AtomicBool,
) -> io::Result<()> {
    while let Ok(chunk) = rx.recv() {
        let mut rest = &chunk[..];
        while !rest.is_empty() {
            if abort.load(Ordering::SeqCst) {
                return Ok(());
            }
            match writer.write(rest) {
                Ok(n) => rest = &rest[n..],
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::TimedOut
                            | io::ErrorKind::WouldBlock
                            | io::ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(e),
            }
        }
        if abort.load(Ordering::SeqCst) {
            return Ok(());
        }
    }
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use acc8r_proto::can::{CanDecoder, CanEvent, CanLayout};
    use acc8r_proto::frame::CanFrame;
    use acc8r_proto::stats::DecodeStats;
    use acc8r_proto::uart::{self, UartDecoder, UartEvent};
    use acc8r_proto::RawSample;
    use clap::Parser;
    use drivers::source::Command;
    use drivers::SourceError;

    #[derive(Debug, Parser)]
    struct Cli {
        #[command(flatten)]
        args: MockBoardArgs,
    }

    fn args(argv: &[&str]) -> MockBoardArgs {
        Cli::try_parse_from(std::iter::once("mock-board").chain(argv.iter().copied()))
            .unwrap()
            .args
    }

    /// Starts `serve` in a thread; returns the port path, the stop flag and
    /// the thread.
    type Served = thread::JoinHandle<Result<(Ending, WireStats)>>;

    fn start(a: MockBoardArgs) -> (String, Arc<AtomicBool>, Served) {
        let flag = Arc::new(AtomicBool::new(false));
        let stop = StopFlag::Flag(flag.clone());
        let (path_tx, path_rx) = mpsc::channel();
        let handle = thread::spawn(move || {
            serve(&a, &stop, &mut |p| {
                path_tx.send(p.to_owned()).map_err(io::Error::other)
            })
        });
        let path = path_rx.recv_timeout(Duration::from_secs(10)).unwrap();
        (path, flag, handle)
    }

    fn open(path: &str) -> serialport::TTYPort {
        serialport::new(path, 921_600)
            .timeout(Duration::from_millis(100))
            .open_native()
            .unwrap()
    }

    /// Reads until the port vanishes (or `limit`), decoding UART samples.
    fn read_uart(port: &mut serialport::TTYPort, limit: Duration) -> (Vec<RawSample>, UartDecoder) {
        let mut decoder = UartDecoder::new();
        let mut samples = Vec::new();
        let mut buf = [0u8; 4096];
        let end = Instant::now() + limit;
        while Instant::now() < end {
            match port.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => decoder.push_with(&buf[..n], &mut |e| {
                    if let UartEvent::Sample(s) = e {
                        samples.push(s);
                    }
                }),
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
                Err(_) => break, // hung up
            }
        }
        (samples, decoder)
    }

    #[test]
    fn flags_parse() {
        let a = args(&[
            "--link",
            "slcan",
            "--scenario",
            "forced",
            "--seed",
            "4",
            "--rate",
            "1000",
            "--drop-prob",
            "0.1",
            "--reorder",
            "--disconnect-after",
            "3",
            "--slcan-open",
        ]);
        assert_eq!(a.link, BoardLink::Slcan);
        assert_eq!(a.faults().drop_frame_prob, 0.1);
        assert!(a.faults().reorder_frames);
        assert_eq!(a.faults().disconnect_after_s, Some(3.0));
        let wire = a.wire().unwrap();
        assert!(wire.is_channel_open());
        assert_eq!(wire.fs_hz(), 1000);
        let d = args(&[]);
        assert_eq!(
            (d.link.clone(), d.seed, d.rate),
            (BoardLink::Uart, 1, 500.0)
        );
        assert!(d.faults().is_none());
        for bad in ["can", "can:", "can: x", "serial", "vcan0"] {
            assert!(Cli::try_parse_from(["x", "--link", bad]).is_err(), "{bad}");
        }
        let c = args(&["--link", "can:vcan0", "--drop-prob", "0.01"]);
        assert_eq!(
            c.link,
            BoardLink::Can {
                iface: "vcan0".into()
            }
        );
        assert_eq!(c.link.to_string(), "can:vcan0");
        assert_eq!(c.wire().unwrap().link(), Link::Can);
        assert!(args(&["--link", "can:vcan0", "--slcan-open"])
            .wire()
            .is_err());
        for bad in [
            &["--rate", "50"][..],
            &["--scenario", "jump"],
            &["--duration", "0"],
            &["--corrupt-prob", "2"],
            &["--slcan-open"],
        ] {
            let err = args(bad).wire().unwrap_err();
            assert!(!err.to_string().is_empty());
        }
    }

    #[test]
    fn serves_the_uart_stream_on_a_pty_and_drains_at_the_end() {
        let a = args(&["--as-fast-as-possible", "--duration", "2", "--seed", "5"]);
        let config = a.mock_config().unwrap();
        let (path, _stop, handle) = start(a);
        let mut port = open(&path);
        let (samples, decoder) = read_uart(&mut port, Duration::from_secs(30));
        let (ending, stats) = handle.join().unwrap().unwrap();
        assert_eq!(ending, Ending::Duration);
        assert_eq!(stats.samples, 1000);
        let mut sim = sim::Simulation::new(&config).unwrap();
        let expected: Vec<RawSample> = (0..1000).map(|_| sim.next_sample().0).collect();
        assert_eq!(samples, expected, "{}", decoder.stats());
        assert!(decoder.stats().is_clean(), "{}", decoder.stats());
    }

    #[test]
    fn answers_commands_in_real_time() {
        let a = args(&["--duration", "1.2", "--rate", "200"]);
        let (path, _stop, handle) = start(a);
        let mut port = open(&path);
        let t0 = Instant::now();
        let mut cmd = Vec::new();
        uart::encode_command(&Command::SetRate { fs_hz: 1000 }, &mut cmd);
        port.write_all(&cmd).unwrap();
        let (samples, decoder) = read_uart(&mut port, Duration::from_secs(10));
        let elapsed = t0.elapsed();
        let (ending, _) = handle.join().unwrap().unwrap();
        assert_eq!(ending, Ending::Duration);
        assert!(decoder.stats().lost_samples() == 0, "{}", decoder.stats());
        // Paced: 1.2 s of board time took about that long.
        assert!(elapsed >= Duration::from_millis(1000), "{elapsed:?}");
        // Some samples 5 ms apart, then 1 ms apart once SET_RATE took effect.
        let steps: Vec<u64> = samples
            .windows(2)
            .map(|w| w[1].board_time_us - w[0].board_time_us)
            .collect();
        assert!(steps.contains(&1000), "{steps:?}");
        let first_fast = steps.iter().position(|&s| s == 1000).unwrap();
        assert!(steps[first_fast..].iter().all(|&s| s == 1000));
        assert!(steps[..first_fast].iter().all(|&s| s == 5000));
        assert!(samples.len() > 1000, "{}", samples.len());
    }

    #[test]
    fn stops_on_the_flag_and_on_disconnect() {
        let a = args(&["--disconnect-after", "0.3"]);
        let (path, _stop, handle) = start(a);
        let mut port = open(&path);
        let t0 = Instant::now();
        let (samples, _) = read_uart(&mut port, Duration::from_secs(10));
        assert!(t0.elapsed() < Duration::from_secs(5));
        let (ending, stats) = handle.join().unwrap().unwrap();
        assert_eq!(ending, Ending::Disconnected);
        assert_eq!(stats.samples, 150);
        assert!(samples.len() <= 150);

        // Nobody reads: the stop flag still ends it promptly.
        let (_path, stop, handle) = start(args(&["--as-fast-as-possible"]));
        thread::sleep(Duration::from_millis(300));
        stop.store(true, Ordering::SeqCst);
        let t0 = Instant::now();
        let (ending, stats) = handle.join().unwrap().unwrap();
        assert_eq!(ending, Ending::Stopped);
        assert!(t0.elapsed() < Duration::from_secs(2));
        assert!(stats.samples > 0);
        assert!(summary(ending, &stats).starts_with("stopped: "));
    }

    #[test]
    fn can_link_without_can_says_why() {
        let a = args(&["--link", "can:vcan0", "--duration", "0.2"]);
        let flag = Arc::new(AtomicBool::new(false));
        let mut announced = Vec::new();
        let result = serve(&a, &StopFlag::Flag(flag), &mut |p| {
            announced.push(p.to_owned());
            Ok(())
        });
        match result {
            Err(e) => {
                let msg = format!("{e:#}");
                eprintln!("{msg}");
                assert!(
                    msg.contains("this kernel has no CAN support")
                        || msg.contains("no CAN interface `vcan0`")
                        || !cfg!(target_os = "linux"),
                    "{msg}"
                );
                assert!(msg.contains("can:vcan0"), "{msg}");
                assert!(
                    announced.is_empty(),
                    "nothing announced before the socket opened"
                );
            }
            Ok((ending, stats)) => {
                eprintln!(
                    "skipping the no-CAN check: this machine has a CAN interface vcan0 \
                     (the board sent {} frames on it)",
                    stats.frames
                );
                assert_eq!(ending, Ending::Duration);
                assert_eq!(announced, ["vcan0"]);
                assert_eq!(stats.samples, 100);
                assert_eq!(stats.frames, 3 * 100 + 2);
            }
        }
    }

    /// A bus that keeps the frames, and is full for a while when asked.
    #[derive(Debug, Default)]
    struct FakeBus {
        frames: Vec<CanFrame>,
        /// Sends refused with `Bus` (full queue) from this many sent on…
        full_from: Option<usize>,
        /// …this many times.
        full_for: usize,
        refused: usize,
    }

    impl CanFrameSink for FakeBus {
        fn send_frame(&mut self, frame: &CanFrame) -> std::result::Result<(), SourceError> {
            if self.full_from.is_some_and(|n| self.frames.len() >= n)
                && self.refused < self.full_for
            {
                self.refused += 1;
                return Err(SourceError::new(ErrorKind::Bus, "transmit queue full"));
            }
            self.frames.push(*frame);
            Ok(())
        }
    }

    fn decode_frames(frames: &[CanFrame]) -> (Vec<RawSample>, DecodeStats) {
        let mut d = CanDecoder::with_defaults(CanLayout::acc8r().unwrap());
        let mut samples = Vec::new();
        for f in frames {
            d.push_with(f, None, &mut |e| {
                if let CanEvent::Sample(s) = e {
                    samples.push(s.raw);
                }
            });
        }
        (samples, *d.stats())
    }

    #[test]
    fn can_loop_paced_sends_the_simulation_in_real_time() {
        let a = args(&["--link", "can:x", "--duration", "0.4", "--rate", "200"]);
        let mut wire = a.wire().unwrap();
        let mut bus = FakeBus::default();
        let stop = StopFlag::Flag(Arc::new(AtomicBool::new(false)));
        let t0 = Instant::now();
        let (ending, discarded) = send_frames(&a, &mut wire, &mut bus, &stop).unwrap();
        let elapsed = t0.elapsed();
        assert_eq!((ending, discarded), (Ending::Duration, 0));
        // 80 samples 5 ms apart: the last one due at 395 ms.
        assert!(elapsed >= Duration::from_millis(390), "{elapsed:?}");
        assert!(elapsed < Duration::from_secs(3), "{elapsed:?}");
        assert_eq!(bus.frames.len(), 3 * 80 + 2);
        assert_eq!(wire.stats().frames, bus.frames.len() as u64);
        let (samples, stats) = decode_frames(&bus.frames);
        let mut sim = sim::Simulation::new(&a.mock_config().unwrap()).unwrap();
        let expected: Vec<RawSample> = (0..80).map(|_| sim.next_sample().0).collect();
        assert_eq!(samples, expected, "{stats}");
        assert!(stats.is_clean(), "{stats}");
    }

    #[test]
    fn can_loop_full_queue_discards_when_paced_and_waits_when_fast() {
        // Paced: the queue is full at frame 30; that sample and the next
        // 100 ms of board time are discarded, then sending resumes.
        let a = args(&["--link", "can:x", "--duration", "0.5", "--rate", "200"]);
        let mut wire = a.wire().unwrap();
        let mut bus = FakeBus {
            full_from: Some(30),
            full_for: 1,
            ..FakeBus::default()
        };
        let stop = StopFlag::Flag(Arc::new(AtomicBool::new(false)));
        let (ending, discarded) = send_frames(&a, &mut wire, &mut bus, &stop).unwrap();
        assert_eq!(ending, Ending::Duration);
        // Sample 9 (frames 29..31 after the two heartbeat frames) and the 19 after it.
        assert_eq!(discarded, 1 + 19);
        let (samples, stats) = decode_frames(&bus.frames);
        assert_eq!(samples.len(), 100 - 20, "{stats}");
        assert_eq!(stats.lost_samples(), 20, "{stats}");

        // As fast as possible: it waits, nothing is lost.
        let a = args(&[
            "--link",
            "can:x",
            "--duration",
            "0.5",
            "--as-fast-as-possible",
        ]);
        let mut wire = a.wire().unwrap();
        let mut bus = FakeBus {
            full_from: Some(30),
            full_for: 5,
            ..FakeBus::default()
        };
        let (ending, discarded) = send_frames(&a, &mut wire, &mut bus, &stop).unwrap();
        assert_eq!((ending, discarded, bus.refused), (Ending::Duration, 0, 5));
        let (samples, stats) = decode_frames(&bus.frames);
        assert_eq!(samples.len(), 250);
        assert!(stats.is_clean(), "{stats}");

        // Any other error ends the run with it; the stop flag ends it too.
        let mut wire = a.wire().unwrap();
        let mut bus = FakeBus {
            full_from: Some(0),
            full_for: usize::MAX,
            ..FakeBus::default()
        };
        let flag = Arc::new(AtomicBool::new(false));
        let stopper = {
            let flag = flag.clone();
            thread::spawn(move || {
                thread::sleep(Duration::from_millis(50));
                flag.store(true, Ordering::SeqCst);
            })
        };
        let (ending, _) = send_frames(&a, &mut wire, &mut bus, &StopFlag::Flag(flag)).unwrap();
        stopper.join().unwrap();
        assert_eq!(ending, Ending::Stopped);
        struct Gone;
        impl CanFrameSink for Gone {
            fn send_frame(&mut self, _: &CanFrame) -> std::result::Result<(), SourceError> {
                Err(SourceError::new(ErrorKind::Disconnected, "can:x went away"))
            }
        }
        let err = send_frames(&a, &mut a.wire().unwrap(), &mut Gone, &stop).unwrap_err();
        assert!(err.to_string().contains("went away"), "{err}");
    }

    #[test]
    fn can_summary_counts_frames() {
        let mut wire = args(&["--link", "can:x", "--garbage-prob", "1"])
            .wire()
            .unwrap();
        let mut frames = Vec::new();
        for _ in 0..10 {
            wire.next_frames(&mut frames);
        }
        let line = summary(Ending::Duration, wire.stats());
        assert!(
            line.contains(&format!("10 sent, {} frames;", frames.len())),
            "{line}"
        );
        assert!(line.contains("10 garbage bursts ("), "{line}");
    }

    #[test]
    fn slcan_adapter_on_a_pty() {
        let a = args(&["--link", "slcan", "--duration", "0.5"]);
        let (path, _stop, handle) = start(a);
        let mut port = open(&path);
        port.write_all(b"C\rS8\rV\rO\r").unwrap();
        let mut got = Vec::new();
        let mut buf = [0u8; 4096];
        let end = Instant::now() + Duration::from_secs(10);
        while Instant::now() < end {
            match port.read(&mut buf) {
                Ok(0) => break,
                Ok(n) => got.extend_from_slice(&buf[..n]),
                Err(e) if e.kind() == io::ErrorKind::TimedOut => {}
                Err(_) => break,
            }
        }
        handle.join().unwrap().unwrap();
        assert!(
            got.starts_with(b"\r\rV1010\r\r"),
            "{:?}",
            &got[..got.len().min(16)]
        );
        let lines = got
            .split(|&b| b == b'\r')
            .filter(|l| l.starts_with(b"t120"))
            .count();
        assert!(lines > 150, "{lines} ACC_A lines");
    }
}
