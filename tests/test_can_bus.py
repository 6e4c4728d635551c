"""Bus plumbing: open_bus, the network rule, namespaces, frames between processes.

Multi-process tests use the `bus_config` bus (vcan0, or udp_multicast inside
tools/netns-run) and skip with the reason elsewhere:

    tools/netns-run .venv/bin/pytest tests/test_can_bus.py -q
"""

from __future__ import annotations

import gc
import json
import logging
import os
import shutil
import socket
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import can
import pytest

from flightsw.base.errors import BusUnavailableError
from flightsw.devices import can_bus, can_receiver
from flightsw.devices import can_codec as cf
from flightsw.devices import can_icd as icd
from hil import netns

REPO = Path(__file__).resolve().parent.parent
RECV_TIMEOUT_S = 5.0


# --- the network rule ---------------------------------------------------------------
def test_udp_multicast_refusal_rule():
    assert can_bus.udp_multicast_refusal(("lo",)) is None
    for names in (("lo", "eth0"), ("eth0",), ("lo", "ifb0", "wlan0"), ()):
        reason = can_bus.udp_multicast_refusal(names)
        assert reason is not None and "tools/netns-run" in reason


def test_private_namespace_is_only_lo():
    names = can_bus.network_interface_names()
    assert "lo" in names
    assert can_bus.private_network_namespace() == (names == ("lo",))


def test_open_udp_multicast_obeys_the_network_rule(udp_multicast_endpoint):
    group, port = udp_multicast_endpoint
    if can_bus.private_network_namespace():
        with can_bus.open_bus("udp_multicast", group, port=port) as bus:
            assert bus.protocol is can.CanProtocol.CAN_20
    else:
        with pytest.raises(RuntimeError, match="tools/netns-run"):
            can_bus.open_bus("udp_multicast", group, port=port)


def test_choose_default_bus_is_consistent():
    interface, channel, reason = can_bus.choose_default_bus()
    if can_bus.vcan_available():
        assert (interface, channel) == ("socketcan", "vcan0")
    else:
        assert (interface, channel) == ("udp_multicast", "239.74.163.2")
        assert ("private network namespace" in reason) and (
            ("tools/netns-run" in reason) != can_bus.private_network_namespace()
        )


def test_open_bus_refuses_bad_arguments():
    with pytest.raises(ValueError, match="unknown CAN interface"):
        can_bus.open_bus("no_such_interface", "x")
    with pytest.raises(ValueError, match="not an IP address"):
        can_bus.open_bus("udp_multicast", "vcan0")
    with pytest.raises(ValueError, match="not a multicast group"):
        can_bus.open_bus("udp_multicast", "127.0.0.1")


def test_socketcan_missing_channel_is_a_clear_error():
    with pytest.raises(BusUnavailableError, match="vcan-up.sh"):
        can_bus.open_bus("socketcan", "dmpfc_nocan0")


# --- single-process component test on python-can's virtual bus -----------------------
def test_virtual_bus_carries_icd_frames_without_self_reception():
    channel = f"dmpfc-{os.getpid()}-{time.monotonic_ns()}"
    with can_bus.open_bus("virtual", channel) as gyro, can_bus.open_bus("virtual", channel) as fcc:
        rx = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID])
        for seq in range(5):
            data = icd.encode_gyro_pitch_rate(0.1 * seq, seq)
            gyro.send(can.Message(arbitration_id=cf.GYRO_PITCH_RATE_ID, data=data, is_extended_id=False))
            msg = fcc.recv(timeout=1.0)
            assert msg is not None
            sample = rx.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
            assert sample is not None and sample.seq == seq
        assert gyro.recv(timeout=0.05) is None
        assert rx.counters()["accepted"] == 5


# --- udp_multicast specifics (private namespace only) ----------------------------------
@pytest.fixture
def udp_endpoint(udp_multicast_endpoint):
    if not can_bus.private_network_namespace():
        pytest.skip("udp_multicast only inside a private network namespace: run through tools/netns-run")
    return udp_multicast_endpoint


def test_udp_multicast_does_not_hear_itself(udp_endpoint):
    group, port = udp_endpoint
    with can_bus.open_bus("udp_multicast", group, port=port) as a, can_bus.open_bus(
        "udp_multicast", group, port=port
    ) as b:
        frame = can.Message(arbitration_id=0x101, data=icd.encode_fin_cmd((0.0,) * 4, 1), is_extended_id=False)
        a.send(frame)
        got = b.recv(timeout=1.0)
        assert got is not None and bytes(got.data) == bytes(frame.data) and got.arbitration_id == 0x101
        assert a.recv(timeout=0.1) is None
        b.send(frame)
        assert a.recv(timeout=1.0) is not None
        assert b.recv(timeout=0.1) is None


def test_udp_multicast_own_echoes_do_not_hide_queued_frames(udp_endpoint):
    # A draining poll, recv(0.0), must reach a peer's frame queued behind our own echoes.
    # A blocking recv would not show it (python-can retries until its timeout runs out), so the
    # poll comes once all four datagrams are queued: a third bus on the group, the witness, has
    # the gyro's frame. Loopback multicast queues a datagram at every member in one pass of the
    # kernel's delivery, after the echoes sent before it: once the witness has it, so has the FCC.
    group, port = udp_endpoint
    with can_bus.open_bus("udp_multicast", group, port=port) as fcc, can_bus.open_bus(
        "udp_multicast", group, port=port
    ) as gyro, can_bus.open_bus("udp_multicast", group, port=port) as witness:
        for seq in range(3):
            fcc.send(can.Message(arbitration_id=0x101, data=icd.encode_fin_cmd((0.0,) * 4, seq), is_extended_id=False))
        gyro.send(can.Message(arbitration_id=0x100, data=icd.encode_gyro_pitch_rate(0.2, 7), is_extended_id=False))
        heard = [witness.recv(timeout=RECV_TIMEOUT_S)]
        while heard[-1] is not None and heard[-1].arbitration_id != 0x100 and len(heard) < 4:
            heard.append(witness.recv(timeout=RECV_TIMEOUT_S))
        assert heard[-1] is not None and heard[-1].arbitration_id == 0x100, heard
        got = fcc.recv(timeout=0.0)
        assert got is not None and got.arbitration_id == 0x100
        assert fcc.recv(timeout=0.0) is None


def test_udp_multicast_receive_own_messages_on_request(udp_endpoint):
    group, port = udp_endpoint
    with can_bus.open_bus("udp_multicast", group, port=port, receive_own_messages=True) as bus:
        bus.send(can.Message(arbitration_id=0x100, data=bytes(8), is_extended_id=False))
        assert bus.recv(timeout=1.0) is not None


def test_udp_multicast_shuts_down_cleanly(udp_endpoint, caplog):
    group, port = udp_endpoint
    caplog.set_level(logging.WARNING, logger="can")
    bus = can_bus.open_bus("udp_multicast", group, port=port)
    bus.shutdown()
    bus.shutdown()  # idempotent
    # A failed open (port held by a socket without SO_REUSEADDR) must not leave a half-open bus.
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as blocker:
        blocker.bind(("", port))
        with pytest.raises(BusUnavailableError, match="multicast route"):
            can_bus.open_bus("udp_multicast", group, port=port)
    del bus
    gc.collect()
    assert not [r for r in caplog.records if "not properly shut down" in r.getMessage()]


# --- two processes on a real bus ----------------------------------------------------
# The child plays the gyro node in lockstep: sample k, then wait for FIN_CMD k.
# After sample 10 it also sends one frame of each bad kind.
GYRO_NODE = textwrap.dedent(
    """
    import json, sys, time
    import can
    from flightsw.devices import can_bus
    from flightsw.devices import can_codec as cf
    from flightsw.devices import can_icd as icd
    from flightsw.devices import can_receiver

    cfg = json.loads(sys.argv[1])
    n = cfg["samples"]
    received = []
    rx = can_receiver.FrameReceiver([cf.FIN_CMD_ID])

    def send(frame_id, data):
        bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False))

    with can_bus.open_bus(cfg["interface"], cfg["channel"], **cfg["options"]) as bus:
        print("ready", flush=True)
        sys.stdin.readline()  # the test is listening
        for k in range(n):
            rate = 0.001 * (k - n // 2)
            good = icd.encode_gyro_pitch_rate(rate, k % 256)
            send(cf.GYRO_PITCH_RATE_ID, good)
            if k == 10:
                bad = bytearray(icd.encode_gyro_pitch_rate(rate, (k + 1) % 256))
                bad[0] ^= 0x01
                send(cf.GYRO_PITCH_RATE_ID, bytes(bad))  # crc
                send(cf.GYRO_PITCH_RATE_ID, good[:6])  # length
                send(cf.GYRO_PITCH_RATE_ID, good)  # stale counter
                send(0x555, good)  # unknown id
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                msg = bus.recv(timeout=deadline - time.monotonic())
                if msg is None:
                    break
                frame = rx.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
                if frame is not None and frame.seq == k % 256:
                    received.append(list(frame.fins_rad))
                    break
            else:
                break
    print(json.dumps({"received": received, "counters": rx.counters()}), flush=True)
    """
)


@pytest.mark.bus
def test_lockstep_exchange_between_two_processes(bus_config):
    samples = 40
    cfg = {
        "interface": bus_config.interface,
        "channel": bus_config.channel,
        "options": bus_config.options,
        "samples": samples,
    }
    with can_bus.open_bus(bus_config.interface, bus_config.channel, **bus_config.options) as fcc:
        child = subprocess.Popen(
            [sys.executable, "-c", GYRO_NODE, json.dumps(cfg)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=REPO,
        )
        try:
            assert child.stdout.readline().strip() == "ready", child.stderr.read()
            child.stdin.write("go\n")
            child.stdin.flush()
            rx = can_receiver.FrameReceiver([cf.GYRO_PITCH_RATE_ID])
            commanded = []
            while rx.counters()["accepted"] < samples:
                msg = fcc.recv(timeout=RECV_TIMEOUT_S)
                assert msg is not None, f"no frame after {rx.counters()}"
                sample = rx.accept(msg.arbitration_id, msg.data, msg.is_extended_id)
                if sample is None:
                    continue
                d = 10.0 * sample.pitch_rate_rad_s  # a pure pitch command, (+d, +d, -d, -d)
                fins = (d, d, -d, -d)
                commanded.append(icd.decode_fin_frame(icd.encode_fin_cmd(fins, sample.seq)).fins_rad)
                fcc.send(
                    can.Message(
                        arbitration_id=cf.FIN_CMD_ID, data=icd.encode_fin_cmd(fins, sample.seq), is_extended_id=False
                    )
                )
            out, err = child.communicate(timeout=10)
        finally:
            if child.poll() is None:
                child.kill()
                child.wait()
    assert child.returncode == 0, err
    report = json.loads(out.strip().splitlines()[-1])
    # The FCC dropped exactly the four bad frames, one of each kind, and heard no FIN_CMD of its own.
    fcc_counts = rx.counters()
    assert fcc_counts == dict.fromkeys(fcc_counts, 0) | {
        "accepted": samples,
        "crc": 1,
        "length": 1,
        "stale_counter": 1,
        "unknown_id": 1,
    }
    # The gyro node got every command, in order, and never its own gyro frames.
    assert [tuple(f) for f in report["received"]] == commanded
    assert report["counters"]["accepted"] == samples
    assert report["counters"]["unknown_id"] == 0
    assert "not properly shut down" not in err


@pytest.mark.vcan
def test_socketcan_vcan0_round_trip(vcan_channel):
    with can_bus.open_bus("socketcan", vcan_channel) as a, can_bus.open_bus("socketcan", vcan_channel) as b:
        data = icd.encode_fin_pos((0.01, 0.01, -0.01, -0.01), 9)
        a.send(can.Message(arbitration_id=cf.FIN_POS_ID, data=data, is_extended_id=False))
        msg = b.recv(timeout=1.0)
        assert msg is not None and bytes(msg.data) == data
        assert can_receiver.FrameReceiver([cf.FIN_POS_ID]).accept(msg.arbitration_id, msg.data) is not None
        assert a.recv(timeout=0.05) is None


# --- namespace plumbing ------------------------------------------------------------
def test_isolated_command_shape():
    cmd = netns.isolated_command(["prog", "arg with space", "$HOME"])
    assert cmd[0] == "unshare" and "--net" in cmd
    i = cmd.index("-c")
    assert cmd[i - 1] == "sh" and cmd[i + 2] == "sh"
    assert "ip link set lo up" in cmd[i + 1] and "224.0.0.0/4 dev lo" in cmd[i + 1]
    assert cmd[i + 1].endswith('exec "$@"')
    assert cmd[i + 3 :] == ["prog", "arg with space", "$HOME"]
    with pytest.raises(ValueError, match="non-empty"):
        netns.isolated_command([])


def _unshare_works() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(netns.isolated_command(["true"]), capture_output=True, check=False).returncode == 0


needs_unshare = pytest.mark.skipif(not _unshare_works(), reason="unshare -n is not permitted here")

REPORT_NAMESPACE = (
    "import json, os, socket, sys;"
    "print(json.dumps({'names': [n for _, n in socket.if_nameindex()],"
    " 'sys_class_net': sorted(os.listdir('/sys/class/net')), 'argv': sys.argv[1:]}))"
)


@needs_unshare
def test_isolated_command_runs_with_only_lo_and_a_multicast_route():
    out = subprocess.run(
        netns.isolated_command([sys.executable, "-c", REPORT_NAMESPACE, "a b", "$x"]),
        capture_output=True,
        text=True,
        check=True,
    )
    report = json.loads(out.stdout)
    assert report == {"names": ["lo"], "sys_class_net": ["lo"], "argv": ["a b", "$x"]}
    assert "dev lo" in subprocess.run(
        netns.isolated_command(["ip", "route", "get", "239.74.163.2"]), capture_output=True, text=True, check=True
    ).stdout


@needs_unshare
def test_netns_run_script():
    out = subprocess.run(
        [str(REPO / "tools" / "netns-run"), sys.executable, "-c", REPORT_NAMESPACE, "x"],
        capture_output=True,
        text=True,
        check=True,
    )
    assert json.loads(out.stdout) == {"names": ["lo"], "sys_class_net": ["lo"], "argv": ["x"]}
    usage = subprocess.run([str(REPO / "tools" / "netns-run")], capture_output=True, text=True, check=False)
    assert usage.returncode == 2 and "usage" in usage.stderr


@needs_unshare
def test_reexec_in_private_netns(tmp_path):
    script = tmp_path / "isolated_program.py"
    script.write_text(
        "import json, os, sys\n"
        "from hil.netns import reexec_in_private_netns, NETNS_ENV_VAR\n"
        "from flightsw.devices.can_bus import private_network_namespace\n"
        "reexec_in_private_netns()\n"
        "print(json.dumps({'private': private_network_namespace(), 'argv': sys.argv[1:]}))\n"
    )
    env = {k: v for k, v in os.environ.items() if k != netns.NETNS_ENV_VAR}
    out = subprocess.run(
        [sys.executable, str(script), "--flag", "two words"], capture_output=True, text=True, env=env, check=True
    )
    assert json.loads(out.stdout) == {"private": True, "argv": ["--flag", "two words"]}


def test_reexec_loop_guard(tmp_path):
    if can_bus.private_network_namespace():
        pytest.skip("already in a private namespace: reexec returns at once, the guard is not reached")
    script = tmp_path / "guarded.py"
    script.write_text("from hil.netns import reexec_in_private_netns\nreexec_in_private_netns()\n")
    env = dict(os.environ, **{netns.NETNS_ENV_VAR: "1"})
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=env, check=False)
    assert out.returncode != 0 and "refusing to loop" in out.stderr
