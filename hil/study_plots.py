"""PNG figures of ``hil study``: the paper's Fig. 3-7 and the +-40 % grid."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import control
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from flightsw.control.airframe import AirframeConfig  # noqa: E402
from flightsw.control.linear_model import body_coefficients, body_rate_tf, process_rate_tf  # noqa: E402
from hil.offline import StepScenario, open_loop_step  # noqa: E402

COLORS = {"dmpfc": "tab:blue", "compensator": "tab:red"}
CASE_STYLE = {"nominal": "-", "plus40": "--", "minus40": ":"}
CASE_LABEL = {"nominal": "nominal", "plus40": "+40 %", "minus40": "-40 %"}


def _save(fig, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def fig3_frequency_response(cfg: AirframeConfig, path: Path) -> str:
    """Fig. 3: the frequency response of the whole process and of the body alone.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config (nominal).
    path : Path
        The PNG written.

    Returns
    -------
    str
        ``path``.

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Fig. 3; Eq. 9 (the body's rate transfer function), Eq. 12 (the whole process).
    """
    w = np.logspace(-1, 3, 800)
    fig, (ax_m, ax_p) = plt.subplots(2, 1, figsize=(7.5, 6), sharex=True)
    for sys_, label, style in ((process_rate_tf(cfg), "G_r = G_a G_rb G_s e^{-sT_d} (Eq. 12)", "-"),
                               (body_rate_tf(body_coefficients(cfg.airframe, cfg.environment)),
                                "G_rb body only (Eq. 9)", "--")):
        resp = sys_(1j * w)
        ax_m.semilogx(w, 20 * np.log10(np.abs(resp)), style, label=label)
        ax_p.semilogx(w, np.degrees(np.unwrap(np.angle(resp))), style, label=label)
    ax_m.axvline(2.1, color="grey", lw=0.8, ls=":")
    ax_m.text(2.2, ax_m.get_ylim()[0] + 3, "2.1 rad/s (paper)", color="grey", fontsize=8)
    ax_m.set_ylabel("|Omega_s / delta|  dB")
    ax_p.set_ylabel("phase  deg")
    ax_p.set_xlabel("frequency  rad/s")
    ax_m.set_title("Fig. 3: frequency response of the whole process (fin command to measured pitch rate)")
    ax_m.grid(True, which="both", alpha=0.3)
    ax_p.grid(True, which="both", alpha=0.3)
    ax_m.legend(fontsize=8)
    return _save(fig, path)


def fig4_open_loop_step(cfg: AirframeConfig, path: Path, fin_step_rad: float = -0.005) -> tuple[str, dict]:
    """Nonlinear open-loop fin step against the linear model of Eq. 12 (small step: they agree).

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config (nominal).
    path : Path
        The PNG written.
    fin_step_rad : float, default -0.005
        The pitch-fin step, rad.

    Returns
    -------
    tuple of (str, dict)
        ``path``, and the comparison: ``fin_step_rad``, ``rms_difference_rad_s``
        and ``relative_rms_difference`` (to the linear response's peak).

    References
    ----------
    I. Škrjanc, A Decomposed-model Predictive Functional Control Approach to Air-vehicle
    Pitch-angle Control, 2006: Fig. 4; Eq. 1-8 (the nonlinear body), Eq. 11-12 (devices and delay).
    """
    step_t = 0.5
    tr = open_loop_step(cfg, fin_step_rad, 5.0, step_time_s=step_t)
    lin = process_rate_tf(cfg)
    t_lin = tr.t_ctrl
    after = t_lin >= step_t - 1e-12
    _, y = control.step_response(lin, T=t_lin[after] - t_lin[after][0])
    y_lin = np.zeros_like(t_lin)
    y_lin[after] = y * fin_step_rad
    rms_diff = float(np.sqrt(np.mean((tr.gyro - y_lin) ** 2)))
    peak = float(np.max(np.abs(y_lin)))
    fig, ax = plt.subplots(figsize=(7.5, 4))
    ax.plot(tr.t_ctrl, tr.gyro, label="nonlinear sim (Eq. 1-8, 11, 12), gyro output")
    ax.plot(t_lin, y_lin, "--", label=f"linear model Eq. 12 (Pade delay); RMS diff {rms_diff:.1e} rad/s")
    ax.set_xlabel("time  s")
    ax.set_ylabel("measured pitch rate  rad/s")
    ax.set_title(f"Fig. 4: open-loop response to a {fin_step_rad} rad pitch-fin step")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path), {"fin_step_rad": fin_step_rad, "rms_difference_rad_s": rms_diff,
                              "relative_rms_difference": rms_diff / peak if peak else math.nan}


def _response_axes(title: str):
    fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    axes[0].set_ylabel("pitch  rad")
    axes[1].set_ylabel("pitch rate  rad/s")
    axes[2].set_ylabel("fin 1 position  rad")
    axes[2].set_xlabel("time  s")
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    return fig, axes


def fig5_nominal(traces, scenario: StepScenario, path: Path) -> str:
    """Fig. 5: the DMPFC and the compensator at nominal parameters.

    Parameters
    ----------
    traces : dict
        `hil.study.run_study`'s traces by ``(law, case)``; the nominal ones are drawn.
    scenario : StepScenario
        The reference step flown.
    path : Path
        The PNG written.

    Returns
    -------
    str
        ``path``.
    """
    fig, axes = _response_axes("Fig. 5: DMPFC and compensator at nominal parameters")
    tr = traces[("dmpfc", "nominal")]
    axes[0].plot(tr.t_ctrl, tr.reference, color="black", lw=0.8, label="reference")
    for law in ("compensator", "dmpfc"):
        tr = traces[(law, "nominal")]
        axes[0].plot(tr.t, tr.theta, color=COLORS[law], label=law)
        axes[1].plot(tr.t, tr.omega, color=COLORS[law], lw=0.8)
        axes[2].plot(tr.t, tr.fins[:, 0], color=COLORS[law], lw=0.8)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def fig_robustness(traces, law: str, number: int, path: Path) -> str:
    """Fig. 6 or 7: one law, designed for nominal, on the nominal, +40 % and -40 % plants.

    Parameters
    ----------
    traces : dict
        `hil.study.run_study`'s traces by ``(law, case)``.
    law : str
        ``"dmpfc"`` (the paper's Fig. 6) or ``"compensator"`` (Fig. 7).
    number : int
        The figure's number in its title.
    path : Path
        The PNG written.

    Returns
    -------
    str
        ``path``.
    """
    fig, axes = _response_axes(f"Fig. {number}: {law} designed for nominal, plant C_La and C_Ld at nominal, "
                               "+40 %, -40 %")
    tr = traces[(law, "nominal")]
    axes[0].plot(tr.t_ctrl, tr.reference, color="black", lw=0.8, label="reference")
    for case in ("nominal", "plus40", "minus40"):
        tr = traces[(law, case)]
        kw = dict(color=COLORS[law], ls=CASE_STYLE[case])
        axes[0].plot(tr.t, np.clip(tr.theta, -0.2, 0.2), label=CASE_LABEL[case], **kw)
        axes[1].plot(tr.t, np.clip(tr.omega, -0.5, 0.5), lw=0.8, **kw)
        axes[2].plot(tr.t, tr.fins[:, 0], lw=0.8, **kw)
    axes[0].legend(fontsize=8)
    return _save(fig, path)


def fig_grid(cases: list[dict[str, Any]], path: Path) -> str:
    """3 x 3 heat maps of the vibration index, settling time written in each cell.

    Parameters
    ----------
    cases : list of dict
        The ``cases`` of `hil.study.run_study`'s result (the grid's among them).
    path : Path
        The PNG written.

    Returns
    -------
    str
        ``path``.
    """
    levels = (-40, 0, 40)
    by = {(c["controller"], c["case"]): c for c in cases}
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    fig.suptitle("C_L_alpha x C_L_delta grid: vibration index (rad/s) and 2 % settling time")
    values = [c["vibration_index"] for c in cases if math.isfinite(c["vibration_index"])]
    vmin, vmax = np.log10(min(values)), np.log10(max(values))
    for ax, law in zip(axes, ("dmpfc", "compensator")):
        grid = np.full((3, 3), np.nan)
        for i, a in enumerate(levels):
            for j, d in enumerate(levels):
                c = by[(law, f"cla{a:+d}_cld{d:+d}")]
                grid[i, j] = np.log10(c["vibration_index"]) if math.isfinite(c["vibration_index"]) else vmax
                st = c["settling_time_s"]
                text = ("UNSTABLE" if not c["stable"]
                        else (f"{st:.1f} s" if math.isfinite(st) else "> run"))
                ax.text(j, i, f"{c['vibration_index']:.1e}\n{text}", ha="center", va="center", fontsize=8,
                        color="white" if grid[i, j] > (vmin + vmax) / 2 else "black")
        im = ax.imshow(grid, vmin=vmin, vmax=vmax, cmap="viridis", origin="lower")
        ax.set_xticks(range(3), [f"{d:+d} %" for d in levels])
        ax.set_yticks(range(3), [f"{a:+d} %" for a in levels])
        ax.set_xlabel("C_L_delta change")
        ax.set_ylabel("C_L_alpha change")
        ax.set_title(law)
    fig.colorbar(im, ax=axes, label="log10 vibration index", shrink=0.8)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def write_study_plots(cfg: AirframeConfig, scenario: StepScenario, traces, cases, directory) -> list[str]:
    """Every figure of ``hil study --plots`` into one directory.

    Parameters
    ----------
    cfg : AirframeConfig
        The airframe config of the study.
    scenario : StepScenario
        The reference step flown.
    traces : dict
        `hil.study.run_study`'s traces by ``(law, case)``.
    cases : list of dict
        The ``cases`` of its result.
    directory : str or Path
        Where the PNGs go (made if missing).

    Returns
    -------
    list of str
        The paths written: Fig. 3-7 and the grid.
    """
    out = Path(directory)
    out.mkdir(parents=True, exist_ok=True)
    paths = [fig3_frequency_response(cfg, out / "fig3_frequency_response.png")]
    p4, _ = fig4_open_loop_step(cfg, out / "fig4_open_loop_step.png")
    paths.append(p4)
    paths.append(fig5_nominal(traces, scenario, out / "fig5_nominal.png"))
    paths.append(fig_robustness(traces, "dmpfc", 6, out / "fig6_dmpfc_robustness.png"))
    paths.append(fig_robustness(traces, "compensator", 7, out / "fig7_compensator_robustness.png"))
    paths.append(fig_grid(cases, out / "grid_vibration_settling.png"))
    return paths
