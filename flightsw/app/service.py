"""``flightsw service``: the systemd unit that supervises ``flightsw run``.

The unit ships as package data (flightsw/configs/deploy/dmpfc-pitch.service)
with two placeholders: ``@PREFIX@``, the venv ``flightsw`` is installed in
(default this one, ``sys.prefix``), and ``@CONFIG@``, the flight config.
``print`` writes it to stdout, ``install`` into the unit directory and says
what to run next.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from flightsw.base.errors import EXIT_BAD_INPUT, EXIT_CANNOT_START
from flightsw.configs import CONFIG_DIR

#: The unit's name, and its template in the package.
UNIT_NAME = "dmpfc-pitch.service"
UNIT_TEMPLATE = CONFIG_DIR / "deploy" / UNIT_NAME
#: Where ``install`` writes it, and the flight config it runs, unless told otherwise.
DEFAULT_UNIT_DIR = "/etc/systemd/system"
DEFAULT_CONFIG = "/etc/dmpfc-pitch/flight.toml"


def render_unit(prefix: str, config: str) -> str:
    """The unit text for a venv and a flight config.

    Parameters
    ----------
    prefix : str
        The venv (``ExecStart`` runs ``PREFIX/bin/flightsw``); absolute.
    config : str
        The flight config ``--config``; absolute.

    Returns
    -------
    str
        The unit file's text.

    Raises
    ------
    ValueError
        A relative path, or one with whitespace (systemd would split it).
    """
    for label, path in (("--prefix", prefix), ("--config", config)):
        if not path.startswith("/") or any(c.isspace() for c in path):
            raise ValueError(f"{label} must be an absolute path without spaces, got {path!r}")
    text = UNIT_TEMPLATE.read_text()
    return text.replace("@PREFIX@", prefix.rstrip("/") or "/").replace("@CONFIG@", config)


def add_service_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``flightsw service``'s actions and options to a parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``service`` subcommand's parser.
    """
    p.add_argument("action", choices=("print", "install"),
                   help="print: the unit to stdout; install: write it into --unit-dir")
    p.add_argument("--prefix", metavar="DIR", default=sys.prefix,
                   help="the venv flightsw is installed in (default: this one, %(default)s)")
    p.add_argument("--config", metavar="F", default=DEFAULT_CONFIG,
                   help="the flight config the service runs (default: %(default)s)")
    p.add_argument("--unit-dir", metavar="DIR", default=DEFAULT_UNIT_DIR,
                   help="with install: where the unit goes (default: %(default)s)")


def service_from_args(args: argparse.Namespace) -> int:
    """``flightsw service print|install``.

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_service_arguments`.

    Returns
    -------
    int
        0 done; 2 a bad path; 3 the unit could not be written (one line on stderr).
    """
    try:
        text = render_unit(args.prefix, args.config)
    except ValueError as exc:
        print(f"flightsw service: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.action == "print":
        sys.stdout.write(text)
        return 0
    path = Path(args.unit_dir) / UNIT_NAME
    try:
        path.write_text(text)
    except OSError as exc:
        print(f"flightsw service: cannot write {path}: {exc.strerror or exc} "
              f"(run as root, or choose --unit-dir)", file=sys.stderr)
        return EXIT_CANNOT_START
    print(f"wrote {path}\nnext:\n  systemctl daemon-reload\n  systemctl enable --now {UNIT_NAME}\n"
          f"  journalctl -u {UNIT_NAME} -f")
    return 0
