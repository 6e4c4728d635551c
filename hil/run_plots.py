"""PNG plots of one ``hil run``: what the simulator's truth and the flight log say happened.

``response.png`` (four panels, one time axis): pitch reference, true pitch
and the flight software's pitch estimate; true pitch rate and the gyro value
sent; fin commands (FIN_CMD, as logged by the flight software) and the
measured fin positions; the flight software's mode. ``latency.png``: the
gyro -> fin latency inside the flight software and the simulator's round
trip, as histograms.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from flightsw.control.modes import Mode

__all__ = ["write_run_plots"]


def _mpl():
    import matplotlib

    matplotlib.use("Agg")  # files only, never a window
    import matplotlib.pyplot as plt

    return plt


def _flight_software_time(cols, trace, time_mode: str) -> np.ndarray:
    """Simulated time of each flight-log record.

    Lockstep: the flight software's own flight time, which is the sample
    counter. Real time: its cycle release mapped onto the simulator's sample
    send times (both processes read one CLOCK_MONOTONIC), because after a
    gyro gap the flight time counts watchdog cycles and the gap both.
    """
    sent_ns = trace["sample_sent_ns"]
    ok = sent_ns > 0
    if time_mode == "lockstep" or ok.sum() < 2:
        return cols["flight_time_s"]
    return np.interp(cols["release_ns"].astype(float), sent_ns[ok], trace["sample_t_s"][ok])


def write_run_plots(scenario, paths, out_dir: str | Path) -> list[str]:
    """Write the run's figures into ``out_dir``.

    Parameters
    ----------
    scenario : hil.scenario.Scenario
        The scenario flown (its schedule, dropouts, names).
    paths : hil.run_commands.RunPaths
        Where the run's trace and flight log are.
    out_dir : path
        Where the PNG files go (made).

    Returns
    -------
    list of str
        The files written: ``response.png``, ``latency.png``.
    """
    from flightsw.app.flight_log import read_flight_log
    from hil.sim.truth import load_trace

    plt = _mpl()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta, tr = load_trace(paths.sim_trace)
    cols = read_flight_log(paths.flight_log)[1] if Path(paths.flight_log).is_file() else None
    return [_response_png(plt, scenario, meta, tr, cols, out_dir), _latency_png(plt, scenario, tr, cols, out_dir)]


def _response_png(plt, scenario, meta, tr, cols, out_dir: Path) -> str:
    """``response.png``: pitch, pitch rate, fins and mode on one time axis."""
    fig, axes = plt.subplots(4, 1, figsize=(10, 11), sharex=True,
                             gridspec_kw={"height_ratios": [3, 2, 3, 1]})
    flown = None
    if cols is not None:
        # every record from the first sample on (watchdog records carry no sample)
        started = np.arange(cols["gyro_seq"].size) >= np.argmax(cols["gyro_seq"] >= 0)
        flown = (_flight_software_time(cols, tr, scenario.time_mode), started)
    _pitch_panel(axes[0], scenario, tr, cols, flown)
    _rate_panel(axes, scenario, tr)
    _fins_panel(axes[2], meta, tr, cols, flown)
    ax = axes[3]
    if flown is not None:
        tf, started = flown
        ax.step(tf[started], cols["mode"][started], where="post", lw=1)
        ax.set_yticks([int(m) for m in Mode], [m.name for m in Mode], fontsize=7)
    ax.set_ylabel("mode")
    ax.set_xlabel("simulated time [s]")
    fig.tight_layout()
    path = out_dir / "response.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def _pitch_panel(ax, scenario, tr, cols, flown) -> None:
    """The reference, the true pitch and the flight software's estimate."""
    t = tr["t_s"]
    ref_t = [p[0] for p in scenario.schedule] + [max(t[-1], scenario.schedule[-1][0])]
    ref_v = [p[1] for p in scenario.schedule] + [scenario.schedule[-1][1]]
    ax.step(ref_t, ref_v, where="post", color="k", lw=1, ls="--", label="reference")
    ax.plot(t, tr["theta_rad"], lw=1.2, label="pitch (simulator truth)")
    if flown is not None:
        tf, started = flown
        ax.plot(tf[started], cols["pitch_rad"][started], lw=0.8, alpha=0.8,
                label="pitch estimate (flight software)")
    ax.set_ylabel("pitch [rad]")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"hil run {scenario.name}: {scenario.law}, {scenario.dispersion_case}, {scenario.time_mode}")


def _rate_panel(axes, scenario, tr) -> None:
    """The true pitch rate and the gyro values sent; the dropout windows shaded on every panel."""
    ax = axes[1]
    ax.plot(tr["t_s"], tr["omega_rad_s"], lw=1, label="pitch rate (truth)")
    sent = tr["sample_sent"] > 0
    ax.plot(tr["sample_t_s"][sent], tr["sample_gyro_rad_s"][sent], ".", ms=1.5, label="gyro sent")
    for a, b in scenario.gyro_dropout_s:
        for axis in axes:
            axis.axvspan(a, b, color="r", alpha=0.12)
    ax.set_ylabel("pitch rate [rad/s]")
    ax.legend(loc="upper right", fontsize=8)


def _fins_panel(ax, meta, tr, cols, flown) -> None:
    """Measured fin positions, the FIN_CMDs logged, and the fin limit where it matters."""
    t = tr["t_s"]
    fins = tr["fins_rad"]
    for i in range(4):
        ax.plot(t, fins[:, i], lw=1, label=f"fin {i + 1} position")
    if flown is not None:
        tf, started = flown
        for i in range(4):
            ax.step(tf[started], cols[f"fin{i + 1}_rad"][started], where="post",
                    lw=0.6, ls=":", color=f"C{i}")
        ax.plot([], [], ls=":", color="grey", label="FIN_CMD (dotted)")
    limit = meta.get("fin_limit_rad")
    biggest = max(np.abs(fins).max(), np.abs(ax.get_ylim()).max() * 0.9)
    if limit and biggest > 0.5 * limit:  # the limit lines only where they matter, not squash the plot
        ax.axhline(limit, color="r", lw=0.6, label="fin limit")
        ax.axhline(-limit, color="r", lw=0.6)
    ax.set_ylabel("fins [rad]")
    ax.legend(loc="upper right", fontsize=8, ncol=3)


def _latency_png(plt, scenario, tr, cols, out_dir: Path) -> str:
    """``latency.png``: the flight software's gyro -> FIN_CMD latency and the simulator's round trip."""
    fig, ax = plt.subplots(figsize=(8, 4))
    if cols is not None:
        lat = cols["latency_ns"]
        lat = lat[lat >= 0] / 1e6
        if lat.size:
            ax.hist(lat, bins=80, alpha=0.6, label=f"flight software gyro rx -> FIN_CMD tx (p99 "
                                                    f"{np.percentile(lat, 99):.3f} ms)")
    rx = tr["sample_answered"] > 0
    rt = (tr["sample_answer_rx_ns"][rx] - tr["sample_sent_ns"][rx])[1:] / 1e6  # not the start-up handshake
    if rt.size:
        ax.hist(rt, bins=80, alpha=0.6, label=f"simulator gyro tx -> FIN_CMD rx (p99 {np.percentile(rt, 99):.3f} ms)")
    ax.set_yscale("log")
    ax.set_xlabel("latency [ms]")
    ax.set_ylabel("samples")
    ax.legend(fontsize=8)
    ax.set_title(f"gyro -> fin latency, {scenario.time_mode}")
    fig.tight_layout()
    path = out_dir / "latency.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)
