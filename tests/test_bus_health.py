"""Bus health (issue 10, item 3): the pure judge, the link's error frames and counts, and the FCC end to end.

- the judge (`flightsw.devices.bus_health.BusHealth`): every transition and threshold, on made-up counts;
- `decode_error_frame` per linux/can/error.h;
- `CanDeviceLink` on python-can's ``virtual`` bus in one process (one component): error frames
  decoded before the receiver, the load per consumed identifier, an interface's own ``bus.state``;
- the same on SocketCAN ``vcan0`` with the kernel's filters set (skipped where the kernel has no CAN);
- the real ``flightsw run`` process on udp_multicast in the test's network namespace, a babbling
  node beside the gyro: its NODE_STATUS goes FAULT, and OK again after the babbling.
"""

from __future__ import annotations

import json
import random
import time

import can
import pytest
from can.interfaces.virtual import VirtualBus

from flightsw.devices.bus_health import (
    CAN_ERR_BUSOFF,
    CAN_ERR_CRTL,
    CAN_ERR_CRTL_ACTIVE,
    CAN_ERR_CRTL_RX_PASSIVE,
    CAN_ERR_CRTL_RX_WARNING,
    CAN_ERR_CRTL_TX_PASSIVE,
    CAN_ERR_CRTL_TX_WARNING,
    CAN_ERR_RESTARTED,
    LOAD_SLACK_FRAMES,
    BusHealth,
    BusObservation,
    BusStatus,
    ControllerState,
    decode_error_frame,
)
from flightsw.devices.can_codec import FIN_CMD_ID, FIN_POS_ID, GYRO_PITCH_RATE_ID, node_status_id
from flightsw.devices.can_icd import CODEC
from flightsw.devices.can_link import CanDeviceLink
from flightsw.devices.link import NodeId, NodeState

GYRO, FINPOS = GYRO_PITCH_RATE_ID, FIN_POS_ID
EXPECTED = {GYRO: 100.0, FINPOS: 100.0, 0x702: 1.0}
A, W, P, OFF = (ControllerState.ERROR_ACTIVE, ControllerState.ERROR_WARNING, ControllerState.ERROR_PASSIVE,
                ControllerState.BUS_OFF)


def _judge(window_s=5.0):
    return BusHealth(window_s, EXPECTED, degraded_rejected_per_s=1.0, fault_rejected_per_s=50.0,
                     degraded_load_ratio=1.5, fault_load_ratio=3.0, id_names={GYRO: "GYRO_PITCH_RATE"})


class _Feed:
    """Cumulative counts as a link keeps them; ``second`` adds one second of traffic and judges it."""

    def __init__(self, judge):
        self.judge, self.t = judge, 0.0
        self.crc = self.unknown = self.received = self.errors = 0
        self.ids = dict.fromkeys(EXPECTED, 0)

    def obs(self, state=A):
        return BusObservation({"crc": self.crc, "unknown_id": self.unknown}, self.received, dict(self.ids),
                              self.errors, state)

    def second(self, *, crc=0, unknown=0, gyro=100, finpos=100, node=1, errors=0, state=A, dt=1.0):
        self.t += dt
        self.crc += crc
        self.unknown += unknown
        self.errors += errors
        self.ids[GYRO] += gyro
        self.ids[FINPOS] += finpos
        self.ids[0x702] += node
        self.received += gyro + finpos + node + unknown
        return self.judge.update(self.t, self.obs(state))


def _started(window_s=5.0):
    f = _Feed(_judge(window_s))
    assert f.judge.update(0.0, f.obs()).status == BusStatus.OK  # the first one: no window yet
    return f


# ------------------------------------------------------------------ the judge, pure
def test_a_nominal_bus_stays_ok_with_nominal_loads():
    f = _started()
    for _ in range(20):
        v = f.second()
    assert v.status == BusStatus.OK and v.reason == ""
    assert v.load_hz[GYRO] == pytest.approx(100.0) and v.load_hz[0x702] == pytest.approx(1.0)
    assert v.drop_rate == 0.0 and v.rejected_per_s == {}
    assert f.judge.changes == 0 and f.judge.worst == BusStatus.OK


def test_rejected_rate_thresholds_are_strict_and_per_kind():
    f = _started(window_s=1.0)  # one second per window: the rate is that second's count
    assert f.second(crc=1).status == BusStatus.OK          # 1/s is not above 1/s
    v = f.second(crc=1, unknown=1)                          # 2/s
    assert v.status == BusStatus.DEGRADED
    assert v.rejected_per_s == {"crc": 1.0, "unknown_id": 1.0} and "2 bad frames/s" in v.reason
    assert f.second(crc=50).status == BusStatus.DEGRADED    # 50/s is not above 50/s
    v = f.second(crc=40, unknown=11)                        # 51/s
    assert v.status == BusStatus.FAULT and "crc 40/s" in v.reason
    assert f.second().status == BusStatus.OK                # the window has slid past it
    assert f.judge.changes == 3 and f.judge.worst == BusStatus.FAULT
    assert [h[1] for h in f.judge.history] == ["DEGRADED", "FAULT", "OK"]


def test_error_frames_count_as_bad_frames():
    f = _started(window_s=1.0)
    v = f.second(errors=2)
    assert v.status == BusStatus.DEGRADED and v.rejected_per_s == {"error_frames": 2.0}
    assert v.drop_rate == 0.0  # no received frame was rejected


def test_the_rate_is_over_the_whole_window():
    f = _started(window_s=5.0)
    for _ in range(5):
        f.second()
    v = f.second(crc=6)  # 6 frames in the last 5 s: 1.2/s
    assert v.status == BusStatus.DEGRADED and v.rejected_per_s["crc"] == pytest.approx(1.2)
    for _ in range(4):
        assert f.second().status == BusStatus.DEGRADED  # still inside the window
    assert f.second().status == BusStatus.OK            # 5 s later it has left


def test_drop_rate_is_rejected_over_received():
    f = _started(window_s=1.0)
    v = f.second(unknown=99, gyro=100, finpos=0, node=1)  # 99 rejected of 200 received
    assert v.drop_rate == pytest.approx(99 / 200)


def test_load_thresholds_per_identifier():
    f = _started(window_s=1.0)
    slack = LOAD_SLACK_FRAMES
    assert f.second(gyro=150 + slack).status == BusStatus.OK  # 1.5 x plus the slack: not above
    v = f.second(gyro=151 + slack)
    assert v.status == BusStatus.DEGRADED and "GYRO_PITCH_RATE at" in v.reason and "its 100/s" in v.reason
    assert f.second(gyro=300 + slack).status == BusStatus.DEGRADED
    v = f.second(gyro=301 + slack)
    assert v.status == BusStatus.FAULT
    assert f.second(node=1 + slack).status == BusStatus.OK     # a second NODE_STATUS is within the slack
    v = f.second(node=5 + slack)                               # 1 Hz node babbling at 8/s
    assert v.status == BusStatus.FAULT and "0x702 at" in v.reason  # unnamed ids in hex
    assert f.second(gyro=0, finpos=0, node=0).status == BusStatus.OK  # silence is not overload


def test_controller_states_degrade_and_bus_off_is_a_fault():
    f = _started(window_s=2.0)
    v = f.second(state=W)
    assert v.status == BusStatus.DEGRADED and v.reason == "controller error-warning"
    v = f.second(state=P)
    assert v.status == BusStatus.DEGRADED and v.controller_state == P and "error-passive" in v.reason
    v = f.second(state=OFF)
    assert v.status == BusStatus.FAULT and v.reason == "controller bus-off"
    # a bus-off the controller recovered from stays in the window, then leaves it
    assert f.second(state=A).status == BusStatus.FAULT
    assert f.second(state=A).status == BusStatus.OK


def test_the_first_observation_judges_the_controller_only():
    j = _judge()
    assert j.update(0.0, BusObservation({"crc": 10**6}, 0, {GYRO: 10**6}, 0, OFF)).status == BusStatus.FAULT


def test_fault_reason_lists_the_worst_first():
    f = _started(window_s=1.0)
    v = f.second(crc=2, state=OFF)
    assert v.status == BusStatus.FAULT and v.reason.startswith("controller bus-off; ")


def test_bus_time_with_a_short_interval_scales_the_rates():
    f = _started(window_s=5.0)
    v = f.second(gyro=50, finpos=50, node=0, dt=0.5)  # half a second of nominal traffic
    assert v.status == BusStatus.OK and v.load_hz[GYRO] == pytest.approx(100.0)


@pytest.mark.parametrize("kwargs", [dict(window_s=0.0), dict(fault_rejected_per_s=0.5),
                                    dict(fault_load_ratio=1.2), dict(expected={GYRO: 0.0})])
def test_bad_settings_are_refused(kwargs):
    args = dict(window_s=5.0, expected=EXPECTED, degraded_rejected_per_s=1.0, fault_rejected_per_s=50.0,
                degraded_load_ratio=1.5, fault_load_ratio=3.0)
    args.update(kwargs)
    with pytest.raises(ValueError):
        BusHealth(args.pop("window_s"), args.pop("expected"), **args)


# ------------------------------------------------------------------ error frames, pure
@pytest.mark.parametrize("can_id,detail,before,after", [
    (CAN_ERR_CRTL, CAN_ERR_CRTL_RX_WARNING, A, W),
    (CAN_ERR_CRTL, CAN_ERR_CRTL_TX_WARNING, A, W),
    (CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE, W, P),
    (CAN_ERR_CRTL, CAN_ERR_CRTL_TX_PASSIVE | CAN_ERR_CRTL_TX_WARNING, A, P),  # passive wins
    (CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, P, A),
    (CAN_ERR_BUSOFF, 0, P, OFF),
    (CAN_ERR_BUSOFF | CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE, A, OFF),           # bus-off wins
    (CAN_ERR_RESTARTED, 0, OFF, A),
    (0x008, 0, W, W),                                                        # a protocol error: no change
    (CAN_ERR_CRTL, 0x01, P, P),                                              # RX overflow only: no change
])
def test_decode_error_frame(can_id, detail, before, after):
    assert decode_error_frame(can_id, bytes((0, detail, 0, 0, 0, 0, 0, 0)), before) == after


# ------------------------------------------------------------------ the link, one process, virtual bus
def _error_msg(can_id, detail=0):
    return can.Message(arbitration_id=can_id, is_error_frame=True, is_extended_id=False,
                       data=bytes((0, detail, 0, 0, 0, 0, 0, 0)))


def _virtual_pair(channel):
    fcc = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    node = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    return CanDeviceLink(fcc, max_pitch_rate_rad_s=20.0), node


def test_link_takes_error_frames_before_the_receiver_and_counts_loads():
    link, node = _virtual_pair("bus-health-errors")
    try:
        node.send(_error_msg(CAN_ERR_CRTL, CAN_ERR_CRTL_RX_PASSIVE))
        node.send(_error_msg(CAN_ERR_BUSOFF))
        node.send(_error_msg(CAN_ERR_RESTARTED | CAN_ERR_CRTL, CAN_ERR_CRTL_ACTIVE))
        for seq in range(3):
            node.send(can.Message(arbitration_id=GYRO, is_extended_id=False,
                                  data=CODEC.encode_gyro_pitch_rate(0.01, seq)))
        node.send(can.Message(arbitration_id=GYRO, is_extended_id=False, data=bytes(8)))  # bad CRC
        node.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)))  # not consumed
        node.send(can.Message(arbitration_id=GYRO, is_extended_id=True, data=bytes(8)))    # 29-bit: not ours
        assert link.poll() == 9
        obs = link.bus_observation()
        assert link.error_frames == 3 and obs.error_frames == 3
        assert obs.controller_state == OFF          # the worst since the last look ...
        assert link.controller_state == A            # ... though it is error-active again
        assert link.bus_observation().controller_state == A  # and the next look starts from now
        assert obs.id_counts[GYRO] == 4 and obs.id_counts[FINPOS] == 0
        assert 0x555 not in obs.id_counts
        assert obs.rejected["crc"] == 1 and obs.rejected["unknown_id"] == 2
        assert obs.received == 3 + 3  # error frames are not received frames
        counters = link.counters()
        assert counters["error_frames"] == 3 and counters["accepted"] == 3
        assert link.sample is not None and link.sample.seq == 2  # error frames did not disturb the gyro
    finally:
        link.close()
        node.shutdown()


def test_loads_the_icd_gives_follow_the_sample_time():
    link, node = _virtual_pair("bus-health-loads")
    try:
        loads = link.expected_loads_hz(0.02)
        assert loads == {GYRO: 50.0, FINPOS: 50.0, node_status_id(NodeId.GYRO): 1.0,
                         node_status_id(NodeId.FIN_SERVOS): 1.0}
        assert link.id_names()[GYRO] == "GYRO_PITCH_RATE"
    finally:
        link.close()
        node.shutdown()


class _PassiveVirtualBus(VirtualBus):
    """A virtual bus whose interface reports its own state (as pcan, ixxat, ... do)."""

    reported = can.BusState.ACTIVE

    @property
    def state(self):
        return self.reported


def test_an_interfaces_own_state_is_read_where_it_reports_one():
    bus = _PassiveVirtualBus(channel="bus-health-state")
    link = CanDeviceLink(bus, max_pitch_rate_rad_s=20.0)
    try:
        assert link.bus_observation().controller_state == A
        bus.reported = can.BusState.PASSIVE
        assert link.bus_observation().controller_state == P
        bus.reported = can.BusState.ERROR
        assert link.bus_observation().controller_state == OFF
        bus.reported = can.BusState.ACTIVE
        assert link.bus_observation().controller_state == A
    finally:
        link.close()


# ------------------------------------------------------------------ SocketCAN vcan0, kernel filters
def test_socketcan_error_frames_pass_the_kernel_filters(vcan_channel):
    from flightsw.devices.can_bus import open_bus
    link = CanDeviceLink(open_bus("socketcan", vcan_channel), max_pitch_rate_rad_s=20.0)
    node = open_bus("socketcan", vcan_channel)
    try:
        assert link.kernel_filtered
        node.send(can.Message(arbitration_id=0x555, is_extended_id=False, data=bytes(8)))  # filtered out
        node.send(_error_msg(CAN_ERR_BUSOFF))
        end = time.monotonic() + 2.0
        while link.error_frames == 0 and time.monotonic() < end:
            link.poll()
            time.sleep(0.01)
        assert link.error_frames == 1 and link.bus_observation().controller_state == OFF
        assert link.counters()["unknown_id"] == 0  # the kernel dropped the unknown identifier
    finally:
        link.close()
        node.shutdown()


# ------------------------------------------------------------------ end to end, real processes
@pytest.mark.bus
def test_a_babbling_node_makes_the_fcc_report_a_bus_fault(bus_config, tmp_path):
    from tests.fcc_harness import FlightSoftwareUnderTest
    from tests.test_flightsw_process import LOCKSTEP_SETS

    fcc = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS)
    fcc_status = node_status_id(NodeId.FCC)
    rng = random.Random(7)
    states: list[tuple[int, int]] = []  # (sample index, FCC NODE_STATUS state)
    babble = range(100, 400)            # 20 random frames on 0x100 after each of these samples
    try:
        for k in range(1100):           # 11 s of cycles: 3 s of babble, then its 5 s window passes
            fcc.send_gyro(1e-4 * (k % 5), k)  # a live gyro: never the same value long (the stuck rule)
            if k in babble:
                for _ in range(20):
                    fcc.send_raw(GYRO, rng.randbytes(8))
            end = time.monotonic() + 2.0  # one FIN_CMD answers each released cycle
            while (msg := fcc.bus.recv(max(0.0, end - time.monotonic()))) is not None:
                if msg.arbitration_id == fcc_status and len(msg.data) == 8:
                    states.append((k, CODEC.decode_node_status(fcc_status, msg.data).state))
                if msg.arbitration_id == FIN_CMD_ID:
                    break
        code, _, err = fcc.stop()
        assert code == 0, err
    finally:
        fcc.close()
    during = [s for k, s in states if k in babble]
    after = [s for k, s in states if k >= 1000]
    assert NodeState.FAULT in during, states
    assert after and NodeState.FAULT not in after, states  # OK again once the window has passed
    assert "CAN bus FAULT:" in err and "GYRO_PITCH_RATE at" in err, err
    summary = json.loads(fcc.summary_path.read_text())
    bus = summary["bus_health"]
    assert bus["worst"] == "FAULT" and bus["status"] == "OK", bus
    assert [h[1] for h in bus["history"]][-1] == "OK" and "FAULT" in [h[1] for h in bus["history"]]
