#!/usr/bin/env python3
"""Benchmark of the offline tier of ``hil campaign`` against the per-case ``hil study`` path.

Runs a campaign of N cases (default 10,000 cases of 20 s at the 1 kHz physics
step, one controller) through ``hil campaign``'s runner (Dask LocalCluster,
Parquet parts, no report figures), then flies a few of the same draws the
per-case way (``sim.plant.Plant`` + ``hil.offline.run_closed_loop``, the loop
of ``hil study``) in this process, and prints one table: wall time, cases per
second, cases per second per core, the CPU seconds the workers used (so a run
on a shared machine can be told from a slow one) and the ratio to the
per-case path per core, with the load average before and after.

    tools/bench_campaign.py                         10,000 cases, 2 workers
    tools/bench_campaign.py --cases 2000 --json
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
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
        0.
    """
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--campaign", help="campaign file (default: the shipped paper_dispersions.toml)")
    p.add_argument("--cases", type=int, default=10_000)
    p.add_argument("--duration", type=float, default=20.0, help="simulated seconds per case (default 20)")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--batch-size", type=int, help="cases per task (default: the runner's automatic size)")
    p.add_argument("--controller", default="dmpfc")
    p.add_argument("--per-case", type=int, default=4, help="cases flown the per-case way (default 4)")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)

    from hil.campaign.file import draw_case, load_campaign
    from hil.campaign.offline import run_case
    from hil.campaign.runner import run_campaign
    from hil.campaign.tasks import campaign_airframe, campaign_scenario

    c = load_campaign(args.campaign)
    c = c.with_changes(cases=args.cases, controllers=(args.controller,), qualify=(args.controller,),
                       reference=type(c.reference)(c.reference.size_rad, c.reference.step_time_s, args.duration))
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp:
        # The workers are children (nannies) and grandchildren of this process: their CPU time shows in
        # RUSAGE_CHILDREN once the cluster is closed.
        ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        summary = run_campaign(c, Path(tmp), workers=args.workers, batch_size=args.batch_size, progress=True,
                               map_resolution=0, plots=False, worst=0)
        wall = time.perf_counter() - t0
        ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    load_after = os.getloadavg()
    worker_cpu_s = (ru1.ru_utime + ru1.ru_stime) - (ru0.ru_utime + ru0.ru_stime)
    cfg = campaign_airframe(c)
    scenario = campaign_scenario(c)  # a hil.offline.StepScenario
    run_case(cfg, args.controller, draw_case(c, 0), scenario, c.seed, 0)  # warm up (design, imports)
    t1, c1 = time.perf_counter(), time.process_time()
    for i in range(args.per_case):
        run_case(cfg, args.controller, draw_case(c, i), scenario, c.seed, i)
    per_case_s = (time.perf_counter() - t1) / max(1, args.per_case)
    per_case_cpu_s = (time.process_time() - c1) / max(1, args.per_case)
    batch_rate = args.cases / wall
    result = {"cases": args.cases, "duration_s": args.duration, "physics_step_s": cfg.simulation.physics_step_s,
              "workers": args.workers, "batch_size": summary.get("batch_size", args.batch_size),
              "controller": args.controller, "load_average_before": load_before, "load_average_after": load_after,
              "offline_worker_cpu_s": worker_cpu_s,
              "offline_cases_per_cpu_s": args.cases / worker_cpu_s if worker_cpu_s > 0 else None,
              "per_case_cpu_s": per_case_cpu_s,
              "offline_wall_s": wall, "offline_cases_per_s": batch_rate,
              "offline_cases_per_s_per_core": batch_rate / args.workers,
              "per_case_s": per_case_s, "per_case_cases_per_s_per_core": 1.0 / per_case_s,
              "ratio_per_core": (batch_rate / args.workers) * per_case_s,
              "campaign_run_wall_s": summary["wall_time_s"]}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    cpu_rate = f"{args.cases / worker_cpu_s:.1f}" if worker_cpu_s > 0 else "n/a"
    print(f"{'path':34s}{'cases':>8s}{'wall s':>10s}{'cases/s':>10s}{'cases/s/core':>14s}{'CPU s':>10s}"
          f"{'cases/CPU s':>13s}")
    print(f"{'offline tier (hil campaign, Dask)':34s}{args.cases:>8d}{wall:>10.1f}{batch_rate:>10.1f}"
          f"{batch_rate / args.workers:>14.1f}{worker_cpu_s:>10.1f}{cpu_rate:>13s}")
    print(f"{'per case (hil study loop)':34s}{args.per_case:>8d}{per_case_s * args.per_case:>10.1f}"
          f"{1 / per_case_s:>10.2f}{1 / per_case_s:>14.2f}{per_case_cpu_s * args.per_case:>10.1f}"
          f"{1 / per_case_cpu_s:>13.2f}")
    print(f"ratio per core: {result['ratio_per_core']:.0f}x; {args.cases} cases of {args.duration:g} s at "
          f"{1 / cfg.simulation.physics_step_s:.0f} Hz physics on {args.workers} workers in {wall:.1f} s "
          f"(batch {result['batch_size']}); load average (1, 5, 15 min) before "
          + ", ".join(f"{v:.2f}" for v in load_before) + ", after " + ", ".join(f"{v:.2f}" for v in load_after))
    return 0


if __name__ == "__main__":
    sys.exit(main())
