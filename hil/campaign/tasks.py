"""What a Dask worker runs for a campaign: a batch of cases (offline tier) or of stability-map points.

Each law is designed once on the nominal airframe (:func:`design_laws`) and
shipped with the tasks, so every worker flies the same gains whatever its
numerical libraries.
"""

from __future__ import annotations

import time
from typing import Any

from flightsw.base.errors import ConfigError, DesignError
from flightsw.control.airframe import AirframeConfig, airframe_from_dict, load_airframe
from flightsw.control.law import build_controller
from hil.campaign.cluster import progress_reporter, worker_name
from hil.campaign.file import QUANTITIES, draw_cases
from hil.campaign.offline import run_batch
from hil.campaign.rows import case_row
from hil.offline import StepScenario

__all__ = ["campaign_scenario", "campaign_airframe", "design_laws", "offline_task", "map_task"]


def campaign_scenario(campaign) -> StepScenario:
    """The campaign's reference step as the offline tier flies it.

    Parameters
    ----------
    campaign : Campaign
        The campaign (its [reference]).

    Returns
    -------
    StepScenario
        Size, step time and duration.
    """
    ref = campaign.reference
    return StepScenario(size_rad=ref.size_rad, step_time_s=ref.step_time_s, duration_s=ref.duration_s)


def campaign_airframe(campaign, raw: dict | None = None, source: str | None = None) -> AirframeConfig:
    """The campaign's nominal airframe config, its tuning applied.

    Parameters
    ----------
    campaign : Campaign
        The campaign (its airframe config file and tuning).
    raw : dict, optional
        The parsed config, as shipped to a worker; default read from the campaign's file.
    source : str, optional
        Its file, for messages.

    Returns
    -------
    AirframeConfig
        The nominal airframe the laws are designed on.
    """
    cfg = airframe_from_dict(raw, source or "<memory>") if raw is not None else load_airframe(campaign.airframe_config)
    return cfg.with_tuning(campaign.tuning) if campaign.tuning else cfg


def design_laws(cfg, laws) -> dict[str, Any]:
    """Each law designed once on the nominal airframe, for every task: one design whichever worker flies a case.

    A law that cannot be designed (say, a tuning of the file that has no
    realisation) is the campaign file's error.

    Parameters
    ----------
    cfg : AirframeConfig
        The nominal airframe.
    laws : iterable of str
        The controllers.

    Returns
    -------
    dict
        Law to its :class:`~flightsw.control.law.PitchController`.
    """
    designs = {}
    for law in laws:
        try:
            designs[law] = build_controller(cfg, law)
        except DesignError as exc:
            raise ConfigError(f"{cfg.source}: cannot design {law}: {exc}") from None
    return designs


def offline_task(campaign, airframe_raw: dict, airframe_source: str, law: str,
                 case_ids: list[int], controller=None) -> list[dict[str, Any]]:
    """Fly a batch of cases with one law on the offline tier (runs on a Dask worker).

    A batch that raises is halved and flown again until the failing case
    stands alone: only it is recorded as failed, with its error.

    Parameters
    ----------
    campaign : Campaign
        The campaign (picklable).
    airframe_raw : dict
        The parsed nominal airframe config.
    airframe_source : str
        Its file, for messages.
    law : str
        ``dmpfc`` or ``compensator``.
    case_ids : list of int
        The cases.
    controller : PitchController, optional
        The law designed on the nominal airframe (:func:`design_laws`); default
        designed here.

    Returns
    -------
    list of dict
        One row per case.
    """
    worker = worker_name()
    cfg = campaign_airframe(campaign, airframe_raw, airframe_source)
    if controller is None:
        controller = build_controller(cfg, law)
    scenario = campaign_scenario(campaign)
    draws = draw_cases(campaign, case_ids)

    def fly(ids, ds, progress=None):
        bad = [i for i in ids if i in campaign.raise_on_cases]
        if bad:
            raise RuntimeError(f"case {bad[0]} raises on purpose ([debug].raise_on_cases)")
        return run_batch(cfg, law, ds, scenario, campaign.seed, ids, controller=controller, progress=progress)

    def rows_of(ids, ds, progress=None):
        t0 = time.perf_counter()
        try:
            out = fly(ids, ds, progress)
        except Exception as exc:  # noqa: BLE001 - halve the batch until the failing case stands alone
            if len(ids) == 1:
                return [case_row(campaign, ids[0], law, ds[0], None, f"{type(exc).__name__}: {exc}",
                             time.perf_counter() - t0, worker, "")]
            half = len(ids) // 2
            return rows_of(ids[:half], ds[:half]) + rows_of(ids[half:], ds[half:])
        wall = (time.perf_counter() - t0) / len(ids)
        return [case_row(campaign, cid, law, draw, m, "", wall, worker, out["digests"][j])
                for j, (cid, draw, m) in enumerate(zip(ids, ds, out["metrics"]))]

    return rows_of(list(case_ids), draws, progress_reporter(len(case_ids)))


def map_task(campaign, airframe_raw: dict, airframe_source: str, law: str,
             points: list[tuple[float, float]], controller=None) -> list[dict[str, Any]]:
    """Stability-map points: (f_a, f_d) with every other quantity nominal (runs on a worker).

    Parameters
    ----------
    campaign : Campaign
        The campaign (its reference step).
    airframe_raw : dict
        The parsed nominal airframe config.
    airframe_source : str
        Its file.
    law : str
        The controller.
    points : list of (float, float)
        (lift_slope_fraction, control_lift_slope_fraction).
    controller : PitchController, optional
        The law's nominal design; default designed here.

    Returns
    -------
    list of dict
        Per point: f_a, f_d, the controller and its metrics.
    """
    cfg = campaign_airframe(campaign, airframe_raw, airframe_source)
    base = {q.key: q.nominal for q in QUANTITIES}
    draws = []
    for f_a, f_d in points:
        d = dict(base, lift_slope_fraction=f_a, control_lift_slope_fraction=f_d)
        d["moment_slope_fraction"] = f_a if campaign.moment_follows_lift else 0.0
        draws.append(d)
    out = run_batch(cfg, law, draws, campaign_scenario(campaign), campaign.seed, list(range(len(points))),
                    digests=False, controller=controller, progress=progress_reporter(len(points)))
    return [dict(m, f_a=p[0], f_d=p[1], controller=law) for p, m in zip(points, out["metrics"])]
