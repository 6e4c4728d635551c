"""What a telemetry stream's rate may be: the rules SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM are judged by.

The ground link's schedule (:mod:`flightsw.ground.link`) is one second of
``link_hz`` ticks, so a stream runs at a whole number of Hz that divides the
task rate: an interval asked for is rounded to the nearest such rate (the
answer, MESSAGE_INTERVAL, says which). Refused, with the reason: faster than
the task rate, slower than 1 Hz, or, on a serial radio, a total over
``SERIAL_SHARE`` of what the baud rate carries (answers, parameter lists
and STATUSTEXT need the rest).

A log download (:mod:`flightsw.ground.log_download`) gets what the streams
leave: on a serial radio ``LOG_SERIAL_SHARE`` of the baud rate's bytes a
second minus the configured streams' bytes (whole frames: an upper bound),
at least one LOG_DATA a second; on UDP a fixed ``[mavlink].log_udp_bytes_s``.
"""

from __future__ import annotations

from flightsw.base.errors import EXIT_BAD_INPUT, FlightSwError

SERIAL_SHARE = 0.8   # of a radio's bytes a second that telemetry streams may take
LOG_SERIAL_SHARE = 0.9  # of a radio's bytes a second that telemetry and a log download take together
BITS_PER_BYTE = 10   # 8N1


class RateRefused(FlightSwError, ValueError):
    """A rate the link cannot carry; the text says why (for a STATUSTEXT): a ground station's bad input."""

    exit_status = EXIT_BAD_INPUT
    label = "rate refused"


def rate_for_interval(interval_us: float, link_hz: int) -> int:
    """The stream rate for a MAVLink message interval.

    Parameters
    ----------
    interval_us : float
        Microseconds between messages; -1 stops the stream.
    link_hz : int
        The link task's calls a second.

    Returns
    -------
    int
        Hz, a divisor of ``link_hz`` (the nearest to the one asked for), 0 for -1.

    Raises
    ------
    RateRefused
        Faster than the task, slower than 1 Hz, or not a number of microseconds.
    """
    if interval_us == -1:
        return 0
    if not interval_us > 0 or interval_us != interval_us:
        raise RateRefused(f"interval {interval_us:g} us: not an interval")
    return rate_for_hz(1e6 / interval_us, link_hz)


def rate_for_hz(hz: float, link_hz: int) -> int:
    """The nearest rate the schedule can run to ``hz``.

    Parameters
    ----------
    hz : float
        The rate asked for (0 stops the stream).
    link_hz : int
        The link task's calls a second.

    Returns
    -------
    int
        A divisor of ``link_hz``, or 0.

    Raises
    ------
    RateRefused
        Above ``link_hz`` or below 1 Hz.
    """
    if hz == 0:
        return 0
    if hz > link_hz * 1.001:
        raise RateRefused(f"{hz:g} Hz is above the ground link's {link_hz} Hz task rate")
    if hz < 0.999:
        raise RateRefused(f"{hz:g} Hz: the slowest stream is 1 Hz")
    divisors = [d for d in range(1, link_hz + 1) if link_hz % d == 0]
    return min(divisors, key=lambda d: (abs(d - hz), d))


def link_budget_bytes_s(datagram: bool, baud: int) -> float | None:
    """What the streams together may send a second.

    Parameters
    ----------
    datagram : bool
        True for UDP (no budget), False for a serial radio.
    baud : int
        The serial baud rate.

    Returns
    -------
    float or None
        Bytes a second, or None for no limit.
    """
    return None if datagram else SERIAL_SHARE * baud / BITS_PER_BYTE


def log_budget_bytes_s(datagram: bool, baud: int, telemetry_bytes_s: float, udp_bytes_s: int,
                       min_bytes_s: float) -> float:
    """What a log download may send a second, besides the telemetry streams.

    Parameters
    ----------
    datagram : bool
        True for UDP, False for a serial radio.
    baud : int
        The serial baud rate.
    telemetry_bytes_s : float
        What the streams send a second at their configured rates (frames).
    udp_bytes_s : int
        The fixed budget on UDP (``[mavlink].log_udp_bytes_s``).
    min_bytes_s : float
        The least a download gets on serial (one LOG_DATA frame a second), so
        that it ends even when the streams take all the share.

    Returns
    -------
    float
        Bytes a second (frames).
    """
    if datagram:
        return float(udp_bytes_s)
    return max(min_bytes_s, LOG_SERIAL_SHARE * baud / BITS_PER_BYTE - telemetry_bytes_s)
