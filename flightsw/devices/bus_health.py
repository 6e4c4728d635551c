"""Bus health: whether the CAN bus the FCC listens on is compromised (issue 10, item 3).

A pure judge, fed once per health cycle (1 Hz) with what the link counted
since start (:class:`BusObservation`): the rejected frames of each kind, the
frames received, the frames of each identifier the FCC consumes, the error
frames, and the CAN controller's state. It keeps the observations of a
sliding window (``[bus_health].window_s``) and turns their differences into

- the rate of rejected frames per kind, /s (error frames count as bad frames:
  each is a frame destroyed on the wire);
- the load of each consumed identifier, frames/s, against what the ICD says
  it carries (GYRO_PITCH_RATE and FIN_POS one per sample period, NODE_STATUS
  1 Hz per node): a node babbling with a consumed identifier shows as a load
  far above the nominal one, even where its frames are well-formed;
- the worst controller state within the window (error-warning and
  error-passive degrade, bus-off is a fault);

and a status, OK / DEGRADED / FAULT, with a reason an operator can read.

No clock is read here: the caller passes the time of each observation. The
flight software passes *bus time*, the larger of the wall-clock and the
control-cycle time elapsed (cycles x T_s) since the last observation: in
lockstep the simulator owns time and the frames come per simulated second
(17-65 x faster than the wall clock), on the wall clock the cycles can lag
(slips, a gyro clock's watchdog releases). Taking the larger never makes a
rate look higher than either clock says, so neither clock can raise a false
alarm; a lockstep run slower than real time only makes the judge less
sensitive.

Also here: :func:`decode_error_frame`, the controller state an error frame
reports (``linux/can/error.h``).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from enum import IntEnum
from typing import NamedTuple

__all__ = ["BusStatus", "ControllerState", "BusObservation", "BusVerdict", "BusHealth",
           "decode_error_frame", "CAN_ERR_CRTL", "CAN_ERR_BUSOFF", "CAN_ERR_RESTARTED",
           "CAN_ERR_CRTL_RX_WARNING", "CAN_ERR_CRTL_TX_WARNING", "CAN_ERR_CRTL_RX_PASSIVE",
           "CAN_ERR_CRTL_TX_PASSIVE", "CAN_ERR_CRTL_ACTIVE", "LOAD_SLACK_FRAMES", "HISTORY_MAX"]

# linux/can/error.h: error classes in the error frame's can_id ...
CAN_ERR_CRTL = 0x004       #: controller problems, details in data[1]
CAN_ERR_BUSOFF = 0x040     #: bus off
CAN_ERR_RESTARTED = 0x100  #: controller restarted (error-active again)
# ... and the controller's details in data[1].
CAN_ERR_CRTL_RX_WARNING = 0x04  #: reached the warning level for RX errors
CAN_ERR_CRTL_TX_WARNING = 0x08  #: reached the warning level for TX errors
CAN_ERR_CRTL_RX_PASSIVE = 0x10  #: reached the error-passive level for RX
CAN_ERR_CRTL_TX_PASSIVE = 0x20  #: reached the error-passive level for TX
CAN_ERR_CRTL_ACTIVE = 0x40      #: recovered to error-active state

#: Frames an identifier may carry above its nominal load before it counts as
#: overloaded: a window's two edges can each catch one frame more, and a late
#: health cycle one more. Matters for NODE_STATUS (1 Hz), not for the 100 Hz frames.
LOAD_SLACK_FRAMES = 3
#: Status changes kept for the summary.
HISTORY_MAX = 64


class BusStatus(IntEnum):
    """The bus's health as the FCC judges it."""

    OK = 0
    DEGRADED = 1
    FAULT = 2


class ControllerState(IntEnum):
    """The CAN controller's fault confinement state (ISO 11898-1), worst last."""

    ERROR_ACTIVE = 0
    ERROR_WARNING = 1
    ERROR_PASSIVE = 2
    BUS_OFF = 3


_STATE_TEXT = {ControllerState.ERROR_WARNING: "error-warning", ControllerState.ERROR_PASSIVE: "error-passive",
               ControllerState.BUS_OFF: "bus-off", ControllerState.ERROR_ACTIVE: "error-active"}


def decode_error_frame(can_id: int, data: bytes | bytearray, state: ControllerState) -> ControllerState:
    """The controller's state after one SocketCAN error frame.

    Per ``linux/can/error.h``: ``CAN_ERR_RESTARTED`` in the identifier is
    error-active again; ``CAN_ERR_CRTL`` with the passive bits in ``data[1]``
    is error-passive, with the warning bits error-warning, with
    ``CAN_ERR_CRTL_ACTIVE`` error-active; ``CAN_ERR_BUSOFF`` is bus-off (it
    wins over the rest of the same frame). Other error classes (protocol
    violations, lost arbitration, missing ACK) leave the state as it is.
    python-can passes the class bits in ``arbitration_id`` (masked to 11 bits
    for a frame without the EFF flag, which keeps every class).

    Parameters
    ----------
    can_id : int
        The error frame's identifier (``Message.arbitration_id``): the error classes.
    data : bytes-like
        Its data; ``data[1]`` holds the controller's details.
    state : ControllerState
        The state before the frame.

    Returns
    -------
    ControllerState
        The state after it.
    """
    if can_id & CAN_ERR_RESTARTED:
        state = ControllerState.ERROR_ACTIVE
    if can_id & CAN_ERR_CRTL and len(data) > 1:
        detail = data[1]
        if detail & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
            state = ControllerState.ERROR_PASSIVE
        elif detail & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING):
            state = ControllerState.ERROR_WARNING
        elif detail & CAN_ERR_CRTL_ACTIVE:
            state = ControllerState.ERROR_ACTIVE
    if can_id & CAN_ERR_BUSOFF:
        state = ControllerState.BUS_OFF
    return state


class BusObservation(NamedTuple):
    """What the link counted since start, read once per health cycle (cumulative counts)."""

    rejected: Mapping[str, int]        # rejected frames per kind
    received: int                      # frames received (accepted or rejected by the receiver)
    id_counts: Mapping[int, int]       # frames per consumed identifier, good or bad
    error_frames: int                  # error frames the controller reported
    controller_state: ControllerState  # the worst state since the previous observation


class BusVerdict(NamedTuple):
    """The judge's answer for one observation."""

    status: BusStatus
    reason: str                        # what made it so ("" when OK)
    rejected_per_s: dict[str, float]   # per kind over the window, error frames included
    load_hz: dict[int, float]          # per consumed identifier over the window
    drop_rate: float                   # rejected / received over the window, 0..1
    controller_state: ControllerState  # the worst in the window


class BusHealth:
    """The bus-health judge over a sliding window (see the module docstring).

    Parameters
    ----------
    window_s : float
        Length of the sliding window, s (bus time).
    expected_hz : mapping of int to float
        Nominal load of each consumed identifier, frames/s (the ICD's rates).
    degraded_rejected_per_s, fault_rejected_per_s : float
        Bad frames (rejected or error frames) per second above which the bus
        is DEGRADED, FAULT.
    degraded_load_ratio, fault_load_ratio : float
        An identifier carrying more than this times its nominal load (plus
        `LOAD_SLACK_FRAMES` over the window) makes the bus DEGRADED, FAULT.
    id_names : mapping of int to str, optional
        Names of the identifiers for the reason text (default hex).

    Raises
    ------
    ValueError
        A window or a threshold that is not > 0, or a FAULT threshold below its DEGRADED one.

    Attributes
    ----------
    status : BusStatus
        The latest status (OK before the first observation).
    verdict : BusVerdict or None
        The latest verdict.
    worst : BusStatus
        The worst status so far.
    changes : int
        Status changes so far.
    history : list of tuple
        ``(t_s, status name, reason)`` of the first `HISTORY_MAX` changes.
    """

    def __init__(self, window_s: float, expected_hz: Mapping[int, float], *, degraded_rejected_per_s: float,
                 fault_rejected_per_s: float, degraded_load_ratio: float, fault_load_ratio: float,
                 id_names: Mapping[int, str] | None = None) -> None:
        for name, value in (("window_s", window_s), ("degraded_rejected_per_s", degraded_rejected_per_s),
                            ("fault_rejected_per_s", fault_rejected_per_s),
                            ("degraded_load_ratio", degraded_load_ratio), ("fault_load_ratio", fault_load_ratio)):
            if not value > 0.0:
                raise ValueError(f"{name} = {value!r} must be > 0")
        if fault_rejected_per_s < degraded_rejected_per_s or fault_load_ratio < degraded_load_ratio:
            raise ValueError("a FAULT threshold must not be below its DEGRADED threshold")
        if any(not rate > 0.0 for rate in expected_hz.values()):
            raise ValueError(f"every nominal load must be > 0 frames/s: {dict(expected_hz)}")
        self.window_s = float(window_s)
        self.expected_hz = dict(expected_hz)
        self.degraded_rejected_per_s = float(degraded_rejected_per_s)
        self.fault_rejected_per_s = float(fault_rejected_per_s)
        self.degraded_load_ratio = float(degraded_load_ratio)
        self.fault_load_ratio = float(fault_load_ratio)
        self.id_names = dict(id_names or {})
        self._window: deque[tuple[float, BusObservation]] = deque()
        self.status = BusStatus.OK
        self.worst = BusStatus.OK
        self.verdict: BusVerdict | None = None
        self.changes = 0
        self.history: list[tuple[float, str, str]] = []

    def _name(self, frame_id: int) -> str:
        return self.id_names.get(frame_id, f"{frame_id:#x}")

    def update(self, t_s: float, obs: BusObservation) -> BusVerdict:
        """Take one observation and judge the window that ends with it.

        Parameters
        ----------
        t_s : float
            Its time, s (bus time: any clock that does not go backwards).
        obs : BusObservation
            The link's counts since start, and the worst controller state
            since the previous observation.

        Returns
        -------
        BusVerdict
            Status, reason and the window's figures. The first observation
            has no window yet: its rates are 0, only the controller state counts.
        """
        window = self._window
        window.append((t_s, obs))
        # Keep the newest observation at or before the window's start as its base.
        while len(window) > 2 and window[1][0] <= t_s - self.window_s:
            window.popleft()
        base_t, base = window[0]
        dt = t_s - base_t
        controller = max((o.controller_state for _, o in list(window)[1:]), default=obs.controller_state)
        if len(window) == 1:
            controller = obs.controller_state
        rejected_per_s: dict[str, float] = {}
        load_hz: dict[int, float] = {}
        drop_rate = 0.0
        findings: list[tuple[BusStatus, str]] = []
        if controller == ControllerState.BUS_OFF:
            findings.append((BusStatus.FAULT, "controller bus-off"))
        elif controller >= ControllerState.ERROR_WARNING:
            findings.append((BusStatus.DEGRADED, f"controller {_STATE_TEXT[controller]}"))
        if dt > 0.0:
            bad = 0
            for kind, count in obs.rejected.items():
                new = count - base.rejected.get(kind, 0)
                if new > 0:
                    rejected_per_s[kind] = new / dt
                    bad += new
            received = obs.received - base.received
            drop_rate = min(1.0, bad / received) if received > 0 else 0.0
            errors = obs.error_frames - base.error_frames
            if errors > 0:
                rejected_per_s["error_frames"] = errors / dt
                bad += errors
            bad_per_s = bad / dt
            if bad_per_s > self.degraded_rejected_per_s:
                level = BusStatus.FAULT if bad_per_s > self.fault_rejected_per_s else BusStatus.DEGRADED
                kinds = ", ".join(f"{k} {r:.3g}/s" for k, r in sorted(rejected_per_s.items(), key=lambda kv: -kv[1]))
                findings.append((level, f"{bad_per_s:.3g} bad frames/s ({kinds})"))
            for frame_id, expected in self.expected_hz.items():
                frames = obs.id_counts.get(frame_id, 0) - base.id_counts.get(frame_id, 0)
                load_hz[frame_id] = frames / dt
                nominal = expected * dt
                if frames > self.degraded_load_ratio * nominal + LOAD_SLACK_FRAMES:
                    level = (BusStatus.FAULT if frames > self.fault_load_ratio * nominal + LOAD_SLACK_FRAMES
                             else BusStatus.DEGRADED)
                    findings.append((level, f"{self._name(frame_id)} at {frames / dt:.4g} frames/s, "
                                            f"{frames / nominal:.3g} x its {expected:g}/s"))
        status = max((level for level, _ in findings), default=BusStatus.OK)
        findings.sort(key=lambda f: -f[0])
        reason = "; ".join(text for _, text in findings)
        verdict = BusVerdict(status, reason, rejected_per_s, load_hz, drop_rate, controller)
        if status != self.status:
            self.changes += 1
            if len(self.history) < HISTORY_MAX:
                self.history.append((t_s, status.name, reason))
        self.status = status
        self.worst = max(self.worst, status)
        self.verdict = verdict
        return verdict

    def summary(self) -> dict:
        """The judge's state for the run's summary.

        Returns
        -------
        dict
            ``status``, ``worst``, ``changes``, ``reason``, ``drop_rate``,
            ``controller_state``, ``history`` (names and numbers as JSON takes them).
        """
        v = self.verdict
        return {"status": self.status.name, "worst": self.worst.name, "changes": self.changes,
                "reason": v.reason if v else "", "drop_rate": v.drop_rate if v else 0.0,
                "controller_state": v.controller_state.name if v else ControllerState.ERROR_ACTIVE.name,
                "history": [list(h) for h in self.history]}
