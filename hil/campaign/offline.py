"""Offline tier of ``hil campaign``: many dispersed cases per numpy array operation.

The same closed loop as :func:`hil.offline.run_closed_loop` (the lockstep
timing of the ICD: gyro sampled at t_k, command computed from it, fins
commanded, T_d of transport delay, the plant advanced T_s at the physics
step) over a batch axis: one array element per case. Nothing of the laws or
the airframe is written again here: the flight's own
:meth:`flightsw.control.law.PitchController.step` (gyro integration, DMPFC or
compensator) and the simulator's own ``sim.airframe.make_derivatives`` and
RK4 step run on arrays of cases (tests/test_one_source.py holds it so). The
controller is designed once on the NOMINAL airframe (as in the paper's
robustness study and ``hil study``) and flies every dispersed airframe.

:func:`case_plant` and :func:`run_case` are the per-case reference: the
``sim.plant.Plant`` of one draw flown by ``hil.offline.run_closed_loop``.
:func:`run_batch` must agree with it within 1e-9 rad (tests/test_campaign.py;
its gyro is advanced per control period by one linear map and its servo by
numpy's products, so the two differ in the last bits only). Within the tier a
case's bits do not depend on the batch it shares (no BLAS products, per-case
reductions), so neither on the number of workers nor on which of them ran it
(across machines, only where numpy picks the same SIMD kernels: README).

Modelling notes: the four fins get (d, d, -d, -d) with symmetric limits and
identical servos, so fins 3 and 4 are exactly the negatives of fins 1 and 2,
which are equal: one servo per case is integrated. The servo rate limit is
the simulator's "slow" servo (the command its dynamics follow moves at most
the limit), from t = 0.

Speed (tools/bench_campaign.py; README "Monte Carlo campaigns"): the servo,
delay line and gyro write into buffers allocated once; the gyro, linear and
shared by every case, is advanced once per control period; and no 1 kHz
theta is kept: the step metrics and the digest are reduced every
:data:`~hil.campaign.batch_metrics.CHUNK_ROWS` steps
(:class:`~hil.campaign.batch_metrics.ChunkedMetrics`), leaving the float32
pitch rate as the one full record (the vibration index's zero-phase filter
needs it). Under glibc's defaults numpy's multi-megabyte temporaries are
mmapped and page-faulted afresh on every call; :func:`_reuse_freed_memory`
keeps them on the heap (a batch 17 % faster in one process on the project's
VM, 7-15 % in Dask workers; the same bits).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import functools
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from flightsw.control.airframe import AirframeConfig
from flightsw.control.law import PitchController, build_controller
from hil.campaign.batch_metrics import CHUNK_ROWS, ChunkedMetrics, batch_vibration
from hil.campaign.file import NOISE_STREAM
from hil.metrics import step_metrics
from hil.offline import StepScenario, run_closed_loop
from sim.actuator import ActuatorParams, slew_limited
from sim.airframe import NO_TRIM, AirframeParams, make_derivatives, make_rk4_step, trim_loads
from sim.gyro import GyroParams
from sim.integrators import zoh_discretise
from sim.plant import Plant

__all__ = ["case_params", "case_plant", "run_case", "run_batch"]

#: glibc's mallopt parameters, and the values taken for a batch: allocations up to 256 MiB from the heap,
#: and freed memory kept up to 512 MiB (the defaults: mmap from 128 KiB, adapting up to 32 MiB).
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD_B, _TRIM_THRESHOLD_B = 256 << 20, 512 << 20


@functools.cache  # once per process
def _reuse_freed_memory() -> None:
    """Keep numpy's large temporaries on the heap in this process (glibc; elsewhere nothing).

    A (100, 5000) float64 temporary is 4 MB; mmapped, its 1,000 pages fault
    in again on every use (~12 ms per elementwise step on the project's VM
    against ~2.6 ms from the heap). Called once per worker process.

    Returns
    -------
    None
    """
    name = ctypes.util.find_library("c")
    try:
        libc = ctypes.CDLL(name) if name else None
        mallopt = getattr(libc, "mallopt", None)
    except OSError:
        mallopt = None
    if mallopt is not None:
        mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD_B)
        mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD_B)


def case_params(cfg: AirframeConfig, draw: dict[str, float]):
    """The simulator's parameters of one draw.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config.
    draw : dict
        Quantity key to value (:func:`hil.campaign.file.draw_case`).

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
    """A case's gyro-noise stream: (seed, case id, the noise stream's number)."""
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


class _ArrayMath:
    """The math module of the airframe on arrays of cases: numpy's functions, and cos from tan.

    numpy's float64 cos (and sin) is the C library's, one element at a time
    (7 us per 1,000 cases on the project's VM), where its tan is vectorised
    (1.1 us); cos(theta) = (1 - t^2) / (1 + t^2), t = tan(theta / 2), is
    within a few ulp of it and took a batch 8 % less time. Only the last bits
    of the offline tier move (it agrees with the per-case path to 1e-9 rad:
    tests/test_campaign.py).
    """

    atan2 = staticmethod(np.arctan2)
    sqrt = staticmethod(np.sqrt)
    sin = staticmethod(np.sin)

    @staticmethod
    def cos(theta: np.ndarray) -> np.ndarray:
        """cos(theta) by the half-angle tangent (see the class docstring)."""
        t2 = np.tan(0.5 * theta)
        t2 *= t2
        return (1.0 - t2) / (1.0 + t2)


def _stack(items: list[Any]) -> Any:
    """One dataclass of the cases' per-case dataclasses, each field an array with one element per case."""
    return dataclasses.replace(items[0], **{f.name: np.array([getattr(it, f.name) for it in items])
                                            for f in dataclasses.fields(items[0])})


def _batch_params(cfg: AirframeConfig, draws: list[dict[str, float]], gravity: bool):
    """The batch's airframe right-hand side (``sim.airframe.make_derivatives`` on arrays), servo and gyro.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe config.
    draws : list of dict
        One draw per case.
    gravity : bool
        Include gravity (Eq. 1).

    Returns
    -------
    derivatives : callable
        ``sim.airframe.make_derivatives`` of the cases' parameters and trim loads, on numpy arrays.
    servo : tuple
        (j, i, B) Ad, (3, B) Bd and the output row C of each case's ZOH servo.
    gyro : tuple
        The gyro's (3, 3) Ad, (3, 1) Bd and (3,) C, the same for every case.
    gyro_ss : numpy.ndarray
        (3,) the gyro's steady state per unit rate.
    delays : numpy.ndarray
        Each case's transport delay in physics steps.
    fin_limit : float
        The fin limit, rad.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Eq. 1.
    """
    airframes, trims, servo_a, servo_b, delays = [], [], [], [], []
    gyro = servo_c = None
    h = cfg.simulation.physics_step_s
    for draw in draws:
        air, act, gyro, delay_s = case_params(cfg, draw)
        airframes.append(air)
        trims.append(trim_loads(air, (air.airspeed_m_s, 0.0, 0.0, 0.0), gravity=gravity)
                     if cfg.simulation.trim_forces else NO_TRIM)
        a, b, c = act.state_space()
        ad, bd = zoh_discretise(a, b, h)
        servo_a.append(ad)
        servo_b.append(bd)
        servo_c = c
        delays.append(round(delay_s / h))
    assert gyro is not None and servo_c is not None
    derivatives = make_derivatives(_stack(airframes), trim=_stack(trims), gravity=gravity,
                                   airspeed_hold=cfg.simulation.airspeed_hold, math_module=_ArrayMath)
    ad_all = np.array(servo_a)
    # Servo x+ = Ad x + Bd u per case as (j, i, B): one einsum over j covers the 3 states of every case.
    servo = (np.ascontiguousarray(ad_all.transpose(2, 1, 0)), np.ascontiguousarray(np.array(servo_b).T),
             [float(v) for v in servo_c])
    ga, gb, gc = gyro.state_space()
    gad, gbd = zoh_discretise(ga, gb, h)
    gyro_ss = np.linalg.solve(np.eye(3) - gad, gbd)
    return (derivatives, servo, (gad, gbd[:, None], np.asarray(gc, dtype=float)), gyro_ss,
            np.array(delays, dtype=np.int64), act.fin_limit_rad)


def run_batch(cfg: AirframeConfig, law: str, draws: list[dict[str, float]], scenario: StepScenario,
              seed: int, case_ids: list[int], controller: PitchController | None = None,
              return_traces: bool = False, digests: bool = True,
              progress: Callable[[float], None] | None = None) -> dict[str, Any]:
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
        Also return the 1 kHz ``t``, ``theta`` and ``omega`` (float64), shape (n, B).
    digests : bool, optional
        Also return each case's digest (default True).
    progress : callable, optional
        Called with the fraction of the flight flown, every
        :data:`~hil.campaign.batch_metrics.CHUNK_ROWS` physics steps (0.1 s of flight at 1 kHz).

    Returns
    -------
    dict
        ``metrics``: list of one metrics dict per case (the keys of
        :data:`~hil.campaign.batch_metrics.METRIC_KEYS`); ``digests``: per case the 8-byte BLAKE2b of its
        1 kHz theta (little-endian float64) in hex, when asked; with
        ``return_traces`` also ``t``, ``theta`` and ``omega``.
    """
    _reuse_freed_memory()
    ts = cfg.timing.sample_time_s
    ctrl = controller or build_controller(cfg, law)
    n_ctrl = int(round(scenario.duration_s / ts))
    step_k = int(round(scenario.step_time_s / ts))
    bias = np.array([d["gyro_bias_rad_s"] for d in draws])
    noise = _gyro_noise(draws, case_ids, seed, n_ctrl)
    with np.errstate(all="ignore"):  # a diverging case goes to inf/nan; its metrics say so
        flight = _BatchFlight(cfg, draws, scenario, n_ctrl, return_traces, digests, progress)
        # The flight's own controller step (gyro integration and law), on arrays of cases: its float
        # initial state broadcasts to arrays at the first step.
        c_state = ctrl.initial_state()
        for k in range(n_ctrl):
            rate = flight.gyro.output() + bias + noise[k]
            ref = scenario.size_rad if k >= step_k else 0.0
            c_state, c_out = ctrl.step(c_state, ref, rate, flight.fin_limit, clip=np.clip)
            # The mixer's per-fin limit (fin 1; the rest follow).
            flight.fly_period(np.clip(c_out.limited_command_rad, -flight.fin_limit, flight.fin_limit))
        return flight.result(scenario)


def _gyro_noise(draws: list[dict[str, float]], case_ids: list[int], seed: int, n_ctrl: int) -> np.ndarray:
    """(n_ctrl, B) each case's gyro noise at its samples, from its own stream (zeros without noise)."""
    noise = np.zeros((n_ctrl, len(draws)))
    for j, (cid, draw) in enumerate(zip(case_ids, draws)):
        std = draw["gyro_noise_std_rad_s"]
        if std > 0.0:
            noise[:, j] = std * _noise_rng(seed, int(cid)).standard_normal(n_ctrl)
    return noise


class _BatchGyro:
    """The gyro of every case, advanced once per control period as one linear map.

    The gyro is linear and the same for every case, and only its output at the
    samples is read: its state after a control period is A^n gx + M w over the
    n + 1 body rates at the period's physics steps (input held at the mean of
    each step's two ends), (3, 3) and (3, n + 1) products.
    """

    def __init__(self, gyro_mats: tuple[np.ndarray, np.ndarray, np.ndarray], gyro_ss: np.ndarray,
                 omega0: np.ndarray, n_sub: int) -> None:
        g_ad, g_bd, g_c = gyro_mats
        self.gx = gyro_ss[:, None] * omega0[None, :]           # at rest reading the initial rate
        self.g_an, self.g_m = _gyro_period(g_ad, g_bd[:, 0], n_sub)
        self.gx_next, self.tmp = np.empty_like(self.gx), np.empty_like(self.gx)
        self.rate_row = np.empty((1, len(omega0)))
        self.c_row = g_c[None, :]                                  # (1, 3): the gyro's output row

    def output(self) -> np.ndarray:
        """(B,) G_s's output now, rad/s (a view into a buffer the next call overwrites)."""
        return _products(self.c_row, self.gx, self.rate_row, self.tmp[:1])[0]

    def advance(self, w_rows: np.ndarray) -> None:
        """Advance one control period over the (n + 1, B) body rates at its physics steps."""
        _products(self.g_an, self.gx, self.gx_next, self.tmp)
        self.gx, self.gx_next = self.gx_next, self.gx
        self.gx += _products(self.g_m, w_rows, self.gx_next, self.tmp)


class _BatchServo:
    """Every case's transport delay, slow-servo limit and ZOH servo: fin 1's position per physics step.

    Fins 1 and 2 are equal and fins 3 and 4 their negatives (see the module
    docstring): delta_a is fin 1's position.
    """

    def __init__(self, servo: tuple[np.ndarray, np.ndarray, list[float]], delays: np.ndarray,
                 slew_step: np.ndarray) -> None:
        self.a, self.b, c = servo
        n_cases = len(delays)
        self.c_coef = [(i, v) for i, v in enumerate(c) if v != 0.0]
        self.sx, self.sx_new, self.s_tmp = (np.zeros((3, n_cases)) for _ in range(3))
        self.f_tmp, self.cmd = np.empty(n_cases), np.empty(n_cases)
        self.slew_step = slew_step
        self.any_limited = bool(np.isfinite(slew_step).any())
        self.slow = np.zeros(n_cases)
        self.hist_len = int(delays.max()) + 1
        self.hist = np.zeros((self.hist_len, n_cases))
        self.hist_flat = self.hist.reshape(-1)
        # The delay line as one gather per step: the flat index of the command
        # pushed delays[j] steps ago, for each ring position (zeros before time zero).
        cols = np.arange(n_cases)
        self.gather = [((r - delays) % self.hist_len) * n_cases + cols for r in range(self.hist_len)]

    def step(self, i: int, command: np.ndarray, fin: np.ndarray) -> None:
        """Physics step ``i`` with ``command`` pushed into the delay line; fin 1's new position into ``fin``."""
        r = i % self.hist_len
        self.hist[r] = command
        # The servo's own limit is a no-op here: the mixer already limited the command.
        self.hist_flat.take(self.gather[r], out=self.cmd)
        c = self.cmd
        if self.any_limited:  # the simulator's slow servo (an infinite step leaves c)
            self.slow = c = slew_limited(c, self.slow, self.slew_step, clip=np.clip)
        np.einsum("jib,jb->ib", self.a, self.sx, out=self.sx_new)
        np.multiply(self.b, c, out=self.s_tmp)
        self.sx_new += self.s_tmp
        self.sx, self.sx_new = self.sx_new, self.sx
        (j0, c0), *rest = self.c_coef
        np.multiply(self.sx[j0], c0, out=fin)
        for j, cj in rest:
            np.multiply(self.sx[j], cj, out=self.f_tmp)
            fin += self.f_tmp


class _BatchFlight:
    """The plant of every case in a batch (servo, airframe, gyro) and what is recorded of it."""

    def __init__(self, cfg: AirframeConfig, draws: list[dict[str, float]], scenario: StepScenario, n_ctrl: int,
                 return_traces: bool, digests: bool, progress: Callable[[float], None] | None) -> None:
        sim = cfg.simulation
        self.h = h = sim.physics_step_s
        self.n_sub = round(cfg.timing.sample_time_s / h)
        n_cases = len(draws)
        derivatives, servo, gyro_mats, gyro_ss, delays, self.fin_limit = _batch_params(cfg, draws, sim.gravity)
        self.rk4 = make_rk4_step(derivatives)
        self.n_phys = n_ctrl * self.n_sub
        self.t_phys = (np.arange(self.n_phys) + 1) * h
        self.chunks = ChunkedMetrics(self.t_phys, n_cases, scenario, self.fin_limit,
                                     min(self.n_phys, CHUNK_ROWS), digests)
        self.progress = progress
        omega0 = np.array([d["initial_pitch_rate_rad_s"] for d in draws])
        airspeed = np.array([case_params(cfg, d)[0].airspeed_m_s for d in draws])
        self.x = (airspeed, np.zeros(n_cases), np.zeros(n_cases), omega0)   # v_x, v_z, theta, omega
        self.gyro = _BatchGyro(gyro_mats, gyro_ss, omega0, self.n_sub)
        self.servo = _BatchServo(servo, delays, np.array([d["servo_rate_limit_rad_s"] for d in draws]) * h)
        self.w_rows = np.empty((self.n_sub + 1, n_cases))
        self.fin, self.fin_start = np.zeros(n_cases), np.zeros(n_cases)
        self.omega_rec = np.empty((self.n_phys, n_cases), dtype=np.float64 if return_traces else np.float32)
        self.theta_rec = np.empty((self.n_phys, n_cases)) if return_traces else None
        self.i = 0

    def fly_period(self, command: np.ndarray) -> None:
        """One control period of physics steps with ``command`` sent, then the gyro advanced over it."""
        chunks, w_rows, i_period = self.chunks, self.w_rows, self.i
        w_rows[0] = self.x[3]
        for i in range(i_period, i_period + self.n_sub):
            fin = self.fin
            self.servo.step(i, command, fin)
            # The plant's own RK4 step of the airframe, delta_a linear over the step (sim.airframe).
            self.x = x = self.rk4(self.x, self.fin_start, fin, self.h)
            w_rows[i - i_period + 1] = x[3]
            row = i - chunks.start
            chunks.theta[row] = x[2]
            chunks.fin[row] = fin
            if self.theta_rec is not None:
                self.theta_rec[i] = x[2]
            chunks.fill = row + 1
            if chunks.fill == chunks.rows:
                chunks.flush()
                if self.progress is not None:
                    self.progress((i + 1) / self.n_phys)
            self.fin_start, self.fin = fin, self.fin_start     # this step's end is the next one's start
        self.i = i_period + self.n_sub
        self.gyro.advance(w_rows)
        self.omega_rec[i_period:self.i] = w_rows[1:]

    def result(self, scenario: StepScenario) -> dict[str, Any]:
        """The batch's metrics, digests and (when asked) traces: :func:`run_batch`'s result."""
        chunks = self.chunks
        chunks.flush()
        chunks.flush_hashes()
        metrics = chunks.metrics()
        for m, v in zip(metrics, batch_vibration(self.t_phys, self.omega_rec, scenario)):
            m["vibration_index"] = v
        out: dict[str, Any] = {"metrics": metrics}
        if chunks.hashes is not None:
            out["digests"] = [hsh.hexdigest() for hsh in chunks.hashes]
        if self.theta_rec is not None:
            out.update(t=self.t_phys, theta=self.theta_rec, omega=self.omega_rec)
        return out


def _products(m: np.ndarray, v: np.ndarray, out: np.ndarray, tmp: np.ndarray) -> np.ndarray:
    """``m @ v`` for a small (r, K) ``m`` and (K, B) ``v``, into ``out``, the same bits for any batch.

    BLAS rounds a column differently with the batch's width and the column's
    place in it (on the project's VM 5 of 52 cases of 5 s changed digest when flown in
    another batch), so a case's result would depend on how many workers share
    a campaign. K elementwise multiply-adds in the order k = 0 .. K-1 round
    every column alike. ``tmp`` is an (r, B) buffer.
    """
    np.multiply(m[:, :1], v[0], out=out)
    for k in range(1, m.shape[1]):
        np.multiply(m[:, k:k + 1], v[k], out=tmp)
        out += tmp
    return out


def _gyro_period(ad: np.ndarray, bd: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The gyro's ZOH recurrence x+ = Ad x + Bd (w_m + w_m+1) / 2 over n steps as one linear map.

    Parameters
    ----------
    ad : numpy.ndarray
        (3, 3) per-step state matrix.
    bd : numpy.ndarray
        (3,) per-step input vector.
    n : int
        Steps per control period.

    Returns
    -------
    a_n : numpy.ndarray
        (3, 3) Ad^n.
    m : numpy.ndarray
        (3, n + 1): column l multiplies the body rate at step l of the period.
    """
    powers = [np.eye(3)]
    for _ in range(n):
        powers.append(ad @ powers[-1])
    m = np.zeros((3, n + 1))
    for step in range(n):                       # step m feeds Ad^(n-1-m) Bd / 2 with w_m and w_m+1
        col = powers[n - 1 - step] @ (0.5 * bd)
        m[:, step] += col
        m[:, step + 1] += col
    return powers[n], m


