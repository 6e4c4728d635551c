"""Flight-software modes as a pure transition function.

    boot -> standby            first cycle
    standby -> active          armed and `good_samples_to_activate` good samples in a row
    active -> failsafe         `missed_cycles_to_failsafe` cycles in a row without a good
                               sample, or a gyro sample flagging a sensor fault
    failsafe -> active         armed and `good_samples_to_activate` good samples in a row
    active/failsafe -> standby disarmed (ground command)

Outside ``active`` the fins are commanded neutral. A good sample is a frame
that passed every check (length, CRC, counter, range) with the valid bit set
and neither fault nor over-range bit.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple


class Mode(IntEnum):
    BOOT = 0
    STANDBY = 1
    ACTIVE = 2
    FAILSAFE = 3


class ModeState(NamedTuple):
    mode: Mode
    armed: bool
    good_run: int      # good samples in a row
    missed_run: int    # cycles in a row without a good sample


class ModeRules(NamedTuple):
    good_samples_to_activate: int
    missed_cycles_to_failsafe: int


def initial_mode_state(auto_arm: bool) -> ModeState:
    return ModeState(Mode.BOOT, auto_arm, 0, 0)


def mode_step(rules: ModeRules, state: ModeState, good_sample: bool, sensor_fault: bool,
              arm: bool | None = None) -> tuple[ModeState, str | None]:
    """Advance one control cycle. ``arm``: True/False from a ground command, None if none.

    Returns the new state and a reason string when the mode changed (for
    STATUSTEXT and the log), else None.
    """
    armed = state.armed if arm is None else arm
    good_run = state.good_run + 1 if good_sample else 0
    missed_run = 0 if good_sample else state.missed_run + 1
    mode = state.mode
    reason = None
    if mode == Mode.BOOT:
        mode, reason = Mode.STANDBY, "boot complete: standby, fins neutral"
    elif mode == Mode.STANDBY:
        if armed and good_run >= rules.good_samples_to_activate:
            mode, reason = Mode.ACTIVE, f"active: armed, {good_run} good gyro samples"
    elif mode == Mode.ACTIVE:
        if not armed:
            mode, reason = Mode.STANDBY, "standby: disarmed"
        elif sensor_fault:
            mode, reason = Mode.FAILSAFE, "FAILSAFE: gyro reports a sensor fault, fins neutral"
        elif missed_run >= rules.missed_cycles_to_failsafe:
            mode, reason = Mode.FAILSAFE, f"FAILSAFE: no good gyro sample for {missed_run} cycles, fins neutral"
    elif mode == Mode.FAILSAFE:
        if not armed:
            mode, reason = Mode.STANDBY, "standby: disarmed"
        elif good_run >= rules.good_samples_to_activate:
            mode, reason = Mode.ACTIVE, f"active again: {good_run} good gyro samples"
    return ModeState(mode, armed, good_run, missed_run), reason
