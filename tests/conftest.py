"""Shared fixtures: which real CAN bus the tests may use (icd.md network rule).

- `bus_config`: a bus several processes can share. socketcan on vcan0 when it
  exists, else udp_multicast when the test process is in a private network
  namespace (tools/netns-run), else the test is skipped with the reason.
- `udp_multicast_endpoint`: a multicast group and port of its own per test,
  so that tests (or parallel runs) never hear each other's frames.
- ``@pytest.mark.vcan`` / `vcan_channel`: tests that need SocketCAN vcan0 are
  skipped with a reason where it is absent.
"""

from __future__ import annotations

import itertools
import os
import socket
from typing import Any, NamedTuple

import pytest

from flightsw.devices.can_bus import DEFAULT_VCAN_CHANNEL, private_network_namespace, vcan_available

NO_BUS_REASON = (
    "needs a real multi-process CAN bus: run the suite through tools/netns-run "
    "(ICD network rule: udp_multicast only in a private network namespace) or bring up vcan0 "
    "(tools/vcan-up.sh)"
)
NO_VCAN_REASON = (
    f"needs SocketCAN {DEFAULT_VCAN_CHANNEL}: /sys/class/net/{DEFAULT_VCAN_CHANNEL} is absent "
    "(this kernel has no CAN, or run tools/vcan-up.sh)"
)


class BusConfig(NamedTuple):
    """Arguments for ``flightsw.devices.can_bus.open_bus(interface, channel, **options)``."""

    interface: str
    channel: str
    options: dict[str, Any]


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line("markers", f"vcan: needs SocketCAN {DEFAULT_VCAN_CHANNEL} (skipped where absent)")


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Every test that takes a real bus is marked ``bus`` (``-m "not bus"`` leaves them out),
    whether or not its author remembered the marker."""
    for item in items:
        if "bus_config" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.bus)


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is not None and not vcan_available(DEFAULT_VCAN_CHANNEL):
        pytest.skip(NO_VCAN_REASON)


# Ports below Linux's ephemeral range (32768-60999), so that no socket the
# kernel numbers itself can hold one; offset by pid for concurrent runs.
_PORT_BASE = 20000
_PORT_SPAN = 12000
_endpoint_counter = itertools.count()


def _free_udp_port(candidate: int) -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("", candidate))
        except OSError:
            return False
    return True


@pytest.fixture
def udp_multicast_endpoint() -> tuple[str, int]:
    """(group, port) unique to this test: 239.74.x.y and a free UDP port.

    Linux delivers multicast to every socket bound to the port whatever group
    it joined (IP_MULTICAST_ALL), so the port is what separates tests.
    """
    for _ in range(_PORT_SPAN):
        n = next(_endpoint_counter)
        port = _PORT_BASE + (os.getpid() * 97 + n) % _PORT_SPAN
        if _free_udp_port(port):
            group = f"239.74.{(n // 250) % 250 + 1}.{n % 250 + 1}"
            return group, port
    pytest.fail("no free UDP port for a udp_multicast endpoint")


@pytest.fixture
def bus_config(request: pytest.FixtureRequest) -> BusConfig:
    """A real bus that separate processes can share, or skip with the reason."""
    if vcan_available(DEFAULT_VCAN_CHANNEL):
        return BusConfig("socketcan", DEFAULT_VCAN_CHANNEL, {})
    if private_network_namespace():
        group, port = request.getfixturevalue("udp_multicast_endpoint")
        return BusConfig("udp_multicast", group, {"port": port})
    pytest.skip(NO_BUS_REASON)


@pytest.fixture
def vcan_channel() -> str:
    """The SocketCAN channel name, or skip where vcan0 is absent."""
    if not vcan_available(DEFAULT_VCAN_CHANNEL):
        pytest.skip(NO_VCAN_REASON)
    return DEFAULT_VCAN_CHANNEL


@pytest.fixture(autouse=True, scope="session")
def _design_cache(tmp_path_factory):
    """One design cache for the session (flightsw.app.designer), never the user's own.

    Every `flightsw run` the tests start finds its design there after the first
    one made it (through a designer process, as on a first boot).
    """
    from flightsw.app.designer import DESIGN_CACHE_ENV

    old = os.environ.get(DESIGN_CACHE_ENV)
    os.environ[DESIGN_CACHE_ENV] = str(tmp_path_factory.mktemp("design-cache"))
    yield
    if old is None:
        os.environ.pop(DESIGN_CACHE_ENV, None)
    else:
        os.environ[DESIGN_CACHE_ENV] = old
