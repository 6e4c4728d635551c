"""Monte Carlo dispersion campaigns on Dask: thousands of dispersed cases, one row per case and controller.

    hil campaign                                  the default campaign (configs/campaigns/paper_dispersions.toml)
    hil campaign FILE --cases 10000 --workers 2   a local cluster of 2 worker processes
    hil campaign FILE --scheduler tcp://HOST:8786 on a running Dask cluster
    hil campaign rerun FILE CASE_ID               one case alone, the per-case way, with its metrics
    hil campaign FILE --tier sil --cases 8        each case a lockstep hil run over the bus (hil/campaign/sil.py)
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
import json
import sys
from pathlib import Path

from flightsw.base.errors import EXIT_CANNOT_START, EXIT_CHECK_FAILED, EXIT_OK, ConfigError
from hil.campaign.errors import CannotRun
from hil.campaign.file import load_campaign
from hil.campaign.runner import rerun_case, run_campaign
from hil.metrics import json_safe

__all__ = ["add_arguments", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hil campaign``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    """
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
    """``hil campaign``: run (or resume) a campaign, or rerun one case of it.

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_arguments`.

    Returns
    -------
    int
        The exit status: ``EXIT_OK`` (0) when every qualified controller meets
        the requirement, ``EXIT_CHECK_FAILED`` (1) when one does not,
        ``EXIT_BAD_INPUT`` (2) on a bad campaign file, ``EXIT_CANNOT_START``
        (3) when it could not run (:mod:`flightsw.base.errors`).
    """
    target = list(args.target)
    rerun = bool(target) and target[0] == "rerun"
    try:
        campaign, case_id = _campaign_of(args, target, rerun)
    except ConfigError as exc:
        print(f"hil campaign: {exc}", file=sys.stderr)
        return exc.exit_status
    if rerun:
        return _rerun(args, campaign, case_id)
    try:
        summary = run_campaign(campaign, Path(args.out), scheduler=args.scheduler, workers=args.workers,
                               batch_size=args.batch_size, progress=not args.no_progress,
                               map_resolution=args.map, worst=args.worst, plots=not args.no_plots)
    except (ConfigError, CannotRun) as exc:
        print(f"hil campaign: {exc}", file=sys.stderr)
        return exc.exit_status
    if args.json:
        print(json.dumps(json_safe(summary), indent=1))
    else:
        print((Path(args.out) / campaign.name / "summary.md").read_text())
    return summary["exit_status"]


def _campaign_of(args: argparse.Namespace, target: list[str], rerun: bool):
    """The campaign file the command line names, its overrides applied, and the case to rerun (or None)."""
    case_id = None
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
    return campaign, case_id


def _rerun(args: argparse.Namespace, campaign, case_id: int) -> int:
    """``hil campaign rerun FILE CASE_ID``: the case alone, printed; its exit status."""
    try:
        result = rerun_case(campaign, case_id, Path(args.out))
    except ConfigError as exc:
        print(f"hil campaign: {exc}", file=sys.stderr)
        return exc.exit_status
    except Exception as exc:  # noqa: BLE001 - the case's own failure, reported as the campaign row says
        print(f"hil campaign: case {case_id} failed: {type(exc).__name__}: {exc}", file=sys.stderr)
        return EXIT_CANNOT_START
    if args.json:
        print(json.dumps(json_safe(result), indent=1))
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
        return EXIT_CANNOT_START
    return EXIT_OK if all(r["verdict"] == "pass" for r in result["rows"]) else EXIT_CHECK_FAILED
