import itertools

import pytest

from flightsw.control.mixer import PITCH_SIGNS, ROLL_SIGNS, YAW_SIGNS, mix, pitch_from_fins


def test_pure_pitch_deflects_all_fins_by_delta_with_pitch_signs():
    fins, pitch = mix(0.03, 0.05)
    assert fins == (0.03, 0.03, -0.03, -0.03)
    assert pitch == pytest.approx(0.03)


@pytest.mark.parametrize("cmd", [-1.0, -0.06, -0.05, 0.0, 0.049, 0.05, 0.2])
def test_every_fin_limited_and_limited_pitch_reported(cmd):
    fins, pitch = mix(cmd, 0.05)
    assert all(abs(f) <= 0.05 for f in fins)
    assert pitch == pytest.approx(max(-0.05, min(0.05, cmd)))


def test_channels_are_orthogonal():
    for a, b in itertools.combinations((PITCH_SIGNS, ROLL_SIGNS, YAW_SIGNS), 2):
        assert sum(x * y for x, y in zip(a, b)) == 0
    fins, _ = mix(0.0, 0.05, roll_rad=0.02, yaw_rad=0.01)
    assert pitch_from_fins(*fins) == pytest.approx(0.0)
