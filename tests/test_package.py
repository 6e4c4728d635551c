"""The project as a user installs it: an offline bundle, a fresh venv outside the checkout, any directory.

`tools/make-bundle` builds the wheel from this checkout and a wheelhouse of its dependencies for this
machine's platform, from the local wheelhouse `tools/bootstrap.sh` downloads (the tests run in a private
network namespace: no index is reachable, as on an air-gapped build machine). Its `install.sh` installs
that into a new venv with `--no-index`, pip's own configuration shut out. The installed commands then run
from an unrelated working directory, with the checkout off every path, against the configs shipped inside
the package, and with relative paths that are the caller's.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent
WHEELHOUSE = REPO / ".venv" / "wheelhouse"

pytestmark = pytest.mark.slow


def _platform_tag() -> str:
    """This machine's manylinux tag at its own glibc (every older tag is accepted with it)."""
    libc, version = platform.libc_ver()
    if libc != "glibc":
        pytest.skip(f"the bundle test needs a glibc Linux, this is {libc or 'unknown'}")
    major, minor = (int(x) for x in version.split(".")[:2])
    return f"manylinux_{major}_{minor}_{platform.machine()}"


def _clean_env(tmp: Path) -> dict[str, str]:
    """The environment of a user's shell: no PYTHONPATH, no pip config, a design cache of its own."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PIP_", "PYTHON", "VIRTUAL_ENV"))}
    env["PIP_CONFIG_FILE"] = os.devnull  # pip's own config (find-links, extra indexes) shut out
    env["FLIGHTSW_DESIGN_CACHE"] = str(tmp / "design-cache")
    return env


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """(venv, bundle, env): the bundle built from the checkout and installed into a fresh venv."""
    if not (WHEELHOUSE / "setuptools").exists() and not any(WHEELHOUSE.glob("setuptools-*.whl")):
        pytest.skip(f"no wheelhouse at {WHEELHOUSE}: run tools/bootstrap.sh (it downloads one)")
    tmp = tmp_path_factory.mktemp("package")
    env = _clean_env(tmp)
    version = f"{sys.version_info.major}.{sys.version_info.minor}"
    build = subprocess.run([sys.executable, str(REPO / "tools" / "make-bundle"), "--python", version,
                            "--platform", _platform_tag(), "--out", "bundle",
                            "--no-index", "--find-links", str(WHEELHOUSE)],
                           cwd=tmp, env=env, capture_output=True, text=True, timeout=600)
    assert build.returncode == 0, build.stderr[-3000:]
    bundle = tmp / "bundle"
    info = json.loads((bundle / "bundle.json").read_text())
    assert info["python"] == version and any(w.startswith("dmpfc_pitch-") for w in info["wheels"])
    env["PYTHON"] = sys.executable  # the interpreter the target has (install.sh checks its version)
    install = subprocess.run(["sh", str(bundle / "install.sh"), str(tmp / "opt" / "dmpfc-pitch")],
                             cwd=tmp, env=env, capture_output=True, text=True, timeout=900)
    assert install.returncode == 0, install.stderr[-3000:]
    del env["PYTHON"]
    venv = tmp / "opt" / "dmpfc-pitch"
    elsewhere = tmp / "elsewhere"
    elsewhere.mkdir()
    return venv, bundle, env, elsewhere


def _run(cmd, cwd, env, timeout=120):
    return subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_installed_package_is_the_venvs_not_the_checkouts(installed):
    venv, _, env, cwd = installed
    out = _run([str(venv / "bin" / "python"), "-c",
                "import flightsw, hil, sim; from flightsw.configs import CONFIG_DIR; "
                "print(flightsw.__file__, hil.__file__, sim.__file__, CONFIG_DIR)"], cwd, env)
    assert out.returncode == 0, out.stderr
    paths = out.stdout.split()
    assert all(p.startswith(str(venv)) for p in paths), paths
    assert not any(p.startswith(str(REPO)) for p in paths)


def test_design_json_from_the_shipped_configs(installed):
    venv, _, env, cwd = installed
    out = _run([str(venv / "bin" / "flightsw"), "design", "--json"], cwd, env)
    assert out.returncode == 0, out.stderr
    rep = json.loads(out.stdout)
    assert rep["config"].startswith(str(venv)) and rep["sample_time_s"] == 0.01


def test_config_init_then_run_on_a_virtual_bus_with_the_callers_paths(installed):
    venv, _, env, cwd = installed
    init = _run([str(venv / "bin" / "flightsw"), "config", "init", "etc"], cwd, env)
    assert init.returncode == 0, init.stderr
    assert {p.name for p in (cwd / "etc").iterdir()} == {"flight.toml", "airframe.toml", "pitch_axis.dbc"}
    again = _run([str(venv / "bin" / "flightsw"), "config", "init", "etc"], cwd, env)
    assert again.returncode != 0 and "not overwritten" in again.stderr  # an edited config is never lost
    run = _run([str(venv / "bin" / "flightsw"), "run", "--config", "etc/flight.toml",
                "--can-interface", "virtual", "--can-channel", "package-test", "--duration", "2",
                "--log", "logs/run.log", "--summary-json", "summary.json"], cwd, env)
    # A log folder that does not exist is refused at start, with the caller's path in the message.
    assert run.returncode != 0 and "logs/run.log" in run.stderr, run.stderr[-2000:]
    (cwd / "logs").mkdir()
    run = _run([str(venv / "bin" / "flightsw"), "run", "--config", "etc/flight.toml",
                "--can-interface", "virtual", "--can-channel", "package-test", "--duration", "2",
                "--log", "logs/run.log", "--summary-json", "summary.json"], cwd, env)
    assert run.returncode == 0, run.stderr[-2000:]
    summary = json.loads((cwd / "summary.json").read_text())
    assert summary["cycles"] >= 150  # 2 s at 100 Hz on the wall clock, less what a slow host loses at start
    assert (cwd / "logs" / "run.log").stat().st_size > 100 * summary["log_records"]


def test_hil_run_nominal_from_an_unrelated_directory(installed):
    venv, _, env, cwd = installed
    out = _run([str(venv / "bin" / "hil"), "run", "nominal", "--out", "out/nominal", "--no-progress"],
               cwd, env, timeout=300)
    assert out.returncode == 0, (out.stdout + out.stderr)[-3000:]
    result = json.loads((cwd / "out" / "nominal" / "summary.json").read_text())
    assert result["passed"] is True and result["errors"] == []
    assert (cwd / "out" / "nominal" / "flight.log").stat().st_size > 0


def test_a_damaged_bundle_is_refused_before_anything_is_installed(installed, tmp_path):
    venv, bundle, env, _ = installed
    import shutil
    copy = tmp_path / "bundle"
    shutil.copytree(bundle, copy)
    wheel = next((copy / "wheels").glob("dmpfc_pitch-*.whl"))
    wheel.write_bytes(wheel.read_bytes()[:-10])
    out = _run(["sh", str(copy / "install.sh"), str(tmp_path / "venv")], tmp_path,
               {**env, "PYTHON": sys.executable})
    assert out.returncode != 0 and "damaged" in out.stderr
    assert not (tmp_path / "venv").exists()


def test_make_bundle_refuses_bad_arguments_with_one_line(tmp_path):
    for args, text in ((["--python", "2.7", "--platform", "manylinux_2_28_x86_64"], "--python"),
                       (["--python", "3.11", "--platform", "win_amd64"], "--platform"),
                       (["--python", "3.11", "--platform", "manylinux_2_28_x86_64", "--no-index"], "--find-links")):
        out = _run([sys.executable, str(REPO / "tools" / "make-bundle"), *args, "--out", "b"], tmp_path,
                   dict(os.environ))
        assert out.returncode == 2 and text in out.stderr, out.stderr
