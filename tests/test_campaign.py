"""hil campaign: campaign files, the batched offline tier against the per-case plant, Dask runs, resume, failures."""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from flightsw.base.schema import ConfigError
from flightsw.control.airframe import load_airframe
from hil.campaign.file import DEFAULT_CAMPAIGN, campaign_from_dict, draw_case, draw_cases, load_campaign
from hil.campaign.offline import run_batch, run_case
from hil.offline import StepScenario

REPO = Path(__file__).resolve().parent.parent
pytest.importorskip("dask.distributed")

#: Every quantity dispersed, the servo rate limit low enough to bind, short flights (fast tests).
ALL_DISPERSED = {
    "lift_slope_fraction": {"distribution": "uniform", "low": -0.4, "high": 0.4},
    "control_lift_slope_fraction": {"distribution": "uniform", "low": -0.4, "high": 0.4},
    "moment_slope_fraction": {"distribution": "normal", "mean": 0.0, "std": 0.1},
    "mass_fraction": {"distribution": "truncated_normal", "mean": 0.0, "std": 0.02, "low": -0.05, "high": 0.05},
    "pitch_inertia_fraction": {"distribution": "uniform", "low": -0.1, "high": 0.1},
    "airspeed_fraction": {"distribution": "uniform", "low": -0.1, "high": 0.1},
    "air_density_fraction": {"distribution": "uniform", "low": -0.18, "high": 0.0},
    "computational_delay_s": {"distribution": "uniform", "low": 0.008, "high": 0.022},
    "servo_bandwidth_fraction": {"distribution": "uniform", "low": -0.2, "high": 0.2},
    "servo_rate_limit_rad_s": {"distribution": "uniform", "low": 0.05, "high": 0.5},
    "gyro_noise_std_rad_s": {"distribution": "uniform", "low": 0.0, "high": 5e-4},
    "gyro_bias_rad_s": {"distribution": "normal", "mean": 0.0, "std": 1e-5},
    "initial_pitch_rate_rad_s": {"distribution": "normal", "mean": 0.0, "std": 0.01},
}


def _raw(**changes):
    raw = {"schema": "campaign/1", "cases": 6, "seed": 11, "controllers": ["dmpfc", "compensator"],
           "reference": {"size_rad": 0.02, "step_time_s": 0.5, "duration_s": 3.0},
           "acceptance": {"must_be_stable": True, "overshoot_pct_max": 40.0},
           "dispersions": ALL_DISPERSED}
    raw.update(changes)
    return raw


def _write(tmp_path: Path, name: str, raw: dict) -> Path:
    import tomllib  # noqa: F401  (the file must parse back as TOML)

    def value(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return f'"{v}"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(v)

    lines = [f"{k} = {value(v)}" for k, v in raw.items() if not isinstance(v, dict)]
    for k, v in raw.items():
        if isinstance(v, dict):
            if k == "dispersions":
                for q, d in v.items():
                    lines += [f"[dispersions.{q}]"] + [f"{kk} = {value(vv)}" for kk, vv in d.items()]
            else:
                lines += [f"[{k}]"] + [f"{kk} = {value(vv)}" for kk, vv in v.items()]
    path = tmp_path / f"{name}.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_shipped_campaign_loads_and_draws_reproducibly():
    c = load_campaign(DEFAULT_CAMPAIGN)
    assert c.name == "paper_dispersions" and c.cases >= 1000 and c.moment_follows_lift
    d = draw_case(c, 7)
    assert draw_case(c, 7) == d                      # the same case, the same draw
    assert d != draw_case(c, 8)
    assert -0.4 <= d["lift_slope_fraction"] <= 0.4 and d["moment_slope_fraction"] == d["lift_slope_fraction"]
    # A draw does not depend on the other quantities: dropping one leaves the rest unchanged.
    raw = _raw()
    fewer = dict(ALL_DISPERSED)
    del fewer["mass_fraction"]
    a, b = draw_case(campaign_from_dict(raw), 3), draw_case(campaign_from_dict(_raw(dispersions=fewer)), 3)
    assert b["mass_fraction"] == 0.0
    assert all(a[k] == b[k] for k in a if k != "mass_fraction")


@pytest.mark.parametrize("change, message", [
    ({"cases": 0}, "cases: 0 out of range"),
    ({"casess": 3}, "unknown key(s) casess"),
    ({"dispersions": {"lift_slope": {"distribution": "uniform", "low": 0.0, "high": 0.1}}},
     "[dispersions.lift_slope]: unknown quantity"),
    ({"dispersions": {"mass_fraction": {"distribution": "uniform", "low": 0.1, "high": -0.1}}},
     "low 0.1 must be < high -0.1"),
    ({"dispersions": {"lift_slope_fraction": {"distribution": "uniform", "low": -1.5, "high": 0.4}}},
     "leave the possible range"),
    ({"dispersions": {"mass_fraction": {"distribution": "normal", "mean": 0.0, "std": 0.5}}},
     "use truncated_normal"),
    ({"dispersions": {"mass_fraction": {"distribution": "truncated_normal", "mean": 0.0, "std": 0.01,
                                        "low": 0.5, "high": 0.6}}}, "holds no probability"),
    ({"dispersions": {"mass_fraction": {"distribution": "uniform", "low": -0.1}}}, "uniform needs high"),
    ({"dispersions": {"mass_fraction": {"distribution": "fixed", "value": 0.0, "std": 1.0}}},
     "std not used by fixed"),
    ({"dispersions": {"mass_fraction": {"distribution": "lognormal"}}}, "is not one of"),
    ({"controllers": ["pid"]}, "'pid' is not one of"),
    ({"reference": {"duration_s": 1.0}}, "[reference].duration_s: 1.0 out of range"),
])
def test_bad_campaign_files_are_config_errors_naming_the_key(tmp_path, change, message):
    raw = _raw(**change)
    with pytest.raises(ConfigError) as info:
        campaign_from_dict(raw, "bad.toml")
    assert message in str(info.value)
    # Through the command: exit 2 and one line naming the file.
    path = _write(tmp_path, "bad", raw)
    from hil.cli import main
    assert main(["campaign", str(path), "--no-progress"]) == 2


def test_cases_override_zero_is_exit_2(capsys):
    from hil.cli import main
    assert main(["campaign", str(DEFAULT_CAMPAIGN), "--cases", "0"]) == 2
    assert "cases" in capsys.readouterr().err


def test_batch_agrees_with_per_case_plant_within_1e9_rad():
    """The vectorised tier flies the same loop as sim.plant.Plant + hil.offline on the same draw."""
    c = campaign_from_dict(_raw(seed=5))
    cfg = load_airframe()
    sc = StepScenario(size_rad=0.02, step_time_s=0.5, duration_s=3.0)
    ids = [0, 3, 4]
    draws = draw_cases(c, ids)
    assert len({round(d["computational_delay_s"], 3) for d in draws}) > 1   # per-case delays differ
    for law in ("dmpfc", "compensator"):
        batch = run_batch(cfg, law, draws, sc, c.seed, ids, return_traces=True)
        for j, (cid, draw) in enumerate(zip(ids, draws)):
            tr, m = run_case(cfg, law, draw, sc, c.seed, cid)
            assert np.max(np.abs(tr.theta - batch["theta"][:, j])) <= 1e-9
            assert np.max(np.abs(tr.omega - batch["omega"][:, j])) <= 1e-9
            bm = batch["metrics"][j]
            assert bm["stable"] == m["stable"]
            for key in ("settling_time_s", "overshoot_pct", "rise_time_s", "vibration_index",
                        "max_fin_rate_rad_s", "fin_limit_fraction"):
                assert bm[key] == pytest.approx(m[key], rel=1e-6, abs=1e-9), (law, cid, key)
    # The rate limit really binds in these draws: without it the fins move faster.
    free = [dict(d, servo_rate_limit_rad_s=math.inf) for d in draws]
    unlimited = run_batch(cfg, "compensator", free, sc, c.seed, ids)["metrics"]
    limited = run_batch(cfg, "compensator", draws, sc, c.seed, ids)["metrics"]
    assert max(m["max_fin_rate_rad_s"] for m in unlimited) > max(m["max_fin_rate_rad_s"] for m in limited)


def test_a_case_flies_the_same_bits_in_any_batch():
    """A case's digest and metrics may not depend on the batch it shares (so not on the number of workers)."""
    c = load_campaign(DEFAULT_CAMPAIGN)
    cfg = load_airframe()
    sc = StepScenario(size_rad=0.02, step_time_s=0.5, duration_s=3.0)
    ids = list(range(40))
    draws = draw_cases(c, ids)
    for law in ("dmpfc", "compensator"):
        whole = run_batch(cfg, law, draws, sc, c.seed, ids)
        for sub in ([0], [1], [5, 6, 7], ids[3:20], [39], ids[::7]):
            part = run_batch(cfg, law, [draws[i] for i in sub], sc, c.seed, sub)
            assert part["digests"] == [whole["digests"][i] for i in sub], (law, sub)
            assert part["metrics"] == [whole["metrics"][i] for i in sub], (law, sub)


def _strip(rows):
    return [{k: v for k, v in r.items() if k not in ("wall_time_s", "worker")} for r in rows]


def test_same_rows_on_1_and_2_workers_and_after_resume(tmp_path):
    from hil.campaign.rows import rows_fingerprint
    from hil.campaign.runner import run_campaign
    from hil.campaign.store import ResultStore
    c = campaign_from_dict(_raw(), str(tmp_path / "c.toml"), "repro")
    opts = dict(processes=False, progress=False, map_resolution=0, plots=False)
    # Run A: 4 cases on 1 worker in batches of 2; then resumed to 6 cases on 2 workers in batches of 3.
    s1 = run_campaign(c.with_changes(cases=4), tmp_path / "a", workers=1, batch_size=2, **opts)
    assert s1["rows_flown_this_run"] == 8 and s1["workers"] == 1
    s2 = run_campaign(c, tmp_path / "a", workers=2, batch_size=3, **opts)
    assert s2["rows_flown_this_run"] == 4                     # only the missing cases 4 and 5
    # Run B: all 6 at once on 2 workers.
    s3 = run_campaign(c, tmp_path / "b", workers=2, batch_size=3, **opts)
    assert s3["rows_flown_this_run"] == 12
    fp = rows_fingerprint(c)
    rows_a = ResultStore(tmp_path / "a" / "repro", fp, "parquet").read()
    rows_b = ResultStore(tmp_path / "b" / "repro", fp, "parquet").read()
    assert len(rows_a) == 12 and _strip(rows_a) == _strip(rows_b)
    assert len({r["worker"] for r in rows_b}) >= 1 and all(r["digest"] for r in rows_b)
    assert (tmp_path / "b" / "repro" / "cases.parquet").exists()
    # An interrupted run (a part lost) resumes with just its rows.
    parts = sorted((tmp_path / "b" / "repro" / "parts").glob("*.parquet"))
    parts[0].unlink()
    s4 = run_campaign(c, tmp_path / "b", workers=1, batch_size=3, **opts)
    assert 0 < s4["rows_flown_this_run"] < 12
    assert _strip(ResultStore(tmp_path / "b" / "repro", fp, "parquet").read()) == _strip(rows_a)
    # Results of another campaign (another seed) are never mixed in.
    with pytest.raises(ConfigError, match="another campaign"):
        run_campaign(c.with_changes(seed=12), tmp_path / "b", workers=1, **opts)
    # The summary: a probability with its Clopper-Pearson interval per controller and criterion.
    p = s3["probabilities"]["dmpfc"]["criteria"]["must_be_stable"]
    assert p["cases"] == 6 and p["ci_low"] <= p["probability"] <= p["ci_high"]
    assert s3["exit_status"] in (0, 1)


def test_a_running_dask_cluster_flies_the_same_rows_as_a_local_one(tmp_path):
    """``--scheduler``: a real scheduler and worker process (loopback), against threads in this process."""
    import json
    import time

    from hil.campaign.rows import rows_fingerprint
    from hil.campaign.runner import run_campaign
    from hil.campaign.store import ResultStore
    path = _write(tmp_path, "cluster", _raw(cases=3))
    c = load_campaign(path)
    address_file = tmp_path / "scheduler.json"
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", "0", "--no-dashboard", "--scheduler-file", str(address_file)],
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not address_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        address = json.loads(address_file.read_text())["address"]
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", "--scheduler-file",
                                   str(address_file), "--host", "127.0.0.1", "--nworkers", "1", "--nthreads", "1",
                                   "--no-dashboard"], cwd=tmp_path, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.DEVNULL)
        proc = subprocess.run([sys.executable, "-m", "hil", "campaign", str(path), "--scheduler", address, "--out",
                               str(tmp_path / "remote"), "--map", "0", "--no-plots", "--no-progress", "--json"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=180)
        assert proc.returncode in (0, 1), proc.stderr[-2000:]
        assert json.loads(proc.stdout)["workers"] == 1
    finally:
        for p in (worker, scheduler):
            if p is not None:
                p.terminate()
                p.wait(timeout=30)
    run_campaign(c, tmp_path / "local", processes=False, workers=2, progress=False, map_resolution=0, plots=False)
    fp = rows_fingerprint(c)
    remote = ResultStore(tmp_path / "remote" / "cluster", fp, "parquet").read()
    local = ResultStore(tmp_path / "local" / "cluster", fp, "parquet").read()
    assert len(remote) == 6 and _strip(remote) == _strip(local)
    assert {r["worker"] for r in remote}.isdisjoint({r["worker"] for r in local})


def test_stability_map_is_flown_once_and_read_back_on_resume(tmp_path):
    from hil.campaign.runner import run_campaign
    c = campaign_from_dict(_raw(cases=2), str(tmp_path / "c.toml"), "map")
    opts = dict(processes=False, workers=2, progress=False, plots=False)
    s1 = run_campaign(c, tmp_path, map_resolution=3, **opts)
    assert {law: m["points"] for law, m in s1["stability_map"].items()} == {"dmpfc": 9, "compensator": 9}
    kept = tmp_path / "map" / "stability_map.json"
    stamp = kept.stat().st_mtime_ns
    # A repeated run reads the map back (the file untouched) and reports the same one.
    s2 = run_campaign(c, tmp_path, map_resolution=3, **opts)
    assert s2["stability_map"] == s1["stability_map"] and kept.stat().st_mtime_ns == stamp
    # Another resolution is flown anew.
    s3 = run_campaign(c, tmp_path, map_resolution=4, **opts)
    assert s3["stability_map"]["dmpfc"]["points"] == 16 and kept.stat().st_mtime_ns != stamp


def test_progress_line_counts_the_running_batch(tmp_path, capfd):
    """One batch of 4 cases: the line must move before the batch ends (the workers' progress events)."""
    from hil.campaign.runner import run_campaign
    c = campaign_from_dict(_raw(cases=4, controllers=["dmpfc"], qualify=["dmpfc"]), str(tmp_path / "c.toml"), "bar")
    run_campaign(c, tmp_path, processes=False, workers=1, batch_size=4, progress=True, map_resolution=0,
                 plots=False)
    err = capfd.readouterr().err
    import re
    counts = [int(m) for m in re.findall(r"\] (\d+)/4 ", err)]
    assert counts[0] == 0 and counts[-1] == 4
    assert any(0 < n < 4 for n in counts), counts


def test_a_failing_case_is_recorded_with_its_rerun_command(tmp_path):
    raw = _raw(cases=3, controllers=["compensator"], debug={"raise_on_cases": [1]})
    path = _write(tmp_path, "failing", raw)
    out = tmp_path / "out"
    proc = subprocess.run([sys.executable, "-m", "hil", "campaign", str(path), "--workers", "1", "--out", str(out),
                           "--map", "0", "--no-plots", "--no-progress", "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr[-2000:]                 # a failed case fails every criterion
    from hil.campaign.store import read_rows
    rows = {r["case_id"]: r for r in read_rows(out / "failing" / "cases.parquet", "parquet")}
    assert rows[1]["verdict"] == "error" and "raises on purpose" in rows[1]["error"]
    assert rows[1]["rerun"] == f"hil campaign rerun {path} 1"
    assert rows[0]["verdict"] in ("pass", "fail") and rows[2]["error"] == ""
    # The rerun command reruns the failing case alone and says why it fails; a good case reruns the same.
    bad = subprocess.run([sys.executable, "-m", "hil", "campaign", "rerun", str(path), "1"],
                         cwd=REPO, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 3 and "case 1 failed" in bad.stderr
    good = subprocess.run([sys.executable, "-m", "hil", "campaign", "rerun", str(path), "0", "--json"],
                          cwd=REPO, capture_output=True, text=True, timeout=120)
    import json
    again = json.loads(good.stdout)["rows"][0]
    assert again["overshoot_pct"] == pytest.approx(rows[0]["overshoot_pct"], rel=1e-9)
    assert again["verdict"] == rows[0]["verdict"]


def test_without_dask_the_command_names_the_extra(monkeypatch, capsys):
    from hil.campaign import cli, runner
    monkeypatch.setitem(sys.modules, "dask.distributed", None)
    args = argparse.Namespace(target=[str(DEFAULT_CAMPAIGN)], tier=None, cases=2, workers=1, scheduler=None,
                              out="/nonexistent-never-written", batch_size=None, map=0, worst=3, no_plots=True,
                              no_progress=True, json=False)
    monkeypatch.setattr(runner, "campaign_airframe", lambda c: load_airframe())
    monkeypatch.setattr(runner, "ResultStore", lambda *a, **k: _NoStore())
    assert cli.main(args) == 3
    assert "pip install 'dmpfc-pitch[campaign]'" in capsys.readouterr().err


class _NoStore:
    def done(self):
        return set()


def test_vectorised_draws_are_numpys_streams_bit_for_bit():
    """draw_cases computes SeedSequence + PCG64 itself (fast); it must be numpy's stream exactly."""
    from hil.campaign.file import _first_uniforms
    rows = np.array([[s, cid, q] for s in (0, 11, 2**32 - 1) for cid in (0, 1, 7, 65535, 2**31, 2**32 - 1)
                     for q in (0, 5, 12, 1000)], dtype=np.int64)
    expect = [np.random.Generator(np.random.PCG64(np.random.SeedSequence([int(v) for v in r]))).random()
              for r in rows]
    assert _first_uniforms(rows) == expect
    for raw in (_raw(seed=3), _raw(seed=2**40)):           # a seed beyond 32 bits takes numpy's own path
        c = campaign_from_dict(raw)
        ids = [0, 1, 5, 999]
        assert draw_cases(c, ids) == [draw_case(c, i) for i in ids]


def test_batch_metrics_and_digests_are_those_of_its_own_1khz_trace():
    """The running (chunked) metrics and digest equal step_metrics and the digest of the whole record."""
    from hil.campaign.batch_metrics import CHUNK_ROWS
    from hil.campaign.rows import theta_digest
    from hil.metrics import step_metrics
    c = campaign_from_dict(_raw(seed=9))
    cfg = load_airframe()
    sc = StepScenario(size_rad=-0.02, step_time_s=0.5, duration_s=2.37)   # chunks end off the step and the end
    assert round(2.37 / cfg.simulation.physics_step_s) % CHUNK_ROWS != 0
    ids = list(range(5))
    out = run_batch(cfg, "compensator", draw_cases(c, ids), sc, c.seed, ids, return_traces=True)
    for j in range(len(ids)):
        th, om = out["theta"][:, j], out["omega"][:, j]
        ref = step_metrics(out["t"], th, om, np.zeros_like(th), sc.step_time_s, 0.0, sc.size_rad)
        got = out["metrics"][j]
        for key in ("stable", "settling_time_s", "overshoot_pct", "rise_time_s", "final_error_rad"):
            assert got[key] == ref[key], key
        assert got["vibration_index"] == pytest.approx(ref["vibration_index"], rel=1e-12)
        assert out["digests"][j] == theta_digest(th)
    assert len(set(out["digests"])) == len(ids)
