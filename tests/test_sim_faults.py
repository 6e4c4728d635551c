"""The simulator's new faults: scenario sections, the servo fault model and the fault report's naming."""

from __future__ import annotations

import pytest

from flightsw.base.schema import ConfigError
from flightsw.control.airframe import load_airframe
from hil.faults import detected_as, fault_kind
from hil.scenario import load_scenario, scenario_from_dict
from sim.actuator import ActuatorParams, FinServo

PARAMS = ActuatorParams.from_config(dict(load_airframe(None).raw))


def doc(**faults):
    return {"schema": "scenario/1", "duration_s": 5.0, "faults": faults}


def test_servo_and_bus_off_sections_are_read_and_checked():
    sc = scenario_from_dict(doc(servo={"fin": 2, "kind": "slow", "start_s": 1.0, "slew_rad_s": 0.1},
                                bus_off={"node": "fin_servos", "start_s": 2.0}), "x.toml", "x")
    assert sc.servo_faults.fin == 2 and sc.bus_off.node == "fin_servos"
    assert sc.fault_start_s() == 1.0
    with pytest.raises(ConfigError, match="fin"):
        scenario_from_dict(doc(servo={"fin": 5, "kind": "stuck"}), "x.toml", "x")
    with pytest.raises(ConfigError, match="kind"):
        scenario_from_dict(doc(servo={"fin": 1, "kind": "wobbly"}), "x.toml", "x")


def test_a_gyro_bus_off_in_lockstep_is_refused():
    with pytest.raises(ConfigError, match="real time"):
        scenario_from_dict(doc(bus_off={"node": "gyro", "start_s": 1.0}), "x.toml", "x")


def test_a_lockstep_delay_cannot_start_at_zero():
    with pytest.raises(ConfigError, match="delay"):
        scenario_from_dict(doc(gyro={"start_s": 0.0, "delay_periods": 3}), "x.toml", "x")


def test_a_stuck_servo_holds_and_resumes_from_where_it_stood():
    servo = FinServo(PARAMS, 0.001)
    for _ in range(50):
        servo.step(0.02)
    held = servo.position_rad
    servo.set_fault("stuck")
    assert all(servo.step(-0.05) == held for _ in range(100))
    servo.set_fault(None)
    for _ in range(1000):
        servo.step(-0.05)
    assert servo.position_rad == pytest.approx(-0.05, abs=1e-4)


def test_a_slow_servo_is_slew_limited_and_a_healthy_one_is_unchanged():
    healthy, slow = FinServo(PARAMS, 0.001), FinServo(PARAMS, 0.001)
    slow.set_fault("slow", 0.02)
    for _ in range(100):  # 0.1 s: the slow servo's command moved 2e-3 rad at most
        healthy.step(0.03)
        slow.step(0.03)
    assert healthy.position_rad > 0.02 and abs(slow.position_rad) <= 0.0021
    with pytest.raises(ValueError):
        slow.set_fault("slow", 0.0)
    with pytest.raises(ValueError):
        slow.set_fault("bent")


@pytest.mark.parametrize("name, kind", [
    ("delayed_frames_lockstep", "delayed frames"), ("stuck_gyro_lockstep", "stuck gyro"),
    ("bias_step_lockstep", "gyro bias step"), ("servo_stuck_lockstep", "servo stuck"),
    ("servo_slow_lockstep", "servo slow"), ("bus_off_servos_lockstep", "fin_servos bus-off"),
    ("bus_off_gyro", "gyro bus-off"), ("babble_lockstep", "babble"), ("drops_lockstep", "drops")])
def test_the_report_names_each_fault(name, kind):
    assert fault_kind(load_scenario(f"faults/{name}").to_dict())[0] == kind


def test_detected_as_names_rejections_watchdog_cycles_and_the_actuator_monitor():
    res = {"flightsw": {"can": {"stuck": 40, "wrong_sequence": 1, "accepted": 900},
                        "actuator_monitor": {"fin_not_following": 1, "fin_pos_lost": 0}},
           "watchdog_releases": 3}
    assert detected_as(res) == "stuck 40, wrong_sequence 1, no sample (watchdog cycles) 3, fin not following 1"
    assert detected_as({"flightsw": {"can": {}}}) == "nothing detected"
