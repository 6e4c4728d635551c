"""The one place that wires the flight software together.

Reading :func:`build_flight_software` top to bottom gives the data flow of a
cycle::

    bus --frames--> CanDeviceLink --GyroSample--> PitchLoop --fins--> CanDeviceLink --FIN_CMD--> bus
                                                    |  (control law, modes, mixer)
                                                    +--record--> FlightLogWriter
    clock: WallClock (poll the link each cycle) or TriggerClock(link.wait_for_sample)
    rate groups: control 100 Hz | telemetry (ground link) | health 1 Hz (NODE_STATUS, monitors)
                 | notify (under systemd: STATUS, WATCHDOG=1 while control keeps time)
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from flightsw.app.config import FlightConfig
from flightsw.app.debug_stall import ControlStall
from flightsw.app.designer import DesignCache, Designer, default_cache_dir
from flightsw.app.flight_log import FlightLogWriter
from flightsw.app.log_store import LOG_NAME, open_new_log
from flightsw.app.sd_notify import Notifier, WatchdogTask, watchdog_divisor
from flightsw.base.events import Severity, Throttle
from flightsw.control.actuator_monitor import ActuatorMonitor, ActuatorMonitorTask
from flightsw.control.modes import Mode, ModeRules
from flightsw.control.pitch_loop import PitchLoop
from flightsw.devices.bus_health import BusHealth, BusStatus
from flightsw.devices.e2e import StreamState, StreamStateMachine, StuckCheck
from flightsw.devices.link import DeviceLink, NodeId, NodeState
from flightsw.devices.settings import BusHealthSection, GyroStreamSection
from flightsw.devices.transports import TRANSPORTS
from flightsw.timing.clocks import CLOCK_SOURCES
from flightsw.timing.executive import Executive, RateGroup

_log = logging.getLogger("flightsw")

#: A device whose NODE_STATUS is older than this is reported missing (ICD: 1 Hz).
NODE_STATUS_TIMEOUT_S = 3.0
#: What the health monitor watches for freshness: two nodes' NODE_STATUS, the servos' FIN_POS.
_FRESHNESS_SOURCES = ("gyro", "fin servos", "fin positions")
#: How a change of the bus's health is told (STATUSTEXT severity), and the FCC's state it gives.
_BUS_STATUS_SEVERITY = {BusStatus.OK: Severity.INFO, BusStatus.DEGRADED: Severity.WARNING,
                        BusStatus.FAULT: Severity.CRITICAL}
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
        Its mode gives the FCC's state; its ``report`` tells the events.
    link : DeviceLink
        The device link watched.
    started_ns : int
        CLOCK_MONOTONIC ns at start: uptime, and the grace before a device
        never heard from counts as missing.
    period_s : float, optional
        The control period: the bus-health judge's time is the larger of the
        wall-clock and the control-cycle time elapsed (`flightsw.devices.bus_health`).

    The link's ``bus_health`` judge (CAN), where there is one, is fed the
    link's `bus_observation` each second; a change of its status is told
    (with the reason) and sets the FCC's state.
    """

    def __init__(self, loop: PitchLoop, link: DeviceLink, started_ns: int, period_s: float = 0.01) -> None:
        self.loop = loop
        self.link = link
        self.started_ns = started_ns
        self.period_s = period_s
        #: The control group's actuator monitor (ActuatorMonitorTask), where there is one.
        self.actuators: ActuatorMonitorTask | None = None
        self._bus_time_s = 0.0
        self._bus_mark: tuple[int, int | None] | None = None  # (monotonic ns, cycle index) of the last judgement
        # A source going stale is told once, and its return once: each event of a
        # pair is a throttled kind that the other one resets. Every source counts
        # as present at start, so only a loss is news.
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
        bus = getattr(self.link, "bus_health", None)
        if bus is not None:
            state = max(state, _BUS_NODE_STATE[bus.status])
        am = self.actuators
        if am is not None and (am.monitor.fin_pos_lost or any(am.monitor.not_following)):
            state = max(state, NodeState.DEGRADED)  # it flies on, with less authority than it thinks
        return state

    def _judge_bus(self, bus: BusHealth, now_ns: int, info) -> None:
        """Feed the bus-health judge one observation; tell a change of its status."""
        index = getattr(info, "index", None)
        mark = self._bus_mark
        if mark is not None:
            wall_s = (now_ns - mark[0]) * 1e-9
            cycles_s = (index - mark[1]) * self.period_s if index is not None and mark[1] is not None else 0.0
            self._bus_time_s += max(wall_s, cycles_s)
        self._bus_mark = (now_ns, index)
        before = bus.status
        verdict = bus.update(self._bus_time_s, self.link.bus_observation())  # type: ignore[attr-defined]
        if verdict.status != before:
            why = verdict.reason if verdict.reason else f"no bad frames, every load nominal (was {before.name})"
            self.loop.report(_BUS_STATUS_SEVERITY[verdict.status],
                             f"{self.link.kind} bus {verdict.status.name}: {why}")

    def _freshness(self, source: str, stale: bool, lost: str, back: str) -> None:
        """Tell once that ``source`` went stale (``lost``), and once that it came back (``back``)."""
        if stale:
            if self._told.allow((source, "lost")):
                self._told.reset((source, "back"))
                self.loop.report(Severity.WARNING, lost)
        elif self._told.allow((source, "back")):
            self._told.reset((source, "lost"))
            self.loop.report(Severity.INFO, back)

    def __call__(self, info) -> None:
        now = time.monotonic_ns()
        bus = getattr(self.link, "bus_health", None)
        if bus is not None:
            self._judge_bus(bus, now, info)
        self.link.send_fcc_status(int((now - self.started_ns) // 1_000_000_000), int(self.fcc_state()))
        for node, name in ((NodeId.GYRO, "gyro"), (NodeId.FIN_SERVOS, "fin servos")):
            entry = self.link.node_status.get(int(node))
            seen_ns = entry[1] if entry is not None else self.started_ns  # grace after start
            stale = (now - seen_ns) > NODE_STATUS_TIMEOUT_S * 1e9
            state = entry[0].state if entry is not None else None  # back after a loss: a NODE_STATUS came
            self._freshness(name, stale, f"{name}: no NODE_STATUS for {NODE_STATUS_TIMEOUT_S:.0f} s",
                            f"{name}: NODE_STATUS back (state {state})")
        # FIN_POS: the servos' measured positions, 100 Hz by the ICD
        pos_ns = self.link.fin_position_rx_ns or self.started_ns
        pos_stale = (self.link.provides_fin_position
                     and (now - pos_ns) > NODE_STATUS_TIMEOUT_S * 1e9)
        self._freshness("fin positions", pos_stale, f"fin servos: no FIN_POS for {NODE_STATUS_TIMEOUT_S:.0f} s",
                        "fin servos: FIN_POS back")
        counters = self.link.counters()
        rejected = self.link.rejection_kinds
        for kind, count in counters.items():
            new = count - self._last_counters.get(kind, 0)
            if kind == "accepted" or new <= 0:
                continue
            if kind == "send_errors":
                text = f"tx: {new} send error(s)"
            elif kind in rejected:
                text = f"rx: {new} rejected: {kind}"
            else:  # lost or superseded samples, other traffic: noted, not rejections
                text = f"rx: {new} {kind}"
            self.loop.report(Severity.WARNING, f"{self.link.kind} {text} (total {count})")
        self._last_counters = counters


@dataclass
class FlightSoftware:
    """The assembled program: ``executive.run`` flies until stopped.

    Attributes
    ----------
    config : FlightConfig
        What it was built from.
    link : DeviceLink
        The gyro and fin servos (``CanDeviceLink`` or ``MavlinkHilLink``).
    loop : PitchLoop
        The control group's task.
    executive : Executive
        The rate groups on their clock.
    flight_log : FlightLogWriter or None
        The flight log, if one is written.
    ground_link : GroundPort, GroundLink or None
        The telemetry group's task, if there is a ground link.
    realtime_report : list of str
        What the real-time settings achieved (``flightsw run`` fills it in).
    designer : Designer or None
        Where its designs came from, and its designer process (closed with it).
    logs_removed : list of str
        The old logs the log directory's retention deleted at start.
    notify : WatchdogTask or None
        The sd_notify task (under systemd): ``flightsw run`` sends READY and STOPPING through it.
    """

    config: FlightConfig
    link: DeviceLink  # CanDeviceLink or MavlinkHilLink
    loop: PitchLoop
    executive: Executive
    flight_log: FlightLogWriter | None
    ground_link: Any = None
    realtime_report: list[str] = field(default_factory=list)
    actuator_monitor: ActuatorMonitorTask | None = None
    designer: Designer | None = None
    logs_removed: list[str] = field(default_factory=list)
    notify: WatchdogTask | None = None

    def close(self) -> None:
        """Shutdown: neutral fins, then the flight log, the ground link and the device link closed."""
        try:
            self.loop.send_neutral()
        finally:
            if self.flight_log is not None:
                self.flight_log.close()
            if self.ground_link is not None:
                self.ground_link.close()
            if self.designer is not None:
                self.designer.close()
            self.link.close()

    def summary(self) -> dict[str, Any]:
        """The end-of-run summary (``flightsw run --summary-json``).

        Returns
        -------
        dict
            ``cycles``, final ``mode``, the device link's counters (``can``),
            the bus's health (``bus_health``, CAN only: status, worst, changes),
            the executive's statistics, the ground link's counters, the
            flight-log record count (``log_records``) and the log's ``path``,
            ``records``, why it ``stopped`` early (None: it did not) and the old logs
            ``removed`` at start (``log``), the actuator monitor's reports, where the
            designs came from (``design_sources``), the sd_notify counters
            (``sd_notify``, under systemd) and which of the heavy
            packages this process has loaded (``heavy_modules``: none of them,
            in a lean flight process).
        """
        bus = getattr(self.link, "bus_health", None)
        return {"cycles": self.loop.cycles, "mode": self.loop.mode_state.mode.name,
                "can": self.link.counters(), "bus_health": bus.summary() if bus is not None else None,
                "executive": self.executive.stats(),
                "ground_link": self.ground_link.counters() if self.ground_link is not None else {},
                "log_records": self.flight_log.records if self.flight_log else 0,
                "log": ({"path": str(self.flight_log.path), "records": self.flight_log.records,
                         "stopped": self.flight_log.stopped, "removed": list(self.logs_removed)}
                        if self.flight_log is not None else None),
                "actuator_monitor": self.actuator_monitor.summary() if self.actuator_monitor else None,
                "design_sources": dict(self.designer.sources) if self.designer is not None else {},
                "sd_notify": self.notify.counters() if self.notify is not None else None,
                "heavy_modules": heavy_modules_loaded()}


#: Packages a flight process does not need: the design tools and plotting (numpy too, on the hot path).
HEAVY_PACKAGES = ("numpy", "scipy", "control", "matplotlib")


def heavy_modules_loaded() -> list[str]:
    """Which of `HEAVY_PACKAGES` this process has imported.

    Returns
    -------
    list of str
        Their names, in `HEAVY_PACKAGES` order.
    """
    import sys

    return [name for name in HEAVY_PACKAGES if name in sys.modules]


#: How a change of the gyro stream's state is told (STATUSTEXT severity).
_STREAM_STATE_SEVERITY = {StreamState.INVALID: Severity.CRITICAL, StreamState.VALID: Severity.INFO,
                          StreamState.INIT: Severity.NOTICE, StreamState.NODATA: Severity.WARNING}


def _protect_gyro_stream(link: DeviceLink, s: GyroStreamSection, loop: PitchLoop, wall_clock: bool) -> None:
    """Put the gyro stream under end-to-end protection; its state changes become the loop's events.

    On the wall clock a cycle may see one sample more than the gyro sends per
    period (the two clocks drift); on the gyro clock each sample has its own cycle.
    """
    machine = StreamStateMachine(s.window_size, s.min_ok_init, s.max_error_init, s.min_ok_valid,
                                 s.max_error_valid, s.min_ok_invalid, s.max_error_invalid)

    def on_state(state: StreamState, text: str) -> None:
        loop.report(_STREAM_STATE_SEVERITY[state], text)

    stuck = StuckCheck(s.stuck_samples, s.stuck_min_fin_motion_rad) if s.detect_stuck else None
    link.protect_gyro_stream(s.max_counter_delta, s.max_rate_step_rad_s,
                             s.max_samples_per_cycle + (1 if wall_clock else 0), machine, on_state,
                             stuck=stuck, fin_command=lambda: loop.last_pitch_command_rad)


def _bus_health(link: Any, s: BusHealthSection, period_s: float) -> BusHealth:
    """The bus-health judge of a CAN link: [bus_health]'s thresholds, the ICD's loads at ``period_s``."""
    return BusHealth(s.window_s, link.expected_loads_hz(period_s), id_names=link.id_names(),
                     degraded_rejected_per_s=s.degraded_rejected_per_s,
                     fault_rejected_per_s=s.fault_rejected_per_s,
                     degraded_load_ratio=s.degraded_load_ratio, fault_load_ratio=s.fault_load_ratio)


def _open_flight_log(cfg: FlightConfig, path: str, directory: str,
                     meta: dict[str, Any]) -> tuple[FlightLogWriter | None, list[str]]:
    """This run's flight log: the file ``path``, else a new one in ``directory``, else none.

    Returns the writer and the names of the old logs retention deleted.
    """
    s = cfg.log
    max_bytes, min_free_bytes = int(s.max_file_mb * 1e6), int(s.min_free_mb * 1e6)
    if path:
        return FlightLogWriter(path, meta, max_bytes=max_bytes, min_free_bytes=min_free_bytes), []
    if directory:
        writer, removed = open_new_log(directory, meta, keep_newest=s.keep_newest,
                                       max_total_bytes=int(s.max_total_mb * 1e6), max_bytes=max_bytes,
                                       min_free_bytes=min_free_bytes)
        return writer, [p.name for p in removed]
    return None, []


def _check_log_space(flight_log: FlightLogWriter):
    """The health group's task: the flight log's free-space check, once a second."""
    def check_log_space(info) -> None:
        flight_log.check_space()
    return check_log_space


def build_flight_software(cfg: FlightConfig, *, log_path: str | None = None, log_dir: str | None = None,
                          ground_url: str | None = None, designer: Designer | None = None,
                          notifier: Notifier | None = None,
                          watchdog_period_s: float | None = None, early_ground: Any = None) -> FlightSoftware:
    """Wire the components for ``cfg``; nothing runs until ``executive.run``.

    Gets the controller's design (flightsw.app.designer), opens the device link, the flight log, the clock
    and the ground link, and puts the tasks in their rate groups (control
    100 Hz, telemetry, health 1 Hz). What was opened is closed again when a
    later part fails.

    Parameters
    ----------
    cfg : FlightConfig
        The validated flight config.
    log_path : str, optional
        Overrides ``[log].path`` (``""``: no log).
    log_dir : str, optional
        Overrides ``[log].directory``, and ``[log].path`` with ``""`` unless
        ``log_path`` is given too (``""``: no log).
    ground_url : str, optional
        Overrides ``[mavlink].ground_url`` (``""``: no ground link).
    designer : Designer, optional
        Where designs come from; default the design cache (`default_cache_dir`)
        and a designer process for what it lacks.
    notifier : Notifier, optional
        The sd_notify socket (``$NOTIFY_SOCKET``): a "notify" group sends the
        mode as STATUS and, with ``watchdog_period_s``, the watchdog pings
        while the control group keeps time (flightsw.app.sd_notify).
    watchdog_period_s : float, optional
        ``$WATCHDOG_USEC`` in s: ping `PINGS_PER_PERIOD` times in it.
    early_ground : flightsw.ground.process.EarlyGroundProcess, optional
        The ground-link process `flightsw.app.run` started at the beginning of
        boot (separate placement), taken over by the ground link; the caller
        closes it if this fails before.

    Returns
    -------
    FlightSoftware
        Ready to run.

    Raises
    ------
    FlightSwError
        A design that cannot be realised, a bus or ground link that cannot be
        opened, a log directory that cannot be created or written (the class
        says which; :mod:`flightsw.base.errors`).
    ValueError
        A driver refused its arguments (an unknown CAN interface, a malformed channel).
    OSError
        A device, file or permission the system refused.
    """
    af = cfg.airframe
    if designer is None:
        designer = Designer(DesignCache(default_cache_dir()))
    # Boot waits for its design (from the cache, else a designer process): control never
    # closes without one, and the design tools never load in this process.
    design = designer.design(af, cfg.control.law, wait=True)
    # A designer process that made the boot design holds the design stack (~150 MB): end it. A
    # redesign in flight starts a new one (the request is refused as pending until it is up).
    designer.close()
    controller = design.controller
    link = TRANSPORTS[cfg.device_link.transport].open(  # pymavlink, python-can only when chosen
        cfg.bus, cfg.device_link, fin_limit_rad=cfg.control.fin_limit_rad,
        sample_time_s=af.timing.sample_time_s, lockstep=cfg.clock.source == "gyro")

    path = cfg.log.path if log_path is None else log_path
    if log_dir is not None and log_path is None:
        path = ""  # --log-dir: a new log in the directory, not the config's file
    directory = cfg.log.directory if log_dir is None else log_dir
    try:
        flight_log, logs_removed = _open_flight_log(
            cfg, path, directory, meta={
                "config": cfg.source, "law": cfg.control.law, "clock": cfg.clock.source,
                "bus": _link_name(cfg), "sample_time_s": af.timing.sample_time_s,
                "fin_limit_rad": cfg.control.fin_limit_rad, "tuning": af.tuning_name,
                "started_unix_s": time.time()})
    except BaseException:
        link.close()  # the bus is open already: release it before the error goes up
        raise

    period_s = af.timing.sample_time_s
    clock = CLOCK_SOURCES[cfg.clock.source](cfg.clock, period_s, link.wait_for_sample)

    loop = PitchLoop(controller, link, fin_limit_rad=cfg.control.fin_limit_rad,
                     schedule=cfg.reference.schedule,
                     rules=ModeRules(cfg.modes.good_samples_to_activate,
                                     cfg.modes.missed_cycles_to_failsafe),
                     auto_arm=cfg.modes.auto_arm, poll_bus=cfg.clock.source == "wall",
                     flight_log=flight_log)
    if cfg.gyro_stream.protect:
        _protect_gyro_stream(link, cfg.gyro_stream, loop, wall_clock=cfg.clock.source == "wall")
    if hasattr(link, "bus_observation"):
        link.bus_health = _bus_health(link, cfg.bus_health, period_s)
    health = HealthMonitor(loop, link, time.monotonic_ns(), period_s)
    if flight_log is not None:
        # Logging may stop before the flight (disk full, size cap): told once, as every other event.
        flight_log.on_stop = lambda reason: loop.report(Severity.WARNING,
                                                        f"flight log stopped: {reason}; flying on")
        flight_log.check_space()  # a disk already too full stops logging at start
    base_hz = round(1.0 / period_s)

    ground = None
    url = cfg.mavlink.ground_url if ground_url is None else ground_url
    control_tasks: list = [loop]
    actuators = None
    am = cfg.actuator_monitor
    if am.enabled and link.provides_fin_position:  # after the loop: this cycle's FIN_POS and command
        actuators = ActuatorMonitorTask(ActuatorMonitor(
            design.servo_model, tolerance_rad=am.tolerance_rad,
            persistence_cycles=am.persistence_cycles, max_delay_periods=am.max_delay_periods,
            fin_pos_timeout_cycles=am.fin_pos_timeout_cycles, recover_motion_rad=am.recover_motion_rad),
            loop, link)
        control_tasks.append(actuators)
        health.actuators = actuators
    if cfg.debug.stall_control_after_s > 0:  # test only: nothing wired otherwise
        control_tasks.append(ControlStall(cfg.debug.stall_control_after_s, cfg.debug.stall_cycle_s))
    groups = [RateGroup("control", 1, control_tasks)]
    health_tasks: list = [health]
    if flight_log is not None and flight_log.min_free_bytes:
        health_tasks.append(_check_log_space(flight_log))
    access = None
    if url:
        try:
            ground, access = _ground_link(cfg, url, loop, designer, early_ground,
                                          _served_logs(directory, flight_log))
        except BaseException:
            link.close()  # the bus is open already: release it before the error goes up
            if flight_log is not None:
                flight_log.close()
            raise
        divisor = max(1, base_hz // ground.rate_hz)
        groups.append(RateGroup("telemetry", divisor, [ground], phase=1 % divisor))
        if hasattr(ground, "check"):
            health_tasks.append(ground.check)
    groups.append(RateGroup("health", base_hz, health_tasks, phase=base_hz // 2))
    notify = None
    if notifier is not None:
        divisor = watchdog_divisor(watchdog_period_s, period_s)
        status = f"{base_hz} Hz, clock {cfg.clock.source}, law {cfg.control.law}, bus {_link_name(cfg)}"
        notify = WatchdogTask(notifier, groups[0], period_s, lambda: f"mode {loop.mode_state.mode.name}, {status}",
                              watchdog=watchdog_period_s is not None)
        groups.append(RateGroup("notify", divisor, [notify], phase=2 % divisor))
    # Lockstep intervals are the simulator's, not ours: count only real slips there.
    slip = float("inf") if cfg.clock.source == "gyro" else None
    try:
        executive = Executive(clock, groups, slip_threshold_s=slip)
    except BaseException:
        for part in (ground, flight_log, link):
            if part is not None:
                part.close()
        raise
    if access is not None:
        access.executive = executive
    return FlightSoftware(cfg, link, loop, executive, flight_log, ground, actuator_monitor=actuators,
                          designer=designer, logs_removed=logs_removed, notify=notify)


def _served_logs(directory: str, flight_log: FlightLogWriter | None) -> dict[str, str]:
    """What log download serves (flightsw.ground.logs): the log directory, if any, its
    file-name pattern, and the name of this run's log when it is written there."""
    if not directory:
        return {}
    where = Path(directory).absolute()
    active = ""
    if flight_log is not None and flight_log.path.absolute().parent == where:
        active = flight_log.path.name
    return {"log_directory": str(where), "log_pattern": LOG_NAME.pattern, "log_active": active}


def _ground_link(cfg: FlightConfig, url: str, loop: PitchLoop, designer: Designer, early: Any = None,
                 logs: dict[str, str] | None = None):
    """The telemetry group's task, started by the placement ``[mavlink].process`` names
    (flightsw.ground.placement: a `GroundPort` to a ground-link process, or the
    `GroundLink` itself). A parameter that needs a redesign goes to the designer
    (its process starts at the first such request, not at boot). ``logs``: what
    log download serves (`_served_logs`)."""
    from flightsw.app.vehicle_access import VehicleAccess
    from flightsw.ground.placement import PLACEMENTS
    from flightsw.ground.vehicle import ground_settings
    settings = ground_settings(cfg, url, time.monotonic_ns(), **(logs or {}))
    access = VehicleAccess(cfg, loop, build=lambda airframe, law, tuning: designer.controller(airframe, law, tuning))
    if early is not None:  # started at the beginning of boot (run.py): "separate" only
        from flightsw.ground.placement import start_separate
        return start_separate(settings, access, early=early), access
    return PLACEMENTS[cfg.mavlink.process](settings, access), access


def _link_name(cfg: FlightConfig) -> str:
    return TRANSPORTS[cfg.device_link.transport].describe(cfg.bus, cfg.device_link)


def describe(fs: FlightSoftware) -> str:
    """One JSON line saying what flies: link, clock, law, tuning, fin limit, rate groups.

    Parameters
    ----------
    fs : FlightSoftware
        The assembled program.

    Returns
    -------
    str
        The JSON text, for the start-up log line.
    """
    cfg = fs.config
    return json.dumps({"bus": _link_name(cfg), "clock": cfg.clock.source,
                       "law": cfg.control.law, "tuning": cfg.airframe.tuning_name,
                       "fin_limit_rad": cfg.control.fin_limit_rad,
                       "groups": [(g.name, g.divisor) for g in fs.executive.groups]})
