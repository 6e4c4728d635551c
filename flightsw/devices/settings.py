"""The devices layer's config sections: [bus], [device_link], [gyro_stream] and [bus_health]."""

from __future__ import annotations

from dataclasses import dataclass

from flightsw.base.schema import spec
from flightsw.devices.transports import TRANSPORTS


@dataclass(frozen=True)
class BusSection:
    """[bus]: the CAN bus of the ``can`` transport, and the receiver's plausibility limit.

    Attributes
    ----------
    interface : str
        A python-can interface: ``socketcan``, ``udp_multicast`` (simulation
        only, in a private network namespace), ``slcan``, ...
    channel : str
        Its channel: ``can0``, ``vcan0``, a multicast group, a serial port.
    max_pitch_rate_rad_s : float
        Frames with a larger |pitch rate| are rejected as ``range``, rad/s
        (the gyro's measurement range; the frame's int32 would carry 2147).
    udp_port : int
        udp_multicast's port; 0 = python-can's 43113.
    bitrate : int
        Bit rate for interfaces that set it (slcan, pcan, ...); 0 = as is.
    """

    interface: str = spec()
    channel: str = spec()
    max_pitch_rate_rad_s: float = spec(gt=0.0, le=2147.0, default=20.0)
    udp_port: int = spec(ge=0, le=65535, default=0)   # udp_multicast only; 0 = python-can's 43113
    bitrate: int = spec(ge=0, le=8_000_000, default=0)  # slcan/pcan/...; 0 = interface default

    def bus_options(self) -> dict:
        """The keyword arguments `flightsw.devices.can_bus.open_bus` takes besides interface and channel.

        Returns
        -------
        dict
            ``port`` (udp_multicast, when set) and ``bitrate`` (when set).
        """
        opts = {}
        if self.interface == "udp_multicast" and self.udp_port:
            opts["port"] = self.udp_port
        if self.bitrate:
            opts["bitrate"] = self.bitrate
        return opts


@dataclass(frozen=True)
class DeviceLinkSection:
    """[device_link]: how the gyro and fin servos are reached.

    Attributes
    ----------
    transport : str
        A name of `flightsw.devices.transports.TRANSPORTS`: ``can``, the
        ICD's frames on [bus]; ``mavlink``, PX4-style HIL_SENSOR in and
        HIL_ACTUATOR_CONTROLS out (simulation only) on `mavlink_url`.
    mavlink_url : str
        The ``mavlink`` transport's endpoint, ``udpin:HOST:PORT``.
    """

    transport: str = spec(choices=tuple(TRANSPORTS), default="can")
    mavlink_url: str = spec(default="udpin:127.0.0.1:4560")


@dataclass(frozen=True)
class GyroStreamSection:
    """[gyro_stream]: end-to-end protection of the gyro's samples (docs/icd-revision-3.md).

    Attributes
    ----------
    protect : bool
        Apply the rules below (``false``: revision 2's per-frame checks only).
    max_counter_delta : int
        Largest advance of the sample counter accepted as lost frames; a bigger
        jump, or a counter from the past, is a ``wrong_sequence``.
    max_rate_step_rad_s : float
        Plausibility: the largest change of the pitch rate per sample period,
        rad/s. The airframe cannot change the gyro's output by more than 0.0336
        rad/s in 10 ms (0.058 on the worst of the +-40 % cases;
        ``flightsw.control.plausibility``); 0.2 leaves a margin of 3.4.
    max_samples_per_cycle : int
        More accepted samples than this between two control cycles are an
        ``insertion`` (the gyro sends one per period; a cycle delayed by the
        host sees two). On the wall clock one more is allowed: its cycle and
        the gyro drift.
    window_size : int
        Control cycles the stream state machine counts over.
    min_ok_init, max_error_init, min_ok_valid, max_error_valid, min_ok_invalid, max_error_invalid : int
        Its thresholds (`flightsw.devices.e2e.StreamStateMachine`): INIT ->
        VALID, VALID staying VALID, INVALID -> VALID (a clean window).
    detect_stuck : bool
        Apply the stuck-gyro rule (`flightsw.devices.e2e.StuckCheck`): a value
        identical for ``stuck_samples`` samples after the commanded pitch
        deflection moved by more than ``stuck_min_fin_motion_rad`` is ``stuck``.
    stuck_samples : int
        Samples with the same value after the fins moved; a real gyro answers
        within about 3 (T_d, servo, airframe and gyro lags), so 10 leaves 3x.
    stuck_min_fin_motion_rad : float
        Motion of the commanded pitch deflection, rad, that a real gyro cannot
        help seeing: 5e-4 rad (5 FIN_CMD quanta, 1 % of the fin limit) moves the
        body rate by hundreds of the frame's 1e-6 rad/s quanta; on the nominal
        lockstep run no value stayed for more than 2 samples after even 1e-4.
    check_rate, rate_jitter_periods, rate_max_burst, rate_clean_periods : bool, float, float, float
        Rule 6 (`flightsw.devices.stream_rate.RateCheck`): every well-formed frame of
        the stream takes one sample period's credit; a sample that comes
        before its period is held until due, and a stream more than
        ``rate_max_burst`` frames ahead of the periods is over rate: every
        sample refused until ``rate_clean_periods`` clean periods.
    """

    protect: bool = spec(default=True)
    max_counter_delta: int = spec(ge=1, le=255, default=3)
    max_rate_step_rad_s: float = spec(gt=0.0, le=100.0, default=0.2)
    max_samples_per_cycle: int = spec(ge=1, le=100, default=2)
    window_size: int = spec(ge=1, le=255, default=10)
    min_ok_init: int = spec(ge=1, le=255, default=2)
    max_error_init: int = spec(ge=0, le=255, default=0)
    min_ok_valid: int = spec(ge=0, le=255, default=1)
    max_error_valid: int = spec(ge=0, le=255, default=2)
    min_ok_invalid: int = spec(ge=1, le=255, default=8)
    max_error_invalid: int = spec(ge=0, le=255, default=0)
    detect_stuck: bool = spec(default=True)
    stuck_samples: int = spec(ge=1, le=10000, default=10)
    stuck_min_fin_motion_rad: float = spec(gt=0.0, le=1.0, default=0.0005)
    # Rule 6 (docs/icd-revision-3.md, revision 3a): the stream judged as a whole (stream_rate.RateCheck).
    check_rate: bool = spec(default=True, doc="judge the stream as a whole: no more well-formed frames of 0x100 "
                                              "than the gyro's one a period (rule 6)")
    rate_jitter_periods: float = spec(ge=0.0, le=1.0, default=0.3,
                                      doc="receive jitter, sample periods: how late a frame may be without "
                                          "making the next one early (3 ms at 100 Hz)")
    rate_max_burst: float = spec(gt=0.0, le=50.0, default=5.0,
                                 doc="frames ahead of the elapsed periods (the gyro's late frames coming out "
                                     "together after a stall of its sender, 50 ms) beyond which the stream is "
                                     "over rate")
    rate_clean_periods: float = spec(gt=0.0, le=10000.0, default=50.0,
                                     doc="sample periods without a frame more than half a period early that end "
                                         "the over-rate verdict (a clean window, 0.5 s)")


@dataclass(frozen=True)
class BusHealthSection:
    """[bus_health]: when the CAN bus counts as compromised (`flightsw.devices.bus_health`).

    Judged once a second over the last `window_s`; a status change is told in
    a STATUSTEXT, sets the FCC's NODE_STATUS state, and FAULT clears the gyro's
    health bit in SYS_STATUS and denies arming.

    Attributes
    ----------
    window_s : float
        The sliding window, s.
    degraded_rejected_per_s, fault_rejected_per_s : float
        Bad frames a second (rejected of any kind, and error frames) above
        which the bus is DEGRADED, FAULT. A healthy bus has none.
    degraded_load_ratio, fault_load_ratio : float
        A consumed identifier carrying more than this times its ICD load
        (GYRO_PITCH_RATE and FIN_POS once per sample period, NODE_STATUS 1 Hz)
        makes the bus DEGRADED, FAULT (a babbling node with that identifier).
    """

    window_s: float = spec(gt=0.0, le=60.0, default=5.0, doc="sliding window of the judge, s")
    degraded_rejected_per_s: float = spec(gt=0.0, default=1.0, doc="bad frames/s above which the bus is DEGRADED")
    fault_rejected_per_s: float = spec(gt=0.0, default=50.0, doc="bad frames/s above which the bus is FAULT")
    degraded_load_ratio: float = spec(gt=1.0, default=1.5,
                                      doc="a consumed id's load over its ICD rate above which the bus is DEGRADED")
    fault_load_ratio: float = spec(gt=1.0, default=3.0,
                                   doc="a consumed id's load over its ICD rate above which the bus is FAULT")
