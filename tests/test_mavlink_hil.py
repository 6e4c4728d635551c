"""The MAVLink HIL device link (HIL_SENSOR in, HIL_ACTUATOR_CONTROLS out) on a real UDP socket."""

import json
import math
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.app.flight_log import read_flight_log  # noqa: E402
from flightsw.devices.mavlink_hil import YGYRO_UPDATED, MavlinkHilLink, parse_hil_url  # noqa: E402


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Simulator:
    """A minimal simulator side: its own socket and MAVLink encoder (system 2)."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(1.0)
        self.dest = ("127.0.0.1", port)
        self.mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)

    def send(self, msg):
        self.sock.sendto(msg.pack(self.mav), self.dest)

    def sensor(self, t_us, rate, fields=YGYRO_UPDATED):
        self.send(self.mav.hil_sensor_encode(t_us, 0, 0, 0, 0, rate, 0, 0, 0, 0, 0, 0, 0, 0, fields))

    def recv(self):
        data, _ = self.sock.recvfrom(2048)
        return self.mav.parse_buffer(data)


@pytest.fixture
def pair():
    port = free_port()
    link = MavlinkHilLink(f"udpin:127.0.0.1:{port}", max_pitch_rate_rad_s=20.0, fin_limit_rad=0.05,
                          sample_time_s=0.01)
    sim = Simulator(port)
    yield link, sim
    link.close()
    sim.sock.close()


def test_url_is_checked():
    assert parse_hil_url("udpin:127.0.0.1:4560") == ("127.0.0.1", 4560)
    with pytest.raises(ValueError, match="udpin"):
        parse_hil_url("tcp:127.0.0.1:4560")


def test_heartbeat_handshake_and_sample_answered_with_its_time(pair):
    link, sim = pair
    sim.send(sim.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    assert not link.wait_for_sample(0.2)
    (hb,) = sim.recv()  # the flight software answers the first heartbeat at once
    assert hb.get_type() == "HEARTBEAT" and hb.type == mavlink.MAV_TYPE_FIXED_WING
    sim.sensor(20_000, 0.123)
    assert link.wait_for_sample(1.0)
    sample, arrival = link.take_sample()
    assert sample.pitch_rate_rad_s == pytest.approx(0.123) and sample.seq == 2
    assert abs(time.time() - arrival) < 10.0  # a wall-clock stamp (not the time since start)
    assert link.send_fin_cmd((0.05, 0.025, -0.025, -0.05), sample.seq)
    (ctl,) = sim.recv()
    assert ctl.get_type() == "HIL_ACTUATOR_CONTROLS"
    assert ctl.time_usec == 20_000 and ctl.flags & 1
    assert list(ctl.controls[:4]) == pytest.approx([1.0, 0.5, -0.5, -1.0])


def test_poll_reads_without_blocking_and_says_how_many(pair):
    link, sim = pair
    assert link.poll() == 0
    sim.send(sim.mav.heartbeat_encode(mavlink.MAV_TYPE_GENERIC, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0))
    sim.sensor(20_000, 0.1)
    deadline = time.monotonic() + 5
    read = 0
    while read < 2 and time.monotonic() < deadline:
        read += link.poll()
    assert read == 2 and link.take_sample()[0].pitch_rate_rad_s == pytest.approx(0.1)


def test_bad_samples_are_counted_and_never_taken(pair):
    link, sim = pair
    sim.sensor(10_000, 0.01)
    assert link.wait_for_sample(1.0)
    link.take_sample()
    sim.sensor(20_000, math.nan)            # NaN
    sim.sensor(30_000, 55.0)                # beyond the gyro's range
    sim.sensor(40_000, 0.02, fields=0)      # ygyro not updated
    sim.sensor(10_000, 0.03)                # time did not advance
    sim.sock.sendto(os.urandom(64), sim.dest)      # garbage
    good = sim.mav.hil_sensor_encode(50_000, 0, 0, 0, 0, 0.04, 0, 0, 0, 0, 0, 0, 0, 0, YGYRO_UPDATED).pack(sim.mav)
    sim.sock.sendto(good[:-3], sim.dest)           # truncated packet
    time.sleep(0.2)
    assert not link.wait_for_sample(0.05)
    c = link.counters()
    assert (c["nan"], c["range"], c["not_updated"], c["stale_counter"]) == (1, 1, 1, 1)
    assert c["garbage"] >= 1
    sim.sensor(60_000, 0.05)
    assert link.wait_for_sample(1.0)
    sample, _ = link.take_sample()
    assert sample.pitch_rate_rad_s == pytest.approx(0.05)
    assert link.counters()["seq_gap"] == 1  # 10 ms -> 60 ms: samples were lost


# ---------------------------------------------------------------------------------- real time, end to end
REPO = Path(__file__).resolve().parent.parent

#: A short real-time flight: long enough for the flight software to close the loop,
#: patient at start-up (a deadlock shows as the simulator's start-up timeout, exit 3).
REALTIME_SCENARIO = """
schema = "scenario/1"
description = "real time over MAVLink HIL, short"
duration_s = 3.0
time_mode = "realtime"
law = "dmpfc"
fcc_clock = "gyro"

[reference]
schedule = [[0.0, 0.0], [1.0, 0.02]]

[acceptance]
final_mode = "ACTIVE"

[sim]
startup_timeout_s = 30.0
"""


def test_realtime_hil_run_over_mavlink_streams_from_the_start(tmp_path):
    """`hil run --transport mavlink` in real time: the flight software answers only
    HIL_SENSOR, so a simulator waiting for a command first would deadlock (exit 3,
    "no FIN_CMD ... within" the start-up timeout). It streams HIL_SENSOR instead."""
    scenario = tmp_path / "rt_mavlink.toml"
    scenario.write_text(REALTIME_SCENARIO)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "hil", "run", str(scenario), "--json", "--no-progress",
                           "--out", str(out), "--transport", "mavlink", "--bus-port", str(free_port())],
                          cwd=REPO, capture_output=True, text=True, timeout=180)
    assert proc.returncode in (0, 1), proc.stderr[-2000:]  # a verdict, not a failed run
    summary = json.loads(proc.stdout)
    assert summary["errors"] == [], summary["errors"]
    sim = summary["results"]["sim"]
    assert sim["startup_samples"] >= 1  # streamed before the first answer
    assert sim["sim_time_s"] == pytest.approx(3.0, abs=0.02)
    # Most samples answered (a stalled shared host may miss a few; none answered = deadlock).
    assert sim["answered"] >= 0.5 * sim["samples_sent"] > 0
    # ACTIVE at the end, unless the host held the simulator up long enough for the flight
    # software's gyro watchdog to fail safe (5 missed cycles: 50 ms and more) and there was not
    # time left to re-activate: the simulator measures that stall itself, as its own late deadline.
    r = summary["results"]
    sim_stalled = sim["max_deadline_late_us"] >= 50_000
    assert r["final_mode"] == "ACTIVE" or (sim_stalled and r["failsafe_entries"] >= 1), (
        r["final_mode"], r["failsafe_entries"], sim["max_deadline_late_us"])
    # The flight software's flight time is aligned on the simulator's: the step at 1 s shows
    # in the flight log's reference at the same sample as in the schedule.
    _, cols = read_flight_log(out / "flight.log")
    stepped = cols["flight_time_s"][cols["reference_rad"] > 0.01]
    assert stepped.size and stepped[0] == pytest.approx(1.0, abs=1e-6)
