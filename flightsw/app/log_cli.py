"""``flightsw log``: list, summarise and export the flight logs of a log directory.

    flightsw log list [DIR]                 # name, start, duration, records, size, complete/truncated
    flightsw log summary FILE [--json]      # meta, duration, modes seen, max |pitch error|, timing
    flightsw log export FILE --csv OUT      # every column, one row per cycle (and/or --json OUT)

``list`` reads only each file's header and its first and last records; the
others read the whole file with :func:`flightsw.app.flight_log.read_flight_log`.
Paths are the caller's (relative to the working directory). ``list``'s default
directory is ``[log].directory`` of the flight config (``--config``), else the
working directory; it says which.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from flightsw.app.flight_log import MAGIC, RECORD, read_flight_log
from flightsw.base.errors import ConfigError, FlightSwError
from flightsw.control.modes import Mode

#: The log's ``mode`` values (flightsw.control.modes.Mode) and their names.
MODE_NAMES = {int(m): m.name.lower() for m in Mode}


def log_info(path: str | Path) -> dict[str, Any]:
    """What ``flightsw log list`` shows of one log, from its header and its first and last records.

    Parameters
    ----------
    path : str or Path
        A flight log.

    Returns
    -------
    dict
        ``name``, ``started_utc`` (ISO 8601, or "?"), ``duration_s`` (first to
        last release), ``records``, ``size_bytes``, ``torn_bytes`` and
        ``status``: "complete", or "truncated" when the last record is partial.

    Raises
    ------
    ConfigError
        Not a flight log.
    OSError
        The file cannot be read.
    """
    path = Path(path)
    with path.open("rb") as fh:
        head = fh.read(65536)
        if not head.startswith(MAGIC) or b"\n" not in head[len(MAGIC):]:
            raise ConfigError(f"{path}: not a flight log (bad magic)")
        end = head.index(b"\n", len(MAGIC))
        header = json.loads(head[len(MAGIC):end])
        size = path.stat().st_size
        body = size - (end + 1)
        rsize = header["record_size"]
        records, torn = divmod(body, rsize)
        duration_s = 0.0
        if records and header.get("struct") == RECORD.format and rsize == RECORD.size:
            fh.seek(end + 1)
            first = RECORD.unpack(fh.read(rsize))
            fh.seek(end + 1 + (records - 1) * rsize)
            last = RECORD.unpack(fh.read(rsize))
            i = header["fields"].index("release_ns")
            duration_s = (last[i] - first[i]) * 1e-9
    started = header.get("meta", {}).get("started_unix_s")
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(started)) if started is not None else "?"
    return {"name": path.name, "started_utc": stamp, "duration_s": duration_s, "records": records,
            "size_bytes": size, "torn_bytes": torn, "status": "truncated" if torn else "complete"}


def _is_flight_log(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            return fh.read(len(MAGIC)) == MAGIC
    except OSError:
        return False


def log_summary(path: str | Path) -> dict[str, Any]:
    """``flightsw log summary``: what a flight log says about its run.

    Parameters
    ----------
    path : str or Path
        A flight log.

    Returns
    -------
    dict
        ``file``, ``meta``, ``records``, ``torn_bytes``, ``duration_s``,
        ``modes`` (cycles per mode seen), ``mode_changes`` (mode and flight
        time, first 20), ``max_abs_pitch_error_rad`` (reference minus
        integrated pitch while active; None if never active),
        ``max_abs_fin_rad``, ``samples_missing``, ``watchdog_releases`` and
        ``latency_us`` / ``exec_us`` (p50, p99, max; None without data).
    """
    import numpy as np

    header, cols = read_flight_log(path)
    n = len(cols["cycle"])
    mode = cols["mode"]

    def pct(values) -> dict[str, float] | None:
        if not values.size:
            return None
        return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
                "max": float(values.max())}

    active = mode == 2
    err = np.abs(cols["reference_rad"] - cols["pitch_rad"])[active]
    fins = np.column_stack([cols[f"fin{k}_rad"] for k in range(1, 5)]) if n else np.zeros((0, 4))
    changes = (np.flatnonzero(np.diff(mode)) + 1) if n else np.zeros(0, dtype=int)
    return {
        "file": str(path), "meta": header.get("meta", {}), "records": n, "torn_bytes": header["torn_bytes"],
        "duration_s": float((cols["release_ns"][-1] - cols["release_ns"][0]) * 1e-9) if n else 0.0,
        "modes": {MODE_NAMES.get(int(m), str(int(m))): int(np.sum(mode == m)) for m in np.unique(mode)},
        "mode_changes": [(MODE_NAMES.get(int(mode[i]), str(int(mode[i]))), float(cols["flight_time_s"][i]))
                         for i in changes[:20]],
        "max_abs_pitch_error_rad": float(err.max()) if err.size else None,
        "max_abs_fin_rad": float(np.abs(fins).max()) if n else None,
        "samples_missing": int(np.sum(cols["sample_fresh"] == 0)),
        "watchdog_releases": int(np.sum(cols["watchdog"])),
        "latency_us": pct(cols["latency_ns"][cols["latency_ns"] >= 0] / 1e3),
        "exec_us": pct(cols["prev_exec_ns"][1:] / 1e3),
    }


def _format_summary(s: dict[str, Any]) -> str:
    lines = [f"{s['file']}: {s['records']} records, {s['duration_s']:.2f} s"
             + (f", {s['torn_bytes']} torn bytes at the end" if s["torn_bytes"] else "")]
    lines += [f"  {k}: {v}" for k, v in s["meta"].items()]
    lines.append("modes: " + ", ".join(f"{k} {v} cycles" for k, v in s["modes"].items()))
    if s["mode_changes"]:
        lines.append("mode changes: " + ", ".join(f"{m} at {t:.2f} s" for m, t in s["mode_changes"]))
    e = s["max_abs_pitch_error_rad"]
    lines.append("max |pitch error| while active: " + (f"{e:.5f} rad" if e is not None else "never active"))
    if s["max_abs_fin_rad"] is not None:
        lines.append(f"max |fin|: {s['max_abs_fin_rad']:.5f} rad")
    lines.append(f"samples missing: {s['samples_missing']}, watchdog releases: {s['watchdog_releases']}")
    for key, label in (("latency_us", "gyro in -> FIN_CMD out"), ("exec_us", "control cycle execution")):
        if s[key]:
            lines.append(f"{label}: p50 {s[key]['p50']:.1f} us, p99 {s[key]['p99']:.1f} us, "
                         f"max {s[key]['max']:.1f} us")
    return "\n".join(lines)


def _cmd_list(args: argparse.Namespace) -> int:
    if args.dir is not None:
        directory, why = Path(args.dir), "given"
    else:
        from flightsw.app.config import load_flight
        cfg = load_flight(args.config)
        directory = Path(cfg.log.directory or ".")
        why = f"[log].directory of {cfg.source}" if cfg.log.directory else \
            f"the working directory ([log].directory of {cfg.source} is empty)"
    if not directory.is_dir():
        raise ConfigError(f"{directory}: no such directory ({why})")
    infos = []
    for p in sorted(directory.iterdir()):
        if p.is_file() and _is_flight_log(p):
            try:
                infos.append(log_info(p))
            except (ConfigError, OSError, ValueError, KeyError) as exc:
                infos.append({"name": p.name, "status": f"unreadable: {exc}"})
    infos.sort(key=lambda i: (i.get("started_utc", ""), i["name"]))
    if args.json:
        print(json.dumps({"directory": str(directory), "logs": infos}, indent=1))
        return 0
    print(f"{directory} ({why}): {len(infos)} flight log(s)")
    if infos:
        print(f"{'name':40s} {'start (UTC)':20s} {'duration':>9s} {'records':>8s} {'size':>10s}  status")
    for i in infos:
        if "records" not in i:
            print(f"{i['name']:40s} {i['status']}")
            continue
        print(f"{i['name']:40s} {i['started_utc']:20s} {i['duration_s']:8.2f}s {i['records']:8d} "
              f"{i['size_bytes']:10d}  {i['status']}")
    return 0


def _cmd_summary(args: argparse.Namespace) -> int:
    s = log_summary(args.file)
    print(json.dumps(s, indent=1) if args.json else _format_summary(s))
    return 0


def _json_value(v: float | int) -> float | int | None:
    return None if isinstance(v, float) and not math.isfinite(v) else v


def _cmd_export(args: argparse.Namespace) -> int:
    if not (args.csv or args.json):
        raise ConfigError("flightsw log export: give --csv OUT and/or --json OUT")
    header, cols = read_flight_log(args.file)
    names = header["fields"]
    n = len(cols[names[0]]) if names else 0
    if args.csv:
        import numpy as np
        np.savetxt(args.csv, np.column_stack([cols[k].astype(float) for k in names]) if n
                   else np.zeros((0, len(names))), delimiter=",", header=",".join(names), comments="",
                   fmt="%.17g")
        print(f"{args.csv}: {n} rows")
    if args.json:
        doc = {"header": header, "columns": {k: [_json_value(v) for v in cols[k].tolist()] for k in names}}
        with open(args.json, "w") as fh:
            json.dump(doc, fh, allow_nan=False)
        print(f"{args.json}: {n} records")
    return 0


def add_log_arguments(p: argparse.ArgumentParser) -> None:
    """Add ``flightsw log``'s subcommands (list, summary, export) to a parser.

    Parameters
    ----------
    p : argparse.ArgumentParser
        The ``log`` subcommand's parser; each of its subcommands sets ``log_func``.
    """
    sub = p.add_subparsers(dest="log_command", required=True, metavar="ACTION")
    q = sub.add_parser("list", help="the flight logs of a directory: start, duration, records, size, status")
    q.add_argument("dir", nargs="?", metavar="DIR",
                   help="default: [log].directory of the flight config, else the working directory")
    q.add_argument("--config", metavar="F", help="flight config whose [log].directory is the default DIR")
    q.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    q.set_defaults(log_func=_cmd_list)
    q = sub.add_parser("summary", help="one log: meta, duration, modes, max |pitch error|, timing")
    q.add_argument("file", metavar="FILE", help="a flight log")
    q.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    q.set_defaults(log_func=_cmd_summary)
    q = sub.add_parser("export", help="one log's records as CSV and/or JSON")
    q.add_argument("file", metavar="FILE", help="a flight log")
    q.add_argument("--csv", metavar="OUT", help="every column, one row per record")
    q.add_argument("--json", metavar="OUT", help="the header and every column (NaN as null)")
    q.set_defaults(log_func=_cmd_export)


def log_from_args(args: argparse.Namespace) -> int:
    """Run one ``flightsw log`` subcommand.

    Parameters
    ----------
    args : argparse.Namespace
        The options of :func:`add_log_arguments`.

    Returns
    -------
    int
        0 on success; 2 for a file that is not a flight log or a bad option,
        3 for a file or directory that cannot be read (one line on stderr).
    """
    try:
        return args.log_func(args)
    except FlightSwError as exc:
        print(f"flightsw log: {exc.label}: {exc}", file=sys.stderr)
        return exc.exit_status
    except OSError as exc:
        print(f"flightsw log: {exc}", file=sys.stderr)
        return 3
