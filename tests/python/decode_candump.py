#!/usr/bin/env python3
"""Independent CAN decoder for the rig's tests: the other direction of
encode_candump.py. Reads a candump -L log with python-can, decodes every
ACC_A/ACC_B/ACC_C frame with cantools from the DBC, groups the three frames
of each sample by seq (in log order, any order within a sample) and prints
one JSON object per complete sample: seq (8-bit), counts[8], resolver, flags
(the ICD's UART flag layout). Nothing of the rig's own CAN code is used.
"""
import json
import sys

import can
import cantools


def main() -> int:
    log, dbc = sys.argv[1], sys.argv[2]
    db = cantools.database.load_file(dbc)
    names = {db.get_message_by_name(n).frame_id: n for n in ("ACC_A", "ACC_B", "ACC_C")}
    current, parts = None, {}
    out = []
    for msg in can.LogReader(log):
        name = names.get(msg.arbitration_id)
        if name is None:
            continue
        v = db.decode_message(msg.arbitration_id, msg.data, decode_choices=False, scaling=False)
        if v["seq"] != current:
            current, parts = v["seq"], {}
        parts[name] = v
        if len(parts) == 3:
            a, b, c = parts["ACC_A"], parts["ACC_B"], parts["ACC_C"]
            flags = 0
            for bit, (m, k) in enumerate([(a, "ovr_ch1"), (a, "ovr_ch2"), (a, "ovr_ch3"), (b, "ovr_ch4"),
                                          (b, "ovr_ch5"), (b, "ovr_ch6"), (c, "ovr_ch7"), (c, "ovr_ch8")]):
                flags |= int(m[k]) << bit
            flags |= int(c["los"]) << 8 | int(c["dos"]) << 9 | int(c["lot"]) << 10
            out.append({
                "seq": current,
                "counts": [a["ch1"], a["ch2"], a["ch3"], b["ch4"], b["ch5"], b["ch6"], c["ch7"], c["ch8"]],
                "resolver": c["resolver"],
                "flags": flags,
            })
            parts = {}
    json.dump(out, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
