"""MAVLink log download: LOG_REQUEST_LIST / LOG_ENTRY / LOG_REQUEST_DATA / LOG_DATA / LOG_ERASE / LOG_REQUEST_END.

Serves the flight logs of a `flightsw.ground.logs.LogDirectory` (MAVLink
common; mavlink.io "Log download" as ArduPilot and PX4 answer it):

- LOG_REQUEST_LIST start..end: one LOG_ENTRY per log in that range, ids 1..N
  oldest first (stable while the directory does not change), ``time_utc``
  the file's modification time, ``size`` its size; an empty directory
  answers one LOG_ENTRY with ``num_logs`` 0. The log being written is listed
  too, last, with its size at that listing: the current flight can be pulled
  without a restart, and its download ends at that size (a client that
  wants more lists again), so what a client got always matches the
  LOG_ENTRY it was told.
- LOG_REQUEST_DATA id, ofs, count (0xFFFFFFFF = to the end): LOG_DATA of 90
  bytes from ``ofs``; a request reaching the end of the log finishes with a
  LOG_DATA shorter than 90 bytes (count 0 when the size is a multiple of 90,
  which is how MAVProxy knows it has the whole file). A new request replaces
  the one being served: a client resumes after gaps by asking again for
  what it misses. ``ofs`` at or beyond the end answers one LOG_DATA with
  count 0. An unknown id is refused with a STATUSTEXT and a log line.
- LOG_REQUEST_END stops the transfer (the file is closed).
- LOG_ERASE deletes every log but the one being written, and says so in a
  STATUSTEXT.

Pacing is the caller's (`flightsw.ground.link`): each tick it grants
`pump` a byte budget, so log data fills only what telemetry leaves of the
link. The file stays open for a request (and for the next one on the same
log) and is read ``READ_CHUNK`` bytes at a time, never the whole log on a
tick.
"""

from __future__ import annotations

import os
import struct
from collections import deque
from collections.abc import Callable
from typing import Any, BinaryIO

from flightsw.base.events import EventReporter
from flightsw.ground import events as ev
from flightsw.ground.logs import LogDirectory, LogFile

LOG_DATA_BYTES = 90              # LOG_DATA.data
READ_CHUNK = 45 * LOG_DATA_BYTES  # 4050 B a read: a few KiB, whole packets
TO_THE_END = 0xFFFFFFFF          # LOG_REQUEST_DATA.count: everything from ofs

# Wire layouts (pymavlink's common.xml classes give ids and CRC extras; data as one
# 90-byte string instead of 90 integers).
LOG_ENTRY_ID, LOG_ENTRY_CRC = 118, 56
LOG_DATA_ID, LOG_DATA_CRC = 120, 134


class _Wire:
    """What `flightsw.ground.framing.TelemetryFramer.pack` needs of a message class."""

    def __init__(self, msg_id: int, crc_extra: int, fmt: str) -> None:
        self.id = msg_id
        self.crc_extra = crc_extra
        self.unpacker = struct.Struct(fmt)


LOG_ENTRY = _Wire(LOG_ENTRY_ID, LOG_ENTRY_CRC, "<IIHHH")    # time_utc, size, id, num_logs, last_log_num
LOG_DATA = _Wire(LOG_DATA_ID, LOG_DATA_CRC, "<IHB90s")      # ofs, id, count, data
#: Frame bytes besides the payload: header 10 + CRC 2 (+ a 13-byte signature when signing).
FRAME_OVERHEAD = 12


class _Transfer:
    """One LOG_REQUEST_DATA being served: the file open, a chunk read ahead."""

    def __init__(self, log_id: int, log: LogFile, handle: BinaryIO) -> None:
        self.log_id = log_id
        self.log = log
        self.file = handle
        self.ofs = 0          # next byte to send
        self.end = 0          # one past the last byte this request wants
        self.size = 0         # the log's size for this request (the listed one when being written)
        self.chunk = b""
        self.chunk_ofs = 0    # file offset of chunk[0]
        self.done = True

    def data(self, ofs: int, n: int) -> bytes:
        """Bytes ``ofs .. ofs + n`` of the file, read ``READ_CHUNK`` at a time."""
        k = ofs - self.chunk_ofs
        if not 0 <= k or k + n > len(self.chunk):
            self.file.seek(ofs)
            self.chunk = self.file.read(READ_CHUNK)
            self.chunk_ofs, k = ofs, 0
        return self.chunk[k:k + n]


class LogDownload:
    """The log-download service of a ground link.

    Parameters
    ----------
    directory : LogDirectory or None
        The logs served; None: no log directory (lists are empty).
    pack : callable
        ``pack(wire, *fields) -> bytes``: frames a message (`TelemetryFramer.pack`).
    write : callable
        ``write(frame)``: queues a frame on the transport.
    events : EventReporter
        Tells what went wrong or what an erase did (`flightsw.ground.events`: a STATUSTEXT and a log line).
    signed : bool, optional
        Frames carry a signature (13 bytes more each, for the budget).

    Attributes
    ----------
    bytes_sent : int
        Log bytes sent in LOG_DATA since start (the payload, not the frames).
    """

    def __init__(self, directory: LogDirectory | None, pack: Callable[..., bytes],
                 write: Callable[[bytes], None], events: EventReporter,
                 signed: bool = False) -> None:
        self.directory = directory
        self._pack = pack
        self._write = write
        self._events = events
        overhead = FRAME_OVERHEAD + (13 if signed else 0)
        self.entry_frame_bytes = LOG_ENTRY.unpacker.size + overhead
        self.data_frame_bytes = LOG_DATA.unpacker.size + overhead
        self._listing: list[LogFile] | None = None
        self._entries: deque[int] = deque()   # LOG_ENTRY ids still to send (0: the empty answer)
        self._transfer: _Transfer | None = None
        self.bytes_sent = 0

    @property
    def busy(self) -> bool:
        """LOG_ENTRY or LOG_DATA waiting for budget."""
        t = self._transfer
        return bool(self._entries) or (t is not None and not t.done)

    def _list(self) -> list[LogFile]:
        self._listing = self.directory.list() if self.directory is not None else []
        return self._listing

    # ---------------------------------------------------------------- requests
    def on_request_list(self, msg: Any) -> None:
        """LOG_REQUEST_LIST: queue LOG_ENTRY for ids ``start .. end`` (a fresh listing).

        Parameters
        ----------
        msg : MAVLink_log_request_list_message
            The request.
        """
        logs = self._list()
        self._entries.clear()
        if not logs:
            self._entries.append(0)
            return
        start = max(1, msg.start)
        end = min(len(logs), msg.end)
        self._entries.extend(range(start, end + 1))

    def on_request_data(self, msg: Any) -> None:
        """LOG_REQUEST_DATA: serve ``count`` bytes from ``ofs`` of log ``id``, replacing any transfer.

        Parameters
        ----------
        msg : MAVLink_log_request_data_message
            The request.
        """
        logs = self._listing if self._listing is not None else self._list()
        log_id = msg.id
        if not 1 <= log_id <= len(logs):
            known = f"ids 1-{len(logs)}" if logs else "none"
            self._events.emit(ev.LOG_NOT_FOUND, log_id=log_id, known=known)
            return
        log = logs[log_id - 1]
        t = self._transfer
        if t is None or t.log_id != log_id or t.log.path != log.path:
            self._close_transfer()
            try:
                handle = open(log.path, "rb", buffering=0)  # noqa: SIM115 - open across ticks
            except OSError as exc:
                self._events.emit(ev.LOG_UNREADABLE, log_id=log_id, name=log.path.name,
                                  error=exc.strerror or exc)
                return
            t = self._transfer = _Transfer(log_id, log, handle)
        # A closed log is served to its current end; the one being written to its listed size.
        t.size = log.size_bytes if log.active else _file_size(t.file)
        t.ofs = msg.ofs
        t.end = t.size if msg.count == TO_THE_END else min(t.size, msg.ofs + msg.count)
        t.done = False

    def on_request_end(self, msg: Any) -> None:
        """LOG_REQUEST_END: stop the transfer and close its file.

        Parameters
        ----------
        msg : MAVLink_log_request_end_message
            The request.
        """
        self._close_transfer()

    def on_erase(self, msg: Any) -> None:
        """LOG_ERASE: delete every log but the one being written; a STATUSTEXT says what went.

        Parameters
        ----------
        msg : MAVLink_log_erase_message
            The request.
        """
        self._close_transfer()
        self._entries.clear()
        self._listing = None  # ids change
        if self.directory is None:
            self._events.emit(ev.LOG_ERASE_NO_DIRECTORY)
            return
        deleted, freed, kept = self.directory.erase()
        self._events.emit(ev.LOG_ERASED, deleted=deleted, freed_mb=freed / 1e6,
                          kept="; the log being written is kept" if kept else "")

    # ---------------------------------------------------------------- sending
    def pump(self, budget_bytes: int) -> int:
        """Send LOG_ENTRY and LOG_DATA frames within ``budget_bytes``.

        Parameters
        ----------
        budget_bytes : int
            Frame bytes this call may queue.

        Returns
        -------
        int
            Frame bytes queued (an upper bound: MAVLink 2 truncates trailing zeros).
        """
        used = 0
        entries = self._entries
        while entries and used + self.entry_frame_bytes <= budget_bytes:
            self._send_entry(entries.popleft())
            used += self.entry_frame_bytes
        t = self._transfer
        if t is None or t.done:
            return used
        pack, write, log_id, frame = self._pack, self._write, t.log_id, self.data_frame_bytes
        while used + frame <= budget_bytes:
            ofs = t.ofs
            n = min(LOG_DATA_BYTES, t.end - ofs) if ofs < t.end else 0
            data = t.data(ofs, n) if n else b""
            n = len(data)  # shorter if the file shrank
            write(pack(LOG_DATA, ofs, log_id, n, data))
            used += frame
            self.bytes_sent += n
            t.ofs = ofs + n
            # Done at the end of the range; one reaching the log's end closes with a short packet.
            if n < LOG_DATA_BYTES or (t.ofs >= t.end and t.end < t.size):
                t.done = True
                break
        return used

    def _send_entry(self, log_id: int) -> None:
        logs = self._listing or []
        if log_id == 0 or log_id > len(logs):
            self._write(self._pack(LOG_ENTRY, 0, 0, 0, 0, 0))
            return
        log = logs[log_id - 1]
        self._write(self._pack(LOG_ENTRY, log.time_utc_s & 0xFFFFFFFF, min(log.size_bytes, 0xFFFFFFFF),
                               log_id, len(logs), len(logs)))

    def _close_transfer(self) -> None:
        t = self._transfer
        if t is not None:
            t.file.close()
            self._transfer = None

    def close(self) -> None:
        """Close any open log file."""
        self._close_transfer()


def _file_size(handle: BinaryIO) -> int:
    return os.fstat(handle.fileno()).st_size
