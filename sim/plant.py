"""The whole vehicle as seen from the bus (paper Eq. 12 with the nonlinear body).

    four fin commands (held) -> transport delay T_d -> four fin servos G_a
    -> unmix delta_a -> airframe Eq. 1-8 (RK4) -> gyro G_s -> measured rate

Everything runs at one physics step (default 1 kHz). Pure: no I/O, no wall
clock; time is the step count times the step.

Within a step the fin commands are held (the servos' exact ZOH matches that);
the airframe sees delta_a varying linearly from its value at the start of the
step to its value at the end (the servo output is smooth); the gyro sees the
mean of the body rate at the two ends of the step as its held input. Both
choices keep the coupling between the blocks second-order accurate in the step.
"""

from __future__ import annotations

import math

import numpy as np

from sim.actuator import ActuatorParams, FinActuators
from sim.airframe import Airframe, AirframeParams, State, earth_velocity_m_s
from sim.delay import DELAY_MULTIPLE_TOLERANCE_S, TransportDelay
from sim.dispersion import airframe_for_case
from sim.gyro import Gyro, GyroParams, GyroSample

DEFAULT_PHYSICS_STEP_S = 0.001  # 1 kHz: 10 steps per T_s = 0.01 s, 15 per T_d.

_ZERO_FINS = (0.0, 0.0, 0.0, 0.0)


class Plant:
    """Airframe, fin servos, gyro and command delay stepped together.

    Parameters
    ----------
    airframe : AirframeParams
        The airframe and environment (Eq. 1-8).
    actuator : ActuatorParams
        The fin servos G_a and the fin command limit.
    gyro : GyroParams
        The gyro G_s, its noise, bias and range.
    physics_step_s : float, default 0.001
        The one integration step for every block, s.
    command_delay_s : float, default 0
        Transport delay between a fin command and the servos, s (T_d of
        Eq. 12 is 0.015 s); a whole multiple of the step. Leave it at 0 when
        the delay is made elsewhere (a real or lockstep flight computer).
    gyro_sample_interval_s : float, default 0.01
        Gyro output interval, s; sets the per-sample noise from its density.
    rng : numpy.random.Generator, optional
        Gyro noise source; required if the gyro has noise.
    trim_forces : bool, default True
        Make each reset state an equilibrium (see ``sim.airframe.trim_loads``).
    gravity : bool, default True
        Include gravity (the m g terms of Eq. 1).
    airspeed_hold : bool, default False
        Hold |v| constant (paper Sec. 4); see ``sim.airframe.make_derivatives``.
    track_position : bool, default False
        Also integrate the ground track x and altitude h (trapezoid rule) for plots.
    initial_state : tuple, optional
        (v_x, v_z, theta, omega) to reset to, in m/s, m/s, rad, rad/s; default
        the paper's point.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1-8 (airframe), Eq. 11 (G_a, G_s), Eq. 12 (T_d), Sec. 4.
    """

    def __init__(
        self,
        airframe: AirframeParams,
        actuator: ActuatorParams,
        gyro: GyroParams,
        *,
        physics_step_s: float = DEFAULT_PHYSICS_STEP_S,
        command_delay_s: float = 0.0,
        gyro_sample_interval_s: float = 0.01,
        rng: np.random.Generator | None = None,
        trim_forces: bool = True,
        gravity: bool = True,
        airspeed_hold: bool = False,
        track_position: bool = False,
        initial_state: State | None = None,
    ) -> None:
        physics_step_s = float(physics_step_s)
        if not (math.isfinite(physics_step_s) and physics_step_s > 0.0):
            raise ValueError(f"physics step must be finite and > 0 s, got {physics_step_s!r}")
        self.physics_step_s = physics_step_s
        self.airframe = Airframe(airframe, trim_forces=trim_forces, gravity=gravity,
                                 airspeed_hold=airspeed_hold)
        self.actuators = FinActuators(actuator, physics_step_s)
        self.gyro = Gyro(gyro, physics_step_s, gyro_sample_interval_s, rng)
        self.delay = TransportDelay(command_delay_s, physics_step_s, _ZERO_FINS)
        self.track_position = bool(track_position)
        self.reset(initial_state)

    @classmethod
    def from_config(
        cls,
        cfg: dict,
        *,
        dispersion_case: str = "nominal",
        with_delay: bool = False,
        **options,
    ) -> Plant:
        """Build from the whole parsed airframe TOML.

        Parameters
        ----------
        cfg : dict
            The whole parsed airframe TOML (configs/airframe.toml).
        dispersion_case : str, default 'nominal'
            A name from ``sim.dispersion`` applied to the airframe.
        with_delay : bool, default False
            Use [timing] computational_delay_s as the command delay (unless
            command_delay_s is given in ``options``).
        **options
            Keyword arguments of the constructor.

        Returns
        -------
        Plant
            The plant, reset to its initial state.
        """
        airframe = airframe_for_case(AirframeParams.from_config(cfg), dispersion_case)
        if with_delay:
            options.setdefault("command_delay_s", float(cfg["timing"]["computational_delay_s"]))
        return cls(airframe, ActuatorParams.from_config(cfg), GyroParams.from_config(cfg), **options)

    # -- commands and time ------------------------------------------------

    def reset(self, state: State | None = None, trim_state: State | None = None) -> None:
        """Start over at ``state`` (default the paper's point) at rest, time zero.

        The servos sit at zero, the commands and the delay line are zero, the
        gyro reads the initial rate steadily, and the trim loads are
        recomputed for ``trim_state`` (default ``state``): a state with a
        pitch rate trimmed at zero rate starts with that rate as a disturbance.

        Parameters
        ----------
        state : State, optional
            (v_x, v_z, theta, omega) to start at, in m/s, m/s, rad, rad/s;
            default the paper's linearisation point.
        trim_state : State, optional
            The state the trim loads are computed for; default ``state``.
        """
        if state is None:
            state = self.airframe.params.linearisation_state()
        self.airframe.reset(state if trim_state is None else trim_state)
        self._state = tuple(float(v) for v in state)
        self._rk4 = self.airframe.step_rk4
        self.actuators.reset(_ZERO_FINS)
        self.delay.reset(_ZERO_FINS)
        self.gyro.reset(self._state[3])
        self._commands = _ZERO_FINS
        self._applied = _ZERO_FINS
        self._delta_a = 0.0
        self._steps = 0
        self._x_m = 0.0
        self._h_m = 0.0

    def set_fin_commands(self, f1: float, f2: float, f3: float, f4: float) -> None:
        """Set the four fin commands, rad; they are held until the next call.

        Parameters
        ----------
        f1, f2, f3, f4 : float
            Commands of fins 1 to 4, rad (finite; limited at the servos).

        Raises
        ------
        ValueError
            If a command is not finite.
        """
        commands = (float(f1), float(f2), float(f3), float(f4))
        if not all(math.isfinite(c) for c in commands):
            raise ValueError(f"fin commands must be finite, got {commands!r}")
        self._commands = commands

    def step(self, n_steps: int = 1) -> None:
        """Advance ``n_steps`` physics steps.

        Parameters
        ----------
        n_steps : int, default 1
            Number of physics steps (>= 0).

        Raises
        ------
        ValueError
            If ``n_steps`` is not a non-negative int.
        """
        if isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer)) or n_steps < 0:
            raise ValueError(f"n_steps must be a non-negative int, got {n_steps!r}")
        h = self.physics_step_s
        rk4 = self._rk4
        servos = self.actuators.step
        gyro_step = self.gyro.step
        push = self.delay.push if self.delay.steps else None
        commands = self._commands
        applied = self._applied
        state = self._state
        delta_a = self._delta_a
        track = self.track_position
        for _ in range(n_steps):
            if push is not None:
                applied = push(commands)
            else:
                applied = commands
            delta_end = servos(*applied)
            new_state = rk4(state, delta_a, delta_end, h)
            gyro_step(0.5 * (state[3] + new_state[3]))
            if track:
                self._integrate_position(state, new_state, h)
            state = new_state
            delta_a = delta_end
        self._state = state
        self._applied = applied
        self._delta_a = delta_a
        self._steps += n_steps

    def advance(self, duration_s: float) -> int:
        """Advance by ``duration_s``, a whole number of physics steps (within 1e-9 s).

        Parameters
        ----------
        duration_s : float
            Time to advance, s (>= 0).

        Returns
        -------
        int
            The number of steps taken.

        Raises
        ------
        ValueError
            If ``duration_s`` is negative, not finite, or not a whole number of steps.
        """
        duration_s = float(duration_s)
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"duration must be finite and >= 0 s, got {duration_s!r}")
        n = round(duration_s / self.physics_step_s)
        if abs(n * self.physics_step_s - duration_s) > DELAY_MULTIPLE_TOLERANCE_S:
            raise ValueError(
                f"duration {duration_s!r} s is not a whole number of {self.physics_step_s!r} s physics steps"
            )
        self.step(n)
        return n

    def _integrate_position(self, before: State, after: State, h: float) -> None:
        x0, h0 = earth_velocity_m_s(before)
        x1, h1 = earth_velocity_m_s(after)
        self._x_m += 0.5 * h * (x0 + x1)
        self._h_m += 0.5 * h * (h0 + h1)

    # -- sensor and fault -------------------------------------------------

    def sample_gyro(self) -> GyroSample:
        """One gyro sample now (bias, noise, range applied; draws noise).

        Returns
        -------
        GyroSample
            The measured rate Omega_s in rad/s, the over-range flag and the fault flag.
        """
        return self.gyro.sample()

    def set_gyro_fault(self, fault: bool) -> None:
        """Set or clear the gyro's fault flag.

        Parameters
        ----------
        fault : bool
            True to set the flag, False to clear it.
        """
        self.gyro.set_fault(fault)

    # -- read-outs --------------------------------------------------------

    @property
    def step_count(self) -> int:
        """Physics steps since reset."""
        return self._steps

    @property
    def time_s(self) -> float:
        """Simulated time since reset, s."""
        return self._steps * self.physics_step_s

    @property
    def state(self) -> State:
        """(v_x, v_z, theta, omega) in m/s, m/s, rad, rad/s."""
        return self._state

    @property
    def v_x_m_s(self) -> float:
        """Body-axis forward velocity v_x, m/s."""
        return self._state[0]

    @property
    def v_z_m_s(self) -> float:
        """Body-axis downward velocity v_z, m/s."""
        return self._state[1]

    @property
    def theta_rad(self) -> float:
        """Pitch angle Theta, rad."""
        return self._state[2]

    @property
    def omega_rad_s(self) -> float:
        """True pitch rate Omega, rad/s."""
        return self._state[3]

    @property
    def alpha_rad(self) -> float:
        """Angle of attack alpha of Eq. 2, rad.

        References
        ----------
        I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
        Pitch-angle Control, 2006: Eq. 2.
        """
        return self.airframe.angle_of_attack_rad(self._state)

    @property
    def sensor_rate_rad_s(self) -> float:
        """Gyro dynamics output Omega_s without bias, noise or range."""
        return self.gyro.filtered_rate_rad_s

    @property
    def fin_commands_rad(self) -> tuple[float, float, float, float]:
        """The held fin commands as last set (before delay and limit)."""
        return self._commands

    @property
    def applied_fin_commands_rad(self) -> tuple[float, float, float, float]:
        """The commands the servos received in the last step (after the delay, before the limit)."""
        return self._applied

    @property
    def fin_positions_rad(self) -> tuple[float, float, float, float]:
        """Measured fin positions (fin1..fin4), rad."""
        return self.actuators.positions_rad

    @property
    def pitch_deflection_rad(self) -> float:
        """delta_a of the present fin positions, rad."""
        return self._delta_a

    @property
    def position_m(self) -> tuple[float, float]:
        """(x, h): ground track and altitude change since reset, m (needs track_position)."""
        if not self.track_position:
            raise RuntimeError("position is only integrated with track_position=True")
        return (self._x_m, self._h_m)
