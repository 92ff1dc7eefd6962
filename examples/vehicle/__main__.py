"""``python -m examples.vehicle <command>``: see :mod:`examples.vehicle.cli`."""

import sys

from examples.vehicle.cli import main

if __name__ == "__main__":
    sys.exit(main())
