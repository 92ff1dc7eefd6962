"""``run_tasks``: the same results in this process, in local workers and as Ray tasks; bad arguments fail early."""

import sys

import pytest

from examples.vehicle.sim.executors import MESSAGES, run_tasks

TASKS = [(i, i + 3) for i in range(7)]
PRODUCTS = {i: i * (i + 3) for i in range(7)}


def _product(a, b):
    """A plain module-level function (Ray remotes functions, not builtins)."""
    return a * b


def test_inline_runs_in_order_and_local_workers_give_the_same_results():
    assert list(run_tasks(_product, TASKS)) == list(PRODUCTS.items())
    assert dict(run_tasks(_product, TASKS, workers=2)) == PRODUCTS


def test_no_tasks_start_nothing():
    assert list(run_tasks(_product, [], workers=2, executor="ray")) == []


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"executor": "dask"}, MESSAGES["executor"].format(choices=("local", "ray"), got="dask")),
    ({"workers": 0}, MESSAGES["workers"].format(got=0)),
    ({"workers": 1.5}, MESSAGES["workers"].format(got=1.5)),
    ({"workers": True}, MESSAGES["workers"].format(got=True)),
])
def test_bad_arguments_are_refused_before_any_work(kwargs, message):
    with pytest.raises(ValueError) as err:
        run_tasks(_product, TASKS, **kwargs)
    assert str(err.value) == message


def test_ray_executor_without_ray_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)             # import ray raises ImportError
    with pytest.raises(ImportError, match=r"pip install 'ray\[default\]'"):
        list(run_tasks(_product, TASKS, executor="ray"))


def test_ray_executor_gives_the_local_results_and_stops_the_instance_it_started():
    ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'ray[default]')")
    assert dict(run_tasks(_product, TASKS, workers=2, executor="ray")) == PRODUCTS
    assert not ray.is_initialized()
