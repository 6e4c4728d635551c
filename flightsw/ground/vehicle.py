"""What the ground link sees of the vehicle, and what it may ask of it.

The MAVLink ground link (:mod:`flightsw.ground.link`) never touches the
flight software's objects. It reads a `VehicleState` (a flat snapshot:
mode, pitch, fins, loop timing, parameter values) and sends requests (arm,
disarm, mode, parameter set) that `VehicleAccess`, on the flight side,
carries out on the `PitchLoop` and answers. Operator texts (mode changes,
faults, parameter changes) come back as events for STATUSTEXT.

By default the ground link runs in its own process
(:mod:`flightsw.ground.process`, ``[mavlink].process = "separate"``):
`GroundPort`, the flight software's telemetry-group task, publishes the
snapshot into shared memory and serves requests from a socket pair, so the
control process makes no syscall for telemetry at all. Why: a syscall or a
pymavlink call woken with cold caches after the 10 ms sleep costs 20-90 us
on the reference machine; done in the flight process they put the ground
link's cost at 60-130 us p99 (tools/bench_ground_link.py), against a budget
of 100 us. ``process = "inline"`` runs the same `GroundLink` in the
telemetry group through `LocalVehicle` (one process: a single-core target,
the in-process tests).

The snapshot and the requests cross the process boundary in the layout
:mod:`flightsw.ground.wire` defines.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import NamedTuple, Protocol

from flightsw.base.errors import ConfigError
from flightsw.base.events import Severity
from flightsw.control.modes import Mode
from flightsw.ground.params import SPECS, FlightParameters
from flightsw.ground.signing import load_signing_key
from flightsw.ground.transport import parse_ground_url

# Requests (ground -> flight).
REQ_ARM = 1
REQ_DISARM = 2
REQ_SET_MODE = 3       # index = the custom mode asked for
REQ_PARAM_SET = 4      # index = parameter index, value = the new value

# Results: MAV_RESULT numbering (MAVLink common.xml), so they go out unchanged.
RESULT_ACCEPTED = 0
RESULT_TEMPORARILY_REJECTED = 1
RESULT_DENIED = 2
RESULT_UNSUPPORTED = 3
RESULT_FAILED = 4

# Reasons in COMMAND_ACK.result_param2 for a refused command (also in a STATUSTEXT).
DENY_NO_GYRO = 1              # arming needs good gyro samples
DENY_CONTROLLER_PENDING = 2   # a controller change waits for its safe point
DENY_MODE = 3                 # that mode cannot be commanded
DENY_BAD_PARAM = 4            # param1/param2 not understood
DENY_BUS_FAULT = 5            # the CAN bus the gyro's data comes over is compromised (bus health FAULT)

#: flightsw.devices.bus_health.BusStatus.FAULT, as the snapshot carries it.
BUS_FAULT = 2

#: FIN_POS is 100 Hz (ICD): older than 20 missed frames is stale.
FIN_POS_STALE_NS = 200_000_000

N_PARAMS = len(SPECS)


class Reply(NamedTuple):
    """The vehicle's answer to one request."""

    result: int                # RESULT_*
    reason: int                # DENY_* for commands; bit i set: parameter i changed (sets)
    params: tuple              # parameter values after the request


class VehicleState(NamedTuple):
    """The snapshot the ground link reads (times in ns, angles in rad)."""

    mode: int                  # flightsw.control.modes.Mode
    armed: bool
    gyro_healthy: bool         # good samples flow (arming is allowed)
    fins_fresh: bool           # FIN_POS newer than FIN_POS_STALE_NS
    has_fin_positions: bool    # the device link reports FIN_POS at all
    pitch_rad: float           # Theta_s, the integrated gyro
    pitch_rate_rad_s: float    # newest gyro sample
    reference_rad: float
    fin_limit_rad: float
    fins: tuple                # commanded, rad
    fin_positions: tuple       # measured (FIN_POS), rad; zeros unless fins_fresh
    cycles: int                # executive cycles and busy time: the load
    busy_ns: int
    period_ns: int
    cycle_slips: int
    overruns: int
    can_rejected: int          # device-link input rejected (the link's rejection_kinds)
    ctl_exec: tuple            # control group exec time (last, max, count)
    ctl_period_error: tuple    # control group period error (last, max |.|, count)
    link_exec: tuple           # telemetry group exec time (last, max, count)
    bus_status: int            # flightsw.devices.bus_health.BusStatus (0 OK: also without a bus to judge)
    bus_drop_rate_cpct: int    # rejected / received frames over the bus-health window, c%
    params: tuple              # values, in flightsw.ground.params.SPECS order


#: The flat wire layout of a VehicleState: (format, width) per field.
STATE_WIRE = (("B", 1), ("?", 1), ("?", 1), ("?", 1), ("?", 1), ("d", 1), ("d", 1), ("d", 1),
              ("d", 1), ("d", 4), ("d", 4), ("Q", 1), ("Q", 1), ("Q", 1), ("I", 1), ("I", 1),
              ("I", 1), ("q", 3), ("q", 3), ("q", 3), ("B", 1), ("H", 1), ("d", N_PARAMS))
assert len(STATE_WIRE) == len(VehicleState._fields)
_SLICES = []
_k = 0
for _f, _n in STATE_WIRE:
    _SLICES.append(_k if _n == 1 else slice(_k, _k + _n))
    _k += _n
del _k, _f, _n


def state_from_flat(flat) -> VehicleState:
    """A `VehicleState` from its flat form.

    Parameters
    ----------
    flat : sequence
        The fields in `STATE_WIRE` order, a tuple field spread over its width
        (`VehicleAccess.flat`, or the shared memory's state region).

    Returns
    -------
    VehicleState
        The snapshot, tuple fields as tuples.
    """
    # a scalar or a tuple per field, as _SLICES says: beyond what mypy can follow
    return VehicleState(*[flat[s] if isinstance(s, int) else tuple(flat[s]) for s in _SLICES])  # type: ignore[arg-type]


def _u32(value: int) -> int:
    return value if value < 0xFFFFFFFF else 0xFFFFFFFF


class GroundSettings(NamedTuple):
    """What the ground link needs of the flight config.

    JSON-able: it is handed to the ground-link process on its command line.
    """

    url: str
    baud: int
    rate_hz: int               # task calls a second ([mavlink].link_rate_hz)
    stream_hz: int             # fast streams ([mavlink].stream_rate_hz)
    signing_key_file: str      # "" = no signing
    start_ns: int              # CLOCK_MONOTONIC at flight-software start: time since boot
    local_port: int = 0        # udpout: own UDP port (0: any; a restart keeps the old one)
    # Signed streams heard so far, (link id, system, component, newest timestamp):
    # a restarted ground-link process starts from them, so no packet it has
    # accepted before can be replayed to it.
    signing_streams: tuple = ()
    rx_buffer_bytes: int = 0   # UDP receive buffer asked of the kernel (0: its default)
    flood_bad_per_s: int = 50  # bad datagrams a second that make a flood
    # The flight logs served by log download (flightsw.ground.logs): their directory
    # ("" = none), file-name pattern, the one being written; the UDP budget.
    log_directory: str = ""
    log_pattern: str = ""
    log_active: str = ""
    log_udp_bytes_s: int = 262144
    param_encoding: str = "bytewise"  # INT32 parameters on the wire: "bytewise" or "c_cast"


def ground_settings(cfg, url: str, start_ns: int, *, log_directory: str = "", log_pattern: str = "",
                    log_active: str = "") -> GroundSettings:
    """The ground link's settings from the flight config, checked before anything starts.

    Parameters
    ----------
    cfg : FlightConfig
        Its ``[mavlink]`` section and the control rate.
    url : str
        The ground URL (`flightsw.ground.transport.parse_ground_url`).
    start_ns : int
        CLOCK_MONOTONIC at flight-software start.
    log_directory, log_pattern, log_active : str, optional
        The flight logs log download serves: the directory (absolute; "" =
        none), the pattern a log's file name matches, the name of the log
        being written ("" = none).

    Returns
    -------
    GroundSettings
        The settings.

    Raises
    ------
    ConfigError
        A malformed URL, or rates that do not divide the control rate and each other.
    SigningKeyError
        The signing key file is missing, too open or not a key.
    """
    m = cfg.mavlink
    base_hz = round(1.0 / cfg.airframe.timing.sample_time_s)
    settings = GroundSettings(url, int(m.baud), int(m.link_rate_hz), int(m.stream_rate_hz),
                              m.signing_key_file, start_ns, rx_buffer_bytes=int(m.rx_buffer_bytes),
                              flood_bad_per_s=int(m.flood_bad_per_s), log_directory=log_directory,
                              log_pattern=log_pattern, log_active=log_active,
                              log_udp_bytes_s=int(m.log_udp_bytes_s),
                              param_encoding=str(m.param_encoding))
    if base_hz % settings.rate_hz:
        raise ConfigError(f"[mavlink].link_rate_hz = {settings.rate_hz} must divide the "
                          f"{base_hz} Hz control rate")
    if settings.rate_hz % settings.stream_hz:
        raise ConfigError(f"[mavlink].stream_rate_hz = {settings.stream_hz} must divide "
                          f"link_rate_hz = {settings.rate_hz}")
    parse_ground_url(url, settings.baud)
    if settings.signing_key_file:
        load_signing_key(settings.signing_key_file)  # refused here: wrong mode, size, missing
    return settings


class Vehicle(Protocol):
    """What `GroundLink` needs of the vehicle: `LocalVehicle` inline, `RemoteVehicle` across processes."""

    @property
    def state(self) -> VehicleState | None:
        """The newest snapshot, or None while there is none (telemetry then stops)."""
        ...

    def request(self, kind: int, index: int, value: float, on_reply: Callable[[Reply], None]) -> None:
        """Ask the flight software to carry out a request; never waits.

        Parameters
        ----------
        kind : int
            ``REQ_ARM``, ``REQ_DISARM``, ``REQ_SET_MODE`` or ``REQ_PARAM_SET``.
        index : int
            The custom mode (set mode) or the parameter index (set).
        value : float
            The new value (set).
        on_reply : callable
            Called with the `Reply` once the flight software has decided: at
            once inline, from a later `RemoteVehicle.poll` across processes,
            never if the request or its reply was dropped.
        """
        ...

    def take_event(self) -> tuple[int, str] | None:
        """The oldest operator text not yet sent.

        Returns
        -------
        tuple of (int, str) or None
            ``(severity, text)``, severity in MAV_SEVERITY numbering; None when
            there is none.
        """
        ...


# ------------------------------------------------------------ the flight side
class VehicleAccess:
    """The flight side: reads the loop into a state, carries out requests.

    Parameters
    ----------
    cfg : FlightConfig
        For the parameter table (initial values, airframe for redesigns).
    loop : PitchLoop
        The loop read and commanded.
    clock_ns : callable, default time.monotonic_ns
        The FIN_POS freshness clock (the device links stamp frames with it).
    build : callable, optional
        Passed to `FlightParameters` (tests use a failing one).

    Attributes
    ----------
    executive : Executive or None
        Set by the topology: the source of load and loop timing.
    params : FlightParameters
    """

    def __init__(self, cfg, loop, clock_ns: Callable[[], int] = time.monotonic_ns,
                 build: Callable | None = None) -> None:
        self.loop = loop
        self.link = loop.link
        self.params = FlightParameters(cfg, loop, build)
        self.executive = None
        self._clock_ns = clock_ns
        self._groups = None
        self._param_values = self._read_params()
        self._has_fin_positions = bool(getattr(self.link, "provides_fin_position", True))
        self._can_rejected = 0
        self._counter_calls = 0

    @property
    def param_values(self) -> tuple:
        """Parameter values as last read (after the latest set)."""
        return self._param_values

    def _read_params(self) -> tuple:
        p = self.params
        return tuple(p.value(i) for i in range(len(p)))

    def gyro_healthy(self) -> bool:
        """Whether good gyro samples flow: the newest is valid, fewer are missed than failsafe takes,
        the gyro stream is not declared INVALID, and the bus its data comes over is not
        FAULT (SYS_STATUS's 3D_GYRO health).

        Returns
        -------
        bool
            True when arming is allowed.
        """
        sample = self.link.sample
        st = self.loop.mode_state
        return (sample is not None and sample.valid and not sample.sensor_fault
                and st.missed_run < self.loop.rules.missed_cycles_to_failsafe
                and not getattr(self.link, "stream_invalid", False)
                and not self.bus_fault())

    def bus_fault(self) -> bool:
        """Whether the bus-health judge says FAULT (`flightsw.devices.bus_health`).

        Returns
        -------
        bool
            False also where the link has no bus to judge.
        """
        bus = getattr(self.link, "bus_health", None)
        return bus is not None and bus.status == BUS_FAULT

    def _bus_figures(self) -> tuple[int, int]:
        bus = getattr(self.link, "bus_health", None)
        if bus is None or bus.verdict is None:
            return 0, 0
        return int(bus.status), min(10000, round(bus.verdict.drop_rate * 10000))

    def fins_fresh(self) -> bool:
        """Whether a FIN_POS frame came within ``FIN_POS_STALE_NS``.

        Returns
        -------
        bool
            True when the measured fins are current.
        """
        link = self.link
        return (link.fin_position is not None
                and self._clock_ns() - link.fin_position_rx_ns < FIN_POS_STALE_NS)

    def _timing_groups(self):
        if self._groups is None:  # the executive's base group is the control group
            ex = self.executive
            telemetry = next((g for g in ex.groups if g.name == "telemetry"), None)
            self._groups = (ex.groups[0], telemetry)
        return self._groups

    def flat(self) -> tuple:
        """The state in its flat form, from plain attribute reads (no objects built).

        Called once per telemetry tick, it also retries a redesign that waited for the
        designer process (`FlightParameters.poll`).

        Returns
        -------
        tuple
            The `VehicleState` fields in `STATE_WIRE` order, tuple fields spread.
        """
        if self.params.poll():  # once per telemetry tick: a redesign that waited for the designer
            self._param_values = self._read_params()
        loop = self.loop
        link = self.link
        st = loop.mode_state
        sample = link.sample
        rate = sample.pitch_rate_rad_s if sample is not None else 0.0
        fresh = self.fins_fresh()
        pos = link.fin_position.fins_rad if fresh else (0.0, 0.0, 0.0, 0.0)
        # The counters are a dict built on each call: a fresh sum every 50 calls
        # (a second at the default link rate) is enough.
        self._counter_calls -= 1
        if self._counter_calls < 0:
            self._counter_calls = 49
            counters = link.counters()
            self._can_rejected = sum(counters[k] for k in link.rejection_kinds)
        ex = self.executive
        if ex is None:
            timing = (0, 0, 1, 0, 0, _u32(self._can_rejected), 0, 0, 0, 0, 0, 0, 0, 0, 0)
        else:
            control, mine = self._timing_groups()
            ce, pe = control.exec_time, control.period_error
            me = mine.exec_time if mine is not None else None
            timing = (ex.cycles, ex.busy_ns, ex.period_ns, _u32(ex.cycle_slips),
                      _u32(sum(g.overruns for g in ex.groups)), _u32(self._can_rejected),
                      ce.last_ns or 0, ce.max_ns or 0, ce.count,
                      pe.last_ns or 0, max(pe.max_ns or 0, -(pe.min_ns or 0)), pe.count,
                      *((me.last_ns or 0, me.max_ns or 0, me.count) if me is not None else (0, 0, 0)))
        return (int(st.mode), st.armed, self.gyro_healthy(), fresh, self._has_fin_positions,
                loop.ctrl_state.pitch_rad, rate, loop.reference_rad, loop.fin_limit_rad,
                *loop.fins, *pos, *timing, *self._bus_figures(), *self._param_values)

    def state(self) -> VehicleState:
        """The state now.

        Returns
        -------
        VehicleState
            The snapshot `flat` gives.
        """
        return state_from_flat(self.flat())

    def take_event(self) -> tuple[int, str] | None:
        """The oldest operator text of the loop not yet sent.

        Returns
        -------
        tuple of (int, str) or None
            ``(severity, text)``; None when there is none.
        """
        events = self.loop.events
        return events.popleft() if events else None

    # --------------------------------------------------------------- requests
    def execute(self, kind: int, index: int, value: float) -> Reply:
        """Carry out one request on the loop; the operator texts it gives go out as events.

        Parameters
        ----------
        kind : int
            ``REQ_*``; another kind is answered ``RESULT_UNSUPPORTED``.
        index : int
            The custom mode (``REQ_SET_MODE``) or the parameter index (``REQ_PARAM_SET``).
        value : float
            The parameter's new value (``REQ_PARAM_SET``).

        Returns
        -------
        Reply
            MAV_RESULT, the ``DENY_*`` reason (commands) or the parameters changed
            (sets), and the parameter values after it.
        """
        if kind == REQ_PARAM_SET:
            return self._param_set(index, value)
        if kind == REQ_ARM:
            result, reason, text = self._arm()
        elif kind == REQ_DISARM:
            result, reason, text = self._disarm()
        elif kind == REQ_SET_MODE:
            result, reason, text = self._set_mode(index)
        else:
            result, reason, text = RESULT_UNSUPPORTED, 0, ""
        if text:
            self.loop.report(Severity.INFO if result == RESULT_ACCEPTED else Severity.WARNING, text)
        return Reply(result, reason, self._param_values)

    def _param_set(self, index: int, value: float) -> Reply:
        if not 0 <= index < N_PARAMS:
            return Reply(RESULT_DENIED, 0, self._param_values)
        before = self._param_values
        outcome = self.params.set(index, float(value))
        after = self._param_values = self._read_params()
        changed = sum(1 << i for i in range(N_PARAMS) if after[i] != before[i])
        if outcome.message:
            self.loop.report(outcome.severity, outcome.message)
        return Reply(RESULT_ACCEPTED if outcome.accepted else RESULT_DENIED, changed, after)

    def _arm(self):
        loop = self.loop
        if loop.mode_state.armed and loop.pending_arm is not False:
            return RESULT_ACCEPTED, 0, ""
        if self.bus_fault():
            return self._bus_denied("arm")
        if not self.gyro_healthy():
            return RESULT_DENIED, DENY_NO_GYRO, "arm denied: no good gyro samples"
        if loop.pending_controller is not None or self.params.redesign_waiting:
            return (RESULT_TEMPORARILY_REJECTED, DENY_CONTROLLER_PENDING,
                    "arm rejected: controller change not applied yet, try again")
        loop.pending_arm = True
        return (RESULT_ACCEPTED, 0,
                f"armed by ground: active after {loop.rules.good_samples_to_activate} good samples")

    def _bus_denied(self, what: str):
        verdict = self.link.bus_health.verdict
        why = verdict.reason if verdict is not None else ""
        return RESULT_DENIED, DENY_BUS_FAULT, f"{what} denied: CAN bus FAULT ({why})"

    def _disarm(self):
        self.loop.pending_arm = False
        return RESULT_ACCEPTED, 0, "disarmed by ground: standby, fins neutral"

    def _set_mode(self, custom_mode: int):
        if custom_mode == Mode.STANDBY:
            return self._disarm()
        if custom_mode == Mode.ACTIVE:
            if self.bus_fault():
                return self._bus_denied("active")
            if not self.gyro_healthy():  # armed or not, active needs the gyro now
                return RESULT_DENIED, DENY_NO_GYRO, "active denied: no good gyro samples"
            return self._arm()
        return (RESULT_DENIED, DENY_MODE,
                f"set mode {custom_mode:g}: only 1 standby and 2 active can be commanded")


class LocalVehicle:
    """`GroundLink`'s view of a vehicle in the same process (``process = "inline"``): a `Vehicle`.

    Parameters
    ----------
    access : VehicleAccess
        The flight side it reads and asks directly.
    """

    def __init__(self, access: VehicleAccess) -> None:
        self.access = access

    @property
    def state(self) -> VehicleState:
        """The state now (`VehicleAccess.state`)."""
        return self.access.state()

    def request(self, kind: int, index: int, value: float, on_reply: Callable[[Reply], None]) -> None:
        """Carry out a request at once and answer it (`Vehicle.request`).

        Parameters
        ----------
        kind : int
            The request (``REQ_*``).
        index : int
            The custom mode or parameter index.
        value : float
            The parameter's new value.
        on_reply : callable
            Called with the `Reply` before this returns.
        """
        on_reply(self.access.execute(kind, index, value))

    def take_event(self) -> tuple[int, str] | None:
        """The oldest operator text not yet sent (`Vehicle.take_event`).

        Returns
        -------
        tuple of (int, str) or None
            ``(severity, text)``; None when there is none.
        """
        return self.access.take_event()
