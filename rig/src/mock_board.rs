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
//! identifiers). The board always streams on CAN; with `--scenario driven`
//! a second, receiving socket takes the host's MOTOR_CMD frames to the
//! simulated hip drive between samples (paced runs only), whose MOTOR_FB
//! goes out with each sample.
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
//! writer that falls behind catches up at once. With `--max-lag-ms MS` a
//! writer more than MS behind (its process was not run for that long: a
//! loaded machine, or the emulated VM of `ci-vm/`, which stalls whole for
//! 40–200 ms) goes on from now instead: no burst of missed samples, board
//! time (the simulation's own clock) falls behind the wall clock by the
//! stall, and the run's last line says how often and by how much. A burst
//! would step the simulated drive through sample instants before the host
//! could answer them and trip its 50 ms watchdog, which a real board, whose
//! clock does not stall with the host, never does. In between, the host's bytes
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
//! With `--scenario driven`, a run in which the drive's watchdog tripped
//! ends with one more line ([`drive_watchdog_line`]): the board time of the
//! last trip and how long after the last command it came, which shows from
//! the board's side what a killed host left the drive to do.
//!
//! Closing the master side hangs up the pty: the reader's next read fails
//! (or, with `serialport`, reports a broken pipe) and the path disappears.
//! The slave side is held open by this process all along, without which the
//! master's I/O fails whenever no host has the port open.

use std::io::{self, Read, Write};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread;
use std::time::{Duration, Instant};

use acc8r_proto::CanFrame;
use anyhow::{anyhow, Context, Result};
use drivers::transport::CanFrameSink;
#[cfg(target_os = "linux")]
use drivers::transport::SocketCanSender;
use drivers::ErrorKind;
use serialport::{SerialPort, TTYPort};
use sim::wire::{BoardWire, WireStats};
use sim::MockConfig;

use crate::cli::MockBoardArgs;
use crate::config::RigConfig;
use crate::error::UsageError;
use crate::signal::StopFlag;
use crate::spec::BoardLink;
use drivers::clock::Pacer;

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

/// The simulation the flags and files describe (the same configuration as
/// `rig record --source mock:…`: [`crate::sources::sim_config`]).
pub fn mock_config(args: &MockBoardArgs) -> Result<MockConfig> {
    let rig = RigConfig::load_or_nominal(args.rig.as_deref())?;
    let (config, _board_toml) = crate::sources::sim_config(&args.sim_spec()?, &rig)?;
    Ok(config)
}

/// A wire for these flags, checked: a flag out of range or that does not
/// apply is a [`UsageError`].
pub fn board_wire(args: &MockBoardArgs) -> Result<BoardWire> {
    args.duration_s()?;
    args.max_lag()?;
    let faults = args.checked_faults()?;
    if args.slcan_open && args.link != BoardLink::Slcan {
        return Err(UsageError::new("--slcan-open needs --link slcan").into());
    }
    let config = mock_config(args)?;
    let mut wire = BoardWire::new(&config, args.link.wire_link(), faults)
        .map_err(|e| anyhow!("mock-board: {e}"))?;
    if args.slcan_open {
        wire.set_channel_open(true);
    }
    Ok(wire)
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

/// Runs `rig mock-board`: prints the port's path as the first line of
/// standard output, then serves the simulated board on it until the run
/// ends or `stop` is set.
pub fn run(args: &MockBoardArgs, stop: &StopFlag) -> Result<()> {
    // A closed stdout is no reason to stop serving; a full one is an error.
    let (ending, stats) = serve(args, stop, &mut |path| {
        crate::output::print(&format!("{path}\n")).map_err(|e| io::Error::other(format!("{e:#}")))
    })?;
    crate::diag!("mock-board: {}", summary(ending, &stats));
    Ok(())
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
    let drive = if s.motor_commands > 0 || s.motor_feedback_sent > 0 {
        format!(
            "; drive: {} MOTOR_CMD taken, {} MOTOR_FB sent",
            s.motor_commands, s.motor_feedback_sent
        )
    } else {
        String::new()
    };
    format!(
        "{why}: {} samples taken, {} sent, {volume}; {} host commands, {} refused{drive}; \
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

/// The simulated drive's watchdog line for the end of a run (none when the
/// board has no drive or its watchdog never tripped): when its last trip
/// happened and how long after the last command took effect, board time.
pub fn drive_watchdog_line(drive: &sim::DriveStats) -> Option<String> {
    let at = drive.watchdog_tripped_at_us?;
    let last = drive.watchdog_last_command_us?;
    Some(format!(
        "drive: watchdog tripped at board time {at} µs, {:.1} ms after the last command (at {last} µs), trips: {}",
        at.saturating_sub(last) as f64 * 1e-3,
        drive.watchdog_trips
    ))
}

/// Prints [`drive_watchdog_line`] for `wire`'s drive, if any.
fn report_drive(wire: &BoardWire) {
    if let Some(line) = wire
        .simulation()
        .drive()
        .and_then(|d| drive_watchdog_line(d.stats()))
    {
        crate::diag!("mock-board: {line}");
    }
}

/// The line that says a board is up, on standard error.
fn announce_board(args: &MockBoardArgs, board: &str, wire: &BoardWire) {
    crate::diag!(
        "mock-board: {board}: {} at {} Hz, seed {}{}; Ctrl-C to stop",
        args.scenario,
        wire.fs_hz(),
        args.seed,
        if args.as_fast_as_possible {
            ", as fast as possible"
        } else {
            ""
        }
    );
}

/// The next step of a run.
enum Step {
    /// The wire's next sample is due; its board time, µs.
    Due(u64),
    /// The run is over.
    End(Ending),
}

/// What the pty and CAN loops share: when the wire's next sample is due
/// (paced by board time unless `--as-fast-as-possible`) and when the run
/// ends (`--duration`, the stop flag).
struct Schedule {
    pacer: Option<Pacer>,
    duration_us: Option<u64>,
    /// `--max-lag-ms`: further behind than this, go on from now.
    max_lag: Option<Duration>,
    /// Times the board went on from now, and the wall time it gave up.
    resyncs: u64,
    lag_dropped: Duration,
}

impl Schedule {
    fn new(args: &MockBoardArgs) -> Self {
        Self {
            pacer: (!args.as_fast_as_possible).then(Pacer::new),
            duration_us: args.duration.map(|d| (d * 1e6).round() as u64),
            max_lag: args.max_lag().ok().flatten(),
            resyncs: 0,
            lag_dropped: Duration::ZERO,
        }
    }

    /// The `--max-lag-ms` line for the end of a run (none when it never applied).
    fn report(&self) {
        if self.resyncs > 0 {
            crate::diag!(
                "mock-board: fell more than {:.1} ms behind {} times; went on from then each time (board time now {:.1} ms behind the wall clock)",
                self.max_lag.unwrap_or_default().as_secs_f64() * 1e3,
                self.resyncs,
                self.lag_dropped.as_secs_f64() * 1e3
            );
        }
    }

    fn realtime(&self) -> bool {
        self.pacer.is_some()
    }

    /// Waits, when paced, until the wire's next sample is due, handing each
    /// slice of the wait (at most [`POLL`]) to `idle`.
    fn next(
        &mut self,
        wire: &mut BoardWire,
        stop: &StopFlag,
        idle: &mut dyn FnMut(&mut BoardWire, Duration) -> Result<()>,
    ) -> Result<Step> {
        if stop.is_set() {
            return Ok(Step::End(Ending::Stopped));
        }
        let due_us = wire.next_board_time_us();
        if self.duration_us.is_some_and(|d| due_us >= d) {
            return Ok(Step::End(Ending::Duration));
        }
        if let Some(pacer) = &mut self.pacer {
            let t_ns = due_us.saturating_mul(1000);
            if let Some(max) = self.max_lag {
                let late = std::time::Instant::now().saturating_duration_since(pacer.due(t_ns));
                if late > max {
                    self.resyncs += 1;
                    self.lag_dropped += late;
                    pacer.reset();
                }
            }
            loop {
                let wait = pacer
                    .due(due_us.saturating_mul(1000))
                    .saturating_duration_since(std::time::Instant::now());
                if wait.is_zero() || stop.is_set() {
                    break;
                }
                idle(wire, wait.min(POLL))?;
            }
            if stop.is_set() {
                return Ok(Step::End(Ending::Stopped));
            }
        }
        Ok(Step::Due(due_us))
    }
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
    let mut wire = board_wire(args)?;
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
    announce_board(args, &format!("{} board on {path}", args.link), &wire);
    let mut schedule = Schedule::new(args);
    let mut buf = Vec::with_capacity(2 * FAST_CHUNK);
    let mut watch = Watch::new(&wire);
    let mut until_input = FAST_INPUT_EVERY;
    let ending = loop {
        let mut answer = |wire: &mut BoardWire, wait: Duration| {
            answer_host(&mut port, wire, &mut watch, &mut buf, wait, stop)
        };
        if let Step::End(ending) = schedule.next(&mut wire, stop, &mut answer)? {
            break ending;
        }
        let Some(_tick) = wire.next_sample(&mut buf) else {
            break Ending::Disconnected;
        };
        watch.report(&wire);
        if schedule.realtime() {
            port.send(&mut buf, stop)?;
        } else {
            until_input = until_input.saturating_sub(1);
            if buf.len() >= FAST_CHUNK || until_input == 0 {
                until_input = FAST_INPUT_EVERY;
                port.send(&mut buf, stop)?;
                answer_host(
                    &mut port,
                    &mut wire,
                    &mut watch,
                    &mut buf,
                    Duration::ZERO,
                    stop,
                )?;
            }
        }
    };
    schedule.report();
    report_drive(&wire);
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

/// Reads the host's bytes (waiting at most `wait`) and sends the wire's
/// answers (UART commands, SLCAN adapter replies) through `buf`.
fn answer_host(
    port: &mut Port,
    wire: &mut BoardWire,
    watch: &mut Watch,
    buf: &mut Vec<u8>,
    wait: Duration,
    stop: &StopFlag,
) -> Result<()> {
    let mut input = [0u8; 256];
    let n = port.read(&mut input, wait)?;
    if n > 0 {
        wire.receive(&input[..n], buf);
        watch.report(wire);
        port.send(buf, stop)?;
    }
    Ok(())
}

/// `serve` for `can:IFACE`: the frames on a SocketCAN interface (Linux:
/// elsewhere SocketCAN does not exist).
fn serve_can(
    args: &MockBoardArgs,
    iface: &str,
    stop: &StopFlag,
    announce: &mut dyn FnMut(&str) -> io::Result<()>,
) -> Result<(Ending, WireStats)> {
    #[cfg(not(target_os = "linux"))]
    {
        let _ = (args, stop, announce);
        anyhow::bail!(
            "mock-board: --link can:{iface}: SocketCAN exists only on Linux; use --link slcan here"
        )
    }
    #[cfg(target_os = "linux")]
    {
        let mut wire = board_wire(args)?;
        let mut bus = SocketCanSender::open(iface, POLL)
            .map_err(|e| anyhow!("mock-board: cannot send on can:{iface}: {e}"))?;
        // The simulated drive listens for MOTOR_CMD on the same interface,
        // through a thread of its own so the sample loop never waits on it.
        let host = match wire.simulation().drive() {
            Some(_) => Some(host_frames(iface)?),
            None => None,
        };
        announce(iface).context("cannot print the interface's name")?;
        announce_board(args, &format!("CAN board on {iface}"), &wire);
        let (ending, discarded) =
            send_frames_with_host(args, &mut wire, &mut bus, host.as_ref(), stop)?;
        if discarded > 0 {
            crate::diag!(
                "mock-board: {discarded} samples discarded (or cut short) while the transmit queue of {iface} was full"
            );
        }
        Ok((ending, *wire.stats()))
    }
}

/// A thread receiving the host's MOTOR_CMD frames on `iface`, handing them
/// over a channel; it ends when the receiver is dropped or the interface fails.
#[cfg(target_os = "linux")]
fn host_frames(iface: &str) -> Result<Receiver<CanFrame>> {
    use drivers::link::{FrameLink, FrameRead, SocketCanConfig, SocketCanLink};
    let motor_cmd = acc8r_proto::can::CanLayout::acc8r()
        .map_err(|e| anyhow!("the built-in ACC8-R CAN layout is unusable: {e}"))?
        .messages()
        .find(|(name, ..)| *name == "MOTOR_CMD")
        .map(|(_, id, ext)| (id, ext));
    let mut config = SocketCanConfig::new(iface);
    config.kernel_timestamps = false;
    config.error_frames = false;
    // Only MOTOR_CMD wakes this thread: the board's own 3000+ frames/s
    // would otherwise be received here too (at 2 kHz, under emulation, that
    // alone cost the board its real-time pace; ci-vm, docs/socketcan-vm.md).
    if let Some((id, false)) = motor_cmd {
        if let Ok(id) = u16::try_from(id) {
            config = config.only_standard_id(id);
        }
    }
    let mut link = SocketCanLink::open(&config)
        .map_err(|e| anyhow!("mock-board: cannot receive on can:{iface}: {e}"))?;
    let (tx, rx) = mpsc::channel();
    thread::Builder::new()
        .name("mock-board-can-rx".into())
        .spawn(move || loop {
            match link.recv(POLL) {
                Ok(Some(FrameRead::Frame { frame, .. })) => {
                    if motor_cmd == Some((frame.id, frame.extended)) && tx.send(frame).is_err() {
                        return;
                    }
                }
                Ok(_) => {}
                Err(_) => return,
            }
        })
        .context("cannot start the CAN receive thread")?;
    Ok(rx)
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
    send_frames_with_host(args, wire, bus, None, stop)
}

/// [`send_frames`], with the MOTOR_CMD frames the host sent (`host`, from
/// [`host_frames`]' thread) handed to the simulated drive before each sample
/// (they take effect at it).
pub fn send_frames_with_host(
    args: &MockBoardArgs,
    wire: &mut BoardWire,
    bus: &mut dyn CanFrameSink,
    host: Option<&Receiver<CanFrame>>,
    stop: &StopFlag,
) -> Result<(Ending, u64)> {
    let mut schedule = Schedule::new(args);
    let realtime = schedule.realtime();
    let mut frames = Vec::with_capacity(16);
    // Paced: samples discarded on a full transmit queue, and until when.
    let mut discarded = 0u64;
    let mut blocked_until_us = None;
    let give = |wire: &mut BoardWire, frame: CanFrame| {
        wire.push_host(sim::wire::WireData::Frames(std::slice::from_ref(&frame)));
    };
    let mut sleep = |wire: &mut BoardWire, wait: Duration| {
        match host {
            Some(rx) => {
                if let Ok(frame) = rx.recv_timeout(wait) {
                    give(wire, frame);
                }
            }
            None => thread::sleep(wait),
        }
        Ok(())
    };
    let ending = 'run: loop {
        let due_us = match schedule.next(wire, stop, &mut sleep)? {
            Step::Due(due_us) => due_us,
            Step::End(ending) => break ending,
        };
        // What the host sent by now takes effect at this sample.
        if let Some(rx) = host {
            while let Ok(frame) = rx.try_recv() {
                give(wire, frame);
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
                            crate::diag!(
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
    schedule.report();
    report_drive(wire);
    Ok((ending, discarded))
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
            crate::diag!("mock-board: {t:.3} s: host sent {what}");
        }
        if wire.is_channel_open() != self.open {
            self.open = wire.is_channel_open();
            let what = if self.open { "opened" } else { "closed" };
            crate::diag!("mock-board: {t:.3} s: host {what} the SLCAN channel");
        }
        if wire.fs_hz() != self.fs_hz {
            self.fs_hz = wire.fs_hz();
            crate::diag!("mock-board: {t:.3} s: sample rate now {} Hz", self.fs_hz);
        }
        let rejected = wire.stats().rejected_commands;
        if rejected != self.rejected {
            crate::diag!(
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
            Err(e) if nothing_yet(&e) => Ok(0),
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
                        crate::diag!(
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
            crate::diag!(
                "mock-board: {} bytes discarded while nobody read the port",
                self.discarded_bytes
            );
        }
    }
}

/// An I/O error that only means "not now" (a timeout, a full buffer, a
/// signal): try again.
fn nothing_yet(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::TimedOut | io::ErrorKind::WouldBlock | io::ErrorKind::Interrupted
    )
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
                Err(e) if nothing_yet(&e) => {}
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
    use crate::cli::{self, Cli};
    use acc8r_proto::can::{CanDecoder, CanEvent, CanLayout};
    use acc8r_proto::frame::CanFrame;
    use acc8r_proto::stats::DecodeStats;
    use acc8r_proto::uart::{self, UartDecoder, UartEvent};
    use acc8r_proto::RawSample;
    use clap::Parser;
    use drivers::source::Command;
    use drivers::SourceError;
    use sim::wire::Link;

    /// `rig mock-board ARGV…` as the binary parses it.
    fn try_args(argv: &[&str]) -> Result<MockBoardArgs, clap::Error> {
        let cli = Cli::try_parse_from(["rig", "mock-board"].iter().chain(argv))?;
        match cli.command {
            cli::Command::MockBoard(a) => Ok(a),
            other => panic!("not mock-board: {other:?}"),
        }
    }

    fn args(argv: &[&str]) -> MockBoardArgs {
        try_args(argv).unwrap()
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

    /// `--max-lag-ms`: a board held up for longer than the lag goes on from
    /// now (the next sample is one period later, not due at once); without
    /// it the missed samples are all due at once.
    #[test]
    fn max_lag_goes_on_from_now_instead_of_bursting() {
        let stop = StopFlag::Flag(Arc::new(AtomicBool::new(false)));
        for (argv, want_resync) in [(&["--max-lag-ms", "5"][..], true), (&[][..], false)] {
            let a = args(argv);
            let mut wire = board_wire(&a).unwrap();
            let mut schedule = Schedule::new(&a);
            let mut idle = |_: &mut BoardWire, wait: Duration| {
                thread::sleep(wait);
                Ok(())
            };
            let mut frames = Vec::new();
            for k in 0..3 {
                assert!(matches!(
                    schedule.next(&mut wire, &stop, &mut idle).unwrap(),
                    Step::Due(_)
                ));
                let _ = wire.next_sample(&mut frames);
                if k == 0 {
                    thread::sleep(Duration::from_millis(60)); // the process held up: 30 samples at 500 Hz
                }
            }
            // Sample 3 is due 2 ms after sample 2 when the board went on from
            // sample 1; at once (60 ms late) when it catches up.
            let due = schedule
                .pacer
                .as_mut()
                .unwrap()
                .due(wire.next_board_time_us() * 1000);
            let late = Instant::now().saturating_duration_since(due);
            assert_eq!(schedule.resyncs > 0, want_resync, "{argv:?}");
            if !want_resync {
                assert!(late >= Duration::from_millis(50), "{argv:?}: {late:?}");
            }
        }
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
        let wire = board_wire(&a).unwrap();
        assert!(wire.is_channel_open());
        assert_eq!(wire.fs_hz(), 1000);
        let d = args(&[]);
        assert_eq!(
            (d.link.clone(), d.seed, d.rate),
            (BoardLink::Uart, 1, 500.0)
        );
        assert!(d.faults().is_none());
        for bad in ["can", "can:", "can: x", "serial", "vcan0"] {
            assert!(try_args(&["--link", bad]).is_err(), "{bad}");
        }
        let c = args(&["--link", "can:vcan0", "--drop-prob", "0.01"]);
        assert_eq!(
            c.link,
            BoardLink::Can {
                iface: "vcan0".into()
            }
        );
        assert_eq!(c.link.to_string(), "can:vcan0");
        assert_eq!(board_wire(&c).unwrap().link(), Link::Can);
        assert!(board_wire(&args(&["--link", "can:vcan0", "--slcan-open"])).is_err());
        // Flags that parse but cannot be used: usage errors naming the flag.
        for bad in [
            &["--rate", "50"][..],
            &["--scenario", "jump"],
            &["--duration", "0"],
            &["--corrupt-prob", "2"],
            &["--disconnect-after", "inf"],
            &["--slcan-open"],
            &["--max-lag-ms", "0"],
        ] {
            let err = board_wire(&args(bad)).unwrap_err();
            assert!(crate::error::is_usage(&err), "{bad:?}: {err:#}");
            assert!(err.to_string().starts_with(bad[0]), "{bad:?}: {err:#}");
        }
    }

    #[test]
    fn serves_the_uart_stream_on_a_pty_and_drains_at_the_end() {
        let a = args(&["--as-fast-as-possible", "--duration", "2", "--seed", "5"]);
        let config = mock_config(&a).unwrap();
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
        let mut wire = board_wire(&a).unwrap();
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
        let mut sim = sim::Simulation::new(&mock_config(&a).unwrap()).unwrap();
        let expected: Vec<RawSample> = (0..80).map(|_| sim.next_sample().0).collect();
        assert_eq!(samples, expected, "{stats}");
        assert!(stats.is_clean(), "{stats}");
    }

    #[test]
    fn can_loop_full_queue_discards_when_paced_and_waits_when_fast() {
        // Paced: the queue is full at frame 30; that sample and the next
        // 100 ms of board time are discarded, then sending resumes.
        let a = args(&["--link", "can:x", "--duration", "0.5", "--rate", "200"]);
        let mut wire = board_wire(&a).unwrap();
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
        let mut wire = board_wire(&a).unwrap();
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
        let mut wire = board_wire(&a).unwrap();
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
        let err = send_frames(&a, &mut board_wire(&a).unwrap(), &mut Gone, &stop).unwrap_err();
        assert!(err.to_string().contains("went away"), "{err}");
    }

    #[test]
    fn can_summary_counts_frames() {
        let mut wire = board_wire(&args(&["--link", "can:x", "--garbage-prob", "1"])).unwrap();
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
