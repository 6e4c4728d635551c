"""The campaign's one error of its own: it could not run (exit status 3)."""

from __future__ import annotations

from flightsw.base.errors import EXIT_CANNOT_START, FlightSwError


class CannotRun(FlightSwError, RuntimeError):
    """The campaign could not run: no Dask, no scheduler, no case flown (exit status 3)."""

    exit_status = EXIT_CANNOT_START
    label = "cannot run"
