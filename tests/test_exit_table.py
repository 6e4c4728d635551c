"""One exit table and one error family for flightsw and hil, and each command's exit statuses as documented.

Every exit status is a constant of `flightsw.base.errors`; no other module of flightsw, hil, sim or tools
assigns an ``EXIT_*`` name, and every error raised on purpose is a `FlightSwError` (a class deriving
straight from a builtin exception is allowed only when private: control flow, never an error a user sees).
The scan is tested itself on a copy of the tree with a second table and a stray error class planted.
"""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flightsw.base import errors

REPO = Path(__file__).resolve().parent.parent
PACKAGES = ("flightsw", "hil", "sim", "tools")
_BUILTIN_ERRORS = {"Exception", "RuntimeError", "ValueError", "OSError", "KeyError", "TypeError"}


def violations(root: Path) -> list[str]:
    """``path:line: what`` for every exit constant or public builtin-derived error outside errors.py."""
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            if rel == "flightsw/base/errors.py":
                continue
            tree = ast.parse(path.read_text())
            for node in tree.body:
                targets = []
                if isinstance(node, ast.Assign):
                    for t in node.targets:
                        targets += t.elts if isinstance(t, ast.Tuple) else [t]
                elif isinstance(node, ast.AnnAssign):
                    targets = [node.target]
                for t in targets:
                    if isinstance(t, ast.Name) and t.id.startswith("EXIT_"):
                        found.append(f"{rel}:{node.lineno}: exit constant {t.id} outside flightsw.base.errors")
                if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                    bases = {b.id for b in node.bases if isinstance(b, ast.Name)}
                    if bases and bases <= _BUILTIN_ERRORS:
                        found.append(f"{rel}:{node.lineno}: error {node.name} outside the FlightSwError family")
    return found


def test_the_exit_table_is_the_documented_one():
    assert (errors.EXIT_OK, errors.EXIT_CHECK_FAILED, errors.EXIT_BAD_INPUT, errors.EXIT_CANNOT_START,
            errors.EXIT_PEER_NOT_HEARD) == (0, 1, 2, 3, 4)


def test_no_second_exit_table_and_no_error_outside_the_family():
    assert violations(REPO) == []


def test_the_scan_finds_a_planted_table_and_error(tmp_path):
    for package in PACKAGES:
        shutil.copytree(REPO / package, tmp_path / package, ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / "hil" / "faults.py"
    n = len(target.read_text().splitlines())
    target.write_text(target.read_text() + "\nEXIT_PASS, EXIT_FAIL = 0, 1\n\n\nclass CannotFly(RuntimeError):\n"
                      "    pass\n")
    before = violations(REPO)
    planted = [v for v in violations(tmp_path) if v not in before]
    assert planted == [f"hil/faults.py:{n + 2}: exit constant EXIT_PASS outside flightsw.base.errors",
                       f"hil/faults.py:{n + 2}: exit constant EXIT_FAIL outside flightsw.base.errors",
                       f"hil/faults.py:{n + 5}: error CannotFly outside the FlightSwError family"]


@pytest.mark.parametrize("command, status", [
    (["-m", "hil", "run", "no-such-scenario"], errors.EXIT_BAD_INPUT),
    (["-m", "hil", "campaign", "/nonexistent/campaign.toml"], errors.EXIT_BAD_INPUT),
    (["-m", "hil", "study", "--config", "/nonexistent/airframe.toml"], errors.EXIT_BAD_INPUT),
    (["-m", "flightsw", "run", "--config", "/nonexistent/flight.toml"], errors.EXIT_BAD_INPUT),
    # A log file that cannot be opened is an OSError: cannot start (3), as flightsw.base.errors.exit_status says.
    (["-m", "flightsw", "log", "summary", "/nonexistent/flight.log"], errors.EXIT_CANNOT_START),
    (["-m", "hil", "run", "--no-such-option", "nominal"], errors.EXIT_BAD_INPUT),  # argparse's own 2
], ids=lambda c: " ".join(c) if isinstance(c, list) else str(c))
def test_bad_input_exits_as_documented(command, status, tmp_path):
    proc = subprocess.run([sys.executable, *command], cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert proc.returncode == status, (proc.stdout[-800:], proc.stderr[-800:])
    assert proc.stderr.strip(), "a rejection says why"
