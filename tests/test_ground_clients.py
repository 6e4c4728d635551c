"""Ground stations' connect sequences, replayed with pymavlink over real UDP (flightsw.ground.link).

QGroundControl's, MAVProxy's and MAVSDK's first requests, each decoded the
way that client does, against an in-process flight software (inline link,
driven tick by tick) and, for MAVProxy's parameter fetch, against
``flightsw run`` with the link in its own process.
"""

from __future__ import annotations

import os
import struct
import sys
import time

import pytest
from host_floor import StallMeter, runqueue_wait_s

os.environ["MAVLINK20"] = "1"
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from pymavlink.dialects.v20 import development  # noqa: E402
from test_ground_link import (  # noqa: E402
    PARAM_NAMES,
    START_TIMEOUT_S,
    GroundStation,
    GyroPlayer,
    _flightsw,
    _ground_process,
    _in_process,
    _past_boot,
    _run_ticks,
    _stop,
    _text,
    _virtual_bus_args,
)

from flightsw.control.modes import Mode  # noqa: E402
from flightsw.ground import identity as gid  # noqa: E402
from flightsw.ground import messages as extra  # noqa: E402
from flightsw.ground.params import param_from_wire, param_of_value_field, param_to_wire  # noqa: E402


@pytest.fixture
def link(tmp_path, request):
    gs = GroundStation()
    name = f"gc-{request.node.name}-{os.getpid()}"
    cfg, fs = _in_process(tmp_path, gs.url, name)
    gyro = GyroPlayer(name)
    _run_ticks(fs, gs, 5)
    yield fs, gs, gyro
    gyro.close()
    fs.close()
    gs.close()


def _of(msgs, kind):
    return [m for m in msgs if m.get_type() == kind]


def _command(fs, gs, command, *params, ticks=10):
    p = list(params) + [0.0] * (7 - len(params))
    gs.mav.command_long_send(1, 1, command, 0, *p)
    return _run_ticks(fs, gs, ticks)


def _unknown(msgs, msg_id):
    """Payloads of an id outside the common dialect (pymavlink's UNKNOWN_<id> messages)."""
    frames = [bytes(m.data) for m in msgs if m.get_type() == f"UNKNOWN_{msg_id}"]
    return [f[10:10 + f[1]] for f in frames]  # the whole frame: header, then the payload


def test_messages_outside_common_match_their_definitions():
    for ours, theirs in ((extra.AVAILABLE_MODES, development.MAVLink_available_modes_message),
                         (extra.CURRENT_MODE, development.MAVLink_current_mode_message)):
        assert (ours.id, ours.crc_extra, ours.unpacker.format) == (
            theirs.id, theirs.crc_extra, theirs.unpacker.format)
    assert extra.PROTOCOL_VERSION.crc_extra == 217  # c_library_v2 MAVLINK_MSG_ID_300_CRC


def test_integer_parameters_byte_wise_and_c_cast():
    for v in (0, 1, 6, 1000, 100000):
        wire = param_to_wire(v)
        assert struct.pack("<f", wire) == struct.pack("<i", v)  # MAVSDK/QGC: the int32's bytes
        assert param_of_value_field(wire) == v
        assert param_from_wire(wire) == v            # a byte-wise set (MAVSDK, QGC)
        assert param_from_wire(float(v)) == v        # a C-cast set (MAVProxy, generic autopilot)
    assert param_from_wire(2.5) == 2.5               # left to be refused as not an integer


def test_qgroundcontrol_connect_sequence(link):
    fs, gs, gyro = link
    gs.mav.heartbeat_send(mavlink.MAV_TYPE_GCS, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
    out = _command(fs, gs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    (ack,) = _of(out, "COMMAND_ACK")
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    (av,) = _of(out, "AUTOPILOT_VERSION")
    caps = av.capabilities
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert caps & mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2 and caps & mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    assert not caps & mavlink.MAV_PROTOCOL_CAPABILITY_FTP
    assert av.uid != 0 and av.flight_sw_version >> 8 != 0 or av.flight_sw_version == 0
    out2 = _command(fs, gs, mavlink.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)
    assert _of(out2, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert _of(out2, "AUTOPILOT_VERSION")[0].uid == av.uid  # stable
    # PROTOCOL_VERSION (300, outside pymavlink's dialects): MAVLink 2.
    gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 300, 0, 0, 0, 0, 0, 0)
    got = _run_ticks(fs, gs, 10)
    assert _of(got, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_ACCEPTED
    (pv,) = _unknown(got, 300)
    version, low, high = struct.unpack_from("<HHH", pv + bytes(22))
    assert (version, low, high) == (200, 100, 200)
    # Parameters, byte-wise.
    gs.mav.param_request_list_send(1, 1)
    values = _of(_run_ticks(fs, gs, 40), "PARAM_VALUE")
    assert [_text(m.param_id) for m in values] == PARAM_NAMES
    decoded = {_text(m.param_id): (param_of_value_field(m.param_value)
                                   if m.param_type == mavlink.MAV_PARAM_TYPE_INT32 else m.param_value)
               for m in values}
    assert decoded["DMPFC_H"] == fs.loop.controller.dmpfc.coincidence_horizon
    assert decoded["REF_SOURCE"] == 0
    # Missions: empty, each type echoed; no retry loop.
    for kind in (mavlink.MAV_MISSION_TYPE_MISSION, mavlink.MAV_MISSION_TYPE_FENCE,
                 mavlink.MAV_MISSION_TYPE_RALLY):
        gs.mav.mission_request_list_send(1, 1, kind)
        (count,) = _of(_run_ticks(fs, gs, 10), "MISSION_COUNT")
        assert (count.count, count.mission_type, count.target_system) == (0, kind, 255)
    gs.mav.mission_clear_all_send(1, 1, mavlink.MAV_MISSION_TYPE_FENCE)
    (ack,) = _of(_run_ticks(fs, gs, 10), "MISSION_ACK")
    assert (ack.type, ack.mission_type) == (mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_FENCE)
    gs.mav.mission_count_send(1, 1, 3, mavlink.MAV_MISSION_TYPE_MISSION)
    (ack,) = _of(_run_ticks(fs, gs, 10), "MISSION_ACK")
    assert ack.type == mavlink.MAV_MISSION_UNSUPPORTED
    gs.mav.mission_item_int_send(1, 1, 0, 0, 16, 0, 1, 0, 0, 0, 0, 0, 0, 0)
    assert _of(_run_ticks(fs, gs, 10), "MISSION_ACK")[0].type == mavlink.MAV_MISSION_UNSUPPORTED
    # Message intervals: set, get, refused above the task rate.
    out = _command(fs, gs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 40_000)
    assert _of(out, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_ACCEPTED
    assert _of(out, "MESSAGE_INTERVAL")[0].interval_us == 40_000  # 25 Hz divides 50
    att = _of(_run_ticks(fs, gs, 100), "ATTITUDE")  # 2 s of the schedule
    assert 45 <= len(att) <= 52
    out = _command(fs, gs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, 1000)
    assert _of(out, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_DENIED
    assert any("task rate" in _text(m.text) for m in _of(out, "STATUSTEXT"))
    out = _command(fs, gs, mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert _of(out, "MESSAGE_INTERVAL")[0].interval_us == 40_000
    out = _command(fs, gs, mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)
    assert _of(_run_ticks(fs, gs, 60), "ATTITUDE") == []
    out = _command(fs, gs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_ATTITUDE)
    assert len(_of(out, "ATTITUDE")) == 1  # one shot while its stream is off
    # Standard modes: the names of this vehicle's modes.
    gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 435, 0, 0, 0, 0, 0, 0)
    modes = _unknown(_run_ticks(fs, gs, 10), 435)
    decoded_modes = [development.MAVLink_available_modes_message.unpacker.unpack(
        m.ljust(46, b"\0")) for m in modes]
    assert [(d[0], d[5].rstrip(b"\0")) for d in decoded_modes] == [
        (0, b"BOOT"), (1, b"STANDBY"), (2, b"ACTIVE"), (3, b"FAILSAFE")]
    assert [d[1] for d in decoded_modes] == [2, 0, 0, 2]  # BOOT, FAILSAFE not user-selectable


def test_ping_system_time_and_armed_bit(link):
    fs, gs, gyro = link
    gs.mav.ping_send(123456789, 42, 0, 0)
    gs.mav.ping_send(5, 43, 1, 1)  # someone's answer: not answered
    out = _run_ticks(fs, gs, 60)
    (ping,) = _of(out, "PING")
    assert (ping.time_usec, ping.seq, ping.target_system, ping.target_component) == (123456789, 42, 255, 190)
    st = _of(out, "SYSTEM_TIME")
    assert st and abs(st[-1].time_unix_usec / 1e6 - time.time()) < 60 and st[-1].time_boot_ms > 0
    # Armed (may close) but not yet active: the HEARTBEAT does not say ARMED.
    fs.loop.pending_arm = True
    hbs_msgs = _run_ticks(fs, gs, 2) + _run_ticks(fs, gs, 60, gyro)
    hbs = _of(hbs_msgs, "HEARTBEAT")
    assert fs.loop.mode_state.mode == Mode.ACTIVE
    for hb in hbs:
        assert bool(hb.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) == (hb.custom_mode == Mode.ACTIVE)
    assert hbs[-1].custom_mode == Mode.ACTIVE
    # CURRENT_MODE went out on the change.
    current = [struct.unpack("<IIB", p.ljust(9, b"\0")) for p in _unknown(hbs_msgs, 436)]
    assert current and current[-1][0] == Mode.ACTIVE


def test_mavsdk_integer_parameter_read_and_set(link):
    fs, gs, gyro = link
    out = _command(fs, gs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert _of(out, "AUTOPILOT_VERSION")
    gs.mav.param_request_read_send(1, 1, b"DMPFC_H", -1)
    (pv,) = _of(_run_ticks(fs, gs, 10), "PARAM_VALUE")
    assert pv.param_type == mavlink.MAV_PARAM_TYPE_INT32
    assert param_of_value_field(pv.param_value) == fs.loop.controller.dmpfc.coincidence_horizon
    gs.mav.param_set_send(1, 1, b"DMPFC_H", param_to_wire(6), mavlink.MAV_PARAM_TYPE_INT32)
    (pv,) = _of(_run_ticks(fs, gs, 10), "PARAM_VALUE")
    assert struct.pack("<f", pv.param_value) == struct.pack("<i", 6)  # the same bytes back
    # MAVProxy's C-cast set of the same parameter.
    gs.mav.param_set_send(1, 1, b"DMPFC_H", 7.0, mavlink.MAV_PARAM_TYPE_INT32)
    (pv,) = _of(_run_ticks(fs, gs, 10), "PARAM_VALUE")
    assert param_of_value_field(pv.param_value) == 7
    # COMMAND_INT is a command too.
    gs.mav.command_int_send(1, 1, 0, mavlink.MAV_CMD_REQUEST_MESSAGE, 0, 0,
                            mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION, 0, 0, 0, 0, 0, 0)
    out = _run_ticks(fs, gs, 10)
    assert _of(out, "COMMAND_ACK")[0].result == mavlink.MAV_RESULT_ACCEPTED and _of(out, "AUTOPILOT_VERSION")


def test_mavproxy_data_streams_and_ftp_nak(link):
    fs, gs, gyro = link
    gs.mav.request_data_stream_send(1, 1, mavlink.MAV_DATA_STREAM_ALL, 4, 1)
    _run_ticks(fs, gs, 5)
    att = _of(_run_ticks(fs, gs, 100), "ATTITUDE")
    assert 8 <= len(att) <= 12  # 4 Hz asked: 5 Hz, the nearest the 50 Hz schedule runs
    # FTP: OpenFileRO of the parameter file is NAKed at once.
    body = struct.pack("<HBBBBBBI", 7, 0, 4, 16, 0, 0, 0, 0) + b"@PARAM/param.pck"
    gs.mav.file_transfer_protocol_send(0, 1, 1, list(body.ljust(251, b"\0")))
    (ftp,) = _of(_run_ticks(fs, gs, 5), "FILE_TRANSFER_PROTOCOL")
    seq, session, opcode, size, req_opcode = struct.unpack_from("<HBBBB", bytes(ftp.payload))
    assert (seq, opcode, size, req_opcode, ftp.payload[12]) == (8, 129, 1, 4, 7)
    assert (ftp.target_system, ftp.target_component) == (255, 190)


def test_mavproxy_param_fetch_against_flightsw_run(tmp_path):
    """MAVProxy's `param fetch`: FTP first, NAKed, then PARAM_REQUEST_LIST; the ground
    link in its own process. Timed from the first request to the full list."""
    gs = GroundStation()
    proc, err, summary = _flightsw(tmp_path, *_virtual_bus_args("gc-fetch"), "--mavlink", gs.url,
                                   "--duration", "30")
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S, _past_boot) is not None, err.read_text()
        answerer = _ground_process(proc)
        body = struct.pack("<HBBBBBBI", 1, 0, 4, 16, 0, 0, 0, 0) + b"@PARAM/param.pck"
        with StallMeter() as meter:
            waited_s = runqueue_wait_s(answerer)
            t0 = time.monotonic()
            gs.mav.file_transfer_protocol_send(0, 1, 1, list(body.ljust(251, b"\0")))
            nak = gs.wait("FILE_TRANSFER_PROTOCOL", 3.0)
            t_nak = time.monotonic()
            assert nak is not None and nak.payload[3] == 129
            gs.mav.param_request_list_send(1, 1)
            names = set()
            end = time.monotonic() + 10
            while len(names) < len(PARAM_NAMES) and time.monotonic() < end:
                for m in gs.poll(0.1):
                    if m.get_type() == "PARAM_VALUE":
                        names.add(_text(m.param_id))
            t_all = time.monotonic()
            # What the host took meanwhile: this process's stalls, the answerer's wait for a CPU.
            host_s = meter.stalled_s(t0, t_all) + runqueue_wait_s(answerer) - waited_s
        assert names == set(PARAM_NAMES)
        # A heartbeat period is the floor a stalled host would also stretch.
        hb0 = gs.wait("HEARTBEAT", 3.0)
        hb1 = gs.wait("HEARTBEAT", 3.0)
        period_s = hb1.rx_monotonic_s - hb0.rx_monotonic_s
        print(f"\nparam fetch: FTP NAK after {1e3 * (t_nak - t0):.1f} ms, full list "
              f"{1e3 * (t_all - t0):.1f} ms; heartbeat period {period_s:.3f} s; host took "
              f"{1e3 * host_s:.1f} ms", file=sys.stderr)
        assert t_all - t0 < max(1.0, 2 * period_s) + host_s
    finally:
        _stop(proc, err, summary)
        gs.close()


# Each client's rule for an INT32 PARAM_VALUE, by its source (none reads the
# capability bits): MAVProxy 1.8.75 byte-wise only for MAV_AUTOPILOT_PX4 (or a
# UDP_BRIDGE component), else the float as is; MAVSDK C-cast only for ArduPilot,
# else byte-wise; QGroundControl byte-wise for every firmware but ArduPilot's.
def _mavproxy_reads(field: float, autopilot: int) -> float:
    return param_of_value_field(field) if autopilot == mavlink.MAV_AUTOPILOT_PX4 else field


def _mavsdk_reads(field: float, autopilot: int) -> float:
    return field if autopilot == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA else param_of_value_field(field)


_qgroundcontrol_reads = _mavsdk_reads


@pytest.mark.parametrize("encoding", ["bytewise", "c_cast"])
def test_integer_parameter_encoding_choice(tmp_path, encoding):
    gs = GroundStation()
    name = f"gc-enc-{encoding}-{os.getpid()}"
    cfg, fs = _in_process(tmp_path, gs.url, name, param_encoding=encoding)
    try:
        autopilot = _of(_run_ticks(fs, gs, 60), "HEARTBEAT")[0].autopilot
        out = _command(fs, gs, mavlink.MAV_CMD_REQUEST_MESSAGE, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        (av,) = _of(out, "AUTOPILOT_VERSION")
        assert autopilot == mavlink.MAV_AUTOPILOT_GENERIC
        bytewise = bool(av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)
        c_cast = bool(av.capabilities & mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
        assert (bytewise, c_cast) == (encoding == "bytewise", encoding == "c_cast")
        h = fs.loop.controller.dmpfc.coincidence_horizon
        gs.mav.param_request_read_send(1, 1, b"DMPFC_H", -1)
        (pv,) = _of(_run_ticks(fs, gs, 10), "PARAM_VALUE")
        right = {"MAVProxy": _mavproxy_reads(pv.param_value, autopilot) == h,
                 "MAVSDK": _mavsdk_reads(pv.param_value, autopilot) == h,
                 "QGroundControl": _qgroundcontrol_reads(pv.param_value, autopilot) == h}
        if encoding == "bytewise":
            assert right == {"MAVProxy": False, "MAVSDK": True, "QGroundControl": True}
        else:
            assert pv.param_value == float(h)
            assert right == {"MAVProxy": True, "MAVSDK": False, "QGroundControl": False}
        # A set is taken in either encoding, and answered in the one chosen.
        for field, value in ((param_to_wire(h + 1), h + 1), (float(h + 2), h + 2)):
            gs.mav.param_set_send(1, 1, b"DMPFC_H", field, mavlink.MAV_PARAM_TYPE_INT32)
            (pv,) = _of(_run_ticks(fs, gs, 10), "PARAM_VALUE")
            assert pv.param_value == (param_to_wire(value) if encoding == "bytewise" else float(value))
        # REAL32 parameters are the same in both.
        gs.mav.param_request_read_send(1, 1, b"DMPFC_TR_S", -1)
        (pv,) = _of(_run_ticks(fs, gs, 10), "PARAM_VALUE")
        assert pv.param_type == mavlink.MAV_PARAM_TYPE_REAL32
        assert pv.param_value == pytest.approx(cfg.airframe.tuning.reference_time_s)
    finally:
        fs.close()
        gs.close()


def test_capabilities_constant_is_what_is_served():
    assert gid.CAPABILITIES & mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
