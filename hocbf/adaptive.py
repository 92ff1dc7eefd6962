"""Class-K gains as decision variables: the optimal-decay HOCBF, whose last penalty the QP chooses.

After Zeng, Zhang, Li and Sreenath ("Safety-critical control using optimal-decay control barrier function with
guaranteed point-wise feasibility", ACC 2021), applied to the last order of the HOCBF chain: the row

``L_f psi_{m-1} + (L_g psi_{m-1}) u + omega alpha_m(psi_{m-1}) >= 0``

is affine in ``(u, omega)``, so the gain ``omega`` joins the controls as a decision variable of the QP, with its
own cost and bounds. :func:`with_gains` adds such gains to a system as controls that do not drive the dynamics
(zero columns of ``g``); the safety filter and the layer then solve for them like any control, with the weight
``H`` (the cost ``w (omega - omega_ref)^2 / 2`` through the gain's diagonal entry and ``u_ref``) and the bounds
``u_min <= omega <= u_max``. Wherever ``psi_{m-1} > 0`` and ``alpha_m(psi_{m-1}) > 0`` a large enough ``omega``
satisfies the row whatever ``u`` the bounds allow (point-wise feasibility up to the gain's upper bound); any
bounded ``omega`` keeps ``C_{m-1} = {psi_{m-1} >= 0}`` forward invariant, since at ``psi_{m-1} = 0`` the row reads
``psi_{m-1}' >= 0`` whatever ``omega`` is. The lower orders keep fixed (or symbolic) penalties.
"""

from __future__ import annotations

from collections.abc import Sequence

import casadi as ca

from hocbf import _symbols as sym
from hocbf.barrier import HOCBF, _broadcast
from hocbf.errors import NameMismatchError, RelativeDegreeError
from hocbf.lie import check_time, lie_f, relative_degree
from hocbf.system import ControlAffineSystem

__all__ = ["with_gains", "AdaptiveHOCBF", "MESSAGES"]

MESSAGES = {
    "names": (
        "gains must be a non-empty sequence of new, distinct names (not states, controls or parameters), got {got}"
    ),
    "gain": "gain {gain!r} of {label} must be a control of the system that does not drive it (see with_gains); "
            "controls: {controls}",
}


def with_gains(system: ControlAffineSystem, gains: Sequence[str], name: str | None = None) -> ControlAffineSystem:
    """The system with the class-K gains ``gains`` appended to its controls (zero columns of ``g``).

    Parameters
    ----------
    system : ControlAffineSystem
        The plant.
    gains : sequence of str
        Names of the gains (1/s for a linear class-K function).
    name : str, optional
        Name of the new system (``{name}_adaptive`` by default).

    Returns
    -------
    ControlAffineSystem
        Same states, parameters and ``f``; controls ``(u, gains)``.

    Raises
    ------
    NameMismatchError
        ``gains`` is empty, repeats a name or reuses one of the system's names.
    """
    gains = [gains] if isinstance(gains, str) else list(gains)
    taken = system.state_names + system.control_names + system.param_names + system.param_entry_names
    if not gains or len(set(gains)) != len(gains) or any(not isinstance(g, str) or g in taken for g in gains):
        raise NameMismatchError(MESSAGES["names"].format(got=gains))
    omega = [ca.SX.sym(g) for g in gains]
    u = ca.vertcat(system.u, *omega)
    g = ca.horzcat(system.g, ca.SX.zeros(system.n_states, len(gains)))
    return ControlAffineSystem(system.x, u, system.f, g, params=list(system.param_symbols),
                               name=name or f"{system.name}_adaptive")


class AdaptiveHOCBF(HOCBF):
    """An HOCBF whose last class-K gain is a control ``omega`` of the QP (optimal decay).

    ``psi_0..psi_{m-1}`` as in :class:`hocbf.HOCBF` with penalties ``p_1..p_{m-1}``; the row is
    ``A = [L_g psi_{m-1}]`` with ``alpha_m(psi_{m-1})`` in the gain's column, ``c = L_f psi_{m-1}``.
    :attr:`terms` ``.class_k`` is 0 here: the class-K term is the gain's column of ``A``.

    Parameters
    ----------
    system : ControlAffineSystem
        A system with gain controls (:func:`with_gains`).
    barrier : casadi.SX
        Scalar ``b(x, theta)``.
    gain : str
        Name of the gain control ``omega``.
    class_k : ClassK or sequence of ClassK
        ``alpha_1..alpha_m``.
    penalties : float, str, casadi.SX, None, or a sequence of them
        ``p_1..p_{m-1}`` (one is repeated; ignored for relative degree 1).
    params, name, time
        As in :class:`hocbf.HOCBF`.

    Raises
    ------
    NameMismatchError
        ``gain`` is not a control of ``system``, or it drives the dynamics.

    Examples
    --------
    >>> import casadi as ca
    >>> from hocbf import ControlAffineSystem
    >>> p, v, a = ca.SX.sym("p"), ca.SX.sym("v"), ca.SX.sym("a")
    >>> di = with_gains(ControlAffineSystem.from_dynamics([p, v], [a], [v, a]), ["omega"])
    >>> wall = AdaptiveHOCBF(di, 1 - p, gain="omega", penalties=1.0, name="wall")
    >>> A, c, psi = wall.evaluate([0.5, 0.2])      # psi_1 = -v + (1 - p): A = [-1, psi_1], c = L_f psi_1 = -v
    >>> A.tolist(), round(c, 12)
    ([-1.0, 0.3], -0.2)
    """

    def __init__(self, system: ControlAffineSystem, barrier, gain: str, class_k=None, penalties=1.0, params=None,
                 name: str = "b", time=None):
        names = system.control_names
        if gain not in names or not sym.is_structural_zero(system.g[:, names.index(gain)]):
            raise NameMismatchError(MESSAGES["gain"].format(gain=gain, label=f"barrier {name!r}",
                                                            controls=list(system.control_names)))
        self._gain_index = system.control_names.index(gain)
        extra, _ = sym.declared_params(params, f"params of barrier {name!r}")
        try:
            m = relative_degree(system, ca.SX(barrier), params=list(extra), time=check_time(time, system)).degree
        except RelativeDegreeError as err:
            raise RelativeDegreeError(f"barrier {name!r}: {err}") from None
        lower = _broadcast(penalties, m - 1, "penalties") if m > 1 else []
        super().__init__(system, barrier, class_k=class_k, penalties=lower + [1.0], params=params, name=name,
                         time=time)

    def _build_chain(self) -> None:
        super()._build_chain()
        last, m = self._psi[-1], self.degree
        column = ca.SX.zeros(1, self._system.n_controls)
        column[0, self._gain_index] = self._alphas[m - 1](last)
        self._A = self._A + column
        self._class_k_term = ca.SX(0)
        self._c = lie_f(last, self._system, self._time)

    @property
    def gain(self) -> ca.SX:
        """The gain control ``omega``."""
        return self._system.u[self._gain_index]

    @property
    def penalties(self) -> tuple:
        """``p_1..p_{m-1}`` (the last one is the gain :attr:`gain`)."""
        return tuple(self._penalties[:-1])

    def __repr__(self) -> str:
        pens = ", ".join(p.name() if isinstance(p, ca.SX) else f"{p:g}" for p in self.penalties)
        return f"AdaptiveHOCBF({self._name!r}, b={self._b}, m={self.degree}, penalties=[{pens}], gain={self.gain})"
