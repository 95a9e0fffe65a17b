"""``python -m smgraph.control``: see :mod:`smgraph.control.cli`."""

import sys

from smgraph.control.cli import main

sys.exit(main())
