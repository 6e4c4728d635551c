"""[faults.load]: the stress-ng command a scenario asks for, and the generator that starts it on cue."""

from __future__ import annotations

import shutil
import time

import pytest

from flightsw.base.schema import ConfigError
from hil.load import LoadGenerator, LoadSection, stress_command
from hil.scenario import scenario_from_dict


def _scenario(load: dict) -> dict:
    return {"schema": "scenario/1", "duration_s": 5.0, "faults": {"load": load}}


def test_stress_command_names_each_load():
    cmd = stress_command(LoadSection(duration_s=4.0, cpu_workers=2, cpu_load_percent=80, vm_workers=1,
                                     vm_bytes_mib=64), "stress-ng")
    assert cmd == ["stress-ng", "--timeout", "4s", "--quiet", "--cpu", "2", "--cpu-load", "80",
                   "--vm", "1", "--vm-bytes", "64M"]
    assert "--vm" not in stress_command(LoadSection(vm_workers=0))
    assert "--cpu" not in stress_command(LoadSection(cpu_workers=0))
    with pytest.raises(ConfigError, match="no load"):
        stress_command(LoadSection(cpu_workers=0, vm_workers=0))


def test_scenario_load_section_is_validated():
    sc = scenario_from_dict(_scenario({"start_s": 1.0, "cpu_workers": 1}), "x.toml", "x")
    assert sc.load == LoadSection(start_s=1.0, cpu_workers=1)
    with pytest.raises(ConfigError, match="not before"):
        scenario_from_dict(_scenario({"start_s": 5.0}), "x.toml", "x")
    with pytest.raises(ConfigError, match="cpu_load_percent"):
        scenario_from_dict(_scenario({"cpu_load_percent": 0}), "x.toml", "x")
    with pytest.raises(ConfigError, match="bogus"):
        scenario_from_dict(_scenario({"bogus": 1}), "x.toml", "x")


def test_missing_stress_ng_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv("PATH", str(tmp_path))  # an empty directory: no stress-ng on it
    with pytest.raises(ConfigError, match="apt-get install stress-ng"):
        LoadGenerator(LoadSection())


@pytest.mark.skipif(shutil.which("stress-ng") is None, reason="stress-ng is not installed")
def test_load_starts_on_cue_and_stops():
    gen = LoadGenerator(LoadSection(start_s=1.0, duration_s=30.0, cpu_workers=1, cpu_load_percent=5,
                                    vm_workers=0))
    gen.poll(0.5)
    assert gen.started_at_sim_s is None and gen.facts()["status"] is None
    gen.poll(1.2)
    assert gen.started_at_sim_s == 1.2
    time.sleep(0.2)
    gen.poll(2.0)  # already running: no second one
    assert gen.started_at_sim_s == 1.2
    gen.stop()  # long before its 30 s timeout: ended by the signal
    assert gen.status is not None
    assert gen.facts()["command"][0].endswith("stress-ng")
