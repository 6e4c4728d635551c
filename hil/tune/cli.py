"""Robust-design search of the DMPFC tuning on a campaign's draws.

    hil tune                                         the shipped space on the default campaign
    hil tune configs/campaigns/paper_dispersions.toml --space configs/campaigns/tune_space.toml --workers 2
    hil tune CAMPAIGN --space SPACE.toml --cases 500 quick look: 500 draws per candidate
    hil tune CAMPAIGN --space SPACE.toml --scheduler tcp://HOST:8786   on a running Dask cluster
    hil tune CAMPAIGN --space SPACE.toml --name robust --out out/tune/mine

Every candidate tuning of the space file (schema "tune/1": hil/tune/space.py,
docs/guide/campaigns.md) flies the SAME draws of the campaign (its seed,
cases 0 .. N-1) on the offline tier with the campaign's own tasks, and its
nominal case (no dispersion). Per candidate: P(all criteria) with its 95 %
Clopper-Pearson interval, each criterion's P, the nominal settling,
overshoot and vibration; the Pareto front of (nominal settling, P(all) lower
bound). The chosen candidate (the best P(all) lower bound among those meeting
the nominal requirement; if none does, the best overall, said so) is written
as a [dmpfc.tunings.NAME] table to paste into the airframe config.

Outputs in --out (default out/tune/<campaign name>): candidates.csv,
summary.md, front.png, tuning.toml, tune.json, the case rows. Rerunning with
the same campaign reuses every row already flown (a fingerprint as hil
campaign's), so an interrupted search resumes.

Exit status: 0 when a candidate meets both the campaign's requirement
(P(all) judged as its [requirement] says) and the nominal one, 1 when none
does, 2 on a bad campaign or space file or option, 3 when the search could
not run (no Dask, no scheduler, no case flown).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from flightsw.base.errors import ConfigError
from hil.campaign.errors import CannotRun
from hil.campaign.file import load_campaign
from hil.metrics import json_safe
from hil.tune.runner import default_out, run_tune
from hil.tune.space import load_space

__all__ = ["add_arguments", "main"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The options of ``hil tune``.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The subcommand's parser.
    """
    p.add_argument("campaign", nargs="?", metavar="CAMPAIGN",
                   help="the campaign file (default: configs/campaigns/paper_dispersions.toml)")
    p.add_argument("--space", metavar="SPACE.toml",
                   help="the search space, schema tune/1 (default: configs/campaigns/tune_space.toml)")
    p.add_argument("--cases", type=int, metavar="N", help="cases per candidate instead of the space file's")
    p.add_argument("--name", default="robust", metavar="NAME",
                   help="the chosen tuning's table in tuning.toml, [dmpfc.tunings.NAME] (default robust)")
    p.add_argument("--workers", type=int, metavar="N", help="LocalCluster worker processes (default: CPUs)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="a Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--out", metavar="DIR", help="the output folder (default out/tune/<campaign name>)")
    p.add_argument("--batch-size", type=int, metavar="N", help="cases per task (default: automatic, <= 5000)")
    p.add_argument("--no-plots", action="store_true", help="no front.png")
    p.add_argument("--no-progress", action="store_true", help="no progress line on stderr")
    p.add_argument("--json", action="store_true", help="print the summary as one JSON object")


def _check_options(args: argparse.Namespace) -> None:
    """The options' own bounds (a ConfigError, exit 2)."""
    for opt, value in (("--cases", args.cases), ("--workers", args.workers), ("--batch-size", args.batch_size)):
        if value is not None and value < 1:
            raise ConfigError(f"{opt} must be >= 1, got {value}")
    if not args.name.replace("_", "").replace("-", "").isalnum():
        raise ConfigError(f"--name {args.name!r}: a TOML bare key (letters, digits, _ and -)")


def main(args: argparse.Namespace) -> int:
    """``hil tune``: run (or resume) the search, print its summary.

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_arguments`.

    Returns
    -------
    int
        ``EXIT_OK`` (0) when a candidate meets both requirements,
        ``EXIT_CHECK_FAILED`` (1) when none does, ``EXIT_BAD_INPUT`` (2) on a
        bad file or option, ``EXIT_CANNOT_START`` (3) when it could not run
        (:mod:`flightsw.base.errors`).
    """
    try:
        _check_options(args)
        campaign = load_campaign(args.campaign)
        space = load_space(args.space)
        out = Path(args.out) if args.out else default_out(campaign)
        summary = run_tune(campaign, space, out, cases=args.cases, name=args.name, scheduler=args.scheduler,
                           workers=args.workers, batch_size=args.batch_size, progress=not args.no_progress,
                           plots=not args.no_plots)
    except (ConfigError, CannotRun) as exc:
        print(f"hil tune: {exc}", file=sys.stderr)
        return exc.exit_status
    if args.json:
        print(json.dumps(json_safe(summary), indent=1))
    else:
        print((out / "summary.md").read_text())
    return summary["exit_status"]
