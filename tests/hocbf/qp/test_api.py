"""The public surface of hocbf.qp: shapes, broadcasting, NumPy front end, infeasibility modes, every error."""

from __future__ import annotations

import re

import numpy as np
import pytest
import torch

import hocbf.qp as qp
from hocbf.errors import InfeasibleQPError, NonFiniteInputError, NotPositiveDefiniteError, ShapeError, SolverError
from hocbf.qp import QPResult, Status, solve_qp, solve_qp_numpy
from hocbf.qp._validate import MESSAGES
from tests.hocbf.qp._reference import clarabel_qp


@pytest.fixture(autouse=True)
def _float64_default():
    """This module's tests run with float64 as torch's default dtype (see tests/conftest.py)."""
    torch.set_default_dtype(torch.float64)
    yield

H2 = torch.eye(2, dtype=torch.float64)
F2 = torch.tensor([-1.0, -1.0], dtype=torch.float64)
G2 = torch.tensor([[1.0, 1.0]], dtype=torch.float64)
h2 = torch.tensor([1.0], dtype=torch.float64)


def test_public_names():
    assert set(qp.__all__) == {"solve_qp", "solve_qp_numpy", "QPResult", "NumpyQPResult", "Status", "METHODS",
                               "INFEASIBLE_MODES", "RELAX_PENALTIES", "RELAX_SIDES", "MAX_RELAX_PARTITIONS",
                               "MAX_EXACT_CONTROLS", "n_candidates"}
    for name in qp.__all__:
        assert getattr(qp, name) is not None


def test_unbatched_call_returns_unbatched_result():
    res = solve_qp(H2, F2, G2, h2)
    assert isinstance(res, QPResult)
    assert res.u.shape == (2,) and res.status.shape == () and res.active.shape == (1,)
    assert res.multipliers.shape == (1,) and res.bound_multipliers.shape == (2,) and res.slack.shape == (1,)
    assert torch.allclose(res.u, torch.tensor([0.5, 0.5]))
    assert int(res.status) == Status.OPTIMAL and bool(res.active[0]) and float(res.multipliers[0]) == pytest.approx(0.5)


@pytest.mark.parametrize("batched", ["H", "F", "G", "h", "lo", "hi"])
def test_any_batched_input_sets_the_batch(batched):
    args = {"H": H2, "F": F2, "G": G2, "h": h2, "lo": torch.tensor([-1.0, -1.0]), "hi": torch.tensor([0.4, 2.0])}
    args[batched] = args[batched].unsqueeze(0).expand(3, *args[batched].shape)
    res = solve_qp(args["H"], args["F"], args["G"], args["h"], lo=args["lo"], hi=args["hi"])
    assert res.u.shape == (3, 2)
    assert torch.allclose(res.u, torch.tensor([0.4, 0.6]).expand(3, 2))
    assert torch.allclose(res.bound_multipliers, torch.tensor([0.2, 0.0]).expand(3, 2))  # hi[0] active


def test_no_rows_and_scalar_bounds():
    res = solve_qp(None, torch.tensor([[2.0, -3.0], [0.1, 0.2]]), lo=-1.0, hi=1.0)
    assert torch.allclose(res.u, torch.tensor([[-1.0, 1.0], [-0.1, -0.2]]))
    assert res.active.shape == (2, 0)
    assert torch.allclose(res.bound_multipliers, torch.tensor([[-1.0, 2.0], [0.0, 0.0]]))


def test_infinite_h_marks_absent_rows_and_infinite_bounds_are_unbounded():
    G = torch.tensor([[1.0, 0.0], [0.0, 1.0]])
    h = torch.tensor([float("inf"), 0.2])
    res = solve_qp(H2, F2, G, h, lo=torch.tensor([-float("inf"), -1.0]), hi=torch.tensor([float("inf"), 5.0]))
    assert torch.allclose(res.u, torch.tensor([1.0, 0.2]))
    assert res.active.tolist() == [False, True]


def test_zero_rows():
    G = torch.tensor([[0.0, 0.0], [1.0, 0.0]])
    ok = solve_qp(H2, F2, G, torch.tensor([0.0, 0.5]))
    assert torch.allclose(ok.u, torch.tensor([0.5, 1.0]))
    bad = solve_qp(H2, F2, G, torch.tensor([-1.0, 0.5]), infeasible="flag")
    assert int(bad.status) == Status.INFEASIBLE


def test_integer_and_numpy_inputs_follow_the_tensor_dtype():
    res = solve_qp(np.eye(2), F2.float(), [[1, 1]], [1])
    assert res.u.dtype == torch.float32


def test_numpy_front_end():
    res = solve_qp_numpy(np.eye(2), [-1.0, -1.0], [[1.0, 1.0]], [1.0])
    assert isinstance(res.u, np.ndarray) and np.allclose(res.u, [0.5, 0.5])
    assert res.optimal
    batch = solve_qp_numpy(np.eye(2), np.array([[-1.0, -1.0], [0.0, 0.0]]), [[1.0, 1.0]], [1.0], lo=[-2, -2])
    assert batch.u.shape == (2, 2) and batch.optimal.all()
    with pytest.raises(TypeError, match="solve_dtype"):
        solve_qp_numpy(np.eye(2), [0.0, 0.0], solve_dtype=torch.float32)


def test_raise_mode_names_the_infeasible_instances():
    h = torch.tensor([[1.0, 1.0], [-1.0, -1.0], [1.0, 1.0], [-1.0, -1.0]])
    G = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
    expected = MESSAGES["infeasible"].format(count=2, batch=4, which="[1, 3]")
    with pytest.raises(InfeasibleQPError, match=re.escape(expected)):
        solve_qp(H2, F2, G, h)
    assert issubclass(InfeasibleQPError, RuntimeError)


def test_flag_and_relax_modes_return_the_documented_relaxation():
    """Both modes return, for infeasible instances, the solution of the elastic QP solved by Clarabel."""
    H = torch.tensor([[2.0, 0.3], [0.3, 1.0]])
    F = torch.tensor([0.5, -1.0])
    G = torch.tensor([[1.0, 0.0], [-1.0, 0.2], [0.3, 1.0]])
    h = torch.tensor([-1.0, -1.0, 0.4])
    lo, hi = torch.tensor([-2.0, -2.0]), torch.tensor([2.0, 2.0])
    weight = 7.0
    flag = solve_qp(H, F, G, h, lo=lo, hi=hi, infeasible="flag", relax_weight=weight)
    relax = solve_qp(H, F, G, h, lo=lo, hi=hi, infeasible="relax", relax_weight=weight)
    assert int(flag.status) == Status.INFEASIBLE and int(relax.status) == Status.RELAXED
    assert torch.equal(flag.u, relax.u)
    # reference: variables (u, s), cost 1/2 u'Hu + F'u + weight/2 |s|^2, rows G u - s <= h, box on u only
    m = 3
    Ha = np.block([[H.numpy(), np.zeros((2, m))], [np.zeros((m, 2)), weight * np.eye(m)]])
    Fa = np.concatenate([F.numpy(), np.zeros(m)])
    Ga = np.hstack([G.numpy(), -np.eye(m)])
    lo_a = np.concatenate([lo.numpy(), -np.inf * np.ones(m)])
    hi_a = np.concatenate([hi.numpy(), np.inf * np.ones(m)])
    ref, status = clarabel_qp(Ha, Fa, Ga, h.numpy(), lo=lo_a, hi=hi_a)
    assert status == "Solved"
    assert np.abs(relax.u.numpy() - ref[:2]).max() < 1e-8
    assert np.abs(relax.slack.numpy() - np.maximum(0.0, G.numpy() @ ref[:2] - h.numpy())).max() < 1e-8


def test_inaccurate_instances_raise_in_raise_mode():
    rng = np.random.default_rng(0)
    H = torch.eye(6)
    F = torch.tensor(rng.standard_normal(6))
    G = torch.tensor(rng.standard_normal((20, 6)))
    h = torch.tensor(rng.standard_normal(20)).abs() + 0.1
    with pytest.raises(SolverError, match="stopped without a verified optimum"):
        solve_qp(H, F, G, h, method="general", max_iter=1)
    res = solve_qp(H, F, G, h, method="general", max_iter=1, infeasible="flag")
    assert int(res.status) == Status.INACCURATE and torch.isfinite(res.u).all()


NAN = float("nan")
INF = float("inf")

BAD_ARGS = [
    # (kwargs overriding a valid call, exception, message)
    (dict(F=torch.zeros(2, 2, 2)), ShapeError, MESSAGES["f_shape"].format(shape=(2, 2, 2))),
    (dict(F=torch.zeros(0)), ShapeError, MESSAGES["f_shape"].format(shape=(0,))),
    (dict(H=torch.eye(3)), ShapeError, MESSAGES["h_matrix"].format(q=2, shape=(3, 3))),
    (dict(G=None), ShapeError, MESSAGES["g_pair"].format(g="None", h="given")),
    (dict(G=torch.zeros(1, 3)), ShapeError, MESSAGES["g_shape"].format(q=2, shape=(1, 3))),
    (dict(h=torch.zeros(2)), ShapeError, MESSAGES["h_shape"].format(m=1, shape=(2,))),
    (dict(lo=torch.zeros(3)), ShapeError, MESSAGES["bound_shape"].format(name="lo", q=2, shape=(3,))),
    (dict(F=torch.zeros(3, 2), h=torch.zeros(2, 1)), ShapeError, MESSAGES["batch"].format(name="h", got=2, batch=3)),
    (dict(F=torch.tensor([NAN, 0.0])), NonFiniteInputError, MESSAGES["nan"].format(name="F")),
    (dict(H=torch.tensor([[1.0, INF], [0.0, 1.0]])), NonFiniteInputError, MESSAGES["inf"].format(name="H")),
    (dict(G=torch.tensor([[NAN, 1.0]])), NonFiniteInputError, MESSAGES["nan"].format(name="G")),
    (dict(h=torch.tensor([-INF])), NonFiniteInputError,
     MESSAGES["sign_inf"].format(name="h", sign="-", hint="use +inf for an absent row")),
    (dict(lo=torch.tensor([INF, 0.0])), NonFiniteInputError,
     MESSAGES["sign_inf"].format(name="lo", sign="+", hint="use -inf for no lower bound")),
    (dict(hi=torch.tensor([-INF, 0.0])), NonFiniteInputError,
     MESSAGES["sign_inf"].format(name="hi", sign="-", hint="use +inf for no upper bound")),
    (dict(lo=torch.tensor([0.0, 1.0]), hi=torch.tensor([0.0, 0.5])), ValueError,
     MESSAGES["bounds_order"].format(batch=0, index=1, lo=1.0, hi=0.5)),
    (dict(H=torch.tensor([[1.0, 0.0], [0.0, -1.0]])), NotPositiveDefiniteError, MESSAGES["not_pd"].format(which="[0]")),
    (dict(H=torch.zeros(2, 2)), NotPositiveDefiniteError, MESSAGES["not_pd"].format(which="[0]")),
    (dict(method="fast"), ValueError, MESSAGES["method"].format(got="fast")),
    (dict(infeasible="ignore"), ValueError, MESSAGES["infeasible_mode"].format(got="ignore")),
    (dict(relax_weight=-1.0), ValueError, MESSAGES["relax_weight"].format(got=-1.0)),
    (dict(tol=2.0), ValueError, MESSAGES["tol"].format(got=2.0)),
    (dict(G=torch.zeros(1, 2, dtype=torch.complex128)), TypeError,
     MESSAGES["not_float"].format(name="G", dtype=torch.complex128)),
    (dict(h=object()), TypeError, MESSAGES["not_tensor"].format(name="h", type="object")),
]


@pytest.mark.parametrize("override,exc,message", BAD_ARGS, ids=[m for _, _, m in BAD_ARGS])
def test_every_error_names_the_argument(override, exc, message):
    kwargs = dict(H=H2, F=F2, G=G2, h=h2, lo=None, hi=None)
    kwargs.update(override)
    args = [kwargs.pop(k) for k in ("H", "F", "G", "h")]
    with pytest.raises(exc, match=re.escape(message)):
        solve_qp(*args, **kwargs)


def test_exact_method_refuses_more_than_three_controls():
    with pytest.raises(ValueError, match=re.escape(MESSAGES["exact_q"].format(max=3, q=4))):
        solve_qp(torch.eye(4), torch.zeros(4), method="exact")


def test_not_pd_message_lists_the_instances():
    H = torch.eye(2).repeat(4, 1, 1)
    H[2, 1, 1] = -1.0
    with pytest.raises(ValueError, match=re.escape(MESSAGES["not_pd"].format(which="[2]"))):
        solve_qp(H, torch.zeros(4, 2))


def test_result_helpers():
    G = torch.tensor([[1.0, 0.0], [-1.0, 0.0]])
    res = solve_qp(H2, torch.zeros(3, 2), G, torch.tensor([[1.0, 1.0], [-1.0, -1.0], [2.0, 0.0]]), infeasible="flag")
    assert res.optimal.tolist() == [True, False, True]
    assert res.count(Status.INFEASIBLE) == 1
    assert Status(int(res.status[1])) is Status.INFEASIBLE


STATUS_TABLE = [(Status.OPTIMAL, 0, "optimal"), (Status.INFEASIBLE, 1, "infeasible"), (Status.RELAXED, 2, "relaxed"),
                (Status.INACCURATE, 3, "inaccurate"), (Status.NONFINITE, 4, "nonfinite")]


@pytest.mark.parametrize("member, code, name", STATUS_TABLE, ids=[n for _, _, n in STATUS_TABLE])
def test_status_maps_codes_and_names_both_ways(member, code, name):
    """One type for the torch codes and the filter's names: each member equals both and is found from both."""
    assert member == code and member == name and not (member != name) and member != "other"
    assert Status(code) is member and Status(name) is member
    assert str(member) == name == member.label and f"{member}" == name and int(member) == code
    assert {name: "found"}[member] == "found"                  # dicts keyed by the old string statuses still work
    assert torch.equal(torch.tensor([code, 5]) == member, torch.tensor([True, False]))


def test_status_refuses_unknown_codes_and_names():
    with pytest.raises(ValueError, match="'optimum' is not a valid Status"):
        Status("optimum")
    with pytest.raises(ValueError, match="7 is not a valid Status"):
        Status(7)


def test_status_and_the_enumeration_import_without_torch():
    """The filter's pieces under hocbf.qp (status, symbolic enumeration) load no torch; the solvers load it."""
    import subprocess
    import sys

    code = ("import sys, hocbf.qp.status, hocbf.qp._enumerate; before = 'torch' in sys.modules; "
            "from hocbf.qp import solve_qp; print(before, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "True"]
