"""Differentiable (torch) objectives and projections for objective-guided editing.

Everything here works on point sets in **cm** (the editing code un-normalises the model's
particles first, with the data-set statistics stored in the run), one set at a time:
``(n, d)`` tensors with ``d`` = 2 (pattern space or a camera view) or 3.

Projections (the paper's forward transformations ``A``)
-------------------------------------------------------
:class:`Projection` maps garment particles ``(..., 6)`` = (u, v, x, y, z, boundary) to points:

* ``π_D`` (``Projection.pattern()``): columns u, v;
* ``π_I`` (``Projection.image()``): columns x, y, z;
* ``P ∘ π_I`` (``Projection.view(P)``): x, y, z times an orthographic view matrix ``P ∈ R^{3×2}``
  (:func:`view_matrix`: ``front``, ``back``, ``left``, ``right``, ``top`` or an azimuth/elevation).

Losses
------
* :func:`chamfer` (symmetric) and :func:`one_sided_chamfer` (``a`` inside ``b``: every point of
  ``a`` to its nearest point of ``b``), squared Euclidean by default like :mod:`gp_data.analysis.metrics`.
  Nearest neighbours are found without gradient by :func:`nearest` (``torch.cdist`` on row blocks
  of ``block`` points: memory ``block × m``, never ``n × m`` beyond one block); the loss is then
  the differentiable distance over the matched pairs, whose gradient equals that of the min.
* :func:`emd_exact`: the optimal bijection from ``scipy.optimize.linear_sum_assignment`` on the
  detached (dense ``n × n`` float64) cost, then the differentiable mean distance over the matched
  pairs (the assignment is piecewise constant in the points, so this is the exact gradient
  almost everywhere). Time ~O(n^3): 3 ms at 256 points, 0.1 s at 1024, 0.7 s at 2048 on one
  core — hence ``method="auto"`` uses it only for small sets (``EMD_EXACT_MAX_AUTO``).
* :func:`emd_sinkhorn`: entropic optimal transport in the log domain with ε-scaling and warm
  starts (:class:`SinkhornState`); the value is the transport cost ``<P, C>`` of the entropic plan
  and its gradient is ``Σ_j P_ij ∂C_ij`` (envelope theorem, the plan held fixed), evaluated by a
  custom autograd function in row blocks so no graph of the cost matrix is kept. Memory: the
  ``n × m`` cost is kept dense when it fits ``cache_bytes`` (256 MiB: float32 up to ~8k × 8k,
  64 MiB at 4k × 4k), otherwise recomputed per row block in every iteration (peak a few
  ``block × m`` arrays). Accuracy and time against the exact EMD are measured by
  ``benchmarks/edit.py`` (see docs/editing.md).

Reductions: ``"mean"`` gives the figures of :mod:`gp_data.analysis.metrics` (EMD in cm, squared Chamfer in
cm²); ``"sum"`` the per-point sums that the guidance differentiates (the gradient on one point
then does not shrink with the number of points).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from gp_data.errors import ConfigError

EMD_EXACT_MAX_AUTO = 256
"""``method="auto"`` uses the exact assignment up to this many points, Sinkhorn above. Measured in
guidance (benchmarks/edit.py, T = 100, one thread): at 256 points both cost ~10 ms a call; at 512
the assignment takes 45 ms a call (8.1 s per edit) against 4.4 s per edit with warm Sinkhorn."""

GUIDANCE_SINKHORN = {"rel_eps": 5e-3, "tol": 1e-2}
"""Sinkhorn settings of an :class:`Objective` (overridable): a blur of 0.5 % of the bounding-box
diagonal (~0.75 cm on a garment, below the 2.3 cm particle spacing) costs +1.2 % on the EMD value
and halves the iterations against rel_eps = 2e-3 (benchmarks/edit.py); the guidance needs a
gradient direction, not a converged value, so the row marginals may be 1 % off (L1), which a warm
start from the previous step's potentials reaches in a few iterations."""

EMD_EXACT_MAX = 4096
"""Largest set :func:`emd_exact` accepts (dense float64 cost: 128 MiB)."""

LOSSES = ("emd", "chamfer", "one_sided_chamfer")


def _points(a: torch.Tensor, name: str) -> torch.Tensor:
    if not isinstance(a, torch.Tensor):
        raise TypeError(f"{name} must be a torch tensor, got {type(a).__name__}")
    if a.dim() != 2 or a.shape[0] == 0 or a.shape[1] == 0:
        raise ValueError(f"{name} must be a non-empty (n, d) tensor, got {tuple(a.shape)}")
    return a


def _reduce(d: torch.Tensor, reduction: str, idx: torch.Tensor | None = None, m: int = 0) -> torch.Tensor:
    if reduction == "mean":
        return d.mean()
    if reduction == "sum":
        return d.sum()
    if reduction == "balanced" and idx is not None:
        # each term divided by how many terms share its matched point (detached weights)
        count = torch.bincount(idx, minlength=m).to(d.dtype)
        return (d / count[idx]).sum()
    raise ValueError(f"reduction must be 'mean', 'sum' or 'balanced', got {reduction!r}")


# ----------------------------------------------------------------------------- projections
VIEWS = {
    # columns: image right, image up, for a right-handed camera; GarmentCode bodies stand along +y
    # and face +z, so the wearer's left is +x
    "front": ((1.0, 0.0), (0.0, 1.0), (0.0, 0.0)),   # camera on +z
    "back": ((-1.0, 0.0), (0.0, 1.0), (0.0, 0.0)),   # camera on -z
    "left": ((0.0, 0.0), (0.0, 1.0), (-1.0, 0.0)),   # camera on +x (the wearer's left side)
    "right": ((0.0, 0.0), (0.0, 1.0), (1.0, 0.0)),   # camera on -x
    "top": ((1.0, 0.0), (0.0, 0.0), (0.0, -1.0)),    # camera on +y, the front at the bottom of the image
}


def view_matrix(view: str | float | tuple | np.ndarray = "front", elevation_deg: float = 0.0) -> np.ndarray:
    """An orthographic view ``P ∈ R^{3×2}`` (float64): image coordinates = ``xyz @ P`` (cm).

    Parameters
    ----------
    view : a name of :data:`VIEWS` (``front`` looks at the garment's front, +z towards the camera,
        image right = +x, image up = +y), an azimuth in degrees (the camera turned about +y from
        the front view: 90 = ``left``, 180 = ``back``), or an explicit (3, 2) matrix (used as given).
    elevation_deg : camera elevation for an azimuth (positive looks down from above).
    """
    if isinstance(view, str):
        if view not in VIEWS:
            raise ConfigError(f"unknown view {view!r}; choose one of {sorted(VIEWS)} or give an azimuth")
        return np.array(VIEWS[view], dtype=np.float64)
    if np.ndim(view) == 0:
        az, el = math.radians(float(view)), math.radians(float(elevation_deg))
        # d: from the garment towards the camera; right r = y × d normalised (written out so that
        # it stays defined straight above or below); up = d × r
        d = np.array([math.sin(az) * math.cos(el), math.sin(el), math.cos(az) * math.cos(el)])
        r = np.array([math.cos(az), 0.0, -math.sin(az)])
        u = np.cross(d, r)
        return np.stack([r, u], axis=1)
    p = np.asarray(view, dtype=np.float64)
    if p.shape != (3, 2) or not np.isfinite(p).all():
        raise ConfigError(f"a view matrix must be a finite (3, 2) array, got shape {p.shape}")
    return p


@dataclass(frozen=True)
class Projection:
    """A linear map from particles ``(..., 6)`` (cm) to points ``(..., d)``: ``particles[..., cols] @ matrix``.

    cols : particle columns used (0, 1 = u, v; 2, 3, 4 = x, y, z)
    matrix : (len(cols), d) float64 or None (identity)
    name : ``pattern``, ``image`` or ``view``
    """

    cols: tuple[int, ...]
    matrix: np.ndarray | None = None
    name: str = ""

    @classmethod
    def pattern(cls) -> Projection:
        return cls((0, 1), None, "pattern")

    @classmethod
    def image(cls) -> Projection:
        return cls((2, 3, 4), None, "image")

    @classmethod
    def view(cls, view="front", elevation_deg: float = 0.0) -> Projection:
        return cls((2, 3, 4), view_matrix(view, elevation_deg), "view")

    @property
    def dim(self) -> int:
        return len(self.cols) if self.matrix is None else int(self.matrix.shape[1])

    def __call__(self, particles):
        """torch (..., 6) -> (..., d) (differentiable), or numpy -> numpy float64."""
        if isinstance(particles, torch.Tensor):
            x = particles[..., list(self.cols)]
            if self.matrix is not None:
                x = x @ torch.as_tensor(self.matrix, dtype=x.dtype, device=x.device)
            return x
        x = np.asarray(particles, dtype=np.float64)[..., list(self.cols)]
        return x if self.matrix is None else x @ self.matrix

    def scale(self, std) -> float:
        """Characteristic length (cm) of the projected points for data-set column stds ``std`` (6,).

        ``sqrt(mean_k var_k)`` over the output dimensions, with ``var = diag(Pᵀ diag(std²) P)``.
        """
        s2 = np.asarray(std, dtype=np.float64)[list(self.cols)] ** 2
        var = s2 if self.matrix is None else (self.matrix ** 2 * s2[:, None]).sum(0)
        return float(np.sqrt(var.mean()))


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


def _pair_dist(a: torch.Tensor, b: torch.Tensor, squared: bool) -> torch.Tensor:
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
    return _reduce(_pair_dist(a, b[ia], squared), reduction, ia, b.shape[0])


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
    from scipy.optimize import linear_sum_assignment
    from scipy.spatial.distance import cdist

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
    val = _reduce(_pair_dist(a[rt], b[ct], p == 2), reduction)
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
def sinkhorn_potentials(a: torch.Tensor, b: torch.Tensor, eps: float, p: int = 1, max_iter: int = 500,
                        tol: float = 1e-3, block: int = 2048, cache_bytes: int = 1 << 28,
                        state: SinkhornState | None = None, scaling: float = 0.25):
    """Log-domain Sinkhorn potentials for uniform marginals (1/n, 1/m) and cost ``|a_i - b_j|^p``.

    Runs ε-scaling from the largest cost down to ``eps`` (20 iterations per coarse stage), or,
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
        for it in range(max_iter if last else min(max_iter, 20)):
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
                 rel_eps: float = 2e-3, max_iter: int = 500, tol: float = 1e-3, block: int = 2048,
                 cache_bytes: int = 1 << 28, state: SinkhornState | None = None) -> torch.Tensor:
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


# ----------------------------------------------------------------------------- objectives
@dataclass
class Objective:
    """``L(A(X), Y)`` for guided editing: a loss between projected particles and an observation.

    Parameters
    ----------
    loss : ``emd``, ``chamfer`` or ``one_sided_chamfer`` (the observation inside the sample)
    target : (m, d) observation Y, cm (numpy or torch)
    projection : the forward transformation A (:class:`Projection`)
    method : EMD solver: ``auto`` (exact up to :data:`EMD_EXACT_MAX_AUTO` points), ``exact``, ``sinkhorn``
    seed : seed of the target's resampling to the sample size (see :meth:`target_for`)
    sinkhorn : keyword arguments of :func:`emd_sinkhorn` (``rel_eps``, ``tol``, ``max_iter`` ...)
        over :data:`GUIDANCE_SINKHORN`
    balanced : guidance reduction of the Chamfer losses. A per-point sum pulls a sample point that
        is the nearest of k observed points with k times the force (gradient 2k(x − ȳ) towards
        their centroid ȳ), so a plain gradient step of rate η overshoots once 2ηk > 1 — which
        happens early in sampling, when the estimate X̂_1 is a blurred mean garment and a few of
        its points are the nearest of many observed ones (measured: the objective then *rises*
        through the first half of the guided window). ``balanced`` divides each term by the
        (detached) number of terms sharing its matched point, so every pulled point moves by
        2η(x − ȳ): the plain sum's gradient where the matching is one-to-one, stable for η < ½.
        Default False, the paper's plain sum: on the tiny test model its stronger pull lowered the
        completion objective more (4 seeds, T = 40: 7.9 against 13.8 cm² balanced).

    Attributes
    ----------
    power : 1 for EMD (cm), 2 for the squared Chamfer losses (cm²): the unit of the value is cm^power
    """

    loss: str
    target: np.ndarray
    projection: Projection
    method: str = "auto"
    seed: int = 0
    sinkhorn: dict = field(default_factory=dict)
    balanced: bool = False

    def __post_init__(self):
        if self.loss not in LOSSES:
            raise ConfigError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.method not in ("auto", "exact", "sinkhorn"):
            raise ConfigError(f"EMD method must be 'auto', 'exact' or 'sinkhorn', got {self.method!r}")
        t = self.target.detach().cpu().numpy() if isinstance(self.target, torch.Tensor) else self.target
        t = np.asarray(t, dtype=np.float64)
        if t.ndim != 2 or len(t) == 0 or t.shape[1] != self.projection.dim:
            raise ConfigError(f"observation must be a non-empty (m, {self.projection.dim}) array for the "
                              f"{self.projection.name} projection, got {t.shape}")
        if not np.isfinite(t).all():
            raise ConfigError("observation holds NaN or inf")
        self.target = t
        self._resampled: dict[int, np.ndarray] = {}
        self._states: dict[int, SinkhornState] = {}
        self._torch: dict = {}
        self.last_value = float("nan")

    @property
    def power(self) -> int:
        return 1 if self.loss == "emd" else 2

    def emd_method(self, n: int) -> str:
        if self.method != "auto":
            return self.method
        return "exact" if n <= EMD_EXACT_MAX_AUTO else "sinkhorn"

    def target_for(self, n: int) -> np.ndarray:
        """(m', d) float64 observation used against a sample of ``n`` points.

        EMD compares equal-size sets: the target is resampled to exactly ``n`` points (either
        solver, so their values agree). The Chamfer losses keep up to ``n`` points: the guidance
        sums over observed points, and a much denser observation would multiply the pull on each
        sample point. Resampling uses :func:`gp_data.analysis.metrics.resample` seeded by ``seed`` (cached).
        """
        m = len(self.target)
        if (m == n) if self.loss == "emd" else (m <= n):
            return self.target
        if n not in self._resampled:
            from gp_data.analysis.metrics import resample

            self._resampled[n] = resample(self.target, n, np.random.default_rng(self.seed))
        return self._resampled[n]

    def _target_tensor(self, n: int, like: torch.Tensor) -> torch.Tensor:
        key = (n, like.dtype, like.device)
        if key not in self._torch:
            self._torch[key] = torch.as_tensor(self.target_for(n), dtype=like.dtype, device=like.device)
        return self._torch[key]

    def __call__(self, particles: torch.Tensor, reduction: str | None = None, key: int = 0) -> torch.Tensor:
        """Differentiable loss of one sample's particles (n, 6) in cm -> scalar (cm^power).

        reduction : ``mean``, ``sum``, ``balanced`` (Chamfer losses), or None = the guidance's
            :attr:`guidance_reduction`
        key : identifies the sample (each keeps its own Sinkhorn warm start)

        Also sets :attr:`last_value`, the mean-reduced value of the same evaluation (float, the
        units of :meth:`value`), without a second matching.
        """
        red = self.guidance_reduction if reduction is None else reduction
        pts = self.projection(particles)
        y = self._target_tensor(pts.shape[0], pts)
        if self.loss == "one_sided_chamfer":
            ia, _ = nearest(y, pts)
            d = _pair_dist(y, pts[ia], True)
            self.last_value = float(d.detach().mean())
            return _reduce(d, red, ia, pts.shape[0])
        if self.loss == "chamfer":
            ia, _ = nearest(pts, y)
            ib, _ = nearest(y, pts)
            da, db = _pair_dist(pts, y[ia], True), _pair_dist(y, pts[ib], True)
            self.last_value = float(da.detach().mean() + db.detach().mean())
            return _reduce(da, red, ia, y.shape[0]) + _reduce(db, red, ib, pts.shape[0])
        if red == "balanced":  # a bijection: every weight is 1
            red = "sum"
        if self.emd_method(pts.shape[0]) == "exact":
            v = emd_exact(pts, y, p=1, reduction="sum")
        else:
            st = self._states.setdefault(key, SinkhornState())
            v = emd_sinkhorn(pts, y, p=1, reduction="sum", state=st, **{**GUIDANCE_SINKHORN, **self.sinkhorn})
        self.last_value = float(v.detach()) / pts.shape[0]
        return v / pts.shape[0] if red == "mean" else v

    @property
    def guidance_reduction(self) -> str:
        """``balanced`` for the Chamfer losses when :attr:`balanced`, else ``sum`` (see the class notes)."""
        return "balanced" if self.balanced and self.loss != "emd" else "sum"

    def value(self, particles: np.ndarray) -> float:
        """The objective of one finished sample (n, 6) cm as reported (numpy, :mod:`gp_data.analysis.metrics`).

        EMD: exact assignment up to ``EMD_EXACT_MAX`` points (cm); Chamfer: squared, mean (cm²).
        """
        from gp_data.analysis import metrics

        pts = self.projection(np.asarray(particles, dtype=np.float64))
        if self.loss == "one_sided_chamfer":
            return metrics.one_sided_chamfer(self.target_for(len(pts)), pts)
        if self.loss == "chamfer":
            return metrics.chamfer(pts, self.target_for(len(pts)))
        n = len(pts)
        y = self.target_for(n)
        if n <= metrics.EMD_EXACT_MAX:
            return metrics.emd_exact(pts, y)
        return metrics.emd_sinkhorn(pts, y)
