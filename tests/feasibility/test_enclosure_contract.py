"""Enclosure contract: natural, centred and intersected enclosures contain the values at >= 10^5 random points and at
every box corner, for every CasADi operation the builders emit, and for the builders' own Functions."""

import itertools

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility._rows import CompiledRows
from feasibility.enclosure import Enclosure
from hocbf import HOCBF, ConstraintSet
from hocbf.backends import evaluator
from hocbf.interval import IntervalFunction
from hocbf.models import BICYCLE_U_MAX, BICYCLE_U_MIN, hocbf_acc, unicycle_system
from tests._systems import driving_rows

X = ca.SX.sym("x", 2)
x0, x1 = X[0], X[1]
#: one expression per operation, exercising it over boxes that straddle its zeros, kinks and branches
OPERATIONS = {
    "OP_ADD": x0 + x1, "OP_SUB": x0 - x1, "OP_MUL": x0 * x1, "OP_DIV": x0 / (1.5 + ca.cos(x1)),
    "OP_NEG": -x0 * x1, "OP_TWICE": 2 * x0 * x1, "OP_SQ": x0**2 - x1, "OP_SQRT": ca.sqrt(x0**2 + x1**2 + 0.1),
    "OP_EXP": ca.exp(x0 - x1), "OP_LOG": ca.log(x0**2 + 0.5), "OP_LOG1P": ca.log1p(ca.exp(-2 * ca.fabs(x0))),
    "OP_EXPM1": ca.expm1(x0 * x1), "OP_SIN": ca.sin(3 * x0 + x1), "OP_COS": ca.cos(x0 * x1),
    "OP_TAN": ca.tan(0.4 * x0), "OP_ATAN": ca.atan(x0 * x1), "OP_ASIN": ca.asin(0.3 * x0), "OP_ACOS": ca.acos(0.3 * x1),
    "OP_TANH": ca.tanh(x0 - 2 * x1), "OP_SINH": ca.sinh(x0), "OP_COSH": ca.cosh(x1),
    "OP_ASINH": ca.asinh(x0 * x1), "OP_FABS": ca.fabs(x0 - x1) * x1,
    "OP_SIGN": ca.sign(x0) * (1 - ca.exp(-ca.fabs(x0))), "OP_INV": 1 / (2.5 + ca.sin(x0)),
    "OP_CONSTPOW": ca.constpow(x0, 3) - ca.constpow(ca.fabs(x1), 2.5), "OP_POW": (x0**2 + 1) ** (0.5 * ca.cos(x1)),
    "OP_FMIN": ca.fmin(x0, x1 * x1), "OP_FMAX": ca.fmax(x0, -x1), "OP_IF_ELSE_ZERO": ca.if_else(x0 > x1, x0, x1**2),
    "OP_LT": (x0 < x1) * x1, "OP_LE": (x0 <= x1) + x0, "OP_EQ": (x0 == 0.5) * x1, "OP_NE": (x0 != x1) * x0,
    "OP_NOT": ca.logic_not(x0 > 0) * x1, "OP_AND": ca.logic_and(x0 > 0, x1 > 0) * x0,
    "OP_OR": ca.logic_or(x0 > 0, x1 > 0) * x1, "OP_ATAN2": ca.atan2(x1, x0 + 3.0), "OP_HYPOT": ca.hypot(x0, x1),
    "OP_FLOOR": ca.floor(x0) * x1, "OP_CEIL": ca.ceil(x1) + x0, "OP_ACOSH": ca.acosh(x0**2 + 1.5),
    "OP_ATANH": ca.atanh(0.3 * ca.tanh(x1)),
}


def _unicycle_disk() -> ConstraintSet:
    """The robot study's row: a disk HOCBF on the unicycle with dCBF penalties."""
    uni = unicycle_system()
    px, py = uni.state("px"), uni.state("py")
    return ConstraintSet([HOCBF(uni, (px - 4.5) ** 2 + (py - 3.8) ** 2 - 1.5**2, penalties=None, name="obstacle")])


def _emitted_operations() -> set[str]:
    """The operations of the rows (and their lifted Jacobians) the case studies build: the ACC, a unicycle's disk and
    the vehicle's obstacle and lanes, each enlarged by feasibility CBFs."""
    acc = hocbf_acc()
    sets = [
        fz.enlarge(acc.constraints, ([acc.u_min], [acc.u_max]), max_depth=2, stop_when_conflict_free=False,
                   region=fz.Region({"p": 0.0, "v": (0.0, 30.0), "z": (0.0, 150.0)}), n_samples=500).constraints,
        fz.enlarge(_unicycle_disk(), ([-3.0, -2.0], [3.0, 2.0]), max_depth=1, method="lse",
                   lse_tolerance=0.1).constraints,
        fz.enlarge(driving_rows(), (BICYCLE_U_MIN, BICYCLE_U_MAX), rows=["obs0"], max_depth=1, method="lse",
                   lse_tolerance=1.0).constraints,
    ]
    ops: set[str] = set()
    for cs in sets:
        ops |= Enclosure(CompiledRows(cs).rows_function).operations
    return ops - {"OP_CONST", "OP_ASSIGN"}


def test_every_operation_the_builders_emit_has_a_contract():
    missing = _emitted_operations() - set(OPERATIONS)
    assert not missing, f"operations emitted by the builders without an enclosure contract: {sorted(missing)}"


def _contains(vals, lo, hi):
    return ~np.isfinite(vals) | (np.isnan(lo) & np.isnan(hi)) | ((vals >= lo) & (vals <= hi))


@pytest.mark.parametrize("name", sorted(OPERATIONS))
def test_enclosures_contain_the_values_at_random_points_and_corners(name):
    """1000 boxes x 100 random points plus the 4 corners of each box; natural, centred and intersected forms."""
    fn = ca.Function(name, [X], [OPERATIONS[name]])
    enc = Enclosure(fn)
    assert name in IntervalFunction(fn).operations
    rng = np.random.default_rng(17)
    centre = rng.uniform(-2.5, 2.5, (1000, 2))
    width = rng.uniform(0.0, 1.5, (1000, 2)) * rng.choice([0.0, 0.05, 1.0], (1000, 2), p=[0.05, 0.25, 0.7])
    lo, hi = centre - width, centre + width
    nat, = enc.natural(lo, hi)
    cen, = enc.centred(lo, hi)
    both, = enc.bounds(lo, hi)
    mapped = fn.map(1000)
    corners = [np.where(np.array(bits), hi, lo) for bits in itertools.product([False, True], repeat=2)]
    points = [lo + (hi - lo) * rng.random(lo.shape) for _ in range(100)] + corners
    for z in points:
        vals = np.asarray(mapped(z.T)).T
        for form, (e_lo, e_hi) in (("natural", nat), ("centred", cen), ("both", both)):
            ok = _contains(vals, e_lo, e_hi)
            assert ok.all(), (name, form, z[~ok.ravel()][:2], e_lo[~ok][:2], e_hi[~ok][:2], vals[~ok][:2])


def test_the_vehicle_rows_are_enclosed_over_random_boxes():
    """The deployed vehicle rows (lse feasibility CBF: sign, fabs, log1p, exp, trig): 2000 boxes x 50 points plus
    the box corners of 40 boxes (2^8 each), every output, natural and centred forms, over the states a closed loop
    visits (``s - s_c`` in [-20, 40] m, ``|d| <= 2`` m, ``|mu| <= 0.5`` rad, ``v`` in [0, 15] m/s, ``|delta| <= 0.75``
    rad) beside a disk pushed out to ``d_c`` in [6, 6.5] m, dCBF penalties in [0.2, 4]."""
    cs = driving_rows()
    deployed = fz.enlarge(cs, (BICYCLE_U_MIN, BICYCLE_U_MAX), rows=["obs0"], max_depth=1, method="lse",
                          lse_tolerance=1.0)
    rows = CompiledRows(deployed.constraints)
    states = {"s": (-20.0, 40.0), "d": (-2.0, 2.0), "mu": (-0.5, 0.5), "v": (0.0, 15.0), "delta": (-0.75, 0.75)}
    params = {"obs0_s": 0.0, "obs0_d": (6.0, 6.5), "kappa": 0.0, "obs0_p1": (0.2, 4.0), "obs0_p2": (0.2, 4.0)}
    visited = fz.Region(states, params)
    region = visited.resolve(deployed.constraints.system.state_names, deployed.constraints.param_names)
    enc = Enclosure(rows.rows_function, columns=region.varying)
    assert enc.n_lifted > 0                                      # the lse form's sign() is lifted
    rng = np.random.default_rng(3)
    span = region.hi - region.lo
    centre = region.lo + span * rng.random((2000, span.size))
    width = span * rng.uniform(0.0, 0.08, (2000, span.size))
    lo, hi = np.maximum(centre - width, region.lo), np.minimum(centre + width, region.hi)
    nat, trace = enc.natural(lo, hi, trace=True)
    cen = enc.centred(lo, hi, trace)
    ev = evaluator(rows.rows_function, "numpy")
    names = rows.rows_function.name_out()
    for _ in range(50):
        z = lo + (hi - lo) * rng.random(lo.shape)
        with np.errstate(all="ignore"):
            out = ev(z)
        for k, key in enumerate(names):
            vals = np.asarray(out[key]).reshape(z.shape[0], -1)
            for form in (nat, cen):
                assert _contains(vals, form[k][0], form[k][1]).all(), key
    var = region.varying
    for b in range(40):
        bits = np.array(list(itertools.product([False, True], repeat=var.size)))
        z = np.tile(lo[b], (bits.shape[0], 1))
        z[:, var] = np.where(bits, hi[b, var], lo[b, var])
        with np.errstate(all="ignore"):
            out = ev(z)
        for k, key in enumerate(names):
            vals = np.asarray(out[key]).reshape(z.shape[0], -1)
            for form in (nat, cen):
                assert _contains(vals, form[k][0][b], form[k][1][b]).all(), key


def test_centred_form_is_tighter_on_small_boxes_and_lifting_keeps_it_sound():
    """The centred form's over-estimation shrinks quadratically with the box, the natural form's linearly; through
    a sign switch (sign(x) (1 - exp(-|x|)), continuous) the lifted form stays sound and nearly as tight."""
    fn = ca.Function("f", [X], [ca.sin(x0) * ca.cos(x1) * x0 - x1 * x0])
    enc = Enclosure(fn)
    excess = {}
    for h in (1e-2, 1e-3):
        lo, hi = np.array([[0.3 - h, 0.4 - h]]), np.array([[0.3 + h, 0.4 + h]])
        grid = np.stack(np.meshgrid(np.linspace(0.3 - h, 0.3 + h, 201), np.linspace(0.4 - h, 0.4 + h, 201)), -1)
        vals = np.asarray(fn.map(201 * 201)(grid.reshape(-1, 2).T)).ravel()
        true = vals.max() - vals.min()
        (n_lo, n_hi), = enc.natural(lo, hi)
        (c_lo, c_hi), = enc.centred(lo, hi)
        excess[h] = ((n_hi - n_lo)[0, 0] - true, (c_hi - c_lo)[0, 0] - true)
    assert excess[1e-2][0] / excess[1e-3][0] == pytest.approx(10.0, rel=0.2)         # natural: linear
    assert excess[1e-2][1] / excess[1e-3][1] > 50.0                                  # centred: quadratic
    assert excess[1e-3][1] < excess[1e-3][0] / 20.0
    g = ca.Function("g", [X], [ca.sign(x0) * (1 - ca.exp(-ca.fabs(x0))) + x1])
    enc = Enclosure(g)
    lo, hi = np.array([[-0.01, 0.0]]), np.array([[0.01, 0.0]])
    (c_lo, c_hi), = enc.centred(lo, hi)
    assert c_lo[0, 0] <= -(1 - np.exp(-0.01)) and c_hi[0, 0] >= 1 - np.exp(-0.01)
    assert c_hi[0, 0] - c_lo[0, 0] < 0.05


def test_discontinuous_functions_are_enclosed_across_their_jumps():
    """floor and a step (if_else) jump inside the boxes: the lifted centred form must still contain both sides."""
    h = ca.Function("h", [X], [ca.floor(x0) + ca.if_else(x1 > 0, 5.0, -5.0)])
    enc = Enclosure(h)
    lo, hi = np.array([[0.9, -0.1]]), np.array([[1.1, 0.1]])
    (lo_c, hi_c), = enc.centred(lo, hi)
    assert lo_c[0, 0] <= -5.0 and hi_c[0, 0] >= 6.0
    nat = IntervalFunction(h, domain="strict")
    (n_lo, n_hi), = nat([lo], [hi])
    assert n_lo[0, 0] <= -5.0 and n_hi[0, 0] >= 6.0


def test_enclosure_arguments_are_checked():
    with pytest.raises(TypeError, match="one dense vector input z"):
        Enclosure(ca.Function("two", [x0, x1], [x0 * x1]))
    with pytest.raises(ValueError, match=r"columns must be distinct indices in \[0, 2\)"):
        Enclosure(ca.Function("f", [X], [x0]), columns=[0, 0])
    enc = Enclosure(ca.Function("f", [X], [x0 * x1]), columns=[0])
    with pytest.raises(ValueError, match=r"coordinates \[1\] of z are not in columns"):
        enc.centred(np.zeros((1, 2)), np.ones((1, 2)))
    with pytest.raises(ValueError, match=r"lo and hi must both have shape \(B, 2\)"):
        enc.natural(np.zeros((1, 3)), np.ones((1, 3)))


def test_the_lifted_function_restricted_to_some_entries_gives_those_entries_bit_for_bit():
    """A selection runs fewer instructions (only what the chosen outputs need) and returns exactly the full
    evaluation's values of those entries, at points and over boxes, branches lifted included."""
    z = ca.SX.sym("z", 3)
    shared = ca.sin(z[0]) * ca.fabs(z[1] - 0.2)
    fn = ca.Function("f", [z], [ca.vertcat(shared + z[2], ca.exp(z[1]) * shared, z[0] ** 2),
                                ca.vertcat(ca.fmax(z[0], z[2]) * shared, ca.atan(z[1]))])
    enc = Enclosure(fn)
    rng = np.random.default_rng(1)
    lo = rng.uniform(-1, 1, (500, 3))
    hi = lo + rng.uniform(0, 0.5, (500, 3))
    ex = enc.expansion(lo, hi)
    trace = enc.natural(lo, hi, trace=True)[1]
    entries = ([0, 2], [1])
    part = enc._lifted_part(entries).function
    assert part.n_instructions() < enc._lifted.function.n_instructions()
    m = enc.centre(lo, hi)
    for full, some in ((enc.lifted_point(m, ex.sigma), enc.lifted_point(m, ex.sigma, entries)),
                       (enc.lifted_natural(lo, hi, trace[1]), enc.lifted_natural(lo, hi, trace[1], entries))):
        for out, sel, got in zip(full, entries, some):
            for end in (0, 1):
                np.testing.assert_array_equal(got[end], out[end][:, sel])
    assert [o[0].shape[1] for o in enc.lifted_point(m, ex.sigma, ([], [0, 1]))] == [0, 2]
