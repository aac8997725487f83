//! The simulated rig behind the [`Source`] trait (`mock:free-swing`,
//! `mock:forced`).

use std::time::Duration;

use acc8r_proto::BoardStatus;
use drivers::{BoardTimeProvenance, SampleEvent, Source, SourceError, SourceEvent, SourceInfo};
use sim::{MockConfig, MockError, Simulation, MOCK_FIRMWARE};

/// The simulated rig as a [`Source`]: yields a sample per call (and a STATUS
/// heartbeat each `status_interval_s`), never waits, ends only if a duration
/// was set. Truth rides along in [`SampleEvent::truth`]; board time is the
/// simulated board's own ([`BoardTimeProvenance::Native`]). [`Source::stop`]
/// pauses and [`Source::start`] resumes where it left off: the simulated clock
/// only advances as samples are taken. It takes no commands (no
/// [`Source::control`]).
#[derive(Debug, Clone)]
pub struct MockSource {
    sim: Simulation,
    started: bool,
    end_seq: Option<u64>,
    status_every: Option<u64>,
    next_status_seq: u64,
}

impl MockSource {
    /// A source for `config` (validated as by [`Simulation::new`]).
    pub fn new(config: &MockConfig) -> Result<Self, MockError> {
        let sim = Simulation::new(config)?;
        let fs = sim.fs_hz();
        Ok(Self {
            end_seq: config.duration_s.map(|d| (d * fs).round() as u64),
            status_every: config
                .status_interval_s
                .map(|s| ((s * fs).round() as u64).max(1)),
            next_status_seq: 0,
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
        let (raw, truth) = self.sim.next_sample();
        Ok(Some(SourceEvent::Sample(SampleEvent {
            raw,
            host_time_ns: None,
            board_time: BoardTimeProvenance::Native,
            truth: Some(truth),
        })))
    }

    fn stop(&mut self) -> Result<(), SourceError> {
        self.started = false;
        Ok(())
    }

    fn info(&self) -> SourceInfo {
        SourceInfo {
            backend: "mock".to_owned(),
            spec: self.spec(),
            port: None,
            firmware: Some(format!("mock {}.{}", MOCK_FIRMWARE.0, MOCK_FIRMWARE.1)),
            sample_rate_hz: Some(self.sim.fs_hz()),
            phases: self.sim.phases(),
            details: self.sim.details(),
        }
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use sim::Scenario;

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
                    assert!(e.truth.is_some() && e.host_time_ns.is_none());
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
