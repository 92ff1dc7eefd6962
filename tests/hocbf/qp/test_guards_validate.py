"""solve_qp's input checks name the offending input even when another one is fine (a device other than F's, a NaN
after a finite h, an empty batch), and a relaxed instance is never counted as optimal (codes, names, ``!=``)."""

import pytest

torch = pytest.importorskip("torch")

from hocbf.errors import NonFiniteInputError, ShapeError  # noqa: E402
from hocbf.qp import Status, solve_qp  # noqa: E402
from hocbf.qp._validate import MESSAGES  # noqa: E402

D = torch.float64


def _line(**kw):
    """``min 1/2 |u|^2`` with ``u_1 + u_2 <= 1`` (two controls), entries overridden by ``kw``."""
    args = dict(H=torch.eye(2, dtype=D), F=torch.zeros(2, dtype=D), G=torch.ones(1, 2, dtype=D),
                h=torch.ones(1, dtype=D))
    args.update(kw)
    return args


@pytest.mark.parametrize("name", ["H", "G", "h", "lo", "hi"])
def test_an_input_on_another_device_than_F_is_named(name):
    # the meta device stands in for an accelerator: no data, only the device
    shapes = {"H": (2, 2), "G": (1, 2), "h": (1,), "lo": (2,), "hi": (2,)}
    elsewhere = torch.zeros(shapes[name], dtype=D, device="meta")
    with pytest.raises(ValueError) as err:
        solve_qp(**_line(**{name: elsewhere}))
    assert str(err.value) == MESSAGES["device"].format(name=name, device="meta", expected="cpu")


@pytest.mark.parametrize("name, allowed", [("lo", "-inf"), ("hi", "+inf")])
def test_a_nan_bound_is_named_after_a_finite_h(name, allowed):
    # h (which may hold +inf) is checked before the bounds: a finite h must pass, and the NaN be reported as such
    bound = torch.tensor([0.5, float("nan")], dtype=D)
    with pytest.raises(NonFiniteInputError) as err:
        solve_qp(**_line(**{name: bound}))
    assert str(err.value) == MESSAGES["nan"].format(name=name)
    # and an infinity of the allowed sign beside it is no error
    ok = torch.tensor([0.5, float(allowed)], dtype=D)
    assert int(solve_qp(**_line(**{name: ok})).status) == Status.OPTIMAL


def test_an_empty_batch_without_rows_gives_empty_outputs():
    res = solve_qp(None, torch.zeros(0, 3, dtype=D))
    assert res.u.shape == (0, 3) and res.status.shape == (0,) and res.multipliers.shape == (0, 0)


@pytest.mark.parametrize("F", [torch.zeros(2, 2, 2, dtype=D), torch.zeros(3, 0, dtype=D)])
def test_an_F_of_the_wrong_shape_is_refused(F):
    with pytest.raises(ShapeError) as err:
        solve_qp(None, F)
    assert str(err.value) == MESSAGES["f_shape"].format(shape=tuple(F.shape))


def test_an_h_that_does_not_match_the_rows_is_refused():
    with pytest.raises(ShapeError) as err:
        solve_qp(**_line(h=torch.ones(2, dtype=D)))
    assert str(err.value) == MESSAGES["h_shape"].format(m=1, shape=(2,))


def test_a_complex_F_is_refused():
    with pytest.raises(TypeError) as err:
        solve_qp(None, torch.zeros(2, dtype=torch.complex128))
    assert str(err.value) == MESSAGES["not_float"].format(name="F", dtype=torch.complex128)


def test_a_relaxed_instance_is_not_optimal():
    # u_1 <= -1 and u_1 >= 1: infeasible; the relaxation's point breaks both rows and must not count as optimal
    G, h = torch.tensor([[1.0, 0.0], [-1.0, 0.0]], dtype=D), torch.tensor([-1.0, -1.0], dtype=D)
    res = solve_qp(torch.eye(2, dtype=D), torch.zeros(2, dtype=D), G, h, infeasible="relax")
    assert not bool(res.optimal) and res.count(Status.OPTIMAL) == 0 and res.count(Status.RELAXED) == 1
    assert Status(int(res.status)).label == "relaxed" and int(res.status) != int(Status.OPTIMAL)


def test_the_codes_and_names_are_distinct_and_not_equal_compares_them():
    assert [int(s) for s in Status] == [0, 1, 2, 3, 4]
    assert [s.label for s in Status] == ["optimal", "infeasible", "relaxed", "inaccurate", "nonfinite"]
    assert Status.RELAXED != Status.OPTIMAL and Status.OPTIMAL != "relaxed" and Status.OPTIMAL != 1
    assert not (Status.OPTIMAL != "optimal") and not (Status.RELAXED != 2)


def test_a_batched_h_is_taken_per_instance():
    # u_1 + u_2 <= 1 holds u_ref = 0; u_1 + u_2 <= -1 moves it to (-1/2, -1/2)
    res = solve_qp(**_line(h=torch.tensor([[1.0], [-1.0]], dtype=D)), method="exact")
    torch.testing.assert_close(res.u, torch.tensor([[0.0, 0.0], [-0.5, -0.5]], dtype=D), rtol=0, atol=1e-15)


def test_only_the_symmetric_part_of_H_is_used():
    # H = diag(2, 4, 1) plus a skew part: min 1/2 (2 u1^2 + 4 u2^2 + u3^2) - 2 u1 - 4 u2 s.t. u1 + u2 + u3 <= 1;
    # stationarity gives u = (1 - lam/2, 1 - lam/4, -lam), the row 2 - 7 lam / 4 = 1: lam = 4/7, u = (5, 6, -4)/7
    H = torch.tensor([[2.0, 1.0, 0.0], [-1.0, 4.0, 0.0], [0.0, 0.0, 1.0]], dtype=D)
    res = solve_qp(H, torch.tensor([-2.0, -4.0, 0.0], dtype=D), torch.ones(1, 3, dtype=D), torch.ones(1, dtype=D))
    assert int(res.status) == Status.OPTIMAL
    torch.testing.assert_close(res.u, torch.tensor([5.0, 6.0, -4.0], dtype=D) / 7, rtol=0, atol=1e-15)
    torch.testing.assert_close(res.multipliers, torch.tensor([4.0 / 7], dtype=D), rtol=0, atol=1e-15)
