"""Expert dataset: determinism, atomic shards and resume, card, loader errors, field contracts, executors, CLI."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from examples.vehicle.constants import DT
from examples.vehicle.data import schema, shard
from examples.vehicle.data.card import read_card
from examples.vehicle.data.config import DatasetConfig
from examples.vehicle.data.generate import generate
from examples.vehicle.data.loader import iterate_sequences, load_dataset, load_datasets
from examples.vehicle.data.schema import DatasetError, DatasetNotFoundError, shard_path
from examples.vehicle.data.store import sha256_of

CFG = DatasetConfig(episodes=5, steps=8, seed=1, shard_episodes=2, obstacle_fraction=0.6)


def _arrays(directory, shards=range(CFG.n_shards)) -> dict:
    """Every array of the shards, keyed by (shard, name)."""
    out = {}
    for i in shards:
        with np.load(shard_path(directory, i), allow_pickle=False) as z:
            out.update({(i, k): z[k] for k in z.files})
    return out


def _assert_same(a: dict, b: dict) -> None:
    """Equal shard arrays; in ``_meta`` the code version may differ (sources edited while the tests run)."""
    assert a.keys() == b.keys()
    for k in a:
        if k[1] == "_meta":
            ma, mb = json.loads(str(a[k])), json.loads(str(b[k]))
            assert {**ma, "code_version": None} == {**mb, "code_version": None}, k
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=str(k))


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    out = tmp_path_factory.mktemp("base")
    report = generate(out, CFG)
    return out, report


# ---------------------------------------------------------------------- determinism and executors
def test_same_seed_same_shards(base, tmp_path):
    out, report = base
    assert report.generated == [0, 1, 2] and report.skipped == []
    generate(tmp_path, CFG)
    _assert_same(_arrays(out), _arrays(tmp_path))


def test_other_seed_other_data(base, tmp_path):
    generate(tmp_path, replace(CFG, seed=2, episodes=2))
    a, b = load_dataset(base[0], ["d", "image"]), load_dataset(tmp_path, ["d", "image"])
    assert not np.array_equal(a["d"][:2], b["d"])
    assert not np.array_equal(a["image"][:2], b["image"])


def test_two_workers_equal_one(base, tmp_path):
    report = generate(tmp_path, CFG, workers=2)
    assert sorted(report.generated) == [0, 1, 2]
    _assert_same(_arrays(base[0]), _arrays(tmp_path))


def test_ray_executor_equals_local(base, tmp_path):
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'ray[default]')")
    try:
        generate(tmp_path, replace(CFG, episodes=4), workers=2, executor="ray")   # shards 0, 1 of CFG
    except Exception as exc:  # pragma: no cover - depends on the machine
        if ray.is_initialized():
            ray.shutdown()
        pytest.skip(f"a local Ray instance could not run here: {type(exc).__name__}: {exc}")
    assert not ray.is_initialized()                                  # the instance it started is gone
    _assert_same(_arrays(base[0], [0, 1]), _arrays(tmp_path, [0, 1]))


def test_episode_content_independent_of_shard_size(base, tmp_path):
    generate(tmp_path, replace(CFG, shard_episodes=3))
    a, b = load_dataset(base[0]), load_dataset(tmp_path)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


# ---------------------------------------------------------------------- atomic shards and resume
class _Stop(Exception):
    pass


def test_interrupted_run_resumes_without_duplicates(base, tmp_path):
    def stop_after_first(index, path):
        assert path.is_file()
        raise _Stop

    with pytest.raises(_Stop):
        generate(tmp_path, CFG, on_shard=stop_after_first)
    card = read_card(tmp_path)
    assert not card["complete"] and [e["index"] for e in card["shards"]] == [0]
    assert sorted(p.name for p in tmp_path.glob("shard-*.npz")) == ["shard-00000.npz"]
    partial = tmp_path / ".shard-00001.npz.abc123.tmp"              # what a killed writer leaves behind
    partial.write_bytes(b"PK\x03\x04 truncated")
    mtime = shard_path(tmp_path, 0).stat().st_mtime_ns

    report = generate(tmp_path, CFG)
    assert report.skipped == [0] and report.generated == [1, 2]
    assert not partial.exists()
    assert shard_path(tmp_path, 0).stat().st_mtime_ns == mtime       # not rewritten
    _assert_same(_arrays(base[0]), _arrays(tmp_path))
    data = load_dataset(tmp_path, ["episode"])
    np.testing.assert_array_equal(data["episode"], np.arange(CFG.episodes))
    card = read_card(tmp_path)
    assert card["complete"] and card["counts"]["episodes"] == CFG.episodes
    assert [r["shards_generated"] for r in card["runs"]] == [1, 2]

    again = generate(tmp_path, CFG)
    assert again.generated == [] and again.skipped == [0, 1, 2]


def test_extend_reuses_full_shards(base, tmp_path):
    small = replace(CFG, episodes=3)
    generate(tmp_path, small)
    report = generate(tmp_path, CFG)
    assert report.skipped == [0] and report.generated == [1, 2]     # shard 1 held 1 episode, now 2
    _assert_same(_arrays(base[0]), _arrays(tmp_path))


def test_shard_lost_from_card_is_recovered(base, tmp_path):
    generate(tmp_path, CFG)
    (tmp_path / "card.json").unlink()
    with pytest.warns(RuntimeWarning, match="no card.json"):
        report = generate(tmp_path, CFG)
    assert report.generated == [] and read_card(tmp_path)["counts"] == read_card(base[0])["counts"]


def test_other_settings_refused(base, tmp_path):
    generate(tmp_path, replace(CFG, episodes=1))
    other = replace(CFG, steps=9)
    with pytest.raises(DatasetError, match="steps=8 there but 9 asked"):
        generate(tmp_path, other)


def test_files_are_not_private(base):
    mode = shard_path(base[0], 0).stat().st_mode & 0o777
    assert mode & 0o044 == 0o044 & ~_umask()


def _umask():
    m = os.umask(0o022)
    os.umask(m)
    return m


# ---------------------------------------------------------------------- card
def test_card_contents(base):
    out, _ = base
    card = read_card(out)
    data = load_dataset(out)
    assert card["format"] == schema.FORMAT and card["generator_version"] == schema.GENERATOR_VERSION
    assert card["complete"]
    assert card["config"] == CFG.to_dict() and card["config_key"] == CFG.key
    assert [e["episodes"] for e in card["shards"]] == [[0, 2], [2, 4], [4, 5]]
    assert [e["file"] for e in card["shards"]] == ["shard-00000.npz", "shard-00001.npz", "shard-00002.npz"]
    c = card["counts"]
    assert c["episodes"] == 5 and c["steps_per_episode"] == 8 and c["shards_complete"] == c["shards_total"] == 3
    assert c["images"] == int(data["valid"].sum()) and c["frames_stored"] == 40
    assert c["episodes_with_obstacles"] == int((data["n_obstacles"] > 0).sum())
    assert c["ds_mask_steps"] == int(data["ds_mask"].sum())
    assert set(card["fields"]) == set(schema.STEP_FIELDS) | set(schema.EPISODE_FIELDS)
    assert card["fields"]["d_obs"]["unit"] == "m" and card["fields"]["image"]["dtype"] == "uint8"
    assert card["camera"]["image_size"] == [80, 200] and card["randomization"]["gamma"] == [0.5, 1.5]
    assert card["seeds"]["base"] == 1 and card["dt_s"] == DT
    valid = data["valid"].astype(bool)
    for name in ("d", "v", "a", "omega", "kappa"):
        assert card["ranges"][name] == pytest.approx([data[name][valid].min(), data[name][valid].max()])
    for e in card["shards"]:
        assert e["sha256"] == sha256_of(out / e["file"]) and e["bytes"] == (out / e["file"]).stat().st_size
    json.dumps(card, allow_nan=False)


# ---------------------------------------------------------------------- field contracts
def test_fields_shapes_and_dtypes(base):
    data = load_dataset(base[0])
    E, T = CFG.episodes, CFG.steps
    assert data["image"].shape == (E, T, 80, 200, 3) and data["image"].dtype == np.uint8
    for name, spec in schema.STEP_FIELDS.items():
        assert data[name].dtype == np.dtype(spec.dtype), name
        if name != "image":
            assert data[name].shape == (E, T), name
    assert data["obstacles"].shape == (E, 1, 2)
    np.testing.assert_array_equal(data["episode"], np.arange(E))


def test_field_ranges_sane(base):
    data = load_dataset(base[0])
    valid = data["valid"].astype(bool)
    present, mask = data["present"].astype(bool), data["ds_mask"].astype(bool)
    assert not (mask & ~present).any() and not (present & ~valid).any()
    ds_ = data["ds"]
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(present, valid & (ds_ >= -10) & (ds_ <= 60))
        np.testing.assert_array_equal(mask, present & (ds_ >= -5) & (ds_ <= 40))
    has_obs = (data["n_obstacles"] > 0)[:, None] & valid
    assert np.isfinite(ds_[has_obs]).all() and np.isnan(ds_[valid & ~has_obs]).all()
    assert mask.any() and (valid & ~has_obs).any()                  # both kinds of episode occur
    # d_obs is the car's offset (|d_obs| in [1, 1.5] m), not the shifted disk centre
    assert np.all((np.abs(data["d_obs"][has_obs]) >= 1.0) & (np.abs(data["d_obs"][has_obs]) <= 1.5))
    np.testing.assert_allclose(data["ds"][has_obs], (data["obstacles"][:, None, 0, 0] - data["s"])[has_obs],
                               atol=1e-4)
    assert np.all(np.abs(data["a"][valid]) <= 7.0) and np.all(np.abs(data["omega"][valid]) <= 1.0)
    assert np.all(np.abs(data["delta"][valid]) <= 0.75) and np.all(data["v"][valid] >= 0)
    # labels are the layer-model controls over the step: v(t+dt) = v + a dt, delta(t+dt) = delta + omega dt
    both = valid[:, :-1] & valid[:, 1:]
    np.testing.assert_allclose((data["v"][:, 1:] - data["v"][:, :-1])[both], DT * data["a"][:, :-1][both],
                               atol=2e-5)
    np.testing.assert_allclose((data["delta"][:, 1:] - data["delta"][:, :-1])[both],
                               DT * data["omega"][:, :-1][both], atol=2e-5)
    # the expert's own controls integrate to the same labels: a(t+dt) = a(t) + jerk dt
    np.testing.assert_allclose(np.diff(data["a"], axis=1)[both],
                               0.5 * DT * (data["jerk"][:, :-1] + data["jerk"][:, 1:])[both], atol=2e-5)
    assert np.all(data["expert_status"][valid] >= 0)
    assert data["image"][valid].reshape(valid.sum(), -1).std(axis=1).min() > 1.0
    assert np.all(np.diff(data["s"], axis=1)[both] > 0)


class _OffRoad:
    """A controller on the expert model that steers hard until the ego leaves the lane."""

    name = "off_road"
    status_names = {0: "ok"}

    def __init__(self):
        from examples.vehicle.model import expert_model

        self.system = expert_model()

    def reset(self, scenarios):
        pass

    def __call__(self, x, ctx, active):
        from examples.vehicle.sim.simulate import ControlStep

        n = len(active)
        u = np.tile([0.0, 10.0], (n, 1))
        return ControlStep(u, np.zeros(n, dtype=np.int64), np.zeros(n), {})


def test_ended_episodes_are_marked_invalid(monkeypatch, tmp_path):
    monkeypatch.setattr(shard, "_expert", lambda cfg: _OffRoad())
    cfg = DatasetConfig(episodes=2, steps=30, seed=0, obstacle_fraction=0.0)
    generate(tmp_path, cfg)
    data = load_dataset(tmp_path)
    valid = data["valid"].astype(bool)
    assert (~valid).any() and valid[:, 0].all()
    np.testing.assert_array_equal(valid.sum(axis=1), data["end_step"])
    assert np.all(data["end_reason"] == 2)                            # off lane
    for name in ("s", "d", "a", "jerk", "kappa"):
        assert np.isnan(data[name][~valid]).all() and np.isfinite(data[name][valid]).all(), name
    assert not data["image"][~valid].any() and data["image"][valid].any()
    assert np.all(data["expert_status"][~valid] == -1)
    card = read_card(tmp_path)
    assert card["counts"]["off_lane"] == 2 and card["counts"]["images"] == int(valid.sum())


# ---------------------------------------------------------------------- loader
def test_loader_field_and_shard_selection(base):
    part = load_dataset(base[0], ["d", "valid"], shards=[1])
    full = load_dataset(base[0], ["d"])
    assert set(part) == {"d", "valid"}
    np.testing.assert_array_equal(part["d"], full["d"][2:4])
    assert load_dataset(base[0], ["d"], verify=True)["d"].shape == (5, 8)


def test_loader_errors(base, tmp_path):
    with pytest.raises(DatasetNotFoundError, match="does not exist"):
        load_dataset(tmp_path / "nowhere")
    with pytest.raises(DatasetNotFoundError, match="has no card.json"):
        load_dataset(tmp_path)
    assert issubclass(DatasetNotFoundError, FileNotFoundError) and issubclass(DatasetError, ValueError)
    (tmp_path / "card.json").write_text("{not json")
    with pytest.raises(DatasetError, match="not valid JSON"):
        load_dataset(tmp_path)
    (tmp_path / "card.json").write_text(json.dumps({"format": "something/else"}))
    with pytest.raises(DatasetError, match="has format 'something/else'"):
        load_dataset(tmp_path)
    with pytest.raises(DatasetError, match="unknown name"):
        load_dataset(base[0], ["d", "speed"])
    with pytest.raises(DatasetError, match=r"shards \[7\] are not complete"):
        load_dataset(base[0], shards=[7])

    copy = tmp_path / "copy"
    copy.mkdir()
    for p in base[0].iterdir():
        if p.is_file():
            (copy / p.name).write_bytes(p.read_bytes())
    card = read_card(copy)
    (copy / "card.json").write_text(json.dumps({**card, "shards": []}))
    with pytest.raises(DatasetError, match="no complete shard"):
        load_dataset(copy)
    (copy / "card.json").write_text(json.dumps(card))
    victim = shard_path(copy, 1)
    victim.write_bytes(victim.read_bytes()[:1000])                    # truncated
    with pytest.raises(DatasetError, match="shard-00001.npz is corrupt"):
        load_dataset(copy)
    with pytest.raises(DatasetError, match="does not match its checksum"):
        load_dataset(copy, verify=True)
    victim.unlink()
    with pytest.raises(DatasetError, match="shard-00001.npz is listed in card.json but missing"):
        load_dataset(copy)


def test_corrupt_shard_is_regenerated(base, tmp_path):
    generate(tmp_path, CFG)
    shard_path(tmp_path, 2).write_bytes(b"garbage")
    with pytest.warns(RuntimeWarning, match="regenerating shard 2"):
        report = generate(tmp_path, CFG)
    assert report.generated == [2]
    _assert_same(_arrays(base[0]), _arrays(tmp_path))


def test_config_errors():
    for kwargs, match in [({"episodes": 0}, "episodes must be an integer >= 1"),
                          ({"steps": 2.5}, "steps must be an integer"),
                          ({"obstacle_fraction": 1.5}, "obstacle_fraction must lie in"),
                          ({"n_obstacles": 0}, "n_obstacles must be >= 1"),
                          ({"road": "dirt"}, "road must be"),
                          ({"image_size": (2, 200)}, "image_size must be"),
                          ({"nmpc_solver": "osqp"}, "nmpc_solver must be"),
                          ({"pose_jitter": (-0.1, 0.0)}, "pose_jitter must be two half-widths")]:
        with pytest.raises(ValueError, match=match):
            DatasetConfig(**kwargs)
    with pytest.raises(ValueError, match="workers must be"):
        generate("unused", CFG, workers=0)
    with pytest.raises(ValueError, match="executor must be"):
        generate("unused", CFG, executor="dask")
    with pytest.raises(TypeError, match="unknown DatasetConfig keys"):
        DatasetConfig.from_dict({"episodes": 2, "colour": 1})
    assert DatasetConfig.from_dict(CFG.to_dict()) == CFG


# ---------------------------------------------------------------------- sequence batches
def test_iterate_sequences(base):
    torch = pytest.importorskip("torch")
    data = load_dataset(base[0])
    batches = list(iterate_sequences(data, batch_size=2, seq_len=5, seed=3))
    assert [b[0].shape[0] for b in batches] == [2, 2, 1]
    images, fields = batches[0]
    assert images.dtype == torch.uint8 and tuple(images.shape) == (2, 5, 80, 200, 3)
    assert fields["ds"].dtype == torch.float32 and tuple(fields["ds"].shape) == (2, 5)
    assert not any(torch.isnan(v).any() for v in fields.values())
    seen = []
    for images, fields in iterate_sequences(data, batch_size=2, seq_len=5, seed=3, as_torch=False, fill_nan=None,
                                            fields=["s", "valid"]):
        for b in range(images.shape[0]):
            e, t0 = np.argwhere(data["s"] == fields["s"][b, 0])[0]      # s identifies episode and step
            np.testing.assert_array_equal(images[b], data["image"][e, t0: t0 + 5])
            seen.append(e)
    assert sorted(seen) == list(range(5))
    whole = list(iterate_sequences(data, batch_size=5, shuffle=False, as_torch=False))
    np.testing.assert_array_equal(whole[0][0], data["image"])
    assert len(list(iterate_sequences(data, batch_size=2, drop_last=True, episodes=[0, 1, 2]))) == 1
    with pytest.raises(ValueError, match="seq_len must lie in"):
        next(iterate_sequences(data, seq_len=9))
    with pytest.raises(IndexError, match="episodes must lie in"):
        next(iterate_sequences(data, episodes=[5]))
    with pytest.raises(DatasetError, match="not scalar step fields"):
        next(iterate_sequences(data, fields=["image"]))


# ---------------------------------------------------------------------- command line and estimator training
def test_cli_generate_and_train(tmp_path, capsys):
    pytest.importorskip("torch")
    from examples.vehicle import cli

    out = tmp_path / "data"
    assert cli.main(["generate", "--out", str(out), "--episodes", "4", "--steps", "4", "--seed", "5",
                     "--shard-episodes", "2", "--obstacle-fraction", "1", "--no-progress"]) == 0
    card = read_card(out)
    assert card["counts"]["episodes"] == 4 and card["config"]["seed"] == 5
    assert card["runs"][-1]["command"] == (f"python -m examples.vehicle generate --out {out} --episodes 4 --steps 4 "
                                           "--seed 5 --shard-episodes 2 --obstacle-fraction 1 --no-progress")
    assert "4 episodes" in capsys.readouterr().err
    est_dir, results = tmp_path / "est", tmp_path / "RESULTS.md"
    assert cli.main(["train-estimator", "--data", str(out), "--out", str(est_dir), "--epochs", "1",
                    "--channels", "4", "4", "--kernels", "3", "3", "--strides", "4", "2", "--val-fraction", "0.25",
                    "--test-fraction", "0.25", "--threads", "1", "--results", str(results), "--no-progress"]) == 0
    metrics = json.loads((est_dir / "metrics.json").read_text())
    assert (est_dir / "estimator.pt").is_file()
    assert set(metrics["test"]["mae"]) == {"d", "mu", "ds", "d_obs", "v", "delta"}
    assert metrics["split"]["test_episodes"] == 1 and metrics["split"]["train_episodes"] == 2
    assert metrics["targets"]["d"]["mae_below"] == 0.15
    text = results.read_text()
    assert "| d | m |" in text and "MAE(d) < 0.15 m" in text
    from perception import LearnedEstimator

    est = LearnedEstimator.load(est_dir / "estimator.pt")
    assert est.calibrated_std.shape == (6,)
    assert metrics["run"]["command"].startswith("python -m examples.vehicle train-estimator --data")

    from examples.vehicle.learn.estimator import results_markdown, train_estimator

    rec = train_estimator(out, tmp_path / "rec", names=("d", "ds"), epochs=1, recurrent=True, seq_len=2,
                          val_fraction=0.25, test_fraction=0.25, threads=1,
                          network={"channels": (4,), "kernels": (3,), "strides": (4,)})
    assert rec["training"]["recurrent"] and rec["split"]["train_samples"] == 4     # 2 episodes x 2 windows
    assert rec["test"]["count"]["d"] == 4 and LearnedEstimator.load(tmp_path / "rec" / "estimator.pt").recurrent
    more = train_estimator(out, tmp_path / "more", epochs=1, init=est_dir / "estimator.pt", val_fraction=0.25,
                           test_fraction=0.25, threads=1)
    assert more["training"]["epochs"] == 2 and len(more["training"]["history_all"]["val_loss"]) == 2
    assert more["training"]["network"] == metrics["training"]["network"]
    with pytest.raises(ValueError, match="another episode split"):
        train_estimator(out, tmp_path / "leak", epochs=1, init=est_dir / "estimator.pt", val_fraction=0.25,
                        test_fraction=0.25, seed=3)
    with pytest.raises(ValueError, match="names has unknown"):
        train_estimator(out, tmp_path / "bad", names=("d", "speed"))
    two = train_estimator([out, out], tmp_path / "two", epochs=1, val_fraction=0.25, test_fraction=0.25, threads=1,
                          network={"channels": (4,), "kernels": (3,), "strides": (4,)})
    assert two["dataset"]["episodes"] == 8 and len(two["datasets"]) == 2
    assert two["split"]["train_episodes"] == 4 and "episodes x 4 steps" in results_markdown(two)


# ---------------------------------------------------------------------- expert-action noise (DART)
def test_action_noise_perturbs_the_path_but_labels_stay_the_experts(base, tmp_path):
    noisy = replace(CFG, episodes=2, action_noise=(1.0, 0.8))
    assert noisy.key != CFG.key and replace(CFG, action_noise=(0.0, 0.0)).key == CFG.key
    generate(tmp_path, noisy)
    clean, data = load_dataset(base[0]), load_dataset(tmp_path)
    valid = data["valid"].astype(bool)
    assert not np.allclose(np.nan_to_num(clean["d"][:2]), np.nan_to_num(data["d"]))  # the noise moved the car
    # the label is the expert's intended control: a_t + dt/2 * jerk_expert (the applied jerk had noise added)
    x_a = data["a"] - 0.05 * data["jerk"]
    applied = np.diff(x_a[:, :2], axis=1)[:, 0] / 0.1   # a_{t+1} - a_t over dt: the applied jerk at t = 0
    assert np.all(np.abs(applied - data["jerk"][:, 0]) > 1e-6) and valid[:, :2].all()
    with pytest.raises(ValueError, match="action_noise"):
        replace(CFG, action_noise=(-1.0, 0.0))


def test_load_datasets_concatenates_and_checks_shapes(base, tmp_path):
    both = load_datasets([base[0], base[0]], ["d", "image"])
    one = load_dataset(base[0], ["d", "image"])
    np.testing.assert_array_equal(both["d"], np.concatenate([one["d"], one["d"]]))
    short = tmp_path / "short"
    generate(short, replace(CFG, episodes=2, steps=5))
    mixed = load_datasets([base[0], short], ["d", "valid", "expert_status", "image", "episode"])
    part = load_dataset(short, ["d", "valid", "expert_status", "image"])
    assert mixed["d"].shape == (7, 8) and mixed["image"].shape[:2] == (7, 8)     # padded to the longer episodes
    np.testing.assert_array_equal(mixed["d"][5:, :5], part["d"])
    assert np.isnan(mixed["d"][5:, 5:]).all() and not mixed["valid"][5:, 5:].any() and part["valid"].all()
    assert (mixed["expert_status"][5:, 5:] == -1).all() and not mixed["image"][5:, 5:].any()
    episodes = load_datasets([base[0], short], ["episode", "end_step"])               # episode fields alone
    assert episodes["end_step"].tolist() == [*load_dataset(base[0], ["end_step"])["end_step"], 5, 5]
    generate(tmp_path / "big", replace(CFG, episodes=2, image_size=(40, 100)))
    with pytest.raises(DatasetError, match="per-episode shape"):
        load_datasets([base[0], tmp_path / "big"], ["image"])


# ---------------------------------------------------------------------- initial speed
def test_ego_speed_sets_the_initial_speeds_and_keeps_old_keys(tmp_path):
    slow = replace(CFG, episodes=2, ego_speed=(1.0, 2.0))
    assert slow.key != CFG.key and replace(CFG, ego_speed=(5.5, 6.5)).key == CFG.key
    generate(tmp_path, slow)
    v0 = load_dataset(tmp_path, ["v"])["v"][:, 0]
    assert np.all((v0 >= 1.0 - 0.05) & (v0 <= 2.0 + 0.05))        # one step of the expert's acceleration at most
    with pytest.raises(ValueError, match="ego_speed"):
        replace(CFG, ego_speed=(2.0, 1.0))


def test_presence_detection_counts_misses_and_false_alarms_by_hand():
    """Six valid frames (one invalid): truth near 1 1 1 0 0 0, regressed 0.9 0.3 NaN 0.7 0.1 0.2 -> one of three
    near frames missed (a NaN counts as present), one of three others called present."""
    from examples.vehicle.learn.estimator import _presence_detection

    names = ("ds", "ds_mask")
    truth = np.array([1, 1, 1, 0, 0, 0, 1], float)
    said = np.array([0.9, 0.3, np.nan, 0.7, 0.1, 0.2, 0.0])
    targets = np.column_stack([np.zeros(7), truth])
    mask = np.column_stack([[True, True, True, False, False, False, False], [True] * 6 + [False]])
    det = _presence_detection(np.column_stack([np.zeros(7), said - truth]), targets, mask, names)
    assert det["frames_present"] == 3 and det["frames_absent"] == 3
    assert det["miss_rate"] == pytest.approx(1 / 3) and det["false_alarm_rate"] == pytest.approx(1 / 3)


def test_side_errors_count_wrong_sides_overall_and_with_the_ego_on_the_obstacles_side():
    """Four near frames (one not near): truth (d, d_obs) = (0.5, 1.2), (-0.5, 1.2), (0.8, -1.0), (-0.3, -1.1);
    estimated d_obs -0.9, 1.0, 0.2, -1.0 -> sides wrong in frames 1 and 3; the ego is on the obstacle's side in
    frames 1 and 4, one of them wrong."""
    from examples.vehicle.learn.estimator import _side_errors

    names = ("d", "d_obs")
    truth = np.array([[0.5, 1.2], [-0.5, 1.2], [0.8, -1.0], [-0.3, -1.1], [0.1, 1.0]])
    estimate = truth.copy()
    estimate[:, 1] = [-0.9, 1.0, 0.2, -1.0, -5.0]
    mask = np.array([[True, True]] * 4 + [[True, False]])
    out = _side_errors(estimate - truth, truth, mask, names)
    assert out["frames"] == 4 and out["side_error_rate"] == pytest.approx(0.5)
    assert out["frames_ego_on_obstacle_side"] == 2 and out["side_error_rate_ego_on_obstacle_side"] == pytest.approx(0.5)



def test_pose_jitter_renders_off_the_driven_pose_and_labels_the_rendered_one(base, tmp_path, capsys):
    """Same seed with pose_jitter (1.0 m, 0.05 rad): the same driving (every label but d and mu, the expert's
    controls), d and mu moved by at most the half-widths (|d| <= 2.2 m), and the stored frames are the renders
    of the stored (s, d, mu); the key changes; the policy's train refuses the dataset."""
    from examples.vehicle import cli
    from examples.vehicle.learn.estimator import train_estimator

    jittered = replace(CFG, pose_jitter=(1.0, 0.05))
    assert jittered.key != CFG.key
    generate(tmp_path, jittered)
    plain, jit = load_dataset(base[0]), load_dataset(tmp_path)
    valid = plain["valid"].astype(bool)
    for name in ("s", "v", "delta", "kappa", "ds", "d_obs", "a", "omega", "jerk", "steer_acc", "valid", "present",
                 "ds_mask", "expert_status"):
        np.testing.assert_array_equal(plain[name], jit[name], err_msg=name)
    shift_d, shift_mu = (jit[n][valid] - plain[n][valid] for n in ("d", "mu"))
    assert 0.3 < np.abs(shift_d).mean() and np.abs(shift_d).max() <= 1.0 + 1e-6
    assert np.abs(jit["d"][valid]).max() <= shard._JITTER_LATERAL_LIMIT + 1e-6
    assert 0.01 < np.abs(shift_mu).mean() and np.abs(shift_mu).max() <= 0.05 + 1e-6
    start, stop = jittered.shard_range(0)
    scen, appearance = shard._scenarios(jittered, start, stop)
    pose = np.stack([jit[n][start:stop] for n in ("s", "d", "mu")], axis=-1)
    rendered = shard._render(jittered, scen, np.nan_to_num(pose), valid[start:stop], appearance)
    np.testing.assert_array_equal(rendered, jit["image"][start:stop])
    assert (plain["image"][valid] != jit["image"][valid]).any(axis=(1, 2, 3)).mean() > 0.9
    with pytest.raises(SystemExit) as usage:
        cli.main(["train", "--data", str(tmp_path), "--out", str(tmp_path / "pol")])
    assert usage.value.code == 2 and "trains the state estimator (train-estimator) only" in capsys.readouterr().err
    with pytest.raises(ValueError, match="recurrent estimator can follow"):
        train_estimator(tmp_path, tmp_path / "rec", names=("d",), recurrent=True)


def test_datasets_written_before_an_option_keep_their_key():
    """The datasets the shipped estimator was trained on (the clean and DART ones written before the pose-jitter
    option among them): their recorded configs give their recorded keys (the keys decide whether generation
    resumes a dataset)."""
    metrics = json.loads((Path(__file__).resolve().parents[2] / "examples/vehicle/assets/estimator/metrics.json")
                         .read_text())
    assert len(metrics["datasets"]) >= 2
    for part in metrics["datasets"]:
        assert DatasetConfig.from_dict(part["config"]).key == part["config_key"]


def test_train_on_a_directory_without_a_dataset_card_gets_the_loaders_error(tmp_path, capsys):
    """The policy's jitter check skips a directory it cannot read; the loader then names what is missing."""
    from examples.vehicle import cli

    (tmp_path / "empty").mkdir()
    with pytest.raises(SystemExit) as stop:
        cli.main(["train", "--data", str(tmp_path / "empty"), "--out", str(tmp_path / "pol")])
    assert stop.value.code == 1 and "card.json" in capsys.readouterr().err
