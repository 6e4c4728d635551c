"""The vehicle state is declared once (flightsw.ground.vehicle.VehicleState) and its wire layout derived.

Each field's annotation carries its `Wire` (struct code, width); `STATE_WIRE`, the flat form's
slices and its order (`flat_of_state`, `state_from_flat`) and the shared memory's struct
(flightsw.ground.wire) come from it. A state with every field told apart round-trips through the
shared-memory wire, so two fields swapped anywhere would show. A guard scans flightsw for a second,
hand-written layout of the state (a tuple of (struct code, count) pairs, a hand-listed field order,
a state built from positions, a flat state put together by position, a hand-written
struct format of it) and is shown firing on planted
copies in a copy of the tree, as tests/test_layers.py does.
"""

from __future__ import annotations

import ast
import mmap
import shutil
import struct
import typing
from pathlib import Path

import pytest

from flightsw.ground import vehicle as gv
from flightsw.ground import wire as gw

FLIGHTSW = Path(__file__).resolve().parent.parent / "flightsw"
_STRUCT_CODES = set("xcbB?hHiIlLqQnNefdspP")
_FIELDS = set(gv.VehicleState._fields)
#: The state's struct format without counts ("B????dddddddd..."): a hand-written copy contains its start.
_FORMAT_HEAD = "".join(code * n for code, n in gv.STATE_WIRE)[:9]


def _distinct_state(true_field: str | None = None) -> gv.VehicleState:
    """A state whose every number differs from every other (bools: only ``true_field`` True)."""
    hints = typing.get_type_hints(gv.VehicleState, include_extras=True)
    values = {}
    k = 1
    for name in gv.VehicleState._fields:
        base, wire = typing.get_args(hints[name])[0], typing.get_args(hints[name])[1]
        if base is bool:
            values[name] = name == true_field
            continue
        numbers = []
        for _ in range(wire.width):
            numbers.append(k + 0.5 if wire.code == "d" else k)
            k += 1
        values[name] = tuple(numbers) if wire.width > 1 else numbers[0]
    return gv.VehicleState(**values)


def test_the_wire_layout_is_derived_from_the_declaration():
    hints = typing.get_type_hints(gv.VehicleState, include_extras=True)
    declared = tuple((w.code, w.width) for w in (typing.get_args(hints[n])[1] for n in gv.VehicleState._fields))
    assert gv.STATE_WIRE == declared
    assert gv.FLAT_LEN == sum(n for _, n in gv.STATE_WIRE)
    assert gw.STATE_SIZE == 8 + sum(n * struct.calcsize(c) for c, n in gv.STATE_WIRE)


@pytest.mark.parametrize("true_field", [None] + [n for n in gv.VehicleState._fields
                                                 if n in ("armed", "gyro_healthy", "fins_fresh",
                                                          "has_fin_positions")])
def test_a_state_round_trips_through_the_shared_memory_with_every_field_told_apart(true_field):
    state = _distinct_state(true_field)
    flat = gv.flat_of_state(state)
    assert len(flat) == gv.FLAT_LEN and gv.state_from_flat(flat) == state
    shm = mmap.mmap(-1, gw.SHM_SIZE)
    gw.write_crc_region(shm, gw.STATE_OFFSET, gw.pack_state(3, flat))
    seq, back = gw.unpack_state(gw.read_crc_region(shm, gw.STATE_OFFSET, gw.STATE_SIZE))
    assert seq == 3 and back == state
    for name in gv.VehicleState._fields:  # field by field, so a failure names the field
        assert getattr(back, name) == getattr(state, name), name


def test_a_tuple_field_of_the_wrong_width_is_refused():
    state = _distinct_state()._replace(fins=(0.0, 0.0, 0.0))
    with pytest.raises(ValueError, match="a tuple of 4"):
        gv.flat_of_state(state)


# ------------------------------------------------------------------ the guard
def _is_code_pair(node: ast.AST) -> bool:
    """``("d", 4)``, ``("d", N_PARAMS)``: a struct code and a count (a number or a name, not text)."""
    if not (isinstance(node, ast.Tuple) and len(node.elts) == 2):
        return False
    code, count = node.elts
    return (isinstance(code, ast.Constant) and isinstance(code.value, str) and len(code.value) == 1
            and code.value in _STRUCT_CODES and not isinstance(count, ast.Tuple | ast.List)
            and not (isinstance(count, ast.Constant) and not isinstance(count.value, int)))


def _layout_problems(tree: ast.AST) -> list[tuple[int, str]]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Tuple | ast.List):
            elts = node.elts
            if len(elts) >= 3 and all(_is_code_pair(e) for e in elts):
                found.append((node.lineno, "a tuple of (struct code, count) pairs"))
            names = [e.value for e in elts if isinstance(e, ast.Constant) and isinstance(e.value, str)]
            if len(set(names) & _FIELDS) >= 4:
                found.append((node.lineno, "a hand-listed order of the state's fields"))
            if len(elts) >= 10 and sum(isinstance(e, ast.Starred) for e in elts) >= 2:
                found.append((node.lineno, "a flat state put together by position"))
        elif isinstance(node, ast.Call):
            func = node.func
            name = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", "")
            if name == "VehicleState" and sum(not isinstance(a, ast.Starred) for a in node.args) >= 2:
                found.append((node.lineno, "a VehicleState built from positions"))
        elif (isinstance(node, ast.Constant) and isinstance(node.value, str)
              and _FORMAT_HEAD in node.value):
            found.append((node.lineno, "a hand-written struct format of the state"))
    return found


def second_layouts(root: Path) -> list[str]:
    """Every hand-written layout of the vehicle state in ``root``, as 'file:line: what'."""
    problems = []
    for path in sorted(root.rglob("*.py")):
        for line, what in _layout_problems(ast.parse(path.read_text())):
            problems.append(f"{path.relative_to(root)}:{line}: {what}")
    return problems


def test_the_vehicle_state_is_laid_out_in_one_place_only():
    assert second_layouts(FLIGHTSW) == []


@pytest.mark.parametrize("planted, what", [
    ('LAYOUT = (("B", 1), ("?", 1), ("d", 4), ("q", 3))\n', "a tuple of (struct code, count) pairs"),
    ('LAYOUT = [("B", 1), ("?", 1), ("d", N_PARAMS)]\n', "a tuple of (struct code, count) pairs"),
    ('ORDER = ("mode", "armed", "pitch_rad", "fins", "params")\n', "a hand-listed order of the state's fields"),
    ("def f(s):\n    return VehicleState(s[0], s[1], *s[2:])\n", "a VehicleState built from positions"),
    ('FORMAT = "<QB????dddd" + "d" * 8\n', "a hand-written struct format of the state"),
    ("def f(st, loop, t, p):\n    return (st.mode, st.armed, True, False, 1, 0.1, 0.2, 0.3, *loop.fins, *t, *p)\n",
     "a flat state put together by position"),
])
def test_the_guard_catches_a_planted_second_layout(tmp_path, planted, what):
    copy = tmp_path / "flightsw"
    shutil.copytree(FLIGHTSW, copy, ignore=shutil.ignore_patterns("__pycache__"))
    target = copy / "ground" / "telemetry.py"
    text = target.read_text()
    target.write_text(text + "\n" + planted)
    line = len((text + "\n").splitlines()) + 1 + (1 if planted.startswith("def") else 0)
    assert second_layouts(copy) == [f"ground/telemetry.py:{line}: {what}"]
