"""The flight the project flies does not move by a bit when its code is reshaped.

`tests/data/reference_bits.json` holds, recorded before the consolidation of
2026-12-24, the sha256 of every deterministic array of the simulator's truth
for ``hil run nominal`` (lockstep over the bus) and every number of
``hil study --json`` but the wall-clock ones. A refactoring that changes the
arithmetic of the law, the plant or the bus codec changes a digest here.

The bits hold only where numpy runs the same kernels: the reference names its
numpy version and CPU features, and the tests skip, saying so, elsewhere.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from numpy._core._multiarray_umath import __cpu_features__
from test_sil import _hil_run

REFERENCE = json.loads((Path(__file__).parent / "data" / "reference_bits.json").read_text())


def _same_kernels() -> None:
    here = sorted(k for k, v in __cpu_features__.items() if v)
    if np.__version__ != REFERENCE["numpy"] or here != REFERENCE["cpu_features"]:
        pytest.skip(f"the reference bits were recorded with numpy {REFERENCE['numpy']} on a CPU with "
                    f"{len(REFERENCE['cpu_features'])} features; this is numpy {np.__version__} with other "
                    "kernels, where the last bits may differ")


def _without(obj, keys):
    if isinstance(obj, dict):
        return {k: _without(v, keys) for k, v in obj.items() if k not in keys}
    if isinstance(obj, list):
        return [_without(v, keys) for v in obj]
    return obj


def test_nominal_lockstep_truth_is_the_recorded_bits(bus_config, tmp_path):
    _same_kernels()
    rc, _, proc = _hil_run(bus_config, tmp_path, "nominal")
    assert rc == 0, proc.stderr[-2000:]
    trace = np.load(tmp_path / "run" / "sim_trace.npz")
    got = {k: hashlib.sha256(np.ascontiguousarray(trace[k]).tobytes()).hexdigest()
           for k in REFERENCE["nominal_truth_sha256"]}
    moved = sorted(k for k, v in got.items() if v != REFERENCE["nominal_truth_sha256"][k])
    assert not moved, f"the nominal lockstep truth changed in {moved}"


def test_hil_study_numbers_are_the_recorded_bits():
    _same_kernels()
    proc = subprocess.run([sys.executable, "-m", "hil", "study", "--json"], capture_output=True, text=True,
                          timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    got = _without(json.loads(proc.stdout), set(REFERENCE["volatile_keys"]))
    assert got == REFERENCE["study"]
