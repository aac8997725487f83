#!/usr/bin/env python3
"""The work of `rig record --source candump:LOG --out X.mcap`, done in Python.

The baseline of the benchmark in bench/python/compare.sh: the same candump log
in, the same recording out, with the usual Python tools:

* python-can (`can.LogReader`, i.e. `CanutilsLogReader` for a `.log`) parses
  the `candump -L` lines;
* cantools decodes each frame from fixtures/acc8r.dbc;
* ACC_A/ACC_B/ACC_C are assembled into samples by their 8-bit `seq`
  (unwrapped; a sample missing a frame is dropped), board time from the TIME
  frames (measured for the TIME frame's sample, extrapolated by seq / fs for
  the others, fs from STATUS), as acc8r_proto::can does;
* numpy converts counts to m/s^2 (counts / 4096 * 9.80665) and computes the
  knee angle as the Rust estimator does (estimator/src/knee.rs): eq. 5
  extrapolation to the knee with the sites at r = +s on the lower bar
  (s1 = 0.10, s2 = 0.30) and r = -s on the upper bar (s3 = 0.10, s4 = 0.30),
  psi = atan2(r2*t1 - t2*r1, r1*r2 + t1*t2) with (t1, r1) the upper bar's knee
  vector and (t2, r2) the lower's, theta1 from the extrapolation to the hip,
  and the same validity checks (overrange, low specific force, length
  mismatch) with their reason strings;
* the resolver reference: the zero offset is the circular mean of
  psi - resolver over the valid rest samples (rest found from the data as
  rig::pipeline::detect_rest does, since a candump log names no phases);
* the mcap package's Writer writes /acc8r/sample, /knee, /reference and
  /acc8r/status (a candump log has no /truth) as JSON messages with jsonschema
  schemas, zstd chunks of at most 1 MiB flushed every second of log time, and
  the rig.* metadata records.

The whole log is decoded first and the estimator runs vectorised over all
samples (numpy's best case); messages are then written per sample. The
recording matches rig's message for message (bench/python/check_same.py),
except host times, which python-can parses as float seconds (about 0.1 us of
rounding at Unix-epoch magnitudes), and the order of /reference messages of
the rest phase in the file (rig buffers them until the zero offset is known;
their log times are the same).

Usage: pipeline.py LOG DBC OUT.mcap
"""
import argparse
import json
import math
import sys
import time

import can
import cantools
import numpy as np
from mcap.writer import CompressionType, IndexType, Writer

G = 9.80665
LSB_PER_G = 4096.0
TAU = 2.0 * math.pi
FLUSH_EVERY_NS = 1_000_000_000
# Nominal rig (rig/src/config.rs NOMINAL_RIG_TOML) and estimator defaults.
UPPER_LENGTH, S1, S2, S3, S4 = 0.40, 0.10, 0.30, 0.10, 0.30
MIN_SPECIFIC_FORCE, LEN_TOL_ABS, LEN_TOL_REL = 1.0, 0.5, 0.05
DEFAULT_REST = (0.0, 2.0)
RESOLVER_FAULT_MASK = (1 << 8) | (1 << 9) | (1 << 10)

# The schemas rig writes (rig/src/recording.rs).
SAMPLE_SCHEMA = """{"type":"object","title":"acc8r.Sample","properties":{
"seq":{"type":"integer","description":"sequence number, unwrapped"},
"board_time_us":{"type":"integer","description":"board time of the sample, microseconds, unwrapped"},
"counts":{"type":"array","items":{"type":"integer"},"minItems":8,"maxItems":8,"description":"ADC counts ch1..ch8 (4096 LSB/g nominal)"},
"resolver":{"type":"integer","description":"resolver counts, 65536 per revolution"},
"flags":{"type":"integer","description":"bits 0-7 overrange ch1-ch8, bit 8 LOS, bit 9 DOS, bit 10 LOT"},
"host_time_ns":{"type":"integer","description":"host receive time, ns since the Unix epoch"}},
"required":["seq","board_time_us","counts","resolver","flags"]}"""
KNEE_SCHEMA = """{"type":"object","title":"rig.Knee","properties":{
"psi":{"type":["number","null"],"description":"knee angle, rad; null when invalid"},
"valid":{"type":"boolean"},
"theta1":{"type":["number","null"],"description":"upper bar angle from the hip extrapolation, rad"},
"reason":{"type":["string","null"],"description":"why the sample is invalid"}},
"required":["psi","valid"]}"""
REFERENCE_SCHEMA = """{"type":"object","title":"rig.Reference","properties":{
"psi":{"type":["number","null"],"description":"resolver knee angle with zero offset, rad"},
"valid":{"type":"boolean","description":"false on a resolver fault"}},"required":["psi","valid"]}"""
STATUS_SCHEMA = """{"type":"object","title":"acc8r.Status","properties":{
"fw_major":{"type":"integer"},"fw_minor":{"type":"integer"},
"fs_hz":{"type":"integer","description":"sample rate, Hz"},
"state":{"type":"integer","description":"0 init, 1 running, 2 fault"},
"error_count":{"type":"integer","description":"board error counter"}},
"required":["fw_major","fw_minor","fs_hz","state","error_count"]}"""
TRUTH_SCHEMA = """{"type":"object","title":"rig.Truth","properties":{
"theta1":{"type":"number","description":"rad"},"theta2":{"type":"number","description":"rad"},
"psi":{"type":"number","description":"rad"},"omega1":{"type":"number","description":"rad/s"},
"omega2":{"type":"number","description":"rad/s"}},"required":["theta1","theta2","psi","omega1","omega2"]}"""


def nearest(anchor, raw, modulus):
    """The unwrapped value congruent to raw nearest to anchor, not below zero."""
    d = (raw + modulus - anchor % modulus) % modulus
    if d < modulus // 2 or anchor < modulus - d:
        return anchor + d
    return anchor - (modulus - d)


def decode(log_path, db, nominal_fs=500.0):
    """Frames -> samples, as acc8r_proto::can::CanDecoder does for a clean log."""
    acc = [db.get_message_by_name(n).frame_id for n in ("ACC_A", "ACC_B", "ACC_C")]
    part_of = {fid: i for i, fid in enumerate(acc)}
    time_id = db.get_message_by_name("TIME").frame_id
    status_id = db.get_message_by_name("STATUS").frame_id

    seqs, board_times, hosts, counts, resolvers, flags = [], [], [], [], [], []
    statuses = []  # (number of samples emitted before it, status dict)
    problems = {"incomplete_sample": 0, "seq_gap": 0, "unknown_id": 0, "no_board_time": 0,
                "duplicate_frame": 0}
    fs = nominal_fs
    cur = None  # [seq, got mask, parts]
    time_ref = None  # (seq, time_us)
    awaiting = []
    frames = 0

    def emit(seq, host, parts):
        a, b, c = parts
        fl = (a["ovr_ch1"] | a["ovr_ch2"] << 1 | a["ovr_ch3"] << 2
              | b["ovr_ch4"] << 3 | b["ovr_ch5"] << 4 | b["ovr_ch6"] << 5
              | c["ovr_ch7"] << 6 | c["ovr_ch8"] << 7
              | c["los"] << 8 | c["dos"] << 9 | c["lot"] << 10)
        row = (a["ch1"], a["ch2"], a["ch3"], b["ch4"], b["ch5"], b["ch6"], c["ch7"], c["ch8"])
        if time_ref is None:
            awaiting.append((seq, host, row, c["resolver"], fl))
            return
        put(seq, host, row, c["resolver"], fl)

    def put(seq, host, row, resolver, fl):
        r_seq, r_time = time_ref
        if seq == r_seq:
            t = r_time
        else:
            t = int(math.floor(r_time + (seq - r_seq) * 1e6 / fs + 0.5))
        seqs.append(seq)
        board_times.append(t)
        hosts.append(host)
        counts.append(row)
        resolvers.append(resolver)
        flags.append(fl)

    for msg in can.LogReader(log_path):
        frames += 1
        fid = msg.arbitration_id
        host = int(round(msg.timestamp * 1e9))
        part = part_of.get(fid)
        if part is not None:
            sig = db.decode_message(fid, msg.data, decode_choices=False)
            seq_raw = sig["seq"]
            bit = 1 << part
            if cur is not None and cur[0] % 256 == seq_raw:
                if cur[1] & bit:
                    problems["duplicate_frame"] += 1
                    continue
                cur[1] |= bit
                cur[2][part] = sig
                if cur[1] == 0b111:
                    emit(cur[0], host, cur[2])
                continue
            if cur is not None:
                d = (seq_raw - cur[0]) % 256
                if cur[1] != 0b111:
                    problems["incomplete_sample"] += 1
                if d > 1:
                    problems["seq_gap"] += d - 1
                seq = cur[0] + d
            elif time_ref is not None:
                seq = nearest(time_ref[0], seq_raw, 256)
            else:
                seq = seq_raw
            parts = [None, None, None]
            parts[part] = sig
            cur = [seq, bit, parts]
        elif fid == time_id:
            sig = db.decode_message(fid, msg.data, decode_choices=False)
            anchor = cur[0] if cur is not None else (time_ref[0] if time_ref else None)
            seq = sig["seq"] if anchor is None else nearest(anchor, sig["seq"], 256)
            t = sig["board_time"]
            if time_ref is not None:
                predicted = time_ref[1] + (seq - time_ref[0]) * 1e6 / fs
                t = nearest(int(max(predicted, 0.0)), t, 1 << 32)
            time_ref = (seq, t)
            for held in awaiting:
                put(*held)
            awaiting.clear()
        elif fid == status_id:
            sig = db.decode_message(fid, msg.data, decode_choices=False)
            status = {"fw_major": sig["fw_major"], "fw_minor": sig["fw_minor"],
                      "fs_hz": sig["sample_rate"], "state": sig["state"],
                      "error_count": sig["error_count"]}
            if 100 <= status["fs_hz"] <= 2000:
                fs = float(status["fs_hz"])
            statuses.append((len(seqs), status))
        else:
            problems["unknown_id"] += 1
    problems["no_board_time"] += len(awaiting)
    return {
        "seq": np.array(seqs, dtype=np.uint64),
        "board_time_us": np.array(board_times, dtype=np.uint64),
        "host_ns": np.array(hosts, dtype=np.uint64),
        "counts": np.array(counts, dtype=np.int16).reshape(-1, 8),
        "resolver": np.array(resolvers, dtype=np.uint16),
        "flags": np.array(flags, dtype=np.uint16),
        "statuses": statuses,
        "problems": problems,
        "frames": frames,
    }


def wrap_pi(a):
    """(-pi, pi], as estimator::angle::wrap_pi (non-finite values unchanged)."""
    m = np.mod(a, TAU)
    m = np.where(m > math.pi, m - TAU, m)
    return np.where(np.isfinite(a), m, a)


def wrap_pi_scalar(a):
    if not math.isfinite(a):
        return a
    m = math.fmod(a, TAU)
    if m < 0.0:
        m += TAU
    return m - TAU if m > math.pi else m


def weights(r_near, r_far, r_target):
    w_far = (r_target - r_near) / (r_far - r_near)
    return 1.0 - w_far, w_far


def estimate(counts, flags):
    """Vectorised estimator::KneeEstimator::estimate for nominal calibration."""
    a = counts.astype(np.float64) / LSB_PER_G * G
    lk = weights(S1, S2, 0.0)
    uk = weights(-S3, -S4, 0.0)
    uh = weights(-S3, -S4, -UPPER_LENGTH)
    ap = lambda w, near, far: w[0] * a[:, near] + w[1] * a[:, far]
    t2, r2 = ap(lk, 0, 1), ap(lk, 2, 3)  # lower bar knee (tangential, radial)
    t1, r1 = ap(uk, 4, 5), ap(uk, 6, 7)  # upper bar knee
    ht, hr = ap(uh, 4, 5), ap(uh, 6, 7)  # upper bar hip
    psi = wrap_pi(np.arctan2(r2 * t1 - t2 * r1, r1 * r2 + t1 * t2))
    theta1 = wrap_pi(np.arctan2(ht, -hr))
    upper = np.hypot(t1, r1)
    lower = np.hypot(t2, r2)

    ch = np.arange(8, dtype=np.uint16)
    over = (((flags[:, None] >> ch) & 1) == 1) | (counts == -32768) | (counts == 32767)
    any_over = over.any(axis=1)
    low_u = upper < MIN_SPECIFIC_FORCE
    low_l = lower < MIN_SPECIFIC_FORCE
    tol = LEN_TOL_ABS + LEN_TOL_REL * 0.5 * (upper + lower)
    mismatch = ~(np.abs(upper - lower) <= tol)
    invalid = any_over | low_u | low_l | mismatch
    reasons = {}
    first_over = over.argmax(axis=1)
    for i in np.flatnonzero(invalid):
        if any_over[i]:
            reasons[i] = f"channel a{first_over[i] + 1} overrange"
        elif low_u[i]:
            reasons[i] = f"Upper bar knee specific force {upper[i]:.3f} m/s² too small (free fall)"
        elif low_l[i]:
            reasons[i] = f"Lower bar knee specific force {lower[i]:.3f} m/s² too small (free fall)"
        else:
            reasons[i] = (f"knee vector lengths disagree: upper {upper[i]:.3f} m/s², "
                          f"lower {lower[i]:.3f} m/s²")
    return psi, theta1, ~invalid, reasons


def circular_mean(values):
    s = c = 0.0
    n = 0
    for v in values:
        if math.isfinite(v):
            s += math.sin(v)
            c += math.cos(v)
            n += 1
    return math.atan2(s, c) if n else None


def detect_rest(t, psi, theta1, valid):
    """rig::pipeline::detect_rest."""
    if len(t) == 0:
        return None
    t0 = t[0]
    head = np.flatnonzero((t < t0 + 0.25) & valid)
    psi0 = circular_mean(psi[head].tolist())
    th0 = circular_mean(theta1[head].tolist())
    if psi0 is None or th0 is None:
        return None
    cap = t0 + DEFAULT_REST[1] - DEFAULT_REST[0]
    end = cap
    n = int(np.searchsorted(t, cap, side="left"))
    moved = valid[:n] & ((np.abs(wrap_pi(psi[:n] - psi0)) > 0.01)
                         | (np.abs(wrap_pi(theta1[:n] - th0)) > 0.01))
    hit = np.flatnonzero(moved)
    if len(hit):
        end = t[hit[0]] - 0.1
    return (t0, end) if end - t0 >= 0.5 else None


def resolver_zero(t, psi, valid, resolver, flags, rest):
    sel = (t >= rest[0]) & (t < rest[1]) & valid & ((flags & RESOLVER_FAULT_MASK) == 0)
    raw = resolver[sel].astype(np.float64) * TAU / 65536.0
    diffs = wrap_pi(psi[sel] - raw)
    offset = circular_mean(diffs.tolist())
    if offset is None:
        return None
    spread = math.sqrt(sum(wrap_pi_scalar(d - offset) ** 2 for d in diffs.tolist()) / len(diffs))
    return {"offset_rad": offset, "samples": len(diffs), "rest_start_s": rest[0],
            "rest_end_s": rest[1], "spread_rad": spread}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log")
    ap.add_argument("dbc")
    ap.add_argument("out")
    args = ap.parse_args()
    wall0 = time.perf_counter()

    db = cantools.database.load_file(args.dbc)
    d = decode(args.log, db)
    n = len(d["seq"])
    counts, flags, resolver = d["counts"], d["flags"], d["resolver"]
    t0 = int(d["board_time_us"][0]) if n else 0
    t_s = (d["board_time_us"] - np.uint64(t0)).astype(np.float64) * 1e-6

    psi, theta1, valid, reasons = estimate(counts, flags)
    # A candump log names no phases: the rest interval is found from the data.
    rest = detect_rest(t_s, psi, theta1, valid) or DEFAULT_REST
    zero = resolver_zero(t_s, psi, valid, resolver, flags, rest)
    fault = (flags & RESOLVER_FAULT_MASK) != 0
    if zero is not None:
        ref = wrap_pi(resolver.astype(np.float64) * TAU / 65536.0 + zero["offset_rad"])
        ref_ok = ~fault
    else:
        ref = np.zeros(n)
        ref_ok = np.zeros(n, dtype=bool)

    with open(args.out, "wb") as fh:
        w = Writer(fh, chunk_size=1 << 20, compression=CompressionType.ZSTD,
                   index_types=IndexType.ALL)
        w.start(profile="", library="bench/python/pipeline.py")
        ch = {}
        for topic, title, schema in [
            ("/acc8r/sample", "acc8r.Sample", SAMPLE_SCHEMA),
            ("/knee", "rig.Knee", KNEE_SCHEMA),
            ("/reference", "rig.Reference", REFERENCE_SCHEMA),
            ("/truth", "rig.Truth", TRUTH_SCHEMA),
            ("/acc8r/status", "acc8r.Status", STATUS_SCHEMA),
        ]:
            sid = w.register_schema(name=title, encoding="jsonschema", data=schema.encode())
            ch[topic] = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        w.add_metadata("rig.run", {
            "software": "bench/python/pipeline.py",
            "command": " ".join(sys.argv),
            "source": f"candump:{args.log}",
            "calibration": "nominal ICD scale: counts / 4096 * 9.80665 m/s^2; "
                           "resolver zero from the rest phase",
        })
        dumps = json.JSONEncoder(separators=(",", ":")).encode
        c_sample, c_knee, c_ref, c_status = (ch["/acc8r/sample"], ch["/knee"],
                                            ch["/reference"], ch["/acc8r/status"])
        statuses = d["statuses"]
        si = 0
        n_status = 0
        last_flush = 0
        last_log = 0
        seq_l = d["seq"].tolist()
        bt_l = d["board_time_us"].tolist()
        host_l = d["host_ns"].tolist()
        counts_l = counts.tolist()
        res_l = resolver.tolist()
        flags_l = flags.tolist()
        psi_l, th_l, valid_l = psi.tolist(), theta1.tolist(), valid.tolist()
        ref_l, ref_ok_l = ref.tolist(), ref_ok.tolist()
        lost = 0
        for i in range(n):
            while si < len(statuses) and statuses[si][0] <= i:
                n_status += 1
                w.add_message(c_status, last_log, dumps(statuses[si][1]).encode(), last_log,
                              sequence=n_status)
                si += 1
            log = host_l[i]
            last_log = log
            if i:
                lost += max(seq_l[i] - seq_l[i - 1] - 1, 0)
            seq = i + 1
            w.add_message(c_sample, log, dumps({
                "seq": seq_l[i], "board_time_us": bt_l[i], "counts": counts_l[i],
                "resolver": res_l[i], "flags": flags_l[i], "host_time_ns": log,
            }).encode(), log, sequence=seq)
            if valid_l[i]:
                knee = {"psi": psi_l[i], "valid": True, "theta1": th_l[i], "reason": None}
            else:
                knee = {"psi": None, "valid": False, "theta1": None, "reason": reasons[i]}
            w.add_message(c_knee, log, dumps(knee).encode(), log, sequence=seq)
            r = {"psi": ref_l[i], "valid": True} if ref_ok_l[i] else {"psi": None, "valid": False}
            w.add_message(c_ref, log, dumps(r).encode(), log, sequence=seq)
            if log >= last_flush + FLUSH_EVERY_NS:
                w.flush()
                last_flush = log
        while si < len(statuses):
            n_status += 1
            w.add_message(c_status, last_log, dumps(statuses[si][1]).encode(), last_log,
                          sequence=n_status)
            si += 1
        w.add_metadata("rig.decode", {"can": json.dumps({
            "unit": "frame", "frames": d["frames"], "samples": n, "problems": d["problems"]})})
        zmeta = {"method": "circular mean of estimate - resolver over the valid rest samples"}
        if zero is None:
            zmeta["offset_rad"] = ""
        else:
            zmeta.update({k: str(v) for k, v in zero.items()})
        w.add_metadata("rig.resolver_zero", zmeta)
        w.add_metadata("rig.summary", {
            "samples": str(n), "valid": str(int(valid.sum())), "lost": str(lost),
            "status_messages": str(len(statuses)), "ended_by": "end of stream",
            "wall_s": str(time.perf_counter() - wall0),
        })
        w.finish()
    print(f"pipeline.py: {n} samples ({int(valid.sum())} valid, {lost} lost) from "
          f"{d['frames']} frames in {time.perf_counter() - wall0:.2f} s wall, written to "
          f"{args.out}; problems {d['problems']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
