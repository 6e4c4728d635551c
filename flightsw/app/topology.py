"""The one place that wires the flight software together.

Reading :func:`build_flight_software` top to bottom gives the data flow of a
cycle::

    bus --frames--> CanDeviceLink --GyroSample--> PitchLoop --fins--> CanDeviceLink --FIN_CMD--> bus
                                                    |  (control law, modes, mixer)
                                                    +--record--> FlightLogWriter
    clock: WallClock (poll the link each cycle) or TriggerClock(link.wait_for_sample)
    rate groups: control 100 Hz | telemetry (ground link) | health 1 Hz (NODE_STATUS, monitors)
                 | notify (under systemd: STATUS, WATCHDOG=1 while control keeps time)
    events: one EventReporter -> the log, the ground link's STATUSTEXT queue, the summary's counts

Every part it opens (the bus, the flight log, the ground link) is on one exit
stack: a later step that fails closes them again before the error goes up.
"""

from __future__ import annotations

import json
import logging
import time
from contextlib import ExitStack
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from flightsw.app import events
from flightsw.app.config import FlightConfig
from flightsw.app.debug_stall import ControlStall
from flightsw.app.designer import DesignCache, Designer, default_cache_dir
from flightsw.app.flight_log import FlightLogWriter
from flightsw.app.health_monitor import HealthMonitor
from flightsw.app.log_store import LOG_NAME, open_new_log
from flightsw.app.sd_notify import Notifier, WatchdogTask, watchdog_divisor
from flightsw.base.events import EventReporter
from flightsw.control.actuator_monitor import ActuatorMonitor, ActuatorMonitorTask
from flightsw.control.law import PitchController
from flightsw.control.modes import ModeRules
from flightsw.control.pitch_loop import PitchLoop
from flightsw.devices.bus_health import BusHealth
from flightsw.devices.e2e import StreamStateMachine, StuckCheck
from flightsw.devices.link import BusObserved, DeviceLink
from flightsw.devices.settings import BusHealthSection, GyroStreamSection
from flightsw.devices.stream_rate import RateCheck
from flightsw.devices.transports import TRANSPORTS
from flightsw.timing.clocks import CLOCK_SOURCES
from flightsw.timing.executive import Executive, RateGroup

_log = logging.getLogger("flightsw")


@runtime_checkable
class HealthChecked(Protocol):
    """A ground link with a check of its own for the health group (`flightsw.ground`'s GroundPort)."""

    def check(self, info: Any) -> None:
        """Once a second, in the health group.

        Parameters
        ----------
        info : CycleInfo
            The cycle's release information.
        """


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
    reporter : EventReporter or None
        The flight process's one event reporter (its counts are the summary's ``events``).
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
    reporter: EventReporter | None = None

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
            (``sd_notify``, under systemd), which of the heavy
            packages this process has loaded (``heavy_modules``: none of them,
            in a lean flight process) and the declared events' counts (``events``:
            ``{name: occurrences}``, `EventReporter.summary`, of the loop's reporter and the
            ground link's flight-side one; the ground-link process counts its own).
        """
        bus = self.link.bus_health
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
                "heavy_modules": heavy_modules_loaded(),
                "events": self._event_counts()}

    def _event_counts(self) -> dict[str, int]:
        """The declared events' counts of this process: the loop's reporter and the ground side's own."""
        counts = self.reporter.summary() if self.reporter is not None else {}
        if self.ground_link is not None:
            counts = dict(sorted({**counts, **self.ground_link.events.summary()}.items()))
        return counts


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


def _protect_gyro_stream(link: DeviceLink, s: GyroStreamSection, loop: PitchLoop, wall_clock: bool) -> None:
    """Put the gyro stream under end-to-end protection; the link tells its state changes (its reporter).

    On the wall clock a cycle may see one sample more than the gyro sends per
    period (the two clocks drift), and its cycles are a clock of the flight
    software's own for rule 6; on the gyro clock each sample has its own cycle.
    """
    machine = StreamStateMachine(s.window_size, s.min_ok_init, s.max_error_init, s.min_ok_valid,
                                 s.max_error_valid, s.min_ok_invalid, s.max_error_invalid)
    stuck = StuckCheck(s.stuck_samples, s.stuck_min_fin_motion_rad) if s.detect_stuck else None
    rate = (RateCheck(s.rate_jitter_periods, s.rate_max_burst, s.rate_clean_periods, loop.sample_time_s,
                      cycle_clock=wall_clock) if s.check_rate else None)
    link.protect_gyro_stream(s.max_counter_delta, s.max_rate_step_rad_s,
                             s.max_samples_per_cycle + (1 if wall_clock else 0), machine,
                             stuck=stuck, fin_command=lambda: loop.last_pitch_command_rad, rate=rate)


def _bus_health(link: BusObserved, s: BusHealthSection, period_s: float) -> BusHealth:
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


@dataclass
class _Parts:
    """What `build_flight_software` has built so far, step by step (its steps' shared state)."""

    cfg: FlightConfig
    reporter: EventReporter
    opened: ExitStack
    period_s: float
    link: Any = None
    flight_log: FlightLogWriter | None = None
    logs_removed: list[str] = field(default_factory=list)
    log_directory: str = ""
    loop: Any = None
    actuators: ActuatorMonitorTask | None = None
    ground: Any = None
    access: Any = None
    notify: WatchdogTask | None = None
    groups: list[RateGroup] = field(default_factory=list)


def build_flight_software(cfg: FlightConfig, *, log_path: str | None = None, log_dir: str | None = None,
                          ground_url: str | None = None, designer: Designer | None = None,
                          notifier: Notifier | None = None,
                          watchdog_period_s: float | None = None, early_ground: Any = None) -> FlightSoftware:
    """Wire the components for ``cfg``; nothing runs until ``executive.run``.

    Gets the controller's design (flightsw.app.designer), opens the device link, the flight log, the clock
    and the ground link, and puts the tasks in their rate groups (control
    100 Hz, telemetry, health 1 Hz). Everything opened is closed again when a
    later step fails.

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
    if designer is None:
        designer = Designer(DesignCache(default_cache_dir()))
    design = _boot_design(designer, cfg)
    period_s = cfg.airframe.timing.sample_time_s
    base_hz = round(1.0 / period_s)
    with ExitStack() as opened:  # each part opened goes on it: a later step that fails closes them
        # The flight process's one reporter: the log, the ground's STATUSTEXT queue, the summary's counts.
        parts = _Parts(cfg, EventReporter(_log), opened, period_s)
        _open_devices(parts)                       # bus --frames--> link
        _open_log(parts, log_path, log_dir)        # loop --record--> flight log
        clock = CLOCK_SOURCES[cfg.clock.source](cfg.clock, period_s, parts.link.wait_for_sample, parts.reporter)
        _build_control(parts, design)              # link --sample--> loop --fins--> link; actuator monitor
        health_tasks = _build_health(parts)        # NODE_STATUS, freshness, bus health, counters, log space
        _build_ground(parts, ground_url, designer, early_ground, health_tasks)  # telemetry <-> ground station
        parts.groups.append(RateGroup("health", base_hz, health_tasks, phase=base_hz // 2))
        _build_notify(parts, notifier, watchdog_period_s)  # sd_notify STATUS, WATCHDOG=1
        # Lockstep intervals are the simulator's, not ours: count only real slips there.
        slip = float("inf") if cfg.clock.source == "gyro" else None
        executive = Executive(clock, parts.groups, slip_threshold_s=slip, reporter=parts.reporter)
        if parts.access is not None:
            parts.access.executive = executive
        fs = FlightSoftware(cfg, parts.link, parts.loop, executive, parts.flight_log, parts.ground,
                            actuator_monitor=parts.actuators, designer=designer, logs_removed=parts.logs_removed,
                            notify=parts.notify, reporter=parts.reporter)
        opened.pop_all()  # built: the parts are the FlightSoftware's to close now
    return fs


def _boot_design(designer: Designer, cfg: FlightConfig):
    """The boot design: from the cache, else a designer process, which is ended after it.

    Boot waits for its design: control never closes without one, and the design tools
    never load in this process. A designer process that made the boot design holds the
    design stack (~150 MB): it is ended. A redesign in flight starts a new one (the
    request is refused as pending until it is up).
    """
    design = designer.design(cfg.airframe, cfg.control.law, wait=True)
    designer.close()
    return design


def _open_devices(parts: _Parts) -> None:
    """Open the device link (pymavlink, python-can only when chosen); it tells through the one reporter."""
    cfg = parts.cfg
    parts.link = link = TRANSPORTS[cfg.device_link.transport].open(
        cfg.bus, cfg.device_link, fin_limit_rad=cfg.control.fin_limit_rad,
        sample_time_s=parts.period_s, lockstep=cfg.clock.source == "gyro")
    parts.opened.callback(link.close)
    link.reporter = parts.reporter


def _open_log(parts: _Parts, log_path: str | None, log_dir: str | None) -> None:
    """Open this run's flight log (``--log``, ``--log-dir`` or the config's); its stop is told as an event."""
    cfg = parts.cfg
    path = cfg.log.path if log_path is None else log_path
    if log_dir is not None and log_path is None:
        path = ""  # --log-dir: a new log in the directory, not the config's file
    parts.log_directory = cfg.log.directory if log_dir is None else log_dir
    parts.flight_log, parts.logs_removed = _open_flight_log(
        cfg, path, parts.log_directory, meta={
            "config": cfg.source, "law": cfg.control.law, "clock": cfg.clock.source,
            "bus": _link_name(cfg), "sample_time_s": parts.period_s,
            "fin_limit_rad": cfg.control.fin_limit_rad, "tuning": cfg.airframe.tuning_name,
            "started_unix_s": time.time()})
    flight_log = parts.flight_log
    if flight_log is not None:
        parts.opened.callback(flight_log.close)
        reporter = parts.reporter

        def on_stop(reason: str) -> None:
            # Logging may stop before the flight (disk full, size cap): told once, as every other event.
            reporter.emit(events.FLIGHT_LOG_STOPPED, reason=reason)

        flight_log.on_stop = on_stop


def _build_control(parts: _Parts, design) -> None:
    """The control group: the pitch loop, then the actuator monitor (this cycle's FIN_POS and command)."""
    cfg = parts.cfg
    link: DeviceLink = parts.link
    controller: PitchController = design.controller
    parts.loop = loop = PitchLoop(controller, link, fin_limit_rad=cfg.control.fin_limit_rad,
                                  schedule=cfg.reference.schedule,
                                  rules=ModeRules(cfg.modes.good_samples_to_activate,
                                                  cfg.modes.missed_cycles_to_failsafe),
                                  auto_arm=cfg.modes.auto_arm, poll_bus=cfg.clock.source == "wall",
                                  flight_log=parts.flight_log, reporter=parts.reporter)
    if cfg.gyro_stream.protect:
        _protect_gyro_stream(link, cfg.gyro_stream, loop, wall_clock=cfg.clock.source == "wall")
    if isinstance(link, BusObserved):  # CAN: a bus whose health is judged
        link.bus_health = _bus_health(link, cfg.bus_health, parts.period_s)
    if parts.flight_log is not None:
        parts.flight_log.check_space()  # a disk already too full stops logging at start
    tasks: list = [loop]
    am = cfg.actuator_monitor
    if am.enabled and link.provides_fin_position:
        parts.actuators = ActuatorMonitorTask(ActuatorMonitor(
            design.servo_model, tolerance_rad=am.tolerance_rad,
            persistence_cycles=am.persistence_cycles, max_delay_periods=am.max_delay_periods,
            fin_pos_timeout_cycles=am.fin_pos_timeout_cycles, recover_motion_rad=am.recover_motion_rad),
            loop, link, parts.reporter)
        tasks.append(parts.actuators)
    if cfg.debug.stall_control_after_s > 0:  # test only: nothing wired otherwise
        tasks.append(ControlStall(cfg.debug.stall_control_after_s, cfg.debug.stall_cycle_s))
    parts.groups.append(RateGroup("control", 1, tasks))


def _build_health(parts: _Parts) -> list:
    """The health group's tasks: the health monitor and, with a free-space floor, the log's check."""
    monitor = HealthMonitor(parts.loop, parts.link, time.monotonic_ns(), parts.period_s, parts.reporter)
    monitor.actuators = parts.actuators
    tasks: list = [monitor]
    if parts.flight_log is not None and parts.flight_log.min_free_bytes:
        tasks.append(_check_log_space(parts.flight_log))
    return tasks


def _build_ground(parts: _Parts, ground_url: str | None, designer: Designer, early_ground: Any,
                  health_tasks: list) -> None:
    """The telemetry group: the ground link, if a URL is given (and its own check in the health group)."""
    cfg = parts.cfg
    url = cfg.mavlink.ground_url if ground_url is None else ground_url
    if not url:
        return
    ground, parts.access = _ground_link(cfg, url, parts.loop, designer, early_ground,
                                        _served_logs(parts.log_directory, parts.flight_log))
    parts.ground = ground
    parts.opened.callback(ground.close)
    divisor = max(1, round(1.0 / parts.period_s) // ground.rate_hz)
    parts.groups.append(RateGroup("telemetry", divisor, [ground], phase=1 % divisor))
    if isinstance(ground, HealthChecked):
        health_tasks.append(ground.check)


def _build_notify(parts: _Parts, notifier: Notifier | None, watchdog_period_s: float | None) -> None:
    """The notify group (under systemd): the mode as STATUS, WATCHDOG=1 while control keeps time."""
    if notifier is None:
        return
    cfg, loop, period_s = parts.cfg, parts.loop, parts.period_s
    divisor = watchdog_divisor(watchdog_period_s, period_s)
    status = f"{round(1.0 / period_s)} Hz, clock {cfg.clock.source}, law {cfg.control.law}, bus {_link_name(cfg)}"
    parts.notify = WatchdogTask(notifier, parts.groups[0], period_s,
                                lambda: f"mode {loop.mode_state.mode.name}, {status}",
                                watchdog=watchdog_period_s is not None)
    parts.groups.append(RateGroup("notify", divisor, [parts.notify], phase=2 % divisor))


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
