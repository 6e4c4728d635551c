"""``hil``: the simulator side. Subcommands:

* ``study``  the paper's simulation study, offline, in-process (no bus);
* ``sim``    the simulator process: gyro and fin-servo nodes on a CAN bus;
* ``run``    a scenario end to end: ``hil sim`` and ``flightsw run`` as two
  processes on one bus, recorded, scored and plotted;
* ``inject`` a faulty node on that bus (babble, masquerade, replay);
* ``faults`` the fault scenarios and sweeps, one report;
* ``campaign`` a Monte Carlo dispersion campaign (offline tier) on Dask.
* ``tune``   the robust-design search of the DMPFC tuning on a campaign's draws.
* ``timing`` timing qualification on this machine, judged against its own floor.
"""

from __future__ import annotations

import argparse
import importlib
import sys

#: (subcommand, module, help). Each module has add_arguments(parser) and main(args) -> int.
SUBCOMMANDS = (
    ("study", "hil.study", "the paper's simulation study offline (Fig. 3-7, the +-40 %% grid)"),
    ("sim", "hil.sim.cli", "the simulator process: gyro and fin servos on the bus"),
    ("run", "hil.orchestrator", "run a scenario: simulator + flight software over the bus"),
    ("inject", "hil.inject", "a faulty node on the bus: babble, masquerade or replay on the gyro's frame"),
    ("faults", "hil.faults", "fly the fault scenarios (and intensity sweeps) and write one report"),
    ("campaign", "hil.campaign.cli", "a Monte Carlo dispersion campaign on Dask: thousands of cases, P(criterion)"),
    ("tune", "hil.tune.cli", "robust-design search of the DMPFC tuning on a campaign's draws, the Pareto front"),
    ("timing", "hil.timing.cli", "timing qualification against this machine's own floor (CI, the target)"),
)


def _command_in(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is not an option), if any."""
    return next((a for a in argv if not a.startswith("-")), None)


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The ``hil`` argument parser.

    Parameters
    ----------
    only : str, optional
        Import and build the options of this subcommand only (the others get their
        one-line help): ``hil sim``, started by ``hil run`` and ``hil timing``, must
        not pay for ``hil study``'s python-control (about 2 s of imports).

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(
        prog="hil", description="Simulation and hardware-in-the-loop tools for the DMPFC pitch loop.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module_name, help_text in SUBCOMMANDS:
        if only is not None and name != only:
            sub.add_parser(name, help=help_text)
            continue
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise
            continue
        p = sub.add_parser(name, help=help_text, description=(module.__doc__ or help_text).strip(),
                           formatter_class=argparse.RawDescriptionHelpFormatter)
        module.add_arguments(p)
        p.set_defaults(func=module.main)
    return parser


def main(argv: list[str] | None = None) -> int:
    """``hil``: parse the arguments, run the subcommand.

    Parameters
    ----------
    argv : list of str, optional
        Default ``sys.argv[1:]``.

    Returns
    -------
    int
        The subcommand's exit status.
    """
    argv = sys.argv[1:] if argv is None else argv
    command = _command_in(argv)
    names = {name for name, _, _ in SUBCOMMANDS}
    # No subcommand (``hil --help``, a typo): the one-line helps only, no module imported.
    args = build_parser(command if command in names else "").parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
