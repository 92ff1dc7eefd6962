"""HOCBF with symbolic penalties: each penalty's own name in the positivity message, the structure read back."""

import casadi as ca
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import PenaltyError


@pytest.fixture(scope="module")
def gap():
    p, v, z, u = (ca.SX.sym(n) for n in ("p", "v", "z", "u"))
    acc = ControlAffineSystem.from_dynamics([p, v, z], [u], [v, (u - 0.1 - 5 * v - 0.25 * v**2) / 1650.0, 13.89 - v])
    return HOCBF(acc, z - 10, penalties=None, name="gap")


@pytest.mark.parametrize("values, which", [({"gap_p1": -1.0, "gap_p2": 2.0}, 1), ({"gap_p1": 1.0, "gap_p2": 0.0}, 2)])
def test_a_non_positive_symbolic_penalty_is_named_with_its_order(gap, values, which):
    bad = values[f"gap_p{which}"]
    with pytest.raises(PenaltyError) as err:
        ConstraintSet([gap]).evaluate([0, 20, 100], values)
    assert str(err.value) == (f"params['gap_p{which}'] (penalty p{which} of barrier 'gap') must be a finite number "
                              f"> 0, got {bad}: a non-positive penalty flips the safety condition")


def test_structure_of_a_relative_degree_two_barrier(gap):
    assert gap.relative_degree.describe() == "relative degree 2 (uniform; u: 2)" and gap.degree == 2
    assert len(gap.psi) == 2 and str(gap.psi[0]) == "(z-10)"
