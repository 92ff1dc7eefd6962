"""``benchmarks.certify.unknown_diagnosis``: why a certificate's unknown leaves are unknown, against closed forms."""

import numpy as np
import pytest

import feasibility as fz
from benchmarks.certify import planted_suite, unknown_diagnosis


@pytest.fixture(scope="module")
def bound_candidates():
    """The planted double integrators whose bound is too tight for the row (or not): closed-form truth."""
    return [c for c in planted_suite(seed=0) if c.family == "bound too tight for the row"]


def _diagnose(cand):
    """A budget of one cell: the four initial cells stay unknown, never assessed."""
    box = fz.ControlBox(*cand.box)
    cert = fz.certify(cand.constraints, cand.region, box=box, max_cells=1)
    assert cert.unknown == 1.0
    return cert, unknown_diagnosis(cert, cand.constraints, box, leaves=50, samples=64, seed=1)


def test_valid_candidates_are_unknown_only_for_the_budget(bound_candidates):
    """Where the claim holds everywhere (and the row is linear in the state), an assessment certifies every leaf
    the budget left unknown: the diagnosis says the budget, nothing else, left them unknown."""
    for cand in [c for c in bound_candidates if c.valid][:3]:
        _, diag = _diagnose(cand)
        assert diag["budget"] == 1.0 and diag["leaves"] == 4
        assert diag["refutable"] == 0.0 and diag["fixed_control"] == 0.0


def test_invalid_candidates_show_refutable_leaves(bound_candidates):
    """Where the bound is too tight on a sizeable part (>= 2 %) of the unknown leaves by the closed form, they hold
    infeasible safe samples, and the worst row's normalised bound is negative."""
    seen = 0
    for cand in [c for c in bound_candidates if not c.valid]:
        cert, diag = _diagnose(cand)
        lo, hi = cert.leaf_boxes()
        z = lo[cert.verdict == 2][:, None] + (hi - lo)[cert.verdict == 2][:, None] * np.random.default_rng(0).random(
            (int((cert.verdict == 2).sum()), 256, lo.shape[1]))
        if np.mean(~cand.truth(z.reshape(-1, lo.shape[1]))) < 0.02:
            continue                                     # too small a violation for 64 samples per leaf to meet
        seen += 1
        assert diag["refutable"] > 0.0
        assert diag["shortfall"][0] < 0.0
    assert seen >= 3
