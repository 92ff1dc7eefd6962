"""Differentiable QP layer benchmark: hocbf.qp vs qpth, cvxpylayers, proxsuite's QPLayer and ABNet's eBQP.

Forward + backward of ``min 1/2 u^T H u + F^T u s.t. G u <= h`` in float64 on CPU, on the same random
feasible instances for every solver: median wall time, ratio to hocbf, max error against a tight Clarabel
solve, gradient error (hocbf against central finite differences, peers against hocbf), NaN count, and
whether infeasible instances are flagged.

Run from the repository root: ``python -m benchmarks.qp_layer`` (full, ~10 min on 2 cores) or ``--quick``;
``--out docs/results/benchmarks/QP_LAYER_RESULTS.md`` writes Markdown.
Peers that are not installed are skipped (``pip install qpth cvxpylayers proxsuite``; qpth pins numpy<2 in its
metadata but runs with numpy 2: install it with ``--no-deps``). ``ebqp`` is ABNet's closed-form solution of a
two-row QP with ``H = I`` (its eBQP method), written here in torch; it runs only in the cells it covers
(2 controls, 2 rows, ``--hessian identity``).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import io
import statistics
import sys
import time
import warnings
from collections.abc import Callable

import numpy as np
import torch

from hocbf._provenance import command_line, markdown_lines, run_info
from hocbf.qp import Status, solve_qp

SIZES = ((2, 3), (2, 6), (2, 8), (4, 8), (6, 12), (10, 20))
BATCHES = (1, 4, 16, 64, 256, 1024, 4096, 16384, 65536)
QUICK_SIZES = ((2, 3), (2, 8), (10, 20))
QUICK_BATCHES = (1, 64, 1024)
N_REFERENCE = 32  # instances per (size, batch) checked against Clarabel
N_FD = 3  # instances whose hocbf gradient is checked by central differences


# ----------------------------------------------------------------------------------------------- problems
def make_problems(q: int, m: int, B: int, seed: int, hessian: str = "random"):
    """Random feasible QPs: SPD ``H`` (condition <= 10), ``G`` normal, ``h = G u_f + s`` with ``s`` in [0, 1].

    ``hessian="identity"``: ``H = I`` shared by the batch (unbatched (q, q)), as in BarrierNet.
    """
    gen = torch.Generator().manual_seed(seed)
    A = torch.randn(B, q, q, generator=gen, dtype=torch.float64)
    Q, _ = torch.linalg.qr(A)
    eig = 1.0 + 9.0 * torch.rand(B, q, generator=gen, dtype=torch.float64)
    H = (Q * eig.unsqueeze(1)) @ Q.mT
    H = 0.5 * (H + H.mT)
    if hessian == "identity":
        H = torch.eye(q, dtype=torch.float64)
    F = 3.0 * torch.randn(B, q, generator=gen, dtype=torch.float64)
    G = torch.randn(B, m, q, generator=gen, dtype=torch.float64)
    u_f = 0.5 * torch.randn(B, q, generator=gen, dtype=torch.float64)
    h = (G @ u_f.unsqueeze(-1)).squeeze(-1) + torch.rand(B, m, generator=gen, dtype=torch.float64)
    w = torch.randn(B, q, generator=gen, dtype=torch.float64)  # loss weights: L = sum(w * u)
    return H, F, G, h, w


def make_infeasible(q: int, m: int, B: int, seed: int, hessian: str = "random"):
    """Half of the instances get the contradictory rows ``g u <= -1`` and ``-g u <= -1``."""
    H, F, G, h, w = make_problems(q, m, B, seed, hessian)
    bad = torch.arange(B) % 2 == 1
    G = G.clone()
    h = h.clone()
    G[bad, 1] = -G[bad, 0]
    h[bad, 0] = -1.0
    h[bad, 1] = -1.0
    return H, F, G, h, bad


# ------------------------------------------------------------------------------------------------ solvers
class Solver:
    """A differentiable QP layer: ``run(H, F, G, h)`` returns ``u`` (B, q) differentiable in all inputs."""

    name = "?"
    grads_H = True
    module = ""  # the peer's import; available() reports why it is missing

    def covers(self, q: int, m: int, hessian: str) -> bool:
        """Whether the solver handles ``q`` controls, ``m`` rows and this Hessian kind."""
        return True

    def available(self) -> str | None:
        if not self.module:
            return None
        try:
            importlib.import_module(self.module)
        except ImportError as exc:
            return f"not installed ({exc})"
        return None

    def run(self, H, F, G, h):
        raise NotImplementedError


class Hocbf(Solver):
    name = "hocbf"

    def run(self, H, F, G, h):
        return solve_qp(H, F, G, h, infeasible="flag").u

    def status(self, H, F, G, h):
        with torch.no_grad():
            return solve_qp(H, F, G, h, infeasible="flag").status


class Qpth(Solver):
    name = "qpth"
    module = "qpth.qp"

    def run(self, H, F, G, h):
        from qpth.qp import QPFunction

        e = torch.empty(0, dtype=H.dtype)
        with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return QPFunction(verbose=-1)(H, F, G, h, e, e)


class Cvxpylayers(Solver):
    name = "cvxpylayers"
    grads_H = False  # parametrised by the Cholesky factor, see run()

    module = "cvxpylayers.torch"

    def __init__(self):
        self._layers = {}

    def _layer(self, q, m):
        if (q, m) not in self._layers:
            import cvxpy as cp
            from cvxpylayers.torch import CvxpyLayer

            u = cp.Variable(q)
            Lt, p, G, h = cp.Parameter((q, q)), cp.Parameter(q), cp.Parameter((m, q)), cp.Parameter(m)
            prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(Lt @ u) + p @ u), [G @ u <= h])
            self._layers[(q, m)] = CvxpyLayer(prob, parameters=[Lt, p, G, h], variables=[u])
        return self._layers[(q, m)]

    def run(self, H, F, G, h):
        Lt = torch.linalg.cholesky(H).mT  # u^T H u = |L^T u|^2 (unbatched when H is shared)
        (u,) = self._layer(F.shape[1], G.shape[1])(Lt, F, G, h)
        return u


class Proxsuite(Solver):
    name = "proxsuite"
    module = "proxsuite.torch.qplayer"

    def run(self, H, F, G, h):
        from proxsuite.torch.qplayer import QPFunction

        e = torch.empty(0, dtype=H.dtype)
        lower = torch.full_like(h, -1e20)
        return QPFunction()(H, F, e, e, G, lower, h)[0]


class Ebqp(Solver):
    """ABNet's eBQP: ``min 1/2 ||u - u_ref||^2`` under two rows in closed form, case by case (``H = I``).

    The unconstrained point if both rows hold; else the projection onto a violated row if it satisfies the other;
    else the vertex of the two rows. Differentiable through torch autograd; it has no infeasibility flag and
    assumes the two rows are not parallel.
    """

    name = "ebqp"
    grads_H = False  # H = I is assumed, not read

    def covers(self, q, m, hessian):
        return q == 2 and m == 2 and hessian == "identity"

    def run(self, H, F, G, h):
        u0 = -F
        g1, g2, h1, h2 = G[:, 0], G[:, 1], h[:, 0], h[:, 1]
        s1, s2 = (g1 * u0).sum(-1) - h1, (g2 * u0).sum(-1) - h2
        u1 = u0 - (s1 / (g1 * g1).sum(-1)).unsqueeze(-1) * g1  # on row 1
        u2 = u0 - (s2 / (g2 * g2).sum(-1)).unsqueeze(-1) * g2  # on row 2
        det = g1[:, 0] * g2[:, 1] - g1[:, 1] * g2[:, 0]
        vertex = torch.stack(((h1 * g2[:, 1] - h2 * g1[:, 1]) / det, (g1[:, 0] * h2 - g2[:, 0] * h1) / det), -1)
        free = ((s1 <= 0) & (s2 <= 0)).unsqueeze(-1)
        on1 = ((s1 > 0) & ((g2 * u1).sum(-1) <= h2)).unsqueeze(-1)
        on2 = ((s2 > 0) & ((g1 * u2).sum(-1) <= h1)).unsqueeze(-1)
        return torch.where(free, u0, torch.where(on1, u1, torch.where(on2, u2, vertex)))


PEERS: dict[str, Callable[[], Solver]] = {"qpth": Qpth, "cvxpylayers": Cvxpylayers, "proxsuite": Proxsuite,
                                          "ebqp": Ebqp}


# --------------------------------------------------------------------------------------------- references
def clarabel_reference(H, F, G, h):
    """Tight Clarabel solutions (rows of None where Clarabel does not report Solved)."""
    import clarabel
    import scipy.sparse as sp

    out = []
    for b in range(F.shape[0]):
        settings = clarabel.DefaultSettings()
        settings.verbose = False
        settings.tol_gap_abs = settings.tol_gap_rel = settings.tol_feas = 1e-12
        settings.tol_ktratio = 1e-10
        settings.max_iter = 300
        P = sp.triu(sp.csc_matrix(H[b].numpy())).tocsc()
        solver = clarabel.DefaultSolver(P, F[b].numpy(), sp.csc_matrix(G[b].numpy()), h[b].numpy(),
                                        [clarabel.NonnegativeConeT(G.shape[1])], settings)
        sol = solver.solve()
        if str(sol.status) != "Solved":
            out.append(None)
            continue
        out.append(_polish(H[b].numpy(), F[b].numpy(), G[b].numpy(), h[b].numpy(), np.array(sol.x)))
    return out


def _polish(H, F, G, h, x, tol=1e-7):
    """Active-set polish of an interior point solution (as OSQP does), in NumPy.

    Interior point methods reach only ~sqrt(tol) at weakly active rows; re-solve the equality-constrained
    QP on the rows with slack < ``tol`` (then without those whose multiplier comes out negative) and keep
    the result when it satisfies the KKT conditions better than ``x``.
    """
    def kkt(active):
        Ga = G[active]
        K = np.block([[H, Ga.T], [Ga, np.zeros((len(Ga), len(Ga)))]])
        sol = np.linalg.lstsq(K, np.concatenate([-F, h[active]]), rcond=None)[0]
        return sol[: len(F)], sol[len(F) :]

    def residual(u, active, lam):
        full = np.zeros(len(h))
        full[active] = lam
        return max(np.abs(H @ u + F + G.T @ full).max(), max(0.0, (G @ u - h).max()), max(0.0, -full.min(initial=0)))

    best, best_r = x, None
    active = np.flatnonzero(h - G @ x < tol * (1 + np.abs(h)))
    for _ in range(3):
        u, lam = kkt(active)
        r = residual(u, active, lam)
        if best_r is None or r < best_r:
            best, best_r = u, r
        if (lam >= 0).all():
            break
        active = active[lam >= 0]
    return best


def forward_backward(solver: Solver, H, F, G, h, w):
    """One timed forward + backward; returns ((cpu seconds, wall seconds), u, grads)."""
    leaves = [t.detach().clone().requires_grad_(True) for t in (H, F, G, h)]
    c0, t0 = time.process_time(), time.perf_counter()
    u = solver.run(*leaves)
    (u * w).sum().backward()
    elapsed = (time.process_time() - c0, time.perf_counter() - t0)
    return elapsed, u.detach(), [t.grad for t in leaves]


def fd_gradient_error(H, F, G, h, w, n: int, step: float = 1e-6) -> float:
    """Max |autograd - central difference| of dL/dF and dL/dh for the first ``n`` instances of hocbf."""
    H = H if H.dim() == 2 else H[:n]
    F, G, h, w = (t[:n] for t in (F, G, h, w))
    _, _, grads = forward_backward(Hocbf(), H, F, G, h, w)
    worst = 0.0

    def loss(F_, h_):
        with torch.no_grad():
            return float((solve_qp(H, F_, G, h_, infeasible="flag").u * w).sum())

    for which, x in ((1, F), (3, h)):
        for i in range(x.numel()):
            xp, xm = x.clone(), x.clone()
            xp.view(-1)[i] += step
            xm.view(-1)[i] -= step
            args_p = (xp, h) if which == 1 else (F, xp)
            args_m = (xm, h) if which == 1 else (F, xm)
            fd = (loss(*args_p) - loss(*args_m)) / (2 * step)
            worst = max(worst, abs(fd - float(grads[which].view(-1)[i])))
    return worst


# ------------------------------------------------------------------------------------------------- runner
def run(args) -> dict:
    torch.set_num_threads(args.threads)
    sizes = QUICK_SIZES if args.quick else SIZES
    batches = QUICK_BATCHES if args.quick else BATCHES
    if args.sizes:
        sizes = tuple(tuple(int(v) for v in s.split("x")) for s in args.sizes.split(","))
    if args.batches:
        batches = tuple(int(b) for b in args.batches.split(","))
    peers = [PEERS[p]() for p in args.peers.split(",") if p]
    skipped = {p.name: p.available() for p in peers if p.available()}
    peers = [p for p in peers if p.name not in skipped]
    solvers: list[Solver] = [Hocbf(), *peers]
    results = {"timing": [], "accuracy": {}, "infeasible": {}, "skipped": skipped, "fd": {}}
    start = time.perf_counter()
    for q, m in sizes:
        stopped: dict[str, str] = {}
        acc = {s.name: {"err": 0.0, "grad": 0.0, "nan": 0, "checked": 0} for s in solvers}
        for B in batches:
            H, F, G, h, w = make_problems(q, m, B, seed=args.seed + B, hessian=args.hessian)
            # small batches cost ~1 ms: five times the repeats, so that the median is not one busy moment of the
            # shared cores
            reps = args.repeats * (5 if B <= 64 else 1) if B <= 4096 else max(1, args.repeats // 2)
            times: dict[str, list[tuple[float, float]]] = {s.name: [] for s in solvers}
            outputs: dict[str, tuple] = {}
            for s in solvers:  # each solver's repeats back to back (warm caches), first one a warm-up
                for rep in range(reps + 1):
                    if s.name in stopped or not s.covers(q, m, args.hessian):
                        break
                    try:
                        t, u, grads = forward_backward(s, H, F, G, h, w)
                    except Exception as exc:  # noqa: BLE001 - a peer failing is a result
                        stopped[s.name] = f"error: {type(exc).__name__}: {str(exc).splitlines()[0][:80]}"
                        break
                    if rep:
                        times[s.name].append(t)
                    outputs[s.name] = (u, grads)
                    if t[1] * reps > args.cell_budget:
                        stopped[s.name] = (f"larger batches skipped: {reps} calls at B={B} would exceed the "
                                           f"{args.cell_budget:.0f} s cell budget")
            row = {"size": (q, m), "batch": B}
            wall = {"size": (q, m), "batch": B}
            for s in solvers:
                ts = times[s.name]
                row[s.name] = statistics.median(t[0] for t in ts) if ts else None
                wall[s.name] = statistics.median(t[1] for t in ts) if ts else None
            results["timing"].append(row)
            results.setdefault("wall", []).append(wall)
            # accuracy on a subset
            n = min(B, N_REFERENCE)
            ref = clarabel_reference(H[:n] if H.dim() == 3 else H.expand(n, -1, -1), F[:n], G[:n], h[:n])
            ours = outputs.get("hocbf")
            for s in solvers:
                if s.name not in outputs:
                    continue
                u, grads = outputs[s.name]
                a = acc[s.name]
                a["nan"] += int(torch.isnan(u).sum()) + sum(int(torch.isnan(g).sum()) for g in grads if g is not None)
                for b, x in enumerate(ref):
                    if x is not None:
                        a["err"] = max(a["err"], float(np.abs(u[b].numpy() - x).max()))
                        a["checked"] += 1
                if s.name != "hocbf" and ours is not None:
                    pairs = list(zip(grads, ours[1]))[0 if s.grads_H else 1 :]
                    a["grad"] = max(a["grad"], max(float((g[:n] - r[:n]).abs().max() if g.dim() > 2 or i else
                                                         (g - r).abs().max()) for i, (g, r) in enumerate(pairs)))
            if time.perf_counter() - start > args.total_budget:
                print(f"total budget of {args.total_budget:.0f} s reached; stopping", file=sys.stderr)
                break
            print(f"{q}x{m} B={B} (cpu): " + ", ".join(
                f"{k}={v * 1e3:.2f} ms" for k, v in row.items() if k not in ("size", "batch") and v is not None),
                file=sys.stderr, flush=True)
        H, F, G, h, w = make_problems(q, m, 16, seed=args.seed, hessian=args.hessian)
        acc["hocbf"]["grad"] = fd_gradient_error(H, F, G, h, w, N_FD)
        results["accuracy"][(q, m)] = acc
        results["stopped_" + f"{q}x{m}"] = stopped
        # infeasible instances
        H, F, G, h, bad = make_infeasible(q, m, 16, seed=args.seed + 7, hessian=args.hessian)
        inf = {}
        for s in solvers:
            if s.covers(q, m, args.hessian):
                inf[s.name] = infeasible_behaviour(s, H, F, G, h, bad)
        results["infeasible"][(q, m)] = inf
    results["elapsed"] = time.perf_counter() - start
    return results


def infeasible_behaviour(s: Solver, H, F, G, h, bad) -> str:
    """How a solver reports the infeasible half of a batch."""
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with contextlib.redirect_stdout(io.StringIO()) as out:
                u = s.run(*(t.clone() for t in (H, F, G, h))).detach()
    except Exception as exc:  # noqa: BLE001
        return f"raises {type(exc).__name__} for the whole batch"
    if isinstance(s, Hocbf):
        status = s.status(H, F, G, h)
        flagged = int((status[bad] == Status.INFEASIBLE).sum())
        wrong = int((status[~bad] != Status.OPTIMAL).sum())
        return f"flagged {flagged}/{int(bad.sum())} (status INFEASIBLE), {wrong} false alarms, finite output"
    nan = int(torch.isnan(u[bad]).any(-1).sum())
    viol = float(((G[bad] @ u[bad].unsqueeze(-1)).squeeze(-1) - h[bad]).clamp(min=0).max())
    noise = "warning printed" if (caught or out.getvalue().strip()) else "no warning"
    return f"not flagged ({noise}); returns {'NaN' if nan else 'finite'} u with max violation {viol:.2g}"


# ------------------------------------------------------------------------------------------------- report
def _fmt_ms(x):
    return "—" if x is None else (f"{x * 1e3:.3g}" if x < 1 else f"{x * 1e3:,.0f}")


def _slower(rows, peer: str) -> str:
    """Whether hocbf is faster than ``peer`` in every cell where both ran, and the smallest ratio."""
    rows = [r for r in rows if r.get("hocbf") and r.get(peer)]
    if not rows:
        return "not measured"
    worst = min(rows, key=lambda r: r[peer] / r["hocbf"])
    slower = [f"{r['size']} batch {r['batch']}" for r in rows if r[peer] < r["hocbf"]]
    verdict = "yes" if not slower else f"no, {len(slower)} of {len(rows)} cells ({'; '.join(slower)})"
    return f"{verdict}; smallest ratio {worst[peer] / worst['hocbf']:.2f}x at {worst['size']} batch {worst['batch']}"


def goals(results: dict) -> list[str]:
    """The goal lines: qpth ratios at batch 1024 and at batch 1 and 64, proxsuite and eBQP in every cell, the
    two-control cost at batch 1 and per instance at the largest batch, accuracy, NaN, infeasibility."""
    rows = [r for r in results["timing"] if r.get("hocbf")]
    lines = []
    for label, wide in (("2 controls", False), ("4-10 controls", True)):
        sub = [r for r in rows if (r["size"][0] > 3) == wide]
        if not sub:
            continue
        at_1024 = [f"{r['qpth'] / r['hocbf']:.1f}x {r['size']}" for r in sub if r["batch"] == 1024 and r.get("qpth")]
        small = [r for r in sub if r["batch"] in (1, 64)]
        lines.append(f"- {label}: >= 30x faster than qpth at batch 1024: {', '.join(at_1024) or 'not measured'}")
        lines.append(f"- {label}: faster than qpth at batch 1 and 64: {_slower(small, 'qpth')}")
        lines.append(f"- {label}: faster than proxsuite in every cell: {_slower(sub, 'proxsuite')}")
        if not wide:
            lines.append(f"- {label}: faster than eBQP in every cell: {_slower(sub, 'ebqp')}")
            one = [f"{r['hocbf'] * 1e3:.3f} ms {r['size']}" for r in sub if r["batch"] == 1]
            big = max((r["batch"] for r in sub), default=0)
            per = [f"{r['hocbf'] / big * 1e9:.0f} ns {r['size']}" for r in sub if r["batch"] == big]
            lines.append(f"- {label}: batch 1 (<= 0.1 ms): {', '.join(one) or 'not measured'}; per instance at "
                         f"batch {big} (<= 150 ns): {', '.join(per) or 'not measured'}")
    acc = [a["hocbf"] for a in results["accuracy"].values() if a["hocbf"]["checked"]]
    if acc:
        lines.append(f"- max error vs the reference <= 1e-8: {max(a['err'] for a in acc):.1e}; gradient vs central "
                     f"differences {max(a['grad'] for a in acc):.1e}; NaN {sum(a['nan'] for a in acc)}")
    flagged = [v["hocbf"] for v in results["infeasible"].values() if "hocbf" in v]
    lines.append(f"- infeasible instances: {'; '.join(sorted(set(flagged))) or 'not measured'}")
    return lines


def _table(rows, names) -> list[str]:
    lines = []
    for row in rows:
        if all(row.get(n) is None for n in names):
            continue
        cells = []
        base = row.get("hocbf")
        for n in names:
            t = row.get(n)
            if n == "hocbf" or t is None or base is None:
                cells.append(_fmt_ms(t))
            else:
                cells.append(f"{_fmt_ms(t)} ({t / base:.1f}x)")
        lines.append(f"| {row['size']} | {row['batch']} | " + " | ".join(cells) + " |")
    return lines


def markdown(results: dict, args, command: str) -> str:
    names = ["hocbf"] + [n for n in ("qpth", "cvxpylayers", "proxsuite", "ebqp") if n in args.peers.split(",")
                         and n not in results["skipped"]]
    lines = [
        "# QP layer benchmark (forward + backward, float64, CPU)" + (", H = I" if args.hessian == "identity" else ""),
        "",
        *markdown_lines(run_info(command, packages=("torch", "numpy", "qpth", "cvxpylayers", "proxsuite"))),
        f"- torch threads: {args.threads} (the CPU cores are shared with other jobs)",
        f"- total run time: {results['elapsed']:.0f} s",
        ("- instances: random feasible QPs, SPD `H` per instance (condition <= 10)" if args.hessian == "random" else
         "- instances: random feasible QPs, `H = I` shared by the batch (BarrierNet)") +
        ", `G ~ N(0, 1)`, `h = G u_f + U(0, 1)`;",
        "  loss `sum(w * u)` backpropagated to `H, F, G, h`; the same tensors for every solver.",
        "- times: median over repeats (run back to back after one warm-up; five times as many at batch <= 64) of "
        "the CPU time of forward + backward in ms",
        "  (process time: robust to the other jobs on the shared cores); wall-clock medians in the second table;",
        "  ratio = peer / hocbf.",
    ]
    if results["skipped"]:
        lines.append("- skipped: " + "; ".join(f"{k}: {v}" for k, v in results["skipped"].items()))
    lines += ["", "## Goals, computed from the tables below", ""] + goals(results)
    header = "| size (q, m) | batch | " + " | ".join(names) + " |"
    for title, key in (("CPU time (ms) and ratio to hocbf", "timing"), ("Wall time (ms) and ratio to hocbf", "wall")):
        lines += ["", f"## {title}", "", header, "|" + "---|" * (len(names) + 2)]
        lines += _table(results.get(key, []), names)
    lines += ["", "## Accuracy", "",
              "Max |u - u_ref| over the checked instances (first 32 of every batch; u_ref: Clarabel at 1e-12, "
              "polished on its active set in NumPy, since an interior point method is only ~1e-8 accurate at "
              "weakly active rows); "
              "gradient error: hocbf vs central finite differences (dL/dF, dL/dh), peers vs hocbf "
              "(dL/dH, dL/dF, dL/dG, dL/dh; cvxpylayers without dL/dH); NaN count in u and gradients.", "",
              "| size | solver | instances | max error | gradient error | NaN |", "|---|---|---|---|---|---|"]
    for size, acc in results["accuracy"].items():
        for n in names:
            a = acc.get(n)
            if a and a["checked"]:
                lines.append(f"| {size} | {n} | {a['checked']} | {a['err']:.1e} | {a['grad']:.1e} | {a['nan']} |")
    lines += ["", "## Infeasible instances (16 per size, half infeasible)", "", "| size | solver | behaviour |",
              "|---|---|---|"]
    for size, inf in results["infeasible"].items():
        for n in names:
            if n in inf:
                lines.append(f"| {size} | {n} | {inf[n]} |")
    notes = [(k[8:], v) for k, v in results.items() if k.startswith("stopped_") and v]
    if notes:
        lines += ["", "## Cells not run", ""]
        for size, stop in notes:
            for n, why in stop.items():
                lines.append(f"- {size} {n}: {why}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="few sizes and batches (about a minute)")
    parser.add_argument("--sizes", default="", help="e.g. 2x3,2x8 (controls x rows)")
    parser.add_argument("--batches", default="", help="e.g. 1,64,1024")
    parser.add_argument("--peers", default="qpth,cvxpylayers,proxsuite,ebqp")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=1, help="torch intra-op threads (the 2 cores are shared)")
    parser.add_argument("--cell-budget", type=float, default=20.0, help="seconds per (size, solver) before "
                        "larger batches are skipped")
    parser.add_argument("--total-budget", type=float, default=540.0, help="seconds for the whole run")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--hessian", choices=("random", "identity"), default="random",
                        help="random SPD H per instance, or H = I shared by the batch (BarrierNet)")
    parser.add_argument("--out", default="", help="write the Markdown report here")
    args = parser.parse_args(argv)
    results = run(args)
    text = markdown(results, args, command_line("python -m benchmarks.qp_layer", argv))
    print(text)
    if args.out:
        with open(args.out, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
