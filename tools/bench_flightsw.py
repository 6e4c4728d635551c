#!/usr/bin/env python3
"""Benchmark: the flight software process on a real bus, timed from both sides.

Starts `flightsw run` as its own process, plays the gyro at 100 Hz on absolute
deadlines from this process, and prints one table:

* control-group execution time (CAN receive + decode + checks + step + mix +
  encode + send + log write), from the flight software's own executive stats;
* gyro frame in -> FIN_CMD out inside the flight software (`latency_ns` of the
  flight log), with ``--clock gyro``;
* the same seen from the gyro side: sample sent -> FIN_CMD received (two bus hops);
* sample age at the cycle with ``--clock wall`` (release - arrival);
* reference, measured in the same run: a trivial echo process on the same bus
  (receive one frame, send one frame back), the floor of any round trip here.

Runs inside a private network namespace (it re-executes itself in one unless
vcan0 exists), as the ICD's network rule requires for udp_multicast.

    python tools/bench_flightsw.py [--seconds 30]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from flightsw.app.flight_log import read_flight_log  # noqa: E402
from flightsw.devices.can_bus import choose_default_bus, open_bus, vcan_available  # noqa: E402
from flightsw.devices.can_codec import FIN_CMD_ID, GYRO_PITCH_RATE_ID  # noqa: E402
from flightsw.devices.can_icd import CODEC  # noqa: E402

ECHO = r"""
import sys, can
from flightsw.devices.can_bus import open_bus
bus = open_bus(sys.argv[1], sys.argv[2], **({"port": int(sys.argv[3])} if sys.argv[3] != "0" else {}))
print("ready", flush=True)
while True:
    m = bus.recv(5.0)
    if m is None:
        break
    if m.arbitration_id == 0x100:  # answer with the sample's seq where FIN_CMD carries it (byte 6)
        data = bytearray(m.data); data[6] = data[4]
        bus.send(can.Message(arbitration_id=0x101, data=data, is_extended_id=False))
bus.shutdown()
"""


def pct(values, q):
    return float(np.percentile(values, q)) if len(values) else float("nan")


def play(bus, seconds: float, period_s: float = 0.01) -> list[float]:
    """Send gyro samples on absolute deadlines; return send->FIN_CMD round trips (s).

    With the wall clock the FIN_CMD answering sample k leaves at the FCC's next
    cycle, so the round trip there measures the phase between the two clocks.
    """
    rtts = []
    n = int(seconds / period_s)
    t0 = time.monotonic() + 0.05
    for k in range(n):
        deadline = t0 + k * period_s
        while (now := time.monotonic()) < deadline:
            time.sleep(min(deadline - now, 0.002))
        data = CODEC.encode_gyro_pitch_rate(0.01 * np.sin(0.05 * k), k & 0xFF)
        t_send = time.perf_counter()
        bus.send(__import__("can").Message(arbitration_id=GYRO_PITCH_RATE_ID, data=data, is_extended_id=False))
        while True:
            msg = bus.recv(period_s * 0.9)
            if msg is None:
                break
            if msg.arbitration_id == FIN_CMD_ID and msg.data[6] == (k & 0xFF):
                rtts.append(time.perf_counter() - t_send)
                break
    return rtts


def run_fcc(interface, channel, port, clock, seconds, tmp: Path, bus):
    log = tmp / f"{clock}.log"
    summary = tmp / f"{clock}.json"
    args = [sys.executable, "-m", "flightsw", "run", "--can-interface", interface, "--can-channel", channel,
            "--clock", clock, "--log", str(log), "--summary-json", str(summary),
            "--set", "clock.watchdog_s=0.05", "--set", "realtime.lock_memory=true"]
    if port:
        args += ["--set", f"bus.udp_port={port}"]
    proc = subprocess.Popen(args, cwd=REPO, stderr=subprocess.PIPE, text=True)
    end = time.monotonic() + 30
    while time.monotonic() < end and bus.recv(0.2) is None:
        pass  # its start-up NODE_STATUS
    # The wall clock and this player both tick at 10 ms on CLOCK_MONOTONIC: a
    # gyro 0.1 % slow sweeps the phase through a whole period every 10 s, as
    # an independent sensor clock would, so the sample age covers 0..T_s.
    rtts = play(bus, seconds, 0.01 if clock == "gyro" else 0.01001)
    proc.terminate()
    _, err = proc.communicate(timeout=30)
    _, cols = read_flight_log(log)
    stats = json.loads(summary.read_text())["executive"]["groups"]["control"]
    fresh = cols["sample_fresh"] == 1
    return {"rtt": rtts, "latency": cols["latency_ns"][fresh & (cols["latency_ns"] >= 0)] / 1e9,
            "exec": stats["exec_us"], "period": stats["period_error_us"], "stderr": err}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=30.0, help="seconds of gyro stream per run (default 30)")
    args = ap.parse_args()
    if not vcan_available() and os.environ.get("DMPFC_PRIVATE_NETNS") != "1":
        from hil.netns import reexec_in_private_netns
        reexec_in_private_netns()
    interface, channel, reason = choose_default_bus()
    port = 0
    bus = open_bus(interface, channel)
    tmp = Path(tempfile.mkdtemp(prefix="bench_flightsw_"))

    echo = subprocess.Popen([sys.executable, "-c", ECHO, interface, channel, str(port)], cwd=REPO,
                            stdout=subprocess.PIPE, text=True)
    echo.stdout.readline()
    ref = play(bus, min(args.seconds, 10.0))
    echo.wait(timeout=15)

    gyro = run_fcc(interface, channel, port, "gyro", args.seconds, tmp, bus)
    wall = run_fcc(interface, channel, port, "wall", args.seconds, tmp, bus)
    bus.shutdown()

    us = 1e6
    rows = [
        ("reference: echo process round trip", ref, None),
        ("gyro clock: sample -> FIN_CMD round trip", gyro["rtt"], ref),
        ("gyro clock: FCC frame in -> FIN_CMD out", gyro["latency"], None),
        ("wall clock: sample age at FIN_CMD out", wall["latency"], None),
        ("wall clock: sample -> FIN_CMD round trip", wall["rtt"], ref),
    ]
    print(f"# tools/bench_flightsw.py --seconds {args.seconds}; bus {interface}:{channel} ({reason}); "
          f"{platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, Python {platform.python_version()}")
    print(f"{'what':44s}{'n':>7s}{'p50 us':>10s}{'p99 us':>10s}{'p99.9 us':>10s}{'max us':>10s}{'p99 / ref':>10s}")
    ref_p99 = pct(ref, 99)
    for name, vals, against in rows:
        v = np.asarray(vals)
        ratio = f"{pct(v, 99) / ref_p99:.2f}" if against is not None else ""
        print(f"{name:44s}{len(v):>7d}{pct(v, 50) * us:>10.1f}{pct(v, 99) * us:>10.1f}"
              f"{pct(v, 99.9) * us:>10.1f}{(v.max() if len(v) else float('nan')) * us:>10.1f}{ratio:>10s}")
    for label, run in (("gyro", gyro), ("wall", wall)):
        e, p = run["exec"], run["period"]
        print(f"{label + ' clock: control group exec (FCC stats)':44s}{e['count']:>7d}{e['p50']:>10.1f}"
              f"{e['p99']:>10.1f}{e['p999']:>10.1f}{e['max']:>10.1f}")
        print(f"{label + ' clock: control group period error':44s}{p['count']:>7d}{p['p50']:>10.1f}"
              f"{p['p99']:>10.1f}{p['p999']:>10.1f}{p['max']:>10.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
