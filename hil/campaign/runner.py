"""A whole campaign, run or resumed (:func:`run_campaign`), and one case of it again (:func:`rerun_case`).

Results go to OUT/<campaign name>/: cases.parquet (or cases.csv without
pyarrow) with the draws, metrics, verdict, digest, wall time and worker of
every case and controller, written batch by batch as the cases finish
(parts/), so an interrupted campaign resumes with only the missing cases;
summary.json, summary.md and PNG figures (report/); stability_map.json.
"""

from __future__ import annotations

import importlib.util
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import ConfigError
from hil.campaign.cluster import dask_client, finished
from hil.campaign.errors import CannotRun
from hil.campaign.file import draw_case
from hil.campaign.offline import run_case
from hil.campaign.report import write_report
from hil.campaign.rows import case_row, rows_fingerprint, theta_digest
from hil.campaign.sil import check_sil_campaign, sil_task
from hil.campaign.stability_map import stability_map
from hil.campaign.store import ResultStore
from hil.campaign.tasks import campaign_airframe, campaign_scenario, design_laws, offline_task
from hil.metrics import json_safe

__all__ = ["run_campaign", "rerun_case"]


def run_campaign(campaign, out_root: Path, *, scheduler: str | None = None, workers: int | None = None,
                 batch_size: int | None = None, processes: bool = True, progress: bool = True,
                 map_resolution: int = 41, worst: int = 10, plots: bool = True) -> dict[str, Any]:
    """Run (or resume) a campaign and write its rows and report.

    Parameters
    ----------
    campaign : Campaign
        The validated campaign.
    out_root : Path
        The results go to ``out_root / campaign.name``.
    scheduler : str, optional
        A Dask scheduler address; default a LocalCluster on 127.0.0.1.
    workers : int, optional
        LocalCluster worker processes; default the machine's CPUs.
    batch_size : int, optional
        Cases per task; default two tasks per worker and controller (at most 2,000).
    processes : bool, optional
        LocalCluster workers as processes (False: threads in this process).
    progress : bool, optional
        The progress line on stderr.
    map_resolution : int, optional
        N for the N x N stability map over (C_L_alpha, C_L_delta); 0 for none.
    worst : int, optional
        Rows in the worst-cases table.
    plots : bool, optional
        Write the PNG figures.

    Returns
    -------
    dict
        The summary (also summary.json), with ``exit_status``.

    Raises
    ------
    CannotRun
        No Dask, no scheduler, or no case could be flown.
    """
    sil = campaign.tier == "sil"
    if sil:
        check_sil_campaign(campaign)
    cfg = campaign_airframe(campaign)
    out_dir = Path(out_root) / campaign.name
    store = ResultStore(out_dir, rows_fingerprint(campaign), _row_format())
    done = store.done()
    todo: dict[str, list[int]] = {law: [i for i in range(campaign.cases) if (i, law) not in done]
                                  for law in campaign.controllers}
    # Each offline law is designed once, here, and shipped with the tasks (a pickle of ~600 bytes), so every
    # worker flies the same gains whatever its numerical libraries. Designing on a thread beside the cluster's
    # start gained nothing measurable on 2 cores (the scheduler runs in this process).
    designs = design_laws(cfg, () if sil else campaign.controllers)
    client, cluster = dask_client(scheduler, workers, processes)
    t_start = time.perf_counter()
    try:
        n_workers = len(client.scheduler_info().get("workers", {})) or (workers or 1)
        if progress:
            _announce(client, campaign, todo, n_workers)
        size = 1 if sil else _batch_size(batch_size, todo, n_workers)
        futures = _submit(client, campaign, cfg, todo, size, designs)
        total = sum(len(v) for v in todo.values())
        for _, rows, error in finished(client, futures, total, progress):
            if error is not None:  # a lost worker: the batch stays missing (resume reruns it)
                print(f"\nhil campaign: a batch failed on its worker: {type(error).__name__}: {error}",
                      file=sys.stderr)
                continue
            store.append(rows)
        run_wall = time.perf_counter() - t_start
        points = []
        if map_resolution > 1 and not sil:  # the map is the offline model's (hil campaign FILE --tier offline)
            points = stability_map(client, campaign, cfg, map_resolution, designs, n_workers, out_dir, progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    summary = _report(campaign, store, out_dir, points, worst, plots)
    summary.update({"wall_time_s": run_wall, "workers": n_workers, "batch_size": size, "rows_flown_this_run": total})
    (out_dir / "summary.json").write_text(json.dumps(json_safe(summary), indent=1))
    return summary


def _report(campaign, store: ResultStore, out_dir: Path, points: list[dict[str, Any]], worst: int,
            plots: bool) -> dict[str, Any]:
    """cases.parquet (or .csv) of the campaign's cases and its report; the summary without the run's facts."""
    rows = [r for r in store.read() if r["case_id"] < campaign.cases]
    if not any(r["verdict"] != "error" for r in rows):
        raise CannotRun("no case could be flown")
    cases_path = store.merge(campaign.cases)
    summary = write_report(campaign, rows, out_dir, points, worst=worst, plots=plots)
    summary["cases_file"] = str(cases_path)
    return summary


def _row_format() -> str:
    """``parquet`` with pyarrow installed, else ``csv``."""
    return "parquet" if importlib.util.find_spec("pyarrow") is not None else "csv"


def _announce(client, campaign, todo: dict[str, list[int]], n_workers: int) -> None:
    """The campaign's first lines on stderr: what runs where, and the dashboard."""
    resumed = sum(campaign.cases - len(v) for v in todo.values())
    print(f"hil campaign: {campaign.name}: {campaign.cases} cases x {len(campaign.controllers)} "
          f"controllers on {n_workers} worker(s) ({client.scheduler.address})"
          + (f", {resumed} rows already done" if resumed else ""), file=sys.stderr)
    dashboard = getattr(client, "dashboard_link", None)
    bokeh = importlib.util.find_spec("bokeh") is not None
    print(f"hil campaign: dashboard {dashboard or 'none'}"
          + ("" if bokeh else " (its pages need bokeh: pip install 'bokeh>=3.1')"), file=sys.stderr)


def _batch_size(batch_size: int | None, todo: dict[str, list[int]], n_workers: int) -> int:
    """Cases per offline task: as asked, else one task per worker and controller, up to 5,000 cases.

    Large batches amortise numpy's per-call cost (about 180 calls per physics
    step); a batch's only 1 kHz record is the float32 pitch rate (0.4 GB for
    5,000 cases of 20 s). Measured on 2 cores: 10,000 cases in batches of
    5,000 took 72-76 cases per CPU second, in batches of 2,500 63.
    """
    if batch_size:
        return batch_size
    if not any(todo.values()):
        return 1
    return max(1, min(5000, math.ceil(max(len(v) for v in todo.values()) / n_workers)))


def _submit(client, campaign, cfg, todo: dict[str, list[int]], size: int, designs: dict[str, Any]) -> list[Any]:
    """The campaign's tasks: SIL, one per case and controller (a pair of processes in its own namespace);
    offline, batches of ``size`` cases with the law's design."""
    if campaign.tier == "sil":
        return [client.submit(sil_task, campaign, law, i, pure=False) for law, ids in todo.items() for i in ids]
    raw = dict(cfg.raw)
    return [client.submit(offline_task, campaign, raw, cfg.source, law, ids[start:start + size], designs[law],
                          pure=False)
            for law, ids in todo.items() for start in range(0, len(ids), size)]


def rerun_case(campaign, case_id: int, out_root: Path | None = None) -> dict[str, Any]:
    """One case alone, every controller: the per-case way (``sim.plant.Plant`` + ``hil.offline``) or over the bus.

    Parameters
    ----------
    campaign : Campaign
        The campaign; its tier says how.
    case_id : int
        The case.
    out_root : Path, optional
        SIL tier: the case's files (scenario, flight log, trace, hil run's
        summary) are kept in ``out_root/<name>/rerun-CASE_ID/``; default out/.

    Returns
    -------
    dict
        ``case_id``, ``draw`` and one row per controller (metrics, verdict).
    """
    if not 0 <= case_id < campaign.cases:
        raise ConfigError(f"case {case_id} is not in 0..{campaign.cases - 1}")
    if campaign.tier == "sil":
        check_sil_campaign(campaign)
        keep = Path(out_root if out_root is not None else "out") / campaign.name / f"rerun-{case_id}"
        rows = [sil_task(campaign, law, case_id, keep_dir=str(keep))[0] for law in campaign.controllers]
        return {"case_id": case_id, "draw": draw_case(campaign, case_id), "rows": rows, "files": str(keep)}
    if case_id in campaign.raise_on_cases:
        raise RuntimeError(f"case {case_id} raises on purpose ([debug].raise_on_cases)")
    cfg = campaign_airframe(campaign)
    draw = draw_case(campaign, case_id)
    rows = []
    for law in campaign.controllers:
        t0 = time.perf_counter()
        tr, m = run_case(cfg, law, draw, campaign_scenario(campaign), campaign.seed, case_id)
        rows.append(case_row(campaign, case_id, law, draw, m, "", time.perf_counter() - t0, "local",
                             theta_digest(tr.theta)))
    return {"case_id": case_id, "draw": draw, "rows": rows}
