"""Log download over the ground link (flightsw.ground.log_download): real logs, real processes, real sockets.

A log directory holds flight logs written by the log store
(flightsw.app.log_store.open_new_log, FlightLogWriter records); ``flightsw
run --log-dir`` writes its own there too. A pymavlink station lists them,
downloads whole and with gaps it makes itself (packets dropped on
purpose, then re-requested range by range, as MAVProxy resumes), checks the
bytes by sha256, stops a transfer, erases; over a 57,600-baud pty it
measures the download rate and, in the same run, the telemetry rates.
MAVProxy's own ``log list`` / ``log download`` run against it too.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from test_ground_link import START_TIMEOUT_S, GroundStation, _flightsw, _past_boot, _stop, _text  # noqa: E402

from flightsw.app.flight_log import RECORD  # noqa: E402
from flightsw.app.log_store import logs_in, open_new_log  # noqa: E402
from flightsw.ground import rates  # noqa: E402
from flightsw.ground import telemetry as tm  # noqa: E402
from flightsw.ground.log_download import LOG_DATA_BYTES, TO_THE_END  # noqa: E402

MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
IDLE_S = 0.7  # no LOG_DATA this long: the station asks again for what it misses (MAVProxy's 0.7 s)


def write_logs(directory: Path, records: list[int], start_unix_s: float = 1.7e9) -> list[Path]:
    """Flight logs of ``records[i]`` 100 Hz cycles each, written by the log store, one a minute apart."""
    paths = []
    for i, n in enumerate(records):
        started = start_unix_s + 60 * i
        writer, _ = open_new_log(directory, {"started_unix_s": started, "law": "dmpfc"},
                                 keep_newest=100, max_total_bytes=0)
        values = [0] * len(RECORD.format.lstrip("<"))
        for k in range(n):
            values[0], values[1], values[2] = k, k * 0.01, k * 10_000_000
            values[9] = 0.01 * (k % 100)  # reference_rad: not all zeros
            writer.write(*values)
        writer.close()
        os.utime(writer.path, (started + n / 100, started + n / 100))
        paths.append(writer.path)
    return paths


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class LogClient:
    """The log-download side of a ground station (pymavlink), with optional dropped packets."""

    def __init__(self, gs: GroundStation) -> None:
        self.gs = gs
        self.texts: list[str] = []
        self._chunks: dict[int, str] = {}
        self.others: list = []   # what else arrived meanwhile (telemetry)
        self.rx_log_bytes = 0

    def _poll(self, timeout_s: float) -> list:
        out = []
        for m in self.gs.poll(timeout_s):
            if m.get_type() == "STATUSTEXT":  # a long one comes in chunks of one id
                part = _text(m.text)
                if m.id == 0:
                    self.texts.append(part)
                else:
                    self._chunks[m.id] = self._chunks.get(m.id, "") + part
                    if len(part) < 50:
                        self.texts.append(self._chunks.pop(m.id))
            if m.get_type() in ("LOG_DATA", "LOG_ENTRY"):
                out.append(m)
            else:
                self.others.append(m)
        return out

    def list(self, timeout_s: float = 5.0) -> dict[int, object]:
        self.gs.mav.log_request_list_send(1, 1, 0, 0xFFFF)
        entries: dict[int, object] = {}
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            for m in self._poll(0.1):
                if m.get_type() == "LOG_ENTRY":
                    entries[m.id] = m
                    if m.num_logs == 0 or len(entries) == m.num_logs:
                        return entries
        raise AssertionError(f"LOG_ENTRY: got {sorted(entries)} in {timeout_s} s")

    def download(self, log_id: int, size: int, drop_every: int = 0, timeout_s: float = 60.0):
        """The log's bytes: asked whole, then the missing ranges again, one at a time, until complete.

        ``drop_every`` k > 0: every k-th LOG_DATA of the first pass is thrown away (induced gaps).
        Returns (bytes, requests made, packets dropped)."""
        got: dict[int, bytes] = {}
        dropped = requests = 0
        first_pass = True
        self.gs.mav.log_request_data_send(1, 1, log_id, 0, TO_THE_END)
        requests += 1
        end = time.monotonic() + timeout_s
        seen = 0
        last = time.monotonic()
        while time.monotonic() < end:
            msgs = [m for m in self._poll(0.1) if m.get_type() == "LOG_DATA"]
            for m in msgs:
                assert m.id == log_id
                seen += 1
                last = time.monotonic()
                if first_pass and drop_every and seen % drop_every == 0 and m.count:
                    dropped += 1
                    continue
                self.rx_log_bytes += m.count
                got[m.ofs] = bytes(m.data[:m.count])
                if m.count < LOG_DATA_BYTES:
                    first_pass = False  # the end of the log: what is missing now is re-requested
            missing = _missing(got, size)
            if not missing:
                break
            if not first_pass and (not msgs or time.monotonic() - last > IDLE_S):
                start, stop = missing[0]
                self.gs.mav.log_request_data_send(1, 1, log_id, start, stop - start)
                requests += 1
                last = time.monotonic()
            elif first_pass and time.monotonic() - last > IDLE_S:
                first_pass = False  # the end packet itself was dropped
        assert not _missing(got, size), f"log {log_id}: still missing {_missing(got, size)[:5]}"
        data = b"".join(got[k] for k in sorted(got))
        return data[:size], requests, dropped


def _missing(got: dict[int, bytes], size: int) -> list[tuple[int, int]]:
    """Missing [start, stop) ranges of a log of ``size`` bytes (90-byte packets at multiples of 90)."""
    out: list[tuple[int, int]] = []
    for ofs in range(0, size, LOG_DATA_BYTES):
        if ofs not in got:
            stop = min(ofs + LOG_DATA_BYTES, size)
            if out and out[-1][1] == ofs:
                out[-1] = (out[-1][0], stop)
            else:
                out.append((ofs, stop))
    return out


def _run(tmp_path: Path, log_dir: Path, mavlink_url: str, *extra: str, name: str = "fcc"):
    return _flightsw(tmp_path, "--can-interface", "virtual", "--can-channel", f"{name}{os.getpid()}",
                     "--log-dir", str(log_dir), "--mavlink", mavlink_url, "--set", "modes.auto_arm=false",
                     "--duration", "120", *extra, name=name)


def _wait_texts(client: LogClient, needle: str, timeout_s: float = 3.0) -> str:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        for t in client.texts:
            if needle in t:
                return t
        client._poll(0.1)
    raise AssertionError(f"no STATUSTEXT with {needle!r}: {client.texts}")


# ------------------------------------------------------------------ UDP, flightsw run
def test_list_download_resume_end_erase_over_udp(tmp_path):
    log_dir = tmp_path / "logs"
    closed = write_logs(log_dir, [2000, 700, 20000, 61])  # 61 records: a size that is not a multiple of 90
    gs = GroundStation()
    gs.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)  # a download bursts 5 kB a tick
    proc, err, summary = _run(tmp_path, log_dir, gs.url)
    client = LogClient(gs)
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S, _past_boot) is not None, err.read_text()
        entries = client.list()
        files = logs_in(log_dir)
        assert len(files) == 5 and files[:4] == closed  # the run's own log is the newest
        assert sorted(entries) == [1, 2, 3, 4, 5]
        for i, path in enumerate(closed, start=1):
            e = entries[i]
            assert (e.num_logs, e.last_log_num, e.size) == (5, 5, path.stat().st_size)
            assert e.time_utc == int(path.stat().st_mtime)
        assert entries[5].size > 0  # the log being written, at its size when listed
        assert client.list() .keys() == entries.keys()  # ids stable while the list does not change

        # Whole, then with every 7th packet lost and resumed by re-request.
        # (A loaded host may lose datagrams even on loopback: the client resumes then too.)
        data, requests, _ = client.download(1, entries[1].size)
        assert sha256(data) == sha256(closed[0].read_bytes())
        data, requests, dropped = client.download(2, entries[2].size, drop_every=7)
        assert dropped > 10 and requests > 1
        assert sha256(data) == sha256(closed[1].read_bytes())
        data, _, _ = client.download(4, entries[4].size, drop_every=3)
        assert entries[4].size % LOG_DATA_BYTES and sha256(data) == sha256(closed[3].read_bytes())
        # The log being written: its bytes up to the listed size, as they are in the file.
        data, _, _ = client.download(5, entries[5].size)
        assert data == files[4].read_bytes()[:entries[5].size]

        # A range in the middle; beyond the end: one LOG_DATA with count 0.
        gs.mav.log_request_data_send(1, 1, 3, 900, 450)
        got = []
        while sum(m.count for m in got) < 450:
            msgs = [m for m in client._poll(1.0) if m.get_type() == "LOG_DATA"]
            assert msgs, "the range request went unanswered"
            got += msgs
        assert b"".join(bytes(m.data[:m.count]) for m in got) == closed[2].read_bytes()[900:1350]
        gs.mav.log_request_data_send(1, 1, 1, entries[1].size + 900, 90)
        m = gs.wait("LOG_DATA", 3.0)
        assert m is not None and (m.ofs, m.count) == (entries[1].size + 900, 0)

        # LOG_REQUEST_END stops a transfer of a 3 MB log long before its end.
        gs.mav.log_request_data_send(1, 1, 3, 0, TO_THE_END)
        assert gs.wait("LOG_DATA", 3.0) is not None
        gs.mav.log_request_end_send(1, 1)
        n = 0
        quiet_since = time.monotonic()
        while time.monotonic() - quiet_since < 1.0:
            msgs = [m for m in client._poll(0.1) if m.get_type() == "LOG_DATA"]
            if msgs:
                n += len(msgs)
                quiet_since = time.monotonic()
        assert n * LOG_DATA_BYTES < entries[3].size / 2, n

        # A bad id: refused, said in a STATUSTEXT.
        gs.mav.log_request_data_send(1, 1, 99, 0, TO_THE_END)
        assert "no log 99" in _wait_texts(client, "no log 99")

        # Erase: every closed log goes, the one being written stays (and keeps growing).
        gs.mav.log_erase_send(1, 1)
        text = _wait_texts(client, "log erase")
        assert "4 log(s) deleted" in text and "being written is kept" in text
        assert logs_in(log_dir) == [files[4]]
        after = client.list()
        assert sorted(after) == [1] and after[1].num_logs == 1 and after[1].size >= entries[5].size
    finally:
        gs.close()
        result = _stop(proc, err, summary)
    assert result["executive"]["task_errors"] == 0
    assert "handling" not in err.read_text()  # no handler failed


def test_empty_and_no_log_directory(tmp_path):
    gs = GroundStation()
    proc, err, summary = _flightsw(tmp_path, "--can-interface", "virtual", "--can-channel", f"nolog{os.getpid()}",
                                   "--log", "", "--mavlink", gs.url, "--duration", "60")
    client = LogClient(gs)
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None, err.read_text()
        entries = client.list()
        assert list(entries) == [0] and entries[0].num_logs == 0
        gs.mav.log_request_data_send(1, 1, 1, 0, TO_THE_END)
        assert "no log 1 (logs: none)" in _wait_texts(client, "no log 1")
    finally:
        gs.close()
        _stop(proc, err, summary)


# ------------------------------------------------------------------ 57,600-baud pty
def test_download_over_a_57600_baud_pty_keeps_telemetry_rates(tmp_path):
    log_dir = tmp_path / "logs"
    (path,) = write_logs(log_dir, [90])  # 14 kB: ~10 s at what telemetry leaves of 57,600 baud
    master, slave = os.openpty()
    proc, err, summary = _run(tmp_path, log_dir, os.ttyname(slave), name="pty")
    gs = GroundStation(fd=master)
    client = LogClient(gs)
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S, _past_boot) is not None, err.read_text()
        os.close(slave)
        slave = -1
        entries = client.list()
        client.others.clear()
        data, requests, _ = client.download(1, entries[1].size, timeout_s=60)
        during = client.others
        assert sha256(data) == sha256(path.read_bytes())
    finally:
        if slave >= 0:
            os.close(slave)
        os.close(master)
    _stop(proc, err, summary)
    # Judged on the vehicle's clock (ATTITUDE.time_boot_ms), not on this host's wall clock.
    attitude = [m for m in during if m.get_type() == "ATTITUDE"]
    heartbeats = [m for m in during if m.get_type() == "HEARTBEAT"]
    span_s = (attitude[-1].time_boot_ms - attitude[0].time_boot_ms) / 1e3
    assert span_s > 3.0
    assert 0.85 * 10 <= (len(attitude) - 1) / span_s <= 1.15 * 10      # stream_rate_hz = 10
    assert 0.7 * span_s <= len(heartbeats) <= 1.3 * span_s + 1          # 1 Hz
    # Pacing: log bytes stay within what telemetry leaves of 57,600 baud (a pty carries any rate).
    budget = rates.log_budget_bytes_s(False, 57600, _default_stream_bytes_s(), 0, 0)
    log_frames_s = len(data) / LOG_DATA_BYTES / span_s * (97 + 12)
    assert 0.4 * budget <= log_frames_s <= 1.1 * budget, (log_frames_s, budget)


def _default_stream_bytes_s(hz: int = 10) -> float:
    """What the default streams take a second (unsigned frames, an upper bound: flightsw.ground.link)."""
    streams = {tm.HEARTBEAT.id: 1, tm.SYS_STATUS.id: 1, tm.SYSTEM_TIME.id: 1, tm.ATTITUDE.id: hz,
               tm.ACTUATOR_OUTPUT_STATUS.id: hz, tm.SERVO_OUTPUT_RAW.id: hz, tm.NAMED_VALUE_FLOAT.id: hz,
               tm.NAMED_VALUE_INT.id: 1}
    return tm.stream_bytes_s({k: ((), r) for k, r in streams.items()}, 12)


def test_log_budget_is_what_telemetry_leaves_of_a_radio():
    frame = 97 + 12
    slow, fast = _default_stream_bytes_s(1), _default_stream_bytes_s(10)
    at_1hz = rates.log_budget_bytes_s(False, 57600, slow, 262144, frame)
    at_10hz = rates.log_budget_bytes_s(False, 57600, fast, 262144, frame)
    assert at_10hz + fast == pytest.approx(0.9 * 5760) and at_1hz > at_10hz > 10 * frame
    # Streams that take the whole share still leave one LOG_DATA a second (a download ends).
    assert rates.log_budget_bytes_s(False, 9600, fast, 262144, frame) == frame
    assert rates.log_budget_bytes_s(True, 57600, fast, 262144, frame) == 262144


# ------------------------------------------------------------------ MAVProxy itself
def _wait_output(mp: subprocess.Popen, out: Path, needle: str, timeout_s: float = 60.0) -> str:
    end = time.monotonic() + timeout_s
    while needle not in out.read_text():
        assert time.monotonic() < end and mp.poll() is None, out.read_text()[-2000:]
        time.sleep(0.1)
    return out.read_text()


@pytest.mark.skipif(not MAVPROXY.exists(), reason="MAVProxy is not installed in this environment")
def test_mavproxy_log_list_and_download(tmp_path):
    log_dir = tmp_path / "logs"
    (path,) = write_logs(log_dir, [1500])
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    # MAVProxy runs --cmd before it has heard anything, so it must know where to send:
    # it sends to the flight software's udpin port, once that is bound.
    proc, err, summary = _run(tmp_path, log_dir, f"udpin:127.0.0.1:{port}", name="mp")
    end = time.monotonic() + START_TIMEOUT_S
    while "Hz task" not in err.read_text():
        assert time.monotonic() < end and proc.poll() is None, err.read_text()
        time.sleep(0.1)
    out_path = tmp_path / "got.log"
    out = tmp_path / "mavproxy.out"
    env = dict(os.environ, HOME=str(tmp_path))
    # Interactive, commands on stdin: --cmd would run before MAVProxy has detected the vehicle,
    # and it hands a module no packet (the LOG_ENTRY answers) before that.
    mp = subprocess.Popen([sys.executable, str(MAVPROXY), "--master", f"udpout:127.0.0.1:{port}",
                           "--default-modules", "log"],
                          stdin=subprocess.PIPE, stdout=out.open("w"), stderr=subprocess.STDOUT,
                          cwd=tmp_path, env=env, start_new_session=True, text=True)
    assert mp.stdin is not None
    try:
        _wait_output(mp, out, "online system 1")
        mp.stdin.write("log list\n")
        mp.stdin.flush()
        _wait_output(mp, out, "Log 2  numLogs 2")
        mp.stdin.write(f"log download 1 {out_path}\n")
        mp.stdin.flush()
        text = _wait_output(mp, out, "Finished downloading")
        assert f"Log 1  numLogs 2 lastLog 2 size {path.stat().st_size}" in text
        assert sha256(out_path.read_bytes()) == sha256(path.read_bytes())
    finally:
        os.killpg(mp.pid, signal.SIGTERM)
        try:
            mp.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(mp.pid, signal.SIGKILL)
            mp.wait()
        _stop(proc, err, summary)
        shutil.rmtree(tmp_path / ".mavproxy", ignore_errors=True)


# ------------------------------------------------------------------ inline placement
def test_inline_download_sends_at_most_one_log_data_a_tick(tmp_path):
    """With the link in the flight process, a download must not take the telemetry group's time.

    Judged on counts, not the wall clock: the 50 Hz link ticks five times per 10 Hz ATTITUDE, so at
    one LOG_DATA a tick a download carries at most about five per ATTITUDE (the UDP byte budget
    alone would allow about 58 a tick)."""
    log_dir = tmp_path / "logs"
    (log,) = write_logs(log_dir, [400])
    gs = GroundStation()
    proc, err, summary = _run(tmp_path, log_dir, gs.url, "--set", 'mavlink.process="inline"', name="inl")
    client = LogClient(gs)
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None, err.read_text()
        entries = client.list()
        client.others.clear()
        data, _, _ = client.download(1, entries[1].size)
        assert sha256(data) == sha256(log.read_bytes())
        attitudes = sum(1 for m in client.others if m.get_type() == "ATTITUDE")
        packets = -(-entries[1].size // LOG_DATA_BYTES)
        assert packets <= 5 * (attitudes + 2), (packets, attitudes)
    finally:
        gs.close()
        _stop(proc, err, summary)
