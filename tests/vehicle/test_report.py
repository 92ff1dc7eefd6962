"""Table 1 v2 pieces: the strict table prints every rate with its Wilson interval; the noise-sweep figure."""

import numpy as np

from examples.vehicle.evaluation.figures import plot_noise_sweep
from examples.vehicle.evaluation.report import format_strict_table
from perception import wilson_interval

RATES = ("crash_rate", "crash_rate_one_sided", "contact_rate", "success_rate", "relaxed_fraction")


def _summary(k: int, n: int = 100) -> dict:
    s = {"episodes": n, "mean_progress_m": 42.0, "min_footprint_barrier_ct": 0.0123, "min_lane_barrier_ct_m": 0.5}
    for key in RATES:
        s[key], s[f"{key}_ci"] = k / n, list(wilson_interval(k, n))
    return s


def test_strict_table_shows_rates_with_their_intervals():
    table = format_strict_table({"dcbf_gt": _summary(0), "dcbf": _summary(7)})
    lo, hi = wilson_interval(7, 100)
    assert f"0.070 [{lo:.3f}, {hi:.3f}]" in table
    assert "| dcbf_gt | 100 | 0.000 [0.000, 0.037] |" in table                # Wilson upper end of 0 / 100
    assert "0.0123" in table and len(table.splitlines()) == 4


def test_noise_sweep_figure(tmp_path):
    summaries = {f"dcbf_noisy_{x:g}": _summary(k, 20) for x, k in ((0.5, 1), (1.0, 3), (2.0, 9))}
    levels = {name: float(name.rsplit("_", 1)[1]) for name in summaries}
    path = plot_noise_sweep(summaries, levels, tmp_path / "sweep.png")
    assert path.stat().st_size > 1000 and np.isclose(levels["dcbf_noisy_0.5"], 0.5)
