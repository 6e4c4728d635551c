"""Benchmark: what the gyro stream's end-to-end protection costs the control group, on vs off in one run.

One CAN device link per setting on python-can's in-process ``virtual`` bus (this
measures the flight software's code, not a bus). Each cycle: the "gyro" sends
one GYRO_PITCH_RATE frame (stamped one sample period after the last: the
receive times of a 100 Hz gyro, which rule 6 judges), then the timed part runs exactly as the control
group's receive does on the wall clock, ``link.poll()`` and ``link.take_sample()``.
The two links alternate in blocks, so both see the same machine. Prints a table
of the per-cycle time (median and percentiles, µs) and the difference on - off.

    python tools/bench_gyro_stream.py [--cycles 20000] [--blocks 10]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import can  # noqa: E402

from flightsw.devices.can_codec import GYRO_PITCH_RATE_ID, icd_codec  # noqa: E402
from flightsw.devices.can_link import CanDeviceLink  # noqa: E402
from flightsw.devices.e2e import StreamStateMachine, StuckCheck  # noqa: E402
from flightsw.devices.settings import GyroStreamSection  # noqa: E402
from flightsw.devices.stream_rate import RateCheck  # noqa: E402


def _link(channel: str, protect: bool) -> tuple[CanDeviceLink, can.BusABC]:
    link = CanDeviceLink(can.Bus(interface="virtual", channel=channel), max_pitch_rate_rad_s=20.0)
    if protect:
        s = GyroStreamSection()
        # as the flight software flies it: every rule on, the stuck-value rule too
        link.protect_gyro_stream(s.max_counter_delta, s.max_rate_step_rad_s, s.max_samples_per_cycle,
                                 StreamStateMachine(s.window_size, s.min_ok_init, s.max_error_init,
                                                    s.min_ok_valid, s.max_error_valid, s.min_ok_invalid,
                                                    s.max_error_invalid),
                                 stuck=StuckCheck(s.stuck_samples, s.stuck_min_fin_motion_rad),
                                 fin_command=lambda: 0.0,
                                 rate=RateCheck(s.rate_jitter_periods, s.rate_max_burst, s.rate_clean_periods,
                                                T_S))
    return link, can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)


T_S = 0.01
T0 = time.time()


def _block(link: CanDeviceLink, gyro: can.BusABC, frames: list[can.Message], start: int, n: int) -> list[float]:
    out = []
    perf = time.perf_counter_ns
    for k in range(start, start + n):
        msg = frames[k % 256]
        msg.timestamp = T0 + k * T_S  # a 100 Hz gyro's receive times
        gyro.send(msg)
        t0 = perf()
        link.poll()
        link.take_sample()
        out.append((perf() - t0) / 1e3)
    return out


def _pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[min(len(s) - 1, int(q * len(s)))]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cycles", type=int, default=20000, help="cycles per setting (default 20000)")
    ap.add_argument("--blocks", type=int, default=10, help="alternating blocks (default 10)")
    args = ap.parse_args()
    if args.cycles < args.blocks or args.blocks < 1:
        ap.error("--cycles must be >= --blocks >= 1")
    codec = icd_codec()
    frames = [can.Message(arbitration_id=GYRO_PITCH_RATE_ID, data=codec.encode_gyro_pitch_rate(0.001 * (k % 7), k),
                          is_extended_id=False) for k in range(256)]
    runs = {"off": _link("bench-off", False), "on": _link("bench-on", True)}
    times: dict[str, list[float]] = {"off": [], "on": []}
    per_block = args.cycles // args.blocks
    for link, gyro in runs.values():  # warm up
        _block(link, gyro, frames, 0, 500)
    for b in range(args.blocks):
        order = ("off", "on") if b % 2 == 0 else ("on", "off")
        for name in order:
            link, gyro = runs[name]
            times[name] += _block(link, gyro, frames, 500 + b * per_block, per_block)
    on = runs["on"][0].counters()
    # every sample passed, none held: the nominal path
    assert on["withheld"] <= 1 and on["stream_invalid"] == 0 and on["held"] == 0 and on["over_rate"] == 0, on
    print(f"{'setting':10s}{'cycles':>8s}{'p50 µs':>10s}{'p90 µs':>10s}{'p99 µs':>10s}{'p99.9 µs':>10s}")
    for name in ("off", "on"):
        v = times[name]
        print(f"{name:10s}{len(v):8d}{statistics.median(v):10.2f}{_pct(v, 0.9):10.2f}{_pct(v, 0.99):10.2f}"
              f"{_pct(v, 0.999):10.2f}")
    d50 = statistics.median(times["on"]) - statistics.median(times["off"])
    d99 = _pct(times["on"], 0.99) - _pct(times["off"], 0.99)
    print(f"{'on - off':10s}{'':8s}{d50:10.2f}{'':10s}{d99:10.2f}")
    print(f"ratio on/off p50 {statistics.median(times['on']) / statistics.median(times['off']):.3f}")
    for link, gyro in runs.values():
        link.close()
        gyro.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
