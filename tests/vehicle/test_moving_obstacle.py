"""``examples.moving_obstacle``: the closed loop with the time-varying HOCBF stays safe, the static one does not."""

from examples import moving_obstacle as mo


def test_moving_obstacle_closed_loop_stays_safe_only_with_the_time_terms():
    moving = mo.simulate(moving=True, duration=4.0, dt=2e-3)
    assert set(moving.statuses) == {"optimal"}
    assert moving.b.min() >= 0.0
    assert moving.b.min() < 0.6        # the row was active: the disk came close
    static = mo.simulate(moving=False, duration=4.0, dt=2e-3)
    assert static.b.min() < -0.1       # ignoring dc/dt lets the disk run into the vehicle
