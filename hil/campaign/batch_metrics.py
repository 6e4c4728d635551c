"""A batch's step metrics reduced as it flies, and its vibration index: what the offline tier reports per case.

:class:`ChunkedMetrics` computes what :func:`hil.metrics.step_metrics`
computes from a whole 1 kHz record (settling, overshoot, rise, stability,
final error, fin rate and limit fraction), as per-case accumulators fed every
:data:`CHUNK_ROWS` physics steps, so no case keeps a 1 kHz theta trace; the
digest is fed chunk by chunk too. The results are the same numbers, not
approximations. :func:`batch_vibration` is :func:`hil.metrics.vibration_index`
of every case.
"""

from __future__ import annotations

import hashlib
import math
from typing import Any

import numpy as np

from hil.metrics import SETTLING_BAND, VIBRATION_CUTOFF_HZ, VIBRATION_WINDOW_S
from hil.offline import StepScenario

__all__ = ["METRIC_KEYS", "CHUNK_ROWS", "HASH_ROWS", "ChunkedMetrics", "batch_vibration"]

#: The metrics of a case, as :func:`hil.metrics.step_metrics` names them.
METRIC_KEYS = ("stable", "settling_time_s", "overshoot_pct", "rise_time_s", "vibration_index",
               "max_fin_rate_rad_s", "final_error_rad", "fin_limit_fraction")


#: Physics steps held per case before the step metrics are reduced (0.8 MB per 1,000 cases: in cache).
CHUNK_ROWS = 100
#: Physics steps of theta buffered per case between digest updates (8 MB per 1,000 cases).
HASH_ROWS = 1000



class ChunkedMetrics:
    """Running step metrics of theta and the fins, reduced every ``rows`` physics steps (:data:`CHUNK_ROWS`).

    What :func:`hil.metrics.step_metrics` computes from the whole 1 kHz record
    (settling, overshoot, rise, stability, final error, fin rate and limit
    fraction), kept as per-case accumulators, so a case holds no 1 kHz theta
    trace; the digest (BLAKE2b-64 of the 1 kHz theta, as ``hil campaign``
    defines it) is fed chunk by chunk. The results are the same numbers, not approximations.

    Parameters
    ----------
    t_phys : numpy.ndarray
        (n,) the physics steps' times, s.
    n_cases : int
        B, the cases of the batch.
    scenario : StepScenario
        The reference step.
    fin_limit : float
        The fin limit, rad (a fin at 99.9 % of it counts as limited).
    rows : int
        Physics steps held per case before they are reduced.
    digests : bool
        Also feed each case's digest.
    """

    def __init__(self, t_phys: np.ndarray, n_cases: int, scenario: StepScenario, fin_limit: float,
                 rows: int, digests: bool) -> None:
        self.t = t_phys
        self.dt = np.diff(t_phys)
        self.n = len(t_phys)
        self.rows = rows
        self.theta = np.empty((rows, n_cases))
        # Row 0 holds the previous chunk's last fin position, so the first differences span the boundary
        # without a copy; the step loop writes rows 1.. through :attr:`fin`.
        self.fin_all = np.empty((rows + 1, n_cases))
        self.fin = self.fin_all[1:]
        self.rate = np.empty((rows, n_cases))
        self.fill = 0
        self.start = 0                                # global index of the chunk's first row
        self.size = scenario.size_rad
        self.step_time = scenario.step_time_s
        self.final = 0.0 + scenario.size_rad
        self.band = SETTLING_BAND * abs(scenario.size_rad)
        self.sign = math.copysign(1.0, scenario.size_rad)
        self.after = int(np.argmax(t_phys >= scenario.step_time_s))   # first index at or after the step
        self.tail = self.n - max(1, self.n // 20)
        self.fin_limit_hit = fin_limit * 0.999
        self.last_out = np.full(n_cases, -1)
        self.first10 = np.full(n_cases, -1)
        self.first90 = np.full(n_cases, -1)
        self.excursion = np.full(n_cases, -np.inf)
        self.finite = np.ones(n_cases, dtype=bool)
        self.bound = np.full(n_cases, -np.inf)
        self.tail_max = np.full(n_cases, -np.inf)
        self.fin_step_max = np.zeros(n_cases)
        self.limit_hits = np.zeros(n_cases, dtype=np.int64)
        self.have_prev = False
        self.hashes = [hashlib.blake2b(digest_size=8) for _ in range(n_cases)] if digests else None
        # Theta is hashed HASH_ROWS rows at a time (one update per case then, not one per chunk): the
        # per-call cost of 5,000 updates per chunk was 6 % of a case. The digest is of the same bytes.
        self.hash_rows = max(rows, (HASH_ROWS // rows) * rows) if digests else 0
        self.hash_buf = np.empty((self.hash_rows, n_cases)) if digests else None
        self.hash_fill = 0

    def flush(self) -> None:
        """Reduce the rows filled so far into the accumulators.

        Maxima and minima stand in for the |y - final| of the definitions
        where that is exact (rounding is monotone), so most metrics cost two
        passes over the chunk; the settling and rise indices are searched only
        in the cases whose chunk can hold them.

        Returns
        -------
        None
        """
        m = self.fill
        if m == 0:
            return
        y, f, i0 = self.theta[:m], self.fin[:m], self.start
        final = self.final
        y_max, y_min = y.max(axis=0), y.min(axis=0)
        self.finite &= np.isfinite(y_max) & np.isfinite(y_min)     # a nan or inf anywhere shows in both
        np.maximum(self.bound, np.maximum(y_max - final, final - y_min), out=self.bound)
        if i0 + m > self.tail:
            yt = y[max(0, self.tail - i0):]
            np.maximum(self.tail_max, np.maximum(yt.max(axis=0) - final, final - yt.min(axis=0)),
                       out=self.tail_max)
        if i0 + m > self.after:
            lo = max(0, self.after - i0)
            ya = y[lo:]
            a_max, a_min = (y_max, y_min) if lo == 0 else (ya.max(axis=0), ya.min(axis=0))
            np.maximum(self.excursion, (a_max - self.size) if self.sign > 0 else -(a_min - self.size),
                       out=self.excursion)
            band = self.band
            has_out = np.flatnonzero(~((a_max - final <= band) & (final - a_min <= band)))
            if has_out.size:
                whole = has_out.size * 2 > y.shape[1]
                yo = ya if whole else ya[:, has_out]         # a column copy only when few cases need it
                outside = np.abs(yo - final) > band
                any_out = outside.any(axis=0)
                last = i0 + m - 1 - np.argmax(outside[::-1], axis=0)
                if whole:
                    self.last_out = np.where(any_out, last, self.last_out)
                else:
                    self.last_out[has_out] = np.where(any_out, last, self.last_out[has_out])
            for first, level in ((self.first10, 0.1), (self.first90, 0.9)):
                todo = np.flatnonzero(first < 0)
                if todo.size:
                    hit = (ya[:, todo] - 0.0) / self.size >= level
                    found = hit.any(axis=0)
                    first[todo[found]] = i0 + lo + np.argmax(hit, axis=0)[found]
        # Fin rate by first differences across the chunk boundary too, over the exact time steps.
        f_all, d_lo = (self.fin_all[:m + 1], i0 - 1) if self.have_prev else (f, i0)
        nd = len(f_all) - 1
        if nd > 0:
            rate = self.rate[:nd]                     # |diff| / dt as np.diff would, without temporaries
            np.subtract(f_all[1:], f_all[:-1], out=rate)
            np.abs(rate, out=rate)
            rate /= self.dt[d_lo:d_lo + nd, None]
            np.maximum(self.fin_step_max, rate.max(axis=0), out=self.fin_step_max)
        self.limit_hits += (np.abs(f) >= self.fin_limit_hit).sum(axis=0)
        self.fin_all[0] = f[-1]
        self.have_prev = True
        if self.hash_buf is not None:
            self.hash_buf[self.hash_fill:self.hash_fill + m] = y
            self.hash_fill += m
            if self.hash_fill + self.rows > self.hash_rows or self.start + m >= self.n:
                self.flush_hashes()
        self.final_theta = y[-1].copy()
        self.start += m
        self.fill = 0

    def flush_hashes(self) -> None:
        """Feed the theta rows buffered for hashing to each case's BLAKE2b.

        Returns
        -------
        None
        """
        if self.hash_buf is None or self.hashes is None or self.hash_fill == 0:
            return
        cols = np.ascontiguousarray(self.hash_buf[:self.hash_fill].T, dtype="<f8")
        for hsh, col in zip(self.hashes, cols):
            hsh.update(col)
        self.hash_fill = 0

    def metrics(self) -> list[dict[str, Any]]:
        """The per-case metrics once every row is flushed.

        Returns
        -------
        list of dict
            settling_time_s, overshoot_pct, rise_time_s, stable, final_error_rad,
            max_fin_rate_rad_s, fin_limit_fraction per case.
        """
        t, n, size, step_time = self.t, self.n, self.size, self.step_time
        out = []
        stable = self.finite & (self.bound <= 5.0 * abs(size)) & (self.tail_max <= 0.1 * abs(size))
        overshoot = np.maximum(0.0, self.excursion) / abs(size) * 100.0
        for j in range(len(self.last_out)):
            last = int(self.last_out[j])
            settle = 0.0 if last < 0 else (math.inf if last == n - 1 else float(t[last + 1] - step_time))
            f10, f90 = int(self.first10[j]), int(self.first90[j])
            rise = float(t[f90] - t[f10]) if f10 >= 0 and f90 >= 0 else math.inf
            out.append({"stable": bool(stable[j]), "settling_time_s": settle, "overshoot_pct": float(overshoot[j]),
                        "rise_time_s": rise, "final_error_rad": float(self.final_theta[j] - self.final),
                        "max_fin_rate_rad_s": float(self.fin_step_max[j]),
                        "fin_limit_fraction": float(self.limit_hits[j] / n)})
        return out


def batch_vibration(t: np.ndarray, omega: np.ndarray, scenario: StepScenario, chunk: int = 32) -> list[float]:
    """:func:`hil.metrics.vibration_index` of every column of (n, B) pitch rates.

    Parameters
    ----------
    t : numpy.ndarray
        (n,) physics times, s.
    omega : numpy.ndarray
        (n, B) pitch rate, rad/s (float32 or float64).
    scenario : StepScenario
        The step.
    chunk : int, optional
        Cases filtered at once (bounds the temporaries).

    Returns
    -------
    list of float
        Per case, rad/s RMS; inf where the rate is not finite.
    """
    import scipy.signal

    dt = float(t[1] - t[0])
    sos = scipy.signal.butter(4, VIBRATION_CUTOFF_HZ, btype="highpass", fs=1.0 / dt, output="sos")
    window = (t >= scenario.step_time_s) & (t <= scenario.step_time_s + VIBRATION_WINDOW_S)
    out: list[float] = []
    for start in range(0, omega.shape[1], chunk):
        w = omega[:, start:start + chunk].astype(float)
        finite_rate = np.isfinite(w).all(axis=0)
        high = scipy.signal.sosfiltfilt(sos, np.where(finite_rate, w, 0.0), axis=0)
        # The mean along each case's own contiguous row: a column mean of the (n, B) block would sum in an
        # order set by the block's width (pairwise for one case, row by row for many).
        squares = np.ascontiguousarray((high[window] ** 2).T)
        vib = np.where(finite_rate, np.sqrt(np.mean(squares, axis=1)), np.inf)
        out += [float(v) for v in vib]
    return out
