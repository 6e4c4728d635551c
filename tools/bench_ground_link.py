"""Benchmark what the MAVLink ground link costs the 100 Hz flight software.

Builds the real flight software (flightsw.app.topology) in this process on
python-can's virtual bus, with a gyro playing one good sample before every
control cycle, so the loop flies in active control, and runs the executive in
alternating phases, ground link on / off (ABAB..., ``--pairs`` of each, so a
drift in machine load falls on both), in one run per scenario and placement
of the link (``[mavlink].process``: ``separate``, the ground-link process fed
from shared memory; ``inline``, the link in the telemetry group; off in the
separate case also stops the ground-link process, SIGSTOP, so nothing of the
link runs):

- ``gcs``: a pymavlink ground station process listens, sends its HEARTBEAT
  and a TIMESYNC request every second and reads one parameter every 2 s;
- ``dead``: nobody listens on the ground port;
- ``flood``: a process sends random bytes and truncated packets to the FCC's
  port as fast as it can;
- ``serial``: the link is a pseudo-terminal whose other end is never read,
  its buffer filled up before the run, so every write finds it full.

For every phase the table gives the control group's period error (release
lateness on the absolute 10 ms grid: what a slow ground link would move), the
control group's execution time, the telemetry group's task (the ground link
or its snapshot; with it off the group runs empty) and the busiest cycle
(control + telemetry in the same cycle). The summary lines give what the
link adds to the busiest cycle two ways (see `verdict`) against the 100 us
budget, and the period-error p99 on vs off with the spread between phases of
the same kind (the noise).

Example::

    python tools/bench_ground_link.py                   # all scenarios, both placements, ~2 min
    python tools/bench_ground_link.py --scenario gcs --process separate --pairs 6 --phase-s 3
"""

from __future__ import annotations

import argparse
import logging
import os
import random
import signal
import statistics
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from flightsw.app.config import load_flight  # noqa: E402
from flightsw.app.topology import build_flight_software  # noqa: E402
from flightsw.devices.can_codec import GYRO_PITCH_RATE_ID  # noqa: E402
from flightsw.devices.can_icd import CODEC  # noqa: E402
from flightsw.ground.placement import PLACEMENTS  # noqa: E402
from flightsw.timing.realtime import apply_realtime  # noqa: E402
from flightsw.timing.stats import percentile_sorted  # noqa: E402

BUDGET_US = 100.0
SCENARIOS = ("gcs", "dead", "flood", "serial")

GROUND_STATION = textwrap.dedent(
    """
    import os, socket, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", int(sys.argv[1])))
    sock.settimeout(0.1)
    peer = None
    class Out:
        def write(self, data):
            if peer is not None:
                sock.sendto(data, peer)
    mav = mavlink.MAVLink(Out(), 255, 190)
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    received = 0
    next_ask = time.monotonic()
    asked = 0
    end = time.monotonic() + float(sys.argv[2])
    while time.monotonic() < end:
        try:
            data, peer = sock.recvfrom(65536)
            received += len(parser.parse_buffer(data) or [])
        except socket.timeout:
            pass
        if time.monotonic() >= next_ask:
            next_ask += 1.0
            asked += 1
            mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            mav.timesync_send(0, time.monotonic_ns())
            if asked % 2:
                mav.param_request_read_send(1, 1, b"DMPFC_TR_S", -1)
    print(received, flush=True)
    """
)

FLOODER = textwrap.dedent(
    """
    import os, random, socket, sys, time
    os.environ["MAVLINK20"] = "1"
    from pymavlink.dialects.v20 import common as mavlink
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    dest = ("127.0.0.1", int(sys.argv[1]))
    rng = random.Random(1)
    mav = mavlink.MAVLink(None, 255, 190)
    packet = mav.param_request_read_encode(1, 1, b"DMPFC_H", -1).pack(mav)
    end = time.monotonic() + float(sys.argv[2])
    sent = 0
    while time.monotonic() < end:
        sock.sendto(rng.randbytes(rng.randint(1, 600)), dest)
        sock.sendto(packet[:rng.randint(1, len(packet) - 1)], dest)
        sent += 2
        if sent % 64 == 0:
            time.sleep(0.001)  # leave the other core some air
    print(sent, flush=True)
    """
)


class GyroFeeder:
    """One good GYRO_PITCH_RATE frame on the virtual bus before each control cycle."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.msg = can.Message(arbitration_id=GYRO_PITCH_RATE_ID, is_extended_id=False, dlc=8)
        self.seq = 0

    def __call__(self, info) -> None:
        self.msg.data = CODEC.encode_gyro_pitch_rate(0.0, self.seq)
        self.seq = (self.seq + 1) & 0xFF
        self.bus.send(self.msg)

    def close(self) -> None:
        self.bus.shutdown()


class Switch:
    """The telemetry group's task: the ground link, or nothing."""

    def __init__(self, ground) -> None:
        self.ground = ground
        self.on = True

    def __call__(self, info) -> None:
        if self.on:
            self.ground(info)


def _helper(script: str, *args) -> subprocess.Popen:
    """A helper process at normal priority (a SCHED_FIFO child would starve the machine)."""
    def normal_priority():
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return subprocess.Popen([sys.executable, "-c", script, *map(str, args)],
                            stdout=subprocess.PIPE, text=True, preexec_fn=normal_priority)


def _free_port() -> int:
    import socket
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _summary_us(values_ns) -> dict:
    v = sorted(values_ns)
    if not v:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    return {"p50": percentile_sorted(v, 50) / 1e3, "p99": percentile_sorted(v, 99) / 1e3,
            "max": v[-1] / 1e3}


def run_scenario(name: str, pairs: int, phase_s: float, process: str) -> list[dict]:
    """ABAB phases of one scenario with the ground link in ``process``; one row per phase."""
    separate = process == "separate"
    helpers = []
    master = None
    channel = f"bench-gl-{name}-{os.getpid()}"
    if name == "serial":
        master, slave = os.openpty()
        url = os.ttyname(slave)
    else:
        port = _free_port()
        url = f"udpout:127.0.0.1:{port}"
        if name == "gcs":
            helpers.append(_helper(GROUND_STATION, port, 2 * pairs * phase_s + 5))
    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": channel},
                                 "log": {"path": ""}, "mavlink": {"process": process}})
    fs = build_flight_software(cfg, ground_url=url)
    if name == "serial":
        fill = os.open(url, os.O_WRONLY | os.O_NONBLOCK | os.O_NOCTTY)
        try:
            while True:
                os.write(fill, bytes(1024))
        except BlockingIOError:
            pass
        os.close(fill)
        os.close(slave)
    ground = fs.ground_link
    if name == "flood":
        fcc_port = ground.local_port if separate else ground.transport.sock.getsockname()[1]
        helpers.append(_helper(FLOODER, fcc_port, 2 * pairs * phase_s + 5))
    feeder = GyroFeeder(channel)
    control, telemetry = fs.executive.groups[0], fs.executive.groups[1]
    control.tasks = (feeder, *control.tasks)
    control._task_names = ("gyro feeder", *control._task_names)
    switch = Switch(ground)
    telemetry.tasks = (switch,)
    time.sleep(1.0)  # helpers up
    fs.executive.run(duration_s=1.0)  # warm-up: boot, arm, active control
    rows = []
    try:
        for k in range(2 * pairs):
            switch.on = k % 2 == 0
            if separate:  # off: the ground-link process is stopped too, nothing of the link runs
                os.kill(ground.pid, signal.SIGCONT if switch.on else signal.SIGSTOP)
            for group in fs.executive.groups:
                group.period_error.reset()
                group.exec_time.reset()
            fs.executive.run(duration_s=phase_s)
            c_exec = list(control.exec_time.window_ns())
            t_exec = list(telemetry.exec_time.window_ns())
            # Telemetry runs on the odd ticks of a run (phase 1 of divisor 2).
            busiest = [c + t for c, t in zip(c_exec[1::2], t_exec)]
            rows.append({"scenario": name, "process": process, "on": switch.on, "cycles": control.exec_time.count,
                         "mode": fs.loop.mode_state.mode.name,
                         "perr": _summary_us(control.period_error.window_ns()),
                         "ctl": _summary_us(c_exec), "gl": _summary_us(t_exec),
                         "busiest": _summary_us(busiest), "overruns": control.overruns})
    finally:
        if separate:
            os.kill(ground.pid, signal.SIGCONT)
        counters = ground.counters()
        feeder.close()
        fs.close()
        if master is not None:
            os.close(master)
        for h in helpers:
            h.terminate()
            h.wait()
    rows[-1]["counters"] = counters
    return rows


def drain_rates(repeats: int, backlog: int) -> list[dict]:
    """How fast the ground link clears a full receive buffer of garbage (one core).

    The link's own `GroundLink.drain`, as the ground-link process calls it, on
    a backlog of ``backlog`` datagrams queued while nobody read (random 1-600
    bytes and truncated packets, as in the field report), from the station's
    address (parsed and rejected) and, once flooded, from another address
    (dropped unread). The reference in the same run: a bare ``recvfrom`` loop
    emptying the same backlog, the floor of any reader in Python.
    """
    import socket
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink.dialects.v20 import common as mavlink
    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind(("127.0.0.1", 0))
    stranger = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": f"drain{os.getpid()}"},
                                 "log": {"path": ""},
                                 "mavlink": {"process": "inline", "rx_buffer_bytes": 16 << 20}})
    fs = build_flight_software(cfg, ground_url=f"udpout:127.0.0.1:{station.getsockname()[1]}")
    link = fs.ground_link
    sock = link.transport.sock
    dest = sock.getsockname()
    rng = random.Random(2)
    mav = mavlink.MAVLink(None, 255, 190)
    packet = mav.param_request_read_encode(1, 1, b"DMPFC_H", -1).pack(mav)
    pool = [rng.randbytes(rng.randint(1, 600)) if k % 2 else packet[:rng.randint(1, len(packet) - 1)]
            for k in range(1024)]

    def fill(sender) -> None:
        for k in range(backlog):
            sender.sendto(pool[k % len(pool)], dest)

    def bare() -> float:
        fill(station)
        t0 = time.perf_counter_ns()
        try:
            while True:
                sock.recvfrom(2048)
        except BlockingIOError:
            pass
        return backlog / ((time.perf_counter_ns() - t0) / 1e9)

    def by_link(sender) -> float:
        fill(sender)
        before = link.rx_bad_datagrams + link.flood.dropped
        t0 = time.perf_counter_ns()
        link.drain(10**9)
        dt = time.perf_counter_ns() - t0
        try:
            sock.recvfrom(2048, socket.MSG_PEEK)
            raise RuntimeError("the drain left datagrams in the buffer")
        except BlockingIOError:
            pass
        rejected = link.rx_bad_datagrams + link.flood.dropped - before
        if rejected < 0.99 * backlog:  # the kernel dropped them: the buffer was too small
            raise RuntimeError(f"{rejected} of {backlog} datagrams reached the link")
        return rejected / (dt / 1e9)

    rows = []
    try:
        for name, sender in (("station", station), ("stranger", stranger)):
            link_rates, bare_rates = [], []
            for _ in range(repeats):  # interleaved, so a drift in load falls on both
                bare_rates.append(bare())
                link_rates.append(by_link(sender))
            rows.append({"source": name, "flooded": link.flood.active,
                         "link": statistics.median(link_rates), "bare": statistics.median(bare_rates),
                         "link_min": min(link_rates)})
    finally:
        fs.close()
        station.close()
        stranger.close()
    return rows


def format_drain(rows: list[dict], backlog: int) -> str:
    head = (f"{'garbage from':<12} {'handled as':<22} {'link drain /s':>13} {'(worst)':>9} "
            f"{'bare recvfrom /s':>16} {'link / bare':>11}")
    lines = [f"Draining a backlog of {backlog} garbage datagrams (one core; medians):", head,
             "-" * len(head)]
    for r in rows:
        how = "parsed, rejected" if r["source"] == "station" else "flooded: dropped unread"
        lines.append(f"{r['source']:<12} {how:<22} {r['link']:>13,.0f} {r['link_min']:>9,.0f} "
                     f"{r['bare']:>16,.0f} {r['link'] / r['bare']:>11.2f}")
    return "\n".join(lines)


def format_rows(rows: list[dict]) -> str:
    head = (f"{'scenario':<8} {'process':<8} {'link':<4} {'cycles':>6} {'mode':<8} "
            f"{'perr p50':>8} {'p99':>7} {'max':>7}  {'ctl p50':>7} {'p99':>7}  "
            f"{'task p50':>8} {'p99':>7} {'max':>7}  {'busiest p50':>11} {'p99':>7}")
    lines = [head, "-" * len(head)]
    for r in rows:
        gl, bz = r["gl"], r["busiest"]
        lines.append(f"{r['scenario']:<8} {r['process']:<8} {'on' if r['on'] else 'off':<4} "
                     f"{r['cycles']:>6} {r['mode']:<8} {r['perr']['p50']:>8.1f} "
                     f"{r['perr']['p99']:>7.1f} {r['perr']['max']:>7.1f}  {r['ctl']['p50']:>7.1f} "
                     f"{r['ctl']['p99']:>7.1f}  {gl['p50']:>8.1f} {gl['p99']:>7.1f} {gl['max']:>7.1f}  "
                     f"{bz['p50']:>11.1f} {bz['p99']:>7.1f}")
    return "\n".join(lines)


def verdict(rows: list[dict]) -> str:
    """Per scenario and process: what the link adds to the busiest cycle, two ways.

    - task: the telemetry group's own p99 with the link on, less the empty group's;
    - busiest: the p99 of (control + telemetry) in the cycles they share, on
      less off (means over the phases): this also holds what a separate
      ground-link process costs the control task through shared caches.
    The budget is met when both are under it.
    """
    out = []
    for key in dict.fromkeys((r["scenario"], r["process"]) for r in rows):
        on = [r for r in rows if (r["scenario"], r["process"]) == key and r["on"]]
        off = [r for r in rows if (r["scenario"], r["process"]) == key and not r["on"]]
        task_added = max(r["gl"]["p99"] for r in on) - max(r["gl"]["p99"] for r in off)
        busiest_added = (statistics.mean(r["busiest"]["p99"] for r in on)
                         - statistics.mean(r["busiest"]["p99"] for r in off))
        ok = max(task_added, busiest_added) < BUDGET_US
        p_on = [r["perr"]["p99"] for r in on]
        p_off = [r["perr"]["p99"] for r in off]
        noise = max(max(p_on) - min(p_on), max(p_off) - min(p_off))
        diff = statistics.mean(p_on) - statistics.mean(p_off)
        out.append(f"{key[0]:<8} {key[1]:<8} adds to the busiest cycle (p99): task {task_added:5.1f} us, "
                   f"busiest on-off {busiest_added:+6.1f} us; budget {BUDGET_US:.0f} us: "
                   f"{'PASS' if ok else 'FAIL'}. Control period error p99 on "
                   f"{statistics.mean(p_on):.1f} vs off {statistics.mean(p_off):.1f} us: "
                   f"{diff:+.1f} us, phase-to-phase noise {noise:.1f} us "
                   f"({'within noise' if abs(diff) <= max(noise, 1.0) else 'OUTSIDE noise'}); "
                   f"overruns {sum(r['overruns'] for r in on + off)}")
        counters = next((r["counters"] for r in on + off if "counters" in r), None)
        if counters:
            out.append(f"{'':<17} link counters: "
                       + ", ".join(f"{k} {v}" for k, v in counters.items() if v))
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", choices=SCENARIOS + ("all",), default="all")
    p.add_argument("--pairs", type=int, default=3, help="on/off phase pairs per scenario (default 3)")
    p.add_argument("--phase-s", type=float, default=2.0, help="seconds per phase (default 2)")
    p.add_argument("--process", choices=(*PLACEMENTS, "both"), default="both",
                   help="where the ground link runs ([mavlink].process); both: one after the other")
    p.add_argument("--cpu", type=int, action="append",
                   help="pin the flight software to this CPU ([realtime].cpu_affinity; repeatable); "
                        "the ground-link process then keeps to the others")
    p.add_argument("--priority", type=int, default=80,
                   help="SCHED_FIFO priority as configs/flight.toml (0: stay SCHED_OTHER)")
    p.add_argument("--drain", action="store_true",
                   help="only the drain rate of a full receive buffer of garbage (a few seconds)")
    p.add_argument("--backlog", type=int, default=3000, help="datagrams per drain (default 3000)")
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.ERROR)
    print(format_drain(drain_rates(15, args.backlog), args.backlog))
    print()
    if args.drain:
        return 0
    print("; ".join(apply_realtime(args.priority or None, args.cpu, True)))
    random.seed(0)
    names = SCENARIOS if args.scenario == "all" else (args.scenario,)
    rows = []
    processes = tuple(PLACEMENTS) if args.process == "both" else (args.process,)
    for name in names:
        for process in processes:
            print(f"{name} / {process} ...", file=sys.stderr, flush=True)
            rows += run_scenario(name, args.pairs, args.phase_s, process)
    print(format_rows([{k: v for k, v in r.items() if k != "counters"} for r in rows]))
    print()
    print(verdict(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
