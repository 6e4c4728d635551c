"""The flight software's one error family, and the exit status each kind of failure gives.

Every error the flight software raises on purpose is a :class:`FlightSwError`;
the command line maps the class to an exit status (:func:`exit_status`), as
python-can's ``CanError`` family does for its interfaces. Python's own errors
(a bug) are not in the family and are not caught as one.
"""

from __future__ import annotations

#: Exit statuses of ``flightsw`` commands: 0 success, 1 a check failed, 2 bad
#: input (config, command line, design), 3 the system could not start (bus,
#: ground link, permissions, OS).
EXIT_OK = 0
EXIT_CHECK_FAILED = 1
EXIT_BAD_INPUT = 2
EXIT_CANNOT_START = 3
#: 4: the peer was never heard. ``hil sim`` exits with it when the flight software did not
#: answer (lockstep) or was not heard (real time) within its --startup-timeout; the flight
#: software itself never exits with it.
EXIT_PEER_NOT_HEARD = 4


class FlightSwError(Exception):
    """Base of every error the flight software raises on purpose.

    Attributes
    ----------
    exit_status : int
        What ``flightsw`` exits with when this error ends a command.
    label : str
        How the command line names this kind of failure ("config error", ...).
    """

    exit_status = EXIT_CANNOT_START
    label = "cannot start"


class ConfigError(FlightSwError, ValueError):
    """A configuration file, value or command-line option is invalid; the message names the key."""

    exit_status = EXIT_BAD_INPUT
    label = "config error"


class DesignError(FlightSwError, ValueError):
    """The requested controller design cannot be realised; the message says why (a bad input, like a config)."""

    exit_status = EXIT_BAD_INPUT
    label = "config error"


class DesignPending(DesignError):
    """No design yet: the designer process (flightsw.app.designer) is still starting; ask again later."""


class BusUnavailableError(FlightSwError, RuntimeError):
    """The requested bus cannot or must not be opened here; the message says why and what to do."""

    exit_status = EXIT_CANNOT_START
    label = "cannot start"


class SigningKeyError(FlightSwError, ValueError):
    """The signing key file is missing, too open, or not a 32-byte key.

    Not a :class:`ConfigError`: the config names a file; the file on this
    machine is what is wrong (its mode, its content), so it cannot start.
    """

    exit_status = EXIT_CANNOT_START
    label = "cannot start"


class GroundLinkStartError(FlightSwError, RuntimeError):
    """The ground-link process or port could not start (not a config error: the config was valid)."""

    exit_status = EXIT_CANNOT_START
    label = "cannot start"


def exit_status(exc: BaseException) -> int:
    """The exit status a command gives when ``exc`` ends it.

    Parameters
    ----------
    exc : BaseException
        The error. A :class:`FlightSwError` gives its class's status; an
        ``OSError`` (a device, a file, a permission) cannot-start; anything
        else is a bug and gives 1 like an uncaught exception would.

    Returns
    -------
    int
        One of the ``EXIT_*`` values.
    """
    if isinstance(exc, FlightSwError):
        return exc.exit_status
    if isinstance(exc, OSError):
        return EXIT_CANNOT_START
    return EXIT_CHECK_FAILED
