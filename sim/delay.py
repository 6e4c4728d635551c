"""Transport delay e^{-s T_d} (paper Eq. 12) on a signal sampled at the physics step."""

from __future__ import annotations

import math
from typing import Any

# Tolerance on T_d being a whole number of steps, in seconds.
DELAY_MULTIPLE_TOLERANCE_S = 1e-9


def delay_steps(delay_s: float, step_s: float) -> int:
    """Number of physics steps in ``delay_s``.

    Parameters
    ----------
    delay_s : float
        The delay, s (>= 0).
    step_s : float
        The physics step, s (> 0).

    Returns
    -------
    int
        ``delay_s / step_s``, rounded to the whole number it must be.

    Raises
    ------
    ValueError
        If delay_s is negative, step_s is not positive, or delay_s is not a
        whole multiple of step_s within 1e-9 s.
    """
    delay_s = float(delay_s)
    step_s = float(step_s)
    if not (math.isfinite(step_s) and step_s > 0.0):
        raise ValueError(f"step must be finite and > 0 s, got {step_s!r}")
    if not (math.isfinite(delay_s) and delay_s >= 0.0):
        raise ValueError(f"delay must be finite and >= 0 s, got {delay_s!r}")
    steps = round(delay_s / step_s)
    if abs(steps * step_s - delay_s) > DELAY_MULTIPLE_TOLERANCE_S:
        raise ValueError(
            f"delay {delay_s!r} s is not a whole number of {step_s!r} s steps "
            f"(nearest is {steps} steps = {steps * step_s!r} s)"
        )
    return steps


class TransportDelay:
    """Ring buffer that returns each pushed value ``steps`` pushes later.

    Parameters
    ----------
    delay_s : float
        T_d, s; a whole multiple of ``step_s``.
    step_s : float
        Sample interval of the signal, s.
    initial : object
        Value returned until the first pushed value comes out (the signal's
        value before time zero).
    """

    __slots__ = ("steps", "_buffer", "_index")

    def __init__(self, delay_s: float, step_s: float, initial: Any = 0.0) -> None:
        self.steps = delay_steps(delay_s, step_s)
        self.reset(initial)

    def reset(self, initial: Any = 0.0) -> None:
        """Fill the line with ``initial``.

        Parameters
        ----------
        initial : object, default 0.0
            Value returned by the next ``steps`` pushes (the signal before time zero).
        """
        self._buffer = [initial] * self.steps
        self._index = 0

    def push(self, value: Any) -> Any:
        """Put in this step's value; return the value from ``steps`` steps ago.

        Parameters
        ----------
        value : object
            The signal at this step.

        Returns
        -------
        object
            The signal ``steps`` steps ago (``value`` itself when ``steps`` is 0),
            or the initial value while the line fills.
        """
        if not self.steps:
            return value
        buffer = self._buffer
        index = self._index
        out = buffer[index]
        buffer[index] = value
        index += 1
        self._index = 0 if index == self.steps else index
        return out
