"""The gyro stream under end-to-end protection (DeviceLink.protect_gyro_stream), on a scripted transport.

Each test plays control cycles: what arrives before the cycle (good samples, bad frames), then
``take_sample``. The rules are those of docs/icd-revision-3.md with the shipped defaults.
"""

from __future__ import annotations

from collections import deque

import pytest

from flightsw.devices.e2e import SampleCheck, StreamState, StreamStateMachine
from flightsw.devices.link import DeviceLink, GyroSample
from flightsw.devices.settings import GyroStreamSection

BAD = "bad frame"  # a frame of the stream the transport rejected (CRC, length, range, ...)


class ScriptedLink(DeviceLink):
    kind = "TEST"
    rejection_kinds = ("bad", "stale_counter", "wrong_sequence", "implausible", "insertion")
    provides_fin_position = False
    fin_quantum_rad = 0.0

    def __init__(self):
        super().__init__(clock_ns=lambda: 0)
        self.queue: deque = deque()
        self.bad = 0

    def _receive(self, timeout_s):
        if not self.queue:
            return False
        item = self.queue.popleft()
        if item is BAD:
            self.bad += 1
            self.stream_errors += 1
        else:
            self._accept_sample(item, 0.0)
        return True

    def send_fin_cmd(self, fins_rad, seq):
        return True

    def send_fcc_status(self, uptime_s, state):
        return True

    def counters(self):
        return self._add_stream_counters({"bad": self.bad})

    def close(self):
        pass


def protected(events=None):
    s = GyroStreamSection()
    link = ScriptedLink()
    machine = StreamStateMachine(s.window_size, s.min_ok_init, s.max_error_init, s.min_ok_valid,
                                 s.max_error_valid, s.min_ok_invalid, s.max_error_invalid)
    link.protect_gyro_stream(s.max_counter_delta, s.max_rate_step_rad_s, s.max_samples_per_cycle, machine,
                             None if events is None else lambda state, text: events.append((state, text)))
    return link


def g(seq, rate=0.0):
    return GyroSample(rate, seq & 0xFF, True, False, False)


def cycle(link, *items):
    link.queue.extend(items)
    link.poll()
    return link.take_sample()[0]


def start(link, n=3):
    """n clean cycles from seq 0: INIT, then VALID."""
    return [cycle(link, g(k)) for k in range(n)]


def test_a_clean_start_goes_valid_on_the_second_sample():
    link = protected()
    first, second, third = start(link)
    assert first.valid is False and first.seq == 0   # INIT: its seq counts, its rate is not used
    assert second.valid and third.valid
    assert link.stream_state is StreamState.VALID
    # Each change of state is a declared event of the link's reporter (the topology's one, in flight).
    assert link.reporter.summary() == {"STREAM_INIT": 1, "STREAM_VALID": 1}
    assert [text.split(":")[0] for _, text in link.reporter.queue] == ["gyro stream INIT", "gyro stream VALID"]


def test_a_cycle_with_a_rejected_frame_hands_out_nothing():
    link = protected()
    start(link)
    assert cycle(link, BAD, g(3)) is None
    assert cycle(link, g(4)) is None  # nor from the cycle after it
    assert cycle(link, g(5)).valid  # one bad cycle in ten is tolerated
    assert link.counters()["withheld"] == 3  # sample 0 (INIT), samples 3 and 4


def test_bad_cycles_make_the_stream_invalid_and_a_clean_window_makes_it_valid_again():
    events = []
    link = protected(events)
    start(link)
    seq = 3
    for _ in range(3):  # more than max_error_valid = 2 bad cycles in the window
        assert cycle(link, BAD, g(seq)) is None
        seq += 1
    assert link.stream_state is StreamState.INVALID
    assert events[-1][0] is StreamState.INVALID and "bad 3" in events[-1][1]
    # good data again, but the errors are still in the window: marked invalid, not used
    outs = []
    while link.stream_state is not StreamState.VALID:
        outs.append(cycle(link, g(seq)))
        seq += 1
    assert outs[0] is None  # the cycle after a bad one
    assert all(o.valid is False for o in outs[1:-1]) and outs[-1].valid
    assert len(outs) == 10  # a whole clean window (10 cycles) first
    assert link.counters()["stream_invalid"] == 1


@pytest.mark.parametrize("items, kind", [
    ([g(3), g(3)], "stale_counter"),            # a repeat the transport let through
    ([g(9)], "wrong_sequence"),                 # a jump beyond max_counter_delta = 3
    ([g(1)], "wrong_sequence"),                 # a counter from the past
    ([g(3, rate=0.5)], "implausible"),          # 0.5 rad/s in one period: beyond 0.2
    ([g(3), g(4), g(5)], "insertion"),          # three samples in one cycle
])
def test_each_rule_rejects_and_counts(items, kind):
    link = protected()
    start(link)
    assert cycle(link, *items) is None
    assert link.counters()[kind] == 1


def test_a_lost_frame_is_no_error_and_the_bound_grows_with_the_gap():
    link = protected()
    start(link)
    out = cycle(link, g(5, rate=0.5))  # two lost: 3 periods x 0.2 rad/s allow 0.5
    assert out is not None and out.valid and out.pitch_rate_rad_s == 0.5


def test_after_a_wrong_sequence_the_stream_resynchronises():
    link = protected()
    start(link)
    assert cycle(link, g(100)) is None  # a long genuine gap: one frame lost to it,
    assert cycle(link, g(101)) is None  # and the one after (it follows a resynchronised counter)
    assert cycle(link, g(102)).valid


def test_nan_is_never_accepted():
    link = protected()
    start(link)
    assert cycle(link, g(3, rate=float("nan"))) is None
    assert link.counters()["implausible"] == 1


def test_off_by_default():
    link = ScriptedLink()
    link.queue.extend([g(0), g(0), g(9, rate=5.0)])
    link.poll()
    assert link.take_sample()[0] == g(9, rate=5.0) and link.stream_state is None


@pytest.mark.parametrize("seq, rate, expected", [
    (1, 0.2, None), (1, 0.2000001, "implausible"), (2, 0.4, None), (0, 0.0, "stale_counter"),
    (4, 0.0, "wrong_sequence"), (255, 0.0, "wrong_sequence")])
def test_sample_check_verdicts(seq, rate, expected):
    check = SampleCheck(max_counter_delta=3, max_rate_step_rad_s=0.2)
    assert check.check(0, 0.0) is None
    assert check.check(seq, rate) == expected
