"""A sheet of sample camera frames: ``python -m examples.vehicle.camera --montage docs/camera_montage.png``."""

from __future__ import annotations

import argparse
from collections.abc import Sequence

import cv2
import numpy as np

from examples.vehicle.camera.appearance import Randomization
from examples.vehicle.camera.renderer import Camera
from examples.vehicle.camera.scene import Scene
from examples.vehicle.sim import road as rd

__all__ = ["write_montage", "main"]


def write_montage(path: str, rows: int = 6, cols: int = 4, seed: int = 0, scale: int = 2) -> np.ndarray:
    """Write a PNG sheet of sample frames: the first row nominal, the rest randomised; returns the sheet."""
    rng = np.random.default_rng(seed)
    cam_nominal = Camera(randomization=Randomization.none())
    cam = Camera()
    roads = [rd.straight(400.0), rd.arc(400.0, kappa=0.02), rd.s_bend(kappa=0.03), rd.random_road(seed, length=400.0)]
    tiles = []
    for r in range(rows):
        scenes = []
        for c in range(cols):
            road = roads[(r + c) % len(roads)]
            s_e = float(rng.uniform(5.0, 60.0))
            ego = (s_e, float(rng.uniform(-1.2, 1.2)), float(rng.uniform(-0.12, 0.12)))
            n_obs = int(rng.integers(0, 3)) if r else min(c, 2)
            obs = [
                (s_e + float(rng.uniform(12, 30)), float(rng.choice([-1, 1]) * rng.uniform(1.0, 1.5)))
                for _ in range(n_obs)
            ]
            scenes.append(Scene(road, ego, obs, seed=int(seed * 1000 + r * cols + c)))
        tiles.append((cam_nominal if r == 0 else cam).render(scenes))
    H, W = cam.config.image_size
    gap = 2
    sheet = np.full((rows * (H * scale + gap) + gap, cols * (W * scale + gap) + gap, 3), 255, np.uint8)
    for r in range(rows):
        for c in range(cols):
            tile = cv2.resize(tiles[r][c], (W * scale, H * scale), interpolation=cv2.INTER_NEAREST)
            y0, x0 = gap + r * (H * scale + gap), gap + c * (W * scale + gap)
            sheet[y0 : y0 + H * scale, x0 : x0 + W * scale] = tile
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 9]):
        raise OSError(f"could not write {path!r}")
    return sheet


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: ``python -m examples.vehicle.camera --montage PATH [--rows R --cols C --seed S]``."""
    parser = argparse.ArgumentParser(prog="python -m examples.vehicle.camera", description=main.__doc__)
    parser.add_argument("--montage", required=True, help="output PNG path")
    parser.add_argument("--rows", type=int, default=6)
    parser.add_argument("--cols", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scale", type=int, default=2, help="nearest-neighbour upscaling of each frame")
    args = parser.parse_args(argv)
    write_montage(args.montage, rows=args.rows, cols=args.cols, seed=args.seed, scale=args.scale)
    print(f"wrote {args.montage}")
    return 0
