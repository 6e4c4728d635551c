"""The bus of a ``hil run`` and the network rule it must keep.

:func:`choose_bus` picks the bus both processes share: SocketCAN ``vcan0``
where it exists (tools/vcan-up.sh), else python-can's ``udp_multicast``, or
the MAVLink HIL transport's UDP port on loopback. :func:`ensure_network_rule`
keeps udp_multicast inside a private network namespace (icd.md, network rule:
multicast never leaves the machine), re-executing ``hil run`` into one when
needed, with the ground link's host-side relay started first
(:mod:`hil.ground_relay`).
"""

from __future__ import annotations

import os
import sys

from flightsw.base.schema import ConfigError
from flightsw.devices.can_bus import (
    DEFAULT_UDP_MULTICAST_GROUP,
    choose_default_bus,
    private_network_namespace,
)

__all__ = ["BusChoice", "choose_bus", "ensure_network_rule", "is_udp_url", "DEFAULT_GROUND_URL",
           "FRESH_NETNS_ENV", "MAVLINK_HIL_HOST", "MAVLINK_HIL_PORT"]

#: Environment marker of a process re-executed by ``--netns fresh`` (loop guard).
FRESH_NETNS_ENV = "HIL_RUN_FRESH_NETNS"
#: The MAVLink HIL transport's endpoint when ``--transport mavlink`` (PX4's port).
MAVLINK_HIL_HOST, MAVLINK_HIL_PORT = "127.0.0.1", 4560
#: ``--mavlink`` without a value: where QGroundControl and MAVProxy listen by default.
DEFAULT_GROUND_URL = "udpout:127.0.0.1:14550"


class BusChoice:
    """Interface, channel, optional udp port, and why.

    Parameters
    ----------
    interface : str
        python-can interface, or "mavlink" for the MAVLink HIL transport.
    channel : str
        Bus channel (vcan0, a multicast group), or the MAVLink host.
    port : int or None
        udp_multicast port, or the MAVLink UDP port; None: the default.
    reason : str
        Why this bus (shown in the run's first line and its summary).
    """

    def __init__(self, interface: str, channel: str, port: int | None, reason: str) -> None:
        self.interface, self.channel, self.port, self.reason = interface, channel, port, reason

    def describe(self) -> str:
        """The bus in words.

        Returns
        -------
        str
            ``interface channel [port N] (reason)``.
        """
        port = f" port {self.port}" if self.port else ""
        return f"{self.interface} {self.channel}{port} ({self.reason})"


def choose_bus(interface: str | None, channel: str | None, port: int | None,
               transport: str = "can") -> BusChoice:
    """The bus for this run: the override, else vcan0, else udp_multicast (see module docstring).

    With ``transport = "mavlink"`` there is no CAN bus: the devices talk PX4's
    HIL MAVLink over UDP on loopback (``port`` picks the UDP port).

    Parameters
    ----------
    interface : str or None
        ``--bus-interface``.
    channel : str or None
        ``--bus-channel``.
    port : int or None
        ``--bus-port``.
    transport : str, optional
        ``--transport``: "can" (default) or "mavlink".

    Returns
    -------
    BusChoice

    Raises
    ------
    ConfigError
        An interface without a channel it needs.
    """
    if transport == "mavlink":
        return BusChoice("mavlink", MAVLINK_HIL_HOST, port or MAVLINK_HIL_PORT,
                         "--transport mavlink: HIL_SENSOR / HIL_ACTUATOR_CONTROLS over UDP on loopback")
    if interface:
        if not channel:
            channel = DEFAULT_UDP_MULTICAST_GROUP if interface == "udp_multicast" else None
        if not channel:
            raise ConfigError(f"--bus-channel is needed with --bus-interface {interface}")
        return BusChoice(interface, channel, port, "chosen with --bus-interface")
    iface, default_channel, reason = choose_default_bus()
    return BusChoice(iface, channel or default_channel, port, reason)


def is_udp_url(url: str) -> bool:
    """Whether a MAVLink URL is a UDP one (only those can be relayed out of a namespace).

    Parameters
    ----------
    url : str
        A ground-link URL (``udpout:HOST:PORT``, ``tcp:...``, a serial device, ...).

    Returns
    -------
    bool
    """
    return url.split(":", 1)[0] in ("udpout", "udpin", "udp")


def _reexec_fresh_netns() -> None:
    """Re-execute this program in a new private network namespace (once)."""
    from hil.netns import NETNS_ENV_VAR, _probe_unshare, isolated_command

    _probe_unshare()
    os.environ[FRESH_NETNS_ENV] = "1"
    os.environ[NETNS_ENV_VAR] = "1"
    command = isolated_command([sys.executable, *sys.orig_argv[1:]])
    sys.stdout.flush()
    sys.stderr.flush()
    os.execvp(command[0], command)


def ensure_network_rule(bus: BusChoice, netns: str, ground_url: str | None = None) -> None:
    """udp_multicast only in a private network namespace: re-execute into one when needed.

    Returns in the namespace the run may use; may replace the process (exec).
    With a UDP ``ground_url`` (``--mavlink``), the ground link's host-side relay
    is started first (:mod:`hil.ground_relay`), so that a ground station on
    the host reaches the flight software in the namespace.

    Parameters
    ----------
    bus : BusChoice
        The run's bus.
    netns : str
        ``--netns``: "auto" (re-execute only when not in a private namespace) or "fresh".
    ground_url : str, optional
        ``--mavlink``.

    Raises
    ------
    RuntimeError, OSError
        No private namespace can be made here, or the relay could not start.
    """
    if bus.interface != "udp_multicast":
        return  # SocketCAN, or MAVLink on 127.0.0.1: nothing can leave the machine
    fresh = netns == "fresh" and not os.environ.get(FRESH_NETNS_ENV)
    if fresh or not private_network_namespace():
        why = ("--netns fresh" if fresh else
               "this namespace has other interfaces than lo, and multicast must not leave the machine")
        print(f"hil run: udp_multicast needs a private network namespace ({why}); re-executing in a new one",
              file=sys.stderr)
        if ground_url and is_udp_url(ground_url):
            from hil.ground_relay import start_host_side
            start_host_side(ground_url)
            print(f"hil run: ground link {ground_url} relayed out of the namespace (hil/ground_relay.py)",
                  file=sys.stderr)
        if fresh:
            _reexec_fresh_netns()
        from hil.netns import reexec_in_private_netns
        reexec_in_private_netns()
