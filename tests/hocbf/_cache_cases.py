"""The closed-form cases of the compile-cache tests (a helper module: the tests and their subprocesses import it).

A one-row safety filter, ``u = u_ref + max(0, -(a . u_ref + c)) / |a|^2 a`` with ``a = (1, 2)``, ``c = 1``, as a
CasADi Function, and a two-control QP for the compiled kernel.
"""

import casadi as ca
import numpy as np
import torch

__all__ = ["U_REF", "U_SAFE", "projection", "qp"]

U_REF = np.array([-3.0, 0.0])   #: the reference control of the probe
U_SAFE = np.array([-2.6, 0.8])  #: its filtered value: a . u_ref + c = -2, so u = u_ref + (2 / 5) a


def projection() -> ca.Function:
    """The one-row filter as ``cache_probe(u_ref) -> u``."""
    u_ref = ca.SX.sym("u_ref", 2)
    a = ca.DM([1.0, 2.0])
    step = ca.fmax(0, -(ca.dot(a, u_ref) + 1.0)) / ca.dot(a, a)
    return ca.Function("cache_probe", [u_ref], [u_ref + step * a], ["u_ref"], ["u"])


def qp():
    """min 1/2 |u|^2 - 2 u1 - 2 u2 s.t. u1 + u2 <= 1: u = (0.5, 0.5), multiplier 1.5 (u = -F - G^T lam)."""
    f64 = torch.float64
    return (torch.eye(2, dtype=f64)[None], torch.tensor([[-2.0, -2.0]], dtype=f64),
            torch.tensor([[[1.0, 1.0]]], dtype=f64), torch.tensor([[1.0]], dtype=f64))
