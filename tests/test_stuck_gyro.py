"""The stuck-gyro rule (e2e.StuckCheck) alone and in the protected gyro stream (DeviceLink).

Pure: scripted samples and commands, no bus, no clock.
"""

from __future__ import annotations

import pytest

from flightsw.devices.e2e import StreamState, StreamStateMachine, StuckCheck
from flightsw.devices.link import STREAM_REJECTION_KINDS
from flightsw.devices.settings import GyroStreamSection
from tests.test_gyro_stream import ScriptedLink, g


def feed(check, pairs):
    return [check.check(rate, command) for rate, command in pairs]


def test_an_unchanged_value_with_fins_at_rest_is_never_stuck():
    check = StuckCheck(10, 5e-4)
    assert not any(feed(check, [(0.0, 0.0)] * 1000))  # the nominal run before its step
    assert not check.stuck


def test_it_fires_after_n_samples_once_the_fins_moved_and_holds_until_the_value_changes():
    check = StuckCheck(3, 5e-4)
    assert feed(check, [(0.1, 0.0), (0.1, 0.0), (0.1, 0.001)]) == [False, False, False]  # motion seen
    assert feed(check, [(0.1, 0.001), (0.1, 0.001)]) == [False, False]
    assert check.check(0.1, 0.001) is True and check.stuck  # 3 samples after the motion
    assert check.check(0.1, 0.0) is True  # latched, whatever the fins do now
    assert check.check(0.1000001, 0.0) is False and not check.stuck  # the value moved: trusted again


def test_a_value_that_changes_within_n_samples_of_the_motion_is_a_live_gyro():
    check = StuckCheck(10, 5e-4)
    # the nominal step: the command jumps by 0.028 rad, the gyro answers 3 samples later
    pairs = [(0.0, 0.0)] * 100 + [(0.0, -0.028)] * 3 + [(3.5e-5, -0.002)]
    assert not any(feed(check, pairs))


def test_motion_is_measured_from_the_command_when_the_value_first_came():
    check = StuckCheck(2, 5e-4)
    check.check(0.2, 0.010)           # the value came with the fins at 0.010
    check.check(0.2, 0.0104)          # 4e-4: not enough
    assert not check.check(0.2, 0.0104)
    assert not check.check(0.2, 0.0106)  # 6e-4: moved (counted from here)
    assert not check.check(0.2, 0.0106)
    assert check.check(0.2, 0.0106)


@pytest.mark.parametrize("samples, motion", [(0, 5e-4), (10, 0.0), (10, -1.0)])
def test_bad_parameters_are_refused(samples, motion):
    with pytest.raises(ValueError):
        StuckCheck(samples, motion)


# -- in the stream ------------------------------------------------------------------------------
class Fins:
    command_rad = 0.0


def protected_with_stuck(fins):
    s = GyroStreamSection()
    link = ScriptedLink()
    machine = StreamStateMachine(s.window_size, s.min_ok_init, s.max_error_init, s.min_ok_valid,
                                 s.max_error_valid, s.min_ok_invalid, s.max_error_invalid)
    link.protect_gyro_stream(s.max_counter_delta, s.max_rate_step_rad_s, s.max_samples_per_cycle, machine,
                             stuck=StuckCheck(s.stuck_samples, s.stuck_min_fin_motion_rad),
                             fin_command=lambda: fins.command_rad)
    return link


def cycle(link, item):
    link.queue.append(item)
    link.poll()
    return link.take_sample()[0]


def test_stuck_is_a_stream_rejection_kind():
    assert "stuck" in STREAM_REJECTION_KINDS


def test_a_stuck_gyro_makes_the_stream_invalid_keeps_its_seqs_and_recovers_when_it_moves():
    fins = Fins()
    link = protected_with_stuck(fins)
    seq = 0
    for _ in range(5):  # healthy, changing
        cycle(link, g(seq, 0.001 * seq))
        seq += 1
    assert link.stream_state == StreamState.VALID
    frozen = 0.001 * seq
    handed = []
    for i in range(30):  # frozen value; the loop moves the fins against the drift it sees
        fins.command_rad = -1e-4 * i
        handed.append(cycle(link, g(seq, frozen)))
        seq += 1
    counts = link.counters()
    assert counts["stuck"] > 0
    assert link.stream_state == StreamState.INVALID and counts["stream_invalid"] == 1
    # every sample still came out with its seq (lockstep answers it), the stuck ones not valid
    assert all(s is not None for s in handed)
    assert all(not s.valid for s in handed[-counts["stuck"]:])
    # moving again: accepted, and a clean window later VALID
    for i in range(12):
        sample = cycle(link, g(seq, frozen + 0.0005 * (i + 1)))
        seq += 1
    assert link.stream_state == StreamState.VALID and sample.valid


def test_the_stuck_rule_needs_the_fin_command():
    link = ScriptedLink()
    with pytest.raises(ValueError):
        link.protect_gyro_stream(3, 0.2, 2, StreamStateMachine(10, 2, 0, 1, 2, 8, 0), stuck=StuckCheck(10, 5e-4))


def test_defaults_are_on():
    s = GyroStreamSection()
    assert s.detect_stuck and s.stuck_samples == 10 and s.stuck_min_fin_motion_rad == 5e-4
