"""Train the driving policy (:class:`examples.vehicle.learn.policy.DrivingPolicy`) from NMPC-expert data.

Losses (paper Sec. V, reference code): MSE on ``v_hat``, ``delta_hat`` (targets ``v + dt a``, ``delta + dt omega``
from the expert), on the estimated ``d``, ``mu``, ``kappa``, on ``ds``, ``d_obs`` only inside the obstacle window
(``ds_mask``), a logistic loss on obstacle presence, and MSE of the layer output against the expert's
``(a, omega)``. Each term is normalised by its typical magnitude. Training drops the control bounds (the labels
satisfy them); deployment puts them back with the feasibility CBF
(:class:`examples.vehicle.evaluation.vision.VisionController`).

With ``perception`` (an ``estimator.pt``) the conv encoder is copied from that estimator and, by default, kept
fixed: its features of every frame are computed once (:func:`encode_dataset`) and training runs on them, about a
hundred steps per second on one core instead of a few.

Checkpoints (:mod:`examples.vehicle.learn.checkpoint`: tensors and plain values, read without running code) are
written atomically after every epoch with the optimiser state, so a re-run resumes (or extends a run to more
epochs).
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch
from torch.nn import functional as F

from examples.vehicle.constants import DT, U_MAX
from examples.vehicle.learn.batches import FIELDS, sequence_batches
from examples.vehicle.learn.checkpoint import MESSAGES, CheckpointError, read_checkpoint, write_checkpoint
from examples.vehicle.learn.policy import ESTIMATE_SCALE, ESTIMATED, DrivingPolicy
from examples.vehicle.learn.splits import train_val_split

__all__ = ["TrainConfig", "train_policy", "load_policy", "export_policy", "policy_loss", "encode_dataset"]

LABEL_SCALE = {"v_hat": 0.5, "delta_hat": 0.05}
#: what a checkpoint's config means by a setting it lacks (it was written before the setting existed)
_LEGACY_CONFIG = {"speed_target": "hold"}


@dataclass
class TrainConfig:
    """Hyper-parameters of :func:`train_policy` (CPU-sized defaults; ``full()`` for the paper's setting)."""

    variant: str = "dcbf"
    lane_cbf: bool = True
    epochs: int = 8
    steps_per_epoch: int = 60
    batch: int = 16
    seq: int = 16
    lr: float = 1e-3
    control_weight: float = 1.0
    val_fraction: float = 0.1
    seed: int = 0
    dropout: float = 0.3
    input_scale: float = 0.5
    perception: str | None = None        #: estimator.pt initialising the conv encoder (then input_scale 1)
    freeze_perception: bool = True       #: keep that encoder fixed (its features are computed once)
    speed_target: str = "cruise"         #: the control head's base speed (DrivingPolicy; older checkpoints "hold")

    @classmethod
    def full(cls, **kw) -> TrainConfig:
        """The reference setting: batch 64 x sequence 32, many more steps."""
        return cls(**({"epochs": 40, "steps_per_epoch": 400, "batch": 64, "seq": 32} | kw))


def policy_loss(out, fields, control_weight: float = 1.0) -> tuple[torch.Tensor, dict]:
    """Normalised multi-task loss of one batch; returns the total and its parts (floats)."""
    valid = fields["valid"]
    def mean(x, mask):
        return (x * mask).sum() / mask.sum().clamp(min=1.0)
    scale = torch.tensor(ESTIMATE_SCALE)
    truth = torch.stack([fields[k] for k in ESTIMATED], -1)
    err = ((out.estimates - truth) / scale) ** 2
    window = fields["ds_mask"] * valid
    parts = {
        "state": mean(err[..., [0, 1, 4]].mean(-1), valid),
        "obstacle": mean(err[..., [2, 3]].mean(-1), window),
        "presence": mean(F.binary_cross_entropy_with_logits(out.presence, fields["present"], reduction="none"), valid),
    }
    v_lab = fields["v"] + DT * fields["a"]
    d_lab = fields["delta"] + DT * fields["omega"]
    parts["targets"] = mean(((out.targets[..., 0] - v_lab) / LABEL_SCALE["v_hat"]) ** 2
                            + ((out.targets[..., 1] - d_lab) / LABEL_SCALE["delta_hat"]) ** 2, valid) / 2
    u_lab = torch.stack([fields["a"], fields["omega"]], -1)
    parts["control"] = mean((((out.u - u_lab) / torch.tensor(U_MAX, dtype=torch.float32)) ** 2).mean(-1), valid)
    total = sum(v for k, v in parts.items() if k != "control") + control_weight * parts["control"]
    return total, {k: float(v.detach()) for k, v in parts.items()}


def _forward(policy, images, fields):
    """``images`` (B, T, 3, H, W) or cached encoder features (B, T, F)."""
    measured = torch.stack([fields["v"], fields["delta"]], -1)
    truth = None
    if policy.variant == "dcbf_gt":
        truth = (torch.stack([fields[k] for k in ESTIMATED], -1), fields["present"] > 0.5)
    if images.ndim == 3:
        return policy(None, measured, truth=truth, features=images)
    return policy(images, measured, truth=truth)


def _build_policy(cfg: dict, variant: str | None = None, lane_cbf: bool | None = None) -> DrivingPolicy:
    cfg = {**_LEGACY_CONFIG, **cfg}
    return DrivingPolicy(variant or cfg["variant"], cfg["lane_cbf"] if lane_cbf is None else lane_cbf,
                         dropout=cfg.get("dropout", 0.3), input_scale=cfg.get("input_scale", 0.5),
                         speed_target=cfg["speed_target"])


def _restore(policy: DrivingPolicy, state: dict, path: Path) -> None:
    """Load the checkpoint weights ``state["model"]`` into ``policy``; a mismatch names the file."""
    try:
        policy.load_state_dict(state["model"])
    except RuntimeError as exc:
        raise CheckpointError(MESSAGES["policy"].format(path=path, why=str(exc).splitlines()[0])) from None


def encode_dataset(policy: DrivingPolicy, images: np.ndarray, chunk: int = 256, progress: bool = True):
    """The policy encoder's features of every frame, ``images`` (E, T, H, W, 3) uint8 -> (E, T, F) float32."""
    from tqdm import tqdm

    E, T = images.shape[:2]
    flat = images.reshape(E * T, *images.shape[2:])
    out = []
    policy.trunk.eval()
    with torch.no_grad():
        for i in tqdm(range(0, len(flat), chunk), desc="encoding frames", disable=not progress, leave=False):
            x = torch.from_numpy(flat[i:i + chunk]).permute(0, 3, 1, 2).float().div_(255.0)
            out.append(policy.encode(x.unsqueeze(1))[:, 0])
    return torch.cat(out).reshape(E, T, -1)


def _same_run(saved: dict, wanted: dict) -> bool:
    """A checkpoint continues a run whose settings equal ``wanted`` except (possibly more) epochs (a checkpoint
    written before the speed target existed is a ``"hold"`` run)."""
    saved = {**_LEGACY_CONFIG, **saved}
    return {k: v for k, v in saved.items() if k != "epochs"} == {k: v for k, v in wanted.items() if k != "epochs"}


def train_policy(data: dict, config: TrainConfig, checkpoint: str | Path, progress: bool = True,
                 init: str | Path | None = None) -> dict:
    """Train (or resume) a policy; writes ``checkpoint`` each epoch and returns the training history.

    Parameters
    ----------
    data : dict of arrays
        ``image`` (E, T, H, W, 3) uint8 and the per-step fields (E, T) of :mod:`examples.vehicle.data.schema`
        (NaN entries, e.g. ``ds`` without an obstacle, count as 0 and are masked by ``ds_mask`` / ``valid``).
    config : TrainConfig
    checkpoint : path
        ``.pt`` file; if it exists with the same config (the number of epochs may grow), training resumes from it.
    init : path, optional
        Warm start when ``checkpoint`` does not exist yet: the weights, epoch count and history of this
        checkpoint (e.g. a shipped, optimiser-free one from :func:`export_policy`; same variant) with a fresh
        optimiser; training continues to ``config.epochs``.
    """
    from tqdm import tqdm

    missing = [k for k in ("image",) + FIELDS if k not in data]
    if missing:
        raise KeyError(f"dataset lacks fields {missing}")
    checkpoint = Path(checkpoint)
    torch.manual_seed(config.seed)
    train_ep, val_ep = train_val_split(len(data["image"]), config.val_fraction, config.seed)
    if config.perception is not None and config.input_scale != 1.0:
        raise ValueError("a pretrained perception encoder reads full frames: set input_scale=1.0")
    policy = _build_policy(asdict(config))
    frozen = config.perception is not None and config.freeze_perception
    encoder = [p for name, p in policy.named_parameters() if name.startswith(("trunk.encoder.", "trunk.project."))]
    for p_ in encoder:
        p_.requires_grad_(not frozen)
    optim = torch.optim.Adam([p_ for p_ in policy.parameters() if p_.requires_grad], lr=config.lr)
    history, start, restored = [], 0, False
    if checkpoint.exists():
        state = read_checkpoint(checkpoint)
        if _same_run(state["config"], asdict(config)):
            if "optim" not in state:
                raise CheckpointError(MESSAGES["optim"].format(path=checkpoint))
            _restore(policy, state, checkpoint)
            try:
                optim.load_state_dict(state["optim"])
            except (ValueError, KeyError, TypeError) as exc:
                raise CheckpointError(MESSAGES["policy"].format(path=checkpoint, why=exc)) from None
            history, start, restored = state["history"], state["epoch"], True
    elif init is not None:
        state = read_checkpoint(init)
        saved = {**_LEGACY_CONFIG, **state["config"]}
        if (saved["variant"], saved["lane_cbf"], saved["speed_target"]) != (config.variant, config.lane_cbf,
                                                                             config.speed_target):
            raise ValueError(f"init checkpoint {init} is a {saved['variant']!r} policy (lane_cbf={saved['lane_cbf']}, "
                             f"speed_target={saved['speed_target']!r}); this run trains {config.variant!r} "
                             f"(lane_cbf={config.lane_cbf}, speed_target={config.speed_target!r})")
        _restore(policy, state, Path(init))
        history, start, restored = [dict(r, init=str(init)) for r in state["history"]], state["epoch"], True
    if config.perception is not None and not restored:
        policy.load_perception(config.perception)
    features = encode_dataset(policy, data["image"], progress=progress) if frozen else None
    rng = np.random.default_rng(config.seed + start)
    batches = sequence_batches(data, train_ep, config.batch, config.seq, rng, features)
    val_rng = np.random.default_rng(10_000 + config.seed)
    val_batches = [next(sequence_batches(data, val_ep, config.batch, config.seq, val_rng, features))
                   for _ in range(4)] if len(val_ep) else []
    for epoch in range(start, config.epochs):
        policy.train()
        if frozen:
            policy.trunk.encoder.eval()  # fixed batch-norm statistics (the cached features used them)
        t_epoch = time.perf_counter()
        bar = tqdm(range(config.steps_per_epoch), desc=f"{config.variant} epoch {epoch + 1}/{config.epochs}",
                   disable=not progress, leave=False)
        losses = []
        for _ in bar:
            images, fields = next(batches)
            loss, _ = policy_loss(_forward(policy, images, fields), fields, config.control_weight)
            optim.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 10.0)
            optim.step()
            losses.append(float(loss.detach()))
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3f}")
        record = {"epoch": epoch + 1, "train_loss": float(np.mean(losses)),
                  "wall_time_s": time.perf_counter() - t_epoch}
        if val_batches:
            policy.eval()
            with torch.no_grad():
                parts = [policy_loss(_forward(policy, im, fl), fl, config.control_weight) for im, fl in val_batches]
            record["val_loss"] = float(np.mean([float(p[0]) for p in parts]))
            record["val_parts"] = {k: float(np.mean([p[1][k] for p in parts])) for k in parts[0][1]}
        history.append(record)
        if progress:
            print(json.dumps(record))
        write_checkpoint({"config": asdict(config), "model": policy.state_dict(), "optim": optim.state_dict(),
                          "history": history, "epoch": epoch + 1}, checkpoint)
    return {"history": history, "train_episodes": train_ep.tolist(), "val_episodes": val_ep.tolist()}


def load_policy(checkpoint: str | Path, variant: str | None = None, lane_cbf: bool | None = None) -> DrivingPolicy:
    """A trained policy in eval mode; ``variant``/``lane_cbf`` may differ from training (same weights).

    The file is read by :func:`~examples.vehicle.learn.checkpoint.read_checkpoint` (tensors and plain values only);
    raises :class:`~examples.vehicle.learn.checkpoint.CheckpointError` naming it if it is unsafe, malformed or does not
    fit the policy.
    """
    path = Path(checkpoint)
    state = read_checkpoint(path)
    try:
        policy = _build_policy(state["config"], variant, lane_cbf)
    except (ValueError, TypeError) as exc:
        raise CheckpointError(MESSAGES["policy"].format(path=path, why=exc)) from None
    _restore(policy, state, path)
    return policy.eval()


def export_policy(checkpoint: str | Path, destination: str | Path) -> Path:
    """Copy a checkpoint without its optimiser state (what ships in ``examples/vehicle/assets``)."""
    state = read_checkpoint(checkpoint)
    return write_checkpoint({k: state[k] for k in ("config", "model", "history", "epoch")}, destination)
