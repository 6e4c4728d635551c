"""Aerodynamic dispersions of the paper's Sec. 4.

C_La and C_Ld each vary by +-40 % about nominal: C_La = C_La^n (1 + f_a),
C_Ld = C_Ld^n (1 + f_d). C_Ma follows C_La through Eq. 5 (C_Ma = C_La l_cp / l),
so whenever C_La is scaled, C_Ma is scaled by the same factor; C_D and the
geometry stay nominal.

Case names:

- ``'nominal'``: both at nominal.
- ``'plusNN'`` / ``'minusNN'``: both scaled by (1 +- NN/100), e.g. 'plus40'.
- ``'cla+NN_cld-MM'``: the grid, each with its own signed percentage,
  e.g. 'cla+40_cld-40', 'cla+0_cld+40'.
"""

from __future__ import annotations

import dataclasses
import re

from sim.airframe import AirframeParams

_GRID_NAME = re.compile(r"cla([+-]\d+)_cld([+-]\d+)")
_BOTH_NAME = re.compile(r"(plus|minus)(\d+)")


def dispersed_airframe(
    params: AirframeParams, lift_slope_fraction: float, control_lift_slope_fraction: float
) -> AirframeParams:
    """Airframe with C_La (and C_Ma with it) scaled by (1 + f_a) and C_Ld by (1 + f_d).

    Parameters
    ----------
    params : AirframeParams
        Nominal airframe.
    lift_slope_fraction : float
        f_a; -0.4 is the paper's -40 %.
    control_lift_slope_fraction : float
        f_d.

    Returns
    -------
    AirframeParams
        A copy with the three slopes scaled; the rest nominal.

    Raises
    ------
    ValueError
        If a fraction is -1 or below (a coefficient would vanish or change sign).
    """
    f_a = float(lift_slope_fraction)
    f_d = float(control_lift_slope_fraction)
    if f_a <= -1.0 or f_d <= -1.0:
        raise ValueError(f"dispersion fractions must be > -1 (coefficients keep their sign), got {f_a}, {f_d}")
    return dataclasses.replace(
        params,
        lift_slope_per_rad=params.lift_slope_per_rad * (1.0 + f_a),
        moment_slope_per_rad=params.moment_slope_per_rad * (1.0 + f_a),
        control_lift_slope_per_rad=params.control_lift_slope_per_rad * (1.0 + f_d),
    )


def case_fractions(name: str) -> tuple[float, float]:
    """(f_a, f_d) of a named case; see the module docstring for the names.

    Parameters
    ----------
    name : str
        ``'nominal'``, ``'plusNN'``, ``'minusNN'`` or a grid name ``'cla+NN_cld-MM'``.

    Returns
    -------
    tuple of (float, float)
        The fractions f_a (C_La, and C_Ma with it) and f_d (C_Ld).

    Raises
    ------
    TypeError
        If ``name`` is not a str.
    ValueError
        If it is no case name.
    """
    if not isinstance(name, str):
        raise TypeError(f"dispersion case name must be a str, got {type(name).__name__}")
    if name == "nominal":
        return (0.0, 0.0)
    match = _BOTH_NAME.fullmatch(name)
    if match:
        sign = 1.0 if match.group(1) == "plus" else -1.0
        fraction = sign * int(match.group(2)) / 100.0
        return (fraction, fraction)
    match = _GRID_NAME.fullmatch(name)
    if match:
        return (int(match.group(1)) / 100.0, int(match.group(2)) / 100.0)
    raise ValueError(
        f"unknown dispersion case {name!r}; use 'nominal', 'plus40', 'minus40' or a grid name like 'cla+40_cld-40'"
    )


def grid_case_name(lift_slope_percent: int, control_lift_slope_percent: int) -> str:
    """Grid name for whole percentages, e.g. (40, -40) -> 'cla+40_cld-40'.

    Parameters
    ----------
    lift_slope_percent : int
        The change of C_La (and C_Ma), %.
    control_lift_slope_percent : int
        The change of C_Ld, %.

    Returns
    -------
    str
        The case's name.
    """
    return f"cla{int(lift_slope_percent):+d}_cld{int(control_lift_slope_percent):+d}"


def standard_case_names(cfg: dict) -> tuple[str, ...]:
    """The paper's cases from [dispersion]: nominal, plus, minus, then the 3x3 grid.

    The fractions come from lift_slope_fraction and control_lift_slope_fraction
    (0.4 each, Sec. 4) and are named in whole percent.

    Parameters
    ----------
    cfg : dict
        The whole parsed airframe TOML (its [dispersion] table is read).

    Returns
    -------
    tuple of str
        ``'nominal'``, ``'plusNN'`` and ``'minusNN'`` (only when both fractions are the
        same), then the nine grid names, C_La's change outermost.
    """
    disp = cfg["dispersion"]
    pct_a = round(100.0 * float(disp["lift_slope_fraction"]))
    pct_d = round(100.0 * float(disp["control_lift_slope_fraction"]))
    names = ["nominal"]
    if pct_a == pct_d:
        names += [f"plus{pct_a}", f"minus{pct_a}"]
    names += [grid_case_name(a, d) for a in (-pct_a, 0, pct_a) for d in (-pct_d, 0, pct_d)]
    return tuple(names)


def airframe_for_case(params: AirframeParams, name: str) -> AirframeParams:
    """Airframe of a named dispersion case.

    Parameters
    ----------
    params : AirframeParams
        Nominal airframe.
    name : str
        A case name, as for `case_fractions`.

    Returns
    -------
    AirframeParams
        The dispersed airframe.
    """
    return dispersed_airframe(params, *case_fractions(name))
