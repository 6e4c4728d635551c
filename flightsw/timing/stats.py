"""Fixed-memory timing statistics for the executive's hot path.

`TimingStats` keeps the most recent ``capacity`` samples (integer nanoseconds)
in a preallocated ring, so recording a sample every 10 ms cycle costs a few
attribute stores and never grows memory. Percentiles are computed on demand,
off the hot path, over the retained window; the sample count, maximum and
minimum are kept over all time, so a single long cycle is never forgotten
when the ring wraps (F Prime's RgMaxTime, ArduPilot's "max loop time").
"""

from __future__ import annotations

import math
from array import array

__all__ = ["TimingStats", "percentile_sorted"]

_NS_PER_US = 1000.0


def percentile_sorted(sorted_values, percent: float) -> float:
    """Percentile of already sorted values by linear interpolation.

    Same definition as ``numpy.percentile(..., method="linear")`` (Hyndman and
    Fan type 7): the rank ``(n - 1) * percent / 100`` is interpolated between
    its two neighbouring order statistics.

    Parameters
    ----------
    sorted_values : sequence of float
        Values in ascending order, at least one.
    percent : float
        Percentile in [0, 100].

    Returns
    -------
    float
        The interpolated percentile.
    """
    n = len(sorted_values)
    if n == 0:
        raise ValueError("percentile of an empty sequence is undefined")
    if not 0.0 <= percent <= 100.0:
        raise ValueError(f"percent must be in [0, 100], got {percent!r}")
    rank = (n - 1) * percent / 100.0
    lower = math.floor(rank)
    upper = min(lower + 1, n - 1)
    fraction = rank - lower
    low_value = sorted_values[lower]
    return low_value + fraction * (sorted_values[upper] - low_value)


class TimingStats:
    """Ring of timing samples in ns with all-time count, max and min.

    Parameters
    ----------
    capacity : int, default 65536
        Number of most recent samples kept for mean and percentiles
        (65536 samples are about 11 minutes at 100 Hz, 512 KiB).

    Notes
    -----
    `add` is O(1) and does not allocate: the ring is an ``array('q')`` sized
    once here. `summary` sorts a copy of the window (O(n log n), a few ms for
    a full ring), so call it from the ground side, a low-rate context or after
    the run, not from a 100 Hz task; the O(1) properties `count`, `max_ns`,
    `min_ns` and `last_ns` are safe to read anywhere.
    """

    __slots__ = ("_ring", "_capacity", "_next", "count", "max_ns", "min_ns", "last_ns")

    def __init__(self, capacity: int = 65536):
        if isinstance(capacity, bool) or not isinstance(capacity, int):
            raise TypeError(f"capacity must be an int, got {type(capacity).__name__}")
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self._ring = array("q", bytes(8 * capacity))
        self._capacity = capacity
        self._next = 0
        self.count = 0
        self.max_ns: int | None = None
        self.min_ns: int | None = None
        self.last_ns: int | None = None

    @property
    def capacity(self) -> int:
        """Number of samples the ring retains."""
        return self._capacity

    def add(self, value_ns: int) -> None:
        """Record one sample.

        Parameters
        ----------
        value_ns : int
            Sample in integer nanoseconds (negative allowed, e.g. an early
            release).
        """
        try:
            self._ring[self._next] = value_ns
        except TypeError:
            raise TypeError(
                f"TimingStats.add expects integer nanoseconds, got {type(value_ns).__name__}"
            ) from None
        nxt = self._next + 1
        self._next = 0 if nxt == self._capacity else nxt
        self.count += 1
        self.last_ns = value_ns
        if self.max_ns is None:
            self.max_ns = value_ns
            self.min_ns = value_ns
        elif value_ns > self.max_ns:
            self.max_ns = value_ns
        elif value_ns < self.min_ns:  # type: ignore[operator]  # set together with max_ns
            self.min_ns = value_ns

    def window_ns(self) -> array:
        """Copy of the retained samples in ns (oldest first).

        Returns
        -------
        array.array
            A new array of the window's samples.
        """
        if self.count < self._capacity:
            return self._ring[: self._next]
        return self._ring[self._next :] + self._ring[: self._next]

    def reset(self) -> None:
        """Forget every sample (the ring memory is kept)."""
        self._next = 0
        self.count = 0
        self.max_ns = None
        self.min_ns = None
        self.last_ns = None

    def summary(self) -> dict:
        """Summary in microseconds.

        Returns
        -------
        dict
            ``count`` (all time), ``mean``, ``p50``, ``p99``, ``p999`` (over the
            retained window), ``max`` and ``min`` (all time). Values are floats
            in microseconds, or None when no sample was recorded.
        """
        if self.count == 0:
            return dict(count=0, mean=None, p50=None, p99=None, p999=None, max=None, min=None)
        assert self.max_ns is not None and self.min_ns is not None
        window = sorted(self.window_ns())
        n = len(window)
        return dict(
            count=self.count,
            mean=sum(window) / n / _NS_PER_US,
            p50=percentile_sorted(window, 50.0) / _NS_PER_US,
            p99=percentile_sorted(window, 99.0) / _NS_PER_US,
            p999=percentile_sorted(window, 99.9) / _NS_PER_US,
            max=self.max_ns / _NS_PER_US,
            min=self.min_ns / _NS_PER_US,
        )
