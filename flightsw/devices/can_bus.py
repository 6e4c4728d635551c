"""Opening a CAN bus with python-can, with the ICD's network rule enforced.

`open_bus` is the one place the flight software (and the simulator) turns a
configured interface and channel into a python-can bus. Every python-can
interface works; two are special:

- ``socketcan``: real CAN or ``vcan0`` (tools/vcan-up.sh). A missing channel
  gives a clear error instead of a bare ``OSError``.
- ``udp_multicast``: python-can's multi-process bus over IP multicast. It has no
  option to bind to loopback, so by icd.md ("Network rule for tests") it is
  opened only inside a private network namespace whose only interface is
  ``lo`` (tools/netns-run, hil/netns.py); anywhere else it is refused.
  python-can's version of it also hears its own frames; the bus returned
  here does not, like a CAN controller with self-reception off.

The interfaces of the current namespace are read with ``if_nameindex()``
(netlink), not from /sys/class/net: after a plain ``unshare -n`` sysfs
still shows the parent namespace until it is remounted.
"""

from __future__ import annotations

import ipaddress
import socket
import struct
import time
from typing import Any

import can
from can.interfaces.udp_multicast import UdpMulticastBus
from can.interfaces.udp_multicast.utils import pack_message, unpack_message

from flightsw.base.errors import BusUnavailableError

__all__ = [
    "DEFAULT_UDP_MULTICAST_GROUP",
    "DEFAULT_UDP_MULTICAST_PORT",
    "DEFAULT_VCAN_CHANNEL",
    "NETNS_RUN_HINT",
    "network_interface_names",
    "private_network_namespace",
    "udp_multicast_refusal",
    "vcan_available",
    "choose_default_bus",
    "open_bus",
]


#: python-can's IPv4 default group, administratively scoped (RFC 2365). IPv6
#: groups would need extra routes in the namespace, so IPv4 is the default.
DEFAULT_UDP_MULTICAST_GROUP = UdpMulticastBus.DEFAULT_GROUP_IPv4
DEFAULT_UDP_MULTICAST_PORT = 43113  # python-can's UdpMulticastBus default
DEFAULT_VCAN_CHANNEL = "vcan0"

NETNS_RUN_HINT = (
    "run the program inside a private network namespace: "
    "tools/netns-run <command> (for example `tools/netns-run .venv/bin/pytest -q`), "
    "or call hil.netns.reexec_in_private_netns() at startup; "
    "or bring up vcan0 (tools/vcan-up.sh) and use socketcan"
)


def network_interface_names() -> tuple[str, ...]:
    """Names of the network interfaces of this process's network namespace.

    Returns
    -------
    tuple of str
        In interface-index order, ``lo`` first.
    """
    return tuple(name for _, name in socket.if_nameindex())


def private_network_namespace() -> bool:
    """True when the only network interface in this namespace is ``lo``.

    Then nothing sent can leave the machine, which is what the ICD network
    rule needs before udp_multicast may be used.

    Returns
    -------
    bool
        Whether this namespace has ``lo`` and nothing else.
    """
    return network_interface_names() == ("lo",)


def udp_multicast_refusal(interface_names: tuple[str, ...]) -> str | None:
    """Why udp_multicast must not be opened with these interfaces, or None if it may.

    Parameters
    ----------
    interface_names : tuple of str
        The interfaces of the namespace (see `network_interface_names`).

    Returns
    -------
    str or None
        The refusal, with what to do instead; None when only ``lo`` is there.
    """
    if tuple(interface_names) == ("lo",):
        return None
    others = ", ".join(name for name in interface_names if name != "lo") or "none"
    return (
        "udp_multicast is refused outside a private network namespace (icd.md network "
        f"rule: send nothing beyond loopback); this namespace has interfaces {others} besides lo. "
        + NETNS_RUN_HINT
    )


def vcan_available(channel: str = DEFAULT_VCAN_CHANNEL) -> bool:
    """True when the SocketCAN interface ``channel`` exists in this namespace.

    Parameters
    ----------
    channel : str, optional
        The interface, default ``vcan0``.

    Returns
    -------
    bool
        Whether it exists (up or not).
    """
    return channel in network_interface_names()


def choose_default_bus() -> tuple[str, str, str]:
    """Pick the bus to use when none is configured.

    Returns
    -------
    (interface, channel, reason) : tuple of str
        ``socketcan``/``vcan0`` when vcan0 exists, else ``udp_multicast`` on
        `DEFAULT_UDP_MULTICAST_GROUP`. The udp_multicast choice opens only
        inside a private network namespace; ``reason`` says whether this
        process is in one.
    """
    if vcan_available(DEFAULT_VCAN_CHANNEL):
        return "socketcan", DEFAULT_VCAN_CHANNEL, f"{DEFAULT_VCAN_CHANNEL} is present"
    if private_network_namespace():
        reason = f"no {DEFAULT_VCAN_CHANNEL}; private network namespace (only lo), udp_multicast allowed"
    else:
        reason = (
            f"no {DEFAULT_VCAN_CHANNEL}; udp_multicast needs a private network namespace "
            "and this process is not in one: " + NETNS_RUN_HINT
        )
    return "udp_multicast", DEFAULT_UDP_MULTICAST_GROUP, reason


class _NoEchoUdpMulticastBus(UdpMulticastBus):
    """python-can's UdpMulticastBus without self-reception.

    python-can sends from the socket it receives on, and multicast loopback
    delivers every datagram to that socket too. Sending from a second socket
    with its own port lets the receive side drop exactly its own datagrams by
    source port; frames from every other bus (other processes, or other
    buses in this process) still arrive.
    """

    def __init__(
        self,
        channel: str,
        port: int,
        hop_limit: int,
        receive_own_messages: bool,
        fd: bool,
        **kwargs: Any,
    ) -> None:
        try:
            super().__init__(channel=channel, port=port, hop_limit=hop_limit, fd=fd, **kwargs)
        except BaseException:
            # BusABC.__init__ has already marked the bus open; mark it closed so
            # its __del__ does not warn about a bus that never opened.
            can.BusABC.shutdown(self)
            raise
        self._receive_own = receive_own_messages
        family = socket.AF_INET6 if ":" in channel else socket.AF_INET
        tx = socket.socket(family, socket.SOCK_DGRAM)
        try:
            hops = struct.pack("@I", hop_limit)
            if family == socket.AF_INET:
                tx.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, hops)
            else:
                tx.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_MULTICAST_HOPS, hops)
            tx.bind(("", 0))
            self._tx_port = tx.getsockname()[1]
            self._rx = self._multicast  # python-can 4.x receive socket wrapper
        except BaseException:
            tx.close()
            super().shutdown()
            raise
        self._tx = tx
        self._tx_destination = (channel, port)
        self._tx_timeout: float | None = None
        self._fd = fd

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.is_fd and not self._fd:
            raise can.CanOperationError("cannot send a CAN FD frame on a classic CAN bus (fd=False)")
        if timeout != self._tx_timeout:
            self._tx.settimeout(timeout)
            self._tx_timeout = timeout
        data = pack_message(msg)
        try:
            sent = self._tx.sendto(data, self._tx_destination)
        except TimeoutError:
            raise can.CanTimeoutError("udp_multicast send timed out") from None
        except OSError as error:
            raise can.CanOperationError(f"udp_multicast send failed: {error}") from error
        if sent != len(data):
            raise can.CanOperationError("udp_multicast send was truncated")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        deadline = None if timeout is None else time.monotonic() + timeout
        remaining = timeout
        while True:
            result = self._rx.recv(remaining)
            if not result:
                return None, False
            data, sender, timestamp = result
            if sender[1] != self._tx_port or self._receive_own:
                break
            # Our own datagram looped back. Skip it here rather than return None:
            # with timeout 0 (a draining poll) None would hide frames queued behind it.
            if deadline is not None:
                remaining = max(0.0, deadline - time.monotonic())
        try:
            msg = unpack_message(data, replace={"timestamp": timestamp}, check=True)
        except Exception as error:
            raise can.CanOperationError("could not unpack a udp_multicast datagram") from error
        if msg.is_fd and not self._fd:
            return None, False
        return msg, False

    def shutdown(self) -> None:
        if self._is_shutdown:
            return
        try:
            self._tx.close()
        finally:
            super().shutdown()


def _open_udp_multicast(channel: str, kwargs: dict[str, Any]) -> can.BusABC:
    try:
        group = ipaddress.ip_address(channel)
    except ValueError:
        raise ValueError(f"udp_multicast channel {channel!r} is not an IP address") from None
    if not group.is_multicast:
        raise ValueError(f"udp_multicast channel {channel} is not a multicast group (224.0.0.0/4 or ff00::/8)")
    refusal = udp_multicast_refusal(network_interface_names())
    if refusal is not None:
        raise BusUnavailableError(refusal)
    port = kwargs.pop("port", DEFAULT_UDP_MULTICAST_PORT)
    hop_limit = kwargs.pop("hop_limit", 1)  # one hop: never routed, even if a route existed
    receive_own = kwargs.pop("receive_own_messages", False)
    fd = kwargs.pop("fd", False)  # icd.md: classic CAN 2.0A
    try:
        return _NoEchoUdpMulticastBus(str(group), port, hop_limit, receive_own, fd, **kwargs)
    except can.CanInitializationError as error:
        route = "ip route add 224.0.0.0/4 dev lo" if group.version == 4 else "an IPv6 multicast route on lo"
        raise BusUnavailableError(
            f"could not open udp_multicast {group} port {port}: {error} ({error.__cause__}). "
            f"In the namespace, lo must be up with a multicast route (ip link set lo up; {route}); "
            "tools/netns-run sets both up."
        ) from error


def open_bus(interface: str, channel: str, **kwargs: Any) -> can.BusABC:
    """Open a python-can bus.

    Parameters
    ----------
    interface : str
        A python-can interface name: ``socketcan``, ``udp_multicast``,
        ``virtual``, ``slcan``, ... (``can.interfaces.VALID_INTERFACES``).
    channel : str
        Interface channel: ``vcan0``, a multicast group such as
        ``239.74.163.2``, a virtual channel name, a serial port for slcan.
    **kwargs
        Passed to python-can (``bitrate``, ``can_filters``, ...). For
        udp_multicast also ``port`` (default 43113) and ``hop_limit``
        (default 1); ``fd`` defaults to False there (classic CAN).

    Returns
    -------
    can.BusABC
        Own frames are not received back (python-can's default for
        socketcan and virtual; enforced here for udp_multicast). On
        socketcan the controller's error frames are received (unless
        ``ignore_rx_error_frames=True`` is passed): the kernel's receive
        filters (`CAN_RAW_FILTER`) do not drop them, they have their own mask. Close it
        with ``shutdown()`` or use it as a context manager.

    Raises
    ------
    BusUnavailableError
        udp_multicast outside a private network namespace, or a bus that
        could not be set up (missing vcan0, no multicast route).
    ValueError
        Unknown interface or malformed channel.
    """
    if interface not in can.interfaces.VALID_INTERFACES:
        raise ValueError(
            f"unknown CAN interface {interface!r}; python-can knows "
            + ", ".join(sorted(can.interfaces.VALID_INTERFACES))
        )
    if interface == "udp_multicast":
        return _open_udp_multicast(channel, dict(kwargs))
    if interface == "socketcan":
        # The controller's error frames (error-warning, error-passive, bus-off, restarted) are
        # the bus-health judge's view of the controller: python-can 4.6 enables them by
        # default (CAN_RAW_ERR_FILTER = all classes); said here so that no default change loses them.
        kwargs.setdefault("ignore_rx_error_frames", False)
    try:
        # ignore_config: the project's configs decide the bus, not ~/.canrc or CAN_* variables.
        return can.Bus(interface=interface, channel=channel, ignore_config=True, **kwargs)
    except (OSError, can.CanInitializationError) as error:
        hint = ""
        if interface == "socketcan":
            hint = (
                f" Present interfaces: {', '.join(network_interface_names())}. "
                "Bring up vcan0 with tools/vcan-up.sh (needs kernel CAN support), "
                "or use udp_multicast inside tools/netns-run."
            )
        raise BusUnavailableError(f"could not open {interface} bus on {channel!r}: {error}.{hint}") from error
