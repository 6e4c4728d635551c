"""The ground link in its own process (flightsw.ground.process, flightsw.ground.wire).

The flight side (`GroundPort`, the real topology on python-can's virtual
bus) runs in the test process, driven tick by tick; the ground-link process
is a real OS process; the ground station is pymavlink on a loopback socket.
"""

from __future__ import annotations

import dataclasses
import gc
import json
import mmap
import os
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import time

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402
from test_ground_link import KEY, START_TIMEOUT_S, GroundStation, GyroPlayer, _text  # noqa: E402

from flightsw.app.config import load_flight  # noqa: E402
from flightsw.app.topology import build_flight_software  # noqa: E402
from flightsw.app.vehicle_access import VehicleAccess  # noqa: E402
from flightsw.base.errors import GroundLinkStartError  # noqa: E402
from flightsw.control.modes import Mode  # noqa: E402
from flightsw.ground import vehicle as gv  # noqa: E402
from flightsw.ground import wire as gw  # noqa: E402
from flightsw.ground.params import param_of_value_field  # noqa: E402
from flightsw.ground.placement import PLACEMENTS  # noqa: E402
from flightsw.ground.port import GroundPort  # noqa: E402
from flightsw.ground.process import EarlyGroundProcess, RemoteVehicle  # noqa: E402
from flightsw.ground.settings import MavlinkSection  # noqa: E402
from flightsw.ground.signing import install_signing, write_signing_key  # noqa: E402


def _flight_software(name: str, url: str, **overrides):
    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": name},
                                 "log": {"path": ""}, "modes": {"auto_arm": False}, **overrides})
    return build_flight_software(cfg, ground_url=url)


def _fly_until(fs, gs, predicate, timeout_s=5.0, gyro=None, seen=None):
    """Control cycle + GroundPort call every ~10 ms until a message satisfies ``predicate``
    (looked for in ``seen`` first; everything received is added to it)."""
    if seen:  # it may have come with an earlier message
        found = next((m for m in seen if predicate(m)), None)
        if found is not None:
            return found
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if gyro is not None:
            gyro.sample()
        fs.loop(None)
        fs.ground_link(None)
        batch = gs.poll(0.01)
        if seen is not None:
            seen.extend(batch)
        found = next((m for m in batch if predicate(m)), None)
        if found is not None:
            return found
    return None


def _wait_until(predicate, what: str, timeout_s: float = 10.0, poll_s: float = 0.02) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < end, f"timed out after {timeout_s} s waiting for {what}"
        time.sleep(poll_s)


def _is(kind, where=lambda m: True):
    return lambda m: m.get_type() == kind and where(m)


@pytest.fixture
def port(request):
    gs = GroundStation()
    name = f"gp-{request.node.name}-{os.getpid()}"
    fs = _flight_software(name, gs.url)
    gyro = GyroPlayer(name)
    yield fs, gs, gyro
    gyro.close()
    fs.close()
    gs.close()


# ------------------------------------------------------------ the records
def test_state_snapshot_and_records_round_trip(tmp_path):
    fs = _flight_software(f"gp-rt-{os.getpid()}", "udpout:127.0.0.1:9", mavlink={"process": "inline"})
    try:
        access = VehicleAccess(fs.config, fs.loop)
        fs.loop.fins = (0.01, -0.02, 0.03, -0.04)
        fs.loop.reference_rad = 0.125
        flat = access.flat()
        shm = mmap.mmap(-1, gw.SHM_SIZE)
        gw.write_crc_region(shm, gw.STATE_OFFSET, gw.pack_state(7, flat))
        body = gw.read_crc_region(shm, gw.STATE_OFFSET, gw.STATE_SIZE)
        seq, state = gw.unpack_state(body)
        assert seq == 7 and state == access.state()
        assert state.fins == (0.01, -0.02, 0.03, -0.04) and state.reference_rad == 0.125
        assert state.mode == Mode.BOOT and len(state.params) == gv.N_PARAMS
        # A region caught mid-write (here: one byte changed) is refused, not misread.
        shm[gw.STATE_OFFSET + 20] ^= 0xFF
        assert gw.read_crc_region(shm, gw.STATE_OFFSET, gw.STATE_SIZE) is None
        # Requests, replies, events, counters.
        assert gw.unpack_request(gw.pack_request(5, gv.REQ_PARAM_SET, 2, 0.04)) == (5, 4, 2, 0.04)
        reply = gv.Reply(gv.RESULT_DENIED, 0b11, tuple(float(i) for i in range(gv.N_PARAMS)))
        assert gw.unpack_reply(gw.pack_reply(9, reply)) == (9, reply)
        assert gw.unpack_event(gw.pack_event(4, "fin servos: no FIN_POS ä")) == (4, "fin servos: no FIN_POS ä")
        counters = {name: i * 1000 for i, name in enumerate(gw.COUNTER_NAMES)}
        assert gw.unpack_counters(gw.pack_counters(counters)) == counters
        # A parameter set: the reply says what changed (PITCH_REF_RAD also switches REF_SOURCE).
        out = access.execute(gv.REQ_PARAM_SET, 0, 0.04)
        assert out.result == gv.RESULT_ACCEPTED and out.reason == 0b11
        assert out.params[0] == pytest.approx(0.04) and out.params[1] == 1.0
        assert access.execute(gv.REQ_PARAM_SET, 2, 9.0).result == gv.RESULT_DENIED
        assert access.execute(gv.REQ_PARAM_SET, 99, 0.0).result == gv.RESULT_DENIED
        assert access.execute(gv.REQ_ARM, 0, 0.0)[:2] == (gv.RESULT_DENIED, gv.DENY_NO_GYRO)
        assert access.execute(gv.REQ_SET_MODE, 3, 0.0)[:2] == (gv.RESULT_DENIED, gv.DENY_MODE)
        assert access.execute(77, 0, 0.0).result == gv.RESULT_UNSUPPORTED
    finally:
        fs.close()


# ------------------------------------------------------------ the process
def test_ground_link_process_serves_the_station(port):
    fs, gs, gyro = port
    g = fs.ground_link
    assert isinstance(g, GroundPort) and g.pid != os.getpid()
    assert _fly_until(fs, gs, _is("HEARTBEAT", lambda m: m.custom_mode == Mode.STANDBY),
                      START_TIMEOUT_S) is not None
    # The ground-link process runs at normal priority, whatever the flight software has.
    assert os.sched_getscheduler(g.pid) == os.SCHED_OTHER
    # Parameter set: the value and the one it switched, and the loop has it.
    gs.mav.param_set_send(1, 1, b"PITCH_REF_RAD", 0.04, mavlink.MAV_PARAM_TYPE_REAL32)
    seen = []
    assert _fly_until(fs, gs, _is("PARAM_VALUE", lambda m: _text(m.param_id) == "REF_SOURCE"),
                      seen=seen) is not None
    values = {_text(m.param_id): float(param_of_value_field(m.param_value)) if m.param_type == 6
              else m.param_value for m in seen if m.get_type() == "PARAM_VALUE"}
    assert values["PITCH_REF_RAD"] == pytest.approx(0.04) and values["REF_SOURCE"] == 1.0
    assert fs.loop.reference_override == pytest.approx(0.04)
    # Refused set: the unchanged value; arm without gyro: denied with its reason and text.
    gs.mav.param_set_send(1, 1, b"FIN_LIMIT_RAD", 9.0, mavlink.MAV_PARAM_TYPE_REAL32)
    pv = _fly_until(fs, gs, _is("PARAM_VALUE", lambda m: _text(m.param_id) == "FIN_LIMIT_RAD"))
    assert pv.param_value == pytest.approx(0.05) and fs.loop.fin_limit_rad == 0.05
    gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    seen = []
    ack = _fly_until(fs, gs, _is("COMMAND_ACK"), seen=seen)
    assert (ack.result, ack.result_param2) == (mavlink.MAV_RESULT_DENIED, gv.DENY_NO_GYRO)
    assert _fly_until(fs, gs, _is("STATUSTEXT", lambda m: "arm denied" in _text(m.text)),
                      seen=seen) is not None
    # With good gyro samples: armed, active, and the HEARTBEAT says so at once.
    for _ in range(3):  # the gyro stream is trusted from its second sample (INIT, then VALID)
        gyro.sample()
        fs.loop(None)
        fs.ground_link(None)
    gs.mav.command_long_send(1, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
    ack = _fly_until(fs, gs, _is("COMMAND_ACK"), gyro=gyro)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    assert _fly_until(fs, gs, _is("HEARTBEAT", lambda m: m.custom_mode == Mode.ACTIVE),
                      gyro=gyro) is not None
    att = _fly_until(fs, gs, _is("ATTITUDE"), gyro=gyro)
    assert att.pitch == pytest.approx(fs.loop.ctrl_state.pitch_rad, abs=1e-6)
    # The flight side's call leaves no garbage cycles (the executive runs with gc frozen).
    gc.collect()
    gc.disable()
    try:
        for _ in range(300):
            g(None)
        assert gc.collect() < 50
    finally:
        gc.enable()
    counters = g.counters()
    assert counters["rx_messages"] >= 4 and counters["tx_messages"] > 10
    assert counters["events_dropped"] == counters["replies_dropped"] == counters["restarts"] == 0


def test_a_ground_link_process_started_early_is_taken_over_or_ends_unused():
    """flightsw run starts the ground-link process before it builds the rest (pymavlink loads meanwhile).
    Taken over, it serves the station like one started by the port; left unused (boot failed
    first), it ends when its socket closes."""
    unused = EarlyGroundProcess()
    _, _, proc = unused._parts  # the process, to watch it end
    unused.close()
    assert proc.poll() == 0
    gs = GroundStation()
    cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": f"early-{os.getpid()}"},
                                 "log": {"path": ""}, "modes": {"auto_arm": False}})
    early = EarlyGroundProcess()
    early_pid = early._parts[2].pid
    fs = build_flight_software(cfg, ground_url=gs.url, early_ground=early)
    try:
        assert isinstance(fs.ground_link, GroundPort) and fs.ground_link.pid == early_pid
        assert _fly_until(fs, gs, _is("HEARTBEAT", lambda m: m.custom_mode == Mode.STANDBY),
                          START_TIMEOUT_S) is not None
        early.close()  # taken over: closing it does nothing
        assert fs.ground_link.counters()["state_torn_reads"] == 0  # its first state came before its settings
        assert _fly_until(fs, gs, _is("ATTITUDE"), START_TIMEOUT_S) is not None
    finally:
        fs.close()
        gs.close()


def test_ground_link_process_is_restarted_after_a_crash(port):
    fs, gs, gyro = port
    g = fs.ground_link
    assert _fly_until(fs, gs, _is("HEARTBEAT"), START_TIMEOUT_S) is not None
    first = g.pid
    old_port = g.local_port
    # The ground side publishes its counters 10 times a second.
    _wait_until(lambda: g.counters()["tx_messages"] > 0, "counters published")
    sent_before = g.counters()["tx_messages"]
    os.kill(first, signal.SIGKILL)
    deadline = time.monotonic() + 5
    while g.pid == first and time.monotonic() < deadline:
        fs.loop(None)
        g(None)  # publishing into memory nobody reads: nothing breaks
        g.check()
        time.sleep(0.01)
    assert g.pid not in (None, first) and g.restarts == 1
    # The restart does not wait for the new process: check() returned before its start record.
    assert g._starting
    assert any("ground link process exited" in text for _, text in g.events.queue)  # the port's own text
    # Telemetry flows again from the new process, from the same port, and it still answers.
    while g._starting and time.monotonic() < deadline + START_TIMEOUT_S:
        g.check()  # takes the new process's start record
        time.sleep(0.05)
    assert _fly_until(fs, gs, _is("HEARTBEAT"), START_TIMEOUT_S) is not None
    assert g.local_port == old_port and gs.peer[1] == old_port
    gs.mav.param_request_read_send(1, 1, b"DMPFC_H", -1)
    assert _fly_until(fs, gs, _is("PARAM_VALUE", lambda m: _text(m.param_id) == "DMPFC_H"),
                      START_TIMEOUT_S) is not None
    assert g.counters()["restarts"] == 1
    assert g.counters()["tx_messages"] > sent_before  # summed over both processes


def test_a_link_that_cannot_start_is_a_clear_error():
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    url = f"udpin:127.0.0.1:{taken.getsockname()[1]}"
    try:
        with pytest.raises(GroundLinkStartError, match=r"ground link 'udpin:127\.0\.0\.1:\d+': .*in use"):
            _flight_software(f"gp-busy-{os.getpid()}", url)
    finally:
        taken.close()


def test_each_placement_keeps_pymavlink_where_it_belongs():
    """"separate" leaves pymavlink to the ground-link process; "inline" brings it into the flight process."""
    # The placements the config accepts are the table's.
    process = next(f for f in dataclasses.fields(MavlinkSection) if f.name == "process")
    assert tuple(process.metadata["choices"]) == tuple(PLACEMENTS) == ("separate", "inline")
    code = textwrap.dedent("""
        import sys
        from flightsw.app.config import load_flight
        from flightsw.app.topology import build_flight_software
        cfg = load_flight(overrides={"bus": {"interface": "virtual", "channel": sys.argv[2]},
                                     "log": {"path": ""}, "mavlink": {"process": sys.argv[1]}})
        fs = build_flight_software(cfg, ground_url="udpout:127.0.0.1:9")
        print(sorted({m.split(".")[0] for m in sys.modules} & {"pymavlink"}))
        fs.close()
    """)
    for placement, expected in (("separate", "[]"), ("inline", "['pymavlink']")):
        out = subprocess.run([sys.executable, "-c", code, placement, f"gp-pl-{os.getpid()}"],
                             capture_output=True, text=True, timeout=START_TIMEOUT_S + 10)
        assert out.returncode == 0, out.stderr
        assert out.stdout.strip() == expected, placement


def test_ground_link_process_ends_with_the_flight_software(tmp_path):
    gs = GroundStation()
    proc = subprocess.Popen([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                             "--can-channel", f"gp-end-{os.getpid()}", "--log", "",
                             "--mavlink", gs.url, "--duration", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp_path)
    try:
        assert gs.wait("HEARTBEAT", START_TIMEOUT_S) is not None
        children = _children(proc.pid)
        assert len(children) == 1
        child = children[0]
        assert "flightsw.ground.process" in open(f"/proc/{child}/cmdline").read()
        # Lean like the flight process: pymavlink, never numpy or the design stack (their
        # compiled parts would be mapped; python-control itself needs scipy's).
        mapped = open(f"/proc/{child}/maps").read()
        assert "/numpy/" not in mapped and "/scipy/" not in mapped and "/matplotlib/" not in mapped
        proc.kill()  # no clean shutdown: the socket pair's end of file stops the child
        proc.wait()
        deadline = time.monotonic() + 5
        while os.path.exists(f"/proc/{child}") and time.monotonic() < deadline:
            try:
                if open(f"/proc/{child}/stat").read().split()[2] == "Z":
                    break  # exited; a zombie until init reaps it
            except FileNotFoundError:
                break
            time.sleep(0.05)
        alive = os.path.exists(f"/proc/{child}") and open(f"/proc/{child}/stat").read().split()[2] != "Z"
        assert not alive, "the ground-link process outlived the flight software"
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        gs.close()


def _children(pid: int) -> list[int]:
    """The ground-link processes among the children of every thread of ``pid``.

    Told by their command line (``-m flightsw.ground.process``): the other child a
    ``flightsw run`` with a ground link has is its designer process (flightsw.app.designer),
    and a child caught between its fork and its exec still shows the parent's.
    """
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            out += open(f"/proc/{pid}/task/{task}/children").read().split()
        except FileNotFoundError:  # the thread ended
            pass
    return [int(c) for c in out if _is_ground_link(int(c))]


def _is_ground_link(pid: int) -> bool:
    try:
        return b"flightsw.ground.process" in open(f"/proc/{pid}/cmdline", "rb").read()
    except OSError:  # gone
        return False


def _cpu_load() -> subprocess.Popen:
    """Every CPU busy at normal priority: stress-ng where installed, else Python loops."""
    n = os.cpu_count() or 1
    if shutil.which("stress-ng"):
        cmd = ["stress-ng", "--cpu", str(n), "--timeout", "120s", "--quiet"]
    else:
        cmd = [sys.executable, "-c", f"import multiprocessing as m, itertools as i\n"
               f"[m.Process(target=lambda: [0 for _ in i.count()]).start() for _ in range({n})]"]
    return subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL)


def test_one_ground_link_process_under_load_and_a_slow_one_is_not_restarted(tmp_path):
    gs = GroundStation()
    load = _cpu_load()
    summary = tmp_path / "s.json"
    proc = subprocess.Popen([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                             "--can-channel", f"gp-load-{os.getpid()}", "--log", "",
                             "--mavlink", gs.url, "--duration", "60", "--summary-json",
                             str(summary)], stdout=subprocess.DEVNULL,
                            stderr=(tmp_path / "err").open("w"), cwd=tmp_path)
    seen = []  # every sample of the children, from the start (lock_memory is on as shipped)

    def sample_for(seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end and proc.poll() is None:
            seen.append(tuple(_children(proc.pid)))
            time.sleep(0.01)

    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        while time.monotonic() < deadline and not gs.poll(0.0):
            seen.append(tuple(_children(proc.pid)))
            time.sleep(0.005)
        sample_for(4.0)
        ground = {c for sample in seen for c in sample}
        assert len(ground) == 1 and max(map(len, seen)) == 1, set(seen)
        child = ground.pop()
        os.kill(child, signal.SIGSTOP)  # slow, not dead: 3 health checks pass
        sample_for(3.0)
        os.kill(child, signal.SIGCONT)
        gs.collect(0.3)  # what it sent before it stopped
        assert gs.wait("HEARTBEAT", 5.0) is not None  # the same process serves again
        sample_for(1.0)
    finally:
        os.killpg(load.pid, signal.SIGKILL)
        load.wait()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)
        gs.close()
    first = next(k for k, sample in enumerate(seen) if sample)  # none until it is spawned
    assert set(seen[first:]) == {(child,)}, set(seen)
    assert proc.returncode == 0 and json.loads(summary.read_text())["ground_link"]["restarts"] == 0


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs 2 CPUs to keep the link off the flight's")
def test_ground_link_process_keeps_off_the_flight_cpu(port):
    fs, gs, gyro = port
    g = fs.ground_link
    before = os.sched_getaffinity(0)
    everywhere = set(range(os.cpu_count()))
    try:
        os.sched_setaffinity(0, {0})  # as [realtime].cpu_affinity = [0] would, after the start
        deadline = time.monotonic() + 5
        while os.sched_getaffinity(g.pid) != everywhere - {0} and time.monotonic() < deadline:
            fs.loop(None)
            g(None)
            time.sleep(0.01)
        assert os.sched_getaffinity(g.pid) == everywhere - {0}
    finally:
        os.sched_setaffinity(0, before)


def test_a_stalled_flight_software_stops_the_telemetry(tmp_path):
    """No new snapshot for STATE_STALE_S: no state (so no HEARTBEAT), and a STATUSTEXT says why."""
    fs = _flight_software(f"gp-stale-{os.getpid()}", "udpout:127.0.0.1:9", mavlink={"process": "inline"})
    try:
        access = VehicleAccess(fs.config, fs.loop)
        shm = mmap.mmap(-1, gw.SHM_SIZE)
        now = [0]
        a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        vehicle = RemoteVehicle(shm, a, stale_s=1.0, clock_ns=lambda: now[0])
        assert vehicle.state is None  # nothing published yet
        gw.write_crc_region(shm, gw.STATE_OFFSET, gw.pack_state(1, access.flat()))
        assert vehicle.state == access.state()
        now[0] = 900_000_000
        assert vehicle.state is not None and vehicle.take_event() is None
        now[0] = 1_500_000_000  # 1.5 s without a new seq
        assert vehicle.state is None
        severity, text = vehicle.take_event()
        assert severity == 2 and "flight software not responding" in text
        gw.write_crc_region(shm, gw.STATE_OFFSET, gw.pack_state(2, access.flat()))
        assert vehicle.state is not None
        assert vehicle.take_event() == (5, "flight software responding again")
        a.close()
        b.close()
    finally:
        fs.close()


def test_a_burst_of_parameter_sets_is_served_over_several_calls(port):
    fs, gs, gyro = port
    assert _fly_until(fs, gs, _is("HEARTBEAT"), START_TIMEOUT_S) is not None
    values = [0.001 * k for k in range(1, 13)]
    for v in values:
        gs.mav.param_set_send(1, 1, b"PITCH_REF_RAD", v, mavlink.MAV_PARAM_TYPE_REAL32)
    seen = []
    _fly_until(fs, gs, lambda m: sum(x.get_type() == "PARAM_VALUE" and _text(x.param_id) == "PITCH_REF_RAD"
                                     for x in seen) >= len(values), seen=seen)
    answers = [m.param_value for m in seen
               if m.get_type() == "PARAM_VALUE" and _text(m.param_id) == "PITCH_REF_RAD"]
    assert answers == pytest.approx(values, abs=1e-7)  # every set answered, in order
    assert fs.loop.reference_override == pytest.approx(values[-1])


def test_a_restarted_link_refuses_a_replay_of_what_the_old_one_accepted(tmp_path, request):
    key_file = tmp_path / "fcc.key"
    write_signing_key(key_file, KEY)
    gs = GroundStation(key=KEY)
    name = f"gp-replay-{os.getpid()}"
    fs = _flight_software(name, gs.url, mavlink={"signing_key_file": str(key_file)})
    gyro = GyroPlayer(name)

    class Capture:
        data = b""

        def write(self, data):
            Capture.data = data

    signer = mavlink.MAVLink(Capture(), 255, 190)
    install_signing(signer, KEY)
    signer.param_set_send(1, 1, b"PITCH_REF_RAD", 0.03, mavlink.MAV_PARAM_TYPE_REAL32)
    signed_set = Capture.data
    try:
        g = fs.ground_link
        assert _fly_until(fs, gs, _is("HEARTBEAT"), START_TIMEOUT_S) is not None
        gs.send_raw(signed_set)
        assert _fly_until(fs, gs, _is("PARAM_VALUE", lambda m: _text(m.param_id) == "PITCH_REF_RAD"))
        assert fs.loop.reference_override == pytest.approx(0.03)
        fs.loop.reference_override = None  # so that an accepted replay would show
        # The ground side publishes its signed streams 10 times a second.
        _wait_until(lambda: g._signing_streams(), "signed streams published")
        first = g.pid
        os.kill(first, signal.SIGKILL)
        deadline = time.monotonic() + START_TIMEOUT_S
        while (g.pid == first or g._starting) and time.monotonic() < deadline:
            fs.loop(None)
            g(None)
            g.check()
            time.sleep(0.02)
        assert _fly_until(fs, gs, _is("HEARTBEAT"), START_TIMEOUT_S) is not None
        gs.send_raw(signed_set)  # the same bytes again, to the new process

        def refused() -> bool:
            fs.loop(None)
            g(None)
            gs.poll(0.01)
            return g.counters()["bad_signature_rejected"] >= 1
        _wait_until(refused, "the replay refused", poll_s=0.0)
        for _ in range(20):  # a request it let through would be served within these calls
            fs.loop(None)
            g(None)
            gs.poll(0.01)
        assert fs.loop.reference_override is None
    finally:
        gyro.close()
        fs.close()
        gs.close()
