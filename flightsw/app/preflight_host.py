"""``flightsw preflight``'s checks of the host: real-time permissions, CPUs, kernel, the log's disk.

``rt.sched_fifo`` and ``rt.memlock`` (capabilities and limits under the proc
root), ``cpu.governor``, ``kernel.preempt_rt`` and ``cpu.isolated`` (under the
sys root), and ``log.space`` (the flight log's directory). The module docstring
of `flightsw.app.preflight` says what each one judges.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from flightsw.app.preflight_result import FAIL, PASS, WARN, Check, read_stripped

__all__ = ["MEMLOCK_NEEDED_BYTES", "WARN_FREE_BYTES", "FAIL_FREE_BYTES", "check_realtime_permissions",
           "check_governor", "check_preempt_rt", "check_isolated_cpus", "check_log_space"]

#: What ``lock_memory`` needs in RLIMIT_MEMLOCK without CAP_IPC_LOCK: the flight
#: process locks about 44 MB with a cached design and 370 MB without (README).
MEMLOCK_NEEDED_BYTES = 512 * 1024 * 1024
WARN_FREE_BYTES = 200 * 1000 * 1000
FAIL_FREE_BYTES = 50 * 1000 * 1000
_CAP_IPC_LOCK_BIT = 14
_CAP_SYS_NICE_BIT = 23


# -- real-time permissions ------------------------------------------------------

def _cap_eff(proc_root: Path) -> int | None:
    for line in (read_stripped(Path(proc_root) / "self" / "status") or "").splitlines():
        if line.startswith("CapEff:"):
            try:
                return int(line.split()[1], 16)
            except (IndexError, ValueError):
                return None
    return None


def _soft_limit(proc_root: Path, label: str) -> float | None:
    """The soft limit of ``label`` in ``<proc>/self/limits``; inf for unlimited, None if absent."""
    for line in (read_stripped(Path(proc_root) / "self" / "limits") or "").splitlines():
        if line.startswith(label):
            fields = line[len(label):].split()
            if not fields:
                return None
            if fields[0] == "unlimited":
                return float("inf")
            try:
                return float(fields[0])
            except ValueError:
                return None
    return None


def check_realtime_permissions(proc_root: Path, sched_fifo_priority: int, lock_memory: bool) -> list[Check]:
    """Whether the config's SCHED_FIFO priority and memory locking are permitted.

    Parameters
    ----------
    proc_root : Path
        Where procfs is: ``self/status`` (CapEff) and ``self/limits`` are read.
    sched_fifo_priority : int
        ``[realtime].sched_fifo_priority`` (0: not requested).
    lock_memory : bool
        ``[realtime].lock_memory``.

    Returns
    -------
    list of Check
        ``rt.sched_fifo`` and ``rt.memlock``.
    """
    caps = _cap_eff(proc_root)
    checks = []
    if not sched_fifo_priority:
        checks.append(Check("rt.sched_fifo", PASS, "not requested ([realtime].sched_fifo_priority = 0)"))
    else:
        rtprio = _soft_limit(proc_root, "Max realtime priority")
        if caps is not None and caps >> _CAP_SYS_NICE_BIT & 1:
            checks.append(Check("rt.sched_fifo", PASS, f"SCHED_FIFO {sched_fifo_priority}: CAP_SYS_NICE"))
        elif rtprio is not None and rtprio >= sched_fifo_priority:
            checks.append(Check("rt.sched_fifo", PASS,
                                f"SCHED_FIFO {sched_fifo_priority}: RLIMIT_RTPRIO {rtprio:g}"))
        else:
            checks.append(Check(
                "rt.sched_fifo", WARN,
                f"SCHED_FIFO {sched_fifo_priority} not permitted: no CAP_SYS_NICE, RLIMIT_RTPRIO "
                f"{'unknown' if rtprio is None else f'{rtprio:g}'}",
                f"LimitRTPRIO={sched_fifo_priority} in the systemd unit, or "
                f"`<user> - rtprio {sched_fifo_priority}` in /etc/security/limits.d/flightsw.conf"))
    if not lock_memory:
        checks.append(Check("rt.memlock", PASS, "not requested ([realtime].lock_memory = false)"))
    else:
        memlock = _soft_limit(proc_root, "Max locked memory")
        if caps is not None and caps >> _CAP_IPC_LOCK_BIT & 1:
            checks.append(Check("rt.memlock", PASS, "mlockall: CAP_IPC_LOCK"))
        elif memlock is not None and memlock >= MEMLOCK_NEEDED_BYTES:
            checks.append(Check("rt.memlock", PASS, f"mlockall: RLIMIT_MEMLOCK {memlock:g} bytes"))
        else:
            limit = "unknown" if memlock is None else f"{memlock / 2**20:g} MiB"
            checks.append(Check(
                "rt.memlock", WARN,
                f"mlockall not permitted for the whole process: no CAP_IPC_LOCK, RLIMIT_MEMLOCK {limit} "
                f"(needs {MEMLOCK_NEEDED_BYTES // 2**20} MiB)",
                "LimitMEMLOCK=infinity in the systemd unit, or "
                "`<user> - memlock unlimited` in /etc/security/limits.d/flightsw.conf"))
    return checks


# -- kernel and CPUs ------------------------------------------------------------

def check_governor(sys_root: Path) -> Check:
    """Every CPU's cpufreq governor is ``performance``.

    Parameters
    ----------
    sys_root : Path
        Where sysfs is.

    Returns
    -------
    Check
        ``cpu.governor``.
    """
    cpu_dir = Path(sys_root) / "devices" / "system" / "cpu"
    governors = {}
    for path in sorted(cpu_dir.glob("cpu[0-9]*/cpufreq/scaling_governor")):
        governors[path.parent.parent.name] = read_stripped(path) or "?"
    if not governors:
        return Check("cpu.governor", WARN, "no cpufreq (VM?)",
                     "none if the clock is fixed; else enable the cpufreq driver")
    others = {cpu: g for cpu, g in governors.items() if g != "performance"}
    if others:
        listed = ", ".join(f"{cpu} {g}" for cpu, g in others.items())
        return Check("cpu.governor", WARN, f"not performance: {listed}",
                     "`echo performance | sudo tee /sys/devices/system/cpu/cpu*/cpufreq/scaling_governor`")
    return Check("cpu.governor", PASS, f"performance on {len(governors)} CPU(s)")


def check_preempt_rt(sys_root: Path, proc_root: Path) -> Check:
    """The kernel is PREEMPT_RT.

    Parameters
    ----------
    sys_root : Path
        Where sysfs is (``kernel/realtime``).
    proc_root : Path
        Where procfs is (``version``).

    Returns
    -------
    Check
        ``kernel.preempt_rt``.
    """
    version = read_stripped(Path(proc_root) / "version") or ""
    if read_stripped(Path(sys_root) / "kernel" / "realtime") == "1" or "PREEMPT_RT" in version:
        return Check("kernel.preempt_rt", PASS, "PREEMPT_RT kernel")
    preempt = next((w for w in version.split() if w.startswith("PREEMPT")), "no PREEMPT_RT")
    return Check("kernel.preempt_rt", WARN, f"not a PREEMPT_RT kernel ({preempt})",
                 "install a PREEMPT_RT kernel (e.g. Debian linux-image-rt-*)")


def _parse_cpulist(text: str) -> list[int]:
    cpus: list[int] = []
    for part in text.split(","):
        part = part.strip()
        if not part:
            continue
        low, _, high = part.partition("-")
        cpus.extend(range(int(low), int(high or low) + 1))
    return cpus


def check_isolated_cpus(sys_root: Path, cpu_affinity: list[int]) -> Check:
    """Isolated CPUs exist and ``[realtime].cpu_affinity`` lies within them.

    Parameters
    ----------
    sys_root : Path
        Where sysfs is (``devices/system/cpu/isolated``).
    cpu_affinity : list of int
        ``[realtime].cpu_affinity`` ([] = not pinned).

    Returns
    -------
    Check
        ``cpu.isolated``.
    """
    cpu_dir = Path(sys_root) / "devices" / "system" / "cpu"
    text = read_stripped(cpu_dir / "isolated") or ""
    try:
        isolated = _parse_cpulist(text)
    except ValueError:
        isolated = []
    present = sorted(int(p.name[3:]) for p in cpu_dir.glob("cpu[0-9]*"))
    last = present[-1] if present else 1
    absent = sorted(set(cpu_affinity) - set(present)) if present else []
    if absent:
        # apply_realtime refuses a CPU that does not exist: flightsw run would not start.
        return Check("cpu.isolated", FAIL, f"[realtime].cpu_affinity names CPU(s) {absent}; this machine has "
                                           f"{present[0]}..{last}", f"set [realtime].cpu_affinity = [{last}]")
    if not isolated:
        return Check("cpu.isolated", WARN, "no isolated CPUs",
                     f"add isolcpus={last} nohz_full={last} rcu_nocbs={last} to the kernel command line "
                     f"and set [realtime].cpu_affinity = [{last}]")
    outside = sorted(set(cpu_affinity) - set(isolated))
    if not cpu_affinity or outside:
        what = "not pinned" if not cpu_affinity else f"CPU(s) {outside} not isolated"
        return Check("cpu.isolated", WARN, f"isolated {text}; [realtime].cpu_affinity {list(cpu_affinity)}: {what}",
                     f"set [realtime].cpu_affinity = [{isolated[-1]}]")
    return Check("cpu.isolated", PASS, f"isolated {text}; the loop pinned to {list(cpu_affinity)}")


# -- the log directory --------------------------------------------------------

def check_log_space(directory: Path, warn_bytes: int = WARN_FREE_BYTES, fail_bytes: int = FAIL_FREE_BYTES) -> Check:
    """The flight log's directory is writable and has room.

    Parameters
    ----------
    directory : Path
        Where the flight log goes.
    warn_bytes, fail_bytes : int
        Free space below which the check WARNs, FAILs.

    Returns
    -------
    Check
        ``log.space``.
    """
    directory = Path(directory)
    if not directory.is_dir():
        return Check("log.space", FAIL, f"{directory} does not exist", f"`mkdir -p {directory}`")
    try:
        # A real file: os.access says yes to root on a read-only mount or in /proc.
        with tempfile.TemporaryFile(dir=directory, prefix=".preflight-"):
            pass
    except OSError as exc:
        return Check("log.space", FAIL, f"{directory} is not writable: {exc.strerror}",
                     f"make {directory} writable for the flight software's user, or set [log].path")
    st = os.statvfs(directory)
    free = st.f_bavail * st.f_frsize
    found = f"{directory}: {free / 1e6:.0f} MB free"
    if free < fail_bytes:
        return Check("log.space", FAIL, f"{found}, below {fail_bytes / 1e6:g} MB",
                     "free space there (old flight logs), or set [log].path elsewhere")
    if free < warn_bytes:
        return Check("log.space", WARN, f"{found}, below {warn_bytes / 1e6:g} MB",
                     "free space there (old flight logs), or set [log].path elsewhere")
    return Check("log.space", PASS, found)
