"""The stability map: an N x N grid over (C_L_alpha, C_L_delta) of every controller, the rest nominal."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

from hil.campaign.cluster import finished
from hil.campaign.tasks import map_task

__all__ = ["stability_map", "map_range"]


def stability_map(client, campaign, cfg, n: int, designs: dict[str, Any], n_workers: int, out_dir: Path,
                   progress: bool) -> list[dict[str, Any]]:
    """The N x N map over (C_L_alpha, C_L_delta) of every controller, flown or read back from the folder.

    Its batches are sized for the map (one per worker and controller, like the
    cases), not by what a resume left to fly. It is kept in
    ``stability_map.json``: the folder holds one campaign's results (its
    fingerprint), so a resumed or repeated run reads the map of the same
    resolution back instead of flying it again.

    Parameters
    ----------
    client : dask.distributed.Client
        The campaign's client.
    campaign : Campaign
        The campaign (its controllers and the ranges of f_a and f_d).
    cfg : AirframeConfig
        The nominal airframe.
    n : int
        N: the map is N x N points per controller.
    designs : dict
        Each law's nominal design (:func:`hil.campaign.tasks.design_laws`).
    n_workers : int
        Workers, for the batches' size.
    out_dir : Path
        The campaign's folder (``stability_map.json``).
    progress : bool
        Show the progress line.

    Returns
    -------
    list of dict
        Per point and controller: f_a, f_d, the controller and its metrics.
    """
    path = out_dir / "stability_map.json"
    try:
        saved = json.loads(path.read_text())
        if saved.get("resolution") == n and saved.get("controllers") == list(campaign.controllers):
            return list(saved["points"])
    except (OSError, ValueError, AttributeError):
        pass                                      # none yet, or unreadable: fly it
    lo_a, hi_a = map_range(campaign, "lift_slope_fraction")
    lo_d, hi_d = map_range(campaign, "control_lift_slope_fraction")
    points = [(float(a), float(d)) for a in np.linspace(lo_a, hi_a, n) for d in np.linspace(lo_d, hi_d, n)]
    size = max(1, min(5000, math.ceil(len(points) / n_workers)))
    keys = [(law, s) for law in campaign.controllers for s in range(0, len(points), size)]
    futures = {client.submit(map_task, campaign, dict(cfg.raw), cfg.source, law, points[s:s + size], designs[law],
                             pure=False): (law, s) for law, s in keys}
    if progress:
        print(f"hil campaign: stability map, {n} x {n} points per controller", file=sys.stderr)
    done: dict[tuple[str, int], list[dict[str, Any]]] = {}
    for future, rows, error in finished(client, futures, len(points) * len(campaign.controllers), progress):
        if error is not None:
            raise error
        done[futures[future]] = rows
    out = [p for key in keys for p in done[key]]
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps({"resolution": n, "controllers": list(campaign.controllers), "points": out}))
    tmp.rename(path)
    return out


def map_range(campaign, key: str) -> tuple[float, float]:
    """The map's range of one fraction: its dispersion's support (3 sigma when unbounded), else +-0.4.

    Parameters
    ----------
    campaign : Campaign
        The campaign.
    key : str
        ``lift_slope_fraction`` or ``control_lift_slope_fraction``.

    Returns
    -------
    (float, float)
        Low and high, the low end at least -0.95.
    """
    dist = campaign.dispersions.get(key)
    if dist is None or dist.distribution == "fixed":
        return (-0.4, 0.4)
    lo, hi = dist.support
    if not (math.isfinite(lo) and math.isfinite(hi)):
        assert dist.mean is not None and dist.std is not None
        lo, hi = dist.mean - 3 * dist.std, dist.mean + 3 * dist.std
    return (max(lo, -0.95), hi)
