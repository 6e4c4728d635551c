#!/usr/bin/env python3
"""Benchmark: MAVProxy's parameter fetch against ``flightsw run``, first contact to full list.

Two orders of starting, as users start them:

- ``gcs-first``: MAVProxy listens, then the vehicle boots (the list the link
  sends once at start reaches it with the first contact);
- ``vehicle-first``: the vehicle runs, MAVProxy connects later (its own 1 Hz
  fetch asks, at a phase the vehicle cannot see; the list follows its request).

Each connect's times come from MAVProxy's own telemetry log (the vehicle's
first HEARTBEAT received, MAVProxy's first FTP/PARAM_REQUEST_LIST sent, the
last parameter received). Prints one table per order: median, p90 and worst
of contact -> full list and of request -> full list, and how many were under
1 s. Needs ``mavproxy.py`` (tools/bootstrap.sh installs it); a virtual CAN bus
in the flight process, so no namespace is needed.

    tools/bench_param_fetch.py --connects 10
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _flightsw(port: int, name: str, cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual", "--can-channel", name, "--log", "",
         "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "120"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=cwd)


def _mavproxy(exe: str, port: int, home: Path) -> subprocess.Popen:
    env = {**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen([exe, "--master", f"udpin:127.0.0.1:{port}", f"--state-basedir={home}", "--nodtr"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            env=env, cwd=home)


def _wait_line(proc: subprocess.Popen, pattern: str, timeout_s: float) -> None:
    end = time.monotonic() + timeout_s
    assert proc.stdout is not None
    while time.monotonic() < end:
        line = proc.stdout.readline()
        if not line:
            raise RuntimeError(f"MAVProxy ended before {pattern!r}")
        if re.search(pattern, line):
            return
    raise TimeoutError(pattern)


def _close(proc: subprocess.Popen) -> None:
    if proc.stdin is not None and not proc.stdin.closed:
        proc.stdin.close()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def _times(tlog: Path, count: int) -> tuple[float, float | None]:
    """(contact -> full list, request -> full list or None) from MAVProxy's telemetry log, s."""
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(tlog))
    contact = request = full = None
    seen: set[int] = set()
    while (m := log.recv_match()) is not None:
        t, kind, ours = m._timestamp, m.get_type(), m.get_srcSystem() == 1
        if kind == "HEARTBEAT" and ours and contact is None:
            contact = t
        elif kind in ("FILE_TRANSFER_PROTOCOL", "PARAM_REQUEST_LIST") and not ours:
            if contact is not None and request is None:
                request = t
        elif kind == "PARAM_VALUE" and ours and full is None:
            seen.add(m.param_index)
            if len(seen) == count:
                full = t
    if contact is None or full is None:
        raise RuntimeError(f"{tlog}: no contact or no full list")
    return full - contact, (full - request if request is not None and request < full else None)


def _connect(exe: str, order: str, work: Path, k: int, count: int) -> tuple[float, float | None]:
    home = work / f"{order}-{k}"
    home.mkdir()
    port = _free_udp_port()
    fcc = mp = None
    try:
        if order == "vehicle-first":
            fcc = _flightsw(port, f"bench-{os.getpid()}-{k}", home)
            time.sleep(3.0)  # the vehicle is up and streaming
        mp = _mavproxy(exe, port, home)
        _wait_line(mp, "Waiting for heartbeat", 30)
        mp.stdin.write("set flushlogs True\n")  # type: ignore[union-attr]
        mp.stdin.flush()  # type: ignore[union-attr]
        if order == "gcs-first":
            fcc = _flightsw(port, f"bench-{os.getpid()}-{k}", home)
        _wait_line(mp, rf"Received {count} parameters", 60)
        time.sleep(0.5)  # its telemetry log reaches the disk
    finally:
        if mp is not None:
            _close(mp)
        if fcc is not None:
            fcc.send_signal(signal.SIGTERM)
            try:
                fcc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                fcc.kill()
    return _times(home / "mav.tlog", count)


def _row(values: list[float]) -> str:
    if not values:
        return "| - | - | - |"
    s = sorted(values)
    p90 = s[min(len(s) - 1, round(0.9 * (len(s) - 1)))]
    return f"| {1e3 * statistics.median(s):.0f} | {1e3 * p90:.0f} | {1e3 * s[-1]:.0f} |"


def main(argv: list[str] | None = None) -> int:
    """Run the connects and print the table.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        0, or 3 when MAVProxy is not installed.
    """
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--connects", type=int, default=10, help="connects per order (default 10)")
    p.add_argument("--json", action="store_true", help="also print the raw times as JSON")
    args = p.parse_args(argv)
    beside = Path(sys.executable).with_name("mavproxy.py")
    exe = str(beside) if beside.exists() else shutil.which("mavproxy.py")
    if exe is None:
        print("bench_param_fetch: mavproxy.py is not installed (tools/bootstrap.sh installs it)", file=sys.stderr)
        return 3
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
    from flightsw.ground.params import SPECS

    results: dict[str, list[tuple[float, float | None]]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-param-fetch-") as tmp:
        for order in ("gcs-first", "vehicle-first"):
            results[order] = []
            for k in range(args.connects):
                results[order].append(_connect(exe, order, Path(tmp), k, len(SPECS)))
                print(f"\r{order}: {k + 1}/{args.connects}", end="", file=sys.stderr, flush=True)
            print(file=sys.stderr)
    print(f"MAVProxy param fetch, {len(SPECS)} parameters, {args.connects} connects per order, "
          f"load average {os.getloadavg()[0]:.2f}")
    print("\n| order | measure | median ms | p90 ms | worst ms | under 1 s |\n|---|---|---|---|---|---|")
    for order, rows in results.items():
        total = [r[0] for r in rows]
        asked = [r[1] for r in rows if r[1] is not None]
        print(f"| {order} | contact -> full list {_row(total)} {sum(t < 1.0 for t in total)}/{len(total)} |")
        print(f"| {order} | request -> full list ({len(asked)} asked) {_row(asked)} |")
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
