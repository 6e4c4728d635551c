"""hil.scoring without a run: the acceptance verdicts and the verdict table of given figures."""

from hil.scenario import load_scenario
from hil.scoring import format_verdict, judge

#: Figures that meet every criterion of configs/scenarios/nominal.toml.
GOOD = {"stable": True, "settling_time_s": 8.4, "overshoot_pct": 0.3, "vibration_index": 3.4e-4,
        "missed_cycles": 0, "cycle_slips": 0, "fin_limit_hits": 0, "final_mode": "ACTIVE",
        "sim_time_s": 20.0}


def test_a_run_passes_with_every_criterion_and_no_error():
    scenario = load_scenario("nominal")
    acceptance, passed = judge(scenario, GOOD, [])
    assert passed and len(acceptance) == 8 and all(c["pass"] for c in acceptance)
    assert judge(scenario, GOOD, ["flightsw exited early"])[1] is False
    acceptance, passed = judge(scenario, dict(GOOD, overshoot_pct=6.0), [])
    assert not passed and [c["criterion"] for c in acceptance if not c["pass"]] == ["overshoot_pct_max"]
    acceptance, passed = judge(scenario, {}, [])  # nothing scored: every figure missing fails
    assert not passed and not any(c["pass"] for c in acceptance)


def test_the_verdict_table_shows_figure_criterion_and_verdict():
    scenario = load_scenario("nominal")
    results = dict(GOOD, overshoot_pct=6.0)
    acceptance, passed = judge(scenario, results, [])
    table = format_verdict({"scenario": scenario.to_dict(), "bus": "virtual x (test)", "out_dir": "out/nominal",
                            "results": results, "acceptance": acceptance, "passed": passed, "errors": []})
    lines = table.splitlines()
    assert lines[0].startswith("hil run nominal: dmpfc, nominal, lockstep, 20.0 s simulated")
    assert f"{'settling time':32s}{'8.40 s':32s}{'<= 10':26s}PASS" in lines, table
    assert f"{'overshoot':32s}{'6.00 %':32s}{'<= 5':26s}FAIL" in lines, table
    assert lines[-1] == "verdict: FAIL (7/8 criteria); results in out/nominal"
