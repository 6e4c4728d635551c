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

    Parameters
    ----------
    t : ndarray
        Sample times, s, uniformly spaced.
    y : ndarray
        The response (pitch), rad.
    t_step : float
        Time of the reference step, s.
    final : float
        The value the response settles to (initial + size), rad.
    size : float
        The step's size, rad (its magnitude scales the band).
    band : float, default SETTLING_BAND
        Half-width of the settling band, as a fraction of ``|size|``.

    Returns
    -------
    float
        Settling time, s after the step; 0 if never outside the band, ``inf``
        if y is still outside it at the end of the record.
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
    """Largest excursion past the final value, in percent of the step size (>= 0).

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    y : ndarray
        The response (pitch), rad.
    t_step : float
        Time of the reference step, s.
    initial : float
        The value before the step, rad.
    size : float
        The step's size, rad (signed).

    Returns
    -------
    float
        Overshoot, % of ``|size|``; 0 without one.
    """
    after = t >= t_step
    excursion = (y[after] - initial - size) * math.copysign(1.0, size)
    return float(max(0.0, excursion.max()) / abs(size) * 100.0)


def rise_time_s(t: np.ndarray, y: np.ndarray, t_step: float, initial: float, size: float) -> float:
    """10 % to 90 % rise time.

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    y : ndarray
        The response (pitch), rad.
    t_step : float
        Time of the reference step, s.
    initial : float
        The value before the step, rad.
    size : float
        The step's size, rad (signed).

    Returns
    -------
    float
        Rise time, s; ``inf`` if 90 % is never reached.
    """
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
    """The vibration index of the module docstring.

    Parameters
    ----------
    t : ndarray
        Sample times, s, uniformly spaced (the filter's rate is taken from them).
    pitch_rate : ndarray
        Body pitch rate Omega, rad/s.
    t_step : float
        Time of the reference step, s: the window's start.
    cutoff_hz : float, default VIBRATION_CUTOFF_HZ
        The high-pass cut-off, Hz.
    window_s : float, default VIBRATION_WINDOW_S
        The window's length after the step, s.

    Returns
    -------
    float
        RMS of the high-passed pitch rate over the window, rad/s.
    """
    dt = float(t[1] - t[0])
    sos = scipy.signal.butter(4, cutoff_hz, btype="highpass", fs=1.0 / dt, output="sos")
    high = scipy.signal.sosfiltfilt(sos, pitch_rate)
    window = (t >= t_step) & (t <= t_step + window_s)
    return float(np.sqrt(np.mean(high[window] ** 2)))


def max_rate(t: np.ndarray, signal: np.ndarray) -> float:
    """Largest |d signal / dt| by first differences.

    Parameters
    ----------
    t : ndarray
        Sample times, s.
    signal : ndarray
        The signal, in its unit.

    Returns
    -------
    float
        The largest rate, signal's unit per s; 0 for fewer than two samples.
    """
    return float(np.max(np.abs(np.diff(signal)) / np.diff(t))) if len(t) > 1 else 0.0


def is_stable(y: np.ndarray, final: float, size: float) -> bool:
    """Bounded and converging: finite, never beyond 5x the step, ending within 10 % of it.

    Parameters
    ----------
    y : ndarray
        The response (pitch), rad.
    final : float
        The value the response should settle to, rad.
    size : float
        The step's size, rad.

    Returns
    -------
    bool
        Whether the response is stable in that sense (its last 5 % judged for convergence).
    """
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

    Parameters
    ----------
    t : ndarray
        Sample times, s, uniformly spaced.
    pitch : ndarray
        Pitch angle theta, rad.
    pitch_rate : ndarray
        Body pitch rate Omega, rad/s.
    fin_positions : ndarray
        Measured fin deflections, rad: (n, 4), or (n,) for one.
    t_step : float
        Time of the reference step, s.
    initial : float
        Pitch before the step, rad.
    size : float
        The step's size, rad (signed).
    fin_limit_rad : float, optional
        The fin limit, rad; given, the fraction of samples with a fin at it is added.

    Returns
    -------
    dict
        ``stable``, ``settling_time_s``, ``overshoot_pct``, ``rise_time_s``,
        ``vibration_index``, ``max_fin_rate_rad_s``, ``final_error_rad`` and, with
        ``fin_limit_rad``, ``fin_limit_fraction``.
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
    """inf/nan to None for strict JSON consumers, recursively.

    Parameters
    ----------
    value : Any
        A float, or a dict, list or tuple of such values (other values pass as they are).

    Returns
    -------
    Any
        The same structure (tuples as lists), non-finite floats replaced by None.
    """
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value
