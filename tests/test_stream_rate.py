"""Rule 6 (ICD revision 3a): the gyro stream judged as a whole, on a CAN device link over python-can's virtual bus.

One process: a "gyro" (and where it matters a "servo node" and a faulty node) send real frames with
the receive times the test chooses (the virtual bus keeps them), and the flight software's side is
the shipped `CanDeviceLink` under the shipped [gyro_stream] defaults, its receive clock the test's.
Cycles are played as the wall clock's control group plays them (poll, then take_sample), or, for the
gyro clock, through `wait_for_sample`. Judged in counts and the stream's own periods, not wall seconds.
"""

from __future__ import annotations

import random

import can
import pytest

from flightsw.devices.can_codec import FIN_POS_ID, GYRO_PITCH_RATE_ID
from flightsw.devices.can_icd import CODEC
from flightsw.devices.can_link import CanDeviceLink
from flightsw.devices.e2e import StreamState, StreamStateMachine
from flightsw.devices.settings import GyroStreamSection
from flightsw.devices.stream_rate import EARLY, FIN_CLOCK_RUN, ON_TIME, OVER_RATE, RateCheck

T_S = 0.01
T0 = 1_800_000_000.0  # receive times on CLOCK_REALTIME's scale
FOREIGN = 0.5         # the faulty node's frames carry rates from here on: never a genuine one


class Rig:
    """A protected CAN link and the nodes around it; ``now`` is the receive clock (s)."""

    def __init__(self, channel: str, **overrides):
        s = GyroStreamSection(**overrides)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        self.now = T0
        self.link = CanDeviceLink(self.bus, max_pitch_rate_rad_s=20.0, clock_ns=lambda: int(self.now * 1e9))
        self.link.realtime_s = lambda: self.now
        machine = StreamStateMachine(s.window_size, s.min_ok_init, s.max_error_init, s.min_ok_valid,
                                     s.max_error_valid, s.min_ok_invalid, s.max_error_invalid)
        self.link.protect_gyro_stream(s.max_counter_delta, s.max_rate_step_rad_s, s.max_samples_per_cycle + 1,
                                      machine, rate=RateCheck(s.rate_jitter_periods, s.rate_max_burst,
                                                              s.rate_clean_periods, T_S))
        self.seq = 0
        self.used: list[float] = []   # rates of the samples handed out valid

    def send(self, arbitration_id: int, data: bytes, at_s: float) -> None:
        self.tx.send(can.Message(arbitration_id=arbitration_id, data=data, is_extended_id=False, timestamp=at_s))

    def gyro(self, at_s: float, rate: float = 0.0) -> None:
        self.send(GYRO_PITCH_RATE_ID, CODEC.encode_gyro_pitch_rate(rate, self.seq & 0xFF), at_s)
        self.seq += 1

    def fin_pos(self, at_s: float) -> None:
        self.send(FIN_POS_ID, CODEC.encode_fin_pos((0.0, 0.0, 0.0, 0.0), self.seq & 0xFF), at_s)

    def cycle(self, at_s: float) -> None:
        """The wall clock's control cycle at ``at_s``: drain the bus, take the newest sample."""
        self.now = at_s
        self.link.poll()
        sample, _ = self.link.take_sample()
        if sample is not None and sample.valid:
            self.used.append(sample.pitch_rate_rad_s)

    def close(self) -> None:
        self.link.close()
        self.tx.shutdown()


@pytest.fixture
def rig(request):
    r = Rig(f"stream_rate_{request.node.name}")
    yield r
    r.close()


def genuine_period(r: Rig, k: int, jitter_s: float = 0.0) -> None:
    """Period k of the real-time simulator: the gyro's frame, then the servo node's FIN_POS; the cycle 2 ms on."""
    t = T0 + k * T_S + jitter_s
    r.gyro(t)
    r.fin_pos(t + 5e-5)
    r.cycle(T0 + k * T_S + 0.002)


def test_the_bucket_holds_an_early_frame_and_refuses_a_stream_ahead_of_the_gyro():
    rc = RateCheck(jitter=0.3, max_burst=5.0, clean_periods=50.0, sample_time_s=T_S)
    assert [rc.frame(1.0) for _ in range(100)] == [ON_TIME] * 100
    assert rc.frame(0.02) == EARLY                    # before its period: held, not refused
    assert [rc.frame(0.02) for _ in range(4)] == [EARLY] * 4
    assert rc.frame(0.02) == OVER_RATE and rc.over_rate  # more than 5 frames ahead
    assert [rc.frame(1.0) for _ in range(49)] == [OVER_RATE] * 49  # a clean window first
    assert rc.frame(1.0) == ON_TIME and not rc.over_rate


def test_on_the_wall_clock_each_own_cycle_is_a_period_too():
    rc = RateCheck(jitter=0.3, max_burst=5.0, clean_periods=50.0, sample_time_s=T_S, cycle_clock=True)
    rc.since(T0, 0, 0, 0)
    assert rc.frame(1.0) == ON_TIME
    for k in range(1, 50):  # one frame a cycle, however little receive time passed between them
        rc.tick()
        assert rc.frame(rc.since(T0 + k * 1e-5, 0, 0, 0)) == ON_TIME
    assert rc.frame(rc.since(T0 + 6e-4, 0, 0, 0)) == EARLY  # a second frame in the same cycle


def test_a_burst_that_continues_the_counter_is_refused(rig):
    """5,000 frames/s from 1 s to 3 s, each the next counter and a plausible step: none is used."""
    r = rig
    k = 0
    for k in range(100):
        genuine_period(r, k)
    assert r.link.stream_state is StreamState.VALID
    genuine_used = len(r.used)
    fake = FOREIGN
    for k in range(100, 300):
        t = T0 + k * T_S
        r.gyro(t, 0.0)
        r.fin_pos(t + 5e-5)
        for j in range(1, 50):  # the node's 49 frames before the gyro's next, 0.2 ms apart
            r.send(GYRO_PITCH_RATE_ID, CODEC.encode_gyro_pitch_rate(fake, r.seq & 0xFF), t + j * 2e-4)
            r.seq += 1
            fake += 0.01 if fake < 1.0 else -0.01
        r.seq -= 49  # the gyro goes on with its own counter
        r.cycle(t + 0.002)
        r.cycle(t + 0.0099)
    assert all(rate < FOREIGN for rate in r.used), "a foreign sample was used"
    c = r.link.counters()
    assert c["over_rate"] > 9000 and c["over_rate_verdicts"] == 1
    assert r.link.stream_invalid
    used_during = len(r.used) - genuine_used
    assert used_during == 0
    for k in range(300, 400):  # the node stopped: back after a clean window and the state machine's
        genuine_period(r, k)
    assert not r.link.stream_invalid and r.link.stream_state is StreamState.VALID
    assert r.link.reporter.summary()["STREAM_OVER_RATE"] == 1 and r.link.reporter.summary()["STREAM_RATE_OK"] == 1
    assert len(r.used) - genuine_used >= 30  # flying on the gyro again within 70 of the 100 periods


def test_a_clean_stream_with_realistic_jitter_never_trips_it(rig):
    """60 s of the gyro with receive jitter (sd 0.5 ms, tail to 4 ms) and a 30 ms stall of its sender each 5 s."""
    r = rig
    rng = random.Random(7)
    k = 0
    while k < 6000:
        if k % 500 == 250:  # the sender stalls 30 ms, then sends its three late frames at once
            t = T0 + (k + 2) * T_S
            for _ in range(3):
                r.gyro(t)
                k += 1
            r.fin_pos(t)
            r.cycle(t + 0.002)
            continue
        jitter = min(abs(rng.gauss(0.0, 5e-4)), 4e-3) if rng.random() < 0.9 else rng.uniform(0.0, 4e-3)
        genuine_period(r, k, jitter)
        k += 1
    c = r.link.counters()
    assert c["over_rate"] == 0 and c["over_rate_verdicts"] == 0 and c["stream_invalid"] == 0, c
    # A frame later than its cycle (2 ms after the period) is the next cycle's, which then has two
    # and uses the newer: about 5 % of cycles have none, as without the rule.
    assert len(r.used) >= 5700, c


def test_a_dropout_then_resume_does_not_trip_it(rig):
    r = rig
    for k in range(100):
        genuine_period(r, k)
    r.seq += 50  # 0.5 s without the gyro (its counter ran on), then it resumes
    for k in range(150, 300):
        genuine_period(r, k)
    c = r.link.counters()
    assert c["over_rate"] == 0 and c["stream_invalid"] == 0 and c["wrong_sequence"] == 1, c
    assert r.link.stream_state is StreamState.VALID


def test_a_lockstep_simulator_faster_than_the_wall_clock_is_never_judged_over_rate(rig):
    """Lockstep: each step's FIN_POS, then its gyro frame, 0.3 ms of wall time apart (33x real time).

    The flight software answers each frame before the simulator sends the next (gyro clock:
    wait_for_sample). The first frames wait until due by the wall clock; once FIN_CLOCK_RUN frames
    in a row came led by their own FIN_POS, FIN_POS tells the time and no frame waits."""
    r = rig
    t = T0
    held_at = {}
    for k in range(400):
        r.fin_pos(t)
        r.gyro(t + 2e-5)
        r.now = t + 5e-5
        while not r.link.wait_for_sample(0.0):  # held: the wall clock runs until it is due
            r.now += 1e-3
        sample, _ = r.link.take_sample()
        assert sample is not None and sample.seq == k & 0xFF
        held_at[k] = r.link.counters()["held"]
        t = r.now + 3e-4
    c = r.link.counters()
    assert c["over_rate"] == 0 and c["stream_invalid"] == 0, c
    assert held_at[399] == held_at[FIN_CLOCK_RUN + 1] <= FIN_CLOCK_RUN  # none held once FIN_POS leads


def test_the_failsafe_holds_the_estimate_a_burst_would_have_touched(rig):
    """ICD rule 7: over rate -> failsafe at once, the pitch estimate held (not re-zeroed), re-armed after."""
    from flightsw.control.airframe import load_airframe
    from flightsw.control.law import build_controller
    from flightsw.control.modes import Mode, ModeRules
    from flightsw.control.pitch_loop import PitchLoop
    from flightsw.timing.clocks import CycleInfo

    r = rig
    loop = PitchLoop(build_controller(load_airframe(), "dmpfc"), r.link, fin_limit_rad=0.05,
                     schedule=((0.0, 0.0),), rules=ModeRules(3, 4), auto_arm=True, poll_bus=True)
    info = CycleInfo()
    info.index = 0

    def fly(k: int, node_frames: int = 0) -> None:
        t = T0 + k * T_S
        r.gyro(t, 0.01)
        r.fin_pos(t + 5e-5)
        for j in range(1, node_frames + 1):  # the node: the gyro's next counters, 0.2 ms apart
            r.send(GYRO_PITCH_RATE_ID, CODEC.encode_gyro_pitch_rate(FOREIGN, (r.seq + j - 1) & 0xFF),
                   t + j * 2e-4)
        r.now = t + 0.0099
        loop(info)
        info.index += 1

    for k in range(100):
        fly(k)
    assert loop.mode_state.mode == Mode.ACTIVE
    held = loop.ctrl_state.pitch_rad
    assert held > 0.005  # 0.01 rad/s for about a second
    modes, estimates = [], []
    for k in range(100, 200):
        fly(k, node_frames=49)
        modes.append(loop.mode_state.mode)
        estimates.append(loop.ctrl_state.pitch_rad)
    assert modes[0] == Mode.FAILSAFE and set(modes) == {Mode.FAILSAFE}  # in the verdict's own cycle
    assert estimates == [held] * len(estimates)                           # held: nothing integrated
    for k in range(200, 300):
        fly(k)
    assert loop.mode_state.mode == Mode.ACTIVE          # re-armed without a ground command
    assert loop.ctrl_state.pitch_rad > held             # integrating the gyro again from the held value
