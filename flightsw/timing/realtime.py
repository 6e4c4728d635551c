"""Best-effort real-time setup of the flight-software process (Linux).

`apply_realtime` asks the kernel for what a hard 10 ms loop wants -- a
SCHED_FIFO priority, a fixed CPU set, all memory locked -- and reports what it
got. A refusal (no CAP_SYS_NICE, a container, a laptop) is not an error: the
same flight software must start in SIL on a developer machine, so it says so
in plain words, logs it and carries on.
"""

from __future__ import annotations

import ctypes
import logging
import os

__all__ = ["apply_realtime"]

_log = logging.getLogger(__name__)

# <sys/mman.h> values on Linux x86, ARM and RISC-V (the likely flight computers).
_MCL_CURRENT = 1
_MCL_FUTURE = 2

# getattr on the os module: the policies a platform has (optional features, not an interface of ours).
_POLICY_NAMES = {
    getattr(os, name): name
    for name in ("SCHED_OTHER", "SCHED_FIFO", "SCHED_RR", "SCHED_BATCH", "SCHED_IDLE")
    if hasattr(os, name)
}


def _policy_name() -> str:
    try:
        policy = os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0)  # Linux only: optional
        return _POLICY_NAMES.get(policy, "unknown policy")
    except (AttributeError, OSError):
        return "unknown policy"


def _mlockall(flags: int) -> None:
    """mlockall(2) through libc; raises OSError with the kernel's errno."""
    # The process's own symbols hold libc's. Not ctypes.util.find_library: it runs
    # ldconfig (and gcc) as child processes, seconds of them on a loaded machine.
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.mlockall(ctypes.c_int(flags)) != 0:
        errno = ctypes.get_errno()
        raise OSError(errno, os.strerror(errno))


def _validate(sched_fifo_priority, cpu_affinity, lock_memory) -> None:
    if sched_fifo_priority is not None:
        if isinstance(sched_fifo_priority, bool) or not isinstance(sched_fifo_priority, int):
            raise TypeError(f"sched_fifo_priority must be an int or None, got {sched_fifo_priority!r}")
        if not 1 <= sched_fifo_priority <= 99:
            raise ValueError(f"sched_fifo_priority must be in 1..99, got {sched_fifo_priority}")
    if cpu_affinity is not None:
        cpus = list(cpu_affinity)
        if not cpus:
            raise ValueError("cpu_affinity must name at least one CPU (or be None)")
        cpu_count = os.cpu_count() or 1
        for cpu in cpus:
            if isinstance(cpu, bool) or not isinstance(cpu, int):
                raise TypeError(f"cpu_affinity entries must be ints, got {cpu!r}")
            if not 0 <= cpu < cpu_count:
                raise ValueError(f"CPU {cpu} does not exist: this machine has CPUs 0..{cpu_count - 1}")
    if not isinstance(lock_memory, bool):
        raise TypeError(f"lock_memory must be a bool, got {lock_memory!r}")


def apply_realtime(sched_fifo_priority: int | None, cpu_affinity: list[int] | None,
                   lock_memory: bool) -> list[str]:
    """Apply each real-time setting where permitted and say what happened.

    Parameters
    ----------
    sched_fifo_priority : int or None
        SCHED_FIFO priority 1..99 for the calling thread (Linux applies the
        policy per thread: call it from the thread that runs the executive,
        before starting other threads if they should inherit it). None keeps
        the current policy.
    cpu_affinity : list of int or None
        CPUs the calling thread may run on, e.g. ``[1]`` to keep the control
        loop off CPU 0 where interrupts usually land. None keeps the current set.
    lock_memory : bool
        ``mlockall(MCL_CURRENT | MCL_FUTURE)`` so the loop never takes a page
        fault on memory that was swapped out or not yet touched.

    Returns
    -------
    list of str
        One line per setting (scheduling, affinity, memory), saying what was
        applied, not requested, or refused and why (also logged: info for
        applied or not requested, warning for refused).

    Raises
    ------
    TypeError, ValueError
        For invalid arguments (priority outside 1..99, a CPU that does not
        exist). A refusal by the kernel never raises.
    """
    _validate(sched_fifo_priority, cpu_affinity, lock_memory)
    lines: list[tuple[bool, str]] = []

    if sched_fifo_priority is not None:
        try:
            # RESET_ON_FORK: a process this one starts (the ground-link
            # process) begins at SCHED_OTHER, so it can never starve the
            # loop while it imports, whatever CPU it shares with it.
            os.sched_setscheduler(0, os.SCHED_FIFO | getattr(os, "SCHED_RESET_ON_FORK", 0),
                                  os.sched_param(sched_fifo_priority))
            lines.append((True, f"SCHED_FIFO {sched_fifo_priority} applied"))
        except AttributeError:
            lines.append((False, f"SCHED_FIFO {sched_fifo_priority} not supported on this platform"))
        except OSError as exc:
            lines.append((False, f"SCHED_FIFO {sched_fifo_priority} refused: {exc}; running {_policy_name()} "
                                 "(needs CAP_SYS_NICE or `ulimit -r` >= priority)"))
    else:
        lines.append((True, f"SCHED_FIFO not requested; running {_policy_name()}"))

    if cpu_affinity is not None:
        cpus = sorted(set(cpu_affinity))
        try:
            os.sched_setaffinity(0, cpus)
            lines.append((True, f"CPU affinity {cpus} applied"))
        except AttributeError:
            lines.append((False, f"CPU affinity {cpus} not supported on this platform"))
        except OSError as exc:
            try:
                current: list[int] | str = sorted(os.sched_getaffinity(0))
            except OSError:
                current = "unknown"
            lines.append((False, f"CPU affinity {cpus} refused: {exc}; running on CPUs {current}"))
    else:
        lines.append((True, "CPU affinity not requested"))

    if lock_memory:
        try:
            _mlockall(_MCL_CURRENT | _MCL_FUTURE)
            lines.append((True, "mlockall(MCL_CURRENT|MCL_FUTURE) applied"))
        except (OSError, AttributeError) as exc:
            lines.append((False, f"mlockall(MCL_CURRENT|MCL_FUTURE) refused: {exc}; memory may be paged "
                                 "(needs CAP_IPC_LOCK or a large enough `ulimit -l`)"))
    else:
        lines.append((True, "memory locking not requested"))

    for applied, line in lines:
        (_log.info if applied else _log.warning)("realtime: %s", line)
    return [line for _, line in lines]
