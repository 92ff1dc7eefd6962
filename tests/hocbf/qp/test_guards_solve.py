"""solve_qp's tolerance argument: (0, 1) only, named in the message."""

import math

import pytest

torch = pytest.importorskip("torch")

from hocbf.qp import solve_qp  # noqa: E402
from hocbf.qp._validate import MESSAGES  # noqa: E402

D = torch.float64


@pytest.mark.parametrize("tol", [0.0, 1.0, 1.5, -1e-9, math.nan, math.inf, "1e-9"])
def test_tol_outside_the_open_unit_interval_is_refused(tol):
    with pytest.raises(ValueError) as err:
        solve_qp(torch.eye(2, dtype=D), torch.zeros(2, dtype=D), torch.ones(1, 2, dtype=D), torch.ones(1, dtype=D),
                 tol=tol)
    assert str(err.value) == MESSAGES["tol"].format(got=tol)


@pytest.mark.parametrize("tol", [1e-12, 0.5, 0.999])
def test_tol_inside_is_taken(tol):
    res = solve_qp(torch.eye(2, dtype=D), -torch.ones(2, dtype=D), torch.ones(1, 2, dtype=D), torch.ones(1, dtype=D),
                   tol=tol)
    # min 1/2 |u|^2 - u_1 - u_2 with u_1 + u_2 <= 1: (1/2, 1/2) by symmetry
    assert torch.allclose(res.u, torch.tensor([0.5, 0.5], dtype=D), atol=1e-12)
