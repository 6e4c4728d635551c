"""The shipped configs: airframe, flight, scenarios and the DBC, as package data.

Read through :mod:`importlib.resources`, so that an installed wheel finds them
wherever it is installed and whatever the working directory; ``--config``
and ``--set`` override them, and ``flightsw config init DIR`` writes them out
for editing. In a checkout, ``configs/`` at the root is a link to this folder.

Allowed imports: none from flightsw.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

#: The folder of the shipped configs. Wheels install unpacked, so this is a
#: real directory (a zip import would not be: the project is never zipped).
CONFIG_DIR = Path(str(files(__name__)))

#: The shipped flight config, airframe config, DBC and scenario folder.
FLIGHT_TOML = CONFIG_DIR / "flight.toml"
AIRFRAME_TOML = CONFIG_DIR / "airframe.toml"
DBC_FILE = CONFIG_DIR / "pitch_axis.dbc"
SCENARIO_DIR = CONFIG_DIR / "scenarios"
