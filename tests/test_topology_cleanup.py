"""build_flight_software releases what it opened when a later step fails: the bus, the flight log, the ground port."""

from __future__ import annotations

import dataclasses

import pytest

from flightsw.app import topology
from flightsw.app.config import load_flight
from flightsw.app.flight_log import FlightLogWriter
from flightsw.devices.transports import TRANSPORTS


class _Planted(RuntimeError):
    """The failure a test plants in a later step."""


def _fail(*args, **kwargs):
    raise _Planted("a later step fails")


@pytest.mark.parametrize("step", ["HealthMonitor", "_protect_gyro_stream", "ActuatorMonitorTask", "Executive"])
def test_a_failing_later_step_closes_the_bus_the_log_and_the_ground_port(step, tmp_path, monkeypatch):
    opened = {}
    real_transport = TRANSPORTS["can"]

    def open_can(*args, **kwargs):
        opened["link"] = link = real_transport.open(*args, **kwargs)
        return link

    monkeypatch.setitem(TRANSPORTS, "can", dataclasses.replace(real_transport, open=open_can))
    real_ground_link = topology._ground_link

    def ground_link(*args, **kwargs):
        ground, access = real_ground_link(*args, **kwargs)
        close = ground.close

        def close_ground():
            opened["ground closed"] = True
            close()

        ground.close = close_ground
        return ground, access

    monkeypatch.setattr(topology, "_ground_link", ground_link)
    closed_logs = []
    real_close = FlightLogWriter.close

    def close_log(self):
        closed_logs.append(self.path)
        real_close(self)

    monkeypatch.setattr(FlightLogWriter, "close", close_log)
    monkeypatch.setattr(topology, step, _fail)
    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": f"cleanup-{step}"},
                                 "mavlink": {"process": "inline"}})
    with pytest.raises(_Planted):
        topology.build_flight_software(cfg, log_path=str(tmp_path / "f.log"),
                                       ground_url="udpout:127.0.0.1:9" if step == "Executive" else "")
    assert opened["link"].bus._is_shutdown  # python-can's own flag: shutdown() ran
    assert [str(p) for p in closed_logs] == [str(tmp_path / "f.log")]
    if step == "Executive":  # built after the ground link: its port is closed too
        assert opened.get("ground closed")
