"""The timing suite's child processes: start, wait for their first records, finish, kill.

Each child runs in its own process group, so that a kill reaches everything
it started (``hil run``'s simulator and flight software) and a run that failed
half-way leaves no orphan at SCHED_FIFO.
"""

from __future__ import annotations

import os
import signal
import subprocess
import time
from pathlib import Path

from flightsw.app.flight_log import read_flight_log
from flightsw.base.errors import EXIT_CANNOT_START, FlightSwError

__all__ = ["SuiteError", "start", "kill", "finish", "wait_for_records", "first_release_ns", "wait_for_files",
           "sleep_until"]


class SuiteError(FlightSwError):
    """A measurement could not run (exit status 3)."""

    exit_status = EXIT_CANNOT_START
    label = "cannot run"


def start(cmd: list[str], stdout_path: Path, stderr_path: Path) -> subprocess.Popen:
    """Start ``cmd`` in its own process group, its output to two files.

    Parameters
    ----------
    cmd : list of str
    stdout_path, stderr_path : Path
        Get its standard output and error.

    Returns
    -------
    subprocess.Popen
    """
    with open(stdout_path, "w") as out, open(stderr_path, "w") as err:
        return subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=out, stderr=err, start_new_session=True)


def kill(proc: subprocess.Popen) -> None:
    """SIGKILL a child's whole process group and reap it.

    Parameters
    ----------
    proc : subprocess.Popen
        A child `start` started.
    """
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def finish(proc: subprocess.Popen, name: str, timeout_s: float, errors: list[str], ok=(0,)) -> int | None:
    """Wait for a child to end (killed after ``timeout_s``); a status not in ``ok`` is an error.

    Parameters
    ----------
    proc : subprocess.Popen
    name : str
        Its name in the error messages.
    timeout_s : float
    errors : list of str
        Gets what went wrong.
    ok : tuple of int
        The exit statuses that are no error.

    Returns
    -------
    int or None
        Its exit status; None when it had to be killed.
    """
    try:
        code = proc.wait(timeout_s)
    except subprocess.TimeoutExpired:
        kill(proc)
        errors.append(f"{name} did not end within {timeout_s:.0f} s: killed")
        return None
    if code not in ok:
        errors.append(f"{name} exited with status {code}")
    return code


def wait_for_records(path: Path, procs: dict[str, subprocess.Popen], timeout_s: float,
                     fresh: bool = False) -> float:
    """CLOCK_MONOTONIC when the flight log at ``path`` has its first record.

    Parameters
    ----------
    path : Path
        The flight log a starting flight writes.
    procs : dict
        Name -> the children started so far: one that ends before the record is a `SuiteError`.
    timeout_s : float
    fresh : bool
        Wait for the first record of a cycle with a new gyro sample instead (a gyro clock
        releases on its watchdog before that).

    Returns
    -------
    float
        ``time.monotonic()`` when the record was seen.

    Raises
    ------
    SuiteError
        A child ended first, or no such record came within ``timeout_s``.
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:  # a log being written: no header yet, or a partial one (not a flight log yet)
            _, cols = read_flight_log(path)
            sample_fresh = cols["sample_fresh"]  # one per complete record
            if sample_fresh.size and (not fresh or sample_fresh.any()):
                return time.monotonic()
        except (OSError, ValueError, KeyError):
            pass
        for name, proc in procs.items():
            if proc.poll() is not None:
                raise SuiteError(f"{name} exited with status {proc.returncode} before {path.name} had a record")
        time.sleep(0.05)
    raise SuiteError(f"no record in {path} within {timeout_s:.0f} s")


def first_release_ns(path: Path) -> int:
    """``release_ns`` of a flight log's first record.

    Parameters
    ----------
    path : Path
        A flight log with at least one record (`wait_for_records`).

    Returns
    -------
    int
        CLOCK_MONOTONIC ns of its first cycle's release.
    """
    _, cols = read_flight_log(path)
    return int(cols["release_ns"][0])


def wait_for_files(paths: list[Path], proc: subprocess.Popen, timeout_s: float) -> None:
    """Until every file in ``paths`` exists, or ``proc`` ended (then its status tells), or the timeout.

    Parameters
    ----------
    paths : list of Path
    proc : subprocess.Popen
        The child that writes them.
    timeout_s : float
    """
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and proc.poll() is None and not all(p.is_file() for p in paths):
        time.sleep(0.02)


def sleep_until(t_s: float) -> None:
    """Sleep until ``time.monotonic()`` reaches ``t_s`` (no sleep if it has).

    Parameters
    ----------
    t_s : float
        CLOCK_MONOTONIC, s.
    """
    delay = t_s - time.monotonic()
    if delay > 0:
        time.sleep(delay)
