"""Typed, validated configuration sections built from TOML tables.

A section is a frozen dataclass whose fields carry their bounds in
``field(metadata=...)``: ``gt``/``ge``/``lt``/``le`` for numbers, ``choices``
for strings. :func:`build_section` turns one TOML table into such a dataclass
and raises :class:`ConfigError` naming the file, table and key on any unknown
key, missing key, wrong type or out-of-range value. Every config of the
project (airframe, flight, scenarios) is read through it, so a typo in a key
fails loudly instead of silently taking a default.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from flightsw.base.errors import ConfigError

__all__ = ["ConfigError", "build_section", "load_toml", "merged", "spec"]


def spec(*, gt=None, ge=None, lt=None, le=None, choices=None, default=dataclasses.MISSING,
         doc: str = ""):
    """A dataclass field with validation bounds, read by :func:`build_section`.

    Parameters
    ----------
    gt, ge, lt, le : float, optional
        Bounds on a number (or on each number of a list): greater than,
        greater or equal, less than, less or equal.
    choices : sequence, optional
        The values a string (or other scalar) may take.
    default : object, optional
        The value when the key is absent; without one the key is required.
        A list or dict default is copied for each instance.
    doc : str, optional
        What the key means, for the reader and for derived tables (the
        MAVLink parameters take theirs from here).

    Returns
    -------
    dataclasses.Field
        The field, its bounds in ``metadata``.
    """
    meta = {"gt": gt, "ge": ge, "lt": lt, "le": le, "choices": choices, "doc": doc}
    if default is dataclasses.MISSING:
        return dataclasses.field(metadata=meta)
    if isinstance(default, (list, dict)):
        # mypy cannot type a lambda with a default argument against default_factory's Callable[[], T]
        return dataclasses.field(default_factory=lambda d=default: type(d)(d), metadata=meta)  # type: ignore[misc]
    return dataclasses.field(default=default, metadata=meta)


def load_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file, turning I/O and syntax errors into :class:`ConfigError`.

    Parameters
    ----------
    path : str or Path
        The file, relative to the caller's working directory.

    Returns
    -------
    dict
        The parsed tables.
    """
    path = Path(path)
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except FileNotFoundError:
        raise ConfigError(f"{path}: no such config file") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a directory, not a config file") from None
    except OSError as exc:  # unreadable: permissions, an I/O error
        raise ConfigError(f"{path}: cannot read the config file: {exc.strerror or exc}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


def _check_type(value: Any, annotation: Any, where: str) -> Any:
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _check_type(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0])
    if origin in (list, tuple):
        (item_type, *_) = typing.get_args(annotation) or (Any,)
        if not isinstance(value, list):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        return tuple(_check_type(v, item_type, f"{where}[{i}]") for i, v in enumerate(value))
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        if not math.isfinite(value):
            raise ConfigError(f"{where}: must be finite, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def _check_bounds(value: Any, meta: Mapping[str, Any], where: str) -> None:
    if meta.get("choices") is not None and value not in meta["choices"]:
        raise ConfigError(f"{where}: {value!r} is not one of {list(meta['choices'])}")
    numbers = value if isinstance(value, tuple) else (value,)
    for v in numbers:
        if not isinstance(v, (int, float)) or isinstance(v, bool):
            continue
        for key, ok, text in (("gt", lambda a, b: a > b, ">"), ("ge", lambda a, b: a >= b, ">="),
                              ("lt", lambda a, b: a < b, "<"), ("le", lambda a, b: a <= b, "<=")):
            bound = meta.get(key)
            if bound is not None and not ok(v, bound):
                raise ConfigError(f"{where}: {v!r} out of range, must be {text} {bound}")


def build_section(cls: type, table: Any, where: str) -> Any:
    """Build the section dataclass ``cls`` from one TOML table, validating every key.

    Parameters
    ----------
    cls : type
        A dataclass whose fields are made with :func:`spec` (nested dataclass
        fields are built from nested tables).
    table : mapping
        The TOML table.
    where : str
        Prefix of error messages: file and table, e.g. ``"flight.toml: [bus]"``.

    Returns
    -------
    object
        An instance of ``cls``.

    Raises
    ------
    ConfigError
        On an unknown or missing key, a wrong type or a value out of bounds.
    """
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table, got {table!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(table) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)} "
                          f"(known: {', '.join(fields)})")
    values = {}
    for name, f in fields.items():
        key_where = f"{where}.{name}"
        if name not in table:
            if f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ConfigError(f"{key_where}: missing")
            continue
        annotation = hints[name]
        if dataclasses.is_dataclass(annotation):
            values[name] = build_section(typing.cast(type, annotation), table[name], key_where)
            continue
        value = _check_type(table[name], annotation, key_where)
        _check_bounds(value, f.metadata, key_where)
        values[name] = value
    return cls(**values)


def merged(base: Mapping[str, Any], override: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``override`` into a copy of ``base`` (tables merge, values replace).

    Parameters
    ----------
    base : mapping
        The tables as read.
    override : mapping
        The same tables, partially (``--set`` values, scenario overrides).

    Returns
    -------
    dict
        A new mapping; neither argument is changed.
    """
    out = dict(base)
    for key, value in override.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merged(out[key], value)
        else:
            out[key] = value
    return out
