"""``hil faults``: fly the fault scenarios, and sweeps of a fault's intensity, and write one report.

Each case is one ``hil run`` (the simulator, the unmodified flight software and
``hil inject`` on one bus, scored as usual). The report is one table, printed
and written as ``faults.md`` and ``faults.json`` in ``--out``:

fault, intensity, detected as (the rejection kinds the flight software
counted, watchdog cycles without a sample, the actuator monitor's reports,
the bus-health judge's worst status),
time to detect (fault start -> first failsafe cycle; for a fin-servo fault,
-> the actuator monitor's first report), time in
failsafe, worst pitch error (truth, from the fault's start on), foreign gyro
samples used, verdict (the scenario's criteria).

``--sweep-babble 50,200,1000,5000`` flies the babbling-node scenario once per
rate and plots the worst pitch error, the time to detect and the time in
failsafe against the rate (``faults_babble.png``); ``--sweep-ber
1e-4,1e-3,1e-2`` does the same for the bit-error rate on the gyro's frames
(``faults_ber.png``). By default the lockstep
scenarios are flown (fast, independent of the machine); ``--realtime`` adds
the real-time ones (20 s each).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from hil.scenario import SCENARIO_DIR, load_scenario

#: The scenarios the sweeps vary: [faults.injector].rate_hz, [faults.gyro].bit_error_rate.
BABBLE_TEMPLATE = "faults/babble_5000"
BER_TEMPLATE = "faults/bit_errors_lockstep"


def fault_cases(realtime: bool) -> list[str]:
    """The fault scenarios to fly, by name.

    Parameters
    ----------
    realtime : bool
        Include the real-time scenarios.

    Returns
    -------
    list of str
        ``faults/<name>`` for each scenario file.
    """
    names = []
    for path in sorted((SCENARIO_DIR / "faults").glob("*.toml")):
        name = f"faults/{path.stem}"
        if realtime or load_scenario(name).time_mode == "lockstep":
            names.append(name)
    return names


def run_case(name: str, out_dir: Path, rate_hz: float | None = None, ber: float | None = None) -> dict[str, Any]:
    """Fly one case with ``hil run`` and return its row of the report.

    Parameters
    ----------
    name : str
        Scenario name or path.
    out_dir : Path
        The run's output directory.
    rate_hz : float, optional
        Overrides the injector's rate.
    ber : float, optional
        Overrides the gyro frames' bit-error rate.

    Returns
    -------
    dict
        The report's columns for this case (and ``summary``, the run's whole summary).
    """
    cmd = [sys.executable, "-m", "hil", "run", name, "--out", str(out_dir), "--no-progress"]
    if rate_hz is not None:
        cmd += ["--injector-rate", repr(rate_hz)]
    if ber is not None:
        cmd += ["--gyro-ber", repr(ber)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    summary_path = out_dir / "summary.json"
    if not summary_path.is_file():
        return {"fault": name, "intensity": rate_hz, "verdict": f"RUN FAILED ({proc.returncode})",
                "error": (proc.stderr.strip().splitlines() or [""])[-1]}
    summary = json.loads(summary_path.read_text())
    res = summary.get("results", {})
    sc = summary["scenario"]
    gyro = sc.get("gyro_faults") or {}
    counters = (res.get("flightsw") or {}).get("can", {})
    kind, intensity = fault_kind(sc)
    return {
        "fault": sc["name"], "kind": kind, "intensity": intensity,
        "ber": gyro.get("bit_error_rate"),
        "time_mode": sc["time_mode"],
        "detected_as": detected_as(res),
        "stream_invalid": counters.get("stream_invalid"),
        "time_to_detect_s": res.get("time_to_detect_s"), "time_in_failsafe_s": res.get("time_in_failsafe_s"),
        "worst_pitch_error_rad": res.get("worst_pitch_error_rad"),
        "foreign_samples_used": res.get("foreign_samples_used"),
        "verdict": "PASS" if summary.get("passed") else "FAIL", "out_dir": str(out_dir),
    }


def fault_kind(sc: dict[str, Any]) -> tuple[str, Any]:
    """The fault of a scenario and its intensity, as the report names them.

    Parameters
    ----------
    sc : dict
        The scenario as ``summary.json`` holds it (:meth:`hil.scenario.Scenario.to_dict`).

    Returns
    -------
    (kind, intensity) : tuple
        E.g. ``("babble", 5000.0)``, ``("delayed frames", "10 periods")``, ``("servo stuck", "fin 1")``.
    """
    inj = sc.get("injector") or {}
    gyro = sc.get("gyro_faults") or {}
    servo = sc.get("servo_faults") or {}
    off = sc.get("bus_off") or {}
    load = sc.get("load") or {}
    if inj:
        if inj["kind"] == "error_frames":
            return "controller error frames", f"{inj.get('controller_state')}, {inj['duration_s']:g} s"
        if inj["kind"] == "counter_insert":
            return "counter insert", inj.get("rate_hz")
        return inj["kind"], (inj.get("rate_hz") if inj["kind"] != "replay" else f"delay {inj.get('delay_s')} s")
    if load:
        return "CPU and memory load", (f"{load['cpu_workers']} CPU x {load['cpu_load_percent']} %, "
                                       f"{load['vm_workers']} x {load['vm_bytes_mib']} MiB, {load['duration_s']:g} s")
    if servo:
        extra = f", slew {servo['slew_rad_s']:g} rad/s" if servo["kind"] == "slow" else ""
        return f"servo {servo['kind']}", f"fin {servo['fin']}{extra}, {servo['duration_s']:g} s"
    if off:
        return f"{off['node']} bus-off", f"{off['duration_s']:g} s"
    if gyro.get("delay_periods"):
        return "delayed frames", f"{gyro['delay_periods']} periods, {gyro['duration_s']:g} s"
    if gyro.get("stuck"):
        return "stuck gyro", f"{gyro['duration_s']:g} s"
    if gyro.get("bias_step_rad_s"):
        return "gyro bias step", f"{gyro['bias_step_rad_s']:g} rad/s, {gyro['duration_s']:g} s"
    if gyro.get("bit_error_rate"):
        return "bit errors", f"BER {gyro['bit_error_rate']:g}"
    if gyro:
        return "drops", f"p_drop {gyro.get('drop_probability', 0):g}"
    if sc.get("gyro_dropout_s"):
        return "gyro dropout", f"{len(sc['gyro_dropout_s'])} window(s)"
    return "none", None


#: The flight software's rejection counters that say how a gyro fault was seen.
REJECTION_KINDS = ("crc", "length", "stale_counter", "range", "wrong_sequence", "implausible", "insertion",
                   "stuck", "over_rate")


def detected_as(res: dict[str, Any]) -> str:
    """Which rules fired: the largest rejection counts, watchdog cycles, the actuator monitor's reports.

    Parameters
    ----------
    res : dict
        A run's ``results`` (:func:`hil.scoring.score_run`).

    Returns
    -------
    str
        E.g. ``"insertion 9, wrong_sequence 1, bus FAULT"``, ``"fin not following 1"``, or
        ``"nothing detected"``.
    """
    fcc = res.get("flightsw") or {}
    counters = fcc.get("can", {})
    found = sorted(((counters.get(k, 0), k) for k in REJECTION_KINDS if counters.get(k)), reverse=True)
    parts = [f"{k} {n}" for n, k in found[:3]]
    if res.get("watchdog_releases"):
        parts.append(f"no sample (watchdog cycles) {res['watchdog_releases']}")
    monitor = fcc.get("actuator_monitor") or {}
    for key, text in (("fin_not_following", "fin not following"), ("fin_pos_lost", "FIN_POS lost")):
        if monitor.get(key):
            parts.append(f"{text} {monitor[key]}")
    bus = fcc.get("bus_health") or {}
    if bus.get("worst") not in (None, "OK"):
        parts.append(f"bus {bus['worst']}")
    return ", ".join(parts) or "nothing detected"


def _fmt(v: Any, spec: str = ".3g") -> str:
    if v is None:
        return "-"
    return format(v, spec) if isinstance(v, float) else str(v)


def format_table(rows: list[dict[str, Any]]) -> str:
    """The report as a Markdown table.

    Parameters
    ----------
    rows : list of dict
        One per case (`run_case`).

    Returns
    -------
    str
        The table.
    """
    head = ("fault", "kind", "intensity (frames/s, or as named)", "time mode", "detected as", "time to detect (s)",
            "time in failsafe (s)", "worst pitch error (rad)", "foreign samples used", "verdict")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join((
            r["fault"], _fmt(r.get("kind")), _fmt(r.get("intensity")), _fmt(r.get("time_mode")),
            r.get("detected_as", r.get("error", "")),
            _fmt(r.get("time_to_detect_s")), _fmt(r.get("time_in_failsafe_s")),
            _fmt(r.get("worst_pitch_error_rad")), _fmt(r.get("foreign_samples_used")), r["verdict"])) + " |")
    return "\n".join(lines)


def plot_sweep(rows: list[dict[str, Any]], path: Path, key: str = "intensity",
               xlabel: str = "babbling node on 0x100, frames/s") -> None:
    """Worst pitch error, time to detect and time in failsafe against a fault's intensity.

    Parameters
    ----------
    rows : list of dict
        The sweep's cases.
    path : Path
        The PNG to write.
    key : str
        The row's column that is the intensity (``intensity``: frames/s; ``ber``).
    xlabel : str
        What the intensity is.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ok = [r for r in rows if isinstance(r.get(key), float) and r[key] > 0]
    rates = [r[key] for r in ok]
    fig, axes = plt.subplots(3, 1, figsize=(7, 8), sharex=True)
    for ax, key, label in zip(axes, ("worst_pitch_error_rad", "time_to_detect_s", "time_in_failsafe_s"),
                              ("worst pitch error (rad)", "time to detect (s)", "time in failsafe (s)")):
        ax.plot(rates, [r.get(key) if r.get(key) is not None else float("nan") for r in ok], "o-")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
    axes[0].axhline(0.03, color="r", lw=0.8, ls="--", label="criterion")
    axes[0].legend()
    axes[-1].set_xscale("log")
    axes[-1].set_xlabel(xlabel)
    fig.suptitle("A fault's intensity against the gyro stream's protection")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Fill the ``hil faults`` (sub)parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The parser.
    """
    p.add_argument("scenarios", nargs="*", metavar="SCENARIO",
                   help="fault scenarios to fly (default: every one in configs/scenarios/faults/)")
    p.add_argument("--realtime", action="store_true", help="include the real-time scenarios (20 s each)")
    p.add_argument("--sweep-babble", metavar="RATES",
                   help=f"comma-separated frame rates for {BABBLE_TEMPLATE} (e.g. 50,200,1000,5000)")
    p.add_argument("--sweep-ber", metavar="RATES",
                   help=f"comma-separated bit-error rates for {BER_TEMPLATE} (e.g. 1e-4,1e-3,3e-3,1e-2)")
    p.add_argument("--out", default="out/faults", metavar="DIR", help="report and runs (default out/faults)")


def main(args: argparse.Namespace) -> int:
    """Run ``hil faults``.

    Parameters
    ----------
    args : argparse.Namespace
        As parsed by :func:`add_arguments`'s parser.

    Returns
    -------
    int
        0 when every case passed, 1 when one failed, 2 on bad arguments.
    """
    out = Path(args.out)
    sweeps = {}
    for flag, text in (("--sweep-babble", args.sweep_babble), ("--sweep-ber", args.sweep_ber)):
        try:
            sweeps[flag] = [float(x) for x in text.split(",")] if text else []
        except ValueError:
            print(f"hil faults: {flag} {text!r}: expected numbers separated by commas", file=sys.stderr)
            return 2
    cases: list[tuple[str, float | None, float | None]] = [
        (n, None, None) for n in (args.scenarios or fault_cases(args.realtime))]
    cases += [(BABBLE_TEMPLATE, r, None) for r in sweeps["--sweep-babble"]]
    cases += [(BER_TEMPLATE, None, b) for b in sweeps["--sweep-ber"]]
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for i, (name, rate, ber) in enumerate(cases, 1):
        label = (name if rate is None and ber is None
                 else f"{name} at {rate:g} frames/s" if rate is not None else f"{name} at BER {ber:g}")
        print(f"hil faults: [{i}/{len(cases)}] {label} ...", file=sys.stderr, flush=True)
        suffix = "" if rate is None and ber is None else f"_{rate:g}" if rate is not None else f"_ber{ber:g}"
        row = run_case(name, out / (Path(name).name + suffix), rate, ber)
        row["sweep"] = "babble" if rate is not None else "ber" if ber is not None else None
        rows.append(row)
        print(f"hil faults: [{i}/{len(cases)}] {label}: {row['verdict']}", file=sys.stderr, flush=True)
    table = format_table(rows)
    (out / "faults.md").write_text(table + "\n")
    (out / "faults.json").write_text(json.dumps(rows, indent=1, default=str))
    print(table)
    if sweeps["--sweep-babble"]:
        plot_sweep([r for r in rows if r["sweep"] == "babble"], out / "faults_babble.png")
        print(f"plot: {out / 'faults_babble.png'}")
    if sweeps["--sweep-ber"]:
        plot_sweep([r for r in rows if r["sweep"] == "ber"], out / "faults_ber.png", key="ber",
                   xlabel="bit-error rate on the gyro's frames")
        print(f"plot: {out / 'faults_ber.png'}")
    return 0 if all(r["verdict"] == "PASS" for r in rows) else 1
