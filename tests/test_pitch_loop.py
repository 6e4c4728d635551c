"""The control cycle in one process, on python-can's virtual bus (one component, real frames)."""

import logging

import can
import pytest

from flightsw.base.events import Severity
from flightsw.control.airframe import load_airframe
from flightsw.control.law import build_controller
from flightsw.control.modes import Mode, ModeRules
from flightsw.control.pitch_loop import MAX_INTEGRATED_GAP, PitchLoop
from flightsw.devices.can_codec import GYRO_PITCH_RATE_ID
from flightsw.devices.can_icd import CODEC
from flightsw.devices.can_link import CanDeviceLink
from flightsw.timing.clocks import CycleInfo


@pytest.fixture
def rig():
    channel = f"pitch_loop_{id(object())}"
    fcc_bus = can.Bus(interface="virtual", channel=channel)
    gyro_bus = can.Bus(interface="virtual", channel=channel)
    link = CanDeviceLink(fcc_bus, max_pitch_rate_rad_s=20.0)
    cfg = load_airframe()
    loop = PitchLoop(build_controller(cfg, "dmpfc"), link, fin_limit_rad=0.05,
                     schedule=((0.0, 0.0),), rules=ModeRules(3, 4), auto_arm=True, poll_bus=True)
    info = CycleInfo()
    info.index = 0

    def cycle(*samples):
        for seq, rate in samples:
            gyro_bus.send(can.Message(arbitration_id=GYRO_PITCH_RATE_ID, is_extended_id=False,
                                      data=CODEC.encode_gyro_pitch_rate(rate, seq & 0xFF)))
        loop(info)
        info.index += 1

    yield loop, cycle, cfg.timing.sample_time_s
    fcc_bus.shutdown()
    gyro_bus.shutdown()


def test_lost_and_superseded_samples_are_integrated_over_their_periods(rig):
    loop, cycle, ts = rig
    cycle((0, 0.1))
    cycle((1, 0.1))
    cycle()                      # no sample this cycle ...
    cycle((2, 0.1), (3, 0.1))    # ... two the next: the newest stands for both periods
    cycle((6, 0.1))              # frames 4 and 5 lost on the bus
    assert loop.ctrl_state.pitch_rad == pytest.approx(0.1 * ts * 7)
    assert loop.flight_time_s == pytest.approx(6 * ts)
    cycle((100, 0.1))            # a long outage: never more than the cap
    assert loop.ctrl_state.pitch_rad == pytest.approx(0.1 * ts * (7 + MAX_INTEGRATED_GAP))


def test_active_after_good_run_and_neutral_fins_in_failsafe(rig):
    loop, cycle, _ = rig
    for k in range(3):
        cycle((k, 0.0))
    assert loop.mode_state.mode == Mode.ACTIVE
    loop.reference_override = 0.05
    cycle((3, 0.0))
    assert loop.fins[0] != 0.0
    for _ in range(4):
        cycle()
    assert loop.mode_state.mode == Mode.FAILSAFE and loop.fins == (0.0, 0.0, 0.0, 0.0)
    assert any("FAILSAFE" in text for _, text in loop.events)


def test_mode_changes_are_told_critical_for_failsafe_info_otherwise(rig, caplog):
    loop, cycle, _ = rig
    with caplog.at_level(logging.INFO, logger="flightsw.control.pitch_loop"):
        for k in range(3):
            cycle((k, 0.0))
        for _ in range(4):
            cycle()
    assert list(loop.events) == [(Severity.INFO, "boot complete: standby, fins neutral"),
                                 (Severity.INFO, "active: armed, 3 good gyro samples"),
                                 (Severity.CRITICAL, "FAILSAFE: no good gyro sample for 4 cycles, fins neutral")]
    assert [(r.levelno, r.getMessage()) for r in caplog.records] == [
        (logging.INFO, "boot complete: standby, fins neutral"),
        (logging.INFO, "active: armed, 3 good gyro samples"),
        (logging.ERROR, "FAILSAFE: no good gyro sample for 4 cycles, fins neutral")]  # Severity.log_level
    assert loop.reporter.summary() == {"ACTIVE": 1, "BOOT_COMPLETE": 1, "FAILSAFE_NO_SAMPLE": 1}


def test_flight_time_survives_an_outage_longer_than_the_counter_wraps():
    """1,000 cycles without a usable sample (a long failsafe): the 8-bit seq alone would put
    the flight time off by a multiple of 2.56 s; the extrapolated time picks the right wrap."""
    from flightsw.control.pitch_loop import PitchLoop

    class Link:
        stream_invalid = False
        fin_quantum_rad = 0.0

        def __init__(self):
            self.next = None

        def take_sample(self):
            s, self.next = self.next, None
            return (s, 0.0) if s is not None else (None, 0.0)

        def send_fin_cmd(self, fins, seq):
            return True

    from flightsw.control.airframe import load_airframe
    from flightsw.control.law import build_controller
    from flightsw.control.modes import ModeRules
    from flightsw.devices.link import GyroSample

    cfg = load_airframe()
    link = Link()
    loop = PitchLoop(build_controller(cfg, "dmpfc"), link, fin_limit_rad=0.05, schedule=((0.0, 0.0),),
                     rules=ModeRules(3, 5), auto_arm=False, poll_bus=False, flight_log=None)

    class Info:
        index, release_ns, period_error_ns, watchdog = 0, 0, 0, False

    for k in range(3):
        link.next = GyroSample(0.0, k, True, False, False)
        loop(Info())
    for _ in range(1000):  # samples 3..1002 lost or withheld: one cycle each
        loop(Info())
    link.next = GyroSample(0.0, 1003 & 0xFF, True, False, False)
    loop(Info())
    assert loop.flight_time_s == pytest.approx(10.03)
