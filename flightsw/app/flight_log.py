"""The flight log: one fixed-size binary record per control cycle.

File layout::

    b"DMPFCLOG 1\\n"
    one JSON line: {"fields": [...], "struct": "<...", "record_size": N, "meta": {...}}
    N-byte little-endian records, back to back

Each record is packed into a preallocated buffer and handed to the kernel with
one ``os.write`` per cycle (no user-space buffering), so a SIGKILL loses at
most the record being written: what the kernel has, the file has. The reader
drops a trailing partial record. Power loss is another matter (no fsync per
cycle: it would cost milliseconds on an SD card).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from flightsw.base.errors import ConfigError

#: The first bytes of every flight log: the format and its version.
MAGIC = b"DMPFCLOG 1\n"

#: (name, struct code, unit/meaning) - the per-cycle record.
FIELDS: tuple[tuple[str, str, str], ...] = (
    ("cycle", "q", "executive release index"),
    ("flight_time_s", "d", "s since the first gyro sample (wall clock: since start)"),
    ("release_ns", "q", "CLOCK_MONOTONIC ns of the cycle release"),
    ("period_error_ns", "q", "release minus schedule (wall) or interval minus period (gyro)"),
    ("gyro_rate_rad_s", "d", "pitch rate of the sample used (NaN if none)"),
    ("gyro_seq", "h", "seq of that sample, -1 if none"),
    ("sample_fresh", "B", "1 if a new good sample arrived for this cycle"),
    ("watchdog", "B", "1 if the watchdog released the cycle (gyro clock)"),
    ("mode", "B", "flightsw.control.modes.Mode"),
    ("reference_rad", "d", "pitch reference w(k)"),
    ("pitch_rad", "d", "Theta_s, integrated gyro"),
    ("estimated_pitch_rad", "d", "y^_p(k) of Eq. 23 (DMPFC) or Theta_s"),
    ("state0", "d", "controller state 0 (DMPFC x_m1[0]; compensator filter)"),
    ("state1", "d", "controller state 1"),
    ("state2", "d", "controller state 2 (DMPFC x_m2)"),
    ("command_rad", "d", "u(k) before the constraint (NaN when not active)"),
    ("limited_command_rad", "d", "pitch command after the fin limit"),
    ("fin1_rad", "d", "FIN_CMD fin 1 as sent (quantised)"),
    ("fin2_rad", "d", "FIN_CMD fin 2"),
    ("fin3_rad", "d", "FIN_CMD fin 3"),
    ("fin4_rad", "d", "FIN_CMD fin 4"),
    ("latency_ns", "q", "gyro frame kernel receive time -> FIN_CMD sent, -1 if no fresh sample"),
    ("prev_exec_ns", "q", "execution time of the previous control cycle"),
)

#: The record's field names, in order.
FIELD_NAMES = tuple(f[0] for f in FIELDS)
#: The record's struct format: little-endian, no padding.
STRUCT_FORMAT = "<" + "".join(f[1] for f in FIELDS)
#: The packer of one record.
RECORD = struct.Struct(STRUCT_FORMAT)

#: The columns that depend only on the inputs, not on timing: two lockstep
#: runs of one scenario must agree on these bit for bit.
DETERMINISTIC_FIELDS = tuple(n for n in FIELD_NAMES
                             if n not in ("cycle", "release_ns", "period_error_ns", "latency_ns",
                                          "prev_exec_ns", "watchdog"))


class FlightLogWriter:
    """Append records to a new flight log; one write() per record.

    The header (magic, then one JSON line with the fields, the struct
    format, the record size, each field's unit and ``meta``) is written at once.

    Logging can stop before the flight does (:meth:`stop`): when the file
    would pass ``max_bytes``, when a write fails (ENOSPC, EIO) or when
    :meth:`check_space` finds the file system short of ``min_free_bytes``.
    The file then ends on the last whole record and is closed; later
    :meth:`write` calls do nothing, and ``on_stop`` is told the reason once.

    Parameters
    ----------
    path : str or Path
        The file; created, or truncated if it exists (unless ``exclusive``).
    meta : mapping, optional
        What the run was (config, law, clock, ...), stored in the header.
    exclusive : bool, optional
        Refuse an existing file (``O_EXCL``: ``FileExistsError``) instead of truncating it.
    max_bytes : int, optional
        The file's size cap, header included; 0 = none.
    min_free_bytes : int, optional
        :meth:`check_space` stops logging below this much space free for
        unprivileged users in the file's file system; 0 = never.

    Attributes
    ----------
    records : int
        Records written so far.
    stopped : str or None
        Why logging stopped before the end of the run; None while it goes on
        (and after a normal :meth:`close`).
    on_stop : callable or None
        Called with the reason when logging stops early (the topology tells it
        to the ground station).
    """

    def __init__(self, path: str | Path, meta: Mapping[str, Any] | None = None, *,
                 exclusive: bool = False, max_bytes: int = 0, min_free_bytes: int = 0) -> None:
        self.path = Path(path)
        flags = os.O_WRONLY | os.O_CREAT | (os.O_EXCL if exclusive else os.O_TRUNC)
        self._fd = os.open(self.path, flags, 0o644)
        header = {"fields": list(FIELD_NAMES), "struct": STRUCT_FORMAT,
                  "record_size": RECORD.size,
                  "units": {n: u for n, _, u in FIELDS}, "meta": dict(meta or {})}
        first = MAGIC + json.dumps(header).encode() + b"\n"
        try:
            os.write(self._fd, first)
        except OSError:
            os.close(self._fd)
            raise
        self._buf = bytearray(RECORD.size)
        self._pack_into = RECORD.pack_into
        self._write = os.write
        self.records = 0
        self.stopped: str | None = None
        self.on_stop: Callable[[str], None] | None = None
        self.min_free_bytes = int(min_free_bytes)
        self._size = len(first)
        self._max_bytes = int(max_bytes)
        # The size after which one more record would pass the cap: one comparison per cycle.
        self._last_start = (int(max_bytes) - RECORD.size) if max_bytes else 1 << 62

    def write(self, *values) -> None:
        """Append one record: pack it and hand it to the kernel in one ``os.write``.

        Does nothing once logging has stopped; stops it (see the class) when
        this record would pass the size cap or its write fails.

        Parameters
        ----------
        *values : int or float
            One value per field of :data:`FIELDS`, in that order.
        """
        if self._size > self._last_start:
            if self.stopped is None:
                self.stop(f"log file size cap reached ({self._max_bytes / 1e6:g} MB, "
                          f"{self.records} records)")
            return
        self._pack_into(self._buf, 0, *values)
        try:
            n = self._write(self._fd, self._buf)
        except OSError as exc:
            self.stop(f"write error: {exc.strerror or exc} (errno {exc.errno})")
            return
        if n != RECORD.size:  # a short write: the device is full
            self.stop(f"short write ({n} of {RECORD.size} B): device full")
            return
        self._size += n
        self.records += 1

    def check_space(self) -> str | None:
        """Stop logging if the file system has less than ``min_free_bytes`` free; one ``fstatvfs``.

        Meant for the 1 Hz health group, not for every cycle.

        Returns
        -------
        str or None
            Why logging is stopped (now or before), None while it goes on.
        """
        if self.stopped is None and self.min_free_bytes and self._fd >= 0:
            try:
                st = os.fstatvfs(self._fd)
            except OSError as exc:
                self.stop(f"cannot check free space: {exc.strerror or exc}")
                return self.stopped
            free = st.f_bavail * st.f_frsize
            if free < self.min_free_bytes:
                self.stop(f"disk space low ({free / 1e6:.3g} MB free < {self.min_free_bytes / 1e6:g} MB)")
        return self.stopped

    def stop(self, reason: str) -> None:
        """Stop logging for the rest of the run: cut any partial record, close the file, tell ``on_stop``.

        Parameters
        ----------
        reason : str
            Why, as the log, the ground station and the summary say it.
        """
        if self.stopped is not None:
            return
        self.stopped = reason
        self._last_start = -1  # every later write() returns at its first comparison
        if self._fd >= 0:
            try:  # a short write may have left part of a record: the file ends on a whole one
                os.ftruncate(self._fd, self._size)
            except OSError:
                pass
            # No fsync: this runs in a control cycle, and a flush to an SD card can take
            # 100 ms. What the kernel has stays in the file; the device gets it in its time.
            self._close_fd(flush=False)
        if self.on_stop is not None:
            self.on_stop(reason)

    def _close_fd(self, flush: bool = True) -> None:
        fd, self._fd = self._fd, -1
        try:
            if flush:
                os.fsync(fd)
        except OSError:
            pass  # EIO/ENOSPC at the flush: the data the kernel has stays; close anyway
        finally:
            os.close(fd)

    def close(self) -> None:
        """Flush the log to the device (``fsync``) and close it; a second call does nothing."""
        if self._fd >= 0:
            self._close_fd()


def read_flight_log(path: str | Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Read a whole flight log; a torn last record is dropped.

    Parameters
    ----------
    path : str or Path
        A file written by :class:`FlightLogWriter`.

    Returns
    -------
    header : dict
        The header's JSON, plus ``torn_bytes``: the length of a partial last record (0 if none).
    columns : dict
        Field name to a numpy array of its values, one per record.

    Raises
    ------
    ConfigError
        If the file does not start with :data:`MAGIC` (not a flight log).
    """
    import numpy as np

    data = Path(path).read_bytes()
    if not data.startswith(MAGIC):
        raise ConfigError(f"{path}: not a flight log (bad magic)")
    end = data.index(b"\n", len(MAGIC))
    header = json.loads(data[len(MAGIC):end])
    body = data[end + 1:]
    size = header["record_size"]
    n = len(body) // size
    header["torn_bytes"] = len(body) - n * size
    dtype = np.dtype([(name, "<" + code) for name, code in
                      zip(header["fields"], _codes(header["struct"]))])
    assert dtype.itemsize == size, "struct format and record size disagree"
    records = np.frombuffer(body[:n * size], dtype=dtype)
    return header, {name: records[name] for name in header["fields"]}


def _codes(fmt: str) -> list[str]:
    mapping = {"q": "i8", "d": "f8", "h": "i2", "B": "u1", "i": "i4", "I": "u4"}
    return [mapping[c] for c in fmt.lstrip("<")]


def deterministic_digest(path: str | Path) -> str:
    """SHA-256 of the deterministic columns from the first gyro sample on.

    Two lockstep runs of one scenario fly the same inputs, so their digests
    are equal; a change of behaviour changes it.

    Parameters
    ----------
    path : str or Path
        A flight log.

    Returns
    -------
    str
        The hex digest over :data:`DETERMINISTIC_FIELDS`, each name then its
        values' bytes, from the first record with a gyro sample.
    """
    import hashlib

    import numpy as np

    _, cols = read_flight_log(path)
    seq = cols["gyro_seq"]
    started = np.flatnonzero(seq >= 0)
    start = int(started[0]) if started.size else len(seq)
    h = hashlib.sha256()
    for name in DETERMINISTIC_FIELDS:
        h.update(name.encode())
        h.update(np.ascontiguousarray(cols[name][start:]).tobytes())
    return h.hexdigest()
