"""`flightsw run` under a supervisor: the sd_notify protocol on a real socket, and the systemd unit.

The real process runs on a virtual bus on the wall clock (no gyro: the loop
cycles in standby); the test binds the AF_UNIX datagram socket systemd would
and passes it as NOTIFY_SOCKET. Arrival times are the kernel's receive stamps
(SO_TIMESTAMPNS), so a test process that is slow to read does not shift them.
"""

import json
import os
import re
import shutil
import signal
import socket
import statistics
import struct
import subprocess
import sys
import threading
import time

import pytest
from fcc_harness import REPO
from host_floor import StallMeter, runqueue_wait_s

from flightsw.app.service import UNIT_NAME

#: Linux's SO_TIMESTAMPNS (= SCM_TIMESTAMPNS); the socket module lacks the name.
SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
WATCHDOG_S = 0.6
#: Keep boot light: no flight log; the real-time settings stay as shipped.
RUN = [sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual", "--can-channel", "sdn",
       "--clock", "wall", "--log", ""]
BOOT_TIMEOUT_S = 90.0
#: Pings judged in the steady state: a median of their intervals, whatever time that took.
PINGS_JUDGED = 10
#: When the debug stall starts, s after the first control cycle: pings before it are the loop's.
STALL_AFTER_S = 2.0


class NotifyListener:
    """The supervisor's end: a bound datagram socket and a thread that keeps (unix time, message)."""

    def __init__(self, address: str, bind_to) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.bind(bind_to)
        self.sock.settimeout(0.1)
        self.messages: list[tuple[float, str]] = []
        self._stop = False
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        while not self._stop:
            try:
                data, anc, _, _ = self.sock.recvmsg(4096, socket.CMSG_SPACE(16))
            except TimeoutError:
                continue
            stamp = time.time()
            for level, kind, raw in anc:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
                    sec, nsec = struct.unpack("qq", raw[:16])
                    stamp = sec + nsec * 1e-9
            self.messages.append((stamp, data.decode()))

    def wait_until(self, predicate, timeout_s: float, what: str):
        """``predicate()``'s first true value, polled until ``timeout_s`` has gone by."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            value = predicate()
            if value:
                return value
            time.sleep(0.05)
        raise AssertionError(f"no {what} in {timeout_s} s; got {self.messages[:5]}")

    def wait_for(self, prefix: str, timeout_s: float) -> float:
        """The receive stamp of the first message starting with ``prefix``."""
        def stamp():
            return next((t for t, text in list(self.messages) if text.startswith(prefix)), None)
        return self.wait_until(stamp, timeout_s, repr(prefix))

    def close(self) -> None:
        self._stop = True
        self._thread.join(2.0)
        self.sock.close()

    def pings(self) -> list[float]:
        return [t for t, m in self.messages if m == "WATCHDOG=1"]


@pytest.fixture
def listener(tmp_path):
    path = str(tmp_path / "notify.sock")
    lis = NotifyListener(path, path)
    yield lis
    lis.close()


def start(listener, tmp_path, *sets, env_extra=None, duration=None):
    env = dict(os.environ, NOTIFY_SOCKET=listener.address, WATCHDOG_USEC=str(round(WATCHDOG_S * 1e6)))
    env.update(env_extra or {})
    cmd = [*RUN, "--summary-json", str(tmp_path / "summary.json")]
    for s in sets:
        cmd += ["--set", s]
    if duration is not None:
        cmd += ["--duration", str(duration)]
    return subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop(proc) -> str:
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=30)
    return err


STANDBY = "STATUS=mode STANDBY, 100 Hz, clock wall, law dmpfc, bus virtual:sdn"


def test_ready_watchdog_and_stopping(listener, tmp_path):
    proc = start(listener, tmp_path)
    try:
        ready = listener.wait_for("READY=1", BOOT_TIMEOUT_S)
        # Judged in events: the mode change reported and PINGS_JUDGED pings (2 s on a quiet host),
        # however long a stalled host takes to give them.
        listener.wait_until(lambda: STANDBY in [m for _, m in listener.messages]
                            and len(listener.pings()) >= PINGS_JUDGED, 30.0,
                            f"STANDBY status and {PINGS_JUDGED} pings")
    finally:
        err = stop(proc)
    listener.wait_for("STOPPING=1", 10.0)  # the last datagram read, however late the reader thread runs
    assert proc.returncode == 0, err[-2000:]
    texts = [m for _, m in listener.messages]
    assert texts[0].startswith("READY=1\nSTATUS=mode ") and ", 100 Hz, clock wall" in texts[0], texts[:3]
    assert STANDBY in texts  # the mode change
    assert texts[-1].startswith("STOPPING=1"), texts[-3:]
    pings = listener.pings()
    assert pings and pings[0] >= ready
    intervals = [b - a for a, b in zip(pings, pings[1:])]
    assert len(intervals) >= PINGS_JUDGED - 1, pings
    assert statistics.median(intervals) <= WATCHDOG_S / 2, intervals
    summary = json.loads((tmp_path / "summary.json").read_text())["sd_notify"]
    assert summary["pings"] == len(pings) and summary["errors"] == 0, summary


class StderrLines:
    """A thread that keeps a process's stderr lines as they come (the stall's start is one)."""

    def __init__(self, proc: subprocess.Popen) -> None:
        self.proc = proc
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, daemon=True)
        self._thread.start()

    def _read(self) -> None:
        for line in self.proc.stderr:
            self.lines.append(line)

    def find(self, pattern: re.Pattern) -> re.Match | None:
        """The first line matching ``pattern``, as its match."""
        return next((m for m in map(pattern.search, list(self.lines)) if m), None)

    def stop(self) -> str:
        """SIGTERM, then the whole of stderr once the process is gone."""
        self.proc.send_signal(signal.SIGTERM)
        self.proc.wait(timeout=30)
        self._thread.join(10.0)
        return "".join(self.lines)


_STALL_STARTS = re.compile(r"control stall starts at monotonic [\d.]+ s, unix ([\d.]+) s")


def stall_watch_s(cycle_s: float) -> float:
    """How long after the stall starts to watch for a ping that must not come, s.

    Five watchdog periods (each worth ``PINGS_PER_PERIOD`` runs of the notify group on time), and
    at least two and a half stalled cycles: a hung loop's notify group runs once a hang, after it.

    Parameters
    ----------
    cycle_s : float
        The stalled control cycle, s (``debug.stall_cycle_s``).

    Returns
    -------
    float
        The watch, s of the host's time given to the processes.
    """
    return max(5 * WATCHDOG_S, 2.5 * cycle_s)


@pytest.mark.parametrize("cycle_s", [0.03, 3.0], ids=["overrunning", "hung"])
def test_pings_stop_when_control_stalls(listener, tmp_path, cycle_s):
    """From STALL_AFTER_S on every control cycle overruns (or hangs): no ping later than one watchdog
    period after the stall starts, and the notify task seen holding its pings back."""
    proc = start(listener, tmp_path, f"debug.stall_control_after_s={STALL_AFTER_S}",
                 f"debug.stall_cycle_s={cycle_s}")
    err_lines = StderrLines(proc)
    try:
        listener.wait_for("READY=1", BOOT_TIMEOUT_S)
        listener.wait_until(lambda: err_lines.find(_STALL_STARTS), STALL_AFTER_S + 30.0,
                            "the control stall's start on stderr")
        # Time must pass to show that no ping comes: the watch, plus what the host took from
        # it (this process's stalls and the flight software's wait for a CPU), so that the
        # flight software had the whole watch to run its notify task in.
        watch_s = stall_watch_s(cycle_s)
        with StallMeter() as meter:
            t0, queued0 = time.monotonic(), runqueue_wait_s(proc.pid)
            def watched():
                taken_s = meter.stalled_s(t0) + runqueue_wait_s(proc.pid) - queued0
                return time.monotonic() - t0 >= watch_s + taken_s
            listener.wait_until(watched, 4 * watch_s + 30.0, f"a {watch_s} s watch of the stalled loop")
    finally:
        err = err_lines.stop()
    listener.wait_for("STOPPING=1", 10.0)
    assert proc.returncode == 0, err[-2000:]
    found = _STALL_STARTS.search(err)
    assert found, err[-2000:]
    stall_unix_s = float(found.group(1))
    pings = listener.pings()
    assert any(t < stall_unix_s for t in pings), "no ping before the stall"
    late = [round(t - stall_unix_s, 3) for t in pings if t > stall_unix_s + WATCHDOG_S]
    assert not late, f"pings {late} s after the stall started"
    assert listener.messages[-1][1].startswith("STOPPING=1")  # a stalled loop still stops cleanly
    held = json.loads((tmp_path / "summary.json").read_text())["sd_notify"]["held"]
    # Held back at each run in the watch: a run per ping period when cycles overrun (fifteen
    # in five watchdog periods; three judged), one per hang when the loop hangs.
    assert held >= (3 if cycle_s < WATCHDOG_S else 1), held


def test_abstract_socket_and_foreign_watchdog_pid(tmp_path):
    """An abstract '@' address works; WATCHDOG_PID of another process: status, no pings."""
    name = f"flightsw-test-{os.getpid()}-{time.monotonic_ns()}"
    lis = NotifyListener("@" + name, "\0" + name)
    try:
        proc = start(lis, tmp_path, env_extra={"WATCHDOG_PID": "1"}, duration=2.0)
        _, err = proc.communicate(timeout=BOOT_TIMEOUT_S)
        lis.wait_for("STOPPING=1", 10.0)
    finally:
        lis.close()
    assert proc.returncode == 0, err[-2000:]
    texts = [m for _, m in lis.messages]
    assert texts[0].startswith("READY=1") and texts[-1].startswith("STOPPING=1"), texts
    assert "WATCHDOG=1" not in texts


def service(*args, **kw):
    return subprocess.run([sys.executable, "-m", "flightsw", "service", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=60, **kw)


def test_service_print_has_the_directives():
    out = service("print", "--prefix", "/opt/x", "--config", "/etc/x/flight.toml")
    assert out.returncode == 0, out.stderr
    lines = set(out.stdout.splitlines())
    for directive in ("Type=notify", "NotifyAccess=main", "WatchdogSec=1s", "Restart=on-failure",
                      "LimitMEMLOCK=infinity", "NoNewPrivileges=yes", "ProtectSystem=strict",
                      "ProtectHome=yes", "PrivateTmp=yes", "ReadWritePaths=/var/lib/dmpfc-pitch",
                      "StateDirectory=dmpfc-pitch", "#CPUAffinity=1"):
        assert directive in lines, directive
    assert any(x.startswith("LimitRTPRIO=") for x in lines) and any(x.startswith("RestartSec=") for x in lines)
    assert ("ExecStart=/opt/x/bin/flightsw run --config /etc/x/flight.toml "
            "--log-dir /var/lib/dmpfc-pitch/logs") in out.stdout
    assert "@PREFIX@" not in out.stdout and "@CONFIG@" not in out.stdout
    default = service("print")
    assert f"ExecStart={sys.prefix}/bin/flightsw run --config /etc/dmpfc-pitch/flight.toml" in default.stdout
    bad = service("print", "--prefix", "relative/venv")
    assert bad.returncode == 2 and len(bad.stderr.splitlines()) == 1


def test_systemd_analyze_verify(tmp_path):
    if shutil.which("systemd-analyze") is None:
        pytest.skip("systemd-analyze is not installed here")
    unit = tmp_path / UNIT_NAME
    # This venv, so that ExecStart's program exists; the config need not.
    unit.write_text(service("print", "--config", str(REPO / "configs" / "flight.toml")).stdout)
    out = subprocess.run(["systemd-analyze", "verify", str(unit)], capture_output=True, text=True, timeout=60)
    ours = [x for x in (out.stdout + out.stderr).splitlines() if UNIT_NAME in x]
    assert out.returncode == 0 and not ours, out.stdout + out.stderr


def test_service_install(tmp_path):
    out = service("install", "--unit-dir", str(tmp_path))
    assert out.returncode == 0, out.stderr
    assert (tmp_path / UNIT_NAME).read_text() == service("print").stdout
    assert "systemctl daemon-reload" in out.stdout and f"systemctl enable --now {UNIT_NAME}" in out.stdout


def test_service_install_without_permission(tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o555)
    prefix = []
    if os.geteuid() == 0:  # root writes anywhere: drop the capability that lets it
        if shutil.which("setpriv") is None:
            pytest.skip("running as root without setpriv to drop CAP_DAC_OVERRIDE")
        prefix = ["setpriv", "--bounding-set=-dac_override,-dac_read_search"]
    out = subprocess.run([*prefix, sys.executable, "-m", "flightsw", "service", "install", "--unit-dir",
                          str(locked)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode != 0 and not (locked / UNIT_NAME).exists()
    assert len(out.stderr.splitlines()) == 1, out.stderr
    assert out.stderr.startswith("flightsw service: cannot write") and "Permission denied" in out.stderr


def test_notifier_env_and_send_errors(tmp_path):
    """The environment is read once and removed (children do not speak for us); a gone supervisor is counted."""
    from flightsw.app.sd_notify import Notifier

    env = {"NOTIFY_SOCKET": str(tmp_path / "gone.sock"), "WATCHDOG_USEC": "500000", "WATCHDOG_PID": str(os.getpid())}
    notifier, period_s = Notifier.from_env(env)
    assert notifier is not None and period_s == pytest.approx(0.5) and env == {}
    assert notifier.send("WATCHDOG=1") is False and (notifier.errors, notifier.sent) == (1, 0)
    notifier.close()
    assert Notifier.from_env({"NOTIFY_SOCKET": "/x", "WATCHDOG_USEC": "500000", "WATCHDOG_PID": "1"})[1] is None
    assert Notifier.from_env({"WATCHDOG_USEC": "500000"}) == (None, None)
