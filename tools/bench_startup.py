#!/usr/bin/env python3
"""Benchmark: how fast `flightsw run` flies after an exec, and how much memory it holds.

For each configuration (lock_memory on and off) and each of ``--runs`` runs it
starts `flightsw run` on a real bus while this process plays the gyro at
100 Hz from the moment of the exec, and measures:

* exec -> boot complete: the FCC's first NODE_STATUS on the bus (the health
  group's first run, once the executive cycles);
* exec -> first FIN_CMD on the bus;
* VmRSS and VmLck of the flight process (and of its ground-link process, with
  ``--ground``), read from /proc 0.5 s after the first FIN_CMD;

each with lock_memory on and off and the design cache filled by ``flightsw
design --write`` (as on a flight computer), and, with lock_memory on, with an
empty cache (a first boot: the design comes from a designer process).

References measured in the same run, same interpreter: exec -> exit and VmRSS
of ``python -c pass`` and of ``python -c "import numpy"``. The table gives the
median, p90 and max, and each median's ratio to both references.

Runs inside a private network namespace (it re-executes itself in one unless
vcan0 exists), as the ICD's network rule requires for udp_multicast.

With ``--restart`` it also kills a flying `flightsw run` (SIGKILL) and starts
it again at once, as systemd's ``Restart=always`` would, and measures kill ->
first FIN_CMD of the new process, kill -> its first non-neutral FIN_CMD, and
how many neutral commands came first (it must not fly before the gyro stream
is good again).

    python tools/bench_startup.py [--runs 5] [--ground] [--restart]
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

import can  # noqa: E402

from flightsw.devices.can_bus import choose_default_bus, open_bus, vcan_available  # noqa: E402
from flightsw.devices.can_codec import FIN_CMD_ID, GYRO_PITCH_RATE_ID, node_status_id  # noqa: E402
from flightsw.devices.can_icd import CODEC  # noqa: E402
from flightsw.devices.link import NodeId  # noqa: E402

_STATUS_FIELDS = ("VmRSS", "VmLck")
PASS, NUMPY = "python -c pass", "python -c 'import numpy'"
#: Whether this tree has the designer (flightsw.app.designer); before it, every boot designs in-process.
DESIGNER = (REPO / "flightsw" / "app" / "designer.py").is_file()


def proc_status_mib(pid: int) -> dict[str, float]:
    """VmRSS and VmLck of a process, MiB (nan when it is gone)."""
    out = dict.fromkeys(_STATUS_FIELDS, float("nan"))
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return out
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key in out:
            out[key] = int(value.split()[0]) / 1024.0
    return out


def children(pid: int, module: str) -> list[int]:
    """Direct children of a process running ``python -m module`` (the ground-link process of `flightsw run`)."""
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    out = []
    for child in text.split():
        try:
            if module.encode() in Path(f"/proc/{child}/cmdline").read_bytes():
                out.append(int(child))
        except OSError:
            pass
    return out


def reference(code: str) -> tuple[float, float]:
    """exec -> exit (s) and VmRSS at the end (MiB) of ``python -c code``."""
    probe = code + "; import pathlib; print([l for l in pathlib.Path('/proc/self/status').read_text()" \
                   ".splitlines() if l.startswith('VmRSS')][0].split()[1])"
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return time.perf_counter() - t0, int(out.stdout.split()[-1]) / 1024.0


def one_run(bus, iface: str, channel: str, port: int | None, lock: bool, ground: bool, tmp: Path,
            cache: Path) -> dict:
    args = [sys.executable, "-m", "flightsw", "run", "--can-interface", iface, "--can-channel", channel,
            "--clock", "gyro", "--log", str(tmp / "f.log"),
            "--set", f"realtime.lock_memory={'true' if lock else 'false'}", "--set", "realtime.sched_fifo_priority=0"]
    if port:
        args += ["--set", f"bus.udp_port={port}"]
    if ground:
        args += ["--set", "mavlink.ground_url=\"udpout:127.0.0.1:14599\""]
    status_id = node_status_id(NodeId.FCC)
    while bus.recv(0.0) is not None:
        pass
    t0 = time.perf_counter()
    proc = subprocess.Popen(args, cwd=tmp, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, env={**os.environ, "FLIGHTSW_DESIGN_CACHE": str(cache)})
    boot = first_fin = None
    k = 0
    next_send = time.perf_counter()
    try:
        while time.perf_counter() - t0 < 30.0 and first_fin is None:
            now = time.perf_counter()
            if now >= next_send:
                data = CODEC.encode_gyro_pitch_rate(0.0, k & 0xFF)
                bus.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, data=data, is_extended_id=False))
                k += 1
                next_send += 0.01
            msg = bus.recv(max(0.0, next_send - time.perf_counter()))
            if msg is None:
                continue
            t = time.perf_counter() - t0
            if msg.arbitration_id == status_id and boot is None:
                boot = t
            elif msg.arbitration_id == FIN_CMD_ID:
                first_fin = t
            if proc.poll() is not None:
                break
        end = time.perf_counter() + 0.5  # keep the gyro going while memory settles
        while time.perf_counter() < end:
            data = CODEC.encode_gyro_pitch_rate(0.0, k & 0xFF)
            bus.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, data=data, is_extended_id=False))
            k += 1
            time.sleep(0.01)
        mem = proc_status_mib(proc.pid)
        kids = children(proc.pid, "flightsw.ground.process")
        ground_mem = proc_status_mib(kids[0]) if kids else dict.fromkeys(_STATUS_FIELDS, float("nan"))
    finally:
        proc.terminate()
        _, err = proc.communicate(timeout=30)
    if first_fin is None:
        raise RuntimeError(f"no FIN_CMD from flightsw run: {err[-2000:]}")
    return {"boot_s": boot if boot is not None else float("nan"), "first_fin_s": first_fin,
            "rss_mib": mem["VmRSS"], "lck_mib": mem["VmLck"],
            "ground_rss_mib": ground_mem["VmRSS"], "ground_lck_mib": ground_mem["VmLck"]}


def restart_run(bus, iface: str, channel: str, tmp: Path, cache: Path) -> dict:
    """SIGKILL a flying `flightsw run` and start it again at once (systemd ``Restart=always``,
    ``RestartSec=0``): kill -> first FIN_CMD of the new process, and what it commands first."""
    args = [sys.executable, "-m", "flightsw", "run", "--can-interface", iface, "--can-channel", channel,
            "--clock", "gyro", "--log", "", "--set", "realtime.sched_fifo_priority=0"]
    env = {**os.environ, "FLIGHTSW_DESIGN_CACHE": str(cache)}
    k = [0]

    def gyro() -> None:  # a live gyro at rest, 100 Hz
        data = CODEC.encode_gyro_pitch_rate(1e-4 * ((k[0] % 4) - 1.5), k[0] & 0xFF)
        bus.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, data=data, is_extended_id=False))
        k[0] += 1

    def fly_until(pred, limit_s: float) -> list:
        """Play the gyro; collect FIN_CMDs (time, fins) until pred(list) or the limit."""
        got: list = []
        t0 = time.perf_counter()
        nxt = t0
        while time.perf_counter() - t0 < limit_s and not pred(got):
            if time.perf_counter() >= nxt:
                gyro()
                nxt += 0.01
            msg = bus.recv(max(0.0, nxt - time.perf_counter()))
            if msg is not None and msg.arbitration_id == FIN_CMD_ID:
                got.append((time.perf_counter(), CODEC.decode_fin_frame(msg.data).fins_rad))
        return got

    first = subprocess.Popen(args, cwd=tmp, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, env=env)
    # flying: commands that are not neutral (the reference schedule's step, auto-arm)
    fly_until(lambda got: len(got) > 300, 30.0)
    first.kill()
    t_kill = time.perf_counter()
    first.wait()
    second = subprocess.Popen(args, cwd=tmp, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                              stderr=subprocess.DEVNULL, env=env)
    try:
        got = fly_until(lambda got: any(any(f != 0.0 for f in fins) for _, fins in got), 30.0)
    finally:
        second.terminate()
        second.wait(30)
    if not got:
        raise RuntimeError("no FIN_CMD after the restart")
    neutral = 0
    for _, fins in got:
        if any(f != 0.0 for f in fins):
            break
        neutral += 1
    return {"kill_to_first_fin_s": got[0][0] - t_kill, "neutral_commands_first": neutral,
            "kill_to_control_s": got[neutral][0] - t_kill if neutral < len(got) else float("nan")}


def _p(values: list[float], q: float) -> float:
    vals = sorted(v for v in values if v == v)
    if not vals:
        return float("nan")
    i = min(len(vals) - 1, max(0, round(q / 100 * (len(vals) - 1))))
    return vals[i]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", type=int, default=5, help="runs per configuration (default 5)")
    ap.add_argument("--ground", action="store_true", help="with a ground link (UDP to loopback): its process too")
    ap.add_argument("--restart", action="store_true",
                    help="also: SIGKILL a flying process and restart it at once, as systemd would")
    args = ap.parse_args()
    if not vcan_available() and os.environ.get("DMPFC_PRIVATE_NETNS") != "1":
        from hil.netns import reexec_in_private_netns
        reexec_in_private_netns()
    iface, channel, _ = choose_default_bus()
    port = None
    bus = open_bus(iface, channel)
    refs: dict[str, list[tuple[float, float]]] = {PASS: [], NUMPY: []}
    rows: dict[str, list[dict]] = {"lock_memory on": [], "lock_memory off": [], "no cached design": []}
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        warm = tmp / "cache"
        if DESIGNER:  # the design cache as `flightsw design --write` leaves it on a flight computer
            subprocess.run([sys.executable, "-m", "flightsw", "design", "--write", "--cache", str(warm)],
                           check=True, stdout=subprocess.DEVNULL)
        for i in range(args.runs):  # interleaved, so that a slow spell of the host hits every column
            refs[PASS].append(reference("pass"))
            refs[NUMPY].append(reference("import numpy"))
            for name, lock in (("lock_memory on", True), ("lock_memory off", False)):
                rows[name].append(one_run(bus, iface, channel, port, lock, args.ground, tmp, warm))
            # a first boot: an empty cache, so the design comes from a designer process
            rows["no cached design"].append(one_run(bus, iface, channel, port, True, args.ground, tmp,
                                                    tmp / f"empty-{i}"))
        restarts = [restart_run(bus, iface, channel, tmp, warm) for _ in range(args.runs)] if args.restart else []
    bus.shutdown()
    ref_t = {k: statistics.median(t for t, _ in v) for k, v in refs.items()}
    ref_m = {k: statistics.median(m for _, m in v) for k, v in refs.items()}
    print(f"# flightsw start-up, {platform.node()}, {os.cpu_count()} CPUs, Python {platform.python_version()}, "
          f"bus {iface} {channel}, {args.runs} runs each")
    print(f"{'figure':42s}{'median':>9s}{'p90':>9s}{'max':>9s}{'/ pass':>9s}{'/ numpy':>9s}")
    t_pass, t_np = ref_t[PASS], ref_t[NUMPY]
    m_pass, m_np = ref_m[PASS], ref_m[NUMPY]
    for name, vals in refs.items():
        ts = [t for t, _ in vals]
        ms = [m for _, m in vals]
        print(f"{name + ' exec->exit, s':42s}{statistics.median(ts):9.3f}{_p(ts, 90):9.3f}{max(ts):9.3f}"
              f"{statistics.median(ts) / t_pass:9.2f}{statistics.median(ts) / t_np:9.2f}")
        print(f"{name + ' VmRSS, MiB':42s}{statistics.median(ms):9.1f}{_p(ms, 90):9.1f}{max(ms):9.1f}"
              f"{statistics.median(ms) / m_pass:9.2f}{statistics.median(ms) / m_np:9.2f}")
    figures = (("exec->boot complete, s", "boot_s", t_pass, t_np),
               ("exec->first FIN_CMD, s", "first_fin_s", t_pass, t_np),
               ("VmRSS, MiB", "rss_mib", m_pass, m_np), ("VmLck, MiB", "lck_mib", m_pass, m_np))
    if args.ground:
        figures += (("ground-link VmRSS, MiB", "ground_rss_mib", m_pass, m_np),)
    for name, runs in rows.items():
        for label, key, r_pass, r_np in figures:
            vals = [r[key] for r in runs]
            med = statistics.median(vals)
            print(f"{name + ': ' + label:42s}{med:9.3f}{_p(vals, 90):9.3f}{max(vals):9.3f}"
                  f"{med / r_pass:9.2f}{med / r_np:9.2f}")
    if restarts:
        print("restart after SIGKILL (lock_memory on, cached design; the gyro plays on):")
        for label, key in (("kill->first FIN_CMD, s", "kill_to_first_fin_s"),
                           ("kill->first non-neutral FIN_CMD, s", "kill_to_control_s"),
                           ("neutral FIN_CMDs before control", "neutral_commands_first")):
            vals = [float(r[key]) for r in restarts]
            med = statistics.median(vals)
            print(f"{'  ' + label:42s}{med:9.3f}{_p(vals, 90):9.3f}{max(vals):9.3f}"
                  + (f"{med / t_pass:9.2f}{med / t_np:9.2f}" if key != "neutral_commands_first" else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
