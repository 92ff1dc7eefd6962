"""The CLF's repr: one rate bare, several as a list, class-K functions named when not linear."""

import casadi as ca

from hocbf import CLF, ControlAffineSystem, power


def _double_integrator():
    p, v, u = (ca.SX.sym(n) for n in ("p", "v", "u"))
    return ControlAffineSystem.from_dynamics([p, v], [u], [v, u]), p, v


def test_repr_shows_one_rate_bare_and_several_as_a_list():
    di, p, v = _double_integrator()
    assert repr(CLF(di, (v - 3) ** 2, rate=0.5, slack_weight=2.0, name="speed")) == (
        "CLF('speed', V=sq((v-3)), rate=0.5, slack_weight=2)")
    assert repr(CLF(di, (p - 1) ** 2, rate=[1.0, 2.0])) == "CLF('clf', V=sq((p-1)), rate=[1, 2], slack_weight=1)"
    assert repr(CLF(di, (p - 1) ** 2, rate=[1.0, "k"], class_k=[power(3), power(3)])) == (
        "CLF('clf', V=sq((p-1)), rate=[1, k], class_k=[psi^3, psi^3], slack_weight=1)")
