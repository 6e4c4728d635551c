"""SIL tier of ``hil campaign``: each case a lockstep ``hil run`` of the real processes over the bus.

A case's draw becomes a scenario file (:func:`case_scenario`): the
simulator's plant dispersed through ``[plant]`` (built by the offline tier's
own :func:`hil.campaign.offline.case_params`, so both tiers fly one plant),
the plant's T_d in ``[sim].computational_delay_s``, the gyro's noise and bias
in ``[sensor]`` with the case's own noise stream (``seed_entropy = [seed,
case id, NOISE_STREAM]``, as offline), the campaign's step as the reference
schedule. The flight software gets nothing of the draw: it flies flight.toml
with its design for the nominal airframe, as in the offline tier.

:func:`run_sil_case` runs ``hil run CASE.toml --netns fresh`` as a subprocess
(the simulator and ``flightsw run`` as two more processes, on a udp_multicast
bus in a private network namespace of their own, so cases run side by side
without crosstalk), in a temporary directory per case, and scores it exactly
as ``hil run`` does (:func:`hil.scoring.score_run`, read back from its
summary.json). Lockstep is deterministic: the row of a case (metrics, truth
digest, flight-log digest) does not depend on the worker that ran it. A case
with a missed cycle (a host stall longer than the generous lockstep timeout)
would not be the lockstep run, so it is recorded as an error.

:func:`sil_task` is the Dask task: one case and one controller.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import ConfigError
from flightsw.control.airframe import load_airframe
from hil.campaign.batch_metrics import METRIC_KEYS
from hil.campaign.cluster import worker_name
from hil.campaign.file import NOISE_STREAM, QUANTITIES, draw_case
from hil.campaign.offline import case_params
from hil.campaign.rows import case_row, theta_digest
from hil.run_bus import FRESH_NETNS_ENV
from hil.scenario import toml_value
from hil.sim.truth import load_trace

__all__ = ["check_sil_campaign", "case_scenario", "run_sil_case", "sil_task", "LOCKSTEP_PATIENCE"]

#: [sim] of every case: waits long enough that no stall of a loaded host shows as a missed
#: cycle (which would hold the old command and change the run); they cost nothing otherwise.
LOCKSTEP_PATIENCE = {"fin_cmd_timeout_s": 5.0, "fcc_watchdog_s": 5.0, "startup_timeout_s": 120.0}
#: Quantities that go to [plant] (the others: T_d to [sim], gyro noise and bias to [sensor]).
_PLANT_KEYS = ("lift_slope_fraction", "control_lift_slope_fraction", "moment_slope_fraction", "mass_fraction",
               "pitch_inertia_fraction", "airspeed_fraction", "air_density_fraction", "servo_bandwidth_fraction",
               "servo_rate_limit_rad_s", "initial_pitch_rate_rad_s")
_REPO = Path(__file__).resolve().parents[2]


def check_sil_campaign(campaign) -> None:
    """Refuse what a SIL case cannot fly, naming it.

    The flight software flies flight.toml's airframe and tuning, so a campaign
    with its own ``airframe_config`` or ``tuning`` cannot run on this tier.
    Every dispersed quantity maps onto the scenario (see the module docstring).

    Parameters
    ----------
    campaign : Campaign
        The campaign.

    Raises
    ------
    ConfigError
        Naming the key the SIL tier cannot honour.
    """
    if campaign.airframe_config is not None:
        raise ConfigError(f"{campaign.source}: airframe_config: the sil tier flies the flight software's own "
                          "airframe (flight.toml); use the offline tier for another airframe")
    if campaign.tuning is not None:
        raise ConfigError(f"{campaign.source}: tuning: the sil tier flies flight.toml's DMPFC tuning; "
                          "use the offline tier for another tuning")
    mapped = set(_PLANT_KEYS) | {"computational_delay_s", "gyro_noise_std_rad_s", "gyro_bias_rad_s"}
    missing = [q.key for q in QUANTITIES if q.key not in mapped and q.key in campaign.dispersions]
    if missing:
        raise ConfigError(f"{campaign.source}: [dispersions.{missing[0]}]: the sil tier cannot disperse it")


def case_scenario(campaign, law: str, case_id: int, draw: dict[str, float]) -> dict[str, Any]:
    """The scenario document (schema scenario/1) of one case and controller.

    Parameters
    ----------
    campaign : Campaign
        The campaign (reference step, seed).
    law : str
        ``dmpfc`` or ``compensator``.
    case_id : int
        The case (its noise stream).
    draw : dict
        The case's draw (:func:`hil.campaign.file.draw_case`).

    Returns
    -------
    dict
        Ready for :func:`hil.scenario.scenario_from_dict` or a TOML file.
    """
    ref = campaign.reference
    schedule = ([[0.0, ref.size_rad]] if ref.step_time_s == 0.0 else
                [[0.0, 0.0], [float(ref.step_time_s), float(ref.size_rad)]])
    _, _, _, delay_s = case_params(load_airframe(), draw)  # rounded to the physics step, as offline
    plant = {k: float(draw[k]) for k in _PLANT_KEYS}
    if not math.isfinite(plant["servo_rate_limit_rad_s"]):
        del plant["servo_rate_limit_rad_s"]  # TOML has inf, but the default says it plainer
    doc: dict[str, Any] = {
        "schema": "scenario/1",
        "description": f"hil campaign {campaign.name}, case {case_id}, {law} (sil tier)",
        "duration_s": float(ref.duration_s), "time_mode": "lockstep", "law": law,
        "reference": {"schedule": schedule},
        "sensor": {"gyro_noise_std_rad_s": float(draw["gyro_noise_std_rad_s"]),
                   "gyro_bias_rad_s": float(draw["gyro_bias_rad_s"]),
                   "seed_entropy": [int(campaign.seed), int(case_id), NOISE_STREAM]},
        "plant": plant,
        "sim": dict(LOCKSTEP_PATIENCE, computational_delay_s=float(delay_s)),
    }
    if case_id in campaign.raise_on_cases:
        # [debug].raise_on_cases: the case's flight config is made invalid on purpose, so that its
        # hil run fails through the real path (exit 2, the error on its stderr).
        doc["flight_overrides"] = {"debug": {"raise_on_purpose": True}}
    return doc


def _toml(doc: dict[str, Any]) -> str:
    lines = [f"{k} = {toml_value(v)}" for k, v in doc.items() if not isinstance(v, dict)]
    for k, v in doc.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            lines += [f"{kk} = {toml_value(vv)}" for kk, vv in v.items()]
    return "\n".join(lines) + "\n"


def _truth_digest(trace_path: Path) -> str:
    _, trace = load_trace(trace_path)
    return theta_digest(trace["theta_rad"][trace["t_s"] > 0.0])


def run_sil_case(campaign, law: str, case_id: int, out_dir: Path, *,
                 timeout_s: float | None = None) -> tuple[dict[str, Any] | None, dict[str, Any], str]:
    """Fly one case with one controller as a lockstep ``hil run`` in its own network namespace.

    Parameters
    ----------
    campaign : Campaign
        The campaign.
    law : str
        The controller.
    case_id : int
        The case.
    out_dir : Path
        Gets case.toml and everything ``hil run`` writes (flight log, trace, summary.json).
    timeout_s : float, optional
        For the whole ``hil run``; default 20 s of wall time per simulated second plus 120 s.

    Returns
    -------
    metrics : dict or None
        The step-response figures of ``hil run``'s scoring; None when the case failed.
    facts : dict
        ``digest`` (BLAKE2b-64 of the truth theta, as offline: hil.campaign.rows.theta_digest), ``flight_log_digest``,
        ``missed_cycles``, ``exit_status``.
    error : str
        Empty, or why the case failed.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scenario_path = out_dir / "case.toml"
    scenario_path.write_text(_toml(case_scenario(campaign, law, case_id, draw_case(campaign, case_id))))
    run_dir = out_dir / "run"
    cmd = [sys.executable, "-m", "hil", "run", str(scenario_path), "--json", "--no-progress", "--out", str(run_dir),
           "--bus-interface", "udp_multicast", "--netns", "fresh"]
    env = dict(os.environ)
    env.pop(FRESH_NETNS_ENV, None)  # set only in a re-executed hil run: here it would skip the fresh namespace
    # A checkout's hil and flightsw in the children too (a worker started elsewhere may lack it).
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(_REPO), env.get("PYTHONPATH", "")) if p)
    limit = timeout_s if timeout_s is not None else 20.0 * campaign.reference.duration_s + 120.0
    facts: dict[str, Any] = {"digest": "", "flight_log_digest": "", "missed_cycles": None, "exit_status": None}
    try:
        proc = subprocess.run(cmd, cwd=out_dir, env=env, stdin=subprocess.DEVNULL, capture_output=True,
                              text=True, timeout=limit)
    except subprocess.TimeoutExpired:
        return None, facts, f"hil run did not finish within {limit:g} s"
    facts["exit_status"] = proc.returncode
    (out_dir / "hil_run.stderr.log").write_text(proc.stderr)
    try:
        summary = json.loads(proc.stdout)
    except ValueError:
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        return None, facts, f"hil run exited {proc.returncode}: {lines[-1] if lines else 'no output'}"
    results = summary.get("results") or {}
    facts["missed_cycles"] = results.get("missed_cycles")
    facts["flight_log_digest"] = results.get("flight_log_digest") or ""
    if summary.get("errors"):
        return None, facts, f"hil run exited {proc.returncode}: {'; '.join(summary['errors'])}"
    if results.get("missed_cycles"):
        return None, facts, (f"{results['missed_cycles']} missed lockstep cycle(s) (a host stall beyond "
                             f"{LOCKSTEP_PATIENCE['fin_cmd_timeout_s']} s): not the deterministic run")
    if any(k not in results for k in METRIC_KEYS):
        return None, facts, "hil run scored no step response"
    facts["digest"] = _truth_digest(run_dir / "sim_trace.npz")
    # summary.json says null for an undefined figure (no settling); the rows say NaN, as offline
    return {k: (math.nan if results[k] is None else results[k]) for k in METRIC_KEYS}, facts, ""


def sil_task(campaign, law: str, case_id: int, keep_dir: str | None = None) -> list[dict[str, Any]]:
    """One case with one controller on the SIL tier (runs on a Dask worker).

    Parameters
    ----------
    campaign : Campaign
        The campaign (picklable).
    law : str
        The controller.
    case_id : int
        The case.
    keep_dir : str, optional
        Keep the case's files in ``keep_dir/case-ID-LAW``; default a temporary
        directory, removed afterwards.

    Returns
    -------
    list of dict
        The case's row (a list, as the offline task returns), with ``flight_log_digest``.
    """
    t0 = time.perf_counter()
    if keep_dir:
        case_dir = Path(keep_dir) / f"case-{case_id:06d}-{law}"
    else:
        case_dir = Path(tempfile.mkdtemp(prefix=f"hil-campaign-sil-{case_id}-{law}-"))
    try:
        try:
            metrics, facts, error = run_sil_case(campaign, law, case_id, case_dir)
        except Exception as exc:  # noqa: BLE001 - the case's own failure goes into its row
            metrics, facts, error = None, {"digest": "", "flight_log_digest": ""}, f"{type(exc).__name__}: {exc}"
    finally:
        if not keep_dir:
            shutil.rmtree(case_dir, ignore_errors=True)
    row = case_row(campaign, case_id, law, draw_case(campaign, case_id), metrics, error, time.perf_counter() - t0,
                   worker_name(), facts["digest"])
    row["flight_log_digest"] = facts["flight_log_digest"]
    return [row]
