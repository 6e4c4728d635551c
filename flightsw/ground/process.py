"""The ground-link process (``[mavlink].process = "separate"``): how it is started, and what it runs.

`spawn_process` (and `EarlyGroundProcess`, started at the very beginning of
boot) create the shared memory, the socket pair and the process
(``python -m flightsw.ground.process``); the flight software's end of them is
`flightsw.ground.port.GroundPort`, the telemetry group's task.

The ground-link process (`main`) runs :class:`flightsw.ground.link.GroundLink`
at ``link_rate_hz`` on `RemoteVehicle`, and drains the ground port each time
it is readable (`GroundLink.drain`), at normal priority (the flight
software's SCHED_FIFO carries SCHED_RESET_ON_FORK, and `main` drops it too),
on the CPUs the flight software is not pinned to. It sends no telemetry while
the snapshot stands still for ``STATE_STALE_S`` (the flight software hangs).
It ends when the flight software closes its end of the socket pair, dies, or
is killed; SIGINT and SIGTERM, which a terminal or a service manager sends to
the whole group, it leaves to the flight software. The flight software
restarts it if it dies (`GroundPort.check`). Layout and records:
:mod:`flightsw.ground.wire`.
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

from flightsw.base.errors import ConfigError
from flightsw.base.events import EventReporter
from flightsw.ground import events as ev
from flightsw.ground.vehicle import GroundSettings
from flightsw.ground.wire import (
    COUNTERS_OFFSET,
    FAILED_CONFIG,
    FAILED_SYSTEM,
    RECORD_MAX,
    REPLY_SIZE,
    SHM_SIZE,
    STATE_OFFSET,
    STATE_SIZE,
    STREAMS_OFFSET,
    TAG_EVENT,
    TAG_FAILED,
    TAG_READY,
    TAG_REPLY,
    TAG_SETTINGS,
    pack_counters,
    pack_request,
    pack_streams,
    read_crc_region,
    unpack_event,
    unpack_reply,
    unpack_state,
    write_crc_region,
    write_request_count,
)

_log = logging.getLogger("flightsw.ground.link")

STOP_TIMEOUT_S = 2.0
MAX_WAITING = 64           # requests the ground side waits for a reply to
STATE_STALE_S = 1.0        # no new snapshot this long: the flight software is not responding
TEXTS_PER_WAKE = 4         # STATUSTEXT chunks the ground side sends as soon as events arrive
_U32_MASK = 0xFFFFFFFF


# ------------------------------------------------------------ flight side
def spawn_process(settings_json: str | None, publish: Callable[[mmap.mmap], None] | None = None
                  ) -> tuple[mmap.mmap, socket.socket, subprocess.Popen[bytes]]:
    """Shared memory, a socket pair and a ground-link process on them; returns at once.

    Parameters
    ----------
    settings_json : str or None
        The link's settings; None: the process imports the link's modules, then waits
        for a TAG_SETTINGS record (`EarlyGroundProcess`).
    publish : callable, optional
        ``publish(shm)`` writes the first state into the shared memory before the process starts.

    Returns
    -------
    tuple
        ``(shm, socket, process)``: the flight side's ends.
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


def stop_process(proc: subprocess.Popen[bytes]) -> None:
    """Wait for a ground-link process whose socket was closed to end; kill it past `STOP_TIMEOUT_S`.

    Parameters
    ----------
    proc : subprocess.Popen
        The process (its end of the socket pair closed already: it sees end of file and stops).
    """
    if proc.poll() is not None:
        return
    try:
        proc.wait(timeout=STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


class EarlyGroundProcess:
    """A ground-link process started at the very beginning of boot, before its settings are final.

    Its interpreter start and pymavlink import (~0.3 s here) then overlap the
    flight software's own start-up instead of following it; `GroundPort` takes
    it over (``early=``). Closed unused (boot failed first), it sees its
    socket close and exits.
    """

    def __init__(self) -> None:
        self._parts: tuple[mmap.mmap, socket.socket, subprocess.Popen[bytes]] | None = spawn_process(None)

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
        stop_process(proc)
        shm.close()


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
        # This side's own texts (a stale snapshot) join the flight side's in the same queue.
        self.events = EventReporter(_log, clock_ns)
        self.events.queue = self._events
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
            if stale:
                self.events.emit(ev.FLIGHT_STALLED, stale_s=self._stale_ns / 1e9)
            else:
                self.events.emit(ev.FLIGHT_RESPONDING)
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


def _arguments(argv: list[str] | None) -> argparse.Namespace:
    """The command line `GroundPort` gives the process (`main`)."""
    p = argparse.ArgumentParser(description="The flight software's ground-link process "
                                            "(started by flightsw run; not for direct use).")
    p.add_argument("--shm-fd", type=int, required=True)
    p.add_argument("--ctl-fd", type=int, required=True)
    p.add_argument("--settings", help="GroundSettings as JSON; absent: the first record on --ctl-fd")
    p.add_argument("--log-level", type=int, default=logging.INFO)
    return p.parse_args(argv)


def _open_link(settings_json: str | None, sock: socket.socket, vehicle: RemoteVehicle):
    """The `GroundLink`, its start told to the flight side (READY, or FAILED and why); None if it did not start."""
    from flightsw.ground.link import GroundLink  # pymavlink: here only
    if settings_json is None:  # started early: the import above overlapped the flight side's boot
        record = sock.recv(RECORD_MAX)
        if record[:1] != TAG_SETTINGS:
            return None  # the flight software gave up before the link was needed
        settings_json = record[1:].decode()
    try:
        link = GroundLink(GroundSettings(**json.loads(settings_json)), vehicle)
    except Exception as exc:  # noqa: BLE001 - reported to the flight software, which raises it
        kind = FAILED_CONFIG if isinstance(exc, ConfigError) else FAILED_SYSTEM
        sock.send(TAG_FAILED + kind + str(exc).encode("utf-8", "replace")[:RECORD_MAX - 2])
        raise _NotStarted from None
    port = link.transport.local_port
    sock.send(TAG_READY + json.dumps({"description": link.transport.description,
                                      "local_port": port}).encode())
    return link


class _NotStarted(Exception):
    """The link could not start (the FAILED record told the flight side why)."""


def _run(link, vehicle: RemoteVehicle, sock: socket.socket, flight_pid: int) -> None:
    """Serve the port and the flight side until the flight software goes; the counters published at the end."""
    everywhere = set(range(os.cpu_count() or 1))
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
    args = _arguments(argv)
    logging.basicConfig(level=args.log_level, stream=sys.stderr,
                        format="%(asctime)s flightsw ground-link %(levelname)s %(message)s")
    # A terminal's ^C or a service manager's SIGTERM reaches the whole group:
    # the flight software stops, closes its end, and this process ends cleanly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _normal_scheduling()
    flight_pid = os.getppid()
    _keep_off_flight_cpus(flight_pid, set(range(os.cpu_count() or 1)))
    sock = socket.socket(fileno=args.ctl_fd)
    shm = mmap.mmap(args.shm_fd, SHM_SIZE)
    os.close(args.shm_fd)
    vehicle = RemoteVehicle(shm, sock)
    try:
        link = _open_link(args.settings, sock, vehicle)
    except _NotStarted:
        return 2
    if link is None:
        return 0
    sock.setblocking(False)
    _run(link, vehicle, sock, flight_pid)
    return 0


if __name__ == "__main__":
    sys.exit(main())
