"""The constraint row ``A(x, theta) u + c(x, theta) >= 0`` that HOCBFs, CLFs and feasibility constraints share.

A :class:`Row` is one affine condition on the controls ``u`` (q,) of a
:class:`~hocbf.system.ControlAffineSystem` at the state ``x`` (n,), with named parameters ``theta``. Subclasses
build their expressions and fill three hooks, :attr:`Row.A`, :attr:`Row.c` and :attr:`Row.value` (the state
function the row protects or drives), plus :meth:`Row._outputs` (what :attr:`Row.function` returns); the base
derives the CasADi Function, the parameter packing, :meth:`Row.evaluate` and :meth:`Row.margin` from them.

A row's parameters are declared symbols, each passed by its own name: scalars, vectors and matrices
(``casadi.SX.sym("obstacles", 3, 2)`` is one parameter ``"obstacles"`` whose value is a (3, 2) array);
:attr:`Row.param_names` has one entry per parameter, :attr:`Row.param_shapes` the shape of each, and
:attr:`Row.theta` stacks their entries into one flat vector, the scalars first, each vector and matrix row-major.

A row is *hard* (``slack_weight is None``: HOCBFs, feasibility constraints) or *relaxed* (a CLF: the QP adds a
slack ``delta >= 0`` with the objective term ``1/2 slack_weight delta^2`` and the row reads
``A u + c + delta >= 0``). :class:`hocbf.ConstraintSet` stacks any rows of one system; the safety filter relaxes
exactly the rows that carry a slack weight.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from functools import cached_property

import casadi as ca
import numpy as np

from hocbf import _symbols as sym
from hocbf import _validation as val
from hocbf._params import pack
from hocbf.system import ControlAffineSystem

__all__ = ["Row", "MESSAGES"]

MESSAGES = {
    "system": "system must be a ControlAffineSystem, got {got}",
    "slack_weight": "slack_weight of {label} must be a finite number > 0, got {got}",
}


class Row(sym.Parametrised, ABC):
    """One row ``A(x, theta) u + c(x, theta) >= 0`` of a control-affine system (abstract).

    Parameters
    ----------
    system : ControlAffineSystem
        The system whose controls the row constrains.
    name : str
        Row name (unique within a :class:`hocbf.ConstraintSet`).

    Notes
    -----
    A subclass calls ``super().__init__(system, name)`` first, builds its expressions, then
    :meth:`_set_params` with every parameter symbol they use besides the states (scalars, or vector and
    matrix symbols declared whole); it implements :attr:`A`, :attr:`c`,
    :attr:`value` and, when its Function returns more than ``(A, c, value)``, :meth:`_outputs`. Rows are
    immutable: the Functions are built once, on first use.
    """

    #: what the row is, in messages (``"barrier 'wall'"``)
    kind = "row"

    def __init__(self, system: ControlAffineSystem, name: str):
        if not isinstance(system, ControlAffineSystem):
            raise TypeError(MESSAGES["system"].format(got=type(system).__name__))
        self._system, self._name = system, str(name)
        self._layout = sym.merge_params((), self.label)
        self._positive: dict[str, tuple[str, str]] = {}
        self._slack_weight: float | None = None

    # --- hooks -----------------------------------------------------------------------------------
    @property
    @abstractmethod
    def A(self) -> ca.SX:
        """Coefficients of ``u``, shape (1, q)."""

    @property
    @abstractmethod
    def c(self) -> ca.SX:
        """The part of the row free of ``u``, scalar; the row is ``A u + c >= 0``."""

    @property
    @abstractmethod
    def value(self) -> ca.SX:
        """The scalar state function the row is about (a barrier ``b``, a Lyapunov function ``V``, ``b_F``)."""

    def _outputs(self) -> tuple[tuple[str, ca.SX, str], ...]:
        """``(name, expression, kind)`` of each output of :attr:`function`; kind: ``"row"``, ``"scalar"``, ``"vector"``.

        :meth:`evaluate` returns a ``"scalar"`` output as a float and the others as flat arrays.
        """
        return (("A", self.A, "row"), ("c", self.c, "scalar"), ("value", self.value, "scalar"))

    # --- set-up for subclasses ---------------------------------------------------------------------
    def _set_params(self, symbols, positive: dict[str, tuple[str, str]] | None = None) -> None:
        """Declare the parameters and those that must be > 0 (scalars, named in ``positive``).

        ``symbols``: scalar SX symbols, vector or matrix symbols made by ``casadi.SX.sym(name, r, c)`` (one
        parameter each) or :class:`hocbf._symbols.Param` entries; one name means one symbol.
        """
        self._layout = sym.merge_params(sym.as_params(list(symbols), self.label), f"parameters of {self.label}")
        sym.check_unique(self._system.state_names + self._system.control_names + self._layout.names, self.label)
        self._positive = dict(positive or {})

    def _set_slack_weight(self, weight) -> None:
        """Make the row relaxed, with the objective term ``1/2 weight delta^2`` (``weight`` finite, > 0)."""
        value = float(weight)
        if not (np.isfinite(value) and value > 0):
            raise ValueError(MESSAGES["slack_weight"].format(label=self.label, got=weight))
        self._slack_weight = value

    # --- structure ---------------------------------------------------------------------------------
    @property
    def name(self) -> str:
        return self._name

    @property
    def label(self) -> str:
        """The row in messages: its kind and name, e.g. ``"barrier 'wall'"``."""
        return f"{self.kind} {self._name!r}"

    @property
    def system(self) -> ControlAffineSystem:
        return self._system

    @property
    def positive_params(self) -> dict[str, tuple[str, str]]:
        """Parameters that must be > 0 when evaluated (symbolic penalties, rates): ``{name: (what it is, why)}``."""
        return dict(self._positive)

    @property
    def slack_weight(self) -> float | None:
        """Weight ``w`` of the QP term ``1/2 w delta^2`` of a relaxed row; None for a hard row."""
        return self._slack_weight

    # --- numeric -----------------------------------------------------------------------------------
    @cached_property
    def function(self) -> ca.Function:
        """CasADi Function ``(x (n,), theta (k,)) -> outputs`` (by default ``A (1, q), c, value``)."""
        outputs = self._outputs()
        return ca.Function(self._name, [self._system.x, self.theta], [expr for _, expr, _ in outputs],
                           ["x", "theta"], [name for name, _, _ in outputs])

    @cached_property
    def _margin_function(self) -> ca.Function:
        u = self._system.u
        return ca.Function(f"{self._name}_margin", [self._system.x, u, self.theta], [ca.mtimes(self.A, u) + self.c],
                           ["x", "u", "theta"], ["margin"])

    def params_vector(self, values):
        """Parameter values as the flat ``theta``: shape (k,) or (B, k) (a mapping names each parameter).

        Parameters
        ----------
        values : None, mapping or array_like, shape (k,) or (B, k)
            By name (a value of the parameter's shape each, :attr:`param_shapes`, or a batch of them with a leading
            axis), or already flat, ordered like :attr:`param_names` with each vector and matrix row-major.
        """
        return pack(values, self._layout.names, self.label, shapes=self._layout.shapes)

    def _point(self, x, params) -> tuple[np.ndarray, np.ndarray]:
        system = self._system
        x = val.one_vector(x, system.n_states, "x", system.state_names)
        theta = self.params_vector(params)
        theta = val.one_vector(theta, self.theta.shape[0], "params", self.param_entry_labels)
        return x, theta

    def evaluate(self, x, params=None) -> tuple:
        """The outputs of :attr:`function` at one state.

        Parameters
        ----------
        x : array_like, shape (n,)
            One state; a batch is refused (:class:`~hocbf.errors.ShapeError`).
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`.

        Returns
        -------
        tuple
            One entry per output (see :meth:`_outputs`): floats for scalars, flat arrays otherwise.
        """
        out = self.function(*self._point(x, params))
        out = out if isinstance(out, tuple) else (out,)
        return tuple(float(v) if kind == "scalar" else np.asarray(v).ravel()
                     for v, (_, _, kind) in zip(out, self._outputs()))

    def margin(self, x, u, params=None) -> float:
        """``A(x) u + c(x)`` at one state and control: ``>= 0`` when ``u`` satisfies the row (row units).

        For a relaxed row, ``max(0, -margin)`` is the slack ``delta`` the control needs.

        Parameters
        ----------
        x : array_like, shape (n,)
            One state.
        u : array_like, shape (q,)
            One control (units of the controls).
        params : mapping or array_like, shape (k,), optional
            Values of :attr:`param_names`.
        """
        x, theta = self._point(x, params)
        u = val.one_vector(u, self._system.n_controls, "u", self._system.control_names)
        return float(self._margin_function(x, u, theta))
