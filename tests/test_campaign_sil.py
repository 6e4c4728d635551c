"""hil campaign --tier sil: each case a lockstep `hil run` of the real processes, in a network namespace of its own.

Short flights and two cases: each case is three processes (hil run, hil sim,
flightsw run) and the machine is shared. `hil run --netns fresh` makes the
namespace itself, so these tests need `unshare` (skipped without it), not
tools/netns-run.
"""

from __future__ import annotations

import dataclasses
import subprocess
import sys
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from test_campaign import ALL_DISPERSED, _raw, _write
from test_sil import QUANTISATION_BOUND_RAD

from flightsw.control.airframe import load_airframe
from hil.campaign.cluster import dask_client
from hil.campaign.file import campaign_from_dict, draw_case, load_campaign
from hil.campaign.offline import case_plant, run_case
from hil.campaign.runner import run_campaign
from hil.campaign.sil import sil_task
from hil.offline import StepScenario, run_closed_loop
from hil.sim.truth import load_trace

REPO = Path(__file__).resolve().parent.parent
pytest.importorskip("dask.distributed")


@pytest.fixture(scope="module", autouse=True)
def _namespaces():
    from hil.netns import _probe_unshare
    try:
        _probe_unshare()
    except RuntimeError as exc:
        pytest.skip(str(exc))


def _campaign(tmp_path: Path, **changes):
    raw = _raw(cases=2, controllers=["dmpfc"], tier="sil",
               reference={"size_rad": 0.02, "step_time_s": 0.5, "duration_s": 3.0}, **changes)
    return load_campaign(_write(tmp_path, "sil_small", raw))


def _comparable(rows):
    # repr: NaN (no settling within the flight) equals itself there
    return [repr({k: v for k, v in r.items() if k not in ("wall_time_s", "worker")}) for r in rows]


def test_sil_rows_do_not_depend_on_the_workers(tmp_path):
    campaign = _campaign(tmp_path)
    runs = {}
    for n in (1, 2):
        summary = run_campaign(campaign, tmp_path / f"w{n}", workers=n, progress=False, map_resolution=0,
                               plots=False)
        from hil.campaign.rows import rows_fingerprint
        from hil.campaign.store import ResultStore
        runs[n] = ResultStore(tmp_path / f"w{n}" / campaign.name, rows_fingerprint(campaign), "parquet").read()
        assert summary["workers"] == n
    one, two = runs[1], runs[2]
    assert all(r["error"] == "" and r["verdict"] in ("pass", "fail") for r in one), one
    assert all(len(r["flight_log_digest"]) == 64 and len(r["digest"]) == 16 for r in one)
    assert one[0]["flight_log_digest"] != one[1]["flight_log_digest"]  # two draws, two flights
    assert _comparable(one) == _comparable(two)  # same metrics, same digests, bit for bit
    assert {r["worker"] for r in two} != {r["worker"] for r in one}
    assert all(r["rerun"].endswith("--tier sil") for r in one)


def test_a_failing_sil_case_is_recorded_with_its_rerun_command(tmp_path):
    campaign = _campaign(tmp_path, debug={"raise_on_cases": [1]})
    row, = sil_task(campaign, "dmpfc", 1)
    assert row["verdict"] == "error"
    assert "hil run exited 2" in row["error"] and "debug" in row["error"], row["error"]
    assert row["rerun"] == f"hil campaign rerun {campaign.source} 1 --tier sil"
    # The recorded command reruns it alone, through the same path, and says why it fails.
    out = subprocess.run([sys.executable, "-m", "hil", "campaign", "rerun", campaign.source, "1", "--tier", "sil",
                          "--out", str(tmp_path / "rerun")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert out.returncode == 3, out.stderr
    assert "hil run exited 2" in out.stdout
    assert (tmp_path / "rerun" / campaign.name / "rerun-1" / "case-000001-dmpfc" / "case.toml").is_file()


def test_offline_and_sil_tiers_agree_on_the_same_draw(tmp_path):
    raw = _raw(cases=1, controllers=["dmpfc"], tier="sil",
               reference={"size_rad": 0.02, "step_time_s": 0.5, "duration_s": 4.0})
    # Every quantity dispersed, but the servo rate limit wide enough not to hide the loop.
    raw["dispersions"] = dict(ALL_DISPERSED, servo_rate_limit_rad_s={"distribution": "uniform", "low": 0.5,
                                                                       "high": 2.0})
    campaign = campaign_from_dict(raw, str(tmp_path / "agree.toml"), "agree")
    draw = draw_case(campaign, 0)
    row, = sil_task(campaign, "dmpfc", 0, keep_dir=str(tmp_path / "keep"))
    assert row["error"] == "", row["error"]
    _, trace = load_trace(tmp_path / "keep" / "case-000000-dmpfc" / "run" / "sim_trace.npz")
    keep = trace["t_s"] > 0.0
    cfg = load_airframe()
    ref = campaign.reference
    scenario = StepScenario(ref.size_rad, ref.step_time_s, ref.duration_s)
    offline, offline_m = run_case(cfg, "dmpfc", draw, scenario, campaign.seed, 0)
    np.testing.assert_array_equal(trace["t_s"][keep], offline.t)
    theta = trace["theta_rad"][keep]
    # One plant: the simulator flies the draw's plant with the case's noise stream (before any
    # fin has moved, its gyro samples are the offline loop's, to the frame's 1e-6 rad/s quantum) ...
    quantised = run_closed_loop(cfg, "dmpfc", "nominal", scenario, quantum_rad=1e-4, gyro_quantum_rad_s=1e-6,
                                plant=case_plant(cfg, draw, campaign.seed, 0))
    np.testing.assert_allclose(trace["sample_gyro_rad_s"][:2], quantised.gyro[:2], rtol=0, atol=5.1e-7)
    # ... and the tiers agree within the CAN quantisation bound hil run states (tests/test_sil.py),
    # though the real flight software also holds its fins at zero for its first 10 cycles in
    # STANDBY (auto-arm), which the offline loop does not model (with an initial pitch rate and
    # gyro noise that shows; in the nominal case nothing moves then).
    assert np.max(np.abs(theta - offline.theta)) <= QUANTISATION_BOUND_RAD
    assert row["stable"] == offline_m["stable"] and abs(row["overshoot_pct"] - offline_m["overshoot_pct"]) <= 0.5


def test_the_printed_dashboard_serves_a_page():
    pytest.importorskip("bokeh")
    client, cluster = dask_client(None, 1)
    try:
        link = client.dashboard_link
        assert link.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(link, timeout=30) as page:
            body = page.read().decode(errors="replace")
            assert page.status == 200 and "Dask" in body
    finally:
        client.close()
        cluster.close()


def test_a_sil_campaign_refuses_what_it_cannot_fly(tmp_path):
    from flightsw.base.schema import ConfigError
    from hil.campaign.sil import check_sil_campaign
    campaign = dataclasses.replace(_campaign(tmp_path), tuning="aggressive")
    with pytest.raises(ConfigError, match="tuning"):
        check_sil_campaign(campaign)
