"""Every key of the control and app layers' config sections says what it means (``spec(doc=...)``).

The flight config's [control], [modes], [reference], [log] and the airframe config's tables: the reader
of a section, and the tables derived from it (the MAVLink parameters take their descriptions from
these specs), read the meaning there, beside the key's bounds.
"""

import dataclasses

import pytest

from flightsw.app.config import DebugSection, LogSection
from flightsw.control import airframe
from flightsw.control.settings import ActuatorMonitorSection, ControlSection, ModesSection, ReferenceSection
from hil.campaign import file as campaign_file

SECTIONS = (ControlSection, ModesSection, ReferenceSection, ActuatorMonitorSection, LogSection, DebugSection,
            airframe.Environment, airframe.Airframe,
            airframe.Actuator, airframe.Gyro, airframe.Timing, airframe.DmpfcTuning, airframe.Compensator,
            airframe.Dispersion, airframe.Simulation,
            campaign_file.Distribution, campaign_file.ReferenceStep, campaign_file.AcceptanceCriteria,
            campaign_file.Requirement)


@pytest.mark.parametrize("section", SECTIONS, ids=lambda c: c.__name__)
def test_every_key_has_a_doc(section):
    undocumented = [f.name for f in dataclasses.fields(section) if not f.metadata.get("doc", "").strip()]
    assert not undocumented
