#!/usr/bin/env python3
"""Generate the ACC8-R candump fixture for the SocketCAN VM harness (issue 4).

Writes, next to each other in fixtures/:

* ``acc8r_swing.candump.log`` -- a ``candump -L`` log of an ACC8-R board on
  CAN: 4 s at 500 Hz (2000 samples, three frames each), TIME frames with the
  first sample and then once a second, STATUS frames once a second.  The
  interface in the log is ``can0`` (as logged from a real adapter), so
  ``canplayer -I FILE vcan0=can0`` maps it onto vcan0.
* ``acc8r_swing.expected.csv`` -- what a correct decoder and estimator must
  find in it, one row per sample: the exact integers sent (seq, board time,
  counts, resolver, flags in the recording's layout) and the true angles of
  the motion the counts were computed from.

Independent of rig: nothing here uses the Rust code or its output.  The
frames are packed by hand from the ICD (section 4: little-endian, byte
offsets as tabled there) and -- whenever ``cantools`` is importable -- every
frame is also encoded by cantools from ``fixtures/acc8r.dbc`` and the two
byte strings must be identical (``--require-cantools`` makes that check
mandatory; the committed fixture was generated with it, cantools 45.1).

The motion is prescribed in closed form, with the ICD section 2 conventions
(X right, Y up, gravity -g*Y, theta from straight down, u = (sin, -cos),
radial z = u, tangential y = z turned +90 deg, specific force f = p'' + g*Y,
hip fixed at the origin, lower-bar sites at r = +s, upper-bar sites at
r = -s, the nominal rig: L1 = 0.40 m, s = 0.10/0.30 m):

* 0 <= t < 2 s: at rest, theta1 = 0.35 rad, psi = 0.60 rad (the rig finds
  the resolver zero offset from the first 2 s);
* t >= 2 s: theta1 = 0.35 + sum A (1 - cos w tau), psi likewise (tau = t-2),
  a swing in which psi passes +-pi (the reference wraps).

Channel values are rounded to the nominal scale (4096 counts per g), the
resolver to 65536 counts per revolution with a mechanical zero offset of
0.25 rad (resolver angle + 0.25 = psi).  Samples 1500..1502 carry LOS and
sample 1700 DOS (no reference angle for them).  ``seq`` starts at 200 (it
wraps modulo 256 after 56 samples); board time starts at 2^32 - 2.5 s, so the
u32 wraps at t = 2.5 s.  The three frames of a sample rotate their order
(A B C, B C A, C A B); TIME precedes its sample's frames.

Usage (from the repository root):
    python3 ci-vm/gen_candump_fixture.py [--out-dir fixtures] [--require-cantools]
Deterministic: rerunning reproduces both files byte for byte.
"""

import math
import os
import struct
import sys

G = 9.80665
L1 = 0.40
S1, S2 = 0.10, 0.30  # lower bar
S3, S4 = 0.10, 0.30  # upper bar
FS = 500
N = 2000
BASE_ID = 0x120
ZERO_OFFSET = 0.25
SEQ0 = 200
BOARD_T0_US = 2**32 - 2_500_000
LOG_T0_US = 1_700_000_000 * 1_000_000
COUNTS_PER_G = 4096.0
REST_END = 2.0
THETA1_REST, PSI_REST = 0.35, 0.60
# (amplitude rad, frequency Hz): value = rest + sum A (1 - cos(2 pi f tau))
THETA1_TERMS = [(0.30, 0.7), (0.08, 2.3)]
PSI_TERMS = [(1.15, 0.9), (0.2, 2.9)]
LOS_SAMPLES = {1500, 1501, 1502}
DOS_SAMPLES = {1700}
TAU = 2.0 * math.pi


def profile(t, rest, terms):
    """value, first and second derivative."""
    if t < REST_END:
        return rest, 0.0, 0.0
    tau = t - REST_END
    v, d1, d2 = rest, 0.0, 0.0
    for a, f in terms:
        w = TAU * f
        v += a * (1.0 - math.cos(w * tau))
        d1 += a * w * math.sin(w * tau)
        d2 += a * w * w * math.cos(w * tau)
    return v, d1, d2


def bar_point(d, th, thd, thdd):
    """Position and acceleration of d*u(theta(t))."""
    s, c = math.sin(th), math.cos(th)
    return (d * s, -d * c), (d * (thdd * c - thd * thd * s), d * (thdd * s + thd * thd * c))


def channels(t):
    th1 = profile(t, THETA1_REST, THETA1_TERMS)
    psi = profile(t, PSI_REST, PSI_TERMS)
    th2 = tuple(a + b for a, b in zip(th1, psi))
    kp, ka = bar_point(L1, *th1)
    acc = {}
    for name, s in (("S1", S1), ("S2", S2)):
        _, a = bar_point(s, *th2)
        acc[name] = ((ka[0] + a[0], ka[1] + a[1]), th2[0])
    for name, s in (("S3", S3), ("S4", S4)):
        _, a = bar_point(L1 - s, *th1)
        acc[name] = (a, th1[0])
    out = {}
    for name, (a, th) in acc.items():
        f = (a[0], a[1] + G)
        y = (math.cos(th), math.sin(th))
        z = (math.sin(th), -math.cos(th))
        out[name] = (f[0] * y[0] + f[1] * y[1], f[0] * z[0] + f[1] * z[1])
    ch = [out["S1"][0], out["S2"][0], out["S1"][1], out["S2"][1],
          out["S3"][0], out["S4"][0], out["S3"][1], out["S4"][1]]
    knee_f = math.hypot(ka[0], ka[1] + G)
    return ch, th1[0], psi[0], knee_f


def wrap_pi(a):
    w = math.fmod(a + math.pi, TAU)
    if w <= 0.0:
        w += TAU
    return w - math.pi


def to_counts(mps2):
    c = int(round(mps2 / G * COUNTS_PER_G))
    if not -32768 < c < 32767:
        raise SystemExit(f"channel value {mps2} m/s^2 is at the rails: change the motion")
    return c


# --- hand packing, ICD section 4 ------------------------------------------

def pack_acc(seq, a, b, c, flags):
    return struct.pack("<BhhhB", seq, a, b, c, flags)


def pack_acc_c(seq, c7, c8, resolver, flags):
    return struct.pack("<BhhHB", seq, c7, c8, resolver, flags)


def pack_time(seq, board_us):
    return struct.pack("<B3xI", seq, board_us)


def pack_status(fw_major, fw_minor, fs, state, errors):
    return struct.pack("<BBHBB2x", fw_major, fw_minor, fs, state, errors)


def main(argv):
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out_dir = os.path.join(root, "fixtures")
    require_cantools = False
    args = list(argv[1:])
    while args:
        a = args.pop(0)
        if a == "--out-dir" and args:
            out_dir = args.pop(0)
        elif a == "--require-cantools":
            require_cantools = True
        else:
            raise SystemExit(__doc__)

    db = None
    try:
        import cantools  # noqa: PLC0415
        db = cantools.database.load_file(os.path.join(root, "fixtures", "acc8r.dbc"))
    except ImportError:
        if require_cantools:
            raise SystemExit("--require-cantools: cantools is not importable (pip install cantools)")
    checked = 0

    def cross(name, data, **signals):
        nonlocal checked
        if db is None:
            return
        enc = db.get_message_by_name(name).encode(signals, strict=True)
        if bytes(enc) != data:
            raise SystemExit(f"{name}: hand packing {data.hex()} != cantools {bytes(enc).hex()}")
        checked += 1

    lines, rows = [], []
    kmin = float("inf")
    for i in range(N):
        t = i / FS
        ch, th1, psi, kf = channels(t)
        kmin = min(kmin, kf)
        counts = [to_counts(v) for v in ch]
        res = int(round((psi - ZERO_OFFSET) / TAU * 65536.0)) % 65536
        seq = (SEQ0 + i) % 256
        board_us = (BOARD_T0_US + i * 1_000_000 // FS) % 2**32
        fault_c = (0x10 if i in LOS_SAMPLES else 0) | (0x20 if i in DOS_SAMPLES else 0)
        rec_flags = (0x100 if i in LOS_SAMPLES else 0) | (0x200 if i in DOS_SAMPLES else 0)
        frames = []
        if i % FS == 0:
            d = pack_time(seq, board_us)
            cross("TIME", d, seq=seq, board_time=board_us)
            frames.append((BASE_ID + 3, d))
        fa = pack_acc(seq, counts[0], counts[1], counts[2], 0)
        cross("ACC_A", fa, seq=seq, ch1=counts[0], ch2=counts[1], ch3=counts[2],
              ovr_ch1=0, ovr_ch2=0, ovr_ch3=0)
        fb = pack_acc(seq, counts[3], counts[4], counts[5], 0)
        cross("ACC_B", fb, seq=seq, ch4=counts[3], ch5=counts[4], ch6=counts[5],
              ovr_ch4=0, ovr_ch5=0, ovr_ch6=0)
        fc = pack_acc_c(seq, counts[6], counts[7], res, fault_c)
        cross("ACC_C", fc, seq=seq, ch7=counts[6], ch8=counts[7], resolver=res,
              ovr_ch7=0, ovr_ch8=0, los=int(i in LOS_SAMPLES), dos=int(i in DOS_SAMPLES), lot=0)
        acc = [(BASE_ID, fa), (BASE_ID + 1, fb), (BASE_ID + 2, fc)]
        r = i % 3
        frames.extend(acc[r:] + acc[:r])
        if i % FS == FS // 2:
            d = pack_status(1, 0, FS, 1, 0)
            cross("STATUS", d, fw_major=1, fw_minor=0, sample_rate=FS, state=1, error_count=0)
            frames.append((BASE_ID + 15, d))
        t_us = LOG_T0_US + i * 1_000_000 // FS
        for k, (fid, data) in enumerate(frames):
            ts = t_us + 120 * k
            lines.append(f"({ts // 1_000_000}.{ts % 1_000_000:06d}) can0 {fid:03X}#{data.hex().upper()}\n")
        ref_ok = not (i in LOS_SAMPLES or i in DOS_SAMPLES)
        rows.append([repr(t), str(i), str(seq), str(board_us), *map(str, counts), str(res),
                     str(rec_flags), repr(wrap_pi(psi)), "1" if ref_ok else "0", repr(th1), repr(kf)])

    if kmin < 3.0:
        raise SystemExit(f"knee specific force drops to {kmin} m/s^2: change the motion")
    os.makedirs(out_dir, exist_ok=True)
    log = os.path.join(out_dir, "acc8r_swing.candump.log")
    with open(log, "w", newline="\n") as fh:
        fh.writelines(lines)
    exp = os.path.join(out_dir, "acc8r_swing.expected.csv")
    with open(exp, "w", newline="\n") as fh:
        fh.write("t,index,seq,board_time_us,c1,c2,c3,c4,c5,c6,c7,c8,resolver,flags,"
                 "psi_true,reference_valid,theta1_true,knee_specific_force\n")
        for row in rows:
            fh.write(",".join(row) + "\n")
    print(f"{log}: {len(lines)} frames, {N} samples at {FS} Hz; {exp}: {N} rows; "
          f"knee specific force >= {kmin:.2f} m/s^2; "
          f"cantools cross-check: {'%d frames identical' % checked if db else 'not run (no cantools)'}",
          file=sys.stderr)


if __name__ == "__main__":
    main(sys.argv)
