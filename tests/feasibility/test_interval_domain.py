"""The feasibility interval wrapper passes the domain handling through to the core evaluator."""

import casadi as ca
import numpy as np
import pytest

import feasibility.interval as fzi


@pytest.mark.parametrize("domain, expected", [("clip", (0.0, 1.0)), ("strict", (np.nan, np.nan))])
def test_domain_reaches_the_core_evaluator(domain, expected):
    # sqrt over [-1, 1]: "clip" encloses it over [0, 1] (so [0, 1]); "strict" refuses the part outside (NaN)
    x = ca.SX.sym("x")
    fn = ca.Function("f", [x], [ca.sqrt(x)])
    for lo, hi in (fzi.IntervalFunction(fn, domain)([np.array([[-1.0]])], [np.array([[1.0]])])[0],
                   fzi.interval_eval(fn, np.array([[-1.0]]), np.array([[1.0]]), domain=domain)[0]):
        np.testing.assert_allclose([lo[0, 0], hi[0, 0]], expected, atol=1e-15)


def test_unknown_domain_is_refused():
    x = ca.SX.sym("x")
    with pytest.raises(ValueError, match="domain must be one of"):
        fzi.IntervalFunction(ca.Function("f", [x], [x]), "loose")
