"""What the ground link sees of the vehicle, and what it may ask of it.

The MAVLink ground link (:mod:`flightsw.ground.link`) never touches the
flight software's objects. It reads a `VehicleState` (a flat snapshot:
mode, pitch, fins, loop timing, parameter values) and sends requests (arm,
disarm, mode, parameter set) that the flight side (`FlightAccess`, the app's
`flightsw.app.vehicle_access.VehicleAccess`)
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

from collections.abc import Callable
from typing import Annotated, Any, NamedTuple, Protocol, get_type_hints

from flightsw.base.errors import EXIT_CANNOT_START, ConfigError, FlightSwError
from flightsw.ground.params import SPECS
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


class StateShapeError(FlightSwError, ValueError):
    """A `VehicleState` that does not fit its declared wire layout (a tuple field of the wrong width)."""

    exit_status = EXIT_CANNOT_START
    label = "cannot start"


class Wire(NamedTuple):
    """A `VehicleState` field's wire form: a :mod:`struct` code and how many of it (more than 1: a tuple).

    Parameters
    ----------
    code : str
        The :mod:`struct` format character.
    width : int
        Values of that format; 1 is a scalar field, more a tuple of that many.
    """

    code: str
    width: int = 1


class VehicleState(NamedTuple):
    """The snapshot the ground link reads (times in ns, angles in rad), declared once.

    Each field's annotation carries its `Wire` form: the shared memory's layout
    (`STATE_WIRE`), the flat form's slices (`state_from_flat`) and its order
    (`flat_of_state`) all derive from this class, so two fields cannot be swapped
    in one place and not in another.
    """

    mode: Annotated[int, Wire("B")]                 # flightsw.control.modes.Mode
    armed: Annotated[bool, Wire("?")]
    gyro_healthy: Annotated[bool, Wire("?")]        # good samples flow (arming is allowed)
    fins_fresh: Annotated[bool, Wire("?")]          # FIN_POS newer than FIN_POS_STALE_NS
    has_fin_positions: Annotated[bool, Wire("?")]   # the device link reports FIN_POS at all
    pitch_rad: Annotated[float, Wire("d")]          # Theta_s, the integrated gyro
    pitch_rate_rad_s: Annotated[float, Wire("d")]   # newest gyro sample
    reference_rad: Annotated[float, Wire("d")]
    fin_limit_rad: Annotated[float, Wire("d")]
    fins: Annotated[tuple, Wire("d", 4)]            # commanded, rad
    fin_positions: Annotated[tuple, Wire("d", 4)]   # measured (FIN_POS), rad; zeros unless fins_fresh
    cycles: Annotated[int, Wire("Q")]               # executive cycles and busy time: the load
    busy_ns: Annotated[int, Wire("Q")]
    period_ns: Annotated[int, Wire("Q")]
    cycle_slips: Annotated[int, Wire("I")]
    overruns: Annotated[int, Wire("I")]
    can_rejected: Annotated[int, Wire("I")]         # device-link input rejected (the link's rejection_kinds)
    ctl_exec: Annotated[tuple, Wire("q", 3)]        # control group exec time (last, max, count)
    ctl_period_error: Annotated[tuple, Wire("q", 3)]  # control group period error (last, max |.|, count)
    link_exec: Annotated[tuple, Wire("q", 3)]       # telemetry group exec time (last, max, count)
    bus_status: Annotated[int, Wire("B")]           # flightsw.devices.bus_health.BusStatus (0 OK: also no bus)
    bus_drop_rate_cpct: Annotated[int, Wire("H")]   # rejected / received frames over the bus-health window, c%
    params: Annotated[tuple, Wire("d", N_PARAMS)]   # values, in flightsw.ground.params.SPECS order


def _declared_wire() -> tuple[Wire, ...]:
    """Each `VehicleState` field's `Wire`, in field order, read from the annotations."""
    hints = get_type_hints(VehicleState, include_extras=True)
    out = []
    for name in VehicleState._fields:
        wire = [m for m in getattr(hints[name], "__metadata__", ()) if isinstance(m, Wire)]
        if len(wire) != 1:
            raise StateShapeError(f"VehicleState.{name}: its annotation carries no Wire")
        out.append(wire[0])
    return tuple(out)


#: The flat wire layout of a VehicleState, derived: (format, count) per field, in field order.
STATE_WIRE: tuple[tuple[str, int], ...] = tuple((w.code, w.width) for w in _declared_wire())
#: Per field, 0 for a scalar, else its count: what `flat_of_state` spreads.
_COUNTS = tuple(0 if n == 1 else n for _, n in STATE_WIRE)
_SLICES: list[int | slice] = []
_k = 0
for _f, _n in STATE_WIRE:
    _SLICES.append(_k if _n == 1 else slice(_k, _k + _n))
    _k += _n
#: Values in the flat form.
FLAT_LEN = _k
del _k, _f, _n


def state_from_flat(flat) -> VehicleState:
    """A `VehicleState` from its flat form.

    Parameters
    ----------
    flat : sequence
        The fields in `STATE_WIRE` order, a tuple field spread over its width
        (`flat_of_state`, or the shared memory's state region).

    Returns
    -------
    VehicleState
        The snapshot, tuple fields as tuples.
    """
    # a scalar or a tuple per field, as _SLICES says: beyond what mypy can follow
    return VehicleState(*[flat[s] if isinstance(s, int) else tuple(flat[s]) for s in _SLICES])  # type: ignore[arg-type]


def flat_of_state(state: VehicleState) -> tuple:
    """The flat form of a `VehicleState`: its fields in order, each tuple field spread.

    Parameters
    ----------
    state : VehicleState
        The snapshot.

    Returns
    -------
    tuple
        `FLAT_LEN` values, in `STATE_WIRE` order.
    """
    flat: list = []
    values: tuple[Any, ...] = state
    for value, count in zip(values, _COUNTS):
        if count:
            if len(value) != count:
                raise StateShapeError(f"a tuple of {count} expected, got {len(value)}")
            flat.extend(value)
        else:
            flat.append(value)
    return tuple(flat)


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


class FlightAccess(Protocol):
    """What the ground layer needs of the flight side (`flightsw.app.vehicle_access.VehicleAccess`).

    `LocalVehicle` (inline) and `flightsw.ground.port.GroundPort` (across processes)
    read the vehicle and carry out requests only through it, so the ground layer
    imports nothing of the layers the flight side reads (app, devices, timing).
    """

    @property
    def param_values(self) -> tuple:
        """Parameter values as last read (after the latest set), in ``SPECS`` order."""
        ...

    def flat(self) -> tuple:
        """The state now in its flat form (`flat_of_state`).

        Returns
        -------
        tuple
            `FLAT_LEN` values in `STATE_WIRE` order.
        """
        ...

    def state(self) -> VehicleState:
        """The state now.

        Returns
        -------
        VehicleState
            The snapshot.
        """
        ...

    def execute(self, kind: int, index: int, value: float) -> Reply:
        """Carry out one request (``REQ_*``) on the loop.

        Parameters
        ----------
        kind : int
            ``REQ_*``.
        index : int
            The custom mode or the parameter index.
        value : float
            The parameter's new value.

        Returns
        -------
        Reply
            The result, its reason and the parameter values after it.
        """
        ...

    def take_event(self) -> tuple[int, str] | None:
        """The oldest operator text of the flight side not yet sent.

        Returns
        -------
        tuple of (int, str) or None
            ``(severity, text)``; None when there is none.
        """
        ...


class LocalVehicle:
    """`GroundLink`'s view of a vehicle in the same process (``process = "inline"``): a `Vehicle`.

    Parameters
    ----------
    access : FlightAccess
        The flight side it reads and asks directly.
    """

    def __init__(self, access: FlightAccess) -> None:
        self.access = access

    @property
    def state(self) -> VehicleState:
        """The state now (`FlightAccess.state`)."""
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
