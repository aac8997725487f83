#!/usr/bin/env python3
"""Check a rig recording (MCAP) with an independent reader, for ci-vm/scenarios.sh.

Reads the file with the Python ``mcap`` package (not with rig) and checks the
raw samples on ``/acc8r/sample``:

  --expected CSV   every sample's seq, board time, eight counts, resolver and
                   flags equal, integer for integer, the row of the fixture's
                   expected file (ci-vm/gen_candump_fixture.py) with the same
                   board time; the samples are consecutive rows from row 0
                   (with --subset, rows may be missing: at most --max-missing)
  --kernel-time    every sample has host_time_ns (the kernel receive time),
                   non-decreasing, spanning -20 %/+50 % of the samples' time at
                   --rate (default 500 Hz); if the source's info names its
                   timestamps, they must be the kernel's
  --no-problems    rig.summary reports no lost samples and no decode problem
                   (any key named after a decoder problem kind with a count > 0)

Prints what it found; the last line is a one-line reason. Exit 0 on success,
1 on failure, 2 on usage errors. A relative --expected path that does not
exist is looked up in ../fixtures next to this script.
"""

import argparse
import json
import os
import statistics
import sys

PROBLEM_KINDS = (
    "garbage_before_sync oversize cobs_error truncated crc_mismatch unknown_type bad_length "
    "bad_value seq_gap seq_repeat seq_backward board_time_jump unknown_id bad_dlc remote_frame "
    "error_frame duplicate_frame conflicting_frame incomplete_sample no_board_time bad_line "
    "adapter_error unsupported"
).split()


def fail(msg):
    print(msg)
    sys.exit(1)


def load(path):
    try:
        from mcap.reader import make_reader
    except ImportError:
        print("the Python mcap reader is missing: python3 -m pip install 'mcap>=1.1'")
        sys.exit(1)
    samples, metadata = [], {}
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        for _schema, channel, message in reader.iter_messages(topics=["/acc8r/sample"]):
            samples.append((message.log_time, json.loads(message.data)))
        for md in reader.iter_metadata():
            metadata[md.name] = dict(md.metadata)
    return samples, metadata


def read_expected(path):
    if not os.path.exists(path):
        alt = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "fixtures",
                           os.path.basename(path))
        if os.path.exists(alt):
            path = alt
    with open(path) as fh:
        header = fh.readline().strip().split(",")
        rows = [dict(zip(header, line.strip().split(","))) for line in fh if line.strip()]
    return rows


def check_expected(samples, rows, subset, max_missing):
    by_time = {int(r["board_time_us"]): i for i, r in enumerate(rows)}
    prev, missing = -1, 0
    for n, (_log, s) in enumerate(samples):
        bt = int(s["board_time_us"]) % 2**32
        if bt not in by_time:
            fail(f"sample {n} (seq {s['seq']}): board time {s['board_time_us']} us "
                 f"is no sample time of the fixture")
        i = by_time[bt]
        r = rows[i]
        want = [int(r[f"c{k}"]) for k in range(1, 9)]
        got = [int(c) for c in s["counts"]]
        problems = []
        if int(s["seq"]) % 256 != int(r["seq"]):
            problems.append(f"seq {s['seq']} (mod 256 {int(s['seq']) % 256}) != {r['seq']}")
        if got != want:
            problems.append(f"counts {got} != {want}")
        if int(s["resolver"]) != int(r["resolver"]):
            problems.append(f"resolver {s['resolver']} != {r['resolver']}")
        if int(s["flags"]) != int(r["flags"]):
            problems.append(f"flags {s['flags']:#x} != {int(r['flags']):#x}")
        if problems:
            fail(f"sample {n} = fixture row {i} (t {r['t']} s): " + "; ".join(problems))
        if i <= prev:
            fail(f"sample {n}: fixture row {i} after row {prev} (not increasing)")
        if n == 0 and i != 0:
            fail(f"the recording starts at fixture row {i}, not 0: the start of the replay was missed")
        missing += i - prev - 1
        prev = i
    if missing and not subset:
        fail(f"{missing} fixture rows are missing between row 0 and row {prev}")
    if missing > max_missing:
        fail(f"{missing} fixture rows are missing (at most {max_missing} allowed)")
    return f"{len(samples)} samples equal to fixture rows 0..{prev} ({missing} missing)"


def check_kernel_time(samples, rate, source_info):
    host = [s.get("host_time_ns") for _log, s in samples]
    absent = sum(h is None for h in host)
    if absent:
        fail(f"{absent} of {len(host)} samples have no host_time_ns: no kernel receive time recorded")
    steps = [b - a for a, b in zip(host, host[1:])]
    back = sum(d < 0 for d in steps)
    if back:
        fail(f"host_time_ns goes backwards {back} times")
    # The sender (canplayer, the mock board) paces itself in a VM under
    # emulation: its bursts and lags show in the receive times, so only the
    # span is held to the sample clock, loosely.
    period = 1e9 / rate
    span = host[-1] - host[0]
    ideal = (len(host) - 1) * period
    if not 0.8 * ideal <= span <= 1.5 * ideal:
        fail(f"host_time_ns spans {span / 1e9:.3f} s for {len(host)} samples, "
             f"expected {ideal / 1e9:.3f} s (-20 %/+50 %)")
    claimed = ""
    try:
        details = dict(json.loads(source_info or "{}").get("details") or [])
    except (ValueError, TypeError):
        details = {}
    if "timestamps" in details:
        claimed = f"; source says timestamps: {details['timestamps']}"
        if "kernel" not in str(details["timestamps"]).lower():
            fail(f"the source's timestamps are not the kernel's: {details['timestamps']}")
    return (f"host_time_ns on all {len(host)} samples, non-decreasing, span {span / 1e9:.3f} s "
            f"for {ideal / 1e9:.3f} s of samples, median step {statistics.median(steps) / 1e6:.3f} ms"
            f"{claimed}")


def check_no_problems(metadata):
    summary = metadata.get("rig.summary")
    if summary is None:
        fail("no rig.summary metadata")
    if int(summary.get("lost", "0") or 0) != 0:
        fail(f"rig.summary: {summary['lost']} samples lost")
    bad = []
    for key, value in summary.items():
        text = str(value)
        for kind in PROBLEM_KINDS:
            if kind in key and text.strip().isdigit() and int(text) > 0:
                bad.append(f"{key}={text}")
        if text.startswith("{"):
            try:
                obj = json.loads(text)
            except ValueError:
                continue
            for k, v in (obj.items() if isinstance(obj, dict) else []):
                if k in PROBLEM_KINDS and isinstance(v, (int, float)) and v > 0:
                    bad.append(f"{key}.{k}={v}")
                if isinstance(v, dict) and k in PROBLEM_KINDS and v.get("count", 0) > 0:
                    bad.append(f"{key}.{k}={v['count']}")
    if bad:
        fail("decode problems in rig.summary: " + ", ".join(bad))
    return "rig.summary: 0 lost, no decode problems"


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("file")
    ap.add_argument("--expected")
    ap.add_argument("--subset", action="store_true")
    ap.add_argument("--max-missing", type=int, default=0)
    ap.add_argument("--kernel-time", action="store_true")
    ap.add_argument("--rate", type=float, default=500.0)
    ap.add_argument("--no-problems", action="store_true")
    ap.add_argument("--min-samples", type=int, default=1)
    a = ap.parse_args()
    samples, metadata = load(a.file)
    run = metadata.get("rig.run", {})
    print(f"{a.file}: {len(samples)} samples; source {run.get('source')}; "
          f"source_info {run.get('source_info')}")
    if "rig.summary" in metadata:
        print(f"rig.summary {json.dumps(metadata['rig.summary'], sort_keys=True)}")
    if len(samples) < a.min_samples:
        fail(f"{len(samples)} samples on /acc8r/sample, expected at least {a.min_samples}")
    found = []
    if a.expected:
        found.append(check_expected(samples, read_expected(a.expected), a.subset, a.max_missing))
    if a.kernel_time:
        found.append(check_kernel_time(samples, a.rate, run.get("source_info")))
    if a.no_problems:
        found.append(check_no_problems(metadata))
    print("; ".join(found) or f"{len(samples)} samples")


if __name__ == "__main__":
    main()
