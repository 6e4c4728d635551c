"""The E2E counter rule and stream state machine (flightsw.devices.e2e): every verdict, every transition."""

import pytest

from flightsw.devices.e2e import CounterCheck, CycleStatus, StreamState, StreamStateMachine, check_counter

OK, ERR, NONE = CycleStatus.OK, CycleStatus.ERROR, CycleStatus.NO_NEW_DATA
S = StreamState


@pytest.mark.parametrize("last, seq, max_delta, expected", [
    (None, 7, 2, CounterCheck.INITIAL),
    (7, 8, 2, CounterCheck.OK),
    (255, 0, 2, CounterCheck.OK),              # wraps
    (7, 9, 2, CounterCheck.OK_SOME_LOST),
    (254, 0, 2, CounterCheck.OK_SOME_LOST),    # wraps, one lost
    (7, 10, 2, CounterCheck.WRONG_SEQUENCE),   # jumped beyond max_delta
    (7, 6, 2, CounterCheck.WRONG_SEQUENCE),    # from the past
    (7, 6, 255, CounterCheck.OK_SOME_LOST),    # ... unless every delta is allowed
    (7, 7, 2, CounterCheck.REPEATED),
    (7, 8, 1, CounterCheck.OK),
    (7, 9, 1, CounterCheck.WRONG_SEQUENCE),
])
def test_counter_verdicts(last, seq, max_delta, expected):
    assert check_counter(last, seq, max_delta) is expected


def machine(**kw):
    cfg = dict(window_size=5, min_ok_init=2, max_error_init=0, min_ok_valid=2, max_error_valid=1,
               min_ok_invalid=4, max_error_invalid=0)
    cfg.update(kw)
    return StreamStateMachine(**cfg)


def run(sm, statuses):
    return [sm.step(s) for s in statuses]


def test_nodata_to_init_to_valid():
    sm = machine()
    assert run(sm, [NONE, OK, OK]) == [S.NODATA, S.INIT, S.VALID]
    assert sm.transitions == 2


def test_errors_before_the_first_good_cycle_count_in_init():
    """A stream that starts corrupt is judged with its errors: INIT goes INVALID at once."""
    sm = machine()
    assert run(sm, [ERR, OK]) == [S.NODATA, S.INVALID]


def test_nodata_leaves_only_on_good_data():
    assert run(machine(), [ERR, NONE, ERR]) == [S.NODATA] * 3


def test_init_to_invalid_on_errors():
    sm = machine(max_error_init=0)
    assert run(sm, [OK, ERR]) == [S.INIT, S.INVALID]


def test_init_waits_while_neither_bound_is_reached():
    sm = machine(min_ok_init=3, max_error_init=1)
    assert run(sm, [OK, ERR, OK, OK]) == [S.INIT, S.INIT, S.INIT, S.VALID]


def test_valid_to_invalid_on_too_many_errors():
    sm = machine()
    assert run(sm, [OK, OK, OK, ERR, ERR]) == [S.INIT, S.VALID, S.VALID, S.VALID, S.INVALID]


def test_valid_to_invalid_on_too_few_oks():
    sm = machine(min_ok_valid=2)
    # window 5: OK OK NONE NONE NONE -> 2 oks, still valid; the next NONE leaves 1
    assert run(sm, [OK, OK, NONE, NONE, NONE, NONE]) == [S.INIT, S.VALID, S.VALID, S.VALID, S.VALID, S.INVALID]


def test_invalid_needs_a_clean_window():
    sm = machine()
    run(sm, [OK, OK, ERR, ERR])
    assert sm.state is S.INVALID
    # errors still in the window keep it invalid although the data is good again
    assert run(sm, [OK, OK, OK, OK]) == [S.INVALID] * 4
    # the last error leaves the window: 5 oks in it
    assert run(sm, [OK]) == [S.VALID]


def test_one_error_in_valid_is_tolerated():
    sm = machine(max_error_valid=1)
    assert run(sm, [OK, OK, ERR, OK, OK, OK]) == [S.INIT, S.VALID, S.VALID, S.VALID, S.VALID, S.VALID]


def test_a_silent_window_is_nodata_from_any_state():
    for prefix, before in (([OK, OK], S.VALID), ([OK, ERR], S.INVALID), ([OK], S.INIT)):
        sm = machine()
        run(sm, prefix)
        assert sm.state is before
        states = run(sm, [NONE] * 5)
        assert states[-1] is S.NODATA, (prefix, states)
        assert S.VALID not in states[len(states) - 1:]


def test_counts_follow_the_window():
    sm = machine()
    run(sm, [OK, ERR, NONE, OK, OK, OK, ERR])  # the last five: NONE OK OK OK ERR
    assert sm.counts() == (3, 1, 1)


def test_reset_returns_to_nodata():
    sm = machine()
    run(sm, [OK, OK])
    sm.reset()
    assert sm.state is S.NODATA and sm.counts() == (0, 0, 5)


@pytest.mark.parametrize("kw", [dict(window_size=0), dict(window_size=256), dict(min_ok_init=0),
                                dict(min_ok_invalid=0), dict(max_error_valid=6), dict(min_ok_valid=-1)])
def test_bad_configuration_is_refused(kw):
    with pytest.raises(ValueError):
        machine(**kw)
