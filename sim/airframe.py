"""Nonlinear 2-D rigid winged body of the paper (Skrjanc 2006, Eq. 1-8).

State, body axes (x forward, z down, pitch nose-up positive):
``(v_x, v_z, theta, omega)`` in m/s, m/s, rad, rad/s.
Input: effective pitch deflection delta_a, rad (see ``sim.actuator``).

Equations as printed, with Eq. 8's misprint F_YB read as F_ZB::

    q     = rho v^2 / 2,   v = sqrt(v_x^2 + v_z^2)                  (Eq. 2)
    alpha = atan2(v_z + omega l_cp, v_x)                           (Eq. 2)
    F_L = q S C_La alpha,  F_D = q S C_D                           (Eq. 2)
    F_XB = -F_D cos a + F_L sin a,  F_ZB = -F_L cos a - F_D sin a  (Eq. 3)
    M_B = q S l C_Ma alpha                                         (Eq. 4)
    F_C = q S C_Ld delta_a                                         (Eq. 6)
    F_XC = n_e F_C sin a,  F_ZC = n_e F_C cos a,  M_C = F_ZC l_c   (Eq. 7)
    m (dv_x/dt + omega v_z) = F_X - m g sin theta                  (Eq. 1)
    m (dv_z/dt - omega v_x) = F_Z + m g cos theta                  (Eq. 1)
    I_y domega/dt = M,  dtheta/dt = omega                          (Eq. 1)

C_Ma is taken from the config (Eq. 4), not recomputed from Eq. 5.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

State = tuple[float, float, float, float]
FastDerivatives = Callable[[float, float, float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class AirframeParams:
    """Airframe and environment parameters, SI units (configs/airframe.toml).

    Attributes
    ----------
    air_density_kg_m3 : float
        rho (not in paper; ISA value in the config).
    gravity_m_s2 : float
        g.
    airspeed_m_s : float
        v_x of the linearisation point (Sec. 2, after Eq. 8).
    mass_kg, pitch_inertia_kg_m2 : float
        m and I_y.
    reference_area_m2, reference_length_m : float
        S and l.
    lift_slope_per_rad, moment_slope_per_rad, control_lift_slope_per_rad : float
        C_La (Eq. 2), C_Ma (Eq. 4), C_Ld (Eq. 6), per rad.
    control_arm_m, pressure_arm_m : float
        l_c (Eq. 7) and l_cp (Eq. 2, 5); negative = behind the centre of gravity.
    elevator_effectiveness : float
        n_e of Eq. 7 (2 sqrt 2).
    drag_coefficient : float
        C_D (not in paper; only the nonlinear model uses it).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1-8, and the linearisation point of Sec. 2.
    """

    air_density_kg_m3: float
    gravity_m_s2: float
    airspeed_m_s: float
    mass_kg: float
    pitch_inertia_kg_m2: float
    reference_area_m2: float
    reference_length_m: float
    lift_slope_per_rad: float
    moment_slope_per_rad: float
    control_lift_slope_per_rad: float
    control_arm_m: float
    pressure_arm_m: float
    elevator_effectiveness: float
    drag_coefficient: float

    @classmethod
    def from_config(cls, cfg: dict) -> AirframeParams:
        """Pick [environment] and [airframe] from the whole parsed airframe TOML.

        Parameters
        ----------
        cfg : dict
            The whole parsed airframe TOML (configs/airframe.toml); its
            [environment] and [airframe] tables are read, already in SI units.

        Returns
        -------
        AirframeParams
            The parameters, as floats.
        """
        env = cfg["environment"]
        air = cfg["airframe"]
        return cls(
            air_density_kg_m3=float(env["air_density_kg_m3"]),
            gravity_m_s2=float(env["gravity_m_s2"]),
            airspeed_m_s=float(air["airspeed_m_s"]),
            mass_kg=float(air["mass_kg"]),
            pitch_inertia_kg_m2=float(air["pitch_inertia_kg_m2"]),
            reference_area_m2=float(air["reference_area_m2"]),
            reference_length_m=float(air["reference_length_m"]),
            lift_slope_per_rad=float(air["lift_slope_per_rad"]),
            moment_slope_per_rad=float(air["moment_slope_per_rad"]),
            control_lift_slope_per_rad=float(air["control_lift_slope_per_rad"]),
            control_arm_m=float(air["control_arm_m"]),
            pressure_arm_m=float(air["pressure_arm_m"]),
            elevator_effectiveness=float(air["elevator_effectiveness"]),
            drag_coefficient=float(air["drag_coefficient"]),
        )

    def linearisation_state(self) -> State:
        """The paper's linearisation point (v_x, 0, 0, 0), Sec. 2 after Eq. 8.

        Returns
        -------
        State
            (v_x, v_z, theta, omega) = (airspeed_m_s, 0, 0, 0) in m/s, m/s, rad, rad/s.

        References
        ----------
        I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
        Pitch-angle Control, 2006: Sec. 2, after Eq. 8.
        """
        return (self.airspeed_m_s, 0.0, 0.0, 0.0)

    def dynamic_pressure_pa(self, airspeed_m_s: float | None = None) -> float:
        """q = rho v^2 / 2 at the given airspeed (default: the linearisation airspeed).

        Parameters
        ----------
        airspeed_m_s : float, optional
            Airspeed v, m/s; None for ``self.airspeed_m_s``.

        Returns
        -------
        float
            Dynamic pressure q, Pa.
        """
        v = self.airspeed_m_s if airspeed_m_s is None else float(airspeed_m_s)
        return 0.5 * self.air_density_kg_m3 * v * v


@dataclass(frozen=True)
class TrimLoads:
    """Constant body-frame loads added to Eq. 8 (see ``trim_loads``).

    Attributes
    ----------
    force_x_n, force_z_n : float
        Added to F_X and F_Z, N.
    moment_n_m : float
        Added to M, N m.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 8 (the sums F_X, F_Z and M).
    """

    force_x_n: float = 0.0
    force_z_n: float = 0.0
    moment_n_m: float = 0.0


NO_TRIM = TrimLoads()


def make_derivatives(
    params: AirframeParams, *, trim: TrimLoads = NO_TRIM, gravity: bool = True,
    airspeed_hold: bool = False, math_module: Any = math,
) -> FastDerivatives:
    """Build the fast right-hand side f(v_x, v_z, theta, omega, delta_a).

    Pure: arithmetic and ``math_module``'s atan2, sqrt, sin and cos, every
    constant bound here. The one statement of Eq. 1-8: the plant calls it on
    floats with ``math``, the offline tier on arrays of cases (the fields of
    ``params`` and ``trim``, the states) with numpy's functions.

    Parameters
    ----------
    params : AirframeParams
        The airframe and environment, bound into the returned function.
    trim : TrimLoads
        Constant body-frame loads added to Eq. 8.
    gravity : bool
        Include the m g terms of Eq. 1.
    airspeed_hold : bool
        Hold the airspeed constant, as the paper's Sec. 4 assumes for the
        glide stage ("the velocity ... is assumed to be constant"): an axial
        force (thrust/brake) makes d|v|/dt = 0, so dv_x/dt = -v_z dv_z/dt / v_x.
        Without it, pitching up trades speed for height (phugoid) over tens of
        seconds, which no pitch-attitude study of the paper includes.
    math_module : module, default math
        ``math`` for floats; ``numpy`` (or the like) for arrays of cases.

    Returns
    -------
    callable
        ``f(v_x, v_z, theta, omega, delta_a) -> (dv_x/dt, dv_z/dt, domega/dt)``.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1-8.
    """
    atan2, sqrt, sin, cos = math_module.atan2, math_module.sqrt, math_module.sin, math_module.cos
    # A float flow of zero length has no direction: alpha's sin and cos are taken as (0, 1) then. An array
    # has no branch per element: a zero-length case divides to nan (only a diverged case gets there).
    guard_zero_flow = math_module is math
    half_rho_s = 0.5 * params.air_density_kg_m3 * params.reference_area_m2
    lift_slope, drag_coefficient = params.lift_slope_per_rad, params.drag_coefficient
    # n_e folded into the control coefficient: F_XC, F_ZC both carry n_e F_C (Eq. 7).
    control_slope = params.elevator_effectiveness * params.control_lift_slope_per_rad
    body_moment_slope = params.reference_length_m * params.moment_slope_per_rad
    control_arm, pressure_arm = params.control_arm_m, params.pressure_arm_m
    inv_mass, inv_inertia = 1.0 / params.mass_kg, 1.0 / params.pitch_inertia_kg_m2
    g = params.gravity_m_s2 if gravity else 0.0
    trim_x, trim_z, trim_m = trim.force_x_n, trim.force_z_n, trim.moment_n_m
    hold = bool(airspeed_hold)

    def derivatives(v_x: float, v_z: float, theta: float, omega: float, delta_a: float):
        flow_z = v_z + omega * pressure_arm
        alpha = atan2(flow_z, v_x)
        # sin and cos of alpha straight from its triangle, cheaper than sin(atan2()).
        v_x2 = v_x * v_x
        hyp = sqrt(v_x2 + flow_z * flow_z)
        if guard_zero_flow and not hyp > 0.0:
            sin_a = 0.0
            cos_a = 1.0
        else:
            sin_a = flow_z / hyp
            cos_a = v_x / hyp
        q_s = half_rho_s * (v_x2 + v_z * v_z)
        lift = q_s * lift_slope * alpha
        drag = q_s * drag_coefficient
        control = q_s * control_slope * delta_a  # n_e F_C
        force_z = (control - lift) * cos_a - drag * sin_a + trim_z
        moment = q_s * body_moment_slope * alpha + control * cos_a * control_arm + trim_m
        dv_z = force_z * inv_mass + g * cos(theta) + omega * v_x
        if hold:  # F_X is not needed: the axial force that holds |v| takes its place
            dv_x = -v_z * dv_z / v_x
        else:
            force_x = (lift + control) * sin_a - drag * cos_a + trim_x
            dv_x = force_x * inv_mass - g * sin(theta) - omega * v_z
        return (dv_x, dv_z, moment * inv_inertia)

    return derivatives


def make_rk4_step(derivatives: FastDerivatives) -> Callable[[State, float, float, float], State]:
    """Build a classical RK4 step for a right-hand side from ``make_derivatives``.

    The step takes (state, delta_start, delta_end, step_s). The input is taken
    as linear across the step (start value at the first stage, the mean at the
    two midpoint stages, end value at the last); pass equal values for an input
    held constant. The servo output is smooth, so the linear form keeps the
    coupling second-order accurate where a held value would lag half a step.
    Pure arithmetic: it steps floats (the plant) or arrays of cases (the
    campaign's offline tier) alike.

    Parameters
    ----------
    derivatives : callable
        ``f(v_x, v_z, theta, omega, delta_a) -> (dv_x/dt, dv_z/dt, domega/dt)``.

    Returns
    -------
    callable
        ``step(state, delta_start, delta_end, step_s) -> state``.
    """
    f = derivatives

    def step(state: State, delta_start: float, delta_end: float, step_s: float) -> State:
        v_x, v_z, theta, omega = state
        half = 0.5 * step_s
        delta_mid = 0.5 * (delta_start + delta_end)
        k1x, k1z, k1w = f(v_x, v_z, theta, omega, delta_start)
        w2 = omega + half * k1w
        k2x, k2z, k2w = f(v_x + half * k1x, v_z + half * k1z, theta + half * omega, w2, delta_mid)
        w3 = omega + half * k2w
        k3x, k3z, k3w = f(v_x + half * k2x, v_z + half * k2z, theta + half * w2, w3, delta_mid)
        w4 = omega + step_s * k3w
        k4x, k4z, k4w = f(v_x + step_s * k3x, v_z + step_s * k3z, theta + step_s * w3, w4, delta_end)
        sixth = step_s / 6.0
        return (
            v_x + sixth * (k1x + 2.0 * (k2x + k3x) + k4x),
            v_z + sixth * (k1z + 2.0 * (k2z + k3z) + k4z),
            theta + sixth * (omega + 2.0 * (w2 + w3) + w4),
            omega + sixth * (k1w + 2.0 * (k2w + k3w) + k4w),
        )

    return step


def trim_loads(params: AirframeParams, state: State, *, gravity: bool = True) -> TrimLoads:
    """Constant loads that make ``state`` an equilibrium of the rates at delta_a = 0.

    The paper's linearisation point (v_x = 75 m/s, v_z = 0, alpha = 0,
    theta = 0) is no equilibrium under gravity and drag: at alpha = 0 the body
    has no lift. The 2-D model also lacks the wing incidence lift and the
    thrust (or glide-path component) that hold the real vehicle there. These
    loads stand for them: body-frame forces, and a moment, equal and opposite
    to what Eq. 1-8 give at ``state`` with delta_a = 0, so that dv_x/dt =
    dv_z/dt = domega/dt = 0 there. At the paper point the moment is zero
    (alpha = 0, delta_a = 0, omega = 0); it only matters for other initial
    states. The loads are fixed in the body frame and do not change with the
    state afterwards, so pitching away from the trim attitude turns gravity
    against them as it would turn it against a fixed wing lift and thrust.

    Parameters
    ----------
    params : AirframeParams
        The airframe and environment.
    state : State
        (v_x, v_z, theta, omega) to trim at, in m/s, m/s, rad, rad/s.
    gravity : bool, default True
        Include the m g terms of Eq. 1; give the value of the model the loads are for.

    Returns
    -------
    TrimLoads
        Forces in N and moment in N m that cancel the rates at ``state``.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1-8, and the linearisation point of Sec. 2.
    """
    v_x, v_z, theta, omega = (float(v) for v in state)
    rates = make_derivatives(params, gravity=gravity)(v_x, v_z, theta, omega, 0.0)
    return TrimLoads(
        force_x_n=-params.mass_kg * rates[0],
        force_z_n=-params.mass_kg * rates[1],
        moment_n_m=-params.pitch_inertia_kg_m2 * rates[2],
    )


def angle_of_attack_rad(params: AirframeParams, state: State) -> float:
    """alpha = atan2(v_z + omega l_cp, v_x), exactly as Eq. 2.

    Parameters
    ----------
    params : AirframeParams
        Gives l_cp (``pressure_arm_m``).
    state : State
        (v_x, v_z, theta, omega) in m/s, m/s, rad, rad/s.

    Returns
    -------
    float
        Angle of attack alpha, rad.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 2.
    """
    v_x, v_z, _theta, omega = state
    return math.atan2(v_z + omega * params.pressure_arm_m, v_x)


def earth_velocity_m_s(state: State) -> tuple[float, float]:
    """(dx/dt, dh/dt): ground-track speed forward and climb rate, from body velocity.

    x is horizontal, h is altitude (up); body z points down.

    Parameters
    ----------
    state : State
        (v_x, v_z, theta, omega) in m/s, m/s, rad, rad/s.

    Returns
    -------
    tuple of float
        (dx/dt, dh/dt), m/s.
    """
    v_x, v_z, theta, _omega = state
    s = math.sin(theta)
    c = math.cos(theta)
    return (v_x * c + v_z * s, v_x * s - v_z * c)


class Airframe:
    """The airframe model with its options; reset() fixes the trim loads.

    Parameters
    ----------
    params : AirframeParams
        The airframe and environment.
    trim_forces : bool, default True
        At every reset, add the constant loads of ``trim_loads`` for the reset
        state, so the initial state is an equilibrium. With False the paper's
        point starts with gravity and drag unbalanced (dv_z/dt = g).
    gravity : bool, default True
        Include gravity (Eq. 1).
    airspeed_hold : bool, default False
        Hold the airspeed |v| constant (paper Sec. 4); see ``make_derivatives``.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1-8.
    """

    def __init__(self, params: AirframeParams, *, trim_forces: bool = True, gravity: bool = True,
                 airspeed_hold: bool = False) -> None:
        if not isinstance(params, AirframeParams):
            raise TypeError(f"params must be AirframeParams, got {type(params).__name__}")
        self.params = params
        self.trim_forces = bool(trim_forces)
        self.gravity = bool(gravity)
        self.airspeed_hold = bool(airspeed_hold)
        self.reset(params.linearisation_state())

    def reset(self, state: State) -> TrimLoads:
        """Recompute the trim loads for ``state`` (zero loads if trim_forces is off).

        Also rebuilds the right-hand side and ``step_rk4`` with those loads.

        Parameters
        ----------
        state : State
            (v_x, v_z, theta, omega) to trim at, in m/s, m/s, rad, rad/s; finite,
            with v_x > 0.

        Returns
        -------
        TrimLoads
            The loads now applied (``NO_TRIM`` if trim_forces is off).

        Raises
        ------
        ValueError
            If ``state`` is not four finite numbers with v_x > 0.
        """
        state = _checked_state(state)
        self.trim = trim_loads(self.params, state, gravity=self.gravity) if self.trim_forces else NO_TRIM
        self._fast = make_derivatives(self.params, trim=self.trim, gravity=self.gravity,
                                      airspeed_hold=self.airspeed_hold)
        self.step_rk4 = make_rk4_step(self._fast)
        return self.trim

    def derivatives(self, state: State, delta_a: float) -> State:
        """d/dt (v_x, v_z, theta, omega) at ``state`` for deflection ``delta_a`` (pure).

        Parameters
        ----------
        state : State
            (v_x, v_z, theta, omega) in m/s, m/s, rad, rad/s.
        delta_a : float
            Effective pitch deflection, rad.

        Returns
        -------
        State
            (dv_x/dt, dv_z/dt, dtheta/dt, domega/dt) in m/s^2, m/s^2, rad/s, rad/s^2.
        """
        v_x, v_z, theta, omega = state
        dv_x, dv_z, domega = self._fast(v_x, v_z, theta, omega, delta_a)
        return (dv_x, dv_z, omega, domega)

    def angle_of_attack_rad(self, state: State) -> float:
        """alpha of Eq. 2 at ``state``.

        Parameters
        ----------
        state : State
            (v_x, v_z, theta, omega) in m/s, m/s, rad, rad/s.

        Returns
        -------
        float
            Angle of attack alpha, rad.

        References
        ----------
        I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
        Pitch-angle Control, 2006: Eq. 2.
        """
        return angle_of_attack_rad(self.params, state)


def _checked_state(state) -> State:
    try:
        values = tuple(float(v) for v in state)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"state must be four numbers (v_x, v_z, theta, omega), got {state!r}") from exc
    if len(values) != 4:
        raise ValueError(f"state must be (v_x, v_z, theta, omega), got {len(values)} values")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"state must be finite, got {values!r}")
    if values[0] <= 0.0:
        raise ValueError(f"v_x must be > 0 m/s (forward flight), got {values[0]!r}")
    return values
