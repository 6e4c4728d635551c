"""Real-time factor of the sim plant: 10 s of flight at 1 kHz physics, constant fin command.

Prints a table of median, p10 and p90 over repeated runs, for the whole plant
(with and without the T_d command delay) and for each block alone, so that a
slow step shows where its time goes. Goal: real-time factor >= 100 (under
about 10 us per physics step all included) in pure Python.

Usage: python tools/bench_sim.py [--repeats N] [--duration-s S] [--config PATH]
"""

from __future__ import annotations

import argparse
import time
import tomllib
from pathlib import Path

import numpy as np

from sim.actuator import ActuatorParams, FinActuators
from sim.airframe import Airframe, AirframeParams
from sim.delay import TransportDelay
from sim.gyro import Gyro, GyroParams
from sim.plant import DEFAULT_PHYSICS_STEP_S, Plant

DEFAULT_CONFIG = Path(__file__).resolve().parents[1] / "configs" / "airframe.toml"
PITCH_COMMAND_RAD = 0.01  # a small constant pitch deflection, well inside the 0.05 rad limit


def _time_plant(cfg: dict, steps: int, with_delay: bool) -> float:
    plant = Plant.from_config(cfg, with_delay=with_delay)
    d = PITCH_COMMAND_RAD
    plant.set_fin_commands(d, d, -d, -d)
    start = time.perf_counter()
    plant.step(steps)
    return time.perf_counter() - start


def _time_servos(cfg: dict, steps: int) -> float:
    step = FinActuators(ActuatorParams.from_config(cfg), DEFAULT_PHYSICS_STEP_S).step
    d = PITCH_COMMAND_RAD
    start = time.perf_counter()
    for _ in range(steps):
        step(d, d, -d, -d)
    return time.perf_counter() - start


def _time_airframe(cfg: dict, steps: int) -> float:
    params = AirframeParams.from_config(cfg)
    rk4 = Airframe(params).step_rk4
    state = params.linearisation_state()
    h = DEFAULT_PHYSICS_STEP_S
    start = time.perf_counter()
    for _ in range(steps):
        state = rk4(state, PITCH_COMMAND_RAD, PITCH_COMMAND_RAD, h)
    return time.perf_counter() - start


def _time_gyro(cfg: dict, steps: int) -> float:
    step = Gyro(GyroParams.from_config(cfg), DEFAULT_PHYSICS_STEP_S, 0.01).step
    start = time.perf_counter()
    for _ in range(steps):
        step(0.01)
    return time.perf_counter() - start


def _time_delay(cfg: dict, steps: int) -> float:
    push = TransportDelay(cfg["timing"]["computational_delay_s"], DEFAULT_PHYSICS_STEP_S, (0.0,) * 4).push
    value = (0.01, 0.01, -0.01, -0.01)
    start = time.perf_counter()
    for _ in range(steps):
        push(value)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=15, help="runs per row (default 15)")
    parser.add_argument("--duration-s", type=float, default=10.0, help="simulated seconds per run (default 10)")
    parser.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="airframe TOML")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.duration_s <= 0:
        parser.error("repeats must be >= 1 and duration-s > 0")
    with args.config.open("rb") as f:
        cfg = tomllib.load(f)
    steps = round(args.duration_s / DEFAULT_PHYSICS_STEP_S)

    rows = [
        ("plant, T_d delay on", lambda: _time_plant(cfg, steps, True)),
        ("plant, no delay", lambda: _time_plant(cfg, steps, False)),
        ("  4 fin servos + unmix", lambda: _time_servos(cfg, steps)),
        ("  airframe RK4", lambda: _time_airframe(cfg, steps)),
        ("  gyro", lambda: _time_gyro(cfg, steps)),
        ("  delay line", lambda: _time_delay(cfg, steps)),
    ]
    print(f"{args.duration_s:g} s simulated at {1 / DEFAULT_PHYSICS_STEP_S:g} Hz physics "
          f"({steps} steps), {args.repeats} runs per row")
    print(f"{'block':<24} {'us/step p10':>12} {'median':>8} {'p90':>8}   {'RTF p10':>8} {'median':>8} {'p90':>8}")
    for name, run in rows:
        run()  # warm-up
        wall_s = np.array([run() for _ in range(args.repeats)])
        us = np.percentile(wall_s, [10, 50, 90]) / steps * 1e6
        rtf = args.duration_s / np.percentile(wall_s, [90, 50, 10])  # slow runs give the low RTF
        print(f"{name:<24} {us[0]:>12.2f} {us[1]:>8.2f} {us[2]:>8.2f}   "
              f"{rtf[0]:>8.0f} {rtf[1]:>8.0f} {rtf[2]:>8.0f}")
    print("RTF = simulated time / wall time; goal >= 100 for the plant rows.")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
