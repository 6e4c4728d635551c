"""In-process closed loop: the flight software's control step on the ``sim`` plant, no bus.

The timing is the lockstep timing of the ICD, so a bus run can be compared
with it sample for sample: at t_k = k T_s the gyro is sampled, the controller
computes the command from it, the command reaches the servos T_d later (the
plant's transport delay), and the plant advances T_s at the physics step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from flightsw.control.airframe import AirframeConfig
from flightsw.control.law import build_controller
from flightsw.control.mixer import mix
from sim.plant import Plant


@dataclass
class StepScenario:
    """A pitch-reference step: ``size_rad`` at ``step_time_s``, recorded until ``duration_s``."""

    size_rad: float = 0.02
    step_time_s: float = 1.0
    duration_s: float = 16.0


@dataclass
class Trace:
    """1 kHz physics record plus 100 Hz controller record of one run."""

    t: np.ndarray              # physics time, s
    theta: np.ndarray          # body pitch, rad
    omega: np.ndarray          # body pitch rate, rad/s
    fins: np.ndarray           # (n, 4) fin positions, rad
    t_ctrl: np.ndarray         # sample times, s
    reference: np.ndarray
    gyro: np.ndarray           # measured pitch rate, rad/s
    pitch_estimate: np.ndarray # Theta_s (integrated gyro)
    command: np.ndarray        # limited pitch command, rad
    command_raw: np.ndarray    # before the limit


def fin_quantised(fins, quantum: float):
    """Fin commands rounded to the wire's quantum, as FIN_CMD carries them.

    Parameters
    ----------
    fins : iterable of float
        Fin commands, rad.
    quantum : float
        The frame's resolution, rad (1e-4 for FIN_CMD).

    Returns
    -------
    tuple of float
        Each command rounded to the nearest multiple of ``quantum``.
    """
    return tuple(round(f / quantum) * quantum for f in fins)


def run_closed_loop(cfg: AirframeConfig, law: str, case: str, scenario: StepScenario, *,
                    fin_limit_rad: float | None = None, quantum_rad: float | None = None,
                    gyro_quantum_rad_s: float | None = None, plant_options: dict | None = None,
                    record_physics: bool = True, plant: Plant | None = None) -> Trace:
    """Run one controller on one dispersion case of the nonlinear plant.

    ``quantum_rad`` / ``gyro_quantum_rad_s`` quantise fins and gyro as the CAN
    frames do (1e-4 rad, 1e-6 rad/s), for comparison with a bus run. A
    ``plant`` built by the caller (a campaign's draw) replaces the one of
    ``case`` and ``plant_options``.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config: design model, T_s, physics step, fin limit.
    law : str
        The control law, ``"dmpfc"`` or ``"compensator"`` (`build_controller`).
    case : str
        A dispersion case of ``sim.dispersion`` (``"nominal"``, ``"plus40"``, ...).
    scenario : StepScenario
        The reference step and the run's length.
    fin_limit_rad : float, optional
        The fin limit, rad; default the config's.
    quantum_rad : float, optional
        Fin command quantum, rad; default none.
    gyro_quantum_rad_s : float, optional
        Gyro sample quantum, rad/s; default none.
    plant_options : dict, optional
        Keyword arguments of the plant, over the config's ``[simulation]`` ones.
    record_physics : bool, default True
        Record the physics-step arrays (``t``, ``theta``, ``omega``, ``fins``); False
        leaves them empty, for speed.
    plant : Plant, optional
        A plant built by the caller, used as it is.

    Returns
    -------
    Trace
        The physics record (unless ``record_physics`` is False) and the controller's.
    """
    ts = cfg.timing.sample_time_s
    n_sub = round(ts / cfg.simulation.physics_step_s)
    limit = cfg.actuator.fin_limit_rad if fin_limit_rad is None else fin_limit_rad
    options = cfg.simulation.plant_options()
    options.update(plant_options or {})
    if plant is None:
        plant = Plant.from_config(cfg.raw, dispersion_case=case, with_delay=True, **options)
    ctrl = build_controller(cfg, law)
    state = ctrl.initial_state()
    n_ctrl = int(round(scenario.duration_s / ts))
    n_phys = n_ctrl * n_sub
    physics = _PhysicsRecord(n_phys if record_physics else 0)
    t_ctrl = np.arange(n_ctrl) * ts
    ref_rec = np.empty(n_ctrl)
    gyro_rec = np.empty(n_ctrl)
    est_rec = np.empty(n_ctrl)
    cmd_rec = np.empty(n_ctrl)
    raw_rec = np.empty(n_ctrl)
    step_k = int(round(scenario.step_time_s / ts))
    for k in range(n_ctrl):
        rate = plant.sample_gyro().rate_rad_s
        if gyro_quantum_rad_s:
            rate = round(rate / gyro_quantum_rad_s) * gyro_quantum_rad_s
        ref = scenario.size_rad if k >= step_k else 0.0
        state, out = ctrl.step(state, ref, rate, limit)
        fins, _ = mix(out.limited_command_rad, limit)
        if quantum_rad:
            fins = fin_quantised(fins, quantum_rad)
        plant.set_fin_commands(*fins)
        ref_rec[k], gyro_rec[k], est_rec[k] = ref, rate, out.pitch_rad
        cmd_rec[k], raw_rec[k] = out.limited_command_rad, out.command_rad
        physics.advance(plant, n_sub)
    return Trace(physics.t, physics.theta, physics.omega, physics.fins, t_ctrl, ref_rec, gyro_rec, est_rec,
                 cmd_rec, raw_rec)


class _PhysicsRecord:
    """The physics-step arrays of a run, filled as the plant advances (empty: not recorded)."""

    def __init__(self, n: int) -> None:
        self.t, self.theta, self.omega = np.empty(n), np.empty(n), np.empty(n)
        self.fins = np.empty((n, 4))
        self._i = 0

    def advance(self, plant: Plant, n_sub: int) -> None:
        """Advance ``plant`` by one control period of ``n_sub`` physics steps, recording each when recording."""
        if not len(self.t):
            plant.step(n_sub)
            return
        for _ in range(n_sub):
            plant.step(1)
            i = self._i
            self.t[i] = plant.time_s
            self.theta[i] = plant.theta_rad
            self.omega[i] = plant.omega_rad_s
            self.fins[i] = plant.fin_positions_rad
            self._i = i + 1


def open_loop_step(cfg: AirframeConfig, fin_pitch_rad: float, duration_s: float,
                   step_time_s: float = 0.5) -> Trace:
    """Fig. 4: a pitch fin step on the nonlinear plant, no controller.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config (nominal case, with its computational delay).
    fin_pitch_rad : float
        The pitch deflection stepped to, rad (mixed onto the four fins, no limit).
    duration_s : float
        The run's length, s.
    step_time_s : float, default 0.5
        When the step comes, s.

    Returns
    -------
    Trace
        The physics record; ``reference``, ``command`` and ``command_raw`` hold the
        deflection, ``pitch_estimate`` the integrated gyro.
    """
    ts = cfg.timing.sample_time_s
    n_sub = round(ts / cfg.simulation.physics_step_s)
    plant = Plant.from_config(cfg.raw, with_delay=True, **cfg.simulation.plant_options())
    n_ctrl = int(round(duration_s / ts))
    rec = {k: [] for k in ("t", "theta", "omega", "fins")}
    gyro = np.empty(n_ctrl)
    cmd = np.empty(n_ctrl)
    for k in range(n_ctrl):
        gyro[k] = plant.sample_gyro().rate_rad_s
        d = fin_pitch_rad if k * ts >= step_time_s else 0.0
        cmd[k] = d
        plant.set_fin_commands(*mix(d, 1.0)[0])
        for _ in range(n_sub):
            plant.step(1)
            rec["t"].append(plant.time_s)
            rec["theta"].append(plant.theta_rad)
            rec["omega"].append(plant.omega_rad_s)
            rec["fins"].append(plant.fin_positions_rad)
    t_ctrl = np.arange(n_ctrl) * ts
    return Trace(np.array(rec["t"]), np.array(rec["theta"]), np.array(rec["omega"]),
                 np.array(rec["fins"]), t_ctrl, cmd, gyro, np.cumsum(gyro) * ts, cmd, cmd)
