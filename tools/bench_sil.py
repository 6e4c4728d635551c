"""Benchmark of the SIL over the bus: `hil run` end to end, both processes real.

1. Lockstep speed: the nominal scenario for 60 s of flight (``--duration``),
   ``--repeats`` times; median and spread of
   - the lockstep loop (the simulator's first sample to its last answer): the
     real-time factor, goal >= 25 (60 s of flight in under 2.4 s);
   - both processes from start to the end of the flight (interpreter start-up,
     the flight software's controller design and bus set-up included);
   - the whole ``hil run`` command (re-exec into a namespace, scoring too).
2. Real time with the gyro-triggered clock: gyro frame received -> FIN_CMD
   sent inside the flight software (goal p99 < 1 ms), and the simulator's round
   trip (gyro sent -> FIN_CMD received).
3. Real time with the wall clock: the same column is then the age of the
   sample the cycle used (arrival -> FIN_CMD sent), which includes the wait for
   the next 10 ms release; its level depends on the phase between the two
   clocks in that run.

Usage::

    python tools/bench_sil.py [--repeats 3] [--lockstep-s 60] [--realtime-s 30] [--skip-realtime]

Runs ``hil run`` as a subprocess; it makes its own private network namespace
where it needs one (no vcan0), so this can run from a plain shell.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
LOCKSTEP_GOAL_RTF = 25.0
LATENCY_GOAL_P99_MS = 1.0


def _machine() -> str:
    model = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return (f"{platform.node()}: {os.cpu_count()} CPUs, {model}, Linux {platform.release()}, "
            f"Python {platform.python_version()}, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def hil_run(scenario: str, out_dir: Path, *extra: str) -> tuple[dict, float, list[str]]:
    """One `hil run --json`; returns (summary, wall seconds of the command, command)."""
    cmd = [sys.executable, "-m", "hil", "run", scenario, "--json", "--no-progress", "--out", str(out_dir), *extra]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=600)
    wall = time.perf_counter() - t0
    if not proc.stdout.strip().startswith("{"):
        raise RuntimeError(f"`{' '.join(cmd)}` failed with status {proc.returncode}:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout), wall, cmd


def _stats(values: list[float]) -> str:
    if not values:
        return "-"
    return f"{statistics.median(values):8.3f}  [{min(values):.3f} .. {max(values):.3f}]"


def bench_lockstep(repeats: int, flight_s: float, tmp: Path) -> list[str]:
    loop_s, rtf, procs_s, whole_s, missed = [], [], [], [], []
    cmd = None
    for i in range(repeats):
        s, wall, cmd = hil_run("nominal", tmp / f"lockstep{i}", "--duration", repr(flight_s))
        r = s["results"]
        loop_s.append(r["sim"]["loop_wall_s"])
        rtf.append(r["real_time_factor"])
        procs_s.append(s["flight_wall_s"])
        whole_s.append(wall)
        missed.append(r["missed_cycles"])
        print(f"  lockstep run {i + 1}/{repeats}: loop {loop_s[-1]:.3f} s, x{rtf[-1]:.1f}", file=sys.stderr)
    goal_s = flight_s / LOCKSTEP_GOAL_RTF
    med = statistics.median(loop_s)
    return [
        f"lockstep, nominal, {flight_s:g} s of flight, {repeats} runs: `{' '.join(cmd[1:])}`",
        f"  {'lockstep loop (first sample -> last answer) [s]':52s}{_stats(loop_s)}",
        f"  {'  real-time factor':52s}{_stats(rtf)}",
        f"  {'both processes, start -> end of flight [s]':52s}{_stats(procs_s)}",
        f"  {'whole hil run command [s]':52s}{_stats(whole_s)}",
        f"  {'missed cycles':52s}{max(missed)} (max)",
        f"  goal: {flight_s:g} s of flight in < {goal_s:.2f} s (x{LOCKSTEP_GOAL_RTF:g}): loop "
        f"{'PASS' if med < goal_s else 'FAIL'} ({med:.3f} s), processes start->end "
        f"{'PASS' if statistics.median(procs_s) < goal_s else 'FAIL'} ({statistics.median(procs_s):.3f} s)",
    ]


def _pcts(d: dict | None) -> str:
    return "-" if not d else f"p50 {d['p50']:.3f}  p99 {d['p99']:.3f}  max {d['max']:.3f} ms  (n {d['n']})"


def bench_realtime(flight_s: float, tmp: Path) -> list[str]:
    lines = []
    s, wall, cmd = hil_run("realtime_nominal", tmp / "rt_gyro", "--duration", repr(flight_s))
    r = s["results"]
    p99 = r["latency_ms"]["p99"]
    lines += [f"real time, gyro-triggered clock, {flight_s:g} s: `{' '.join(cmd[1:])}`",
              f"  {'gyro rx -> FIN_CMD tx (flight software)':44s}{_pcts(r['latency_ms'])}",
              f"  {'gyro tx -> FIN_CMD rx (simulator)':44s}{_pcts(r['sim_round_trip_ms'])}",
              f"  {'missed cycles / cycle slips':44s}{r['missed_cycles']} / {r['cycle_slips']}",
              f"  {'simulator gyro deadline, latest':44s}{r['sim']['max_deadline_late_us']:.0f} us",
              f"  goal: p99 < {LATENCY_GOAL_P99_MS:g} ms: {'PASS' if p99 < LATENCY_GOAL_P99_MS else 'FAIL'}"]
    s, wall, cmd = hil_run("realtime_nominal", tmp / "rt_wall", "--duration", repr(flight_s), "--fcc-clock", "wall")
    r = s["results"]
    lines += [f"real time, wall clock (sample age), {flight_s:g} s: `{' '.join(cmd[1:])}`",
              f"  {'gyro rx -> FIN_CMD tx = sample age':44s}{_pcts(r['latency_ms'])}",
              f"  {'gyro tx -> FIN_CMD rx (simulator)':44s}{_pcts(r['sim_round_trip_ms'])}",
              f"  {'samples unanswered / cycle slips':44s}{r['missed_cycles']} / {r['cycle_slips']}  "
              "(wall clock: a sample that arrives after a release waits for the next one)"]
    return lines


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                epilog="Prints a table; needs unshare/ip or vcan0 (hil run picks the bus).")
    p.add_argument("--repeats", type=int, default=3, help="lockstep runs (median reported; default 3)")
    p.add_argument("--lockstep-s", type=float, default=60.0, help="simulated seconds per lockstep run (default 60)")
    p.add_argument("--realtime-s", type=float, default=30.0, help="seconds per real-time run (default 30)")
    p.add_argument("--skip-realtime", action="store_true", help="only the lockstep part")
    args = p.parse_args()
    if args.repeats < 1 or args.lockstep_s <= 2 or args.realtime_s <= 2:
        p.error("--repeats >= 1, --lockstep-s and --realtime-s > 2")
    lines = [f"bench_sil: {' '.join(sys.argv)}", f"machine: {_machine()}"]
    with tempfile.TemporaryDirectory(prefix="bench_sil_") as tmp:
        lines += bench_lockstep(args.repeats, args.lockstep_s, Path(tmp))
        if not args.skip_realtime:
            print("  real-time runs (wall time) ...", file=sys.stderr)
            lines += bench_realtime(args.realtime_s, Path(tmp))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
