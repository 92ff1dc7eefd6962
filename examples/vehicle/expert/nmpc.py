"""The privileged NMPC expert (paper Sec. V-A): CasADi, 7-state model, horizon 20 at 10 Hz.

Decision variables are stage ordered ``(x_0, u_0, x_1, u_1, ..., x_N)``, with multiple shooting through the RK4
step of :func:`~examples.vehicle.model.expert_model` (the simulator integrates the same symbolic model). Per stage
``k >= 1``:

- lane keeping ``|d_k| <= LANE_BOUND`` (hard, inside the 2 m off-lane threshold);
- every disk ``(s_k - s_c)^2 + (d_k - d_c)^2 >= HARD_RADIUS^2`` (hard, a little larger than the CBF's 7.9 m disk
  so the expert's states lie strictly inside the CBF safe set);
- the expert disk ``... >= EXPERT_RADIUS^2`` (8 m) softened with an L1 slack penalty: at the tightest obstacle
  offset (|d_obs| = 1 m, disk centre 6 m) an 8 m disk would leave no room inside the lane, so the expert keeps
  8 m wherever the lane allows and never less than ``HARD_RADIUS``. The weight is low enough that squeezing past
  costs less than stopping in front of the obstacle (with a large weight the expert stops instead of passing);
- state bounds ``0 <= v <= 15 m/s``, ``|delta| <= 0.75 rad``, ``|a| <= 7 m/s^2``, ``|omega| <= 1 rad/s`` and
  bounds on jerk and steering acceleration.

Cost: quadratic tracking of the lane centre, zero heading error and the reference speed, and small ``a``,
``omega``, ``delta``, jerk and steering acceleration. While a disk is near (from ``PASS_BEFORE`` before to
``PASS_AFTER`` after it, smooth ramps) the lateral reference moves to the disk's free side, just outside the
expert disk where the lane allows; without it the 2 s horizon sees the narrow gap too late and the expert brakes
to a stop in front of the obstacle.

Disks come as ``(s_c, d_c, moving)``: a moving (parked) disk's ``s_c`` follows the predicted ``s_k``.
Curvature is a parameter per stage, evaluated along the previous prediction.

Solvers: the fast path is fatrop with CasADi's automatic structure detection on the stage-ordered SX problem,
optionally (``compiled=True``) with the NLP functions generated as C, compiled once and cached on disk; the
robust fallback is IPOPT on the same expanded problem, first warm, then cold. Every solve returns a
:class:`SolveStatus` (solver, success, return status, iterations, wall time, constraint violation); a solve
whose result violates the constraints is reported as failed even if the solver claims success.
"""

from __future__ import annotations

import os
import tempfile
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import NamedTuple

import casadi as ca
import numpy as np

from examples.vehicle.constants import (
    DELTA_MAX,
    DT,
    EXPERT_RADIUS,
    HARD_RADIUS,
    JERK_MAX,
    LANE_BOUND,
    SPEED_REF,
    STEER_ACC_MAX,
    U_MAX,
    V_MAX,
)
from examples.vehicle.model import expert_model
from hocbf._compiled import build_library, compiler_available, warn_fallback
from hocbf.errors import CompileError

__all__ = [
    "HORIZON", "SLACK_WEIGHT", "VIOLATION_TOL", "SOLVERS",
    "NMPCWeights", "NMPCConfig", "SolveStatus", "NMPCSolution", "NMPC", "stage_functions",
]

HORIZON = 20            #: prediction steps
SLACK_WEIGHT = 20.0     #: L1 weight of the expert-disk slack (per m^2); low enough that passing beats stopping
PASS_MARGIN = 0.05      #: lateral reference clears the expert disk by this much where the lane allows (m)
PASS_BEFORE = 25.0      #: the passing reference starts this far before an obstacle (m)
PASS_AFTER = 8.0        #: ... and ends this far after it (m)
PASS_RAMP = 2.0         #: length scale of its smooth on/off ramps (m)
VIOLATION_TOL = 1e-5    #: largest accepted constraint violation of a returned solution
SOLVERS = ("fatrop", "ipopt")

_CFLAGS = ("-O1",)      # keeps the one-off compile of the NMPC's functions at about 20 s

_NX, _NU = 7, 2         # expert model states (s, d, mu, v, delta, a, omega), controls (jerk, steer_acc)


@dataclass(frozen=True)
class NMPCWeights:
    """Quadratic stage-cost weights (dimensionless multipliers of SI squares); terminal state cost x ``terminal``."""

    d: float = 1.0
    mu: float = 2.0
    v: float = 1.0
    delta: float = 1.0
    a: float = 0.5
    omega: float = 1.0
    jerk: float = 0.05
    steer_acc: float = 0.5
    terminal: float = 5.0


@dataclass(frozen=True)
class NMPCConfig:
    """Problem size, bounds and weights of the expert NMPC (defaults and units: :mod:`examples.vehicle.constants`)."""

    horizon: int = HORIZON
    dt: float = DT
    n_disks: int = 1
    radius: float = EXPERT_RADIUS
    hard_radius: float = HARD_RADIUS
    lane_bound: float = LANE_BOUND
    v_max: float = V_MAX
    delta_max: float = DELTA_MAX
    a_max: float = float(U_MAX[0])
    omega_max: float = float(U_MAX[1])
    jerk_max: float = JERK_MAX
    steer_acc_max: float = STEER_ACC_MAX
    slack_weight: float = SLACK_WEIGHT
    weights: NMPCWeights = field(default_factory=NMPCWeights)

    def __post_init__(self):
        if int(self.horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        if int(self.n_disks) < 0:
            raise ValueError(f"n_disks must be >= 0, got {self.n_disks}")
        for name in ("dt", "radius", "hard_radius", "lane_bound", "v_max", "delta_max", "a_max", "omega_max",
                     "jerk_max", "steer_acc_max", "slack_weight"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.hard_radius > self.radius:
            raise ValueError(f"hard_radius ({self.hard_radius}) must not exceed radius ({self.radius})")


class SolveStatus(NamedTuple):
    """What one NMPC solve did."""

    success: bool          #: solution accepted (solver success and constraint violation <= VIOLATION_TOL)
    solver: str            #: the solver that produced the returned solution
    return_status: str     #: that solver's own status string
    iterations: int
    time_s: float          #: wall time of the whole solve, fallbacks included (s)
    violation: float       #: largest bound/constraint violation of the returned solution
    fallback: bool         #: whether the fast path failed and a fallback ran


class NMPCSolution(NamedTuple):
    """An NMPC solution: first control, predicted states (N+1, 7) and controls (N, 2), status."""

    u: np.ndarray
    X: np.ndarray
    U: np.ndarray
    status: SolveStatus


def stage_functions(cfg: NMPCConfig, system=None) -> dict:
    """The NMPC's building blocks as named CasADi Functions (SX), shared by every formulation.

    ``stage_p`` is ``(v_ref, disks (3 n_disks))``; ``u`` is ``(jerk, steer_acc, slack_1..slack_n_disks)``.

    Returns
    -------
    dict
        ``step(x, u2, kappa) -> x_next`` (RK4 over ``dt``), ``cost(x, u, stage_p)``, ``terminal_cost(x, stage_p)``,
        ``path(x, u, stage_p)`` (lane, hard disks, softened expert disks) and ``terminal_path(x, stage_p)`` (lane,
        hard disks), their numeric bounds ``path_bounds``, ``terminal_path_bounds`` (lists lo, hi) and the variable
        bounds ``bounds = (x_lo, x_hi, u_lo, u_hi)``.
    """
    system = system or expert_model()
    w, nd = cfg.weights, int(cfg.n_disks)
    x, u = ca.SX.sym("x", _NX), ca.SX.sym("u", _NU + nd)
    stage_p = ca.SX.sym("stage_p", 1 + 3 * nd)
    v_ref, disks = stage_p[0], stage_p[1:]

    d_ref = 0                                     # lateral reference: lane centre, or a disk's free side
    for i in range(nd):
        s_c, d_c, moving = disks[3 * i], disks[3 * i + 1], disks[3 * i + 2]
        need = ca.fmax(cfg.radius + PASS_MARGIN - ca.fabs(d_c), 0)
        target = -ca.sign(d_c) * ca.fmin(need, cfg.lane_bound - 0.01)
        ds = x[0] - s_c
        rise, fall = ca.exp(-(ds + PASS_BEFORE) / PASS_RAMP), ca.exp((ds - PASS_AFTER) / PASS_RAMP)
        d_ref += (1 - moving) * target / ((1 + rise) * (1 + fall))             # smooth 0 -> 1 -> 0 window
    state_cost = (w.d * (x[1] - d_ref) ** 2 + w.mu * x[2] ** 2 + w.v * (x[3] - v_ref) ** 2 + w.delta * x[4] ** 2
                  + w.a * x[5] ** 2 + w.omega * x[6] ** 2)
    control_cost = w.jerk * u[0] ** 2 + w.steer_acc * u[1] ** 2 + cfg.slack_weight * ca.sum1(u[_NU:])

    rows, lo, hi = [x[1]], [-cfg.lane_bound], [cfg.lane_bound]                  # lane keeping
    soft = []
    for i in range(nd):
        s_c, d_c, moving = disks[3 * i], disks[3 * i + 1], disks[3 * i + 2]
        s_c = (1 - moving) * s_c + moving * x[0]                                 # parked disks follow the ego
        dist2 = (x[0] - s_c) ** 2 + (x[1] - d_c) ** 2
        rows.append(dist2 - cfg.hard_radius**2)                                   # hard disk
        lo.append(0.0)
        hi.append(ca.inf)
        soft.append(dist2 - cfg.radius**2 + u[_NU + i])                          # expert disk, L1-softened
    hard = ca.vertcat(*rows)
    names = ["x", "u", "stage_p"]
    return {
        "step": system.rk4_step(cfg.dt),
        "cost": ca.Function("cost", [x, u, stage_p], [state_cost + control_cost], names, ["cost"]),
        "terminal_cost": ca.Function("terminal_cost", [x, stage_p], [w.terminal * state_cost], ["x", "stage_p"],
                                     ["cost"]),
        "path": ca.Function("path", [x, u, stage_p], [ca.vertcat(hard, *soft)], names, ["g"]),
        "terminal_path": ca.Function("terminal_path", [x, stage_p], [hard], ["x", "stage_p"], ["g"]),
        "path_bounds": (lo + [0.0] * nd, hi + [ca.inf] * nd),
        "terminal_path_bounds": (lo, hi),
        "bounds": (
            [-ca.inf, -ca.inf, -ca.inf, 0.0, -cfg.delta_max, -cfg.a_max, -cfg.omega_max],
            [ca.inf, ca.inf, ca.inf, cfg.v_max, cfg.delta_max, cfg.a_max, cfg.omega_max],
            [-cfg.jerk_max, -cfg.steer_acc_max] + [0.0] * nd,
            [cfg.jerk_max, cfg.steer_acc_max] + [ca.inf] * nd,
        ),
    }


class NMPC:
    """The expert NMPC on :func:`~examples.vehicle.model.expert_model`.

    Parameters
    ----------
    config : NMPCConfig, optional
    solver : {"fatrop", "ipopt"}
        The fast path; ``"fatrop"`` uses the stage structure, ``"ipopt"`` the expanded SX problem.
    fallback : {"ipopt", None}
        Robust fallback when the fast path fails (warm start, then a cold start).
    max_iter : int
        Iteration limit of each solver call.

    Examples
    --------
    >>> mpc = NMPC(NMPCConfig(n_disks=1))
    >>> x0 = [0.0, 0.5, 0.0, 6.0, 0.0, 0.0, 0.0]
    >>> sol = mpc.solve(x0, disks=[[20.0, 6.2, 0.0]], kappa=0.0)
    >>> sol.status.success, sol.X.shape
    (True, (21, 7))
    """

    def __init__(self, config: NMPCConfig | None = None, solver: str = "fatrop", fallback: str | None = "ipopt",
                 max_iter: int = 200, compiled: bool = False, cache_dir: str | Path | None = None):
        self._cfg = config or NMPCConfig()
        self._compiled, self._cache_dir = bool(compiled), cache_dir
        if solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {solver!r}")
        if fallback not in (None, "ipopt"):
            raise ValueError(f"fallback must be 'ipopt' or None, got {fallback!r}")
        self._solver_name, self._fallback_name, self._max_iter = solver, fallback, int(max_iter)
        self._system = expert_model()
        self._build()
        self._solvers  # noqa: B018 - build (and compile) now, so solve times never include construction

    # ------------------------------------------------------------------ structure
    @property
    def config(self) -> NMPCConfig:
        return self._cfg

    @property
    def system(self):
        """The 7-state expert :class:`~hocbf.ControlAffineSystem` the NMPC predicts with."""
        return self._system

    @property
    def n_slack(self) -> int:
        return self._cfg.n_disks

    def _build(self) -> None:
        cfg = self._cfg
        N, nd = int(cfg.horizon), int(cfg.n_disks)
        nu = _NU + nd
        self._stage = stage_functions(cfg, self._system)
        step, cost, path = self._stage["step"], self._stage["cost"], self._stage["path"]
        term_cost, term_path = self._stage["terminal_cost"], self._stage["terminal_path"]
        kappa, stage_p = ca.SX.sym("kappa", N), ca.SX.sym("stage_p", 1 + 3 * nd)   # (v_ref, disks)
        X = [ca.SX.sym(f"x{k}", _NX) for k in range(N + 1)]
        U = [ca.SX.sym(f"u{k}", nu) for k in range(N)]
        xlb, xub, ulb, uub = self._stage["bounds"]
        p_lo, p_hi = self._stage["path_bounds"]
        t_lo, t_hi = self._stage["terminal_path_bounds"]
        w_vars, lbx, ubx, g, lbg, ubg, J = [], [], [], [], [], [], 0
        for k in range(N):                       # stage order (x_k, u_k), constraints (gap_k, path_k): fatrop
            w_vars += [X[k], U[k]]
            lbx += xlb + ulb
            ubx += xub + uub
            g.append(X[k + 1] - step(X[k], U[k][:_NU], kappa[k]))                 # multiple shooting gap
            lbg += [0.0] * _NX
            ubg += [0.0] * _NX
            if k > 0:                                                              # x_0 is fixed by its bounds
                g.append(path(X[k], U[k], stage_p))
                lbg += p_lo
                ubg += p_hi
            J += cost(X[k], U[k], stage_p)
        w_vars.append(X[N])
        lbx += xlb
        ubx += xub
        g.append(term_path(X[N], stage_p))
        lbg += t_lo
        ubg += t_hi
        J += term_cost(X[N], stage_p)
        self._nlp = {"x": ca.vertcat(*w_vars), "p": ca.vertcat(kappa, stage_p), "f": J, "g": ca.vertcat(*g)}
        self._lbx, self._ubx = np.array(lbx, dtype=float), np.array(ubx, dtype=float)
        self._lbg, self._ubg = np.array(lbg, dtype=float), np.array(ubg, dtype=float)
        self._stride = _NX + nu
        self._step = step
        self._g_fn = ca.Function("g", [self._nlp["x"], self._nlp["p"]], [self._nlp["g"]])

    @property
    def stage(self) -> dict:
        """The named stage Functions and bounds of :func:`stage_functions` this NMPC is built from."""
        return self._stage

    @cached_property
    def _solvers(self) -> dict[str, ca.Function]:
        out = {self._solver_name: self._make_solver(self._solver_name)}
        if self._fallback_name and self._fallback_name not in out:
            out[self._fallback_name] = self._make_solver(self._fallback_name)
        return out

    def _make_solver(self, name: str) -> ca.Function:
        common = {"print_time": False, "error_on_fail": False}
        if name == "fatrop":
            opts = {**common, "structure_detection": "auto", "equality": list(self._lbg == self._ubg),
                    "fatrop": {"print_level": 0, "max_iter": self._max_iter}}
        else:
            opts = {**common, "ipopt": {"print_level": 0, "sb": "yes", "max_iter": self._max_iter}}
        solver = ca.nlpsol(f"nmpc_{name}", name, self._nlp, {**opts, "expand": True})
        if self._compiled and name == self._solver_name:
            library = _compiled_library(solver, self._cache_dir)
            if library is not None:
                return ca.nlpsol(f"nmpc_{name}_c", name, str(library), opts)
        return solver

    @property
    def compiled(self) -> bool:
        """Whether the fast path runs generated C code (falls back to the virtual machine without a compiler)."""
        return self._compiled and compiler_available()

    # ------------------------------------------------------------------ guesses
    def initial_guess(self, x0, kappa=0.0) -> np.ndarray:
        """A cold start: roll the model out with zero jerk and steering acceleration, zero slacks."""
        x0, kappa = self._check_x0(x0), self._check_kappa(kappa)
        N = self._cfg.horizon
        w = np.zeros(self._lbx.size)
        x = x0.copy()
        for k in range(N):
            w[k * self._stride: k * self._stride + _NX] = x
            x = np.asarray(self._step(x, np.zeros(_NU), kappa[k])).ravel()
        w[N * self._stride:] = x
        return w

    def shift(self, solution: NMPCSolution) -> np.ndarray:
        """Warm start from a previous solution shifted by one step (last control held, last state propagated)."""
        X, U = np.asarray(solution.X, dtype=float), np.asarray(solution.U, dtype=float)
        N, nd = self._cfg.horizon, self._cfg.n_disks
        Xs = np.vstack([X[1:], np.asarray(self._step(X[-1], U[-1], 0.0)).reshape(1, -1)])
        Us = np.vstack([U[1:], U[-1:]])
        return self._pack(Xs, np.hstack([Us, np.zeros((N, nd))]))

    def predicted_s(self, guess: np.ndarray) -> np.ndarray:
        """Arc lengths ``s_0..s_{N-1}`` of a guess vector, shape (N,) (m): where to evaluate curvature."""
        N = self._cfg.horizon
        return np.asarray(guess)[np.arange(N) * self._stride]

    def _pack(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        N = self._cfg.horizon
        w = np.empty(self._lbx.size)
        for k in range(N):
            w[k * self._stride: k * self._stride + _NX] = X[k]
            w[k * self._stride + _NX: (k + 1) * self._stride] = U[k]
        w[N * self._stride:] = X[N]
        return w

    def _unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        N = self._cfg.horizon
        body = w[: N * self._stride].reshape(N, self._stride)
        X = np.vstack([body[:, :_NX], w[N * self._stride:].reshape(1, _NX)])
        return X, body[:, _NX: _NX + _NU].copy()

    # ------------------------------------------------------------------ solve
    def parameters(self, kappa, disks, v_ref: float = SPEED_REF) -> np.ndarray:
        """The parameter vector ``(kappa (N,), v_ref, disks (n_disks * 3,))``."""
        kappa = self._check_kappa(kappa)
        disks = self._check_disks(disks)
        if not np.isfinite(v_ref) or not 0 <= v_ref <= self._cfg.v_max:
            raise ValueError(f"v_ref must lie in [0, {self._cfg.v_max}] m/s, got {v_ref}")
        return np.concatenate([kappa, [float(v_ref)], disks.ravel()])

    def solve(self, x0, disks=None, kappa=0.0, v_ref: float = SPEED_REF, guess: np.ndarray | None = None,
              ) -> NMPCSolution:
        """Solve from state ``x0`` (7,) with disks ``(n_disks, 3)`` rows ``(s_c m, d_c m, moving 0/1)``.

        Parameters
        ----------
        x0 : array_like, shape (7,)
            ``(s, d, mu, v, delta, a, omega)``.
        disks : array_like, shape (n_disks, 3)
        kappa : float or array_like, shape (N,)
            Road curvature per stage (1/m).
        v_ref : float
            Reference speed (m/s).
        guess : ndarray, optional
            Primal start (e.g. :meth:`shift` of the previous solution); default :meth:`initial_guess`.

        Returns
        -------
        NMPCSolution
            Check ``solution.status.success``: a failed solve is returned (with its status), never hidden.
        """
        start = time.perf_counter()
        x0 = self._check_x0(x0)
        p = self.parameters(kappa, disks if disks is not None else np.zeros((0, 3)), v_ref)
        lbx, ubx = self._lbx.copy(), self._ubx.copy()
        lbx[:_NX] = ubx[:_NX] = x0                                                  # initial state
        if guess is not None:
            guess = np.asarray(guess, dtype=float)
            if guess.shape != self._lbx.shape:
                raise ValueError(f"guess must have shape {self._lbx.shape}, got {guess.shape}")
            guess = np.clip(guess, lbx, ubx)
        attempts = [(self._solver_name, guess)]                                   # None: cold start
        if self._fallback_name:
            attempts += [(self._fallback_name, guess)] + ([(self._fallback_name, None)] if guess is not None else [])
        for i, (name, w0) in enumerate(attempts):
            if w0 is None:
                w0 = self.initial_guess(x0, p[: self._cfg.horizon])
            res = self._solvers[name](x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=self._lbg, ubg=self._ubg)
            stats = self._solvers[name].stats()
            w = np.asarray(res["x"]).ravel()
            violation = self._violation(w, p, lbx, ubx)
            ok = bool(stats.get("success", False)) and violation <= VIOLATION_TOL and np.all(np.isfinite(w))
            if ok or i == len(attempts) - 1:
                X, U = self._unpack(w)
                status = SolveStatus(ok, name, str(stats.get("return_status", "")), int(stats.get("iter_count", -1)),
                                     time.perf_counter() - start, violation, i > 0)
                return NMPCSolution(U[0].copy(), X, U, status)
        raise AssertionError("unreachable")  # pragma: no cover

    def _violation(self, w, p, lbx, ubx) -> float:
        g = np.asarray(self._g_fn(w, p)).ravel()
        viol = np.concatenate([self._lbg - g, g - self._ubg, lbx - w, w - ubx])
        return float(np.max(viol, initial=0.0))

    # ------------------------------------------------------------------ checks
    def _check_x0(self, x0) -> np.ndarray:
        x0 = np.asarray(x0, dtype=float).ravel()
        if x0.shape != (_NX,) or not np.all(np.isfinite(x0)):
            raise ValueError(f"x0 must be 7 finite numbers (s, d, mu, v, delta, a, omega), got {x0}")
        return x0

    def _check_kappa(self, kappa) -> np.ndarray:
        kappa = np.broadcast_to(np.asarray(kappa, dtype=float), (self._cfg.horizon,)).copy()
        if not np.all(np.isfinite(kappa)):
            raise ValueError("kappa must be finite")
        return kappa

    def _check_disks(self, disks) -> np.ndarray:
        disks = np.asarray(disks, dtype=float).reshape(-1, 3) if np.size(disks) else np.zeros((0, 3))
        if disks.shape != (self._cfg.n_disks, 3):
            raise ValueError(f"disks must have shape ({self._cfg.n_disks}, 3) rows (s_c, d_c, moving), "
                             f"got {disks.shape}")
        if not np.all(np.isfinite(disks)):
            raise ValueError("disks must be finite")
        return disks


def _compiled_library(solver: ca.Function, cache_dir) -> Path | None:
    """Generate C for the NLP functions of ``solver`` and build it with the package's verified compiler driver.

    The library lives in the private per-user cache of :func:`hocbf._compiled.build_library` (or ``cache_dir``,
    which must be private too), named by the sha256 of source, compiler and flags, and verified before it is used.
    Returns None after one warning when no compiler is available, compiling fails or the cache is unusable.
    """
    with tempfile.TemporaryDirectory() as tmp:
        source = Path(tmp) / "nmpc_nlp.c"
        cwd = os.getcwd()
        try:
            os.chdir(tmp)
            solver.generate_dependencies(source.name)
        finally:
            os.chdir(cwd)
        text = source.read_text()
    try:
        return build_library(text, "nmpc_nlp", flags=_CFLAGS, directory=cache_dir)
    except CompileError as error:
        warn_fallback(error, purpose="the compiled NMPC", fallback="the CasADi virtual machine", stacklevel=4)
        return None
