"""export_c refuses vector and matrix parameters (its C API has one double per parameter) instead of reading past
the caller's params array."""

import casadi as ca
import pytest

from hocbf import HOCBF, ConstraintSet, ControlAffineSystem, SafetyFilter
from hocbf.export import export_c


def test_a_matrix_parameter_is_refused_by_name():
    x, y, ux, uy = (ca.SX.sym(n) for n in ("x", "y", "ux", "uy"))
    planar = ControlAffineSystem.from_dynamics([x, y], [ux, uy], [ux, uy], name="planar")
    obstacles = ca.SX.sym("obstacles", 2, 2)
    rows = [HOCBF(planar, (x - obstacles[i, 0]) ** 2 + (y - obstacles[i, 1]) ** 2 - 1.0, penalties=1.0,
                  params=[obstacles], name=f"disk{i}") for i in range(2)]
    sf = SafetyFilter(ConstraintSet(rows), u_min=-1.0, u_max=1.0, compile=False)
    with pytest.raises(ValueError, match=r"vector or matrix parameters \['obstacles'\]: declare their entries"):
        export_c(sf, prefix="vp")
