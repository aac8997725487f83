#!/usr/bin/env python3
"""The independent writer of `pty_latency.rs` (issue 14, item 5): a second
process, none of rig's code, that plays the ACC8-R board on a pseudo-terminal.

It opens a pty pair (os.openpty), prints the slave's path on its first stdout
line and waits for `go` on stdin (the reader has opened the slave, discarded
its input and sent START). It then writes one idle delimiter and `--count`
UART SAMPLE packets, one every 1/--rate s on absolute deadlines of the
monotonic clock, each with a single os.write of its 31 bytes. The packets are
encoded here from the ICD text (section 5), not by rig: `type 0x01 · seq u16 ·
board time u32 µs · ch1..ch8 i16 · resolver u16 · flags u16` little-endian,
then the CRC-16/CCITT-FALSE of those 27 bytes little-endian, COBS-encoded and
followed by one 0x00.

For every packet it records CLOCK_REALTIME (time.time_ns(), the clock the
reader's `SystemTime::now()` reads) just before os.write and just after it
returned. When done it prints `stamps N` and N lines `seq before_ns
after_ns`, then waits for `bye` (or end of input) before closing the master:
closing it hangs up the slave under the reader.

Usage: pty_writer.py [--rate HZ] [--count N]
"""

import os
import select
import struct
import sys
import time


def crc16_ccitt_false(data: bytes) -> int:
    """Poly 0x1021, init 0xFFFF, no reflection, no final XOR."""
    crc = 0xFFFF
    for b in data:
        crc ^= b << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else (crc << 1)
            crc &= 0xFFFF
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Standard COBS (Cheshire & Baker); packets here are < 254 bytes."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def sample_packet(seq: int, board_time_us: int) -> bytes:
    """One SAMPLE on the wire: a hanging rig at rest (1 g = 4096 counts on the
    radial axes), with the counts moving a little so packets differ."""
    wiggle = seq % 64 - 32
    counts = (wiggle, 4096, -wiggle, 4096, wiggle, 4096, -wiggle, 4096)
    body = struct.pack(
        "<BHI8hHH", 0x01, seq & 0xFFFF, board_time_us & 0xFFFFFFFF, *counts, (seq * 37) & 0xFFFF, 0
    )
    assert len(body) == 27
    packet = body + struct.pack("<H", crc16_ccitt_false(body))
    wire = cobs_encode(packet) + b"\x00"
    assert len(wire) == 31
    return wire


def self_check() -> None:
    # The CRC's published check value and COBS's worked examples.
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"


def main() -> int:
    rate_hz, count = 2000.0, 21000
    args = sys.argv[1:]
    for i, a in enumerate(args):
        if a == "--rate":
            rate_hz = float(args[i + 1])
        elif a == "--count":
            count = int(args[i + 1])
    self_check()
    period_us = int(round(1e6 / rate_hz))
    packets = [sample_packet(k, k * period_us) for k in range(count)]

    master, slave = os.openpty()
    print(os.ttyname(slave), flush=True)
    if sys.stdin.readline().strip() != "go":
        return 1
    # Drain what the reader sent (START) so the master's input never fills.
    def drain() -> None:
        while select.select([master], [], [], 0)[0]:
            if not os.read(master, 4096):
                break

    drain()
    os.write(master, b"\x00")
    before = [0] * count
    after = [0] * count
    period_ns = int(round(1e9 / rate_hz))
    t0 = time.monotonic_ns() + 20_000_000
    for k, wire in enumerate(packets):
        due = t0 + k * period_ns
        wait = due - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait / 1e9)
        b = time.time_ns()
        n = os.write(master, wire)
        a = time.time_ns()
        if n != len(wire):
            print(f"short write of packet {k}: {n} of {len(wire)} bytes", file=sys.stderr)
            return 1
        before[k] = b
        after[k] = a
        if k % 256 == 255:
            drain()
    out = [f"stamps {count}"]
    out += [f"{k} {before[k]} {after[k]}" for k in range(count)]
    sys.stdout.write("\n".join(out) + "\n")
    sys.stdout.flush()
    sys.stdin.readline()  # "bye", or end of input
    os.close(master)
    os.close(slave)
    return 0


if __name__ == "__main__":
    sys.exit(main())
