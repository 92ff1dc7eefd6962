"""Control-affine systems ``x' = f(x, theta) + g(x, theta) u`` defined once, symbolically."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cached_property

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf import _validation as val
from hocbf._params import pack
from hocbf.errors import NameMismatchError, NotAffineError, ShapeError

__all__ = ["ControlAffineSystem"]


class ControlAffineSystem(sym.Parametrised):
    """A control-affine system ``x' = f(x, theta) + g(x, theta) u`` in CasADi SX.

    Parameters
    ----------
    states, controls : casadi.SX or sequence of casadi.SX
        Pure symbols (``casadi.SX.sym``); their names name the states and controls.
    f : casadi.SX, shape (n,)
        Drift vector field.
    g : casadi.SX, shape (n, q)
        Input matrix. It may depend on the states and parameters, never on the controls.
    params : casadi.SX or sequence of casadi.SX, optional
        Time-invariant parameters (masses, curvature, a wind vector, a mixing matrix, ...): scalar symbols
        (``casadi.SX.sym("m")``), vector and matrix symbols (``casadi.SX.sym("w", 2)``,
        ``casadi.SX.sym("M", 2, 2)``), each one parameter passed by its name as a number or an array of its shape
        (:attr:`param_shapes`), or a list of them. A ``casadi.vertcat`` of scalar symbols is a list of scalars.
        The flat :attr:`theta` holds the scalars first, then each vector and matrix row-major; the rows built
        on the system carry these parameters under the same names.
    name : str
        Name used for generated CasADi functions.

    See Also
    --------
    ControlAffineSystem.from_dynamics : build from a full ``x_dot(x, u)``, verifying affinity.

    Examples
    --------
    >>> import casadi as ca
    >>> p, v = ca.SX.sym("p"), ca.SX.sym("v")
    >>> a = ca.SX.sym("a")
    >>> sys = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
    >>> sys.state_names, sys.control_names
    (('p', 'v'), ('a',))

    A planar double integrator ``x'' = M u + w`` with a (2, 2) input matrix and a wind vector as parameters:

    >>> q, v, u = ca.SX.sym("q", 2), ca.SX.sym("v", 2), ca.SX.sym("u", 2)
    >>> M, w = ca.SX.sym("M", 2, 2), ca.SX.sym("w", 2)
    >>> plane = ControlAffineSystem(ca.vertcat(q, v), u, ca.vertcat(v, w), ca.vertcat(ca.SX(2, 2), M), params=[M, w])
    >>> plane.param_names, plane.param_shapes
    (('M', 'w'), ((2, 2), (2,)))
    >>> plane.evaluate([0, 0, 1, 0], [1, 2], {"M": [[1, 0], [0, 2]], "w": [0.5, 0]})
    array([1. , 0. , 1.5, 4. ])
    """

    def __init__(self, states, controls, f, g, params=None, name: str = "system"):
        self._x, self._state_names = sym.as_symbols(states, "states")
        self._u, self._control_names = sym.as_symbols(controls, "controls")
        declared = sym.as_params(params, "params")
        entries = tuple(e for p in declared if p.shape != () for e in p.entry_names())
        sym.check_unique(self._state_names + self._control_names + tuple(p.name for p in declared) + entries,
                         "states/controls/params")
        self._layout = sym.merge_params(declared, "params")
        n, q = self.n_states, self.n_controls
        if n == 0 or q == 0:
            raise ShapeError(f"a system needs at least one state and one control, got n={n}, q={q}")
        f = sym.as_column(f, "f")
        g = sym.as_matrix(g, "g")
        if f.shape != (n, 1):
            raise ShapeError(f"f must have shape ({n},) to match the {n} states, got {f.shape}")
        if q == 1 and g.shape == (1, n) and n != 1:
            g = g.T
        if g.shape != (n, q):
            raise ShapeError(f"g must have shape ({n}, {q}) (states x controls), got {g.shape}")
        allowed = self._state_names + self.param_entry_names
        hint = "declare it as a state or a parameter"
        sym.check_depends_only_on(f, allowed, "f", hint)
        for j, cname in enumerate(self._control_names):
            if ca.depends_on(g[:, j], self._u):
                raise NotAffineError(f"g[:, {j}] (column of control {cname!r}) depends on the controls")
        sym.check_depends_only_on(g, allowed, "g", hint)
        self._f, self._g, self._name = f, g, str(name)
        self._steps: dict[tuple[float, int], ca.Function] = {}    # rk4_step Functions of step(), by (dt, substeps)

    @classmethod
    def from_dynamics(cls, states, controls, x_dot, params=None, name: str = "system") -> ControlAffineSystem:
        """Split a full ``x_dot(x, u, theta)`` into ``f + g u``, verifying that it is affine in ``u``.

        Parameters
        ----------
        states : sequence of casadi.SX
            Distinct scalar state symbols.
        controls : sequence of casadi.SX
            Distinct scalar control symbols.
        x_dot : sequence of casadi.SX
            ``x_dot(x, u, theta)``, one entry per state.
        params : casadi.SX or sequence of casadi.SX, optional
            Parameter symbols: scalars, vectors and matrices, as in :class:`ControlAffineSystem`.
        name : str
            Name of the system.

        Raises
        ------
        NotAffineError
            Naming the state equation and the control that enter non-affinely.
        """
        x_col, state_names = sym.as_symbols(states, "states")
        u_col, control_names = sym.as_symbols(controls, "controls")
        x_dot = sym.as_column(x_dot, "x_dot")
        if x_dot.shape[0] != x_col.shape[0]:
            raise ShapeError(f"x_dot has {x_dot.shape[0]} entries but there are {x_col.shape[0]} states")
        g = ca.jacobian(x_dot, u_col)
        for i in range(g.shape[0]):
            for j in range(g.shape[1]):
                if ca.depends_on(g[i, j], u_col):
                    raise NotAffineError(
                        f"x_dot[{i}] (d{state_names[i]}/dt = {x_dot[i]}) is not affine in control "
                        f"{control_names[j]!r}: its derivative {g[i, j]} still depends on the controls"
                    )
        f = ca.substitute(x_dot, u_col, ca.DM.zeros(u_col.shape))
        return cls(x_col, u_col, ca.simplify(f), g, params=params, name=name)

    # --- read-only structure -------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self._name

    @property
    def x(self) -> ca.SX:
        """State symbols, shape (n, 1)."""
        return self._x

    @property
    def u(self) -> ca.SX:
        """Control symbols, shape (q, 1)."""
        return self._u

    @property
    def f(self) -> ca.SX:
        """Drift, shape (n, 1)."""
        return self._f

    @property
    def g(self) -> ca.SX:
        """Input matrix, shape (n, q)."""
        return self._g

    @property
    def x_dot(self) -> ca.SX:
        """``f + g u``, shape (n, 1)."""
        return self._f + ca.mtimes(self._g, self._u)

    @property
    def state_names(self) -> tuple[str, ...]:
        return self._state_names

    @property
    def control_names(self) -> tuple[str, ...]:
        return self._control_names

    @property
    def n_states(self) -> int:
        return self._x.shape[0]

    @property
    def n_controls(self) -> int:
        return self._u.shape[0]

    @property
    def n_params(self) -> int:
        """``k``, the number of entries of :attr:`theta` (a (2, 2) matrix parameter counts 4)."""
        return self.theta.shape[0]

    def state(self, name: str) -> ca.SX:
        """The symbol of state ``name``.

        Parameters
        ----------
        name : str
            A state name.
        """
        return self._x[self._index(name, self._state_names, "state")]

    def control(self, name: str) -> ca.SX:
        """The symbol of control ``name``.

        Parameters
        ----------
        name : str
            A control name.
        """
        return self._u[self._index(name, self._control_names, "control")]

    def param(self, name: str) -> ca.SX:
        """The symbol of parameter ``name``: scalar, or the whole vector or matrix symbol.

        Parameters
        ----------
        name : str
            A parameter name (one of :attr:`param_names`).
        """
        return self.param_symbols[self._index(name, self.param_names, "parameter")]

    @staticmethod
    def _index(name: str, names: Sequence[str], kind: str) -> int:
        if name not in names:
            raise NameMismatchError(f"unknown {kind} {name!r}; known: {list(names)}")
        return names.index(name)

    def __repr__(self) -> str:
        return (
            f"ControlAffineSystem({self._name!r}, states={list(self._state_names)}, "
            f"controls={list(self._control_names)}, params={list(self.param_names)})"
        )

    # --- numeric evaluation ------------------------------------------------------------------
    @cached_property
    def dynamics_function(self) -> ca.Function:
        """CasADi Function ``(x, u, theta) -> (x_dot, f, g)``."""
        return ca.Function(
            f"{self._name}_dynamics",
            [self._x, self._u, self.theta],
            [self.x_dot, self._f, self._g],
            ["x", "u", "theta"],
            ["x_dot", "f", "g"],
        )

    def params_vector(self, values: Mapping[str, object] | Sequence[float] | np.ndarray | None) -> np.ndarray:
        """Parameter values as the flat :attr:`theta`, shape (k,) (a mapping must name each parameter).

        Parameters
        ----------
        values : None, mapping or array_like, shape (k,)
            By name (a number for a scalar, an array of the parameter's shape, :attr:`param_shapes`, for a vector
            or a matrix), or already flat, ordered like :attr:`param_names` with each vector and matrix
            row-major; None when the system has no parameters.
        """
        return pack(values, self.param_names, f"system {self._name!r}", shapes=self.param_shapes)

    def _theta_value(self, params) -> np.ndarray:
        """``params`` as one flat float64 ``theta`` (k,), its entries named in messages."""
        return val.one_vector(self.params_vector(params), self.n_params, "params", self.param_entry_labels)

    def evaluate(self, x, u, params=None) -> np.ndarray:
        """``x_dot`` (n,) at one state ``x`` (n,) and control ``u`` (q,); a batch is refused (ShapeError).

        Parameters
        ----------
        x : array_like, shape (n,)
            State (units of the states).
        u : array_like, shape (q,)
            Control (units of the controls).
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`, by name or flat (:meth:`params_vector`).
        """
        x = val.one_vector(x, self.n_states, "x", self._state_names)
        u = val.one_vector(u, self.n_controls, "u", self._control_names)
        out = self.dynamics_function(x, u, self._theta_value(params))[0]
        return np.asarray(out).ravel()

    def rk4_step(self, dt: float, substeps: int = 1) -> ca.Function:
        """A zero-order-hold RK4 step ``(x, u, theta) -> x_next`` over ``dt`` seconds (``theta`` flat, (k,)).

        Parameters
        ----------
        dt : float
            Step length (s), > 0.
        substeps : int
            Number of RK4 sub-steps of length ``dt / substeps``.

        See Also
        --------
        ControlAffineSystem.step : the same step on NumPy arrays, ``params`` optional when there are none.
        """
        if not dt > 0:
            raise ValueError(f"dt must be positive, got {dt}")
        if int(substeps) < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        h = dt / int(substeps)
        theta = self.theta
        dyn = ca.Function("xdot", [self._x, self._u, theta], [self.x_dot])
        x = self._x
        for _ in range(int(substeps)):
            k1 = dyn(x, self._u, theta)
            k2 = dyn(x + h / 2 * k1, self._u, theta)
            k3 = dyn(x + h / 2 * k2, self._u, theta)
            k4 = dyn(x + h * k3, self._u, theta)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return ca.Function(
            f"{self._name}_rk4", [self._x, self._u, theta], [x], ["x", "u", "theta"], ["x_next"]
        )

    def step(self, x, u, dt: float, params=None, substeps: int = 1) -> np.ndarray:
        """The state after one zero-order-hold RK4 step of ``dt`` seconds, NumPy in and out.

        The numeric twin of :meth:`rk4_step` for one state (a batch goes through ``rk4_step(dt).map(B)``).

        Parameters
        ----------
        x : array_like, shape (n,)
            State (units of the states).
        u : array_like, shape (q,)
            Control held over the step (units of the controls).
        dt : float
            Step length (s), > 0.
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`, by name or flat (:meth:`params_vector`); leave it out when the system
            has none.
        substeps : int
            Number of RK4 sub-steps of length ``dt / substeps``.

        Returns
        -------
        ndarray, shape (n,)
            The next state, float64.

        Raises
        ------
        ShapeError, NameMismatchError
            ``x``, ``u`` or ``params`` has the wrong size or names (the message names the argument).
        NonFiniteInputError
            ``x``, ``u`` or ``params`` holds NaN or inf.

        Examples
        --------
        >>> import casadi as ca
        >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
        >>> di = ControlAffineSystem.from_dynamics([p, v], [a], [v, a])
        >>> di.step([0.0, 1.0], [2.0], dt=0.5)         # exact for a double integrator: p + v dt + a dt^2 / 2
        array([0.75, 2.  ])
        """
        key = (float(dt), int(substeps))
        if key not in self._steps:
            self._steps[key] = self.rk4_step(dt, substeps)
        args = []
        for what, check, names in (("x", lambda: val.one_vector(x, self.n_states, "x", self._state_names),
                                    self._state_names),
                                   ("u", lambda: val.one_vector(u, self.n_controls, "u", self._control_names),
                                    self._control_names),
                                   ("params", lambda: self._theta_value(params), self.param_entry_labels)):
            arr = check()
            val.finite(arr, what, names)
            args.append(arr)
        return np.asarray(self._steps[key](*args)).ravel()

    def linearize(self, x0, u0, params=None) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians ``(A, B) = (d x_dot/dx, d x_dot/du)`` at ``(x0, u0)``, shapes (n, n) and (n, q).

        Parameters
        ----------
        x0 : array_like, shape (n,)
            State to linearise at.
        u0 : array_like, shape (q,)
            Control to linearise at.
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`, by name or flat (:meth:`params_vector`).
        """
        jac = ca.Function(
            "lin", [self._x, self._u, self.theta],
            [ca.jacobian(self.x_dot, self._x), ca.jacobian(self.x_dot, self._u)],
        )
        x0 = val.one_vector(x0, self.n_states, "x0", self._state_names)
        u0 = val.one_vector(u0, self.n_controls, "u0", self._control_names)
        a, b = jac(x0, u0, self._theta_value(params))
        return np.asarray(a), np.asarray(b)

    # --- transformations -----------------------------------------------------------------------
    def dynamic_extension(self, controls: Sequence[str], new_controls: Sequence[str],
                          name: str | None = None) -> ControlAffineSystem:
        """Turn chosen controls into states driven by new controls (their time derivatives).

        The extended state is ``(x, u_e)`` with ``u_e' = v``; the remaining controls keep their
        places, followed by ``v``. The paper's 5-state layer model with controls ``(a, omega)``
        becomes the 7-state expert model with controls ``(jerk, steering acceleration)``.

        Parameters
        ----------
        controls : sequence of str
            Names of the controls that become states.
        new_controls : sequence of str
            Names for their derivatives, one per entry of ``controls``.
        name : str, optional
            Name of the extended system (``<name>_extended`` by default).
        """
        controls, new_controls = list(controls), list(new_controls)
        if len(controls) != len(new_controls) or not controls:
            raise ShapeError(
                f"need one new control name per extended control, got {controls} and {new_controls}"
            )
        idx = [self._index(c, self._control_names, "control") for c in controls]
        if len(set(idx)) != len(idx):
            raise NameMismatchError(f"controls to extend must be distinct, got {controls}")
        keep = [j for j in range(self.n_controls) if j not in idx]
        v = [ca.SX.sym(nm) for nm in new_controls]
        ue = ca.vertcat(*[self._u[j] for j in idx])
        x_new = ca.vertcat(self._x, ue)
        f_new = ca.vertcat(self._f + ca.mtimes(self._g[:, idx], ue), ca.SX(len(idx), 1))
        g_keep = ca.vertcat(self._g[:, keep], ca.SX(len(idx), len(keep))) if keep else ca.SX(x_new.shape[0], 0)
        g_v = ca.vertcat(ca.SX(self.n_states, len(idx)), ca.SX.eye(len(idx)))
        u_new = [self._u[j] for j in keep] + v
        return ControlAffineSystem(
            x_new, u_new, f_new, ca.horzcat(g_keep, g_v), params=list(self.param_symbols),
            name=name or f"{self._name}_extended",
        )

