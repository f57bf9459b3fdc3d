"""`python -m pilotnet` runs the same command line as the `pilotnet` script."""

import sys

from pilotnet.cli import main

sys.exit(main())
