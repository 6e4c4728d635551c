"""The flight side of the ground link: reads the executive, the device link and the loop into a `VehicleState`.

`VehicleAccess` is what the ground layer's `flightsw.ground.vehicle.FlightAccess`
Protocol asks for: the ground link (inline, on a `LocalVehicle`) or the
ground-link process's port (`flightsw.ground.port.GroundPort`) reads the vehicle
and carries out requests only through it. It lives in the app layer because it
reads the internals of the layers below (control, devices, timing), which the
ground layer must not import; the state's fields are named here, and their order
and wire layout come from the one declaration, `flightsw.ground.vehicle.VehicleState`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from flightsw.app import events
from flightsw.base.events import Occurrence
from flightsw.control.modes import Mode
from flightsw.ground.params import FlightParameters
from flightsw.ground.vehicle import (
    BUS_FAULT,
    DENY_BUS_FAULT,
    DENY_CONTROLLER_PENDING,
    DENY_MODE,
    DENY_NO_GYRO,
    FIN_POS_STALE_NS,
    N_PARAMS,
    REQ_ARM,
    REQ_DISARM,
    REQ_PARAM_SET,
    REQ_SET_MODE,
    RESULT_ACCEPTED,
    RESULT_DENIED,
    RESULT_TEMPORARILY_REJECTED,
    RESULT_UNSUPPORTED,
    Reply,
    VehicleState,
    flat_of_state,
)

if TYPE_CHECKING:
    from flightsw.control.pitch_loop import PitchLoop
    from flightsw.devices.link import DeviceLink
    from flightsw.timing.executive import Executive, RateGroup


def _u32(value: int) -> int:
    return value if value < 0xFFFFFFFF else 0xFFFFFFFF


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

    def __init__(self, cfg, loop: PitchLoop, clock_ns: Callable[[], int] = time.monotonic_ns,
                 build: Callable | None = None) -> None:
        self.loop = loop
        self.link: DeviceLink = loop.link
        self.params = FlightParameters(cfg, loop, build)
        self.executive: Executive | None = None
        self._clock_ns = clock_ns
        self._groups: tuple[RateGroup, RateGroup | None] | None = None
        self._param_values = self._read_params()
        self._has_fin_positions = bool(self.link.provides_fin_position)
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
                and not self.link.stream_invalid
                and not self.bus_fault())

    def bus_fault(self) -> bool:
        """Whether the bus-health judge says FAULT (`flightsw.devices.bus_health`).

        Returns
        -------
        bool
            False also where the link has no bus to judge.
        """
        bus = self.link.bus_health
        return bus is not None and bus.status == BUS_FAULT

    def _bus_figures(self) -> tuple[int, int]:
        bus = self.link.bus_health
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

    def _timing_groups(self, ex: Executive) -> tuple[RateGroup, RateGroup | None]:
        if self._groups is None:  # the executive's base group is the control group
            telemetry = next((g for g in ex.groups if g.name == "telemetry"), None)
            self._groups = (ex.groups[0], telemetry)
        return self._groups

    def flat(self) -> tuple:
        """The state in its flat form, for the shared memory (`flightsw.ground.vehicle.flat_of_state`).

        Called once per telemetry tick, it also retries a redesign that waited for the
        designer process (`FlightParameters.poll`).

        Returns
        -------
        tuple
            The `VehicleState` fields in `STATE_WIRE` order, tuple fields spread.
        """
        return flat_of_state(self.state())

    def state(self) -> VehicleState:
        """The state now, from plain attribute reads; it also retries a waiting redesign (`flat`).

        Returns
        -------
        VehicleState
            The snapshot.
        """
        if self.params.poll():  # once per telemetry tick: a redesign that waited for the designer
            self._param_values = self._read_params()
        loop = self.loop
        link = self.link
        st = loop.mode_state
        sample = link.sample
        rate = sample.pitch_rate_rad_s if sample is not None else 0.0
        fresh = self.fins_fresh()
        fin_position = link.fin_position
        pos = fin_position.fins_rad if fresh and fin_position is not None else (0.0, 0.0, 0.0, 0.0)
        # The counters are a dict built on each call: a fresh sum every 50 calls
        # (a second at the default link rate) is enough.
        self._counter_calls -= 1
        if self._counter_calls < 0:
            self._counter_calls = 49
            counters = link.counters()
            self._can_rejected = sum(counters[k] for k in link.rejection_kinds)
        bus_status, bus_drop_rate_cpct = self._bus_figures()
        # Named, not positioned: the order and the spreading are VehicleState's (flat_of_state).
        return VehicleState(
            mode=int(st.mode), armed=st.armed, gyro_healthy=self.gyro_healthy(), fins_fresh=fresh,
            has_fin_positions=self._has_fin_positions, pitch_rad=loop.ctrl_state.pitch_rad,
            pitch_rate_rad_s=rate, reference_rad=loop.reference_rad, fin_limit_rad=loop.fin_limit_rad,
            fins=tuple(loop.fins), fin_positions=tuple(pos), can_rejected=_u32(self._can_rejected),
            bus_status=bus_status, bus_drop_rate_cpct=bus_drop_rate_cpct, params=self._param_values,
            **self._timing())

    def _timing(self) -> dict[str, Any]:
        """The executive's load and the control and telemetry groups' timing, by `VehicleState` field."""
        ex = self.executive
        if ex is None:
            return {"cycles": 0, "busy_ns": 0, "period_ns": 1, "cycle_slips": 0, "overruns": 0,
                    "ctl_exec": (0, 0, 0), "ctl_period_error": (0, 0, 0), "link_exec": (0, 0, 0)}
        control, mine = self._timing_groups(ex)
        ce, pe = control.exec_time, control.period_error
        me = mine.exec_time if mine is not None else None
        return {"cycles": ex.cycles, "busy_ns": ex.busy_ns, "period_ns": ex.period_ns,
                "cycle_slips": _u32(ex.cycle_slips), "overruns": _u32(sum(g.overruns for g in ex.groups)),
                "ctl_exec": (ce.last_ns or 0, ce.max_ns or 0, ce.count),
                "ctl_period_error": (pe.last_ns or 0, max(pe.max_ns or 0, -(pe.min_ns or 0)), pe.count),
                "link_exec": (me.last_ns or 0, me.max_ns or 0, me.count) if me is not None else (0, 0, 0)}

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
            result, reason, told = self._arm()
        elif kind == REQ_DISARM:
            result, reason, told = self._disarm()
        elif kind == REQ_SET_MODE:
            result, reason, told = self._set_mode(index)
        else:
            result, reason, told = RESULT_UNSUPPORTED, 0, None
        if told is not None:
            self.loop.reporter.tell(told)
        return Reply(result, reason, self._param_values)

    def _param_set(self, index: int, value: float) -> Reply:
        if not 0 <= index < N_PARAMS:
            return Reply(RESULT_DENIED, 0, self._param_values)
        before = self._param_values
        outcome = self.params.set(index, float(value))
        after = self._param_values = self._read_params()
        changed = sum(1 << i for i in range(N_PARAMS) if after[i] != before[i])
        if outcome.told is not None:
            self.loop.reporter.tell(outcome.told)
        return Reply(RESULT_ACCEPTED if outcome.accepted else RESULT_DENIED, changed, after)

    def _arm(self):
        loop = self.loop
        if loop.mode_state.armed and loop.pending_arm is not False:
            return RESULT_ACCEPTED, 0, None
        if self.bus_fault():
            return self._bus_denied("arm")
        if not self.gyro_healthy():
            return RESULT_DENIED, DENY_NO_GYRO, Occurrence(events.COMMAND_DENIED_NO_GYRO, {"what": "arm"})
        if loop.pending_controller is not None or self.params.redesign_waiting:
            return (RESULT_TEMPORARILY_REJECTED, DENY_CONTROLLER_PENDING,
                    Occurrence(events.ARM_REJECTED_CONTROLLER_PENDING, {}))
        loop.pending_arm = True
        return (RESULT_ACCEPTED, 0,
                Occurrence(events.ARMED_BY_GROUND, {"good_samples": loop.rules.good_samples_to_activate}))

    def _bus_denied(self, what: str):
        bus = self.link.bus_health
        verdict = bus.verdict if bus is not None else None
        why = verdict.reason if verdict is not None else ""
        return RESULT_DENIED, DENY_BUS_FAULT, Occurrence(events.COMMAND_DENIED_BUS_FAULT, {"what": what, "why": why})

    def _disarm(self):
        self.loop.pending_arm = False
        return RESULT_ACCEPTED, 0, Occurrence(events.DISARMED_BY_GROUND, {})

    def _set_mode(self, custom_mode: int):
        if custom_mode == Mode.STANDBY:
            return self._disarm()
        if custom_mode == Mode.ACTIVE:
            if self.bus_fault():
                return self._bus_denied("active")
            if not self.gyro_healthy():  # armed or not, active needs the gyro now
                return RESULT_DENIED, DENY_NO_GYRO, Occurrence(events.COMMAND_DENIED_NO_GYRO, {"what": "active"})
            return self._arm()
        return RESULT_DENIED, DENY_MODE, Occurrence(events.MODE_NOT_COMMANDABLE, {"mode": custom_mode})
