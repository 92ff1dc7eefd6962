"""The README's main command, `python -m examples.vehicle demo`, on the shipped checkpoints (short run)."""

import json

import pytest

pytest.importorskip("torch")

from examples.vehicle.cli import main  # noqa: E402
from examples.vehicle.evaluation.commands import ASSETS  # noqa: E402
from examples.vehicle.evaluation.evaluate import TABLE_VARIANTS  # noqa: E402


def test_shipped_checkpoints_exist_and_are_small():
    for key in ("none", "dcbf"):
        path = ASSETS / f"policy_{key}.pt"
        assert path.exists(), f"{path} must ship with the repository (python -m examples.vehicle train ...)"
        assert path.stat().st_size < 2_000_000


def test_demo_writes_table_figures_recording_and_results(tmp_path, capsys):
    assert main(["demo", "--out", str(tmp_path), "--episodes", "2", "--steps", "6", "--workers", "1"]) == 0
    results = json.loads((tmp_path / "results.json").read_text())
    assert set(results["variants"]) == set(TABLE_VARIANTS)
    for summary in results["variants"].values():
        n = summary["episodes"]
        assert n == 2
        # an episode ends at its first failure: collision and off-lane ends are exclusive and make up the crashes
        assert summary["crash_rate"] == pytest.approx((summary["collisions"] + summary["off_lane"]) / n)
        assert summary["collision_rate"] == pytest.approx(summary["collisions"] / n)
        assert summary["off_lane_rate"] == pytest.approx(summary["off_lane"] / n)
        # the stricter metrics come with Wilson intervals that contain them
        for key in ("crash_rate", "crash_rate_one_sided", "contact_rate", "success_rate", "relaxed_fraction"):
            lo, hi = summary[f"{key}_ci"]
            assert lo <= summary[key] <= hi
    for name in ("clearance.png", "lane_deviation.png", "crash_vs_error.png", "trajectories.png", "penalties.png",
                 "camera_overlay.png", "vision_policy.rrd", "RESULTS.md"):
        assert (tmp_path / name).stat().st_size > 0, name
    assert "paper crash rate" in capsys.readouterr().out
