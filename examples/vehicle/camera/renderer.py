"""The synthetic front camera: scenes in, RGB images out, batched, seeded and deterministic.

Example
-------
>>> from examples.vehicle.sim.road import s_bend
>>> from examples.vehicle.camera.renderer import Camera
>>> from examples.vehicle.camera.scene import Scene
>>> cam = Camera()
>>> images = cam.render([Scene(s_bend(), ego=(10.0, 0.5, 0.0), obstacles=[(30.0, 1.2)], seed=0)])
>>> images.shape
(1, 80, 200, 3)
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from examples.vehicle.camera.appearance import Randomization
from examples.vehicle.camera.geometry import CameraConfig
from examples.vehicle.camera.painter import render_batch
from examples.vehicle.camera.scene import Scene

__all__ = ["Camera"]


class Camera:
    """Front camera renderer: scenes -> RGB images, batched, seeded and deterministic.

    Parameters
    ----------
    config : CameraConfig, optional
        Geometry and rendering settings.
    randomization : examples.vehicle.camera.appearance.Randomization, optional
        Domain-randomisation ranges; default the full ranges, ``Randomization.none()`` for nominal images.

    Notes
    -----
    The same ``(scene, config, randomization)`` always gives the same image, independent of the batch it is
    rendered in.
    """

    def __init__(self, config: CameraConfig | None = None, randomization=None):
        self._config = CameraConfig() if config is None else config
        if not isinstance(self._config, CameraConfig):
            raise TypeError(f"config must be a CameraConfig; got {type(self._config).__name__}")
        self._rand = Randomization() if randomization is None else randomization
        if not isinstance(self._rand, Randomization):
            raise TypeError(f"randomization must be a Randomization; got {type(self._rand).__name__}")

    @property
    def config(self) -> CameraConfig:
        """Camera settings."""
        return self._config

    @property
    def randomization(self):
        """Domain-randomisation ranges."""
        return self._rand

    def __repr__(self) -> str:
        return f"Camera({self._config!r}, {self._rand!r})"

    def render(self, scenes: Sequence[Scene]) -> np.ndarray:
        """Render a batch of scenes.

        Parameters
        ----------
        scenes : sequence of Scene, length B

        Returns
        -------
        ndarray of uint8, shape (B, H, W, 3)
            RGB images.
        """
        scenes = list(scenes)
        for i, sc in enumerate(scenes):
            if not isinstance(sc, Scene):
                raise TypeError(f"scenes[{i}] must be a Scene; got {type(sc).__name__}")
        H, W = self._config.image_size
        if not scenes:
            return np.zeros((0, H, W, 3), np.uint8)
        return render_batch(scenes, self._config, self._rand)
