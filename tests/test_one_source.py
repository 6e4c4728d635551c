"""One source for each control law and for the airframe's forces, held so.

The DMPFC step (paper Eq. 23-25), the compensator (Eq. 29-30) and the
airframe's forces and moments (Eq. 1-8) are each written once: the flight
process and ``sim``'s plant run them on floats, the campaign's offline tier
on arrays of cases. Two kinds of test hold that:

- the offline tier is shown to run the very functions (each is replaced by a
  wrapper, and the batch's result follows the wrapper);
- an AST scan of flightsw, hil, sim and tools finds each law's characteristic
  update in its one module only, and the scan itself is shown to catch a copy
  planted in a copy of the tree (as tests/test_layers.py does for imports).

Another test keeps the vehicle state's wire layout in one place; this one is
about the laws and the forces.
"""

from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

import flightsw.control.law as law_module
import hil.campaign.offline as offline
import sim.airframe
from flightsw.control.airframe import load_airframe
from flightsw.control.compensator import compensator_initial_state, compensator_step
from flightsw.control.design import design_dmpfc
from flightsw.control.dmpfc import dmpfc_initial_state, dmpfc_step, dmpfc_step_for, step_source
from flightsw.control.law import build_controller
from hil.campaign.file import draw_cases, load_campaign
from hil.offline import StepScenario
from sim.airframe import AirframeParams, make_derivatives, trim_loads

REPO = Path(__file__).resolve().parent.parent
SCANNED = ("flightsw", "hil", "sim", "tools")

#: Each piece of knowledge and the one module allowed to compute it.
OWNERS = {
    "dmpfc law (Eq. 24)": "flightsw/control/dmpfc.py",
    "compensator law (Eq. 29)": "flightsw/control/compensator.py",
    "airframe forces (Eq. 1-8)": "sim/airframe.py",
}


# ---------------------------------------------------------------- the offline tier runs the one source

@pytest.fixture(scope="module")
def batch():
    """A small batch: 3 dispersed cases of 1.5 s."""
    campaign = load_campaign(None)
    cfg = load_airframe(campaign.airframe_config)
    scenario = StepScenario(size_rad=campaign.reference.size_rad, step_time_s=0.5, duration_s=1.5)
    return cfg, draw_cases(campaign, [0, 1, 2]), scenario, campaign.seed


def _fly(batch, law):
    cfg, draws, scenario, seed = batch
    return offline.run_batch(cfg, law, draws, scenario, seed, [0, 1, 2], controller=build_controller(cfg, law))


@pytest.mark.parametrize("law, name", [("dmpfc", "dmpfc_step"), ("compensator", "compensator_step")])
def test_the_offline_tier_flies_the_flights_own_step(batch, monkeypatch, law, name):
    reference = _fly(batch, law)
    real = getattr(law_module, name)
    calls = []

    def counted(*args, **kwargs):
        calls.append(type(args[3]))
        return real(*args, **kwargs)

    monkeypatch.setattr(law_module, name, counted)
    assert _fly(batch, law)["digests"] == reference["digests"]        # the same function, the same bits
    assert len(calls) == 150 and calls[-1] is np.ndarray               # every control period, on arrays

    def detuned(*args, **kwargs):                                      # the law's command, 10 % weaker
        state, out = real(*args, **kwargs)
        return state, out._replace(limited_command_rad=0.9 * out.limited_command_rad)

    monkeypatch.setattr(law_module, name, detuned)
    assert _fly(batch, law)["digests"] != reference["digests"]


def test_the_offline_tier_flies_the_simulators_own_airframe(batch, monkeypatch):
    assert offline.make_derivatives is sim.airframe.make_derivatives
    assert offline.make_rk4_step is sim.airframe.make_rk4_step
    reference = _fly(batch, "dmpfc")
    modules = []

    def softer(params, **kwargs):                                       # 10 % less pitching moment
        modules.append(kwargs.get("math_module"))
        f = sim.airframe.make_derivatives(params, **kwargs)

        def rates(*state):
            dv_x, dv_z, domega = f(*state)
            return dv_x, dv_z, 0.9 * domega
        return rates

    monkeypatch.setattr(offline, "make_derivatives", softer)
    assert _fly(batch, "dmpfc")["digests"] != reference["digests"]
    assert modules == [offline._ArrayMath]                             # numpy functions, on arrays


def test_the_2_state_step_is_compiled_from_the_one_source():
    assert dmpfc_step is dmpfc_step_for(2)
    for n in (1, 2, 3):
        step = dmpfc_step_for(n)
        filename = step.__code__.co_filename
        assert str(n) in filename
        module = compile(step_source(n), filename, "exec")
        (code,) = [c for c in module.co_consts if hasattr(c, "co_code")]
        assert code.co_code == step.__code__.co_code


def test_the_steps_give_floats_and_arrays_the_same_bits():
    cfg = load_airframe()
    design = design_dmpfc(cfg)
    comp = build_controller(cfg, "compensator").compensator
    rng = np.random.default_rng(3)
    refs, pitches, rates = (rng.normal(scale=0.05, size=(40, 6)) for _ in range(3))
    for n_states, d in ((2, design), (3, _three_state(design))):
        s_arr, s_f = dmpfc_initial_state(d), [dmpfc_initial_state(d) for _ in range(6)]
        c_arr, c_f = compensator_initial_state(), [compensator_initial_state() for _ in range(6)]
        for k in range(40):
            s_arr, o_arr = dmpfc_step(d, s_arr, refs[k], pitches[k], 0.05, clip=np.clip)
            c_arr, p_arr = compensator_step(comp, c_arr, refs[k], pitches[k], rates[k], 0.05, clip=np.clip)
            for j in range(6):
                s_f[j], o = dmpfc_step(d, s_f[j], float(refs[k, j]), float(pitches[k, j]), 0.05)
                c_f[j], p = compensator_step(comp, c_f[j], float(refs[k, j]), float(pitches[k, j]),
                                             float(rates[k, j]), 0.05)
                assert tuple(float(np.broadcast_to(v, (6,))[j]) for v in o_arr) == tuple(o), (n_states, k, j)
                assert tuple(float(np.broadcast_to(v, (6,))[j]) for v in p_arr) == tuple(p), (k, j)


def _three_state(design):
    import dataclasses
    a3 = tuple(row + (0.0,) for row in design.a_m1) + ((0.0, 0.0, 0.5),)
    return dataclasses.replace(design, a_m1=a3, b_m1=design.b_m1 + (1.0,), c_m1=design.c_m1 + (0.0,),
                               k_xm1=design.k_xm1 + (0.0,))


def test_the_airframe_gives_floats_and_arrays_the_same_numbers():
    cfg = load_airframe()
    base = AirframeParams.from_config(cfg.raw)
    import dataclasses
    cases = [dataclasses.replace(base, mass_kg=base.mass_kg * f, lift_slope_per_rad=base.lift_slope_per_rad * g)
             for f, g in ((1.0, 1.0), (1.1, 0.8), (0.9, 1.2))]
    trims = [trim_loads(p, (p.airspeed_m_s, 0.0, 0.0, 0.0)) for p in cases]
    stacked = offline._stack(cases)
    states = np.array([[75.0, 1.0, 0.02, 0.1, 0.01], [70.0, -2.0, -0.1, 0.3, -0.02], [80.0, 0.5, 0.3, -0.2, 0.0]])
    for hold in (False, True):
        f_arr = make_derivatives(stacked, trim=offline._stack(trims), airspeed_hold=hold, math_module=np)
        got = f_arr(*states.T)
        for j, (p, t) in enumerate(zip(cases, trims)):
            want = make_derivatives(p, trim=t, airspeed_hold=hold)(*states[j])
            assert [float(v[j]) for v in got] == pytest.approx(want, rel=1e-14, abs=1e-15)


# ---------------------------------------------------------------- the scan for a second implementation

def _names(node: ast.AST) -> set[str]:
    """Every name, attribute and string constant under ``node`` (``design.k_d`` gives 'k_d')."""
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Name):
            out.add(n.id)
        elif isinstance(n, ast.Attribute):
            out.add(n.attr)
        elif isinstance(n, ast.Constant) and isinstance(n.value, str):
            out.add(n.value)
    return out


def _products(node: ast.AST) -> list[tuple[ast.expr, ast.expr]]:
    return [(n.left, n.right) for n in ast.walk(node) if isinstance(n, ast.BinOp) and isinstance(n.op, ast.Mult)]


def _is_named(node: ast.expr, name: str) -> bool:
    return (isinstance(node, ast.Name) and node.id == name) or (isinstance(node, ast.Attribute) and node.attr == name)


def _computes(scope: ast.AST) -> list[str]:
    """Which of the laws (:data:`OWNERS`) a function's body computes."""
    found = []
    names = _names(scope)
    products = _products(scope)
    # Eq. 24: K_d times a reference minus an estimate, with K_xm1 in the same body.
    if "k_xm1" in names and any(
            (_is_named(a, "k_d") and isinstance(b, ast.BinOp) and isinstance(b.op, ast.Sub))
            or (_is_named(b, "k_d") and isinstance(a, ast.BinOp) and isinstance(a.op, ast.Sub))
            for a, b in products):
        found.append("dmpfc law (Eq. 24)")
    # Eq. 29: K_p and K_r each multiplying, in one body.
    gains = {g for a, b in products for g in ("pitch_gain", "rate_gain") if _is_named(a, g) or _is_named(b, g)}
    if gains == {"pitch_gain", "rate_gain"}:
        found.append("compensator law (Eq. 29)")
    # Eq. 2-4: alpha by atan2 and a lift slope (or a coefficient keyed 'lift') in the same body.
    if ({"atan2", "arctan2"} & names) and any("lift" in n for n in names):
        found.append("airframe forces (Eq. 1-8)")
    return found


def _scopes(tree: ast.AST):
    """Every function, and every function in a string constant that parses as Python (a source template).

    A template's ``{placeholder}`` fields are read as plain names, so
    ``str.format`` templates parse too.
    """
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node
        elif isinstance(node, ast.Constant) and isinstance(node.value, str) and "def " in node.value:
            try:
                inner = ast.parse(re.sub(r"\{(\w+)\}", r"\1", node.value))
            except SyntaxError:
                continue
            for name, scope in _scopes(inner):
                yield f"{name} (in a source string)", scope


def implementations(root: Path) -> dict[str, list[str]]:
    """``{law: ['path:function', ...]}`` of every function under root's scanned folders that computes it."""
    out: dict[str, list[str]] = {law: [] for law in OWNERS}
    for folder in SCANNED:
        for path in sorted((root / folder).rglob("*.py")):
            rel = path.relative_to(root).as_posix()
            for name, scope in _scopes(ast.parse(path.read_text())):
                for law in _computes(scope):
                    out[law].append(f"{rel}:{name}")
    return out


def second_implementations(root: Path) -> list[str]:
    """Every implementation of a law outside its one module."""
    return [f"{where} computes the {law}; its one source is {OWNERS[law]}"
            for law, found in implementations(root).items() for where in found
            if not where.startswith(OWNERS[law] + ":")]


def test_each_law_and_the_forces_are_written_once():
    assert not second_implementations(REPO), "\n".join(second_implementations(REPO))
    found = implementations(REPO)
    for law, owner in OWNERS.items():           # and the scan does see the one source
        assert any(w.startswith(owner + ":") for w in found[law]), (law, found[law])


_PLANTED = '''"""A module that copies what it should import."""
import math

import numpy as np


def my_dmpfc(d, x1a, x1b, x2, ref, pitch, hist, limit):
    y_m = d.c_m1[0] * x1a + d.c_m1[1] * x1b + d.c_m2 * x2
    y_hat = pitch - hist[0] + y_m
    u = d.k_d * (ref - y_hat) + d.k_xm1[0] * x1a + d.k_xm1[1] * x1b
    return np.clip(u, -limit, limit)


def my_compensator(cd, s1, ref, pitch, rate):
    filtered = cd.b[0] * rate + s1
    return cd.pitch_gain * (ref - pitch) - cd.rate_gain * filtered


class Stage:
    def __call__(self, p, vx, vz, w):
        fz = vz + w * p["parm"]
        al = np.arctan2(fz, vx)
        return p["lift"] * al


TEMPLATE = """
def step(design, x, ref, y_hat):
    return design.k_d * (ref - y_hat) + design.k_xm1[0] * x
"""
'''


def test_the_scan_catches_a_planted_copy(tmp_path):
    for folder in SCANNED:
        shutil.copytree(REPO / folder, tmp_path / folder, ignore=shutil.ignore_patterns("__pycache__"))
    assert second_implementations(tmp_path) == []
    (tmp_path / "hil" / "planted.py").write_text(_PLANTED)
    found = second_implementations(tmp_path)
    assert sorted(f.split(" computes")[0] for f in found) == [
        "hil/planted.py:__call__", "hil/planted.py:my_compensator", "hil/planted.py:my_dmpfc",
        "hil/planted.py:step (in a source string)"], found
