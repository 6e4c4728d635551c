"""``flightsw preflight``'s outcome: one `Check` per check, the verdict, the table and the JSON.

A check is a name, ``PASS`` / ``WARN`` / ``FAIL``, what was found and the fix
in one line; the command exits `EXIT_OK` only when nothing FAILs (a WARN is a go).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

from flightsw.base.errors import EXIT_CHECK_FAILED, EXIT_OK

__all__ = ["Check", "PASS", "WARN", "FAIL", "read_stripped", "checks_exit_status", "format_table", "to_json"]

PASS, WARN, FAIL = "PASS", "WARN", "FAIL"

@dataclass(frozen=True)
class Check:
    """The outcome of one check.

    Attributes
    ----------
    name : str
        Dotted name, e.g. ``can.interface``.
    status : str
        `PASS`, `WARN` or `FAIL`.
    detail : str
        What was found.
    fix : str
        What to do about a WARN or FAIL, one line ("" on a PASS).
    """

    name: str
    status: str
    detail: str
    fix: str = ""


def read_stripped(path: Path) -> str | None:
    """A small kernel or config file's text, stripped.

    Parameters
    ----------
    path : Path
        The file (under a sys or proc root).

    Returns
    -------
    str or None
        Its text without surrounding white space; None when it cannot be read.
    """
    try:
        return path.read_text().strip()
    except OSError:
        return None

# -- output -------------------------------------------------------------------

def checks_exit_status(checks: list[Check]) -> int:
    """0 when no check FAILed, else 1.

    Parameters
    ----------
    checks : list of Check
        All outcomes.

    Returns
    -------
    int
        The exit status.
    """
    return EXIT_CHECK_FAILED if any(c.status == FAIL for c in checks) else EXIT_OK


def format_table(checks: list[Check]) -> str:
    """One line per check, then the verdict.

    Parameters
    ----------
    checks : list of Check
        All outcomes.

    Returns
    -------
    str
        ``STATUS name: detail — fix: ...`` lines and ``GO`` / ``NO-GO``.
    """
    lines = [f"{c.status} {c.name}: {c.detail}" + (f" — fix: {c.fix}" if c.fix and c.status != PASS else "")
             for c in checks]
    counts = {s: sum(c.status == s for c in checks) for s in (PASS, WARN, FAIL)}
    verdict = "NO-GO" if counts[FAIL] else "GO"
    lines.append(f"{verdict}: {counts[PASS]} PASS, {counts[WARN]} WARN, {counts[FAIL]} FAIL")
    return "\n".join(lines)


def to_json(checks: list[Check]) -> str:
    """The outcomes as one JSON object.

    Parameters
    ----------
    checks : list of Check
        All outcomes.

    Returns
    -------
    str
        ``{"go": bool, "checks": [{"name", "status", "detail", "fix"}, ...]}``.
    """
    return json.dumps({"go": checks_exit_status(checks) == 0, "checks": [asdict(c) for c in checks]})
