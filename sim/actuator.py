"""Fin servos of the X tail (paper Eq. 11, G_a) and the pitch unmix.

G_a(s) = omega_1^2/(s^2 + 2 zeta_1 omega_1 s + omega_1^2) * (tau_a1 s + 1)/(tau_a2 s + 1)

with omega_1 = 28 pi rad/s, zeta_1 = 0.5, 1/tau_a1 = 40 pi 1/s, 1/tau_a2 = 5 pi 1/s,
unit DC gain. Each of the four fins has its own servo; its command is limited to
+-fin_limit_rad (Sec. 2: -0.05 rad <= delta <= 0.05 rad) before the servo.

Fin convention of this project: fins are numbered 1 upper-right, 2 lower-right,
3 lower-left, 4 upper-left, looking forward from behind; a positive deflection
rotates a fin about its own outward hinge axis by the right-hand rule. A pure
pitch command d deflects (fin1, fin2, fin3, fin4) = (+d, +d, -d, -d).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from sim.integrators import DiscreteThirdOrder, second_order_first_order_state_space


@dataclass(frozen=True)
class ActuatorParams:
    """Fin-servo parameters, SI (configs/airframe.toml [actuator]).

    Attributes
    ----------
    natural_frequency_rad_s : float
        omega_1 (Eq. 11).
    damping_ratio : float
        zeta_1.
    lead_time_constant_s : float
        tau_a1 (numerator).
    lag_time_constant_s : float
        tau_a2 (denominator).
    fin_limit_rad : float
        Command limit per fin, rad.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 11 (G_a), and the fin constraint of Sec. 2.
    """

    natural_frequency_rad_s: float
    damping_ratio: float
    lead_time_constant_s: float
    lag_time_constant_s: float
    fin_limit_rad: float

    @classmethod
    def from_config(cls, cfg: dict) -> ActuatorParams:
        """Pick [actuator] from the whole parsed TOML; corners in Hz become tau = 1/(2 pi f).

        Parameters
        ----------
        cfg : dict
            The whole parsed airframe TOML (configs/airframe.toml); only its
            [actuator] table is read (natural frequency and corners in Hz).

        Returns
        -------
        ActuatorParams
            The parameters in SI: omega_1 in rad/s, tau_a1 and tau_a2 in s.
        """
        act = cfg["actuator"]
        return cls(
            natural_frequency_rad_s=2.0 * math.pi * float(act["natural_frequency_hz"]),
            damping_ratio=float(act["damping_ratio"]),
            lead_time_constant_s=1.0 / (2.0 * math.pi * float(act["lead_corner_hz"])),
            lag_time_constant_s=1.0 / (2.0 * math.pi * float(act["lag_corner_hz"])),
            fin_limit_rad=float(act["fin_limit_rad"]),
        )

    def state_space(self):
        """Continuous (A, B, C) of G_a; see ``sim.integrators``.

        Returns
        -------
        a, b, c : numpy.ndarray
            Shapes (3, 3), (3,), (3,); input the fin command, output the fin
            position, both rad.
        """
        return second_order_first_order_state_space(
            self.natural_frequency_rad_s,
            self.damping_ratio,
            self.lead_time_constant_s,
            self.lag_time_constant_s,
        )


def pitch_deflection_rad(f1: float, f2: float, f3: float, f4: float) -> float:
    """Effective pitch deflection delta_a from the four fin positions, rad.

    delta_a = (f1 + f2 - f3 - f4) / 4, the inverse of the pure-pitch mix
    (+d, +d, -d, -d); roll (+,+,+,+) and yaw (+,-,-,+) patterns give zero.
    The mean (not the sum) is right because the paper's n_e = 2 sqrt 2 in
    Eq. 7, four fins times cos 45 deg, already accounts for the four fins
    acting on pitch: delta_a is the deflection of one equivalent fin.

    Parameters
    ----------
    f1, f2, f3, f4 : float
        Positions of fins 1 (upper right), 2 (lower right), 3 (lower left)
        and 4 (upper left), rad.

    Returns
    -------
    float
        delta_a, the deflection of the one equivalent pitch fin, rad.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 7 (n_e).
    """
    return 0.25 * (f1 + f2 - f3 - f4)


def pure_pitch_fins_rad(delta_rad: float) -> tuple[float, float, float, float]:
    """Fin deflections (fin1..fin4) for a pure pitch deflection ``delta_rad``.

    Parameters
    ----------
    delta_rad : float
        Pitch deflection d, rad.

    Returns
    -------
    tuple of float
        (+d, +d, -d, -d) for fins 1 to 4, rad.
    """
    d = float(delta_rad)
    return (d, d, -d, -d)


def limit_fin_command_rad(command_rad: float, fin_limit_rad: float) -> float:
    """Clamp a fin command to +-fin_limit_rad.

    Parameters
    ----------
    command_rad : float
        Fin command, rad.
    fin_limit_rad : float
        Command limit per fin, rad (> 0).

    Returns
    -------
    float
        ``command_rad`` clamped to [-fin_limit_rad, fin_limit_rad], rad.
    """
    if command_rad > fin_limit_rad:
        return fin_limit_rad
    if command_rad < -fin_limit_rad:
        return -fin_limit_rad
    return command_rad


def slew_limited(command_rad: Any, previous_rad: Any, step_rad: Any, clip: Any = None) -> Any:
    """What a slow servo's dynamics follow: the command, moved at most ``step_rad`` from ``previous_rad``.

    Written once for the plant's floats and the campaign's arrays of cases.

    Parameters
    ----------
    command_rad : float or array
        The (limited) fin command, rad.
    previous_rad : float or array
        What the dynamics followed at the previous physics step, rad.
    step_rad : float or array
        The slew limit times the physics step, rad (inf: no limit).
    clip : callable, optional
        ``clip(x, lo, hi)`` for arrays (``numpy.clip``); None for floats.

    Returns
    -------
    float or array
        ``command_rad`` clamped to ``previous_rad +- step_rad``.
    """
    if clip is not None:
        return clip(command_rad, previous_rad - step_rad, previous_rad + step_rad)
    if command_rad > previous_rad + step_rad:
        return previous_rad + step_rad
    if command_rad < previous_rad - step_rad:
        return previous_rad - step_rad
    return command_rad


class FinServo:
    """One fin servo: command limit, then G_a discretised exactly (ZOH) at step_s.

    Parameters
    ----------
    params : ActuatorParams
        Parameters of G_a and the fin command limit.
    step_s : float
        Physics step, s; the command is held over each step.
    """

    __slots__ = ("fin_limit_rad", "_dynamics", "position_rad", "fault", "_step_s", "_slew_step_rad",
                 "_slow_command_rad")

    def __init__(self, params: ActuatorParams, step_s: float) -> None:
        a, b, c = params.state_space()
        self.fin_limit_rad = float(params.fin_limit_rad)
        if not (math.isfinite(self.fin_limit_rad) and self.fin_limit_rad > 0.0):
            raise ValueError(f"fin limit must be finite and > 0 rad, got {params.fin_limit_rad!r}")
        self._dynamics = DiscreteThirdOrder.zoh(a, b, c, step_s)
        self.position_rad = 0.0
        #: None (healthy), "stuck" or "slow"; see set_fault.
        self.fault: str | None = None
        self._step_s = float(step_s)
        self._slew_step_rad = 0.0
        self._slow_command_rad = 0.0

    def set_fault(self, kind: str | None, slew_rad_s: float = 0.0) -> None:
        """Make the servo faulty, or healthy again (``kind`` None).

        ``stuck``: the fin stays where it is (the dynamics stop; they resume
        from there when the fault clears). ``slow``: the command the servo's
        dynamics follow moves towards the real command at most ``slew_rad_s``
        (a servo short of speed), starting from the fin's present position.

        Parameters
        ----------
        kind : {None, 'stuck', 'slow'}
            The fault; None makes the servo healthy again.
        slew_rad_s : float, default 0
            Slew-rate limit of the ``slow`` fault, rad/s (> 0 for ``slow``;
            ignored otherwise).

        Raises
        ------
        ValueError
            If ``kind`` is none of those, or ``slew_rad_s`` is not > 0 for ``slow``.
        """
        if kind not in (None, "stuck", "slow"):
            raise ValueError(f"servo fault {kind!r} is not None, 'stuck' or 'slow'")
        if kind == "slow":
            if not slew_rad_s > 0.0:
                raise ValueError(f"slew_rad_s must be > 0, got {slew_rad_s!r}")
            if self.fault != "slow":
                self._slow_command_rad = self.position_rad
            self._slew_step_rad = slew_rad_s * self._step_s
        self.fault = kind

    def _faulty_step(self, command_rad: float) -> float:
        if self.fault == "stuck":
            return self.position_rad
        self._slow_command_rad = slow = slew_limited(command_rad, self._slow_command_rad, self._slew_step_rad)
        self.position_rad = position = self._dynamics.step(slow)
        return position

    def reset(self, position_rad: float = 0.0) -> None:
        """Put the servo at rest at ``position_rad`` (limited).

        Parameters
        ----------
        position_rad : float, default 0
            Fin position to hold at rest, rad; clamped to +-fin_limit_rad.
        """
        held = limit_fin_command_rad(float(position_rad), self.fin_limit_rad)
        self.position_rad = self._dynamics.reset(held)

    def step(self, command_rad: float) -> float:
        """Advance one step with ``command_rad`` held; return the new fin position, rad.

        Parameters
        ----------
        command_rad : float
            Fin command, rad, held over the step; clamped to +-fin_limit_rad.

        Returns
        -------
        float
            Fin position at the end of the step, rad.
        """
        limit = self.fin_limit_rad
        if command_rad > limit:
            command_rad = limit
        elif command_rad < -limit:
            command_rad = -limit
        if self.fault is not None:
            return self._faulty_step(command_rad)
        self.position_rad = position = self._dynamics.step(command_rad)
        return position


class FinActuators:
    """The four independent fin servos of the X tail.

    Parameters
    ----------
    params : ActuatorParams
        Parameters shared by the four servos.
    step_s : float
        Physics step, s.
    """

    def __init__(self, params: ActuatorParams, step_s: float) -> None:
        self.params = params
        self.servos = tuple(FinServo(params, step_s) for _ in range(4))
        self._steps = tuple(servo.step for servo in self.servos)

    def reset(self, positions_rad=(0.0, 0.0, 0.0, 0.0)) -> None:
        """Put all four servos at rest at the given positions.

        Parameters
        ----------
        positions_rad : sequence of 4 float, default (0, 0, 0, 0)
            Positions of fins 1 to 4, rad; each clamped to the fin limit.

        Raises
        ------
        ValueError
            If ``positions_rad`` does not hold four values.
        """
        positions = tuple(positions_rad)
        if len(positions) != 4:
            raise ValueError(f"need four fin positions, got {len(positions)}")
        for servo, position in zip(self.servos, positions):
            servo.reset(position)

    def step(self, f1: float, f2: float, f3: float, f4: float) -> float:
        """Advance all servos one step with the commands held; return delta_a, rad.

        Parameters
        ----------
        f1, f2, f3, f4 : float
            Commands of fins 1 to 4, rad, held over the step.

        Returns
        -------
        float
            delta_a of the fin positions at the end of the step, rad
            (see ``pitch_deflection_rad``).
        """
        s1, s2, s3, s4 = self._steps
        return pitch_deflection_rad(s1(f1), s2(f2), s3(f3), s4(f4))

    @property
    def positions_rad(self) -> tuple[float, float, float, float]:
        """Fin positions (fin1..fin4), rad."""
        s = self.servos
        return (s[0].position_rad, s[1].position_rad, s[2].position_rad, s[3].position_rad)

    @property
    def pitch_deflection_rad(self) -> float:
        """delta_a of the present fin positions, rad."""
        return pitch_deflection_rad(*self.positions_rad)
