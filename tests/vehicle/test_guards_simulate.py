"""The simulator's promises a user reads results by: the between-samples path against an independent integration,
coarse sub-steps, the refusal of a model it cannot drive, the crash threshold at equality, and the progress bar's
counts."""

import casadi as ca
import numpy as np
import pytest
from scipy.integrate import solve_ivp

import examples.vehicle.sim.simulate as sim
from examples.vehicle.model import layer_model
from examples.vehicle.sim.simulate import ControlStep, simulate
from hocbf import ControlAffineSystem
from tests.vehicle._batches import straight_batch


class _Hold:
    """One constant control for every episode (test helper)."""

    name, status_names = "hold", {0: "optimal"}

    def __init__(self, u=(0.0, 0.0), system=None):
        self.system, self._u = system or layer_model(), np.asarray(u, dtype=float)

    def reset(self, scenarios):
        pass

    def __call__(self, x, ctx, active):
        n = len(active)
        return ControlStep(np.tile(self._u, (n, 1)), np.zeros(n, dtype=int), np.zeros(n), {})


#: heading slightly right of the road at d = -1 m, steering left at 0.5 rad/s: |d| peaks 56 ms into step 1
_SWERVE = straight_batch([[0.0, -1.0, -0.05, 10.0, 0.0]], [None])


def _exact_lateral(traj, t, times):
    """``d`` (m) at ``times`` (s after sample ``t``) from sample ``t`` under the held control, by DOP853 at 1e-13."""
    system = layer_model()
    f = ca.Function("f", [system.x, system.u, system.theta], [system.x_dot])
    u = traj.controls[0, t]
    sol = solve_ivp(lambda _, z: np.asarray(f(z, u, 0.0)).ravel(), (0.0, traj.dt), traj.states[0, t],
                    t_eval=times, method="DOP853", rtol=1e-13, atol=1e-13)
    return sol.y[1]


def test_between_samples_lane_margin_follows_the_exact_path():
    """At the default 1 ms sub-step the between-samples margin ``2 - max |d|`` is the exact path's to 1e-9 m (the
    knots' Hermite error is ~1e-11 m); the peak of |d| lies strictly between the samples, about 4 mm past them."""
    traj = simulate(_SWERVE, _Hold([0.0, 0.5]), steps=2)
    inside = _exact_lateral(traj, 1, np.arange(1, 100) * 1e-3)
    d = np.concatenate([traj.states[0, 1:2, 1], inside, traj.states[0, 2:3, 1]])
    assert np.argmax(np.abs(d)) not in (0, d.size - 1)
    assert abs(traj.lane_between[0, 1] - (2.0 - np.abs(d).max())) < 1e-9
    assert 2.0 - np.abs(traj.states[0, 1:3, 1]).max() - traj.lane_between[0, 1] > 3e-3


def test_a_sub_step_coarser_than_the_knots_still_checks_between_samples():
    """``check_dt`` = 30 ms is more than twice the 10 ms knots: the knots themselves are checked (every 10 ms)."""
    traj = simulate(_SWERVE, _Hold([0.0, 0.5]), steps=2, check_dt=0.03)
    d = _exact_lateral(traj, 1, np.arange(1, 10) * 1e-2)
    expected = min(2.0 - np.abs(d).max(), 2.0 - np.abs(traj.states[0, 1:3, 1]).max())
    assert abs(traj.lane_between[0, 1] - expected) < 1e-9
    assert expected < 2.0 - np.abs(traj.states[0, 1:3, 1]).max() - 3e-3


def test_a_model_whose_road_parameter_is_not_kappa_is_refused():
    """The simulator feeds the road's curvature to the model's parameter: a model without ``kappa`` (or with its
    states in another order) would silently integrate the wrong dynamics."""
    base = layer_model()
    curv = ca.SX.sym("curv")
    renamed = ControlAffineSystem(base.x, base.u, ca.substitute(base.f, base.theta, curv),
                                  ca.substitute(base.g, base.theta, curv), params=[curv])
    with pytest.raises(ValueError, match=r"system must have states \(s, d, mu, v, delta, \.\.\.\) and parameter "
                                         r"kappa"):
        simulate(_SWERVE, _Hold(system=renamed), steps=1)


def test_an_overlap_equal_to_the_threshold_is_not_a_crash():
    """A crash needs *more* than ``crash_overlap``: an ego at rest overlapping its neighbour by exactly the threshold
    runs to the step limit; a threshold just below ends it at step 0."""
    sc = straight_batch([[10.0, 0.0, 0.0, 0.0, 0.0]], [(10.0, 1.88)])
    frac = simulate(sc, _Hold(), steps=1, check_dt=None).overlap[0, 0, 0]
    assert frac == pytest.approx(0.06, rel=1e-9)
    at = simulate(sc, _Hold(), steps=3, check_dt=None, crash_overlap=frac)
    assert not at.crashed[0] and at.end_step[0] == 3
    below = simulate(sc, _Hold(), steps=3, check_dt=None, crash_overlap=np.nextafter(frac, 0.0))
    assert below.crashed[0] and below.end_step[0] == 0


class _Bar:
    """Records what the simulator shows on its progress bar (test helper)."""

    def __init__(self):
        self.n, self.shown, self.closed = 0, [], False

    def update(self, k):
        self.n += k

    def set_postfix(self, **counts):
        self.shown.append((self.n, counts))

    def close(self):
        self.closed = True


def test_the_progress_bar_counts_steps_crashes_and_lane_departures(monkeypatch):
    """Three episodes: a crash at step 7, a lane departure at step 6 and one that runs all 12 steps; after step
    ``t`` the bar shows ``t`` steps done and the episodes still running, crashed and off the lane at that time."""
    bars = []
    monkeypatch.setattr(sim, "_progress", lambda total, name: bars.append(_Bar()) or bars[-1])
    sc = straight_batch([[-1.0, 0.0, 0.0, 10.0, 0.0], [0.0, 0.0, 0.6, 6.0, 0.0], [10.0, 0.0, 0.0, 0.0, 0.0]],
                        [(10.0, 0.0), None, None])
    traj = simulate(sc, _Hold(), steps=12, check_dt=None, progress=True)
    np.testing.assert_array_equal(traj.end_reason, [1, 2, 0])
    np.testing.assert_array_equal(traj.end_step, [7, 6, 12])
    (bar,) = bars
    assert bar.closed and bar.n == 12
    expected = []
    for t in range(1, 13):
        ended = (traj.end_step <= t) & (traj.end_reason != 0)
        expected.append((t, {"active": int((~ended).sum()), "crashed": int((ended & (traj.end_reason == 1)).sum()),
                             "off_lane": int((ended & (traj.end_reason == 2)).sum())}))
    assert bar.shown == expected
