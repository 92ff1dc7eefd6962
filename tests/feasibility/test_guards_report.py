"""The feasibility report's text and the figures it lists: what the plots draw (artists' data, styles, colours by
verdict, saved size), on a system whose feasible region is known in closed form.

The row ``b = x`` (penalty ``p``) on ``x' = u`` (the other states constant) is ``u + p x >= 0``; with
``u in [-1, -0.5]`` the QP is feasible exactly where ``p x >= 0.5`` and the safe set is ``x >= 0``.
"""

import struct

import casadi as ca
import numpy as np
import pytest

import feasibility as fz
from feasibility.plots import CERTIFICATE_COLOURS
from feasibility.report import FeasibilityReport
from hocbf import HOCBF, ControlAffineSystem

matplotlib = pytest.importorskip("matplotlib")
matplotlib.use("Agg")
from matplotlib.collections import PatchCollection  # noqa: E402
from matplotlib.colors import to_rgba  # noqa: E402

BOX = ([-1.0], [-0.5])
PLANE = fz.Region({"x": (-0.5, 1.0), "y": (0.0, 1.0)})


def _wall(penalty=1.0, idle=("y",)):
    """The HOCBF of ``b = x`` with the given penalty on ``x' = u`` and constant states ``idle``."""
    x, u, rest = ca.SX.sym("x"), ca.SX.sym("u"), [ca.SX.sym(n) for n in idle]
    system = ControlAffineSystem.from_dynamics([x, *rest], [u], [u, *(0 * s for s in rest)], name="wall")
    return HOCBF(system, x, penalties=penalty, name="b")


class _Described:
    def describe(self):
        return "margin -0.25 at x = 0.25"


def test_the_summary_prints_each_sections_description():
    rep = FeasibilityReport("ACC").add("verdict", _Described()).add("notes", ["first", _Described()])
    assert rep.summary() == ("# ACC\n\n## verdict\nmargin -0.25 at x = 0.25\n\n## notes\nfirst\n"
                             "margin -0.25 at x = 0.25")


def test_the_reference_boundary_is_dashed_and_thinner_than_the_rows_boundary():
    fig = fz.plot_region_slice(_wall(1.0), BOX, PLANE, ("x", "y"), resolution=(31, 11), reference=_wall(2.0))
    solid, dashed = fig.axes[0].collections
    # the rows' zero level is x = 0.5, the reference's x = 0.25 (both vertical lines over the slice)
    assert np.allclose(np.concatenate([p.vertices[:, 0] for p in solid.get_paths()]), 0.5)
    assert np.allclose(np.concatenate([p.vertices[:, 0] for p in dashed.get_paths()]), 0.25)
    assert solid.get_linestyle()[0][1] is None and dashed.get_linestyle()[0][1] is not None
    assert dashed.get_linewidth()[0] < solid.get_linewidth()[0]
    matplotlib.pyplot.close(fig)


def test_a_trajectory_without_a_mark_is_listed_in_the_legend():
    fig = fz.plot_region_slice(_wall(), BOX, PLANE, ("x", "y"), resolution=(7, 5),
                               trajectory=np.array([[0.9, 0.1], [0.6, 0.8]]))
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert legend == ["QP feasible", "QP infeasible (safe set)", "outside safe set", "closed loop"]
    matplotlib.pyplot.close(fig)


@pytest.fixture(scope="module")
def certificate():
    """A refuted certificate with undecided cells left (the cell budget runs out)."""
    cert = fz.certify(_wall(), PLANE, box=BOX, divisions=2, max_cells=12, refute_depth=4)
    assert set(cert.verdict.tolist()) == {0, 1, 2}
    return cert


def test_the_certificate_map_colours_each_leaf_by_its_verdict(certificate):
    fig = fz.plot_certificate(certificate, ("x", "y"))
    (leaves,) = [c for c in fig.axes[0].collections if isinstance(c, PatchCollection)]
    drawn = {(round(p.vertices[0, 0], 9), round(p.vertices[0, 1], 9)): tuple(f)
             for p, f in zip(leaves.get_paths(), leaves.get_facecolors())}
    assert len(drawn) == certificate.n_leaves
    lo, hi = certificate.leaf_boxes()
    seen = set()
    for a, b, verdict in zip(lo, hi, certificate.verdict):
        if verdict == 2:
            want = "unknown"
        elif verdict == 1:                         # holds a counterexample: 0 <= x < 0.5 meets the leaf
            assert a[0] < 0.5 and b[0] > 0.0
            want = "refuted"
        elif b[0] <= 0.0:                          # the whole leaf has x <= 0: outside the safe set
            want = "outside"
        else:                                      # a control on the whole leaf: x >= 0.5 there
            assert a[0] >= 0.5
            want = "certified"
        assert drawn[(round(a[0], 9), round(a[1], 9))] == pytest.approx(to_rgba(CERTIFICATE_COLOURS[want]))
        seen.add(want)
    assert seen == set(CERTIFICATE_COLOURS)
    matplotlib.pyplot.close(fig)


def test_the_default_certificate_slice_is_the_middle_of_the_other_coordinates():
    region = fz.Region({"x": (-0.5, 1.0), "y": (0.0, 1.0), "w": (0.0, 2.0)})
    cert = fz.certify(_wall(idle=("y", "w")), region, box=BOX, divisions=2, max_cells=16, refute_depth=4)
    default = fz.plot_certificate(cert, ("x", "y"), title="ACC")
    assert default.axes[0].get_title() == "ACC\nw=1"
    lo, hi = cert.leaf_boxes()
    (leaves,) = [c for c in default.axes[0].collections if isinstance(c, PatchCollection)]
    assert len(leaves.get_paths()) == int(np.sum((lo[:, 2] <= 1.0) & (hi[:, 2] >= 1.0)))
    matplotlib.pyplot.close(default)
    # crosses: the counterexamples within a tenth of w's range (0.2) of the slice
    pts = np.array([c.point for c in cert.counterexamples])
    w0 = float(pts[0, 2])
    near = pts[np.abs(pts[:, 2] - w0) <= 0.2]
    assert len(near) < len(pts)
    at_w0 = fz.plot_certificate(cert, ("x", "y"), fixed={"w": w0})
    assert at_w0.axes[0].get_title() == f"w={w0:.3g}"
    (crosses,) = at_w0.axes[0].get_lines()
    np.testing.assert_array_equal(crosses.get_xdata(), near[:, 0])
    matplotlib.pyplot.close(at_w0)


@pytest.mark.parametrize("w", [2.0 + 1e-9, -0.5, float("nan")])
def test_a_slice_outside_the_region_is_refused(w):
    """The slice must lie inside the certificate's region (w in [0, 2]): outside it no leaf would be drawn."""
    region = fz.Region({"x": (-0.5, 1.0), "y": (0.0, 1.0), "w": (0.0, 2.0)})
    cert = fz.certify(_wall(idle=("y", "w")), region, box=BOX, max_cells=8)
    with pytest.raises(ValueError, match=r"fixed\['w'\] = .* lies outside the certificate's region \[0.0, 2.0\]"):
        fz.plot_certificate(cert, ("x", "y"), fixed={"w": w})
    edge = fz.plot_certificate(cert, ("x", "y"), fixed={"w": 2.0})     # the boundary is inside
    assert edge.axes[0].get_title() == "w=2"
    matplotlib.pyplot.close(edge)


def test_a_coordinate_the_region_fixes_keeps_its_counterexamples_on_the_slice():
    """With ``w`` fixed by the region at 0.75 every counterexample has w = 0.75 and all are drawn as crosses."""
    region = fz.Region({"x": (-0.5, 1.0), "y": (0.0, 1.0), "w": 0.75})
    cert = fz.certify(_wall(idle=("y", "w")), region, box=BOX, max_cells=8, refute_depth=3)
    pts = np.array([c.point for c in cert.counterexamples])
    assert len(pts) and (pts[:, 2] == 0.75).all()
    fig = fz.plot_certificate(cert, ("x", "y"))
    (crosses,) = fig.axes[0].get_lines()
    np.testing.assert_array_equal(crosses.get_xdata(), pts[:, 0])
    matplotlib.pyplot.close(fig)


def test_the_certificate_map_is_saved_at_6_by_4_6_inches_and_130_dpi(certificate, tmp_path):
    fz.plot_certificate(certificate, ("x", "y"), tmp_path / "map.png")
    assert _png_size(tmp_path / "map.png") == (780, 598)


def test_counterexample_crosses_lie_within_a_tenth_of_the_range_of_the_slice():
    """w ranges over [1, 3] (range 2): the crosses are the counterexamples with |w - w0| <= 0.2, not 0.4."""
    region = fz.Region({"x": (-0.5, 1.0), "y": (0.0, 1.0), "w": (1.0, 3.0)})
    cert = fz.certify(_wall(idle=("y", "w")), region, box=BOX, divisions=2, max_cells=16, refute_depth=4)
    pts = np.array([c.point for c in cert.counterexamples])
    w0 = float(pts[0, 2])
    dist = np.abs(pts[:, 2] - w0)
    assert ((dist > 0.2) & (dist <= 0.4)).any()      # points the wrong range would draw
    fig = fz.plot_certificate(cert, ("x", "y"), fixed={"w": w0})
    (crosses,) = fig.axes[0].get_lines()
    np.testing.assert_array_equal(crosses.get_xdata(), pts[dist <= 0.2, 0])
    matplotlib.pyplot.close(fig)


def _monitor(u, status):
    mon = fz.SimulationMonitor(_wall(), BOX, name="run")
    for k, (uk, sk) in enumerate(zip(u, status)):
        mon.record(0.1 * k, [0.6 - 0.05 * k, 0.0], [uk], status=sk)
    return mon


def _png_size(path):
    """Width and height (px) from a PNG's IHDR chunk."""
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_the_monitor_figure_draws_the_scaled_control_and_saves_at_130_dpi(tmp_path):
    mons = {"fast": _monitor([-0.5, -0.8, -1.0], ["optimal", "optimal", "infeasible"]),
            "slow": _monitor([-0.6, -0.6, -0.6], ["optimal"] * 3)}
    fig = fz.plot_monitors(mons, states=("x",), control_scale=2.0, control_label="u (g)")
    assert len(fig.axes) == 3
    state_ax, control_ax, barrier_ax = fig.axes
    np.testing.assert_allclose(control_ax.get_lines()[0].get_ydata(), [-0.25, -0.4, -0.5])   # u / 2
    bounds = sorted(ln.get_ydata()[0] for ln in control_ax.get_lines() if ln.get_linestyle() == "--")
    assert bounds == pytest.approx([-0.5, -0.5, -0.25, -0.25])           # the box divided by the scale, per run
    np.testing.assert_allclose(state_ax.get_lines()[0].get_ydata(), [0.6, 0.55, 0.5])
    assert control_ax.get_ylabel() == "u (g)" and barrier_ax.get_ylabel() == "b = b"
    # the barrier b = x, a dot at the one infeasible step (t = 0.2 s) and a dotted line there on every panel
    np.testing.assert_allclose(barrier_ax.get_lines()[0].get_ydata(), [0.6, 0.55, 0.5])
    dots = [ln for ln in barrier_ax.get_lines() if ln.get_marker() == "."]
    assert [(ln.get_xdata().tolist(), ln.get_ydata().tolist()) for ln in dots] == [([0.2], [0.5])]
    for ax in fig.axes:
        assert [ln.get_xdata()[0] for ln in ax.get_lines() if ln.get_linestyle() == ":"] == [0.2]
    matplotlib.pyplot.close(fig)
    path = tmp_path / "sub" / "monitors.png"
    fz.plot_monitors(mons, path, states=("x",))
    assert _png_size(path) == (910, 741)                       # 7.0 x 5.7 inches (three panels) at 130 dpi
