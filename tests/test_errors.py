"""The error family (flightsw.base.errors): each class's exit status and label, and the commands' exits.

``flightsw run`` and ``flightsw design`` exit by the class of the error that ended them: 2 for
bad input (config, command line, design), 3 when the system cannot start (bus, ground link).
"""

import socket
import subprocess
import sys

import pytest
from fcc_harness import REPO

from flightsw.app.flight_log import read_flight_log
from flightsw.base.errors import (
    EXIT_BAD_INPUT,
    EXIT_CANNOT_START,
    EXIT_CHECK_FAILED,
    BusUnavailableError,
    ConfigError,
    DesignError,
    FlightSwError,
    GroundLinkStartError,
    SigningKeyError,
    exit_status,
)
from flightsw.control.airframe import load_airframe
from flightsw.control.law import build_controller


@pytest.mark.parametrize("cls, status, label, builtin", [
    (FlightSwError, EXIT_CANNOT_START, "cannot start", Exception),
    (ConfigError, EXIT_BAD_INPUT, "config error", ValueError),
    (DesignError, EXIT_BAD_INPUT, "config error", ValueError),
    (BusUnavailableError, EXIT_CANNOT_START, "cannot start", RuntimeError),
    (SigningKeyError, EXIT_CANNOT_START, "cannot start", ValueError),
    (GroundLinkStartError, EXIT_CANNOT_START, "cannot start", RuntimeError),
], ids=lambda v: v.__name__ if isinstance(v, type) else None)
def test_each_error_class_has_its_exit_status_and_label(cls, status, label, builtin):
    exc = cls("why")
    assert (cls.exit_status, cls.label) == (status, label)
    assert exit_status(exc) == status
    # Still the built-in error it was before the family: callers catching that keep working.
    assert isinstance(exc, FlightSwError) and isinstance(exc, builtin)


def test_exit_status_of_errors_outside_the_family():
    assert exit_status(PermissionError("a device")) == EXIT_CANNOT_START  # the OS refused
    assert exit_status(KeyError("a bug")) == EXIT_CHECK_FAILED


def test_an_unknown_control_law_is_a_config_error():
    with pytest.raises(ConfigError, match=r"control law 'pid' is not one of \('dmpfc', 'compensator'\)"):
        build_controller(load_airframe(), "pid")


def test_a_file_that_is_not_a_flight_log_is_bad_input(tmp_path):
    path = tmp_path / "f.csv"
    path.write_text("cycle,flight_time_s\n")
    with pytest.raises(ConfigError, match="not a flight log"):
        read_flight_log(path)


def _flightsw(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "flightsw", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=120)


def _run(*args: str) -> subprocess.CompletedProcess:
    return _flightsw("run", "--log", "", "--duration", "0.5", *args)


def test_run_with_a_bad_config_exits_2():
    out = _run("--can-interface", "virtual", "--can-channel", "errors-config", "--set", 'control.law="pid"')
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    assert "flightsw run: config error: " in out.stderr and "[control].law: 'pid'" in out.stderr


def test_run_with_a_bus_that_cannot_be_opened_exits_3():
    out = _run("--can-interface", "socketcan", "--can-channel", "nosuchcan9")
    assert out.returncode == EXIT_CANNOT_START, out.stderr
    assert "flightsw run: cannot start: could not open socketcan bus on 'nosuchcan9'" in out.stderr


@pytest.mark.parametrize("process", ["separate", "inline"])
def test_run_with_a_ground_link_port_that_cannot_be_opened_exits_3(process):
    """The URL is valid; the port is taken: the system refused, so it cannot start (not a config error)."""
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    url = f"udpin:127.0.0.1:{taken.getsockname()[1]}"
    try:
        out = _run("--can-interface", "virtual", "--can-channel", f"errors-ground-{process}",
                   "--mavlink", url, "--set", f'mavlink.process="{process}"')
    finally:
        taken.close()
    assert out.returncode == EXIT_CANNOT_START, out.stderr
    assert f"flightsw run: cannot start: ground link '{url}': " in out.stderr
    assert "Address already in use" in out.stderr and "config error" not in out.stderr


def test_design_with_an_unknown_tuning_exits_2():
    out = _flightsw("design", "--tuning", "nosuch")
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    assert "flightsw design: " in out.stderr and "has no tuning 'nosuch'" in out.stderr


@pytest.mark.parametrize("make, text", [
    (lambda d: d, "is a directory"),
    (lambda d: (d / "bin.toml").write_bytes(b"schema = \xd0\xff\n") and d / "bin.toml", "not valid TOML"),
    (lambda d: d / "absent.toml", "no such config file"),
], ids=["directory", "binary", "missing"])
def test_run_with_a_config_it_cannot_read_says_so_in_one_line_and_exits_2(tmp_path, make, text):
    path = make(tmp_path)
    out = subprocess.run([sys.executable, "-m", "flightsw", "run", "--config", str(path), "--duration", "0.1"],
                         cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and text in lines[0] and str(path) in lines[0], out.stderr
