"""``python -m flightsw``: the same command line as ``flightsw``."""

import sys

from flightsw.app.cli import main

sys.exit(main())
