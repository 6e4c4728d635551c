"""Pitch-rate gyro (paper Eq. 11, G_s) with noise, bias, range and a fault flag.

G_s(s) = omega_2^2/(s^2 + 2 zeta_2 omega_2 s + omega_2^2) * (-tau s + 1)/(tau s + 1)

with omega_2 = 54 pi rad/s, zeta_2 = 0.5, tau = 0.0085 s. The dynamics run at
the physics step (exact zero-order-hold discretisation); a sample adds bias and
white noise, then applies the measurement range.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from sim.integrators import DiscreteThirdOrder, second_order_first_order_state_space


@dataclass(frozen=True)
class GyroParams:
    """Gyro parameters, SI (configs/airframe.toml [gyro]).

    Attributes
    ----------
    natural_frequency_rad_s : float
        omega_2 (Eq. 11).
    damping_ratio : float
        zeta_2.
    allpass_time_constant_s : float
        tau of the all-pass.
    noise_density_rad_s_sqrt_hz : float, default 0
        Rate noise density (angle random walk), (rad/s)/sqrt(Hz). A sample
        taken every T gets std = density / sqrt(T), the usual continuous to
        discrete conversion for white rate noise averaged over the sample
        interval. Not in the paper.
    noise_std_rad_s : float, default 0
        Per-sample noise std, rad/s; an alternative to the density (give one).
    bias_rad_s : float, default 0
        Constant bias added to every sample, rad/s. Not in the paper.
    range_rad_s : float, default inf
        Measurement range: samples are clipped to +-range and flagged over-range.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11 (G_s).
    """

    natural_frequency_rad_s: float
    damping_ratio: float
    allpass_time_constant_s: float
    noise_density_rad_s_sqrt_hz: float = 0.0
    noise_std_rad_s: float = 0.0
    bias_rad_s: float = 0.0
    range_rad_s: float = math.inf

    @classmethod
    def from_config(cls, cfg: dict) -> GyroParams:
        """Pick [gyro] from the whole parsed TOML; Hz becomes rad/s.

        The optional keys noise_density_rad_s_sqrt_hz, noise_std_rad_s,
        bias_rad_s and range_rad_s default to an ideal sensor when absent.

        Parameters
        ----------
        cfg : dict
            The whole parsed airframe TOML (configs/airframe.toml); only its
            [gyro] table is read (natural frequency in Hz).

        Returns
        -------
        GyroParams
            The parameters in SI: omega_2 in rad/s, tau in s.
        """
        gyro = cfg["gyro"]
        return cls(
            natural_frequency_rad_s=2.0 * math.pi * float(gyro["natural_frequency_hz"]),
            damping_ratio=float(gyro["damping_ratio"]),
            allpass_time_constant_s=float(gyro["allpass_time_constant_s"]),
            noise_density_rad_s_sqrt_hz=float(gyro.get("noise_density_rad_s_sqrt_hz", 0.0)),
            noise_std_rad_s=float(gyro.get("noise_std_rad_s", 0.0)),
            bias_rad_s=float(gyro.get("bias_rad_s", 0.0)),
            range_rad_s=float(gyro.get("range_rad_s", math.inf)),
        )

    def state_space(self):
        """Continuous (A, B, C) of G_s; see ``sim.integrators``.

        Returns
        -------
        a, b, c : numpy.ndarray
            Shapes (3, 3), (3,), (3,); input the true pitch rate, output the
            filtered rate, both rad/s.
        """
        tau = self.allpass_time_constant_s
        return second_order_first_order_state_space(
            self.natural_frequency_rad_s, self.damping_ratio, -tau, tau
        )


class GyroSample(NamedTuple):
    """One gyro output sample.

    Attributes
    ----------
    rate_rad_s : float
        Measured pitch rate Omega_s, after bias, noise and clipping.
    over_range : bool
        The unclipped value was beyond +-range_rad_s.
    fault : bool
        The sensor-fault flag was set.
    """

    rate_rad_s: float
    over_range: bool
    fault: bool


def sample_noise_std_rad_s(params: GyroParams, sample_interval_s: float) -> float:
    """Per-sample noise std for the given sample interval, rad/s.

    Parameters
    ----------
    params : GyroParams
        Gives the noise as a density or as a per-sample std (at most one > 0).
    sample_interval_s : float
        Interval T between samples, s (> 0; only read for a density).

    Returns
    -------
    float
        ``noise_std_rad_s`` if given, else density / sqrt(T), rad/s (0 for no noise).

    Raises
    ------
    ValueError
        If the density or std is negative, both are given, or T is not finite and > 0.
    """
    if params.noise_density_rad_s_sqrt_hz < 0.0 or params.noise_std_rad_s < 0.0:
        raise ValueError("gyro noise density and std must be >= 0")
    if params.noise_density_rad_s_sqrt_hz > 0.0 and params.noise_std_rad_s > 0.0:
        raise ValueError("give the gyro noise as a density or as a std, not both")
    if params.noise_std_rad_s > 0.0:
        return params.noise_std_rad_s
    if not (math.isfinite(sample_interval_s) and sample_interval_s > 0.0):
        raise ValueError(f"gyro sample interval must be finite and > 0 s, got {sample_interval_s!r}")
    return params.noise_density_rad_s_sqrt_hz / math.sqrt(sample_interval_s)


class Gyro:
    """Rate gyro: G_s dynamics at the physics step, sampled with noise on demand.

    Parameters
    ----------
    params : GyroParams
        Parameters of G_s, the noise, bias and range.
    step_s : float
        Physics step, s.
    sample_interval_s : float
        Interval between samples, s (the gyro's output rate); sets the noise std
        from the density.
    rng : numpy.random.Generator, optional
        Source of the noise. Required when there is noise, so that every run
        is reproducible from its seed.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11 (G_s).
    """

    def __init__(
        self,
        params: GyroParams,
        step_s: float,
        sample_interval_s: float,
        rng: np.random.Generator | None = None,
    ) -> None:
        self.params = params
        self.noise_std_rad_s = sample_noise_std_rad_s(params, sample_interval_s)
        if self.noise_std_rad_s > 0.0 and not isinstance(rng, np.random.Generator):
            raise ValueError("a gyro with noise needs a seeded numpy.random.Generator (rng)")
        if not params.range_rad_s > 0.0:
            raise ValueError(f"gyro range must be > 0 rad/s, got {params.range_rad_s!r}")
        self._rng = rng
        a, b, c = params.state_space()
        self._dynamics = DiscreteThirdOrder.zoh(a, b, c, step_s)
        self.step = self._dynamics.step
        self.fault = False

    def reset(self, rate_rad_s: float = 0.0) -> None:
        """Put the sensor at rest reading the constant true rate ``rate_rad_s``; clear the fault.

        Parameters
        ----------
        rate_rad_s : float, default 0
            True pitch rate Omega held before time zero, rad/s.
        """
        self._dynamics.reset(rate_rad_s)
        self.fault = False

    # step(rate_rad_s) -> float is bound in __init__ straight to the dynamics:
    # advance one physics step with the true rate held, return the filtered rate.

    @property
    def filtered_rate_rad_s(self) -> float:
        """Output of G_s now, without bias, noise or clipping."""
        return self._dynamics.output()

    def set_fault(self, fault: bool) -> None:
        """Set or clear the sensor-fault flag (reported in every sample).

        Parameters
        ----------
        fault : bool
            True to set the flag, False to clear it.
        """
        self.fault = bool(fault)

    def sample(self) -> GyroSample:
        """Take one output sample: G_s output + bias + noise, clipped to the range.

        Draws one normal variate from ``rng`` when there is noise.

        Returns
        -------
        GyroSample
            The measured rate Omega_s in rad/s, the over-range flag and the fault flag.
        """
        value = self._dynamics.output() + self.params.bias_rad_s
        if self.noise_std_rad_s > 0.0:
            value += self.noise_std_rad_s * float(self._rng.standard_normal())
        limit = self.params.range_rad_s
        over_range = abs(value) > limit
        if over_range:
            value = math.copysign(limit, value)
        return GyroSample(value, over_range, self.fault)
