"""Point-set distances in torch, differentiable: the torch side of :mod:`gp_data.analysis.metrics`.

Same definitions, conventions and defaults as the numpy module (its :data:`~gp_data.analysis.metrics.SINKHORN`
and :data:`~gp_data.analysis.metrics.EMD_EXACT_MAX`), on ``(n, d)`` tensors, for guided editing:

* :func:`chamfer` / :func:`one_sided_chamfer`: squared Euclidean by default, ``reduction="mean"``
  gives :func:`gp_data.analysis.metrics.chamfer` exactly. Nearest neighbours come from :func:`nearest`
  (``torch.cdist`` on row blocks of ``block`` points: memory ``block × m``, never ``n × m`` beyond
  one block) without gradient; the loss is then the differentiable distance over the matched pairs,
  whose gradient equals that of the min.
* :func:`emd_exact`: the optimal bijection from ``scipy.optimize.linear_sum_assignment`` on the
  detached (dense ``n × n`` float64) cost, then the differentiable distance over the matched pairs
  (the assignment is piecewise constant in the points, so this is the exact gradient almost
  everywhere). ~O(n³): 3 ms at 256 points, 0.1 s at 1024, 0.7 s at 2048 on one core.
* :func:`emd_sinkhorn`: entropic optimal transport in the log domain with ε-scaling and warm starts
  (:class:`SinkhornState`); the value is the transport cost ``<P, C>`` of the entropic plan and its
  gradient ``Σ_j P_ij ∂C_ij`` (envelope theorem, the plan held fixed), by a custom autograd
  function in row blocks so no graph of the cost matrix is kept. The ``n × m`` cost is kept dense
  when it fits ``cache_bytes``, otherwise recomputed per row block in every iteration.

Reductions: ``"mean"`` gives the figures of the numpy module (EMD in the unit of the points,
squared Chamfer in its square); ``"sum"`` the per-point sums that guidance differentiates;
``"balanced"`` (Chamfer) divides each term by the number of terms sharing its matched point.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

try:
    import torch
except ImportError as e:  # pragma: no cover - exercised only without torch
    raise ImportError("gp_data.analysis.metrics_torch needs PyTorch: install the training extra with "
                      "`pip install gp_data[train]`") from e
from scipy.optimize import linear_sum_assignment
from scipy.spatial.distance import cdist

from gp_data.analysis.metrics import EMD_EXACT_MAX, SINKHORN


def _points(a: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(a, torch.Tensor):
        raise TypeError(f"{name} must be a torch tensor, got {type(a).__name__}")
    if a.dim() != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (n, d) tensor, got {tuple(a.shape)}")
    return a


def reduce_terms(d: torch.Tensor, reduction: str, idx: torch.Tensor | None = None, m: int = 0) -> torch.Tensor:
    if reduction == "mean":
        return d.mean()
    if reduction == "sum":
        return d.sum()
    if reduction == "balanced" and idx is not None:
        # each term divided by how many terms share its matched point (detached weights)
        count = torch.bincount(idx, minlength=m).to(d.dtype)
        return (d / count[idx]).sum()
    raise ValueError(f"reduction must be 'mean', 'sum' or 'balanced', got {reduction!r}")


# ----------------------------------------------------------------------------- nearest neighbours
@torch.no_grad()
def nearest(a: torch.Tensor, b: torch.Tensor, block: int = 2048) -> tuple[torch.Tensor, torch.Tensor]:
    """Nearest point of ``b`` for every point of ``a`` (no gradient).

    Parameters
    ----------
    a : (n, d), b : (m, d) tensors (same unit)
    block : rows of ``a`` per ``torch.cdist`` call (memory ``block × m``)

    Returns
    -------
    idx : (n,) int64 index into ``b``; dist2 : (n,) squared distance (dtype of ``a``)
    """
    a, b = _points(a, "a"), _points(b, "b")
    idx = torch.empty(a.shape[0], dtype=torch.int64, device=a.device)
    d2 = torch.empty(a.shape[0], dtype=a.dtype, device=a.device)
    bd = b.detach().to(a.dtype)
    for s in range(0, a.shape[0], block):  # loop over row blocks, not points
        d = torch.cdist(a[s:s + block].detach(), bd)
        v, j = d.min(dim=1)
        idx[s:s + block], d2[s:s + block] = j, v * v
    return idx, d2


def pair_distance(a: torch.Tensor, b: torch.Tensor, squared: bool) -> torch.Tensor:
    diff = a - b
    return (diff * diff).sum(-1) if squared else torch.linalg.vector_norm(diff, dim=-1)


def one_sided_chamfer(a: torch.Tensor, b: torch.Tensor, squared: bool = True, reduction: str = "mean",
                      block: int = 2048) -> torch.Tensor:
    """``reduce_i min_j |a_i - b_j|²``: how far ``a`` lies from ``b`` (``a`` inside ``b`` when 0).

    For completion ``a`` is the observation and ``b`` the sample: every observed point pulls its
    nearest sample point. Differentiable in both. (n, d), (m, d) -> scalar (cm² or cm).
    ``reduction="balanced"`` divides each term by the number of points of ``a`` sharing its
    nearest point of ``b`` (see :class:`Objective`).
    """
    ia, _ = nearest(a, b, block)
    return reduce_terms(pair_distance(a, b[ia], squared), reduction, ia, b.shape[0])


def chamfer(a: torch.Tensor, b: torch.Tensor, squared: bool = True, reduction: str = "mean",
            block: int = 2048) -> torch.Tensor:
    """Symmetric Chamfer ``reduce_i min_j |a_i-b_j|² + reduce_j min_i |a_i-b_j|²`` (the
    :func:`gp_data.analysis.metrics.chamfer` convention with ``reduction="mean"``)."""
    return one_sided_chamfer(a, b, squared, reduction, block) + one_sided_chamfer(b, a, squared, reduction, block)


# ----------------------------------------------------------------------------- EMD, exact
def emd_exact(a: torch.Tensor, b: torch.Tensor, p: int = 1, reduction: str = "mean",
              return_assignment: bool = False):
    """Earth Mover's Distance of two equal-size sets by an exact assignment.

    The optimal bijection φ is found by ``scipy.optimize.linear_sum_assignment`` on the detached
    dense cost ``|a_i - b_j|^p`` (float64, ``n ≤ EMD_EXACT_MAX``); the value is
    ``reduce_i |a_i - b_φ(i)|^p``, differentiable in ``a`` and ``b``.

    Returns the scalar (and ``(rows, cols)`` int64 index arrays with ``return_assignment``).
    """
    a, b = _points(a, "a"), _points(b, "b")
    n = a.shape[0]
    if b.shape[0] != n:
        raise ValueError(f"emd_exact needs equal-size sets, got {n} and {b.shape[0]} (resample first)")
    if n > EMD_EXACT_MAX:
        raise ValueError(f"emd_exact takes at most {EMD_EXACT_MAX} points (dense cost); use emd_sinkhorn")
    if p not in (1, 2):
        raise ValueError("p must be 1 or 2")
    an = a.detach().cpu().double().numpy()
    bn = b.detach().cpu().double().numpy()
    cost = cdist(an, bn, "sqeuclidean" if p == 2 else "euclidean")
    r, c = linear_sum_assignment(cost)
    rt = torch.from_numpy(r).to(a.device)
    ct = torch.from_numpy(c).to(a.device)
    val = reduce_terms(pair_distance(a[rt], b[ct], p == 2), reduction)
    return (val, (r, c)) if return_assignment else val


# ----------------------------------------------------------------------------- EMD, Sinkhorn
@dataclass
class SinkhornState:
    """Dual potentials kept between calls (warm start: the guidance moves points a little per step).

    f : (n,), g : (m,) potentials in cost units, for the final ``eps``; None before the first call.
    iterations : iterations of the last call; marginal_error : its final row-marginal L1 error.
    """

    f: torch.Tensor | None = None
    g: torch.Tensor | None = None
    eps: float | None = None
    iterations: int = 0
    marginal_error: float = float("nan")
    history: list = field(default_factory=list)


def _cost(a: torch.Tensor, b: torch.Tensor, p: int) -> torch.Tensor:
    d = torch.cdist(a, b)
    return d * d if p == 2 else d


class _Blocks:
    """Row blocks of the cost matrix of ``a`` (n, d) and ``b`` (m, d): cached, or recomputed per use."""

    def __init__(self, a, b, p, block, cache_bytes):
        self.a, self.b, self.p = a, b, p
        self.spans = [(s, min(s + block, a.shape[0])) for s in range(0, a.shape[0], block)]
        nbytes = a.shape[0] * b.shape[0] * a.element_size()
        self.cached = [_cost(a[s:t], b, p) for s, t in self.spans] if nbytes <= cache_bytes else None

    def __iter__(self):
        for k, (s, t) in enumerate(self.spans):
            yield s, t, (self.cached[k] if self.cached is not None else _cost(self.a[s:t], self.b, self.p))


_EXP_FLOOR = -80.0
"""Exponents below this are clamped before ``exp``: exp(-80) ~ 2e-35 is negligible next to the
max term (1), and clamping avoids float32 denormals, which made ``torch.logsumexp`` ~10x slower
on CPU here."""


def _lse(base: torch.Tensor, c: torch.Tensor, e: float, dim: int) -> torch.Tensor:
    """log Σ exp(base - c / e) along ``dim`` (base broadcasts against c), stable, one fused pass + exp."""
    x = torch.add(base, c, alpha=-1.0 / e)
    mx = x.amax(dim=dim, keepdim=True)
    x.sub_(mx).clamp_(min=_EXP_FLOOR).exp_()
    return torch.log(x.sum(dim)) + mx.squeeze(dim)


@torch.no_grad()
def sinkhorn_potentials(a: torch.Tensor, b: torch.Tensor, eps: float, p: int = 1,
                        max_iter: int = SINKHORN["max_iter"], tol: float = SINKHORN["tol"],
                        block: int = SINKHORN["block"], cache_bytes: int = SINKHORN["cache_bytes"],
                        state: SinkhornState | None = None, scaling: float = SINKHORN["scaling"]):
    """Log-domain Sinkhorn potentials for uniform marginals (1/n, 1/m) and cost ``|a_i - b_j|^p``.

    Runs ε-scaling from the largest cost down to ``eps`` (``stage_iters`` per coarse stage), or,
    when ``state`` holds potentials of the same sizes and ``eps``, starts at ``eps`` from them.
    Stops when the L1 error of the plan's row marginals (total mass 1) is below ``tol``.

    Returns (f (n,), g (m,), iterations, marginal_error).
    """
    a, b = a.detach(), b.detach()
    n, m = a.shape[0], b.shape[0]
    blocks = _Blocks(a, b, p, block, cache_bytes)
    log_a, log_b = -math.log(n), -math.log(m)
    warm = (state is not None and state.f is not None and state.f.shape[0] == n and state.g.shape[0] == m
            and state.eps == eps)
    if warm:
        f, g = state.f.clone(), state.g.clone()
        schedule = [eps]
    else:
        f = torch.zeros(n, dtype=a.dtype, device=a.device)
        g = torch.zeros(m, dtype=a.dtype, device=a.device)
        lo = torch.minimum(a.min(0).values, b.min(0).values)
        hi = torch.maximum(a.max(0).values, b.max(0).values)
        e = float(torch.linalg.vector_norm(hi - lo)) ** p or 1.0
        schedule = []
        while e > eps:
            schedule.append(e)
            e *= scaling
        schedule.append(eps)

    def update_f(e):
        err = 0.0
        base = (g / e)[None, :]
        for s, t, c in blocks:
            lse = _lse(base, c, e, 1) + log_b
            err += float((torch.exp(log_a + f[s:t] / e + lse) - 1.0 / n).abs().sum())
            f[s:t] = -e * lse
        return err

    def update_g(e):
        if blocks.cached is not None and len(blocks.spans) == 1:
            g[:] = -e * (_lse((f / e)[:, None], blocks.cached[0], e, 0) + log_a)
            return
        col_max = torch.full((m,), -math.inf, dtype=a.dtype, device=a.device)
        col_sum = torch.zeros(m, dtype=a.dtype, device=a.device)
        for s, t, c in blocks:  # running column log-sum-exp over row blocks
            x = torch.add((f[s:t] / e)[:, None], c, alpha=-1.0 / e)
            new_max = torch.maximum(col_max, x.amax(dim=0))
            col_sum = col_sum * torch.exp(col_max - new_max) + x.sub_(new_max[None, :]).clamp_(min=_EXP_FLOOR).exp_().sum(0)
            col_max = new_max
        g[:] = -e * (col_max + torch.log(col_sum) + log_a)

    iters, err = 0, math.inf
    for k, e in enumerate(schedule):
        last = k == len(schedule) - 1
        for it in range(max_iter if last else min(max_iter, SINKHORN["stage_iters"])):
            err = update_f(e)
            if last and it > 0 and err < tol:
                break  # the plan after the previous g-step met the tolerance
            update_g(e)
            iters += 1
    return f, g, iters, err


class _TransportCost(torch.autograd.Function):
    """``<P, C(a, b)>`` with the entropic plan P (from potentials f, g) held fixed; blockwise backward."""

    @staticmethod
    def forward(ctx, a, b, f, g, eps, p, block, cache_bytes):
        n, m = a.shape[0], b.shape[0]
        log_ab = -math.log(n) - math.log(m)
        total = torch.zeros((), dtype=a.dtype, device=a.device)
        for s, t, c in _Blocks(a, b, p, block, cache_bytes):
            plan = torch.exp((f[s:t, None] + g[None, :] - c) / eps + log_ab)
            total = total + (plan * c).sum()
        ctx.save_for_backward(a, b, f, g)
        ctx.eps, ctx.p, ctx.block = eps, p, block
        return total

    @staticmethod
    def backward(ctx, grad_out):
        a, b, f, g = ctx.saved_tensors
        eps, p, block = ctx.eps, ctx.p, ctx.block
        n, m = a.shape[0], b.shape[0]
        log_ab = -math.log(n) - math.log(m)
        ga = torch.zeros_like(a) if ctx.needs_input_grad[0] else None
        gb = torch.zeros_like(b) if ctx.needs_input_grad[1] else None
        for s in range(0, n, block):
            ab = a[s:s + block]
            d = torch.cdist(ab, b)
            c = d * d if p == 2 else d
            plan = torch.exp((f[s:s + block, None] + g[None, :] - c) / eps + log_ab)
            # dC/da_i = 2 (a_i - b_j) for p = 2, (a_i - b_j) / |a_i - b_j| for p = 1 (0 at coincidence)
            w = 2.0 * plan if p == 2 else plan / torch.where(d > 0, d, torch.ones_like(d)) * (d > 0)
            # Σ_j w_ij (a_i - b_j) = a_i Σ_j w_ij - (w b)_i
            if ga is not None:
                ga[s:s + block] = ab * w.sum(1, keepdim=True) - w @ b
            if gb is not None:
                gb -= w.T @ ab - b * w.sum(0)[:, None]
        ga = None if ga is None else ga * grad_out
        gb = None if gb is None else gb * grad_out
        return ga, gb, None, None, None, None, None, None


def emd_sinkhorn(a: torch.Tensor, b: torch.Tensor, eps: float | None = None, p: int = 1, reduction: str = "mean",
                 rel_eps: float = SINKHORN["rel_eps"], max_iter: int = SINKHORN["max_iter"],
                 tol: float = SINKHORN["tol"], block: int = SINKHORN["block"],
                 cache_bytes: int = SINKHORN["cache_bytes"], state: SinkhornState | None = None) -> torch.Tensor:
    """Entropic approximation of the EMD, differentiable in ``a`` and ``b`` (sizes may differ).

    Parameters
    ----------
    a : (n, d), b : (m, d) tensors (cm)
    eps : entropic regularisation in cost units; None = ``rel_eps`` × the largest cost (the
        bounding-box diagonal to the power p) — fixed by the first call of a ``state``, so warm
        starts stay valid while the points move
    p : 1 (distance, the usual EMD) or 2 (squared)
    reduction : ``"mean"`` = ``<P, C>`` (P of total mass 1, cm for p = 1); ``"sum"`` = n × that
    state : a :class:`SinkhornState` to warm-start from and update
    """
    a, b = _points(a, "a"), _points(b, "b")
    if p not in (1, 2):
        raise ValueError("p must be 1 or 2")
    if state is not None and state.eps is not None and eps is None:
        eps = state.eps
    if eps is None:
        lo = torch.minimum(a.detach().min(0).values, b.detach().min(0).values)
        hi = torch.maximum(a.detach().max(0).values, b.detach().max(0).values)
        eps = rel_eps * (float(torch.linalg.vector_norm(hi - lo)) ** p or 1.0)
    eps = float(eps)
    if eps <= 0:
        raise ValueError("eps must be > 0")
    f, g, iters, err = sinkhorn_potentials(a, b, eps, p, max_iter, tol, block, cache_bytes, state)
    if state is not None:
        state.f, state.g, state.eps, state.iterations, state.marginal_error = f, g, eps, iters, err
        state.history.append(iters)
    val = _TransportCost.apply(a, b, f, g, eps, p, block, cache_bytes)
    if reduction == "sum":
        return val * a.shape[0]
    if reduction != "mean":
        raise ValueError(f"reduction must be 'mean' or 'sum', got {reduction!r}")
    return val
