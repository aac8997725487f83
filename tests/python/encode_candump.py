#!/usr/bin/env python3
"""Independent CAN encoder for the rig's tests.

Reads the raw samples of a rig recording with the reference Python MCAP
reader, encodes each as the ACC8-R's ACC_A/ACC_B/ACC_C frames with cantools
from the DBC (plus TIME with the first sample and then once a second, and
STATUS once a second), and writes a candump -L log with python-can's
CanutilsLogWriter (which appends the " R" direction suffix). Nothing of the
rig's own CAN code is used.

Frames of one sample are written in a seeded random order (the ICD does not
guarantee an order). With --drop-every N the middle frame of every Nth sample
is left out, so that sample must be counted as lost by the decoder.

Prints a JSON summary: samples written, seqs of the dropped samples.
"""
import argparse
import json
import random
import sys

import can
import cantools
from mcap.reader import make_reader


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("recording")
    ap.add_argument("dbc")
    ap.add_argument("out")
    ap.add_argument("--fs", type=int, default=500)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--drop-every", type=int, default=0)
    args = ap.parse_args()

    db = cantools.database.load_file(args.dbc)
    acc_a, acc_b, acc_c = (db.get_message_by_name(n) for n in ("ACC_A", "ACC_B", "ACC_C"))
    time_msg, status_msg = db.get_message_by_name("TIME"), db.get_message_by_name("STATUS")
    rng = random.Random(args.seed)

    samples = []
    with open(args.recording, "rb") as fh:
        for _schema, _channel, message in make_reader(fh).iter_messages(topics=["/acc8r/sample"]):
            samples.append(json.loads(message.data))

    dropped = []
    t0 = 1_700_000_000.0
    with can.CanutilsLogWriter(args.out, channel="can0") as writer:
        for i, s in enumerate(samples):
            seq8 = s["seq"] % 256
            c = s["counts"]
            fl = s["flags"]
            ovr = lambda k: (fl >> k) & 1
            frames = [
                (acc_a, {"seq": seq8, "ch1": c[0], "ch2": c[1], "ch3": c[2],
                         "ovr_ch1": ovr(0), "ovr_ch2": ovr(1), "ovr_ch3": ovr(2)}),
                (acc_b, {"seq": seq8, "ch4": c[3], "ch5": c[4], "ch6": c[5],
                         "ovr_ch4": ovr(3), "ovr_ch5": ovr(4), "ovr_ch6": ovr(5)}),
                (acc_c, {"seq": seq8, "ch7": c[6], "ch8": c[7], "resolver": s["resolver"],
                         "ovr_ch7": ovr(6), "ovr_ch8": ovr(7),
                         "los": (fl >> 8) & 1, "dos": (fl >> 9) & 1, "lot": (fl >> 10) & 1}),
            ]
            rng.shuffle(frames)
            if args.drop_every and i > 0 and i % args.drop_every == 0:
                frames.pop(1)
                dropped.append(s["seq"])
            t = t0 + s["board_time_us"] * 1e-6
            out = []
            if i % args.fs == 0:
                out.append((time_msg, {"seq": seq8, "board_time": s["board_time_us"] % (1 << 32)}))
                out.append((status_msg, {"fw_major": 1, "fw_minor": 0, "sample_rate": args.fs,
                                         "state": 1, "error_count": 0}))
            out.extend(frames)
            for k, (msg, values) in enumerate(out):
                data = msg.encode(values, strict=True)
                writer.on_message_received(can.Message(
                    timestamp=t + k * 1e-5, arbitration_id=msg.frame_id,
                    is_extended_id=False, data=data))
    json.dump({"samples": len(samples), "dropped": dropped}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
