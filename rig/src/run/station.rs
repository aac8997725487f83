//! The station the sequencer runs a plan on: one [`DriveStation`] for every
//! source — the simulated rig (`--source mock`: the board with its hip
//! drive, `mock:driven`, in process through the simulated UART link, the
//! real encoder and decoders, one continuous simulation for the whole run)
//! and the live ones (`serial:`, `slcan:`, `can:`).
//!
//! Per sample: the [`Mover`] says what the plan wants at that board time,
//! the [`DriveGuard`] checks it against the rig file's `[safety]` and makes
//! the MOTOR_CMD (watchdog counter stepped), and the command goes out on
//! the source's `Control` — or, once the guard has stopped, only disable
//! commands. The station stops the drive (one disable command at once,
//! then one per sample) and hands the runner a [`Step::Stopped`] when:
//!
//! * samples stop: no sample for the rig file's `safety.sample_timeout_s`
//!   of host time ([`crate::drive::SIMULATED_SILENCE`] on the simulated rig
//!   not paced by the wall clock, whose samples come as fast as the machine
//!   makes them: a busy machine is not a lost board), a board-time gap of `SAMPLE_GAP_US` between two samples, or
//!   that much of the drive's feedback (one per sample period) without a
//!   sample;
//! * the feedback reports a fault or a tripped watchdog, or θ1 or θ̇1
//!   beyond the limits; a setpoint beyond them (never sent);
//! * the run is interrupted ([`Station::interrupt`]: Ctrl-C, SIGTERM);
//! * the source fails or ends.
//!
//! If `rig` dies, commands stop with it and the drive's own 50 ms watchdog
//! disables it (`docs/drive.md`). Segments are timed by board time. The
//! teardown ([`Station::begin_teardown`]) parks the hip (to hanging over
//! the plan's `park_s`, then disabled) when the run ended normally, or sends
//! disable commands only after a stop, and reads on for
//! [`CONFIRM_S`] of board time so the recording shows the drive's feedback
//! disabled; [`Station::finish`] sends a last disable and stops the source.
//!
//! A rig without a hip drive (`--no-drive`): no command is sent; a static
//! pose becomes an operator prompt on the terminal ("set θ1 to X°, press
//! Enter"), refused before anything starts when standard input is not a
//! terminal; free swings and forced motion are refused.

use std::collections::VecDeque;
use std::io::IsTerminal;
use std::time::{Duration, Instant};

use acc8r_proto::{MotorCommand, MotorFeedback};
use anyhow::{anyhow, Result};
use drivers::clock::Pacer;
use drivers::{Source, SourceEvent};

use super::mover::{Mover, Segment, TrajectoryMover};
use super::record::DriveRecord;
use crate::drive::{
    DriveGuard, SafetyLimits, Stop, StopReason, FIRST_SAMPLE_TIMEOUT, SAMPLE_GAP_US,
};

/// The teardown reads on this long of board time after the last motion
/// command, so the recorded feedback shows the drive disabled, s.
pub const CONFIRM_S: f64 = 0.1;

/// What a station yields.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// A source event.
    Event(SourceEvent),
    /// A MOTOR_CMD the station sent, after the sample of `board_time_us`.
    Command {
        /// The command.
        command: MotorCommand,
        /// Board time of the sample it answered (None: sent between samples).
        board_time_us: Option<u64>,
        /// Host time of that sample (or the latest), ns.
        host_time_ns: Option<u64>,
    },
    /// The guard stopped the drive (disabled): the run must end.
    Stopped(Stop),
    /// The segment's time is up.
    SegmentDone,
}

/// Why a segment cannot run on the station.
#[derive(Debug, Clone, PartialEq)]
pub struct Refusal {
    /// What to say.
    pub message: String,
    /// A usage error (exit 2): the invocation asks what this station cannot do.
    pub usage: bool,
}

/// A station: the rig, its source and its drive (module docs).
pub trait Station {
    /// How the motion is produced, for the run record.
    fn motion(&self) -> String;
    /// The source's description.
    fn source_info(&self) -> Option<drivers::SourceInfo>;
    /// Whether `segment` can run here (asked before anything starts).
    fn check(&mut self, segment: &Segment) -> Result<(), Refusal>;
    /// Starts `segment`; its start, s of board time from the first sample.
    fn begin(&mut self, segment: &Segment) -> Result<f64>;
    /// The next step, waiting at most `timeout` for the source.
    fn next(&mut self, timeout: Duration) -> Result<Option<Step>>;
    /// Ctrl-C or SIGTERM: the drive disabled at once; the stop.
    fn interrupt(&mut self) -> Stop;
    /// Starts the teardown (module docs); then [`Station::next`] until
    /// [`Step::SegmentDone`].
    fn begin_teardown(&mut self, park_s: f64);
    /// A last disable command; the source stopped. Safe to call at any time.
    fn finish(&mut self) -> Result<()>;
    /// The drive as the guard saw it (None without a drive).
    fn drive_record(&self) -> Option<DriveRecord>;
}

/// How a [`DriveStation`] is set up.
#[derive(Debug, Clone, Copy)]
pub struct StationConfig {
    /// The rig file's `[safety]`.
    pub limits: SafetyLimits,
    /// The sample rate expected, Hz (the source's own when it says).
    pub rate_hz: f64,
    /// The rig has a hip drive this host commands.
    pub has_drive: bool,
    /// The simulated rig, in process (its clock runs as it is read).
    pub simulated: bool,
    /// Pace the simulated rig by the wall clock.
    pub realtime: bool,
}

/// Any source, its drive guarded (module docs).
#[allow(missing_debug_implementations)]
pub struct DriveStation {
    source: Box<dyn Source>,
    spec: String,
    config: StationConfig,
    mover: TrajectoryMover,
    guard: DriveGuard,
    pacer: Option<Pacer>,
    started_at: Option<Instant>,
    first_board_us: Option<u64>,
    last_board_us: Option<u64>,
    last_host_ns: Option<u64>,
    last_sample_at: Option<Instant>,
    feedback_since_sample: u64,
    last_feedback: Option<MotorFeedback>,
    last_t_s: f64,
    segment_end_s: f64,
    /// A sample past the segment's end, kept for the next segment.
    held: Option<SourceEvent>,
    queue: VecDeque<Step>,
    /// The guard's stop was handed to the runner.
    reported: bool,
    tearing_down: bool,
    teardown_done: bool,
    /// A motion command was sent since the last disable.
    enabled: bool,
}

impl DriveStation {
    /// `source` (opened, not started) named `spec`.
    pub fn new(source: Box<dyn Source>, spec: String, config: StationConfig) -> Result<Self> {
        let rate_hz = source.info().sample_rate_hz.unwrap_or(config.rate_hz);
        let mut guard = DriveGuard::new(&config.limits, rate_hz).map_err(|e| anyhow!(e))?;
        if config.simulated && !config.realtime {
            guard.unpaced_simulation();
        }
        Ok(Self {
            source,
            spec,
            pacer: (config.simulated && config.realtime).then(Pacer::new),
            config: StationConfig { rate_hz, ..config },
            mover: TrajectoryMover::new(),
            guard,
            started_at: None,
            first_board_us: None,
            last_board_us: None,
            last_host_ns: None,
            last_sample_at: None,
            feedback_since_sample: 0,
            last_feedback: None,
            last_t_s: 0.0,
            segment_end_s: 0.0,
            held: None,
            queue: VecDeque::new(),
            reported: false,
            tearing_down: false,
            teardown_done: false,
            enabled: false,
        })
    }

    fn start(&mut self) -> Result<()> {
        if self.started_at.is_none() {
            self.source
                .start()
                .map_err(|e| anyhow!("cannot start source {}: {e}", self.spec))?;
            self.started_at = Some(Instant::now());
        }
        Ok(())
    }

    /// Sends `command` (with a drive), queued as a [`Step::Command`].
    fn send(&mut self, command: MotorCommand, board_time_us: Option<u64>) {
        if !self.config.has_drive {
            return;
        }
        self.enabled = command.mode != acc8r_proto::MotorMode::Disabled;
        let sent = match self.source.control() {
            Some(c) => c.send_motor(&command).map_err(|e| e.to_string()),
            None => Err("the source cannot command the drive".into()),
        };
        match sent {
            Ok(()) => self.queue.push_back(Step::Command {
                command,
                board_time_us,
                host_time_ns: self.last_host_ns,
            }),
            Err(e) => {
                self.guard.stop(StopReason::SourceLost {
                    detail: format!("MOTOR_CMD: {e}"),
                });
            }
        }
    }

    /// A stop latched and not yet reported: a disable command at once
    /// (unless this sample's command was one), the stop queued.
    fn report_stop(&mut self, disable_now: bool) {
        if self.reported {
            return;
        }
        if let Some(stop) = self.guard.stopped().cloned() {
            self.reported = true;
            self.mover.released();
            if disable_now {
                let c = self.guard.disable_command();
                self.send(c, None);
            }
            self.queue.push_back(Step::Stopped(stop));
        }
    }

    /// The source failed or ended: stopped, and the teardown (if it runs) over.
    fn lost(&mut self, detail: String) -> Option<Step> {
        self.guard.stop(StopReason::SourceLost { detail });
        self.report_stop(true);
        if self.tearing_down {
            self.done()
        } else {
            self.queue.pop_front()
        }
    }

    /// The teardown is over.
    fn done(&mut self) -> Option<Step> {
        self.teardown_done = true;
        Some(Step::SegmentDone)
    }

    /// Nothing from the source within the timeout.
    fn on_silence(&mut self) -> Option<Step> {
        let (limit, since) = match (self.last_sample_at, self.started_at) {
            (Some(at), _) => (self.guard.sample_timeout(), at),
            (None, Some(at)) => (FIRST_SAMPLE_TIMEOUT, at),
            (None, None) => return None,
        };
        if since.elapsed() <= limit {
            return None;
        }
        if self.last_sample_at.is_some() {
            self.guard.on_no_sample();
        } else {
            self.guard.stop(StopReason::SamplesStopped {
                detail: format!(
                    "no sample from {} in {} s",
                    self.spec,
                    FIRST_SAMPLE_TIMEOUT.as_secs()
                ),
            });
        }
        self.report_stop(true);
        if self.tearing_down {
            return self.done();
        }
        self.queue.pop_front()
    }

    fn on_sample(&mut self, event: SourceEvent, board_us: u64, host_ns: Option<u64>) -> Step {
        if let Some(p) = self.pacer.as_mut() {
            let t = board_us.saturating_mul(1000);
            while !p.wait(t, Duration::from_millis(100)) {}
        }
        let t0 = *self.first_board_us.get_or_insert(board_us);
        let t = board_us.saturating_sub(t0) as f64 / 1e6;
        if t >= self.segment_end_s {
            self.held = Some(event);
            self.last_t_s = self.segment_end_s;
            if self.tearing_down {
                self.teardown_done = true;
            }
            return Step::SegmentDone;
        }
        self.last_sample_at = Some(Instant::now());
        self.feedback_since_sample = 0;
        self.last_board_us = Some(board_us);
        self.last_host_ns = host_ns.or(self.last_host_ns);
        self.last_t_s = t;
        let setpoint = self.mover.setpoint(t);
        let command = self
            .guard
            .on_sample(board_us)
            .and_then(|()| self.guard.command(setpoint))
            .unwrap_or_else(|_| self.guard.disable_command());
        self.send(command, Some(board_us));
        self.report_stop(false);
        Step::Event(event)
    }

    fn on_feedback(&mut self, feedback: &MotorFeedback) {
        self.last_feedback = Some(*feedback);
        self.feedback_since_sample += 1;
        let _ = self.guard.on_feedback(feedback);
        let gap_us = self.feedback_since_sample as f64 * self.guard.period_us();
        if self.last_board_us.is_some() && gap_us >= SAMPLE_GAP_US as f64 {
            self.guard.stop(StopReason::SamplesStopped {
                detail: format!(
                    "{} drive feedback messages ({:.0} ms of board time) without a sample",
                    self.feedback_since_sample,
                    gap_us * 1e-3
                ),
            });
        }
        self.report_stop(true);
        if self.tearing_down && gap_us >= CONFIRM_S * 1e6 {
            self.teardown_done = true;
        }
    }

    /// The backlog of a live source read after an operator prompt: its
    /// samples belong before the segment.
    fn drain(&mut self) -> Result<()> {
        for _ in 0..1_000_000 {
            match self.source.next_event(Duration::ZERO) {
                Ok(Some(SourceEvent::Sample(s))) => {
                    let (b, h) = (s.raw.board_time_us, s.host_time_ns);
                    self.segment_end_s = f64::INFINITY;
                    let step = self.on_sample(SourceEvent::Sample(s), b, h);
                    self.queue.push_back(step);
                }
                Ok(Some(e)) => self.queue.push_back(Step::Event(e)),
                Ok(None) => return Ok(()),
                Err(e) => return Err(anyhow!("source {} failed: {e}", self.spec)),
            }
        }
        Ok(())
    }

    /// The operator moves the rig to `theta1_rad` and presses Enter.
    fn prompt(&mut self, theta1_rad: f64) -> Result<()> {
        crate::output::print(&format!(
            "rig run: set θ1 to {:.1}° and hold the rig still there, then press Enter\n",
            theta1_rad.to_degrees()
        ))?;
        let mut line = String::new();
        std::io::stdin()
            .read_line(&mut line)
            .map_err(|e| anyhow!("operator prompt: cannot read standard input: {e}"))?;
        if !self.config.simulated {
            self.drain()?;
        }
        Ok(())
    }
}

impl Station for DriveStation {
    fn motion(&self) -> String {
        let how = if self.config.has_drive {
            self.mover.describe()
        } else {
            "no hip drive: static poses set by the operator at a prompt, the rig otherwise hanging"
                .into()
        };
        if self.config.simulated {
            format!(
                "the simulated rig with its hip drive (mock:driven), one continuous simulation \
                 through the simulated UART link and the real decoders; {how}"
            )
        } else {
            how
        }
    }

    fn source_info(&self) -> Option<drivers::SourceInfo> {
        Some(self.source.info())
    }

    fn check(&mut self, segment: &Segment) -> Result<(), Refusal> {
        if !segment.moves() || self.config.has_drive {
            return Ok(());
        }
        if let Segment::Pose { .. } = segment {
            if std::io::stdin().is_terminal() {
                return Ok(());
            }
            return Err(Refusal {
                message: format!(
                    "{} has no hip drive rig can command, so the operator must set each pose at a \
                     prompt, but standard input is not a terminal",
                    self.spec
                ),
                usage: true,
            });
        }
        Err(Refusal {
            message: format!(
                "{} has no hip drive rig can command: only rest and static phases can run on it",
                self.spec
            ),
            usage: true,
        })
    }

    fn begin(&mut self, segment: &Segment) -> Result<f64> {
        self.start()?;
        if let (false, Segment::Pose { theta1_rad, .. }) = (self.config.has_drive, segment) {
            self.prompt(*theta1_rad)?;
        }
        let t0 = self.last_t_s;
        self.segment_end_s = t0 + segment.duration_s();
        self.mover.begin(segment, t0);
        Ok(t0)
    }

    fn next(&mut self, timeout: Duration) -> Result<Option<Step>> {
        if let Some(step) = self.queue.pop_front() {
            return Ok(Some(step));
        }
        if self.teardown_done {
            return Ok(Some(Step::SegmentDone));
        }
        let event = match self.held.take() {
            Some(e) => e,
            None => match self.source.next_event(timeout) {
                Ok(Some(e)) => e,
                Ok(None) => return Ok(self.on_silence()),
                Err(e) => {
                    let detail = format!("{}: {e}", self.spec);
                    return Ok(self.lost(detail));
                }
            },
        };
        let step = match event {
            SourceEvent::EndOfStream => {
                let detail = format!("{} ended before the plan did", self.spec);
                return Ok(self.lost(detail));
            }
            SourceEvent::Sample(s) => {
                let (b, h) = (s.raw.board_time_us, s.host_time_ns);
                self.on_sample(SourceEvent::Sample(s), b, h)
            }
            SourceEvent::MotorFeedback {
                feedback,
                host_time_ns,
            } => {
                self.on_feedback(&feedback);
                Step::Event(SourceEvent::MotorFeedback {
                    feedback,
                    host_time_ns,
                })
            }
            other => Step::Event(other),
        };
        Ok(Some(step))
    }

    fn interrupt(&mut self) -> Stop {
        let stop = self.guard.stop(StopReason::Interrupted);
        self.report_stop(true);
        // The runner ends the run itself: the queued stop is not needed.
        self.queue.retain(|s| !matches!(s, Step::Stopped(_)));
        stop
    }

    fn begin_teardown(&mut self, park_s: f64) {
        self.tearing_down = true;
        if self.started_at.is_none() || !self.config.has_drive {
            self.teardown_done = true;
            return;
        }
        let seg = if self.guard.stopped().is_none() && self.enabled {
            Segment::Park {
                park_s,
                after_s: CONFIRM_S,
            }
        } else {
            Segment::Disable {
                duration_s: CONFIRM_S,
            }
        };
        if self.guard.stopped().is_some() {
            let c = self.guard.disable_command();
            self.send(c, None);
        }
        let t0 = self.last_t_s;
        self.segment_end_s = t0 + seg.duration_s();
        self.mover.begin(&seg, t0);
    }

    fn finish(&mut self) -> Result<()> {
        self.guard.stop(StopReason::Finished);
        self.mover.released();
        if self.started_at.is_none() {
            return Ok(());
        }
        let mut first_err = None;
        if self.config.has_drive {
            let c = self.guard.disable_command();
            if let Some(ctl) = self.source.control() {
                if let Err(e) = ctl.send_motor(&c) {
                    // A lost link after a stop is expected; the drive's
                    // watchdog has it then.
                    if !self.reported {
                        first_err = Some(anyhow!("cannot disable the hip drive: {e}"));
                    }
                }
            }
        }
        if let Err(e) = self.source.stop() {
            if !self.reported {
                first_err.get_or_insert(anyhow!("cannot stop source {}: {e}", self.spec));
            }
        }
        self.started_at = None;
        match first_err {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }

    fn drive_record(&self) -> Option<DriveRecord> {
        self.config.has_drive.then(|| DriveRecord {
            stop: self
                .guard
                .stopped()
                .filter(|s| s.reason.is_abnormal())
                .cloned(),
            commands_sent: self.guard.commands_sent(),
            last_feedback_state: self.last_feedback.map(|f| f.state),
            disabled_at_end: self.last_feedback.map(|f| !f.enabled()),
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use acc8r_proto::icd::MotorMode;
    use acc8r_proto::RawSample;
    use drivers::{BoardTimeProvenance, Command, Control, SampleEvent, SourceError, SourceInfo};
    use std::sync::{Arc, Mutex};

    /// A live source: a sample every 2 ms of board time from 1 s on, each
    /// followed by the drive's feedback (enabled while the last command
    /// was); the motor commands it is sent, logged.
    struct Fake {
        seq: u64,
        feedback_next: bool,
        sent: Arc<Mutex<Vec<MotorCommand>>>,
        with_control: bool,
        /// Feedback state bits from this seq on.
        fault_from: Option<u64>,
    }

    impl Control for Fake {
        fn send(&mut self, _: &Command) -> Result<(), SourceError> {
            Ok(())
        }
        fn send_motor(&mut self, c: &MotorCommand) -> Result<(), SourceError> {
            self.sent.lock().unwrap().push(*c);
            Ok(())
        }
    }

    impl Source for Fake {
        fn start(&mut self) -> Result<(), SourceError> {
            Ok(())
        }
        fn next_event(&mut self, _: Duration) -> Result<Option<SourceEvent>, SourceError> {
            if self.feedback_next {
                self.feedback_next = false;
                let enabled = self
                    .sent
                    .lock()
                    .unwrap()
                    .last()
                    .is_some_and(|c| c.mode != MotorMode::Disabled);
                let fault = self.fault_from.is_some_and(|s| self.seq >= s);
                return Ok(Some(SourceEvent::MotorFeedback {
                    feedback: MotorFeedback {
                        hip_angle_urad: 0,
                        hip_velocity_mradps: 0,
                        state: u8::from(enabled && !fault) | if fault { 2 } else { 0 },
                        counter: None,
                    },
                    host_time_ns: None,
                }));
            }
            self.seq += 1;
            self.feedback_next = self.with_control;
            Ok(Some(SourceEvent::Sample(SampleEvent {
                raw: RawSample {
                    seq: self.seq,
                    board_time_us: 1_000_000 + self.seq * 2000,
                    counts: [0; 8],
                    resolver: 0,
                    flags: 0,
                },
                host_time_ns: None,
                board_time: BoardTimeProvenance::Native,
                truth: None,
            })))
        }
        fn stop(&mut self) -> Result<(), SourceError> {
            Ok(())
        }
        fn info(&self) -> SourceInfo {
            SourceInfo::default()
        }
        fn control(&mut self) -> Option<&mut dyn Control> {
            self.with_control.then_some(self as &mut dyn Control)
        }
    }

    fn station(fake: Fake, has_drive: bool) -> DriveStation {
        let config = StationConfig {
            limits: SafetyLimits::default(),
            rate_hz: 500.0,
            has_drive,
            simulated: false,
            realtime: false,
        };
        DriveStation::new(Box::new(fake), "fake:".into(), config).unwrap()
    }

    fn fake(sent: &Arc<Mutex<Vec<MotorCommand>>>) -> Fake {
        Fake {
            seq: 0,
            feedback_next: false,
            sent: sent.clone(),
            with_control: true,
            fault_from: None,
        }
    }

    /// Samples, commands and the stop of one segment.
    fn run_segment(st: &mut DriveStation, seg: &Segment) -> (usize, usize, Option<Stop>) {
        st.begin(seg).unwrap();
        let (mut n, mut c) = (0, 0);
        loop {
            match st.next(Duration::ZERO).unwrap() {
                Some(Step::SegmentDone) => return (n, c, None),
                Some(Step::Stopped(s)) => return (n, c, Some(s)),
                Some(Step::Event(SourceEvent::Sample(_))) => n += 1,
                Some(Step::Command { .. }) => c += 1,
                Some(Step::Event(_)) => {}
                None => panic!("silence"),
            }
        }
    }

    #[test]
    fn segments_are_timed_by_board_time_and_every_sample_is_commanded() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let mut st = station(fake(&sent), true);
        let pose = Segment::Pose {
            theta1_rad: 0.2,
            move_s: 0.5,
            settle_s: 0.0,
            hold_s: 0.5,
        };
        let rest = Segment::Rest { duration_s: 0.4 };
        assert!(st.check(&pose).is_ok());
        // 1 s at 500 Hz, then 0.4 s: board time from the first sample.
        assert_eq!(run_segment(&mut st, &pose), (500, 500, None));
        assert_eq!(run_segment(&mut st, &rest), (200, 200, None));
        st.begin_teardown(0.5);
        while st.next(Duration::ZERO).unwrap() != Some(Step::SegmentDone) {}
        st.finish().unwrap();
        let sent = sent.lock().unwrap();
        // Counters step by one over every command, teardown included.
        assert!(sent
            .windows(2)
            .all(|w| w[1].counter == w[0].counter.wrapping_add(1)));
        // Held at the pose at the end of the first segment, disabled in the rest.
        assert_eq!(
            (sent[499].mode, sent[499].setpoint),
            (MotorMode::Position, 200_000)
        );
        assert!(sent[500..700].iter().all(|c| c.mode == MotorMode::Disabled));
        assert_eq!(sent.last().unwrap().mode, MotorMode::Disabled);
        assert!(st.drive_record().unwrap().stop.is_none());
    }

    #[test]
    fn a_fault_in_the_feedback_stops_and_only_disables_follow() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let mut f = fake(&sent);
        f.fault_from = Some(100);
        let mut st = station(f, true);
        let pose = Segment::Pose {
            theta1_rad: 0.2,
            move_s: 0.5,
            settle_s: 0.0,
            hold_s: 0.5,
        };
        let (_, _, stop) = run_segment(&mut st, &pose);
        assert_eq!(stop.unwrap().reason, StopReason::DriveFault);
        let n = sent.lock().unwrap().len();
        st.begin_teardown(2.0);
        while st.next(Duration::ZERO).unwrap() != Some(Step::SegmentDone) {}
        st.finish().unwrap();
        let sent = sent.lock().unwrap();
        // The disable went out at once (with the feedback), and no motion after.
        assert_eq!(sent[n - 1].mode, MotorMode::Disabled);
        assert!(sent[n - 1..].iter().all(|c| c.mode == MotorMode::Disabled));
        assert_eq!(
            st.drive_record().unwrap().stop.unwrap().reason.kind(),
            "drive_fault"
        );
    }

    /// A source that gives `n` samples, then nothing.
    struct Falls {
        inner: Fake,
        left: u64,
    }

    impl Source for Falls {
        fn start(&mut self) -> Result<(), SourceError> {
            Ok(())
        }
        fn next_event(&mut self, t: Duration) -> Result<Option<SourceEvent>, SourceError> {
            if self.left == 0 {
                std::thread::sleep(t.min(Duration::from_millis(5)));
                return Ok(None);
            }
            self.left -= 1;
            self.inner.next_event(t)
        }
        fn stop(&mut self) -> Result<(), SourceError> {
            Ok(())
        }
        fn info(&self) -> SourceInfo {
            SourceInfo::default()
        }
        fn control(&mut self) -> Option<&mut dyn Control> {
            self.inner.control()
        }
    }

    #[test]
    fn silence_is_judged_by_the_rig_files_sample_timeout() {
        for timeout_s in [0.04, 0.3] {
            let sent = Arc::new(Mutex::new(Vec::new()));
            let mut f = fake(&sent);
            f.with_control = false;
            let config = StationConfig {
                limits: SafetyLimits {
                    sample_timeout_s: timeout_s,
                    ..SafetyLimits::default()
                },
                rate_hz: 500.0,
                has_drive: false,
                simulated: false,
                realtime: false,
            };
            let falls = Falls { inner: f, left: 10 };
            let mut st = DriveStation::new(Box::new(falls), "fake:".into(), config).unwrap();
            st.begin(&Segment::Rest { duration_s: 10.0 }).unwrap();
            let mut silent_from = None;
            let stop = loop {
                match st.next(Duration::from_millis(5)).unwrap() {
                    Some(Step::Stopped(s)) => break s,
                    Some(Step::Event(SourceEvent::Sample(_))) => silent_from = None,
                    _ => {
                        silent_from.get_or_insert_with(Instant::now);
                    }
                }
            };
            let waited = silent_from.unwrap().elapsed().as_secs_f64();
            assert_eq!(stop.reason.kind(), "samples_stopped");
            assert!(
                stop.to_string()
                    .contains(&format!("none for {} ms", timeout_s * 1e3)),
                "{stop}"
            );
            // Not before the limit; within a few polls after it.
            assert!(
                waited >= timeout_s - 0.006 && waited < timeout_s + 1.0,
                "{timeout_s}: stopped after {waited} s"
            );
        }
    }

    #[test]
    fn feedback_without_samples_is_samples_stopped() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let mut st = station(fake(&sent), true);
        st.begin(&Segment::Rest { duration_s: 1.0 }).unwrap();
        // One sample, then the drive's feedback only.
        while !matches!(
            st.next(Duration::ZERO).unwrap(),
            Some(Step::Event(SourceEvent::Sample(_)))
        ) {}
        let fb = MotorFeedback {
            hip_angle_urad: 0,
            hip_velocity_mradps: 0,
            state: 0,
            counter: None,
        };
        for k in 0..9 {
            st.on_feedback(&fb);
            assert!(st.guard.stopped().is_none(), "{k}");
        }
        st.on_feedback(&fb);
        assert_eq!(st.guard.stopped().unwrap().reason.kind(), "samples_stopped");
    }

    #[test]
    fn without_a_drive_moving_segments_are_refused_and_nothing_is_sent() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let mut f = fake(&sent);
        f.with_control = false;
        let mut st = station(f, false);
        assert!(st.check(&Segment::Rest { duration_s: 1.0 }).is_ok());
        let swing = Segment::Swing {
            theta1_rad: 0.3,
            move_s: 1.0,
            hold_s: 0.0,
            swing_s: 1.0,
        };
        let e = st.check(&swing).unwrap_err();
        assert!(e.message.contains("no hip drive") && e.usage, "{e:?}");
        assert_eq!(
            run_segment(&mut st, &Segment::Rest { duration_s: 0.1 }),
            (50, 0, None)
        );
        assert!(sent.lock().unwrap().is_empty());
        assert!(st.drive_record().is_none());
    }
}
