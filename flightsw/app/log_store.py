"""The log directory: a new, never overwritten flight log per run, and retention of the old ones.

Names are ``flight-YYYYMMDDTHHMMSSZ-PID.log`` (UTC start time, process id),
with ``-2``, ``-3``, ... appended when that name is taken; the file is
created with ``O_EXCL``, so two runs in the same second never share a file.
Before a new log is opened, the oldest logs of the directory (only files with
such a name: nothing else there is touched) are deleted until at most
``keep_newest - 1`` remain and their total is within ``max_total_bytes``.
"""

from __future__ import annotations

import logging
import os
import re
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flightsw.app.flight_log import FlightLogWriter
from flightsw.base.errors import FlightSwError

_log = logging.getLogger("flightsw")

#: The names this module writes, and the only files retention deletes.
LOG_NAME = re.compile(r"^flight-(?P<stamp>\d{8}T\d{6}Z)-(?P<pid>\d+)(?:-(?P<n>\d+))?\.log$")
#: How many names one process tries in one second before it gives up.
_MAX_TRIES = 1000


class LogDirectoryError(FlightSwError, OSError):
    """The log directory cannot be created or written: the flight software does not start."""


def log_name(started_unix_s: float, pid: int, n: int = 1) -> str:
    """The file name of a log started at ``started_unix_s`` by process ``pid``.

    Parameters
    ----------
    started_unix_s : float
        Start time, seconds since the epoch (shown in UTC, to the second).
    pid : int
        The process id.
    n : int, optional
        1 for the first try; from 2 on, a suffix that makes the name new.

    Returns
    -------
    str
        ``flight-20261215T140312Z-4242.log`` (``...-4242-2.log`` for ``n=2``).
    """
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime(started_unix_s))
    return f"flight-{stamp}-{pid}" + (f"-{n}" if n > 1 else "") + ".log"


def logs_in(directory: str | Path) -> list[Path]:
    """The directory's flight logs named by :data:`LOG_NAME`, oldest first.

    Parameters
    ----------
    directory : str or Path
        The log directory.

    Returns
    -------
    list of Path
        Regular files only, ordered by the start time in the name, then by
        modification time (two runs in the same second).
    """
    found = []
    with os.scandir(directory) as it:
        for entry in it:
            m = LOG_NAME.match(entry.name)
            if m and entry.is_file(follow_symlinks=False):
                found.append((m["stamp"], entry.stat(follow_symlinks=False).st_mtime_ns, entry.name))
    return [Path(directory) / name for _, _, name in sorted(found)]


def prune(directory: str | Path, keep_newest: int, max_total_bytes: int) -> list[Path]:
    """Delete the oldest logs so that at most ``keep_newest - 1`` remain, together within ``max_total_bytes``.

    Room for the log about to be opened: with it, ``keep_newest`` logs.

    Parameters
    ----------
    directory : str or Path
        The log directory.
    keep_newest : int
        The most logs the directory holds once the new one is open (>= 1).
    max_total_bytes : int
        The most the remaining old logs may hold together; 0 = no limit.

    Returns
    -------
    list of Path
        The files deleted, oldest first (each is also logged).
    """
    logs = logs_in(directory)
    sizes = [p.stat().st_size for p in logs]
    total = sum(sizes)
    removed = []
    i = 0
    while i < len(logs) and (len(logs) - i > keep_newest - 1 or (max_total_bytes and total > max_total_bytes)):
        try:
            logs[i].unlink()
        except FileNotFoundError:
            pass  # another process pruned it first
        removed.append(logs[i])
        total -= sizes[i]
        i += 1
    if removed:
        _log.info("log retention: removed %d old log(s) from %s: %s (%d remain, %.1f MB)", len(removed),
                  directory, ", ".join(p.name for p in removed), len(logs) - i, total / 1e6)
    return removed


def open_new_log(directory: str | Path, meta: Mapping[str, Any], *, keep_newest: int, max_total_bytes: int,
                 max_bytes: int = 0, min_free_bytes: int = 0) -> tuple[FlightLogWriter, list[Path]]:
    """Create the directory if needed, apply retention, and open this run's new log (``O_EXCL``).

    Parameters
    ----------
    directory : str or Path
        The log directory, relative to the working directory.
    meta : mapping
        The header's run metadata; its ``started_unix_s`` (else now) names the file.
    keep_newest, max_total_bytes : int
        Retention, as :func:`prune`.
    max_bytes, min_free_bytes : int, optional
        The new log's size cap and free-space threshold (:class:`FlightLogWriter`).

    Returns
    -------
    writer : FlightLogWriter
        The new log, its header written.
    removed : list of Path
        The old logs retention deleted.

    Raises
    ------
    LogDirectoryError
        The directory cannot be created, listed or written.
    """
    directory = Path(directory)
    if directory.exists() and not directory.is_dir():
        raise LogDirectoryError(f"log directory {directory}: exists and is not a directory")
    try:
        directory.mkdir(parents=True, exist_ok=True)
        removed = prune(directory, keep_newest, max_total_bytes)
    except OSError as exc:
        raise LogDirectoryError(f"log directory {directory}: {exc.strerror or exc}") from None
    started = float(meta.get("started_unix_s", time.time()))
    pid = os.getpid()
    for n in range(1, _MAX_TRIES + 1):
        path = directory / log_name(started, pid, n)
        try:
            return FlightLogWriter(path, meta, exclusive=True, max_bytes=max_bytes,
                                   min_free_bytes=min_free_bytes), removed
        except FileExistsError:
            continue
        except OSError as exc:
            raise LogDirectoryError(f"log directory {directory}: cannot write {path.name}: "
                                    f"{exc.strerror or exc}") from None
    raise LogDirectoryError(f"log directory {directory}: {_MAX_TRIES} names taken for one second")
