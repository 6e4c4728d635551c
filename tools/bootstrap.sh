#!/usr/bin/env bash
# Set everything up from a fresh clone: a virtual environment in .venv with the
# project (editable) and its test, campaign and docs dependencies. Idempotent; quick when done.
# Needs python3 (>= 3.11) with venv, and for the bus tests unshare + ip
# (util-linux, iproute2), which Debian and Ubuntu ship by default.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
if ! "$PY" -c 'import sys; sys.exit(sys.version_info < (3, 11))' 2>/dev/null; then
    echo "bootstrap: need Python >= 3.11 as '$PY' (set PYTHON=...)" >&2
    exit 1
fi
if [ ! -x .venv/bin/python ]; then
    echo "bootstrap: creating .venv" >&2
    "$PY" -m venv .venv
fi
stamp=.venv/.installed-$(sha1sum pyproject.toml | cut -c1-12)
if [ ! -f "$stamp" ]; then
    echo "bootstrap: installing the project and its dependencies into .venv" >&2
    .venv/bin/python -m pip install --quiet --disable-pip-version-check -e '.[test,campaign,docs]'
    rm -f .venv/.installed-*
    touch "$stamp"
fi
if [ ! -x .venv/bin/mavproxy.py ]; then
    # MAVProxy for tests/test_mavproxy.py (a real mavproxy.py against flightsw run).
    # --no-deps: it declares vtk, opencv, matplotlib and quantized-mesh-tile
    # unconditionally on Linux, though only its 3D map (map3d) uses them and the
    # tests never open it; pymavlink, pyserial and numpy come with the project,
    # and pynmeagps and defusedxml are what its command line imports besides.
    .venv/bin/python -m pip install --quiet --disable-pip-version-check --no-deps \
        mavproxy==1.8.75 pynmeagps defusedxml
fi
# A wheelhouse of the dependencies (and the build backend) for this machine, so
# that the packaging tests build and install an offline bundle (tools/make-bundle
# --no-index) inside the private network namespace the tests run in.
wheelhouse=.venv/wheelhouse
wstamp=$wheelhouse/.complete-$(sha1sum pyproject.toml | cut -c1-12)
if [ ! -f "$wstamp" ]; then
    echo "bootstrap: downloading the dependencies' wheels into $wheelhouse" >&2
    mapfile -t deps < <(.venv/bin/python -c 'import tomllib; print("\n".join(
        tomllib.load(open("pyproject.toml", "rb"))["project"]["dependencies"]))')
    rm -rf "$wheelhouse"
    .venv/bin/python -m pip download --quiet --disable-pip-version-check --only-binary=:all: \
        --dest "$wheelhouse" "${deps[@]}" "setuptools>=68" wheel
    touch "$wstamp"
fi
