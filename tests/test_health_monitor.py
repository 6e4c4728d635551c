"""The health monitor's freshness events: a source going stale is told once, its return once."""

import logging
import time
from collections import namedtuple

from flightsw.app.health_monitor import NODE_STATUS_TIMEOUT_S, HealthMonitor
from flightsw.base.events import EventReporter, Severity
from flightsw.control.modes import Mode
from flightsw.devices.link import NodeId, NodeState, NodeStatus

_ModeState = namedtuple("_ModeState", "mode")


class _Loop:
    def __init__(self):
        self.mode_state = _ModeState(Mode.ACTIVE)
        # The health monitor tells through the process's one reporter; its queue is what the ground gets.
        self.reporter = EventReporter(logging.getLogger("test.health_monitor"))
        self.events = self.reporter.queue


class _Link:
    provides_fin_position = True
    rejection_kinds = ("crc",)
    kind = "CAN"
    bus_health = None  # no bus to judge (DeviceLink declares it)

    def __init__(self):
        self.fin_position_rx_ns = 0
        self.node_status = {}
        self.sent = []
        self.counts = {"accepted": 0, "crc": 0}

    def send_fcc_status(self, uptime_s, state):
        self.sent.append((uptime_s, state))
        return True

    def counters(self):
        return dict(self.counts)


def _told(loop, monitor):
    before = len(loop.events)
    monitor(None)
    return list(loop.events)[before:]


def test_a_stale_source_is_told_once_and_its_return_once():
    loop, link = _Loop(), _Link()
    monitor = HealthMonitor(loop, link, time.monotonic_ns(), reporter=loop.reporter)
    assert _told(loop, monitor) == []  # the grace after start: nothing is stale yet
    monitor.started_ns -= int((NODE_STATUS_TIMEOUT_S + 1) * 1e9)  # now nothing came for 4 s
    lost = [(Severity.WARNING, f"gyro: no NODE_STATUS for {NODE_STATUS_TIMEOUT_S:.0f} s"),
            (Severity.WARNING, f"fin servos: no NODE_STATUS for {NODE_STATUS_TIMEOUT_S:.0f} s"),
            (Severity.WARNING, f"fin servos: no FIN_POS for {NODE_STATUS_TIMEOUT_S:.0f} s")]
    assert _told(loop, monitor) == lost
    assert _told(loop, monitor) == []  # still stale: said already
    status = NodeStatus(NodeId.GYRO, 5, NodeState.OPERATIONAL, 0)
    link.node_status[int(NodeId.GYRO)] = (status, time.monotonic_ns())
    link.fin_position_rx_ns = time.monotonic_ns()
    assert _told(loop, monitor) == [(Severity.INFO, f"gyro: NODE_STATUS back (state {NodeState.OPERATIONAL})"),
                                    (Severity.INFO, "fin servos: FIN_POS back")]
    assert _told(loop, monitor) == []  # fresh: nothing new
    link.node_status[int(NodeId.GYRO)] = (status, time.monotonic_ns() - int(4e9))
    assert _told(loop, monitor) == [lost[0]]  # lost again: told again
    assert _told(loop, monitor) == []


def test_new_counts_are_told_every_second_and_the_fcc_status_is_sent():
    loop, link = _Loop(), _Link()
    monitor = HealthMonitor(loop, link, time.monotonic_ns(), reporter=loop.reporter)
    link.counts["crc"] = 2
    link.counts["accepted"] = 50
    assert _told(loop, monitor) == [(Severity.WARNING, "CAN rx: 2 rejected: crc (total 2)")]
    assert _told(loop, monitor) == []
    link.counts["crc"] = 3
    assert _told(loop, monitor) == [(Severity.WARNING, "CAN rx: 1 rejected: crc (total 3)")]
    assert [state for _, state in link.sent] == [int(NodeState.OPERATIONAL)] * 3
