"""CLI smoke run (2 episodes x 20 steps, every controller), the report command, the command table, recordings."""

import json
import shutil
import subprocess

import pytest

from examples.vehicle import cli
from examples.vehicle.expert.filtered import SafetyFiltered
from examples.vehicle.sim.recording import record_episodes
from examples.vehicle.sim.scenarios import sample_scenarios
from examples.vehicle.sim.simulate import simulate


def test_simulate_smoke_run_writes_metrics_plots_and_recordings(tmp_path, capsys):
    out = tmp_path / "run"
    code = cli.main(["simulate", "--controller", "nmpc", "nominal", "filtered", "--episodes", "2", "--steps", "20",
                     "--seed", "0", "--out", str(out), "--record", "1", "--no-progress", "--no-nmpc-compiled"])
    assert code == 0
    data = json.loads((out / "metrics.json").read_text())
    assert list(data) == ["run", "nmpc", "nominal", "filtered"]
    assert data["run"]["episodes"] == 2 and data["run"]["steps"] == 20 and "simulate" in data["run"]["command"]
    assert {"date", "machine", "git"} <= set(data["run"])
    assert set(data["run"]["versions"]) == {"python", "numpy", "casadi", "torch", "cv2"}
    for name in ("nmpc", "nominal", "filtered"):
        assert data[name]["episodes"] == 2
        assert (out / f"{name}.csv").is_file() and (out / f"trajectories_{name}.png").stat().st_size > 1000
        assert (out / f"{name}.rrd").stat().st_size > 1000
    assert data["nmpc"]["status_counts"] == {"solved": 40}
    assert data["filtered"]["meta"]["penalties"] == [1.0, 1.0]
    assert (out / "clearance.png").is_file() and "| nmpc |" in (out / "RESULTS.md").read_text()
    assert "filtered" in capsys.readouterr().out

    md = tmp_path / "RESULTS_SIM.md"
    assert cli.main(["report", str(out / "metrics.json"), "--out", str(md), "--note", "a note"]) == 0
    text = md.read_text()
    assert "python -m examples.vehicle simulate" in text and "| filtered |" in text and text.endswith("a note\n")


def test_parser_has_subcommands_and_rejects_bad_input(tmp_path):
    parser = cli.build_parser()
    assert {"simulate", "report"} <= set(cli.COMMANDS)
    args = parser.parse_args(["simulate", "--out", str(tmp_path), "--obstacles", "0-3"])
    assert args.obstacles == (0, 3) and args.controller == ["filtered"]
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "--out", str(tmp_path), "--controller", "rl"])
    with pytest.raises(SystemExit):
        parser.parse_args(["simulate", "--out", str(tmp_path), "--obstacles", "many"])
    with pytest.raises(SystemExit):
        cli.main(["report", str(tmp_path / "missing.json"), "--out", str(tmp_path / "x.md")])


@pytest.mark.parametrize("command", [["generate"], ["evaluate", "--checkpoints", "."]])
def test_generate_and_evaluate_take_the_same_executor_options(tmp_path, command):
    parser = cli.build_parser()
    args = parser.parse_args([*command, "--out", str(tmp_path), "--executor", "ray", "--ray-address", "auto"])
    assert (args.executor, args.ray_address) == ("ray", "auto")
    assert parser.parse_args([*command, "--out", str(tmp_path)]).executor == "local"
    with pytest.raises(SystemExit):
        parser.parse_args([*command, "--out", str(tmp_path), "--executor", "dask"])


def test_the_command_table_is_the_parser():
    """One explicit table: every command, in the order of ``--help``, each with its own subparser."""
    names = ["simulate", "report", "generate", "train-estimator", "train", "evaluate", "demo", "calibrate", "bias",
             "reproduce"]
    assert list(cli.COMMANDS) == names
    choices = cli.build_parser()._subparsers._group_actions[0].choices
    assert list(choices) == names and all(choices[n].prog == f"python -m examples.vehicle {n}" for n in names)


def test_recording_contains_scene_and_series(tmp_path):
    traj = simulate(sample_scenarios(2, seed=0), SafetyFiltered(), steps=15)
    path = record_episodes(traj, tmp_path / "f.rrd", episodes=[1], penalties=(1.0, 1.0))
    assert path.stat().st_size > 1000
    with pytest.raises(ValueError, match="out of range"):
        record_episodes(traj, tmp_path / "g.rrd", episodes=[5])
    if shutil.which("rerun") is None:
        pytest.skip("rerun CLI not on PATH")
    printed = subprocess.run(["rerun", "rrd", "print", str(path)], capture_output=True, text=True, timeout=60).stdout
    for entity in ("episode_1/scene/ego", "episode_1/scene/disks", "episode_1/controls/a",
                   "episode_1/barriers/obstacle0", "episode_1/penalties/p1"):
        assert entity in printed


def test_cli_parser_does_not_import_torch():
    """Building every subcommand's parser (e.g. for `generate`) must not pay for torch, OpenCV or the plotters."""
    import subprocess
    import sys

    code = ("import sys, contextlib, io\nfrom examples.vehicle import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try:\n        cli.main(['--help'])\n    except SystemExit:\n        pass\n"
            "print(sorted(m for m in ('torch', 'cv2', 'matplotlib', 'rerun', 'shapely') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stderr
