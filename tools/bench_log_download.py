"""Benchmark MAVLink log download (flightsw.ground.log_download): a 10-minute flight log over UDP and a 57,600-baud pty.

Writes a 10-minute flight log with the log store (flightsw.app.log_store:
60,000 records of the 100 Hz format, 9.4 MB), starts ``flightsw run
--log-dir`` on python-can's virtual bus with the ground link on a loopback
UDP port, then on a pseudo-terminal at 57,600 baud, and downloads it with a
pymavlink station the way MAVProxy does (LOG_REQUEST_LIST, LOG_REQUEST_DATA
to the end, the missing ranges asked again after 0.7 s without data). Over
UDP the whole log is downloaded and checked by sha256; over the pty, where
the budget is what telemetry leaves of 57,600 baud (about 1.6 kB/s of log
data: the whole log would take over an hour and a half), ``--serial-s``
seconds of it, the bytes checked against the file, and the time the whole
log would take is extrapolated.

The table gives, per link: log bytes, seconds (the station's clock, first
to last LOG_DATA), kB/s, and the ATTITUDE and HEARTBEAT rates the station
received meanwhile, counted per second of the vehicle's clock
(ATTITUDE.time_boot_ms), against the configured ones.

Example::

    python tools/bench_log_download.py                 # ~2.5 min
    python tools/bench_log_download.py --serial-s 30 --records 6000
"""

from __future__ import annotations

import argparse
import hashlib
import os
import select
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.app.flight_log import RECORD  # noqa: E402
from flightsw.app.log_store import open_new_log  # noqa: E402

LOG_DATA_BYTES = 90
IDLE_S = 0.7
STREAM_HZ = 10  # [mavlink].stream_rate_hz default: ATTITUDE


def make_log(directory: Path, records: int) -> Path:
    """A flight log of ``records`` 100 Hz cycles, written by the log store."""
    started = time.time() - records / 100 - 3600
    writer, _ = open_new_log(directory, {"started_unix_s": started, "law": "dmpfc"}, keep_newest=100,
                             max_total_bytes=0)
    values = [0.0] * len(RECORD.format.lstrip("<"))
    for k in range(records):
        values[0], values[1], values[2], values[9] = k, k * 0.01, k * 10_000_000, 0.01 * (k % 100)
        writer.write(*[int(v) if c in "qhB" else v for v, c in zip(values, RECORD.format.lstrip("<"))])
    writer.close()
    return writer.path


class Station:
    """A pymavlink station on a UDP socket or a pty master."""

    def __init__(self, fd: int | None = None) -> None:
        self.fd = fd
        self.sock = None
        if fd is None:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
        self.peer = None
        self.mav = mavlink.MAVLink(self, 255, 190)
        self.parser = mavlink.MAVLink(None, 255, 190)
        self.parser.robust_parsing = True

    @property
    def url(self) -> str:
        assert self.sock is not None
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def write(self, data: bytes) -> None:
        if self.fd is not None:
            os.write(self.fd, data)
        else:
            assert self.sock is not None and self.peer is not None
            self.sock.sendto(data, self.peer)

    def poll(self, timeout_s: float) -> list:
        source = self.fd if self.fd is not None else self.sock
        ready, _, _ = select.select([source], [], [], max(timeout_s, 0.0))
        if not ready:
            return []
        if self.fd is not None:
            data = os.read(self.fd, 65536)
        else:
            assert self.sock is not None
            data, self.peer = self.sock.recvfrom(65536)
        return [m for m in self.parser.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def download(st: Station, size: int, limit_s: float) -> dict:
    """Log 1 from offset 0, resumed by re-requests, for at most ``limit_s``; what arrived and when."""
    got: dict[int, bytes] = {}
    attitude: list[int] = []
    heartbeats = 0
    first = last = None
    st.mav.log_request_data_send(1, 1, 1, 0, 0xFFFFFFFF)
    start = time.monotonic()
    quiet_since = start
    have = 0
    gap = 0  # every offset below is in got
    while time.monotonic() - start < limit_s:
        msgs = st.poll(0.1)
        for m in msgs:
            kind = m.get_type()
            if kind == "LOG_DATA":
                now = time.monotonic()
                first = first or now
                last = quiet_since = now
                if m.ofs not in got:
                    have += m.count
                got[m.ofs] = bytes(m.data[:m.count])
            elif kind == "ATTITUDE" and first is not None:
                attitude.append(m.time_boot_ms)
            elif kind == "HEARTBEAT" and first is not None:
                heartbeats += 1
        if have >= size:
            break
        if time.monotonic() - quiet_since > IDLE_S:  # as MAVProxy: ask again for the first gap
            while gap < size and gap in got:
                gap += LOG_DATA_BYTES
            st.mav.log_request_data_send(1, 1, 1, gap, 0xFFFFFFFF)
            quiet_since = time.monotonic()
    st.mav.log_request_end_send(1, 1)
    prefix = bytearray()
    for k in range(0, size, LOG_DATA_BYTES):
        if k not in got:
            break
        prefix += got[k]
    return {"bytes": have, "prefix": bytes(prefix),
            "seconds": (last - first) if first and last else 0.0, "attitude": attitude,
            "heartbeats": heartbeats}


def run_one(kind: str, log_dir: Path, work: Path, limit_s: float) -> dict:
    """``flightsw run`` with the ground link on ``kind`` ("udp" / "serial"), one download."""
    master = slave = -1
    if kind == "udp":
        st = Station()
        url = st.url
    else:
        master, slave = os.openpty()
        st = Station(fd=master)
        url = os.ttyname(slave)
    err = (work / f"{kind}.stderr").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                             "--can-channel", f"bench-logdl-{os.getpid()}", "--log-dir", str(log_dir),
                             "--mavlink", url, "--set", "modes.auto_arm=false", "--set", "mavlink.baud=57600",
                             "--duration", str(int(limit_s) + 120)],
                            stdout=subprocess.DEVNULL, stderr=err, cwd=work)
    try:
        end = time.monotonic() + 30
        size = None
        while size is None and time.monotonic() < end:
            for m in st.poll(0.2):
                if m.get_type() == "HEARTBEAT" and m.custom_mode != 0:
                    st.mav.log_request_list_send(1, 1, 0, 0xFFFF)
                elif m.get_type() == "LOG_ENTRY" and m.id == 1:
                    size = m.size
        if size is None:
            raise SystemExit(f"bench_log_download: no LOG_ENTRY over {kind}; see {err.name}")
        if slave >= 0:
            os.close(slave)
            slave = -1
        result = download(st, size, limit_s)
        result["size"] = size
        return result
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        for fd in (slave, master):
            if fd >= 0:
                os.close(fd)
        if st.sock is not None:
            st.sock.close()


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its table.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0, or 1 when a download's bytes differ from the file.
    """
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--records", type=int, default=60_000, help="100 Hz records of the log (default 60000: 10 min)")
    p.add_argument("--serial-s", type=float, default=60.0, help="seconds of download over the pty (default 60)")
    p.add_argument("--udp-s", type=float, default=180.0, help="most seconds for the UDP download (default 180)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-logdl-") as tmp:
        work = Path(tmp)
        log_dir = work / "logs"
        path = make_log(log_dir, args.records)
        data = path.read_bytes()
        print(f"log: {path.name}, {args.records} records, {len(data)} bytes")
        rows = []
        ok = True
        for kind, limit in (("udp", args.udp_s), ("serial", args.serial_s)):
            r = run_one(kind, log_dir, work, limit)
            whole = r["bytes"] >= r["size"]
            good = (hashlib.sha256(r["prefix"]).digest() == hashlib.sha256(data).digest() if whole
                    else data.startswith(r["prefix"]))
            ok = ok and good
            att = r["attitude"]
            span_s = (att[-1] - att[0]) / 1e3 if len(att) > 1 else 0.0
            rate = r["bytes"] / r["seconds"] / 1e3 if r["seconds"] else 0.0
            rows.append((kind, r["bytes"], "whole, sha256 ok" if whole and good else
                         "part, bytes ok" if good else "BYTES DIFFER", r["seconds"], rate,
                         (len(att) - 1) / span_s if span_s else 0.0, r["heartbeats"] / span_s if span_s else 0.0,
                         len(data) / (rate * 1e3) if rate else float("inf")))
        print(f"{'link':<8} {'bytes':>9} {'':<17} {'s':>7} {'kB/s':>7} {'ATTITUDE Hz':>12} "
              f"{'HEARTBEAT Hz':>13} {'whole log s':>12}")
        for kind, n, what, s, rate, att_hz, hb_hz, whole_s in rows:
            print(f"{kind:<8} {n:>9} {what:<17} {s:>7.1f} {rate:>7.1f} {att_hz:>7.2f} ({STREAM_HZ:>2}) "
                  f"{hb_hz:>8.2f} (1) {whole_s:>12.0f}")
        print("rates per second of the vehicle's clock (ATTITUDE.time_boot_ms) during the download; "
              "configured in parentheses")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
