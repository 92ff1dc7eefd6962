"""Plots of feasibility results: feasible-region maps and certificate maps of 2-D slices, closed-loop monitors.

matplotlib is imported lazily (inside the functions, with the non-interactive Agg backend when no backend
was chosen), so ``import feasibility`` never needs it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from feasibility._rows import CompiledRows, as_constraint_set
from feasibility.box import as_box
from feasibility.lp import slack_margin
from feasibility.region import Region

__all__ = ["slice_grid", "plot_region_slice", "plot_certificate", "plot_monitors", "CERTIFICATE_COLOURS"]

#: colours of the certificate map: certified (proved), certified outside the safe set, refuted, unknown
CERTIFICATE_COLOURS = {"certified": "#8fd18b", "outside": "#d9d9d9", "refuted": "#e8787a", "unknown": "#f5d76e"}


def _pyplot():
    import matplotlib

    if matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps", "cairo") and "inline" not in \
            matplotlib.get_backend().lower():
        matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def slice_grid(constraints, box, region: Region, axes: Sequence[str], resolution=(161, 161),
               fixed: Mapping[str, float] | None = None) -> dict[str, np.ndarray]:
    """Margins of the QP on a 2-D grid over ``axes``, the other coordinates fixed.

    Parameters
    ----------
    constraints : hocbf.HOCBF, sequence of HOCBF, or hocbf.ConstraintSet
    box : ControlBox or (u_min, u_max)
    region : Region
        Ranges of every coordinate; the two ``axes`` must be ranges.
    axes : (str, str)
        Coordinate names (states or parameters) for the horizontal and vertical axes.
    resolution : (int, int)
    fixed : mapping, optional
        Values of other coordinates; the default is the middle of their range.

    Returns
    -------
    dict
        ``X``, ``Y`` (ny, nx) coordinates, ``margin`` (ny, nx) slack margin, ``safe`` (ny, nx) bool (inside every
        ``C_i``), ``single_row`` (ny, nx, R), ``fixed`` (the slice's values of every coordinate) and ``varying``
        (names of the region's non-degenerate coordinates).
    """
    cs = as_constraint_set(constraints, "constraints")
    box = as_box(box, names=cs.system.control_names, n_controls=cs.n_controls)
    res = region.resolve(cs.system.state_names, cs.param_names)
    if len(axes) != 2:
        raise ValueError(f"axes must name two coordinates, got {axes!r}")
    ix, iy = res.index(axes[0]), res.index(axes[1])
    if not (res.hi[ix] > res.lo[ix] and res.hi[iy] > res.lo[iy]):
        raise ValueError(f"axes {axes!r} must both have a range in the region")
    base = 0.5 * (res.lo + res.hi)
    for name, value in (fixed or {}).items():
        base[res.index(name)] = float(value)
    nx, ny = int(resolution[0]), int(resolution[1])
    xs, ys = np.linspace(res.lo[ix], res.hi[ix], nx), np.linspace(res.lo[iy], res.hi[iy], ny)
    X, Y = np.meshgrid(xs, ys)
    z = np.tile(base, (X.size, 1))
    z[:, ix], z[:, iy] = X.ravel(), Y.ravel()
    rows = CompiledRows(cs)
    ev = rows.evaluate(z)
    margin, _ = slack_margin(ev["A"], ev["c"], box.u_min, box.u_max)
    safe = np.all(ev["psi"] >= 0, axis=1)
    single = ev["c"] + box.support(ev["A"])
    return {"X": X, "Y": Y, "margin": margin.reshape(X.shape), "safe": safe.reshape(X.shape),
            "single_row": single.reshape(X.shape + (cs.n_rows,)), "fixed": dict(zip(res.names, base.tolist())),
            "varying": res.varying_names}


def plot_region_slice(constraints, box, region: Region, axes: Sequence[str], path: str | Path | None = None, *,
                      resolution=(161, 161), fixed: Mapping[str, float] | None = None, reference=None,
                      trajectory: np.ndarray | None = None, mark: np.ndarray | None = None, title: str | None = None,
                      labels: Sequence[str] | None = None, ax=None):
    """Map where the QP is feasible on a 2-D slice; optionally overlay a trajectory and a reference set.

    Colours: grey = outside the safe set (some ``psi_i < 0``), red = inside but the QP (all rows + box) is
    infeasible, green = feasible. The solid black line is the zero level of the slack margin; with
    ``reference`` (other rows, e.g. the original ones before adding feasibility CBFs) its zero level is dashed.

    Parameters
    ----------
    constraints, box, region, axes, resolution, fixed
        As for :func:`slice_grid`.
    path : str or Path, optional
        Where to save the figure (PNG); parent folders are created.
    reference : rows, optional
        Rows whose feasibility boundary is drawn dashed.
    trajectory : numpy.ndarray, shape (N, 2), optional
        Path in the slice coordinates.
    mark : numpy.ndarray, shape (2,), optional
        A point to mark (e.g. the first infeasible state).
    title : str, optional
    labels : (str, str), optional
        Axis labels (with units).
    ax : matplotlib Axes, optional
        Draw into it instead of a new figure.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    from matplotlib.colors import ListedColormap

    data = slice_grid(constraints, box, region, axes, resolution, fixed)
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.0, 4.6), constrained_layout=True)
    else:
        fig = ax.figure
    cls = np.where(~data["safe"], 0, np.where(data["margin"] >= 0, 2, 1))
    cmap = ListedColormap(["#d9d9d9", "#e8787a", "#8fd18b"])
    ext = [data["X"].min(), data["X"].max(), data["Y"].min(), data["Y"].max()]
    ax.imshow(cls, origin="lower", extent=ext, aspect="auto", cmap=cmap, vmin=0, vmax=2, interpolation="nearest")
    inside = np.where(data["safe"], data["margin"], np.nan)       # zero level inside the safe set only
    if np.nanmin(inside, initial=np.inf) < 0 < np.nanmax(inside, initial=-np.inf):
        ax.contour(data["X"], data["Y"], inside, levels=[0.0], colors="k", linewidths=1.2)
    if reference is not None:
        ref = slice_grid(reference, box, region, axes, resolution, fixed)
        ref_in = np.where(ref["safe"], ref["margin"], np.nan)
        if np.nanmin(ref_in, initial=np.inf) < 0 < np.nanmax(ref_in, initial=-np.inf):
            ax.contour(ref["X"], ref["Y"], ref_in, levels=[0.0], colors="k", linewidths=1.0, linestyles="--")
    if trajectory is not None:
        tr = np.asarray(trajectory)
        ax.plot(tr[:, 0], tr[:, 1], color="#1f4e9c", lw=1.6, label="closed loop")
        ax.plot(tr[0, 0], tr[0, 1], "o", color="#1f4e9c", ms=5)
    if mark is not None:
        ax.plot(mark[0], mark[1], "x", color="k", ms=9, mew=2.2, label="first infeasible")
    from matplotlib.patches import Patch

    handles = [Patch(color="#8fd18b", label="QP feasible"), Patch(color="#e8787a", label="QP infeasible (safe set)"),
               Patch(color="#d9d9d9", label="outside safe set")]
    if trajectory is not None or mark is not None:
        handles += ax.get_legend_handles_labels()[0]
    ax.legend(handles=handles, loc="best", fontsize=7, framealpha=0.85)
    lab = labels or axes
    ax.set_xlabel(lab[0])
    ax.set_ylabel(lab[1])
    fixed_txt = ", ".join(f"{k}={v:.3g}" for k, v in data["fixed"].items() if k not in axes and k in data["varying"])
    ax.set_title((title + "\n" if title else "") + fixed_txt, fontsize=8)
    if path is not None and own:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig


def plot_certificate(certificate, axes: Sequence[str], path: str | Path | None = None, *,
                     fixed: Mapping[str, float] | None = None, title: str | None = None,
                     labels: Sequence[str] | None = None, ax=None):
    """Map of a :class:`feasibility.Certificate` on a 2-D slice: certified, refuted and unknown cells.

    Every leaf whose box contains the slice (the other coordinates at ``fixed``, default the middle of their
    range) is drawn as a rectangle: green = certified, grey = certified because it lies outside the safe set,
    red = refuted (holds a checked counterexample; the crosses mark counterexamples near the slice), yellow =
    unknown.

    Parameters
    ----------
    certificate : Certificate
    axes : (str, str)
        Coordinates (varying in the certificate's region) for the horizontal and vertical axes.
    path : str or Path, optional
        Where to save the figure (PNG); parent folders are created.
    fixed : mapping, optional
        Values of the other coordinates, each inside the region (else ValueError); the default is the middle.
    title : str, optional
    labels : (str, str), optional
        Axis labels (with units).
    ax : matplotlib Axes, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Patch, Rectangle

    from feasibility.claims import OUTSIDE

    names = list(certificate.names)
    if len(axes) != 2 or not all(a in names for a in axes):
        raise ValueError(f"axes must name two coordinates of the certificate {names}, got {axes!r}")
    ix, iy = names.index(axes[0]), names.index(axes[1])
    base = 0.5 * (certificate.lo + certificate.hi)
    for name, value in (fixed or {}).items():
        if name not in names:
            raise ValueError(f"fixed names an unknown coordinate {name!r}; known: {names}")
        k = names.index(name)
        if not certificate.lo[k] <= float(value) <= certificate.hi[k]:
            raise ValueError(f"fixed[{name!r}] = {float(value)!r} lies outside the certificate's region "
                             f"[{float(certificate.lo[k])!r}, {float(certificate.hi[k])!r}]: the slice would draw "
                             "no leaf")
        base[k] = float(value)
    lo, hi = certificate.leaf_boxes()
    others = [k for k in range(len(names)) if k not in (ix, iy)]
    hit = np.all((lo[:, others] <= base[others]) & (base[others] <= hi[:, others]), axis=1)
    verdict, kind = certificate.verdict[hit], certificate.kind[hit]
    cls = np.where(verdict == 1, "refuted", np.where(verdict == 2, "unknown",
                                                      np.where(kind == OUTSIDE, "outside", "certified")))
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(6.0, 4.6), constrained_layout=True)
    else:
        fig = ax.figure
    rects = [Rectangle((a[ix], a[iy]), b[ix] - a[ix], b[iy] - a[iy]) for a, b in zip(lo[hit], hi[hit])]
    ax.add_collection(PatchCollection(rects, facecolor=[CERTIFICATE_COLOURS[c] for c in cls], edgecolor="none"))
    pts = np.array([c.point for c in certificate.counterexamples]).reshape(-1, len(names))
    if pts.size:
        span = certificate.hi - certificate.lo   # 0 where the region fixes a coordinate: points and slice share it
        near = np.all(np.abs(pts[:, others] - base[others]) <= 0.1 * span[others], axis=1)
        ax.plot(pts[near, ix], pts[near, iy], "x", color="#7a0b0b", ms=4, mew=1.0, label="counterexamples")
    ax.set_xlim(certificate.lo[ix], certificate.hi[ix])
    ax.set_ylim(certificate.lo[iy], certificate.hi[iy])
    handles = [Patch(color=CERTIFICATE_COLOURS[k], label=k if k != "outside" else "certified (outside safe set)")
               for k in ("certified", "outside", "refuted", "unknown")]
    ax.legend(handles=handles + ax.get_legend_handles_labels()[0], loc="best", fontsize=7, framealpha=0.85)
    lab = labels or axes
    ax.set_xlabel(lab[0])
    ax.set_ylabel(lab[1])
    fixed_txt = ", ".join(f"{names[k]}={base[k]:.3g}" for k in others if certificate.hi[k] > certificate.lo[k])
    ax.set_title((title + "\n" if title else "") + fixed_txt, fontsize=8)
    if path is not None and own:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig


def plot_monitors(monitors: Mapping[str, object], path: str | Path | None = None, *, states: Sequence[str] = (),
                  state_units: Mapping[str, str] | None = None, control_scale: float = 1.0,
                  control_label: str = "u", title: str | None = None):
    """Time series of several monitored runs: chosen states, the control with its bounds, barriers, QP status.

    Parameters
    ----------
    monitors : mapping label -> SimulationMonitor
    path : str or Path, optional
        Where to save the figure (PNG).
    states : sequence of str
        State names to plot, one panel each.
    state_units : mapping, optional
        Units for the state axis labels.
    control_scale : float
        Controls are divided by it (e.g. ``m g`` to show forces in g).
    control_label : str
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    mons = list(monitors.items())
    if not mons:
        raise ValueError("monitors must not be empty")
    first = mons[0][1]
    names = first.state_names
    n_panels = len(states) + 2
    fig, axs = plt.subplots(n_panels, 1, figsize=(7.0, 1.9 * n_panels), sharex=True, constrained_layout=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    units = state_units or {}
    for k, (label, mon) in enumerate(mons):
        a = mon.arrays()
        col = colors[k % len(colors)]
        t_bad = mon.first_infeasible_time
        for p, s in enumerate(states):
            axs[p].plot(a["t"], a["x"][:, names.index(s)], color=col, lw=1.3, label=label)
        axs[-2].plot(a["t"], a["u"][:, 0] / control_scale, color=col, lw=1.3)
        axs[-1].plot(a["t"], a["b"][:, 0], color=col, lw=1.3)
        bad = a["status"] != "optimal"
        if bad.any():
            axs[-1].plot(a["t"][bad], a["b"][bad, 0], ".", color=col, ms=3)
        if t_bad is not None:
            for ax in axs:
                ax.axvline(t_bad, color=col, ls=":", lw=1.0)
        if mon.box is not None:
            for bound in (mon.box.u_min[0], mon.box.u_max[0]):
                axs[-2].axhline(bound / control_scale, color=col, ls="--", lw=0.7)
    for p, s in enumerate(states):
        axs[p].set_ylabel(f"{s} ({units[s]})" if s in units else s)
    axs[-2].set_ylabel(control_label)
    axs[-1].set_ylabel(f"b = {first.row_names[0]}")
    axs[-1].axhline(0.0, color="k", lw=0.6)
    axs[-1].set_xlabel("t (s)")
    axs[0].legend(fontsize=7, loc="best")
    if title:
        axs[0].set_title(title + "  (dotted: first infeasible QP; dots: infeasible steps)", fontsize=9)
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=130)
        plt.close(fig)
    return fig
