#!/usr/bin/env python3
"""Benchmark of the SIL tier of ``hil campaign``: throughput on 1 and 2 workers, and the Dask overhead.

Runs the same SIL campaign (default 8 cases of 5 s, DMPFC only, the default
campaign's draws) through ``hil campaign``'s runner on a LocalCluster of 1
and then 2 workers, and prints one table: wall time, cases per minute, the
scaling ratio, a case's own wall time (its ``hil run``: three processes in a
fresh network namespace) and the Dask overhead per case (worker time not
spent in a case: (run wall x workers - sum of case walls) / cases; the
cluster's start is not in the run wall). It also checks that both runs gave
the same rows (metrics and flight-log digests).

    tools/bench_campaign_sil.py                     8 cases of 5 s
    tools/bench_campaign_sil.py --cases 4 --duration 20 --json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print its table.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments.

    Returns
    -------
    int
        0, or 1 when the two runs' rows differ.
    """
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", type=int, default=8, help="cases (default 8)")
    p.add_argument("--duration", type=float, default=5.0, help="simulated flight per case, s (default 5)")
    p.add_argument("--campaign", default=None, help="campaign file (default the shipped one)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args(argv)

    from hil.campaign.file import load_campaign
    from hil.campaign.rows import rows_fingerprint
    from hil.campaign.runner import run_campaign
    from hil.campaign.store import ResultStore
    campaign = load_campaign(args.campaign).with_changes(cases=args.cases, tier="sil", controllers=("dmpfc",),
                                                          qualify=("dmpfc",))
    campaign = dataclasses.replace(campaign, reference=dataclasses.replace(campaign.reference,
                                                                           duration_s=args.duration))
    out: dict[str, dict] = {}
    rows_by: dict[int, list] = {}
    with tempfile.TemporaryDirectory(prefix="bench-campaign-sil-") as tmp:
        for n in (1, 2):
            summary = run_campaign(campaign, Path(tmp) / f"w{n}", workers=n, progress=False, map_resolution=0,
                                   plots=False)
            rows = ResultStore(Path(tmp) / f"w{n}" / campaign.name, rows_fingerprint(campaign), "parquet").read()
            rows_by[n] = rows
            wall = summary["wall_time_s"]
            case_wall = sum(r["wall_time_s"] for r in rows)
            out[f"{n}_workers"] = {
                "cases": len(rows), "errors": sum(r["verdict"] == "error" for r in rows), "wall_s": wall,
                "cases_per_min": 60.0 * len(rows) / wall, "case_wall_s_mean": case_wall / len(rows),
                "dask_overhead_s_per_case": (wall * n - case_wall) / len(rows)}
    same = [repr({k: v for k, v in r.items() if k not in ("wall_time_s", "worker")}) for r in rows_by[1]] == \
           [repr({k: v for k, v in r.items() if k not in ("wall_time_s", "worker")}) for r in rows_by[2]]
    out["scaling_ratio_2_over_1"] = out["2_workers"]["cases_per_min"] / out["1_workers"]["cases_per_min"]
    out["same_rows_on_1_and_2_workers"] = same
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"SIL tier, {args.cases} cases of {args.duration:g} s, DMPFC, lockstep hil run per case")
        print("| workers | wall s | cases/min | case wall s (mean) | Dask overhead s/case | errors |")
        print("|---|---|---|---|---|---|")
        for n in (1, 2):
            o = out[f"{n}_workers"]
            print(f"| {n} | {o['wall_s']:.1f} | {o['cases_per_min']:.2f} | {o['case_wall_s_mean']:.2f} | "
                  f"{o['dask_overhead_s_per_case']:.3f} | {o['errors']} |")
        print(f"scaling 2/1 workers: {out['scaling_ratio_2_over_1']:.2f}x; same rows on 1 and 2 workers: {same}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
