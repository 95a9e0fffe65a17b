"""``python -m smgraph.experiments``: see :mod:`smgraph.experiments.cli`."""

from smgraph.experiments.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
