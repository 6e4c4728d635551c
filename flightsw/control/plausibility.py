"""How fast the gyro's output can change: the bound behind ``[gyro_stream].max_rate_step_rad_s``.

The flight software integrates the gyro into its pitch, so one accepted wrong
rate is a permanent attitude error. A receiver can reject a sample that the
airframe could not have produced: the measured rate Omega_s is the gyro G_s
(Eq. 11) of the body rate, which the airframe (Eq. 9-10) makes from the fins
through the actuators G_a (Eq. 11). For any fin command within the limit
|delta| <= delta_max, the rate's derivative obeys

    |dOmega_s/dt| <= delta_max * || g ||_1,

where g is the impulse response from the commanded fin to dOmega_s/dt, i.e. of
s G_s(s) G_q(s) G_a(s), and ||g||_1 its integral of |g| (the L-infinity gain of
the system). One sample period T_s later the rate has moved by at most
T_s times that. This module computes the figure at design time (python-control);
the flight software reads only the configured bound, which adds a margin for
what the linear model leaves out (gusts, the nonlinear model, noise).

References
----------
I. Škrjanc, "A Decomposed-model Predictive Functional Control Approach to
Air-vehicle Pitch-angle Control", J. Intell. Robot. Syst. (2006), Eq. 9-11.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from flightsw.control.airframe import AirframeConfig


class RateStepBound(NamedTuple):
    """The gyro's largest change per sample period under any admissible fin command."""

    rate_derivative_gain_per_s: float   # ||g||_1 of fin command -> dOmega_s/dt, (rad/s^2) per rad
    fin_limit_rad: float                # delta_max, per fin (the airframe's [actuator].fin_limit_rad)
    max_rate_derivative_rad_s2: float   # delta_max ||g||_1
    sample_time_s: float                # T_s
    max_rate_step_rad_s: float          # T_s delta_max ||g||_1: the model's bound per period


def gyro_rate_step_bound(cfg: AirframeConfig, horizon_s: float = 30.0, steps: int = 600_000) -> RateStepBound:
    """The linear model's bound on |Omega_s(k) - Omega_s(k-1)| (see the module docstring).

    Parameters
    ----------
    cfg : AirframeConfig
        Airframe, actuator, gyro and timing (paper Eq. 9-11, Sec. 4).
    horizon_s : float
        How long the impulse response is integrated; it must have decayed by then.
    steps : int
        Points of the integration grid.

    Returns
    -------
    RateStepBound
        The figures of the bound.

    References
    ----------
    I. Škrjanc, "A Decomposed-model Predictive Functional Control Approach to
    Air-vehicle Pitch-angle Control", J. Intell. Robot. Syst. (2006), Eq. 9-11.
    """
    import control

    from flightsw.control.linear_model import actuator_tf, body_coefficients, body_rate_tf, gyro_tf

    coeffs = body_coefficients(cfg.airframe, cfg.environment)
    chain = actuator_tf(cfg.actuator) * body_rate_tf(coeffs) * gyro_tf(cfg.gyro) * control.tf("s")
    t = np.linspace(0.0, horizon_s, steps + 1)
    _, g = control.impulse_response(chain, t)
    gain = float(np.trapezoid(np.abs(g), t))
    limit = cfg.actuator.fin_limit_rad
    ts = cfg.timing.sample_time_s
    return RateStepBound(gain, limit, gain * limit, ts, gain * limit * ts)
