"""The ground link in its own process (``[mavlink].process = "separate"``).

`GroundPort` is the flight software's side: the telemetry group's task.
Each call carries out requests (at most ``REQUESTS_PER_CALL``, and only when
the ground side's request counter moved), publishes the `VehicleState` into
shared memory (a few C calls, no syscall) and forwards up to
``EVENTS_PER_CALL`` operator texts. Its ``__init__`` starts the ground-link
process (``python -m flightsw.ground.process``) with the shared memory and
one end of a socket pair, and waits for it to report its link up or why it
could not start.

The ground-link process (`main`) runs :class:`flightsw.ground.link.GroundLink`
at ``link_rate_hz`` on `RemoteVehicle`, and drains the ground port each time
it is readable (`GroundLink.drain`), at normal priority (the flight
software's SCHED_FIFO carries SCHED_RESET_ON_FORK, and `main` drops it too),
on the CPUs the flight software is not pinned to. It sends no telemetry while
the snapshot stands still for ``STATE_STALE_S`` (the flight software hangs).
It ends when the flight software closes its end of the socket pair, dies, or
is killed; SIGINT and SIGTERM, which a terminal or a service manager sends to
the whole group, it leaves to the flight software. The flight software
restarts it if it dies (1 Hz health task, `GroundPort.check`, which never
waits for it). Layout and records: :mod:`flightsw.ground.wire`.
"""

from __future__ import annotations

import argparse
import json
import logging
import mmap
import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections import deque
from collections.abc import Callable

from flightsw.base.errors import ConfigError, FlightSwError, GroundLinkStartError
from flightsw.base.events import Severity, Throttle, log_throttled
from flightsw.ground.vehicle import RESULT_FAILED, GroundSettings, Reply, VehicleAccess
from flightsw.ground.wire import (
    COUNTER_NAMES,
    COUNTERS_OFFSET,
    COUNTERS_SIZE,
    FAILED_CONFIG,
    FAILED_SYSTEM,
    RECORD_MAX,
    REPLY_SIZE,
    REQUEST_SIZE,
    SHM_SIZE,
    STATE_OFFSET,
    STATE_SIZE,
    STREAMS_OFFSET,
    STREAMS_SIZE,
    TAG_EVENT,
    TAG_FAILED,
    TAG_READY,
    TAG_REPLY,
    TAG_REQUEST,
    TAG_SETTINGS,
    pack_counters,
    pack_event,
    pack_reply,
    pack_request,
    pack_state,
    pack_streams,
    read_crc_region,
    read_request_count,
    unpack_counters,
    unpack_event,
    unpack_reply,
    unpack_request,
    unpack_state,
    unpack_streams,
    write_crc_region,
    write_request_count,
)

_log = logging.getLogger("flightsw.ground.link")

START_TIMEOUT_S = 20.0     # it is up in ~0.1 s on the reference machine; a loaded one is slower
RESTART_BACKOFF_S = 5.0    # between restarts of a ground-link process that died
STOP_TIMEOUT_S = 2.0
MAX_WAITING = 64           # requests the ground side waits for a reply to
REQUESTS_PER_CALL = 4      # served per flight-side call (each may redesign, ~0.5 ms)
EVENTS_PER_CALL = 4        # operator texts forwarded per flight-side call
STATE_STALE_S = 1.0        # no new snapshot this long: the flight software is not responding
TEXTS_PER_WAKE = 4         # STATUSTEXT chunks the ground side sends as soon as events arrive
_U32_MASK = 0xFFFFFFFF


# ------------------------------------------------------------ flight side
def _spawn_process(settings_json: str | None, publish: Callable[[mmap.mmap], None] | None = None
                   ) -> tuple[mmap.mmap, socket.socket, subprocess.Popen[bytes]]:
    """Shared memory, a socket pair and a ground-link process on them; returns at once.

    ``settings_json`` None: the process imports the link's modules, then waits
    for a TAG_SETTINGS record (`spawn_early`). ``publish`` writes the first
    state into the shared memory before the process starts.
    """
    fd = os.memfd_create("flightsw-ground", os.MFD_CLOEXEC)
    shm = mine = theirs = None
    try:
        os.ftruncate(fd, SHM_SIZE)
        shm = mmap.mmap(fd, SHM_SIZE)
        mine, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        if publish is not None:
            publish(shm)
        cmd = [sys.executable, "-m", "flightsw.ground.process", "--shm-fd", str(fd),
               "--ctl-fd", str(theirs.fileno()),
               "--log-level", str(logging.getLogger("flightsw").getEffectiveLevel())]
        if settings_json is not None:
            cmd += ["--settings", settings_json]
        proc = subprocess.Popen(cmd, pass_fds=(fd, theirs.fileno()), stdin=subprocess.DEVNULL)
    except BaseException:
        if mine is not None:
            mine.close()
        if shm is not None:
            shm.close()
        raise
    finally:
        os.close(fd)  # the mapping and the child keep it
        if theirs is not None:
            theirs.close()
    mine.setblocking(False)
    return shm, mine, proc


class EarlyGroundProcess:
    """A ground-link process started at the very beginning of boot, before its settings are final.

    Its interpreter start and pymavlink import (~0.3 s here) then overlap the
    flight software's own start-up instead of following it; `GroundPort` takes
    it over (``early=``). Closed unused (boot failed first), it sees its
    socket close and exits.
    """

    def __init__(self) -> None:
        self._parts: tuple[mmap.mmap, socket.socket, subprocess.Popen[bytes]] | None = _spawn_process(None)

    def take(self) -> tuple[mmap.mmap, socket.socket, subprocess.Popen[bytes]]:
        """Hand the shared memory, the socket and the process over (once).

        Returns
        -------
        tuple
            ``(shm, socket, process)``.
        """
        assert self._parts is not None, "taken already"
        parts, self._parts = self._parts, None
        return parts

    def close(self) -> None:
        """End the process if nobody took it over."""
        if self._parts is None:
            return
        shm, sock, proc = self._parts
        self._parts = None
        sock.close()
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        shm.close()


class GroundPort:
    """The flight software's end of a separate ground-link process: the telemetry group's task.

    Starting it starts the process and waits for it to report its link up.

    Parameters
    ----------
    settings : GroundSettings
        Handed to the ground-link process (as JSON on its command line).
    access : VehicleAccess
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

    def __init__(self, settings: GroundSettings, access: VehicleAccess, *,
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
        self._tell_once = Throttle()  # a failing request is logged once, then only counted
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
        self._shm, self._sock, self._proc = _spawn_process(json.dumps(self.settings._asdict()), self._publish_to)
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
            _log.info("ground link process %d up again: %s", self._proc.pid, self.description)
        self._starting = False
        return True

    def _stop_process(self) -> None:
        if self._sock is not None:
            self._sock.close()  # the ground side sees end of file and stops
            self._sock = None
        proc = self._proc
        if proc is not None and proc.poll() is None:
            try:
                proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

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
            self.access.loop.report(Severity.ERROR, f"ground link process exited (status {proc.returncode}); "
                                       f"restarting")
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
            _log.error("ground link restart failed: %s", exc)

    def _poll_start_record(self) -> None:
        assert self._sock is not None  # only while starting: spawned
        try:
            record = self._sock.recv(RECORD_MAX)
        except OSError:  # nothing yet
            return
        if not self._take_start_record(record) and record[:1] == TAG_FAILED:
            _log.error("ground link restart failed: %s", record[2:].decode("utf-8", "replace"))

    # ----------------------------------------------------------- the task
    def __call__(self, info) -> None:
        if self._sock is None:
            return  # no ground-link process (a restart failed): check() retries
        if read_request_count(self._shm) != self._requests_seen:
            self._serve()
        # Published after the requests, so the snapshot already holds what they changed.
        self._publish()
        events = self.access.loop.events
        for _ in range(EVENTS_PER_CALL):  # the rest waits in the loop's queue
            if not events:
                break
            severity, text = events.popleft()
            if not self._send(pack_event(severity, text)):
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
            log_throttled(_log, self._tell_once, "request", Severity.ERROR,
                          "ground request %d failed (logged once, counted after): %s", kind, exc,
                          exc_info=exc)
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
        _log.info("ground link counters: %s", self._final)
        if self._shm is not None:
            self._shm.close()


# ------------------------------------------------------------ ground side
class RemoteVehicle:
    """`GroundLink`'s view of the vehicle across the process boundary: a `Vehicle`.

    Parameters
    ----------
    shm : mmap.mmap
        The shared memory (:mod:`flightsw.ground.wire`).
    sock : socket.socket
        This process's end of the socket pair, non-blocking once the link is up.
    stale_s : float, default STATE_STALE_S
        No new snapshot for this long: the flight software is not responding.
    clock_ns : callable, default time.monotonic_ns
        Monotonic time in ns.

    Attributes
    ----------
    torn_reads : int
        Snapshots caught mid-write (the previous one was kept).
    requests_dropped : int
        Requests the socket pair did not take.
    """

    def __init__(self, shm, sock: socket.socket, *, stale_s: float = STATE_STALE_S,
                 clock_ns: Callable[[], int] = time.monotonic_ns) -> None:
        self._shm = shm
        self._sock = sock
        self._clock_ns = clock_ns
        self._stale_ns = int(stale_s * 1e9)
        self._fresh_ns = clock_ns()
        self._stale = False
        self._state = None
        self._seq = -1
        self._requests = 0
        self._request_id = 0
        self._waiting: dict[int, Callable] = {}
        self._events: deque = deque(maxlen=256)  # (severity, text) not yet sent
        self.torn_reads = 0
        self.requests_dropped = 0

    @property
    def state(self):
        """The newest whole snapshot (a torn one keeps the previous), or None
        while the flight software publishes none: telemetry then stops, as it
        would with the link in the loop, and a STATUSTEXT says why."""
        body = read_crc_region(self._shm, STATE_OFFSET, STATE_SIZE)
        now = self._clock_ns()
        if body is None:
            self.torn_reads += 1
        else:
            seq, state = unpack_state(body)
            if seq != self._seq:
                self._seq, self._state, self._fresh_ns = seq, state, now
        stale = now - self._fresh_ns > self._stale_ns
        if stale != self._stale:
            self._stale = stale
            self._events.append(
                (Severity.CRITICAL, f"flight software not responding: no new state for "
                                    f"{self._stale_ns / 1e9:g} s; telemetry stopped") if stale
                else (Severity.NOTICE, "flight software responding again"))
        return None if stale else self._state

    def request(self, kind: int, index: int, value: float, on_reply: Callable) -> None:
        """Send a request to the flight side; its reply comes through `poll` (`Vehicle.request`).

        Parameters
        ----------
        kind : int
            The request (``REQ_*``).
        index : int
            The custom mode or parameter index.
        value : float
            The parameter's new value.
        on_reply : callable
            Called with the `Reply` by the `poll` that takes it; never if the
            request or its reply was dropped (at most ``MAX_WAITING`` wait).
        """
        self._request_id = (self._request_id + 1) & _U32_MASK
        try:
            self._sock.send(pack_request(self._request_id, kind, index, value))
        except OSError:
            self.requests_dropped += 1
            return
        if len(self._waiting) >= MAX_WAITING:  # replies lost (dropped): forget the oldest
            self._waiting.pop(next(iter(self._waiting)))
        self._waiting[self._request_id] = on_reply
        self._requests = (self._requests + 1) & _U32_MASK
        write_request_count(self._shm, self._requests)

    def take_event(self) -> tuple[int, str] | None:
        """The oldest operator text not yet sent (`Vehicle.take_event`).

        Returns
        -------
        tuple of (int, str) or None
            ``(severity, text)``: the flight side's, and this side's own about
            a stale snapshot; None when there is none.
        """
        return self._events.popleft() if self._events else None

    def poll(self) -> bool:
        """Take what the flight side sent: events, and replies (their callbacks run here).

        Returns
        -------
        bool
            False once the flight side has gone (end of file or a failed socket).
        """
        while True:
            try:
                record = self._sock.recv(RECORD_MAX)
            except BlockingIOError:
                return True
            except OSError:
                return False
            if not record:
                return False
            tag = record[:1]
            if tag == TAG_EVENT:
                self._events.append(unpack_event(record))
            elif tag == TAG_REPLY and len(record) == REPLY_SIZE:
                request_id, reply = unpack_reply(record)
                callback = self._waiting.pop(request_id, None)
                if callback is not None:
                    callback(reply)

    def publish_counters(self, counters: dict, signing_streams=()) -> None:
        """Publish the link's counters with this side's, and the signed streams heard.

        Parameters
        ----------
        counters : dict
            `GroundLink.counters`.
        signing_streams : tuple, optional
            `GroundLink.signing_streams`; the region is left as it is when empty.
        """
        counters = dict(counters, state_torn_reads=self.torn_reads,
                        requests_dropped=self.requests_dropped)
        write_crc_region(self._shm, COUNTERS_OFFSET, pack_counters(counters))
        if signing_streams:
            write_crc_region(self._shm, STREAMS_OFFSET, pack_streams(signing_streams))


def _normal_scheduling() -> None:
    """Leave the flight software's SCHED_FIFO (inherited across exec)."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass


def _keep_off_flight_cpus(flight_pid: int, everywhere: set[int]) -> None:
    """Run on the CPUs the flight software is not pinned to (all, if it is not
    pinned or has them all): its caches stay its own. Checked once a second,
    since ``[realtime].cpu_affinity`` is applied after this process starts."""
    try:
        flight = os.sched_getaffinity(flight_pid)
        target = (everywhere - flight) or everywhere
        if os.sched_getaffinity(0) != target:
            os.sched_setaffinity(0, target)
    except OSError:
        pass


def main(argv: list[str] | None = None) -> int:
    """The ground-link process (``python -m flightsw.ground.process``, started by `GroundPort`).

    Parameters
    ----------
    argv : list of str, optional
        ``--shm-fd``, ``--ctl-fd``, ``--settings`` (`GroundSettings` as JSON),
        ``--log-level``; default ``sys.argv[1:]``.

    Returns
    -------
    int
        0 when the flight software has gone, 2 if the link could not start
        (the start record says why).
    """
    p = argparse.ArgumentParser(description="The flight software's ground-link process "
                                            "(started by flightsw run; not for direct use).")
    p.add_argument("--shm-fd", type=int, required=True)
    p.add_argument("--ctl-fd", type=int, required=True)
    p.add_argument("--settings", help="GroundSettings as JSON; absent: the first record on --ctl-fd")
    p.add_argument("--log-level", type=int, default=logging.INFO)
    args = p.parse_args(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s flightsw ground-link %(levelname)s %(message)s")
    # A terminal's ^C or a service manager's SIGTERM reaches the whole group:
    # the flight software stops, closes its end, and this process ends cleanly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _normal_scheduling()
    flight_pid = os.getppid()
    everywhere = set(range(os.cpu_count() or 1))
    _keep_off_flight_cpus(flight_pid, everywhere)
    sock = socket.socket(fileno=args.ctl_fd)
    shm = mmap.mmap(args.shm_fd, SHM_SIZE)
    os.close(args.shm_fd)
    from flightsw.ground.link import GroundLink  # pymavlink: here only
    settings_json = args.settings
    if settings_json is None:  # started early: the import above overlapped the flight side's boot
        record = sock.recv(RECORD_MAX)
        if record[:1] != TAG_SETTINGS:
            return 0  # the flight software gave up before the link was needed
        settings_json = record[1:].decode()
    vehicle = RemoteVehicle(shm, sock)
    try:
        link = GroundLink(GroundSettings(**json.loads(settings_json)), vehicle)
    except Exception as exc:  # noqa: BLE001 - reported to the flight software, which raises it
        kind = FAILED_CONFIG if isinstance(exc, ConfigError) else FAILED_SYSTEM
        sock.send(TAG_FAILED + kind + str(exc).encode("utf-8", "replace")[:RECORD_MAX - 2])
        return 2
    udp = getattr(link.transport, "sock", None)
    sock.send(TAG_READY + json.dumps({"description": link.transport.description,
                                      "local_port": udp.getsockname()[1] if udp else None}).encode())
    sock.setblocking(False)
    period_ns = 1_000_000_000 // link.rate_hz
    next_ns = time.monotonic_ns()
    counters_due = 0
    affinity_due = link.rate_hz
    try:
        while True:
            # Woken by the flight side, by the ground port, or by the next tick.
            port = link.transport.fileno()  # -1 while a serial port is closed
            waiting: list[socket.socket | int] = [sock, port] if port >= 0 else [sock]
            now = time.monotonic_ns()
            ready, _, _ = select.select(waiting, [], [], max(next_ns - now, 0) / 1e9)
            if port in ready:
                link.drain()  # everything queued: a flood clears in milliseconds
            if sock in ready:
                if not vehicle.poll():
                    break
                link.send_texts(TEXTS_PER_WAKE)  # a mode change or refusal is told at once
            if time.monotonic_ns() < next_ns:
                link.transport.flush()  # with the answers to requests
                continue
            if not vehicle.poll():
                break
            link(None)
            link.transport.flush()
            counters_due -= 1
            if counters_due <= 0:
                counters_due = link.rate_hz // 10 or 1
                vehicle.publish_counters(link.counters(), link.signing_streams())
            affinity_due -= 1
            if affinity_due <= 0:
                affinity_due = link.rate_hz
                _keep_off_flight_cpus(flight_pid, everywhere)
            # No catch-up after a stall: the next tick is a period from now.
            next_ns = max(next_ns + period_ns, time.monotonic_ns())
    finally:
        vehicle.publish_counters(link.counters(), link.signing_streams())
        link.transport.close()  # the flight software logs the counters, with its own
    return 0


if __name__ == "__main__":
    sys.exit(main())
