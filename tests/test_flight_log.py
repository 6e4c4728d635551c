import math
import subprocess
import sys

import numpy as np

from flightsw.app.flight_log import FIELD_NAMES, FlightLogWriter, deterministic_digest, read_flight_log

REPO = __import__("pathlib").Path(__file__).resolve().parent.parent


def _record(k, seq=None):
    values = {n: 0 for n in FIELD_NAMES}
    values.update(cycle=k, flight_time_s=0.01 * k, gyro_seq=k % 256 if seq is None else seq,
                  gyro_rate_rad_s=math.sin(k), mode=2, command_rad=float("nan"), latency_ns=1000 + k)
    return [values[n] for n in FIELD_NAMES]


def test_round_trip_and_torn_record(tmp_path):
    path = tmp_path / "f.log"
    w = FlightLogWriter(path, meta={"run": "test"})
    for k in range(300):
        w.write(*_record(k))
    w.close()
    # a process killed mid-write leaves part of a record
    with open(path, "ab") as fh:
        fh.write(b"\x01\x02\x03")
    header, cols = read_flight_log(path)
    assert header["meta"] == {"run": "test"} and header["torn_bytes"] == 3
    assert len(cols["cycle"]) == 300
    np.testing.assert_array_equal(cols["gyro_rate_rad_s"], np.sin(np.arange(300)))
    assert np.all(np.isnan(cols["command_rad"]))


def test_digest_ignores_timing_but_not_data(tmp_path):
    def write(path, latency_offset, rate_change=0.0, lead_in=0):
        w = FlightLogWriter(path)
        for k in range(lead_in):
            w.write(*_record(k, seq=-1))  # before the first sample: not compared
        for k in range(100):
            r = _record(k)
            r[FIELD_NAMES.index("latency_ns")] += latency_offset
            r[FIELD_NAMES.index("gyro_rate_rad_s")] += rate_change if k == 50 else 0.0
            w.write(*r)
        w.close()
        return deterministic_digest(path)
    a = write(tmp_path / "a", 0)
    assert write(tmp_path / "b", 777, lead_in=5) == a
    assert write(tmp_path / "c", 0, rate_change=1e-12) != a


def test_plot_tool_reads_summarises_and_plots(tmp_path):
    path = tmp_path / "f.log"
    w = FlightLogWriter(path)
    for k in range(200):
        w.write(*_record(k))
    w.close()
    out = subprocess.run([sys.executable, "tools/plot_flightlog.py", str(path), "--plot",
                          str(tmp_path / "f.png"), "--csv", str(tmp_path / "f.csv")],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "200 cycles" in out.stdout
    assert (tmp_path / "f.png").read_bytes()[:4] == b"\x89PNG"
    rows = (tmp_path / "f.csv").read_text().splitlines()
    assert rows[0].split(",") == list(FIELD_NAMES) and len(rows) == 201
    bad = subprocess.run([sys.executable, "tools/plot_flightlog.py", str(tmp_path / "f.csv")],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "not a flight log" in bad.stderr
