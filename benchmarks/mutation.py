"""Mutation score: do the tests catch small, realistic changes to the code? A benchmark, not a CI gate.

Each mutant is one change to one module of a *copy* of the committed code (never the working tree), tested with
that module's own test files only (:data:`MODULES`). Python mutants come from the module's syntax tree
(:func:`python_mutants`): comparison swaps at the boundary (``<``/``<=``, ``>``/``>=``, ``==``/``!=``, ``is``,
``in``), ``and``/``or``, a dropped ``not``, ``+``/``-``, ``*``/``/``, numeric constants ``c -> 10 c``, ``c -> 0``,
``1 -> 2``, ``True``/``False``, ``return x -> return None``, a guard ``if cond: raise`` that never fires and
``min``/``max`` swaps. The compiled QP kernels get hand-written text mutants (:data:`C_MUTANTS`). Each module's
mutants are a seeded random sample (``random.Random(f"{seed}:{module}")``).

Running: a parent process imports the heavy third-party libraries once and forks one child per mutant; the child
puts the copy first on ``sys.path``, checks that ``hocbf`` resolves there and runs ``pytest -x -q -p no:cacheprovider``
on the module's tests (hypothesis derandomised, no example database) under a timeout; a failing run *kills* the
mutant, a timeout counts as killed and is reported apart. Before the mutants, one traced run of the unmutated
module records the lines its tests execute: a mutant on a line they never execute survives without a run
(reported as ``not executed``). :data:`EQUIVALENT` names the mutants that cannot change behaviour, with the
argument, by file and text (not line), so re-runs recognise them.

Writing tests for the survivors: ``try --json <runs> --tree <a folder of your own> --tests <files>`` applies each
survivor to a copy of the runs' commit holding the working tree's ``tests/`` and runs only those files.

Run from the repository root::

    python -m benchmarks.mutation run --tree /tmp/mut/tree --json /tmp/mut/before.json
    python -m benchmarks.mutation run --tree /tmp/mut/after --json /tmp/mut/after.json --rerun /tmp/mut/before.json
    python -m benchmarks.mutation report --before /tmp/mut/before.json --after /tmp/mut/after.json

``run`` makes the copy with ``git archive HEAD`` when ``--tree`` does not exist (never point it at a working
tree: it rewrites files there); ``--rerun`` re-runs only the mutants that survived the earlier runs (killing is
monotone in the tests: a mutant an unchanged test kills stays killed), on a copy of the same commit with the new
tests in it. Several workers (``--modules``, each with its own ``--tree`` and ``--json``) may share a sweep;
``report`` merges their files mutant by mutant and writes ``docs/results/benchmarks/MUTATION_RESULTS.md``.
"""

from __future__ import annotations

import argparse
import ast
import json
import math
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from benchmarks import RESULTS_DIR

__all__ = ["MODULES", "C_MUTANTS", "EQUIVALENT", "Mutant", "python_mutants", "c_mutants", "sample", "wilson",
           "main"]

REPO = Path(__file__).resolve().parents[1]
SEED = 20261217                    #: default sampling seed
PER_MODULE = 30                    #: default sample size per module
OUT = RESULTS_DIR / "MUTATION_RESULTS.md"
#: third-party libraries the parent imports once so that each forked child starts warm (never the project's own)
WARM_IMPORTS = ("numpy", "scipy", "scipy.sparse", "scipy.linalg", "scipy.optimize", "casadi", "torch", "clarabel",
                "cvxpy", "hypothesis", "hypothesis.extra.numpy", "pytest")
OWN_PACKAGES = ("hocbf", "feasibility", "perception", "examples", "benchmarks", "tests")

_Q = "tests/hocbf/qp/"
#: module -> (files mutated, test files run); test files missing from the copy are left out of the run
MODULES: dict[str, tuple[tuple[str, ...], tuple[str, ...]]] = {
    "hocbf/classk": (("hocbf/classk.py",), ("tests/hocbf/test_barrier.py", "tests/hocbf/test_higher_order_clf.py",
                                            "tests/hocbf/test_first_hour_errors.py",
                                            "tests/hocbf/test_guards_classk.py")),
    "hocbf/lie": (("hocbf/lie.py",), ("tests/hocbf/test_lie.py", "tests/hocbf/test_timevarying.py",
                                      "tests/hocbf/test_guards_lie.py")),
    "hocbf/barrier": (("hocbf/barrier.py",), ("tests/hocbf/test_barrier.py", "tests/hocbf/test_timevarying.py",
                                              "tests/hocbf/test_guards_barrier.py")),
    "hocbf/clf": (("hocbf/clf.py",), ("tests/hocbf/test_clf.py", "tests/hocbf/test_higher_order_clf.py",
                                      "tests/hocbf/test_guards_clf.py")),
    "hocbf/constraints": (("hocbf/constraints.py",), ("tests/hocbf/test_backends.py", "tests/hocbf/test_row.py",
                                                      "tests/hocbf/test_guards_constraints.py")),
    "hocbf/system": (("hocbf/system.py",), ("tests/hocbf/test_system.py", "tests/hocbf/test_system_step.py",
                                            "tests/hocbf/test_guards_system.py")),
    "hocbf/filter": (("hocbf/filter.py",), ("tests/hocbf/test_filter.py", "tests/hocbf/test_filter_fail_closed.py",
                                            "tests/hocbf/test_filter_batch.py", "tests/hocbf/test_guards_filter.py")),
    "hocbf/backends/torch": (("hocbf/backends/torch_backend.py",), ("tests/hocbf/test_backends.py",
                                                                    "tests/hocbf/test_guards_torch_backend.py")),
    "hocbf/qp/exact": (("hocbf/qp/exact.py",), (_Q + "test_exact.py", _Q + "test_guards_exact.py")),
    "hocbf/qp/planar": (("hocbf/qp/planar.py",), (_Q + "test_planar_kernel.py", _Q + "test_exact.py",
                                                  _Q + "test_guards_exact.py")),
    "hocbf/qp/general": (("hocbf/qp/general.py",), (_Q + "test_general_kernel.py", _Q + "test_exact.py",
                                                    _Q + "test_guards_general.py")),
    "hocbf/qp/solve": (("hocbf/qp/solve.py",), (_Q + "test_api.py", _Q + "test_fail_closed.py",
                                                "tests/hocbf/test_relaxation_options.py", _Q + "test_guards_solve.py")),
    "hocbf/qp/kkt": (("hocbf/qp/kkt.py",), (_Q + "test_grad.py", _Q + "test_guards_kkt.py")),
    "hocbf/qp/kernels.c": (("hocbf/qp/planar_kernel.c", "hocbf/qp/general_kernel.c", "hocbf/qp/qp_checks.c"),
                           (_Q + "test_planar_kernel.py", _Q + "test_general_kernel.py", _Q + "test_grad.py",
                            _Q + "test_guards_exact.py", _Q + "test_guards_general.py", _Q + "test_speed_paths.py")),
    "hocbf/interval": (("hocbf/interval.py",), ("tests/feasibility/test_interval.py",
                                                "tests/feasibility/test_enclosure_contract.py",
                                                "tests/hocbf/test_guards_interval.py",
                                                "tests/hocbf/test_interval_kernel.py")),
    "hocbf/interval_kernel": (("hocbf/interval_kernel.c", "hocbf/_interval_c.py"),
                              ("tests/hocbf/test_interval_kernel.py", "tests/feasibility/test_interval.py",
                               "tests/hocbf/test_guards_interval.py")),
    "hocbf/robust": (("hocbf/robust.py",), ("tests/hocbf/test_robust_rows.py", "tests/hocbf/test_guards_robust.py")),
    "hocbf/sampled": (("hocbf/sampled.py",), ("tests/hocbf/test_sampled_data.py",
                                              "tests/hocbf/test_guards_sampled.py")),
    "feasibility/constraint": (("feasibility/constraint.py",), ("tests/feasibility/test_constraint.py",
                                                                "tests/feasibility/test_guards_constraint.py")),
    "feasibility/chain": (("feasibility/chain.py",), ("tests/feasibility/test_constraint.py",
                                                      "tests/feasibility/test_enclosure_contract.py",
                                                      "tests/vehicle/test_acc_feasibility.py",
                                                      "tests/feasibility/test_guards_chain.py")),
    "feasibility/certify": (("feasibility/certify.py",), ("tests/feasibility/test_certify.py",
                                                          "tests/feasibility/test_guards_certify.py")),
    "feasibility/parallel": (("feasibility/_parallel.py",), ("tests/feasibility/test_parallel.py",)),
    "feasibility/bnb": (("feasibility/bnb.py",), ("tests/feasibility/test_certify.py",
                                                  "tests/feasibility/test_certify_focus.py",
                                                  "tests/feasibility/test_guards_bnb.py")),
    "feasibility/enclosure": (("feasibility/enclosure.py",), ("tests/feasibility/test_enclosure_contract.py",
                                                              "tests/feasibility/test_guards_enclosure.py")),
    "feasibility/lp": (("feasibility/lp.py",), ("tests/feasibility/test_lp.py", "tests/feasibility/test_guards_lp.py")),
    "perception": (("perception/base.py", "perception/noisy.py", "perception/filtered.py", "perception/conformal.py",
                    "perception/ground_truth.py"),
                   ("tests/perception/test_contract.py", "tests/perception/test_filtered.py",
                    "tests/perception/test_conformal.py", "tests/perception/test_guards_perception.py")),
    "vehicle/sim/metrics": (("examples/vehicle/sim/metrics.py",), ("tests/vehicle/test_metrics.py",
                                                                   "tests/vehicle/test_episode_metrics.py",
                                                                   "tests/vehicle/test_guards_metrics.py")),
    "vehicle/sim/simulate": (("examples/vehicle/sim/simulate.py",), ("tests/vehicle/test_simulate.py",
                                                                     "tests/vehicle/test_episode_metrics.py",
                                                                     "tests/vehicle/test_guards_simulate.py")),
    "vehicle/model": (("examples/vehicle/model.py",), ("tests/vehicle/test_model.py", "tests/vehicle/test_rows.py",
                                                       "tests/vehicle/test_guards_model.py")),
    "hocbf/qp/validate": (("hocbf/qp/_validate.py", "hocbf/qp/status.py"),
                          (_Q + "test_api.py", _Q + "test_fail_closed.py", _Q + "test_guards_solve.py",
                           _Q + "test_guards_validate.py")),
    "hocbf/params": (("hocbf/_params.py",), ("tests/hocbf/test_params.py", "tests/hocbf/test_system_params.py",
                                             "tests/hocbf/test_vector_params.py", "tests/hocbf/test_guards_params.py")),
    "hocbf/compiled": (("hocbf/_compiled.py",), ("tests/hocbf/test_compile_cache.py",
                                                 "tests/hocbf/test_filter_fail_closed.py",
                                                 "tests/hocbf/test_guards_compiled.py")),
    "hocbf/uncertainty": (("hocbf/uncertainty.py",), ("tests/hocbf/test_robust_rows.py",
                                                      "tests/hocbf/test_sampled_data.py",
                                                      "tests/hocbf/test_guards_uncertainty.py")),
    "hocbf/compose": (("hocbf/compose.py",), ("tests/hocbf/test_compose.py", "tests/hocbf/test_guards_compose.py")),
    "hocbf/adaptive": (("hocbf/adaptive.py", "hocbf/stochastic.py"),
                       ("tests/hocbf/test_adaptive.py", "tests/hocbf/test_stochastic.py",
                        "tests/hocbf/test_guards_adaptive.py")),
    "hocbf/nn": (("hocbf/nn/layer.py", "hocbf/nn/functional.py"),
                 ("tests/hocbf/test_nn_layer.py", "tests/hocbf/test_qp_cost.py",
                  "tests/hocbf/test_relaxation_options.py", "tests/hocbf/test_guards_nn.py")),
    "feasibility/claims": (("feasibility/claims.py",), ("tests/feasibility/test_certify.py",
                                                        "tests/feasibility/test_certify_focus.py",
                                                        "tests/feasibility/test_lower_centred.py",
                                                        "tests/feasibility/test_guards_claims.py")),
    "feasibility/certificate": (("feasibility/certificate.py",), ("tests/feasibility/test_certify.py",
                                                                  "tests/feasibility/test_guards_certificate.py")),
    "feasibility/region": (("feasibility/region.py", "feasibility/verify.py", "feasibility/signs.py"),
                           ("tests/feasibility/test_region.py", "tests/feasibility/test_public_api.py",
                            "tests/feasibility/test_constraint.py", "tests/feasibility/test_guards_region.py")),
    "perception/learned": (("perception/learned.py",), ("tests/perception/test_learned.py",
                                                        "tests/perception/test_guards_learned.py")),
    "hocbf/row": (("hocbf/row.py", "hocbf/_symbols.py", "hocbf/_validation.py"),
                  ("tests/hocbf/test_row.py", "tests/hocbf/test_params.py", "tests/hocbf/test_vector_params.py",
                   "tests/hocbf/test_system_params.py", "tests/hocbf/test_guards_row.py")),
    "hocbf/models": (("hocbf/models.py",), ("tests/hocbf/test_models.py", "tests/hocbf/test_guards_models.py")),
    "hocbf/qp/dispatch": (("hocbf/qp/_enumerate.py", "hocbf/qp/_planar_c.py", "hocbf/qp/_general_c.py",
                           "hocbf/qp/_fused.py"),
                          (_Q + "test_api.py", _Q + "test_planar_kernel.py", _Q + "test_general_kernel.py",
                           _Q + "test_guards_dispatch.py", _Q + "test_speed_paths.py")),
    "hocbf/export": (("hocbf/export/library.py", "hocbf/export/harness.py"),
                     ("tests/hocbf/test_export_c.py", "tests/hocbf/test_export_vector_params.py",
                      "tests/hocbf/test_guards_export.py")),
    "hocbf/backends/source": (("hocbf/backends/_pysource.py", "hocbf/backends/_batched.py"),
                              ("tests/hocbf/test_backends.py", "tests/hocbf/test_filter_backends.py",
                               "tests/hocbf/test_guards_backends.py")),
    "hocbf/interop": (("hocbf/interop.py", "hocbf/gym.py"), ("tests/hocbf/test_interop.py", "tests/vehicle/test_gym.py",
                                                            "tests/hocbf/test_guards_interop.py")),
    "feasibility/tools": (("feasibility/regularity.py", "feasibility/box.py", "feasibility/monitor.py",
                           "feasibility/diagnosis.py", "feasibility/smt.py"),
                          ("tests/feasibility/test_public_api.py", "tests/feasibility/test_region.py",
                           "tests/feasibility/test_lp.py", "tests/feasibility/test_certify.py",
                           "tests/feasibility/test_guards_tools.py")),
    "hocbf/qp/linalg": (("hocbf/qp/_linalg.py", "hocbf/qp/_whiten.py", "hocbf/qp/_relax_choices.py",
                         "hocbf/qp/numpy_api.py"),
                        (_Q + "test_exact.py", _Q + "test_api.py", "tests/hocbf/test_relaxation_options.py",
                         _Q + "test_guards_linalg.py")),
    "hocbf/backends/evaluators": (("hocbf/backends/c_backend.py", "hocbf/backends/casadi_backend.py",
                                   "hocbf/backends/numpy_backend.py", "hocbf/nn/penalty.py"),
                                  ("tests/hocbf/test_backends.py", "tests/hocbf/test_filter_backends.py",
                                   "tests/hocbf/test_nn_layer.py", "tests/hocbf/test_guards_evaluators.py")),
    "feasibility/report": (("feasibility/report.py", "feasibility/_rows.py", "feasibility/interval.py",
                            "feasibility/plots.py"),
                           ("tests/feasibility/test_region.py", "tests/feasibility/test_public_api.py",
                            "tests/feasibility/test_shaped_params.py", "tests/feasibility/test_interval_domain.py",
                            "tests/feasibility/test_guards_report.py")),
}

#: hand-written mutants of the compiled kernels: (file, text, replacement, what the change breaks)
C_MUTANTS: tuple[tuple[str, str, str, str], ...] = (
    ("hocbf/qp/planar_kernel.c", "if (!(q <= g->tol)) return;", "if (!(q >= g->tol)) return;",
     "feasibility check flipped: rows beyond the tolerance accepted"),
    ("hocbf/qp/planar_kernel.c", "fabs(g->a[k]) * MX + fabs(g->b[k]) * MY + fabs(g->c[k])",
     "fabs(g->a[k]) * MX + fabs(g->b[k]) * MY", "rounding scale without |c_k|"),
    ("hocbf/qp/planar_kernel.c", "r[i] >= -rt * (n0 + fabs(c[i]))", "r[i] >= rt * (n0 + fabs(c[i]))",
     "single-row dual test shifted to the wrong side of 0"),
    ("hocbf/qp/planar_kernel.c", "if (!nonzero && he[k] < 0.0) zero_bad = 1;", ";",
     "a zero row with h < 0 no longer proves infeasibility"),
    ("hocbf/qp/planar_kernel.c", "const int feas = any_p && !zero_bad;", "const int feas = 1;",
     "every instance reported feasible"),
    ("hocbf/qp/planar_kernel.c", "dl1 = -s;", "dl1 = s;", "backward: wrong sign of the one-row multiplier"),
    ("hocbf/qp/planar_kernel.c", "ok[e] = feasible[e] && verified_one(", "ok[e] = feasible[e] || verified_one(",
     "the fused call's final check no longer demotes a point it does not verify"),
    ("hocbf/qp/general_kernel.c", "const int independent = A->k < q && nz > tol;",
     "const int independent = nz > tol;", "a row beyond q active ones taken at a tiny tolerance"),
    ("hocbf/qp/general_kernel.c", "if (!identity && (e == 0 || nH != 1)) inverse_diagonal(L, dinv, q);   /* before",
     "if (!identity && (e == 1 || nH != 1)) inverse_diagonal(L, dinv, q);   /* before",
     "backward: a shared H's inverse diagonal taken from the second instance on"),
    ("hocbf/qp/general_kernel.c", "ok[e] = status[e] == OPTIMAL && verified_one(",
     "ok[e] = status[e] == OPTIMAL || verified_one(",
     "the general fused call's final check no longer demotes a point it does not verify"),
    ("hocbf/qp/general_kernel.c", "if (oG == 1) gGe[r * q + j] += g; else gGe[r * q + j] = g;",
     "if (oG == 1) gGe[r * q + j] = g; else gGe[r * q + j] = g;",
     "backward: a G shared by the batch gets the last instance's gradient instead of the sum"),
    ("hocbf/qp/planar_kernel.c", "h01 = 0.5 * (dx0 * u1 + dx1 * u0);",
     "h01 = 0.5 * (dx0 * u1 - dx1 * u0);", "backward: wrong sign in the off-diagonal of grad H"),
    ("hocbf/qp/planar_kernel.c", "ok = (d > 1e-14 * fmax(h00, h11)) && (h00 > 0);", "ok = (h00 > 0);",
     "a singular H passes the positive-definite check"),
    ("hocbf/qp/general_kernel.c", "!(dot(Wn + k * q, v, q) - hn[k] <= thresh)",
     "!(dot(Wn + k * q, v, q) - hn[k] >= thresh)", "final feasibility verification flipped"),
    ("hocbf/qp/qp_checks.c", "<= tol * (sqrt(dot(g, g, q)) * u_scale + fabs(he[i]));",
     "<= tol * (sqrt(dot(g, g, q)) * u_scale);", "row check without the |h_i| rounding scale"),
    ("hocbf/qp/general_kernel.c", "x[j] = v[j] * scale;", "x[j] = v[j];", "the data scale is not undone"),
    ("hocbf/qp/general_kernel.c", "if (!(lam[A->act[i]] >= -dtol)) return UNVERIFIED;",
     "if (!(lam[A->act[i]] >= dtol)) return UNVERIFIED;", "multiplier check shifted to the wrong side of 0"),
    ("hocbf/qp/general_kernel.c", "(wnorm * horizon <= gap && gap > min_gap)",
     "(wnorm * horizon <= gap || gap > min_gap)", "Farkas test accepts a weak certificate"),
    ("hocbf/qp/general_kernel.c", "gr[ie[i]] += t[i] / sc[i];", "gr[ie[i]] -= t[i] / sc[i];",
     "backward: wrong sign of grad h"),
    ("hocbf/qp/general_kernel.c", "const double g = 0.5 * (dx[i] * ue[j] + ue[i] * dx[j]);",
     "const double g = dx[i] * ue[j];", "backward: grad H not symmetrised"),
)

_TB = "hocbf/backends/torch_backend.py"
_DECLINE = ("_fast_inputs only declines more inputs: the validating path then solves the same QP (the two agree: "
            "tests/hocbf/qp/test_speed_paths.py)")
_NP_BOOL_TO_FLOAT = ("a NumPy bool array (np.bool_ for 0-d inputs) divided by 1.0 is the same float64 array as one "
                     "multiplied by 1.0 (the twin of the torch backend's entries)")
_WORK_FLOOR = ("only raises the floor of the work-array sizes: the generated code reads and writes at most the sizes "
               "its _work function reports, so larger (zero-initialised, NULL-padded) buffers give the same outputs")
_BOOL_TO_FLOAT = "a bool tensor divided by 1.0 is the same float tensor as one multiplied by 1.0"
#: mutants that cannot change behaviour: (file, original line stripped, original text, mutated text) -> why
EQUIVALENT: dict[tuple[str, str, str, str], str] = {
    (_TB, "if len(items) == 1:", "1", "10"): "torch.stack of one tensor along -1 equals its unsqueeze(-1)",
    (_TB, "if len(items) == 1:", "1", "0"): "torch.stack of one tensor along -1 equals its unsqueeze(-1)",
    (_TB, "if len(items) == 1:", "1", "2"): "torch.stack of one tensor along -1 equals its unsqueeze(-1)",
    (_TB, '"lt": lambda a, b: (a < b) * 1.0, "le": lambda a, b: (a <= b) * 1.0,', "(a < b) * 1.0",
     "((a < b) / 1.0)"): _BOOL_TO_FLOAT,
    (_TB, '"lt": lambda a, b: (a < b) * 1.0, "le": lambda a, b: (a <= b) * 1.0,', "(a <= b) * 1.0",
     "((a <= b) / 1.0)"): _BOOL_TO_FLOAT,
    (_TB, '"eq": lambda a, b: (a == b) * 1.0, "ne": lambda a, b: (a != b) * 1.0,', "(a == b) * 1.0",
     "((a == b) / 1.0)"): _BOOL_TO_FLOAT,
    (_TB, '"eq": lambda a, b: (a == b) * 1.0, "ne": lambda a, b: (a != b) * 1.0,', "(a != b) * 1.0",
     "((a != b) / 1.0)"): _BOOL_TO_FLOAT,
    (_TB, '"logical_not": lambda a: (a == 0) * 1.0,', "(a == 0) * 1.0", "((a == 0) / 1.0)"): _BOOL_TO_FLOAT,
    (_TB, '"logical_and": lambda a, b: ((a != 0) & (b != 0)) * 1.0,', "((a != 0) & (b != 0)) * 1.0",
     "(((a != 0) & (b != 0)) / 1.0)"): _BOOL_TO_FLOAT,
    (_TB, '"logical_or": lambda a, b: ((a != 0) | (b != 0)) * 1.0,', "((a != 0) | (b != 0)) * 1.0",
     "(((a != 0) | (b != 0)) / 1.0)"): _BOOL_TO_FLOAT,
    ("hocbf/qp/exact.py", "elif k == 3 and q == 3:  # vertex of three planes", "k == 3 and q == 3",
     "(k == 3 or q == 3)"):
        "reached only with k >= 2, which needs q = 3 (q = 1 has k <= 1, q = 2 takes the planar path); k = 2 takes "
        "the branch above, so k = q = 3 here and both forms are true",
    ("hocbf/qp/exact.py", "chunk = max(64, _CHUNK_ELEMENTS // max(1, C * max(m, 1)))", "1", "10"):
        "only the chunk size changes; every instance is solved on its own, whatever chunk it falls in",
    ("hocbf/qp/planar.py", "if m < _COMPACT_MIN_ROWS or B < _COMPACT_MIN_BATCH or R.usable is not None:",
     "m < _COMPACT_MIN_ROWS", "(m <= _COMPACT_MIN_ROWS)"):
        "moves the switch between the full and the compact selection by one row; both choose the same candidate "
        "(tests/hocbf/qp/test_exact.py::test_two_control_fast_path_matches_the_full_enumeration)",
    ("hocbf/qp/solve.py",
     "if not (q == 2 or q > MAX_EXACT_CONTROLS) or B == 0 or G.dim() not in (2, 3) or h.dim() not in (1, 2):", "2",
     "0"): _DECLINE,
    ("hocbf/qp/solve.py",
     "if m == 0 or G.shape[0] not in (1, B) or G.shape[2] != q or h.shape[0] not in (1, B) or h.shape[1] != m:",
     "1", "10"): _DECLINE,
    ("hocbf/interval.py", "out_hi = np.where(wide | _may_contain(lo, hi, 0.5 * np.pi, _TWO_PI), 1.0, r[1])", "1.0",
     "2.0"): "the bound is clipped to [-1, 1] on the return line, so 2.0 becomes 1.0 again",
    ("hocbf/interval.py", "o_hi = np.sign(hi) * np.abs(hi) ** np.where(odd, n, 1.0)", "1.0", "0.0"):
        "the placeholder exponent of the entries that are not odd powers, whose values np.where(odd, ...) discards",
    ("hocbf/qp/kkt.py", "if regularize > 0:", "regularize > 0", "(regularize >= 0)"):
        "with regularize = 0 the branch solves K0 t = rhs and refines twice with that same matrix: the same t",
    ("hocbf/qp/kkt.py", "if lead == 1 and grad.shape[0] != 1:", "1", "0"):
        "torch autograd itself sums a gradient over a leading dimension its input was broadcast along (sum_to); "
        "tests/hocbf/qp/test_guards_kkt.py checks the sum",
    ("hocbf/qp/kkt.py", "for _ in range(2):", "2", "20"):
        "more rounds of iterative refinement of the same regularised solve: each round only shrinks the residual",
    ("hocbf/qp/kkt.py", "return None, None, None, None, None", "return None, None, None, None, None", "return None"):
        "unreachable: QPFunction keeps torch's default set_materialize_grads(True), so backward gets zeros, never "
        "None, for grad_u (its other outputs are marked non-differentiable)",
    ("hocbf/system.py", "if q == 1 and g.shape == (1, n) and n != 1:", "1", "0"):
        "as n != 0: it also transposes a (1, 1) g for n = 1, which changes nothing (the other two 1s are killed)",
    ("examples/vehicle/sim/metrics.py",
     "d_c = np.where(sc.present, disk_centre(np.nan_to_num(sc.obstacles[..., 1], nan=1.0)), np.nan)[:, None, :]",
     "1.0", "0.0"): "the filler of absent obstacles' NaN offsets; np.where(sc.present, ..., nan) discards it",
    ('hocbf/qp/exact.py', 'chunk = max(64, _CHUNK_ELEMENTS // max(1, C * max(m, 1)))', '1', '2'):
        'm >= 1 here (m = 0 returns earlier) and C >= m + 1 candidates, so C * max(m, 1) >= 2 and max(2, .) = max(1, '
        '.); the inner max(m, 2) only halves the chunk for m = 1: only the chunk size changes, and every instance is '
        "solved on its own whatever chunk it falls in (the '1' -> '10' entry's argument)",
    ('feasibility/bnb.py',
     'kcex = np.concatenate([np.where(in_right, -1, cex_), np.where(in_right, cex_, -1)])',
     '1',
     '2'):
        "-1 and -2 both mean 'no counterexample': every reader of a queued cell's counterexample index tests only its"
        ' sign (held = cex >= 0 in the loop, cex < 0 in _Queue._volume and in the drain on stopping); held cells are '
        'the only ones whose index is used',
    ('feasibility/claims.py', 'ci = np.where(np.isfinite(code), code, q + 1).astype(int)', '1', '10'):
        'q + 1 and q + 10 are both codes no witness uses (codes are -1 - i < 0, j < q, or q): for either, outside '
        'needs ci < 0, enters ci < q and strict ci == q, all false, and i and j are clipped into range before '
        'indexing, so an open (NaN) code fails the check the same way',
    ('feasibility/lp.py', 'step = max(1, _CHUNK // max(per_point, 1))', '1', '10'):
        'only the chunk size changes (per_point >= 1 here, as an empty subset list returned above): _enumerate solves'
        ' every instance on its own rows, so each instance gets the same t and v whatever chunk it falls in',
    ('feasibility/enclosure.py',
     "_EQUAL_DEPTH = 10**6                  # structural comparison depth of lifted operations' arguments "
     "(the whole graph)",
     '10',
     '100'):
        'casadi.is_equal(x, y, depth) recurses one level per unit of depth and stops at the leaves, so any depth at '
        "least the arguments' graph depth compares the whole graph: 10**6 and 100**6 differ only for arguments more "
        'than a million operations deep, where the recursion (one C++ frame per level) exhausts the stack before '
        'either limit is reached',
    ('feasibility/bnb.py', 'if shrink is None or focus <= 0:', 'focus <= 0', '(focus < 0)'):
        'differs only at focus == 0 with shrink factors given: then the levels are floor(0 * min(log2(max(f, 1)), '
        'MAX_SHRINK_LEVELS)) with f from nan_to_num (NaN and +inf become inf, so log2 is capped at MAX_SHRINK_LEVELS;'
        ' -inf becomes the most negative float, raised to 1 by np.maximum), a finite number in [0, 2] times 0: zeros,'
        ' as the early return gives',
    ('hocbf/_params.py',
     'return np.concatenate(parts, axis=-1) if parts else np.zeros(lead + (0,))',
     'lead + (0,)',
     '(lead - (0,))'):
        '_concatenate is called only when some parameter has a shape other than (), so names (and with them parts, '
        'one entry per name) is never empty: the else branch is never evaluated',
    ('hocbf/interval.py', 'out_lo = np.where(wide | _may_contain(lo, hi, np.pi, _TWO_PI), -1.0, r[0])', '1.0', '2.0'):
        'the lower bound of cos is clipped to [-1, 1] on the return line, so -2.0 becomes -1.0 again (the twin of the'
        ' listed sin entry)',
    ('hocbf/_compiled.py', 'for block in iter(lambda: fh.read(1 << 20), b""):', '1', '2'):
        'only the size of the blocks read changes (2 MiB instead of 1 MiB); sha256 of the concatenated blocks is the '
        'same digest whatever the block size',
    ('hocbf/_compiled.py', 'sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sizes)', '1', '10'):
        _WORK_FLOOR,
    ('hocbf/_compiled.py', 'sz_arg, sz_res, sz_iw, sz_w = (max(int(s.value), 1) for s in sizes)', '1', '2'):
        _WORK_FLOOR,
    ('perception/learned.py', 'def predict(self, images, batch_size: int = 256) -> np.ndarray:', '256', '2560'):
        'the default chunk size of predict only sets how many images go through the network per forward pass: in eval'
        ' mode (batch norm on its running statistics, dropout off) no operation mixes images, and the chunks are '
        'concatenated in order, so only peak memory changes and the estimates agree to rounding (the convolution '
        'kernels may block a larger batch differently)',
    ('examples/vehicle/model.py', 'row = footprint_barrier(system, 0, penalties=[1.0, 1.0])', '1.0', '2.0'):
        '_footprint_evaluator reads only row.value (the barrier b, independent of the class-K penalties) and '
        'row.theta (kappa, obs0_s, obs0_d: fixed penalties add no parameter); any positive fixed penalties give the '
        'same Function',
    ('hocbf/qp/_enumerate.py', '_BIG = 1e300', '1e300', '1e+301'):
        'best_d starts at _BIG only when found == 0, and it is read only in logic_or(found == 0, d < best_d * (1 - '
        'TIE_TOL)), which is true while found == 0 whatever best_d is; the first feasible candidate sets found = 1 '
        'and best_d = d, and best_d is no output: any finite starting value gives the same graph outputs',
    ('hocbf/qp/_general_c.py', 'return k * q + 3 * k * k + 6 * k + 3 * q + m', '3', '30'):
        'only the workspace of the backward kernel grows (30 k^2 instead of 3 k^2 doubles): hocbf_general_backward is'
        ' not told the size, carves its arrays from the start of work at fixed offsets (Ws, K0, K, C, rhs, t, ... in '
        'general_kernel.c) and never reads the tail; the buffer is new_empty and written before it is read',
    ('hocbf/backends/_pysource.py',
     '"lt": lambda a, b: np.less(a, b) * 1.0, "le": lambda a, b: np.less_equal(a, b) * 1.0,',
     'np.less(a, b) * 1.0',
     '(np.less(a, b) / 1.0)'):
        _NP_BOOL_TO_FLOAT,
    ('hocbf/backends/_pysource.py',
     '"eq": lambda a, b: np.equal(a, b) * 1.0, "ne": lambda a, b: np.not_equal(a, b) * 1.0,',
     'np.equal(a, b) * 1.0',
     '(np.equal(a, b) / 1.0)'):
        _NP_BOOL_TO_FLOAT,
    ('hocbf/backends/_pysource.py',
     '"logical_or": lambda a, b: np.logical_or(a, b) * 1.0,',
     'np.logical_or(a, b) * 1.0',
     '(np.logical_or(a, b) / 1.0)'):
        _NP_BOOL_TO_FLOAT,
    ('feasibility/smt.py',
     'term = "1.0" if p == 0 else "(* " + " ".join([a] * int(p)) + ")" if p > 1 else a',
     '1',
     '10'):
        'the rows Function is always an SX Function (CompiledRows.rows_function), and CasADi SX expands every integer'
        ' power of magnitude <= 100 into products of sq/mul when the expression is built (OP_CONSTPOW and OP_POW with'
        ' a constant integer exponent appear only for |p| >= 101, checked for p in 0..2000 on both operators); an '
        'integer p with 1 < p <= 10, the only values on which p > 1 and p > 10 differ, never reaches this line',
}


@dataclass(frozen=True)
class Mutant:
    """One change to one file: bytes ``[start, end)`` of the UTF-8 source replaced by ``replacement``.

    Attributes
    ----------
    file : str
        Path relative to the repository root.
    line : int
        1-based line of the change.
    kind : str
        The mutation operator, e.g. ``"compare"``, ``"constant"``, ``"c-text"``.
    start, end : int
        Byte offsets of the replaced text in the file.
    original, replacement : str
        The replaced text and the text put in its place.
    context : str
        The original source line, stripped.
    """

    file: str
    line: int
    kind: str
    start: int
    end: int
    original: str
    replacement: str
    context: str

    @classmethod
    def from_entry(cls, entry: dict) -> Mutant:
        """The mutant of a recorded run's entry (its other fields, outcome and the like, are dropped)."""
        return cls(**{k: entry[k] for k in cls.__dataclass_fields__})

    @property
    def key(self) -> str:
        """A stable name: file, line, byte offset, operator and the new text."""
        return f"{self.file}:{self.line}:{self.start}:{self.kind}:{self.replacement}"

    def apply(self, source: bytes) -> bytes:
        """The mutated file (``source`` is the unmutated file as bytes)."""
        return source[: self.start] + self.replacement.encode() + source[self.end:]

    def equivalent(self) -> str | None:
        """Why this mutant is equivalent (:data:`EQUIVALENT`), or None."""
        return EQUIVALENT.get((self.file, self.context, self.original, self.replacement))


_COMPARE_SWAPS = {ast.Lt: ast.LtE, ast.LtE: ast.Lt, ast.Gt: ast.GtE, ast.GtE: ast.Gt, ast.Eq: ast.NotEq,
                  ast.NotEq: ast.Eq, ast.Is: ast.IsNot, ast.IsNot: ast.Is, ast.In: ast.NotIn, ast.NotIn: ast.In}
_BINOP_SWAPS = {ast.Add: ast.Sub, ast.Sub: ast.Add, ast.Mult: ast.Div, ast.Div: ast.Mult}
_MINMAX = {"min": "max", "max": "min", "minimum": "maximum", "maximum": "minimum", "amin": "amax", "amax": "amin",
           "fmin": "fmax", "fmax": "fmin", "argmin": "argmax", "argmax": "argmin"}
_SKIP_KEYWORDS = {"stacklevel"}     # where a warning points: not behaviour a test can pin
#: axes, indices and shapes: a changed one breaks the shapes at once (a crash, not a question of the tests)
_SHAPE_KEYWORDS = {"dim", "axis", "dims", "keepdim", "keepdims", "start_dim", "end_dim", "ndmin", "shape"}
_SHAPE_CALLS = {"unsqueeze", "squeeze", "reshape", "view", "stack", "cat", "concatenate", "flatten", "expand",
                "transpose", "permute", "movedim", "swapaxes", "new_zeros", "new_ones", "new_full", "new_empty",
                "zeros", "ones", "empty", "full", "size", "split", "chunk", "narrow", "select", "diagonal",
                "diag_embed", "index_select", "gather", "repeat", "tile", "broadcast_to", "moveaxis", "expand_dims",
                "take_along_axis"}


def _is_text(node: ast.AST) -> bool:
    return isinstance(node, ast.JoinedStr) or (isinstance(node, ast.Constant) and isinstance(node.value, (str, bytes)))


def _skipped_subtrees(tree: ast.Module) -> set[int]:
    """ids of nodes whose subtrees get no mutants: annotations, ``__all__``, f-strings, ``stacklevel``, axes,
    indices and shapes (:data:`_SHAPE_KEYWORDS`, :data:`_SHAPE_CALLS`, subscripts), ``if TYPE_CHECKING`` blocks and
    tables of messages."""
    skip = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            skip.update(id(a.annotation) for a in (*node.args.args, *node.args.kwonlyargs, *node.args.posonlyargs,
                                                   node.args.vararg, node.args.kwarg) if a and a.annotation)
            if node.returns is not None:
                skip.add(id(node.returns))
        elif isinstance(node, ast.AnnAssign):
            skip.add(id(node.annotation))
        elif isinstance(node, ast.JoinedStr):
            skip.add(id(node))
        elif isinstance(node, ast.keyword) and node.arg in _SKIP_KEYWORDS | _SHAPE_KEYWORDS:
            skip.add(id(node.value))
        elif isinstance(node, ast.Subscript):
            parts = node.slice.elts if isinstance(node.slice, ast.Tuple) else [node.slice]
            for part in parts:
                bounds = [part.lower, part.upper, part.step] if isinstance(part, ast.Slice) else [part]
                skip.update(id(b) for b in bounds if b is not None and _is_number(b))
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) and node.func.attr in _SHAPE_CALLS:
            skip.update(id(a) for a in node.args if _is_number(a))
        elif isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skip.add(id(node))
        elif isinstance(node, (ast.Assign, ast.AnnAssign)):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if any(isinstance(t, ast.Name) and (t.id in ("__all__", "MESSAGES") or t.id.isupper()) and
                   isinstance(node.value, (ast.Dict, ast.List, ast.Tuple)) and
                   all(_is_text(v) or isinstance(v, (ast.Tuple, ast.BinOp)) for v in _values(node.value))
                   for t in targets):
                skip.add(id(node))
    return skip


def _is_number(node: ast.AST) -> bool:
    """A number literal, possibly negated (``-1``)."""
    if isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.USub):
        node = node.operand
    return isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and not isinstance(node.value, bool)


def _values(node: ast.AST) -> list[ast.AST]:
    return list(node.values) if isinstance(node, ast.Dict) else list(node.elts)


def _walk(tree: ast.Module):
    """Every node outside the skipped subtrees."""
    skip = _skipped_subtrees(tree)
    stack = [tree]
    while stack:
        node = stack.pop()
        if id(node) in skip:
            continue
        yield node
        stack.extend(reversed(list(ast.iter_child_nodes(node))))


def _offsets(source: bytes) -> list[int]:
    starts, pos = [0], 0
    for line in source.splitlines(keepends=True):
        pos += len(line)
        starts.append(pos)
    return starts


def _swapped(node: ast.AST, **changes) -> str:
    """``ast.unparse`` of a shallow copy of ``node`` with ``changes``, in parentheses."""
    copy = type(node)(**{f: getattr(node, f) for f in node._fields})
    for field, value in changes.items():
        setattr(copy, field, value)
    return f"({ast.unparse(copy)})"


def _changes(node: ast.AST, source: bytes, starts: list[int]):
    """``(kind, start, end, replacement)`` for every mutant of ``node`` (byte offsets)."""

    def span(n):
        return starts[n.lineno - 1] + n.col_offset, starts[n.end_lineno - 1] + n.end_col_offset

    if isinstance(node, ast.Compare):
        for i, op in enumerate(node.ops):
            if type(op) in _COMPARE_SWAPS:
                ops = list(node.ops)
                ops[i] = _COMPARE_SWAPS[type(op)]()
                yield ("compare", *span(node), _swapped(node, ops=ops))
    elif isinstance(node, ast.BoolOp):
        yield ("boolop", *span(node), _swapped(node, op=ast.Or() if isinstance(node.op, ast.And) else ast.And()))
    elif isinstance(node, ast.UnaryOp) and isinstance(node.op, ast.Not):
        a, b = span(node.operand)
        yield ("not", *span(node), "(" + source[a:b].decode() + ")")
    elif isinstance(node, ast.BinOp) and type(node.op) in _BINOP_SWAPS:
        if not (_is_text(node.left) or _is_text(node.right)):
            yield ("binop", *span(node), _swapped(node, op=_BINOP_SWAPS[type(node.op)]()))
    elif isinstance(node, ast.Constant) and isinstance(node.value, bool):
        yield ("bool", *span(node), str(not node.value))
    elif isinstance(node, ast.Constant) and isinstance(node.value, (int, float)) and node.value != 0:
        c = node.value
        yield ("constant", *span(node), repr(type(c)(c * 10)))
        yield ("constant", *span(node), repr(type(c)(0)))
        if c == 1:
            yield ("constant", *span(node), repr(type(c)(2)))
    elif isinstance(node, ast.Return) and node.value is not None and not (
            isinstance(node.value, ast.Constant) and node.value.value is None):
        yield ("return", *span(node), "return None")
    elif isinstance(node, ast.If) and node.body and isinstance(node.body[0], ast.Raise):
        yield ("guard", *span(node.test), "False")
    elif isinstance(node, ast.Call):
        f = node.func
        if isinstance(f, ast.Name) and f.id in ("min", "max"):
            yield ("minmax", *span(f), _MINMAX[f.id])
        elif isinstance(f, ast.Attribute) and f.attr in _MINMAX:
            a, b = span(f)
            yield ("minmax", b - len(f.attr), b, _MINMAX[f.attr])


def python_mutants(path: str, root: Path) -> list[Mutant]:
    """Every mutant of the Python file ``root / path`` that still compiles, in source order, without duplicates.

    Parameters
    ----------
    path : str
        File relative to ``root``.
    root : Path
        The tree to read it from.

    Returns
    -------
    list of Mutant
    """
    source = (root / path).read_bytes()
    tree = ast.parse(source)
    starts = _offsets(source)
    lines = source.decode().splitlines()
    out, seen = [], set()
    for node in _walk(tree):
        for kind, a, b, new in _changes(node, source, starts):
            mutated = source[:a] + new.encode() + source[b:]
            if mutated in seen or mutated == source:
                continue
            try:
                compile(mutated, path, "exec", dont_inherit=True)
            except SyntaxError:
                continue
            seen.add(mutated)
            line = source[:a].count(b"\n") + 1
            out.append(Mutant(path, line, kind, a, b, source[a:b].decode(), new, lines[line - 1].strip()))
    return sorted(out, key=lambda m: (m.start, m.kind, m.replacement))


def c_mutants(root: Path) -> list[Mutant]:
    """The mutants of :data:`C_MUTANTS` located in ``root``; a text that is not found exactly once raises."""
    out = []
    for path, text, new, _ in C_MUTANTS:
        source = (root / path).read_bytes()
        if source.count(text.encode()) != 1:
            raise ValueError(f"C mutant text {text!r} occurs {source.count(text.encode())} times in {path}, not once:"
                             " update C_MUTANTS to the kernel's current source")
        a = source.index(text.encode())
        line = source[:a].count(b"\n") + 1
        out.append(Mutant(path, line, "c-text", a, a + len(text), text, new,
                          source.decode().splitlines()[line - 1].strip()))
    return out


def sample(mutants: list[Mutant], n: int, seed: int, module: str) -> list[Mutant]:
    """At most ``n`` of ``mutants``, drawn with ``random.Random(f"{seed}:{module}")``, in source order."""
    chosen = random.Random(f"{seed}:{module}").sample(mutants, min(n, len(mutants)))
    return sorted(chosen, key=lambda m: (m.file, m.start, m.kind, m.replacement))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of ``k`` successes in ``n`` trials (95 % for ``z = 1.96``); ``(0, 1)`` if n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


# ---------------------------------------------------------------------------------------------------- the runner

def _child(tree: Path, tests: list[str], log: Path, trace: tuple[set[str], Path] | None) -> None:
    """In the forked child: run pytest on ``tests`` in ``tree`` and exit with its status (never returns)."""
    code = 70
    try:
        os.setpgid(0, 0)
        fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.dup2(fd, 1), os.dup2(fd, 2)
        os.chdir(tree)
        for name in [m for m in sys.modules if m.split(".")[0] in OWN_PACKAGES]:
            del sys.modules[name]
        sys.path[:] = [str(tree)] + [p for p in sys.path if p not in ("", str(REPO))]
        import importlib.util

        origin = importlib.util.find_spec("hocbf").origin
        if not origin.startswith(str(tree) + os.sep):
            raise RuntimeError(f"hocbf resolves to {origin}, not to the copy {tree}")
        import hypothesis
        import pytest

        hypothesis.settings.register_profile("mutation", derandomize=True, database=None)
        hypothesis.settings.load_profile("mutation")
        hits: set[tuple[str, int]] = set()
        if trace is not None:
            _start_trace(trace[0], hits)
        code = int(pytest.main(["-x", "-q", "-p", "no:cacheprovider", *tests]))
        if trace is not None:
            sys.settrace(None)
            trace[1].write_text(json.dumps(sorted(hits)))
        sys.stdout.flush(), sys.stderr.flush()
    except BaseException as exc:  # noqa: BLE001 -- the child reports every failure through its exit status
        print(f"mutation child failed: {exc!r}", file=sys.stderr, flush=True)
    os._exit(code)


def _start_trace(files: set[str], hits: set[tuple[str, int]]) -> None:
    import threading

    def local(frame, event, arg):
        if event == "line":
            hits.add((frame.f_code.co_filename, frame.f_lineno))
        return local

    def call(frame, event, arg):
        if frame.f_code.co_filename in files:
            hits.add((frame.f_code.co_filename, frame.f_lineno))
            return local
        return None

    threading.settrace(call)
    sys.settrace(call)


def _run(tree: Path, tests: list[str], log: Path, timeout: float,
         trace: tuple[set[str], Path] | None = None) -> tuple[str, float]:
    """Fork a child that runs ``tests``; ``("passed" | "failed" | "timeout", seconds)``."""
    t0 = time.monotonic()
    pid = os.fork()
    if pid == 0:
        _child(tree, tests, log, trace)
    while True:
        done, status = os.waitpid(pid, os.WNOHANG)
        if done:
            code = os.waitstatus_to_exitcode(status)
            return ("passed" if code == 0 else "failed"), time.monotonic() - t0
        if time.monotonic() - t0 > timeout:
            for target in (-pid, pid):
                try:
                    os.kill(target, signal.SIGKILL)
                except ProcessLookupError:
                    pass
            os.waitpid(pid, 0)
            return "timeout", time.monotonic() - t0
        time.sleep(0.05)


def _run_mutant(tree: Path, m: Mutant, source: bytes, tests: list[str], log: Path,
                timeout: float) -> tuple[str, float, str]:
    """``tests`` on ``tree`` with ``m`` applied to ``source`` (its file, restored afterwards, also when the run is
    stopped with SIGTERM): ``("killed" | "survived" | "timeout", seconds, the killing test or "")``."""
    (tree / m.file).write_bytes(m.apply(source))
    try:
        outcome, seconds = _run(tree, tests, log, timeout)
    finally:
        (tree / m.file).write_bytes(source)
    verdict = {"failed": "killed", "passed": "survived", "timeout": "timeout"}[outcome]
    return verdict, seconds, _killer(log) if outcome == "failed" else ""


def _stop_on_term() -> None:
    """SIGTERM raises SystemExit in the parent, so that a stopped run restores the mutated file (``finally``)."""
    signal.signal(signal.SIGTERM, lambda signum, frame: sys.exit(128 + signum))


def _killer(log: Path) -> str:
    """The first failing or erroring test named in a pytest log, else the last line of the log."""
    text = log.read_text(errors="replace") if log.exists() else ""
    found = re.search(r"^(?:FAILED|ERROR) (\S+)", text, re.M)
    if found:
        return found.group(1)
    tail = [t for t in text.strip().splitlines() if t.strip()]
    return tail[-1][:160] if tail else ""


def _checked(tree: Path) -> Path:
    """``tree`` resolved, refused when it is (inside) a git checkout: mutants are written into it."""
    tree = tree.resolve()
    if tree == REPO or REPO in tree.parents or (tree / ".git").exists():
        raise SystemExit(f"--tree {tree} is (inside) a git checkout: mutants are written into the tree, so give a "
                         "copy outside it (made with git archive when the folder does not exist)")
    return tree


def _make_tree(tree: Path, rev: str = "HEAD") -> str:
    """Copy the committed code (``git archive rev``) to ``tree`` unless it exists; returns the commit it holds."""
    stamp = tree / ".mutation-commit"
    if tree.exists():
        return stamp.read_text().strip() if stamp.exists() else "unknown"
    commit = subprocess.run(["git", "-C", str(REPO), "rev-parse", rev], capture_output=True, text=True,
                            check=True).stdout.strip()
    tree.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(REPO), "archive", commit], capture_output=True, check=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    stamp.write_text(commit + "\n")
    return commit


def _warm() -> None:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import importlib

    for name in WARM_IMPORTS:
        try:
            importlib.import_module(name)
        except ImportError:
            pass
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _module_mutants(name: str, tree: Path) -> list[Mutant]:
    files, _ = MODULES[name]
    if all(f.endswith(".c") for f in files):
        return c_mutants(tree)
    return [m for f in files for m in python_mutants(f, tree)]


def run(args) -> int:
    """The ``run`` command: sample, run and record every module's mutants in ``args.json`` (written as it goes)."""
    tree = _checked(args.tree)
    _stop_on_term()
    commit = _make_tree(tree)
    cache = Path(args.cache).resolve()
    cache.mkdir(mode=0o700, parents=True, exist_ok=True)
    os.environ["HOCBF_CACHE_DIR"] = str(cache)
    logs = args.json.with_suffix(".logs")
    logs.mkdir(parents=True, exist_ok=True)
    previous = _load(args.rerun) if args.rerun else None
    data = json.loads(args.json.read_text()) if args.json.exists() and args.resume else {}
    load_before = os.getloadavg()
    data.update({"seed": args.seed, "per_module": args.per_module, "commit": commit, "tree": str(tree),
                 "rerun_of": [str(p) for p in args.rerun] if args.rerun else None, "load_average_start": load_before,
                 "started": data.get("started") or time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())})
    data.setdefault("modules", {})
    _warm()
    names = args.modules or list(MODULES)
    for name in names:
        files, tests = MODULES[name]
        tests = [t for t in tests if (tree / t).exists()]
        record = data["modules"].setdefault(name, {"files": list(files), "tests": tests, "mutants": {}})
        record["tests"] = tests
        if previous is not None and name not in previous["modules"]:
            continue
        old = (previous or {}).get("modules", {}).get(name, {}).get("mutants", {})
        if previous is not None:     # the very mutants of the earlier run, whatever its sample size
            mutants = [Mutant.from_entry(m) for m in old.values()]
            record["population"] = previous["modules"][name].get("population")
        else:
            population = _module_mutants(name, tree)
            mutants = sample(population, args.per_module, args.seed, name)
            record["population"] = len(population)
        record.setdefault("sample_size", len(mutants))
        todo = [m for m in mutants if m.key not in record["mutants"]]
        if previous is not None:
            for m in todo:
                if m.key in old and old[m.key]["outcome"] in ("killed", "timeout"):
                    record["mutants"][m.key] = {**old[m.key], "carried": True}
            todo = [m for m in todo if m.key not in record["mutants"]]
        if not todo:
            continue
        sources = {f: (tree / f).read_bytes() for f in files}
        trace_out = logs / f"{name.replace('/', '_')}.lines.json"
        status, seconds = _run(tree, tests, logs / f"{name.replace('/', '_')}.baseline.log", args.max_baseline,
                               trace=({str(tree / f) for f in files if f.endswith(".py")}, trace_out))
        record["baseline"] = {"status": status, "seconds": round(seconds, 1)}
        print(f"{name}: baseline {status} in {seconds:.1f} s, {len(todo)} mutants to run", flush=True)
        if status != "passed":
            continue
        hit = {(f, n) for f, n in map(tuple, json.loads(trace_out.read_text()))} if trace_out.exists() else set()
        timeout = args.timeout_factor * seconds + 15.0
        for i, m in enumerate(todo):
            entry = {**asdict(m), "equivalent": m.equivalent()}
            ran = m.file.endswith(".c") or any((str(tree / m.file), n) in hit
                                               for n in range(m.line, m.line + m.original.count("\n") + 1))
            if not ran:
                entry.update(outcome="not executed", seconds=0.0, killer="")
            else:
                outcome, seconds, killer = _run_mutant(tree, m, sources[m.file], tests,
                                                       logs / f"{name.replace('/', '_')}.{i}.log", timeout)
                entry.update(outcome=outcome, seconds=round(seconds, 1), killer=killer)
            record["mutants"][m.key] = entry
            print(f"  {entry['outcome']:>12} {m.file}:{m.line} {m.original[:50]!r} -> {m.replacement[:50]!r}",
                  flush=True)
            args.json.write_text(json.dumps(data, indent=1))
        args.json.write_text(json.dumps(data, indent=1))
    data["finished"] = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    data["load_average_end"] = os.getloadavg()
    args.json.write_text(json.dumps(data, indent=1))
    return 0


def try_tests(args) -> int:
    """The ``try`` command: which survivors of earlier runs do the given tests kill? Records nothing.

    The copy holds the code of the earlier runs' commit and the working tree's ``tests/`` (so that tests being
    written are tried against the very mutants that survived); each survivor of ``--modules`` is applied in turn
    and only ``--tests`` run.
    """
    previous = _load(args.json)
    tree = _checked(args.tree)
    _stop_on_term()
    commit = _make_tree(tree, previous["commit"])
    if commit != previous["commit"]:
        raise SystemExit(f"--tree {tree} holds {commit}, the runs mutated {previous['commit']}: give a new folder")
    shutil.rmtree(tree / "tests")
    shutil.copytree(REPO / "tests", tree / "tests", ignore=shutil.ignore_patterns("__pycache__"))
    os.environ["HOCBF_CACHE_DIR"] = str(Path(args.cache).resolve())
    _warm()
    status, _ = _run(tree, args.tests, tree / ".try.log", args.timeout)
    if status != "passed":     # else every mutant would read "killed"
        raise SystemExit(f"the tests do not pass on the unmutated copy ({status}): see {tree / '.try.log'}")
    for name in args.modules or list(previous["modules"]):
        for entry in previous["modules"].get(name, {}).get("mutants", {}).values():
            m = Mutant.from_entry(entry)
            if entry["outcome"] not in ("survived", "not executed") or m.equivalent():
                continue
            verdict, seconds, killer = _run_mutant(tree, m, (tree / m.file).read_bytes(), args.tests,
                                                   tree / ".try.log", args.timeout)
            print(f"{verdict:>9} {seconds:6.1f} s {m.file}:{m.line} {m.original[:60]!r} -> {m.replacement[:60]!r} "
                  f"{killer}", flush=True)
    return 0


# ---------------------------------------------------------------------------------------------------- the report

def _load(paths: list[Path], base: dict | None = None) -> dict:
    """The runs in ``paths`` as one, mutant by mutant: a later file's outcome of a mutant replaces an earlier one's
    (workers on disjoint modules, re-runs of survivors), and ``base`` (an earlier merge) is the starting point."""
    runs = [json.loads(Path(p).read_text()) for p in paths]
    merged = dict(runs[0], modules={})
    for run_ in ([base] if base else []) + runs:
        for name, record in run_["modules"].items():
            into = merged["modules"].setdefault(name, {**record, "mutants": {}})
            into["mutants"].update(record["mutants"])
            into["population"] = into.get("population") or record.get("population")
    merged["finished"] = max((r.get("finished") or "") for r in runs) or None
    return merged


def _score(mutants: dict) -> dict:
    live = [m for m in mutants.values() if not m.get("equivalent")]
    killed = sum(m["outcome"] in ("killed", "timeout") for m in live)
    lo, hi = wilson(killed, len(live))
    return {"n": len(mutants), "equivalent": len(mutants) - len(live), "killed": killed,
            "timeout": sum(m["outcome"] == "timeout" for m in live), "survived": len(live) - killed,
            "not_executed": sum(m["outcome"] == "not executed" for m in live),
            "score": killed / len(live) if live else float("nan"), "lo": lo, "hi": hi}


def _rounded(load) -> list | None:
    return None if load is None else [round(v, 1) for v in load]


def _cell(text: str) -> str:
    text = " ".join(text.split())
    return "`" + (text if len(text) <= 70 else text[:67] + "...").replace("`", "'").replace("|", "\\|") + "`"


def report(args) -> int:
    """The ``report`` command: the results file from a ``run`` (and its ``--rerun`` after new tests)."""
    from hocbf._provenance import command_line, markdown_lines, run_info

    before = _load(args.before)
    after = _load(args.after) if args.after else None
    final = _load(args.after, base=before) if args.after else before
    for data in filter(None, (before, after, final)):   # equivalence is judged now, with the table as it stands
        for record in data["modules"].values():
            for m in record["mutants"].values():      # a killed mutant is not equivalent, whatever its key
                m["equivalent"] = None if m["outcome"] in ("killed", "timeout") else EQUIVALENT.get(
                    (m["file"], m["context"], m["original"], m["replacement"]))
    info = run_info(command_line("python -m benchmarks.mutation", sys.argv[1:]),
                    packages=("numpy", "torch", "casadi", "pytest", "hypothesis"))
    lines = ["# Mutation score", "",
             "Produced by `benchmarks/mutation.py` (its docstring says how mutants are made and run). A mutant is "
             "*killed* when the module's own tests fail on it (a timeout counts as killed and is counted apart); the "
             "score is killed / (sampled - equivalent), with a 95 % Wilson interval. A mutant on a line the tests "
             "never execute in-process is a survivor without a run (`not executed`). A module marked *partial* ran "
             "out of time: its mutants are the first of its sample in source order, not a random subset.", "",
             *markdown_lines(info),
             f"- mutated code: git {before['commit']} (a `git archive` copy in `{before['tree']}`); seed "
             f"{before['seed']} (`random.Random(f\"{{seed}}:{{module}}\")`), the sample size of each module in the "
             "table",
             f"- before: `run` started {before['started']}, finished {before.get('finished')}, load average "
             f"{_rounded(before.get('load_average_start'))} at the start"]
    if after:
        lines.append(f"- after: the same sample re-run with the new `test_guards_*` tests copied into that tree "
                     f"(survivors only), started {after['started']}, finished {after.get('finished')}, load average "
                     f"{_rounded(after.get('load_average_start'))} at the start")
    lines += ["", "## Score per module", "",
              "| module | population | sampled | equivalent | before: killed (timeouts) | before: score [95 % CI] |"
              + (" after: killed (timeouts) | after: score [95 % CI] |" if after else ""),
              "|---|---|---|---|---|---|" + ("---|---|" if after else "")]
    for name, record in before["modules"].items():
        b = _score(record["mutants"])
        size = record.get("sample_size") or b["n"]
        drawn = f"{b['n']}" if b["n"] >= size else f"{b['n']} of {size} (partial)"
        row = (f"| {name} | {record.get('population', '')} | {drawn} | {b['equivalent']} | {b['killed']} "
               f"({b['timeout']}) | {b['score']:.0%} [{b['lo']:.0%}, {b['hi']:.0%}] |")
        if after and name in after["modules"]:
            a = _score(final["modules"][name]["mutants"])
            row += f" {a['killed']} ({a['timeout']}) | {a['score']:.0%} [{a['lo']:.0%}, {a['hi']:.0%}] |"
        elif after:
            row += " not re-run | |"
        lines.append(row)
    for name in (n for n in MODULES if n not in before["modules"]):
        lines.append(f"| {name} | | 0 | | not measured (out of time) | |" + (" | |" if after else ""))
    total = {k: sum(_score(r["mutants"])[k] for r in final["modules"].values()) for k in ("n", "equivalent", "killed")}
    lines += ["", f"Overall ({'after' if after else 'before'}): {total['killed']} of "
              f"{total['n'] - total['equivalent']} non-equivalent mutants killed.", "",
              f"## Surviving mutants ({'after' if after else 'before'} the new tests)", "",
              "| module | file:line | outcome | original | mutated |", "|---|---|---|---|---|"]
    for name, record in final["modules"].items():
        for m in sorted(record["mutants"].values(), key=lambda m: (m["file"], m["line"])):
            if m["outcome"] in ("survived", "not executed") and not m["equivalent"]:
                lines.append(f"| {name} | {m['file']}:{m['line']} | {m['outcome']} | {_cell(m['original'])} | "
                             f"{_cell(m['replacement'])} |")
    lines += ["", "## Equivalent mutants", "", "| file:line | original | mutated | why it is equivalent |",
              "|---|---|---|---|"]
    for record in final["modules"].values():
        for m in sorted(record["mutants"].values(), key=lambda m: (m["file"], m["line"])):
            if m["equivalent"]:
                lines.append(f"| {m['file']}:{m['line']} | {_cell(m['original'])} | {_cell(m['replacement'])} | "
                             f"{m['equivalent']} |")
    if after:
        lines += ["", "## Killed by the new tests", "", "| file:line | original | mutated | killed by |",
                  "|---|---|---|---|"]
        for record in after["modules"].values():
            for m in sorted(record["mutants"].values(), key=lambda m: (m["file"], m["line"])):
                if not m.get("carried") and m["outcome"] in ("killed", "timeout"):
                    lines.append(f"| {m['file']}:{m['line']} | {_cell(m['original'])} | {_cell(m['replacement'])} | "
                                 f"`{m['killer'] or m['outcome']}` |")
    if args.notes:
        lines += ["", "## Notes on this run", "", Path(args.notes).read_text().strip()]
    args.out.write_text("\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


def main(argv=None) -> int:
    """Command line: ``run`` (mutants into a JSON file), ``report`` (the results file), ``try`` (tests on survivors)."""
    parser = argparse.ArgumentParser(prog="python -m benchmarks.mutation", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="sample and run the mutants")
    r.add_argument("--tree", type=Path, default=Path("/tmp/mut/tree"), help="the copy to mutate (made if absent)")
    r.add_argument("--json", type=Path, default=Path("/tmp/mut/before.json"), help="results, written as it goes")
    r.add_argument("--cache", default="/tmp/mut/cache", help="HOCBF_CACHE_DIR of the children")
    r.add_argument("--seed", type=int, default=SEED)
    r.add_argument("--per-module", type=int, default=PER_MODULE)
    r.add_argument("--modules", nargs="*", choices=list(MODULES), help="default: all of MODULES")
    r.add_argument("--timeout-factor", type=float, default=2.0, help="timeout = factor x traced baseline + 15 s")
    r.add_argument("--max-baseline", type=float, default=900.0, help="timeout of the traced baseline run, s")
    r.add_argument("--rerun", type=Path, nargs="+", help="earlier runs' JSON files: re-run only their survivors")
    r.add_argument("--resume", action="store_true", help="keep the mutants already in --json")
    p = sub.add_parser("report", help="write the results file")
    p.add_argument("--before", type=Path, nargs="+", default=[Path("/tmp/mut/before.json")])
    p.add_argument("--after", type=Path, nargs="+")
    p.add_argument("--out", type=Path, default=OUT)
    p.add_argument("--notes", type=Path, help="markdown appended as the run's notes (how the workers were split)")
    t = sub.add_parser("try", help="apply each survivor of earlier runs and run only the given tests")
    t.add_argument("--json", type=Path, nargs="+", required=True, help="the earlier runs (one commit)")
    t.add_argument("--tree", type=Path, required=True, help="a folder of your own (made if absent)")
    t.add_argument("--tests", nargs="+", required=True, help="test files or node ids, relative to the root")
    t.add_argument("--modules", nargs="*", choices=list(MODULES), help="default: every module of the runs")
    t.add_argument("--cache", default="/tmp/mut/cache-try", help="HOCBF_CACHE_DIR of the children")
    t.add_argument("--timeout", type=float, default=300.0, help="per mutant, s")
    args = parser.parse_args(argv)
    return {"run": run, "report": report, "try": try_tests}[args.command](args)


if __name__ == "__main__":
    sys.exit(main())
