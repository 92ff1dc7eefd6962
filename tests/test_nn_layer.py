"""hocbf.nn.BarrierLayer: equals the deployment SafetyFilter, exact gradients, clear errors."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from examples.vehicle.model import driving_constraints  # noqa: E402
from hocbf import NameMismatchError, NonFiniteInputError, PenaltyError, SafetyFilter, ShapeError  # noqa: E402
from hocbf.nn import BarrierLayer, positive_penalty  # noqa: E402

rng = np.random.default_rng(3)


@pytest.fixture(scope="module")
def rows():
    return driving_constraints()


def batch(B=12):
    x = np.column_stack([rng.uniform(0, 15, B), rng.uniform(-1.5, 1.5, B), rng.uniform(-0.2, 0.2, B),
                         rng.uniform(2, 8, B), rng.uniform(-0.2, 0.2, B)])
    params = np.column_stack([rng.uniform(-0.02, 0.02, B), np.full(B, 22.0), rng.choice([-6.2, 6.2], B)])
    pens = rng.uniform(0.5, 3.0, (B, 2))
    u_ref = rng.uniform([-3, -0.5], [3, 0.5], (B, 2))
    return (torch.tensor(v) for v in (x, u_ref, pens, params))


def test_layer_equals_the_safety_filter(rows):
    layer = BarrierLayer(rows, u_min=[-7, -1], u_max=[7, 1])
    filt = SafetyFilter(rows, u_min=[-7, -1], u_max=[7, 1], infeasible="flag")
    x, u_ref, pens, params = batch()
    out = layer(x, u_ref, pens, params)
    modified = 0
    for i in range(len(x)):
        values = dict(zip(layer.penalty_names + layer.other_param_names,
                          np.concatenate([pens[i].numpy(), params[i].numpy()])))
        u, info = filt.filter(x[i].numpy(), u_ref[i].numpy(), values)
        if info.optimal:
            np.testing.assert_allclose(out.u[i].numpy(), u, atol=1e-8)
            modified += info.modified
    assert modified > 0, "the batch should contain states where the filter acts"


def test_gradcheck_through_penalties_and_reference(rows):
    layer = BarrierLayer(rows)
    x, u_ref, pens, params = batch(4)
    x[:, 0] = torch.tensor([8.0, 10.0, 12.0, 14.0])        # closing in on the disk: its row is active
    pens.requires_grad_(True)
    u_ref.requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p, u: layer(x, u, p, params).u, (pens, u_ref))


def test_positive_penalty_range():
    p = positive_penalty(torch.tensor([-50.0, 0.0, 50.0]), 1.0, 4.0)
    assert torch.all(p >= 1.0) and torch.all(p <= 4.0) and p[1] == 2.5
    with pytest.raises(ValueError, match="0 <= low < high"):
        positive_penalty(torch.zeros(1), 2.0, 1.0)


def test_errors(rows):
    layer = BarrierLayer(rows)
    x, u_ref, pens, params = batch(3)
    with pytest.raises(ShapeError, match=r"x must have shape \(B, 5\)"):
        layer(x[:, :4], u_ref, pens, params)
    with pytest.raises(ShapeError, match=r"u_ref must have shape \(3, 2\)"):
        layer(x, u_ref[:2], pens, params)
    with pytest.raises(PenaltyError, match="must be > 0"):
        layer(x, u_ref, -pens, params)
    with pytest.raises(NameMismatchError, match="penalties required"):
        layer(x, u_ref, None, params)
    bad = x.clone()
    bad[0, 1] = float("nan")
    with pytest.raises(NonFiniteInputError, match="x contains NaN"):
        layer(bad, u_ref, pens, params)
    with pytest.raises(ValueError, match="u_min must not exceed u_max"):
        BarrierLayer(rows, u_min=[1, 1], u_max=[0, 2])
    assert "obs0_p1" in repr(layer)
