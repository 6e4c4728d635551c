"""The health group's task, 1 Hz: the FCC's own NODE_STATUS, the devices' freshness, the bus and the counters.

Each second it judges the bus (a CAN link's `BusHealth`), sends the FCC's
NODE_STATUS with the state the mode, the bus and the actuator monitor give,
tells a device whose NODE_STATUS (or the servos' FIN_POS) went stale and its
return, and tells the new counts of the link's counters. Its texts are the
declared events of `flightsw.app.events` and `flightsw.devices.events`.
"""

from __future__ import annotations

import logging
import time

from flightsw.app import events
from flightsw.base.events import EventReporter, Occurrence, Throttle
from flightsw.control.actuator_monitor import ActuatorMonitorTask
from flightsw.control.modes import Mode
from flightsw.control.pitch_loop import PitchLoop
from flightsw.devices.bus_health import BusHealth, BusStatus
from flightsw.devices.events import BUS_STATUS_EVENTS
from flightsw.devices.link import BusObserved, DeviceLink, NodeId, NodeState
from flightsw.timing.clocks import CycleInfo

__all__ = ["NODE_STATUS_TIMEOUT_S", "HealthMonitor"]

_log = logging.getLogger("flightsw")

#: A device whose NODE_STATUS is older than this is reported missing (ICD: 1 Hz).
NODE_STATUS_TIMEOUT_S = 3.0
#: What the health monitor watches for freshness: two nodes' NODE_STATUS, the servos' FIN_POS.
_FRESHNESS_SOURCES = ("gyro", "fin servos", "fin positions")
#: The FCC's state a bus status gives.
_BUS_NODE_STATE = {BusStatus.OK: NodeState.BOOT, BusStatus.DEGRADED: NodeState.DEGRADED,
                   BusStatus.FAULT: NodeState.FAULT}


class HealthMonitor:
    """The health group's task, 1 Hz: the FCC's own NODE_STATUS, the devices' freshness, the counters.

    A device whose NODE_STATUS, or the servos' FIN_POS, is older than
    :data:`NODE_STATUS_TIMEOUT_S` is told missing once, and back once; new
    counts of the link's counters are told every second.

    Parameters
    ----------
    loop : PitchLoop
        Its mode gives the FCC's state.
    link : DeviceLink
        The device link watched.
    started_ns : int
        CLOCK_MONOTONIC ns at start: uptime, and the grace before a device
        never heard from counts as missing.
    period_s : float, optional
        The control period: the bus-health judge's time is the larger of the
        wall-clock and the control-cycle time elapsed (`flightsw.devices.bus_health`).
    reporter : EventReporter, optional
        Tells the events: the flight process's one reporter; default one of its own.

    The link's ``bus_health`` judge (CAN), where there is one, is fed the
    link's `bus_observation` each second; a change of its status is told
    (with the reason) and sets the FCC's state.
    """

    def __init__(self, loop: PitchLoop, link: DeviceLink, started_ns: int, period_s: float = 0.01,
                 reporter: EventReporter | None = None) -> None:
        self.loop = loop
        self.link = link
        self.started_ns = started_ns
        self.period_s = period_s
        self.reporter = reporter if reporter is not None else EventReporter(_log)
        #: The control group's actuator monitor (ActuatorMonitorTask), where there is one.
        self.actuators: ActuatorMonitorTask | None = None
        self._bus_time_s = 0.0
        self._bus_mark: tuple[int, int | None] | None = None  # (monotonic ns, cycle index) of the last judgement
        # A source going stale is told once, and its return once: each of a pair is a
        # throttled kind that the other one resets (an edge, not a level: the event counts
        # changes). Every source counts as present at start, so only a loss is news.
        self._told = Throttle()
        for source in _FRESHNESS_SOURCES:
            self._told.allow((source, "back"))
        self._last_counters: dict[str, int] = {}

    def fcc_state(self) -> NodeState:
        """The FCC's NODE_STATUS state from the mode.

        Returns
        -------
        NodeState
            DEGRADED in failsafe (it flies nothing), BOOT in boot, OPERATIONAL
            otherwise; DEGRADED or FAULT at least while the bus is (bus health);
            DEGRADED at least while a fin is not following its commands or FIN_POS
            is lost (the actuator monitor, `actuators`).
        """
        mode = self.loop.mode_state.mode
        if mode == Mode.FAILSAFE:
            state = NodeState.DEGRADED
        elif mode == Mode.BOOT:
            state = NodeState.BOOT
        else:
            state = NodeState.OPERATIONAL
        bus = self.link.bus_health
        if bus is not None:
            state = max(state, _BUS_NODE_STATE[bus.status])
        am = self.actuators
        if am is not None and (am.monitor.fin_pos_lost or any(am.monitor.not_following)):
            state = max(state, NodeState.DEGRADED)  # it flies on, with less authority than it thinks
        return state

    def _judge_bus(self, bus: BusHealth, link: BusObserved, now_ns: int, info: CycleInfo | None) -> None:
        """Feed the bus-health judge one observation; tell a change of its status."""
        index = info.index if info is not None else None  # None: called outside the executive (tests)
        mark = self._bus_mark
        if mark is not None:
            wall_s = (now_ns - mark[0]) * 1e-9
            cycles_s = (index - mark[1]) * self.period_s if index is not None and mark[1] is not None else 0.0
            self._bus_time_s += max(wall_s, cycles_s)
        self._bus_mark = (now_ns, index)
        before = bus.status
        verdict = bus.update(self._bus_time_s, link.bus_observation())
        if verdict.status != before:
            why = verdict.reason if verdict.reason else f"no bad frames, every load nominal (was {before.name})"
            self.reporter.emit(BUS_STATUS_EVENTS[verdict.status], link=self.link.kind, why=why)

    def _freshness(self, source: str, stale: bool, lost: Occurrence, back: Occurrence) -> None:
        """Tell once that ``source`` went stale (``lost``), and once that it came back (``back``)."""
        if stale:
            if self._told.allow((source, "lost")):
                self._told.reset((source, "back"))
                self.reporter.tell(lost)
        elif self._told.allow((source, "back")):
            self._told.reset((source, "lost"))
            self.reporter.tell(back)

    def __call__(self, info: CycleInfo | None) -> None:
        now = time.monotonic_ns()
        link = self.link
        bus = link.bus_health
        if bus is not None and isinstance(link, BusObserved):
            self._judge_bus(bus, link, now, info)
        link.send_fcc_status(int((now - self.started_ns) // 1_000_000_000), int(self.fcc_state()))
        timeout_ns = NODE_STATUS_TIMEOUT_S * 1e9
        for node, name in ((NodeId.GYRO, "gyro"), (NodeId.FIN_SERVOS, "fin servos")):
            entry = link.node_status.get(int(node))
            seen_ns = entry[1] if entry is not None else self.started_ns  # grace after start
            state = entry[0].state if entry is not None else None  # back after a loss: a NODE_STATUS came
            self._freshness(name, (now - seen_ns) > timeout_ns,
                            Occurrence(events.NODE_STATUS_LOST, {"node": name, "timeout_s": NODE_STATUS_TIMEOUT_S}),
                            Occurrence(events.NODE_STATUS_BACK, {"node": name, "state": state}))
        # FIN_POS: the servos' measured positions, 100 Hz by the ICD
        pos_ns = link.fin_position_rx_ns or self.started_ns
        pos_stale = link.provides_fin_position and (now - pos_ns) > timeout_ns
        self._freshness("fin positions", pos_stale,
                        Occurrence(events.FIN_POS_STALE, {"timeout_s": NODE_STATUS_TIMEOUT_S}),
                        Occurrence(events.FIN_POS_FRESH, {}))
        self._tell_counters()

    def _tell_counters(self) -> None:
        """Tell the new counts of the link's counters since the last second."""
        counters = self.link.counters()
        rejected = self.link.rejection_kinds
        for what, count in counters.items():
            new = count - self._last_counters.get(what, 0)
            if what == "accepted" or new <= 0:
                continue
            if what == "send_errors":
                self.reporter.emit(events.TX_SEND_ERRORS, link=self.link.kind, new=new, total=count)
            elif what in rejected:
                self.reporter.emit(events.RX_REJECTED, link=self.link.kind, new=new, what=what, total=count)
            else:  # lost or superseded samples, other traffic: noted, not rejections
                self.reporter.emit(events.RX_NOTED, link=self.link.kind, new=new, what=what, total=count)
        self._last_counters = counters
