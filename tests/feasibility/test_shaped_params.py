"""Rows with vector parameters: the feasibility constraint keeps them whole; region tools refuse them by name."""

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility._rows import MESSAGES
from hocbf import HOCBF, ConstraintSet, ControlAffineSystem
from hocbf.errors import ShapeError


def _disk_rows():
    """Planar double integrator ``p'' = u``, a disk of radius 1 around the vector parameter ``c`` (2,)."""
    px, py, vx, vy, ux, uy = (ca.SX.sym(n) for n in ("px", "py", "vx", "vy", "ux", "uy"))
    system = ControlAffineSystem.from_dynamics([px, py, vx, vy], [ux, uy], [vx, vy, ux, uy])
    c = ca.SX.sym("c", 2)
    row = HOCBF(system, (px - c[0]) ** 2 + (py - c[1]) ** 2 - 1, penalties=[1.0, 2.0], params=[c], name="disk")
    return row, fz.ControlBox([-1.0, -1.0], [1.0, 1.0])


def test_the_feasibility_constraint_keeps_a_vector_parameter_whole():
    row, box = _disk_rows()
    con = fz.feasibility_constraint(row, box, method="lse", lse_tolerance=1e-3)    # both signs change with c
    assert con.param_names == ("c",) and con.param_shapes == ((2,),)
    chain = con.to_hocbf(penalties=1.0)
    assert chain.param_names == ("c",) and chain.param_shapes == ((2,),)
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, c = rng.uniform(-3, 3, 4), rng.uniform(-1, 1, 2)
        b_F, b_F_exact = (float(np.squeeze(v)) for v in con.evaluate(x, {"c": c}))
        # by hand: A = 2 (p - c)^T, c_row = L_f^2 b + (p1 + p2) L_f b + p1 p2 b with L_f b = 2 (p - c) . v,
        # L_f^2 b = 2 |v|^2; the support function over the box |u_j| <= 1 is |A|_1 + c_row
        d, v = x[:2] - c, x[2:]
        b, lfb = d @ d - 1, 2 * d @ v
        exact = np.abs(2 * d).sum() + 2 * v @ v + 3.0 * lfb + 2.0 * b
        np.testing.assert_allclose(b_F_exact, exact, rtol=1e-12)
        assert exact - con.max_error - 1e-12 <= b_F <= exact + 1e-12
        assert np.isfinite(ConstraintSet([chain]).evaluate(x, {"c": c})["c"]).all()


def test_region_tools_refuse_vector_parameters_by_name():
    row, box = _disk_rows()
    region = fz.Region({"px": (2, 4), "py": (-1, 1), "vx": (-1, 1), "vy": (-1, 1)}, {"c": (0.0, 1.0)})
    message = MESSAGES["shaped"].format(what="constraints", shaped="'c' (2,)")
    with pytest.raises(ShapeError) as err:
        fz.certify([row], region, box=box, time_limit=1.0)
    assert str(err.value) == message
    with pytest.raises(ShapeError) as err:
        fz.verify_region([row], box, region, n_samples=10)
    assert str(err.value) == message
    with pytest.raises(ShapeError) as err:
        fz.feasibility_constraint(row, box, region=region)
    assert str(err.value) == MESSAGES["shaped"].format(what="row 'disk'", shaped="'c' (2,)")
