"""``flightsw preflight``: go/no-go checks of the target before a flight.

Each check is a function returning one `Check` (or a list of them): a name,
``PASS`` / ``WARN`` / ``FAIL``, what was found, and the fix in one line.
``flightsw preflight`` exits 0 only when nothing FAILs (a WARN is a go).
The checks read the machine through a *sys root* and a *proc root*
(``/sys`` and ``/proc`` on the target) so that the tests can hand them a
prepared tree; nothing here writes to either.

Checks
------
``config``
    `flightsw.app.config.load_flight` accepts the flight config (the
    ConfigError, which names the key, otherwise).
``design``
    The controller of ``[control].law`` can be designed: from the design cache
    ("cached"), else in a designer process (then stored in the cache); an
    infeasible design FAILs.
``can.interface``
    socketcan: ``<sys>/class/net/<channel>`` exists, is ARPHRD_CAN (type 280),
    is up, not bus-off (FAIL), not error-passive or error-warning (WARN), at
    the bit rate of ``[bus].bitrate`` (else the ICD's 1 Mbit/s; a different one
    FAILs). On the real ``/sys`` the controller state, error counters and bit
    rate come from ``ip -details -json link show <channel>``; a ``vcan``
    interface is "virtual CAN" with no bit rate. udp_multicast and virtual are
    a WARN "simulation bus"; other python-can interfaces are not inspected
    (WARN), the node check below still tells whether the bus works.
``can.heard.*``
    GYRO_PITCH_RATE (0x100), FIN_POS (0x102) and NODE_STATUS of the gyro
    (0x702) and the fin servos (0x703) received within ``--listen-s`` on the
    bus opened read-only (nothing is ever sent); each one not heard FAILs.
    Skipped (WARN) when ``can.interface`` FAILed.
``rt.sched_fifo``, ``rt.memlock``
    ``[realtime].sched_fifo_priority`` is permitted (CAP_SYS_NICE, bit 23 of
    CapEff in ``<proc>/self/status``, or the soft ``Max realtime priority`` of
    ``<proc>/self/limits`` at least the priority), ``lock_memory`` too
    (CAP_IPC_LOCK, bit 14, or ``Max locked memory`` unlimited or at least
    `MEMLOCK_NEEDED_BYTES`); WARN otherwise, with the systemd and limits.d fix.
``cpu.governor``
    Every ``<sys>/devices/system/cpu/cpu*/cpufreq/scaling_governor`` is
    ``performance``; WARN otherwise, WARN "no cpufreq (VM?)" when absent.
``kernel.preempt_rt``
    ``<sys>/kernel/realtime`` is 1 or ``<proc>/version`` says PREEMPT_RT; else WARN.
``cpu.isolated``
    ``<sys>/devices/system/cpu/isolated`` is not empty (else WARN: isolcpus=
    and nohz_full= on the kernel command line) and ``[realtime].cpu_affinity``
    lies within it (else WARN); a CPU in it that the machine lacks FAILs
    (``flightsw run`` would refuse it).
``log.space``
    The flight log's directory exists and a file can be created in it (else
    FAIL), with at least `FAIL_FREE_BYTES` (FAIL) and `WARN_FREE_BYTES` (WARN)
    free for an unprivileged writer.
``timing.jitter``
    The project's own `Executive` on the `WallClock` with one trivial task, and
    beside it the bare absolute-deadline sleep loop of
    `flightsw.timing.sleep_floor`, one after the other, each for half of
    ``--jitter-s``, at the config's SCHED_FIFO priority and CPUs where permitted
    (`flightsw.timing.realtime.apply_realtime`; the policy and affinity are put
    back afterwards). Reported: median, p99 and max period error of each and
    the executive's p99 over the bare loop's. WARN when the executive's p99
    exceeds `JITTER_WARN_FRACTION` (10 %) of the period, FAIL above
    `JITTER_FAIL_FRACTION` (50 %). The detail ends with the command of the full
    timing qualification on the target, ``hil timing --target --config F``
    (the same bare loop, `flightsw.timing.sleep_floor`, beside the flight
    software as configured, judged by the criteria CI uses).

Prepared trees
--------------
Besides the kernel's own files (``class/net/<ch>/type``, ``operstate``,
``flags``; ``kernel/realtime``; ``devices/system/cpu/...``; ``self/status``,
``self/limits``, ``version`` under the proc root), a sys root other than the
real ``/sys`` may hold these files of our own in ``class/net/<ch>/`` in place
of what ``ip -details`` reports on a real interface:

- ``can_state``: ``ERROR-ACTIVE``, ``ERROR-WARNING``, ``ERROR-PASSIVE``,
  ``BUS-OFF`` or ``STOPPED`` (as ``ip`` prints them);
- ``bitrate``: the bit rate in bit/s;
- ``berr_counter``: the transmit and receive error counters, ``"tx rx"``;
- ``kind``: ``can`` or ``vcan`` (default: ``vcan`` when the name starts so).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

__all__ = ["Check", "PASS", "WARN", "FAIL", "ICD_BITRATE", "MEMLOCK_NEEDED_BYTES", "WARN_FREE_BYTES",
           "FAIL_FREE_BYTES", "JITTER_WARN_FRACTION", "JITTER_FAIL_FRACTION", "check_config", "check_design",
           "ip_link_details", "check_can_interface", "check_nodes_heard", "check_realtime_permissions",
           "check_governor", "check_preempt_rt", "check_isolated_cpus", "check_log_space", "judge_jitter",
           "qualification_hint",
           "check_jitter", "exit_status", "format_table", "to_json", "add_preflight_arguments", "run_checks",
           "preflight_from_args"]

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"

#: icd.md: classic CAN at a nominal 1 Mbit/s.
ICD_BITRATE = 1_000_000
#: ARPHRD_CAN, <sys>/class/net/<ch>/type of a CAN (and vcan) interface.
ARPHRD_CAN = 280
_IFF_UP = 0x1
#: What ``lock_memory`` needs in RLIMIT_MEMLOCK without CAP_IPC_LOCK: the flight
#: process locks about 44 MB with a cached design and 370 MB without (README).
MEMLOCK_NEEDED_BYTES = 512 * 1024 * 1024
WARN_FREE_BYTES = 200 * 1000 * 1000
FAIL_FREE_BYTES = 50 * 1000 * 1000
#: The executive's p99 period error over the period above which timing WARNs / FAILs.
JITTER_WARN_FRACTION = 0.10
JITTER_FAIL_FRACTION = 0.50
_CAP_IPC_LOCK_BIT = 14
_CAP_SYS_NICE_BIT = 23


@dataclass(frozen=True)
class Check:
    """The outcome of one check.

    Attributes
    ----------
    name : str
        Dotted name, e.g. ``can.interface``.
    status : str
        `PASS`, `WARN` or `FAIL`.
    detail : str
        What was found.
    fix : str
        What to do about a WARN or FAIL, one line ("" on a PASS).
    """

    name: str
    status: str
    detail: str
    fix: str = ""


def _read(path: Path) -> str | None:
    try:
        return path.read_text().strip()
    except OSError:
        return None


# -- config and design --------------------------------------------------------

def check_config(path: str | None, overrides: dict[str, Any] | None = None) -> tuple[Check, Any]:
    """Load and validate the flight config.

    Parameters
    ----------
    path : str or None
        The flight config; None: the shipped one.
    overrides : dict, optional
        ``--set`` tables (an ``airframe_overrides`` table goes to the airframe).

    Returns
    -------
    (Check, FlightConfig or None)
        The ``config`` check, and the config when it is valid.
    """
    from flightsw.app.config import load_flight
    from flightsw.base.errors import FlightSwError

    overrides = dict(overrides or {})
    airframe_overrides = overrides.pop("airframe_overrides", None)
    try:
        cfg = load_flight(path, overrides, airframe_overrides)
    except FlightSwError as exc:
        return Check("config", FAIL, str(exc), "correct the key named, see configs/flight.toml"), None
    return Check("config", PASS, f"{cfg.source}: valid (airframe {cfg.airframe.source})"), cfg


def check_design(cfg: Any, cache_dir: Path | None = None) -> Check:
    """Whether the controller ``cfg`` flies can be designed (from the cache or a designer process).

    Parameters
    ----------
    cfg : FlightConfig
        The validated flight config.
    cache_dir : Path, optional
        The design cache; default `flightsw.app.designer.default_cache_dir`.

    Returns
    -------
    Check
        ``design``: PASS "cached", PASS "designed now" (and stored), FAIL with the design error.
    """
    from flightsw.app.designer import DesignCache, Designer, default_cache_dir
    from flightsw.base.errors import FlightSwError

    law = cfg.control.law
    designer = Designer(DesignCache(cache_dir if cache_dir is not None else default_cache_dir()))
    try:
        designer.design(cfg.airframe, law, wait=True)
    except FlightSwError as exc:
        return Check("design", FAIL, f"{law}: {exc}",
                     "correct the airframe or the tuning ([dmpfc] of the airframe config); "
                     "`flightsw design` shows the design")
    finally:
        designer.close()
    if designer.sources["cache"]:
        return Check("design", PASS, f"{law}: cached")
    return Check("design", PASS, f"{law}: designed now in a designer process (stored in the cache)")


# -- CAN ----------------------------------------------------------------------

def ip_link_details(channel: str) -> dict[str, Any] | None:
    """``ip -details -json link show <channel>``, parsed; None when absent or ``ip`` fails.

    Parameters
    ----------
    channel : str
        The network interface.

    Returns
    -------
    dict or None
        The interface's object (``linkinfo.info_kind``, ``linkinfo.info_data``
        with ``state``, ``berr_counter``, ``bittiming``).
    """
    try:
        out = subprocess.run(["ip", "-details", "-json", "link", "show", channel], capture_output=True,
                             text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    try:
        parsed = json.loads(out.stdout)
    except ValueError:
        return None
    return parsed[0] if isinstance(parsed, list) and parsed and isinstance(parsed[0], dict) else None


def _can_facts(netdir: Path, channel: str, details: dict[str, Any] | None) -> dict[str, Any]:
    """Kind, state, bit rate and error counters, from ``ip`` details or the prepared files."""
    if details is not None:
        info = details.get("linkinfo", {})
        data = info.get("info_data", {}) or {}
        berr = data.get("berr_counter") or {}
        return dict(kind=info.get("info_kind"), state=data.get("state"),
                    bitrate=(data.get("bittiming") or {}).get("bitrate"),
                    berr=(berr.get("tx"), berr.get("rx")) if berr else None)
    kind = _read(netdir / "kind") or ("vcan" if channel.startswith("vcan") else "can")
    bitrate_text = _read(netdir / "bitrate")
    berr_text = (_read(netdir / "berr_counter") or "").split()
    return dict(kind=kind, state=_read(netdir / "can_state"),
                bitrate=int(bitrate_text) if bitrate_text and bitrate_text.isdigit() else None,
                berr=(int(berr_text[0]), int(berr_text[1])) if len(berr_text) == 2 else None)


def check_can_interface(interface: str, channel: str, sys_root: Path, bitrate: int = 0,
                        details: dict[str, Any] | None = None) -> Check:
    """The ``can.interface`` check (see the module docstring).

    Parameters
    ----------
    interface : str
        ``[bus].interface``.
    channel : str
        ``[bus].channel``.
    sys_root : Path
        Where sysfs is (``/sys``, or a prepared tree).
    bitrate : int, default 0
        The bit rate wanted; 0: the ICD's 1 Mbit/s.
    details : dict, optional
        `ip_link_details` of the channel (a real interface); None: the prepared files.

    Returns
    -------
    Check
        ``can.interface``.
    """
    name = "can.interface"
    if interface in ("udp_multicast", "virtual"):
        return Check(name, WARN, f"simulation bus ({interface} {channel}), not a flight bus",
                     "onboard: [bus] interface = \"socketcan\", channel = \"can0\"")
    if interface != "socketcan":
        return Check(name, WARN, f"{interface} {channel}: not inspected (only socketcan is)",
                     "see the can.heard checks for whether the nodes are reached")
    wanted = bitrate or ICD_BITRATE
    up_fix = f"`sudo ip link set {channel} up type can bitrate {wanted}`"
    netdir = Path(sys_root) / "class" / "net" / channel
    if not netdir.exists():
        fix = ("`sudo tools/vcan-up.sh`" if channel.startswith("vcan")
               else f"check the CAN adapter and its driver (`ip link show`), then {up_fix}")
        return Check(name, FAIL, f"{channel} is absent", fix)
    kind_type = _read(netdir / "type")
    if kind_type != str(ARPHRD_CAN):
        return Check(name, FAIL, f"{channel} is not a CAN interface (type {kind_type}, CAN is {ARPHRD_CAN})",
                     "set [bus].channel to the CAN interface (`ip -details link show`)")
    facts = _can_facts(netdir, channel, details)
    flags_text = _read(netdir / "flags") or "0"
    try:
        flags = int(flags_text, 16)
    except ValueError:
        flags = 0
    operstate = _read(netdir / "operstate") or "unknown"
    state = (facts["state"] or "").upper()
    if facts["kind"] == "vcan":
        if not flags & _IFF_UP:
            return Check(name, FAIL, f"{channel} (virtual CAN) is down", f"`sudo ip link set {channel} up`")
        return Check(name, PASS, f"{channel}: virtual CAN, up")
    if not flags & _IFF_UP or state == "STOPPED":
        return Check(name, FAIL, f"{channel} is down (operstate {operstate})", up_fix)
    berr = facts["berr"]
    counters = f", error counters tx {berr[0]} rx {berr[1]}" if berr else ""
    rate = facts["bitrate"]
    rate_text = f"{rate} bit/s" if rate else "bit rate unknown"
    found = f"{channel}: up, {state or 'state unknown'}, {rate_text}{counters}"
    if state == "BUS-OFF":
        return Check(name, FAIL, f"{channel} is bus-off{counters}",
                     f"check wiring and 120 ohm termination, then `sudo ip link set {channel} down && "
                     f"sudo ip link set {channel} up type can bitrate {wanted} restart-ms 100`")
    if rate and rate != wanted:
        return Check(name, FAIL, f"{channel} runs at {rate} bit/s, the bus at {wanted}",
                     f"`sudo ip link set {channel} down && sudo ip link set {channel} up type can "
                     f"bitrate {wanted}`")
    if state in ("ERROR-PASSIVE", "ERROR-WARNING"):
        return Check(name, WARN, found, "errors on the bus: check wiring, termination and the other nodes")
    return Check(name, PASS, found)


#: What ``can.heard`` listens for: check name suffix -> (CAN id, what it is).
_HEARD = {"gyro_pitch_rate": (0x100, "GYRO_PITCH_RATE 0x100"), "fin_pos": (0x102, "FIN_POS 0x102"),
          "node_status.gyro": (0x702, "NODE_STATUS 0x702 (gyro)"),
          "node_status.fin_servos": (0x703, "NODE_STATUS 0x703 (fin servos)")}


def check_nodes_heard(interface: str, channel: str, listen_s: float, bus_options: dict[str, Any] | None = None,
                      interface_check: Check | None = None) -> list[Check]:
    """Listen on the bus for the gyro's and the fin servos' frames.

    Parameters
    ----------
    interface, channel : str
        The bus, as `flightsw.devices.can_bus.open_bus` takes it.
    listen_s : float
        How long to listen at most, s (ends early once everything was heard).
    bus_options : dict, optional
        Further `open_bus` keywords (``port``, ``bitrate``).
    interface_check : Check, optional
        The ``can.interface`` outcome: when it FAILed, everything here is a WARN "skipped".

    Returns
    -------
    list of Check
        ``can.heard.<frame>`` for each frame in the module docstring.
    """
    from flightsw.devices.can_codec import FIN_POS_ID, GYRO_PITCH_RATE_ID, node_status_id
    from flightsw.devices.link import NodeId

    # The ICD's numbers, from the codec: a change there shows here.
    assert _HEARD["gyro_pitch_rate"][0] == GYRO_PITCH_RATE_ID and _HEARD["fin_pos"][0] == FIN_POS_ID
    assert _HEARD["node_status.gyro"][0] == node_status_id(NodeId.GYRO)
    assert _HEARD["node_status.fin_servos"][0] == node_status_id(NodeId.FIN_SERVOS)
    names = [f"can.heard.{key}" for key in _HEARD]
    if interface_check is not None and interface_check.status == FAIL:
        return [Check(n, WARN, "skipped: can.interface failed", "fix can.interface first") for n in names]
    import time

    from flightsw.base.errors import FlightSwError
    from flightsw.devices.can_bus import open_bus

    wanted = {frame_id for frame_id, _ in _HEARD.values()}
    try:
        bus = open_bus(interface, channel, **dict(bus_options or {}))
    except (FlightSwError, ValueError, OSError) as exc:
        return [Check(n, FAIL, f"cannot open the bus: {exc}", "see can.interface") for n in names]
    heard: dict[int, float] = {}
    start = time.monotonic()
    try:
        while len(heard) < len(wanted):
            remaining = listen_s - (time.monotonic() - start)
            if remaining <= 0:
                break
            msg = bus.recv(timeout=remaining)
            if msg is not None and msg.arbitration_id in wanted and not msg.is_error_frame:
                heard.setdefault(msg.arbitration_id, time.monotonic() - start)
    finally:
        bus.shutdown()
    checks = []
    for key, (frame_id, label) in _HEARD.items():
        if frame_id in heard:
            checks.append(Check(f"can.heard.{key}", PASS, f"{label} heard after {heard[frame_id]:.2f} s"))
        else:
            checks.append(Check(f"can.heard.{key}", FAIL, f"{label} not heard within {listen_s:g} s",
                                "power and connect the node; check its CAN id and the bit rate "
                                f"(`candump {channel}`)"))
    return checks


# -- real-time permissions ------------------------------------------------------

def _cap_eff(proc_root: Path) -> int | None:
    for line in (_read(Path(proc_root) / "self" / "status") or "").splitlines():
        if line.startswith("CapEff:"):
            try:
                return int(line.split()[1], 16)
            except (IndexError, ValueError):
                return None
    return None


def _soft_limit(proc_root: Path, label: str) -> float | None:
    """The soft limit of ``label`` in ``<proc>/self/limits``; inf for unlimited, None if absent."""
    for line in (_read(Path(proc_root) / "self" / "limits") or "").splitlines():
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
        governors[path.parent.parent.name] = _read(path) or "?"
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
    version = _read(Path(proc_root) / "version") or ""
    if _read(Path(sys_root) / "kernel" / "realtime") == "1" or "PREEMPT_RT" in version:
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
    text = _read(cpu_dir / "isolated") or ""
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


# -- timing -------------------------------------------------------------------

def judge_jitter(executive: dict[str, float], bare: dict[str, float], period_s: float, policy: str) -> Check:
    """The ``timing.jitter`` verdict from the two loops' period errors.

    Parameters
    ----------
    executive, bare : dict
        ``p50``, ``p99``, ``max`` period error in µs, of the executive and of
        the bare sleep loop.
    period_s : float
        The period, s.
    policy : str
        The scheduling the loops ran with, for the detail.

    Returns
    -------
    Check
        WARN above `JITTER_WARN_FRACTION`, FAIL above `JITTER_FAIL_FRACTION` of
        the period for the executive's p99.
    """
    ratio = executive["p99"] / bare["p99"] if bare["p99"] > 0 else float("inf")
    detail = (f"period error executive p50/p99/max {executive['p50']:.0f}/{executive['p99']:.0f}/"
              f"{executive['max']:.0f} us, bare loop {bare['p50']:.0f}/{bare['p99']:.0f}/{bare['max']:.0f} us, "
              f"p99 ratio {ratio:.2f} ({policy})")
    period_us = period_s * 1e6
    fix = "rt.*, cpu.* and kernel.preempt_rt say what is missing; keep other load off the loop's CPU"
    if executive["p99"] > JITTER_FAIL_FRACTION * period_us:
        return Check("timing.jitter", FAIL, f"{detail}: p99 over {JITTER_FAIL_FRACTION:.0%} of the period", fix)
    if executive["p99"] > JITTER_WARN_FRACTION * period_us:
        return Check("timing.jitter", WARN, f"{detail}: p99 over {JITTER_WARN_FRACTION:.0%} of the period", fix)
    return Check("timing.jitter", PASS, detail)


def check_jitter(duration_s: float, period_s: float, spin_s: float, priority: int, cpus: list[int]) -> Check:
    """Measure the executive and the bare sleep loop, one after the other, in this thread.

    Parameters
    ----------
    duration_s : float
        Both together, s (half each).
    period_s : float
        The control period, s.
    spin_s : float
        ``[clock].spin_s``, for both loops.
    priority : int
        SCHED_FIFO priority (0: none), applied where permitted.
    cpus : list of int
        CPUs to pin to ([] = as is).

    Returns
    -------
    Check
        `judge_jitter`'s verdict. The thread's policy and affinity are put back.
    """
    from flightsw.timing import sleep_floor
    from flightsw.timing.clocks import WallClock
    from flightsw.timing.executive import Executive, RateGroup
    from flightsw.timing.realtime import apply_realtime

    saved_policy = os.sched_getscheduler(0)
    saved_param = os.sched_getparam(0)
    saved_cpus = os.sched_getaffinity(0)
    try:
        try:
            lines = apply_realtime(priority or None, list(cpus) or None, False)
        except ValueError as exc:  # a CPU this machine lacks (cpu.isolated says so too)
            return Check("timing.jitter", FAIL, f"[realtime] cannot be applied: {exc}",
                         "correct [realtime].cpu_affinity")
        policy = "; ".join(line for line in lines[:2])

        def trivial(info: Any) -> None:
            pass

        group = RateGroup("control", 1, [trivial])
        Executive(WallClock(period_s, spin_s), [group]).run(duration_s=duration_s / 2)
        summary = group.period_error.summary()
        bare = sleep_floor.measure(duration_s / 2, period_s, 0, spin_s)
    finally:
        try:
            os.sched_setscheduler(0, saved_policy, saved_param)
        except OSError:
            pass
        os.sched_setaffinity(0, saved_cpus)
    if not summary["count"] or not bare.cycles:
        return Check("timing.jitter", WARN, f"too short to measure ({duration_s:g} s)", "use a longer --jitter-s")
    return judge_jitter({k: summary[k] for k in ("p50", "p99", "max")},
                        {"p50": bare.p50_us, "p99": bare.p99_us, "max": bare.max_us}, period_s, policy)


# -- output -------------------------------------------------------------------

def exit_status(checks: list[Check]) -> int:
    """0 when no check FAILed, else 1.

    Parameters
    ----------
    checks : list of Check
        All outcomes.

    Returns
    -------
    int
        The exit status.
    """
    return 1 if any(c.status == FAIL for c in checks) else 0


def format_table(checks: list[Check]) -> str:
    """One line per check, then the verdict.

    Parameters
    ----------
    checks : list of Check
        All outcomes.

    Returns
    -------
    str
        ``STATUS name: detail — fix: ...`` lines and ``GO`` / ``NO-GO``.
    """
    lines = [f"{c.status} {c.name}: {c.detail}" + (f" — fix: {c.fix}" if c.fix and c.status != PASS else "")
             for c in checks]
    counts = {s: sum(c.status == s for c in checks) for s in (PASS, WARN, FAIL)}
    verdict = "NO-GO" if counts[FAIL] else "GO"
    lines.append(f"{verdict}: {counts[PASS]} PASS, {counts[WARN]} WARN, {counts[FAIL]} FAIL")
    return "\n".join(lines)


def to_json(checks: list[Check]) -> str:
    """The outcomes as one JSON object.

    Parameters
    ----------
    checks : list of Check
        All outcomes.

    Returns
    -------
    str
        ``{"go": bool, "checks": [{"name", "status", "detail", "fix"}, ...]}``.
    """
    return json.dumps({"go": exit_status(checks) == 0, "checks": [asdict(c) for c in checks]})


# -- the command ---------------------------------------------------------------

def add_preflight_arguments(p: Any) -> None:
    """Add ``flightsw preflight``'s options to a parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``preflight`` subcommand's parser.
    """
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    p.add_argument("--config", metavar="F", help="flight config (default: configs/flight.toml)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="the same overrides as flightsw run --set (repeatable)")
    p.add_argument("--can-interface", metavar="NAME", help="override [bus].interface")
    p.add_argument("--can-channel", metavar="CH", help="override [bus].channel")
    p.add_argument("--sys-root", metavar="DIR", default="/sys", help="where sysfs is (default /sys)")
    p.add_argument("--proc-root", metavar="DIR", default="/proc", help="where procfs is (default /proc)")
    p.add_argument("--log-dir", metavar="DIR",
                   help="the flight log's directory (default: that of [log].path, else the working directory)")
    p.add_argument("--cache", metavar="DIR",
                   help="the design cache (default $FLIGHTSW_DESIGN_CACHE, else ~/.cache/dmpfc-pitch/designs)")
    p.add_argument("--listen-s", type=float, default=2.0, metavar="S",
                   help="listen this long for the gyro's and servos' frames (default 2)")
    p.add_argument("--jitter-s", type=float, default=5.0, metavar="S",
                   help="timing measurement, executive and bare loop together (default 5)")
    p.add_argument("--skip-jitter", action="store_true", help="no timing measurement")


def run_checks(args: Any) -> list[Check]:
    """Every check, in order, for the options of `add_preflight_arguments`.

    Parameters
    ----------
    args : argparse.Namespace
        The parsed options.

    Returns
    -------
    list of Check
        The outcomes; checks that need the config are WARN "skipped" without one.

    Raises
    ------
    ConfigError
        A malformed ``--set``.
    """
    from flightsw.app.run import parse_sets

    sys_root, proc_root = Path(args.sys_root), Path(args.proc_root)
    overrides = parse_sets(args.set)
    if args.can_interface:
        overrides.setdefault("bus", {})["interface"] = args.can_interface
    if args.can_channel:
        overrides.setdefault("bus", {})["channel"] = args.can_channel
    config_check, cfg = check_config(args.config, overrides)
    checks = [config_check]
    if cfg is None:
        checks += [Check(n, WARN, "skipped: the config is invalid", "fix config first")
                   for n in ("can.interface", "can.heard", "rt.sched_fifo", "rt.memlock", "log.space", "design")]
    else:
        bus = cfg.bus
        details = None
        if bus.interface == "socketcan" and sys_root.resolve() == Path("/sys"):
            details = ip_link_details(bus.channel)
        can_check = check_can_interface(bus.interface, bus.channel, sys_root, bus.bitrate, details)
        checks.append(can_check)
        if cfg.device_link.transport == "can":
            checks += check_nodes_heard(bus.interface, bus.channel, args.listen_s, bus.bus_options(), can_check)
        else:
            checks.append(Check("can.heard", WARN, f"device link {cfg.device_link.transport}: not CAN, not checked",
                                "onboard: [device_link].transport = \"can\""))
        checks += check_realtime_permissions(proc_root, cfg.realtime.sched_fifo_priority, cfg.realtime.lock_memory)
    checks.append(check_governor(sys_root))
    checks.append(check_preempt_rt(sys_root, proc_root))
    checks.append(check_isolated_cpus(sys_root, list(cfg.realtime.cpu_affinity) if cfg is not None else []))
    if cfg is not None:
        log_dir = Path(args.log_dir) if args.log_dir else (Path(cfg.log.path).parent if cfg.log.path else Path("."))
        checks.append(check_log_space(log_dir.absolute()))
        checks.append(check_design(cfg, Path(args.cache) if args.cache else None))
    if args.skip_jitter:
        checks.append(Check("timing.jitter", WARN, "skipped (--skip-jitter)", "run without --skip-jitter"))
    elif cfg is None:
        checks.append(Check("timing.jitter", WARN, "skipped: the config is invalid", "fix config first"))
    else:
        c = check_jitter(args.jitter_s, cfg.airframe.timing.sample_time_s, cfg.clock.spin_s,
                         cfg.realtime.sched_fifo_priority, list(cfg.realtime.cpu_affinity))
        checks.append(replace(c, detail=f"{c.detail}; {qualification_hint(args.config)}"))
    return checks


def qualification_hint(config: str | None) -> str:
    """The pointer from ``timing.jitter`` to the full timing qualification on this target.

    Parameters
    ----------
    config : str, optional
        The ``--config`` given to preflight.

    Returns
    -------
    str
        ``timing qualification: run `hil timing --target [--config F]` ...``.
    """
    option = f" --config {config}" if config else ""
    return (f"timing qualification: run `hil timing --target{option}` (the executive and the bare loop "
            "for minutes, judged as in CI)")


def preflight_from_args(args: Any) -> int:
    """``flightsw preflight``: run the checks, print the table (or JSON).

    Parameters
    ----------
    args : argparse.Namespace
        The options of `add_preflight_arguments`.

    Returns
    -------
    int
        0 when nothing FAILed, 1 otherwise, 2 for a malformed option.
    """
    import sys

    from flightsw.base.errors import FlightSwError

    if args.listen_s <= 0 or (not args.skip_jitter and args.jitter_s <= 0):
        print("flightsw preflight: --listen-s and --jitter-s must be > 0", file=sys.stderr)
        return 2
    try:
        checks = run_checks(args)
    except FlightSwError as exc:
        print(f"flightsw preflight: {exc.label}: {exc}", file=sys.stderr)
        return exc.exit_status
    print(to_json(checks) if args.json else format_table(checks))
    return exit_status(checks)
