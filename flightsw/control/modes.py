"""Flight-software modes as a pure transition function.

    boot -> standby            first cycle
    standby -> active          armed and `good_samples_to_activate` good samples in a row
    active -> failsafe         `missed_cycles_to_failsafe` cycles in a row without a good
                               sample, a gyro sample flagging a sensor fault, or the gyro
                               stream declared INVALID (end-to-end protection)
    failsafe -> active         armed and `good_samples_to_activate` good samples in a row
    active/failsafe -> standby disarmed (ground command)

Outside ``active`` the fins are commanded neutral. A good sample is a frame
that passed every check (length, CRC, counter, range) with the valid bit set
and neither fault nor over-range bit.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

from flightsw.base.events import Occurrence
from flightsw.control import events


class Mode(IntEnum):
    """The flight-software modes; the value is HEARTBEAT's custom_mode and the flight log's ``mode``."""

    BOOT = 0
    STANDBY = 1
    ACTIVE = 2
    FAILSAFE = 3


class ModeState(NamedTuple):
    """The mode machine's state after a cycle.

    Attributes
    ----------
    mode : Mode
        The current mode.
    armed : bool
        Whether control may close (``[modes].auto_arm`` at start, then ground commands).
    good_run : int
        Good gyro samples in a row.
    missed_run : int
        Cycles in a row without a good sample.
    """

    mode: Mode
    armed: bool
    good_run: int      # good samples in a row
    missed_run: int    # cycles in a row without a good sample


class ModeRules(NamedTuple):
    """The thresholds of the transitions ([modes] of the flight config).

    Attributes
    ----------
    good_samples_to_activate : int
        Good samples in a row before standby or failsafe goes active.
    missed_cycles_to_failsafe : int
        Cycles in a row without a good sample before active goes to failsafe.
    """

    good_samples_to_activate: int
    missed_cycles_to_failsafe: int


def initial_mode_state(auto_arm: bool) -> ModeState:
    """The state before the first cycle: boot, no samples counted.

    Parameters
    ----------
    auto_arm : bool
        Start armed (``[modes].auto_arm``).

    Returns
    -------
    ModeState
        BOOT with both counts zero.
    """
    return ModeState(Mode.BOOT, auto_arm, 0, 0)


def mode_step(rules: ModeRules, state: ModeState, good_sample: bool, sensor_fault: bool,
              arm: bool | None = None, stream_invalid: bool = False) -> tuple[ModeState, Occurrence | None]:
    """Advance the mode machine by one control cycle (the transitions of the module docstring).

    Parameters
    ----------
    rules : ModeRules
        The thresholds.
    state : ModeState
        After the previous cycle.
    good_sample : bool
        A good gyro sample arrived for this cycle.
    sensor_fault : bool
        A sample arrived flagging a sensor fault.
    arm : bool or None, optional
        True/False from a ground command this cycle, None if none.
    stream_invalid : bool, optional
        The gyro stream is declared INVALID (end-to-end protection,
        :mod:`flightsw.devices.e2e`): failsafe at once, not after the missed cycles.

    Returns
    -------
    state : ModeState
        After this cycle.
    reason : Occurrence or None
        Why the mode changed: the declared event (`flightsw.control.events`) for the
        caller to tell (STATUSTEXT and the log), None if it did not.
    """
    armed = state.armed if arm is None else arm
    good_run = state.good_run + 1 if good_sample else 0
    missed_run = 0 if good_sample else state.missed_run + 1
    mode = state.mode
    reason = None
    if mode == Mode.BOOT:
        mode, reason = Mode.STANDBY, Occurrence(events.BOOT_COMPLETE, {})
    elif mode == Mode.STANDBY:
        if armed and good_run >= rules.good_samples_to_activate:
            mode, reason = Mode.ACTIVE, Occurrence(events.ACTIVE, {"good_run": good_run})
    elif mode == Mode.ACTIVE:
        if not armed:
            mode, reason = Mode.STANDBY, Occurrence(events.DISARMED, {})
        elif sensor_fault:
            mode, reason = Mode.FAILSAFE, Occurrence(events.FAILSAFE_SENSOR_FAULT, {})
        elif stream_invalid:
            mode, reason = Mode.FAILSAFE, Occurrence(events.FAILSAFE_STREAM_INVALID, {})
        elif missed_run >= rules.missed_cycles_to_failsafe:
            mode, reason = Mode.FAILSAFE, Occurrence(events.FAILSAFE_NO_SAMPLE, {"missed_run": missed_run})
    elif mode == Mode.FAILSAFE:
        if not armed:
            mode, reason = Mode.STANDBY, Occurrence(events.DISARMED, {})
        elif good_run >= rules.good_samples_to_activate:
            mode, reason = Mode.ACTIVE, Occurrence(events.ACTIVE_AGAIN, {"good_run": good_run})
    return ModeState(mode, armed, good_run, missed_run), reason
