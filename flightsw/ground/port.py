"""The flight software's end of the ground-link process: `GroundPort`, the telemetry group's task.

Each call carries out requests (at most ``REQUESTS_PER_CALL``, and only when
the ground side's request counter moved), publishes the `VehicleState` into
shared memory (a few C calls, no syscall) and forwards up to
``EVENTS_PER_CALL`` operator texts. Starting it starts the ground-link process
(:mod:`flightsw.ground.process`) with the shared memory and one end of a socket
pair, and waits for it to report its link up or why it could not start; the
1 Hz health task (`GroundPort.check`) restarts a process that died, never
waiting for it. It reads the vehicle and carries out requests only through a
`flightsw.ground.vehicle.FlightAccess`. Layout and records: :mod:`flightsw.ground.wire`.
"""

from __future__ import annotations

import json
import logging
import mmap
import select
import socket
import subprocess
import time
from collections.abc import Callable

from flightsw.base.errors import ConfigError, FlightSwError, GroundLinkStartError
from flightsw.base.events import EventReporter
from flightsw.ground import events as ev
from flightsw.ground.process import EarlyGroundProcess, spawn_process, stop_process
from flightsw.ground.vehicle import RESULT_FAILED, FlightAccess, GroundSettings, Reply
from flightsw.ground.wire import (
    COUNTER_NAMES,
    COUNTERS_OFFSET,
    COUNTERS_SIZE,
    FAILED_CONFIG,
    RECORD_MAX,
    REQUEST_SIZE,
    STATE_OFFSET,
    STREAMS_OFFSET,
    STREAMS_SIZE,
    TAG_FAILED,
    TAG_READY,
    TAG_REQUEST,
    TAG_SETTINGS,
    pack_event,
    pack_reply,
    pack_state,
    read_crc_region,
    read_request_count,
    unpack_counters,
    unpack_request,
    unpack_streams,
    write_crc_region,
)

_log = logging.getLogger("flightsw.ground.link")

START_TIMEOUT_S = 20.0     # it is up in ~0.1 s on the reference machine; a loaded one is slower
RESTART_BACKOFF_S = 5.0    # between restarts of a ground-link process that died
REQUESTS_PER_CALL = 4      # served per flight-side call (each may redesign, ~0.5 ms)
EVENTS_PER_CALL = 4        # operator texts forwarded per flight-side call


class GroundPort:
    """The flight software's end of a separate ground-link process: the telemetry group's task.

    Starting it starts the process and waits for it to report its link up.

    Parameters
    ----------
    settings : GroundSettings
        Handed to the ground-link process (as JSON on its command line).
    access : FlightAccess
        The vehicle published to it and the requests it sends carried out on.
    clock_ns : callable, default time.monotonic_ns
        Monotonic time in ns (the restart back-off).
    early : EarlyGroundProcess, optional
        A process `spawn_early` started while the flight software booted: it is
        taken over instead of starting one (a restart later starts anew).

    Raises
    ------
    ConfigError
        The ground-link process refused its settings (a UDP port in use, an
        unknown host: its transport reports those as config errors).
    GroundLinkStartError
        It did not start: it exited, said why otherwise, or gave no answer in
        ``START_TIMEOUT_S``.

    Attributes
    ----------
    rate_hz : int
        Calls per second (the telemetry group's rate): one state publication each.
    description : str
        The link as the ground-link process reports it.
    local_port : int or None
        UDP: the port the ground-link process sends from and listens on.
    """

    def __init__(self, settings: GroundSettings, access: FlightAccess, *,
                 clock_ns: Callable[[], int] = time.monotonic_ns,
                 early: EarlyGroundProcess | None = None) -> None:
        self.settings = settings
        self.access = access
        self.rate_hz = settings.rate_hz
        self._clock_ns = clock_ns
        self._seq = 0
        self._requests_seen = 0
        self.events_dropped = 0
        self.replies_dropped = 0
        self.bad_records = 0
        self.handler_errors = 0
        #: This side's own texts (a restart); their queue is forwarded with the flight side's.
        self.events = EventReporter(_log, clock_ns)
        self.restarts = 0
        self._earlier = dict.fromkeys(COUNTER_NAMES, 0)  # of processes that died
        self._counters_seen = dict.fromkeys(COUNTER_NAMES, 0)
        self._next_restart_ns = 0
        self.description = ""
        self.local_port: int | None = None     # UDP: the ground-link process's own port
        self._proc: subprocess.Popen[bytes] | None = None
        self._sock: socket.socket | None = None
        self._shm: mmap.mmap | None = None
        self._starting = False     # spawned, its start record not taken yet
        self._final: dict[str, int] | None = None
        if early is not None:
            self._adopt(early)
        else:
            self._spawn()
        self._await_start_record()

    # ------------------------------------------------------------- process
    def _spawn(self) -> None:
        """New shared memory, socket pair and ground-link process; returns at once."""
        self._counters_seen = dict.fromkeys(COUNTER_NAMES, 0)
        self._requests_seen = 0
        self._shm, self._sock, self._proc = spawn_process(json.dumps(self.settings._asdict()), self._publish_to)
        self._starting = True

    def _adopt(self, early: EarlyGroundProcess) -> None:
        """Take over a process `spawn_early` started: publish the first state, then send it its settings."""
        self._counters_seen = dict.fromkeys(COUNTER_NAMES, 0)
        self._requests_seen = 0
        self._shm, self._sock, self._proc = early.take()
        self._publish()
        try:
            self._sock.send(TAG_SETTINGS + json.dumps(self.settings._asdict()).encode())
        except OSError:
            pass  # it died: the start record's wait says why
        self._starting = True

    def _publish_to(self, shm: mmap.mmap) -> None:
        self._shm = shm
        self._publish()

    def _await_start_record(self) -> None:
        """At start-up: wait for the ground-link process to say it is up, or why not."""
        assert self._sock is not None and self._proc is not None and self._shm is not None  # _spawn set them
        ready, _, _ = select.select([self._sock], [], [], START_TIMEOUT_S)
        record = b""
        if ready:
            try:
                record = self._sock.recv(RECORD_MAX)
            except OSError:
                pass
        if self._take_start_record(record):
            return
        error: type[FlightSwError] = GroundLinkStartError
        if record[:1] == TAG_FAILED:
            # The child says whether its settings were refused (a config error)
            # or the port could not be opened (the system's).
            if record[1:2] == FAILED_CONFIG:
                error = ConfigError
            why = record[2:].decode("utf-8", "replace")
        else:
            try:
                why = f"it exited with status {self._proc.wait(timeout=1.0 if ready else 0)}"
            except subprocess.TimeoutExpired:
                why = f"no answer in {START_TIMEOUT_S:.0f} s"
        self._stop_process()
        self._shm.close()
        self._shm = None
        prefix = f"ground link {self.settings.url!r}: "
        raise error(why if why.startswith(prefix) else prefix + why)  # the child's text may name it already

    def _take_start_record(self, record: bytes) -> bool:
        """A READY record: note what the process reports (its link, its UDP port)."""
        if record[:1] != TAG_READY:
            return False
        try:
            ready = json.loads(record[1:])
            self.description, self.local_port = ready["description"], ready["local_port"]
        except (ValueError, KeyError, TypeError):
            self.bad_records += 1
        if self._starting and self.restarts:
            assert self._proc is not None  # spawned
            self.events.emit(ev.PROCESS_UP_AGAIN, pid=self._proc.pid, link=self.description)
        self._starting = False
        return True

    def _stop_process(self) -> None:
        if self._sock is not None:
            self._sock.close()  # the ground side sees end of file and stops
            self._sock = None
        if self._proc is not None:
            stop_process(self._proc)

    def check(self, info=None) -> None:
        """1 Hz (health group): restart a ground-link process that died.

        Never waits for it: the new process's start record is taken by a
        later call (or `_serve`), and a start that fails is retried every
        ``RESTART_BACKOFF_S``.

        Parameters
        ----------
        info : CycleInfo, optional
            The executive's cycle information (unused).
        """
        proc = self._proc
        if proc is not None and proc.poll() is None:
            if self._starting:
                self._poll_start_record()
            return
        now = self._clock_ns()
        if now < self._next_restart_ns:
            return
        self._next_restart_ns = now + int(RESTART_BACKOFF_S * 1e9)
        if proc is not None:
            current = self._current_counters()
            self._earlier = {k: self._earlier[k] + current[k] for k in COUNTER_NAMES}
            # What the old process accepted stays refused as a replay.
            self.settings = self.settings._replace(signing_streams=self._signing_streams())
            if self._starting:  # it died starting: say why, and let the kernel pick the port
                self._poll_start_record()
                self.settings = self.settings._replace(local_port=0)
                self.local_port = None
            self.events.emit(ev.PROCESS_EXITED, status=proc.returncode)
        if self._sock is not None:
            self._sock.close()
            self._sock = None
        if self._shm is not None:
            self._shm.close()
            self._shm = None
        self._proc = None
        self.restarts += 1
        if self.local_port:  # stations keep talking to the port they know
            self.settings = self.settings._replace(local_port=self.local_port)
        try:
            self._spawn()
        except OSError as exc:
            self.events.emit(ev.RESTART_FAILED, reason=exc)

    def _poll_start_record(self) -> None:
        assert self._sock is not None  # only while starting: spawned
        try:
            record = self._sock.recv(RECORD_MAX)
        except OSError:  # nothing yet
            return
        if not self._take_start_record(record) and record[:1] == TAG_FAILED:
            self.events.emit(ev.RESTART_FAILED, reason=record[2:].decode("utf-8", "replace"))

    # ----------------------------------------------------------- the task
    def __call__(self, info) -> None:
        if self._sock is None:
            return  # no ground-link process (a restart failed): check() retries
        if read_request_count(self._shm) != self._requests_seen:
            self._serve()
        # Published after the requests, so the snapshot already holds what they changed.
        self._publish()
        own = self.events.queue
        for _ in range(EVENTS_PER_CALL):  # the rest waits in the flight side's queue (and ours)
            event = self.access.take_event()
            if event is None:
                if not own:
                    break
                event = own.popleft()
            if not self._send(pack_event(*event)):
                self.events_dropped += 1

    def _publish(self) -> None:
        self._seq += 1
        write_crc_region(self._shm, STATE_OFFSET, pack_state(self._seq, self.access.flat()))

    def _serve(self) -> None:
        """Up to ``REQUESTS_PER_CALL`` requests; more wait for the next call.

        The counter is read before the socket is drained, so a request whose
        bump we saw is in the socket already; it is marked seen only once the
        socket is empty.
        """
        sent = read_request_count(self._shm)
        assert self._sock is not None  # __call__ checked it
        for _ in range(REQUESTS_PER_CALL):
            try:
                record = self._sock.recv(RECORD_MAX)
            except OSError:  # drained (EAGAIN), or the socket failed
                self._requests_seen = sent
                return
            if not record:
                self._requests_seen = sent
                return  # the ground side is gone; check() restarts it
            if self._take_start_record(record):
                continue
            if record[:1] != TAG_REQUEST or len(record) != REQUEST_SIZE:
                self.bad_records += 1
                continue
            request_id, kind, index, value = unpack_request(record)
            if not self._send(pack_reply(request_id, self._execute(kind, index, value))):
                self.replies_dropped += 1

    def _execute(self, kind: int, index: int, value: float) -> Reply:
        try:
            return self.access.execute(kind, index, value)
        except Exception as exc:  # noqa: BLE001 - one bad request must not stop the loop
            self.handler_errors += 1
            self.events.emit(ev.REQUEST_FAILED, key="request", exc_info=exc, kind=kind, error=exc)
            return Reply(RESULT_FAILED, 0, self.access.param_values)

    def _send(self, record: bytes) -> bool:
        """Send one record; False if it was dropped (full: the ground side stalls; or gone)."""
        assert self._sock is not None  # __call__ checked it
        try:
            self._sock.send(record)
        except OSError:  # never wait
            return False
        return True

    # ------------------------------------------------------------ results
    def _signing_streams(self) -> tuple:
        body = (read_crc_region(self._shm, STREAMS_OFFSET, STREAMS_SIZE)
                if self._shm is not None else None)
        return unpack_streams(body) if body is not None else self.settings.signing_streams

    def _current_counters(self) -> dict[str, int]:
        """The running process's counters; a torn read gives the last good copy."""
        body = (read_crc_region(self._shm, COUNTERS_OFFSET, COUNTERS_SIZE)
                if self._shm is not None else None)
        if body is not None:
            self._counters_seen = unpack_counters(body)
        return self._counters_seen

    def counters(self) -> dict[str, int]:
        """The ground-link process's counters and this side's.

        Returns
        -------
        dict of str to int
            The process's (``COUNTER_NAMES``, as last published, summed over
            restarts), then events_dropped, replies_dropped, bad_records,
            request_errors and restarts; after `close`, the final ones.
        """
        if self._final is not None:
            return dict(self._final)
        current = self._current_counters()
        counters = {k: self._earlier[k] + current[k] for k in COUNTER_NAMES}
        counters.update(events_dropped=self.events_dropped, replies_dropped=self.replies_dropped,
                        bad_records=self.bad_records, request_errors=self.handler_errors,
                        restarts=self.restarts)
        return counters

    @property
    def pid(self) -> int | None:
        """The ground-link process's id, or None while there is none."""
        return self._proc.pid if self._proc is not None else None

    def close(self) -> None:
        """Stop the ground-link process (it publishes its counters as it ends) and log the counters."""
        if self._final is not None:
            return
        self._stop_process()  # the ground side publishes its counters as it ends
        self._final = self.counters()
        self.events.emit(ev.LINK_COUNTERS, counters=self._final)
        if self._shm is not None:
            self._shm.close()
