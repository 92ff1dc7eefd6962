"""The vehicle case study fails closed: checkpoints never run code, corrupt cards are rebuilt, workers die with
their parent, bad command lines end in one usage error."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from examples.vehicle import cli  # noqa: E402
from examples.vehicle.data.card import read_card  # noqa: E402
from examples.vehicle.data.config import DatasetConfig  # noqa: E402
from examples.vehicle.data.generate import generate  # noqa: E402
from examples.vehicle.data.loader import load_dataset  # noqa: E402
from examples.vehicle.data.schema import DatasetError  # noqa: E402
from examples.vehicle.evaluation import commands as pl  # noqa: E402
from examples.vehicle.evaluation.evaluate import evaluate_variant  # noqa: E402
from examples.vehicle.learn.batches import FIELDS  # noqa: E402
from examples.vehicle.learn.checkpoint import FORMAT, CheckpointError, read_checkpoint  # noqa: E402
from examples.vehicle.learn.train import TrainConfig, export_policy, load_policy, train_policy  # noqa: E402
from tests.conftest import REPO_ROOT  # noqa: E402

REPO = REPO_ROOT
SHIPPED = pl.ASSETS / "policy_dcbf.pt"


class _Payload:
    """Pickles as ``open(marker, "w")``: loading it with a full unpickler creates the file ``marker``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _crafted(path: Path, marker: Path) -> Path:
    """A checkpoint that looks right but runs code (creates ``marker``) when unpickled without restriction."""
    state = read_checkpoint(SHIPPED)
    torch.save({**state, "history": [_Payload(marker)]}, path)
    return path


def _fake_data(E=3, T=10, H=48, W=96) -> dict:
    rng = np.random.default_rng(0)
    data = {"image": rng.integers(0, 255, (E, T, H, W, 3), dtype=np.uint8)}
    data.update({k: np.zeros((E, T), dtype=np.float32) for k in FIELDS})
    data["v"][:], data["valid"][:] = 6.0, 1.0
    return data


TINY = TrainConfig(variant="dcbf", epochs=1, steps_per_epoch=1, batch=2, seq=4, val_fraction=0.34)


# ---------------------------------------------------------------------- checkpoints never run code
def test_the_crafted_file_does_run_code_under_a_full_unpickler(tmp_path):
    """The attack of the tests below is real: ``weights_only=False`` (the old loaders) runs the payload."""
    path = _crafted(tmp_path / "policy_dcbf.pt", tmp_path / "marker")
    torch.load(path, weights_only=False)
    assert (tmp_path / "marker").exists()


def _cli(argv):
    with pytest.raises(SystemExit) as exc:
        cli.main(argv)
    return exc.value.code


LOADERS = {
    "read_checkpoint": lambda ckpt, tmp: read_checkpoint(ckpt),
    "load_policy": lambda ckpt, tmp: load_policy(ckpt),
    "export_policy": lambda ckpt, tmp: export_policy(ckpt, tmp / "exported.pt"),
    "train resume": lambda ckpt, tmp: train_policy(_fake_data(), TINY, ckpt, progress=False),
    "train --init": lambda ckpt, tmp: train_policy(_fake_data(), TINY, tmp / "new.pt", progress=False, init=ckpt),
    "evaluate_variant": lambda ckpt, tmp: evaluate_variant("dcbf", ckpt, episodes=1, steps=1, workers=1,
                                                           progress=False, lane_margin=0.45),
    "cli bias": lambda ckpt, tmp: _cli(["bias", str(ckpt), "--episodes", "1", "--out", str(tmp / "b.md")]),
    "cli evaluate": lambda ckpt, tmp: _cli(["evaluate", "--checkpoints", str(ckpt.parent), "--variants", "dcbf",
                                            "--episodes", "1", "--steps", "1", "--workers", "1",
                                            "--out", str(tmp / "ev")]),
}


@pytest.mark.parametrize("loader", list(LOADERS))
def test_a_crafted_checkpoint_is_refused_and_its_payload_never_runs(loader, tmp_path, capsys):
    marker = tmp_path / "marker"
    path = _crafted(tmp_path / "policy_dcbf.pt", marker)
    if loader.startswith("cli"):
        assert LOADERS[loader](path, tmp_path) == 1
        err = capsys.readouterr().err.strip().splitlines()
        assert err[-1].startswith(f"python -m examples.vehicle {loader.split()[1]}: error: checkpoint {path} was "
                                  "refused: it holds the global io.open") and "Traceback" not in "\n".join(err)
    else:
        with pytest.raises(CheckpointError, match="was refused: it holds the global io.open") as exc:
            LOADERS[loader](path, tmp_path)
        assert str(path) in str(exc.value) and "weights_only" not in str(exc.value)
    assert not marker.exists(), "the checkpoint's payload ran"


def test_demo_refuses_crafted_shipped_checkpoints(tmp_path, monkeypatch, capsys):
    assets = tmp_path / "assets"
    assets.mkdir()
    for key in ("none", "dcbf"):
        _crafted(assets / f"policy_{key}.pt", tmp_path / "marker")
    monkeypatch.setattr(pl, "ASSETS", assets)
    assert _cli(["demo", "--out", str(tmp_path / "demo"), "--episodes", "1", "--steps", "1", "--workers", "1"]) == 1
    assert "was refused" in capsys.readouterr().err and not (tmp_path / "marker").exists()


def _save(obj):
    return lambda path: torch.save(obj, path)


def _shipped_with(**entries):
    def make(path):
        state = read_checkpoint(SHIPPED)
        state.update(entries)
        torch.save({k: v for k, v in state.items() if v is not None}, path)
    return make


MALFORMED = [
    ("missing", lambda path: None, "checkpoint {path} does not exist"),
    ("directory", lambda path: path.mkdir(), "checkpoint {path} is not a file"),
    ("truncated", lambda path: path.write_bytes(SHIPPED.read_bytes()[:5000]),
     "checkpoint {path} is not a readable torch.save file (OSError"),
    ("empty", lambda path: path.write_bytes(b""), "checkpoint {path} is not a readable torch.save file (EOFError"),
    ("text", lambda path: path.write_text("policy"), "checkpoint {path} is not a readable torch.save file"),
    ("old format", _shipped_with(format=None), "checkpoint {path} has format None, expected 'hocbf.vehicle.policy/1'"),
    ("a list", _save([1, 2]), "checkpoint {path} has format 'list'"),
    ("no model", _shipped_with(model=None), "checkpoint {path}: entry 'model' must be a dict of str -> Tensor, got "
                                            "nothing"),
    ("model of numbers", _shipped_with(model={"w": 1.0}), "entry 'model' must be a dict of str -> Tensor, got dict"),
    ("config without variant", _shipped_with(config={"lane_cbf": True}), "entry 'config' must be a dict"),
    ("negative epoch", _shipped_with(epoch=-1), "entry 'epoch' must be an int >= 0, got int -1"),
    ("history of numbers", _shipped_with(history=[1.0]), "entry 'history' must be a list of dicts"),
    ("unknown variant", _shipped_with(config={"variant": "magic", "lane_cbf": True}),
     "checkpoint {path} does not fit a DrivingPolicy (variant must be one of"),
    ("wrong tensors", _shipped_with(model={"w": torch.zeros(2)}),
     "checkpoint {path} does not fit a DrivingPolicy (Error(s) in loading state_dict for DrivingPolicy:"),
]


@pytest.mark.parametrize("make, message", [m[1:] for m in MALFORMED], ids=[m[0] for m in MALFORMED])
def test_a_malformed_checkpoint_gets_one_error_naming_the_file(make, message, tmp_path):
    path = tmp_path / "policy_dcbf.pt"
    make(path)
    with pytest.raises(CheckpointError) as exc:
        load_policy(path)
    assert message.format(path=path) in str(exc.value) and str(path) in str(exc.value)
    assert isinstance(exc.value, ValueError) and exc.value.__cause__ is None


def test_shipped_checkpoints_are_safe_and_drive_as_trained():
    """Estimates and controls of the shipped policies on a fixed input, recorded when the files were written
    (equal up to float32 round-off of the platform). At 4 m/s the cruise-speed head asks for about 0.8 (6 - 4)
    m/s^2; read as a speed-holding policy the same weights would give about 0.01."""
    expected = {
        "none": ([-0.14228960871696472, -0.0694163367152214, 7.039861679077148, 0.6980313658714294,
                  -0.005556126590818167], [1.5824904441833496, 0.040230296552181244]),
        "dcbf": ([0.14219042658805847, -0.013639084063470364, 3.068209171295166, 0.3213370442390442,
                  -0.0040784552693367004], [1.5865304470062256, -0.02697679214179516]),
    }
    images = (torch.arange(3 * 3 * 80 * 200) % 251 / 250.0).reshape(1, 3, 3, 80, 200).float()
    measured = torch.tensor([[[4.0, 0.01]] * 3])
    for key, (estimates, u) in expected.items():
        state = read_checkpoint(pl.ASSETS / f"policy_{key}.pt")
        assert state["format"] == FORMAT and "optim" not in state and state["config"]["variant"] == key
        assert state["config"]["speed_target"] == "cruise"
        with torch.no_grad():
            out = load_policy(pl.ASSETS / f"policy_{key}.pt")(images, measured)
        np.testing.assert_allclose(out.estimates[0, -1].numpy(), estimates, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(out.u[0, -1].numpy(), u, rtol=1e-5, atol=1e-6)


def test_resuming_from_an_exported_policy_says_what_to_do(tmp_path):
    data = _fake_data()
    train_policy(data, TINY, tmp_path / "full.pt", progress=False)
    exported = export_policy(tmp_path / "full.pt", tmp_path / "policy_dcbf.pt")
    assert "optim" not in read_checkpoint(exported) and "optim" in read_checkpoint(tmp_path / "full.pt")
    with pytest.raises(CheckpointError, match=f"checkpoint {exported} has no optimiser state .*pass its directory "
                                              "as --init"):
        train_policy(data, TINY, exported, progress=False)


def test_estimator_files_are_read_without_running_code(tmp_path):
    from perception import LearnedEstimator

    path = tmp_path / "estimator.pt"
    LearnedEstimator(["d"], (16, 32)).save(path)
    good = torch.load(path, weights_only=True)
    cases = {
        "was refused: it holds the global io.open": {**good, "config": _Payload(tmp_path / "marker")},
        "is not a readable torch.save file": path.read_bytes()[:300],
        "has malformed entries (KeyError": {**good, "config": {"names": ["d"]}},
        "is not a perception.LearnedEstimator/1 file (format None)": {"state_dict": good["state_dict"]},
    }
    for message, content in cases.items():
        bad = tmp_path / "bad.pt"
        bad.write_bytes(content) if isinstance(content, bytes) else torch.save(content, bad)
        with pytest.raises(ValueError) as exc:
            LearnedEstimator.load(bad)
        assert str(exc.value).startswith(f"{str(bad)!r} {message}"), str(exc.value)
    with pytest.raises(ValueError, match="is not an estimator file"):
        LearnedEstimator.load(tmp_path)
    assert not (tmp_path / "marker").exists()
    assert LearnedEstimator.load(path).names == ("d",)


# ---------------------------------------------------------------------- dataset card
CARD_CFG = DatasetConfig(episodes=3, steps=3, seed=2, shard_episodes=2, image_size=(16, 40))
GENERATE = ["--episodes", "3", "--steps", "3", "--seed", "2", "--shard-episodes", "2", "--image-size", "16", "40",
            "--no-progress"]


@pytest.mark.parametrize("lost_shard", [False, True], ids=["complete", "one shard lost"])
def test_a_truncated_card_is_rebuilt_by_rerunning_generate_as_its_message_says(lost_shard, tmp_path):
    out = tmp_path / "data"
    generate(out, CARD_CFG)
    before = read_card(out)
    card = out / "card.json"
    card.write_text(card.read_text()[: len(card.read_text()) // 2])
    with pytest.raises(DatasetError, match=f"{card} is corrupt .*re-run generate with the same arguments: it "
                                           "rebuilds card.json from the shard files"):
        load_dataset(out)
    if lost_shard:
        (out / "shard-00001.npz").unlink()
    with pytest.warns(RuntimeWarning, match="card.json is corrupt .*rebuilding it from the shard files"):
        assert cli.main(["generate", "--out", str(out), *GENERATE]) == 0
    after = read_card(out)
    assert after["complete"] and after["counts"] == before["counts"]
    assert [e["sha256"] for e in after["shards"]] == [e["sha256"] for e in before["shards"]]
    assert after["runs"][-1]["shards_generated"] == (1 if lost_shard else 0)
    assert load_dataset(out, ["d"], verify=True)["d"].shape == (3, 3)


def test_a_card_with_malformed_shard_entries_is_rebuilt(tmp_path):
    generate(tmp_path, CARD_CFG)
    before = read_card(tmp_path)
    (tmp_path / "card.json").write_text(json.dumps({**before, "shards": [{"index": 0}]}))
    with pytest.raises(DatasetError, match="'shards' is not a list of entries"):
        read_card(tmp_path)
    with pytest.warns(RuntimeWarning, match="rebuilding it"):
        report = generate(tmp_path, CARD_CFG)
    assert report.generated == [] and read_card(tmp_path)["counts"] == before["counts"]


# ---------------------------------------------------------------------- workers die with their parent
def _descendants(pid: int) -> list[int]:
    """Pids of all descendants of ``pid`` (from /proc, Linux)."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(ppid, []).append(int(entry.name))
    out, todo = [], [pid]
    while todo:
        kids = children.get(todo.pop(), [])
        out += kids
        todo += kids
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _is_worker(pid: int) -> bool:
    try:
        return b"spawn_main" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return False


PARENTS = {
    "generate": """
        from examples.vehicle.data.config import DatasetConfig
        from examples.vehicle.data.generate import generate
        generate({out!r}, DatasetConfig(episodes=4, steps=400, shard_episodes=1, image_size=(16, 40)), workers=2)
    """,
    "evaluate": """
        from examples.vehicle.evaluation.evaluate import evaluate_variant
        evaluate_variant("dcbf", {ckpt!r}, episodes=4, steps=400, workers=2, batch=1, progress=False,
                         lane_margin=0.45)
    """,
}


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
@pytest.mark.parametrize("job", list(PARENTS))
def test_workers_exit_when_their_parent_is_killed(job, tmp_path):
    code = textwrap.dedent(PARENTS[job]).format(out=str(tmp_path / "data"), ckpt=str(SHIPPED))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, "-c", code], cwd=tmp_path, env=env, stderr=subprocess.DEVNULL)
    family: list[int] = []
    try:
        deadline = time.monotonic() + 120
        while len([p for p in _descendants(parent.pid) if _is_worker(p)]) < 2:
            assert parent.poll() is None, f"the {job} parent ended before starting its workers"
            assert time.monotonic() < deadline, "the workers did not start"
            time.sleep(0.2)
        time.sleep(2.0)                                   # let them get into their tasks
        family = _descendants(parent.pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait()
        deadline = time.monotonic() + 5.0
        while any(_alive(p) for p in family) and time.monotonic() < deadline:
            time.sleep(0.1)
        survivors = [p for p in family if _alive(p)]
        assert not survivors, f"processes {survivors} outlived their killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid in family:
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_portable_watchdog_and_a_parent_dead_at_start(tmp_path):
    """Without PR_SET_PDEATHSIG the watchdog thread ends the worker; a worker whose parent is already gone exits."""
    from examples.vehicle.sim.pool import POLL_S

    child = ("import os, time\nfrom examples.vehicle.sim import pool\npool._parent_death_signal = lambda: False\n"
             "pool._die_with_parent(os.getppid())\nprint('armed', flush=True)\ntime.sleep(60)\n")
    parent_code = (f"import subprocess, sys, time\nc = subprocess.Popen([sys.executable, '-c', {child!r}])\n"
                   "print(c.pid, flush=True)\ntime.sleep(60)\n")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    parent = subprocess.Popen([sys.executable, "-c", parent_code], env=env, stdout=subprocess.PIPE, text=True)
    worker = int(parent.stdout.readline())              # the worker shares the parent's stdout
    try:
        assert parent.stdout.readline().strip() == "armed"
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + POLL_S + 3.0
        while _alive(worker) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(worker), "the watchdog did not end the orphaned worker"
    finally:
        if _alive(worker):
            os.kill(worker, signal.SIGKILL)
    late = subprocess.run([sys.executable, "-c", "from examples.vehicle.sim import pool\npool._die_with_parent(1)\n"
                           "print('still running')"], env=env, capture_output=True, text=True, timeout=60)
    assert late.returncode == 1 and "still running" not in late.stdout


# ---------------------------------------------------------------------- command lines
def _bad_lines(tmp: Path) -> list[tuple[list[str], str]]:
    """(argv, the error line after ``python -m examples.vehicle CMD: error: ``; ``...`` ends a prefix) for every
    command."""
    a_file, a_dir, nowhere = str(tmp / "file.txt"), str(tmp), str(tmp / "nowhere")
    inside_file = str(tmp / "file.txt" / "out")
    out_dir = str(tmp / "out")
    return [
        (["simulate", "--out", out_dir, "--episodes", "0"], "argument --episodes: must be an integer >= 1, got '0'"),
        (["simulate", "--out", out_dir, "--steps", "-5"], "argument --steps: must be an integer >= 1, got '-5'"),
        (["simulate", "--out", out_dir, "--seed", "-1"], "argument --seed: must be an integer >= 0, got '-1'"),
        (["simulate", "--out", a_file], f"argument --out: {a_file!r} is an existing file; give a directory (it is "
                                        "created if needed)"),
        (["simulate", "--out", inside_file], f"argument --out: {inside_file!r} cannot be created: {a_file!r} is a "
                                             "file, not a directory"),
        (["simulate", "--out", out_dir, "--obstacles", "3-1"],
         "argument --obstacles: takes N or LOW-HIGH with 0 <= LOW <= HIGH, got '3-1'"),
        (["simulate", "--out", out_dir, "--disks", "0"], "argument --disks: must be an integer >= 1, got '0'"),
        (["simulate", "--out", out_dir, "--penalties", "1", "0"],
         "argument --penalties: must be a finite number in (0, inf), got '0'"),
        (["simulate", "--out", out_dir, "--radius-margin", "-0.5"],
         "argument --radius-margin: must be a finite number in [0, inf), got '-0.5'"),
        (["simulate", "--out", out_dir, "--record", "x"], "argument --record: must be an integer >= 0, got 'x'"),
        (["simulate", "--out", out_dir, "--plot-episodes", "-1"],
         "argument --plot-episodes: must be an integer >= 0, got '-1'"),
        (["report", nowhere, "--out", str(tmp / "r.md")], f"argument metrics: {nowhere!r} is not an existing file"),
        (["report", a_file, "--out", a_dir], f"argument --out: {a_dir!r} is an existing directory; give a file name"),
        (["generate", "--out", a_file], f"argument --out: {a_file!r} is an existing file; give a directory (it is "
                                        "created if needed)"),
        (["generate", "--out", out_dir, "--episodes", "0"], "argument --episodes: must be an integer >= 1, got '0'"),
        (["generate", "--out", out_dir, "--workers", "0"], "argument --workers: must be an integer >= 1, got '0'"),
        (["generate", "--out", out_dir, "--shard-episodes", "0"],
         "argument --shard-episodes: must be an integer >= 1, got '0'"),
        (["generate", "--out", out_dir, "--obstacle-fraction", "1.5"],
         "argument --obstacle-fraction: must be a finite number in [0, 1], got '1.5'"),
        (["generate", "--out", out_dir, "--obstacles", "0"],
         "argument --obstacles: takes N or LOW-HIGH with 1 <= LOW <= HIGH, got '0'"),
        (["generate", "--out", out_dir, "--image-size", "2", "40"],
         "argument --image-size: must be an integer >= 4, got '2'"),
        (["generate", "--out", out_dir, "--action-noise", "nan", "1"],
         "argument --action-noise: must be a finite number in [0, inf), got 'nan'"),
        (["train-estimator", "--data", nowhere, "--out", out_dir],
         f"argument --data: {nowhere!r} is not an existing directory"),
        (["train-estimator", "--data", a_dir, "--out", a_file],
         f"argument --out: {a_file!r} is an existing file; give a directory (it is created if needed)"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--names", "speed"],
         "argument --names: invalid choice: 'speed' (choose from ..."),     # quoting differs by Python version
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--lr", "0"],
         "argument --lr: must be a finite number in (0, inf), got '0'"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--val-fraction", "1"],
         "argument --val-fraction: must be a finite number in (0, 1), got '1'"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--val-fraction", "0.6", "--test-fraction", "0.5"],
         "--val-fraction + --test-fraction must be < 1 (some episodes must be left to train on), got 1.1"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--names", "d", "d"],
         "argument --names: each name at most once, got ['d', 'd']"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--channels", "8", "8", "8"],
         "--channels, --kernels and --strides give one entry per conv layer and must have the same length (an "
         "omitted one has its default 5 entries), got lengths {'channels': 3}"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--grid", "0", "3"],
         "argument --grid: two positive integers, or 0 0 for the global max-pool, got 0 3"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--dropout", "1"],
         "argument --dropout: must be a finite number in [0, 1), got '1'"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--init", nowhere],
         f"argument --init: {nowhere!r} is not an existing file"),
        (["train-estimator", "--data", a_dir, "--out", out_dir, "--results", a_dir],
         f"argument --results: {a_dir!r} is an existing directory; give a file name"),
        (["train", "--data", nowhere, "--out", out_dir], f"argument --data: {nowhere!r} is not an existing directory"),
        (["train", "--data", a_dir, "--out", out_dir, "--epochs", "0"],
         "argument --epochs: must be an integer >= 1, got '0'"),
        (["train", "--data", a_dir, "--out", out_dir, "--perception", nowhere],
         f"argument --perception: {nowhere!r} is not an existing file"),
        (["train", "--data", a_dir, "--out", out_dir, "--init", a_dir, "--keys", "dcbf"],
         f"argument --init: {a_dir} lacks [{str(tmp / 'policy_dcbf.pt')!r}]; give a directory with a "
         "policy_<key>.pt for every --keys"),
        (["train", "--data", a_dir, "--out", out_dir, "--threads", "-1"],
         "argument --threads: must be an integer >= 0, got '-1'"),
        (["evaluate", "--out", out_dir, "--episodes", "0"], "argument --episodes: must be an integer >= 1, got '0'"),
        (["evaluate", "--out", a_file], f"argument --out: {a_file!r} is an existing file; give a directory (it is "
                                        "created if needed)"),
        (["evaluate", "--out", out_dir, "--checkpoints", nowhere],
         f"argument --checkpoints: {nowhere!r} is not an existing directory"),
        (["evaluate", "--out", out_dir, "--checkpoints", a_dir, "--variants", "no_dcbf"],
         f"argument --checkpoints: the --variants need [{str(tmp / 'policy_none.pt')!r}]; train them with "
         "`python -m examples.vehicle train`"),
        (["evaluate", "--out", out_dir, "--workers", "0"], "argument --workers: must be an integer >= 1, got '0'"),
        (["evaluate", "--out", out_dir, "--lane-margin", "inf"],
         "argument --lane-margin: must be a finite number in [0, inf), got 'inf'"),
        (["demo", "--episodes", "0"], "argument --episodes: must be an integer >= 1, got '0'"),
        (["demo", "--out", a_file], f"argument --out: {a_file!r} is an existing file; give a directory (it is "
                                    "created if needed)"),
        (["demo", "--lane-margin", "-0.1"], "argument --lane-margin: must be a finite number in [0, inf), got '-0.1'"),
        (["calibrate", "--alpha", "1"], "argument --alpha: must be a finite number in (0, 1), got '1'"),
        (["calibrate", "--seed", "1000"], "argument --seed: 1000 is a seed the results are reported on; calibrate on a "
                                          "tuning seed"),
        (["calibrate", "--alpha", "0.1", "--episodes", "8"],
         "argument --episodes: alpha = 0.1 needs at least 9, got 8"),
        (["calibrate", "--checkpoints", a_dir],
         f"argument --checkpoints: the --variants need [{str(tmp / 'policy_dcbf.pt')!r}]; train them with "
         "`python -m examples.vehicle train`"),
        (["bias", nowhere, "--out", str(tmp / "b.md")], f"argument checkpoints: {nowhere!r} is not an existing file"),
        (["bias", a_file, "--out", a_dir], f"argument --out: {a_dir!r} is an existing directory; give a file name"),
        (["bias", a_file, "--out", str(tmp / "b.md"), "--episodes", "0"],
         "argument --episodes: must be an integer >= 1, got '0'"),
        (["reproduce", "--episodes", "2"], "argument --episodes: must be an integer >= 3, got '2'"),
        (["reproduce", "--eval-episodes", "0"], "argument --eval-episodes: must be an integer >= 1, got '0'"),
        (["reproduce", "--out", a_file], f"argument --out: {a_file!r} is an existing file; give a directory (it is "
                                         "created if needed)"),
    ]


def test_every_command_rejects_bad_arguments_with_one_usage_error(tmp_path, capsys):
    (tmp_path / "file.txt").write_text("x")
    lines = _bad_lines(tmp_path)
    assert {argv[0] for argv, _ in lines} == set(cli.build_parser()._subparsers._group_actions[0].choices)
    for argv, message in lines:
        assert _cli(argv) == 2, argv
        err = capsys.readouterr().err
        expected = f"python -m examples.vehicle {argv[0]}: error: {message}"
        last = err.splitlines()[-1]
        assert last.startswith(expected[:-3]) if expected.endswith("...") else last == expected, argv
        assert err.startswith("usage: ") and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def test_good_arguments_parse_to_their_values(tmp_path):
    parser = cli.build_parser()
    args = parser.parse_args(["simulate", "--out", str(tmp_path / "a" / "b"), "--obstacles", "0-3", "--penalties",
                              "0.5", "2", "--radius-margin", "0"])
    assert args.obstacles == (0, 3) and args.penalties == [0.5, 2.0] and args.out == tmp_path / "a" / "b"
    args = parser.parse_args(["generate", "--out", str(tmp_path), "--obstacles", "2", "--obstacle-fraction", "1"])
    assert args.obstacles == 2 and args.obstacle_fraction == 1.0
    assert parser.parse_args(["evaluate", "--out", str(tmp_path)]).checkpoints == pl.ASSETS


def test_the_default_network_depth_is_perceptions():
    import inspect

    from examples.vehicle.learn.estimator import NETWORK_DEPTH
    from perception._cnn import ImageRegressor

    defaults = inspect.signature(ImageRegressor).parameters
    assert {len(defaults[k].default) for k in ("channels", "kernels", "strides")} == {NETWORK_DEPTH}
