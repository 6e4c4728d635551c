"""The campaign's Dask side: the client and its cluster, the workers' progress, a worker's name.

Dask distributed is an optional extra: it is imported where it is used, and
its absence is :class:`~hil.campaign.errors.CannotRun` with the hint to install it.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import threading
import time
from typing import Any

from hil.campaign.errors import CannotRun

__all__ = ["INSTALL_HINT", "PROGRESS_TOPIC", "dask_client", "Progress", "finished", "progress_reporter",
           "worker_name"]

INSTALL_HINT = "pip install 'dmpfc-pitch[campaign]'"


def dask_client(scheduler: str | None, workers: int | None, processes: bool = True):
    """A Dask client: of a running scheduler, or of a LocalCluster on this machine's loopback.

    Parameters
    ----------
    scheduler : str or None
        A scheduler address (``tcp://HOST:8786``); None for a LocalCluster.
    workers : int or None
        LocalCluster workers; default the machine's CPUs.
    processes : bool, optional
        LocalCluster workers as processes (False: threads in this process).

    Returns
    -------
    client : dask.distributed.Client
    cluster : dask.distributed.LocalCluster or None
        The cluster to close after the client (None for a running scheduler).
    """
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


#: The Dask event topic of a running batch's progress: {"batch": its task key, "cases": cases flown, fractional}.
PROGRESS_TOPIC = "hil-campaign-progress"


def progress_reporter(n_cases: int):
    """On a Dask worker, a callback that sends this task's progress every 2 % of its flight; else None.

    A batch is thousands of cases for a minute: without this the client's bar
    would stand still until whole batches finish.

    Parameters
    ----------
    n_cases : int
        Cases of the running task.

    Returns
    -------
    callable or None
        ``report(fraction_flown)``, or None off a Dask worker.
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


def worker_name() -> str:
    """Where this runs: the Dask worker's address, or ``local-PID`` off a worker.

    Returns
    -------
    str
        The name a row's ``worker`` holds.
    """
    try:
        from dask.distributed import get_worker
        return str(get_worker().address)
    except (ImportError, ValueError):
        return f"local-{os.getpid()}"


class Progress:
    """The progress line: rows finished, plus the flown part of the batches still running (Dask events).

    Parameters
    ----------
    total : int
        Rows to fly.
    enabled : bool
        Print the line on stderr (False: count silently).
    label : str, optional
        The command the line names (``hil tune`` shares it).
    """

    def __init__(self, total: int, enabled: bool, label: str = "hil campaign") -> None:
        self.total, self.done, self.enabled, self.label = total, 0, enabled, label
        self.t0 = time.perf_counter()
        self.running: dict[Any, float] = {}       # task key -> cases flown so far
        self.finished: set[Any] = set()
        self.lock = threading.Lock()
        self.render()

    def event(self, event) -> None:
        """Take a :data:`PROGRESS_TOPIC` event, (time, {"batch", "cases"}); runs on the client's event loop.

        Parameters
        ----------
        event : tuple
            Dask's (time, message) pair.
        """
        _, msg = event
        with self.lock:
            if msg["batch"] not in self.finished:
                self.running[msg["batch"]] = float(msg["cases"])
        self.render()

    def update(self, n: int, batch: Any = None) -> None:
        """Count ``n`` rows finished, and the batch they ended, if any.

        Parameters
        ----------
        n : int
            Rows finished.
        batch : object, optional
            The finished task's key (its running count is dropped).
        """
        with self.lock:
            self.done += n
            if batch is not None:
                self.finished.add(batch)
                self.running.pop(batch, None)
        self.render()

    def render(self) -> None:
        """Print the line (done, rate, ETA) over the previous one."""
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
            print(f"\r{self.label}: [{'#' * filled}{'.' * (width - filled)}] {int(done)}/{self.total} "
                  f"({rate:.1f}/s, ETA {eta_text})   ", end="", file=sys.stderr, flush=True)

    def close(self) -> None:
        """End the line."""
        if self.enabled:
            print(file=sys.stderr)


def finished(client, futures, total: int, progress: bool, label: str = "hil campaign"):
    """``(future, rows, error)`` for each task as it finishes, behind the progress line.

    The line counts each task's rows when it ends and, meanwhile, the cases its
    worker reports flown (:data:`PROGRESS_TOPIC`). ``error`` is the exception a
    task raised (``rows`` is then empty), so the caller decides what a lost
    batch means.

    Parameters
    ----------
    client : dask.distributed.Client
        The client the futures belong to.
    futures : iterable of Future
        The tasks.
    total : int
        Rows they fly, for the line.
    progress : bool
        Show the line.
    label : str, optional
        The command the line names.

    Yields
    ------
    tuple
        (future, rows, error).
    """
    from dask.distributed import as_completed
    bar = Progress(total, progress, label)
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
