"""Black-box tests of `flightsw run`: the real process on a real bus, the test plays the gyro."""

import ast
import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from fcc_harness import REPO, FlightSoftwareUnderTest, live_rate
from host_floor import StallMeter, runqueue_wait_s

from flightsw.app.flight_log import read_flight_log
from flightsw.control.airframe import load_airframe
from flightsw.control.law import build_controller
from flightsw.control.mixer import mix
from flightsw.devices.can_codec import GYRO_PITCH_RATE_ID
from flightsw.devices.can_icd import CODEC, FIN_QUANTUM_RAD

GOOD_TO_ACTIVATE = 3
MISSED_TO_FAILSAFE = 4
LOCKSTEP_SETS = (f"modes.good_samples_to_activate={GOOD_TO_ACTIVATE}",
                 f"modes.missed_cycles_to_failsafe={MISSED_TO_FAILSAFE}",
                 # Lockstep: no watchdog cycle between a FIN_CMD and the next sample,
                 # even if the test process stalls (it would shift the expected commands).
                 "clock.watchdog_s=2.0", "reference.schedule=[[0.0, 0.0], [0.2, 0.05]]")


def rate_profile(k: int) -> float:
    return 0.02 * math.sin(0.15 * k) + 0.001 * (k % 7)


def test_flightsw_never_imports_sim_or_hil():
    offenders = []
    for path in (REPO / "flightsw").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                names = [node.module or ""]
            offenders += [f"{path.name}: {n}" for n in names if n.split(".")[0] in ("sim", "hil")]
    assert not offenders
    # and at run time, nothing pulls them in indirectly
    code = ("import sys, flightsw.app.run, flightsw.app.topology, flightsw.app.cli; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('sim', 'hil')]; print(bad); "
            "sys.exit(1 if bad else 0)")
    assert subprocess.run([sys.executable, "-c", code], cwd=REPO).returncode == 0


def test_config_error_names_the_key(tmp_path):
    out = subprocess.run([sys.executable, "-m", "flightsw", "run", "--set", "control.fin_limit_rad=3.0",
                          "--can-interface", "virtual", "--can-channel", "x"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "fin_limit_rad" in out.stderr


def expected_commands(rates, activation_index, schedule_step=(0.2, 0.05), withheld=()):
    """The pure step function fed the same gyro sequence: (fins per sample) after activation.

    Sample 0 arrives while the gyro stream is still INIT (flightsw.devices.e2e): it counts for
    flight time but its rate is not used. A sample in ``withheld`` (its cycle saw a rejected
    frame) is not used at all: the command is held and the next sample's rate stands for both
    periods, as for a lost frame.
    """
    cfg = load_airframe()
    ctrl = build_controller(cfg, "dmpfc")
    ts = cfg.timing.sample_time_s
    state = ctrl.initial_state()
    fins = []
    last_fins, last_cmd, periods = (0.0, 0.0, 0.0, 0.0), 0.0, 1
    for k, rate in enumerate(rates):
        active = k >= activation_index
        if k == 0 or k in withheld:
            state = ctrl.hold(state, None, last_cmd if active else 0.0)
            fins.append(last_fins if active else (0.0, 0.0, 0.0, 0.0))
            periods = periods + 1 if k in withheld else 1
            continue
        if not active:
            state = ctrl.hold(state, rate, 0.0, periods)
            fins.append((0.0, 0.0, 0.0, 0.0))
            periods = 1
            continue
        if k == activation_index:
            state = ctrl.initial_state(state.pitch_rad)
        ref = schedule_step[1] if k * ts >= schedule_step[0] - 1e-12 else 0.0
        state, out = ctrl.step(state, ref, rate, cfg.actuator.fin_limit_rad, periods)
        periods = 1
        last_cmd = mix(out.limited_command_rad, cfg.actuator.fin_limit_rad)[1]
        last_fins = mix(out.limited_command_rad, cfg.actuator.fin_limit_rad)[0]
        fins.append(last_fins)
    return fins


@pytest.mark.bus
def test_fin_cmd_answers_each_sample_and_matches_pure_step(bus_config, tmp_path):
    fcc = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS)
    try:
        rates = [rate_profile(k) for k in range(120)]
        got = [f.fins_rad for f in fcc.play_lockstep(len(rates), rate_profile)]
        # sample 0 makes the stream INIT, then GOOD_TO_ACTIVATE good samples close the loop
        expected = expected_commands(rates, activation_index=GOOD_TO_ACTIVATE)
        worst = max(abs(g - e) for gf, ef in zip(got, expected) for g, e in zip(gf, ef))
        assert worst <= FIN_QUANTUM_RAD / 2 + 1e-12
        assert any(abs(f[0]) > 0.001 for f in got)  # the loop really commanded something
        code, _, err = fcc.stop()
        assert code == 0, err
    finally:
        fcc.close()


@pytest.mark.bus
def test_bad_frames_never_drive_a_command(bus_config, tmp_path):
    fcc = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS)
    try:
        rates = []
        seq = 0
            # the two samples after the bad frames are not used (their cycle, and the one after)
        withheld = {k for k in range(60) if k % 10 in (6, 7)}
        for k in range(60):
            rate = rate_profile(k)
            fcc.send_gyro(rate, seq)
            # a withheld sample's command (held) answers the last sample used
            used = max(j for j in range(k + 1) if j not in withheld)
            assert fcc.recv_fin_cmd(2.0, seq=used) is not None
            rates.append(rate)
            if k % 10 == 5:
                # one bad frame of each kind in turn (each is a bad verdict of the gyro stream:
                # several in one cycle would make it INVALID, see test_gyro_stream)
                good = CODEC.encode_gyro_pitch_rate(0.5, seq + 1)
                kind = (k // 10) % 4
                if kind == 0:
                    fcc.send_raw(GYRO_PITCH_RATE_ID, bytes(good[:7]) + bytes([good[7] ^ 0x5A]))  # wrong CRC
                elif kind == 1:
                    fcc.send_raw(GYRO_PITCH_RATE_ID, bytes(good[:6]))                       # wrong length
                elif kind == 2:
                    fcc.send_gyro(0.7, seq)                                                  # stale counter
                else:
                    fcc.send_gyro(50.0, seq + 1)                                             # out of range
                # none of them may release a cycle or change a command
                assert fcc.recv_fin_cmd(0.08) is None
            seq += 1
        run, activation = 0, None  # the mode machine: GOOD_TO_ACTIVATE good samples in a row
        for k in range(len(rates)):
            run = run + 1 if k and k not in withheld else 0
            if activation is None and run >= GOOD_TO_ACTIVATE:
                activation = k
        expected = expected_commands(rates, activation_index=activation, withheld=withheld)
        got = [f for _, f, _ in fcc.fin_cmds]
        assert len(got) == len(expected)
        assert max(abs(g - e) for gf, ef in zip(got, expected) for g, e in zip(gf, ef)) <= FIN_QUANTUM_RAD / 2 + 1e-12
        code, _, err = fcc.stop()
        assert code == 0, err
        counters = json.loads(fcc.summary_path.read_text())["can"]
        for kind, n in (("crc", 2), ("length", 2), ("stale_counter", 1), ("range", 1)):  # bursts at k = 5..55
            assert counters[kind] == n, (kind, counters)
        assert counters["withheld"] == 1 + len(withheld), counters  # sample 0 (INIT) and two per burst
        assert counters["stream_invalid"] == 0, counters  # one bad cycle in ten is tolerated
    finally:
        fcc.close()


@pytest.mark.bus
def test_failsafe_when_gyro_stops_and_recovery_wall_clock(bus_config, tmp_path):
    """Wall clock at 100 Hz; the gyro stops for 0.6 s: fins neutral within the configured
    cycles, the loop keeps its period, and control resumes after the good run."""
    fcc = FlightSoftwareUnderTest(bus_config, tmp_path, clock="wall", sets=(
        f"modes.good_samples_to_activate={GOOD_TO_ACTIVATE}",
        f"modes.missed_cycles_to_failsafe={MISSED_TO_FAILSAFE}",
        "reference.schedule=[[0.0, 0.05]]"))
    try:
        def play(seconds, start_seq, seen):
            seq, t0 = start_seq, time.monotonic()
            while time.monotonic() - t0 < seconds:
                fcc.send_gyro(live_rate(seq), seq)
                seq += 1
                time.sleep(0.01)
                seen += fcc.pending()
            return seq
        before = []
        seq = play(1.0, 0, before)
        with StallMeter() as meter:  # what the host takes from the silence: this process, the flight's wait
            silence_start = time.monotonic()
            waited = runqueue_wait_s(fcc.proc.pid)
            stream = fcc.drain(0.6)
            host_s = meter.stalled_s(silence_start) + runqueue_wait_s(fcc.proc.pid) - waited
        after = []
        seq = play(1.0, seq, after)
        after += fcc.drain(0.2)
        code, _, err = fcc.stop()
        assert code == 0, err
    finally:
        fcc.close()
    # before the stop: active, commanding the 0.05 rad step (non-neutral fins)
    assert any(f.fins_rad[0] != 0.0 for _, f in before)
    # On the bus: neutral commands while the gyro is silent, control after it is back.
    neutral_at = next(t for t, f in stream if f.fins_rad == (0.0, 0.0, 0.0, 0.0))
    assert all(f.fins_rad == (0.0, 0.0, 0.0, 0.0) for t, f in stream if t > neutral_at)
    assert any(f.fins_rad[0] != 0.0 for _, f in after), "control did not resume"
    # In the flight log, counted in cycles (a stall of the host moves wall times, not these):
    header, cols = read_flight_log(fcc.log_path)
    mode, fresh = cols["mode"].tolist(), cols["sample_fresh"].tolist()
    assert {1, 2, 3} <= set(mode)  # standby, active, failsafe all logged
    entries = [i for i in range(1, len(mode)) if mode[i] == 3 and mode[i - 1] != 3]
    assert entries
    for i in entries:  # failsafe on the MISSED_TO_FAILSAFE-th cycle in a row without a sample
        assert fresh[i - MISSED_TO_FAILSAFE + 1:i + 1] == [0] * MISSED_TO_FAILSAFE
        assert fresh[i - MISSED_TO_FAILSAFE] == 1 and mode[i - MISSED_TO_FAILSAFE] == 2
    fins = np.column_stack([cols[f"fin{k}_rad"] for k in range(1, 5)])
    assert not fins[np.asarray(mode) == 3].any()  # neutral in every failsafe cycle
    silent = max(len(run) for run in "".join(map(str, fresh)).split("1"))
    # The loop kept cycling (and commanding) through the 0.6 s silence: ~60 cycles, 30 at
    # least, less the release points a stall of the host as long as the floors saw skipped.
    assert silent + math.ceil(host_s / 0.01) >= 30, (silent, host_s)


@pytest.mark.bus
def test_sigterm_leaves_neutral_command_and_complete_log(bus_config, tmp_path):
    fcc = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS)
    try:
        fcc.play_lockstep(40, rate_profile)
        assert fcc.fin_cmds[-1][1] != (0.0, 0.0, 0.0, 0.0)
        fcc.proc.send_signal(signal.SIGTERM)
        tail = fcc.drain_until_exit()  # seen when the clock's wait returns: the watchdog at most
        code, _, err = fcc.stop()
    finally:
        fcc.close()
    assert code == 0, err
    assert tail and tail[-1][1].fins_rad == (0.0, 0.0, 0.0, 0.0)
    assert "control" in err and "overruns" in err  # the timing table
    header, cols = read_flight_log(fcc.log_path)
    assert header["torn_bytes"] == 0
    summary = json.loads(fcc.summary_path.read_text())
    assert len(cols["cycle"]) == summary["log_records"] == summary["cycles"]
    assert [s for s in cols["gyro_seq"].tolist() if s >= 0] == list(range(40))


@pytest.mark.bus
def test_sigkill_loses_at_most_the_last_cycles(bus_config, tmp_path):
    fcc = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS)
    try:
        fcc.play_lockstep(80, rate_profile)
        fcc.proc.kill()
        fcc.proc.wait(10)
    finally:
        fcc.close()
    header, cols = read_flight_log(fcc.log_path)
    seqs = [s for s in cols["gyro_seq"].tolist() if s >= 0]
    # every answered sample but at most the last two is in the log
    assert seqs[: len(seqs)] == list(range(len(seqs)))
    assert len(seqs) >= 78


@pytest.mark.slow
def test_wall_clock_30_s_no_slips_p99_under_1_ms(tmp_path):
    """30 s on the wall clock (no gyro: standby), judged against the machine's own floor:
    a bare loop on the same clock, CPU and priority in the same 30 s
    (flightsw.timing.sleep_floor). A stall of the host (a 5.8 ms one broke an absolute
    "no slip" here) shows in both; slips of the software's own do not."""
    summary = tmp_path / "s.json"
    cpu = max(os.sched_getaffinity(0))
    floor = subprocess.Popen([sys.executable, "-m", "flightsw.timing.sleep_floor", "--duration", "31",
                              "--priority", "80", "--cpu", str(cpu), "--json"],
                             cwd=REPO, stdout=subprocess.PIPE, text=True)
    out = subprocess.run([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                          "--can-channel", "wall30", "--clock", "wall", "--duration", "30",
                          "--log", str(tmp_path / "f.log"), "--summary-json", str(summary),
                          "--set", "realtime.lock_memory=false",
                          "--set", f"realtime.cpu_affinity=[{cpu}]"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    base = json.loads(floor.communicate(timeout=60)[0])
    assert out.returncode == 0, out.stderr
    ex = json.loads(summary.read_text())["executive"]
    control = ex["groups"]["control"]
    print(f"flight software: {ex['cycle_slips']} slips, p99 {control['period_error_us']['p99']:.1f} us; "
          f"floor: {base}")
    assert ex["cycle_slips"] <= base["stalls"], (base, out.stderr)
    assert control["period_error_us"]["p99"] < 1000.0 + base["p99_us"], (base, out.stderr)
    assert control["count"] + ex["cycle_slips"] >= 2990  # every release point run or counted


@pytest.mark.bus
def test_a_restart_after_sigkill_flies_again_only_after_good_samples(bus_config, tmp_path):
    """The restart path of a supervised service: SIGKILL mid-flight, started again at once
    (systemd's Restart=always). The new process boots like any other: neutral fins until its
    gyro stream is trusted again and good_samples_to_activate good samples came; then it flies."""
    first = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS, log_name="a.log")
    try:
        answers = first.play_lockstep(60, rate_of=live_rate)
        assert any(any(f != 0.0 for f in a.fins_rad) for a in answers)  # it was flying
        code, _, _ = first.stop(signal.SIGKILL)
        assert code == -signal.SIGKILL
    finally:
        first.close()
    second = FlightSoftwareUnderTest(bus_config, tmp_path, clock="gyro", sets=LOCKSTEP_SETS, log_name="b.log")
    try:
        answers = second.play_lockstep(60, rate_of=live_rate)
    finally:
        second.close()
    flying = [i for i, a in enumerate(answers) if any(f != 0.0 for f in a.fins_rad)]
    assert flying, "the restarted process never flew"
    # the stream needs its first samples (INIT -> VALID), then the mode its good samples
    assert flying[0] >= GOOD_TO_ACTIVATE
    assert all(a.fins_rad == (0.0, 0.0, 0.0, 0.0) for a in answers[:flying[0]])
