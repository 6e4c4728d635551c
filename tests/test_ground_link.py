"""The ground link (flightsw.ground.link): a pymavlink ground station against the flight software.

Two kinds of test, both over real loopback sockets and real pseudo-terminals:

- in-process: one `GroundLink` built by the real topology (python-can's
  virtual bus; the test plays the gyro on it where one is needed) and driven
  tick by tick, for the protocol details;
- process: `flightsw run` as its own OS process, a ground station here; the
  SIL test adds a plant process (sim.plant) playing gyro and fin servos over
  udp_multicast, so it runs inside a private network namespace
  (tools/netns-run .venv/bin/pytest tests/test_ground_link.py) and is skipped
  elsewhere.
"""

from __future__ import annotations

import gc
import json
import math
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest

os.environ["MAVLINK20"] = "1"
from host_floor import MachineFloor, StallMeter, cpu_time_s, runqueue_wait_s  # noqa: E402
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.app.config import load_flight  # noqa: E402
from flightsw.app.topology import build_flight_software  # noqa: E402
from flightsw.base.errors import SigningKeyError  # noqa: E402
from flightsw.control.design import DesignError  # noqa: E402
from flightsw.control.modes import Mode  # noqa: E402
from flightsw.devices.can_codec import GYRO_PITCH_RATE_ID  # noqa: E402
from flightsw.devices.can_icd import CODEC  # noqa: E402
from flightsw.ground import framing as gf  # noqa: E402
from flightsw.ground import telemetry as tm  # noqa: E402
from flightsw.ground import transport as gt  # noqa: E402
from flightsw.ground import vehicle as gv  # noqa: E402
from flightsw.ground.params import SPECS, FlightParameters, param_of_value_field  # noqa: E402
from flightsw.ground.placement import INLINE_PARAMS_PER_TICK  # noqa: E402
from flightsw.ground.signing import install_signing, load_signing_key, write_signing_key  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
PARAM_NAMES = [s.name for s in SPECS]
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))
START_TIMEOUT_S = 20.0  # a flightsw start on a loaded 2-core machine


# ------------------------------------------------------------------ helpers
class GroundStation:
    """A pymavlink ground station on a loopback UDP socket or a pty master."""

    def __init__(self, *, key: bytes | None = None, fd: int | None = None) -> None:
        self.fd = fd
        self.sock = None
        if fd is None:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.bind(("127.0.0.1", 0))
        self.peer = None
        self.mav = self.codec(key)
        self.parser = mavlink.MAVLink(None, 255, 190)
        self.parser.robust_parsing = True
        self.signing = install_signing(self.parser, key, accept_unsigned_ids=()) if key else None
        self.bad = 0
        self.raw_flags: list[int] = []

    @property
    def url(self) -> str:
        return f"udpout:127.0.0.1:{self.sock.getsockname()[1]}"

    def codec(self, key: bytes | None = None):
        """A sender framing as this station (optionally signed with ``key``)."""
        mav = mavlink.MAVLink(self, 255, 190)
        if key:
            install_signing(mav, key)
        return mav

    def write(self, data: bytes) -> None:  # pymavlink's file interface
        if self.fd is not None:
            os.write(self.fd, data)
        else:
            assert self.peer is not None, "no packet from the FCC yet: its address is unknown"
            self.sock.sendto(data, self.peer)

    def send_raw(self, data: bytes) -> None:
        self.write(data)

    def poll(self, timeout_s: float) -> list:
        source = self.fd if self.fd is not None else self.sock
        ready, _, _ = select.select([source], [], [], max(timeout_s, 0.0))
        if not ready:
            return []
        if self.fd is not None:
            data = os.read(self.fd, 4096)
        else:
            data, self.peer = self.sock.recvfrom(65536)
        out = []
        for msg in self.parser.parse_buffer(data) or []:
            if msg.get_type() == "BAD_DATA":
                self.bad += 1
                continue
            if not msg.get_type().startswith("UNKNOWN"):  # ids outside common (CURRENT_MODE)
                self.raw_flags.append(msg._header.incompat_flags)
            msg.rx_monotonic_s = time.monotonic()
            out.append(msg)
        return out

    def collect(self, duration_s: float) -> list:
        end = time.monotonic() + duration_s
        out = []
        while time.monotonic() < end:
            out += self.poll(end - time.monotonic())
        return out

    def wait(self, kind: str, timeout_s: float = 3.0, where=lambda m: True, seen=None):
        """The first ``kind`` message ``where`` accepts; every message of the datagrams read meanwhile,
        those after the match in its datagram too (one datagram carries several), goes to ``seen``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            batch = self.poll(end - time.monotonic())
            if seen is not None:
                seen += batch
            for msg in batch:
                if msg.get_type() == kind and where(msg):
                    return msg
        return None

    def param(self, name: str, timeout_s: float = 3.0):
        return self.wait("PARAM_VALUE", timeout_s, lambda m: _text(m.param_id) == name)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close()


def _past_boot(heartbeat) -> bool:
    """The ground link may announce BOOT while the flight software starts."""
    return heartbeat.custom_mode != Mode.BOOT


def _text(field) -> str:
    return (field.decode() if isinstance(field, bytes) else field).rstrip("\x00")


def _value(m) -> float:
    """PARAM_VALUE's value as a client decodes it: INT32 byte-wise (AUTOPILOT_VERSION says so)."""
    if m.param_type == mavlink.MAV_PARAM_TYPE_INT32:
        return float(param_of_value_field(m.param_value))
    return m.param_value


def _flightsw(tmp_path: Path, *args: str, name: str = "fcc") -> tuple[subprocess.Popen, Path, Path]:
    """Start ``flightsw run``; stderr goes to a file (a full pipe would block the FCC)."""
    err = tmp_path / f"{name}.stderr"
    summary = tmp_path / f"{name}.summary.json"
    cmd = [sys.executable, "-m", "flightsw", "run", "--summary-json", str(summary), *args]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=err.open("w"), cwd=tmp_path)
    return proc, err, summary


def _stop(proc: subprocess.Popen, err: Path, summary: Path) -> dict:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
    assert proc.returncode == 0, err.read_text()[-3000:]
    return json.loads(summary.read_text())


def _virtual_bus_args(name: str) -> list[str]:
    return ["--can-interface", "virtual", "--can-channel", name, "--log", ""]


def _in_process(tmp_path, url: str, name: str, **mavlink_cfg):
    # Inline: the link is called tick by tick here, in step with the loop.
    overrides = {"bus": {"interface": "virtual", "channel": name}, "log": {"path": ""},
                 "modes": {"auto_arm": False}, "mavlink": {"process": "inline", **mavlink_cfg}}
    cfg = load_flight(overrides=overrides)
    fs = build_flight_software(cfg, ground_url=url)
    # The tests set parameters at once: a redesign needs the designer process up (at boot
    # it starts in the background; a set before it is ready is refused, see test_params_*).
    assert fs.designer is not None and fs.designer.wait_ready()
    return cfg, fs


class GyroPlayer:
    """Good gyro samples on the in-process virtual bus, one per control cycle."""

    def __init__(self, channel: str) -> None:
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.seq = 0

    def sample(self, rate_rad_s: float | None = None) -> None:
        """One sample: ``rate_rad_s``, or by default a gyro at rest that is alive (never frozen)."""
        rate = 1e-4 * ((self.seq % 4) - 1.5) if rate_rad_s is None else rate_rad_s
        self.bus.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, is_extended_id=False,
                                  data=CODEC.encode_gyro_pitch_rate(rate, self.seq & 0xFF)))
        self.seq += 1

    def close(self) -> None:
        self.bus.shutdown()


def _run_ticks(fs, gs: GroundStation, n: int, gyro: GyroPlayer | None = None) -> list:
    """n steps of (gyro sample, control cycle, ground-link call); returns what arrived."""
    out = []
    for _ in range(n):
        if gyro is not None:
            gyro.sample()
        fs.loop(None)
        fs.ground_link(None)
        out += gs.poll(0.0)
    return out + gs.poll(0.05)


@pytest.fixture
def link(tmp_path, request):
    """An in-process flight software with a ground link to a UDP ground station."""
    gs = GroundStation()
    name = f"gl-{request.node.name}-{os.getpid()}"
    cfg, fs = _in_process(tmp_path, gs.url, name)
    gyro = GyroPlayer(name)
    _run_ticks(fs, gs, 5)  # the station learns the FCC's address
    yield fs, gs, gyro
    gyro.close()
    fs.close()
    gs.close()


# ------------------------------------------------------------ key file
def test_signing_key_file_rules(tmp_path):
    hex_key = tmp_path / "hex.key"
    write_signing_key(hex_key, KEY)
    assert os.stat(hex_key).st_mode & 0o777 == 0o600
    assert load_signing_key(hex_key) == KEY
    raw = tmp_path / "raw.key"
    raw.write_bytes(KEY)
    raw.chmod(0o600)
    assert load_signing_key(raw) == KEY
    raw.chmod(0o640)
    with pytest.raises(SigningKeyError, match="chmod 600"):
        load_signing_key(raw)
    short = tmp_path / "short.key"
    short.write_text("abcd\n")
    short.chmod(0o600)
    with pytest.raises(SigningKeyError, match="32 raw bytes or 64 hex"):
        load_signing_key(short)
    zero = tmp_path / "zero.key"
    zero.write_bytes(bytes(32))
    zero.chmod(0o600)
    with pytest.raises(SigningKeyError, match="all zeros"):
        load_signing_key(zero)
    with pytest.raises(SigningKeyError, match="no such file"):
        load_signing_key(tmp_path / "missing.key")


def test_flightsw_refuses_an_open_key_file(tmp_path):
    key = tmp_path / "open.key"
    key.write_text(KEY.hex())
    key.chmod(0o644)
    out = subprocess.run([sys.executable, "-m", "flightsw", "run", *_virtual_bus_args("k"),
                          "--mavlink", "udpout:127.0.0.1:9", "--duration", "1",
                          "--set", f"mavlink.signing_key_file='{key}'"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 3 and "chmod 600" in out.stderr, out.stderr


# ------------------------------------------------------------ framing
def test_telemetry_framer_is_what_pymavlink_parses():
    sink = []
    mav = mavlink.MAVLink(None, 1, 1)
    framer = gf.TelemetryFramer(mav)
    fields = {
        tm.HEARTBEAT: (2, 1, 0, 129, 4, 3),
        tm.SYS_STATUS: (32769, 32769, 1, 17, 0xFFFF, -1, 0, 3, 4, 5, 0, 0, -1, 0, 0, 0),
        tm.ATTITUDE: (123, 0.0, 0.05, 0.0, 0.0, -0.25, 0.0),
        tm.ACTUATOR_OUTPUT_STATUS: (10**12, 0xFF, 0.01, 0.02, -0.03, 0.04, 0.0, 0.0, 0.05, 0.0,
                                     *(0.0,) * 24),
        tm.SERVO_OUTPUT_RAW: (4000000000, 1600, 1400, 1500, 2000, 0, 0, 1000, 0, 0, *(0,) * 8),
        tm.NAMED_VALUE_FLOAT: (77, -1.5, b"pitch_err"),
        tm.NAMED_VALUE_INT: (78, -3, b"gl_rx_bad"),
    }
    for key in (None, KEY):
        parser = mavlink.MAVLink(None, 255, 190)
        if key:
            install_signing(mav, key)
            install_signing(parser, key, accept_unsigned_ids=())
        for cls, wire in fields.items():
            frame = framer.pack(cls, *wire)
            msg = parser.parse_char(frame)
            assert msg is not None and msg.get_type() == cls.msgname, (cls.msgname, frame)
            assert msg._header.srcSystem == 1 and msg._header.srcComponent == 1
            expected = cls.unpacker.unpack(cls.unpacker.pack(*wire))  # float32 rounding
            got = tuple(getattr(msg, n) for n in cls.ordered_fieldnames)
            flat = []
            for value in got:
                flat += value if isinstance(value, list) else [value]
            assert tuple(flat) == tuple(v.rstrip(b"\0").decode() if isinstance(v, bytes) else v
                                        for v in expected), cls.msgname
            assert bool(msg._header.incompat_flags & 1) == (key is not None)
            sink.append(msg._header.seq)
    assert sink == [s & 0xFF for s in range(len(sink))]  # one sequence shared with pymavlink
    # A frame signed with another key is rejected by the parser.
    other = mavlink.MAVLink(None, 1, 1)
    install_signing(other, OTHER_KEY)
    parser = mavlink.MAVLink(None, 255, 190)
    parser.robust_parsing = True
    install_signing(parser, KEY, accept_unsigned_ids=())
    bad = parser.parse_char(gf.TelemetryFramer(other).pack(tm.ATTITUDE, *fields[tm.ATTITUDE]))
    assert bad.get_type() == "BAD_DATA" and bad.reason == "Invalid signature"


def test_frame_reader_streams_datagrams_mavlink1_and_resync():
    mav2 = mavlink.MAVLink(None, 255, 190)
    ps = mav2.param_set_encode(1, 1, b"DMPFC_H", 7.0, mavlink.MAV_PARAM_TYPE_INT32).pack(mav2)
    ts = mav2.timesync_encode(0, -5).pack(mav2)
    hb = mav2.heartbeat_encode(6, 8, 0, 0, 0).pack(mav2)
    wanted = (mavlink.MAVLINK_MSG_ID_PARAM_SET, mavlink.MAVLINK_MSG_ID_TIMESYNC)
    # A byte stream cut anywhere: every frame once, decoded as pymavlink would.
    stream = hb + ps + ts
    for cut in range(1, len(stream)):
        reader = gf.FrameReader(wanted, datagram=False)
        got = reader.feed(stream[:cut]) + reader.feed(stream[cut:])
        assert [m.get_type() for m in got] == ["PARAM_SET", "TIMESYNC"], cut
        assert reader.messages == 3 and reader.bad == 0
    (m,) = gf.FrameReader(wanted, datagram=False).feed(ps)
    assert (_text(m.param_id), m.param_value, m.target_system, m.get_srcSystem()) == ("DMPFC_H", 7.0, 1, 255)
    # A datagram ends what it carries.
    reader = gf.FrameReader(wanted, datagram=True)
    assert reader.feed(ps[:-3]) == [] and reader.truncated == 1
    assert [x.get_type() for x in reader.feed(ts)] == ["TIMESYNC"]
    # A corrupt frame right before a good one: the good one survives.
    bad = bytearray(ps)
    bad[12] ^= 0xFF
    reader = gf.FrameReader(wanted, datagram=True)
    assert [x.get_type() for x in reader.feed(bytes(bad) + ts)] == ["TIMESYNC"] and reader.bad >= 1
    # MAVLink 1 framing is understood too.
    mav1 = mavlink.MAVLink(None, 255, 190)
    v1 = mav1.timesync_encode(0, 42).pack(mav1, force_mavlink1=True)
    assert v1[0] == 0xFE
    (m,) = gf.FrameReader(wanted, datagram=True).feed(v1)
    assert m.ts1 == 42


# ------------------------------------------------------------ parameters (in-process)
def test_parameter_table_bounds_types_and_safe_point(tmp_path):
    cfg, fs = _in_process(tmp_path, "", "params")
    try:
        loop = fs.loop
        params = FlightParameters(cfg, loop)
        assert [s.name for s in params.specs] == PARAM_NAMES and len(params) == 8
        i = params.index_of
        r = params.set(i("FIN_LIMIT_RAD"), 0.5)
        assert not r.accepted and r.value == 0.05 and loop.fin_limit_rad == 0.05
        assert "out of range" in r.message
        r = params.set(i("DMPFC_H"), 4.5)
        assert not r.accepted and r.value == 5 and "not an integer" in r.message
        assert not params.set(i("PITCH_REF_RAD"), math.nan).accepted
        r = params.set(i("PITCH_REF_RAD"), 0.03)
        assert r.accepted and loop.reference_override == 0.03 and params.value(i("REF_SOURCE")) == 1
        params.set(i("REF_SOURCE"), 0)
        assert loop.reference_override is None and params.value(i("PITCH_REF_RAD")) == 0.03
        assert params.set(i("FS_MISSED_CYC"), 7).accepted and loop.rules.missed_cycles_to_failsafe == 7
        # In closed loop a redesign waits for the safe point.
        loop.mode_state = loop.mode_state._replace(mode=Mode.ACTIVE)
        before = loop.controller
        r = params.set(i("DMPFC_TR_S"), 3.0)
        assert r.accepted and "pending" in r.message and loop.controller is before
        assert loop.pending_controller.dmpfc.reference_time_s == 3.0
        r = params.set(i("CTRL_LAW"), 1)
        assert r.accepted and loop.pending_controller.law == "compensator"
        assert params.value(i("DMPFC_TR_S")) == 3.0  # kept for a switch back
        # An impossible design is refused and changes nothing.

        def no_design(*args):
            raise DesignError("coincidence horizon below the relative order")

        strict = FlightParameters(cfg, loop, build=no_design)
        pending = loop.pending_controller
        r = strict.set(i("DMPFC_H"), 2)
        assert not r.accepted and r.value == 5 and "relative order" in r.message
        assert loop.pending_controller is pending
    finally:
        fs.close()


def test_parameter_protocol_and_commands(link):
    fs, gs, gyro = link
    # Full list with index and count.
    gs.mav.param_request_list_send(1, 1)
    values = [m for m in _run_ticks(fs, gs, 40) if m.get_type() == "PARAM_VALUE"]
    assert [_text(m.param_id) for m in values] == PARAM_NAMES
    assert [m.param_index for m in values] == list(range(8))
    assert {m.param_count for m in values} == {8}
    assert {_text(m.param_id): m.param_type for m in values}["DMPFC_H"] == mavlink.MAV_PARAM_TYPE_INT32
    # Read by name and by index; a set for another system is not for us.
    gs.mav.param_request_read_send(1, 1, b"DMPFC_TR_S", -1)
    gs.mav.param_request_read_send(1, 1, b"", 2)
    gs.mav.param_set_send(7, 1, b"FIN_LIMIT_RAD", 0.02, mavlink.MAV_PARAM_TYPE_REAL32)
    got = [m for m in _run_ticks(fs, gs, 15) if m.get_type() == "PARAM_VALUE"]
    assert [(_text(m.param_id), m.param_value) for m in got] == [("DMPFC_TR_S", 7.0),
                                                                ("FIN_LIMIT_RAD", pytest.approx(0.05))]
    # Refused set: answered with the unchanged value, and said why.
    gs.mav.param_set_send(1, 1, b"FIN_LIMIT_RAD", 0.3, mavlink.MAV_PARAM_TYPE_REAL32)
    out = _run_ticks(fs, gs, 15)
    pv = [m for m in out if m.get_type() == "PARAM_VALUE"]
    assert len(pv) == 1 and pv[0].param_value == pytest.approx(0.05) and fs.loop.fin_limit_rad == 0.05
    texts = " ".join(_text(m.text) for m in out if m.get_type() == "STATUSTEXT")
    assert "FIN_LIMIT_RAD refused" in texts
    # Accepted set: both the parameter and the one it switched.
    gs.mav.param_set_send(1, 1, b"PITCH_REF_RAD", 0.04, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = [m for m in _run_ticks(fs, gs, 15) if m.get_type() == "PARAM_VALUE"]
    assert [(_text(m.param_id), round(_value(m), 6)) for m in pv] == [("PITCH_REF_RAD", 0.04),
                                                                          ("REF_SOURCE", 1.0)]
    assert fs.loop.reference_override == pytest.approx(0.04)

    def ack(command, *params, target=1, with_gyro=True):
        p = list(params) + [0.0] * (7 - len(params))
        gs.mav.command_long_send(target, 1, command, 0, *p)
        return [m for m in _run_ticks(fs, gs, 15, gyro if with_gyro else None)
                if m.get_type() == "COMMAND_ACK"]

    arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
    (a,) = ack(arm, 1.0, with_gyro=False)  # no gyro yet
    assert (a.result, a.result_param2) == (mavlink.MAV_RESULT_DENIED, gv.DENY_NO_GYRO)
    assert (a.target_system, a.target_component) == (255, 190)
    (a,) = ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.ACTIVE,
               with_gyro=False)
    assert (a.result, a.result_param2) == (mavlink.MAV_RESULT_DENIED, gv.DENY_NO_GYRO)
    _run_ticks(fs, gs, 3, gyro)
    (a,) = ack(arm, 1.0)
    assert a.result == mavlink.MAV_RESULT_ACCEPTED
    _run_ticks(fs, gs, 15, gyro)
    assert fs.loop.mode_state.mode == Mode.ACTIVE
    (a,) = ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.FAILSAFE)
    assert (a.result, a.result_param2) == (mavlink.MAV_RESULT_DENIED, gv.DENY_MODE)
    # Nonsense numbers are answered too (not a handler error without an ACK).
    for base, custom, reason in ((math.nan, 1.0, gv.DENY_BAD_PARAM), (1e12, 1.0, gv.DENY_BAD_PARAM),
                                 (1.0, math.nan, gv.DENY_MODE), (1.0, 3e9, gv.DENY_MODE),
                                 (1.0, 1.5, gv.DENY_MODE)):
        (a,) = ack(mavlink.MAV_CMD_DO_SET_MODE, base, custom)
        assert (a.result, a.result_param2) == (mavlink.MAV_RESULT_DENIED, reason), (base, custom)
    assert fs.ground_link.handler_errors == 0
    (a,) = ack(mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, Mode.STANDBY)
    assert a.result == mavlink.MAV_RESULT_ACCEPTED
    assert fs.loop.mode_state.mode == Mode.STANDBY and not fs.loop.mode_state.armed
    (a,) = ack(mavlink.MAV_CMD_NAV_TAKEOFF)
    assert a.result == mavlink.MAV_RESULT_UNSUPPORTED
    assert ack(arm, 1.0, target=9) == []  # another vehicle's command: no answer
    # TIMESYNC request answered with our time and their ts1; a reply is not answered.
    gs.mav.timesync_send(0, 123456)
    gs.mav.timesync_send(5, 654321)
    ts = [m for m in _run_ticks(fs, gs, 15) if m.get_type() == "TIMESYNC"]
    assert [m.ts1 for m in ts] == [123456] and ts[0].tc1 > 0


def test_parameter_list_unasked_at_start_and_for_a_new_ground_station(tmp_path):
    """Sent once when the link starts and on a ground station's first HEARTBEAT (and its first
    after a silence): a client has the list before its own fetch asks (README, MAVProxy)."""
    gs = GroundStation()
    cfg, fs = _in_process(tmp_path, gs.url, f"unasked-{os.getpid()}")

    def listed(out) -> list[int]:
        return sorted(m.param_index for m in out if m.get_type() == "PARAM_VALUE")

    def heartbeat(mav_type: int) -> None:
        gs.mav.heartbeat_send(mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    try:
        everything = list(range(len(SPECS)))
        # At start, unasked; inline at most INLINE_PARAMS_PER_TICK a tick (loopback delivers in the send).
        per_tick = []
        for _ in range(10):
            fs.loop(None)
            fs.ground_link(None)
            per_tick.append(listed(gs.poll(0.0)))
        assert sorted(i for tick in per_tick for i in tick) == everything
        assert max(len(tick) for tick in per_tick) == INLINE_PARAMS_PER_TICK < len(SPECS)
        assert listed(_run_ticks(fs, gs, 10)) == []           # once
        # The silence is the link's to set: an hour while the station keeps talking (so no stall of
        # this machine makes its second HEARTBEAT a new contact), then none before its next one.
        params = fs.ground_link.params
        params.silence_ns = 3600 * 10**9
        heartbeat(mavlink.MAV_TYPE_GCS)
        assert listed(_run_ticks(fs, gs, 10)) == everything   # a new station's first HEARTBEAT
        heartbeat(mavlink.MAV_TYPE_GCS)
        heartbeat(mavlink.MAV_TYPE_FIXED_WING)                # not a ground station
        assert listed(_run_ticks(fs, gs, 10)) == []           # within the silence: the same contact
        params.silence_ns = 0                                 # any gap now is a silence
        heartbeat(mavlink.MAV_TYPE_GCS)
        assert listed(_run_ticks(fs, gs, 10)) == everything   # back after a silence
    finally:
        fs.close()
        gs.close()


def test_controller_change_waits_for_the_safe_point(link):
    fs, gs, gyro = link
    fs.loop.pending_arm = True
    _run_ticks(fs, gs, 15, gyro)
    assert fs.loop.mode_state.mode == Mode.ACTIVE
    flying = fs.loop.controller
    gs.mav.param_set_send(1, 1, b"DMPFC_TR_S", 2.5, mavlink.MAV_PARAM_TYPE_REAL32)
    out = _run_ticks(fs, gs, 10, gyro)
    assert [m.param_value for m in out if m.get_type() == "PARAM_VALUE"] == [2.5]
    assert fs.loop.controller is flying and fs.loop.mode_state.mode == Mode.ACTIVE
    # The STATUSTEXT that says so is longer than 50 bytes: chunks, in order, that join up.
    chunks = [m for m in out if m.get_type() == "STATUSTEXT" and m.id != 0]
    assert [m.chunk_seq for m in chunks] == list(range(len(chunks))) and len(chunks) >= 2
    assert len({m.id for m in chunks}) == 1
    joined = "".join(_text(m.text) for m in chunks)
    assert joined == ("DMPFC_TR_S = 2.5 s (pending: applied at the next safe point, "
                      "when not in active control)")
    gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
    out = _run_ticks(fs, gs, 20, gyro)
    assert fs.loop.mode_state.mode == Mode.STANDBY
    assert fs.loop.controller.dmpfc.reference_time_s == 2.5 and fs.loop.pending_controller is None
    assert "controller updated" in " ".join(_text(m.text) for m in out if m.get_type() == "STATUSTEXT")


def test_heartbeat_sys_status_and_telemetry_content(link):
    fs, gs, gyro = link
    fs.loop.pending_arm = True
    fs.loop.reference_override = 0.02
    msgs = _run_ticks(fs, gs, 110, gyro)  # 110 ground-link ticks: 2.2 s of its schedule
    kinds = {m.get_type() for m in msgs}
    assert {"HEARTBEAT", "SYS_STATUS", "ATTITUDE", "ACTUATOR_OUTPUT_STATUS", "SERVO_OUTPUT_RAW",
            "NAMED_VALUE_FLOAT", "NAMED_VALUE_INT"} <= kinds
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC)
    assert (hb._header.srcSystem, hb._header.srcComponent) == (1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    assert hb.custom_mode == Mode.ACTIVE and hb.system_status == mavlink.MAV_STATE_ACTIVE
    assert hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    st = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    assert st.onboard_control_sensors_present & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    assert st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    named = {_text(m.name): m.value for m in msgs if m.get_type().startswith("NAMED_VALUE")}
    assert named["pitch_ref"] == pytest.approx(0.02)
    assert named["pitch_err"] == pytest.approx(0.02 - fs.loop.ctrl_state.pitch_rad, abs=1e-3)
    aos = [m for m in msgs if m.get_type() == "ACTUATOR_OUTPUT_STATUS"][-1]
    assert aos.active == 0x0F and aos.actuator[:4] == pytest.approx(list(fs.loop.fins), abs=1e-3)
    assert fs.loop.fins != (0.0, 0.0, 0.0, 0.0)  # closed loop toward 0.02 rad: fins move
    assert {"slips", "overruns", "gl_rx_bad", "gl_unsign", "gl_badsig", "gl_txdrop"} <= set(named)
    # Gyro lost: failsafe, and HEARTBEAT / SYS_STATUS / STATUSTEXT say so.
    msgs = _run_ticks(fs, gs, 110)
    hb = [m for m in msgs if m.get_type() == "HEARTBEAT"][-1]
    assert hb.custom_mode == Mode.FAILSAFE and hb.system_status == mavlink.MAV_STATE_CRITICAL
    st = [m for m in msgs if m.get_type() == "SYS_STATUS"][-1]
    assert not st.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO
    texts = [(m.severity, _text(m.text)) for m in msgs if m.get_type() == "STATUSTEXT"]
    assert any(sev <= 2 and "FAILSAFE" in t for sev, t in texts), texts


def test_sys_status_counts_rejected_frames_only_and_health_texts_name_the_kind(link):
    """errors_count1 is rejected input: a lost sample (seq_gap, frames_lost) is no
    rejection, and a send error is told as tx, not rx."""
    fs, gs, gyro = link
    for _ in range(3):
        gyro.sample()
        fs.loop(None)
    gyro.seq += 2  # two samples lost (within [gyro_stream].max_counter_delta): seq_gap 1, frames_lost 2
    gyro.sample()
    good = CODEC.encode_gyro_pitch_rate(0.0, gyro.seq & 0xFF)
    gyro.bus.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, is_extended_id=False,
                              data=bytes(good[:7]) + bytes([good[7] ^ 0x5A])))  # a bad CRC
    fs.loop(None)
    fs.link.send_errors += 2  # as a full bus's send() would count them
    counters = fs.link.counters()
    assert counters["seq_gap"] == 1 and counters["frames_lost"] == 2 and counters["crc"] == 1
    health = next(t for g in fs.executive.groups if g.name == "health" for t in g.tasks
                  if type(t).__name__ == "HealthMonitor")
    health(None)
    texts = [text for _, text in fs.loop.events]
    assert "CAN rx: 1 rejected: crc (total 1)" in texts, texts
    assert "CAN rx: 2 frames_lost (total 2)" in texts and "CAN tx: 2 send error(s) (total 2)" in texts
    st = [m for m in _run_ticks(fs, gs, 110) if m.get_type() == "SYS_STATUS"][-1]
    assert st.errors_count1 == 1  # the bad CRC only


def test_garbage_and_truncated_packets_are_counted_and_bounded(tmp_path):
    # Inline: the receive work is spread over calls. A buffer that holds the whole
    # burst ([mavlink].rx_buffer_bytes), so the kernel drops none of it.
    gs = GroundStation()
    _, fs = _in_process(tmp_path, gs.url, f"garbage{os.getpid()}", rx_buffer_bytes=1 << 20)
    try:
        assert fs.ground_link.transport.rx_buffer_granted >= 1 << 20
        _run_ticks(fs, gs, 20)  # the station learns the FCC's address and has the unasked parameter list
        _garbage_then_a_request(fs, gs)
    finally:
        fs.close()
        gs.close()


def _garbage_then_a_request(fs, gs):
    rng = random.Random(7)
    mav = gs.codec()
    good = mav.param_request_read_encode(1, 1, b"DMPFC_H", -1).pack(mav)
    for _ in range(60):
        gs.send_raw(rng.randbytes(rng.randint(1, 1000)))
        gs.send_raw(good[:rng.randint(1, len(good) - 1)])
        gs.send_raw(b"\xfd\xff" + rng.randbytes(20))  # a header that promises 255 bytes
    gs.send_raw(good)
    durations = []  # CPU time: the work per call, whatever else the machine runs
    answers = []
    gc.collect()
    gc.disable()  # as in the executive: a collection here is not the link's cost
    try:
        for _ in range(1000):  # 180 datagrams at most 8 per call on 2 of every 5 calls
            t0 = time.thread_time_ns()
            fs.ground_link(None)
            durations.append(time.thread_time_ns() - t0)
            answers += [m for m in gs.poll(0.0) if m.get_type() == "PARAM_VALUE"]
            if answers:
                break
    finally:
        gc.enable()
    c = fs.ground_link.counters()
    assert answers and _text(answers[0].param_id) == "DMPFC_H"  # the good packet after the garbage
    assert c["rx_bad"] + c["rx_truncated"] >= 120 and c["handler_errors"] == 0
    assert c["rx_budget_hits"] > 0  # the work was spread over several calls ...
    assert max(durations) < 2e6     # ... each bounded (budget 150 us + one datagram's parse)


def test_signing_in_process(tmp_path):
    key_file = tmp_path / "fcc.key"
    write_signing_key(key_file, KEY)
    gs = GroundStation(key=KEY)
    cfg, fs = _in_process(tmp_path, gs.url, "signing", signing_key_file=str(key_file))
    try:
        out = _run_ticks(fs, gs, 10)
        assert out and all(f & 1 for f in gs.raw_flags)  # everything we hear is signed ...
        assert gs.bad == 0                                # ... with the shared key
        unsigned, stranger = gs.codec(None), gs.codec(OTHER_KEY)
        unsigned.param_set_send(1, 1, b"FIN_LIMIT_RAD", 0.03, mavlink.MAV_PARAM_TYPE_REAL32)
        stranger.param_set_send(1, 1, b"FIN_LIMIT_RAD", 0.03, mavlink.MAV_PARAM_TYPE_REAL32)
        unsigned.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        unsigned.param_request_read_send(1, 1, b"FIN_LIMIT_RAD", -1)  # harmless: answered
        out = _run_ticks(fs, gs, 15)
        assert [m.get_type() for m in out if m.get_type() in ("PARAM_VALUE", "COMMAND_ACK")] == \
            ["PARAM_VALUE"]
        assert fs.loop.fin_limit_rad == 0.05
        c = fs.ground_link.counters()
        assert (c["unsigned_rejected"], c["bad_signature_rejected"]) == (2, 1)
        # A forged packet far in the future must not lock the real station out.
        forger = gs.codec(OTHER_KEY)
        forger.signing.timestamp += 10**9
        forger.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0, 0)
        gs.mav.param_set_send(1, 1, b"FIN_LIMIT_RAD", 0.03, mavlink.MAV_PARAM_TYPE_REAL32)
        packet = gs.mav.command_long_encode(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0,
                                            0, 0, 0, 0, 0, 0, 0).pack(gs.mav)
        gs.send_raw(packet)
        gs.send_raw(packet)  # the replay is rejected
        out = _run_ticks(fs, gs, 15)
        assert [m.get_type() for m in out if m.get_type() in ("PARAM_VALUE", "COMMAND_ACK")] == \
            ["PARAM_VALUE", "COMMAND_ACK"]
        assert fs.loop.fin_limit_rad == pytest.approx(0.03)
        assert fs.ground_link.counters()["bad_signature_rejected"] == 3  # stranger, forger, replay
    finally:
        fs.close()
        gs.close()


def test_udpin_answers_the_station_it_heard(tmp_path):
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    cfg, fs = _in_process(tmp_path, f"udpin:127.0.0.1:{port}", "udpin")
    gs, noise = GroundStation(), socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        assert _run_ticks(fs, gs, 10) == []  # nobody heard yet: nothing sent anywhere
        assert fs.ground_link.transport.tx_dropped > 0
        gs.peer = ("127.0.0.1", port)
        gs.mav.param_request_read_send(1, 1, b"DMPFC_H", -1)
        noise.sendto(b"\xfd\x09garbage-from-elsewhere", ("127.0.0.1", port))  # proves nothing
        out = _run_ticks(fs, gs, 10)
        assert "PARAM_VALUE" in {m.get_type() for m in out}
        assert fs.ground_link.transport.peer == gs.sock.getsockname()
    finally:
        noise.close()
        fs.close()
        gs.close()


def test_serial_full_buffer_and_unplug_in_process(tmp_path):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    cfg, fs = _in_process(tmp_path, path, "serial")
    os.close(slave)
    try:
        g = fs.ground_link
        assert isinstance(g.transport, gt.SerialTransport) and g.transport.fd >= 0
        durations = []  # CPU time per call
        for _ in range(3000):  # nobody reads the master: the tty buffer fills
            t0 = time.thread_time_ns()
            g(None)
            durations.append(time.thread_time_ns() - t0)
            if g.transport.tx_dropped > 20:
                break
        assert g.transport.tx_dropped > 20 and max(durations) < 5e6
        # What did go out is whole packets: a ground station parses it all cleanly.
        gs = GroundStation(fd=master)
        msgs = []
        while True:
            got = gs.poll(0.05)
            if not got:
                break
            msgs += got
        for _ in range(20):
            g(None)
            msgs += gs.poll(0.01)
        msgs += gs.collect(0.1)
        assert len(msgs) > 50 and gs.bad == 0
        os.close(master)  # unplugged
        master = -1
        for _ in range(20):
            t0 = time.thread_time_ns()
            g(None)
            durations.append(time.thread_time_ns() - t0)
        assert g.transport.link_errors >= 1 and g.transport.fd < 0
        assert max(durations[-20:]) < 5e6
    finally:
        if master >= 0:
            os.close(master)
        fs.close()


def test_no_reference_cycles_per_tick(link):
    # The executive runs with the garbage collector off: a tick must not leave cycles behind.
    fs, gs, gyro = link
    gc.collect()
    gc.disable()
    try:
        gs.mav.param_request_list_send(1, 1)
        gs.mav.timesync_send(0, 1)
        gs.send_raw(b"\xfe\x05garbage")
        _run_ticks(fs, gs, 400, gyro)
        assert gc.collect() < 50
    finally:
        gc.enable()


# ------------------------------------------------------------ flightsw run processes
def test_ground_link_over_a_pseudo_terminal(tmp_path):
    master, slave = os.openpty()
    path = os.ttyname(slave)
    proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args(f"pty{os.getpid()}"),
                                   "--mavlink", path, "--set", "modes.auto_arm=false",
                                   "--duration", "40")
    gs = GroundStation(fd=master)
    try:
        hb = gs.wait("HEARTBEAT", START_TIMEOUT_S, _past_boot)
        assert hb is not None, err.read_text()
        os.close(slave)
        slave = -1
        assert hb.type == mavlink.MAV_TYPE_FIXED_WING and hb.custom_mode == Mode.STANDBY
        gs.mav.param_request_list_send(1, 1)
        names = set()
        end = time.monotonic() + 5
        while len(names) < 8 and time.monotonic() < end:
            for m in gs.poll(0.1):
                if m.get_type() == "PARAM_VALUE":
                    names.add(_text(m.param_id))
                    assert m.param_count == 8
        assert names == set(PARAM_NAMES)
        gs.mav.param_set_send(1, 1, b"ACT_GOOD_SMP", 0, mavlink.MAV_PARAM_TYPE_INT32)
        assert _value(gs.param("ACT_GOOD_SMP")) == 10
        gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        ack = gs.wait("COMMAND_ACK")
        assert (ack.result, ack.result_param2) == (mavlink.MAV_RESULT_DENIED, gv.DENY_NO_GYRO)
        gs.mav.timesync_send(0, 99)
        assert gs.wait("TIMESYNC").ts1 == 99
        assert gs.bad == 0
    finally:
        if slave >= 0:
            os.close(slave)
        os.close(master)  # the radio is unplugged: the FCC flies on
    # It tells the failure when its next write finds the pty gone (one link period): waited
    # for, not slept on, so a stalled host does not stop it before it noticed.
    end = time.monotonic() + 30.0
    while "failed" not in err.read_text() and time.monotonic() < end and proc.poll() is None:
        time.sleep(0.05)
    result = _stop(proc, err, summary)
    log = err.read_text()
    assert "failed" in log and re.search(r"'link_errors': [1-9]", log), log[-2000:]
    control = result["executive"]["groups"]["control"]
    assert control["count"] > 0 and result["executive"]["task_errors"] == 0


FLOOD_ANSWER_S = 0.2  # a request after (or during) a flood is answered within this


def _field_report_flood(gs: GroundStation, seconds: float, rng: random.Random,
                        good: bytes) -> tuple[int, list]:
    """The flood of the field report, from the station's own address: random
    datagrams of 1-600 bytes and truncated packets, ~4,000 datagrams/s."""
    sent, heard = 0, []
    start = time.monotonic()
    while time.monotonic() - start < seconds:
        for _ in range(10):
            gs.send_raw(rng.randbytes(rng.randint(1, 600)))
            gs.send_raw(good[:rng.randint(1, len(good) - 1)])
            sent += 2
        heard += gs.poll(0.005)
    return sent, heard


def _time_to_answer(gs: GroundStation, mav, index: int, heard: list, answerer: int,
                    timeout_s: float = 10.0) -> tuple[float, float, float]:
    """Ask for parameter ``index``: (asked, answered) monotonic times of its PARAM_VALUE,
    and how long the ``answerer`` process waited for a CPU meanwhile."""
    waited = runqueue_wait_s(answerer)
    asked = time.monotonic()
    mav.param_request_read_send(1, 1, b"", index)
    answer = gs.wait("PARAM_VALUE", timeout_s, lambda m: m.param_index == index, seen=heard)
    got = answer.rx_monotonic_s if answer is not None else math.inf
    return asked, got, runqueue_wait_s(answerer) - waited


def _late(meter: StallMeter, answers: list, budget_s: float) -> list:
    """The answers later than the budget plus what the host itself took meanwhile
    (the test process's stalls and the answerer's wait for a CPU)."""
    late = []
    for asked, got, waited in answers:
        allowed = budget_s + meter.stalled_s(asked, got) + waited
        if got - asked > allowed:
            late.append((round(got - asked, 3), round(allowed, 3)))
    return late


def _flood_texts(heard: list) -> tuple[list, list]:
    """The STATUSTEXTs saying a flood started, and those saying it ended."""
    texts = [_text(m.text) for m in heard if m.get_type() == "STATUSTEXT"]
    return ([t for t in texts if t.startswith("ground rx: flood:")],
            [t for t in texts if t.startswith("ground rx: flood over")])


def _wait_flood_over(gs: GroundStation, heard: list, timeout_s: float = 10.0) -> None:
    """After a flood: every flood said to have started is said to have ended (a quiet
    second ends it, by itself)."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        starts, ends = _flood_texts(heard)
        if starts and len(ends) == len(starts):
            return
        heard += gs.poll(0.1)
    raise AssertionError(f"no end of the flood said within {timeout_s} s: {_flood_texts(heard)}")


def _ground_process(proc: subprocess.Popen) -> int:
    """The ground-link process of a ``flightsw run`` (its one child beside its designer process)."""
    children = [c for c in open(f"/proc/{proc.pid}/task/{proc.pid}/children").read().split()
                if b"flightsw.ground.process" in open(f"/proc/{c}/cmdline", "rb").read()]
    assert len(children) == 1, children
    return int(children[0])


def test_serial_noise_then_a_packet_is_answered_within_a_link_period(tmp_path):
    master, slave = os.openpty()
    proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args(f"noise{os.getpid()}"),
                                   "--mavlink", os.ttyname(slave), "--duration", "60")
    gs = GroundStation(fd=master)
    link_period_s = 1 / 50  # [mavlink].link_rate_hz
    rng = random.Random(3)
    answers = []
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None, err.read_text()
        answerer = _ground_process(proc)
        with StallMeter() as meter:
            for trial in range(10):
                # 0.3 s of noise at about a 57,600-baud radio's rate, counted in writes (what a
                # wall window holds shrinks when the host is slow to run this loop)
                for _ in range(15):
                    os.write(master, rng.randbytes(115))
                    gs.poll(0.02)
                # The noise ends in a header that promises 255 more bytes: a reader that
                # waited for them would hold the packet until the next one.
                os.write(master, b"\xfd\xff\x00\x00\x07\x01\x01")
                answers.append(_time_to_answer(gs, gs.mav, trial % len(SPECS), [], answerer))
            late = _late(meter, answers, link_period_s)
    finally:
        os.close(master)
        os.close(slave)
        result = _stop(proc, err, summary)
    waits = sorted(got - asked for asked, got, _ in answers)
    print(f"serial: answered {waits[5] * 1e3:.1f} ms (median), {waits[-1] * 1e3:.1f} ms (worst) "
          f"after the noise")
    assert not late, f"later than one link period ({link_period_s} s) after the noise: {late}"
    print(f"serial: {result['ground_link']['rx_bad']} bad packets counted in the noise")
    assert result["ground_link"]["rx_bad"] > 100


def test_after_a_flood_the_station_is_answered_at_once_and_control_timing_is_unchanged(tmp_path):
    gs = GroundStation()
    flight_log = tmp_path / "flood.log"
    proc, err, summary = _flightsw(tmp_path, "--can-interface", "virtual", "--can-channel",
                                   f"flood{os.getpid()}", "--log", str(flight_log),
                                   "--mavlink", gs.url, "--duration", "60")
    heard: list = []
    answers = []
    floods = []
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None, err.read_text()
        gs.collect(1.5)
        rng = random.Random(11)
        mav = gs.codec()
        good = mav.param_request_read_encode(1, 1, b"DMPFC_H", -1).pack(mav)
        answerer = _ground_process(proc)
        # The machine's own floor in each window: how much worse the host itself got.
        # Telemetry's senders (the flight process's snapshot, the ground-link process's frames):
        # how long they waited for a CPU is what the host took from the telemetry rate.
        senders = (proc.pid, answerer)
        with StallMeter() as meter:
            with MachineFloor(1.5) as quiet_floor:
                quiet_start = time.monotonic_ns()
                quiet_marks = [runqueue_wait_s(pid) for pid in senders]
                heard += gs.collect(1.5)
            with MachineFloor(10.0) as flood_floor:
                for trial in range(20):  # the field report's 2.5 s, then 0.4 s: the buffer fills in 0.05 s
                    start = time.monotonic_ns()
                    waited = [runqueue_wait_s(pid) for pid in senders]
                    if trial == 0:
                        quiet_waited = sum(runqueue_wait_s(pid) - w for pid, w in zip(senders, quiet_marks))
                    sent, got = _field_report_flood(gs, 2.5 if trial == 0 else 0.4, rng, good)
                    floods.append((start, time.monotonic_ns(), sent,
                                   sum(runqueue_wait_s(pid) - w for pid, w in zip(senders, waited))))
                    heard += got
                    answers.append(_time_to_answer(gs, mav, trial % len(SPECS), heard, answerer))
                late = _late(meter, answers, FLOOD_ANSWER_S)
        _wait_flood_over(gs, heard)
    finally:
        result = _stop(proc, err, summary)
    # Telemetry kept flowing through the field report's flood: at least half the quiet rate.
    # Counted in the seconds the host left the station (this process: the meter) and the
    # senders (their wait for a CPU): a stall of either moves arrivals, not the rate sent.
    first = floods[0]

    def attitudes(start_ns: int, end_ns: int) -> int:
        return sum(m.get_type() == "ATTITUDE" and start_ns / 1e9 < m.rx_monotonic_s < end_ns / 1e9 for m in heard)

    def window_s(start_ns: int, end_ns: int, waited_s: float) -> tuple[float, float]:
        """The window's seconds, and those the host did not take."""
        total_s = (end_ns - start_ns) / 1e9
        return total_s, max(0.0, total_s - meter.stalled_s(start_ns / 1e9, end_ns / 1e9) - waited_s)

    quiet_n, flood_n = attitudes(quiet_start, first[0]), attitudes(first[0], first[1])
    quiet_s, quiet_usable_s = window_s(quiet_start, first[0], quiet_waited)
    flood_s, flood_usable_s = window_s(first[0], first[1], first[3])
    quiet_rate = quiet_n / quiet_s  # the lower estimate: the flood is judged against no more
    facts = (quiet_n, quiet_s, quiet_usable_s, flood_n, flood_s, flood_usable_s)
    assert quiet_n > 5 * quiet_usable_s and flood_n > 0.5 * quiet_rate * flood_usable_s, facts
    waits = sorted(got - asked for asked, got, _ in answers)
    print(f"answer after the flood: median {waits[10] * 1e3:.1f} ms, worst {waits[-1] * 1e3:.1f} ms; "
          f"{sum(f[2] for f in floods)} datagrams sent")
    assert not late, f"answered later than {FLOOD_ANSWER_S} s after the flood (s, host stall): {late}"
    g = result["ground_link"]
    starts, ends = _flood_texts(heard)
    # Said once a flood, when it starts and when it ends; counted; recovered by itself.
    assert g["rx_floods"] >= 1 and len(starts) == len(ends) == g["rx_floods"], (starts, ends)
    assert g["rx_bad_datagrams"] > 1000 and g["rx_flood_dropped"] == 0  # all from the station
    ex = result["executive"]
    assert ex["task_errors"] == 0
    import numpy as np

    from flightsw.app.flight_log import read_flight_log
    _, cols = read_flight_log(flight_log)
    release, perr = cols["release_ns"], cols["period_error_ns"] / 1e3
    quiet = perr[(release > quiet_start) & (release < floods[0][0])]
    flooded = np.concatenate([perr[(release > a) & (release < b)] for a, b, *_ in floods])
    assert len(quiet) > 50 and len(flooded) > 500  # of ~150 and ~1,000 cycles
    p99_quiet, p99_flood = np.percentile(quiet, 99), np.percentile(flooded, 99)
    host_worse_us = max(0.0, flood_floor.result["p99_us"] - quiet_floor.result["p99_us"])
    print(f"control period error p99: quiet {p99_quiet:.0f} us, flood {p99_flood:.0f} us; "
          f"the machine's floor: quiet {quiet_floor.result['p99_us']:.0f} us, "
          f"flood {flood_floor.result['p99_us']:.0f} us")
    # The flood is the ground-link process's work, at normal priority: the 100 Hz
    # releases do not move, beyond what the host itself got worse by meanwhile.
    # Margin for a loaded machine (more without SCHED_FIFO).
    margin_us = 500 if "SCHED_FIFO 80 applied" in err.read_text() else 2000
    assert p99_flood < p99_quiet + margin_us + host_worse_us


#: Floods until SIGTERM (or ``seconds``, a cap) and prints the datagrams sent and the seconds it flooded.
_FLOODER = textwrap.dedent("""
    import random, signal, socket, sys, time
    port, rate, seconds = int(sys.argv[1]), int(sys.argv[2]), float(sys.argv[3])
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    rng = random.Random(5)
    pool = [rng.randbytes(rng.randint(1, 600)) for _ in range(512)]
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    burst = max(1, rate // 1000)  # a burst a millisecond: no burst overfills a socket buffer
    start = time.monotonic()
    sent = 0
    while not stop and time.monotonic() - start < seconds:
        wait = start + sent / rate - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        for k in range(burst):
            sock.sendto(pool[(sent + k) % 512], ("127.0.0.1", port))
        sent += burst
    print(sent, time.monotonic() - start)
""")


def test_a_flood_from_another_address_never_delays_the_station(tmp_path):
    gs = GroundStation()
    proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args(f"flood2{os.getpid()}"),
                                   "--mavlink", gs.url, "--duration", "60")
    rate = 20_000  # five times the field report's flood
    wanted = 30    # requests during the flood (~3 s of it on a quiet machine), counted, not timed
    answers = []
    heard: list = []
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None, err.read_text()
        mav = gs.codec()
        answerer = _ground_process(proc)
        cpu_before = cpu_time_s(answerer)
        # It floods until told to stop (60 s at most): as long as the requests take, however
        # slowly a loaded host lets them come.
        flooder = subprocess.Popen([sys.executable, "-c", _FLOODER, str(gs.peer[1]), str(rate), "60"],
                                   stdout=subprocess.PIPE, text=True)
        with StallMeter() as meter:
            time.sleep(0.3)
            k = 0
            while flooder.poll() is None and k < wanted:
                answers.append(_time_to_answer(gs, mav, k % len(SPECS), heard, answerer))
                k += 1
                heard += gs.poll(0.1)
            late = _late(meter, answers, FLOOD_ANSWER_S)
        flooding = flooder.poll() is None  # still flooding after the last request
        flooder.terminate()
        sent_text, seconds_text = flooder.communicate(timeout=30)[0].split()
        sent, seconds = int(sent_text), float(seconds_text)
        _wait_flood_over(gs, heard)
        cpu_s = cpu_time_s(answerer) - cpu_before
    finally:
        result = _stop(proc, err, summary)
    g = result["ground_link"]
    rejected = g["rx_flood_dropped"] + g["rx_bad_datagrams"]
    waits = sorted(got - asked for asked, got, _ in answers)
    print(f"{len(answers)} requests during a {sent / seconds:,.0f} datagram/s flood: answered in "
          f"median {waits[len(waits) // 2] * 1e3:.1f} ms, worst {waits[-1] * 1e3:.1f} ms; "
          f"{rejected / seconds:,.0f} garbage datagrams rejected per second "
          f"({g['rx_flood_dropped']} of them unread), {rejected / max(cpu_s, 1e-3):,.0f} per CPU second")
    assert len(answers) == wanted and flooding and not late, (len(answers), flooding, late)
    # Flooded: the stranger's datagrams were dropped unread (the drain rate itself
    # is a figure of tools/bench_ground_link.py, not of a test).
    assert g["rx_floods"] >= 1 and g["rx_flood_dropped"] > sent // 2


def test_signing_with_flightsw_run_and_the_monitor(tmp_path):
    key_file = tmp_path / "fcc.key"
    write_signing_key(key_file, KEY)
    gs = GroundStation(key=KEY)
    proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args(f"sig{os.getpid()}"),
                                   "--mavlink", gs.url, "--duration", "40",
                                   "--set", f"mavlink.signing_key_file='{key_file}'")
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None, err.read_text()
        arm = mavlink.MAV_CMD_COMPONENT_ARM_DISARM
        for sender in (gs.codec(None), gs.codec(OTHER_KEY)):
            sender.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
            sender.param_set_send(1, 1, b"FIN_LIMIT_RAD", 0.02, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gs.wait("COMMAND_ACK", 1.5) is None  # ignored
        gs.codec(None).param_request_read_send(1, 1, b"FIN_LIMIT_RAD", -1)
        assert gs.param("FIN_LIMIT_RAD").param_value == pytest.approx(0.05)  # unchanged
        gs.mav.command_long_send(1, 1, arm, 0, 0, 0, 0, 0, 0, 0, 0)
        assert gs.wait("COMMAND_ACK").result == mavlink.MAV_RESULT_ACCEPTED
        counters = {}
        end = time.monotonic() + 10  # 1 Hz counters
        while time.monotonic() < end and not {"gl_unsign", "gl_badsig"} <= set(counters):
            for m in gs.poll(0.1):
                if m.get_type() == "NAMED_VALUE_INT":
                    counters[_text(m.name)] = m.value
        assert counters["gl_unsign"] >= 2 and counters["gl_badsig"] >= 2
        assert all(f & 1 for f in gs.raw_flags) and gs.bad == 0  # telemetry flows, signed
        where = gs.url.replace("udpout:", "udpin:")
        gs.close()
        # The monitor with the key: it listens where the FCC sends.
        out = subprocess.run([sys.executable, str(REPO / "tools" / "monitor.py"), "--url",
                              where, "--key", str(key_file),
                              "--once", "--set", "FIN_LIMIT_RAD=0.04", "--disarm"],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stdout + out.stderr
        assert "FIN_LIMIT_RAD = 0.04" in out.stdout and "ARM_DISARM: ACCEPTED" in out.stdout
    finally:
        _stop(proc, err, summary)


def test_monitor_shows_sets_commands_and_writes_a_tlog(tmp_path):
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    port = probe.getsockname()[1]
    probe.close()
    proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args(f"mon{os.getpid()}"),
                                   "--mavlink", f"udpout:127.0.0.1:{port}", "--duration", "40",
                                   "--set", "modes.auto_arm=false")
    tlog = tmp_path / "ground.tlog"
    try:
        out = subprocess.run([sys.executable, str(REPO / "tools" / "monitor.py"), "--url",
                              f"udpin:127.0.0.1:{port}", "--once", "--params", "--timeout", "30",
                              "--set", "PITCH_REF_RAD=0.02", "--set", "FIN_LIMIT_RAD=9",
                              "--arm", "--tlog", str(tlog)],
                             capture_output=True, text=True, timeout=90)
    finally:
        _stop(proc, err, summary)
    text = out.stdout
    assert out.returncode == 1, text + out.stderr  # a refused set and a denied arm
    assert all(name in text for name in PARAM_NAMES)
    assert "PITCH_REF_RAD = 0.02" in text and "FIN_LIMIT_RAD refused: stays 0.05" in text
    assert "ARM_DISARM: DENIED (reason 1)" in text
    assert "mode STANDBY (disarmed)" in text and "ref +0.0200 rad" in text
    assert "arm denied: no good gyro samples" in text
    dump = subprocess.run([sys.executable, str(Path(sys.executable).parent / "mavlogdump.py"),
                           "--types", "HEARTBEAT,PARAM_VALUE,PARAM_SET,COMMAND_ACK", str(tlog)],
                          capture_output=True, text=True, timeout=60)
    assert dump.returncode == 0, dump.stderr
    lines = dump.stdout.splitlines()
    assert any("HEARTBEAT {type : 1, autopilot : 0" in line for line in lines)
    assert any("PARAM_SET" in line and "FIN_LIMIT_RAD" in line for line in lines)  # what we sent
    assert any("COMMAND_ACK" in line and "result : 2" in line for line in lines)


# ------------------------------------------------------------ SIL: a plant on the CAN bus
PLANT_NODE = textwrap.dedent(
    """
    import json, signal, sys, time, tomllib
    import can
    from flightsw.devices import can_bus
    from flightsw.devices import can_codec as cf
    from flightsw.devices import can_icd as icd
    from flightsw.devices.can_receiver import FrameReceiver
    from sim.plant import Plant

    cfg = json.loads(sys.argv[1])
    with open(cfg["airframe"], "rb") as fh:
        plant = Plant.from_config(tomllib.load(fh))
    stop = []
    signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
    rx = FrameReceiver([cf.FIN_CMD_ID])
    trace = []
    theta0 = plant.theta_rad
    with can_bus.open_bus(cfg["interface"], cfg["channel"], **cfg["options"]) as bus:
        def send(frame_id, data):
            bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))
        print("ready", flush=True)
        k, applied, next_t = 0, 0, time.monotonic()
        while not stop:
            g = plant.sample_gyro()
            send(cf.GYRO_PITCH_RATE_ID, icd.CODEC.encode_gyro_pitch_rate(
                g.rate_rad_s, k & 0xFF, sensor_fault=g.fault, over_range=g.over_range))
            deadline = next_t + 0.008
            while True:  # the FCC answers sample k with FIN_CMD seq k
                msg = bus.recv(timeout=max(0.0, deadline - time.monotonic()))
                if msg is None:
                    break
                f = rx.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
                if f is not None and f.seq == k & 0xFF:
                    plant.set_fin_commands(*f.fins_rad)
                    applied = f.seq
                    break
            plant.advance(0.01)
            send(cf.FIN_POS_ID, icd.CODEC.encode_fin_pos(plant.actuators.positions_rad, applied))
            trace.append((time.monotonic(), plant.theta_rad - theta0))
            k += 1
            next_t += 0.01
            time.sleep(max(0.0, next_t - time.monotonic()))
    print(json.dumps({"trace": trace}), flush=True)
    """
)


@pytest.mark.bus
def test_sil_ground_station_against_flightsw_run(tmp_path, bus_config):
    import numpy as np
    node_cfg = {"interface": bus_config.interface, "channel": bus_config.channel,
                "options": bus_config.options, "airframe": str(REPO / "configs" / "airframe.toml")}
    plant = subprocess.Popen([sys.executable, "-c", PLANT_NODE, json.dumps(node_cfg)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    gs = GroundStation()
    bus_args = ["--can-interface", bus_config.interface, "--can-channel", bus_config.channel]
    if "port" in bus_config.options:
        bus_args += ["--set", f"bus.udp_port={bus_config.options['port']}"]
    proc = err = summary = None
    try:
        assert plant.stdout.readline().strip() == "ready", plant.stderr.read()
        # The watchdog well above the plant's 10 ms steps: a stalled plant process
        # is not a gyro outage (failsafe) here.
        proc, err, summary = _flightsw(tmp_path, *bus_args, "--clock", "gyro", "--log", "",
                                       "--mavlink", gs.url, "--set", "modes.auto_arm=false",
                                       "--set", "reference.schedule=[[0.0, 0.0]]",
                                       "--set", "clock.watchdog_s=0.2", "--duration", "60")
        hb = gs.wait("HEARTBEAT", 4 * START_TIMEOUT_S, _past_boot)
        assert hb is not None, err.read_text()
        assert (hb.type, hb.autopilot) == (mavlink.MAV_TYPE_FIXED_WING, mavlink.MAV_AUTOPILOT_GENERIC)
        assert (hb._header.srcSystem, hb._header.srcComponent) == (1, 1)
        assert hb.custom_mode == Mode.STANDBY and not hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
        # The full parameter list.
        gs.mav.param_request_list_send(1, 1)
        listed = {}
        end = time.monotonic() + 5
        while len(listed) < len(PARAM_NAMES) and time.monotonic() < end:
            for m in gs.poll(0.1):
                if m.get_type() == "PARAM_VALUE":
                    listed[m.param_index] = (_text(m.param_id), m.param_count)
        assert [listed[i] for i in range(8)] == [(n, 8) for n in PARAM_NAMES]
        # Out of range: refused with the unchanged value.
        gs.mav.param_set_send(1, 1, b"PITCH_REF_RAD", 2.0, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gs.param("PITCH_REF_RAD").param_value == 0.0
        # A faster reference trajectory, applied in standby (the safe point).
        gs.mav.param_set_send(1, 1, b"DMPFC_TR_S", 1.5, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gs.param("DMPFC_TR_S").param_value == 1.5
        assert gs.wait("SYS_STATUS", 5, lambda m: m.onboard_control_sensors_health
                       & mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO) is not None
        # The T_r change is designed by the designer process, which may still be starting:
        # arming is "temporarily rejected" until the new controller is in, so try again. A
        # host stall of the simulator process (gyro-triggered clock, 0.2 s watchdog) can also
        # leave the gyro not good for a moment: "denied, no good gyro" (seen once under
        # stress-ng on both cores), tried again too; the software is right to deny it then.
        deadline = time.monotonic() + 60.0
        while True:
            gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = gs.wait("COMMAND_ACK")
            result = ack.result
            retry = result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED or (
                result == mavlink.MAV_RESULT_DENIED and ack.result_param2 == gv.DENY_NO_GYRO)
            if not retry or time.monotonic() > deadline:
                break
            time.sleep(0.2)
        assert result == mavlink.MAV_RESULT_ACCEPTED, (result, ack.result_param2)
        assert gs.wait("HEARTBEAT", 3, lambda m: m.custom_mode == Mode.ACTIVE) is not None
        gs.mav.param_set_send(1, 1, b"PITCH_REF_RAD", 0.05, mavlink.MAV_PARAM_TYPE_REAL32)
        assert gs.param("PITCH_REF_RAD").param_value == pytest.approx(0.05)
        # 4 s of control: counted in ATTITUDE messages (10 Hz of the executive's cycles, which
        # the plant's gyro samples trigger), not in wall seconds: a starved plant process
        # slows the flight down, not the response (seen under stress-ng on both cores).
        # What the host takes meanwhile (this process's stalls stamp arrivals late; the flight
        # and ground-link processes' waits for a CPU age the telemetry) widens the age below.
        senders = (proc.pid, _ground_process(proc))
        marks = [runqueue_wait_s(pid) for pid in senders]
        msgs = []
        with StallMeter() as meter:
            start = time.monotonic()
            end = start + 60.0
            while sum(m.get_type() == "ATTITUDE" for m in msgs) < 40 and time.monotonic() < end:
                msgs += gs.poll(0.1)
            host_s = meter.stalled_s(start) + sum(runqueue_wait_s(pid) - w for pid, w in zip(senders, marks))
    finally:
        if proc is not None:
            result = _stop(proc, err, summary)
        plant.send_signal(signal.SIGTERM)
        out, plant_err = plant.communicate(timeout=15)
        gs.close()
    attitude = [m for m in msgs if m.get_type() == "ATTITUDE"]
    assert len(attitude) >= 40  # 10 Hz for 4 s of control
    # The vehicle tracks the new reference (T_r = 1.5 s: settled within the 4 s).
    assert attitude[0].pitch < 0.02  # the schedule held 0 rad until the set
    assert attitude[-1].pitch == pytest.approx(0.05, abs=0.006)
    refs = [round(m.value, 6) for m in msgs if m.get_type() == "NAMED_VALUE_FLOAT" and _text(m.name) == "pitch_ref"]
    # The ground-link process may send one stream message from the snapshot before the set
    # (the PARAM_VALUE answer and the next snapshot travel separately); from the first
    # 0.05 on, every one says 0.05.
    assert 0.05 in refs and set(refs[refs.index(0.05):]) == {0.05} and len(refs) - refs.index(0.05) > 10, refs
    # ATTITUDE follows the simulated pitch (both on CLOCK_MONOTONIC: one machine): each
    # is what the plant flew at some time up to age_s before it arrived (telemetry age,
    # and the host's stalls, are not the error measured).
    trace = np.array(json.loads(out.strip().splitlines()[-1])["trace"])
    age_s = 0.5 + host_s
    error = []
    for m in attitude:
        ends = np.interp([m.rx_monotonic_s - age_s, m.rx_monotonic_s], trace[:, 0], trace[:, 1])
        inside = trace[(trace[:, 0] > m.rx_monotonic_s - age_s) & (trace[:, 0] < m.rx_monotonic_s), 1]
        flown = np.concatenate([ends, inside])
        error.append(max(0.0, flown.min() - m.pitch, m.pitch - flown.max()))
    error = np.array(error)
    print(f"SIL: pitch {attitude[0].pitch:.4f} -> {attitude[-1].pitch:.4f} rad (ref 0.05), "
          f"|ATTITUDE - plant| max {error.max():.5f} rad over {len(attitude)} messages (age {age_s:.3f} s)")
    assert error.max() < 0.003, error.max()  # the integrated gyro against the truth
    aos = [m for m in msgs if m.get_type() == "ACTUATOR_OUTPUT_STATUS"]
    assert sum(a.active == 0xFF for a in aos[-10:]) >= 5  # measured fins (FIN_POS) too
    assert result["executive"]["task_errors"] == 0


def test_every_allowed_link_rate_builds_a_schedule():
    """Each [mavlink].link_rate_hz the schema allows must wire into the executive (100 Hz too)."""
    from flightsw.app.config import load_flight
    from flightsw.app.topology import build_flight_software
    for rate, stream in ((10, 10), (20, 10), (25, 5), (50, 10), (100, 10)):
        cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": f"rate{rate}"},
                                     "mavlink": {"link_rate_hz": rate, "stream_rate_hz": stream}})
        fs = build_flight_software(cfg, log_path="", ground_url="udpout:127.0.0.1:9")
        try:
            group = next(g for g in fs.executive.groups if g.name == "telemetry")
            assert group.divisor * rate == 100 and 0 <= group.phase < group.divisor
        finally:
            fs.close()
