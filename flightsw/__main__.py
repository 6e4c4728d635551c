import sys

from flightsw.app.cli import main

sys.exit(main())
