"""The search itself: every candidate flown on the campaign's same draws on Dask, resumable.

Each candidate's DMPFC is designed here, once, on the campaign's nominal
airframe (:func:`flightsw.control.law.build_controller` with the candidate's
tuning) and shipped with its tasks; a worker flies it with the campaign's own
offline task (:func:`hil.campaign.tasks.offline_task`, the draws of cases 0 ..
cases - 1 of the campaign's seed) and its nominal case with
:func:`hil.campaign.tasks.map_task` at (0, 0), every other quantity nominal.
So every candidate sees the same draws, and a candidate equal to the
campaign's tuning flies exactly what ``hil campaign`` flies.

On disk (OUT): the case rows in parts/ (:class:`hil.campaign.store.ResultStore`),
``controller`` holding the candidate's key (the hash of its tuning), so a
rerun of the same campaign (a resume) flies only the missing rows, whatever
the space; each nominal case in nominal/KEY.json.
"""

from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from flightsw.base.errors import ConfigError, DesignError
from flightsw.control.law import build_controller
from hil.campaign.cluster import dask_client, finished
from hil.campaign.errors import CannotRun
from hil.campaign.rows import rows_fingerprint
from hil.campaign.store import ResultStore
from hil.campaign.tasks import campaign_airframe, map_task, offline_task
from hil.metrics import json_safe
from hil.tune.space import Candidate, TuneSpace, candidates

__all__ = ["SearchRun", "prepare", "read_nominals", "fly"]

#: The command the progress line names.
LABEL = "hil tune"


class SearchRun:
    """A prepared search: the campaign at the space's cases, the airframe, the candidates and their designs.

    Parameters
    ----------
    campaign : Campaign
        The campaign, its cases those of the space (or ``--cases``).
    space : TuneSpace
        The space.
    cfg : AirframeConfig
        The campaign's nominal airframe.
    cands : list of Candidate
        The candidates.
    designs : dict
        Candidate key to its :class:`~flightsw.control.law.PitchController`.
    """

    def __init__(self, campaign, space: TuneSpace, cfg, cands: list[Candidate], designs: dict[str, Any]) -> None:
        self.campaign, self.space, self.cfg = campaign, space, cfg
        self.candidates, self.designs = cands, designs

    def fingerprint(self) -> str:
        """What makes rows comparable: the campaign's fingerprint and the airframe flown.

        Returns
        -------
        str
            16 hex digits; a resume refuses a folder of another fingerprint.
        """
        text = rows_fingerprint(self.campaign) + json.dumps(json_safe(dict(self.cfg.raw)), sort_keys=True,
                                                            default=str)
        return hashlib.sha256(text.encode()).hexdigest()[:16]


def prepare(campaign, space: TuneSpace, cases: int | None = None) -> SearchRun:
    """Check the campaign and the space together and design every candidate.

    Parameters
    ----------
    campaign : Campaign
        The campaign (offline tier).
    space : TuneSpace
        The space.
    cases : int, optional
        Cases per candidate instead of the space's.

    Returns
    -------
    SearchRun
        Ready to fly.

    Raises
    ------
    ConfigError
        A SIL campaign, an unknown base tuning, a value out of bounds, a
        candidate that cannot be designed (each names the file and key or the candidate).
    """
    if campaign.tier != "offline":
        raise ConfigError(f"{campaign.source}: tier: hil tune flies the offline tier, the file says "
                          f"{campaign.tier!r}")
    campaign = campaign.with_changes(cases=cases if cases is not None else space.cases)
    cfg = campaign_airframe(campaign)
    base_name = space.base_tuning or cfg.tuning_name
    if base_name not in cfg.tunings:
        raise ConfigError(f"{space.source}: base_tuning: {base_name!r} is not a tuning of {cfg.source} "
                          f"(known: {', '.join(cfg.tunings)})")
    cands = candidates(space, cfg.tunings[base_name])
    designs = {}
    for c in cands:
        try:
            designs[c.key] = build_controller(cfg, "dmpfc", c.tuning)
        except DesignError as exc:
            raise ConfigError(f"{space.source}: candidate {c.index} ({c.label}): cannot design: {exc}") from None
    return SearchRun(campaign, space, cfg, cands, designs)


def _row_format() -> str:
    """``parquet`` with pyarrow installed, else ``csv`` (as ``hil campaign`` keeps its rows)."""
    return "parquet" if importlib.util.find_spec("pyarrow") is not None else "csv"


def _nominal_path(out_dir: Path, key: str) -> Path:
    """Where a candidate's nominal case is kept."""
    return out_dir / "nominal" / f"{key}.json"


def read_nominals(out_dir: Path, cands: list[Candidate]) -> dict[str, dict[str, Any]]:
    """The nominal cases already flown, by candidate key.

    Parameters
    ----------
    out_dir : Path
        The search's folder.
    cands : list of Candidate
        The candidates.

    Returns
    -------
    dict
        Key to metrics, for the candidates whose nominal case is on disk.
    """
    out = {}
    for c in cands:
        path = _nominal_path(out_dir, c.key)
        if path.exists():
            out[c.key] = json.loads(path.read_text())
    return out


def _write_nominal(out_dir: Path, key: str, metrics: dict[str, Any]) -> None:
    """One nominal case, atomically (a temporary file, then a rename)."""
    path = _nominal_path(out_dir, key)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(json_safe(metrics)))
    tmp.rename(path)


def _todo(run: SearchRun, store: ResultStore) -> dict[str, list[int]]:
    """Per candidate the case ids still to fly."""
    done = store.done()
    return {c.key: [i for i in range(run.campaign.cases) if (i, c.key) not in done] for c in run.candidates}


def _submit(client, run: SearchRun, todo: dict[str, list[int]], nominal_todo: list[str],
            size: int) -> dict[Any, tuple[str, str]]:
    """The tasks: batches of ``size`` cases per candidate, and the missing nominal cases; future to (kind, key)."""
    raw, source, camp = dict(run.cfg.raw), run.cfg.source, run.campaign
    meta: dict[Any, tuple[str, str]] = {}
    for key in nominal_todo:   # first: short, and the table needs each of them
        f = client.submit(map_task, camp, raw, source, "dmpfc", [(0.0, 0.0)], run.designs[key], pure=False)
        meta[f] = ("nominal", key)
    for key, ids in todo.items():
        for start in range(0, len(ids), size):
            f = client.submit(offline_task, camp, raw, source, "dmpfc", ids[start:start + size], run.designs[key],
                              pure=False)
            meta[f] = ("cases", key)
    return meta


def fly(run: SearchRun, out_dir: Path, *, scheduler: str | None = None, workers: int | None = None,
        batch_size: int | None = None, processes: bool = True, progress: bool = True) -> dict[str, Any]:
    """Fly (or resume) every candidate's cases and nominal case; what is missing goes to Dask.

    Parameters
    ----------
    run : SearchRun
        The prepared search.
    out_dir : Path
        Its folder.
    scheduler : str, optional
        A Dask scheduler address; default a LocalCluster on 127.0.0.1.
    workers : int, optional
        LocalCluster worker processes; default the machine's CPUs.
    batch_size : int, optional
        Cases per task; default the candidate's cases, split so every worker has work (at most 5,000).
    processes : bool, optional
        LocalCluster workers as processes (False: threads in this process).
    progress : bool, optional
        The progress line on stderr.

    Returns
    -------
    dict
        ``rows`` (every candidate's case rows), ``nominals`` (key to metrics),
        ``store`` (the :class:`ResultStore`), ``wall_time_s``, ``workers``,
        ``rows_flown_this_run`` and ``candidates_reused`` (candidates with nothing left to fly).
    """
    store = ResultStore(out_dir, run.fingerprint(), _row_format())
    todo = _todo(run, store)
    nominals = read_nominals(out_dir, run.candidates)
    nominal_todo = [c.key for c in run.candidates if c.key not in nominals]
    reused = sum(1 for c in run.candidates if not todo[c.key] and c.key in nominals)
    total = sum(len(v) for v in todo.values()) + len(nominal_todo)
    t0 = time.perf_counter()
    n_workers = workers or 1
    if total:
        client, cluster = dask_client(scheduler, workers, processes)
        try:
            n_workers = len(client.scheduler_info().get("workers", {})) or n_workers
            if progress:
                print(f"{LABEL}: {len(run.candidates)} candidates x {run.campaign.cases} cases of "
                      f"{run.campaign.name} on {n_workers} worker(s) ({client.scheduler.address})"
                      + (f", {reused} candidates already done" if reused else ""), file=sys.stderr)
            longest = max(len(v) for v in todo.values())
            size = batch_size or max(1, min(5000, longest, math.ceil(total / n_workers)))
            meta = _submit(client, run, todo, nominal_todo, size)
            for future, rows, error in finished(client, list(meta), total, progress, LABEL):
                kind, key = meta[future]
                if error is not None:   # a lost worker: the batch stays missing (a rerun flies it)
                    print(f"\n{LABEL}: a {kind} task of {key} failed: {type(error).__name__}: {error}",
                          file=sys.stderr)
                elif kind == "nominal":
                    nominals[key] = rows[0]
                    _write_nominal(out_dir, key, rows[0])
                else:
                    for r in rows:
                        r["controller"], r["rerun"] = key, ""   # the rerun command flies the campaign's tuning
                    store.append(rows)
        finally:
            client.close()
            if cluster is not None:
                cluster.close()
    keys = {c.key for c in run.candidates}
    rows = [r for r in store.read() if r["controller"] in keys and r["case_id"] < run.campaign.cases]
    if not rows:
        raise CannotRun("no case of any candidate could be flown")
    return {"rows": rows, "nominals": nominals, "store": store, "wall_time_s": time.perf_counter() - t0,
            "workers": n_workers, "rows_flown_this_run": total, "candidates_reused": reused}
