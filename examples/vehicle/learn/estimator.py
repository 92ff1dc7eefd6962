"""Train the CNN state estimator (:class:`perception.LearnedEstimator`) on the expert dataset, with honest metrics.

Episodes (never frames) are split into train / validation / test sets, so the test frames come from roads,
obstacles and appearances the network never saw. The network regresses ``d, mu, ds, d_obs, v, delta`` (and, if
asked, whether an obstacle is near, ``ds_mask``) from one image (or, with ``recurrent=True``, from a sequence);
``ds`` and ``d_obs`` count only where ``ds_mask`` is 1, every output only where ``valid`` is 1. The epoch with the
lowest validation loss is kept; the reported ``std`` per output is calibrated on the validation episodes (RMS
error) and checked on the test episodes (ratio of the test RMS error to it, and the fraction of test errors
within one and two ``std``).

Writes ``OUT/estimator.pt`` (:meth:`~perception.LearnedEstimator.save`) and ``OUT/metrics.json`` beside it, and
optionally a markdown results file (:func:`results_markdown`).

Command line (:mod:`examples.vehicle.learn.commands`): ``python -m examples.vehicle train-estimator --data DIR --out DIR
[--results FILE.md]``.
"""

from __future__ import annotations

import json
import math
import os
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from examples.vehicle.constants import RECORDED_PACKAGES
from examples.vehicle.learn.splits import train_val_test_split
from hocbf._provenance import markdown_lines, run_info

__all__ = [
    "ESTIMATOR_NAMES", "ESTIMATOR_CHOICES", "PRESENT_THRESHOLD", "MASKED_BY_OBSTACLE", "TARGET_MAE", "CHECKPOINT_NAME",
    "METRICS_NAME", "NETWORK_DEPTH",
    "frame_arrays", "sequence_arrays", "train_estimator", "results_markdown",
]

ESTIMATOR_NAMES = ("d", "mu", "ds", "d_obs", "v", "delta")   #: regressed quantities (m, rad, m, m, m/s, rad)
#: every output a run may ask for: :data:`ESTIMATOR_NAMES` and ``ds_mask``, whether an obstacle is where the
#: network localises it (the dataset's 0/1 label: ``ds`` in ``MASK_WINDOW``, from 5 m behind, when the ego has
#: passed it, to 40 m ahead; regressed like the others, read against :data:`PRESENT_THRESHOLD`)
ESTIMATOR_CHOICES = (*ESTIMATOR_NAMES, "ds_mask")
PRESENT_THRESHOLD = 0.5     #: the regressed ``ds_mask`` above this reads as an obstacle present
MASKED_BY_OBSTACLE = ("ds", "d_obs")                         #: these count only where ``ds_mask`` is 1
TARGET_MAE = {"d": 0.15, "d_obs": 0.25}                      #: accuracy targets on held-out episodes (m)
CHECKPOINT_NAME = "estimator.pt"
METRICS_NAME = "metrics.json"
_UNITS = {"d": "m", "mu": "rad", "ds": "m", "d_obs": "m", "v": "m/s", "delta": "rad", "ds_mask": "-"}
NETWORK_DEPTH = 5                                            #: conv layers of the default network


def _targets(data: dict, names: Sequence[str]):
    """Targets (E, T, k) and their mask (E, T, k) from the dataset fields."""
    valid = data["valid"].astype(bool)
    obstacle = valid & data["ds_mask"].astype(bool)
    tgt = np.stack([data[n].astype(np.float64) for n in names], axis=-1)
    mask = np.stack([obstacle if n in MASKED_BY_OBSTACLE else valid for n in names], axis=-1)
    return np.where(mask, tgt, 0.0), mask


def frame_arrays(data: dict, episodes, names: Sequence[str] = ESTIMATOR_NAMES, frame_stride: int = 1):
    """Single frames of ``episodes``: images (N, H, W, 3) uint8, targets (N, k), mask (N, k) bool.

    Only valid steps with ``t % frame_stride == 0`` are taken.
    """
    if int(frame_stride) < 1:
        raise ValueError(f"frame_stride must be >= 1, got {frame_stride}")
    rows = np.asarray(episodes, dtype=np.int64)
    tgt, mask = _targets(data, names)
    T = data["valid"].shape[1]
    take = data["valid"][rows].astype(bool) & (np.arange(T) % int(frame_stride) == 0)[None, :]
    e, t = np.nonzero(take)
    e = rows[e]
    return data["image"][e, t], tgt[e, t], mask[e, t]


def sequence_arrays(data: dict, episodes, names: Sequence[str] = ESTIMATOR_NAMES, seq_len: int | None = None):
    """Non-overlapping windows of ``seq_len`` steps (default whole episodes) that start at a valid step.

    Returns images (N, L, H, W, 3) uint8, targets (N, L, k), mask (N, L, k) bool (False after an episode ended).
    """
    rows = np.asarray(episodes, dtype=np.int64)
    tgt, mask = _targets(data, names)
    T = data["valid"].shape[1]
    L = T if seq_len is None else int(seq_len)
    if not 1 <= L <= T:
        raise ValueError(f"seq_len must lie in [1, {T}], got {seq_len}")
    pairs = [(e, t0) for e in rows for t0 in range(0, T - L + 1, L) if data["valid"][e, t0]]
    e = np.array([p[0] for p in pairs], dtype=np.int64)[:, None]
    t = np.array([p[1] for p in pairs], dtype=np.int64)[:, None] + np.arange(L)[None, :]
    return data["image"][e, t], tgt[e, t], mask[e, t]


def _load_init(path: Path, names, size, recurrent: bool, test: np.ndarray):
    """The checkpoint to continue from, its network keywords and what its metrics say about earlier training."""
    from perception import LearnedEstimator

    if not path.is_file():
        raise FileNotFoundError(f"init checkpoint {path} does not exist")
    est = LearnedEstimator.load(path)
    if est.names != tuple(names) or est.image_size != tuple(size) or est.recurrent != recurrent:
        raise ValueError(f"init checkpoint {path} estimates {est.names} from {est.image_size} images "
                         f"(recurrent={est.recurrent}); this run asks {tuple(names)} from {tuple(size)} "
                         f"(recurrent={recurrent})")
    previous, network = None, {}
    metrics_path = path.with_name(METRICS_NAME)
    if metrics_path.is_file():
        old = json.loads(metrics_path.read_text())
        if old["split"]["test_episode_ids"] != [int(i) for i in test]:
            raise ValueError(f"init checkpoint {path} was trained with another episode split (see {metrics_path}); "
                             "use its seed, val_fraction and test_fraction so no test episode is trained on")
        tr = old["training"]
        previous = {"epochs": int(tr["epochs"]), "history_all": tr.get("history_all", tr["history"])}
        network = tr.get("network", {})
    return est, network, previous


def _errors(est, images, targets, mask, names) -> dict:
    """Errors of ``est`` per name (SI): MAE, RMSE, bias, median and 95th percentile of |error|, count."""
    err = (est.predict(images) - targets).reshape(-1, len(names))
    w = mask.reshape(-1, len(names))
    out = {key: {} for key in ("mae", "rmse", "bias", "median_abs", "p95_abs", "count")}
    for j, n in enumerate(names):
        e = err[w[:, j], j]
        out["count"][n] = int(e.size)
        stats = (np.mean(np.abs(e)), np.sqrt(np.mean(e * e)), np.mean(e), np.median(np.abs(e)),
                 np.percentile(np.abs(e), 95)) if e.size else (math.nan,) * 5
        for key, val in zip(("mae", "rmse", "bias", "median_abs", "p95_abs"), stats):
            out[key][n] = float(val)
    return out, err, w


def _presence_detection(err: np.ndarray, targets: np.ndarray, mask: np.ndarray, names) -> dict:
    """How the regressed ``ds_mask`` detects obstacles on held-out frames, read as present above
    :data:`PRESENT_THRESHOLD`: the share of frames with an obstacle near (``ds_mask`` 1) it misses, and of frames
    without one it calls present."""
    names = list(names)
    j, k = names.index("ds_mask"), len(names)
    valid = mask.reshape(-1, k)[:, j]
    truth = targets.reshape(-1, k)[valid, j] > 0.5
    said = ~((err[valid, j] + targets.reshape(-1, k)[valid, j]) <= PRESENT_THRESHOLD)
    return {"threshold": PRESENT_THRESHOLD, "frames_present": int(truth.sum()), "frames_absent": int((~truth).sum()),
            "miss_rate": float(np.mean(~said[truth])) if truth.any() else math.nan,
            "false_alarm_rate": float(np.mean(said[~truth])) if (~truth).any() else math.nan}


def _side_errors(err: np.ndarray, targets: np.ndarray, mask: np.ndarray, names) -> dict:
    """On held-out frames with an obstacle near (``ds_mask``): the share whose estimated ``d_obs`` is on the
    wrong side of the lane centre, over all of them and over those where the ego is on the obstacle's side
    (where an estimator that learned the expert's habit of passing on the far side, not the geometry, errs)."""
    names = list(names)
    k, j, i = len(names), names.index("d_obs"), names.index("d")
    near = mask.reshape(-1, k)[:, j]
    truth = targets.reshape(-1, k)[near]
    estimate = err.reshape(-1, k)[near] + truth
    wrong = np.sign(estimate[:, j]) != np.sign(truth[:, j])
    same = np.sign(truth[:, i]) == np.sign(truth[:, j])
    return {"frames": int(near.sum()), "side_error_rate": float(wrong.mean()) if wrong.size else math.nan,
            "frames_ego_on_obstacle_side": int(same.sum()),
            "side_error_rate_ego_on_obstacle_side": float(wrong[same].mean()) if same.any() else math.nan}


def _calibration_check(err: np.ndarray, w: np.ndarray, std: np.ndarray, names) -> dict:
    """On held-out errors: test RMSE / calibrated std, and the share of |error| within 1 and 2 std."""
    out = {}
    for j, n in enumerate(names):
        e = err[w[:, j], j]
        if not e.size:
            out[n] = None
            continue
        out[n] = {"rmse_over_std": float(np.sqrt(np.mean(e * e)) / std[j]),
                  "within_1std": float(np.mean(np.abs(e) <= std[j])),
                  "within_2std": float(np.mean(np.abs(e) <= 2 * std[j]))}
    return out


def train_estimator(data_dir: str | os.PathLike | Sequence[str | os.PathLike], out_dir: str | os.PathLike, *,
                    names: Sequence[str] = ESTIMATOR_NAMES, epochs: int = 8, batch_size: int = 64,
                    lr: float = 1e-3, weight_decay: float = 0.0, frame_stride: int = 1, val_fraction: float = 0.1,
                    test_fraction: float = 0.1, recurrent: bool = False, seq_len: int = 16, seed: int = 0,
                    network: dict | None = None, init: str | os.PathLike | None = None,
                    threads: int | None = None, progress: bool = False, command: str | None = None) -> dict:
    """Train, validate, calibrate and save a :class:`perception.LearnedEstimator`; returns the metrics dict.

    Parameters
    ----------
    data_dir : path or sequence of paths
        A dataset from :func:`examples.vehicle.data.generate.generate`, or several (episodes concatenated in order,
        :func:`examples.vehicle.data.loader.load_datasets`; the split is over all of them).
    out_dir : path
        Where ``estimator.pt`` and ``metrics.json`` go (created if needed).
    names : sequence of str
        Regressed fields, from :data:`ESTIMATOR_CHOICES` (default :data:`ESTIMATOR_NAMES`).
    epochs, batch_size, lr, weight_decay : number
        Adam settings (reference: lr 1e-3, batch 64); ``batch_size`` counts sequences when recurrent.
    frame_stride : int
        Train on every ``frame_stride``-th step only (consecutive frames are nearly identical).
    val_fraction, test_fraction : float
        Shares of the episodes held out for model selection + calibration, and for the reported test metrics.
    recurrent, seq_len : bool, int
        Train the LSTM variant on windows of ``seq_len`` steps; validation/test run over whole episodes (not on
        datasets generated with ``pose_jitter``: their frames jump between poses).
    seed : int
        Split, initialisation, shuffling and dropout seed.
    network : dict, optional
        Network keywords of :class:`perception.LearnedEstimator` (``channels``, ``kernels``, ``strides``...).
    init : path, optional
        Continue training this checkpoint (``names``, image size and ``recurrent`` must match; ``network`` is
        taken from it). If a ``metrics.json`` lies beside it, its split must be this one (else the test episodes
        could have been trained on) and its epochs and loss history are carried into the new metrics. The best
        epoch of *this* call is kept.
    threads : int, optional
        ``torch.set_num_threads``.
    progress : bool
        tqdm bar over epochs.
    command : str, optional
        Recorded in ``metrics.json``.

    Returns
    -------
    dict
        The content of ``metrics.json``: per-output ``test``/``val`` errors (SI), ``calibrated_std``,
        ``calibration_test``, ``baseline_mae`` (predicting the training mean), ``targets``, split and settings;
        ``side_test`` (how often ``d_obs`` is on the wrong side) when ``d`` and ``d_obs`` are regressed,
        ``presence_test`` (missed obstacles, false alarms) when ``ds_mask`` is.
    """
    import torch

    from examples.vehicle.data.card import read_card
    from examples.vehicle.data.config import DatasetConfig
    from examples.vehicle.data.loader import load_datasets
    from perception import LearnedEstimator

    names = tuple(names)
    unknown = [n for n in names if n not in _UNITS]
    if unknown:
        raise ValueError(f"names has unknown estimator output(s) {unknown}; choose from {list(_UNITS)}")
    if threads is not None:
        torch.set_num_threads(int(threads))
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    dirs = [data_dir] if isinstance(data_dir, (str, os.PathLike)) else list(data_dir)
    cards = [read_card(d) for d in dirs]
    jittered = [str(d) for d, c in zip(dirs, cards) if DatasetConfig.from_dict(c["config"]).renders_off_path]
    if recurrent and jittered:
        raise ValueError(f"{jittered} render each frame off the driven pose by an independent offset, so their "
                         "frames do not form a motion a recurrent estimator can follow; train it without them")
    data = load_datasets(dirs, list(dict.fromkeys(["image", "valid", "ds_mask", *names])))
    E, T = data["valid"].shape
    train, val, test = train_val_test_split(E, val_fraction, test_fraction, seed)
    H, W = data["image"].shape[2:4]
    network = dict(network or {})
    previous = None
    if init is None:
        est = LearnedEstimator(names, (H, W), recurrent=recurrent, seed=seed, **network)
    else:
        est, network, previous = _load_init(Path(init), names, (H, W), recurrent, test)
    if recurrent:
        fit_data = sequence_arrays(data, train, names, seq_len)
        val_data, test_data = sequence_arrays(data, val, names), sequence_arrays(data, test, names)
    else:
        fit_data = frame_arrays(data, train, names, frame_stride)
        val_data, test_data = frame_arrays(data, val, names), frame_arrays(data, test, names)
    for split, (_, _, m) in (("training", fit_data), ("validation", val_data), ("test", test_data)):
        empty = [n for j, n in enumerate(names) if not m[..., j].any()]
        if empty:
            raise ValueError(f"the {split} episodes have no labelled frame for {empty} (ds, d_obs need an obstacle "
                             "within ds_mask); generate more episodes or change val_fraction/test_fraction/seed")
    t_loaded = time.perf_counter()
    history = est.fit(*fit_data, val=val_data, epochs=epochs, batch_size=batch_size, lr=lr,
                      weight_decay=weight_decay, seed=seed, progress=progress)
    t_fit = time.perf_counter()
    std = est.calibrate(*val_data)
    val_err, _, _ = _errors(est, *val_data, names)
    test_err, err, w = _errors(est, *test_data, names)
    t_eval = time.perf_counter()
    mean = np.array([fit_data[1][..., j][fit_data[2][..., j]].mean() for j in range(len(names))])
    base = np.abs(test_data[1] - mean).reshape(-1, len(names))
    baseline = {n: float(base[w[:, j], j].mean()) if w[:, j].any() else math.nan for j, n in enumerate(names)}
    est.save(out_dir / CHECKPOINT_NAME)
    detection = _presence_detection(err, *test_data[1:], names) if "ds_mask" in names else None
    sides = _side_errors(err, *test_data[1:], names) if {"d", "d_obs"} <= set(names) else None
    metrics = {
        "format": "hocbf.vehicle.estimator_metrics/1",
        "checkpoint": CHECKPOINT_NAME,
        "names": list(names),
        "units": {n: _UNITS[n] for n in names},
        "test": test_err,
        "val": val_err,
        "calibrated_std": {n: float(s) for n, s in zip(names, std)},
        "calibration_test": _calibration_check(err, w, std, names),
        "baseline_mae": baseline,
        **({"presence_test": detection} if detection else {}),
        **({"side_test": sides} if sides else {}),
        "targets": {n: {"mae_below": v, "test_mae": test_err["mae"][n], "met": bool(test_err["mae"][n] < v)}
                    for n, v in TARGET_MAE.items() if n in names},
        "dataset": {"dir": str(Path(dirs[0]).resolve()), "config": cards[0]["config"],
                    "config_key": cards[0]["config_key"], "episodes": int(E), "steps": int(T),
                    "images": sum(c["counts"]["images"] for c in cards), "generation_runs": cards[0].get("runs", [])},
        "datasets": [{"dir": str(Path(d).resolve()), "config": c["config"], "config_key": c["config_key"],
                      "episodes": c["counts"]["episodes"], "images": c["counts"]["images"],
                      "generation_runs": c.get("runs", [])} for d, c in zip(dirs, cards)],
        "split": {"seed": seed, "train_episodes": int(train.size), "val_episodes": int(val.size),
                  "test_episodes": int(test.size), "train_samples": int(fit_data[0].shape[0]),
                  "val_frames": int(val_data[2][..., 0].sum()), "test_frames": int(test_data[2][..., 0].sum()),
                  "test_episode_ids": [int(i) for i in test]},
        "training": {"epochs": epochs + (previous["epochs"] if previous else 0), "epochs_this_run": epochs,
                     "init": None if init is None else {"checkpoint": str(Path(init).resolve()),
                                                        "epochs": previous["epochs"] if previous else None},
                     "batch_size": batch_size, "lr": lr, "weight_decay": weight_decay,
                     "frame_stride": frame_stride, "recurrent": recurrent, "seq_len": seq_len if recurrent else None,
                     "network": network, "threads": torch.get_num_threads(), "history": history,
                     "history_all": {k: (previous["history_all"][k] if previous else []) + v
                                     for k, v in history.items()}},
        "timings_s": {"load": round(t_loaded - t_start, 1), "fit": round(t_fit - t_loaded, 1),
                      "evaluate": round(t_eval - t_fit, 1), "total": round(time.perf_counter() - t_start, 1)},
        "run": run_info(command, packages=RECORDED_PACKAGES),
    }
    text = json.dumps(metrics, indent=1, allow_nan=True) + "\n"
    tmp = out_dir / f".{METRICS_NAME}.tmp{os.getpid()}"
    tmp.write_text(text)
    os.replace(tmp, out_dir / METRICS_NAME)
    return metrics


def results_markdown(metrics: dict, title: str = "CNN state estimator on the expert dataset") -> str:
    """A markdown report of one ``metrics.json`` (as written by :func:`train_estimator`)."""
    names = metrics["names"]
    ds, tr, sp = metrics["dataset"], metrics["training"], metrics["split"]
    lines = [f"# {title}", "",
             "Generated by `python -m examples.vehicle train-estimator ... --results` from `metrics.json`; do not "
             "edit by hand.", ""]
    lines += ["## Dataset", ""]
    for part in metrics.get("datasets", [ds]):
        cfg = part["config"]
        noise = cfg.get("action_noise", [0.0, 0.0])
        lines.append(f"- `{part['dir']}`: {part['episodes']} episodes x {ds['steps']} steps, {part['images']} images "
                     f"{cfg['image_size'][0]}x{cfg['image_size'][1]}, seed {cfg['seed']}, obstacle fraction "
                     f"{cfg['obstacle_fraction']}, road `{cfg['road']}`, "
                     f"randomisation {'on' if cfg['randomize'] else 'off'}"
                     + (f", expert-action noise (DART) std {noise}" if any(noise) else ""))
        for r in (r for r in part.get("generation_runs", []) if r.get("shards_generated")):
            lines.append(f"  - generation: `{r.get('command')}`: {r['images_generated']} images in {r['wall_s']} s "
                         f"= **{r['images_per_s']} images/s** ({r['executor']} executor, {r['workers']} workers)")
    lines += ["", "## Training", "",
              *markdown_lines(metrics["run"]),
              f"- torch threads: {tr['threads']}",
              f"- split by episode (seed {sp['seed']}): {sp['train_episodes']} train / {sp['val_episodes']} "
              f"validation (model selection, std calibration) / {sp['test_episodes']} test episodes; "
              f"{sp['train_samples']} training {'sequences' if tr['recurrent'] else 'frames'}, "
              f"{sp['test_frames']} test frames",
              f"- {tr['epochs']} epochs{_resumed(tr)}, batch {tr['batch_size']}, Adam lr {tr['lr']}, frame stride "
              f"{tr['frame_stride']}, recurrent {tr['recurrent']}, network {json.dumps(tr['network']) or '{}'}",
              f"- wall time: {metrics['timings_s']}", ""]
    lines += ["## Test episodes (held out)", "",
              "| output | unit | MAE | RMSE | bias | median abs | p95 abs | predict-the-mean MAE | calibrated std "
              "(val) | test RMSE / std | within 1 std | within 2 std | frames |",
              "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    te, cal = metrics["test"], metrics["calibration_test"]
    for n in names:
        c = cal.get(n) or {}
        lines.append(f"| {n} | {metrics['units'][n]} | {te['mae'][n]:.4g} | {te['rmse'][n]:.4g} | "
                     f"{te['bias'][n]:.3g} | {te['median_abs'][n]:.4g} | {te['p95_abs'][n]:.4g} | "
                     f"{metrics['baseline_mae'][n]:.4g} | {metrics['calibrated_std'][n]:.4g} | "
                     f"{c.get('rmse_over_std', math.nan):.3f} | {c.get('within_1std', math.nan):.3f} | "
                     f"{c.get('within_2std', math.nan):.3f} | {te['count'][n]} |")
    lines += ["", "`ds`, `d_obs` count only where an obstacle car is within ds in [-5, 40] m (`ds_mask`). A Gaussian "
              "error with a matching std has RMSE / std = 1 and 68.3 % / 95.4 % within 1 / 2 std.", "",
              "## Targets", ""]
    for n, t in metrics["targets"].items():
        lines.append(f"- MAE({n}) < {t['mae_below']} m: measured {t['test_mae']:.4g} m -> "
                     f"**{'met' if t['met'] else 'NOT met'}**")
    side = metrics.get("side_test")
    if side:
        lines += ["", "## Obstacle side (test episodes, obstacle within `ds_mask`)", "",
                  f"- `d_obs` on the wrong side of the lane centre: {side['side_error_rate']:.4f} of {side['frames']} "
                  f"frames; {side['side_error_rate_ego_on_obstacle_side']:.4f} of the "
                  f"{side['frames_ego_on_obstacle_side']} where the ego is on the obstacle's side"]
    det = metrics.get("presence_test")
    if det:
        lines += ["", "## Obstacle detection (`ds_mask` above {:g}, test episodes)".format(det["threshold"]), "",
                  f"- missed: {det['miss_rate']:.4f} of {det['frames_present']} frames with an obstacle near",
                  f"- false alarms: {det['false_alarm_rate']:.4f} of {det['frames_absent']} frames without one"]
    hist = tr.get("history_all", tr["history"])
    if hist.get("val_loss"):
        lines += ["", "## Loss per epoch (standardised units)", "", "| epoch | train | validation |", "|---|---|---|"]
        for i, (a, b) in enumerate(zip(hist["train_loss"], hist["val_loss"])):
            lines.append(f"| {i + 1} | {a:.4f} | {b:.4f} |")
    return "\n".join(lines) + "\n"


def _resumed(tr: dict) -> str:
    init = tr.get("init")
    if not init:
        return ""
    before = init.get("epochs")
    return f" ({before} in an earlier run, then {tr['epochs_this_run']} from its checkpoint)" if before else \
        f" ({tr['epochs_this_run']} from checkpoint {init['checkpoint']})"


