"""feasibility_constraint's lse tolerance: a finite number > 0, zero included in the refusal."""

import numpy as np
import pytest

import feasibility as fz
from hocbf.models import hocbf_acc


@pytest.mark.parametrize("tol", [0.0, -1.0, np.inf, np.nan])
def test_lse_tolerance_must_be_a_finite_positive_number(tol):
    model = hocbf_acc()
    box = fz.ControlBox([model.u_min], [model.u_max], names=["u"])
    with pytest.raises(ValueError) as err:
        fz.feasibility_constraint(model.cbf, box, method="lse", lse_tolerance=tol)
    assert str(err.value) == f"lse_tolerance must be a finite number > 0, got {tol}"
