"""Step-response figures of merit, shared by ``hil study`` (offline) and ``hil run`` (over the bus).

All take uniformly sampled arrays and the time and size of the reference step.

Vibration index
    The RMS of the body pitch rate Omega after a zero-phase 4th-order
    Butterworth high-pass at ``VIBRATION_CUTOFF_HZ``, over the transient window
    from the step to ``VIBRATION_WINDOW_S`` after it, in rad/s. The cut-off
    sits above the closed-loop bandwidth of both controllers (the pitch
    response itself lives below ~0.3 Hz) and above the airframe's 2.1 rad/s
    (0.33 Hz) resonance, so what remains is the oscillation the paper calls
    vibration: energy the control loop puts into the structure and the payload,
    not the commanded rotation.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import scipy.signal

VIBRATION_CUTOFF_HZ = 1.0
VIBRATION_WINDOW_S = 10.0
SETTLING_BAND = 0.02


def settling_time_s(t: np.ndarray, y: np.ndarray, t_step: float, final: float, size: float,
                    band: float = SETTLING_BAND) -> float:
    """Time after the step from which y stays within band*|size| of ``final``.

    ``inf`` if y is still outside the band at the end of the record.
    """
    after = t >= t_step
    outside = np.flatnonzero(np.abs(y[after] - final) > band * abs(size))
    if outside.size == 0:
        return 0.0
    last = outside[-1]
    if last == after.sum() - 1:
        return math.inf
    return float(t[after][last + 1] - t_step)


def overshoot_pct(t: np.ndarray, y: np.ndarray, t_step: float, initial: float, size: float) -> float:
    """Largest excursion past the final value, in percent of the step size (>= 0)."""
    after = t >= t_step
    excursion = (y[after] - initial - size) * math.copysign(1.0, size)
    return float(max(0.0, excursion.max()) / abs(size) * 100.0)


def rise_time_s(t: np.ndarray, y: np.ndarray, t_step: float, initial: float, size: float) -> float:
    """10 % to 90 % rise time; ``inf`` if 90 % is never reached."""
    after = t >= t_step
    frac = (y[after] - initial) / size
    ta = t[after]
    i10 = np.flatnonzero(frac >= 0.1)
    i90 = np.flatnonzero(frac >= 0.9)
    if i10.size == 0 or i90.size == 0:
        return math.inf
    return float(ta[i90[0]] - ta[i10[0]])


def vibration_index(t: np.ndarray, pitch_rate: np.ndarray, t_step: float,
                    cutoff_hz: float = VIBRATION_CUTOFF_HZ,
                    window_s: float = VIBRATION_WINDOW_S) -> float:
    """See the module docstring; rad/s RMS."""
    dt = float(t[1] - t[0])
    sos = scipy.signal.butter(4, cutoff_hz, btype="highpass", fs=1.0 / dt, output="sos")
    high = scipy.signal.sosfiltfilt(sos, pitch_rate)
    window = (t >= t_step) & (t <= t_step + window_s)
    return float(np.sqrt(np.mean(high[window] ** 2)))


def max_rate(t: np.ndarray, signal: np.ndarray) -> float:
    """Largest |d signal / dt| by first differences."""
    return float(np.max(np.abs(np.diff(signal)) / np.diff(t))) if len(t) > 1 else 0.0


def is_stable(y: np.ndarray, final: float, size: float) -> bool:
    """Bounded and converging: finite, never beyond 5x the step, ending within 10 % of it."""
    if not np.all(np.isfinite(y)):
        return False
    if np.max(np.abs(y - final)) > 5.0 * abs(size):
        return False
    tail = y[-max(1, len(y) // 20):]
    return bool(np.max(np.abs(tail - final)) <= 0.1 * abs(size))


def step_metrics(t: np.ndarray, pitch: np.ndarray, pitch_rate: np.ndarray,
                 fin_positions: np.ndarray, t_step: float, initial: float, size: float,
                 fin_limit_rad: float | None = None) -> dict[str, Any]:
    """All figures of merit for one step response.

    ``fin_positions`` is (n, 4) or (n,) of measured fin deflections.
    """
    final = initial + size
    fins = np.asarray(fin_positions)
    if fins.ndim == 1:
        fins = fins[:, None]
    stable = is_stable(pitch, final, size)
    out = {
        "stable": stable,
        "settling_time_s": settling_time_s(t, pitch, t_step, final, size),
        "overshoot_pct": overshoot_pct(t, pitch, t_step, initial, size),
        "rise_time_s": rise_time_s(t, pitch, t_step, initial, size),
        "vibration_index": (vibration_index(t, pitch_rate, t_step)
                            if np.all(np.isfinite(pitch_rate)) else math.inf),
        "max_fin_rate_rad_s": max(max_rate(t, fins[:, i]) for i in range(fins.shape[1])),
        "final_error_rad": float(pitch[-1] - final),
    }
    if fin_limit_rad is not None:
        out["fin_limit_fraction"] = float(np.mean(np.any(np.abs(fins) >= fin_limit_rad * 0.999, axis=1)))
    return out


def json_safe(value: Any) -> Any:
    """inf/nan to None for strict JSON consumers, recursively."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value
