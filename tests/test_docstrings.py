"""The docstring convention of ``flightsw``, ``hil`` and ``sim``, enforced (after python-control's
``docstrings_test``).

numpydoc (https://numpydoc.readthedocs.io/en/latest/format.html), checked on the source's AST, so
no module is imported and no dependency is added. For every module, and every public class,
function and method (a name without a leading underscore, not nested in a function):

- it has a docstring;
- a function or method with parameters (beyond ``self``/``cls``) has a ``Parameters`` section
  naming exactly its parameters, in order (``*args`` as ``*args``); a class with its own
  ``__init__`` names that method's parameters in the class docstring, as numpydoc does;
- a function that returns a value (an annotation other than ``None``) has a ``Returns`` or
  ``Yields`` section; properties are exempt (their docstring says what they are);
- a function or class docstring that cites one of the paper's equations (``Eq. N``) has a
  ``References`` section naming the paper.

Dunder methods other than ``__init__`` (and overloads, ``typing.Protocol`` members excepted: they
are the interface and are checked) are exempt: their meaning is Python's.

``hil`` and ``sim`` follow the same rules.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

FLIGHTSW = Path(__file__).resolve().parent.parent / "flightsw"
ROOT = FLIGHTSW.parent
#: The packages checked beside flightsw, with the same rules.
HIL_SIM = ("hil", "sim")
_SECTION = re.compile(r"^(?P<name>[A-Z][A-Za-z ]+)\n-{3,}\s*$", re.M)
_PARAM_LINE = re.compile(r"^(?P<names>\*{0,2}\w+(?:\s*,\s*\*{0,2}\w+)*)\s*(?::.*)?$")
_CITES_EQUATION = re.compile(r"\bEqs?\.\s*\(?\d")
_THE_PAPER = re.compile(r"Škrjanc|Skrjanc")


def sections(doc: str) -> dict[str, str]:
    """``{section title: its body}`` of a numpydoc docstring ('' for the summary part)."""
    doc = _dedent(doc)
    out = {}
    matches = list(_SECTION.finditer(doc))
    out[""] = doc[: matches[0].start()] if matches else doc
    for m, nxt in zip(matches, matches[1:] + [None]):
        out[m.group("name").strip()] = doc[m.end(): nxt.start() if nxt else len(doc)]
    return out


def _dedent(doc: str) -> str:
    lines = doc.expandtabs().splitlines()
    indent = min((len(line) - len(line.lstrip()) for line in lines[1:] if line.strip()), default=0)
    return "\n".join([lines[0].strip()] + [line[indent:] for line in lines[1:]])


def documented_parameters(body: str) -> list[str]:
    """The names a Parameters section documents, in order (lines at the section's indentation)."""
    names = []
    for line in body.splitlines():
        if not line.strip() or line.startswith((" ", "\t")):
            continue
        m = _PARAM_LINE.match(line.strip())
        if m:
            names += [n.strip() for n in m.group("names").split(",")]
    return names


def _signature_names(fn: ast.FunctionDef | ast.AsyncFunctionDef, method: bool) -> list[str]:
    a = fn.args
    positional = [x.arg for x in a.posonlyargs + a.args]
    if method and positional and positional[0] in ("self", "cls"):
        positional = positional[1:]
    names = positional
    if a.vararg:
        names.append("*" + a.vararg.arg)
    names += [x.arg for x in a.kwonlyargs]
    if a.kwarg:
        names.append("**" + a.kwarg.arg)
    return names


def _decorators(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> set[str]:
    out = set()
    for d in fn.decorator_list:
        node = d.func if isinstance(d, ast.Call) else d
        out.add(node.attr if isinstance(node, ast.Attribute) else getattr(node, "id", ""))
    return out


def _returns_value(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> bool:
    r = fn.returns
    if r is None:
        return False
    text = ast.unparse(r)
    return text not in ("None", "NoReturn", "typing.NoReturn")


def _check_callable(fn, where: str, method: bool, problems: list[str]) -> None:
    doc = ast.get_docstring(fn)
    if doc is None:
        problems.append(f"{where}: no docstring")
        return
    parts = sections(doc)
    decorators = _decorators(fn)
    params = _signature_names(fn, method)
    if params and "setter" not in decorators:
        if "Parameters" not in parts:
            problems.append(f"{where}: no Parameters section for {params}")
        else:
            got = documented_parameters(parts["Parameters"])
            if got != params:
                problems.append(f"{where}: Parameters documents {got}, the signature has {params}")
    if _returns_value(fn) and "property" not in decorators and not ({"Returns", "Yields"} & set(parts)):
        problems.append(f"{where}: returns a value but has no Returns section")
    _check_references(doc, parts, where, problems)


def _check_references(doc: str, parts: dict[str, str], where: str, problems: list[str]) -> None:
    if _CITES_EQUATION.search(doc) and not _THE_PAPER.search(parts.get("References", "")):
        problems.append(f"{where}: cites an equation but has no References section naming the paper")


def _is_protocol(cls: ast.ClassDef) -> bool:
    return any(ast.unparse(b).split(".")[-1].split("[")[0] == "Protocol" for b in cls.bases)


def module_problems(path: Path) -> list[str]:
    """Every breach of the convention in one module, as 'file:line name: what'."""
    tree = ast.parse(path.read_text())
    rel = path.relative_to(FLIGHTSW.parent)
    problems: list[str] = []
    if ast.get_docstring(tree) is None:
        problems.append(f"{rel}: no module docstring")

    def visit_class(cls: ast.ClassDef, prefix: str) -> None:
        where = f"{rel}:{cls.lineno} {prefix}{cls.name}"
        doc = ast.get_docstring(cls)
        if doc is None:
            problems.append(f"{where}: no docstring")
            return
        parts = sections(doc)
        _check_references(doc, parts, where, problems)
        for node in cls.body:
            if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
                visit_class(node, f"{prefix}{cls.name}.")
            if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                continue
            if node.name == "__init__":
                params = _signature_names(node, method=True)
                if params:
                    got = documented_parameters(parts.get("Parameters", ""))
                    if got != params:
                        problems.append(f"{where}: the class docstring's Parameters documents {got}, "
                                        f"__init__ has {params}")
                continue
            if node.name.startswith("_") or "overload" in _decorators(node):
                continue
            _check_callable(node, f"{rel}:{node.lineno} {prefix}{cls.name}.{node.name}", True, problems)

    for node in tree.body:
        if isinstance(node, ast.ClassDef) and not node.name.startswith("_"):
            visit_class(node, "")
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and not node.name.startswith("_"):
            _check_callable(node, f"{rel}:{node.lineno} {node.name}", False, problems)
    return problems


def _modules(root: Path = FLIGHTSW) -> list[Path]:
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(FLIGHTSW)))
def test_module_follows_the_docstring_convention(path):
    problems = module_problems(path)
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("path", [p for package in HIL_SIM for p in _modules(ROOT / package)],
                         ids=lambda p: p.relative_to(ROOT).as_posix())
def test_hil_and_sim_modules_follow_the_docstring_convention(path):
    problems = module_problems(path)
    assert not problems, "\n".join(problems)


def test_the_checker_catches_what_it_should(tmp_path, monkeypatch):
    bad = FLIGHTSW / "_planted_for_test.py"
    source = '''"""A module."""

def undocumented(x):
    return x


def stale(a, b) -> int:
    """Sum.

    Parameters
    ----------
    a : int
        One.
    c : int
        Not a parameter.
    """
    return a + b


def cites(x: float) -> None:
    """Does what Eq. 18 says.

    Parameters
    ----------
    x : float
        A value.
    """


class Box:
    """A box."""

    def __init__(self, width: float) -> None:
        self.width = width
'''
    bad.write_text(source)
    try:
        problems = [p.split(" ", 1)[1] for p in module_problems(bad)]
    finally:
        bad.unlink()
    assert problems == [
        "undocumented: no docstring",
        "stale: Parameters documents ['a', 'c'], the signature has ['a', 'b']",
        "stale: returns a value but has no Returns section",
        "cites: cites an equation but has no References section naming the paper",
        "Box: the class docstring's Parameters documents [], __init__ has ['width']",
    ]
