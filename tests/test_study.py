"""`hil study` as a user runs it, and the linear stability analysis behind its verdicts."""

import json
import math
import subprocess
import sys

import pytest

from flightsw.control.airframe import load_airframe
from hil.linear_analysis import case_stability
from hil.metrics import step_metrics
from hil.offline import StepScenario, run_closed_loop

REQUIRED = ("stable", "settling_time_s", "overshoot_pct", "rise_time_s", "vibration_index",
            "max_fin_rate_rad_s")


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    plots = tmp_path_factory.mktemp("plots")
    out = subprocess.run([sys.executable, "-m", "hil", "study", "--json", "--plots", str(plots)],
                         capture_output=True, text=True, timeout=300, check=True)
    return json.loads(out.stdout), plots


def test_study_json_has_every_case(study):
    result, _ = study
    cases = result["cases"]
    names = {(c["controller"], c["case"]) for c in cases}
    for law in ("dmpfc", "compensator"):
        for case in ("nominal", "plus40", "minus40"):
            assert (law, case) in names
        assert sum(1 for c in cases if c["controller"] == law and c["case"].startswith("cla")) == 9
    for c in cases:
        for key in REQUIRED:
            assert key in c, key


def test_study_reproduces_the_papers_claims(study):
    result, _ = study
    checks = result["checks"]
    assert all(check["pass"] for check in checks.values()), checks
    by = {(c["controller"], c["case"]): c for c in result["cases"]}
    # the paper's compensator rings at +40 % (here: loses stability)
    assert not by[("compensator", "plus40")]["stable"]
    assert by[("dmpfc", "plus40")]["stable"] and by[("dmpfc", "minus40")]["stable"]


def test_study_writes_the_figures(study):
    result, plots = study
    names = {p.split("/")[-1] for p in result["plots"]}
    assert {"fig3_frequency_response.png", "fig4_open_loop_step.png", "fig5_nominal.png",
            "fig6_dmpfc_robustness.png", "fig7_compensator_robustness.png"} <= names
    for p in result["plots"]:
        with open(p, "rb") as fh:
            assert fh.read(8) == b"\x89PNG\r\n\x1a\n"


def test_study_rejects_bad_arguments():
    out = subprocess.run([sys.executable, "-m", "hil", "study", "--set", "airframe.mass_kg=-1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "mass_kg" in out.stderr


def test_linear_verdict_agrees_with_nonlinear_run():
    """Where the linearised loop is unstable the nonlinear run diverges, and vice versa."""
    cfg = load_airframe()
    sc = StepScenario(0.02, 1.0, 12.0)
    for law, fractions, expect_stable in (("compensator", (0.4, 0.4), False),
                                          ("compensator", (0.0, 0.0), True),
                                          ("dmpfc", (0.4, 0.4), True)):
        lin = case_stability(cfg, law, *fractions)
        assert lin["linear_stable"] is expect_stable
        case = "nominal" if fractions == (0.0, 0.0) else "plus40"
        tr = run_closed_loop(cfg, law, case, sc)
        m = step_metrics(tr.t, tr.theta, tr.omega, tr.fins, 1.0, 0.0, 0.02)
        growing = m["overshoot_pct"] > 30.0 or not math.isfinite(m["settling_time_s"])
        assert growing is not expect_stable
