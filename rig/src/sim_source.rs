//! The simulated rig behind the [`Source`] trait (`mock:free-swing`,
//! `mock:forced`, `mock:driven`), in two layers:
//!
//! * [`SimulatedBoard`] (the default, `--mock-link uart|slcan|can`): the
//!   simulated board's wire output — UART packets, SLCAN adapter lines or CAN
//!   frames, with the board's own STATUS and TIME schedule and any injected
//!   faults — goes through an in-memory link into the REAL transport source
//!   (`SerialSource`, `SlcanSource`, `CanBusSource`) and so through the real
//!   decoders, exactly as a board on a port would. Host commands (START, the
//!   SLCAN C/S8/O handshake, and MOTOR_CMD from [`Source::control`]'s
//!   `send_motor`, encoded by the real transport) go back to the simulated
//!   board and its drive; the drive's MOTOR_FB comes out with each sample. Host time is the
//!   simulation's true time, so a drifting board clock shows as on hardware.
//! * [`MockSource`] (`--mock-link none`): the simulation's samples handed over
//!   directly, for speed comparisons; no decoder runs. Host time is the
//!   simulation's true time here too.

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use acc8r_proto::DecodeStats;
use acc8r_proto::{BoardStatus, CanFrame};
use drivers::link::{ByteLink, CanFrameSink, Chunk, FrameLink, FrameRead};
use drivers::transport::{
    CanBusConfig, CanBusSource, SerialConfig, SerialSource, SlcanConfig, SlcanSource,
};
use drivers::{
    BoardTimeProvenance, CanTap, Control, ErrorKind, Layer, SampleEvent, Source, SourceError,
    SourceEvent, SourceInfo,
};
use estimator::PendulumState;
use sim::wire::{BoardWire, Faults, Link, WireData};
use sim::{MockConfig, MockError, Simulation, MOCK_FIRMWARE};

/// How `mock:` sources reach the host: through a simulated link and the real
/// decoders, or directly.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum MockLink {
    /// The board's UART packets into `SerialSource` (the default).
    #[default]
    Uart,
    /// The board's CAN frames through a simulated SLCAN adapter into `SlcanSource`.
    Slcan,
    /// The board's CAN frames into `CanBusSource`.
    Can,
    /// No link, no decoder: the simulation's samples as they are.
    None,
}

impl MockLink {
    /// Every name, for messages.
    pub const NAMES: &'static str = "uart, slcan, can, none";

    /// The link for `uart`, `slcan`, `can` or `none`.
    pub fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "uart" => Self::Uart,
            "slcan" => Self::Slcan,
            "can" => Self::Can,
            "none" => Self::None,
            _ => return None,
        })
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Uart => "uart",
            Self::Slcan => "slcan",
            Self::Can => "can",
            Self::None => "none",
        }
    }

    fn wire(self) -> Option<Link> {
        match self {
            Self::Uart => Some(Link::Uart),
            Self::Slcan => Some(Link::Slcan),
            Self::Can => Some(Link::Can),
            Self::None => None,
        }
    }
}

impl std::fmt::Display for MockLink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Opens the simulated rig for `config` on `link` with `faults` on the wire
/// (faults need a link: refused with `MockLink::None`).
pub fn open(
    config: &MockConfig,
    link: MockLink,
    faults: Faults,
) -> Result<Box<dyn Source>, String> {
    match link.wire() {
        None => {
            if !faults.is_none() {
                return Err("faults need a link: --mock-link none has no wire to damage".into());
            }
            Ok(Box::new(
                MockSource::new(config).map_err(|e| e.to_string())?,
            ))
        }
        Some(_) => Ok(Box::new(SimulatedBoard::new(config, link, faults)?)),
    }
}

/// What both sources report of `sim`: `port` and the details beyond the
/// simulation's own.
fn mock_info(sim: &Simulation, port: Option<String>, extra: Vec<(String, String)>) -> SourceInfo {
    let mut details = sim.details();
    details.extend(extra);
    SourceInfo {
        backend: "mock".to_owned(),
        spec: format!("mock:{}", sim.scenario().name()),
        port,
        firmware: Some(format!("mock {}.{}", MOCK_FIRMWARE.0, MOCK_FIRMWARE.1)),
        sample_rate_hz: Some(sim.fs_hz()),
        phases: sim.phases(),
        details,
    }
}

/// The first seq past the configured duration (none: no end).
fn end_seq(config: &MockConfig, fs_hz: f64) -> Option<u64> {
    config.duration_s.map(|d| (d * fs_hz).round() as u64)
}

/// Sim-side state shared by the in-memory link and the source around it.
#[derive(Debug)]
struct Shared {
    wire: BoardWire,
    /// Truth of the samples on the wire that the decoder has not yielded yet, by seq.
    truth: VecDeque<(u64, PendulumState)>,
    /// No more samples: the duration was reached.
    exhausted: bool,
    /// Samples at or after this seq are not sent (the configured duration).
    end_seq: Option<u64>,
}

/// A simulation whose state is no longer finite has failed: the source
/// fails (the recording ends by an error, exit 1, finished and readable up
/// to the last finite sample) rather than recording nulls and saturated
/// counts. The rig file's physical bounds make this rare; it is the last
/// guard.
fn finite_state(truth: &PendulumState, t_s: f64) -> Result<(), SourceError> {
    if truth.values().iter().all(|v| v.is_finite()) {
        return Ok(());
    }
    Err(SourceError::new(
        ErrorKind::Config,
        format!(
            "the simulation's state became non-finite at t = {} s (θ1 {}, θ2 {} rad): the rig \
             file's [dynamics] cannot be integrated; the recording stops at the last finite \
             sample",
            crate::text::num(t_s),
            crate::text::num(truth.theta1_rad),
            crate::text::num(truth.theta2_rad)
        ),
    ))
}

/// Truths kept at most for samples the decoder has not yielded: those lost
/// to faults are never asked for, and must not pile up (4096 samples: 8 s
/// at 500 Hz, far beyond what a decoder holds back).
const TRUTH_KEPT: usize = 4096;

/// Ticks pulled per read at most while the board sends nothing (stopped, a
/// closed SLCAN channel), before the read reports a timeout.
const IDLE_TICKS: usize = 64;

impl Shared {
    /// The next tick's wire output into `out` (bytes or frames), with the
    /// truth of its sample kept and its true time returned; `Ok(None)` when
    /// nothing more will come, `Err` once the board vanished.
    fn pull(&mut self, mut out: impl FnMut(WireData<'_>)) -> Result<Option<u64>, SourceError> {
        for _ in 0..IDLE_TICKS {
            if self.end_seq.is_some_and(|end| self.wire.next_seq() >= end) {
                self.exhausted = true;
                return Ok(None);
            }
            let Some(tick) = self.wire.pull() else {
                return Err(SourceError::new(
                    ErrorKind::Disconnected,
                    "the simulated board vanished (--disconnect-after)",
                ));
            };
            finite_state(&tick.tick.truth, tick.tick.true_time_s)?;
            let t_ns = (tick.tick.true_time_s * 1e9).round().max(0.0) as u64;
            if tick.tick.sent {
                self.truth
                    .push_back((tick.tick.sample.seq, tick.tick.truth));
                while self.truth.len() > TRUTH_KEPT {
                    self.truth.pop_front();
                }
            }
            if !tick.data.is_empty() {
                out(tick.data);
                return Ok(Some(t_ns));
            }
        }
        Ok(None)
    }

    fn truth_of(&mut self, seq: u64) -> Option<PendulumState> {
        while let Some(&(s, truth)) = self.truth.front() {
            if s > seq {
                return None;
            }
            self.truth.pop_front();
            if s == seq {
                return Some(truth);
            }
        }
        None
    }
}

type SharedRef = Arc<Mutex<Shared>>;

fn lock(shared: &SharedRef) -> std::sync::MutexGuard<'_, Shared> {
    shared.lock().unwrap_or_else(PoisonError::into_inner)
}

/// The simulated board's byte side (UART, SLCAN): reads pull the next tick's
/// bytes, writes are host commands to the board.
#[derive(Debug)]
struct SimByteLink {
    shared: SharedRef,
    pending: Vec<u8>,
    pending_time_ns: Option<u64>,
    name: String,
}

impl SimByteLink {
    fn new(shared: &SharedRef, name: String) -> Box<Self> {
        Box::new(Self {
            shared: shared.clone(),
            pending: Vec::new(),
            pending_time_ns: None,
            name,
        })
    }
}

impl ByteLink for SimByteLink {
    fn read(&mut self, buf: &mut [u8], _timeout: Duration) -> Result<Option<Chunk>, SourceError> {
        if self.pending.is_empty() {
            let pending = &mut self.pending;
            match lock(&self.shared).pull(|d| pending.extend_from_slice(d.bytes()))? {
                Some(t) => self.pending_time_ns = Some(t),
                None => return Ok(None),
            }
        }
        let n = buf.len().min(self.pending.len());
        buf[..n].copy_from_slice(&self.pending[..n]);
        self.pending.drain(..n);
        Ok(Some(Chunk {
            len: n,
            host_time_ns: self.pending_time_ns,
        }))
    }

    fn write_all(&mut self, bytes: &[u8], _timeout: Duration) -> Result<(), SourceError> {
        lock(&self.shared).wire.push_host(WireData::Bytes(bytes));
        Ok(())
    }

    fn name(&self) -> &str {
        &self.name
    }
}

/// The simulated board's CAN side: receives pull the next tick's frames.
#[derive(Debug)]
struct SimFrameLink {
    shared: SharedRef,
    pending: VecDeque<CanFrame>,
    pending_time_ns: Option<u64>,
    name: String,
}

impl CanFrameSink for SimFrameLink {
    fn send_frame(&mut self, frame: &CanFrame) -> Result<(), SourceError> {
        lock(&self.shared)
            .wire
            .push_host(WireData::Frames(std::slice::from_ref(frame)));
        Ok(())
    }
}

impl FrameLink for SimFrameLink {
    fn recv(&mut self, _timeout: Duration) -> Result<Option<FrameRead>, SourceError> {
        if self.pending.is_empty() {
            let pending = &mut self.pending;
            match lock(&self.shared).pull(|d| pending.extend(d.frames().iter().copied()))? {
                Some(t) => self.pending_time_ns = Some(t),
                None => return Ok(None),
            }
        }
        Ok(self.pending.pop_front().map(|frame| FrameRead::Frame {
            frame,
            host_time_ns: self.pending_time_ns,
        }))
    }

    fn name(&self) -> &str {
        &self.name
    }
}

/// The simulated rig through a simulated link and the real transport source
/// and decoders (see the module docs). Truth is attached to each decoded
/// sample by its seq; the stream ends ([`SourceEvent::EndOfStream`]) when
/// the configured duration is reached, and a `--disconnect-after` fault ends
/// it with a `Disconnected` error, as an unplugged board would.
#[allow(missing_debug_implementations)]
pub struct SimulatedBoard {
    inner: Box<dyn Source>,
    shared: SharedRef,
    link: MockLink,
    info: SourceInfo,
    ended: bool,
    started: bool,
}

impl SimulatedBoard {
    /// The board for `config` on `link` (not [`MockLink::None`]) with `faults`.
    pub fn new(config: &MockConfig, link: MockLink, faults: Faults) -> Result<Self, String> {
        let wire_link = link
            .wire()
            .ok_or_else(|| "SimulatedBoard needs a link (uart, slcan or can)".to_string())?;
        let wire = BoardWire::new(config, wire_link, faults).map_err(|e| e.to_string())?;
        let name = format!("simulated {} link", link.name());
        let mut extra = vec![("mock_link".to_owned(), link.name().to_owned())];
        if !faults.is_none() {
            extra.push(("faults".into(), format!("{faults:?}")));
        }
        let info = mock_info(wire.simulation(), Some(name.clone()), extra);
        let shared = Arc::new(Mutex::new(Shared {
            end_seq: end_seq(config, wire.simulation().fs_hz()),
            wire,
            truth: VecDeque::new(),
            exhausted: false,
        }));
        let inner: Box<dyn Source> = match link {
            MockLink::Uart => Box::new(SerialSource::from_link(
                SimByteLink::new(&shared, name),
                SerialConfig::default(),
            )),
            MockLink::Slcan => Box::new(
                SlcanSource::from_link(
                    SimByteLink::new(&shared, name),
                    SlcanConfig::new().map_err(|e| e.to_string())?,
                )
                .map_err(|e| e.to_string())?,
            ),
            MockLink::Can => Box::new(
                CanBusSource::from_link(
                    Box::new(SimFrameLink {
                        shared: shared.clone(),
                        pending: VecDeque::new(),
                        pending_time_ns: None,
                        name,
                    }),
                    CanBusConfig::new().map_err(|e| e.to_string())?,
                )
                .map_err(|e| e.to_string())?,
            ),
            MockLink::None => unreachable!("refused above"),
        };
        Ok(Self {
            inner,
            shared,
            link,
            info,
            ended: false,
            started: false,
        })
    }

    /// The link the samples go through.
    pub fn link(&self) -> MockLink {
        self.link
    }
}

impl Source for SimulatedBoard {
    fn start(&mut self) -> Result<(), SourceError> {
        self.inner.start()?;
        self.started = true;
        Ok(())
    }

    fn next_event(&mut self, timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        if !self.started {
            return Err(SourceError::not_started(&self.info.spec));
        }
        if self.ended {
            return Ok(Some(SourceEvent::EndOfStream));
        }
        match self.inner.next_event(timeout)? {
            Some(SourceEvent::Sample(mut ev)) => {
                ev.truth = lock(&self.shared).truth_of(ev.raw.seq);
                Ok(Some(SourceEvent::Sample(ev)))
            }
            Some(other) => Ok(Some(other)),
            None if lock(&self.shared).exhausted => {
                self.ended = true;
                Ok(Some(SourceEvent::EndOfStream))
            }
            None => Ok(None),
        }
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
        self.inner.stop()
    }

    fn info(&self) -> SourceInfo {
        self.info.clone()
    }

    fn decode_stats(&self) -> Vec<(Layer, DecodeStats)> {
        self.inner.decode_stats()
    }

    fn can_tap(&mut self) -> Option<&mut dyn CanTap> {
        self.inner.can_tap()
    }

    fn control(&mut self) -> Option<&mut dyn Control> {
        self.inner.control()
    }
}

/// The simulated rig as a [`Source`]: yields a sample per call (and a STATUS
/// heartbeat each `status_interval_s`), never waits, ends only if a duration
/// was set. Truth rides along in [`SampleEvent::truth`]; board time is the
/// simulated board's own ([`BoardTimeProvenance::Native`]); host time is the
/// simulation's true time of the sample, ns from its start. [`Source::stop`]
/// pauses and [`Source::start`] resumes where it left off: the simulated clock
/// only advances as samples are taken. Its [`Source::control`] takes hip-drive
/// commands straight to the simulated drive (`mock:driven`; each takes effect
/// at the next sample, as on a link), and each sample is followed by the
/// drive's [`SourceEvent::MotorFeedback`]; board commands (START, STOP,
/// SET_RATE) are `Unsupported` without a link.
#[derive(Debug, Clone)]
pub struct MockSource {
    sim: Simulation,
    started: bool,
    end_seq: Option<u64>,
    status_every: Option<u64>,
    next_status_seq: u64,
    /// The drive's feedback for the sample just handed out.
    feedback: Option<acc8r_proto::MotorFeedback>,
}

impl MockSource {
    /// A source for `config` (validated as by [`Simulation::new`]).
    pub fn new(config: &MockConfig) -> Result<Self, MockError> {
        let sim = Simulation::new(config)?;
        let fs = sim.fs_hz();
        Ok(Self {
            end_seq: end_seq(config, fs),
            status_every: config
                .status_interval_s
                .map(|s| ((s * fs).round() as u64).max(1)),
            next_status_seq: 0,
            feedback: None,
            started: false,
            sim,
        })
    }

    /// The spec string, e.g. `mock:free-swing`.
    pub fn spec(&self) -> String {
        format!("mock:{}", self.sim.scenario().name())
    }

    /// The simulation inside.
    pub fn simulation(&self) -> &Simulation {
        &self.sim
    }

    fn status(&self) -> BoardStatus {
        BoardStatus {
            fw_major: MOCK_FIRMWARE.0,
            fw_minor: MOCK_FIRMWARE.1,
            fs_hz: self.sim.fs_hz() as u16,
            state: 1,
            error_count: 0,
        }
    }
}

impl Source for MockSource {
    fn start(&mut self) -> Result<(), SourceError> {
        self.started = true;
        Ok(())
    }

    fn next_event(&mut self, _timeout: Duration) -> Result<Option<SourceEvent>, SourceError> {
        if !self.started {
            return Err(SourceError::not_started(&self.spec()));
        }
        if let Some(feedback) = self.feedback.take() {
            return Ok(Some(SourceEvent::MotorFeedback {
                feedback,
                host_time_ns: None,
            }));
        }
        let seq = self.sim.next_seq();
        if self.end_seq.is_some_and(|end| seq >= end) {
            return Ok(Some(SourceEvent::EndOfStream));
        }
        if let Some(every) = self.status_every {
            if seq >= self.next_status_seq {
                self.next_status_seq = seq.saturating_add(every);
                return Ok(Some(SourceEvent::Status {
                    status: self.status(),
                    host_time_ns: None,
                }));
            }
        }
        // Host time is the simulation's true time of the sample, as on the
        // simulated links: a drifting board clock shows against it.
        let host_time_ns = (self.sim.true_time_s() * 1e9).round() as u64;
        let (raw, truth) = self.sim.next_sample();
        finite_state(&truth, raw.board_time_us as f64 * 1e-6)?;
        self.feedback = self.sim.last_drive_feedback();
        Ok(Some(SourceEvent::Sample(SampleEvent {
            raw,
            host_time_ns: Some(host_time_ns),
            board_time: BoardTimeProvenance::Native,
            truth: Some(truth),
        })))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        mock_info(&self.sim, None, Vec::new())
    }

    fn control(&mut self) -> Option<&mut dyn Control> {
        Some(self)
    }
}

impl Control for MockSource {
    /// `Unsupported`: without a link there is no board to command.
    fn send(&mut self, command: &drivers::Command) -> Result<(), SourceError> {
        if !self.started {
            return Err(SourceError::not_started(&self.spec()));
        }
        Err(SourceError::new(
            ErrorKind::Unsupported,
            format!(
                "{}: {command:?} needs a link (--mock-link uart or slcan); --mock-link none has no board to command",
                self.spec()
            ),
        ))
    }

    /// To the simulated drive, for the next sample; `Unsupported` when the
    /// scenario has no drive.
    fn send_motor(&mut self, command: &acc8r_proto::MotorCommand) -> Result<(), SourceError> {
        if !self.started {
            return Err(SourceError::not_started(&self.spec()));
        }
        if self.sim.command_drive(*command) {
            Ok(())
        } else {
            Err(SourceError::new(
                ErrorKind::Unsupported,
                format!(
                    "{}: this scenario has no hip drive (mock:driven has one)",
                    self.spec()
                ),
            ))
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use sim::Scenario;

    #[test]
    fn a_non_finite_simulation_state_fails_the_source() {
        let fine = PendulumState {
            theta1_rad: 0.1,
            theta2_rad: 0.2,
            omega1_radps: 0.0,
            omega2_radps: 0.0,
            alpha1_radps2: 0.0,
            alpha2_radps2: 0.0,
        };
        assert!(finite_state(&fine, 1.0).is_ok());
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let mut s = fine;
            s.alpha2_radps2 = bad;
            let e = finite_state(&s, 1.5).unwrap_err();
            assert!(e.message.contains("non-finite at t = 1.5 s"), "{e}");
        }
    }

    #[test]
    fn source_streams_status_and_samples_and_ends() {
        let config = MockConfig {
            duration_s: Some(2.5),
            ..MockConfig::default()
        };
        let mut src = MockSource::new(&config).unwrap();
        assert_eq!(
            src.next_event(Duration::ZERO).map_err(|e| e.kind()),
            Err(drivers::ErrorKind::NotStarted)
        );
        src.start().unwrap();
        let (mut samples, mut statuses) = (0u64, 0);
        loop {
            match src.next_event(Duration::ZERO).unwrap() {
                Some(SourceEvent::Sample(e)) => {
                    assert_eq!(e.raw.seq, samples);
                    assert!(e.truth.is_some());
                    // Host time is true time: k/fs without drift.
                    assert_eq!(e.host_time_ns, Some(samples * 2_000_000));
                    samples += 1;
                }
                Some(SourceEvent::Status { status: s, .. }) => {
                    assert_eq!((s.fs_hz, s.state), (500, 1));
                    assert_eq!(samples % 500, 0);
                    statuses += 1;
                }
                Some(SourceEvent::EndOfStream) => break,
                Some(other) => panic!("unexpected {other:?}"),
                None => panic!("the mock never times out"),
            }
        }
        assert_eq!((samples, statuses), (1250, 3));
        assert_eq!(
            src.next_event(Duration::ZERO).unwrap(),
            Some(SourceEvent::EndOfStream)
        );
        src.stop().unwrap();
        let info = src.info();
        assert_eq!(
            (info.backend.as_str(), info.spec.as_str()),
            ("mock", "mock:free-swing")
        );
        assert_eq!(info.sample_rate_hz, Some(500.0));
        assert_eq!(info.phases.len(), 4);
        let keys: Vec<&str> = info.details.iter().map(|(k, _)| k.as_str()).collect();
        for key in [
            "seed",
            "scenario",
            "scenario.theta1_rad",
            "dynamics.upper_mass_kg",
            "board.anti_alias_cutoff_hz",
            "board.channels.a8",
        ] {
            assert!(keys.contains(&key), "{key} missing from {keys:?}");
        }
        let forced = MockSource::new(&MockConfig::new(Scenario::parse("forced").unwrap())).unwrap();
        assert_eq!(forced.info().spec, "mock:forced");
        assert!(forced.info().details.iter().any(|(k, _)| k == "servo"));
        // Object safe.
        let _boxed: Box<dyn Source> = Box::new(forced);
    }
}
