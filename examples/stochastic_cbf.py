"""A stochastic CBF: a planar single integrator under Brownian noise kept in a disk, against the exit bound.

``dx = u dt + s dW`` (``x, u`` in R^2, ``W`` a 2-D Wiener process), safe set ``h = r^2 - |x|^2 >= 0`` (so
``h <= h_sup = r^2``). By hand, ``L h = -2 x.u + 1/2 tr(s^2 I (-2 I)) = -2 x.u - 2 s^2`` and the row is
``-2 x.u - 2 s^2 + lambda h >= 0``. A nominal push ``u_ref`` drives the state towards the boundary; the filter
keeps it in with probability at least ``1 - bound``, ``bound = 1 - (h(x_0) / r^2) exp(-lambda T)``
(:func:`hocbf.stochastic.exit_probability_bound`). Euler-Maruyama with a fine step; exits are checked at every step.
Run ``python -m examples.stochastic_cbf [--paths 20000]``.
"""

from __future__ import annotations

import argparse
from typing import NamedTuple

import casadi as ca
import numpy as np

from hocbf import ConstraintSet, ControlAffineSystem
from hocbf.filter import SafetyFilter
from hocbf.stochastic import StochasticCBF, exit_probability_bound

__all__ = ["RADIUS", "NOISE", "RATE", "PUSH", "HORIZON", "DT", "system", "row", "MonteCarlo", "monte_carlo", "main"]

RADIUS = 1.0          #: r, radius of the safe disk (m)
NOISE = 0.5           #: s, noise intensity (m / sqrt(s)) per axis
RATE = 1.0            #: lambda, penalty of the linear class-K term (1/s)
PUSH = (2.0, 0.0)     #: u_ref (m/s), pushes towards the boundary
HORIZON = 1.0         #: T (s)
DT = 1e-3             #: Euler-Maruyama step and control period (s)


def system() -> ControlAffineSystem:
    """``x' = u`` in the plane (states ``x1, x2``, controls ``u1, u2``); the noise enters through the row's sigma."""
    x1, x2, u1, u2 = (ca.SX.sym(n) for n in ("x1", "x2", "u1", "u2"))
    return ControlAffineSystem.from_dynamics([x1, x2], [u1, u2], [u1, u2], name="si2")


def row(si: ControlAffineSystem, noise: float = NOISE, rate: float = RATE) -> StochasticCBF:
    """The stochastic CBF row of the disk (sigma = ``noise`` I)."""
    return StochasticCBF(si, RADIUS**2 - ca.sumsqr(si.x), sigma=noise * ca.SX.eye(2), penalty=rate, name="disk")


class MonteCarlo(NamedTuple):
    """Result of :func:`monte_carlo`.

    Attributes
    ----------
    exit_fraction : float
        Fraction of paths that left the disk within the horizon.
    stderr : float
        Its binomial standard error.
    bound : float
        :func:`~hocbf.stochastic.exit_probability_bound` at ``x0``.
    paths : int
        Number of paths.
    statuses : frozenset of str
        Every status the filter reported.
    """

    exit_fraction: float
    stderr: float
    bound: float
    paths: int
    statuses: frozenset


def monte_carlo(paths: int = 2000, dt: float = DT, x0=(0.0, 0.0), seed: int = 0, noise: float = NOISE,
                rate: float = RATE, horizon: float = HORIZON) -> MonteCarlo:
    """Simulate ``paths`` closed loops under the filter (one batched filter call per step) and count exits.

    Parameters
    ----------
    paths : int
        Number of sample paths.
    dt : float
        Step (s).
    x0 : array_like, shape (2,)
        Initial state, inside the disk (m).
    seed : int
        Seed of the noise.
    noise, rate, horizon : float
        ``s`` (m / sqrt(s)), ``lambda`` (1/s) and ``T`` (s).
    """
    si = system()
    safe = SafetyFilter(ConstraintSet([row(si, noise, rate)]))
    rng = np.random.default_rng(seed)
    x = np.tile(np.asarray(x0, dtype=float), (paths, 1))
    alive = np.ones(paths, dtype=bool)
    statuses: set[str] = set()
    for _ in range(int(round(horizon / dt))):
        u, info = safe.filter_batch(x[alive], np.asarray(PUSH))
        statuses.update(str(s) for s in set(info.status))
        x[alive] += u * dt + noise * np.sqrt(dt) * rng.standard_normal((int(alive.sum()), 2))
        alive &= (x**2).sum(axis=1) < RADIUS**2
    p = 1.0 - alive.mean()
    h0 = RADIUS**2 - float(np.sum(np.square(x0)))
    bound = exit_probability_bound(h0, RADIUS**2, rate, horizon)
    return MonteCarlo(float(p), float(np.sqrt(p * (1 - p) / paths)), bound, paths, frozenset(statuses))


def main(argv=None) -> MonteCarlo:
    """Print the exit fraction against the bound."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--paths", type=int, default=2000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    mc = monte_carlo(args.paths, seed=args.seed)
    print(f"exit fraction {mc.exit_fraction:.4f} +- {mc.stderr:.4f} (1 s.e., {mc.paths} paths) <= bound {mc.bound:.4f}")
    return mc


if __name__ == "__main__":
    main()
