"""The DMPFC design procedure (Eq. 22, 24, 27-28) and the airframe config."""

import dataclasses

import control
import numpy as np
import pytest

from flightsw.base.schema import ConfigError
from flightsw.control.airframe import DmpfcTuning, load_airframe
from flightsw.control.design import (
    PAPER_K_XM1,
    DesignError,
    DiscreteModel,
    decompose,
    design_dmpfc,
    discretise,
    dmpfc_gains,
    gains_in_basis,
    ss_zoh_basis_transform,
)
from flightsw.control.design_report import design_report
from flightsw.control.linear_model import design_model_polynomials

rng = np.random.default_rng(20061201)


@pytest.fixture(scope="module")
def cfg():
    return load_airframe()


@pytest.mark.parametrize("trial", range(20))
def test_decomposition_identity_at_random_points(trial):
    n = int(rng.integers(1, 5))
    a = np.concatenate([[1.0], rng.normal(size=n)])
    a[-1] = rng.uniform(0.5, 3.0) * rng.choice([-1, 1])  # A(0) != 0
    b = rng.normal(size=int(rng.integers(1, n + 2)))
    dec = decompose(b, a)
    for s in rng.normal(size=5) + 1j * rng.normal(size=5):
        lhs = np.polyval(dec.q_poly, s) / np.polyval(a, s) + dec.integrator_gain / s
        rhs = np.polyval(b, s) / (s * np.polyval(a, s))
        assert abs(lhs - rhs) <= 1e-9 * max(1.0, abs(rhs))


def test_decomposition_rejects_double_integrator_and_improper():
    with pytest.raises(DesignError, match="A\\(0\\) = 0"):
        decompose([1.0, 2.0], [1.0, 3.0, 0.0])
    with pytest.raises(DesignError, match="improper"):
        decompose([1.0, 2.0, 3.0, 4.0], [1.0, 3.0, 2.0])


def test_discrete_parts_match_continuous_step_response(cfg):
    """ZOH is exact at the samples for a step input: both parts together give
    the continuous step response of B/(sA) at t = k T_s."""
    b, a = design_model_polynomials(cfg)
    ts = cfg.timing.sample_time_s
    model = discretise(decompose(b, a), ts)
    t = np.arange(0, 300) * ts
    _, y_cont = control.step_response(control.tf(b, np.polymul(a, [1.0, 0.0])), T=t)
    x1 = np.zeros((2, 1))
    x2 = 0.0
    y_disc = []
    for _ in t:
        y_disc.append((model.c1 @ x1).item() + model.c2 * x2)
        x1 = model.a1 @ x1 + model.b1
        x2 = x2 + model.b2
    np.testing.assert_allclose(y_disc, y_cont, rtol=1e-7, atol=1e-9 * np.max(np.abs(y_cont)))


def test_paper_k_xm1_reproduced_in_flown_basis(cfg):
    design = design_dmpfc(cfg, cfg.tunings["paper"])
    for got, published in zip(design.k_xm1, PAPER_K_XM1):
        assert abs(got - published) / abs(published) < 0.02


def test_gains_in_other_basis_give_the_same_control_action(cfg):
    design = design_dmpfc(cfg)
    transform, _ = ss_zoh_basis_transform(cfg)
    other = np.asarray(gains_in_basis(design, transform))
    assert not np.allclose(other, design.k_xm1, rtol=0.1)  # genuinely another basis
    for x in rng.normal(size=(10, 2)):
        assert np.dot(other, transform @ x) == pytest.approx(np.dot(design.k_xm1, x), rel=1e-9)


def test_k_d_independent_of_basis_and_follows_convention(cfg):
    paper = cfg.tunings["paper"]
    tc = design_dmpfc(cfg, dataclasses.replace(paper, reference_pole_convention="time_constant"))
    rt = design_dmpfc(cfg, dataclasses.replace(paper, reference_pole_convention="response_time"))
    ts, tr, h = 0.01, paper.reference_time_s, paper.coincidence_horizon
    assert tc.k_d == pytest.approx((1 - np.exp(-ts / tr) ** h) / tc.g0)
    assert rt.k_d == pytest.approx((1 - np.exp(-3 * ts / tr) ** h) / rt.g0)
    assert tc.g0 == rt.g0


def test_design_report_explains_k_d_gap(cfg):
    rep = design_report(cfg)
    kd = rep["paper"]["k_d_for_published_tuning"]
    assert set(kd) == {"time_constant", "response_time"}
    for entry in kd.values():
        assert abs(entry["relative_difference"]) > 0.2  # the gap is real, and reported
    # at the density the report names, the published K_d is reproduced
    rho = kd["time_constant"]["density_matching_paper_kg_m3"]
    env = dataclasses.replace(cfg.environment, air_density_kg_m3=rho)
    d = design_dmpfc(dataclasses.replace(cfg, environment=env),
                     dataclasses.replace(cfg.tunings["paper"], reference_pole_convention="time_constant"))
    assert d.k_d == pytest.approx(-0.9297, rel=1e-4)


def test_horizon_below_relative_order_is_refused():
    # a model whose first Markov parameter vanishes: relative order 2
    model = DiscreteModel(a1=np.array([[0.5, 0.0], [1.0, 0.3]]), b1=np.array([[1.0], [0.0]]),
                          c1=np.array([[0.0, 1.0]]), a2=1.0, b2=0.01, c2=0.0, sample_time_s=0.01,
                          basis="test")
    with pytest.raises(DesignError, match="relative order"):
        dmpfc_gains(model, DmpfcTuning(1.0, 1, "time_constant"), 0)
    design = dmpfc_gains(model, DmpfcTuning(1.0, 2, "time_constant"), 0)
    assert design.relative_order == 2 and design.g0 != 0.0


def test_zero_gain_model_is_refused():
    model = DiscreteModel(a1=np.array([[0.5, 0.0], [0.0, 0.3]]), b1=np.array([[1.0], [0.0]]),
                          c1=np.array([[0.0, 1.0]]), a2=1.0, b2=0.01, c2=0.0, sample_time_s=0.01,
                          basis="test")
    with pytest.raises(DesignError, match="zero gain"):
        dmpfc_gains(model, DmpfcTuning(1.0, 5, "time_constant"), 0)


def _write_bad(tmp_path, old, new):
    text = load_airframe().source
    src = open(text).read()
    assert old in src
    path = tmp_path / "airframe.toml"
    path.write_text(src.replace(old, new))
    return path


@pytest.mark.parametrize("old,new,key", [
    ("mass_kg = 260.0", "mass_kg = -260.0", "mass_kg"),
    ("mass_kg = 260.0", "mass_kgg = 260.0", "mass_kgg"),
    ("fin_limit_rad = 0.05", "fin_limit_rad = \"0.05\"", "fin_limit_rad"),
    ("fin_limit_rad = 0.05", "fin_limit_rad = 3.0", "fin_limit_rad"),
    ("b1_coefficient = \"control\"", "b1_coefficient = \"lift\"", "b1_coefficient"),
    ("coincidence_horizon = 5\nreference_pole_convention = \"time_constant\"",
     "coincidence_horizon = 0\nreference_pole_convention = \"time_constant\"", "coincidence_horizon"),
    ("tuning = \"paper\"", "tuning = \"slow\"", "tuning"),
    ("air_density_kg_m3 = 1.225", "air_density_kg_m3 = nan", "air_density_kg_m3"),
])
def test_config_errors_name_the_key(tmp_path, old, new, key):
    path = _write_bad(tmp_path, old, new)
    with pytest.raises(ConfigError, match=key):
        load_airframe(path)


def test_config_syntax_error_and_missing_file(tmp_path):
    bad = tmp_path / "broken.toml"
    bad.write_text("schema = \"airframe/1\"\n[airframe\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_airframe(bad)
    with pytest.raises(ConfigError, match="no such config file"):
        load_airframe(tmp_path / "absent.toml")


def test_overrides_are_validated():
    cfg = load_airframe(overrides={"environment": {"air_density_kg_m3": 1.007}})
    assert cfg.environment.air_density_kg_m3 == 1.007
    with pytest.raises(ConfigError, match="air_density_kg_m3"):
        load_airframe(overrides={"environment": {"air_density_kg_m3": -1.0}})
