"""``hil tune``: the space file, the internal model's design point, a tiny search end to end, resume, and
the paper tuning's numbers equal to ``hil campaign``'s on the same draws."""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from flightsw.base.errors import EXIT_BAD_INPUT, ConfigError
from flightsw.control.airframe import DmpfcTuning, load_airframe
from flightsw.control.design import design_dmpfc
from flightsw.control.law import build_controller
from hil.campaign.file import DEFAULT_CAMPAIGN, load_campaign
from hil.tune.space import DEFAULT_SPACE, candidates, load_space, space_from_dict

REPO = Path(__file__).resolve().parent.parent
AIRFRAME = REPO / "flightsw" / "configs" / "airframe.toml"


def _tiny_campaign(tmp_path: Path, cases: int = 20) -> Path:
    """The default campaign, 20 cases of 5 s, the DMPFC only (the settling limit scaled to the short run)."""
    text = DEFAULT_CAMPAIGN.read_text()
    text = text.replace("cases = 2000", f"cases = {cases}").replace("duration_s = 20.0", "duration_s = 5.0")
    text = text.replace('controllers = ["dmpfc", "compensator"]', 'controllers = ["dmpfc"]')
    text = text.replace("settling_time_s_max = 15.0", "settling_time_s_max = 3.5")
    path = tmp_path / "tiny.toml"
    path.write_text(text)
    return path


def _space(tmp_path: Path, body: str, name: str = "space.toml") -> Path:
    path = tmp_path / name
    path.write_text('schema = "tune/1"\n' + body)
    return path


TINY_SPACE = """cases = 20
[space]
reference_time_s = [4.0, 7.0]
model_lift_slope_fraction = {low = -0.3, high = 0.0, n = 2}
model_control_lift_slope_fraction = [0.0]
"""


def _hil_tune(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", "tune", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=300, env={**__import__("os").environ, "PYTHONPATH": str(REPO)})


# ----------------------------------------------------------------- the tuning's new fields, the design
def test_new_fields_default_to_the_nominal_model_and_the_paper_design_is_unchanged():
    cfg = load_airframe()
    paper = cfg.tunings["paper"]
    assert paper.model_lift_slope_fraction == 0.0 and paper.model_control_lift_slope_fraction == 0.0
    assert DmpfcTuning(7.0, 5, "response_time") == paper          # a positional build still means the paper's
    explicit = dataclasses.replace(paper, model_lift_slope_fraction=0.0, model_control_lift_slope_fraction=0.0)
    assert design_dmpfc(cfg, explicit) == design_dmpfc(cfg)


def test_the_model_point_designs_the_internal_model_of_the_dispersed_airframe():
    from hil.linear_analysis import dispersed
    cfg = load_airframe()
    moved = dataclasses.replace(cfg.tuning, model_lift_slope_fraction=-0.3, model_control_lift_slope_fraction=-0.2)
    # The same design as the paper tuning on the airframe with C_L_alpha, C_M_alpha -30 % and C_L_delta -20 %.
    assert design_dmpfc(cfg, moved) == design_dmpfc(dispersed(cfg, -0.3, -0.2), cfg.tuning)
    assert design_dmpfc(cfg, moved) != design_dmpfc(cfg)


def test_the_model_fractions_are_bounded_config_keys(tmp_path):
    text = AIRFRAME.read_text().replace('[dmpfc.tunings.fast]\n',
                                        '[dmpfc.tunings.fast]\nmodel_lift_slope_fraction = 0.9\n')
    path = tmp_path / "airframe.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=r"\[dmpfc.tunings.fast\].model_lift_slope_fraction: 0.9 out of range"):
        load_airframe(path)


def test_a_ground_redesign_keeps_the_model_point_of_the_tuning_flown():
    from flightsw.app.config import load_flight
    from flightsw.base.events import EventReporter
    from flightsw.control.modes import Mode
    from flightsw.ground.params import FlightParameters

    class _Loop:
        mode_state = type("S", (), {"mode": Mode.STANDBY})()
        pending_controller = None
        reporter = EventReporter(logging.getLogger("test.tune"))

    cfg = load_flight(airframe_overrides={"dmpfc": {"tuning": "robust", "tunings": {"robust": {
        "reference_time_s": 5.0, "coincidence_horizon": 2, "reference_pole_convention": "response_time",
        "model_lift_slope_fraction": -0.2, "model_control_lift_slope_fraction": 0.2}}}})
    asked = []

    def build(airframe, law, tuning):
        asked.append(tuning)
        return build_controller(airframe, law, tuning)

    params = FlightParameters(cfg, _Loop(), build)
    assert params.set(params.index_of("DMPFC_TR_S"), 4.0).accepted
    assert params.set(params.index_of("DMPFC_H"), 3).accepted
    assert [(t.reference_time_s, t.coincidence_horizon, t.model_lift_slope_fraction,
             t.model_control_lift_slope_fraction) for t in asked] == [(4.0, 2, -0.2, 0.2), (4.0, 3, -0.2, 0.2)]


# ----------------------------------------------------------------- the space file
def test_the_shipped_space_holds_about_40_designable_candidates():
    space = load_space(DEFAULT_SPACE)
    cfg = load_airframe()
    cands = candidates(space, cfg.tunings[space.base_tuning])
    assert 30 <= len(cands) <= 45 and space.cases == 2000
    assert len({c.key for c in cands}) == len(cands)
    for c in cands:
        build_controller(cfg, "dmpfc", c.tuning)


@pytest.mark.parametrize("body, names", [
    ("[space]\nreference_time_z = [5.0]\n", "[space].reference_time_z"),
    ("bogus = 1\n[space]\nreference_time_s = [5.0]\n", "bogus"),
    ("[space]\ncoincidence_horizon = [0, 2]\n", "[space].coincidence_horizon: 0 out of range"),
    ("[space]\nmodel_lift_slope_fraction = {low = 0.2, high = -0.2, n = 3}\n", "[space].model_lift_slope_fraction"),
    ("[space]\nmodel_lift_slope_fraction = {low = -0.2, high = 0.2}\n", "needs n"),
    ("[space]\nreference_time_s = []\n", "[space].reference_time_s: an empty list"),
    ("[space]\nreference_time_s = [5.0]\n[nominal]\nsettling_s = 8.0\n", "[nominal]: unknown key(s) settling_s"),
    ("cases = 0\n[space]\nreference_time_s = [5.0]\n", "cases: 0 out of range"),
])
def test_a_bad_space_file_names_the_key(tmp_path, body, names):
    path = _space(tmp_path, body)
    with pytest.raises(ConfigError) as err:
        candidates(load_space(path), load_airframe().tuning)
    assert names in str(err.value) and str(path) in str(err.value)


def test_a_bad_space_file_exits_2_naming_the_key(tmp_path):
    path = _space(tmp_path, "[space]\ncoincidence_horizont = [2]\n")
    out = _hil_tune(str(_tiny_campaign(tmp_path)), "--space", str(path), cwd=tmp_path)
    assert out.returncode == EXIT_BAD_INPUT, out.stderr
    assert "[space].coincidence_horizont" in out.stderr and "known:" in out.stderr
    out = _hil_tune(str(_tiny_campaign(tmp_path)), "--space", str(_space(tmp_path, TINY_SPACE)), "--workers", "0",
                    cwd=tmp_path)
    assert out.returncode == EXIT_BAD_INPUT and "--workers" in out.stderr


def test_a_latin_hypercube_covers_every_stratum_of_each_field():
    raw = {"schema": "tune/1", "samples": 8, "seed": 3,
           "space": {"reference_time_s": {"low": 4.0, "high": 8.0}, "coincidence_horizon": [2, 3, 4, 5]}}
    cands = candidates(space_from_dict(raw), load_airframe().tuning)
    assert len(cands) == 8
    strata = sorted(int((c.tuning.reference_time_s - 4.0) / 0.5) for c in cands)
    assert strata == list(range(8))                                   # one draw in each eighth of [4, 8]
    assert sorted(c.tuning.coincidence_horizon for c in cands) == [2, 2, 3, 3, 4, 4, 5, 5]


# ----------------------------------------------------------------- a tiny search, end to end
@pytest.fixture(scope="module")
def tiny_search(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("tune")
    campaign, space = _tiny_campaign(tmp), _space(tmp, TINY_SPACE)
    args = (str(campaign), "--space", str(space), "--workers", "2", "--out", str(tmp / "out"), "--json")
    first = _hil_tune(*args, cwd=tmp)
    second = _hil_tune(*args, "--no-progress", cwd=tmp)
    return tmp, first, second


def test_a_tiny_search_writes_the_table_the_plot_and_the_tuning(tiny_search):
    tmp, first, _ = tiny_search
    assert first.returncode in (0, 1), first.stderr[-2000:]
    out = tmp / "out"
    summary = json.loads(first.stdout)
    assert summary["exit_status"] == first.returncode and len(summary["candidates"]) == 4
    assert "hil tune: [" in first.stderr and "ETA" in first.stderr            # the progress line
    with (out / "candidates.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 4 and {"p_all", "p_all_low", "p_all_high", "nominal_settling_time_s", "on_front",
                               "meets_nominal", "meets_both"} <= set(rows[0])
    assert any(r["on_front"] == "True" for r in rows)
    assert (out / "front.png").stat().st_size > 10_000 and (out / "summary.md").is_file()
    chosen = summary["chosen"]
    nominal_ok = [c for c in summary["candidates"] if c["meets_nominal"]]
    if nominal_ok:
        assert chosen["p_all_low"] == max(c["p_all_low"] for c in nominal_ok) and chosen["meets_nominal"]
    table = tomllib.loads((out / "tuning.toml").read_text())["dmpfc"]["tunings"]["robust"]
    assert table["reference_time_s"] == chosen["reference_time_s"]
    assert table["model_lift_slope_fraction"] == chosen["model_lift_slope_fraction"]


def test_the_chosen_tuning_pasted_into_the_airframe_config_designs(tiny_search, tmp_path):
    tmp, first, _ = tiny_search
    pasted = tmp_path / "airframe.toml"
    pasted.write_text(AIRFRAME.read_text() + "\n" + (tmp / "out" / "tuning.toml").read_text())
    cfg = load_airframe(pasted).with_tuning("robust")
    chosen = json.loads(first.stdout)["chosen"]
    assert dataclasses.asdict(cfg.tuning) == {k: chosen[k] for k in dataclasses.asdict(cfg.tuning)}
    build_controller(cfg, "dmpfc")


def test_a_rerun_reuses_every_finished_candidate(tiny_search):
    _, first, second = tiny_search
    assert second.returncode == first.returncode, second.stderr[-2000:]
    again = json.loads(second.stdout)
    assert again["rows_flown_this_run"] == 0 and again["candidates_reused"] == 4
    assert again["candidates"] == json.loads(first.stdout)["candidates"]


def test_the_paper_candidate_gets_hil_campaigns_probabilities_on_the_same_draws(tmp_path):
    from hil.campaign.runner import run_campaign
    from hil.tune.runner import run_tune
    campaign = load_campaign(_tiny_campaign(tmp_path, cases=16))
    space = space_from_dict({"schema": "tune/1", "cases": 16, "space": {"reference_time_s": [7.0, 5.0]}},
                            "<test>", "paper")
    tuned = run_tune(campaign, space, tmp_path / "tune", workers=1, processes=False, progress=False, plots=False)
    paper = next(c for c in tuned["candidates"] if c["reference_time_s"] == 7.0)
    assert dataclasses.asdict(load_airframe().tuning) == {k: paper[k] for k in dataclasses.asdict(DmpfcTuning(
        7.0, 5, "response_time"))}
    summary = run_campaign(campaign, tmp_path / "campaign", workers=1, processes=False, progress=False,
                           map_resolution=0, plots=False)
    crit = summary["probabilities"]["dmpfc"]["criteria"]
    assert paper["p_all"] == crit["all"]["probability"] and paper["p_all_low"] == crit["all"]["ci_low"]
    assert paper["p_all_high"] == crit["all"]["ci_high"]
    for name, c in crit.items():
        if name != "all":
            assert paper[f"p_{name}"] == c["probability"], name
    # The same flights, bit for bit: each case's digest of its 1 kHz theta.
    from hil.campaign.store import read_rows

    def digests(path, controller):
        p = Path(path)
        return {r["case_id"]: r["digest"] for r in read_rows(p, p.suffix[1:]) if r["controller"] == controller}

    assert digests(tuned["cases_file"], paper["key"]) == digests(summary["cases_file"], "dmpfc")
