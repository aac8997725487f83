#!/usr/bin/env python3
"""Checks that two recordings of the same candump log agree message for message.

Usage: check_same.py RIG.mcap PYTHON.mcap

Compares, per topic, the messages in log-time order (ties by the per-channel
sequence): /acc8r/sample exactly (host_time_ns and log times within 1 us: the
Python side parses timestamps as float seconds), /knee and /reference validity
and reason exactly and angles within 1e-9 rad, /acc8r/status exactly. Prints a
summary; exit 1 on any difference.
"""
import json
import math
import sys

from mcap.reader import make_reader

TOPICS = ["/acc8r/sample", "/knee", "/reference", "/acc8r/status", "/truth"]
TIME_TOL_NS = 1000
ANGLE_TOL = 1e-9


def load(path):
    out = {t: [] for t in TOPICS}
    with open(path, "rb") as fh:
        for _schema, channel, message in make_reader(fh).iter_messages(log_time_order=False):
            if channel.topic in out:
                out[channel.topic].append((message.log_time, message.sequence,
                                           json.loads(message.data)))
    for msgs in out.values():
        msgs.sort(key=lambda m: (m[0], m[1]))
    return out


def close(a, b, tol):
    if a is None or b is None:
        return a is None and b is None
    return math.isclose(a, b, rel_tol=0.0, abs_tol=tol)


def main() -> int:
    a, b = load(sys.argv[1]), load(sys.argv[2])
    bad = 0
    worst = {"host_time_ns": 0, "psi": 0.0, "theta1": 0.0, "reference": 0.0}
    one_sided = {}

    def fail(topic, i, what):
        nonlocal bad
        bad += 1
        if bad <= 10:
            print(f"{topic} #{i}: {what}")

    for topic in TOPICS:
        ma, mb = a[topic], b[topic]
        if len(ma) != len(mb):
            fail(topic, -1, f"{len(ma)} messages vs {len(mb)}")
        for i, ((ta, _, x), (tb, _, y)) in enumerate(zip(ma, mb)):
            if abs(ta - tb) > TIME_TOL_NS:
                fail(topic, i, f"log time {ta} vs {tb}")
            if topic == "/acc8r/sample":
                hx, hy = x.pop("host_time_ns", None), y.pop("host_time_ns", None)
                if (hx is None) != (hy is None) or (hx is not None and abs(hx - hy) > TIME_TOL_NS):
                    fail(topic, i, f"host_time_ns {hx} vs {hy}")
                elif hx is not None:
                    worst["host_time_ns"] = max(worst["host_time_ns"], abs(hx - hy))
                # `board_time` (where board_time_us came from) is rig's; the
                # Python pipeline does not write it: compared when both have it.
                bx, by = x.pop("board_time", None), y.pop("board_time", None)
                if bx is not None and by is not None and bx != by:
                    fail(topic, i, f"board_time {bx} vs {by}")
                elif (bx is None) != (by is None):
                    one_sided["board_time"] = one_sided.get("board_time", 0) + 1
                if x != y:
                    fail(topic, i, f"{x} vs {y}")
            elif topic == "/knee":
                if x["valid"] != y["valid"] or x.get("reason") != y.get("reason"):
                    fail(topic, i, f"{x} vs {y}")
                for k in ("psi", "theta1"):
                    if not close(x.get(k), y.get(k), ANGLE_TOL):
                        fail(topic, i, f"{k} {x.get(k)} vs {y.get(k)}")
                    elif x.get(k) is not None:
                        worst[k] = max(worst[k], abs(x[k] - y[k]))
            elif topic == "/reference":
                if x["valid"] != y["valid"] or not close(x["psi"], y["psi"], ANGLE_TOL):
                    fail(topic, i, f"{x} vs {y}")
                elif x["psi"] is not None:
                    worst["reference"] = max(worst["reference"], abs(x["psi"] - y["psi"]))
            elif x != y:
                fail(topic, i, f"{x} vs {y}")
    counts = ", ".join(f"{t} {len(a[t])}" for t in TOPICS)
    print(f"check_same: {counts}; largest differences: host_time_ns {worst['host_time_ns']} ns, "
          f"psi {worst['psi']:.3g} rad, theta1 {worst['theta1']:.3g} rad, "
          f"reference {worst['reference']:.3g} rad; {bad} mismatches"
          + "".join(f"; `{k}` in one recording only: {n} messages" for k, n in one_sided.items()))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
