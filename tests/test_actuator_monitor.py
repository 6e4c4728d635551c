"""The actuator monitor (flightsw.control.actuator_monitor): FIN_POS against the servo model.

The measured positions are made with the simulator's own servo (sim.actuator, at its physics step,
commands applied after a delay), so the monitor is judged against an independent discretisation.
"""

from __future__ import annotations

import logging

import pytest

from flightsw.base.events import EventReporter, Severity
from flightsw.control.actuator_monitor import ActuatorMonitor, ActuatorMonitorTask, servo_model
from flightsw.control.airframe import load_airframe
from flightsw.devices.link import FinFrame
from sim.actuator import ActuatorParams, FinServo

CFG = load_airframe(None)
TS = CFG.timing.sample_time_s


def monitor(**changes):
    kw = dict(tolerance_rad=0.003, persistence_cycles=5, max_delay_periods=3, fin_pos_timeout_cycles=10,
              recover_motion_rad=2e-4)
    kw.update(changes)
    return ActuatorMonitor(servo_model(CFG.actuator, TS), **kw)


class Servos:
    """Four sim servos at 1 ms, commands taking effect ``delay_ms`` after they are sent."""

    def __init__(self, delay_ms=15):
        params = ActuatorParams.from_config(dict(CFG.raw))
        self.servos = [FinServo(params, 0.001) for _ in range(4)]
        self.pending = [(0.0, 0.0, 0.0, 0.0)] * delay_ms
        self.applied = (0.0, 0.0, 0.0, 0.0)

    def period(self, command):
        for _ in range(10):
            self.pending.append(tuple(command))
            self.applied = self.pending.pop(0)
            for servo, u in zip(self.servos, self.applied):
                servo.step(u)
        return tuple(s.position_rad for s in self.servos)


def schedule(k):
    d = -0.028 if k == 100 else (-0.002 if 100 < k < 300 else 0.0)  # the DMPFC's pulse, then trim
    return (d, d, -d, -d)


def step_to(d):
    return lambda k: (0.0, 0.0, 0.0, 0.0) if k < 100 else (d, d, -d, -d)


def told(occurrences):
    """The monitor's declared events as (severity, text), as the ground station gets them."""
    return [(o.event.severity, o.text) for o in occurrences]


def fly(mon, servos, cycles, command=schedule):
    events = []
    position = (0.0, 0.0, 0.0, 0.0)
    for k in range(cycles):
        events += told(mon.step(command(k), position))
        position = servos.period(command(k))
    return events


@pytest.mark.parametrize("delay_ms", [0, 1, 15, 25])
def test_healthy_servos_are_never_reported_whatever_the_delay(delay_ms):
    mon = monitor()
    assert fly(mon, Servos(delay_ms), 600) == []
    assert mon.worst_residual_rad < 1e-3


def test_a_stuck_fin_is_reported_once_and_cleared_when_it_moves_again():
    mon = monitor()
    servos = Servos()
    servos.servos[0].set_fault("stuck")
    events = fly(mon, servos, 200, command=step_to(0.01))
    assert [e for e in events if "not following" in e[1]] == [(Severity.CRITICAL, events[0][1])]
    assert "fin 1" in events[0][1] and mon.not_following == [True, False, False, False]
    assert mon.counts["fin_not_following"] == 1
    servos.servos[0].set_fault(None)
    events = fly(mon, servos, 300, command=lambda k: (0.01, 0.01, -0.01, -0.01))
    assert any("fin 1 following its commands again" in text for _, text in events)
    assert mon.not_following == [False] * 4


def test_a_stuck_fin_near_its_command_is_not_cleared():
    mon = monitor()
    servos = Servos()
    servos.servos[1].set_fault("stuck")
    fly(mon, servos, 150, command=step_to(0.01))
    assert mon.not_following[1]
    # the command comes back to where the fin is stuck: inside the tolerance, but the fin has not moved
    fly(mon, servos, 200, command=lambda k: (0.0, 0.0, 0.0, 0.0))
    assert mon.not_following[1]


def test_a_slow_fin_is_reported():
    mon = monitor()
    servos = Servos()
    servos.servos[2].set_fault("slow", 0.02)
    events = fly(mon, servos, 200, command=step_to(0.02))
    assert any("fin 3 not following" in text for _, text in events)


def test_a_short_excursion_is_not_reported():
    mon = monitor(persistence_cycles=5)
    bad = (0.01, 0.0, 0.0, 0.0)
    good = (0.0, 0.0, 0.0, 0.0)
    for _ in range(4):
        assert mon.step(good, bad) == ()
    assert mon.step(good, good) == ()
    for _ in range(4):
        assert mon.step(good, bad) == ()
    assert mon.counts["fin_not_following"] == 0


def test_fin_pos_lost_after_the_timeout_and_back_with_the_model_restarted():
    mon = monitor(fin_pos_timeout_cycles=10)
    zero = (0.0, 0.0, 0.0, 0.0)
    for _ in range(50):  # FIN_POS never seen yet: no report (NODE_STATUS is the health monitor's)
        assert mon.step(zero, None) == ()
    assert mon.step(zero, zero) == ()
    events = []
    for _ in range(10):
        events += told(mon.step((0.01, 0.01, -0.01, -0.01), None))
    assert len(events) == 1 and "no FIN_POS for 10 cycles" in events[0][1] and mon.fin_pos_lost
    # back where the servos held (not where the model went): back, and no false "not following"
    held = (0.0, 0.0, 0.0, 0.0)
    assert told(mon.step(held, held)) == [(Severity.INFO, "fin servos: FIN_POS back")]
    for _ in range(20):
        assert mon.step(held, held) == ()
    assert mon.counts == {"fin_not_following": 0, "fin_following_again": 0, "fin_pos_lost": 1, "fin_pos_back": 1}


@pytest.mark.parametrize("changes", [dict(tolerance_rad=0.0), dict(persistence_cycles=0),
                                     dict(fin_pos_timeout_cycles=0), dict(max_delay_periods=-1),
                                     dict(recover_motion_rad=-1.0)])
def test_bad_parameters_are_refused(changes):
    with pytest.raises(ValueError):
        monitor(**changes)


def test_the_servo_model_has_unit_dc_gain():
    m = servo_model(CFG.actuator, TS)
    x = m.rest_state_per_rad
    assert sum(c * v for c, v in zip(m.c, x)) == pytest.approx(1.0)
    nxt = [sum(a * v for a, v in zip(row, x)) + b for row, b in zip(m.a, m.b)]
    assert nxt == pytest.approx(list(x))


class FakeLoop:
    def __init__(self):
        self.fins = (0.0, 0.0, 0.0, 0.0)
        self.flight_time_s = 0.0


class FakeLink:
    fin_position = None
    fin_position_rx_ns = 0


def test_the_task_reads_new_fin_pos_only_and_counts_the_losses():
    loop, link = FakeLoop(), FakeLink()
    reporter = EventReporter(logging.getLogger("test.actuator_monitor"))
    task = ActuatorMonitorTask(monitor(fin_pos_timeout_cycles=3), loop, link, reporter)
    link.fin_position, link.fin_position_rx_ns = FinFrame((0.0, 0.0, 0.0, 0.0), 0), 1
    for k in range(5):  # one FIN_POS, then the same one again: not new
        loop.flight_time_s = 0.01 * k
        task(None)
    assert task.losses_reported == 1 and task.first_loss_flight_time_s == pytest.approx(0.03)
    assert "no FIN_POS" in reporter.queue[0][1] and reporter.summary() == {"SERVO_FIN_POS_LOST": 1}
    assert task.summary()["fin_pos_lost"] == 1
