"""``hil sim``: the simulator process. It plays the gyro node (2) and the fin-servo node (3)
of the ICD on a python-can bus, driven by the ``sim`` models::

    FIN_CMD in -> fin servos (dynamics, limits) -> airframe at the physics step -> gyro -> GYRO_PITCH_RATE out
                  FIN_POS out (100 Hz, seq = last FIN_CMD applied), NODE_STATUS of nodes 2 and 3 (1 Hz)

Two time modes:

lockstep
    Simulated time is the only clock (icd.md, "Lockstep over CAN"). For each
    sample k the node sends GYRO_PITCH_RATE seq k, waits up to
    ``--fin-cmd-timeout`` for FIN_CMD seq k (a timeout is a counted missed
    cycle and keeps the previous command; several in a row are reported as
    'flight software not answering'), hands the command to the plant, whose
    delay line applies it T_d later (default the paper's 15 ms), and advances
    one FCC period. Simulated time starts only when the flight software has
    answered the first sample (sample 0 is repeated until then), so runs are
    bit-identical. It runs as fast as both processes allow.
realtime
    Follows CLOCK_MONOTONIC: a gyro sample every T_s on absolute deadlines,
    commands applied at the physics step (1 ms) at which they arrive, so the
    latency is whatever it really is (the plant has no T_d delay line here).
    Simulated time starts when the flight software's first FIN_CMD is heard
    (it is cycling then; its NODE_STATUS may come before its executive runs).
    A transport whose flight software answers only samples (MAVLink HIL) gets
    them from the start instead: samples of the plant at rest stream on the
    simulator's clock, and simulated time starts at the first answer, at the
    sample answered (the flight software's flight time 0), so both agree.

The node writes its truth trace (1 kHz body pitch, rate and fin positions;
per sample: gyro value sent, answer, latency; counters) to an ``.npz`` file at
the end and on SIGTERM/SIGINT; :func:`hil.sim.truth.load_trace` reads it back.

``--transport mavlink`` plays the same devices with PX4's HIL MAVLink messages
instead of CAN frames (:mod:`hil.sim.mavlink_frames`); the loops are the same.

The node is :class:`hil.sim.node.SimNode` (its loops in :mod:`hil.sim.loops`);
this module is its command line.

Examples::

    hil sim --scenario nominal --bus-interface udp_multicast --bus-channel 239.74.163.2
    hil sim --scenario nominal --transport mavlink
    hil sim --time-mode realtime --duration 30 --gyro-noise-std 0.001
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from typing import Any

from flightsw.base.errors import EXIT_BAD_INPUT, EXIT_OK, ConfigError, FlightSwError
from flightsw.control.airframe import AirframeConfig, load_airframe
from hil.sim.loops import StartupTimeout
from hil.sim.node import SimNode
from hil.sim.options import SimOptions
from hil.sim.transports import SIM_TRANSPORTS

__all__ = ["add_arguments", "options_from_args", "main"]

_log = logging.getLogger("hil.sim")


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``hil sim``'s options.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``sim`` subcommand's parser.
    """
    p.add_argument("--config", metavar="F", help="airframe config (default: configs/airframe.toml)")
    p.add_argument("--scenario", metavar="S",
                   help="take time mode, duration, case, sensor, faults, [sim] and [airframe_overrides] "
                        "from a scenario (path or name in configs/scenarios/); the options below override it")
    p.add_argument("--time-mode", choices=("lockstep", "realtime"),
                   help="lockstep: simulated time, waits for each FIN_CMD; realtime: the wall clock (default lockstep)")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: until SIGINT/SIGTERM)")
    p.add_argument("--case", metavar="NAME", help="dispersion case: nominal, plus40, minus40, cla+40_cld-40, ...")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override an airframe config value, TOML syntax; repeatable")
    p.add_argument("--gyro-noise-std", type=float, metavar="RAD_S", help="gyro white noise std per sample, rad/s")
    p.add_argument("--gyro-bias", type=float, metavar="RAD_S", help="gyro bias, rad/s")
    p.add_argument("--seed", type=int, help="noise seed (default 0)")
    p.add_argument("--dropout", action="append", default=[], metavar="START:END",
                   help="gyro sends nothing from START to END s of simulated time; repeatable")
    p.add_argument("--fin-cmd-timeout", type=float, metavar="S",
                   help="lockstep: wait this long for each FIN_CMD before counting a miss (default 0.25)")
    p.add_argument("--computational-delay", type=float, metavar="S",
                   help="lockstep: T_d applied by the plant (default the airframe's [timing], 0.015)")
    p.add_argument("--startup-timeout", type=float, metavar="S",
                   help="give up when the flight software is not heard within S s (default 60)")
    p.add_argument("--sched-fifo", type=int, metavar="PRIO",
                   help="run SCHED_FIFO at PRIO 1..99 where permitted (0 = no; real time against a loaded machine)")
    p.add_argument("--gyro-ber", type=float, metavar="P",
                   help="override [faults.gyro].bit_error_rate of the scenario (a bit-error-rate sweep)")
    p.add_argument("--no-wait-for-fcc", action="store_true",
                   help="realtime: start the clock at once instead of when the flight software is heard")
    p.add_argument("--transport", choices=tuple(SIM_TRANSPORTS), default="can",
                   help="can: the ICD's frames on a python-can bus (default); mavlink: PX4-style HIL_SENSOR "
                        "out / HIL_ACTUATOR_CONTROLS in on --mavlink-url")
    p.add_argument("--mavlink-url", metavar="URL", default="udpout:127.0.0.1:4560",
                   help="MAVLink transport: where the flight software listens (default udpout:127.0.0.1:4560)")
    p.add_argument("--bus-interface", metavar="NAME", help="python-can interface (default: automatic, see hil run)")
    p.add_argument("--bus-channel", metavar="CH", help="bus channel (vcan0, a multicast group, ...)")
    p.add_argument("--bus-port", type=int, metavar="N", help="udp_multicast port (default 43113, as flightsw)")
    p.add_argument("--trace", metavar="PATH", default="sim_trace.npz",
                   help="truth trace written at the end and on SIGTERM ('' = none; default sim_trace.npz)")
    p.add_argument("--summary-json", metavar="PATH", help="also write the end-of-run summary as JSON")
    p.add_argument("--progress-fd", type=int, metavar="FD",
                   help="write 'sim_time_s duration_s' lines to this file descriptor (used by hil run)")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")


def options_from_args(args: argparse.Namespace) -> tuple[AirframeConfig, SimOptions]:
    """Airframe config and SimOptions from a scenario plus command-line overrides.

    Parameters
    ----------
    args : argparse.Namespace
        ``hil sim``'s parsed arguments (`add_arguments`).

    Returns
    -------
    (AirframeConfig, SimOptions) : tuple
        The airframe config with the scenario's and ``--set``'s overrides merged; the options, checked.

    Raises
    ------
    ConfigError
        A bad option, scenario, dispersion case or airframe config.
    """
    from flightsw.app.run import parse_sets

    airframe_overrides: dict[str, Any] = {}
    opts = SimOptions()
    if args.scenario:
        from hil.scenario import load_scenario
        sc = load_scenario(args.scenario)
        airframe_overrides = dict(sc.airframe_overrides)
        opts = SimOptions(
            time_mode=sc.time_mode, duration_s=sc.duration_s, dispersion_case=sc.dispersion_case,
            gyro_noise_std_rad_s=sc.sensor.gyro_noise_std_rad_s, gyro_bias_rad_s=sc.sensor.gyro_bias_rad_s,
            seed=sc.sensor.seed, seed_entropy=tuple(sc.sensor.seed_entropy), plant=sc.plant,
            gyro_dropout_s=sc.gyro_dropout_s, gyro_faults=sc.gyro_faults,
            servo_faults=sc.servo_faults, bus_off=sc.bus_off,
            fin_cmd_timeout_s=sc.sim.fin_cmd_timeout_s,
            not_answering_after_misses=sc.sim.not_answering_after_misses,
            startup_timeout_s=sc.sim.startup_timeout_s, computational_delay_s=sc.sim.computational_delay_s,
            sched_fifo_priority=sc.sim.sched_fifo_priority)
    if args.set:
        from flightsw.base.schema import merged
        airframe_overrides = merged(airframe_overrides, parse_sets(args.set))
    changes = {"time_mode": args.time_mode, "duration_s": args.duration, "dispersion_case": args.case,
               "gyro_noise_std_rad_s": args.gyro_noise_std, "gyro_bias_rad_s": args.gyro_bias,
               "seed": args.seed, "fin_cmd_timeout_s": args.fin_cmd_timeout,
               "computational_delay_s": args.computational_delay, "startup_timeout_s": args.startup_timeout,
               "sched_fifo_priority": args.sched_fifo}
    for key, value in changes.items():
        if value is not None:
            setattr(opts, key, value)
    if args.dropout:
        windows = []
        for item in args.dropout:
            try:
                a, b = (float(x) for x in item.split(":"))
            except ValueError:
                raise ConfigError(f"--dropout {item!r}: expected START:END in seconds") from None
            windows.append((a, b))
        opts.gyro_dropout_s = tuple(windows)
    if args.no_wait_for_fcc:
        opts.wait_for_fcc = False
    if args.gyro_ber is not None:
        if opts.gyro_faults is None:
            raise ConfigError("--gyro-ber: the scenario has no [faults.gyro] window")
        if not 0.0 <= args.gyro_ber <= 0.5:
            raise ConfigError(f"--gyro-ber must be in [0, 0.5], got {args.gyro_ber}")
        import dataclasses
        opts.gyro_faults = dataclasses.replace(opts.gyro_faults, bit_error_rate=args.gyro_ber)
    opts.check()
    from sim.dispersion import case_fractions
    try:
        case_fractions(opts.dispersion_case)
    except ValueError as exc:
        raise ConfigError(f"--case: {exc}") from None
    cfg = load_airframe(args.config, airframe_overrides or None)
    return cfg, opts


class _ProgressOutput:
    """Progress to a file descriptor ('T DURATION' lines, then 'end') or as a line on a tty."""

    def __init__(self, fd: int | None) -> None:
        self._stream = os.fdopen(fd, "w", buffering=1) if fd is not None else None
        self._tty = self._stream is None and sys.stderr.isatty()

    def enabled(self) -> bool:
        return self._stream is not None or self._tty

    def _write(self, text: str) -> None:
        try:
            self._stream.write(text)
        except (BrokenPipeError, OSError, ValueError):
            pass

    def __call__(self, t_s: float, duration_s: float | None) -> None:
        if self._stream is not None:
            self._write(f"{t_s:.3f} {duration_s if duration_s is not None else 'inf'}\n")
        elif self._tty:
            total = f"/{duration_s:.1f}" if duration_s else ""
            print(f"\rhil sim: t = {t_s:.1f}{total} s", end="", file=sys.stderr, flush=True)

    def end(self) -> None:
        """The simulated flight is over (the trace is written next)."""
        if self._stream is not None:
            self._write("end\n")
        elif self._tty:
            print(file=sys.stderr)


def main(args: argparse.Namespace) -> int:
    """``hil sim``: fly until the duration or a signal, then write the trace and the summary.

    Parameters
    ----------
    args : argparse.Namespace
        ``hil sim``'s parsed arguments (`add_arguments`).

    Returns
    -------
    int
        0; 2 on a config error; 3 when the bus or socket would not open; 4 when the flight
        software was not heard within ``--startup-timeout`` (`StartupTimeout`).
    """
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s hil-sim %(levelname)s %(message)s", stream=sys.stderr)
    try:
        cfg, opts = options_from_args(args)
    except ConfigError as exc:
        print(f"hil sim: config error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    try:
        frames, link_name = SIM_TRANSPORTS[args.transport](args, cfg)
    except FlightSwError as exc:  # bad options exit 2, a bus or socket that would not open 3
        print(f"hil sim: {exc}", file=sys.stderr)
        return exc.exit_status
    progress = _ProgressOutput(args.progress_fd)
    try:
        node = SimNode(cfg, opts, frames, progress=progress if progress.enabled() else None)
    except ConfigError as exc:
        frames.shutdown()
        print(f"hil sim: config error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT

    def on_signal(signum, frame):  # only sets a flag
        node.request_stop()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    if opts.sched_fifo_priority:
        from flightsw.timing.realtime import apply_realtime
        apply_realtime(opts.sched_fifo_priority, None, False)  # logs what it got; a refusal is no error
    _log.info("%s, case %s, T_s %g s, physics step %g s, T_d in the plant %g s, %s",
              opts.time_mode, opts.dispersion_case, node.sample_time_s, node.physics_step_s,
              node.command_delay_s, link_name)
    status = EXIT_OK
    try:
        node.run()
    except StartupTimeout as exc:
        _log.error("%s", exc)
        status = exc.exit_status
    finally:
        progress.end()
        frames.shutdown()
        summary = node.summary()
        if args.trace:
            node.save_trace(args.trace)
        if args.summary_json:
            with open(args.summary_json, "w") as fh:
                json.dump(summary, fh, indent=1, default=str)
    rtf = summary["real_time_factor"]
    _log.info("simulated %.2f s in %.2f s (x%s real time); samples %d sent, %d dropped, %d answered, "
              "%d missed, %d late; rx %s",
              summary["sim_time_s"], summary["loop_wall_s"], f"{rtf:.1f}" if rtf else "-",
              summary["samples_sent"], summary["samples_dropped"], summary["answered"],
              summary["missed_cycles"], summary["late_answers"], json.dumps(summary["can"]))
    return status
