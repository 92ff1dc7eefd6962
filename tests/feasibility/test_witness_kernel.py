"""The compiled vertex enumeration of feasibility.lp against its NumPy twin: the same optimum, maximiser and active
set bit for bit (degenerate, tied, NaN and infinite instances included), the slack margins it feeds against HiGHS,
and the fallbacks (switched off, sizes it lacks, no compiler)."""

import numpy as np
import pytest
from scipy.optimize import linprog

from feasibility import _witness_c, lp
from hocbf.errors import CompileError, CompileWarning


@pytest.fixture(autouse=True)
def fresh_kernel():
    _witness_c._functions.cache_clear()
    yield
    _witness_c._functions.cache_clear()


def lps(d, m, n=4000, seed=0):
    """Random LPs ``max t s.t. G v <= h`` with duplicated rows (singular vertices), zero rows, exact ties, NaN and
    infinite entries."""
    rng = np.random.default_rng(seed)
    G, h = rng.normal(size=(n, m, d)), rng.normal(size=(n, m))
    G[:, :, -1] = np.abs(G[:, :, -1])
    G[::7, 1], h[::7, 1] = G[::7, 0], h[::7, 0]             # a duplicated constraint: every vertex on it is singular
    G[::11, 2] = 0.0
    G[::5] = np.round(G[::5] * 2) / 2                         # small integers: exactly tied vertices
    h[::5] = np.round(h[::5] * 2) / 2
    G[::13, 0, 0] = np.nan
    h[::17, 1] = np.inf
    G[::19, 2, 1] = -np.inf
    return G, h


@pytest.mark.parametrize("d, m", [(2, 3), (2, 6), (3, 5), (3, 8), (3, 12)])
def test_the_kernel_enumerates_as_numpy_does(d, m):
    if not _witness_c.available():
        pytest.skip("no C compiler")
    G, h = lps(d, m)
    subsets = lp._subsets(m, d)
    with np.errstate(all="ignore"):
        t, v, best = lp._enumerate_numpy(G, h, subsets)
    kt, kv, kbest = _witness_c.enumerate_vertices(G, h, subsets)
    np.testing.assert_array_equal(kt, t)
    np.testing.assert_array_equal(kv, v)
    np.testing.assert_array_equal(kbest, best)
    assert 0.5 < np.isfinite(t).mean() < 1                    # both feasible and infeasible instances


def test_slack_margins_from_the_kernel_match_highs():
    if not _witness_c.available():
        pytest.skip("no C compiler")
    rng = np.random.default_rng(4)
    A, c = rng.normal(size=(300, 4, 2)), rng.normal(size=(300, 4))
    u_min, u_max = np.array([-7.0, -1.0]), np.array([7.0, 1.0])
    t, u = lp.slack_margin(A, c, u_min, u_max)
    for i in range(0, 300, 10):                  # max s s.t. s <= a_k u + c_k, u in the box
        res = linprog([0, 0, -1], A_ub=np.c_[-A[i], np.ones(4)], b_ub=c[i],
                      bounds=[(u_min[0], u_max[0]), (u_min[1], u_max[1]), (None, None)], method="highs")
        assert t[i] == pytest.approx(res.x[2], abs=1e-9)
        assert np.min(A[i] @ u[i] + c[i]) == pytest.approx(t[i], abs=1e-9)


def test_the_kernel_can_be_switched_off(monkeypatch):
    G, h = lps(3, 6, n=50)
    monkeypatch.setenv("HOCBF_WITNESS_KERNEL", "numpy")
    assert not _witness_c.available()
    assert _witness_c.enumerate_vertices(G, h, lp._subsets(6, 3)) is None
    with np.errstate(all="ignore"):
        t, _ = lp.max_t_lp(G, h)                               # the NumPy enumeration answers
    monkeypatch.delenv("HOCBF_WITNESS_KERNEL")
    _witness_c._functions.cache_clear()
    if _witness_c.available():
        np.testing.assert_array_equal(lp.max_t_lp(G, h)[0], t)


def test_sizes_the_kernel_lacks_use_numpy():
    G, h = lps(4, 6, n=20)                                     # three controls: d = 4
    assert _witness_c.enumerate_vertices(G, h, lp._subsets(6, 4)) is None
    G, h = lps(3, 65, n=2)
    assert _witness_c.enumerate_vertices(G, h, lp._subsets(65, 3)[:10]) is None


def test_active_sets_outside_the_constraints_are_refused():
    if not _witness_c.available():
        pytest.skip("no C compiler")
    G, h = lps(3, 5, n=3)
    with pytest.raises(IndexError, match=r"constraints 0\.\.4; got indices 0\.\.5"):
        _witness_c.enumerate_vertices(G, h, np.array([[0, 1, 5]]))


def test_a_failing_compiler_warns_once_and_numpy_answers(monkeypatch):
    import hocbf._compiled as compiled

    def refuse(*args, **kwargs):
        raise CompileError("no compiler here")

    monkeypatch.setattr(compiled, "load_library", refuse)
    monkeypatch.setattr(compiled, "_WARNED", set())
    G, h = lps(2, 5, n=40)
    with pytest.warns(CompileWarning, match="the compiled witness search.*its NumPy twin"):
        assert _witness_c.enumerate_vertices(G, h, lp._subsets(5, 2)) is None
    with np.errstate(all="ignore"):
        t, v = lp.max_t_lp(G, h)
    assert t.shape == (40,) and np.isfinite(t).any()


def _twins(monkeypatch, run):
    """``run()`` with the compiled kernels, then with their NumPy twins."""
    from hocbf import _interval_c

    if not (_witness_c.available() and _interval_c.available()):
        pytest.skip("no C compiler")
    compiled = run()
    monkeypatch.setenv("HOCBF_WITNESS_KERNEL", "numpy")
    monkeypatch.setenv("HOCBF_INTERVAL_KERNEL", "numpy")
    _witness_c._functions.cache_clear()
    _interval_c._functions.cache_clear()
    try:
        return compiled, run()
    finally:
        monkeypatch.undo()
        _interval_c._functions.cache_clear()


def _vehicle():
    """The bicycle's obstacle disk (dCBF penalties) and lane rows with the obstacle's feasibility CBF, over an
    operating region of the vehicle study (obstacle 6-6.5 m to the side, penalties 0.2-4), and the control box."""
    import feasibility as fz
    from hocbf import models
    from tests._systems import driving_rows

    box = (models.BICYCLE_U_MIN, models.BICYCLE_U_MAX)
    rows = fz.enlarge(driving_rows(), box, rows=["obs0"], max_depth=1, method="lse", lse_tolerance=1.0).constraints
    region = fz.Region({"s": (-31.5, 46.5), "d": (-2.0, 1.3), "mu": (-0.33, 0.27), "v": (0.54, 7.04),
                        "delta": (-0.34, 0.46)},
                       {"kappa": 0.0, "obs0_s": 0.0, "obs0_d": (6.0, 6.5), "obs0_p1": (0.2, 4.0),
                        "obs0_p2": (0.2, 4.0)})
    return rows, region, fz.ControlBox(*box)


def _vehicle_cells(n, fractions, seed):
    """The vehicle's rows, box and resolved region, and ``n`` random sub-cells (lower corners, widths) whose sides
    are the given fractions of the region's."""
    rows, region, box = _vehicle()
    resolved = region.resolve(rows.system.state_names, rows.param_names)
    lo, hi = resolved.lo, resolved.hi
    rng = np.random.default_rng(seed)
    width = (hi - lo) * rng.choice(fractions, size=(n, lo.size))
    return rows, box, resolved, lo + rng.random((n, lo.size)) * (hi - lo - width), width


def test_a_certificate_does_not_depend_on_which_twin_ran(monkeypatch):
    """The vehicle certified with the compiled kernels and with their NumPy twins under one cell budget: the same
    leaves, verdicts, witnesses and counterexamples."""
    import feasibility as fz

    rows, region, box = _vehicle()

    def run():
        cert = fz.certify(rows, region, box=box, max_cells=4000, batch=1024, focus=2.0, time_limit=120.0)
        return cert.tree, cert.verdict, *cert.witness, np.array([c.point for c in cert.counterexamples])

    compiled, twins = _twins(monkeypatch, run)
    assert compiled[1].size > 2000 and compiled[2].size > 30 and compiled[5].shape[0] > 10
    for a, b in zip(compiled, twins):
        np.testing.assert_array_equal(a, b)


def test_an_assessment_does_not_depend_on_which_twin_ran(monkeypatch):
    """Random sub-cells of the vehicle's region: the same verdicts, witnesses (controls, affine laws, S-procedure
    multipliers), split scores and diagnostics with the kernels and with their twins."""
    from feasibility.claims import build_claim

    rows, box, resolved, cell_lo, width = _vehicle_cells(3000, [1 / 8, 1 / 16, 1 / 32], seed=8)
    lo, hi = resolved.lo, resolved.hi

    def run():                          # a fresh claim: its evaluators pick the kernels (or not) when built
        claim = build_claim("feasible", rows, box, resolved.names, lo, hi, {"scope": "safe"})
        return claim.assess(cell_lo, cell_lo + width)

    compiled, twins = _twins(monkeypatch, run)
    q = 2
    assert compiled.certified.mean() > 0.1 and np.any(compiled.data[compiled.certified, q:] != 0)
    for field in ("certified", "kind", "index", "data", "score"):
        np.testing.assert_array_equal(getattr(compiled, field), getattr(twins, field), err_msg=field)
    for key in ("u0", "bounds", "shrink"):
        np.testing.assert_array_equal(compiled.aux[key], twins.aux[key], err_msg=key)


def test_shapes_the_kernels_cannot_read_are_refused():
    """Arrays the C loops would read past are refused with the shapes named, never passed on."""
    if not _witness_c.available():
        pytest.skip("no C compiler")
    G, h = lps(3, 5, n=4)
    with pytest.raises(ValueError, match=r"active sets must be an array \(C, 3\).*got shape \(3,\)"):
        _witness_c.enumerate_vertices(G, h, np.array([0, 1, 2]))
    t, _, _ = _witness_c.enumerate_vertices(G, h[:1], lp._subsets(5, 3))      # one h for every instance
    with np.errstate(all="ignore"):
        np.testing.assert_array_equal(t, lp._enumerate_numpy(G, np.broadcast_to(h[:1], h.shape), lp._subsets(5, 3))[0])
    g = np.zeros((2, 3, 4))
    with pytest.raises(ValueError, match="multipliers need"):
        _witness_c.multipliers(g, np.zeros((2, 5, 4)), np.zeros((2, 3)), np.zeros((2, 3)), np.zeros((2, 5)))


def test_a_cell_is_assessed_alike_in_any_batch():
    """Fixed controls and affine laws in one batch: each cell's bounds and verdict are those of its own slice (a
    fixed control multiplies as numbers, a law as intervals, decided per cell), so neither the worker count nor
    replay's batching can change a marginal cell."""
    from feasibility.claims import build_claim

    rows, box, resolved, cell_lo, width = _vehicle_cells(2000, [1 / 16, 1 / 32, 1 / 64], seed=11)
    lo, hi = resolved.lo, resolved.hi
    claim = build_claim("feasible", rows, box, resolved.names, lo, hi, {"scope": "safe"})
    whole = claim.assess(cell_lo, cell_lo + width)
    q, k = 2, claim.k
    laws = np.flatnonzero(whole.certified & np.any(whole.data[:, q:q + q * k] != 0, axis=1))
    assert laws.size > 3 and np.sum(whole.certified) - laws.size > 100        # both kinds of witness in the batch
    for part in (np.arange(0, 1000), np.arange(1000, 2000)):
        alone = claim.assess(cell_lo[part], cell_lo[part] + width[part])
        for field in ("certified", "data"):
            np.testing.assert_array_equal(getattr(alone, field), getattr(whole, field)[part], err_msg=field)
        np.testing.assert_array_equal(alone.aux["bounds"], whole.aux["bounds"][part])
    # replay's batches mix the kinds too: a fixed control's bounds are the same beside laws as alone
    cert = np.flatnonzero(whole.certified & (whole.kind == 2))
    fixed = cert[~np.isin(cert, laws)]

    def bounds(cells):
        E = claim._add_jacobian(claim._enclose(cell_lo[cells], cell_lo[cells] + width[cells]))
        return claim._bounds(E, *claim._witness(whole.data[cells]), faces=True)[0]

    np.testing.assert_array_equal(bounds(np.r_[fixed, laws])[:fixed.size], bounds(fixed))
    assert claim.recheck(cell_lo[cert], cell_lo[cert] + width[cert], whole.kind[cert], whole.index[cert],
                         whole.data[cert]).all()
