//! Regression tests of issue 8's data-quality defects: each reproduces the
//! defect as the issue writes it (a damaged chunk, an unphysical rig file, a
//! recording that got nothing, a board that sends garbage, bad board time, a
//! file that never ends, the smaller items) and checks the wanted answer.

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use rig::recording::{self, SampleMsg, META_RUN, META_SUMMARY, TOPIC_SAMPLE};

fn rig() -> Command {
    Command::new(env!("CARGO_BIN_EXE_rig"))
}

fn run(args: &[&str]) -> Output {
    rig().args(args).output().expect("rig runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn p(path: &Path) -> &str {
    path.to_str().expect("utf-8 path")
}

/// Records the simulated `source` for `duration` s into `dir/name`.
fn record(dir: &Path, name: &str, source: &str, duration: &str, extra: &[&str]) -> PathBuf {
    let out = dir.join(name);
    let mut args = vec!["record", "--source", source, "--duration", duration];
    args.extend_from_slice(extra);
    args.extend_from_slice(&["--out", p(&out)]);
    let o = run(&args);
    assert!(o.status.success(), "record failed: {}", stderr(&o));
    out
}

/// One message to write: channel (index into the topics given), log time, JSON.
type Msg = (usize, u64, Vec<u8>);

/// Writes an MCAP file with a channel per entry of `topics` (a topic may
/// appear twice), the metadata records and the messages, in that order.
fn write_mcap(
    path: &Path,
    topics: &[&str],
    metadata: &BTreeMap<String, BTreeMap<String, String>>,
    messages: &[Msg],
    compression: Option<mcap::Compression>,
    chunk_size: u64,
) {
    let file = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let mut w = mcap::WriteOptions::new()
        .compression(compression)
        .chunk_size(Some(chunk_size))
        .create(file)
        .unwrap();
    let schema = w.add_schema("any", "jsonschema", b"{}").unwrap();
    // Channel metadata differs, so a topic given twice is two channels.
    let ids: Vec<u16> = topics
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let meta = BTreeMap::from([("index".to_string(), i.to_string())]);
            w.add_channel(schema, t, "json", &meta).unwrap()
        })
        .collect();
    for (name, entries) in metadata {
        w.write_metadata(&mcap::records::Metadata {
            name: name.clone(),
            metadata: entries.clone(),
        })
        .unwrap();
    }
    for (k, (c, t, data)) in messages.iter().enumerate() {
        let header = mcap::records::MessageHeader {
            channel_id: ids[*c],
            sequence: k as u32,
            log_time: *t,
            publish_time: *t,
        };
        w.write_to_known_channel(&header, data).unwrap();
    }
    w.finish().unwrap();
}

/// Metadata records by name.
type Metadata = BTreeMap<String, BTreeMap<String, String>>;

/// A recording's samples and metadata, to rewrite.
fn samples_of(path: &Path) -> (Vec<(u64, SampleMsg)>, Metadata) {
    let rec = recording::read_recording(path, false).unwrap();
    (rec.samples, rec.metadata)
}

fn json(m: &SampleMsg) -> Vec<u8> {
    serde_json::to_vec(m).unwrap()
}

/// The top-level records of an MCAP file: (offset, opcode, length).
fn records(bytes: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut out = Vec::new();
    let mut at = 8;
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        out.push((at, op, len));
        if op == mcap::records::op::FOOTER {
            break;
        }
        at += 9 + len;
    }
    out
}

// --- defect 3 -------------------------------------------------------------

#[test]
fn issue8_a_chunk_failing_its_crc_is_refused_then_skipped_with_recover() {
    let dir = tempfile::tempdir().unwrap();
    let good = record(
        dir.path(),
        "good.mcap",
        "mock:free-swing",
        "8",
        &["--seed", "3"],
    );
    let (samples, metadata) = samples_of(&good);
    // The same samples in uncompressed chunks of about 64 kB, so that a
    // count can be altered in place, as a bit flip on disk would.
    let plain = dir.path().join("plain.mcap");
    let msgs: Vec<Msg> = samples.iter().map(|(t, m)| (0, *t, json(m))).collect();
    write_mcap(&plain, &[TOPIC_SAMPLE], &metadata, &msgs, None, 64 << 10);
    let o = run(&["validate", p(&plain)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));

    let mut bytes = std::fs::read(&plain).unwrap();
    let chunks: Vec<(usize, u8, usize)> = records(&bytes)
        .into_iter()
        .filter(|r| r.1 == mcap::records::op::CHUNK)
        .collect();
    assert!(chunks.len() > 4, "{} chunks", chunks.len());
    // Alter one resolver count in the third chunk: still valid JSON, still
    // a plausible sample, but not what the board sent.
    let (at, _, len) = chunks[2];
    let body = &mut bytes[at + 9..at + 9 + len];
    let key = b"\"resolver\":";
    let pos = body.windows(key.len()).position(|w| w == key).unwrap() + key.len();
    body[pos] = if body[pos] == b'1' { b'2' } else { b'1' };
    let damaged = dir.path().join("damaged.mcap");
    std::fs::write(&damaged, &bytes).unwrap();

    // Without --recover: refused, naming the chunk by its offset.
    let o = run(&["validate", p(&damaged)]);
    assert_eq!(o.status.code(), Some(1), "{}", stdout(&o));
    let e = stderr(&o);
    assert!(
        e.contains(&format!("chunk at byte {at}")) && e.contains("CRC") && e.contains("--recover"),
        "{e}"
    );
    // With it: the other chunks are used, and the verdict is data quality.
    let json_out = dir.path().join("v.json");
    let o = run(&["validate", p(&damaged), "--recover", "--json", p(&json_out)]);
    assert_eq!(o.status.code(), Some(4), "{}", stdout(&o));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json_out).unwrap()).unwrap();
    let findings = v["verdict"]["findings"].to_string();
    assert!(
        findings.contains(&format!("chunk at byte {at}")),
        "{findings}"
    );
    let used = v["total"].as_u64().unwrap();
    assert!(
        used < samples.len() as u64 && used > samples.len() as u64 / 2,
        "{used}"
    );
    // `estimate` refuses it as well.
    let o = run(&[
        "estimate",
        "--input",
        p(&damaged),
        "--output",
        p(&dir.path().join("e.csv")),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));

    // A compressed recording with a flipped byte in a chunk: refused too.
    let mut bytes = std::fs::read(&good).unwrap();
    let chunk = records(&bytes)
        .into_iter()
        .filter(|r| r.1 == mcap::records::op::CHUNK)
        .nth(1)
        .unwrap();
    bytes[chunk.0 + 9 + chunk.2 - 100] ^= 0x55;
    let flipped = dir.path().join("flipped.mcap");
    std::fs::write(&flipped, &bytes).unwrap();
    let o = run(&["validate", p(&flipped)]);
    assert_eq!(o.status.code(), Some(1), "{}", stdout(&o));
    assert!(
        stderr(&o).contains(&format!("chunk at byte {}", chunk.0)),
        "{}",
        stderr(&o)
    );
    let o = run(&["validate", p(&flipped), "--recover"]);
    assert_eq!(o.status.code(), Some(4), "{}", stdout(&o));
}

// --- defect 4 -------------------------------------------------------------

#[test]
fn issue8_the_rig_file_is_held_to_physical_bounds_naming_the_key_written() {
    let dir = tempfile::tempdir().unwrap();
    let nominal = rig::config::NOMINAL_RIG_TOML;
    let cases: Vec<(String, &str)> = vec![
        (
            nominal.replace("upper_length = 0.40", "upper_length = 0.001"),
            "geometry.upper_length",
        ),
        (
            nominal.replace("lower_length = 0.40", "lower_length = 1e100"),
            "geometry.lower_length",
        ),
        (
            format!("{nominal}\n[dynamics]\nupper_mass_kg = 0.0001\n"),
            "dynamics.upper_mass_kg",
        ),
        (
            format!("{nominal}\n[dynamics]\nlower_mass_kg = 1e6\n"),
            "dynamics.lower_mass_kg",
        ),
        // More inertia than a 1 kg mass on a 0.4 m bar can have (0.04 kg·m²).
        (
            format!("{nominal}\n[dynamics]\nupper_inertia_kgm2 = 5.0\n"),
            "dynamics.upper_inertia_kgm2",
        ),
        (
            format!("{nominal}\n[dynamics]\nknee_damping_nms = 1e9\n"),
            "dynamics.knee_damping_nms",
        ),
        (nominal.replace("s2 = 0.30", "s2 = 0.1001"), "sites.s2"),
        // The dry friction and the pivot's motion, too.
        (
            format!("{nominal}\n[dynamics]\nhip_coulomb_nm = 1e9\n"),
            "dynamics.hip_coulomb_nm",
        ),
        (
            format!("{nominal}\n[dynamics]\ncoulomb_velocity_radps = 0\n"),
            "dynamics.coulomb_velocity_radps",
        ),
        (
            format!("{nominal}\n[dynamics.base]\nx_amplitude_m = 1e100\n"),
            "dynamics.base.x_amplitude_m",
        ),
        (
            format!("{nominal}\n[dynamics.base]\ny_frequency_hz = 1e300\n"),
            "dynamics.base.y_frequency_hz",
        ),
    ];
    for (text, key) in cases {
        let rig_file = file(dir.path(), "rig.toml", &text);
        let o = try_record(dir.path(), "mock:free-swing", "2", &["--rig", p(&rig_file)]);
        let e = expect(&o, 1, &[key, "line"]);
        // The key written, not one derived from it.
        if key == "geometry.lower_length" {
            assert!(!e.contains("inertia"), "{e}");
        }
        assert!(e.len() < 600, "short message: {e}");
        assert!(
            !dir.path().join("x.mcap").exists(),
            "{key}: a recording was written"
        );
    }
    // The nominal rig and a heavy, long one within bounds are accepted.
    let heavy = format!(
        "{nominal}\n[dynamics]\nupper_mass_kg = 5.0\nupper_inertia_kgm2 = 0.05\n\
         hip_coulomb_nm = 0.02\n[dynamics.base]\nx_amplitude_m = 0.01\nx_frequency_hz = 2\n"
    );
    let ok = file(dir.path(), "ok.toml", &heavy);
    expect(
        &try_record(dir.path(), "mock:free-swing", "1", &["--rig", p(&ok)]),
        0,
        &[],
    );
}

#[test]
fn issue8_what_the_recorder_writes_its_reader_takes_nan_and_inf_included() {
    use rig::recording::{DriveFeedbackMsg, KneeMsg, Recorder, ReferenceMsg, RunMeta, TruthMsg};
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("nan.mcap");
    let mut w = Recorder::create(&path).unwrap();
    w.run_meta(&RunMeta {
        rig_toml: Some(rig::config::NOMINAL_RIG_TOML.into()),
        duration_s: Some(f64::INFINITY),
        ..RunMeta::default()
    })
    .unwrap();
    let bad = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY];
    for (k, &x) in bad.iter().enumerate() {
        let t = 1000 * k as u64;
        w.write_truth(
            t,
            &TruthMsg {
                theta1: x,
                theta2: x,
                psi: x,
                omega1: x,
                omega2: 1.0,
            },
        )
        .unwrap();
        w.write_knee(
            t,
            &KneeMsg {
                psi: Some(x),
                valid: true,
                theta1: Some(x),
                reason: None,
            },
        )
        .unwrap();
        w.write_reference(
            t,
            &ReferenceMsg {
                psi: Some(x),
                valid: true,
            },
        )
        .unwrap();
        w.write_drive_feedback(
            t,
            &DriveFeedbackMsg {
                hip_angle_rad: x,
                hip_velocity_radps: x,
                state: 0,
                counter: None,
                host_time_ns: None,
            },
        )
        .unwrap();
    }
    w.finish().unwrap();
    let rec = recording::read_recording(&path, false).expect("the reader takes what was written");
    assert_eq!(rec.truth.len(), 3);
    assert!(rec
        .truth
        .iter()
        .all(|(_, m)| m.theta1.is_nan() && m.omega2 == 1.0));
    assert!(rec
        .drive_feedback
        .iter()
        .all(|(_, m)| m.hip_angle_rad.is_nan()));
    assert!(rec.knee.iter().all(|(_, m)| m.psi.is_none()));
    let meta = RunMeta::from_recording(&rec, "nan.mcap").unwrap();
    assert_eq!(
        meta.duration_s, None,
        "a non-finite duration reads back as absent"
    );
    // A `rig.run` the reader would refuse is not written at all.
    let mut w = Recorder::create(&dir.path().join("phase.mcap")).unwrap();
    let e = w
        .run_meta(&RunMeta {
            phases: vec![estimator::Phase {
                name: "rest".into(),
                start_s: f64::NAN,
                end_s: None,
            }],
            ..RunMeta::default()
        })
        .unwrap_err();
    assert!(format!("{e:#}").contains("phases"), "{e:#}");
}

// --- defect 6 -------------------------------------------------------------

/// `rig record --source candump:LOG --duration 5`, as it ran.
fn record_candump(dir: &Path, log: &Path) -> Output {
    let spec = format!("candump:{}", log.display());
    run(&[
        "record",
        "--source",
        &spec,
        "--duration",
        "5",
        "--out",
        p(&dir.join("cd.mcap")),
    ])
}

#[test]
fn issue8_a_recording_that_got_no_sample_exits_4_and_says_why() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let empty = d.join("empty.log");
    std::fs::write(&empty, "").unwrap();
    let binary = d.join("binary.log");
    let noise: Vec<u8> = (0..20_000u32)
        .map(|i| (i.wrapping_mul(2_654_435_761) >> 13) as u8)
        .collect();
    std::fs::write(&binary, noise).unwrap();
    // candump's default (not -L) format.
    let plain = d.join("plain.log");
    std::fs::write(
        &plain,
        "  can0  101   [8]  00 01 02 03 04 05 06 07\n  can0  102   [8]  00 01 02 03 04 05 06 07\n",
    )
    .unwrap();
    // ACC frames of whole samples, but no TIME frame.
    let layout = acc8r_proto::can::CanLayout::acc8r().unwrap();
    let enc = acc8r_proto::can::CanEncoder::new(layout);
    let mut text = String::new();
    for k in 0..200u64 {
        let raw = acc8r_proto::RawSample {
            seq: k,
            board_time_us: 2000 * k,
            counts: [100; 8],
            resolver: 1000,
            flags: 0,
        };
        for frame in enc.encode_sample(&raw).unwrap() {
            let rec = acc8r_proto::candump::CandumpRecord {
                timestamp_ns: 1_700_000_000_000_000_000 + 2_000_000 * k,
                interface: "can0".into(),
                frame,
                direction: None,
            };
            acc8r_proto::candump::write_record(&rec, &mut text);
        }
    }
    let no_time = d.join("no_time.log");
    std::fs::write(&no_time, text).unwrap();
    for (log, says) in [
        (&empty, "delivered nothing"),
        (&binary, "not candump -L format"),
        (&plain, "not candump -L format"),
        (&no_time, "no TIME frames: board time unknown"),
    ] {
        let o = record_candump(d, log);
        assert_eq!(
            o.status.code(),
            Some(4),
            "{}: {}",
            log.display(),
            stderr(&o)
        );
        assert!(
            stderr(&o).contains(says),
            "{}: {}",
            log.display(),
            stderr(&o)
        );
    }
}

#[test]
fn issue8_a_failed_or_short_recording_is_a_data_quality_failure() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // The source fails after 3 s of the 20 asked: record says so (exit 1)
    // and validate says how it ended and how much it holds.
    let failed = d.join("failed.mcap");
    let o = run(&[
        "record",
        "--source",
        "mock:free-swing",
        "--duration",
        "20",
        "--disconnect-after",
        "3",
        "--out",
        p(&failed),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let o = run(&["validate", p(&failed)]);
    assert_eq!(o.status.code(), Some(4), "{}", stdout(&o));
    let text = stdout(&o);
    assert!(
        text.contains("ended by an error") && text.contains("of the 20 s asked"),
        "{text}"
    );
    // A replay that ends before the duration asked.
    let six = record(d, "six.mcap", "mock:free-swing", "6", &[]);
    let spec = format!("mcap:{}", six.display());
    let short = record(d, "short.mcap", &spec, "30", &[]);
    let o = run(&["validate", p(&short)]);
    assert_eq!(o.status.code(), Some(4), "{}", stdout(&o));
    let text = stdout(&o);
    assert!(
        text.contains("ended by end of stream") && text.contains("6 s of the 30 s asked (20%)"),
        "{text}"
    );
    // The full recording is not.
    let o = run(&["validate", p(&six)]);
    assert_eq!(o.status.code(), Some(0), "{}", stdout(&o));
}

// --- defect 7 -------------------------------------------------------------

/// `rig record --source serial:PTY --duration 30` against whatever `feed`
/// writes on the pty's other end; how long it took.
fn record_from_pty(
    dir: &Path,
    extra: &[&str],
    feed: impl FnOnce(serialport::TTYPort) + Send + 'static,
) -> (Output, Duration) {
    let (master, slave) = serialport::TTYPort::pair().unwrap();
    let name = serialport::SerialPort::name(&slave).unwrap();
    let feeder = std::thread::spawn(move || feed(master));
    let started = Instant::now();
    let spec = format!("serial:{name}");
    let mut args = vec!["record", "--source", spec.as_str(), "--duration", "30"];
    args.extend_from_slice(extra);
    let out = dir.join("pty.mcap");
    args.extend_from_slice(&["--out", p(&out)]);
    let o = run(&args);
    let took = started.elapsed();
    drop(slave);
    let _ = feeder.join();
    (o, took)
}

#[test]
fn issue8_a_board_that_sends_garbage_or_nothing_ends_the_recording() {
    let dir = tempfile::tempdir().unwrap();
    // Garbage, steadily, for 8 s: COBS-delimited packets that never pass.
    let (o, took) = record_from_pty(dir.path(), &[], |mut f| {
        let end = Instant::now() + Duration::from_secs(8);
        let mut k = 0u32;
        while Instant::now() < end {
            let chunk: Vec<u8> = (0..512u32)
                .map(|i| ((i + k).wrapping_mul(2_654_435_761) >> 11) as u8)
                .collect();
            k += 512;
            if f.write_all(&chunk).is_err() {
                break;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    });
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(took < Duration::from_secs(7), "stall not ended: {took:?}");
    let e = stderr(&o);
    assert!(
        e.contains("--stall-timeout") && e.contains("uart:") && e.contains("problems"),
        "{e}"
    );
    assert!(
        e.contains("warning: no sample from"),
        "the wait says what arrived: {e}"
    );
    // Nothing at all, with a longer timeout.
    let (o, took) = record_from_pty(dir.path(), &["--stall-timeout", "1.5"], |f| {
        std::thread::sleep(Duration::from_secs(5));
        drop(f);
    });
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(took < Duration::from_secs(5), "{took:?}");
    assert!(stderr(&o).contains("0 bytes"), "{}", stderr(&o));
    expect(
        &try_record(
            dir.path(),
            "mock:free-swing",
            "1",
            &["--stall-timeout", "0"],
        ),
        2,
        &["--stall-timeout 0"],
    );
}

// --- defect 10 ------------------------------------------------------------

#[test]
fn issue8_bad_board_time_is_a_timing_finding_not_accuracy() {
    let dir = tempfile::tempdir().unwrap();
    let good = record(dir.path(), "good.mcap", "mock:forced", "8", &[]);
    let (samples, metadata) = samples_of(&good);
    let meta: BTreeMap<String, BTreeMap<String, String>> = metadata
        .into_iter()
        .filter(|(k, _)| k == META_RUN || k == META_SUMMARY)
        .collect();
    let validate = |name: &str, topics: &[&str], msgs: Vec<Msg>, says: &[&str]| {
        let path = dir.path().join(name);
        let zstd = Some(mcap::Compression::Zstd);
        write_mcap(&path, topics, &meta, &msgs, zstd, 1 << 20);
        expect(&run(&["validate", p(&path)]), 4, says);
    };
    // One board time backwards.
    let mut one_back = samples.clone();
    one_back[2500].1.board_time_us = one_back[2499].1.board_time_us - 1000;
    let msgs = one_back.iter().map(|(t, m)| (0, *t, json(m))).collect();
    validate(
        "back.mcap",
        &[TOPIC_SAMPLE],
        msgs,
        &["timing: board time goes backwards once (first at sample 2500"],
    );
    // Every sample duplicated on a second channel of the same topic.
    let msgs = samples
        .iter()
        .flat_map(|(t, m)| [(0, *t, json(m)), (1, *t, json(m))])
        .collect();
    validate(
        "twice.mcap",
        &[TOPIC_SAMPLE, TOPIC_SAMPLE],
        msgs,
        &[
            "timing: board time repeats 4000 times",
            "2 channels carry /acc8r/sample",
        ],
    );
}

// --- defect 11 ------------------------------------------------------------

#[test]
fn issue8_inputs_that_never_end_or_hold_huge_records_stop_with_an_error() {
    let dir = tempfile::tempdir().unwrap();
    // /dev/zero as the input: stops at the line limit, at once.
    let started = Instant::now();
    let mut child = rig()
        .args(["validate", "/dev/zero"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if started.elapsed() > Duration::from_secs(30) {
            let _ = child.kill();
            panic!("validate /dev/zero did not stop");
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    let mut e = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut e).unwrap();
    assert_eq!(status.code(), Some(1), "{e}");
    assert!(e.contains("/dev/zero") && e.contains("byte 0"), "{e}");
    // A 50 MB CSV cell: refused with its line and offset, never echoed.
    let csv = dir.path().join("big.csv");
    let mut f = std::io::BufWriter::new(std::fs::File::create(&csv).unwrap());
    writeln!(f, "t,a1,a2,a3,a4,a5,a6,a7,a8,reference").unwrap();
    writeln!(f, "0,0,0,0,0,0,0,0,9.8,0").unwrap();
    write!(f, "0.002,").unwrap();
    f.write_all(&vec![b'7'; 50 << 20]).unwrap();
    writeln!(f, ",0,0,0,0,0,0,9.8,0").unwrap();
    f.flush().unwrap();
    let o = run(&["validate", p(&csv)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("line 3") && e.contains("byte 58") && e.len() < 400,
        "{e}"
    );
    // An MCAP record claiming more than the limit: named with its offset.
    let mut bytes = mcap::MAGIC.to_vec();
    bytes.push(mcap::records::op::CHUNK);
    bytes.extend_from_slice(&(5u64 << 30).to_le_bytes());
    bytes.extend_from_slice(&[0u8; 64]);
    let huge = dir.path().join("huge.mcap");
    std::fs::write(&huge, bytes).unwrap();
    let o = run(&["validate", p(&huge)]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("record at byte 8") && stderr(&o).contains("MiB"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn issue8_validation_keeps_about_ten_bytes_per_sample() {
    // The store of a recording: an hour at 2 kHz fits in about 75 MB.
    let mut store = rig::validate::SampleStore::resolver(Some(0.3));
    let raw = acc8r_proto::RawSample {
        seq: 0,
        board_time_us: 0,
        counts: [0; 8],
        resolver: 0,
        flags: 0,
    };
    let n = 1_000_000u64;
    for k in 0..n {
        store.push_raw(500 * k, &raw, Some(0.3));
    }
    let per_sample = store.heap_bytes() as f64 / n as f64;
    assert!(per_sample < 11.5, "{per_sample} bytes per sample");
}

// --- defect 13 ------------------------------------------------------------

const HEADER: &str = "t,a1,a2,a3,a4,a5,a6,a7,a8,reference\n";

/// Writes `dir/name` with `text` and returns its path.
fn file(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

/// `rig record --source SOURCE --duration S --out dir/x.mcap EXTRA…`.
fn try_record(dir: &Path, source: &str, duration: &str, extra: &[&str]) -> Output {
    let out = dir.join("x.mcap");
    let mut args = vec![
        "record",
        "--source",
        source,
        "--duration",
        duration,
        "--out",
        p(&out),
    ];
    args.extend_from_slice(extra);
    run(&args)
}

/// Exit `code`, and every one of `says` in what the command printed;
/// returns that text.
fn expect(o: &Output, code: i32, says: &[&str]) -> String {
    let text = format!("{}{}", stdout(o), stderr(o));
    assert_eq!(o.status.code(), Some(code), "{text}");
    for s in says {
        assert!(text.contains(s), "`{s}` missing: {text}");
    }
    text
}

#[test]
fn issue8_smaller_data_items() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // "rerun with --recover" only where the command has it and there is
    // something to recover.
    let good = record(d, "good.mcap", "mock:free-swing", "6", &[]);
    let bytes = std::fs::read(&good).unwrap();
    let cut = d.join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() * 2 / 3]).unwrap();
    let e = expect(
        &try_record(d, &format!("mcap:{}", cut.display()), "5", &[]),
        1,
        &["truncated"],
    );
    assert!(!e.contains("--recover"), "record has no --recover: {e}");
    expect(&run(&["validate", p(&cut)]), 1, &["rerun with --recover"]);
    let head = d.join("head.mcap");
    std::fs::write(&head, &bytes[..600]).unwrap();
    let e = expect(
        &run(&["validate", p(&head)]),
        1,
        &["no complete raw sample"],
    );
    assert!(!e.contains("--recover"), "nothing to recover: {e}");

    // A 10 Hz CSV and the default low-pass: the message says what is wrong.
    let rows: String = (0..100)
        .map(|k| format!("{},0,0,0,0,0,0,0,9.8,0\n", k as f64 * 0.1))
        .collect();
    let slow = file(d, "slow.csv", &format!("{HEADER}{rows}"));
    let e = expect(&run(&["validate", p(&slow)]), 2, &["sampled at 10 Hz"]);
    assert!(!e.contains("--lowpass-hz 5"), "{e}");

    // Duplicate CSV columns are refused, naming the column.
    let dup = file(
        d,
        "dup.csv",
        "t,a1,a2,a3,a4,a5,a6,a7,a8,a3,reference\n0,0,0,0,0,0,0,0,9.8,5,0\n",
    );
    expect(
        &run(&["validate", p(&dup)]),
        1,
        &["column `a3` appears twice"],
    );

    // A one-row CSV: too few samples (data quality), not accuracy.
    let one = file(d, "one.csv", &format!("{HEADER}0,0,0,0,0,0,0,0,9.8,0\n"));
    expect(&run(&["validate", p(&one)]), 4, &["too few samples"]);

    // candump:DIR says it is a directory.
    expect(
        &try_record(d, &format!("candump:{}", d.display()), "1", &[]),
        1,
        &["is a directory"],
    );

    // --duration has an upper bound; numbers in messages are short.
    for (value, says) in [("1e9", "at most 604800 s"), ("1e300", "--duration 1e300:")] {
        let e = expect(&try_record(d, "mock:free-swing", value, &[]), 2, &[says]);
        assert!(e.len() < 300, "{e}");
    }
    let e = expect(
        &run(&["validate", p(&good), "--max-rms-rad=-1e300"]),
        2,
        &["-1e300"],
    );
    assert!(e.len() < 200, "{e}");
    let rig_file = file(
        d,
        "rig.toml",
        &rig::config::NOMINAL_RIG_TOML.replace("s2 = 0.30", "s2 = 1.0219999999999998"),
    );
    let e = expect(
        &run(&["validate", p(&good), "--rig", p(&rig_file)]),
        1,
        &["1.022 m"],
    );
    assert!(!e.contains("1.0219999999999998"), "{e}");
    // Scenario names are listed once.
    let e = expect(
        &try_record(d, "mock:jump", "1", &[]),
        2,
        &["unknown scenario"],
    );
    assert_eq!(e.matches("free-swing").count(), 1, "{e}");

    // Channel values of 1e200 are not physical: refused, with the limit
    // the rig file's [estimator] sets.
    let first = "0,0,0,0,0,0,0,0,9.8,0\n";
    let wild = file(
        d,
        "wild.csv",
        &format!("{HEADER}{first}0.002,1e200,0,0,0,0,0,0,9.8,0\n"),
    );
    expect(
        &run(&["validate", p(&wild)]),
        1,
        &["line 3", "`a1`", "max_abs_accel_mps2"],
    );
    let loud = file(
        d,
        "loud.csv",
        &format!("{HEADER}{first}0.002,600,0,0,0,0,0,0,9.8,0\n"),
    );
    let out = d.join("l.csv");
    let estimate = |extra: &[&str]| {
        let mut args = vec!["estimate", "--input", p(&loud), "--output", p(&out)];
        args.extend_from_slice(extra);
        run(&args)
    };
    // 600 m/s² is beyond the default 50 g; a rig file can allow it.
    expect(&estimate(&[]), 1, &["600 m/s²"]);
    let high = file(
        d,
        "high.toml",
        &format!(
            "{}\n[estimator]\nmax_abs_accel_mps2 = 1000\n",
            rig::config::NOMINAL_RIG_TOML
        ),
    );
    expect(&estimate(&["--rig", p(&high)]), 0, &[]);
}

#[test]
fn issue8_a_recording_without_a_sample_leaves_an_existing_out_as_it_was() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let empty = file(d, "empty.log", "");
    // An earlier recording at the --out name.
    let old = record(d, "cd.mcap", "mock:forced", "1", &[]);
    let before = std::fs::read(&old).unwrap();
    let o = record_candump(d, &empty);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("is left as it was"), "{}", stderr(&o));
    assert_eq!(
        std::fs::read(&old).unwrap(),
        before,
        "the old recording is untouched"
    );
    let names: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        !names
            .iter()
            .any(|n| n.contains("partial") || n.ends_with(".tmp")),
        "nothing left behind: {names:?}"
    );
    // Without an earlier file, none is made.
    std::fs::remove_file(&old).unwrap();
    let o = record_candump(d, &empty);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    assert!(stderr(&o).contains("was not written"), "{}", stderr(&o));
    assert!(!old.exists());
}
