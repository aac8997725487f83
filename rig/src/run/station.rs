//! The station the sequencer runs a plan on: a [`Station`] starts each
//! [`Segment`]'s motion and yields the source's events until the segment's
//! time is up. Two backends:
//!
//! * [`SimStation`] (`--source mock`): each segment is its own simulated
//!   scenario with the segment's parameters — a pose held is `free-swing`
//!   held before release (the lower bar hanging), a free swing is
//!   `free-swing`, a sine is `forced` (the simulated position servo), a
//!   rest is the rig hanging still — through the simulated UART link and
//!   the real decoders. Each segment starts from the rig hanging at rest
//!   with a fresh simulation (seed `seed + 1000·k` for segment k); its
//!   sequence numbers, board time and host time are moved onto the run's
//!   clock so the run's recording is one continuous stream. The run record
//!   says so (`motion`). A chirp has no simulated scenario: refused before
//!   anything moves. Once the simulated hip drive of issue 11 part A is on
//!   main, [`DriveStation`] on the simulated board replaces this.
//! * [`DriveStation`] (any live source): one source for the whole run and a
//!   [`Mover`] commanding the hip drive through the source's `control()`,
//!   once per sample; segments are timed by board time.

use std::time::Duration;

use anyhow::{anyhow, bail, Result};
use drivers::clock::Pacer;
use drivers::{Source, SourceEvent};
use sim::{ForcedParams, FreeSwingParams, Scenario};

use super::mover::{Mover, Segment};
use crate::config::RigConfig;
use crate::spec::SimSpec;

/// What a station yields.
#[derive(Debug, Clone, PartialEq)]
pub enum Step {
    /// A source event (samples on the run's clock).
    Event(SourceEvent),
    /// The segment's time is up.
    SegmentDone,
}

/// A station: the rig, its source and its drive.
pub trait Station {
    /// How the motion is produced, for the run record.
    fn motion(&self) -> String;
    /// The source's description (after the first segment began).
    fn source_info(&self) -> Option<drivers::SourceInfo>;
    /// Whether each segment starts a new stream (the estimator restarts).
    fn restarts_per_segment(&self) -> bool;
    /// Starts `segment`'s motion.
    fn begin(&mut self, segment: &Segment) -> Result<()>;
    /// The next event of the segment, waiting at most `timeout`.
    fn next(&mut self, timeout: Duration) -> Result<Option<Step>>;
    /// Drive disabled, source stopped; safe to call at any time.
    fn teardown(&mut self) -> Result<()>;
}

/// `--source mock`: one simulated scenario per segment (module docs).
#[allow(missing_debug_implementations)]
pub struct SimStation {
    sim: SimSpec,
    rig: RigConfig,
    realtime: bool,
    pacer: Pacer,
    source: Option<Box<dyn Source>>,
    info: Option<drivers::SourceInfo>,
    index: u64,
    seq_offset: u64,
    samples_in_segment: u64,
    fs_hz: f64,
}

impl SimStation {
    /// The simulated rig `sim` on `rig`, paced by the wall clock with `realtime`.
    pub fn new(sim: SimSpec, rig: RigConfig, realtime: bool) -> Self {
        let fs_hz = sim.rate_hz;
        Self {
            sim,
            rig,
            realtime,
            pacer: Pacer::new(),
            source: None,
            info: None,
            index: 0,
            seq_offset: 0,
            samples_in_segment: 0,
            fs_hz,
        }
    }

    /// Refuses a segment the simulated scenarios cannot produce.
    pub fn check(segment: &Segment) -> Result<(), String> {
        match segment {
            Segment::Chirp { .. } => Err(
                "the simulated rig has no chirp scenario until the simulated hip drive lands: use a list of sines".into(),
            ),
            _ => Ok(()),
        }
    }

    /// The scenario that produces `segment`.
    fn scenario(segment: &Segment) -> Result<Scenario> {
        Ok(match *segment {
            Segment::Rest { duration_s } => Scenario::FreeSwing(FreeSwingParams {
                // Never leaves rest within the segment.
                rest_s: duration_s + 1.0,
                move_s: 1.0,
                hold_s: 0.0,
                theta1_rad: 0.0,
                psi_rad: 0.0,
            }),
            Segment::Pose {
                theta1_rad,
                move_s,
                settle_s,
                hold_s,
            } => Scenario::FreeSwing(FreeSwingParams {
                rest_s: 0.0,
                move_s,
                // Held past the segment's end: never released. The lower bar
                // hangs (θ2 = 0, ψ = −θ1), as under a hip drive.
                hold_s: settle_s + hold_s + 1.0,
                theta1_rad,
                psi_rad: -theta1_rad,
            }),
            Segment::Swing {
                theta1_rad,
                psi_rad,
                move_s,
                hold_s,
                ..
            } => Scenario::FreeSwing(FreeSwingParams {
                rest_s: 0.0,
                move_s,
                hold_s,
                theta1_rad,
                psi_rad,
            }),
            Segment::Sine { sine, ramp_periods } => Scenario::Forced(ForcedParams {
                rest_s: 0.0,
                frequency_hz: sine.frequency_hz,
                amplitude_rad: sine.amplitude_rad,
                ramp_periods,
                ..ForcedParams::default()
            }),
            Segment::Chirp { .. } => bail!("{}", Self::check(segment).err().unwrap_or_default()),
        })
    }

    fn rebase(&self, event: SourceEvent) -> SourceEvent {
        let us_per_sample = 1e6 / self.fs_hz;
        let us = (self.seq_offset as f64 * us_per_sample).round() as u64;
        let ns = us.saturating_mul(1000);
        let shift = |t: Option<u64>| t.map(|t| t.saturating_add(ns));
        match event {
            SourceEvent::Sample(mut ev) => {
                ev.raw.seq += self.seq_offset;
                ev.raw.board_time_us += us;
                ev.host_time_ns = Some(
                    ev.host_time_ns
                        .unwrap_or(ev.raw.board_time_us.saturating_mul(1000))
                        .saturating_add(ns),
                );
                SourceEvent::Sample(ev)
            }
            SourceEvent::Status {
                status,
                host_time_ns,
            } => SourceEvent::Status {
                status,
                host_time_ns: shift(host_time_ns),
            },
            SourceEvent::Problem(mut p) => {
                p.host_time_ns = shift(p.host_time_ns);
                SourceEvent::Problem(p)
            }
            other => other,
        }
    }
}

impl Station for SimStation {
    fn motion(&self) -> String {
        "simulated: each segment its own simulated scenario (poses and free swings: free-swing \
         held or released; sines: forced with the simulated position servo; rest: hanging still), \
         each from rest with seed + 1000·segment, spliced onto one clock"
            .into()
    }

    fn source_info(&self) -> Option<drivers::SourceInfo> {
        self.info.clone()
    }

    fn restarts_per_segment(&self) -> bool {
        true
    }

    fn begin(&mut self, segment: &Segment) -> Result<()> {
        let mut spec = self.sim.clone();
        spec.scenario = Self::scenario(segment)?;
        spec.seed = self.sim.seed.wrapping_add(1000u64.wrapping_mul(self.index));
        let (mut config, _) = crate::sources::sim_config(&spec, &self.rig)?;
        config.duration_s = Some(segment.duration_s());
        let mut source = crate::sim_source::open(&config, spec.link, spec.faults)
            .map_err(|e| anyhow!("the simulated rig: {e}"))?;
        source
            .start()
            .map_err(|e| anyhow!("cannot start the simulated rig: {e}"))?;
        if self.info.is_none() {
            let mut info = source.info();
            info.spec = "mock".into();
            info.phases.clear();
            // Scenario and seed change with every segment; the board and rig stay.
            info.details
                .retain(|(k, _)| !(k.starts_with("scenario") || k == "seed" || k == "servo"));
            self.info = Some(info);
        }
        self.samples_in_segment = (segment.duration_s() * self.fs_hz).round() as u64;
        self.source = Some(source);
        Ok(())
    }

    fn next(&mut self, timeout: Duration) -> Result<Option<Step>> {
        let Some(source) = self.source.as_mut() else {
            return Ok(Some(Step::SegmentDone));
        };
        match source.next_event(timeout) {
            Ok(Some(SourceEvent::EndOfStream)) => {
                let _ = source.stop();
                self.source = None;
                self.index += 1;
                self.seq_offset += self.samples_in_segment;
                Ok(Some(Step::SegmentDone))
            }
            Ok(Some(ev)) => {
                let ev = self.rebase(ev);
                if let (true, SourceEvent::Sample(s)) = (self.realtime, &ev) {
                    let t = s.raw.board_time_us.saturating_mul(1000);
                    while !self.pacer.wait(t, timeout) {}
                }
                Ok(Some(Step::Event(ev)))
            }
            Ok(None) => Ok(None),
            Err(e) => Err(anyhow!("the simulated rig failed: {e}")),
        }
    }

    fn teardown(&mut self) -> Result<()> {
        if let Some(mut s) = self.source.take() {
            s.stop().map_err(|e| anyhow!("{e}"))?;
        }
        Ok(())
    }
}

/// Any live source with a [`Mover`] on its `control()` (module docs).
#[allow(missing_debug_implementations)]
pub struct DriveStation {
    source: Box<dyn Source>,
    spec: String,
    mover: Option<Box<dyn Mover>>,
    first_board_us: Option<u64>,
    last_t_s: f64,
    segment_end_s: f64,
    /// A sample past the segment's end, kept for the next segment.
    held: Option<SourceEvent>,
    started: bool,
}

impl DriveStation {
    /// `source` (opened, not started), its spec, and the mover (`None`:
    /// the rig has no drive this build can command; moving segments are
    /// refused by [`DriveStation::check`]).
    pub fn new(source: Box<dyn Source>, spec: String, mover: Option<Box<dyn Mover>>) -> Self {
        Self {
            source,
            spec,
            mover,
            first_board_us: None,
            last_t_s: 0.0,
            segment_end_s: 0.0,
            held: None,
            started: false,
        }
    }

    /// Refuses a moving segment without a drive.
    pub fn check(&mut self, segment: &Segment) -> Result<(), String> {
        let moves = !matches!(segment, Segment::Rest { .. });
        if moves && (self.mover.is_none() || self.source.control().is_none()) {
            return Err(format!(
                "{} has no hip drive rig can command: only rest phases can run on it",
                self.spec
            ));
        }
        Ok(())
    }

    /// Starts the source (setup).
    pub fn start(&mut self) -> Result<()> {
        self.source
            .start()
            .map_err(|e| anyhow!("cannot start source {}: {e}", self.spec))?;
        self.started = true;
        Ok(())
    }
}

impl Station for DriveStation {
    fn motion(&self) -> String {
        match &self.mover {
            Some(m) => m.describe(),
            None => "none: the rig hangs still (no hip drive)".into(),
        }
    }

    fn source_info(&self) -> Option<drivers::SourceInfo> {
        Some(self.source.info())
    }

    fn restarts_per_segment(&self) -> bool {
        false
    }

    fn begin(&mut self, segment: &Segment) -> Result<()> {
        if !self.started {
            self.start()?;
        }
        let t0 = self.last_t_s;
        self.segment_end_s = t0 + segment.duration_s();
        if let Some(m) = self.mover.as_mut() {
            m.begin(segment, t0)?;
        }
        Ok(())
    }

    fn next(&mut self, timeout: Duration) -> Result<Option<Step>> {
        let event = match self.held.take() {
            Some(e) => e,
            None => match self.source.next_event(timeout) {
                Ok(Some(e)) => e,
                Ok(None) => return Ok(None),
                Err(e) => bail!("source {} failed: {e}", self.spec),
            },
        };
        match &event {
            SourceEvent::EndOfStream => bail!("source {} ended before the plan did", self.spec),
            SourceEvent::Sample(s) => {
                let t0 = *self.first_board_us.get_or_insert(s.raw.board_time_us);
                let t = s.raw.board_time_us.saturating_sub(t0) as f64 * 1e-6;
                if t >= self.segment_end_s {
                    self.held = Some(event);
                    self.last_t_s = self.segment_end_s;
                    return Ok(Some(Step::SegmentDone));
                }
                self.last_t_s = t;
                if let (Some(m), Some(c)) = (self.mover.as_mut(), self.source.control()) {
                    m.tick(c, t)?;
                }
            }
            _ => {}
        }
        Ok(Some(Step::Event(event)))
    }

    fn teardown(&mut self) -> Result<()> {
        let mut first_err = None;
        if let (Some(m), Some(c)) = (self.mover.as_mut(), self.source.control()) {
            if let Err(e) = m.disable(c) {
                first_err = Some(anyhow!("cannot disable the hip drive: {e:#}"));
            }
        }
        if let Err(e) = self.source.stop() {
            first_err.get_or_insert(anyhow!("cannot stop source {}: {e}", self.spec));
        }
        match first_err {
            Some(e) => Err(e),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::run::mover::TrajectoryMover;
    use crate::run::plan::MotionLimits;
    use acc8r_proto::icd::MotorMode;
    use acc8r_proto::RawSample;
    use drivers::{
        BoardTimeProvenance, Command, Control, MotorCommand, SampleEvent, SourceError, SourceInfo,
    };
    use std::sync::{Arc, Mutex};

    /// A live source: a sample every 2 ms of board time from 1 s on; the
    /// motor commands it is sent, logged.
    struct Fake {
        seq: u64,
        sent: Arc<Mutex<Vec<MotorCommand>>>,
        with_control: bool,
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
            self.seq += 1;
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

    fn samples_of(station: &mut DriveStation, seg: &Segment) -> usize {
        station.begin(seg).unwrap();
        let mut n = 0;
        loop {
            match station.next(Duration::ZERO).unwrap() {
                Some(Step::SegmentDone) => return n,
                Some(Step::Event(SourceEvent::Sample(_))) => n += 1,
                other => panic!("{other:?}"),
            }
        }
    }

    #[test]
    fn drive_station_times_segments_by_board_time_and_commands_every_sample() {
        let sent = Arc::new(Mutex::new(Vec::new()));
        let fake = Fake {
            seq: 0,
            sent: sent.clone(),
            with_control: true,
        };
        let mover = TrajectoryMover::new(MotionLimits::DEFAULT);
        let mut st = DriveStation::new(Box::new(fake), "fake:".into(), Some(Box::new(mover)));
        let pose = Segment::Pose {
            theta1_rad: 0.2,
            move_s: 0.5,
            settle_s: 0.0,
            hold_s: 0.5,
        };
        let rest = Segment::Rest { duration_s: 0.4 };
        assert!(st.check(&pose).is_ok());
        // 1 s at 500 Hz, then 0.4 s: board time from the first sample.
        assert_eq!(samples_of(&mut st, &pose), 500);
        assert_eq!(samples_of(&mut st, &rest), 200);
        st.teardown().unwrap();
        let sent = sent.lock().unwrap();
        assert_eq!(
            sent.len(),
            701,
            "one command per sample, and the teardown's"
        );
        // Held at the pose at the end of the first segment, disabled in the rest.
        assert_eq!(
            (sent[499].mode, sent[499].setpoint),
            (MotorMode::Position, 200_000)
        );
        assert!(sent[500..].iter().all(|c| c.mode == MotorMode::Disabled));
    }

    #[test]
    fn a_moving_segment_without_a_drive_is_refused() {
        let fake = Fake {
            seq: 0,
            sent: Arc::default(),
            with_control: false,
        };
        let mover = TrajectoryMover::new(MotionLimits::DEFAULT);
        let mut st = DriveStation::new(Box::new(fake), "fake:".into(), Some(Box::new(mover)));
        assert!(st.check(&Segment::Rest { duration_s: 1.0 }).is_ok());
        let swing = Segment::Swing {
            theta1_rad: 0.3,
            psi_rad: 0.0,
            move_s: 1.0,
            hold_s: 0.0,
            swing_s: 1.0,
        };
        assert!(st.check(&swing).unwrap_err().contains("no hip drive"));
    }
}
