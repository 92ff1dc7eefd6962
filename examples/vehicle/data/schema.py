"""Format of the expert dataset: fields, units, files, errors and the version of the code that wrote it.

Per step ``t`` (state at time ``t dt``, labels over ``[t dt, (t + 1) dt]``) the dataset holds, shape (E, T):

====================  ===========  =====================================================================
field                 unit         meaning
====================  ===========  =====================================================================
image                 -            uint8 RGB, shape (E, T, H, W, 3); zeros where ``valid == 0``
s, d, mu, v, delta    m, m, rad,   ego state (arc length, lateral offset left positive, heading relative to
                      m/s, rad     the road, speed, steering angle)
kappa                 1/m          road curvature at ``s``
ds                    m            ``s_obs - s_ego`` of the nearest obstacle car by ``|ds|``; NaN without one
d_obs                 m            that car's lateral offset (the car, not its disk centre); NaN without one
present               -            1 if an obstacle exists and ``ds`` in [-10, 60] m
ds_mask               -            1 if present and ``ds`` in [-5, 40] m (where ``ds``, ``d_obs`` losses count)
a, omega              m/s^2, rad/s layer-model (5-state) controls over the step: the step means of the expert's
                                   ``a``, ``omega``, so ``v(t+dt) = v + a dt`` and ``delta(t+dt) = delta + omega dt``
jerk, steer_acc       m/s^3,       the expert's own (7-state model) controls over the step
                      rad/s^2
expert_status         -            0 solved, 1 solved by the fallback solver, 2 failed (backup control), -1 ended
valid                 -            1 while the episode runs; 0 after it ended early (crash or off lane)
====================  ===========  =====================================================================

Float fields are float32 and NaN where ``valid == 0``. Per episode, shape (E,): ``episode`` (index within the
seed), ``appearance_seed``, ``n_obstacles``, ``end_step``, ``end_reason`` (index into
:data:`examples.vehicle.sim.simulate.END_REASONS`); ``obstacles`` (E, M, 2) holds the cars' ``(s, d)`` (m), NaN where
absent.

Storage: ``DIR/shard-00000.npz`` with ``shard_episodes`` consecutive episodes each, written atomically (temporary
file in ``DIR``, fsync, :func:`os.replace`), and ``DIR/card.json`` (counts, ranges, seeds, camera, field units,
per-shard episode ranges and checksums), rewritten atomically after each shard. A re-run with the same arguments
skips the complete shards and discards partial temporary files; a larger ``episodes`` extends the dataset. A
missing or corrupt (truncated, hand-edited) card is rebuilt by a re-run from the shard files that match the settings.
Episode ``i`` depends only on ``(seed, i)`` and the configuration, never on the number of workers.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path
from typing import NamedTuple

from examples.vehicle.data.labels import MASK_WINDOW, PRESENT_WINDOW

__all__ = ["FORMAT", "GENERATOR_VERSION", "CARD_NAME", "STEP_FIELDS", "EPISODE_FIELDS", "DatasetError",
           "DatasetNotFoundError", "shard_path", "code_version"]

FORMAT = "hocbf.vehicle.dataset/1"   #: ``format`` entry of the card and of every shard
GENERATOR_VERSION = "1.0"            #: bumped whenever the generated content of a configuration changes
CARD_NAME = "card.json"


class _Field(NamedTuple):
    dtype: str
    unit: str
    description: str


STEP_FIELDS: dict[str, _Field] = {
    "image": _Field("uint8", "-", "RGB camera image (H, W, 3); zeros where valid == 0"),
    "s": _Field("float32", "m", "arc length along the road"),
    "d": _Field("float32", "m", "lateral offset from the centreline, left positive"),
    "mu": _Field("float32", "rad", "heading relative to the road tangent, counter-clockwise positive"),
    "v": _Field("float32", "m/s", "speed"),
    "delta": _Field("float32", "rad", "steering angle"),
    "kappa": _Field("float32", "1/m", "road curvature at s"),
    "ds": _Field("float32", "m", "s_obs - s_ego of the nearest obstacle car by |ds|; NaN without obstacles"),
    "d_obs": _Field("float32", "m", "lateral offset of that car (not its disk centre); NaN without obstacles"),
    "present": _Field("uint8", "-", f"1 if an obstacle exists and ds in {list(PRESENT_WINDOW)} m"),
    "ds_mask": _Field("uint8", "-", f"1 if present and ds in {list(MASK_WINDOW)} m: ds, d_obs losses count"),
    "a": _Field("float32", "m/s^2", "layer-model acceleration over the step (mean of the expert's a)"),
    "omega": _Field("float32", "rad/s", "layer-model steering rate over the step (mean of the expert's omega)"),
    "jerk": _Field("float32", "m/s^3", "expert control: jerk over the step"),
    "steer_acc": _Field("float32", "rad/s^2", "expert control: steering acceleration over the step"),
    "expert_status": _Field("int8", "-", "0 solved, 1 solved by fallback, 2 failed (backup control), -1 ended"),
    "valid": _Field("uint8", "-", "1 while the episode runs, 0 after it ended early"),
}

EPISODE_FIELDS: dict[str, _Field] = {
    "episode": _Field("int64", "-", "episode index within the base seed"),
    "appearance_seed": _Field("int64", "-", "camera appearance seed (Scene.seed) of the episode"),
    "n_obstacles": _Field("int64", "-", "number of obstacle cars"),
    "end_step": _Field("int64", "-", "steps the episode ran (valid steps)"),
    "end_reason": _Field("int64", "-", "index into examples.vehicle.sim.simulate.END_REASONS (steps, crash, off_lane)"),
    "obstacles": _Field("float32", "m", "obstacle cars (s, d), shape (M, 2); NaN where absent"),
}


class DatasetError(ValueError):
    """A dataset directory is corrupt, incomplete or was generated with other settings."""


class DatasetNotFoundError(DatasetError, FileNotFoundError):
    """There is no dataset (directory or ``card.json``) where one was expected."""


def shard_path(directory: str | os.PathLike, index: int) -> Path:
    """``DIR/shard-00000.npz`` for shard ``index``."""
    return Path(directory) / f"shard-{int(index):05d}.npz"


_CODE_MODULES = (                # below examples/vehicle: the code that determines a shard's content
    "model.py", "camera/geometry.py", "camera/appearance.py", "camera/scene.py", "camera/painter.py",
    "camera/renderer.py", "sim/road.py", "sim/scenarios.py", "sim/simulate.py", "expert/nmpc.py",
    "expert/nmpc_expert.py", "data/config.py", "data/dart.py", "data/labels.py", "data/shard.py",
)


def code_version() -> str:
    """Hash of the vehicle modules that determine a shard's content (recorded in the card and every shard).

    Shards of one dataset written by different code are reported when generation resumes.
    """
    h = hashlib.sha256()
    for name in _CODE_MODULES:
        h.update((Path(__file__).parents[1] / name).read_bytes())
    return h.hexdigest()[:16]
