"""The scalar system ``x' = drift(x) + u`` of the small closed-form certificates, and its unit region."""

import casadi as ca

import feasibility as fz
from hocbf import HOCBF, ControlAffineSystem

#: x in [0, 1]
LINE_REGION = fz.Region({"x": (0.0, 1.0)})


def line(drift=lambda x: 0 * x, name="line"):
    """The scalar system ``x' = drift(x) + u`` and its state symbol (default: the single integrator)."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    return ControlAffineSystem.from_dynamics([x], [u], [drift(x) + u], name=name), x


def line_row(b, name):
    """The HOCBF of ``b(x)`` (penalty 1) on the single integrator ``x' = u``."""
    system, x = line()
    return HOCBF(system, b(x), penalties=1.0, name=name)
