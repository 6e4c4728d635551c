"""``python -m hil``: the ``hil`` command line (`hil.cli`), exiting with its status."""

import sys

from hil.cli import main

sys.exit(main())
