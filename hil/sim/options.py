"""``hil sim``'s options besides the airframe config: :class:`SimOptions`, checked.

Built from a scenario and the command line by :func:`hil.sim.cli.options_from_args`,
or directly by a caller that runs a :class:`hil.sim.node.SimNode` in-process.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from flightsw.base.errors import ConfigError

__all__ = ["SimOptions"]


@dataclass
class SimOptions:
    """Everything ``hil sim`` needs besides the airframe config (see ``--help``)."""

    time_mode: str = "lockstep"
    duration_s: float | None = None
    dispersion_case: str = "nominal"
    gyro_noise_std_rad_s: float = 0.0
    gyro_bias_rad_s: float = 0.0
    seed: int = 0
    #: [sensor].seed_entropy: the noise's SeedSequence entropy instead of ``seed`` (a campaign case's).
    seed_entropy: tuple[int, ...] = ()
    #: [plant] of the scenario (the simulator's plant dispersed, hil.scenario.PlantSection), or None.
    plant: Any = None
    gyro_dropout_s: tuple[tuple[float, float], ...] = ()
    #: [faults.gyro] of the scenario (bit errors, drops, delay, stuck, bias step in a window), or None.
    gyro_faults: Any = None
    #: [faults.servo] (one fin stuck or slow) and [faults.bus_off] (a node gone from the bus), or None.
    servo_faults: Any = None
    bus_off: Any = None
    fin_cmd_timeout_s: float = 0.25
    not_answering_after_misses: int = 5
    startup_timeout_s: float = 60.0
    computational_delay_s: float | None = None
    wait_for_fcc: bool = True
    sched_fifo_priority: int = 0

    def check(self) -> None:
        """Check every option.

        Raises
        ------
        ConfigError
            Naming the option, on a bad value.
        """
        if self.time_mode not in ("lockstep", "realtime"):
            raise ConfigError(f"time_mode: {self.time_mode!r} is not one of ['lockstep', 'realtime']")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise ConfigError(f"duration_s: must be > 0 s, got {self.duration_s!r}")
        for name in ("fin_cmd_timeout_s", "startup_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name}: must be > 0 s, got {value!r}")
        if self.gyro_noise_std_rad_s < 0:
            raise ConfigError(f"gyro_noise_std_rad_s: must be >= 0, got {self.gyro_noise_std_rad_s!r}")
        if not 0 <= self.sched_fifo_priority <= 99:
            raise ConfigError(f"sched_fifo_priority: must be 0..99, got {self.sched_fifo_priority!r}")
        if self.not_answering_after_misses < 1:
            raise ConfigError("not_answering_after_misses: must be >= 1")
        for i, (a, b) in enumerate(self.gyro_dropout_s):
            if not 0.0 <= a < b:
                raise ConfigError(f"gyro_dropout_s[{i}]: need 0 <= start < end, got {[a, b]}")
            if self.time_mode == "lockstep" and a < 1e-9:
                raise ConfigError(f"gyro_dropout_s[{i}]: lockstep starts on the answer to sample 0, "
                                  "so a dropout cannot start at 0 s")

