#!/usr/bin/env python3
"""Per-frame cost of the CAN codec: compiled fast path vs plain cantools.

Prints median and p99 (microseconds per frame) of

- encode + CRC: typed values -> 8 data bytes with the CRC in byte 7;
- decode + check: 8 data bytes -> typed value, with the receiver's length,
  CRC, counter and range checks;

for GYRO_PITCH_RATE and FIN_CMD (the two frames of every control cycle),
both paths measured in the same run on the same frames. Each call is timed
on its own with perf_counter_ns; the first row is the timer's own cost.

    .venv/bin/python tools/bench_can.py [--frames N]
"""

from __future__ import annotations

import argparse
import platform
import random
import statistics
import time

import cantools

from flightsw.devices import can_codec as cf
from flightsw.devices import can_crc, can_receiver, link
from flightsw.devices import can_icd as icd


def _time_each(call, args_list) -> list[float]:
    """Microseconds per call, one measurement per element of args_list."""
    clock = time.perf_counter_ns
    out = []
    for args in args_list:
        t0 = clock()
        call(*args)
        out.append((clock() - t0) / 1000.0)
    return out


def _summary(samples_us: list[float]) -> tuple[float, float]:
    ordered = sorted(samples_us)
    return statistics.median(ordered), ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def _cantools_paths(db):
    """Reference implementations: cantools encode/decode plus the ICD CRC and checks."""
    gyro = db.get_message_by_frame_id(cf.GYRO_PITCH_RATE_ID)
    fin_cmd = db.get_message_by_frame_id(cf.FIN_CMD_ID)
    max_rate = can_receiver.DEFAULT_MAX_PITCH_RATE_RAD_S
    fin_limit = icd.FIN_ENCODING_LIMIT_RAD

    def with_crc(frame_id, head):
        return head[:7] + bytes((can_crc.frame_crc(frame_id, head),))

    def encode_gyro(rate, seq):
        return with_crc(
            cf.GYRO_PITCH_RATE_ID,
            gyro.encode(
                {
                    "pitch_rate": rate,
                    "seq": seq,
                    "status_valid": 1,
                    "status_sensor_fault": 0,
                    "status_over_range": 0,
                    "crc": 0,
                }
            ),
        )

    def encode_fins(fins, seq):
        return with_crc(
            cf.FIN_CMD_ID,
            fin_cmd.encode({"fin1": fins[0], "fin2": fins[1], "fin3": fins[2], "fin4": fins[3], "seq": seq, "crc": 0}),
        )

    last = {}

    def check(frame_id, data):
        if len(data) != 8 or can_crc.frame_crc(frame_id, data) != data[7]:
            return None
        return frame_id

    def decode_gyro(frame_id, data):
        if check(frame_id, data) is None:
            return None
        s = gyro.decode(data, decode_choices=False)
        if s["seq"] == last.get(frame_id) or abs(s["pitch_rate"]) > max_rate:
            return None
        last[frame_id] = s["seq"]
        return link.GyroSample(
            s["pitch_rate"], s["seq"], bool(s["status_valid"]), bool(s["status_sensor_fault"]),
            bool(s["status_over_range"])
        )

    def decode_fins(frame_id, data):
        if check(frame_id, data) is None:
            return None
        s = fin_cmd.decode(data, decode_choices=False)
        fins = (s["fin1"], s["fin2"], s["fin3"], s["fin4"])
        if s["seq"] == last.get(frame_id) or any(abs(v) > fin_limit for v in fins):
            return None
        last[frame_id] = s["seq"]
        return link.FinFrame(fins, s["seq"])

    return encode_gyro, encode_fins, decode_gyro, decode_fins


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=20000, help="frames per measurement (default 20000)")
    frames = parser.parse_args().frames
    if frames < 100:
        parser.error("--frames must be at least 100")

    rng = random.Random(2006)
    db = cantools.database.load_file(str(cf.DBC_PATH))
    ref_encode_gyro, ref_encode_fins, ref_decode_gyro, ref_decode_fins = _cantools_paths(db)

    gyro_args = [(rng.uniform(-5.0, 5.0), k % 256) for k in range(frames)]
    fin_args = [(tuple(rng.uniform(-0.05, 0.05) for _ in range(4)), k % 256) for k in range(frames)]
    gyro_frames = [(cf.GYRO_PITCH_RATE_ID, icd.encode_gyro_pitch_rate(*a)) for a in gyro_args]
    fin_frames = [(cf.FIN_CMD_ID, icd.encode_fin_cmd(*a)) for a in fin_args]

    # Both paths must produce the same frames and values before their times mean anything.
    for a, (_, data) in zip(gyro_args[:500], gyro_frames):
        assert ref_encode_gyro(*a) == data
    for a, (_, data) in zip(fin_args[:500], fin_frames):
        assert ref_encode_fins(*a) == data

    rx_gyro = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID])
    rx_fins = can_receiver.FrameReceiver([cf.FIN_CMD_ID])
    rows = [
        ("timer overhead", "-", _time_each(lambda: None, [()] * frames)),
        ("GYRO_PITCH_RATE encode + CRC", "fast", _time_each(icd.encode_gyro_pitch_rate, gyro_args)),
        ("GYRO_PITCH_RATE encode + CRC", "cantools", _time_each(ref_encode_gyro, gyro_args)),
        ("GYRO_PITCH_RATE decode + check", "fast", _time_each(rx_gyro.accept, gyro_frames)),
        ("GYRO_PITCH_RATE decode + check", "cantools", _time_each(ref_decode_gyro, gyro_frames)),
        ("FIN_CMD encode + CRC", "fast", _time_each(icd.encode_fin_cmd, fin_args)),
        ("FIN_CMD encode + CRC", "cantools", _time_each(ref_encode_fins, fin_args)),
        ("FIN_CMD decode + check", "fast", _time_each(rx_fins.accept, fin_frames)),
        ("FIN_CMD decode + check", "cantools", _time_each(ref_decode_fins, fin_frames)),
    ]
    assert rx_gyro.counters()["accepted"] == frames and rx_fins.counters()["accepted"] == frames

    print(f"CAN codec, {frames} frames per row, Python {platform.python_version()}, cantools {cantools.__version__}")
    print(f"{'operation':32} {'path':9} {'median_us':>10} {'p99_us':>8}")
    for name, path, samples in rows:
        median, p99 = _summary(samples)
        print(f"{name:32} {path:9} {median:10.2f} {p99:8.2f}")


if __name__ == "__main__":
    main()
