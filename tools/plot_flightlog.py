#!/usr/bin/env python3
"""Read a flight log written by `flightsw run`: summary, CSV export, plots.

    python tools/plot_flightlog.py flight.log                 # summary on stdout
    python tools/plot_flightlog.py flight.log --plot out.png  # pitch, rate, fins, mode, timing
    python tools/plot_flightlog.py flight.log --csv out.csv   # every column, one row per cycle

The format is described in flightsw/app/flight_log.py: a JSON header (field names,
units, run metadata) and one fixed-size record per control cycle. A log cut off
by a SIGKILL or a power loss reads up to its last whole record.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from flightsw.app.flight_log import read_flight_log  # noqa: E402

MODE_NAMES = {0: "boot", 1: "standby", 2: "active", 3: "failsafe"}


def summary(header: dict, cols: dict) -> str:
    n = len(cols["cycle"])
    lines = [f"{n} cycles, {header['record_size']} B each"
             + (f", {header['torn_bytes']} torn bytes at the end" if header.get("torn_bytes") else "")]
    for k, v in header.get("meta", {}).items():
        lines.append(f"  {k}: {v}")
    if n == 0:
        return "\n".join(lines)
    mode = cols["mode"]
    changes = np.flatnonzero(np.diff(mode)) + 1
    lines.append("mode changes: " + ", ".join(
        f"{MODE_NAMES.get(int(mode[i]), mode[i])} at {cols['flight_time_s'][i]:.2f} s" for i in changes[:20])
        + (" ..." if len(changes) > 20 else ""))
    for m, name in MODE_NAMES.items():
        count = int(np.sum(mode == m))
        if count:
            lines.append(f"  {name:9s} {count} cycles")
    lat = cols["latency_ns"][cols["latency_ns"] >= 0] / 1e3
    if lat.size:
        lines.append(f"gyro in -> FIN_CMD out: p50 {np.percentile(lat, 50):.1f} us, "
                     f"p99 {np.percentile(lat, 99):.1f} us, max {lat.max():.1f} us")
    ex = cols["prev_exec_ns"][1:] / 1e3
    if ex.size:
        lines.append(f"control cycle execution: p50 {np.percentile(ex, 50):.1f} us, "
                     f"p99 {np.percentile(ex, 99):.1f} us, max {ex.max():.1f} us")
    lines.append(f"samples missing: {int(np.sum(cols['sample_fresh'] == 0))}, "
                 f"watchdog releases: {int(np.sum(cols['watchdog']))}")
    return "\n".join(lines)


def plot(cols: dict, path: str, title: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = cols["flight_time_s"]
    fig, axes = plt.subplots(5, 1, figsize=(9, 11), sharex=True)
    axes[0].plot(t, cols["reference_rad"], "k", lw=0.8, label="reference")
    axes[0].plot(t, cols["pitch_rad"], label="pitch (integrated gyro)")
    axes[0].plot(t, cols["estimated_pitch_rad"], "--", lw=0.8, label="y^_p (Eq. 23)")
    axes[0].set_ylabel("rad")
    axes[0].legend(fontsize=8)
    axes[1].plot(t, cols["gyro_rate_rad_s"], lw=0.8)
    axes[1].set_ylabel("gyro rad/s")
    axes[2].plot(t, cols["command_rad"], lw=0.8, label="u before limit")
    for i in range(1, 5):
        axes[2].plot(t, cols[f"fin{i}_rad"], lw=0.8, label=f"fin {i} (FIN_CMD)")
    axes[2].set_ylabel("rad")
    axes[2].legend(fontsize=7, ncol=5)
    axes[3].step(t, cols["mode"], where="post")
    axes[3].set_yticks(list(MODE_NAMES), list(MODE_NAMES.values()))
    axes[3].set_ylabel("mode")
    lat = np.where(cols["latency_ns"] >= 0, cols["latency_ns"] / 1e3, np.nan)
    axes[4].plot(t, lat, ".", ms=1.5, label="gyro in -> FIN_CMD out")
    axes[4].plot(t, cols["prev_exec_ns"] / 1e3, ".", ms=1.5, label="cycle execution")
    axes[4].set_ylabel("us")
    axes[4].set_yscale("log")
    axes[4].legend(fontsize=8)
    axes[4].set_xlabel("flight time  s")
    axes[0].set_title(title)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("log", help="flight log file")
    ap.add_argument("--plot", metavar="PNG", help="write a figure")
    ap.add_argument("--csv", metavar="CSV", help="write every column as CSV")
    args = ap.parse_args(argv)
    try:
        header, cols = read_flight_log(args.log)
    except (OSError, ValueError) as exc:
        print(f"plot_flightlog: {exc}", file=sys.stderr)
        return 2
    print(summary(header, cols))
    if args.csv:
        names = header["fields"]
        np.savetxt(args.csv, np.column_stack([cols[n].astype(float) for n in names]), delimiter=",",
                   header=",".join(names), comments="", fmt="%.9g")
    if args.plot:
        plot(cols, args.plot, f"flight log {args.log}")
        print(f"plot: {args.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
