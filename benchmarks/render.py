"""Camera rendering throughput (images per second, one process), written to ``benchmarks/RENDER_RESULTS.md``.

Run: ``python benchmarks/render.py [--images 400] [--repeats 3] [--out benchmarks/RENDER_RESULTS.md]``.

Cases: independent frames (a new episode seed per image: appearance sampled and world details generated every
time) and episodes (a batch of B episodes stepped frame by frame, as the closed-loop simulator renders), each
with full domain randomisation and nominal appearance. Reported: median over repeats.
"""

from __future__ import annotations

import argparse
import datetime
import os
import platform
import statistics
import sys
import time

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from examples.vehicle import road as rd  # noqa: E402
from examples.vehicle.camera import Camera, CameraConfig, Scene  # noqa: E402
from examples.vehicle.render import Randomization  # noqa: E402


def _scenes_independent(n: int, seed: int):
    rng = np.random.default_rng(seed)
    roads = [rd.random_road(i, length=400.0) for i in range(4)]
    out = []
    for i in range(n):
        s = float(rng.uniform(10, 250))
        obs = [(s + float(rng.uniform(15, 25)), float(rng.choice([-1, 1]) * rng.uniform(1.0, 1.5)))]
        ego = (s, float(rng.uniform(-1, 1)), float(rng.uniform(-0.1, 0.1)))
        out.append(Scene(roads[i % 4], ego, obs, seed=seed * 100000 + i))
    return out


def _episode_frames(batch: int, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    roads = [rd.random_road(i, length=400.0) for i in range(4)]
    s0 = rng.uniform(10, 100, batch)
    d0 = rng.uniform(-1, 1, batch)
    obs = s0 + rng.uniform(15, 25, batch)
    frames = []
    for t in range(steps):
        s = s0 + 0.6 * t  # 6 m/s at 10 Hz
        frames.append(
            [
                Scene(roads[b % 4], (s[b], d0[b], 0.0), [(obs[b], 1.2)], seed=seed * 1000 + b, frame=t)
                for b in range(batch)
            ]
        )
    return frames


def _time(fn, repeats: int) -> float:
    fn()  # warm up (imports, caches of the first blocks)
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=400)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "RENDER_RESULTS.md"))
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    load0 = os.getloadavg()
    rows = []
    for size in [(80, 200), (64, 160), (120, 320)]:
        cfg = CameraConfig(image_size=size)
        for label, rand in [("randomised", Randomization()), ("nominal", Randomization.none())]:
            cam = Camera(cfg, rand)
            scenes = _scenes_independent(args.images, seed=1)
            dt = _time(lambda cam=cam, scenes=scenes: cam.render(scenes), args.repeats)
            rows.append((f"{size[0]}x{size[1]}", label, "independent frames", args.images / dt))
            B = 32
            steps = max(1, args.images // B)
            frames = _episode_frames(B, steps, seed=2)
            dt = _time(lambda cam=cam, frames=frames: [cam.render(f) for f in frames], args.repeats)
            rows.append((f"{size[0]}x{size[1]}", label, f"episodes (B={B}, {steps} steps)", B * steps / dt))
            print(f"{rows[-2][0]:>8} {label:>10}: {rows[-2][3]:7.1f} img/s independent, {rows[-1][3]:7.1f} episodes")
    cmd = "python benchmarks/render.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Camera rendering throughput",
        "",
        f"- Command: `{cmd.strip()}`",
        f"- Date: {datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')}",
        f"- Machine: {_cpu()}, {os.cpu_count()} logical CPUs (shared), one process, `cv2.setNumThreads(1)`",
        f"- Load average before/after (other jobs share these cores; figures vary by about 2x): "
        f"{load0[0]:.1f} / {os.getloadavg()[0]:.1f}",
        f"- Python {platform.python_version()}, NumPy {np.__version__}, OpenCV {cv2.__version__}",
        f"- Supersampling {CameraConfig().supersample}x, median of {args.repeats} repeats of {args.images} images",
        "",
        "| image (HxW) | appearance | workload | images/s |",
        "|---|---|---|---|",
        *[f"| {a} | {b} | {c} | {v:.0f} |" for a, b, c, v in rows],
        "",
        "Per-process figure; the dataset generator and the closed-loop simulator parallelise over processes.",
        "",
    ]
    with open(args.out, "w") as f:
        f.write("\n".join(lines))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
