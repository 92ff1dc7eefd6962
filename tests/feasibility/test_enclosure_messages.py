"""The enclosure's refusals print the offending columns as plain Python numbers."""

import casadi as ca
import pytest

from feasibility.enclosure import MESSAGES, Enclosure

Z = ca.SX.sym("z", 2)
PRODUCT = ca.Function("f", [Z], [Z[0] * Z[1]])


@pytest.mark.parametrize("columns", [[2], [-1], [0, 0]])
def test_bad_columns_are_named_as_a_list_of_ints(columns):
    with pytest.raises(ValueError) as err:
        Enclosure(PRODUCT, columns=columns)
    assert str(err.value) == MESSAGES["columns"].format(n=2, got=columns)
