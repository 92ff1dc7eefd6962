"""Validation and canonical shapes for the QP entry points; every message names the offending argument."""

from __future__ import annotations

from typing import NamedTuple

import torch

from hocbf.errors import NonFiniteInputError, NotPositiveDefiniteError, ShapeError
from hocbf.qp._linalg import cholesky, is_identity

__all__ = ["Canonical", "canonicalize", "cholesky_checked", "MESSAGES"]

MESSAGES = {
    "not_tensor": "{name} must be a tensor, array or number, got {type}",
    "not_float": "{name} must have a floating dtype, got {dtype}",
    "device": "{name} is on {device} but F is on {expected}; move every input to one device",
    "f_shape": "F must have shape (q,) or (B, q) with q >= 1, got {shape}",
    "h_matrix": "H must have shape ({q}, {q}) or (B, {q}, {q}), got {shape}",
    "g_pair": "G and h must be given together (got G={g}, h={h})",
    "g_shape": "G must have shape (m, {q}) or (B, m, {q}), got {shape}",
    "h_shape": "h must have shape ({m},) or (B, {m}) to match G with {m} rows, got {shape}",
    "bound_shape": "{name} must be a number or have shape ({q},) or (B, {q}), got {shape}",
    "batch": "{name} has batch size {got} but the batch size is {batch}; use 1 (broadcast) or {batch}",
    "nan": "{name} contains NaN",
    "inf": "{name} contains infinite entries; only h (+inf: absent row), lo (-inf) and hi (+inf) may",
    "sign_inf": "{name} contains {sign}inf; {hint}",
    "bounds_order": "lo must not exceed hi (instance {batch}, control {index}: lo={lo}, hi={hi})",
    "not_pd": "H is not symmetric positive definite (instances {which}); the QP needs a strictly convex objective",
    "method": "method must be 'auto', 'exact' or 'general', got {got!r}",
    "exact_q": "method='exact' handles at most {max} controls, got q={q}; use method='general' or 'auto'",
    "infeasible_mode": "infeasible must be 'raise', 'flag' or 'relax', got {got!r}",
    "relax_weight": "relax_weight must be a finite number > 0, got {got!r}",
    "tol": "tol must be a finite number in (0, 1), got {got!r}",
    "infeasible": (
        "{count} of {batch} QP instance(s) are infeasible (indices {which}); pass infeasible='flag' to get "
        "finite outputs with a status, or infeasible='relax' for the elastic relaxation"
    ),
    "inaccurate": (
        "{count} of {batch} QP instance(s) stopped without a verified optimum (indices {which}); raise "
        "max_iter, or pass infeasible='flag' to get them with status INACCURATE"
    ),
}


def _list(which: torch.Tensor, limit: int = 10) -> str:
    items = which.nonzero().flatten().tolist()
    text = ", ".join(str(i) for i in items[:limit])
    return f"[{text}{', ...' if len(items) > limit else ''}]"


class Canonical(NamedTuple):
    """Inputs with a leading batch dimension (size 1 where broadcast)."""

    H: torch.Tensor  # (1 or B, q, q), symmetrised
    F: torch.Tensor  # (B, q)
    G: torch.Tensor  # (1 or B, m, q)
    h: torch.Tensor  # (1 or B, m)
    lo: torch.Tensor | None  # (1 or B, q)
    hi: torch.Tensor | None  # (1 or B, q)
    batched: bool


def _as_tensor(x, name: str, like: torch.Tensor | None) -> torch.Tensor:
    """A floating tensor on ``like``'s device (integer/bool data is cast, complex refused)."""
    if isinstance(x, torch.Tensor):
        t = x
        if like is not None and t.device != like.device:
            raise ValueError(MESSAGES["device"].format(name=name, device=t.device, expected=like.device))
    else:
        try:
            t = torch.as_tensor(x, device=like.device if like is not None else None)
        except (TypeError, ValueError, RuntimeError) as exc:
            raise TypeError(MESSAGES["not_tensor"].format(name=name, type=type(x).__name__)) from exc
    if t.is_complex():
        raise TypeError(MESSAGES["not_float"].format(name=name, dtype=t.dtype))
    if not t.is_floating_point():
        t = t.to(like.dtype if like is not None else torch.get_default_dtype())
    return t


def _check_finite(t: torch.Tensor, name: str, allow: str | None = None) -> None:
    """NaN is never allowed; infinities only with the sign ``allow`` ("+" or "-")."""
    if allow is None:
        if t.numel() == 0 or bool(torch.isfinite(t).all()):  # fast path: one reduction
            return
    else:
        if t.numel() == 0:
            return
        extreme = t.amin() if allow == "+" else t.amax()  # NaN propagates into the extreme
        if bool(torch.isfinite(extreme)) or bool(extreme == (float("inf") if allow == "+" else -float("inf"))):
            return
    if torch.isnan(t).any():
        raise NonFiniteInputError(MESSAGES["nan"].format(name=name))
    if allow is None:
        raise NonFiniteInputError(MESSAGES["inf"].format(name=name))
    bad_sign = "-" if allow == "+" else "+"
    hint = {"h": "use +inf for an absent row", "lo": "use -inf for no lower bound",
            "hi": "use +inf for no upper bound"}[name]
    raise NonFiniteInputError(MESSAGES["sign_inf"].format(name=name, sign=bad_sign, hint=hint))


def _check_all_finite(checks) -> None:
    """One synchronising reduction for the common case; the detailed checks only when something is off."""
    flags = []
    for t, _, allow in checks:
        if t.numel() == 0:
            continue
        if allow is None:
            flags.append(torch.isfinite(t).all())
        else:  # NaN propagates into the extreme; an infinity of the allowed sign is fine
            extreme = t.amin() if allow == "+" else t.amax()
            flags.append(torch.isfinite(extreme) | (extreme == (float("inf") if allow == "+" else -float("inf"))))
    if flags and not bool(torch.stack(flags).all()):
        for t, name, allow in checks:
            _check_finite(t, name, allow)


def canonicalize(H, F, G, h, lo, hi) -> Canonical:
    """Validate the QP data and give every input a leading batch dimension (no copies where possible)."""
    raw = {"H": H, "F": F, "G": G, "h": h, "lo": lo, "hi": hi}
    F = _as_tensor(F, "F", None)
    if F.dim() not in (1, 2) or F.shape[-1] < 1:
        raise ShapeError(MESSAGES["f_shape"].format(shape=tuple(F.shape)))
    q = F.shape[-1]
    if (G is None) != (h is None):
        given = {True: "None", False: "given"}
        raise ShapeError(MESSAGES["g_pair"].format(g=given[G is None], h=given[h is None]))
    tensors = {"F": F}
    if H is not None:
        tensors["H"] = _as_tensor(H, "H", F)
    if G is not None:
        tensors["G"] = _as_tensor(G, "G", F)
        tensors["h"] = _as_tensor(h, "h", F)
    for name, b in (("lo", lo), ("hi", hi)):
        if b is not None:
            tensors[name] = _as_tensor(b, name, F)
    # torch tensors decide the dtype; arrays and numbers follow them
    deciders = [t for k, t in tensors.items() if isinstance(raw[k], torch.Tensor)] or list(tensors.values())
    dtype = deciders[0].dtype
    for t in deciders[1:]:
        dtype = torch.promote_types(dtype, t.dtype)
    tensors = {k: (t if t.dtype == dtype else t.to(dtype)) for k, t in tensors.items()}

    batch_sizes = {}
    F = tensors["F"]
    if F.dim() == 2:
        batch_sizes["F"] = F.shape[0]
    if "H" in tensors:
        Hm = tensors["H"]
        if Hm.dim() not in (2, 3) or Hm.shape[-2:] != (q, q):
            raise ShapeError(MESSAGES["h_matrix"].format(q=q, shape=tuple(Hm.shape)))
        if Hm.dim() == 3:
            batch_sizes["H"] = Hm.shape[0]
    if "G" in tensors:
        Gm, hv = tensors["G"], tensors["h"]
        if Gm.dim() not in (2, 3) or Gm.shape[-1] != q:
            raise ShapeError(MESSAGES["g_shape"].format(q=q, shape=tuple(Gm.shape)))
        m = Gm.shape[-2]
        if hv.dim() not in (1, 2) or hv.shape[-1] != m:
            raise ShapeError(MESSAGES["h_shape"].format(m=m, shape=tuple(hv.shape)))
        if Gm.dim() == 3:
            batch_sizes["G"] = Gm.shape[0]
        if hv.dim() == 2:
            batch_sizes["h"] = hv.shape[0]
    for name in ("lo", "hi"):
        if name in tensors:
            b = tensors[name]
            if b.dim() == 0:
                b = b.expand(q)
            if b.dim() not in (1, 2) or b.shape[-1] != q:
                raise ShapeError(MESSAGES["bound_shape"].format(name=name, q=q, shape=tuple(b.shape)))
            tensors[name] = b
            if b.dim() == 2:
                batch_sizes[name] = b.shape[0]
    batched = bool(batch_sizes)
    B = max(batch_sizes.values(), default=1)
    for name, size in batch_sizes.items():
        if size not in (1, B):
            raise ShapeError(MESSAGES["batch"].format(name=name, got=size, batch=B))

    checks = [(F, "F", None)]
    F = F.expand(B, q) if F.dim() == 2 else F.unsqueeze(0).expand(B, q)
    if "H" in tensors:
        Hm = tensors["H"]
        checks.append((Hm, "H", None))
        Hm = Hm if Hm.dim() == 3 else Hm.unsqueeze(0)  # only its symmetric part is used (by the solvers)
    else:
        Hm = torch.eye(q, dtype=dtype, device=F.device).unsqueeze(0)
    if "G" in tensors:
        Gm, hv = tensors["G"], tensors["h"]
        checks += [(Gm, "G", None), (hv, "h", "+")]
        Gm = Gm if Gm.dim() == 3 else Gm.unsqueeze(0)
        hv = hv if hv.dim() == 2 else hv.unsqueeze(0)
    else:
        Gm = F.new_zeros(1, 0, q)
        hv = F.new_zeros(1, 0)
    bounds = {}
    for name, sign in (("lo", "-"), ("hi", "+")):
        if name in tensors:
            b = tensors[name]
            checks.append((b, name, sign))
            bounds[name] = b if b.dim() == 2 else b.unsqueeze(0)
        else:
            bounds[name] = None
    _check_all_finite(checks)
    if bounds["lo"] is not None and bounds["hi"] is not None:
        crossed = bounds["lo"] > bounds["hi"]
        if crossed.any():
            b_idx, j = (int(i) for i in crossed.nonzero()[0])
            lo_v = float(bounds["lo"][b_idx, j])
            hi_v = float(bounds["hi"][b_idx, j])
            raise ValueError(MESSAGES["bounds_order"].format(batch=b_idx, index=j, lo=lo_v, hi=hi_v))
    return Canonical(Hm, F, Gm, hv, bounds["lo"], bounds["hi"], batched)


def cholesky_checked(H: torch.Tensor) -> torch.Tensor | None:
    """Lower Cholesky factor of ``H`` (1 or B, q, q), ``None`` for ``H = I``; ``ValueError`` names non-PD instances."""
    if is_identity(H):
        return None
    L, ok = cholesky(0.5 * (H + H.mT))  # only the symmetric part of H matters
    bad = ~ok
    if bad.any():
        raise NotPositiveDefiniteError(MESSAGES["not_pd"].format(which=_list(bad)))
    return L


def format_indices(which: torch.Tensor, limit: int = 10) -> str:
    """``[i, j, ...]`` of the True entries of a boolean mask (at most ``limit``)."""
    return _list(which, limit)
