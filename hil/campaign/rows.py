"""One result row per case and controller: the draw, the metrics, the verdict, the digest, how to rerun it."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import shlex
from typing import Any

import numpy as np

from hil.campaign.batch_metrics import METRIC_KEYS
from hil.campaign.file import QUANTITIES

__all__ = ["rerun_command", "criteria_pass", "case_row", "theta_digest", "rows_fingerprint"]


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


def criteria_pass(metrics: dict[str, Any], criteria: dict[str, Any]) -> dict[str, bool]:
    """Which acceptance criteria a case's metrics meet.

    Parameters
    ----------
    metrics : dict
        The case's metrics (:data:`hil.campaign.batch_metrics.METRIC_KEYS`).
    criteria : dict
        Criterion name to limit (:meth:`hil.campaign.file.AcceptanceCriteria.criteria`).

    Returns
    -------
    dict
        Criterion name to met (a non-finite metric meets no maximum).
    """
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


def case_row(campaign, case_id: int, law: str, draw: dict[str, float], metrics: dict[str, Any] | None,
             error: str, wall_s: float, worker: str, digest: str) -> dict[str, Any]:
    """The row of one case and controller, as cases.parquet holds it.

    Parameters
    ----------
    campaign : Campaign
        The campaign (its criteria, source and tier).
    case_id : int
        The case.
    law : str
        The controller.
    draw : dict
        The case's draw.
    metrics : dict or None
        Its metrics; None when the case failed (``error`` says why).
    error : str
        The failure, or ''.
    wall_s : float
        Wall time the case took, s.
    worker : str
        Where it ran.
    digest : str
        BLAKE2b-64 of its 1 kHz theta (:func:`theta_digest`), or ''.

    Returns
    -------
    dict
        The draw, the metrics, ``ok_<criterion>``, ``verdict`` (pass, fail or
        error), ``error``, ``digest``, ``wall_time_s``, ``worker`` and ``rerun``.
    """
    row: dict[str, Any] = {"case_id": int(case_id), "controller": law}
    row.update({q.key: float(draw[q.key]) for q in QUANTITIES})
    criteria = campaign.acceptance.criteria()
    if metrics is None:
        row.update({k: (False if k == "stable" else math.nan) for k in METRIC_KEYS})
        row.update({f"ok_{name}": False for name in criteria})
        row["verdict"] = "error"
    else:
        row.update({k: (bool(metrics[k]) if k == "stable" else float(metrics[k])) for k in METRIC_KEYS})
        ok = criteria_pass(metrics, criteria)
        row.update({f"ok_{name}": v for name, v in ok.items()})
        row["verdict"] = "pass" if all(ok.values()) else "fail"
    row.update({"error": error, "digest": digest, "wall_time_s": float(wall_s), "worker": worker,
                "rerun": rerun_command(campaign.source, case_id, campaign.tier)})
    return row


def theta_digest(theta_column) -> str:
    """A case's digest: BLAKE2b-64 of its 1 kHz theta as little-endian float64.

    Three times faster than SHA-256 here (no SHA extensions); the offline
    tier computes the same definition chunk by chunk
    (:class:`hil.campaign.batch_metrics.ChunkedMetrics`).

    Parameters
    ----------
    theta_column : array_like
        The pitch angle at every physics step, rad.

    Returns
    -------
    str
        16 hex digits.
    """
    return hashlib.blake2b(np.ascontiguousarray(theta_column, dtype="<f8").tobytes(), digest_size=8).hexdigest()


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
