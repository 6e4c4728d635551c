"""`hil run --mavlink`: a SIL flight watched, and steered, by a ground station outside its namespace.

The test suite runs in a private network namespace (tools/netns-run). The
`hil run` under test is made to re-execute itself into a new, nested one
(``--netns fresh``), so that the flight software is in the child namespace
and this test's pymavlink ground station in the parent: every packet must
cross through the ground-link relay (hil/ground_relay.py), as it would to a
ground station on the host.
"""

from __future__ import annotations

import collections
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from flightsw.app.flight_log import read_flight_log  # noqa: E402
from hil.ground_relay import RELAY_DIR_ENV, RELAY_PID_ENV, relay  # noqa: E402
from hil.metrics import is_stable  # noqa: E402
from hil.run_bus import DEFAULT_GROUND_URL, BusChoice  # noqa: E402
from hil.run_commands import RunPaths, flightsw_command  # noqa: E402
from hil.scenario import load_scenario  # noqa: E402
from hil.sim.truth import load_trace  # noqa: E402

REPO = Path(__file__).resolve().parent.parent

#: Lockstep, patient (a stalled host is no missed cycle), long enough for the ground's step to settle.
SCENARIO = """
schema = "scenario/1"
description = "nominal step, the ground sets another reference during the flight"
duration_s = 14.0
time_mode = "lockstep"
law = "dmpfc"

[reference]
schedule = [[0.0, 0.0], [1.0, 0.02]]

[acceptance]
must_be_stable = true
final_mode = "ACTIVE"

[sim]
fin_cmd_timeout_s = 1.5
fcc_watchdog_s = 2.0
"""
GROUND_REFERENCE_RAD = 0.03
#: The ground sets its reference once this many ATTITUDE came (10 per simulated second: after the schedule's step).
ATTITUDES_BEFORE_SET = 15


def _namespaces_available() -> bool:
    from hil.netns import _probe_unshare
    try:
        _probe_unshare()
    except (RuntimeError, OSError, subprocess.SubprocessError):
        return False
    return True


def _clean_env() -> dict[str, str]:
    env = dict(os.environ)
    for key in ("HIL_RUN_FRESH_NETNS", RELAY_DIR_ENV, RELAY_PID_ENV):
        env.pop(key, None)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return env


@pytest.mark.skipif(not _namespaces_available(), reason="no network namespaces here (unshare -n refused)")
def test_ground_station_outside_the_namespace_watches_and_sets_the_reference(tmp_path):
    scenario = tmp_path / "ground_step.toml"
    scenario.write_text(SCENARIO)
    gcs = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    gcs.bind(("127.0.0.1", 0))
    gcs.settimeout(0.2)
    port = gcs.getsockname()[1]
    out = tmp_path / "out"
    proc = subprocess.Popen(
        [sys.executable, "-m", "hil", "run", str(scenario), "--json", "--no-progress", "--out", str(out),
         "--bus-interface", "udp_multicast", "--netns", "fresh", "--mavlink", f"udpout:127.0.0.1:{port}"],
        cwd=REPO, env=_clean_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mav = mavlink.MAVLink(None, 255, 190)
    mav.robust_parsing = True
    seen: collections.Counter = collections.Counter()
    echoed = None
    set_sent = 0
    deadline = time.monotonic() + 300
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                data, vehicle = gcs.recvfrom(4096)
            except TimeoutError:
                continue
            for msg in mav.parse_buffer(data) or []:
                if msg.get_srcSystem() != 1:
                    continue
                seen[msg.get_type()] += 1
                # The echo of our set (the list the link sends once at start comes before it).
                if msg.get_type() == "PARAM_VALUE" and msg.param_id == "PITCH_REF_RAD" and set_sent:
                    echoed = msg.param_value
                if (echoed is None and seen["ATTITUDE"] >= ATTITUDES_BEFORE_SET
                        and seen["ATTITUDE"] % 5 == 0 and set_sent < 10):  # resent until echoed
                    gcs.sendto(mav.param_set_encode(1, 1, b"PITCH_REF_RAD", GROUND_REFERENCE_RAD,
                                                    mavlink.MAV_PARAM_TYPE_REAL32).pack(mav), vehicle)
                    set_sent += 1
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        gcs.close()
    assert "relayed out of the namespace" in stderr, stderr[-2000:]
    # The ground station saw the vehicle: packets crossed the relay out of the namespace ...
    assert seen["HEARTBEAT"] >= 2 and seen["ATTITUDE"] >= ATTITUDES_BEFORE_SET, (dict(seen), stderr[-2000:])
    # ... and its PARAM_SET crossed it into the namespace and was taken.
    assert echoed == pytest.approx(GROUND_REFERENCE_RAD, abs=1e-7), (dict(seen), stderr[-2000:])
    summary = json.loads(stdout)
    assert summary["errors"] == []
    relayed = summary["ground_link"]["relay"]
    assert relayed["host_side"]["to_udp"] >= seen["HEARTBEAT"] + seen["ATTITUDE"]
    assert relayed["host_side"]["to_unix"] >= 1 and relayed["netns_side"]["to_udp"] >= 1
    assert relayed["netns_side"]["to_unix"] == relayed["host_side"]["to_udp"]  # none lost between them
    # Lockstep: telemetry in simulated time (ATTITUDE at 10 Hz of flight time, give or take the start).
    assert seen["ATTITUDE"] == pytest.approx(10 * 14.0, abs=25)
    # The ground's reference is in the flight log, recorded in summary.json and scored against: a pass.
    _, cols = read_flight_log(out / "flight.log")
    assert cols["reference_rad"][-1] == pytest.approx(GROUND_REFERENCE_RAD, abs=1e-7)
    ref = summary["results"]["reference"]
    assert ref["source"] == "flight_log" and ref["differs_from_s"] >= 1.0
    assert ref["changes"][:2] == [[0.0, 0.0], [pytest.approx(1.0), 0.02]]  # the schedule's, flown first
    t_step, initial, size = ref["scored_step"]
    assert (initial, initial + size) == pytest.approx((0.02, GROUND_REFERENCE_RAD), abs=1e-7)
    assert t_step == pytest.approx(ref["differs_from_s"])
    assert summary["passed"] and proc.returncode == 0, summary["acceptance"]
    # Against the schedule alone the same flight would have failed (it ends at 0.03 rad, not 0.02).
    _, trace = load_trace(out / "sim_trace.npz")
    assert not is_stable(trace["theta_rad"], 0.02, 0.02)
    assert is_stable(trace["theta_rad"][trace["t_s"] >= t_step], GROUND_REFERENCE_RAD, size)


def test_relay_forwards_both_ways_counts_and_stops_on_eof(tmp_path):
    """The relay alone: UDP <-> unix datagrams, whole, counted; ends when its stop pipe closes."""
    import threading

    station = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    station.bind(("127.0.0.1", 0))
    station.settimeout(5)
    other = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    other.bind(str(tmp_path / "b.sock"))
    other.settimeout(5)
    stop_read, stop_write = os.pipe()
    ready: list[int] = []
    result: dict = {}
    thread = threading.Thread(target=lambda: result.update(relay(
        f"udpout:127.0.0.1:{station.getsockname()[1]}", str(tmp_path / "a.sock"), str(tmp_path / "b.sock"),
        stop_fd=stop_read, on_ready=ready.append)))
    thread.start()
    try:
        end = time.monotonic() + 10
        while not ready and time.monotonic() < end:
            time.sleep(0.01)
        for i in range(5):
            other.sendto(b"to-station %d" % i, str(tmp_path / "a.sock"))
            data, relay_addr = station.recvfrom(100)
            assert data == b"to-station %d" % i
        station.sendto(b"x" * 1500, relay_addr)
        assert other.recv(2000) == b"x" * 1500
    finally:
        os.close(stop_write)  # EOF: the relay ends
        thread.join(10)
        os.close(stop_read)
        station.close()
        other.close()
    assert not thread.is_alive()
    assert result == {"to_unix": 1, "to_udp": 5, "dropped_to_unix": 0, "dropped_to_udp": 0}
    assert not (tmp_path / "a.sock").exists()


def test_mavlink_option_default_url_and_lockstep_telemetry_inline(tmp_path):
    import argparse

    from hil.orchestrator import add_arguments

    p = argparse.ArgumentParser()
    add_arguments(p)
    assert p.parse_args(["nominal", "--mavlink"]).mavlink == DEFAULT_GROUND_URL == "udpout:127.0.0.1:14550"
    assert p.parse_args(["nominal"]).mavlink is None
    bus = BusChoice("socketcan", "vcan0", None, "test")
    paths = RunPaths(tmp_path)
    lock = flightsw_command(load_scenario("nominal"), bus, paths, ground_url="udpout:127.0.0.1:9")
    assert lock[lock.index("--mavlink") + 1] == "udpout:127.0.0.1:9" and 'mavlink.process="inline"' in lock
    real = flightsw_command(load_scenario("realtime_nominal"), bus, paths, ground_url="udpout:127.0.0.1:9")
    assert "--mavlink" in real and 'mavlink.process="inline"' not in real
    assert "--mavlink" not in flightsw_command(load_scenario("nominal"), bus, paths)


def test_bad_ground_url_is_a_config_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "hil", "run", "nominal", "--mavlink", "tcp:nowhere",
                           "--out", str(tmp_path)], cwd=REPO, env=_clean_env(), capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and "config error" in proc.stderr and "tcp:nowhere" in proc.stderr


def test_flown_reference_follows_the_schedule_unless_the_ground_set_one():
    from hil.scoring import flown_reference

    schedule = ((0.0, 0.0), (1.0, 0.02))
    t = np.arange(0, 500) * 0.01
    planned = np.where(t >= 1.0, 0.02, 0.0)
    same = flown_reference(schedule, t, planned)
    assert same["source"] == "schedule" and same["scored_step"] == (1.0, 0.0, 0.02)
    ground = np.where(t >= 3.0, 0.05, planned)
    diff = flown_reference(schedule, t, ground)
    assert diff["source"] == "flight_log" and diff["differs_from_s"] == pytest.approx(3.0)
    assert diff["changes"] == [[0.0, 0.0], [1.0, 0.02], [pytest.approx(3.0), 0.05]]
    assert diff["scored_step"] == (pytest.approx(3.0), 0.02, pytest.approx(0.03))


def _started_relays(monkeypatch, tmp_path) -> list:
    """Behind a (pretended) host-side relay: ``hil run --mavlink`` starts the namespace's side; record it."""
    import hil.ground_relay

    started = []
    real_start = hil.ground_relay.start_netns_side

    def recording(directory, counts_path):
        relay_side = real_start(directory, counts_path)
        started.append(relay_side[0])
        return relay_side

    monkeypatch.setattr(hil.ground_relay, "start_netns_side", recording)
    relay_dir = tmp_path / "relay"
    relay_dir.mkdir()
    monkeypatch.setenv(RELAY_DIR_ENV, str(relay_dir))
    monkeypatch.delenv(RELAY_PID_ENV, raising=False)
    return started


def _open_fds() -> set[str]:
    return set(os.listdir("/proc/self/fd"))


@pytest.mark.bus
def test_a_recorder_that_cannot_start_leaves_nothing_running(bus_config, tmp_path, monkeypatch, capsys):
    """The bus log cannot be written, with the ground-link relay already up: the run ends at once,
    cannot start (3), saying why, and the relay, its sockets and the recorder's bus are all gone."""
    import argparse
    import threading

    from hil.orchestrator import add_arguments, main

    started = _started_relays(monkeypatch, tmp_path)
    p = argparse.ArgumentParser()
    add_arguments(p)
    unwritable = tmp_path / "no_such_dir" / "bus.asc"
    argv = ["nominal", "--mavlink", "udpout:127.0.0.1:9", "--record-bus", str(unwritable), "--no-progress",
            "--out", str(tmp_path / "run"), "--bus-interface", bus_config.interface,
            "--bus-channel", bus_config.channel]
    if "port" in bus_config.options:
        argv += ["--bus-port", str(bus_config.options["port"])]
    fds, threads = _open_fds(), threading.active_count()
    status = main(p.parse_args(argv))
    err = capsys.readouterr().err
    assert status == 3, err
    assert f"cannot run: --record-bus {unwritable}: cannot write the bus log" in err
    assert len(started) == 1 and started[0].poll() is not None  # the relay was up, and is stopped
    assert not (tmp_path / "relay" / "netns.sock").exists()
    assert _open_fds() == fds and threading.active_count() == threads


@pytest.mark.bus
def test_a_bus_log_format_python_can_cannot_write_is_a_config_error_with_nothing_left(bus_config, tmp_path,
                                                                                   monkeypatch):
    from flightsw.base.errors import EXIT_BAD_INPUT, ConfigError
    from hil.orchestrator import run_scenario

    started = _started_relays(monkeypatch, tmp_path)
    bus = BusChoice(bus_config.interface, bus_config.channel, bus_config.options.get("port"), "test")
    fds = _open_fds()
    with pytest.raises(ConfigError, match="--record-bus .*bus.nosuch") as caught:
        run_scenario(load_scenario("nominal"), bus, tmp_path / "run", airframe_path="configs/airframe.toml",
                     record_bus=str(tmp_path / "bus.nosuch"), show_progress=False,
                     ground_url="udpout:127.0.0.1:9")
    assert caught.value.exit_status == EXIT_BAD_INPUT
    assert len(started) == 1 and started[0].poll() is not None
    assert _open_fds() == fds
