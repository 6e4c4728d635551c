"""A whole ``hil tune``: prepare, fly (or resume), judge, choose, write every output.

Output folder (``--out``, default out/tune/<campaign name>): candidates.csv,
summary.md, front.png, tuning.toml, tune.json, the case rows
(cases.parquet or cases.csv, ``controller`` the candidate's key) and what a
resume reads (parts/, nominal/).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from hil.metrics import json_safe
from hil.tune.front import candidate_results, choose, mark_front
from hil.tune.report import exit_status, markdown, tuning_toml, write_plot, write_table
from hil.tune.search import fly, prepare
from hil.tune.space import TuneSpace

__all__ = ["default_out", "run_tune"]


def default_out(campaign) -> Path:
    """The default output folder, out/tune/<campaign name>.

    Parameters
    ----------
    campaign : Campaign
        The campaign.

    Returns
    -------
    Path
        The folder.
    """
    return Path("out") / "tune" / campaign.name


def run_tune(campaign, space: TuneSpace, out_dir: Path, *, cases: int | None = None, name: str = "robust",
             scheduler: str | None = None, workers: int | None = None, batch_size: int | None = None,
             processes: bool = True, progress: bool = True, plots: bool = True) -> dict[str, Any]:
    """Run (or resume) the search and write its outputs.

    Parameters
    ----------
    campaign : Campaign
        The campaign whose draws and criteria judge each candidate.
    space : TuneSpace
        The candidates and the nominal requirement.
    out_dir : Path
        The output folder.
    cases : int, optional
        Cases per candidate instead of the space's.
    name : str, optional
        NAME of the ``[dmpfc.tunings.NAME]`` table in tuning.toml.
    scheduler : str, optional
        A Dask scheduler address; default a LocalCluster.
    workers : int, optional
        LocalCluster workers.
    batch_size : int, optional
        Cases per task.
    processes : bool, optional
        LocalCluster workers as processes (False: threads).
    progress : bool, optional
        The progress line on stderr.
    plots : bool, optional
        Write front.png.

    Returns
    -------
    dict
        The summary (also tune.json), with ``exit_status``.
    """
    run = prepare(campaign, space, cases)
    out_dir = Path(out_dir)
    flown = fly(run, out_dir, scheduler=scheduler, workers=workers, batch_size=batch_size, processes=processes,
                progress=progress)
    camp = run.campaign
    results = mark_front(candidate_results(camp, run.candidates, flown["rows"], flown["nominals"], space.nominal))
    chosen, chosen_nominal = choose(results)
    req = camp.requirement
    summary: dict[str, Any] = {
        "campaign": camp.name, "campaign_source": camp.source, "space": space.name, "space_source": space.source,
        "cases": camp.cases, "seed": camp.seed, "name": name,
        "requirement": {"probability_min": req.probability_min, "judge": req.judge, "confidence": req.confidence},
        "nominal_requirement": {"settling_time_s_max": space.nominal.settling_time_s_max,
                                "overshoot_pct_max": space.nominal.overshoot_pct_max,
                                "vibration_index_max": space.nominal.vibration_index_max},
        "candidates": results, "chosen": chosen, "chosen_meets_nominal": chosen_nominal,
        "exit_status": exit_status(results),
        **{k: flown[k] for k in ("wall_time_s", "workers", "rows_flown_this_run", "candidates_reused")},
    }
    summary["cases_file"] = str(flown["store"].merge(camp.cases))
    summary["table"] = str(write_table(results, out_dir / "candidates.csv"))
    summary["figure"] = ""
    if plots:
        summary["figure"] = str(write_plot(
            results, out_dir / "front.png",
            {"probability_min": req.probability_min, "settling_time_s_max": space.nominal.settling_time_s_max},
            f"{camp.name}: {len(results)} candidates x {camp.cases} cases", chosen))
    if chosen is not None:
        context = {"campaign": camp.source, "space": space.source, "cases": camp.cases, "seed": camp.seed,
                   "meets_nominal": chosen_nominal}
        (out_dir / "tuning.toml").write_text(tuning_toml(chosen, name, context))
        summary["tuning_file"] = str(out_dir / "tuning.toml")
    (out_dir / "summary.md").write_text(markdown(summary))
    (out_dir / "tune.json").write_text(json.dumps(json_safe(summary), indent=1))
    return summary
