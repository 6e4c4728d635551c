"""``flightsw preflight``'s CAN checks: the interface (``can.interface``) and the devices heard (``can.heard.*``).

``can.interface`` reads ``<sys>/class/net/<channel>`` (and, on the real
``/sys``, ``ip -details -json link show``); ``can.heard.*`` listens on the bus
opened read-only for the gyro's and the servos' frames. The module docstring
of `flightsw.app.preflight` says what each one judges.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

from flightsw.app.preflight_result import FAIL, PASS, WARN, Check, read_stripped

__all__ = ["ICD_BITRATE", "ARPHRD_CAN", "ip_link_details", "check_can_interface", "check_nodes_heard"]

#: icd.md: classic CAN at a nominal 1 Mbit/s.
ICD_BITRATE = 1_000_000
#: ARPHRD_CAN, <sys>/class/net/<ch>/type of a CAN (and vcan) interface.
ARPHRD_CAN = 280
_IFF_UP = 0x1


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
    kind = read_stripped(netdir / "kind") or ("vcan" if channel.startswith("vcan") else "can")
    bitrate_text = read_stripped(netdir / "bitrate")
    berr_text = (read_stripped(netdir / "berr_counter") or "").split()
    return dict(kind=kind, state=read_stripped(netdir / "can_state"),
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
    kind_type = read_stripped(netdir / "type")
    if kind_type != str(ARPHRD_CAN):
        return Check(name, FAIL, f"{channel} is not a CAN interface (type {kind_type}, CAN is {ARPHRD_CAN})",
                     "set [bus].channel to the CAN interface (`ip -details link show`)")
    facts = _can_facts(netdir, channel, details)
    flags_text = read_stripped(netdir / "flags") or "0"
    try:
        flags = int(flags_text, 16)
    except ValueError:
        flags = 0
    operstate = read_stripped(netdir / "operstate") or "unknown"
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
