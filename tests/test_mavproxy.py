"""MAVProxy itself against ``flightsw run``: a real ``mavproxy.py`` process, driven through its stdin.

MAVProxy 1.8.75 (``pip install --no-deps mavproxy==1.8.75 pynmeagps defusedxml``,
tools/bootstrap.sh) connects to the flight software's ground link (its own
process, wall clock, a virtual CAN bus: no gyro, so the vehicle stays in
STANDBY) and is asked what a user asks: the parameter list on connect (timed
from first contact to the full list, from MAVProxy's own telemetry log:
the list the link sends once at start),
``param show DMPFC_H``, ``param set DMPFC_H 7`` (the flight software's answer),
the mode name and the arm state. Once with each ``[mavlink].param_encoding``:
MAVProxy decodes INT32 parameters byte-wise only for a PX4 autopilot, so it
shows "bytewise" values as tiny floats and "c_cast" ones right.
"""

from __future__ import annotations

import json
import os
import queue
import re
import shutil
import socket
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402
from test_ground_link import START_TIMEOUT_S, _flightsw, _stop, _virtual_bus_args  # noqa: E402

from flightsw.control.modes import Mode  # noqa: E402
from flightsw.ground.params import SPECS  # noqa: E402


def _mavproxy() -> str | None:
    beside = Path(sys.executable).with_name("mavproxy.py")
    return str(beside) if beside.exists() else shutil.which("mavproxy.py")


MAVPROXY = _mavproxy()
pytestmark = pytest.mark.skipif(
    MAVPROXY is None, reason="mavproxy.py not installed: pip install --no-deps mavproxy==1.8.75 "
                             "pynmeagps defusedxml (tools/bootstrap.sh does)")

LINE_TIMEOUT_S = 30.0  # a MAVProxy answer on a loaded 2-core machine


class MavProxy:
    """A ``mavproxy.py --master udpin:...`` process; commands on stdin, lines read from stdout."""

    def __init__(self, port: int, home: Path) -> None:
        self.home = home
        env = {**os.environ, "HOME": str(home), "PYTHONUNBUFFERED": "1"}
        self.proc = subprocess.Popen(
            [str(MAVPROXY), "--master", f"udpin:127.0.0.1:{port}", f"--state-basedir={home}", "--nodtr"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
            env=env, cwd=home)
        self.lines: list[str] = []
        self._queue: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self._queue.put(line.rstrip("\n"))

    def expect(self, pattern: str, timeout_s: float = LINE_TIMEOUT_S) -> re.Match:
        """The first line from now on that matches ``pattern`` (a regex); fails after ``timeout_s``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                line = self._queue.get(timeout=0.1)
            except queue.Empty:
                continue
            self.lines.append(line)
            found = re.search(pattern, line)
            if found:
                return found
        pytest.fail(f"no line matching {pattern!r} from MAVProxy in {timeout_s} s; got:\n"
                    + "\n".join(self.lines[-40:]))

    def seen_or_expect(self, pattern: str) -> None:
        """A line matching ``pattern`` already read, or the next one that does."""
        if not any(re.search(pattern, line) for line in self.lines):
            self.expect(pattern)

    def send(self, command: str) -> None:
        """Type ``command`` at MAVProxy's prompt."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(command + "\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        """End of input: MAVProxy exits by itself (its ``exit`` needs ``requireexit``)."""
        if self.proc.stdin is not None and not self.proc.stdin.closed:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


class FetchTiming:
    """MAVProxy's parameter fetch in its telemetry log (its own receive and send times)."""

    def __init__(self, tlog: Path, count: int) -> None:
        log = mavutil.mavlink_connection(str(tlog))
        self.contact_s = self.request_s = self.full_s = None
        self.request = ""
        self.param_requests = 0
        heartbeats: dict[int, list[float]] = {1: [], 255: []}  # the vehicle's, MAVProxy's
        indices: set[int] = set()
        while (m := log.recv_match()) is not None:
            t, kind, ours = m._timestamp, m.get_type(), m.get_srcSystem() == 1
            if kind == "HEARTBEAT":
                heartbeats.setdefault(m.get_srcSystem(), []).append(t)
                if ours and self.contact_s is None:
                    self.contact_s = t
            elif kind in ("FILE_TRANSFER_PROTOCOL", "PARAM_REQUEST_LIST") and not ours:
                # Its first request after contact (before it, MAVProxy's packets go nowhere).
                if self.contact_s is not None and self.request_s is None:
                    self.request_s, self.request = t, kind
                self.param_requests += kind == "PARAM_REQUEST_LIST"
            elif kind == "PARAM_VALUE" and ours and self.full_s is None:
                indices.add(m.param_index)
                if len(indices) == count:
                    self.full_s = t
        # The longest gap between two 1 Hz HEARTBEATs of either side: what a stall did to this run.
        self.heartbeat_gap_s = max((b - a for times in heartbeats.values()
                                    for a, b in zip(times, times[1:])), default=1.0)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _param_shown(mp: MavProxy) -> float:
    """DMPFC_H as ``param show`` prints it."""
    mp.send("param show DMPFC_H")
    return float(mp.expect(r"DMPFC_H\s+(\S+)$").group(1))


def _heartbeat_after_boot(mp: MavProxy) -> re.Match:
    """The last HEARTBEAT MAVProxy holds, once the vehicle has left BOOT (the list now comes so
    soon after contact that the first ``status`` may still see BOOT)."""
    end = time.monotonic() + LINE_TIMEOUT_S
    while True:
        mp.send("status HEARTBEAT")
        found = mp.expect(r"HEARTBEAT \{.*base_mode : (\d+), custom_mode : (\d+)")
        if int(found.group(2)) != Mode.BOOT or time.monotonic() > end:
            return found
        time.sleep(0.2)


def _session(tmp_path: Path, encoding: str, mode_map: bool) -> dict:
    """MAVProxy against ``flightsw run`` with ``encoding``: what it showed and when."""
    home = tmp_path / "home"
    home.mkdir()
    if mode_map:
        # pymavlink's own way to name the custom modes of a MAV_TYPE (its mode map
        # otherwise takes ArduPlane's names for a fixed wing): README, MAVLink.
        (home / ".pymavlink").mkdir()
        (home / ".pymavlink" / "custom_mode_map.json").write_text(json.dumps(
            {str(mavutil.mavlink.MAV_TYPE_FIXED_WING): {str(int(m)): m.name for m in Mode}}))
    port = _free_udp_port()
    mp = MavProxy(port, home)
    proc = None
    try:
        mp.expect("Waiting for heartbeat")
        mp.send("set flushlogs True")  # else its telemetry log may never reach the disk
        proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args(f"mp-{encoding}-{os.getpid()}"),
                                       "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "60",
                                       "--set", f'mavlink.param_encoding="{encoding}"',
                                       "--set", "modes.auto_arm=true")
        mp.expect("Detected vehicle 1:1", START_TIMEOUT_S + LINE_TIMEOUT_S)
        mp.expect(rf"Received {len(SPECS)} parameters")
        shown = _param_shown(mp)
        mp.send("param set DMPFC_H 7")
        answer = mp.expect(r"AP: DMPFC_H (= 7 samples|refused.*)").group(1)
        # The PARAM_VALUE of the set and the STATUSTEXT come in either order.
        end = time.monotonic() + LINE_TIMEOUT_S
        while (after := _param_shown(mp)) == shown and time.monotonic() < end:
            time.sleep(0.2)
        heartbeat = _heartbeat_after_boot(mp)
        mp.send("arm throttle")
        arm_ack = mp.expect(r"COMPONENT_ARM_DISARM: (\w+)").group(1)
        mp.send("status HEARTBEAT")
        heartbeat_after_arm = mp.expect(r"HEARTBEAT \{.*base_mode : (\d+), custom_mode : (\d+)")
        mp.send("mode ACTIVE")  # a name only the mode map gives: sent as DO_SET_MODE 2
        set_mode = (mp.expect(r"COMMAND_ACK: DO_SET_MODE: (\w+)").group(1) if mode_map
                    else mp.expect(r"Unknown mode ACTIVE").group(0))
        if mode_map:  # the flight software's reason, before or after the ACK
            mp.seen_or_expect(r"AP: active denied: no good gyro")
        # MAVProxy's prompt is the mode's name (the first HEARTBEATs may say BOOT).
        modes = [found.group(1) for line in mp.lines if (found := re.match(r"(\w+)> ", line))]
    finally:
        mp.close()
        (tmp_path / "mavproxy.out").write_text("\n".join(mp.lines))  # what it printed, for a failure
        if proc is not None:
            _stop(proc, err, summary)
    timing = FetchTiming(home / "mav.tlog", len(SPECS))
    return {"mode": modes[-1], "shown": shown, "answer": answer, "after": after, "arm_ack": arm_ack,
            "set_mode": set_mode,
            "heartbeat": tuple(map(int, heartbeat.groups())),
            "heartbeat_after_arm": tuple(map(int, heartbeat_after_arm.groups())),
            "lines": mp.lines, "timing": timing}


def _check_fetch_time(timing: FetchTiming, label: str) -> None:
    assert timing.contact_s is not None and timing.full_s is not None
    total_s = timing.full_s - timing.contact_s
    asked = "" if timing.request_s is None else \
        f"its first request, {timing.request}, {1e3 * (timing.request_s - timing.contact_s):.0f} ms after contact; "
    print(f"\nMAVProxy param fetch ({label}): first contact -> full list {1e3 * total_s:.0f} ms "
          f"({asked}PARAM_REQUEST_LIST sent {timing.param_requests}x; "
          f"longest heartbeat gap {timing.heartbeat_gap_s:.2f} s)", file=sys.stderr)
    # MAVProxy listens before the vehicle starts, so the list the link sends once at
    # start reaches it with the first contact, before its own 1 Hz fetch asks (which
    # came 0.3-1.0 s after contact). A stall stretches the heartbeat gap measured in
    # the same run as well.
    allowance_s = max(1.0, timing.heartbeat_gap_s)
    assert total_s < 0.5 * allowance_s


def test_mavproxy_bytewise(tmp_path):
    got = _session(tmp_path, "bytewise", mode_map=False)
    # MAVProxy decodes byte-wise only for a PX4 autopilot: DMPFC_H = 5 shows as the
    # float with 5's int32 bytes (7.0e-45), documented in README (MAVLink).
    assert got["shown"] == struct.unpack("<f", struct.pack("<i", 5))[0]
    assert got["answer"] == "= 7 samples"  # its C-cast set is taken
    assert got["after"] == struct.unpack("<f", struct.pack("<i", 7))[0]
    # Without a mode map, pymavlink names a fixed wing's custom modes after ArduPlane's.
    assert got["mode"] == mavutil.mode_mapping_bynumber(mavutil.mavlink.MAV_TYPE_FIXED_WING)[Mode.STANDBY]
    assert got["set_mode"] == "Unknown mode ACTIVE"
    _check_fetch_time(got["timing"], "bytewise")
    assert not any("fence breach" in line for line in got["lines"])


def test_mavproxy_c_cast(tmp_path):
    got = _session(tmp_path, "c_cast", mode_map=True)
    assert got["shown"] == 5.0
    assert got["answer"] == "= 7 samples"
    assert got["after"] == 7.0
    assert not any("Failed to set DMPFC_H" in line for line in got["lines"])
    assert got["mode"] == "STANDBY"
    base_mode, custom_mode = got["heartbeat"]
    assert custom_mode == Mode.STANDBY and not base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    # Armed, but without a gyro the loop does not close: the HEARTBEAT does not say ARMED.
    assert got["arm_ack"] == "ACCEPTED"
    base_mode, custom_mode = got["heartbeat_after_arm"]
    assert custom_mode == Mode.STANDBY and not base_mode & mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert not any(re.search(r"\bARMED\b", line) for line in got["lines"])
    # `mode ACTIVE` by name reaches the flight software, which refuses it without a gyro.
    assert got["set_mode"] == "DENIED"
    _check_fetch_time(got["timing"], "c_cast")
