"""``flightsw preflight``: each check on prepared /sys and /proc trees, and the command on this machine."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import can
import pytest

from flightsw.app import preflight as pf
from flightsw.app import preflight_can as pf_can
from flightsw.app import preflight_host as host
from flightsw.app import preflight_result as res
from flightsw.app import preflight_timing as timing
from flightsw.devices.can_bus import open_bus

REPO = Path(__file__).resolve().parents[1]


def make_can(sys_root: Path, channel: str = "can0", *, up: bool = True, state: str | None = "ERROR-ACTIVE",
             bitrate: int | None = 1_000_000, berr: str | None = "0 0", kind: str | None = None,
             type_: int = 280) -> Path:
    """A prepared ``class/net/<channel>`` in the layout of the module docstring."""
    d = sys_root / "class" / "net" / channel
    d.mkdir(parents=True)
    (d / "type").write_text(f"{type_}\n")
    (d / "flags").write_text("0x40081\n" if up else "0x40080\n")
    (d / "operstate").write_text("up\n" if up else "down\n")
    for name, value in (("can_state", state), ("bitrate", bitrate), ("berr_counter", berr), ("kind", kind)):
        if value is not None:
            (d / name).write_text(f"{value}\n")
    return d


def make_proc(proc_root: Path, cap_eff: int, rtprio: str = "0", memlock: str = "65536") -> Path:
    """A prepared ``self/status`` and ``self/limits``."""
    (proc_root / "self").mkdir(parents=True)
    (proc_root / "self" / "status").write_text(
        f"Name:\tpython\nCapInh:\t0000000000000000\nCapPrm:\t{cap_eff:016x}\nCapEff:\t{cap_eff:016x}\n")
    (proc_root / "self" / "limits").write_text(
        "Limit                     Soft Limit           Hard Limit           Units     \n"
        "Max cpu time              unlimited            unlimited            seconds   \n"
        f"Max locked memory         {memlock:<20} {memlock:<20} bytes     \n"
        f"Max realtime priority     {rtprio:<20} {rtprio:<20}                      \n")
    return proc_root


# -- can.interface ------------------------------------------------------------

def test_bus_off_fails_with_the_restart_fix(tmp_path):
    make_can(tmp_path, state="BUS-OFF", berr="248 0")
    c = pf_can.check_can_interface("socketcan", "can0", tmp_path)
    assert c.status == res.FAIL and "bus-off" in c.detail and "tx 248" in c.detail
    assert "ip link set can0 up type can bitrate 1000000 restart-ms 100" in c.fix


def test_missing_interface_fails_with_the_ip_link_fix(tmp_path):
    (tmp_path / "class" / "net").mkdir(parents=True)
    c = pf_can.check_can_interface("socketcan", "can0", tmp_path)
    assert c.status == res.FAIL and c.detail == "can0 is absent"
    assert "`sudo ip link set can0 up type can bitrate 1000000`" in c.fix


def test_down_fails_error_passive_warns_healthy_passes(tmp_path):
    make_can(tmp_path / "a", up=False)
    down = pf_can.check_can_interface("socketcan", "can0", tmp_path / "a")
    assert down.status == res.FAIL and "down" in down.detail and "ip link set can0 up" in down.fix
    make_can(tmp_path / "b", state="ERROR-PASSIVE", berr="130 5")
    passive = pf_can.check_can_interface("socketcan", "can0", tmp_path / "b")
    assert passive.status == res.WARN and "ERROR-PASSIVE" in passive.detail and "termination" in passive.fix
    make_can(tmp_path / "c")
    ok = pf_can.check_can_interface("socketcan", "can0", tmp_path / "c")
    assert ok.status == res.PASS and "1000000 bit/s" in ok.detail and "tx 0 rx 0" in ok.detail


def test_wrong_bit_rate_and_wrong_type_fail(tmp_path):
    make_can(tmp_path / "a", bitrate=500_000)
    c = pf_can.check_can_interface("socketcan", "can0", tmp_path / "a")
    assert c.status == res.FAIL and "500000" in c.detail and "bitrate 1000000" in c.fix
    # [bus].bitrate names the bus's rate instead of the ICD's.
    assert pf_can.check_can_interface("socketcan", "can0", tmp_path / "a", 500_000).status == res.PASS
    make_can(tmp_path / "b", type_=1)
    assert pf_can.check_can_interface("socketcan", "can0", tmp_path / "b").status == res.FAIL


def test_vcan_passes_as_virtual_and_simulation_buses_warn(tmp_path):
    make_can(tmp_path, "vcan0", state=None, bitrate=None, berr=None)
    c = pf_can.check_can_interface("socketcan", "vcan0", tmp_path)
    assert c.status == res.PASS and "virtual CAN" in c.detail
    sim = pf_can.check_can_interface("udp_multicast", "239.74.163.2", tmp_path)
    assert sim.status == res.WARN and "simulation bus" in sim.detail


def test_ip_details_take_precedence_on_a_real_interface(tmp_path):
    make_can(tmp_path, state=None, bitrate=None, berr=None)
    details = {"linkinfo": {"info_kind": "can", "info_data": {
        "state": "BUS-OFF", "berr_counter": {"tx": 256, "rx": 3}, "bittiming": {"bitrate": 1000000}}}}
    c = pf_can.check_can_interface("socketcan", "can0", tmp_path, details=details)
    assert c.status == res.FAIL and "tx 256 rx 3" in c.detail


# -- real-time permissions ------------------------------------------------------

def test_no_rt_permission_warns_with_the_fix(tmp_path):
    make_proc(tmp_path, cap_eff=0, rtprio="0", memlock="65536")
    rt, mem = host.check_realtime_permissions(tmp_path, 80, True)
    assert rt.name == "rt.sched_fifo" and rt.status == res.WARN and "CAP_SYS_NICE" in rt.detail
    assert "LimitRTPRIO=80" in rt.fix and "/etc/security/limits.d" in rt.fix
    assert mem.name == "rt.memlock" and mem.status == res.WARN and "LimitMEMLOCK=infinity" in mem.fix


def test_rt_permitted_by_capability_or_limit(tmp_path):
    make_proc(tmp_path / "caps", cap_eff=(1 << 23) | (1 << 14))
    assert [c.status for c in host.check_realtime_permissions(tmp_path / "caps", 80, True)] == [res.PASS] * 2
    make_proc(tmp_path / "limits", cap_eff=0, rtprio="99", memlock="unlimited")
    checks = host.check_realtime_permissions(tmp_path / "limits", 80, True)
    assert [c.status for c in checks] == [res.PASS] * 2 and "RLIMIT_RTPRIO 99" in checks[0].detail
    make_proc(tmp_path / "low", cap_eff=0, rtprio="50")
    assert host.check_realtime_permissions(tmp_path / "low", 80, False)[0].status == res.WARN
    assert host.check_realtime_permissions(tmp_path / "low", 40, False)[0].status == res.PASS


# -- kernel and CPUs ------------------------------------------------------------

def _cpus(sys_root: Path, governors: list[str] | None, isolated: str = "") -> None:
    cpu = sys_root / "devices" / "system" / "cpu"
    for i, governor in enumerate(governors or ["", ""]):
        (cpu / f"cpu{i}").mkdir(parents=True)
        if governors is not None:
            (cpu / f"cpu{i}" / "cpufreq").mkdir()
            (cpu / f"cpu{i}" / "cpufreq" / "scaling_governor").write_text(governor + "\n")
    (cpu / "isolated").write_text(isolated + "\n")


def test_governor_both_ways_and_absent(tmp_path):
    _cpus(tmp_path / "a", ["performance", "performance"])
    assert host.check_governor(tmp_path / "a").status == res.PASS
    _cpus(tmp_path / "b", ["performance", "powersave"])
    c = host.check_governor(tmp_path / "b")
    assert c.status == res.WARN and "cpu1 powersave" in c.detail and "scaling_governor" in c.fix
    _cpus(tmp_path / "c", None)
    assert host.check_governor(tmp_path / "c").detail == "no cpufreq (VM?)"


def test_preempt_rt_both_ways(tmp_path):
    sys_root, proc_root = tmp_path / "sys", tmp_path / "proc"
    (sys_root / "kernel").mkdir(parents=True)
    proc_root.mkdir()
    (proc_root / "version").write_text("Linux version 6.1.0 #1 SMP PREEMPT_DYNAMIC\n")
    c = host.check_preempt_rt(sys_root, proc_root)
    assert c.status == res.WARN and "PREEMPT_DYNAMIC" in c.detail and c.fix
    (proc_root / "version").write_text("Linux version 6.1.0-rt #1 SMP PREEMPT_RT\n")
    assert host.check_preempt_rt(sys_root, proc_root).status == res.PASS
    (proc_root / "version").write_text("Linux version 6.12.0 #1 SMP PREEMPT_DYNAMIC\n")
    (sys_root / "kernel" / "realtime").write_text("1\n")
    assert host.check_preempt_rt(sys_root, proc_root).status == res.PASS


def test_isolated_cpus_both_ways(tmp_path):
    _cpus(tmp_path / "none", None, "")
    c = host.check_isolated_cpus(tmp_path / "none", [])
    assert c.status == res.WARN and "isolcpus=1" in c.fix and "nohz_full=1" in c.fix
    _cpus(tmp_path / "one", None, "1")
    ok = host.check_isolated_cpus(tmp_path / "one", [1])
    assert ok.status == res.PASS and "isolated 1" in ok.detail
    outside = host.check_isolated_cpus(tmp_path / "one", [0])
    assert outside.status == res.WARN and "[0] not isolated" in outside.detail
    assert "cpu_affinity = [1]" in outside.fix


# -- log space -----------------------------------------------------------------

def test_free_space_thresholds(tmp_path):
    st = os.statvfs(tmp_path)
    free = st.f_bavail * st.f_frsize
    c = host.check_log_space(tmp_path, warn_bytes=2 * free + 2**30, fail_bytes=free + 2**30)
    assert c.status == res.FAIL and "MB free" in c.detail and "[log].path" in c.fix
    assert host.check_log_space(tmp_path, warn_bytes=free + 2**30, fail_bytes=0).status == res.WARN
    assert host.check_log_space(tmp_path, warn_bytes=0, fail_bytes=0).status == res.PASS
    assert not list(tmp_path.iterdir())  # the probe file is gone


def test_unwritable_or_missing_log_dir_fails(tmp_path):
    # Not even root can create a file in procfs (a chmod would not stop root).
    c = host.check_log_space(Path("/proc/self"))
    assert c.status == res.FAIL and "not writable" in c.detail
    missing = host.check_log_space(tmp_path / "nope")
    assert missing.status == res.FAIL and "mkdir -p" in missing.fix


# -- config, jitter --------------------------------------------------------------

def test_broken_config_fails_with_the_key(tmp_path):
    c, cfg = pf.check_config(None, {"realtime": {"sched_fifo_priority": 200}})
    assert cfg is None and c.status == res.FAIL and "sched_fifo_priority" in c.detail
    good, cfg = pf.check_config(None)
    assert good.status == res.PASS and cfg is not None


def test_jitter_verdict_thresholds():
    bare = {"p50": 5.0, "p99": 20.0, "max": 40.0}
    ok = timing.judge_jitter({"p50": 10.0, "p99": 900.0, "max": 2000.0}, bare, 0.01, "SCHED_FIFO 80")
    assert ok.status == res.PASS and "p99 ratio 45.00" in ok.detail
    assert timing.judge_jitter({"p50": 10.0, "p99": 1100.0, "max": 3000.0}, bare, 0.01, "x").status == res.WARN
    assert timing.judge_jitter({"p50": 10.0, "p99": 5100.0, "max": 9000.0}, bare, 0.01, "x").status == res.FAIL


def test_jitter_measures_both_loops_and_restores_the_policy():
    policy, cpus = os.sched_getscheduler(0), os.sched_getaffinity(0)
    c = timing.check_jitter(0.4, 0.01, 0.0002, 80, [])
    assert c.name == "timing.jitter" and "executive p50/p99/max" in c.detail and "bare loop" in c.detail
    assert os.sched_getscheduler(0) == policy and os.sched_getaffinity(0) == cpus


# -- can.heard and the command ---------------------------------------------------

def _preflight(*args: str, timeout: float = 180) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flightsw", "preflight", *args], cwd=REPO, capture_output=True,
                          text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(REPO)})


def test_on_this_machine_json_and_no_go_without_can0(tmp_path):
    if Path("/sys/class/net/can0").exists():
        pytest.skip("this machine has can0")
    out = _preflight("--json", "--skip-jitter", "--log-dir", str(tmp_path))
    assert out.returncode == 1, out.stderr[-2000:]
    doc = json.loads(out.stdout)
    by_name = {c["name"]: c for c in doc["checks"]}
    assert doc["go"] is False and by_name["can.interface"]["status"] == "FAIL"
    assert "ip link set can0 up" in by_name["can.interface"]["fix"]
    assert by_name["can.heard.gyro_pitch_rate"]["status"] == "WARN"
    assert all(set(c) == {"name", "status", "detail", "fix"} for c in doc["checks"])
    assert by_name["design"]["status"] == "PASS" and by_name["config"]["status"] == "PASS"


def test_broken_config_file_is_no_go_with_the_key(tmp_path):
    bad = tmp_path / "flight.toml"
    text = (REPO / "flightsw" / "configs" / "flight.toml").read_text()
    bad.write_text(text.replace('airframe = "airframe.toml"',
                                f'airframe = "{REPO / "flightsw" / "configs" / "airframe.toml"}"')
                   .replace("lock_memory = true", "lock_memory = true\nlock_memroy = true"))
    out = _preflight("--config", str(bad), "--skip-jitter")
    assert out.returncode == 1, out.stderr[-2000:]
    line = next(x for x in out.stdout.splitlines() if x.startswith("FAIL config"))
    assert "lock_memroy" in line and out.stdout.splitlines()[-1].startswith("NO-GO")


class _Nodes:
    """A gyro and fin servos on the bus: their frames from a second bus object, in a thread."""

    def __init__(self, bus_config, ids: tuple[int, ...]):
        self.bus = open_bus(bus_config.interface, bus_config.channel, **bus_config.options)
        self.ids = ids
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)

    def _run(self):
        k = 0
        while not self.stop.wait(0.01):
            for frame_id in self.ids:
                if frame_id < 0x700 or k % 20 == 0:  # NODE_STATUS more slowly, as the nodes do
                    self.bus.send(can.Message(arbitration_id=frame_id, data=bytes(8), is_extended_id=False))
            k += 1

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join()
        self.bus.shutdown()


def test_nodes_heard_and_not_heard(bus_config):
    with _Nodes(bus_config, (0x100, 0x702)):
        checks = pf_can.check_nodes_heard(bus_config.interface, bus_config.channel, 3.0, bus_config.options)
    status = {c.name: c.status for c in checks}
    assert status == {"can.heard.gyro_pitch_rate": "PASS", "can.heard.node_status.gyro": "PASS",
                      "can.heard.fin_pos": "FAIL", "can.heard.node_status.fin_servos": "FAIL"}
    assert "candump" in next(c.fix for c in checks if c.status == "FAIL")


def test_go_on_a_simulation_bus_where_the_simulator_is_heard(bus_config, tmp_path):
    """The real simulator process (``hil sim``, realtime) plays the gyro and the servos."""
    port = ["--bus-port", str(bus_config.options["port"])] if "port" in bus_config.options else []
    sim = subprocess.Popen([sys.executable, "-m", "hil", "sim", "--time-mode", "realtime", "--no-wait-for-fcc",
                            "--duration", "120", "--bus-interface", bus_config.interface,
                            "--bus-channel", bus_config.channel, *port, "--trace", str(tmp_path / "trace.npz")],
                           cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                           env={**os.environ, "PYTHONPATH": str(REPO)})
    args = ["--json", "--skip-jitter", "--log-dir", str(tmp_path), "--listen-s", "60",  # ends once all heard
            "--can-interface", bus_config.interface, "--can-channel", bus_config.channel]
    if port:
        args += ["--set", f"bus.udp_port={port[1]}"]
    try:
        out = _preflight(*args)
    finally:
        sim.terminate()
        sim.wait(30)
    assert out.returncode == 0, out.stdout + out.stderr[-2000:]
    doc = json.loads(out.stdout)
    by_name = {c["name"]: c for c in doc["checks"]}
    assert doc["go"] is True and by_name["can.interface"]["status"] in ("WARN", "PASS")
    assert all(by_name[f"can.heard.{k}"]["status"] == "PASS"
               for k in ("gyro_pitch_rate", "fin_pos", "node_status.gyro", "node_status.fin_servos"))


def test_ip_link_details_parses_the_real_ip_output():
    lo = pf_can.ip_link_details("lo")
    assert lo is not None and lo["ifname"] == "lo"
    assert pf_can.ip_link_details("nosuchif0") is None


def test_affinity_to_a_cpu_the_machine_lacks_fails(tmp_path):
    _cpus(tmp_path, None, "1")
    c = host.check_isolated_cpus(tmp_path, [7])
    assert c.status == res.FAIL and "[7]" in c.detail and "cpu_affinity = [1]" in c.fix
    jitter = timing.check_jitter(0.2, 0.01, 0.0, 0, [os.cpu_count() or 1])
    assert jitter.status == res.FAIL and "cpu_affinity" in jitter.fix


def test_command_reads_the_prepared_trees(tmp_path):
    sys_root, proc_root = tmp_path / "sys", tmp_path / "proc"
    make_can(sys_root, state="BUS-OFF")
    _cpus(sys_root, ["performance", "performance"], "1")
    (sys_root / "kernel").mkdir()
    (sys_root / "kernel" / "realtime").write_text("1\n")
    make_proc(proc_root, cap_eff=0)
    (proc_root / "version").write_text("Linux version 6.1.0-rt\n")
    out = _preflight("--json", "--skip-jitter", "--sys-root", str(sys_root), "--proc-root", str(proc_root),
                     "--log-dir", str(tmp_path), "--set", "realtime.cpu_affinity=[1]")
    assert out.returncode == 1, out.stderr[-2000:]
    status = {c["name"]: c["status"] for c in json.loads(out.stdout)["checks"]}
    assert status["can.interface"] == "FAIL" and status["can.heard.fin_pos"] == "WARN"
    assert status["rt.sched_fifo"] == status["rt.memlock"] == "WARN"
    assert status["cpu.governor"] == status["kernel.preempt_rt"] == status["cpu.isolated"] == "PASS"
