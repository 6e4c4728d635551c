"""The processes and bus resources one ``hil run`` starts, watches and stops.

:class:`SimProgress` reads the simulator's progress lines (``--progress-fd``)
and shows one progress line; :func:`stop_process`, :func:`wait_process` and
:func:`wait_ready` end or wait for a child, counting what went wrong in the
run's error list; :class:`BusRecorder` is python-can's logger on the run's bus
(``--record-bus``); :func:`start_netns_relay` and :func:`stop_netns_relay` are
the namespace's side of the ground-link relay (:mod:`hil.ground_relay`).
"""

from __future__ import annotations

import json
import math
import os
import select
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import FlightSwError
from flightsw.base.schema import ConfigError
from hil.run_bus import BusChoice, is_udp_url
from hil.run_commands import RunPaths

__all__ = ["ChildStartError", "SimProgress", "stop_process", "wait_process", "wait_ready", "last_line", "BusRecorder",
           "host_relay_waiting", "start_netns_relay", "stop_netns_relay"]


class ChildStartError(FlightSwError, OSError):
    """A child of the run (``hil inject``) or its bus log did not start: the run cannot start."""


class SimProgress:
    """Reads the simulator's progress lines; prints one progress line on stderr.

    Parameters
    ----------
    read_fd : int
        The progress pipe's read end (owned from now on: closed at its end of file).
    label : str
        The scenario's name, for the line.
    show : bool
        Print the line (``--no-progress``: not).

    Attributes
    ----------
    sim_time_s, duration_s : float
        The simulator's last report (``duration_s`` NaN until one came).
    ended : threading.Event
        Set when the simulator says its flight is over, or its pipe closes.
    """

    def __init__(self, read_fd: int, label: str, show: bool) -> None:
        self.sim_time_s = 0.0
        self.duration_s = math.nan
        self.ended = threading.Event()
        self._label = label
        self._show = show
        self._tty = sys.stderr.isatty()
        self._started = time.monotonic()
        self._last_print = 0.0
        self._last_quarter = -1
        self._thread = threading.Thread(target=self._read, args=(read_fd,), daemon=True)
        self._thread.start()

    def _read(self, fd: int) -> None:
        with os.fdopen(fd, "r") as stream:
            for line in stream:
                parts = line.split()
                if parts and parts[0] == "end":
                    self.ended.set()
                    continue
                try:
                    self.sim_time_s = float(parts[0])
                    self.duration_s = float(parts[1])
                except (IndexError, ValueError):
                    continue
        self.ended.set()

    def show(self, final: bool = False) -> None:
        """Print the progress line: on a tty at most every 0.2 s, else at each quarter of the flight.

        Parameters
        ----------
        final : bool, optional
            The last one (always printed, ending the line).
        """
        if not self._show or self.duration_s != self.duration_s:  # nothing heard yet
            return
        wall = time.monotonic() - self._started
        d = self.duration_s
        text = (f"hil run {self._label}: t = {self.sim_time_s:6.1f}/{d:.1f} s simulated, "
                f"{wall:5.1f} s wall")
        if self._tty:
            if final or wall - self._last_print >= 0.2:
                self._last_print = wall
                print("\r" + text, end="\n" if final else "", file=sys.stderr, flush=True)
            return
        quarter = int(4 * self.sim_time_s / d) if d == d and d > 0 else 0
        if quarter > self._last_quarter or final:
            self._last_quarter = quarter
            print(text, file=sys.stderr, flush=True)


def stop_process(proc: subprocess.Popen | None, timeout_s: float, name: str, errors: list[str]) -> int | None:
    """SIGTERM, wait, SIGKILL if needed.

    Parameters
    ----------
    proc : subprocess.Popen or None
        The child (None: nothing to stop).
    timeout_s : float
        How long it may take after SIGTERM.
    name : str
        Its name in an error.
    errors : list of str
        Gets an error when it had to be killed.

    Returns
    -------
    int or None
        Its exit status (None without a process).
    """
    if proc is None:
        return None
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            errors.append(f"{name} did not stop within {timeout_s:g} s of SIGTERM; killed")
            proc.kill()
            proc.wait()
    return proc.returncode


def wait_process(proc: subprocess.Popen, timeout_s: float, name: str, errors: list[str]) -> int | None:
    """Wait for a child to end by itself; stop it (`stop_process`) when it does not in time.

    Parameters
    ----------
    proc : subprocess.Popen
        The child.
    timeout_s : float
        How long to wait.
    name : str
        Its name in an error.
    errors : list of str
        Gets an error when it had to be killed.

    Returns
    -------
    int or None
        Its exit status.
    """
    try:
        return proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        return stop_process(proc, 10.0, name, errors)


def wait_ready(proc: subprocess.Popen, timeout_s: float, name: str, stderr_path: Path) -> None:
    """Wait for a child's "ready" line on its stdout.

    Parameters
    ----------
    proc : subprocess.Popen
        The child, its stdout a pipe.
    timeout_s : float
        How long it may take.
    name : str
        Its name in the error.
    stderr_path : Path
        Its stderr log, whose last line the error quotes.

    Raises
    ------
    ChildStartError
        No "ready" line in time (the child is killed): the run cannot start.
    """
    assert proc.stdout is not None
    ready, _, _ = select.select([proc.stdout], [], [], timeout_s)
    line = proc.stdout.readline() if ready else b""
    if line.strip() != b"ready":
        proc.kill()
        proc.wait()
        raise ChildStartError(f"{name} did not start within {timeout_s:g} s (see {stderr_path}): "
                      + last_line(stderr_path))


def last_line(path: Path) -> str:
    """The last non-blank line of a log file.

    Parameters
    ----------
    path : Path
        The file.

    Returns
    -------
    str
        '' when the file is empty or cannot be read.
    """
    try:
        lines = [ln for ln in Path(path).read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return lines[-1] if lines else ""


class BusRecorder:
    """python-can's logger on the run's bus (``--record-bus``), from its start to :meth:`stop`.

    Parameters
    ----------
    bus : BusChoice
        The run's bus (a connection of its own is opened on it).
    path : str
        The log file; its suffix picks the format (.asc, .blf, ...).

    Raises
    ------
    ConfigError
        python-can has no writer for the suffix.
    ChildStartError
        The file cannot be written (nothing is left open).
    BusUnavailableError
        The bus cannot be opened.
    """

    def __init__(self, bus: BusChoice, path: str) -> None:
        import can

        from flightsw.devices.can_bus import open_bus

        kwargs = {"port": bus.port} if bus.port and bus.interface == "udp_multicast" else {}
        self._bus = open_bus(bus.interface, bus.channel, **kwargs)
        try:
            logger = can.Logger(path)
        except ValueError as exc:  # a suffix python-can cannot write
            self._bus.shutdown()
            raise ConfigError(f"--record-bus {path}: {exc}") from None
        except OSError as exc:
            self._bus.shutdown()
            raise ChildStartError(f"--record-bus {path}: cannot write the bus log: {exc.strerror or exc}") from exc
        self._notifier = can.Notifier(self._bus, [logger], timeout=0.1)

    def stop(self) -> None:
        """Stop recording: the notifier (and with it the logger, which closes its file), then the bus."""
        try:
            self._notifier.stop()  # stops the logger too (python-can stops every listener)
        finally:
            self._bus.shutdown()


def host_relay_waiting() -> bool:
    """Whether this ``hil run`` was re-executed behind a host-side ground-link relay.

    Returns
    -------
    bool
        True when `hil.ground_relay.RELAY_DIR_ENV` names an existing directory.
    """
    from hil.ground_relay import RELAY_DIR_ENV
    directory = os.environ.get(RELAY_DIR_ENV)
    return bool(directory) and Path(directory).is_dir()


def start_netns_relay(ground_url: str, paths: RunPaths) -> tuple[subprocess.Popen, int, str] | None:
    """The namespace's side of the ground-link relay, when the host side is waiting for it.

    Parameters
    ----------
    ground_url : str
        ``--mavlink`` (only a UDP URL is relayed).
    paths : RunPaths
        Its counts go to ``paths.ground_relay``.

    Returns
    -------
    (process, stop_write_fd, flight_url) or None : tuple
        See `hil.ground_relay.start_netns_side`; None when there is nothing to relay to.

    Raises
    ------
    OSError
        It could not start.
    """
    from hil.ground_relay import RELAY_DIR_ENV, start_netns_side
    if not is_udp_url(ground_url) or not host_relay_waiting():
        return None
    return start_netns_side(os.environ[RELAY_DIR_ENV], paths.ground_relay)


def stop_netns_relay(relay: tuple[subprocess.Popen, int, str], paths: RunPaths,
                     errors: list[str]) -> dict[str, Any] | None:
    """Close its stop pipe, wait for it, and read its counts.

    Parameters
    ----------
    relay : tuple
        What `start_netns_relay` returned.
    paths : RunPaths
        Where it wrote its counts.
    errors : list of str
        Gets an error when it had to be killed.

    Returns
    -------
    dict or None
        Its counts (see `hil.ground_relay.relay`), None when it wrote none.
    """
    proc, stop_write, _ = relay
    os.close(stop_write)
    try:
        proc.wait(10.0)
    except subprocess.TimeoutExpired:
        errors.append("the ground-link relay did not stop within 10 s; killed")
        proc.kill()
        proc.wait()
    try:
        return json.loads(paths.ground_relay.read_text())
    except (OSError, ValueError):
        return None
