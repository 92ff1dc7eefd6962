"""``python -m examples.vehicle <command>``: see :mod:`examples.vehicle.cli`."""

import sys

import examples.vehicle.pipeline  # noqa: F401  (registers train, evaluate, demo, reproduce)
from examples.vehicle.cli import main

if __name__ == "__main__":
    sys.exit(main())
