"""A Gymnasium wrapper that puts a :class:`~hocbf.SafetyFilter` between an agent and any environment.

The agent's action is the reference control ``u_ref``; the environment receives the filtered control, the
solution of the CBF-QP at the environment's current state. This module needs gymnasium
(``pip install "hocbf[gym]"``); ``import hocbf`` does not import it.

Examples
--------
>>> from hocbf.gym import SafetyFilterWrapper                          # doctest: +SKIP
>>> env = SafetyFilterWrapper(VehicleEnv(), constraints)               # doctest: +SKIP
>>> obs, info = env.reset(seed=0)                                      # doctest: +SKIP
>>> obs, reward, terminated, truncated, info = env.step(agent(obs))    # doctest: +SKIP
>>> info["safety"]["status"], info["safety"]["margin"]                 # doctest: +SKIP
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from hocbf._extras import require
from hocbf.constraints import ConstraintSet
from hocbf.errors import NameMismatchError, NonFiniteInputError, ShapeError
from hocbf.filter import SafetyFilter

gymnasium = require("gymnasium", feature="hocbf.gym")

__all__ = ["MESSAGES", "SafetyFilterWrapper"]

MESSAGES = {
    "filter": "safety_filter must be a SafetyFilter or a ConstraintSet, got {got}",
    "options": "filter options {names} apply only when the filter is built from a ConstraintSet; pass them to "
               "SafetyFilter instead",
    "action_space": "env.action_space must be a gymnasium.spaces.Box of shape ({q},) (one entry per control "
                    "{controls} of the filter's system), got {space}",
    "action_shape": "action must have shape ({q},) (controls {controls}), got shape {shape}",
    "action_finite": "action contains NaN or inf at {where} (controls {controls}); the filter needs a finite "
                     "reference control",
    "state": "the environment's info has no 'state' entry; pass state=callable(env) -> array (n,), or return "
             "info['state'] from reset() and step()",
    "params": "the environment's info has no 'params' entry for the filter's parameters {names}; pass "
              "params=callable(env) -> mapping or array (k,), or return info['params'] from reset() and step()",
    "params_missing": "info['params'] lacks the filter's parameters {missing} (it has {got})",
}


class SafetyFilterWrapper(gymnasium.Wrapper):
    """Filter every action of an agent through a CBF-QP before the environment sees it.

    At each :meth:`step` the agent's action is taken as ``u_ref``, the filter solves
    ``min 1/2 (u - u_ref)^T H (u - u_ref)  s.t.  A(x, theta) u + c(x, theta) >= 0, u_min <= u <= u_max`` at the
    environment's current true state ``x``, and the environment steps with the safe ``u``.

    Parameters
    ----------
    env : gymnasium.Env
        Any environment whose action space is a ``Box`` of shape ``(q,)``, one entry per control of the filter's
        system, in the order of its ``control_names``.
    safety_filter : SafetyFilter or ConstraintSet
        A ready :class:`~hocbf.SafetyFilter`, or the rows to build one from: then
        ``SafetyFilter(rows, u_min=env.action_space.low, u_max=env.action_space.high, infeasible="relax",
        **filter_options)``, so an infeasible QP returns the least-violating control with status ``"relaxed"``
        (never ``"optimal"``).
    state : callable, optional
        ``state(env) -> array (n,)``: the current state (units and order of the system's states). Default: the
        ``info["state"]`` the environment returned from its last ``reset`` or ``step``.
    params : callable, optional
        ``params(env) -> mapping or array (k,)``: the filter's parameter values at the current state. Default:
        ``info["params"]`` of the last ``reset`` or ``step``, a mapping from which the filter's
        ``param_names`` are taken (other keys are ignored; a vector or matrix parameter as an array of its
        shape), or the flat array of :meth:`hocbf.SafetyFilter.params_vector`. Not needed when the filter has no
        parameters.
    **filter_options
        Passed to :class:`~hocbf.SafetyFilter` when it is built here (``H``, ``solver``, ``infeasible``, ...);
        with a ready filter they raise :class:`TypeError`.

    Notes
    -----
    ``step`` returns the environment's own ``(obs, reward, terminated, truncated, info)`` with
    ``info["safety"]`` added: a dict with ``u_ref`` (q,) the agent's action, ``u`` (q,) the applied control,
    ``status`` (a :class:`hocbf.qp.Status`, equal to ``"optimal"``, ``"relaxed"`` or ``"infeasible"``),
    ``modified`` (bool), ``rows`` (the row
    names), ``barrier`` (r,) the barrier values ``b(x)``, ``margin`` (r,) ``A u + c`` at the applied control and
    ``slack`` (r,) the relaxation's row violations, all at the state before the step. Errors of the filter
    (:class:`~hocbf.errors.InfeasibleQPError` with ``infeasible="raise"``, NaN rows, a solver failure) propagate:
    no unfiltered action reaches the environment. The control is cast to the action space's dtype; use a
    float64 ``Box`` to apply it unrounded.
    """

    def __init__(self, env, safety_filter, *, state: Callable[[Any], Any] | None = None,
                 params: Callable[[Any], Any] | None = None, **filter_options):
        super().__init__(env)
        if isinstance(safety_filter, ConstraintSet):
            rows = safety_filter
        elif isinstance(safety_filter, SafetyFilter):
            if filter_options:
                raise TypeError(MESSAGES["options"].format(names=sorted(filter_options)))
            rows = safety_filter.constraints
        else:
            raise TypeError(MESSAGES["filter"].format(got=type(safety_filter).__name__))
        self._controls = rows.system.control_names
        space = env.action_space
        if not (isinstance(space, gymnasium.spaces.Box) and space.shape == (len(self._controls),)):
            raise ShapeError(MESSAGES["action_space"].format(q=len(self._controls), controls=list(self._controls),
                                                             space=space))
        if isinstance(safety_filter, ConstraintSet):
            options = {"u_min": space.low, "u_max": space.high, "infeasible": "relax", **filter_options}
            safety_filter = SafetyFilter(rows, **options)
        self._filter = safety_filter
        self._state_fn, self._params_fn = state, params
        self._info: Mapping = {}

    @property
    def safety_filter(self) -> SafetyFilter:
        """The filter between the agent and the environment."""
        return self._filter

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Reset the environment; its ``info`` is kept as the source of ``state`` and ``params``.

        Parameters
        ----------
        seed : int, optional
            Passed to the environment's ``reset``.
        options : dict, optional
            Passed to the environment's ``reset``.
        """
        obs, info = self.env.reset(seed=seed, options=options)
        self._info = info
        return obs, info

    def step(self, action):
        """Filter ``action`` (the agent's ``u_ref``, shape (q,)) at the current state and step with the result.

        Parameters
        ----------
        action : array_like, shape (q,)
            The agent's reference control (units of the controls).
        """
        u_ref = self._action(action)
        u, result = self._filter.filter(self._state(), u_ref, self._params())
        obs, reward, terminated, truncated, info = self.env.step(u.astype(self.action_space.dtype))
        info = dict(info)
        info["safety"] = {
            "u_ref": u_ref, "u": u, "status": result.status, "modified": result.modified,
            "rows": self._filter.row_names, "barrier": result.b, "margin": result.margins, "slack": result.slack,
        }
        self._info = info
        return obs, reward, terminated, truncated, info

    # --- the filter's inputs ---------------------------------------------------------------------
    def _action(self, action) -> np.ndarray:
        arr = np.asarray(action, dtype=float)
        q = len(self._controls)
        if arr.shape != (q,):
            raise ShapeError(MESSAGES["action_shape"].format(q=q, controls=list(self._controls), shape=arr.shape))
        bad = np.flatnonzero(~np.isfinite(arr))
        if bad.size:
            raise NonFiniteInputError(MESSAGES["action_finite"].format(where=bad.tolist(),
                                                                       controls=list(self._controls)))
        return arr

    def _state(self):
        if self._state_fn is not None:
            return self._state_fn(self.env)
        if "state" not in self._info:
            raise NameMismatchError(MESSAGES["state"])
        return self._info["state"]

    def _params(self):
        names = self._filter.param_names
        if self._params_fn is not None:
            return self._params_fn(self.env)
        if not names:
            return None
        if "params" not in self._info:
            raise NameMismatchError(MESSAGES["params"].format(names=list(names)))
        values = self._info["params"]
        if not isinstance(values, Mapping):
            return values
        missing = [n for n in names if n not in values]
        if missing:
            raise NameMismatchError(MESSAGES["params_missing"].format(missing=missing, got=sorted(values)))
        return self._filter.params_vector({n: values[n] for n in names})
