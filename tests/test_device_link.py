"""The DeviceLink contract: the receive loops written once, on a scripted transport (no bus)."""

from __future__ import annotations

import dataclasses
import logging
import subprocess
import sys
import textwrap
from collections import deque

import can
import pytest

from flightsw.devices.link import DeviceLink, GyroSample
from flightsw.devices.transports import TRANSPORTS


class ScriptedLink(DeviceLink):
    """A transport whose input is a queue of items: a GyroSample, or anything else (not a sample)."""

    kind = "TEST"
    rejection_kinds = ()
    provides_fin_position = False
    fin_quantum_rad = 0.0

    def __init__(self, clock):
        super().__init__(clock_ns=clock.now_ns)
        self.clock = clock
        self.queue: deque = deque()
        self.waits: list[float] = []

    def _receive(self, timeout_s):
        if not self.queue:
            self.waits.append(timeout_s)
            self.clock.t_ns += int(timeout_s * 1e9)  # the wait runs out
            return False
        item = self.queue.popleft()
        if isinstance(item, GyroSample):
            self.sample, self.sample_timestamp_s, self._fresh = item, float(item.seq), True
        return True

    def send_fin_cmd(self, fins_rad, seq):
        return True

    def send_fcc_status(self, uptime_s, state):
        return True

    def counters(self):
        return {}

    def close(self):
        pass


class SimulatedClock:
    def __init__(self):
        self.t_ns = 0

    def now_ns(self):
        return self.t_ns


def sample(seq):
    return GyroSample(0.01 * seq, seq, True, False, False)


@pytest.fixture
def link():
    return ScriptedLink(SimulatedClock())


def test_a_transport_must_implement_the_primitives():
    class Half(DeviceLink):
        def _receive(self, timeout_s):
            return False

    with pytest.raises(TypeError, match="abstract"):
        Half()  # type: ignore[abstract]


def test_wait_takes_other_input_on_the_way_and_the_newest_sample_wins(link):
    link.queue.extend(["node status", "fin position", sample(1), "node status", sample(2)])
    assert link.wait_for_sample(0.01)
    assert not link.queue  # everything queued behind the first sample was taken in
    assert link.take_sample() == (sample(2), 2.0)
    assert link.take_sample() == (None, 0.0)  # once


def test_wait_times_out_at_its_deadline(link):
    link.queue.append("node status")
    assert not link.wait_for_sample(0.01)
    assert link.waits == [pytest.approx(0.01)]  # the whole timeout, once
    assert link.take_sample() == (None, 0.0)


def test_a_sample_not_yet_taken_releases_at_once(link):
    link.queue.append(sample(7))
    assert link.poll() == 1
    assert link.wait_for_sample(0.01) and link.waits == [0.0]  # only poll's empty read
    assert link.take_sample()[0] == sample(7)


def test_every_transport_is_a_config_choice_and_has_simulated_devices():
    from flightsw.devices.settings import DeviceLinkSection
    from hil.sim.transports import SIM_TRANSPORTS

    field = {f.name: f for f in dataclasses.fields(DeviceLinkSection)}["transport"]
    assert tuple(field.metadata["choices"]) == tuple(TRANSPORTS)
    assert set(SIM_TRANSPORTS) == set(TRANSPORTS)


def test_a_transport_s_library_is_imported_only_when_it_is_opened():
    """Wiring the flight software imports neither python-can, cantools nor pymavlink by itself."""
    probe = textwrap.dedent("""
        import sys
        import flightsw.app.run, flightsw.app.topology
        print(sorted(m for m in ("can", "cantools", "pymavlink") if m in sys.modules))
    """)
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "[]", out.stderr


class RefusingBus:
    """A bus whose every send fails, as a bus-off controller's would."""

    def send(self, msg, timeout=None):
        raise can.CanOperationError("bus off")

    def recv(self, timeout=None):
        return None

    def shutdown(self):
        pass


@pytest.mark.parametrize("side", ["flight software", "simulated devices"])
def test_can_send_failures_are_all_counted_and_told_once(side, caplog):
    if side == "flight software":
        from flightsw.devices.can_link import CanDeviceLink

        link = CanDeviceLink(RefusingBus(), max_pitch_rate_rad_s=20.0)
        sends = [lambda: link.send_fin_cmd((0.0,) * 4, 1), lambda: link.send_fcc_status(0, 1)] * 2
        logger = "flightsw.devices.can_link"
    else:
        from hil.sim.can_frames import DeviceFrames

        link = DeviceFrames(RefusingBus())
        sends = [lambda: link.send_gyro(0.0, 1, over_range=False, sensor_fault=False), link.resend_gyro] * 2
        logger = "hil.sim"
    with caplog.at_level(logging.ERROR, logger=logger):
        assert not any(send() for send in sends)
    assert link.counters()["send_errors"] == 4
    assert [r.getMessage() for r in caplog.records if r.name == logger] == [
        "CAN send failed (bus off); counting further failures silently"]


def _flood_then_gyro(bus_a, bus_b, link, unknown=50):
    from flightsw.devices.can_codec import GYRO_PITCH_RATE_ID, icd_codec

    for i in range(unknown):
        bus_b.send(can.Message(arbitration_id=0x300 + i % 16, data=bytes(8), is_extended_id=False))
    bus_b.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, data=icd_codec().encode_gyro_pitch_rate(0.1, 1),
                           is_extended_id=False))
    assert link.wait_for_sample(2.0)
    return link.counters()


def test_where_python_can_would_filter_in_software_no_filter_is_set_and_a_flood_is_counted():
    """A software filter's recv(0) gives up at the first frame it drops: the drain must see them all."""
    from flightsw.devices.can_link import CanDeviceLink

    a = can.Bus(interface="virtual", channel="filters-sw")
    b = can.Bus(interface="virtual", channel="filters-sw")
    link = CanDeviceLink(a, max_pitch_rate_rad_s=20.0)
    try:
        assert link.kernel_filtered is False and a.filters is None
        counts = _flood_then_gyro(a, b, link)
        assert counts["unknown_id"] == 50 and counts["accepted"] == 1
    finally:
        link.close()
        b.shutdown()


@pytest.mark.vcan
def test_on_socketcan_the_kernel_drops_every_identifier_the_fcc_does_not_read():
    from flightsw.devices.can_link import CanDeviceLink

    a = can.Bus(interface="socketcan", channel="vcan0")
    b = can.Bus(interface="socketcan", channel="vcan0")
    link = CanDeviceLink(a, max_pitch_rate_rad_s=20.0)
    try:
        assert link.kernel_filtered is True
        counts = _flood_then_gyro(a, b, link)
        assert counts["unknown_id"] == 0 and counts["accepted"] == 1
    finally:
        link.close()
        b.shutdown()
