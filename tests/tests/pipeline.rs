//! Pipeline tests across crates: simulate → estimate → record → read back →
//! validate, in process. The source contract on every backend is
//! `contract.rs`.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use std::time::Duration;

use drivers::{Source, SourceEvent};
use estimator::angle::wrap_pi;
use estimator::{EstimatorConfig, Geometry, KneeEstimator};
use rig::recording::{read_recording, Recorder, SampleMsg, TruthMsg};
use rig::sim_source::MockSource;
use sim::{MockConfig, Scenario};

fn mock(scenario: &str, seed: u64) -> MockSource {
    let scenario = Scenario::parse(scenario).expect("known scenario");
    let config = MockConfig {
        scenario,
        seed,
        ..MockConfig::default()
    };
    MockSource::new(&config).expect("valid mock config")
}

fn samples(src: &mut dyn Source, n: usize) -> Vec<drivers::SampleEvent> {
    src.start().expect("starts");
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        match src
            .next_event(Duration::from_millis(100))
            .expect("no error")
        {
            Some(SourceEvent::Sample(s)) => out.push(s),
            Some(SourceEvent::EndOfStream) => break,
            _ => {}
        }
    }
    src.stop().expect("stops");
    out
}

#[test]
fn estimate_follows_the_simulated_truth() {
    // Independent of the resolver: the per-sample estimate against the true ψ
    // delayed by the board's anti-alias filter (√2/ωc at 40 Hz). The residual
    // bound is from noise (≈ 4e-4 rad per sample, see docs/theory.md) plus the
    // filter's departure from a pure delay at the swing's few hertz.
    let mut src = mock("free-swing", 5);
    let s = samples(&mut src, 5000);
    let est = KneeEstimator::new(Geometry::nominal(), EstimatorConfig::default());
    let delay = 2f64.sqrt() / (2.0 * std::f64::consts::PI * 40.0);
    let fs = 500.0;
    let shift = delay * fs; // samples
    let (k0, frac) = (shift.floor() as usize, shift.fract());
    let mut sq = 0.0;
    let mut n = 0;
    for i in 2500..s.len() {
        let e = est.estimate(&s[i].raw.to_accel_nominal());
        assert!(e.is_valid(), "sample {i}: {:?}", e.invalid);
        let a = s[i - k0].truth.unwrap().psi_rad();
        let b = s[i - k0 - 1].truth.unwrap().psi_rad();
        let truth_delayed = a + frac * wrap_pi(b - a);
        let err = wrap_pi(e.psi_rad - truth_delayed);
        sq += err * err;
        n += 1;
    }
    let rms = (sq / n as f64).sqrt();
    assert!(rms < 2e-3, "rms {rms} rad");
}

/// A recorder at `path` whose `rig.run` names the nominal rig.
fn recorder_on_nominal_rig(path: &std::path::Path) -> Recorder<rig::output::OutFile> {
    let mut rec = Recorder::create(path).unwrap();
    let meta = std::collections::BTreeMap::from([(
        "rig_toml".to_string(),
        rig::config::NOMINAL_RIG_TOML.to_string(),
    )]);
    rec.metadata(rig::recording::META_RUN, meta).unwrap();
    rec
}

#[test]
fn record_read_back_round_trip_is_lossless() {
    let mut src = mock("forced", 9);
    let s = samples(&mut src, 1200);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("r.mcap");
    let mut rec = recorder_on_nominal_rig(&path);
    for ev in &s {
        let t = ev.raw.board_time_us * 1000;
        rec.write_sample(t, &SampleMsg::new(&ev.raw, None)).unwrap();
        rec.write_truth(t, &TruthMsg::from(ev.truth.as_ref().unwrap()))
            .unwrap();
    }
    rec.finish().unwrap();
    let back = read_recording(&path, false).unwrap();
    assert_eq!(back.samples.len(), s.len());
    for (ev, (t, m)) in s.iter().zip(&back.samples) {
        assert_eq!(m.raw(), ev.raw);
        assert_eq!(*t, ev.raw.board_time_us * 1000);
    }
    // Truth survives JSON exactly (shortest round-trip floats).
    for (ev, (_, m)) in s.iter().zip(&back.truth) {
        assert_eq!(m.theta1, ev.truth.unwrap().theta1_rad);
    }
}

#[test]
fn issue7_link_topics_read_back_as_written() {
    use rig::recording::{DriveFeedbackMsg, LinkMsg, ProblemMsg};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.mcap");
    let mut rec = recorder_on_nominal_rig(&path);
    let problem = ProblemMsg {
        layer: "uart".into(),
        kind: "crc_mismatch".into(),
        count: 1,
        position: 1234,
        position_unit: "byte".into(),
        sample_index: 40,
        text: "crc_mismatch ×1 at offset 1234".into(),
        host_time_ns: Some(7),
    };
    let feedback = DriveFeedbackMsg {
        hip_angle_rad: 0.25,
        hip_velocity_radps: -1.5,
        state: 0b101,
        counter: Some(9),
        host_time_ns: None,
    };
    let time = LinkMsg::board_time(500, 1_000_000, Some(8));
    let reply = LinkMsg::text("adapter_reply", "V1013".into(), None);
    rec.write_problem(10, &problem).unwrap();
    rec.write_drive_feedback(11, &feedback).unwrap();
    rec.write_link(12, &time).unwrap();
    rec.write_link(13, &reply).unwrap();
    rec.finish().unwrap();
    let back = read_recording(&path, false).unwrap();
    assert_eq!(back.problems, vec![(10, problem)]);
    assert_eq!(back.drive_feedback, vec![(11, feedback)]);
    assert_eq!(back.link, vec![(12, time), (13, reply)]);
}
