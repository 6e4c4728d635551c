"""Realisation and exact discretisation of the third-order linear blocks.

Both device models of the paper's Eq. 11 have the same shape: a second-order
low-pass (omega, zeta) in series with a first-order section
(tau_num s + 1)/(tau_den s + 1). The fin servo's section is a lead-lag, the
gyro's is an all-pass (tau_num = -tau_den). This module builds one state-space
realisation for that shape, discretises it exactly with a zero-order hold
(matrix exponential, once), and steps it with plain float arithmetic.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm


def second_order_first_order_state_space(
    natural_frequency_rad_s: float,
    damping_ratio: float,
    numerator_time_constant_s: float,
    denominator_time_constant_s: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Continuous (A, B, C) of omega^2/(s^2+2 zeta omega s+omega^2) * (tn s+1)/(td s+1).

    The states have a meaning, which keeps the realisation well conditioned:
    x0 = p, the output of the second-order part; x1 = dp/dt; x2 = z, p passed
    through the lag 1/(td s + 1). The output is y = (tn/td) p + (1 - tn/td) z,
    which equals (tn s + 1)/(td s + 1) applied to p. D is zero (relative
    degree 2), and the DC gain is one.

    Parameters
    ----------
    natural_frequency_rad_s : float
        omega of the second-order part, rad/s (> 0).
    damping_ratio : float
        zeta of the second-order part (> 0).
    numerator_time_constant_s : float
        tn of the first-order section, s (any sign; negative gives a
        right-half-plane zero as in the gyro's all-pass).
    denominator_time_constant_s : float
        td of the first-order section, s (> 0).

    Returns
    -------
    a, b, c : numpy.ndarray
        Shapes (3, 3), (3,), (3,).
    """
    omega = float(natural_frequency_rad_s)
    zeta = float(damping_ratio)
    tau_num = float(numerator_time_constant_s)
    tau_den = float(denominator_time_constant_s)
    if not (math.isfinite(omega) and omega > 0.0):
        raise ValueError(f"natural frequency must be finite and > 0 rad/s, got {omega!r}")
    if not (math.isfinite(zeta) and zeta > 0.0):
        raise ValueError(f"damping ratio must be finite and > 0, got {zeta!r}")
    if not (math.isfinite(tau_den) and tau_den > 0.0):
        raise ValueError(f"denominator time constant must be finite and > 0 s, got {tau_den!r}")
    if not math.isfinite(tau_num):
        raise ValueError(f"numerator time constant must be finite, got {tau_num!r}")
    ratio = tau_num / tau_den
    a = np.array(
        [
            [0.0, 1.0, 0.0],
            [-omega * omega, -2.0 * zeta * omega, 0.0],
            [1.0 / tau_den, 0.0, -1.0 / tau_den],
        ]
    )
    b = np.array([0.0, omega * omega, 0.0])
    c = np.array([ratio, 0.0, 1.0 - ratio])
    return a, b, c


def zoh_discretise(a: np.ndarray, b: np.ndarray, sample_time_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact zero-order-hold discretisation of dx/dt = A x + B u.

    Uses expm([[A, B], [0, 0]] T) = [[Ad, Bd], [0, 1]], which is exact for an
    input held constant over each sample.

    Parameters
    ----------
    a : numpy.ndarray
        (n, n) continuous system matrix.
    b : numpy.ndarray
        (n,) continuous input vector.
    sample_time_s : float
        Hold interval T, s (> 0).

    Returns
    -------
    ad, bd : numpy.ndarray
        (n, n) and (n,).
    """
    sample_time_s = float(sample_time_s)
    if not (math.isfinite(sample_time_s) and sample_time_s > 0.0):
        raise ValueError(f"sample time must be finite and > 0 s, got {sample_time_s!r}")
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float).reshape(-1)
    n = a.shape[0]
    if a.shape != (n, n) or b.shape != (n,):
        raise ValueError(f"A must be square and B match it, got A {a.shape} and B {b.shape}")
    augmented = np.zeros((n + 1, n + 1))
    augmented[:n, :n] = a
    augmented[:n, n] = b
    phi = expm(augmented * sample_time_s)
    return phi[:n, :n].copy(), phi[:n, n].copy()


class DiscreteThirdOrder:
    """A third-order SISO discrete system x+ = Ad x + Bd u, y = C x, in plain floats.

    The matrices are unpacked into float attributes once so that a step is a
    handful of multiplications with no numpy and no allocation besides floats.

    Parameters
    ----------
    ad, bd, c : array_like
        (3, 3), (3,), (3,) discrete matrices (D is zero); I - Ad must be
        invertible (a steady state exists).
    """

    __slots__ = (
        "_a00", "_a01", "_a02", "_a10", "_a11", "_a12", "_a20", "_a21", "_a22",
        "_b0", "_b1", "_b2", "_c0", "_c1", "_c2", "_ss0", "_ss1", "_ss2",
        "x0", "x1", "x2",
    )

    def __init__(self, ad, bd, c) -> None:
        ad = np.asarray(ad, dtype=float)
        bd = np.asarray(bd, dtype=float).reshape(-1)
        c = np.asarray(c, dtype=float).reshape(-1)
        if ad.shape != (3, 3) or bd.shape != (3,) or c.shape != (3,):
            raise ValueError(
                f"expected Ad (3, 3), Bd (3,), C (3,), got {ad.shape}, {bd.shape}, {c.shape}"
            )
        (self._a00, self._a01, self._a02), (self._a10, self._a11, self._a12), (
            self._a20, self._a21, self._a22) = (tuple(float(v) for v in row) for row in ad)
        self._b0, self._b1, self._b2 = (float(v) for v in bd)
        self._c0, self._c1, self._c2 = (float(v) for v in c)
        # Steady state per unit input, (I - Ad)^-1 Bd, for starting at rest.
        steady = np.linalg.solve(np.eye(3) - ad, bd)
        self._ss0, self._ss1, self._ss2 = (float(v) for v in steady)
        self.x0 = self.x1 = self.x2 = 0.0

    @classmethod
    def zoh(cls, a, b, c, sample_time_s: float) -> DiscreteThirdOrder:
        """Discretise continuous (A, B, C) with a zero-order hold at sample_time_s.

        Parameters
        ----------
        a : array_like
            (3, 3) continuous system matrix.
        b : array_like
            (3,) continuous input vector.
        c : array_like
            (3,) output vector (kept as is: the hold does not change it).
        sample_time_s : float
            Hold interval T, s (> 0).

        Returns
        -------
        DiscreteThirdOrder
            The discrete system, at rest at zero.
        """
        ad, bd = zoh_discretise(a, b, sample_time_s)
        return cls(ad, bd, c)

    def reset(self, steady_input: float = 0.0) -> float:
        """Set the state to the steady state for a constant input; return the output.

        Parameters
        ----------
        steady_input : float, default 0
            The input u held for all time before now.

        Returns
        -------
        float
            The output y = C x at that steady state (u times the DC gain).
        """
        u = float(steady_input)
        self.x0 = self._ss0 * u
        self.x1 = self._ss1 * u
        self.x2 = self._ss2 * u
        return self.output()

    def output(self) -> float:
        """y = C x at the present state.

        Returns
        -------
        float
            The output y.
        """
        return self._c0 * self.x0 + self._c1 * self.x1 + self._c2 * self.x2

    def step(self, u: float) -> float:
        """Advance one sample with input u held; return the output at the new sample.

        Parameters
        ----------
        u : float
            The input, held over the sample.

        Returns
        -------
        float
            The output y = C x at the new state.
        """
        x0 = self.x0
        x1 = self.x1
        x2 = self.x2
        n0 = self._a00 * x0 + self._a01 * x1 + self._a02 * x2 + self._b0 * u
        n1 = self._a10 * x0 + self._a11 * x1 + self._a12 * x2 + self._b1 * u
        n2 = self._a20 * x0 + self._a21 * x1 + self._a22 * x2 + self._b2 * u
        self.x0 = n0
        self.x1 = n1
        self.x2 = n2
        return self._c0 * n0 + self._c1 * n1 + self._c2 * n2

    @property
    def state(self) -> tuple[float, float, float]:
        """The state (x0, x1, x2) in the realisation's basis."""
        return (self.x0, self.x1, self.x2)
