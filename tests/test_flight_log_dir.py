"""The log directory onboard: new names that never overwrite, retention, the size cap and the
free-space guard that stop logging but not the flight, and `flightsw log list/summary/export`.

Real files and real `flightsw run` processes (virtual bus, wall clock, no gyro: standby);
the write error is the kernel's own (RLIMIT_FSIZE: a short write, then EFBIG).
"""

import json
import math
import os
import resource
import shutil
import signal
import subprocess
import sys

import pytest

from flightsw.app.flight_log import FIELD_NAMES, MAGIC, RECORD, FlightLogWriter, read_flight_log
from flightsw.app.log_store import LOG_NAME, log_name, logs_in, open_new_log, prune

REPO = __import__("pathlib").Path(__file__).resolve().parent.parent
DURATION_S = 2.0
#: A 2 s wall-clock run: 200 releases of 10 ms; a stalled host may slip some (counted).
EXPECTED_CYCLES = round(DURATION_S / 0.01)


def _record(k):
    values = {n: 0 for n in FIELD_NAMES}
    values.update(cycle=k, flight_time_s=0.01 * k, release_ns=10_000_000 * k, gyro_seq=-1, mode=1,
                  gyro_rate_rad_s=float("nan"), command_rad=float("nan"))
    return [values[n] for n in FIELD_NAMES]


def _header_size(path):
    data = path.read_bytes()
    return data.index(b"\n", len(MAGIC)) + 1


def _fake_log(directory, stamp, pid, size=100):
    path = directory / f"flight-{stamp}-{pid}.log"
    path.write_bytes(b"x" * size)
    return path


def _flightsw(tmp_path, *extra, channel, preexec_fn=None):
    summary = tmp_path / f"{channel}.json"
    out = subprocess.run([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                          "--can-channel", f"{channel}{os.getpid()}", "--clock", "wall",
                          "--duration", str(DURATION_S), "--summary-json", str(summary),
                          "--set", "realtime.lock_memory=false", *extra],
                         cwd=tmp_path, capture_output=True, text=True, timeout=120, preexec_fn=preexec_fn)
    return out, (json.loads(summary.read_text()) if summary.exists() else None)


def _flew_to_the_end(out, summary):
    assert out.returncode == 0, out.stderr[-3000:]
    ex = summary["executive"]
    assert summary["cycles"] + ex["cycle_slips"] >= EXPECTED_CYCLES - 1, out.stderr[-3000:]
    assert summary["cycles"] <= EXPECTED_CYCLES + 1


# ---------------------------------------------------------------- names, retention


def test_timestamped_names_never_overwrite(tmp_path):
    meta = {"started_unix_s": 1797343392.5}
    first, _ = open_new_log(tmp_path, meta, keep_newest=10, max_total_bytes=0)
    for k in range(5):
        first.write(*_record(k))
    # someone else's file under the next name, and a second writer in the same second, same pid
    taken = tmp_path / log_name(meta["started_unix_s"], os.getpid(), 2)
    taken.write_bytes(b"not ours")
    second, _ = open_new_log(tmp_path, meta, keep_newest=10, max_total_bytes=0)
    second.write(*_record(0))
    first.close()
    second.close()
    assert first.path.name == f"flight-20261215T140312Z-{os.getpid()}.log"
    assert second.path.name == f"flight-20261215T140312Z-{os.getpid()}-3.log"
    assert LOG_NAME.match(first.path.name) and LOG_NAME.match(second.path.name)
    assert taken.read_bytes() == b"not ours"
    assert len(read_flight_log(first.path)[1]["cycle"]) == 5
    assert len(read_flight_log(second.path)[1]["cycle"]) == 1
    with pytest.raises(FileExistsError):  # exclusive: an existing file is refused, not truncated
        FlightLogWriter(first.path, exclusive=True)
    assert len(read_flight_log(first.path)[1]["cycle"]) == 5


def test_two_runs_in_the_same_second_get_two_files(tmp_path):
    """Two `flightsw run` processes started together: two files (their pids differ)."""
    logs = tmp_path / "logs"
    procs = [subprocess.Popen([sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
                               "--can-channel", f"same{k}{os.getpid()}", "--clock", "wall", "--duration", "0.3",
                               "--set", "realtime.lock_memory=false", "--log-dir", str(logs)],
                              cwd=tmp_path, stderr=subprocess.PIPE, text=True) for k in range(2)]
    errs = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    names = [p.name for p in logs_in(logs)]
    assert len(names) == 2 and all(LOG_NAME.match(n) for n in names)
    for name in names:
        header, cols = read_flight_log(logs / name)
        assert header["torn_bytes"] == 0 and len(cols["cycle"]) > 0


def test_retention_by_count_and_by_size_only_matching_files(tmp_path):
    old = [_fake_log(tmp_path, f"2026010{d}T120000Z", 100 + d, size=1000) for d in range(1, 7)]
    others = [tmp_path / "flight.log", tmp_path / "notes.txt", tmp_path / "flight-2026.log",
              tmp_path / "flight-20260101T120000Z-1.log.bak"]
    for p in others:
        p.write_bytes(b"y" * 5000)
    (tmp_path / "flight-20250101T000000Z-1.log").mkdir()  # a directory with a log's name: not a log
    # by count: room for the new one, so keep_newest - 1 remain
    removed = prune(tmp_path, keep_newest=5, max_total_bytes=0)
    assert removed == old[:2]
    assert logs_in(tmp_path) == old[2:]
    # by size: the old ones' total within the limit (2 x 1000 B <= 2500 B), oldest first
    removed = prune(tmp_path, keep_newest=50, max_total_bytes=2500)
    assert removed == old[2:4]
    assert logs_in(tmp_path) == old[4:]
    assert all(p.exists() for p in others) and (tmp_path / "flight-20250101T000000Z-1.log").is_dir()
    # open_new_log prunes before it opens: keep_newest=1 leaves only the new log
    writer, removed = open_new_log(tmp_path, {"started_unix_s": 1797343392.0}, keep_newest=1,
                                   max_total_bytes=0)
    writer.close()
    assert removed == old[4:] and logs_in(tmp_path) == [writer.path]
    assert all(p.exists() for p in others)


def test_retention_orders_by_the_name_time_then_mtime(tmp_path):
    a = _fake_log(tmp_path, "20260101T120000Z", 900)
    b = _fake_log(tmp_path, "20260101T120000Z", 100)  # same second, later file, smaller pid
    c = _fake_log(tmp_path, "20251231T235959Z", 5)
    os.utime(a, ns=(1_000_000_000, 1_000_000_000))
    os.utime(b, ns=(2_000_000_000, 2_000_000_000))
    os.utime(c, ns=(3_000_000_000, 3_000_000_000))  # mtime later, but its name says older
    assert logs_in(tmp_path) == [c, a, b]


# ---------------------------------------------------------------- stopping cleanly (writer)


def test_free_space_check_stops_cleanly_and_reads_back(tmp_path):
    told = []
    w = FlightLogWriter(tmp_path / "f.log", min_free_bytes=1)  # 1 B free needed: fine
    w.on_stop = told.append
    for k in range(30):
        w.write(*_record(k))
    assert w.check_space() is None and not told
    st = os.statvfs(tmp_path)
    w.min_free_bytes = st.f_bavail * st.f_frsize * 2 + 10**9  # more than this file system has
    reason = w.check_space()
    assert reason and reason.startswith("disk space low (") and "MB free <" in reason
    assert told == [reason]
    w.write(*_record(30))  # after the stop: nothing, no error
    w.close()
    assert w.records == 30 and told == [reason]
    header, cols = read_flight_log(w.path)
    assert header["torn_bytes"] == 0 and cols["cycle"].tolist() == list(range(30))


_FSIZE_CHILD = r"""
import resource, signal, sys
from flightsw.app.flight_log import FlightLogWriter, FIELD_NAMES
signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # EFBIG as an error, not a signal
limit = int(sys.argv[2])
resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
w = FlightLogWriter(sys.argv[1])
w.on_stop = lambda r: print("stopped:", r)
for k in range(1000):
    w.write(*([k] + [0] * (len(FIELD_NAMES) - 1)))
w.close()
print("records", w.records)
"""


def test_a_write_error_mid_flight_stops_logging_without_a_partial_record(tmp_path):
    """The kernel refuses the file past RLIMIT_FSIZE: first a short write, then EFBIG."""
    path = tmp_path / "f.log"
    probe = FlightLogWriter(tmp_path / "probe.log")
    probe.close()
    header_size = _header_size(tmp_path / "probe.log")
    limit = header_size + 40 * RECORD.size + RECORD.size // 2  # inside the 41st record
    out = subprocess.run([sys.executable, "-c", _FSIZE_CHILD, str(path), str(limit)], cwd=REPO,
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert "stopped: short write" in out.stdout and "records 40" in out.stdout
    header, cols = read_flight_log(path)
    assert header["torn_bytes"] == 0 and cols["cycle"].tolist() == list(range(40))
    assert path.stat().st_size == header_size + 40 * RECORD.size


# ---------------------------------------------------------------- flightsw run


@pytest.fixture(scope="module")
def capped_run(tmp_path_factory):
    """A 2 s flight into a log directory with 3 old logs (keep 3 -> 1 removed), its log capped at 10 kB."""
    tmp = tmp_path_factory.mktemp("capped")
    logs = tmp / "logs"
    logs.mkdir()
    old = [_fake_log(logs, f"2026010{d}T120000Z", d) for d in range(1, 4)]
    (logs / "notes.txt").write_text("keep me")
    out, summary = _flightsw(tmp, "--log-dir", "logs", "--set", "log.max_file_mb=0.01",
                             "--set", "log.keep_newest=3", channel="cap")
    return tmp, logs, old, out, summary


def test_size_cap_smaller_than_the_flight(capped_run):
    tmp, logs, old, out, summary = capped_run
    _flew_to_the_end(out, summary)
    log = summary["log"]
    path = tmp / log["path"]
    assert path.parent == logs and LOG_NAME.match(path.name)
    assert log["stopped"].startswith("log file size cap reached (0.01 MB")
    header, cols = read_flight_log(path)
    size = path.stat().st_size
    assert header["torn_bytes"] == 0 and size <= 10_000 and size + RECORD.size > 10_000
    assert len(cols["cycle"]) == log["records"] == summary["log_records"] < summary["cycles"]
    assert cols["cycle"].tolist() == list(range(log["records"]))  # every record up to the stop
    assert "WARNING flight log stopped: log file size cap reached" in out.stderr
    assert "stopped early: log file size cap reached" in out.stderr


def test_retention_at_start_of_a_run(capped_run):
    tmp, logs, old, out, summary = capped_run
    assert summary["log"]["removed"] == [old[0].name]
    assert not old[0].exists() and old[1].exists() and old[2].exists()
    assert (logs / "notes.txt").read_text() == "keep me"
    assert f"log retention: removed 1 old log(s) from logs: {old[0].name}" in out.stderr


def test_free_space_guard_stops_logging_at_start_flight_goes_on(tmp_path):
    st = os.statvfs(tmp_path)
    free_mb = st.f_bavail * st.f_frsize / 1e6
    out, summary = _flightsw(tmp_path, "--log", "f.log", "--set", f"log.min_free_mb={2 * free_mb + 1000:.0f}",
                             channel="full")
    _flew_to_the_end(out, summary)
    assert summary["log"]["stopped"].startswith("disk space low (")
    assert summary["log"]["records"] == 0
    header, cols = read_flight_log(tmp_path / "f.log")
    assert header["torn_bytes"] == 0 and len(cols["cycle"]) == 0
    assert "WARNING flight log stopped: disk space low" in out.stderr


def test_a_write_error_in_flight_stops_logging_flight_goes_on(tmp_path):
    """RLIMIT_FSIZE on the whole flightsw process: its log meets a real short write, then EFBIG."""
    limit = 20_000  # the summary JSON (about 3 kB) stays below it

    def limit_files():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))

    out, summary = _flightsw(tmp_path, "--log-dir", "logs", channel="efbig", preexec_fn=limit_files)
    _flew_to_the_end(out, summary)
    stopped = summary["log"]["stopped"]
    assert stopped.startswith("short write") or stopped.startswith("write error"), stopped
    path = tmp_path / summary["log"]["path"]
    header, cols = read_flight_log(path)
    assert header["torn_bytes"] == 0 and len(cols["cycle"]) == summary["log"]["records"] > 0
    assert path.stat().st_size <= limit
    assert "WARNING flight log stopped:" in out.stderr


def test_a_log_dir_that_cannot_be_created_is_one_line_and_exit_3(tmp_path):
    (tmp_path / "afile").write_text("a file, not a directory")
    for bad in ("afile/logs", "afile"):
        out, summary = _flightsw(tmp_path, "--log-dir", bad, channel="bad")
        assert out.returncode == 3 and summary is None
        lines = [ln for ln in out.stderr.splitlines() if "log directory" in ln]
        assert len(lines) == 1 and lines[0].startswith(f"flightsw run: cannot start: log directory {bad}: "), \
            out.stderr
        assert "Traceback" not in out.stderr


# ---------------------------------------------------------------- flightsw log


def _log_cmd(*args, cwd):
    return subprocess.run([sys.executable, "-m", "flightsw", "log", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=120)


def test_log_list_summary_export_on_real_logs(capped_run, tmp_path):
    tmp, logs, old, out, summary = capped_run
    mine = tmp / summary["log"]["path"]
    d = tmp_path / "logs"
    d.mkdir()
    shutil.copy(mine, d / mine.name)
    torn = d / "flight-20261215T000000Z-1.log"
    torn.write_bytes(mine.read_bytes() + b"\x01\x02\x03")  # as a SIGKILL mid-write leaves it
    (d / "notes.txt").write_text("not a log")
    listed = _log_cmd("list", "logs", "--json", cwd=tmp_path)
    assert listed.returncode == 0, listed.stderr
    rows = {r["name"]: r for r in json.loads(listed.stdout)["logs"]}
    assert set(rows) == {mine.name, torn.name}
    records = summary["log"]["records"]
    assert rows[mine.name]["records"] == rows[torn.name]["records"] == records
    assert rows[mine.name]["status"] == "complete" and rows[torn.name]["status"] == "truncated"
    assert rows[mine.name]["size_bytes"] == mine.stat().st_size
    assert math.isclose(rows[mine.name]["duration_s"], (records - 1) * 0.01, abs_tol=0.05)
    table = _log_cmd("list", "logs", cwd=tmp_path)
    assert table.returncode == 0 and mine.name in table.stdout and "truncated" in table.stdout
    assert "logs (given): 2 flight log(s)" in table.stdout

    s = _log_cmd("summary", str(mine), "--json", cwd=tmp)
    assert s.returncode == 0, s.stderr
    doc = json.loads(s.stdout)
    assert doc["records"] == records and doc["modes"] == {"standby": records}
    assert doc["max_abs_pitch_error_rad"] is None and doc["meta"]["clock"] == "wall"
    text = _log_cmd("summary", str(mine), cwd=tmp)
    assert text.returncode == 0 and f"{records} records" in text.stdout and "never active" in text.stdout

    e = _log_cmd("export", str(mine), "--csv", "out.csv", "--json", "out.json", cwd=tmp_path)
    assert e.returncode == 0, e.stderr
    rows_csv = (tmp_path / "out.csv").read_text().splitlines()
    assert rows_csv[0].split(",") == list(FIELD_NAMES) and len(rows_csv) == records + 1
    exported = json.loads((tmp_path / "out.json").read_text())
    _, cols = read_flight_log(mine)
    assert exported["columns"]["cycle"] == cols["cycle"].tolist()
    assert exported["columns"]["command_rad"][0] is None  # NaN: not active

    bad = _log_cmd("summary", "notes.txt", cwd=d)
    assert bad.returncode == 2 and "not a flight log" in bad.stderr
    none = _log_cmd("export", str(mine), cwd=tmp_path)
    assert none.returncode == 2 and "--csv" in none.stderr


def test_log_list_default_dir_is_the_configs(tmp_path):
    config = tmp_path / "flight.toml"
    config.write_text((REPO / "flightsw/configs/flight.toml").read_text()
                      .replace('directory = ""', 'directory = "mylogs"')
                      .replace('airframe = "airframe.toml"', f'airframe = "{REPO}/flightsw/configs/airframe.toml"'))
    (tmp_path / "mylogs").mkdir()
    w = FlightLogWriter(tmp_path / "mylogs" / log_name(1797343392.0, 7), {"started_unix_s": 1797343392.0})
    w.write(*_record(0))
    w.close()
    out = _log_cmd("list", "--config", str(config), cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "mylogs ([log].directory of" in out.stdout and w.path.name in out.stdout
    assert "2026-12-15T14:03:12Z" in out.stdout


# ---------------------------------------------------------------- a real small file system


_IN_TMPFS = r"""
mnt=$1; size=$2; out=$3; shift 3
mount -t tmpfs -o size="$size" tmpfs "$mnt" || exit 97
"$@"; rc=$?
cp -a "$mnt/logs" "$out/" || exit 98
exit $rc
"""


def _flightsw_on_tmpfs(tmp_path, size, *extra, channel):
    """`flightsw run --log-dir` on a tmpfs of ``size`` in a private mount namespace (gone with it):
    the log is copied out before. Skipped where mounting is not permitted."""
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    summary = tmp_path / "s.json"
    cmd = ["unshare", "-m", "--propagation", "private", "sh", "-c", _IN_TMPFS, "sh", str(mnt), size,
           str(tmp_path), sys.executable, "-m", "flightsw", "run", "--can-interface", "virtual",
           "--can-channel", f"{channel}{os.getpid()}", "--clock", "wall", "--duration", str(DURATION_S),
           "--summary-json", str(summary), "--set", "realtime.lock_memory=false",
           "--log-dir", str(mnt / "logs"), *extra]
    try:
        out = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
    except FileNotFoundError:
        pytest.skip("no unshare here")
    if out.returncode == 97 or "unshare failed" in out.stderr:
        pytest.skip(f"cannot mount a tmpfs here: {out.stderr.strip()[-300:]}")
    assert out.returncode != 98, out.stderr
    summary_doc = json.loads(summary.read_text()) if summary.exists() else None
    logs = sorted((tmp_path / "logs").iterdir()) if (tmp_path / "logs").is_dir() else []
    return out, summary_doc, logs


def test_a_full_file_system_mid_flight_stops_logging_flight_goes_on(tmp_path):
    """A 16 kB tmpfs holds about 95 records of a 200-cycle flight: the kernel's ENOSPC (or a
    short write first), no free-space threshold (min_free_mb = 0) to see it coming."""
    out, summary, logs = _flightsw_on_tmpfs(tmp_path, "16k", "--set", "log.min_free_mb=0", channel="enospc")
    _flew_to_the_end(out, summary)
    stopped = summary["log"]["stopped"]
    assert stopped.startswith("short write") or "No space left on device" in stopped, stopped
    assert len(logs) == 1
    header, cols = read_flight_log(logs[0])
    records = summary["log"]["records"]
    assert header["torn_bytes"] == 0 and cols["cycle"].tolist() == list(range(records))
    assert 0 < records < summary["cycles"]
    assert "WARNING flight log stopped:" in out.stderr


def test_free_space_falling_in_flight_is_seen_by_the_1_hz_check(tmp_path):
    """128 kB tmpfs, stop below 110 kB free: fine at the first check (cycle 50, <= 3 pages used),
    below it by the second (cycle 150, >= 5 pages): logging stops there, the flight goes on."""
    out, summary, logs = _flightsw_on_tmpfs(tmp_path, "128k", "--set", "log.min_free_mb=0.11", channel="low")
    _flew_to_the_end(out, summary)
    assert summary["log"]["stopped"].startswith("disk space low (")
    records = summary["log"]["records"]
    assert 51 < records < summary["cycles"]  # not at start, not at the first check: a later one
    header, cols = read_flight_log(logs[0])
    assert header["torn_bytes"] == 0 and cols["cycle"].tolist() == list(range(records))
    assert "WARNING flight log stopped: disk space low" in out.stderr
