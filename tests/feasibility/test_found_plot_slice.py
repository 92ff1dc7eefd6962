"""A certificate map asked for a slice outside the certificate's region must say so, not draw an empty map."""

import casadi as ca
import pytest

import feasibility as fz
from hocbf import HOCBF, ControlAffineSystem

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")


@pytest.mark.xfail(strict=True, reason="plot_certificate does not check that the fixed values lie in the region: "
                                       "a slice outside it draws no leaf and no error")
def test_a_fixed_value_outside_the_region_is_refused():
    x, y, w, u = (ca.SX.sym(n) for n in ("x", "y", "w", "u"))
    system = ControlAffineSystem.from_dynamics([x, y, w], [u], [u, 0 * y, 0 * w], name="wall")
    row = HOCBF(system, x, penalties=1.0, name="b")
    region = fz.Region({"x": (-0.5, 1.0), "y": (0.0, 1.0), "w": (0.0, 2.0)})
    cert = fz.certify(row, region, box=([-1.0], [-0.5]), max_cells=8)
    assert len(fz.plot_certificate(cert, ("x", "y")).axes[0].collections[0].get_paths()) == cert.n_leaves
    with pytest.raises(ValueError, match="fixed.*'w'"):
        fz.plot_certificate(cert, ("x", "y"), fixed={"w": 5.0})
