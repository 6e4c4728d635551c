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
:func:`run_batch` must agree with it within 1e-9 rad (tests/test_campaign.py; its
constants are folded per case and its gyro advanced per control period, so
the two differ in the last bits only). Within the tier a case's bits do not
depend on the batch it shares (no BLAS products, per-case reductions), so
neither on the number of workers nor on which of them ran it (across
machines, only where numpy picks the same SIMD kernels: README).

Modelling notes: the four fins get (d, d, -d, -d) with symmetric limits and
identical servos, so fins 3 and 4 are exactly the negatives of fins 1 and 2,
which are equal: one servo per case is integrated. The servo rate limit is
the simulator's "slow" servo (the command its dynamics follow moves at most
the limit), from t = 0.

Speed (tools/bench_campaign.py; README "Monte Carlo campaigns"): every array
operation writes into a buffer allocated once; the per-case constants are
folded before the loop; the RK4 state is one (4, B) array; the gyro, linear
and shared by every case, is advanced once per control period; and no 1 kHz
theta is kept: the step metrics and the digest are reduced every
``_CHUNK_ROWS`` steps (:class:`_Chunks`), leaving the float32 pitch rate as
the one full record (the vibration index's zero-phase filter needs it).
Under glibc's defaults numpy's multi-megabyte temporaries are mmapped and
page-faulted afresh on every call; :func:`_reuse_freed_memory` keeps them on
the heap (a batch 17 % faster in one process on the project's VM, 7-15 % in Dask
workers; the same bits).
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
from hil.metrics import SETTLING_BAND, VIBRATION_CUTOFF_HZ, VIBRATION_WINDOW_S, step_metrics
from hil.offline import StepScenario, run_closed_loop
from sim.actuator import ActuatorParams
from sim.airframe import NO_TRIM, AirframeParams, make_derivatives, make_rk4_step, trim_loads
from sim.gyro import GyroParams
from sim.integrators import zoh_discretise
from sim.plant import Plant

__all__ = ["case_params", "case_plant", "run_case", "run_batch", "METRIC_KEYS"]

#: The metrics of a case, as :func:`hil.metrics.step_metrics` names them.
METRIC_KEYS = ("stable", "settling_time_s", "overshoot_pct", "rise_time_s", "vibration_index",
               "max_fin_rate_rad_s", "final_error_rad", "fin_limit_fraction")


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
                                   airspeed_hold=cfg.simulation.airspeed_hold, math_module=np)
    ad_all = np.array(servo_a)
    # Servo x+ = Ad x + Bd u per case as (j, i, B): one einsum over j covers the 3 states of every case.
    servo = (np.ascontiguousarray(ad_all.transpose(2, 1, 0)), np.ascontiguousarray(np.array(servo_b).T),
             [float(v) for v in servo_c])
    ga, gb, gc = gyro.state_space()
    gad, gbd = zoh_discretise(ga, gb, h)
    gyro_ss = np.linalg.solve(np.eye(3) - gad, gbd)
    return (derivatives, servo, (gad, gbd[:, None], np.asarray(gc, dtype=float)), gyro_ss,
            np.array(delays, dtype=np.int64), act.fin_limit_rad)


class _Chunks:
    """Running step metrics of theta and the fins, reduced every ``rows`` physics steps.

    What :func:`hil.metrics.step_metrics` computes from the whole 1 kHz record
    (settling, overshoot, rise, stability, final error, fin rate and limit
    fraction), kept as per-case accumulators, so a case holds no 1 kHz theta
    trace; the digest (BLAKE2b-64 of the 1 kHz theta, as ``hil campaign``
    defines it) is fed chunk by chunk. The results are the same numbers, not approximations.
    """

    def __init__(self, t_phys: np.ndarray, n_cases: int, scenario: StepScenario, fin_limit: float,
                 rows: int, digests: bool) -> None:
        import hashlib

        self.t = t_phys
        self.dt = np.diff(t_phys)
        self.n = len(t_phys)
        self.rows = rows
        self.theta = np.empty((rows, n_cases))
        # Row 0 holds the previous chunk's last fin position, so the first differences span the boundary
        # without a copy; the step loop writes rows 1.. through :attr:`fin`.
        self.fin_all = np.empty((rows + 1, n_cases))
        self.fin = self.fin_all[1:]
        self.rate = np.empty((rows, n_cases))
        self.fill = 0
        self.start = 0                                # global index of the chunk's first row
        self.size = scenario.size_rad
        self.step_time = scenario.step_time_s
        self.final = 0.0 + scenario.size_rad
        self.band = SETTLING_BAND * abs(scenario.size_rad)
        self.sign = math.copysign(1.0, scenario.size_rad)
        self.after = int(np.argmax(t_phys >= scenario.step_time_s))   # first index at or after the step
        self.tail = self.n - max(1, self.n // 20)
        self.fin_limit_hit = fin_limit * 0.999
        self.last_out = np.full(n_cases, -1)
        self.first10 = np.full(n_cases, -1)
        self.first90 = np.full(n_cases, -1)
        self.excursion = np.full(n_cases, -np.inf)
        self.finite = np.ones(n_cases, dtype=bool)
        self.bound = np.full(n_cases, -np.inf)
        self.tail_max = np.full(n_cases, -np.inf)
        self.fin_step_max = np.zeros(n_cases)
        self.limit_hits = np.zeros(n_cases, dtype=np.int64)
        self.have_prev = False
        self.hashes = [hashlib.blake2b(digest_size=8) for _ in range(n_cases)] if digests else None
        # Theta is hashed _HASH_ROWS rows at a time (one update per case then, not one per chunk): the
        # per-call cost of 5,000 updates per chunk was 6 % of a case. The digest is of the same bytes.
        self.hash_rows = max(rows, (_HASH_ROWS // rows) * rows) if digests else 0
        self.hash_buf = np.empty((self.hash_rows, n_cases)) if digests else None
        self.hash_fill = 0

    def flush(self) -> None:
        """Reduce the rows filled so far into the accumulators.

        Maxima and minima stand in for the |y - final| of the definitions
        where that is exact (rounding is monotone), so most metrics cost two
        passes over the chunk; the settling and rise indices are searched only
        in the cases whose chunk can hold them.

        Returns
        -------
        None
        """
        m = self.fill
        if m == 0:
            return
        y, f, i0 = self.theta[:m], self.fin[:m], self.start
        final = self.final
        y_max, y_min = y.max(axis=0), y.min(axis=0)
        self.finite &= np.isfinite(y_max) & np.isfinite(y_min)     # a nan or inf anywhere shows in both
        np.maximum(self.bound, np.maximum(y_max - final, final - y_min), out=self.bound)
        if i0 + m > self.tail:
            yt = y[max(0, self.tail - i0):]
            np.maximum(self.tail_max, np.maximum(yt.max(axis=0) - final, final - yt.min(axis=0)),
                       out=self.tail_max)
        if i0 + m > self.after:
            lo = max(0, self.after - i0)
            ya = y[lo:]
            a_max, a_min = (y_max, y_min) if lo == 0 else (ya.max(axis=0), ya.min(axis=0))
            np.maximum(self.excursion, (a_max - self.size) if self.sign > 0 else -(a_min - self.size),
                       out=self.excursion)
            band = self.band
            has_out = np.flatnonzero(~((a_max - final <= band) & (final - a_min <= band)))
            if has_out.size:
                whole = has_out.size * 2 > y.shape[1]
                yo = ya if whole else ya[:, has_out]         # a column copy only when few cases need it
                outside = np.abs(yo - final) > band
                any_out = outside.any(axis=0)
                last = i0 + m - 1 - np.argmax(outside[::-1], axis=0)
                if whole:
                    self.last_out = np.where(any_out, last, self.last_out)
                else:
                    self.last_out[has_out] = np.where(any_out, last, self.last_out[has_out])
            for first, level in ((self.first10, 0.1), (self.first90, 0.9)):
                todo = np.flatnonzero(first < 0)
                if todo.size:
                    hit = (ya[:, todo] - 0.0) / self.size >= level
                    found = hit.any(axis=0)
                    first[todo[found]] = i0 + lo + np.argmax(hit, axis=0)[found]
        # Fin rate by first differences across the chunk boundary too, over the exact time steps.
        f_all, d_lo = (self.fin_all[:m + 1], i0 - 1) if self.have_prev else (f, i0)
        nd = len(f_all) - 1
        if nd > 0:
            rate = self.rate[:nd]                     # |diff| / dt as np.diff would, without temporaries
            np.subtract(f_all[1:], f_all[:-1], out=rate)
            np.abs(rate, out=rate)
            rate /= self.dt[d_lo:d_lo + nd, None]
            np.maximum(self.fin_step_max, rate.max(axis=0), out=self.fin_step_max)
        self.limit_hits += (np.abs(f) >= self.fin_limit_hit).sum(axis=0)
        self.fin_all[0] = f[-1]
        self.have_prev = True
        if self.hash_buf is not None:
            self.hash_buf[self.hash_fill:self.hash_fill + m] = y
            self.hash_fill += m
            if self.hash_fill + self.rows > self.hash_rows or self.start + m >= self.n:
                self.flush_hashes()
        self.final_theta = y[-1].copy()
        self.start += m
        self.fill = 0

    def flush_hashes(self) -> None:
        """Feed the theta rows buffered for hashing to each case's BLAKE2b.

        Returns
        -------
        None
        """
        if self.hash_buf is None or self.hashes is None or self.hash_fill == 0:
            return
        cols = np.ascontiguousarray(self.hash_buf[:self.hash_fill].T, dtype="<f8")
        for hsh, col in zip(self.hashes, cols):
            hsh.update(col)
        self.hash_fill = 0

    def metrics(self) -> list[dict[str, Any]]:
        """The per-case metrics once every row is flushed.

        Returns
        -------
        list of dict
            settling_time_s, overshoot_pct, rise_time_s, stable, final_error_rad,
            max_fin_rate_rad_s, fin_limit_fraction per case.
        """
        t, n, size, step_time = self.t, self.n, self.size, self.step_time
        out = []
        stable = self.finite & (self.bound <= 5.0 * abs(size)) & (self.tail_max <= 0.1 * abs(size))
        overshoot = np.maximum(0.0, self.excursion) / abs(size) * 100.0
        for j in range(len(self.last_out)):
            last = int(self.last_out[j])
            settle = 0.0 if last < 0 else (math.inf if last == n - 1 else float(t[last + 1] - step_time))
            f10, f90 = int(self.first10[j]), int(self.first90[j])
            rise = float(t[f90] - t[f10]) if f10 >= 0 and f90 >= 0 else math.inf
            out.append({"stable": bool(stable[j]), "settling_time_s": settle, "overshoot_pct": float(overshoot[j]),
                        "rise_time_s": rise, "final_error_rad": float(self.final_theta[j] - self.final),
                        "max_fin_rate_rad_s": float(self.fin_step_max[j]),
                        "fin_limit_fraction": float(self.limit_hits[j] / n)})
        return out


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
        Called with the fraction of the flight flown, every ``_CHUNK_ROWS``
        physics steps (0.1 s of flight at 1 kHz).

    Returns
    -------
    dict
        ``metrics``: list of one metrics dict per case (the keys of
        :data:`METRIC_KEYS`); ``digests``: per case the 8-byte BLAKE2b of its
        1 kHz theta (little-endian float64) in hex, when asked; with
        ``return_traces`` also ``t``, ``theta`` and ``omega``.
    """
    _reuse_freed_memory()
    sim = cfg.simulation
    h = sim.physics_step_s
    ts = cfg.timing.sample_time_s
    n_sub = round(ts / h)
    ctrl = controller or build_controller(cfg, law)
    n_cases = len(draws)
    derivatives, (servo_a, servo_b, servo_c), gyro_mats, gyro_ss, delays, fin_limit = _batch_params(
        cfg, draws, sim.gravity)
    rk4 = make_rk4_step(derivatives)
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
    t_phys = (np.arange(n_phys) + 1) * h
    chunks = _Chunks(t_phys, n_cases, scenario, fin_limit, min(n_phys, _CHUNK_ROWS), digests)

    with np.errstate(all="ignore"):  # a diverging case goes to inf/nan; its metrics say so
        omega0 = np.array([d["initial_pitch_rate_rad_s"] for d in draws])
        airspeed = np.array([case_params(cfg, d)[0].airspeed_m_s for d in draws])
        x = (airspeed, np.zeros(n_cases), np.zeros(n_cases), omega0)   # v_x, v_z, theta, omega
        gx = gyro_ss[:, None] * omega0[None, :]
        g_ad, g_bd, g_c = gyro_mats
        # The gyro is linear and the same for every case, and only its output at the samples is read: its
        # state after a control period is A^n gx + M w over the n + 1 body rates at the period's physics
        # steps (input held at the mean of each step's two ends), (3, 3) and (3, n + 1) products.
        g_an, g_m = _gyro_period(g_ad, g_bd[:, 0], n_sub)
        w_rows = np.empty((n_sub + 1, n_cases))
        gx_next, g_tmp, rate_row = np.empty_like(gx), np.empty_like(gx), np.empty((1, n_cases))
        g_c_row = g_c[None, :]                      # (1, 3): the gyro's output row
        sx = np.zeros((3, n_cases))
        sx_new = np.empty_like(sx)
        s_tmp = np.empty_like(sx)
        c_coef = [(i, v) for i, v in enumerate(servo_c) if v != 0.0]
        fin = np.zeros(n_cases)
        f_tmp = np.empty(n_cases)
        slow = np.zeros(n_cases)
        lo_slew, hi_slew = np.empty(n_cases), np.empty(n_cases)
        cmd = np.empty(n_cases)
        hist_len = int(delays.max()) + 1
        hist = np.zeros((hist_len, n_cases))
        cols = np.arange(n_cases)
        # The delay line as one gather per step: the flat index of the command
        # pushed delays[j] steps ago, for each ring position (zeros before time zero).
        gather = [((r - delays) % hist_len) * n_cases + cols for r in range(hist_len)]
        hist_flat = hist.reshape(-1)
        any_limited = bool(limited.any())
        fin_start = np.zeros(n_cases)
        theta_rows, fin_rows = chunks.theta, chunks.fin
        omega_rec = np.empty((n_phys, n_cases), dtype=np.float64 if return_traces else np.float32)
        theta_rec = np.empty((n_phys, n_cases)) if return_traces else None
        # The flight's own controller step (gyro integration and law), on arrays of cases: its float
        # initial state broadcasts to arrays at the first step.
        c_state = ctrl.initial_state()
        i = 0
        for k in range(n_ctrl):
            rate = _products(g_c_row, gx, rate_row, g_tmp[:1])[0] + bias + noise[k]
            w_rows[0] = x[3]
            ref = scenario.size_rad if k >= step_k else 0.0
            c_state, c_out = ctrl.step(c_state, ref, rate, fin_limit, clip=np.clip)
            u_c = c_out.limited_command_rad
            command = np.clip(u_c, -fin_limit, fin_limit)  # the mixer's per-fin limit (fin 1; the rest follow)
            i_period = i
            for _ in range(n_sub):
                r = i % hist_len
                hist[r] = command
                # The servo's own limit is a no-op here: the mixer already limited the command.
                hist_flat.take(gather[r], out=cmd)
                c = cmd
                if any_limited:
                    # The slow servo: clip to [slow - step, slow + step]; an infinite step leaves c.
                    np.subtract(slow, slew_step, out=lo_slew)
                    np.add(slow, slew_step, out=hi_slew)
                    np.maximum(c, lo_slew, out=slow)
                    np.minimum(slow, hi_slew, out=slow)
                    c = slow
                # Fins 1 and 2 are equal and fins 3 and 4 their negatives: delta_a is fin 1's position.
                np.einsum("jib,jb->ib", servo_a, sx, out=sx_new)
                np.multiply(servo_b, c, out=s_tmp)
                sx_new += s_tmp
                sx, sx_new = sx_new, sx
                (j0, c0), *rest = c_coef
                np.multiply(sx[j0], c0, out=fin)
                for j, cj in rest:
                    np.multiply(sx[j], cj, out=f_tmp)
                    fin += f_tmp
                # The plant's own RK4 step of the airframe, delta_a linear over the step (sim.airframe).
                x = rk4(x, fin_start, fin, h)
                w_rows[i - i_period + 1] = x[3]
                row = i - chunks.start
                theta_rows[row] = x[2]
                fin_rows[row] = fin
                if theta_rec is not None:
                    theta_rec[i] = x[2]
                chunks.fill = row + 1
                if chunks.fill == chunks.rows:
                    chunks.flush()
                    if progress is not None:
                        progress((i + 1) / n_phys)
                fin_start, fin = fin, fin_start      # this step's end is the next one's start
                i += 1
            _products(g_an, gx, gx_next, g_tmp)
            gx, gx_next = gx_next, gx
            gx += _products(g_m, w_rows, gx_next, g_tmp)
            omega_rec[i_period:i] = w_rows[1:]
        chunks.flush()
        chunks.flush_hashes()
        metrics = chunks.metrics()
        vib = batch_vibration(t_phys, omega_rec, scenario)
        for m, v in zip(metrics, vib):
            m["vibration_index"] = v
    out: dict[str, Any] = {"metrics": metrics}
    if digests and chunks.hashes is not None:
        out["digests"] = [hsh.hexdigest() for hsh in chunks.hashes]
    if return_traces:
        out.update(t=t_phys, theta=theta_rec, omega=omega_rec)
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


#: Physics steps held per case before the step metrics are reduced (0.8 MB per 1,000 cases: in cache).
_CHUNK_ROWS = 100
#: Physics steps of theta buffered per case between digest updates (8 MB per 1,000 cases).
_HASH_ROWS = 1000


def batch_vibration(t: np.ndarray, omega: np.ndarray, scenario: StepScenario, chunk: int = 32) -> list[float]:
    """:func:`hil.metrics.vibration_index` of every column of (n, B) pitch rates.

    Parameters
    ----------
    t : numpy.ndarray
        (n,) physics times, s.
    omega : numpy.ndarray
        (n, B) pitch rate, rad/s (float32 or float64).
    scenario : StepScenario
        The step.
    chunk : int, optional
        Cases filtered at once (bounds the temporaries).

    Returns
    -------
    list of float
        Per case, rad/s RMS; inf where the rate is not finite.
    """
    import scipy.signal

    dt = float(t[1] - t[0])
    sos = scipy.signal.butter(4, VIBRATION_CUTOFF_HZ, btype="highpass", fs=1.0 / dt, output="sos")
    window = (t >= scenario.step_time_s) & (t <= scenario.step_time_s + VIBRATION_WINDOW_S)
    out: list[float] = []
    for start in range(0, omega.shape[1], chunk):
        w = omega[:, start:start + chunk].astype(float)
        finite_rate = np.isfinite(w).all(axis=0)
        high = scipy.signal.sosfiltfilt(sos, np.where(finite_rate, w, 0.0), axis=0)
        # The mean along each case's own contiguous row: a column mean of the (n, B) block would sum in an
        # order set by the block's width (pairwise for one case, row by row for many).
        squares = np.ascontiguousarray((high[window] ** 2).T)
        vib = np.where(finite_rate, np.sqrt(np.mean(squares, axis=1)), np.inf)
        out += [float(v) for v in vib]
    return out
