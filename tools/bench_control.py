#!/usr/bin/env python3
"""Benchmark: cost of one control step in pure Python (issue: DMPFC step < 10 us median).

Prints a table of per-call times (median, p90, p99) for the DMPFC step, the
compensator step, the full PitchController step (gyro integration + law) and
the mixer, next to a reference measured in the same run: one float
multiply-add loop iteration, and a numpy 2x2 matrix-vector product (what the
step would cost per operation with numpy).

    python tools/bench_control.py [--calls N] [--repeats R]
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import numpy as np

from flightsw.control.airframe import load_airframe
from flightsw.control.design import design_dmpfc
from flightsw.control.dmpfc import dmpfc_initial_state, dmpfc_step
from flightsw.control.law import build_controller
from flightsw.control.mixer import mix


def per_call_ns(fn, calls: int, repeats: int) -> list[float]:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn(calls)
        samples.append((time.perf_counter_ns() - t0) / calls)
    return samples


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--calls", type=int, default=20000, help="calls per timed batch")
    ap.add_argument("--repeats", type=int, default=50, help="timed batches")
    args = ap.parse_args()
    cfg = load_airframe()
    design = design_dmpfc(cfg)
    dm = build_controller(cfg, "dmpfc")
    cp = build_controller(cfg, "compensator")

    def dmpfc_loop(n):
        s = dmpfc_initial_state(design)
        for i in range(n):
            s, _ = dmpfc_step(design, s, 0.05, 0.001 * (i & 7), 0.05)

    def ctrl_loop(ctrl):
        def loop(n):
            s = ctrl.initial_state()
            for i in range(n):
                s, _ = ctrl.step(s, 0.05, 0.001 * (i & 7), 0.05)
        return loop

    def mix_loop(n):
        for i in range(n):
            mix(0.001 * (i & 63), 0.05)

    def float_loop(n):
        x = 0.0
        for _ in range(n):
            x = x * 0.5 + 1.0

    a = np.array([[0.9, 0.1], [0.0, 0.8]])
    v = np.array([1.0, 2.0])

    def numpy_loop(n):
        x = v
        for _ in range(n):
            x = a @ x

    rows = [("float multiply-add (reference)", float_loop),
            ("numpy 2x2 @ vector (reference)", numpy_loop),
            ("dmpfc_step", dmpfc_loop),
            ("PitchController.step dmpfc", ctrl_loop(dm)),
            ("PitchController.step compensator", ctrl_loop(cp)),
            ("mix (4 fins, limited)", mix_loop)]
    results = []
    for name, fn in rows:
        fn(1000)  # warm up
        s = sorted(per_call_ns(fn, args.calls, args.repeats))
        results.append((name, statistics.median(s), s[int(0.9 * (len(s) - 1))], s[int(0.99 * (len(s) - 1))]))
    ref = results[0][1]
    print(f"# per-call time, {args.repeats} batches x {args.calls} calls; {platform.python_implementation()} "
          f"{platform.python_version()} on {platform.machine()}, {platform.node()}")
    print(f"{'what':36s}{'median us':>11s}{'p90 us':>9s}{'p99 us':>9s}{'x float op':>12s}")
    for name, med, p90, p99 in results:
        print(f"{name:36s}{med / 1e3:>11.3f}{p90 / 1e3:>9.3f}{p99 / 1e3:>9.3f}{med / ref:>12.1f}")


if __name__ == "__main__":
    main()
