"""What a device link hands the flight software, whatever the transport.

The typed values every transport produces (a gyro sample, the fins' positions,
a node's status) and the ICD's node numbers and states. The CAN codec and the
MAVLink HIL link both build these; neither depends on the other.
"""

from __future__ import annotations

from enum import IntEnum
from typing import NamedTuple

__all__ = ["NodeId", "NodeState", "GyroSample", "FinFrame", "NodeStatus"]


class NodeId(IntEnum):
    """Node numbers of icd.md."""

    FCC = 1
    GYRO = 2
    FIN_SERVOS = 3


class NodeState(IntEnum):
    """NODE_STATUS.state values of icd.md."""

    BOOT = 0
    OPERATIONAL = 1
    DEGRADED = 2
    FAULT = 3


class GyroSample(NamedTuple):
    """One gyro sample (a GYRO_PITCH_RATE frame, or a HIL_SENSOR)."""

    pitch_rate_rad_s: float
    seq: int
    valid: bool
    sensor_fault: bool
    over_range: bool


class FinFrame(NamedTuple):
    """Four fin values and their seq: a FIN_CMD or FIN_POS frame; fins in DBC order fin1..fin4."""

    fins_rad: tuple[float, float, float, float]
    seq: int


class NodeStatus(NamedTuple):
    """One NODE_STATUS frame (or what the HIL link makes of a HEARTBEAT)."""

    node: NodeId | int      # a NodeId when decoded; the HIL link fills in plain ints
    uptime_s: int
    state: NodeState | int  # likewise
    seq: int
