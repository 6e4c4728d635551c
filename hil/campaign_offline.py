"""Offline tier of ``hil campaign``: many dispersed cases per numpy array operation.

The same closed loop as :func:`hil.offline.run_closed_loop` (the lockstep
timing of the ICD: gyro sampled at t_k, command computed from it, fins
commanded, T_d of transport delay, the plant advanced T_s at the physics
step), with every block of ``sim/`` and both laws of ``flightsw.control``
written over a batch axis: one array element per case. The controller is
designed once on the NOMINAL airframe (as in the paper's robustness study and
``hil study``) and flies every dispersed airframe.

:func:`case_plant` and :func:`run_case` are the per-case reference: the
``sim.plant.Plant`` of one draw flown by ``hil.offline.run_closed_loop``.
:func:`run_batch` must agree with it within 1e-9 rad (tests/test_campaign.py; the
gyro's product is a BLAS matmul, so the two differ in the last bits only).

Modelling notes: the four fins get (d, d, -d, -d) with symmetric limits and
identical servos, so fins 3 and 4 are exactly the negatives of fins 1 and 2,
which are equal: one servo per case is integrated. The servo rate limit is
the simulator's "slow" servo (the command its dynamics follow moves at most
the limit), from t = 0.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from flightsw.control.airframe import AirframeConfig
from flightsw.control.law import PitchController, build_controller
from hil.metrics import SETTLING_BAND, VIBRATION_CUTOFF_HZ, VIBRATION_WINDOW_S, step_metrics
from hil.offline import StepScenario, run_closed_loop
from sim.actuator import ActuatorParams
from sim.airframe import AirframeParams, trim_loads
from sim.gyro import GyroParams
from sim.integrators import zoh_discretise
from sim.plant import Plant

__all__ = ["case_params", "case_plant", "run_case", "run_batch", "METRIC_KEYS"]

#: The metrics of a case, as :func:`hil.metrics.step_metrics` names them.
METRIC_KEYS = ("stable", "settling_time_s", "overshoot_pct", "rise_time_s", "vibration_index",
               "max_fin_rate_rad_s", "final_error_rad", "fin_limit_fraction")


def case_params(cfg: AirframeConfig, draw: dict[str, float]):
    """The simulator's parameters of one draw.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config.
    draw : dict
        Quantity key to value (:func:`hil.campaign_file.draw_case`).

    Returns
    -------
    airframe : AirframeParams
    actuator : ActuatorParams
    gyro : GyroParams
    delay_s : float
        The plant's T_d, a whole number of physics steps.
    """
    nominal = AirframeParams.from_config(cfg.raw)
    f_m = draw["moment_slope_fraction"]
    airframe = dataclasses.replace(
        nominal,
        lift_slope_per_rad=nominal.lift_slope_per_rad * (1.0 + draw["lift_slope_fraction"]),
        moment_slope_per_rad=nominal.moment_slope_per_rad * (1.0 + f_m),
        control_lift_slope_per_rad=nominal.control_lift_slope_per_rad * (1.0 + draw["control_lift_slope_fraction"]),
        mass_kg=nominal.mass_kg * (1.0 + draw["mass_fraction"]),
        pitch_inertia_kg_m2=nominal.pitch_inertia_kg_m2 * (1.0 + draw["pitch_inertia_fraction"]),
        airspeed_m_s=nominal.airspeed_m_s * (1.0 + draw["airspeed_fraction"]),
        air_density_kg_m3=nominal.air_density_kg_m3 * (1.0 + draw["air_density_fraction"]),
    )
    act = ActuatorParams.from_config(cfg.raw)
    actuator = dataclasses.replace(
        act, natural_frequency_rad_s=act.natural_frequency_rad_s * (1.0 + draw["servo_bandwidth_fraction"]))
    gyro = dataclasses.replace(GyroParams.from_config(cfg.raw), noise_std_rad_s=draw["gyro_noise_std_rad_s"],
                               bias_rad_s=draw["gyro_bias_rad_s"])
    h = cfg.simulation.physics_step_s
    delay = draw["computational_delay_s"]
    if math.isnan(delay):
        delay = cfg.timing.computational_delay_s
    return airframe, actuator, gyro, round(delay / h) * h


def _noise_rng(seed: int, case_id: int) -> np.random.Generator:
    from hil.campaign_file import NOISE_STREAM
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence([seed, case_id, NOISE_STREAM])))


def case_plant(cfg: AirframeConfig, draw: dict[str, float], seed: int, case_id: int) -> Plant:
    """The ``sim.plant.Plant`` of one draw, reset and ready to fly.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config.
    draw : dict
        The case's draw.
    seed, case_id : int
        Name the case's gyro-noise stream.

    Returns
    -------
    Plant
        Trimmed at zero pitch rate, started at the drawn rate.
    """
    airframe, actuator, gyro, delay_s = case_params(cfg, draw)
    plant = Plant(airframe, actuator, gyro, command_delay_s=delay_s,
                  gyro_sample_interval_s=cfg.timing.sample_time_s,
                  rng=_noise_rng(seed, case_id), **cfg.simulation.plant_options())
    v = airframe.airspeed_m_s
    plant.reset((v, 0.0, 0.0, draw["initial_pitch_rate_rad_s"]), trim_state=(v, 0.0, 0.0, 0.0))
    limit = draw["servo_rate_limit_rad_s"]
    if math.isfinite(limit):
        for servo in plant.actuators.servos:
            servo.set_fault("slow", limit)
    return plant


def run_case(cfg: AirframeConfig, law: str, draw: dict[str, float], scenario: StepScenario,
             seed: int, case_id: int):
    """One case the per-case way (the ``hil study`` loop on the draw's plant).

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config (the controller's design).
    law : str
        ``dmpfc`` or ``compensator``.
    draw : dict
        The case's draw.
    scenario : StepScenario
        The reference step.
    seed, case_id : int
        The case's noise stream.

    Returns
    -------
    trace : hil.offline.Trace
    metrics : dict
        :func:`hil.metrics.step_metrics` of the truth.
    """
    plant = case_plant(cfg, draw, seed, case_id)
    tr = run_closed_loop(cfg, law, "nominal", scenario, plant=plant)
    m = step_metrics(tr.t, tr.theta, tr.omega, tr.fins, scenario.step_time_s, 0.0, scenario.size_rad,
                     cfg.actuator.fin_limit_rad)
    return tr, m


class _Third:
    """A batch of third-order ZOH systems x+ = Ad x + Bd u, y = C x (one per case, or shared)."""

    def __init__(self, ad: np.ndarray, bd: np.ndarray, c: np.ndarray) -> None:
        # ad (B, 3, 3) or (3, 3); bd (B, 3) or (3,): unpacked per element as DiscreteThirdOrder does.
        self.a = [[ad[..., i, j] for j in range(3)] for i in range(3)]
        self.b = [bd[..., i] for i in range(3)]
        self.c = [float(v) for v in c]

    def step(self, x, u):
        a, b = self.a, self.b
        x0, x1, x2 = x
        n0 = a[0][0] * x0 + a[0][1] * x1 + a[0][2] * x2 + b[0] * u
        n1 = a[1][0] * x0 + a[1][1] * x1 + a[1][2] * x2 + b[1] * u
        n2 = a[2][0] * x0 + a[2][1] * x1 + a[2][2] * x2 + b[2] * u
        return (n0, n1, n2)

    def output(self, x):
        return self.c[0] * x[0] + self.c[1] * x[1] + self.c[2] * x[2]


def _derivatives(p: dict[str, Any], gravity: bool, hold: bool):
    half_rho_s, lift_slope, cd = p["half_rho_s"], p["lift_slope"], p["cd"]
    control_slope, body_moment, arm, parm = p["control_slope"], p["body_moment"], p["arm"], p["parm"]
    inv_m, inv_i, g = p["inv_m"], p["inv_i"], (p["g"] if gravity else 0.0)
    tx, tz, tm = p["trim_x"], p["trim_z"], p["trim_m"]

    def f(v_x, v_z, theta, omega, delta_a):
        flow_z = v_z + omega * parm
        alpha = np.arctan2(flow_z, v_x)
        vx2 = v_x * v_x
        hyp = np.sqrt(vx2 + flow_z * flow_z)
        sin_a = flow_z / hyp
        cos_a = v_x / hyp
        q_s = half_rho_s * (vx2 + v_z * v_z)
        lift = q_s * lift_slope * alpha
        drag = q_s * cd
        control = q_s * control_slope * delta_a
        force_z = (control - lift) * cos_a - drag * sin_a + tz
        moment = q_s * body_moment * alpha + control * cos_a * arm + tm
        dv_z = force_z * inv_m + g * np.cos(theta) + omega * v_x
        if hold:
            dv_x = -v_z * dv_z / v_x
        else:
            force_x = (lift + control) * sin_a - drag * cos_a + tx
            dv_x = force_x * inv_m - g * np.sin(theta) - omega * v_z
        return dv_x, dv_z, moment * inv_i

    return f


def _batch_params(cfg: AirframeConfig, draws: list[dict[str, float]], gravity: bool):
    cols: dict[str, list[float]] = {k: [] for k in ("half_rho_s", "lift_slope", "cd", "control_slope",
                                                   "body_moment", "arm", "parm", "inv_m", "inv_i", "g",
                                                   "trim_x", "trim_z", "trim_m", "v")}
    servo_a, servo_b, delays = [], [], []
    gyro = None
    h = cfg.simulation.physics_step_s
    for draw in draws:
        air, act, gyro, delay_s = case_params(cfg, draw)
        trim = (trim_loads(air, (air.airspeed_m_s, 0.0, 0.0, 0.0), gravity=gravity)
                if cfg.simulation.trim_forces else None)
        cols["half_rho_s"].append(0.5 * air.air_density_kg_m3 * air.reference_area_m2)
        cols["lift_slope"].append(air.lift_slope_per_rad)
        cols["cd"].append(air.drag_coefficient)
        cols["control_slope"].append(air.elevator_effectiveness * air.control_lift_slope_per_rad)
        cols["body_moment"].append(air.reference_length_m * air.moment_slope_per_rad)
        cols["arm"].append(air.control_arm_m)
        cols["parm"].append(air.pressure_arm_m)
        cols["inv_m"].append(1.0 / air.mass_kg)
        cols["inv_i"].append(1.0 / air.pitch_inertia_kg_m2)
        cols["g"].append(air.gravity_m_s2)
        cols["trim_x"].append(trim.force_x_n if trim else 0.0)
        cols["trim_z"].append(trim.force_z_n if trim else 0.0)
        cols["trim_m"].append(trim.moment_n_m if trim else 0.0)
        cols["v"].append(air.airspeed_m_s)
        a, b, c = act.state_space()
        ad, bd = zoh_discretise(a, b, h)
        servo_a.append(ad)
        servo_b.append(bd)
        servo_c = c
        delays.append(round(delay_s / h))
    assert gyro is not None
    p = {k: np.array(v) for k, v in cols.items()}
    servo = _Third(np.array(servo_a), np.array(servo_b), servo_c)
    ga, gb, gc = gyro.state_space()
    gad, gbd = zoh_discretise(ga, gb, h)
    gyro_ss = np.linalg.solve(np.eye(3) - gad, gbd)
    return (p, servo, (gad, gbd[:, None], np.asarray(gc, dtype=float)), gyro_ss,
            np.array(delays, dtype=np.int64), act.fin_limit_rad)


def run_batch(cfg: AirframeConfig, law: str, draws: list[dict[str, float]], scenario: StepScenario,
              seed: int, case_ids: list[int], controller: PitchController | None = None,
              return_traces: bool = False) -> dict[str, Any]:
    """Fly a batch of cases with one law, vectorised over the cases.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config (the controller's design and the plant's nominal values).
    law : str
        ``dmpfc`` or ``compensator``.
    draws : list of dict
        One draw per case.
    scenario : StepScenario
        The reference step.
    seed : int
        The campaign's seed (the gyro-noise streams).
    case_ids : list of int
        The cases' ids, for their noise streams.
    controller : PitchController, optional
        The design on the nominal airframe; built when not given.
    return_traces : bool, optional
        Also return the 1 kHz theta and omega, shape (n, B).

    Returns
    -------
    dict
        ``metrics``: list of one metrics dict per case (the keys of
        :data:`METRIC_KEYS`), ``theta`` (n, B); with ``return_traces`` also ``t`` and
        ``omega`` (float64; float32 otherwise, and not returned).
    """
    sim = cfg.simulation
    h = sim.physics_step_s
    ts = cfg.timing.sample_time_s
    n_sub = round(ts / h)
    ctrl = controller or build_controller(cfg, law)
    n_cases = len(draws)
    p, servo, gyro_mats, gyro_ss, delays, fin_limit = _batch_params(cfg, draws, sim.gravity)
    f = _derivatives(p, sim.gravity, sim.airspeed_hold)
    n_ctrl = int(round(scenario.duration_s / ts))
    n_phys = n_ctrl * n_sub
    step_k = int(round(scenario.step_time_s / ts))
    noise_std = np.array([d["gyro_noise_std_rad_s"] for d in draws])
    bias = np.array([d["gyro_bias_rad_s"] for d in draws])
    noise = np.zeros((n_ctrl, n_cases))
    for j, (cid, std) in enumerate(zip(case_ids, noise_std)):
        if std > 0.0:
            noise[:, j] = std * _noise_rng(seed, int(cid)).standard_normal(n_ctrl)
    slew_step = np.array([d["servo_rate_limit_rad_s"] for d in draws]) * h
    limited = np.isfinite(slew_step)

    with np.errstate(all="ignore"):  # a diverging case goes to inf/nan; its metrics say so
        omega0 = np.array([d["initial_pitch_rate_rad_s"] for d in draws])
        state = (p["v"].copy(), np.zeros(n_cases), np.zeros(n_cases), omega0.copy())
        # The gyro is the same for every case: one (3, 3) @ (3, B) product per step.
        gx = gyro_ss[:, None] * omega0[None, :]
        g_ad, g_bd, g_c = gyro_mats
        sx = (np.zeros(n_cases), np.zeros(n_cases), np.zeros(n_cases))
        slow = np.zeros(n_cases)
        delta_a = np.zeros(n_cases)
        hist_len = int(delays.max()) + 1
        hist = np.zeros((hist_len, n_cases))
        cols = np.arange(n_cases)
        theta_rec = np.empty((n_phys, n_cases))
        # float32 is enough for the vibration index (rate ~1e-3 rad/s: 1e-10 rad/s of rounding) and
        # halves the largest record; theta stays float64 (the 1e-9 rad agreement).
        omega_rec = np.empty((n_phys, n_cases), dtype=np.float64 if return_traces else np.float32)
        t_phys = (np.arange(n_phys) + 1) * h
        dt_phys = np.diff(t_phys)
        fin_rate_max = np.zeros(n_cases)
        limit_hits = np.zeros(n_cases)
        fin_limit_hit = fin_limit * 0.999
        prev_fin = np.zeros(n_cases)
        # The delay line as one gather per step: the flat index of the command
        # pushed delays[j] steps ago, for each ring position (zeros before time zero).
        gather = [((r - delays) % hist_len) * n_cases + cols for r in range(hist_len)]
        hist_flat = hist.reshape(-1)
        any_limited = bool(limited.any())
        # The law's state, vectorised.
        pitch = np.zeros(n_cases)
        if law == "dmpfc":
            d = ctrl.dmpfc
            assert d is not None and len(d.b_m1) == 2
            x1a, x1b, x2 = np.zeros(n_cases), np.zeros(n_cases), np.zeros(n_cases)
            yhist = [np.zeros(n_cases) for _ in range(d.delay_samples)]
        else:
            cd = ctrl.compensator
            assert cd is not None
            s1, s2 = np.zeros(n_cases), np.zeros(n_cases)
        i = 0
        lo_slew = hi_slew = None
        for k in range(n_ctrl):
            rate = g_c @ gx + bias + noise[k]
            ref = scenario.size_rad if k >= step_k else 0.0
            pitch = pitch + ctrl.sample_time_s * 1 * rate
            if law == "dmpfc":
                y_m = d.c_m1[0] * x1a + d.c_m1[1] * x1b + d.c_m2 * x2
                y_hat = pitch - (yhist[0] if yhist else y_m) + y_m
                u = d.k_d * (ref - y_hat) + d.k_xm1[0] * x1a + d.k_xm1[1] * x1b
                u_c = np.clip(u, -fin_limit, fin_limit)
                (a00, a01), (a10, a11) = d.a_m1
                x1a, x1b = a00 * x1a + a01 * x1b + d.b_m1[0] * u_c, a10 * x1a + a11 * x1b + d.b_m1[1] * u_c
                if yhist:
                    yhist = yhist[1:] + [y_m]
                x2 = x2 + d.b_m2 * u_c
            else:
                b0, b1, b2 = cd.b
                a1, a2 = cd.a
                filtered = b0 * rate + s1
                s1, s2 = b1 * rate - a1 * filtered + s2, b2 * rate - a2 * filtered
                u = cd.pitch_gain * (ref - pitch) - cd.rate_gain * filtered
                u_c = np.clip(u, -fin_limit, fin_limit)
            command = np.clip(u_c, -fin_limit, fin_limit)  # the mixer's per-fin limit (fin 1; the rest follow)
            for _ in range(n_sub):
                r = i % hist_len
                hist[r] = command
                # The servo's own limit is a no-op here: the mixer already limited the command.
                c = hist_flat.take(gather[r])
                if any_limited:
                    # The slow servo: clip to [slow - step, slow + step]; an infinite step leaves c.
                    lo_slew = slow - slew_step
                    hi_slew = slow + slew_step
                    c = slow = np.minimum(np.maximum(c, lo_slew), hi_slew)
                sx = servo.step(sx, c)
                fin = servo.output(sx)
                delta_end = 0.25 * (fin + fin - -fin - -fin)
                omega_before = state[3]
                state = _rk4(f, state, delta_a, delta_end, h)
                gx = g_ad @ gx + g_bd * (0.5 * (omega_before + state[3]))
                theta_rec[i] = state[2]
                omega_rec[i] = state[3]
                if i:
                    np.maximum(fin_rate_max, np.abs(fin - prev_fin) / dt_phys[i - 1], out=fin_rate_max)
                limit_hits += np.abs(fin) >= fin_limit_hit
                prev_fin = fin
                delta_a = delta_end
                i += 1
        metrics = batch_metrics(t_phys, theta_rec, omega_rec, scenario)
        for j, m in enumerate(metrics):
            m["max_fin_rate_rad_s"] = float(fin_rate_max[j])
            m["fin_limit_fraction"] = float(limit_hits[j] / n_phys)
    out: dict[str, Any] = {"metrics": metrics, "theta": theta_rec}
    if return_traces:
        out.update(t=t_phys, omega=omega_rec)
    return out


def _rk4(f, state, delta_start, delta_end, step_s):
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
    return (v_x + sixth * (k1x + 2.0 * (k2x + k3x) + k4x),
            v_z + sixth * (k1z + 2.0 * (k2z + k3z) + k4z),
            theta + sixth * (omega + 2.0 * (w2 + w3) + w4),
            omega + sixth * (k1w + 2.0 * (k2w + k3w) + k4w))


def batch_metrics(t: np.ndarray, theta: np.ndarray, omega: np.ndarray,
                  scenario: StepScenario, chunk: int = 256) -> list[dict[str, Any]]:
    """:func:`hil.metrics.step_metrics` of every column of (n, B) records, vectorised.

    Parameters
    ----------
    t : numpy.ndarray
        (n,) physics times, s.
    theta, omega : numpy.ndarray
        (n, B) body pitch, rad, and pitch rate, rad/s.
    scenario : StepScenario
        The step.

    Returns
    -------
    list of dict
        Per case: stable, settling_time_s, overshoot_pct, rise_time_s,
        vibration_index, final_error_rad.
    """
    out: list[dict[str, Any]] = []
    for start in range(0, theta.shape[1], chunk):  # bounded temporaries for large batches
        out += _metrics_block(t, theta[:, start:start + chunk], omega[:, start:start + chunk].astype(float),
                              scenario)
    return out


def _metrics_block(t, theta, omega, scenario) -> list[dict[str, Any]]:
    import scipy.signal

    size, t_step = scenario.size_rad, scenario.step_time_s
    final = 0.0 + size
    after = t >= t_step
    ta = t[after]
    y = theta[after]
    n_after = y.shape[0]
    outside = np.abs(y - final) > SETTLING_BAND * abs(size)
    any_out = outside.any(axis=0)
    last = n_after - 1 - np.argmax(outside[::-1], axis=0)
    settle = np.where(~any_out, 0.0, np.where(last == n_after - 1, np.inf,
                                              ta[np.minimum(last + 1, n_after - 1)] - t_step))
    excursion = (y - 0.0 - size) * math.copysign(1.0, size)
    overshoot = np.maximum(0.0, excursion.max(axis=0)) / abs(size) * 100.0
    frac = (y - 0.0) / size
    r10, r90 = frac >= 0.1, frac >= 0.9
    rise = np.where(r10.any(axis=0) & r90.any(axis=0), ta[np.argmax(r90, axis=0)] - ta[np.argmax(r10, axis=0)],
                    np.inf)
    finite_rate = np.isfinite(omega).all(axis=0)
    dt = float(t[1] - t[0])
    sos = scipy.signal.butter(4, VIBRATION_CUTOFF_HZ, btype="highpass", fs=1.0 / dt, output="sos")
    high = scipy.signal.sosfiltfilt(sos, np.where(finite_rate, omega, 0.0), axis=0)
    window = (t >= t_step) & (t <= t_step + VIBRATION_WINDOW_S)
    vib = np.where(finite_rate, np.sqrt(np.mean(high[window] ** 2, axis=0)), np.inf)
    finite = np.isfinite(theta).all(axis=0)
    bounded = np.max(np.abs(np.where(np.isfinite(theta), theta, np.inf) - final), axis=0) <= 5.0 * abs(size)
    tail = theta[-max(1, theta.shape[0] // 20):]
    converged = np.max(np.abs(tail - final), axis=0) <= 0.1 * abs(size)
    stable = finite & bounded & converged
    out = []
    for j in range(theta.shape[1]):
        out.append({"stable": bool(stable[j]), "settling_time_s": float(settle[j]),
                    "overshoot_pct": float(overshoot[j]), "rise_time_s": float(rise[j]),
                    "vibration_index": float(vib[j]), "final_error_rad": float(theta[-1, j] - final)})
    return out
