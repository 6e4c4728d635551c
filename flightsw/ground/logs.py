"""The flight-log directory as the ground link sees it: which files are logs, which one is being written.

The ground layer may not import the application (tests/test_layers.py), so
it does not know how logs are named: the flight software passes the
directory, the file-name pattern (``flightsw.app.log_store.LOG_NAME``) and
the name of the log it is writing in the ground link's settings
(`flightsw.ground.vehicle.GroundSettings`). Logs are listed oldest first by
the ``stamp`` group of the pattern (the UTC start time in the name), then by
modification time, as ``flightsw.app.log_store.logs_in`` orders them; that
order gives the MAVLink log ids 1..N.
"""

from __future__ import annotations

import logging
import os
import re
from pathlib import Path
from typing import NamedTuple

from flightsw.base.events import EventReporter
from flightsw.ground import events as ev

_log = logging.getLogger("flightsw.ground.logs")


class LogFile(NamedTuple):
    """One log of the directory, as listed."""

    path: Path
    time_utc_s: int      # modification time, s since the epoch (LOG_ENTRY.time_utc)
    size_bytes: int      # at listing time (the log being written grows after it)
    active: bool         # the log this run is writing: never erased


class LogDirectory:
    """The logs of one directory whose names match a pattern.

    Parameters
    ----------
    directory : str
        The log directory.
    pattern : str
        Regular expression a log's file name matches in full; a ``stamp``
        group, if any, orders the logs before their modification time.
    active_name : str, optional
        The file name of the log being written ("" = none).
    events : EventReporter, optional
        Tells what could not be read or deleted (`flightsw.ground.events`); default one of its own.
    """

    def __init__(self, directory: str, pattern: str, active_name: str = "",
                 events: EventReporter | None = None) -> None:
        self._events = events if events is not None else EventReporter(_log)
        self.directory = Path(directory)
        self._pattern = re.compile(pattern)
        self.active_name = active_name

    def list(self) -> list[LogFile]:
        """The logs, oldest first.

        Returns
        -------
        list of LogFile
            Regular files whose names match; an unreadable directory lists none
            (said in the log).
        """
        found = []
        try:
            with os.scandir(self.directory) as it:
                for entry in it:
                    m = self._pattern.fullmatch(entry.name)
                    if m is None or not entry.is_file(follow_symlinks=False):
                        continue
                    st = entry.stat(follow_symlinks=False)
                    stamp = m.groupdict().get("stamp") or ""
                    found.append((stamp, st.st_mtime_ns, entry.name, st))
        except OSError as exc:
            self._events.emit(ev.LOG_DIRECTORY_UNREADABLE, directory=self.directory, error=exc.strerror or exc)
            return []
        found.sort(key=lambda f: f[:3])
        return [LogFile(self.directory / name, int(st.st_mtime), st.st_size, name == self.active_name)
                for _, _, name, st in found]

    def erase(self) -> tuple[int, int, bool]:
        """Delete every log but the one being written.

        Returns
        -------
        deleted : int
            Logs deleted.
        freed_bytes : int
            Their total size.
        kept_active : bool
            The log being written is there (and was kept).
        """
        deleted = freed = 0
        kept = False
        for log in self.list():
            if log.active:
                kept = True
                continue
            try:
                log.path.unlink()
            except FileNotFoundError:
                continue  # gone meanwhile
            except OSError as exc:
                self._events.emit(ev.LOG_ERASE_FAILED, name=log.path.name, error=exc.strerror or exc)
                continue
            deleted += 1
            freed += log.size_bytes
        return deleted, freed, kept
