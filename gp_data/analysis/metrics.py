"""Generation metrics on 3D point sets (numpy + scipy, no torch).

Definitions follow the seed paper's supplementary "Generation Metrics", with ``D`` the
Chamfer distance between two point clouds (8,192 points sampled per garment there):

* COV(S_g, S_r) = 100 / |S_r| · |{argmin_{y in S_r} D(x, y) : x in S_g}|
  (the share of reference sets that are the nearest reference of some generated set);
* MMD(S_g, S_r) = 1 / |S_r| · sum_{y in S_r} min_{x in S_g} D(x, y);
* 1-NNA(S_g, S_r) = 100 · (sum_{x in S_g} 1[NN(x) in S_g] + sum_{y in S_r} 1[NN(y) in S_r])
  / (|S_g| + |S_r|), NN over S_g ∪ S_r excluding the sample itself (ideal: 50).

Chamfer distance (the PointFlow / LION convention, whose MMD tables the paper's ×10³ scale
matches): ``CD(a, b) = mean_i min_j |a_i - b_j|^2 + mean_j min_i |a_i - b_j|^2`` (squared
Euclidean, in the unit of the points squared; ``squared=False`` gives plain distances). Nearest
neighbours come from cKDTrees, never a dense |a| x |b| matrix.

EMD (used by guided editing): :func:`emd_exact` solves the assignment problem exactly
(dense cost, small sets); :func:`emd_sinkhorn` approximates it with log-domain entropic
optimal transport computed in row blocks (memory ``O(block · m)``).

The differentiable torch versions of the same distances, with the same defaults (:data:`SINKHORN`,
:data:`EMD_EXACT_MAX`), are in :mod:`gp_data.analysis.metrics_torch` (kept apart so that this
module needs no torch).
"""
from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from gp_data.geometry import surface_areas
from gp_data.progress import bar


# ----------------------------------------------------------------------------- sampling
def resample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """A fixed-size point set: ``n`` points drawn from ``points``.

    Without replacement when ``len(points) >= n``; otherwise every point once plus
    ``n - len(points)`` drawn with replacement (so no point is lost).

    Parameters
    ----------
    points : (m, d) float
    n : int >= 1
    rng : numpy Generator

    Returns
    -------
    (n, d) float64, rows in random order.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or len(p) == 0:
        raise ValueError(f"points must be a non-empty (m, d) array, got {p.shape}")
    if n < 1:
        raise ValueError("n must be >= 1")
    m = len(p)
    if m >= n:
        idx = rng.choice(m, size=n, replace=False)
    else:
        idx = np.concatenate([np.arange(m), rng.integers(0, m, size=n - m)])
        idx = idx[rng.permutation(n)]
    return p[idx]


def sample_surface(vertices: np.ndarray, faces: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points uniformly distributed on a triangle mesh surface (area-weighted).

    Parameters
    ----------
    vertices : (v, 3) float, faces : (f, 3) int, n : int, rng : numpy Generator

    Returns
    -------
    (n, 3) float64
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = surface_areas(v, f)
    if not np.isfinite(area).all() or area.sum() <= 0:
        raise ValueError("mesh has no area")
    tri = rng.choice(len(f), size=n, p=area / area.sum())
    r1, r2 = rng.random(n), rng.random(n)
    s = np.sqrt(r1)  # uniform on a triangle: (1 - sqrt r1) a + sqrt r1 (1 - r2) b + sqrt r1 r2 c
    return ((1 - s)[:, None] * a[tri] + (s * (1 - r2))[:, None] * b[tri] + (s * r2)[:, None] * c[tri])


# ----------------------------------------------------------------------------- chamfer
def _tree(points):
    return cKDTree(np.asarray(points, dtype=np.float64))


def _as_points(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != 2 or len(a) == 0:
        raise ValueError(f"a point set must be a non-empty (n, d) array, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("point set holds NaN or inf")
    return a


def _chamfer_trees(a, ta, b, tb, squared: bool, workers: int) -> float:
    da, _ = tb.query(a, k=1, workers=workers)
    db, _ = ta.query(b, k=1, workers=workers)
    if squared:
        return float(np.mean(da * da) + np.mean(db * db))
    return float(np.mean(da) + np.mean(db))


def chamfer(a, b, squared: bool = True, workers: int = 1) -> float:
    """Symmetric Chamfer distance between two point sets.

    Parameters
    ----------
    a : (n, d) float, b : (m, d) float (same unit, e.g. cm)
    squared : mean of squared nearest-neighbour distances (default) or of plain distances
    workers : threads for the cKDTree queries (-1 = all cores; the result does not depend on it)

    Returns
    -------
    float: mean_i min_j |a_i-b_j|^2 + mean_j min_i |a_i-b_j|^2 (unit^2; unit when not squared).
    """
    a, b = _as_points(a), _as_points(b)
    return _chamfer_trees(a, _tree(a), b, _tree(b), squared, workers)


def one_sided_chamfer(a, b, squared: bool = True, workers: int = 1) -> float:
    """mean_i min_j |a_i - b_j|^2: how far ``a`` lies from ``b`` (the paper's completion objective)."""
    a, b = _as_points(a), _as_points(b)
    d, _ = _tree(b).query(a, k=1, workers=workers)
    return float(np.mean(d * d) if squared else np.mean(d))


def pairwise_chamfer(A: list, B: list | None = None, squared: bool = True, progress: bool = False,
                     workers: int = 1) -> np.ndarray:
    """Chamfer distance between every set of ``A`` and every set of ``B``.

    One cKDTree per set is built once and reused for all its pairs.

    Parameters
    ----------
    A, B : lists of (n_i, d) point sets; ``B=None`` means ``A`` against itself (only the
        upper triangle is computed; the diagonal is 0).
    progress : show a tqdm progress bar over pairs
    workers : threads per cKDTree query

    Returns
    -------
    (len(A), len(B)) float64
    """
    A = [_as_points(a) for a in A]
    same = B is None
    B = A if same else [_as_points(b) for b in B]
    ta = [_tree(a) for a in A]
    tb = ta if same else [_tree(b) for b in B]
    out = np.zeros((len(A), len(B)), dtype=np.float64)
    if same:
        iu, ju = np.triu_indices(len(A), k=1)
    else:
        iu, ju = np.divmod(np.arange(len(A) * len(B)), len(B)) if len(B) else (np.zeros(0, int),) * 2
    pairs = zip(iu.tolist(), ju.tolist())
    if progress:
        pairs = bar(pairs, total=len(iu), desc="chamfer", unit="pair")
    for i, j in pairs:
        out[i, j] = _chamfer_trees(A[i], ta[i], B[j], tb[j], squared, workers)
    if same:
        out = out + out.T
    return out


# ----------------------------------------------------------------------------- COV / MMD / 1-NNA
def _matrix(d) -> np.ndarray:
    d = np.asarray(d, dtype=np.float64)
    if d.ndim != 2 or d.shape[0] == 0 or d.shape[1] == 0:
        raise ValueError(f"expected a non-empty (|S_g|, |S_r|) distance matrix, got {d.shape}")
    return d


def coverage(d_gr) -> float:
    """COV in percent from the (|S_g|, |S_r|) distance matrix generated x reference."""
    d = _matrix(d_gr)
    return 100.0 * len(np.unique(np.argmin(d, axis=1))) / d.shape[1]


def mmd(d_gr) -> float:
    """MMD from the (|S_g|, |S_r|) distance matrix: mean over references of the closest generated."""
    return float(np.mean(np.min(_matrix(d_gr), axis=0)))


def one_nna(d_gr, d_gg, d_rr) -> float:
    """1-NNA in percent.

    Parameters
    ----------
    d_gr : (|S_g|, |S_r|), d_gg : (|S_g|, |S_g|), d_rr : (|S_r|, |S_r|) distance matrices
        (the diagonals of d_gg and d_rr are ignored: a sample is not its own neighbour).

    Ties go to the lower index in the order S_g then S_r.
    """
    gr, gg, rr = _matrix(d_gr), _matrix(d_gg).copy(), _matrix(d_rr).copy()
    ng, nr = gr.shape
    if gg.shape != (ng, ng) or rr.shape != (nr, nr):
        raise ValueError("d_gg / d_rr shapes do not match d_gr")
    np.fill_diagonal(gg, np.inf)
    np.fill_diagonal(rr, np.inf)
    full = np.block([[gg, gr], [gr.T, rr]])
    nn = np.argmin(full, axis=1)
    label = np.r_[np.zeros(ng, bool), np.ones(nr, bool)]
    return 100.0 * float(np.mean(label[nn] == label))


def generation_metrics(gen: list, ref: list, n_points: int | None = None, rng: np.random.Generator | None = None,
                       squared: bool = True, progress: bool = False, workers: int = 1) -> dict:
    """COV, MMD and 1-NNA of generated point sets against reference point sets.

    Parameters
    ----------
    gen, ref : lists of (n_i, 3) point sets
    n_points : resample every set to this many points first (the paper: 8192); needs ``rng``
    rng : numpy Generator for the resampling

    Returns
    -------
    dict: ``cov`` (%), ``mmd`` (Chamfer unit), ``one_nna`` (%), and the three distance matrices.
    """
    if n_points is not None:
        if rng is None:
            raise ValueError("resampling needs an explicit rng")
        gen = [resample(g, n_points, rng) for g in gen]
        ref = [resample(r, n_points, rng) for r in ref]
    d_gr = pairwise_chamfer(gen, ref, squared=squared, progress=progress, workers=workers)
    d_gg = pairwise_chamfer(gen, squared=squared, progress=progress, workers=workers)
    d_rr = pairwise_chamfer(ref, squared=squared, progress=progress, workers=workers)
    return {"cov": coverage(d_gr), "mmd": mmd(d_gr), "one_nna": one_nna(d_gr, d_gg, d_rr),
            "d_gr": d_gr, "d_gg": d_gg, "d_rr": d_rr}


# ----------------------------------------------------------------------------- EMD
SINKHORN = {"rel_eps": 1e-3, "scaling": 0.5, "stage_iters": 10, "max_iter": 1000, "tol": 1e-3, "block": 1024,
            "cache_bytes": 1 << 28}
"""The Sinkhorn defaults of both the numpy and the torch EMD: final ε = ``rel_eps`` × the largest
cost, ε-scaling by ``scaling`` per stage with ``stage_iters`` iterations each, at most ``max_iter``
at the final ε, stop at an L1 row-marginal error ``tol``, cost blocks of ``block`` rows, kept when
the whole cost fits ``cache_bytes``."""
EMD_EXACT_MAX = 4096
"""Largest set size :func:`emd_exact` accepts: its dense cost matrix takes n^2 x 8 bytes (128 MiB)."""


def _cost_block(a: np.ndarray, b: np.ndarray, p: int) -> np.ndarray:
    """(len(a), len(b)) |a_i - b_j|^p for one row block."""
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * (a @ b.T)
    np.maximum(d2, 0.0, out=d2)  # cancellation can give tiny negatives
    return d2 if p == 2 else np.sqrt(d2)


def emd_exact(a, b, p: int = 1) -> float:
    """Exact Earth Mover's Distance between two equal-size point sets (uniform weights).

    EMD = min over bijections phi of mean_i |a_i - b_phi(i)|^p (p = 1: plain distance, the
    usual point-cloud EMD; p = 2: squared), solved by ``scipy.optimize.linear_sum_assignment``.

    Memory: one dense (n, n) float64 cost matrix, so ``n <= EMD_EXACT_MAX``; time ~O(n^3).
    """
    a, b = _as_points(a), _as_points(b)
    if len(a) != len(b):
        raise ValueError(f"emd_exact needs equal-size sets, got {len(a)} and {len(b)} (resample first)")
    if len(a) > EMD_EXACT_MAX:
        raise ValueError(f"emd_exact is for sets of at most {EMD_EXACT_MAX} points; use emd_sinkhorn")
    if p not in (1, 2):
        raise ValueError("p must be 1 or 2")
    c = _cost_block(a, b, p)
    r, k = linear_sum_assignment(c)
    return float(c[r, k].mean())


def _lse_rows(x: np.ndarray) -> np.ndarray:
    """log-sum-exp along axis 1, stable."""
    m = x.max(axis=1)
    m = np.where(np.isfinite(m), m, 0.0)
    return m + np.log(np.exp(x - m[:, None]).sum(axis=1))


def emd_sinkhorn(a, b, eps: float | None = None, p: int = 1, max_iter: int = SINKHORN["max_iter"],
                 tol: float = SINKHORN["tol"], block: int = SINKHORN["block"],
                 cache_bytes: int = SINKHORN["cache_bytes"], return_info: bool = False):
    """Entropic approximation of the EMD (log-domain Sinkhorn with epsilon scaling).

    Solves min_P <P, C> - eps·H(P) over couplings with uniform marginals 1/n and 1/m,
    C_ij = |a_i - b_j|^p, and returns the transport cost <P, C> of the final plan. Sets may
    differ in size. As eps -> 0 the value tends to the exact EMD.

    Accuracy, measured on real garment vertex sets (tests/data/sim, 200 points each, cm):
    between different garments (EMD 16-22 cm) the default eps (1e-3 x the largest cost,
    ~0.1 cm) gives +0.2 % over :func:`emd_exact` in ~250 iterations (eps 3e-3: +0.7 %, 1e-2:
    +2.5 %). Between two subsets of one garment (EMD ~3 cm) Sinkhorn converges slowly at that
    eps: after ``max_iter`` = 1000 the marginal error is still ~1-2 % and the value 1-4 % below
    exact; eps = 3e-3 x the largest cost converges (+1.5 %, ~800-1800 iterations). Check
    ``return_info=True`` -> ``marginal_error``.

    Memory: when ``n·m·8 <= cache_bytes`` (256 MiB: up to ~5.8k x 5.8k points) the cost
    blocks are kept; otherwise they are recomputed per block of ``block`` rows in every pass,
    so the peak is a few ``block x m`` float64 arrays (1024 x 8192 -> 64 MiB each), never a
    dense n x m matrix. Time: O(n·m) per iteration (plus O(n·m·d) without the cache).

    Parameters
    ----------
    a : (n, d), b : (m, d) float
    eps : final entropic regularisation in cost units; None = 1e-3 x the largest cost
        (an upper bound from the two bounding boxes)
    p : 1 (distance) or 2 (squared distance)
    max_iter : iterations at the final eps (each intermediate stage runs ``SINKHORN['stage_iters']``)
    tol : stop when the L1 error of the row marginals (total mass 1) is below this
    block : rows per cost block
    cache_bytes : keep the cost blocks when they fit in this many bytes
    return_info : also return dict(iterations, marginal_error, eps)

    Returns
    -------
    float (and the info dict when ``return_info``).
    """
    a, b = _as_points(a), _as_points(b)
    if p not in (1, 2):
        raise ValueError("p must be 1 or 2")
    lo = np.minimum(a.min(0), b.min(0))
    hi = np.maximum(a.max(0), b.max(0))
    cmax = float(np.linalg.norm(hi - lo)) ** p or 1.0
    eps_final = float(eps) if eps is not None else SINKHORN["rel_eps"] * cmax
    if eps_final <= 0:
        raise ValueError("eps must be > 0")
    sk = _BlockSinkhorn(a, b, p, block, cache_bytes)
    iterations, err = sk.solve(_eps_schedule(cmax, eps_final), max_iter, tol)
    cost_value = sk.transport_cost(eps_final)
    if return_info:
        return cost_value, {"iterations": iterations, "marginal_error": float(err), "eps": eps_final}
    return cost_value


def _eps_schedule(cmax: float, eps_final: float) -> list[float]:
    """Epsilon scaling: cmax, cmax·scaling, ... down to ``eps_final`` (coarse problems first)."""
    schedule = []
    e = cmax
    while e > eps_final:
        schedule.append(e)
        e *= SINKHORN["scaling"]
    schedule.append(eps_final)
    return schedule


class _BlockSinkhorn:
    """Log-domain Sinkhorn potentials ``f`` (n,), ``g`` (m,) for uniform marginals, with the cost
    ``|a_i - b_j|^p`` taken in blocks of rows (kept when ``n·m·8 <= cache_bytes``, else recomputed
    per pass), so no dense n x m matrix exists beyond the cache budget."""

    def __init__(self, a: np.ndarray, b: np.ndarray, p: int, block: int, cache_bytes: int):
        self.a, self.b, self.p = a, b, p
        self.n, self.m = len(a), len(b)
        self.log_a, self.log_b = -np.log(self.n), -np.log(self.m)
        self.f = np.zeros(self.n)
        self.g = np.zeros(self.m)
        self.spans = [(s, min(s + block, self.n)) for s in range(0, self.n, block)]
        # keep the cost blocks when they fit the budget (saves the O(n m d) recomputation per pass)
        self.cached = ([_cost_block(a[s:t], b, p) for s, t in self.spans]
                       if self.n * self.m * 8 <= cache_bytes else None)

    def cost(self, k: int) -> np.ndarray:
        """(t - s, m) float64: the cost block of row span ``k``."""
        if self.cached is not None:
            return self.cached[k]
        s, t = self.spans[k]
        return _cost_block(self.a[s:t], self.b, self.p)

    def update_f(self, e: float) -> float:
        """f-step; returns the L1 row-marginal error of the plan *before* the step (free here)."""
        f, g, n = self.f, self.g, self.n
        err = 0.0
        for k, (s, t) in enumerate(self.spans):
            lse = _lse_rows((g[None, :] - self.cost(k)) / e + self.log_b)
            err += float(np.abs(np.exp(self.log_a + f[s:t] / e + lse) - 1.0 / n).sum())
            f[s:t] = -e * lse
        return err

    def update_g(self, e: float) -> None:
        """g-step, with a running column log-sum-exp over the row blocks."""
        col_max = np.full(self.m, -np.inf)
        col_sum = np.zeros(self.m)
        for k, (s, t) in enumerate(self.spans):
            x = (self.f[s:t, None] - self.cost(k)) / e + self.log_a
            new_max = np.maximum(col_max, x.max(axis=0))
            col_sum = col_sum * np.exp(col_max - new_max) + np.exp(x - new_max[None, :]).sum(axis=0)
            col_max = new_max
        self.g[:] = -e * (col_max + np.log(col_sum))

    def solve(self, schedule: list[float], max_iter: int, tol: float) -> tuple[int, float]:
        """Run the schedule (warm-started potentials); returns (iterations, last marginal error)."""
        it_total = 0
        err = np.inf
        for k, e in enumerate(schedule):
            last = k == len(schedule) - 1
            for it in range(max_iter if last else SINKHORN["stage_iters"]):
                err = self.update_f(e)
                if last and it > 0 and err < tol:
                    break  # the plan after the previous g-step already met the tolerance
                self.update_g(e)
                it_total += 1
        return it_total, err

    def transport_cost(self, e: float) -> float:
        """<P, C> of the plan of the current potentials at regularisation ``e``."""
        total = 0.0
        for k, (s, t) in enumerate(self.spans):
            c = self.cost(k)
            lp = (self.f[s:t, None] + self.g[None, :] - c) / e + self.log_a + self.log_b
            total += float((np.exp(lp) * c).sum())
        return total
