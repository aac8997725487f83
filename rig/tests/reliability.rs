//! Reliability of the `rig` binary at its edges (issue 8): closed and full
//! standard streams, outputs that are inputs, files replaced whole, write
//! failures that say what failed and what was kept, inputs through pipes,
//! and recordings cut short by `kill -9` made whole by `rig recover`, read
//! back by rig and by the Python `mcap` reader's default (seeking) path.
//!
//! The `issue8_tier_*` tests are the fault tier: every command with closed
//! and full standard streams, on a full file system, and `rig record`
//! killed at seeded random moments. Full file systems are small tmpfs
//! mounts (root only); where one cannot be mounted the test says why and
//! skips that part. The Python reader is skipped with a message when the
//! `mcap` module is missing, and required under `CI`.
//!
//! `RIG_UNDER_TEST=PATH` runs these tests against another build of the
//! binary (one without the fixes, to see them fail; `common`).

#![allow(clippy::unwrap_used)] // a failed unwrap is a failed test

mod common;

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::{fixture, mock_board, python_has, record_from, rig, run, stderr};
use rig::recording::{read_recording, read_recording_bytes, META_RUN, META_SUMMARY};

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// A pipe whose reading end is closed before the child starts: every write
/// to it fails with EPIPE, as after `| head -0`.
fn closed() -> Stdio {
    let (r, w) = std::io::pipe().unwrap();
    drop(r);
    w.into()
}

/// `/dev/full`: every write fails with ENOSPC.
fn full() -> Stdio {
    File::options()
        .write(true)
        .open("/dev/full")
        .unwrap()
        .into()
}

/// Runs `args` with the given standard output and error (`None`: captured).
fn run_with(args: &[&str], out: Option<Stdio>, err: Option<Stdio>) -> Output {
    let mut c = rig();
    c.args(args).stdin(Stdio::null());
    c.stdout(out.unwrap_or_else(Stdio::piped));
    c.stderr(err.unwrap_or_else(Stdio::piped));
    c.output().expect("rig runs")
}

/// `record --source mock:free-swing --duration D --out OUT EXTRA…`.
fn mock<'a>(duration: &'a str, out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut v = vec![
        "record",
        "--source",
        "mock:free-swing",
        "--duration",
        duration,
        "--out",
        out,
    ];
    v.extend_from_slice(extra);
    v
}

/// No panic: not exit 101, no panic message or backtrace.
fn assert_no_panic(o: &Output, what: &str) {
    let e = stderr(o);
    assert_ne!(o.status.code(), Some(101), "{what}: panicked: {e}");
    assert!(
        !e.contains("panicked") && !e.contains("stack backtrace"),
        "{what}: {e}"
    );
}

/// Records `mock:free-swing` (seed 1) for `duration` s into `dir/name`.
fn record(dir: &Path, name: &str, duration: &str) -> PathBuf {
    record_from(dir, name, "mock:free-swing", duration, &["--seed", "1"])
}

/// Every file in `dir`, by name.
fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// A small tmpfs, unmounted when dropped; `None` (with the reason printed)
/// where this process cannot mount one.
struct Tmpfs {
    dir: tempfile::TempDir,
}

impl Tmpfs {
    fn mount(size_kib: u32, why: &str) -> Option<Self> {
        let dir = tempfile::tempdir().unwrap();
        let o = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={size_kib}k"), "tmpfs"])
            .arg(dir.path())
            .output();
        match o {
            Ok(o) if o.status.success() => Some(Self { dir }),
            Ok(o) => {
                eprintln!(
                    "skipping {why}: cannot mount a tmpfs ({}; needs root)",
                    String::from_utf8_lossy(&o.stderr).trim()
                );
                None
            }
            Err(e) => {
                eprintln!("skipping {why}: cannot run mount ({e})");
                None
            }
        }
    }

    fn path(&self) -> &Path {
        self.dir.path()
    }

    /// Fills what is left of the file system with a file named `.filler`.
    fn fill(&self) {
        let mut f = File::create(self.path().join(".filler")).unwrap();
        let block = [0u8; 4096];
        while f.write_all(&block).is_ok() {}
        let _ = f.sync_all();
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}

/// What the Python `mcap` reader's default (seeking) path reads from each
/// file: messages per topic and the metadata names, or its error.
/// Messages per topic and metadata names, as the Python reader saw them.
type PythonRead = Result<(BTreeMap<String, u64>, Vec<String>), String>;

fn python_read(files: &[PathBuf]) -> Vec<PythonRead> {
    let script = r#"
import sys, json
from mcap.reader import make_reader
out = []
for path in sys.argv[1:]:
    try:
        with open(path, "rb") as fh:
            r = make_reader(fh)
            counts = {}
            for schema, channel, message in r.iter_messages():
                json.loads(message.data)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
            meta = [m.name for m in r.iter_metadata()]
        out.append({"ok": True, "counts": counts, "meta": meta})
    except Exception as e:
        out.append({"ok": False, "error": type(e).__name__ + ": " + str(e)})
print(json.dumps(out))
"#;
    let o = Command::new("python3")
        .arg("-c")
        .arg(script)
        .args(files)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let v: Vec<serde_json::Value> = serde_json::from_slice(&o.stdout).unwrap();
    v.into_iter()
        .map(|r| {
            if r["ok"] == serde_json::json!(true) {
                let counts = serde_json::from_value(r["counts"].clone()).unwrap();
                let meta = serde_json::from_value(r["meta"].clone()).unwrap();
                Ok((counts, meta))
            } else {
                Err(r["error"].as_str().unwrap_or("?").to_string())
            }
        })
        .collect()
}

/// The per-topic message counts `rig recover` recorded in `rig.recover`.
fn recovered_counts(path: &Path) -> BTreeMap<String, u64> {
    let rec = read_recording(path, false).unwrap();
    serde_json::from_str(&rec.metadata["rig.recover"]["messages"]).unwrap()
}

// ---------------------------------------------------------------- defect 1

#[test]
fn issue8_closed_stdout_ends_quietly_with_the_commands_outcome() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "run.mcap", "4");
    // `rig validate run.mcap | head -0`: the verdict's exit code, no panic.
    for (limit, code) in [("0.05", 0), ("1e-9", 3)] {
        let args = ["validate", s(&rec), "--max-rms-rad", limit];
        assert_eq!(run(&args).status.code(), Some(code));
        let o = run_with(&args, Some(closed()), None);
        assert_no_panic(&o, "validate | head -0");
        assert_eq!(o.status.code(), Some(code), "{}", stderr(&o));
    }
    // `rig record … --validate | head -0`.
    let out = dir.path().join("v.mcap");
    let o = run_with(&mock("3", s(&out), &["--validate"]), Some(closed()), None);
    assert_no_panic(&o, "record --validate | head -0");
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(read_recording(&out, false).unwrap().samples.len(), 1500);
    let o = run_with(&["--help"], Some(closed()), None);
    assert_no_panic(&o, "--help | head -0");
    assert_eq!(o.status.code(), Some(0));
}

#[test]
fn issue8_full_stdout_is_exit_1_naming_stdout() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "run.mcap", "3");
    let o = run_with(&["validate", s(&rec)], Some(full()), None);
    assert_no_panic(&o, "validate > /dev/full");
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(
        e.contains("standard output") && e.contains("no space left on device"),
        "{e}"
    );
    let out = dir.path().join("v.mcap");
    let o = run_with(&mock("2", s(&out), &["--validate"]), Some(full()), None);
    assert_no_panic(&o, "record --validate > /dev/full");
    assert_eq!(o.status.code(), Some(1));
    assert!(stderr(&o).contains("standard output"), "{}", stderr(&o));
    assert!(
        read_recording(&out, false).is_ok(),
        "the recording is finished"
    );
}

#[test]
fn issue8_closed_stderr_never_stops_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    // `rig record … --validate 2>&1 | head -0`: both streams closed.
    let out = dir.path().join("r.mcap");
    let json = dir.path().join("v.json");
    let (r, w) = std::io::pipe().unwrap();
    drop(r);
    let w2 = w.try_clone().unwrap();
    let o = run_with(
        &mock("3", s(&out), &["--validate", "--json", s(&json)]),
        Some(w.into()),
        Some(w2.into()),
    );
    assert_eq!(o.status.code(), Some(0));
    assert_eq!(read_recording(&out, false).unwrap().samples.len(), 1500);
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["verdict"]["accuracy_ok"], serde_json::json!(true));

    // A serial recording at 500 Hz named as 115200 baud warns, at the
    // board's first STATUS, that the link cannot carry the rate: with its
    // standard error closed it goes on to the end.
    let (mut board, pty) = mock_board(&["--link", "uart", "--seed", "3"]);
    let out = dir.path().join("serial.mcap");
    let o = run_with(
        &[
            "record",
            "--source",
            &format!("serial:{pty}"),
            "--baud",
            "115200",
            "--duration",
            "1.5",
            "--out",
            s(&out),
        ],
        None,
        Some(closed()),
    );
    let _ = board.kill();
    let _ = board.wait();
    assert_eq!(o.status.code(), Some(0));
    let n = read_recording(&out, false).unwrap().samples.len();
    assert!((500..=800).contains(&n), "{n} samples for 1.5 s at 500 Hz");
}

#[test]
fn issue8_no_print_macros_that_can_panic() {
    // `println!` and friends panic when their stream is closed or full;
    // rig writes through `rig::output` instead (tests aside).
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let mut found = Vec::new();
    for entry in std::fs::read_dir(&src).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().and_then(|e| e.to_str()) != Some("rs") {
            continue;
        }
        let text = std::fs::read_to_string(&path).unwrap();
        for (i, line) in text.lines().enumerate() {
            if line.starts_with("#[cfg(test)]") {
                break;
            }
            let code = line.split("//").next().unwrap_or("");
            for m in ["println!", "eprintln!", "print!", "eprint!", "dbg!"] {
                let hit = code
                    .match_indices(m)
                    .any(|(at, _)| at == 0 || !code.as_bytes()[at - 1].is_ascii_alphanumeric());
                if hit {
                    found.push(format!("{}:{}: {}", path.display(), i + 1, line.trim()));
                }
            }
        }
    }
    assert!(
        found.is_empty(),
        "print macros in rig:\n{}",
        found.join("\n")
    );
}

// ---------------------------------------------------------------- defect 2

#[test]
fn issue8_an_output_that_is_an_input_is_refused_exit_2() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let r = record(d, "r.mcap", "2");
    let x = d.join("x.log");
    std::fs::copy(fixture("acc8r_swing.candump.log"), &x).unwrap();
    let link = d.join("link.mcap");
    std::os::unix::fs::symlink(&r, &link).unwrap();
    let hard = d.join("hard.mcap");
    std::fs::hard_link(&r, &hard).unwrap();
    let spec = d.join("spec.toml");
    std::fs::write(&spec, "[channels.a1]\nstd = 0.05\n").unwrap();
    let before = (
        std::fs::read(&r).unwrap(),
        std::fs::read(&x).unwrap(),
        std::fs::read(&spec).unwrap(),
    );
    let listing = names(d);
    let c = d.join("c.mcap");
    let n = d.join("n.mcap");
    let (candump_x, mcap_r, mcap_link) = (
        format!("candump:{}", s(&x)),
        format!("mcap:{}", s(&r)),
        format!("mcap:{}", s(&link)),
    );
    let cases: Vec<(Vec<&str>, [&str; 2])> = vec![
        (
            vec![
                "record",
                "--source",
                &candump_x,
                "--candump-out",
                s(&x),
                "--out",
                s(&c),
                "--duration",
                "100",
            ],
            ["--candump-out", "--source candump:"],
        ),
        (
            vec!["estimate", "--input", s(&r), "--output", s(&r)],
            ["--output", "the input"],
        ),
        (
            vec!["validate", s(&r), "--json", s(&r)],
            ["--json", "the input"],
        ),
        (
            mock("1", s(&r), &["--validate", "--json", s(&r)]),
            ["--json", "--out"],
        ),
        (
            mock("1", s(&n), &["--validate", "--json", s(&n)]),
            ["--json", "--out"],
        ),
        (
            vec![
                "record",
                "--source",
                &mcap_r,
                "--out",
                s(&r),
                "--duration",
                "100",
            ],
            ["--out", "--source mcap:"],
        ),
        // The same file through a symlink and a hard link.
        (
            vec!["validate", s(&link), "--json", s(&r)],
            ["--json", "the input"],
        ),
        (
            vec!["estimate", "--input", s(&hard), "--output", s(&r)],
            ["--output", "the input"],
        ),
        (
            vec![
                "record",
                "--source",
                &mcap_link,
                "--out",
                s(&hard),
                "--duration",
                "100",
            ],
            ["--out", "--source mcap:"],
        ),
        (
            vec!["recover", s(&r), "--out", s(&hard)],
            ["--out", "the input"],
        ),
        // The analysis commands' --json (a fix: they wrote it with
        // std::fs::write, over their own input).
        (
            vec!["sensitivity", s(&r), "--json", s(&link)],
            ["--json", "the input"],
        ),
        (
            vec!["budget", "--spec", s(&spec), s(&r), "--json", s(&spec)],
            ["--json", "--spec"],
        ),
    ];
    for (args, flags) in cases {
        let o = run(&args);
        let what = args.join(" ");
        assert_eq!(o.status.code(), Some(2), "{what}: {}", stderr(&o));
        for f in flags {
            assert!(stderr(&o).contains(f), "{what}: names {f}: {}", stderr(&o));
        }
        assert_eq!(
            (
                std::fs::read(&r).unwrap(),
                std::fs::read(&x).unwrap(),
                std::fs::read(&spec).unwrap(),
            ),
            before,
            "{what}: the input is unchanged"
        );
        assert_eq!(names(d), listing, "{what}: nothing was created");
    }
}

#[test]
fn issue8_a_recording_is_partial_until_finished_and_replaces_the_old_one_whole() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let a = record(d, "a.mcap", "4");
    let out = d.join("out.mcap");
    let partial = d.join("out.mcap.partial");
    std::fs::write(&out, b"the old file").unwrap();
    // Paced in real time: about 2 s of wall time.
    let spawn = || {
        rig()
            .args([
                "record",
                "--source",
                &format!("mcap:{}", s(&a)),
                "--realtime",
                "--duration",
                "2",
                "--out",
                s(&out),
            ])
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    };
    let wait_for_partial = || {
        let t0 = Instant::now();
        while !partial.exists() {
            assert!(
                t0.elapsed() < Duration::from_secs(30),
                "no {}",
                partial.display()
            );
            std::thread::sleep(Duration::from_millis(5));
        }
    };
    let child = spawn();
    wait_for_partial();
    assert_eq!(
        std::fs::read(&out).unwrap(),
        b"the old file",
        "not touched while recording"
    );
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!partial.exists());
    let rec = read_recording(&out, false).unwrap();
    assert_eq!(rec.metadata[META_SUMMARY]["ended_by"], "duration");
    // Ctrl-C: the file is finished, so it gets its name too.
    std::fs::remove_file(&out).unwrap();
    let child = spawn();
    wait_for_partial();
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(!partial.exists());
    let rec = read_recording(&out, false).unwrap();
    assert_eq!(rec.metadata[META_SUMMARY]["ended_by"], "interrupted");
    // A source that fails: finished and readable, under its name.
    std::fs::remove_file(&out).unwrap();
    let o = run(&mock("5", s(&out), &["--disconnect-after", "2"]));
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("finished and readable"),
        "{}",
        stderr(&o)
    );
    assert!(!partial.exists());
    let rec = read_recording(&out, false).unwrap();
    assert_eq!(rec.metadata[META_SUMMARY]["ended_by"], "error");
    assert!(
        names(d).iter().all(|n| !n.ends_with(".tmp")),
        "{:?}",
        names(d)
    );
}

#[test]
fn issue8_an_existing_output_is_never_half_replaced() {
    let dir = tempfile::tempdir().unwrap();
    let rec = record(dir.path(), "run.mcap", "10");
    let Some(fs) = Tmpfs::mount(256, "the full file system check") else {
        return;
    };
    let old_csv = "t,knee,valid\n0,0,1\n".repeat(40);
    let csv = fs.path().join("o.csv");
    let json = fs.path().join("v.json");
    let mcap = fs.path().join("r.mcap");
    std::fs::write(&csv, &old_csv).unwrap();
    std::fs::write(&json, "{}\n").unwrap();
    std::fs::write(&mcap, "old recording").unwrap();
    fs.fill();
    let before = names(fs.path());
    let cases: Vec<(Vec<&str>, &Path)> = vec![
        (
            vec!["estimate", "--input", s(&rec), "--output", s(&csv)],
            &csv,
        ),
        (vec!["validate", s(&rec), "--json", s(&json)], &json),
        (mock("10", s(&mcap), &[]), &mcap),
        (vec!["recover", s(&rec), "--out", s(&mcap)], &mcap),
    ];
    for (args, file) in cases {
        let what = args.join(" ");
        let o = run(&args);
        assert_no_panic(&o, &what);
        assert_eq!(o.status.code(), Some(1), "{what}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains(s(file)) && e.contains("no space left on device"),
            "{what}: {e}"
        );
        assert_eq!(names(fs.path()), before, "{what}: nothing left behind");
    }
    assert_eq!(std::fs::read_to_string(&csv).unwrap(), old_csv);
    assert_eq!(std::fs::read_to_string(&json).unwrap(), "{}\n");
    assert_eq!(std::fs::read_to_string(&mcap).unwrap(), "old recording");
}

// ---------------------------------------------------------------- defect 8

#[test]
fn issue8_write_failures_name_the_file_the_cause_and_what_was_kept() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rec = record(d, "run.mcap", "3");
    let full_dev: &[&[&str]] = &[
        &mock("2", "/dev/full", &[]),
        &["validate", s(&rec), "--json", "/dev/full"],
        &["estimate", "--input", s(&rec), "--output", "/dev/full"],
        &["recover", s(&rec), "--out", "/dev/full"],
    ];
    for args in full_dev {
        let o = run(args);
        let what = args.join(" ");
        assert_no_panic(&o, &what);
        assert_eq!(o.status.code(), Some(1), "{what}: {}", stderr(&o));
        let e = stderr(&o);
        assert!(
            e.contains("/dev/full") && e.contains("no space left on device"),
            "{what}: {e}"
        );
    }
    // The candump log fails; the recording is still finished and says so.
    let c = d.join("c.mcap");
    let o = run(&[
        "record",
        "--source",
        &format!("candump:{}", s(&fixture("acc8r_swing.candump.log"))),
        "--candump-out",
        "/dev/full",
        "--duration",
        "100",
        "--out",
        s(&c),
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    assert!(
        e.contains("/dev/full") && e.contains("no space left on device"),
        "{e}"
    );
    assert!(e.contains("c.mcap is finished and readable"), "{e}");
    assert!(read_recording(&c, false).is_ok());

    // `--out /dev/stdout | cat`: not seekable, so streamed; it works.
    let o = run(&mock("3", "/dev/stdout", &[]));
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert!(stderr(&o).contains("not seekable"), "{}", stderr(&o));
    let piped = read_recording_bytes(&o.stdout, "stdout", false).unwrap();
    assert_eq!(piped.samples.len(), 1500);
    assert_eq!(piped.samples, read_recording(&rec, false).unwrap().samples);

    // A full disk mid-recording: the partial recording is kept and named,
    // with as many samples as can be read back.
    let Some(fs) = Tmpfs::mount(320, "the full-disk recording check") else {
        return;
    };
    let out = fs.path().join("r.mcap");
    let o = run(&mock("60", s(&out), &[]));
    assert_no_panic(&o, "record on a full disk");
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let e = stderr(&o);
    let partial = fs.path().join("r.mcap.partial");
    assert!(
        e.contains("no space left on device")
            && e.contains(&format!("kept as {}", s(&partial)))
            && e.contains("rig recover"),
        "{e}"
    );
    let kept = read_recording(&partial, true).unwrap().samples.len();
    assert!(kept > 500, "{kept}");
    assert!(e.contains(&format!("with {kept} complete samples")), "{e}");
    let o = run(&["validate", "--recover", s(&partial)]);
    assert_eq!(o.status.code(), Some(4), "{}", stderr(&o));
    let whole = d.join("whole.mcap");
    let o = run(&["recover", s(&partial), "--out", s(&whole)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    assert_eq!(read_recording(&whole, false).unwrap().samples.len(), kept);
}

// ---------------------------------------------------------------- defect 9

/// The figures of a validation's JSON that do not name the input.
fn figures(json: &Path) -> serde_json::Value {
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(json).unwrap()).unwrap();
    serde_json::json!([v["samples"], v["total"], v["verdict"], v["sequence"]])
}

/// `mkfifo path`, false (with a message) where there is none.
fn mkfifo(path: &Path) -> bool {
    let ok = Command::new("mkfifo")
        .arg(path)
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    if !ok {
        eprintln!("skipping the FIFO check: mkfifo is not available");
    }
    ok
}

#[test]
fn issue8_inputs_through_pipes_and_fifos_work() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rec = record(d, "run.mcap", "4");
    let csv = fixture("rigid_motion.csv");
    for (input, kind) in [(&rec, "mcap"), (&csv, "csv")] {
        let want = d.join(format!("want-{kind}.json"));
        let o = run(&["validate", s(input), "--json", s(&want)]);
        assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
        // Through a pipe on standard input (as `<(cat FILE)` gives).
        let got = d.join(format!("pipe-{kind}.json"));
        let mut child = rig()
            .args(["validate", "/dev/stdin", "--json", s(&got)])
            .stdin(Stdio::piped())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut stdin = child.stdin.take().unwrap();
        let bytes = std::fs::read(input).unwrap();
        let feeder = std::thread::spawn(move || {
            let _ = stdin.write_all(&bytes);
        });
        let o = child.wait_with_output().unwrap();
        feeder.join().unwrap();
        assert_eq!(
            o.status.code(),
            Some(0),
            "{kind} through a pipe: {}",
            stderr(&o)
        );
        assert_eq!(figures(&got), figures(&want), "{kind} through a pipe");
        // Through a FIFO.
        let fifo = d.join(format!("fifo.{kind}"));
        if !mkfifo(&fifo) {
            continue;
        }
        let feeder = {
            let (fifo, input) = (fifo.clone(), input.to_path_buf());
            std::thread::spawn(move || {
                let _ = std::fs::write(fifo, std::fs::read(input).unwrap());
            })
        };
        let got = d.join(format!("fifo-{kind}.json"));
        let o = run(&["validate", s(&fifo), "--json", s(&got)]);
        feeder.join().unwrap();
        assert_eq!(
            o.status.code(),
            Some(0),
            "{kind} through a FIFO: {}",
            stderr(&o)
        );
        assert_eq!(figures(&got), figures(&want), "{kind} through a FIFO");
    }
    // `rig estimate` the same.
    let want = d.join("want.csv");
    assert!(run(&["estimate", "--input", s(&rec), "--output", s(&want)])
        .status
        .success());
    let got = d.join("got.csv");
    let o = rig()
        .args(["estimate", "--input", "/dev/stdin", "--output", s(&got)])
        .stdin(File::open(&rec).unwrap())
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(std::fs::read(&got).unwrap(), std::fs::read(&want).unwrap());
}

// --------------------------------------------------------------- defect 12

/// Starts `rig record --source mock:free-swing` for a long time into `out`.
fn spawn_long_record(out: &Path) -> Child {
    rig()
        .args([
            "record",
            "--source",
            "mock:free-swing",
            "--seed",
            "5",
            "--duration",
            "100000",
            "--out",
            s(out),
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

#[test]
fn issue8_recover_makes_a_killed_recording_whole() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("k.mcap");
    let partial = d.join("k.mcap.partial");
    let mut child = spawn_long_record(&out);
    let t0 = Instant::now();
    while std::fs::metadata(&partial).map(|m| m.len()).unwrap_or(0) < 400_000 {
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "the recording does not grow"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap(); // SIGKILL
    child.wait().unwrap();
    assert!(!out.exists(), "a killed recording keeps its .partial name");
    let whole = d.join("whole.mcap");
    let o = run(&["recover", s(&partial), "--out", s(&whole)]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let e = stderr(&o);
    let kept = read_recording(&partial, true).unwrap();
    let counts = recovered_counts(&whole);
    assert_eq!(counts["/acc8r/sample"], kept.samples.len() as u64);
    assert!(
        e.contains("cut ") && e.contains("bytes after the last complete record"),
        "{e}"
    );
    assert!(
        e.contains(&format!("/acc8r/sample {}", kept.samples.len())),
        "messages kept per topic: {e}"
    );
    let back = read_recording(&whole, false).unwrap();
    assert_eq!(back.samples, kept.samples);
    assert!(back.metadata.contains_key(META_RUN));
    assert_eq!(back.metadata[META_SUMMARY]["ended_by"], "truncated");
    let o = run(&["validate", s(&whole)]);
    assert_no_panic(&o, "validate the recovered file");
    assert!(
        matches!(o.status.code(), Some(0 | 3 | 4)),
        "rig validate reads it: {}",
        stderr(&o)
    );
    if python_has("mcap") {
        let read = python_read(std::slice::from_ref(&whole));
        let (py_counts, meta) = read[0].as_ref().unwrap();
        assert_eq!(py_counts, &counts);
        assert!(meta.iter().any(|m| m == META_RUN), "{meta:?}");
    }
}

#[test]
fn issue8_recover_at_many_truncation_offsets() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rec = record(d, "run.mcap", "6");
    let bytes = std::fs::read(&rec).unwrap();
    let mut outs = Vec::new();
    let mut last = 0;
    for i in 1..=24 {
        let cut = bytes.len() * i / 25 + 7 * i;
        let c = d.join(format!("cut{i}.mcap"));
        std::fs::write(&c, &bytes[..cut.min(bytes.len())]).unwrap();
        let out = d.join(format!("rec{i}.mcap"));
        let o = run(&["recover", s(&c), "--out", s(&out)]);
        assert_eq!(o.status.code(), Some(0), "cut at {cut}: {}", stderr(&o));
        let counts = recovered_counts(&out);
        let n = counts.get("/acc8r/sample").copied().unwrap_or(0);
        assert!(n >= last, "a longer prefix keeps at least as much");
        last = n;
        outs.push((out, counts));
    }
    assert!(last >= 2500, "{last}");
    if python_has("mcap") {
        let files: Vec<PathBuf> = outs.iter().map(|(p, _)| p.clone()).collect();
        for ((path, counts), read) in outs.iter().zip(python_read(&files)) {
            let (py, _) = read.unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert_eq!(&py, counts, "{}", path.display());
        }
    }
}

// ------------------------------------------------------------ the fault tier

/// A small xorshift generator: seeded moments, no dependency.
struct XorShift(u64);

impl XorShift {
    fn unit(&mut self) -> f64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn issue8_tier_kill_9_at_seeded_moments_leaves_readable_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    // How long an uninterrupted run takes here.
    let t0 = Instant::now();
    let args = |out: &Path| {
        vec![
            "record".to_string(),
            "--source".into(),
            "mock:free-swing".into(),
            "--duration".into(),
            "20".into(),
            "--out".into(),
            s(out).into(),
        ]
    };
    let o = rig().args(args(&d.join("base.mcap"))).output().unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    let wall = t0.elapsed().as_secs_f64();
    let seed = 0x8a11_u64;
    let mut rng = XorShift(seed);
    let mut recovered = Vec::new();
    let mut moments = Vec::new();
    for i in 0..8 {
        let at_s = wall * (0.02 + 1.1 * rng.unit());
        moments.push(format!("{at_s:.3}"));
        let run_dir = d.join(format!("run{i}"));
        std::fs::create_dir(&run_dir).unwrap();
        let out = run_dir.join("r.mcap");
        let mut child = rig()
            .args(args(&out))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        std::thread::sleep(Duration::from_secs_f64(at_s));
        let _ = child.kill();
        child.wait().unwrap();
        let partial = run_dir.join("r.mcap.partial");
        let what = format!("seed {seed:#x}, run {i}, killed at {at_s:.3} s");
        if out.exists() {
            assert!(!partial.exists(), "{what}");
            read_recording(&out, false).unwrap_or_else(|e| panic!("{what}: {e:#}"));
            continue;
        }
        if !partial.exists() {
            // Killed before the recording had its header written out: only
            // a hidden temporary (or nothing) is left.
            assert!(
                names(&run_dir).iter().all(|n| n.starts_with('.')),
                "{what}: {:?}",
                names(&run_dir)
            );
            continue;
        }
        let samples = read_recording(&partial, true)
            .unwrap_or_else(|e| panic!("{what}: {e:#}"))
            .samples
            .len();
        let o = run(&["validate", "--recover", s(&partial)]);
        assert_no_panic(&o, &what);
        if read_recording(&partial, false).is_ok() {
            // Killed after the footer was written but before the rename: the
            // file is whole, so it validates as a finished recording would.
            assert!(
                matches!(o.status.code(), Some(0 | 3 | 4)),
                "{what}: {}",
                stderr(&o)
            );
        } else if samples > 0 {
            assert_eq!(o.status.code(), Some(4), "{what}: {}", stderr(&o));
        } else {
            // Killed before the first second of data was written out.
            assert!(
                matches!(o.status.code(), Some(1 | 4)),
                "{what}: {}",
                stderr(&o)
            );
            // Said as an error (exit 1) or as a data-quality finding of the
            // report (exit 4).
            let said = format!("{}{}", String::from_utf8_lossy(&o.stdout), stderr(&o));
            assert!(said.contains("no samples"), "{what}: {said}");
        }
        let whole = run_dir.join("whole.mcap");
        let o = run(&["recover", s(&partial), "--out", s(&whole)]);
        assert_eq!(o.status.code(), Some(0), "{what}: {}", stderr(&o));
        let counts = recovered_counts(&whole);
        assert_eq!(
            counts.get("/acc8r/sample").copied().unwrap_or(0),
            samples as u64
        );
        recovered.push((whole, counts, what));
    }
    eprintln!(
        "kill -9 moments (seed {seed:#x}, a whole run takes {wall:.3} s): {}; {} left a .partial",
        moments.join(", "),
        recovered.len()
    );
    if python_has("mcap") && !recovered.is_empty() {
        let files: Vec<PathBuf> = recovered.iter().map(|(p, _, _)| p.clone()).collect();
        for ((_, counts, what), read) in recovered.iter().zip(python_read(&files)) {
            let (py, meta) = read.unwrap_or_else(|e| panic!("{what}: {e}"));
            assert_eq!(&py, counts, "{what}");
            assert!(meta.iter().any(|m| m == META_RUN), "{what}: {meta:?}");
        }
    }
}

#[test]
fn issue8_tier_every_command_with_closed_and_full_standard_streams() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let rec = record(d, "run.mcap", "3");
    let cut = d.join("cut.mcap");
    let bytes = std::fs::read(&rec).unwrap();
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let csv = d.join("o.csv");
    let out = d.join("r.mcap");
    let whole = d.join("whole.mcap");
    let json = d.join("v.json");
    // (arguments, exit code, whether it writes to standard output)
    let commands: Vec<(Vec<&str>, i32, bool)> = vec![
        (vec!["validate", s(&rec)], 0, true),
        (vec!["validate", s(&rec), "--max-rms-rad", "1e-9"], 3, true),
        (vec!["validate", "--recover", s(&cut)], 4, true),
        (vec!["validate", s(&cut)], 1, false),
        (
            vec!["estimate", "--input", s(&rec), "--output", s(&csv)],
            0,
            false,
        ),
        (
            mock("2", s(&out), &["--validate", "--json", s(&json)]),
            0,
            true,
        ),
        (vec!["recover", s(&cut), "--out", s(&whole)], 0, false),
        (
            vec!["mock-board", "--link", "uart", "--duration", "0.02"],
            0,
            true,
        ),
        (vec!["--help"], 0, true),
        (vec!["--version"], 0, true),
        (vec!["validate"], 2, false),
        (vec!["validate", s(&rec), "--lowpass-hz", "-1"], 2, false),
    ];
    for (args, code, writes_stdout) in &commands {
        for streams in [
            "stdout closed",
            "stderr closed",
            "both closed",
            "stdout full",
        ] {
            let _ = std::fs::remove_file(&out);
            let (o, e) = match streams {
                "stdout closed" => (Some(closed()), None),
                "stderr closed" => (None, Some(closed())),
                "both closed" => (Some(closed()), Some(closed())),
                _ => (Some(full()), None),
            };
            let o = run_with(args, o, e);
            let what = format!("{} with {streams}", args.join(" "));
            assert_no_panic(&o, &what);
            let want = if streams == "stdout full" && *writes_stdout {
                1
            } else {
                *code
            };
            assert_eq!(o.status.code(), Some(want), "{what}: {}", stderr(&o));
        }
    }
}
