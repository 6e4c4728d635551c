from flightsw.control.modes import Mode, ModeRules, initial_mode_state, mode_step

RULES = ModeRules(good_samples_to_activate=3, missed_cycles_to_failsafe=2)


def run(state, inputs):
    reasons = []
    for good, fault, arm in inputs:
        state, reason = mode_step(RULES, state, good, fault, arm)
        reasons.append(reason)
    return state, reasons


def test_auto_arm_goes_active_after_good_run_and_failsafe_after_misses():
    s = initial_mode_state(auto_arm=True)
    s, _ = run(s, [(True, False, None)] * 2)
    assert s.mode == Mode.STANDBY  # boot took the first cycle
    s, _ = run(s, [(True, False, None)])
    assert s.mode == Mode.ACTIVE
    s, _ = run(s, [(False, False, None)])
    assert s.mode == Mode.ACTIVE
    s, reasons = run(s, [(False, False, None)])
    assert s.mode == Mode.FAILSAFE and "FAILSAFE" in reasons[-1].text
    s, _ = run(s, [(True, False, None)] * 2)
    assert s.mode == Mode.FAILSAFE  # needs the full good run again
    s, _ = run(s, [(True, False, None)])
    assert s.mode == Mode.ACTIVE


def test_fault_bit_fails_safe_at_once_and_disarm_returns_to_standby():
    s = initial_mode_state(auto_arm=True)
    s, _ = run(s, [(True, False, None)] * 5)
    assert s.mode == Mode.ACTIVE
    s, _ = run(s, [(False, True, None)])
    assert s.mode == Mode.FAILSAFE
    s, _ = run(s, [(True, False, False)])
    assert s.mode == Mode.STANDBY


def test_manual_arm_required_when_not_auto():
    s = initial_mode_state(auto_arm=False)
    s, _ = run(s, [(True, False, None)] * 10)
    assert s.mode == Mode.STANDBY
    s, _ = run(s, [(True, False, True)])
    assert s.mode == Mode.ACTIVE


def test_an_invalid_gyro_stream_fails_safe_at_once():
    s = initial_mode_state(auto_arm=True)
    s, _ = run(s, [(True, False, None)] * 4)
    assert s.mode == Mode.ACTIVE
    s, reason = mode_step(RULES, s, False, False, None, stream_invalid=True)
    assert s.mode == Mode.FAILSAFE and "stream INVALID" in reason.text
    # while INVALID no sample is good: it stays in failsafe; good samples again bring it back
    s, _ = mode_step(RULES, s, False, False, None, stream_invalid=True)
    assert s.mode == Mode.FAILSAFE
    s, _ = run(s, [(True, False, None)] * 3)
    assert s.mode == Mode.ACTIVE
