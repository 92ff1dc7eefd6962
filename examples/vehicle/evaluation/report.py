"""Evaluate the vision-policy variants and write what the paper reports: ``results.json``, ``RESULTS.md`` (our
table next to the paper's Table 1), figures and a ``.rrd`` recording."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from examples.vehicle.camera.renderer import Camera
from examples.vehicle.camera.scene import Scene
from examples.vehicle.constants import DISK_RADIUS, LANE_THRESHOLD, RECORDED_PACKAGES
from examples.vehicle.evaluation import figures
from examples.vehicle.evaluation.evaluate import (
    DEPLOYMENTS,
    ESTIMATOR,
    PAPER_TABLE_1,
    READS_CNN,
    TABLE_VARIANTS,
    evaluate_variants,
    lane_margins_of,
    make_estimator,
    variant_spec,
)
from examples.vehicle.evaluation.lane_calibration import FILENAME, LaneCalibration, audit_lane
from examples.vehicle.learn.train import load_policy
from examples.vehicle.model import disk_centre
from examples.vehicle.sim.metrics import format_table
from examples.vehicle.sim.plots import plot_clearance_curve
from examples.vehicle.sim.recording import record_episodes
from hocbf._provenance import markdown_lines, run_info

__all__ = ["format_paper_table", "format_strict_table", "format_number", "lane_audits", "evaluate_all"]


def format_paper_table(summaries: dict) -> str:
    """Markdown table of our crash rate, clearance and lane deviation next to the paper's Table 1."""
    lines = ["| variant | episodes | crash rate | paper crash rate | min clearance mean (m) | paper clearance (m) | "
             "P(\\|d\\| > 1 m) | collisions | off lane |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, s in summaries.items():
        paper = PAPER_TABLE_1.get(name, (None, None))
        lines.append(f"| {name} | {s['episodes']} | {format_number(s['crash_rate'])} | "
                     f"{format_number(paper[0], '{:.2f}')} | {format_number(s['min_clearance_mean_m'])} | "
                     f"{format_number(paper[1], '{:.2f}')} | {format_number(s['p_lane_deviation'])} | "
                     f"{s['collisions']} | {s['off_lane']} |")
    return "\n".join(lines)


def _rate(s: dict, key: str) -> str:
    lo, hi = s[f"{key}_ci"]
    return f"{s[key]:.3f} [{lo:.3f}, {hi:.3f}]"


def format_strict_table(summaries: dict) -> str:
    """Markdown table of the stricter metrics, each rate with its Wilson 95 % interval ``[lo, hi]``."""
    lines = ["| variant | episodes | crash (\\|d\\| >= 2) | crash (d >= 2, reference) | contact | success | "
             "mean progress (m) | relaxed QPs | min barrier (footprint, continuous) | min lane barrier (m) |",
             "|---|---:|---|---|---|---|---:|---|---:|---:|"]
    for name, s in summaries.items():
        lines.append(f"| {name} | {s['episodes']} | {_rate(s, 'crash_rate')} | {_rate(s, 'crash_rate_one_sided')} | "
                     f"{_rate(s, 'contact_rate')} | {_rate(s, 'success_rate')} | {s['mean_progress_m']:.1f} | "
                     f"{_rate(s, 'relaxed_fraction')} | {format_number(s['min_footprint_barrier_ct'], '{:.4f}')} | "
                     f"{format_number(s['min_lane_barrier_ct_m'])} |")
    return "\n".join(lines)


def format_number(v, f="{:.3f}") -> str:
    """``v`` formatted with ``f``, or ``-`` for None (a missing value in a table)."""
    return "-" if v is None else f.format(v)


def lane_audits(results: dict, diags: dict) -> dict[str, dict]:
    """For each variant that deployed a calibrated lane margin: its calibration and how it held on these episodes.

    Returns ``{variant: {margin_m, eps_m, alpha, calibration_seed, covered, episodes, coverage, coverage_ci,
    p_value, shifted, rows_held, off_lane, same_seed}}``: the episodes whose edge error is within ``eps``
    (:func:`~examples.vehicle.evaluation.lane_calibration.audit_lane`; ``shifted`` flags episodes not exchangeable
    with the calibration ones), those whose rows kept ``|d_hat| <= LANE_THRESHOLD - margin`` at every sample (the
    premise of the bound), and those that left the lane (between samples, which the bound does not cover).
    """
    out = {}
    for name, res in results.items():
        if res.meta.get("lane_margin_source") != "calibrated":
            continue
        cal = LaneCalibration(**res.meta["lane_calibration"])
        a = audit_lane(cal, diags[name].edge_error)
        out[name] = {"margin_m": cal.margin, "eps_m": cal.eps, "alpha": cal.alpha, "calibration_seed": cal.seed,
                     "covered": a.covered, "episodes": a.n, "coverage": a.rate, "coverage_ci": list(a.interval),
                     "p_value": a.p_value, "shifted": bool(a.shifted),
                     "rows_held": int(np.sum(diags[name].max_abs_d_hat <= LANE_THRESHOLD - cal.margin + 1e-9)),
                     "off_lane": int(res.off_lane.sum()), "same_seed": res.meta["seed"] == cal.seed}
    return out


def format_lane_audits(audits: dict) -> list[str]:
    """Markdown lines of :func:`lane_audits`."""
    same = ", this seed: not an independent audit"
    return [f"- {n}: lane margin {a['margin_m']:.3f} m (edge error bound {a['eps_m']:.3f} m at alpha {a['alpha']}, "
            f"calibrated on seed {a['calibration_seed']}{same if a['same_seed'] else ''}); {a['covered']} of "
            f"{a['episodes']} episodes within it, coverage {a['coverage']:.3f} "
            f"[{a['coverage_ci'][0]:.3f}, {a['coverage_ci'][1]:.3f}] (target >= {1 - a['alpha']:.2f}; p = "
            f"{a['p_value']:.3g}{', shifted' if a['shifted'] else ''}); the rows kept the estimate inside in "
            f"{a['rows_held']}, {a['off_lane']} left the lane" for n, a in audits.items()]


#: evaluated episodes per shown variant (the first ones of the evaluation seed) in the trajectory figures
SHOWN_EPISODES = 10


def evaluate_all(checkpoints, variants, episodes: int, steps: int, seed: int, workers: int, out,
                 command: str | None = None, lane_margin=None, executor: str = "local",
                 ray_address: str | None = None, estimator=ESTIMATOR) -> dict:
    """Evaluate ``variants``, then write results.json, RESULTS.md, figures and a recording into ``out``.

    ``command`` is the command line recorded in the results (default this process's); ``executor`` and
    ``ray_address`` say where the episodes run, ``estimator`` is the CNN state estimator checkpoint of the
    ``learned`` variants (:func:`~examples.vehicle.evaluation.evaluate.evaluate_variants`).
    """
    checkpoints = Path(checkpoints)
    for name in variants:                           # every checkpoint is usable before any work starts
        key, variant, lane, _, _ = variant_spec(name)
        ckpt = checkpoints / f"policy_{key}.pt"
        if not ckpt.exists():
            raise FileNotFoundError(f"variant {name!r} needs {ckpt}; train it with `python -m examples.vehicle train`")
        load_policy(ckpt, variant, lane)
    learned = [key for key in dict.fromkeys(variant_spec(n)[3] for n in variants) if key in READS_CNN]
    for key in learned:                             # and the CNN estimator fits the variants that read it
        make_estimator(key, estimator)
    policies = {n: checkpoints / f"policy_{variant_spec(n)[0]}.pt" for n in variants}
    margins = lane_margins_of(policies, lane_margin, estimator, steps)   # and each lane margin is known
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    started = time.perf_counter()
    shown = [v for v in TABLE_VARIANTS if v in variants] or list(variants)[:1]
    evaluated = evaluate_variants(policies, episodes, steps, seed, workers, lane_margin=margins,
                                  keep=dict.fromkeys(shown, min(SHOWN_EPISODES, episodes)), executor=executor,
                                  ray_address=ray_address, estimator=estimator)
    results = {n: e[0] for n, e in evaluated.items()}
    diags = {n: e[1] for n, e in evaluated.items()}
    summaries = {n: r.summary() for n, r in results.items()}
    audits = lane_audits(results, diags)
    for name, a in audits.items():
        summaries[name]["lane_audit"] = a
    print(format_table(list(results.values())))
    table = format_paper_table(summaries)
    strict = format_strict_table(summaries)
    print(table)
    print(strict)
    payload = {"run": run_info(command, packages=RECORDED_PACKAGES), "checkpoints": str(checkpoints),
               **({"estimator_checkpoint": str(estimator)} if learned else {}),
               "lane_margin_m": "calibrated" if lane_margin is None else lane_margin,
               "deployments": DEPLOYMENTS, "variants": summaries}
    print(f"writing the figures and the recording to {out} ...", flush=True)
    paths = [plot_clearance_curve(list(results.values()), out / "clearance.png"),
             figures.plot_lane_deviation(results, out / "lane_deviation.png"),
             figures.plot_crash_vs_error(results, diags, out / "crash_vs_error.png")]
    levels = {n: float(variant_spec(n)[3].split(":")[1]) for n in variants if variant_spec(n)[3].startswith("noisy:")}
    if levels:
        paths.append(figures.plot_noise_sweep(summaries, levels, out / "noise_sweep.png"))
    paths += _episode_figures({n: evaluated[n][2] for n in shown}, out)
    payload["run"]["wall_time_s"] = time.perf_counter() - started      # evaluation + figures + recording
    (out / "results.json").write_text(json.dumps(payload, indent=2) + "\n")
    notes = ["# Vision policy: closed-loop results", "", *markdown_lines(payload["run"]),
             f"- wall time: {payload['run']['wall_time_s']:.0f} s (all variants, figures and recording)",
             f"- lane margins (m): { {n: f'{m.value:.3f} ({m.source})' for n, m in margins.items()} } "
             f"(calibrated: {FILENAME} beside the checkpoints); deployment rows: {DEPLOYMENTS}",
             *format_lane_audits(audits), "",
             table, "", "The simulator differs from the paper's (VISTA): compare orderings, not the digits.", "",
             "Stricter metrics (Wilson 95 % intervals; contact and barriers checked every 1 ms between samples):",
             "", strict, "",
             *[f"- `{p.name}`" for p in paths]]
    (out / "RESULTS.md").write_text("\n".join(notes) + "\n")
    return payload


def _episode_figures(trajs: dict, out: Path) -> list[Path]:
    """Trajectories of the first evaluated episodes of each shown variant, penalties near the obstacle, a camera
    overlay, a .rrd."""
    paths = [figures.plot_trajectory_pairs(trajs, out / "trajectories.png")]
    main = trajs.get("dcbf", next(iter(trajs.values())))
    paths.append(figures.plot_penalties(main, out / "penalties.png"))
    paths.append(record_episodes(main, out / "vision_policy.rrd", episodes=range(min(3, main.n_episodes))))
    # camera view with the estimated and true disks, at the step closest to 12 m before the obstacle
    truth, est = main.extras["truth"], main.extras["estimates"]
    e = 0
    t = int(np.nanargmin(np.abs(truth[e, :, 2] - 12.0)))
    sc = main.scenarios
    x = main.states[e, t]
    scene = Scene(sc.roads[e], (x[0], x[1], x[2]), sc.obstacles[e][sc.present[e]],
                  seed=int(sc.episode_ids[e]) + 7919 * sc.seed, frame=t)
    paths.append(figures.camera_overlay(Camera(), scene, (est[e, t, 2], float(disk_centre(est[e, t, 3]))),
                                        (truth[e, t, 2], float(disk_centre(truth[e, t, 3]))), DISK_RADIUS,
                                        out / "camera_overlay.png"))
    return paths
