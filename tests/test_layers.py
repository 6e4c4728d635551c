"""The project's layers: each folder imports only from the layers its ``__init__`` allows.

Each package of ``flightsw`` states in its docstring a line ``Allowed imports: a, b`` (or ``none
from flightsw``). This test reads those lines and every import statement (top level or inside a
function, absolute or relative) of every module, and fails on an import from a layer not allowed.

The same holds one level up for ``hil`` and ``sim``: their ``__init__`` states which of the
project's other packages (``flightsw``, ``hil``, ``sim``, or a module of one) they may import.
(``flightsw`` imports neither: tests/test_flightsw_process.py.)

Both are tested themselves against a copy of the tree with an import planted.
"""

from __future__ import annotations

import ast
import re
import shutil
from pathlib import Path

import pytest

FLIGHTSW = Path(__file__).resolve().parent.parent / "flightsw"
_ALLOWED = re.compile(r"^Allowed imports:\s*(.+?)\.?\s*$", re.M)
#: Modules directly in flightsw/: the package marker and the ``python -m flightsw`` entry.
_TOP_MODULES = {"__init__": set(), "__main__": {"app"}}
#: The project's top-level packages.
PACKAGES = ("flightsw", "hil", "sim")
#: Those that state, in their ``__init__``, what they may import of the others.
STATED = ("hil", "sim")


def allowed_layers(root: Path) -> dict[str, set[str]]:
    """``{layer: layers it may import}`` from each package's docstring."""
    out = {}
    for init in sorted(root.glob("*/__init__.py")):
        doc = ast.get_docstring(ast.parse(init.read_text())) or ""
        match = _ALLOWED.search(doc)
        if match is None:
            raise AssertionError(f"{init}: its docstring has no 'Allowed imports:' line")
        text = match.group(1)
        names = set() if text.startswith("none") else {n.strip() for n in text.split(",")}
        bad = [n for n in names if not n.startswith("flightsw.")]
        if bad:
            raise AssertionError(f"{init}: allowed imports must be flightsw.<layer>, got {bad}")
        out[init.parent.name] = {n.split(".")[1] for n in names}
    return out


def _imported_layers(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, layer) for every flightsw import in ``path``; '' for ``import flightsw`` itself."""
    package = path.relative_to(root.parent).with_suffix("").parts[:-1]  # ("flightsw", "control")
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        modules: list[str] = []
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package[: len(package) - node.level + 1]
                module = ".".join(base + ((node.module,) if node.module else ()))
                modules = [module] if node.module else [f"{module}.{a.name}" for a in node.names]
            else:
                module = node.module or ""
                modules = ([f"{module}.{a.name}" for a in node.names] if module == "flightsw" else [module])
        for module in modules:
            parts = module.split(".")
            if parts[0] == "flightsw":
                found.append((node.lineno, parts[1] if len(parts) > 1 else ""))
    return found


def layer_violations(root: Path) -> list[str]:
    """Every import of a layer its module's layer may not import, as 'file:line: a -> b'."""
    allowed = allowed_layers(root)
    problems = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if len(rel.parts) == 1:
            layer, may = "", _TOP_MODULES.get(path.stem)
            if may is None:
                problems.append(f"{rel}: a module outside every layer; put it in one of {sorted(allowed)}")
                continue
        else:
            layer = rel.parts[0]
            may = allowed.get(layer)
            if may is None:
                problems.append(f"{rel}: {layer}/ has no __init__.py stating its allowed imports")
                continue
        for line, target in _imported_layers(path, root):
            if target == layer:
                continue
            if target not in may:
                problems.append(f"{rel}:{line}: {layer or 'flightsw'} -> {target or 'flightsw'}")
    return problems


def allowed_imports(root: Path, package: str) -> set[str]:
    """The dotted names (a package, or a module of one) of the project's other packages that
    ``package``'s docstring allows; empty for 'none ...'."""
    init = root / package / "__init__.py"
    doc = ast.get_docstring(ast.parse(init.read_text())) or ""
    match = _ALLOWED.search(doc)
    if match is None:
        raise AssertionError(f"{init}: its docstring has no 'Allowed imports:' line")
    text = match.group(1)
    names = set() if text.startswith("none") else {n.strip() for n in text.split(",")}
    for name in sorted(names):
        parts = name.split(".")
        path = root.joinpath(*parts)
        if parts[0] not in PACKAGES or parts[0] == package or not (
                path.is_dir() or path.with_suffix(".py").is_file()):
            raise AssertionError(f"{init}: allowed imports must be the other packages' or their "
                                 f"modules, of {PACKAGES}; got {name!r}")
    return names


def _imported_modules(path: Path, root: Path) -> list[tuple[int, str]]:
    """(line, dotted module) for every import of one of `PACKAGES` in ``path``."""
    package = path.relative_to(root).with_suffix("").parts[:-1]  # ("hil",)
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        modules: list[str] = []
        if isinstance(node, ast.Import):
            modules = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = ".".join(package[: len(package) - node.level + 1])
                module = ".".join(filter(None, (base, node.module)))
            else:
                module = node.module or ""
            # ``from hil import scenario``: the module is the name imported.
            modules = [f"{module}.{a.name}" for a in node.names] if module in PACKAGES else [module]
        found += [(node.lineno, m) for m in modules if m.split(".")[0] in PACKAGES]
    return found


def package_violations(root: Path, package: str) -> list[str]:
    """Every import of the project's other packages that ``package`` may not make, as
    'file:line: package -> module' (``root`` holds the packages).
    """
    allowed = allowed_imports(root, package)
    problems = []
    for path in sorted((root / package).rglob("*.py")):
        for line, module in _imported_modules(path, root):
            if module.split(".")[0] == package:
                continue
            if not any(module == a or module.startswith(a + ".") for a in allowed):
                problems.append(f"{path.relative_to(root)}:{line}: {package} -> {module}")
    return problems


def test_every_layer_imports_only_what_it_allows():
    assert layer_violations(FLIGHTSW) == []


def test_the_layers_form_a_stack():
    """No cycle: ordering the layers by what they may import leaves none out."""
    allowed = allowed_layers(FLIGHTSW)
    assert set().union(*allowed.values()) <= set(allowed), "an allowed layer that does not exist"
    placed: list[str] = []
    while len(placed) < len(allowed):
        ready = [name for name, may in allowed.items() if name not in placed and may <= set(placed)]
        assert ready, f"a cycle among {sorted(set(allowed) - set(placed))}"
        placed += sorted(ready)
    assert placed[0] == "base" and placed[-1] == "app"


@pytest.mark.parametrize("planted, expected", [
    ("from flightsw.app.topology import build_topology\n", "control/law.py:{n}: control -> app"),
    ("def f():\n    from ..ground import params\n", "control/law.py:{n}: control -> ground"),
    ("import flightsw.devices.can_bus\n", "control/law.py:{n}: control -> devices"),
    ("from flightsw import timing\n", "control/law.py:{n}: control -> timing"),
])
def test_the_layer_test_catches_a_planted_import(tmp_path, planted, expected):
    copy = tmp_path / "flightsw"
    shutil.copytree(FLIGHTSW, copy, ignore=shutil.ignore_patterns("__pycache__"))
    target = copy / "control" / "law.py"
    text = target.read_text()
    target.write_text(text + "\n" + planted)
    line = len((text + "\n").splitlines()) + 1 + (1 if planted.startswith("def") else 0)
    assert layer_violations(copy) == [expected.format(n=line)]


def test_the_layer_test_catches_a_module_outside_the_layers(tmp_path):
    copy = tmp_path / "flightsw"
    shutil.copytree(FLIGHTSW, copy, ignore=shutil.ignore_patterns("__pycache__"))
    (copy / "stray.py").write_text("import math\n")
    assert layer_violations(copy) == ["stray.py: a module outside every layer; put it in one of "
                                      "['app', 'base', 'configs', 'control', 'devices', 'ground', 'timing']"]


@pytest.mark.parametrize("package", STATED)
def test_every_package_imports_only_what_it_allows(package):
    assert package_violations(FLIGHTSW.parent, package) == []


def test_the_packages_state_what_they_may_import():
    """sim is physics only (nothing of the others); hil may use both."""
    assert {p: allowed_imports(FLIGHTSW.parent, p) for p in STATED} == {
        "hil": {"flightsw", "sim"}, "sim": set()}


def _copy_packages(tmp_path: Path) -> Path:
    for package in PACKAGES:
        shutil.copytree(FLIGHTSW.parent / package, tmp_path / package,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


@pytest.mark.parametrize("planted, expected", [
    ("from hil.scenario import load_scenario\n", "sim/dispersion.py:{n}: sim -> hil.scenario"),
    ("def f():\n    import hil\n", "sim/dispersion.py:{n}: sim -> hil"),
    ("from hil import orchestrator\n", "sim/dispersion.py:{n}: sim -> hil.orchestrator"),
    ("from flightsw.base.errors import FlightSwError\n", "sim/dispersion.py:{n}: sim -> flightsw.base.errors"),
])
def test_the_package_test_catches_a_planted_import(tmp_path, planted, expected):
    root = _copy_packages(tmp_path)
    target = root / "sim" / "dispersion.py"
    text = target.read_text()
    target.write_text(text + "\n" + planted)
    line = len((text + "\n").splitlines()) + 1 + (1 if planted.startswith("def") else 0)
    assert package_violations(root, "sim") == [expected.format(n=line)]
    assert package_violations(root, "hil") == []


def test_the_package_test_refuses_an_unknown_allowance(tmp_path):
    root = _copy_packages(tmp_path)
    init = root / "sim" / "__init__.py"
    init.write_text(init.read_text().replace("Allowed imports: none from flightsw or hil.",
                                             "Allowed imports: flightsw.no_such_layer."))
    with pytest.raises(AssertionError, match="no_such_layer"):
        package_violations(root, "sim")
