"""Controller designs for the flight process, made outside it.

The design procedure needs python-control and scipy: over a second and about
135 MB to import, memory that ``lock_memory`` would lock for nothing and time
without fin commands at every restart. So the flight process never imports
them. It gets each design as a *record* (:mod:`flightsw.control.gains`): the
design's inputs, their SHA-256, the gains. From, in this order:

1. the designs it already holds (a parameter changed back and forth);
2. the design cache, one JSON file per record named by its key, in
   ``$FLIGHTSW_DESIGN_CACHE``, else ``$XDG_CACHE_HOME/dmpfc-pitch/designs``,
   else ``~/.cache/dmpfc-pitch/designs``; written by ``flightsw design --write``
   (before a flight, on the build machine or the target) and by every design
   made here;
3. the designer process, ``python -m flightsw.app.designer --serve``: one JSON
   line in (the inputs), one out (the record or the design's error).

At boot a missing design is made by a designer process started for it and
waited for: boot is not complete, and control not closed, until the flight
process holds its design. A parameter that needs a redesign (``CTRL_LAW``,
``DMPFC_TR_S``, ``DMPFC_H``) starts a designer process at the first such
request and keeps it; the request is taken as pending (the ground-link task
asks again each tick, never the control group: :class:`DesignPending`), and
arming waits until the new controller is in. Once the process is up, a
redesign is one round trip to it, about a millisecond. It runs at
SCHED_OTHER, nice 10 (the flight process sets SCHED_RESET_ON_FORK), and
none of its memory is the flight process's.

A record is used only after :func:`flightsw.control.gains.designs_from_record`
accepted it: its key is the hash of the inputs the flight software flies
(config, law, tuning and the design code itself), every number finite and in
bounds. A broken or foreign cache file is logged and made anew.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import select
import subprocess
import sys
import tempfile
import time
from importlib.util import find_spec
from pathlib import Path
from typing import Any, NamedTuple

from flightsw.base.errors import DesignError, DesignPending, FlightSwError
from flightsw.control.airframe import AirframeConfig, DmpfcTuning
from flightsw.control.gains import Designs, ServoModel, design_inputs, design_key, design_record, designs_from_record
from flightsw.control.law import PitchController

_log = logging.getLogger("flightsw.designer")

__all__ = ["DESIGN_CACHE_ENV", "Design", "DesignCache", "DesignPending", "Designer", "DesignerProcess",
           "compute_record", "default_cache_dir", "design_code_version"]

#: Environment variable naming the design cache directory.
DESIGN_CACHE_ENV = "FLIGHTSW_DESIGN_CACHE"
#: The modules whose code makes a design: a change to any of them is another design.
_DESIGN_MODULES = ("flightsw.control.design", "flightsw.control.linear_model", "flightsw.control.compensator",
                   "flightsw.control.gains", "flightsw.control.airframe")
#: Longest wait for a designer process to import its tools and answer, s.
STARTUP_TIMEOUT_S = 120.0
#: Longest wait for one design from a ready designer process at a redesign, s: the wait is
#: the ground-link task's, in the executive's thread (a design takes about a millisecond).
DESIGN_TIMEOUT_S = 0.2

_code_version: str | None = None


def default_cache_dir() -> Path:
    """The design cache directory (see the module docstring).

    Returns
    -------
    Path
        ``$FLIGHTSW_DESIGN_CACHE``, else the XDG cache directory's ``dmpfc-pitch/designs``.
    """
    env = os.environ.get(DESIGN_CACHE_ENV)
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "dmpfc-pitch" / "designs"


def design_code_version() -> str:
    """A digest of the design code's source (its files' bytes), part of every design's key.

    Returns
    -------
    str
        16 hex digits; the same for the same code, read once per process.
    """
    global _code_version
    if _code_version is None:
        h = hashlib.sha256()
        for name in _DESIGN_MODULES:
            spec = find_spec(name)
            origin = spec.origin if spec is not None else None
            h.update(name.encode())
            if origin:
                h.update(Path(origin).read_bytes())
        _code_version = h.hexdigest()[:16]
    return _code_version


def inputs_for(airframe: AirframeConfig, law: str, tuning: DmpfcTuning | None = None) -> dict[str, Any]:
    """The design inputs of a controller for ``airframe`` (its own tuning unless given).

    Parameters
    ----------
    airframe : AirframeConfig
        The airframe as flown.
    law : str
        The control law.
    tuning : DmpfcTuning, optional
        Default ``airframe.tuning``.

    Returns
    -------
    dict
        :func:`flightsw.control.gains.design_inputs`.
    """
    return design_inputs(airframe.raw, law, airframe.tuning if tuning is None else tuning, design_code_version())


def compute_record(inputs: dict[str, Any]) -> dict[str, Any]:
    """Run the design procedure on ``inputs`` (imports python-control: not in the flight process).

    Parameters
    ----------
    inputs : dict
        From :func:`inputs_for`.

    Returns
    -------
    dict
        The design record.

    Raises
    ------
    DesignError
        The design is impossible (the message says why).
    ConfigError
        The inputs are no valid airframe config.
    """
    from flightsw.control.actuator_monitor import servo_model
    from flightsw.control.airframe import airframe_from_dict
    from flightsw.control.law import build_controller

    cfg = airframe_from_dict(inputs["airframe"], "<design inputs>")
    controller = build_controller(cfg, inputs["law"], DmpfcTuning(**inputs["tuning"]))
    servo = servo_model(cfg.actuator, cfg.timing.sample_time_s)
    return design_record(inputs, Designs(controller.dmpfc, controller.compensator, servo))


class Design(NamedTuple):
    """What the flight process gets from the designer: the controller, and the fin servo's model."""

    controller: PitchController
    servo_model: ServoModel  # for the actuator monitor (flightsw.control.actuator_monitor)


class DesignCache:
    """Design records on disk, one ``<key>.json`` each.

    Parameters
    ----------
    directory : Path
        Where they are; made when the first record is stored.
    """

    def __init__(self, directory: Path) -> None:
        self.directory = Path(directory)

    def path(self, key: str) -> Path:
        """The file of a record.

        Parameters
        ----------
        key : str
            The record's key.

        Returns
        -------
        Path
            ``directory / f"{key}.json"``.
        """
        return self.directory / f"{key}.json"

    def load(self, key: str) -> Any:
        """The parsed record stored under ``key``, or None (absent, unreadable: logged).

        Parameters
        ----------
        key : str
            The record's key.

        Returns
        -------
        object or None
            Parsed JSON, not yet checked.
        """
        path = self.path(key)
        try:
            text = path.read_text()
        except FileNotFoundError:
            return None
        except OSError as exc:
            _log.warning("design cache: cannot read %s (%s): designing anew", path, exc)
            return None
        try:
            return json.loads(text)
        except ValueError as exc:
            _log.warning("design cache: %s is no JSON (%s): designing anew", path, exc)
            return None

    def store(self, record: dict[str, Any]) -> Path | None:
        """Write a record atomically (a temporary file renamed over it); None when it cannot be written (logged).

        Parameters
        ----------
        record : dict
            A design record.

        Returns
        -------
        Path or None
            The file written.
        """
        path = self.path(record["key"])
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=self.directory, prefix=".tmp-", suffix=".json")
            with os.fdopen(fd, "w") as f:
                json.dump(record, f, indent=1, allow_nan=False)
            os.replace(tmp, path)
        except OSError as exc:
            _log.warning("design cache: cannot write %s (%s): the design is used, not kept", path, exc)
            return None
        return path


class DesignerProcess:
    """``python -m flightsw.app.designer --serve`` as a child: the design tools out of the flight process.

    Parameters
    ----------
    python : str, optional
        Interpreter (default this one).
    """

    def __init__(self, python: str = sys.executable) -> None:
        self._proc = subprocess.Popen([python, "-m", "flightsw.app.designer", "--serve"],
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=None,
                                      text=True, bufsize=1)
        self._ready = False
        self.started_s = time.monotonic()

    def _readline(self, timeout_s: float) -> str | None:
        assert self._proc.stdout is not None
        if not select.select([self._proc.stdout], [], [], max(0.0, timeout_s))[0]:
            return None
        line = self._proc.stdout.readline()
        if not line:
            raise DesignError(f"designer process exited (status {self._proc.poll()})")
        return line

    def ready(self, wait_s: float = 0.0) -> bool:
        """Whether it has imported its tools and waits for requests.

        Parameters
        ----------
        wait_s : float
            How long to wait for it, s (0: just look).

        Returns
        -------
        bool
            True once it said so.
        """
        if not self._ready:
            line = self._readline(wait_s)
            if line is not None:
                self._ready = json.loads(line).get("ready") is True
        return self._ready

    def design(self, inputs: dict[str, Any], timeout_s: float = DESIGN_TIMEOUT_S) -> dict[str, Any]:
        """One design, from a ready process.

        Parameters
        ----------
        inputs : dict
            The design inputs.
        timeout_s : float
            Longest wait for the answer, s.

        Returns
        -------
        dict
            The record (not yet checked).

        Raises
        ------
        DesignError
            The design is impossible, or the process failed or did not answer.
        """
        assert self._proc.stdin is not None
        try:
            self._proc.stdin.write(json.dumps({"inputs": inputs}) + "\n")
            self._proc.stdin.flush()
        except OSError as exc:
            raise DesignError(f"designer process unreachable ({exc})") from None
        line = self._readline(timeout_s)
        if line is None:
            self.close()  # a late answer would be taken for the next request's
            raise DesignError(f"designer process gave no answer within {timeout_s:g} s")
        reply = json.loads(line)
        if "error" in reply:
            raise DesignError(reply["error"])
        return reply["record"]

    def alive(self) -> bool:
        """Whether the process still runs.

        Returns
        -------
        bool
            False after it exited or was closed.
        """
        return self._proc.poll() is None

    def close(self) -> None:
        """End it (closing its input ends it; killed if it does not)."""
        proc = self._proc
        if proc.poll() is None:
            try:
                assert proc.stdin is not None
                proc.stdin.close()
                proc.wait(2.0)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait()


class Designer:
    """Where the flight process gets its controllers (see the module docstring).

    Parameters
    ----------
    cache : DesignCache or None
        The design cache; None: none (every design from the designer process).
    """

    def __init__(self, cache: DesignCache | None) -> None:
        self.cache = cache
        self._held: dict[str, Design] = {}
        self._process: DesignerProcess | None = None
        #: Where each design came from: ``held``, ``cache`` or ``designer`` counts.
        self.sources = {"held": 0, "cache": 0, "designer": 0}

    def start_process(self) -> None:
        """Start a designer process now (for redesigns later), if none runs."""
        if self._process is None or not self._process.alive():
            self._process = DesignerProcess()

    def wait_ready(self, timeout_s: float = STARTUP_TIMEOUT_S) -> bool:
        """Start the designer process if needed and wait until it takes requests.

        Parameters
        ----------
        timeout_s : float
            Longest wait, s.

        Returns
        -------
        bool
            Whether it is ready.
        """
        self.start_process()
        assert self._process is not None
        return self._process.ready(timeout_s)

    def controller(self, airframe: AirframeConfig, law: str, tuning: DmpfcTuning | None = None, *,
                   wait: bool = False) -> PitchController:
        """`design`'s controller (the parameters' redesigns).

        Parameters
        ----------
        airframe : AirframeConfig
            The airframe as flown.
        law : str
            The control law.
        tuning : DmpfcTuning, optional
            Default the airframe's own.
        wait : bool
            See `design`.

        Returns
        -------
        PitchController
            Checked against the inputs.
        """
        return self.design(airframe, law, tuning, wait=wait).controller

    def design(self, airframe: AirframeConfig, law: str, tuning: DmpfcTuning | None = None, *,
               wait: bool = False) -> Design:
        """The controller of ``law`` for ``airframe`` and ``tuning``, designed outside this process.

        Parameters
        ----------
        airframe : AirframeConfig
            The airframe as flown.
        law : str
            The control law.
        tuning : DmpfcTuning, optional
            Default the airframe's own.
        wait : bool
            Boot: start a designer process if needed and wait for it. Otherwise a
            designer process not ready yet is :class:`DesignPending`.

        Returns
        -------
        Design
            The controller and the servo model, checked against the inputs.

        Raises
        ------
        DesignError
            The design is impossible, or the designer failed.
        DesignPending
            ``wait`` is false and the designer process is still starting.
        """
        inputs = inputs_for(airframe, law, tuning)
        key = design_key(inputs)
        held = self._held.get(key)
        if held is not None:
            self.sources["held"] += 1
            return held
        ts = airframe.timing.sample_time_s
        record = self.cache.load(key) if self.cache is not None else None
        source = "cache"
        if record is not None:
            try:
                designs = designs_from_record(record, key, ts)
            except DesignError as exc:
                _log.warning("design cache: %s: %s; designing anew", self.cache.path(key) if self.cache else key, exc)
                record = None
        if record is None:
            source = "designer"
            record = self._from_process(inputs, wait)
            designs = designs_from_record(record, key, ts)
            if self.cache is not None:
                self.cache.store(record)
        design = Design(PitchController(law=law, sample_time_s=ts, dmpfc=designs.dmpfc,
                                        compensator=designs.compensator), designs.servo)
        self._held[key] = design
        self.sources[source] += 1
        return design

    def _from_process(self, inputs: dict[str, Any], wait: bool) -> dict[str, Any]:
        self.start_process()
        proc = self._process
        assert proc is not None
        if not proc.ready(STARTUP_TIMEOUT_S if wait else 0.0):
            if wait:
                raise DesignError(f"designer process not ready within {STARTUP_TIMEOUT_S:g} s")
            raise DesignPending(f"the designer process is still starting "
                                f"({time.monotonic() - proc.started_s:.1f} s so far): send it again")
        return proc.design(inputs, STARTUP_TIMEOUT_S if wait else DESIGN_TIMEOUT_S)

    def close(self) -> None:
        """End the designer process, if one runs."""
        if self._process is not None:
            self._process.close()
            self._process = None


def _serve() -> int:
    """The designer process: JSON lines of inputs in, records (or errors) out, until its input ends."""
    try:  # never compete with the flight process it serves
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.nice(10)
    except (AttributeError, OSError):
        pass
    import flightsw.control.compensator  # noqa: F401  the tools, before saying ready
    import flightsw.control.design  # noqa: F401

    out = sys.stdout
    out.write(json.dumps({"ready": True}) + "\n")
    out.flush()
    for line in sys.stdin:
        reply: dict[str, Any]
        try:
            reply = {"record": compute_record(json.loads(line)["inputs"])}
        except (FlightSwError, ValueError, KeyError, TypeError) as exc:
            reply = {"error": str(exc)}
        out.write(json.dumps(reply, allow_nan=False) + "\n")
        out.flush()
    return 0


def main(argv: list[str] | None = None) -> int:
    """``python -m flightsw.app.designer --serve`` (started by :class:`Designer`).

    Parameters
    ----------
    argv : list of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit status.
    """
    p = argparse.ArgumentParser(prog="python -m flightsw.app.designer",
                                description="The designer process of the flight software (started by it).")
    p.add_argument("--serve", action="store_true", help="answer design requests on stdin/stdout")
    args = p.parse_args(argv)
    if not args.serve:
        p.print_help()
        return 2
    return _serve()


if __name__ == "__main__":
    sys.exit(main())
