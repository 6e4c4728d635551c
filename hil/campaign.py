"""Monte Carlo dispersion campaigns on Dask: thousands of dispersed cases, one row per case and controller.

    hil campaign                                  the default campaign (configs/campaigns/paper_dispersions.toml)
    hil campaign FILE --cases 10000 --workers 2   a local cluster of 2 worker processes
    hil campaign FILE --scheduler tcp://HOST:8786 on a running Dask cluster
    hil campaign rerun FILE CASE_ID               one case alone, the per-case way, with its metrics
    hil campaign FILE --tier sil --cases 8        each case a lockstep hil run over the bus (hil/campaign_sil.py)
    hil campaign rerun FILE CASE_ID --tier sil    one SIL case alone, its files kept under OUT/<name>/rerun-ID/

Results go to OUT/<campaign name>/ (default out/): cases.parquet (or
cases.csv without pyarrow) with the draws, metrics, verdict, digest, wall
time and worker of every case and controller, written batch by batch as the
cases finish (parts/), so an interrupted campaign resumes with only the
missing cases; summary.json, summary.md and PNG figures (report/).

Exit status: 0 when every criterion's probability meets the campaign's
required level for every qualified controller, 1 when one does not, 2 on a
bad campaign file, 3 when the campaign could not run (no Dask, no
scheduler, every case failed).

Needs the optional extra: pip install 'dmpfc-pitch[campaign]' (Dask
distributed, pyarrow). The flight software never imports them.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import json
import logging
import math
import os
import shlex
import sys
import threading
import time
from pathlib import Path
from typing import Any

from flightsw.base.schema import ConfigError

__all__ = ["run_campaign", "offline_task", "rows_fingerprint", "main", "add_arguments"]

INSTALL_HINT = "pip install 'dmpfc-pitch[campaign]'"
EXIT_MET, EXIT_NOT_MET, EXIT_BAD_FILE, EXIT_CANNOT_RUN = 0, 1, 2, 3


class CannotRun(Exception):
    """The campaign could not run (exit 3): no Dask, no scheduler, no case flown."""


def _quantity_keys() -> list[str]:
    from hil.campaign_file import QUANTITIES
    return [q.key for q in QUANTITIES]


def rerun_command(campaign_source: str, case_id: int, tier: str = "offline") -> str:
    """The one command that reruns a case alone.

    Parameters
    ----------
    campaign_source : str
        The campaign file.
    case_id : int
        The case.
    tier : str, optional
        ``offline`` or ``sil`` (then ``--tier sil`` is added).

    Returns
    -------
    str
        ``hil campaign rerun FILE CASE_ID [--tier sil]``, shell-quoted.
    """
    command = f"hil campaign rerun {shlex.quote(str(campaign_source))} {int(case_id)}"
    return command + (" --tier sil" if tier == "sil" else "")


def _criteria_pass(metrics: dict[str, Any], criteria: dict[str, Any]) -> dict[str, bool]:
    out = {}
    for name, limit in criteria.items():
        if name == "must_be_stable":
            out[name] = bool(metrics["stable"]) == bool(limit)
        elif name == "final_error_rad_max":
            out[name] = abs(metrics["final_error_rad"]) <= limit
        else:
            value = metrics[name.removesuffix("_max")]
            out[name] = bool(math.isfinite(value) and value <= limit)
    return out


def _row(campaign, case_id: int, law: str, draw: dict[str, float], metrics: dict[str, Any] | None,
         error: str, wall_s: float, worker: str, digest: str) -> dict[str, Any]:
    from hil.campaign_offline import METRIC_KEYS
    row: dict[str, Any] = {"case_id": int(case_id), "controller": law}
    row.update({k: float(draw[k]) for k in _quantity_keys()})
    criteria = campaign.acceptance.criteria()
    if metrics is None:
        row.update({k: (False if k == "stable" else math.nan) for k in METRIC_KEYS})
        row.update({f"ok_{name}": False for name in criteria})
        row["verdict"] = "error"
    else:
        row.update({k: (bool(metrics[k]) if k == "stable" else float(metrics[k])) for k in METRIC_KEYS})
        ok = _criteria_pass(metrics, criteria)
        row.update({f"ok_{name}": v for name, v in ok.items()})
        row["verdict"] = "pass" if all(ok.values()) else "fail"
    row.update({"error": error, "digest": digest, "wall_time_s": float(wall_s), "worker": worker,
                "rerun": rerun_command(campaign.source, case_id, campaign.tier)})
    return row


def _digest(theta_column) -> str:
    # BLAKE2b-64 of the 1 kHz theta: three times faster than SHA-256 here (no SHA extensions), the
    # same definition as hil.campaign_offline.run_batch computes chunk by chunk.
    import numpy as np
    return hashlib.blake2b(np.ascontiguousarray(theta_column, dtype="<f8").tobytes(), digest_size=8).hexdigest()


def _scenario(campaign):
    from hil.offline import StepScenario
    ref = campaign.reference
    return StepScenario(size_rad=ref.size_rad, step_time_s=ref.step_time_s, duration_s=ref.duration_s)


def _airframe(campaign, raw: dict | None = None, source: str | None = None):
    from flightsw.control.airframe import airframe_from_dict, load_airframe
    cfg = airframe_from_dict(raw, source or "<memory>") if raw is not None else load_airframe(campaign.airframe_config)
    return cfg.with_tuning(campaign.tuning) if campaign.tuning else cfg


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
        The law designed on the nominal airframe (:func:`_designs`); default
        designed here.

    Returns
    -------
    list of dict
        One row per case.
    """
    from hil.campaign_file import draw_cases
    from hil.campaign_offline import run_batch
    worker = _worker_name()
    cfg = _airframe(campaign, airframe_raw, airframe_source)
    if controller is None:
        from flightsw.control.law import build_controller
        controller = build_controller(cfg, law)
    scenario = _scenario(campaign)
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
                return [_row(campaign, ids[0], law, ds[0], None, f"{type(exc).__name__}: {exc}",
                             time.perf_counter() - t0, worker, "")]
            half = len(ids) // 2
            return rows_of(ids[:half], ds[:half]) + rows_of(ids[half:], ds[half:])
        wall = (time.perf_counter() - t0) / len(ids)
        return [_row(campaign, cid, law, draw, m, "", wall, worker, out["digests"][j])
                for j, (cid, draw, m) in enumerate(zip(ids, ds, out["metrics"]))]

    return rows_of(list(case_ids), draws, _progress_reporter(len(case_ids)))


#: The Dask event topic of a running batch's progress: {"batch": its task key, "cases": cases flown, fractional}.
PROGRESS_TOPIC = "hil-campaign-progress"


def _progress_reporter(n_cases: int):
    """On a Dask worker, a callback that sends this task's progress every 2 % of its flight; else None.

    A batch is thousands of cases for a minute: without this the client's bar
    would stand still until whole batches finish.
    """
    try:
        from dask.distributed import get_worker
        worker = get_worker()
    except (ImportError, ValueError):
        return None
    key = worker.get_current_task()
    sent = [0.0]

    def report(fraction: float) -> None:
        if fraction - sent[0] >= 0.02:
            sent[0] = fraction
            worker.log_event(PROGRESS_TOPIC, {"batch": key, "cases": fraction * n_cases})
    return report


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
    from hil.campaign_file import QUANTITIES
    from hil.campaign_offline import run_batch
    cfg = _airframe(campaign, airframe_raw, airframe_source)
    base = {q.key: q.nominal for q in QUANTITIES}
    draws = []
    for f_a, f_d in points:
        d = dict(base, lift_slope_fraction=f_a, control_lift_slope_fraction=f_d)
        d["moment_slope_fraction"] = f_a if campaign.moment_follows_lift else 0.0
        draws.append(d)
    out = run_batch(cfg, law, draws, _scenario(campaign), campaign.seed, list(range(len(points))), digests=False,
                    controller=controller, progress=_progress_reporter(len(points)))
    return [dict(m, f_a=p[0], f_d=p[1], controller=law) for p, m in zip(points, out["metrics"])]


def _designs(cfg, laws) -> dict[str, Any]:
    """Each law designed once on the nominal airframe, for every task: one design whichever worker flies a case.

    A law that cannot be designed (say, a tuning of the file that has no
    realisation) is the campaign file's error.
    """
    from flightsw.base.errors import DesignError
    from flightsw.control.law import build_controller
    designs = {}
    for law in laws:
        try:
            designs[law] = build_controller(cfg, law)
        except DesignError as exc:
            raise ConfigError(f"{cfg.source}: cannot design {law}: {exc}") from None
    return designs


def _worker_name() -> str:
    try:
        from dask.distributed import get_worker
        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


def rows_fingerprint(campaign) -> str:
    """What makes two runs of a campaign comparable (everything but the number of cases).

    Parameters
    ----------
    campaign : Campaign
        The campaign.

    Returns
    -------
    str
        A short hash; a resume refuses results of another fingerprint.
    """
    d = dataclasses.asdict(campaign)
    for k in ("cases", "source", "name", "description", "qualify", "requirement", "raise_on_cases"):
        d.pop(k, None)
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=str).encode()).hexdigest()[:16]


class ResultStore:
    """The rows on disk: one Parquet (or CSV) part per finished batch, merged into cases.parquet/csv.

    Parameters
    ----------
    out_dir : Path
        OUT/<campaign name>.
    fingerprint : str
        The campaign's :func:`rows_fingerprint`.
    fmt : str
        ``parquet`` or ``csv``.
    """

    def __init__(self, out_dir: Path, fingerprint: str, fmt: str) -> None:
        self.out_dir = out_dir
        self.parts = out_dir / "parts"
        self.fmt = fmt
        self.parts.mkdir(parents=True, exist_ok=True)
        meta = out_dir / "campaign.json"
        if meta.exists():
            old = json.loads(meta.read_text()).get("fingerprint")
            if old != fingerprint:
                raise ConfigError(f"{out_dir}: holds results of another campaign (fingerprint {old}, this one "
                                  f"{fingerprint}); use another --out or remove the folder")
        meta.write_text(json.dumps({"fingerprint": fingerprint}))
        self._n = len(list(self.parts.iterdir()))

    def done(self) -> set[tuple[int, str]]:
        """(case_id, controller) of every recorded row."""
        return {(int(r["case_id"]), str(r["controller"])) for r in self.read()}

    def append(self, rows: list[dict[str, Any]]) -> None:
        """Write one part (atomically: a temporary file, then a rename).

        Parameters
        ----------
        rows : list of dict
            Rows of :func:`offline_task`.
        """
        self._n += 1
        # Unique across runs and processes, and in write order when sorted (a resume never overwrites).
        path = self.parts / f"part-{time.time_ns():020d}-{os.getpid()}-{self._n:06d}.{self.fmt}"
        tmp = path.with_suffix(".tmp")
        _write_rows(rows, tmp, self.fmt)
        tmp.rename(path)

    def read(self) -> list[dict[str, Any]]:
        """Every row of every part, the last of duplicates kept, sorted by case and controller."""
        by_key: dict[tuple[int, str], dict[str, Any]] = {}
        for f in sorted(self.parts.glob(f"*.{self.fmt}")):
            for r in _read_rows(f, self.fmt):
                by_key[(int(r["case_id"]), str(r["controller"]))] = r
        return [by_key[k] for k in sorted(by_key)]

    def merge(self, case_limit: int) -> Path:
        """Write cases.parquet / cases.csv of the cases below ``case_limit``.

        Parameters
        ----------
        case_limit : int
            The campaign's number of cases.

        Returns
        -------
        Path
            The file.
        """
        path = self.out_dir / f"cases.{self.fmt}"
        tmp = path.with_suffix(".tmp")
        _write_rows([r for r in self.read() if r["case_id"] < case_limit], tmp, self.fmt)
        tmp.rename(path)
        return path


def _write_rows(rows: list[dict[str, Any]], path: Path, fmt: str) -> None:
    if fmt == "parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq
        pq.write_table(pa.Table.from_pylist(rows), path)
        return
    import csv
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]) if rows else ["case_id"])
        writer.writeheader()
        writer.writerows(rows)


def _read_rows(path: Path, fmt: str) -> list[dict[str, Any]]:
    if fmt == "parquet":
        import pyarrow.parquet as pq
        return pq.read_table(path).to_pylist()
    import csv
    with path.open(newline="") as fh:
        rows = list(csv.DictReader(fh))
    out = []
    for r in rows:
        conv: dict[str, Any] = {}
        for k, v in r.items():
            if k in ("controller", "verdict", "error", "digest", "worker", "rerun", "flight_log_digest"):
                conv[k] = v
            elif v in ("True", "False"):
                conv[k] = v == "True"
            elif k == "case_id":
                conv[k] = int(v)
            else:
                conv[k] = float(v)
        out.append(conv)
    return out


def _client(scheduler: str | None, workers: int | None, processes: bool = True):
    try:
        from dask.distributed import Client, LocalCluster
    except ImportError as exc:
        raise CannotRun(f"needs Dask distributed ({exc.name} missing): {INSTALL_HINT}") from None
    if scheduler:
        try:
            return Client(scheduler, timeout=20), None
        except (OSError, TimeoutError) as exc:
            raise CannotRun(f"cannot reach the scheduler {scheduler}: {exc}") from None
    n = workers or os.cpu_count() or 1
    # Loopback only: nothing of the campaign listens beyond this machine (threads talk in-process: Dask
    # names an inproc address after the route to 8.8.8.8, a UDP connect that sends nothing).
    where = {"host": "127.0.0.1"} if processes else {}
    cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=processes,
                           dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR, **where)
    return Client(cluster), cluster


class _Progress:
    """The progress line: rows finished, plus the flown part of the batches still running (Dask events)."""

    def __init__(self, total: int, enabled: bool) -> None:
        self.total, self.done, self.enabled = total, 0, enabled
        self.t0 = time.perf_counter()
        self.running: dict[Any, float] = {}       # task key -> cases flown so far
        self.finished: set[Any] = set()
        self.lock = threading.Lock()
        self.render()

    def event(self, event) -> None:
        """A :data:`PROGRESS_TOPIC` event, (time, {"batch", "cases"}); runs on the client's event loop."""
        _, msg = event
        with self.lock:
            if msg["batch"] not in self.finished:
                self.running[msg["batch"]] = float(msg["cases"])
        self.render()

    def update(self, n: int, batch: Any = None) -> None:
        with self.lock:
            self.done += n
            if batch is not None:
                self.finished.add(batch)
                self.running.pop(batch, None)
        self.render()

    def render(self) -> None:
        if not self.enabled:
            return
        with self.lock:
            done = self.done + sum(self.running.values())
            elapsed = time.perf_counter() - self.t0
            rate = done / elapsed if elapsed > 0 else 0.0
            eta = (self.total - done) / rate if rate > 0 else math.inf
            width = 30
            filled = int(width * done / max(1, self.total))
            eta_text = "?" if not math.isfinite(eta) else f"{int(eta // 60)}m{int(eta % 60):02d}s"
            print(f"\rhil campaign: [{'#' * filled}{'.' * (width - filled)}] {int(done)}/{self.total} "
                  f"({rate:.1f}/s, ETA {eta_text})   ", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.enabled:
            print(file=sys.stderr)


def _finished(client, futures, total: int, progress: bool):
    """``(future, rows, error)`` for each task as it finishes, behind the progress line.

    The line counts each task's rows when it ends and, meanwhile, the cases its
    worker reports flown (:data:`PROGRESS_TOPIC`). ``error`` is the exception a
    task raised (``rows`` is then empty), so the caller decides what a lost
    batch means.
    """
    from dask.distributed import as_completed
    bar = _Progress(total, progress)
    if progress:
        client.subscribe_topic(PROGRESS_TOPIC, bar.event)
    try:
        for future in as_completed(futures):
            try:
                rows, error = future.result(), None
            except Exception as exc:  # noqa: BLE001 - handed to the caller
                rows, error = [], exc
            bar.update(len(rows), future.key)
            yield future, rows, error
    finally:
        if progress:
            client.unsubscribe_topic(PROGRESS_TOPIC)
        bar.close()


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
    """
    sil = campaign.tier == "sil"
    if sil:
        from hil.campaign_sil import check_sil_campaign
        check_sil_campaign(campaign)
    try:
        import pyarrow  # noqa: F401
        fmt = "parquet"
    except ImportError:
        fmt = "csv"
    cfg = _airframe(campaign)
    out_dir = Path(out_root) / campaign.name
    store = ResultStore(out_dir, rows_fingerprint(campaign), fmt)
    done = store.done()
    todo: dict[str, list[int]] = {law: [i for i in range(campaign.cases) if (i, law) not in done]
                                  for law in campaign.controllers}
    # Each offline law is designed once, here, and shipped with the tasks (a pickle of ~600 bytes), so every
    # worker flies the same gains whatever its numerical libraries. Designing on a thread beside the cluster's
    # start gained nothing measurable on 2 cores (the scheduler runs in this process).
    designs = _designs(cfg, () if sil else campaign.controllers)
    client, cluster = _client(scheduler, workers, processes)
    t_start = time.perf_counter()
    try:
        dashboard = getattr(client, "dashboard_link", None)
        n_workers = len(client.scheduler_info().get("workers", {})) or (workers or 1)
        if progress:
            resumed = sum(campaign.cases - len(v) for v in todo.values())
            print(f"hil campaign: {campaign.name}: {campaign.cases} cases x {len(campaign.controllers)} "
                  f"controllers on {n_workers} worker(s) ({client.scheduler.address})"
                  + (f", {resumed} rows already done" if resumed else ""), file=sys.stderr)
            import importlib.util
            bokeh = importlib.util.find_spec("bokeh") is not None
            print(f"hil campaign: dashboard {dashboard or 'none'}"
                  + ("" if bokeh else " (its pages need bokeh: pip install 'bokeh>=3.1')"), file=sys.stderr)
        # Large batches amortise numpy's per-call cost (about 180 calls per physics step); a batch's only
        # 1 kHz record is the float32 pitch rate (0.4 GB for 5,000 cases of 20 s). Measured on 2 cores:
        # 10,000 cases in batches of 5,000 took 72-76 cases per CPU second, in batches of 2,500 63.
        # So one task per worker and controller, up to 5,000 cases.
        size = batch_size or max(1, min(5000, math.ceil(max(len(v) for v in todo.values()) / n_workers)
                                        if any(todo.values()) else 1))
        raw = dict(cfg.raw)
        futures = []
        if sil:  # one task per case and controller: each is a pair of processes in its own namespace
            size = 1
            from hil.campaign_sil import sil_task
            for law, ids in todo.items():
                futures += [client.submit(sil_task, campaign, law, i, pure=False) for i in ids]
        else:
            for law, ids in todo.items():
                for start in range(0, len(ids), size):
                    futures.append(client.submit(offline_task, campaign, raw, cfg.source, law,
                                                 ids[start:start + size], designs[law], pure=False))
        total = sum(len(v) for v in todo.values())
        for _, rows, error in _finished(client, futures, total, progress):
            if error is not None:  # a lost worker: the batch stays missing (resume reruns it)
                print(f"\nhil campaign: a batch failed on its worker: {type(error).__name__}: {error}",
                      file=sys.stderr)
                continue
            store.append(rows)
        run_wall = time.perf_counter() - t_start
        stability_map = []
        if map_resolution > 1 and not sil:  # the map is the offline model's (hil campaign FILE --tier offline)
            stability_map = _stability_map(client, campaign, cfg, map_resolution, designs, n_workers, out_dir,
                                           progress)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    rows = [r for r in store.read() if r["case_id"] < campaign.cases]
    if not any(r["verdict"] != "error" for r in rows):
        raise CannotRun("no case could be flown")
    cases_path = store.merge(campaign.cases)
    from hil.campaign_report import write_report
    summary = write_report(campaign, rows, out_dir, stability_map, worst=worst, plots=plots)
    summary.update({"cases_file": str(cases_path), "wall_time_s": run_wall, "workers": n_workers,
                    "batch_size": size, "rows_flown_this_run": total})
    (out_dir / "summary.json").write_text(json.dumps(_json_safe(summary), indent=1))
    return summary


def _stability_map(client, campaign, cfg, n: int, designs: dict[str, Any], n_workers: int, out_dir: Path,
                   progress: bool) -> list[dict[str, Any]]:
    """The N x N map over (C_L_alpha, C_L_delta) of every controller, flown or read back from the folder.

    Its batches are sized for the map (one per worker and controller, like the
    cases), not by what a resume left to fly. It is kept in
    ``stability_map.json``: the folder holds one campaign's results (its
    fingerprint), so a resumed or repeated run reads the map of the same
    resolution back instead of flying it again.
    """
    import numpy as np
    path = out_dir / "stability_map.json"
    try:
        saved = json.loads(path.read_text())
        if saved.get("resolution") == n and saved.get("controllers") == list(campaign.controllers):
            return list(saved["points"])
    except (OSError, ValueError, AttributeError):
        pass                                      # none yet, or unreadable: fly it
    lo_a, hi_a = _range(campaign, "lift_slope_fraction")
    lo_d, hi_d = _range(campaign, "control_lift_slope_fraction")
    points = [(float(a), float(d)) for a in np.linspace(lo_a, hi_a, n) for d in np.linspace(lo_d, hi_d, n)]
    size = max(1, min(5000, math.ceil(len(points) / n_workers)))
    keys = [(law, s) for law in campaign.controllers for s in range(0, len(points), size)]
    futures = {client.submit(map_task, campaign, dict(cfg.raw), cfg.source, law, points[s:s + size], designs[law],
                             pure=False): (law, s) for law, s in keys}
    if progress:
        print(f"hil campaign: stability map, {n} x {n} points per controller", file=sys.stderr)
    done: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for future, rows, error in _finished(client, futures, len(points) * len(campaign.controllers), progress):
        if error is not None:
            raise error
        done[futures[future]] = rows
    out = [p for key in keys for p in done[key]]
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"resolution": n, "controllers": list(campaign.controllers), "points": out}))
    tmp.rename(path)
    return out


def _range(campaign, key: str) -> tuple[float, float]:
    dist = campaign.dispersions.get(key)
    if dist is None or dist.distribution == "fixed":
        return (-0.4, 0.4)
    lo, hi = dist.support
    if not (math.isfinite(lo) and math.isfinite(hi)):
        assert dist.mean is not None and dist.std is not None
        lo, hi = dist.mean - 3 * dist.std, dist.mean + 3 * dist.std
    return (max(lo, -0.95), hi)


def _json_safe(value: Any) -> Any:
    from hil.metrics import json_safe
    return json_safe(value)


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
    from hil.campaign_file import draw_case
    from hil.campaign_offline import run_case
    if not 0 <= case_id < campaign.cases:
        raise ConfigError(f"case {case_id} is not in 0..{campaign.cases - 1}")
    if campaign.tier == "sil":
        from hil.campaign_sil import check_sil_campaign, sil_task
        check_sil_campaign(campaign)
        keep = Path(out_root if out_root is not None else "out") / campaign.name / f"rerun-{case_id}"
        rows = [sil_task(campaign, law, case_id, keep_dir=str(keep))[0] for law in campaign.controllers]
        return {"case_id": case_id, "draw": draw_case(campaign, case_id), "rows": rows, "files": str(keep)}
    if case_id in campaign.raise_on_cases:
        raise RuntimeError(f"case {case_id} raises on purpose ([debug].raise_on_cases)")
    cfg = _airframe(campaign)
    draw = draw_case(campaign, case_id)
    rows = []
    for law in campaign.controllers:
        t0 = time.perf_counter()
        tr, m = run_case(cfg, law, draw, _scenario(campaign), campaign.seed, case_id)
        rows.append(_row(campaign, case_id, law, draw, m, "", time.perf_counter() - t0, "local", _digest(tr.theta)))
    return {"case_id": case_id, "draw": draw, "rows": rows}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("target", nargs="*", metavar="FILE | rerun FILE CASE_ID",
                   help="the campaign file (default: configs/campaigns/paper_dispersions.toml), "
                        "or 'rerun FILE CASE_ID' for one case alone")
    p.add_argument("--tier", choices=("offline", "sil"), help="override the file's tier")
    p.add_argument("--cases", type=int, metavar="N", help="override the file's number of cases")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes (default: CPUs)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--out", metavar="DIR", default="out", help="results under DIR/<campaign name>/ (default out)")
    p.add_argument("--batch-size", type=int, metavar="N", help="cases per task (default: automatic, <= 5000)")
    p.add_argument("--map", type=int, default=41, metavar="N",
                   help="N x N stability map over (C_L_alpha, C_L_delta) (default 41; 0: none)")
    p.add_argument("--worst", type=int, default=10, metavar="N", help="rows of the worst-cases table (default 10)")
    p.add_argument("--no-plots", action="store_true", help="no PNG figures")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def main(args: argparse.Namespace) -> int:
    from hil.campaign_file import load_campaign
    target = list(args.target)
    rerun = bool(target) and target[0] == "rerun"
    try:
        if rerun:
            if len(target) != 3:
                raise ConfigError("usage: hil campaign rerun FILE CASE_ID")
            try:
                case_id = int(target[2])
            except ValueError:
                raise ConfigError(f"CASE_ID must be an integer, got {target[2]!r}") from None
            campaign = load_campaign(target[1])
        else:
            if len(target) > 1:
                raise ConfigError("give one campaign file (or: rerun FILE CASE_ID)")
            campaign = load_campaign(target[0] if target else None)
        if args.cases is not None:
            campaign = campaign.with_changes(cases=args.cases)
        if args.tier:
            campaign = campaign.with_changes(tier=args.tier)
        if args.workers is not None and args.workers < 1:
            raise ConfigError("--workers must be >= 1")
    except ConfigError as exc:
        print(f"hil campaign: {exc}", file=sys.stderr)
        return EXIT_BAD_FILE
    if rerun:
        try:
            result = rerun_case(campaign, case_id, Path(args.out))
        except ConfigError as exc:
            print(f"hil campaign: {exc}", file=sys.stderr)
            return EXIT_BAD_FILE
        except Exception as exc:  # noqa: BLE001 - the case's own failure, reported as the campaign row says
            print(f"hil campaign: case {case_id} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
            return EXIT_CANNOT_RUN
        if args.json:
            print(json.dumps(_json_safe(result), indent=1))
        else:
            print(f"case {case_id} of {campaign.name}: " + ", ".join(f"{k}={v:.4g}" for k, v in result["draw"].items()))
            for row in result["rows"]:
                print(f"  {row['controller']:12s} {row['verdict']:5s} settling {row['settling_time_s']:.3g} s, "
                      f"overshoot {row['overshoot_pct']:.3g} %, vibration {row['vibration_index']:.3g}, "
                      f"stable {row['stable']}, digest {row['digest']}"
                      + (f", flight log {row['flight_log_digest']}" if "flight_log_digest" in row else "")
                      + (f"\n    error: {row['error']}" if row["error"] else ""))
            if "files" in result:
                print(f"  files: {result['files']}")
        if any(r["verdict"] == "error" for r in result["rows"]):
            return EXIT_CANNOT_RUN
        return EXIT_MET if all(r["verdict"] == "pass" for r in result["rows"]) else EXIT_NOT_MET
    try:
        summary = run_campaign(campaign, Path(args.out), scheduler=args.scheduler, workers=args.workers,
                               batch_size=args.batch_size, progress=not args.no_progress,
                               map_resolution=args.map, worst=args.worst, plots=not args.no_plots)
    except ConfigError as exc:
        print(f"hil campaign: {exc}", file=sys.stderr)
        return EXIT_BAD_FILE
    except CannotRun as exc:
        print(f"hil campaign: {exc}", file=sys.stderr)
        return EXIT_CANNOT_RUN
    if args.json:
        print(json.dumps(_json_safe(summary), indent=1))
    else:
        print((Path(args.out) / campaign.name / "summary.md").read_text())
    return summary["exit_status"]
