"""``python -m examples.vehicle.camera --montage PATH``: see :mod:`examples.vehicle.camera.montage`."""

from examples.vehicle.camera.montage import main

if __name__ == "__main__":
    raise SystemExit(main())
