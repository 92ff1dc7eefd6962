"""Camera rendering throughput (images per second, one process), written to
``docs/results/benchmarks/RENDER_RESULTS.md``.

Run from the repository root: ``python -m benchmarks.render [--images 256] [--repeats 5] [--baseline REV]
[--out PATH]``.

Cases: independent frames (a new episode seed per image: appearance sampled and world details generated every
time) and episodes (a batch of B episodes stepped frame by frame, as the closed-loop simulator renders), each
with full domain randomisation and nominal appearance, at three image sizes, and the default size without
supersampling (``CameraConfig(supersample=1)``, the fast mode).

With ``--baseline REV`` the renderer of git revision ``REV`` is measured too, interleaved with the working
tree's: two worker processes (one per renderer, NumPy/BLAS/OpenCV threads pinned to 1) time the same case
alternately, repeat after repeat, so both see the same machine load; each renderer's images of the first repeat
are compared pixel by pixel. Reported: medians over repeats of wall-clock and CPU-time throughput.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from hocbf._provenance import command_line, markdown_lines, run_info

ROOT = os.path.abspath(os.path.join(os.path.dirname(__file__), ".."))
SIZES = [(80, 200), (64, 160), (120, 320)]
B = 32  # episodes per batch in the episodes workload


# ---------------------------------------------------------------------- worker (imports the renderer under test)
def _scenes_independent(rd, Scene, n: int, seed: int):
    import numpy as np

    rng = np.random.default_rng(seed)
    roads = [rd.random_road(i, length=400.0) for i in range(4)]
    out = []
    for i in range(n):
        s = float(rng.uniform(10, 250))
        obs = [(s + float(rng.uniform(15, 25)), float(rng.choice([-1, 1]) * rng.uniform(1.0, 1.5)))]
        ego = (s, float(rng.uniform(-1, 1)), float(rng.uniform(-0.1, 0.1)))
        out.append(Scene(roads[i % 4], ego, obs, seed=seed * 100000 + i))
    return out


def _episode_frames(rd, Scene, batch: int, steps: int, seed: int):
    import numpy as np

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


def _renderer():
    """``road`` module, ``Camera``, ``CameraConfig``, ``Scene``, ``Randomization`` of the ``examples`` package on the
    path: the subpackage layout, or the flat one of revisions before it (for ``--baseline``)."""
    try:
        from examples.vehicle.camera.appearance import Randomization
        from examples.vehicle.camera.geometry import CameraConfig
        from examples.vehicle.camera.renderer import Camera
        from examples.vehicle.camera.scene import Scene
        from examples.vehicle.sim import road
    except ModuleNotFoundError:                  # a revision with the flat layout
        camera = importlib.import_module("examples.vehicle.camera")
        road = importlib.import_module("examples.vehicle.road")
        Randomization = importlib.import_module("examples.vehicle.render").Randomization
        return road, camera.Camera, camera.CameraConfig, camera.Scene, Randomization
    return road, Camera, CameraConfig, Scene, Randomization


def _worker() -> None:
    """Answer one JSON case per stdin line with ``{"wall": img/s, "cpu": img/s}`` on stdout."""
    import cv2
    import numpy as np

    rd, Camera, CameraConfig, Scene, Randomization = _renderer()
    cv2.setNumThreads(1)
    last = None
    for line in sys.stdin:
        case = json.loads(line)
        save = case.pop("save", None)
        rand = Randomization() if case["appearance"] == "randomised" else Randomization.none()
        cam = Camera(CameraConfig(image_size=tuple(case["size"]), supersample=case["supersample"]), rand)
        if case["workload"] == "independent":
            batches = [_scenes_independent(rd, Scene, case["images"], seed=1)]
        else:
            batches = _episode_frames(rd, Scene, B, max(1, case["images"] // B), seed=2)
        n = sum(len(b) for b in batches)
        if case != last or save:  # warm-up: imports, caches of the first road blocks
            images = [cam.render(b) for b in batches]
            last = case
        t, c = time.perf_counter(), time.process_time()
        for b in batches:
            cam.render(b)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
        if save:
            np.save(save, np.concatenate(images))
        print(json.dumps({"wall": n / wall, "cpu": n / cpu}), flush=True)


# ---------------------------------------------------------------------- driver
class _Renderer:
    """A worker process rendering with the ``examples`` package found under ``root``."""

    def __init__(self, root: str):
        env = dict(os.environ, PYTHONPATH=root, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
        self.proc = subprocess.Popen(
            [sys.executable, os.path.abspath(__file__), "--worker"],
            env=env, cwd=root, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
        )  # fmt: skip

    def time(self, case: dict) -> dict:
        self.proc.stdin.write(json.dumps(case) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"benchmark worker failed on {case}")
        return json.loads(line)

    def close(self) -> None:
        self.proc.stdin.close()
        self.proc.wait()


def _checkout(rev: str, into: str) -> None:
    """Extract the ``examples`` package of git revision ``rev`` under ``into``."""
    archive = subprocess.run(
        ["git", "-C", ROOT, "archive", rev, "examples/__init__.py", "examples/vehicle"], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", into], input=archive, check=True)


def _cases(images: int) -> list[dict]:
    cases = []
    for size, ss in [(s, 2) for s in SIZES] + [(SIZES[0], 1)]:
        for appearance in ("randomised", "nominal"):
            for workload in ("independent", "episodes"):
                cases.append(dict(size=size, supersample=ss, appearance=appearance, workload=workload, images=images))
    return cases


def _label(case: dict) -> str:
    steps = max(1, case["images"] // B)
    workload = "independent frames" if case["workload"] == "independent" else f"episodes (B={B}, {steps} steps)"
    size = f"{case['size'][0]}x{case['size'][1]}"
    return f"| {size} | {case['supersample']}x | {case['appearance']} | {workload} |"


def main(argv=None) -> int:
    import numpy as np

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--images", type=int, default=256)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--baseline", help="git revision whose renderer is measured alongside the working tree's")
    p.add_argument("--out", default=None, help="results file (default docs/results/benchmarks/RENDER_RESULTS.md)")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        _worker()
        return 0
    if args.out is None:
        from benchmarks import RESULTS_DIR  # not at the top: the worker runs without the package

        args.out = str(RESULTS_DIR / "RENDER_RESULTS.md")
    load0 = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        roots = {"after": ROOT}
        if args.baseline:
            roots = {"before": os.path.join(tmp, "baseline"), **roots}
            os.mkdir(roots["before"])
            _checkout(args.baseline, roots["before"])
        workers = {name: _Renderer(root) for name, root in roots.items()}
        rows = []
        for case in _cases(args.images):
            runs = {name: [] for name in workers}
            for r in range(args.repeats):
                for name, w in workers.items():
                    save = os.path.join(tmp, f"{name}.npy") if r == 0 else None
                    runs[name].append(w.time(dict(case, save=save)))
            med = {name: {k: statistics.median(x[k] for x in v) for k in ("wall", "cpu")} for name, v in runs.items()}
            diff = None
            if args.baseline:
                a, b = (np.load(os.path.join(tmp, f"{name}.npy")).astype(np.int16) for name in ("before", "after"))
                diff = np.abs(a - b)
            rows.append((case, med, diff))
            print(_label(case), {n: round(m["wall"]) for n, m in med.items()}, flush=True)
        for w in workers.values():
            w.close()
    _write(args, argv, rows, load0)
    print(f"wrote {args.out}")
    return 0


def _write(args, argv, rows, load0) -> None:

    info = run_info(command_line("python -m benchmarks.render", argv), packages=("numpy", "cv2"))
    baseline = f"; `before`: the renderer of `{args.baseline}`, `after`: the working tree, timed alternately"
    baseline = baseline if args.baseline else ""
    names = list(rows[0][1])
    head = " | ".join(f"{n} wall | {n} CPU" for n in names)
    extra = " | speed-up (wall) | speed-up (CPU) | pixel diff: mean / max |" if args.baseline else ""
    lines = [
        "# Camera rendering throughput",
        "",
        *markdown_lines(info),
        "- Processes: one per renderer, NumPy/BLAS/OpenCV threads pinned to 1",
        f"- Load average before/after: {load0[0]:.1f} / {os.getloadavg()[0]:.1f} (other jobs share these cores: wall "
        "figures move with the load, CPU-time figures less so)",
        f"- Images per second, median of {args.repeats} repeats of {args.images} images" + baseline,
        "",
        f"| image (HxW) | supersampling | appearance | workload | {head}{extra}",
        "|---|---|---|---|" + "---|" * (2 * len(names)) + ("---|---|---|" if args.baseline else ""),
    ]  # fmt: skip
    for case, med, diff in rows:
        cells = " | ".join(f"{med[n]['wall']:.0f} | {med[n]['cpu']:.0f}" for n in names)
        line = f"{_label(case)} {cells} |"
        if diff is not None:
            up = [med["after"][k] / med["before"][k] for k in ("wall", "cpu")]
            line += f" {up[0]:.2f}x | {up[1]:.2f}x | {diff.mean():.4f} / {diff.max()} |"
        lines.append(line)
    lines += [
        "",
        "Per-process figures; the dataset generator and the closed-loop simulator parallelise over processes."
        + " Pixel diff: mean and largest absolute difference (levels of 255) between the two renderers' images."
        * bool(args.baseline),
    ]
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    raise SystemExit(main())
