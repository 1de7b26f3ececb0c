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
The distances themselves (Chamfer, one-sided Chamfer, exact and Sinkhorn EMD, nearest neighbours)
are :mod:`gp_data.analysis.metrics_torch`, the torch side of the one metrics module; here an
:class:`Objective` binds one of them to a projection and an observation, with the guidance's
reduction (per-point sums) and the Sinkhorn settings of guidance (:data:`GUIDANCE_SINKHORN`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from gp_data.analysis import metrics
from gp_data.analysis.metrics_torch import (
    SinkhornState,
    emd_exact,
    emd_sinkhorn,
    nearest,
    pair_distance,
    reduce_terms,
)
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

LOSSES = ("emd", "chamfer", "one_sided_chamfer")
EMD_EXACT_MAX = metrics.EMD_EXACT_MAX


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
    emd_p: int = 1
    """Guidance cost of the EMD, |a − b|^p (the reported :meth:`value` is always the p = 1 EMD in cm)."""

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
        """Unit exponent of :meth:`value`: 1 for EMD (cm), 2 for the squared Chamfer losses (cm²)."""
        return 1 if self.loss == "emd" else 2

    @property
    def guidance_power(self) -> int:
        """Unit exponent of the differentiated loss (``emd_p`` for EMD, 2 for Chamfer)."""
        return self.emd_p if self.loss == "emd" else 2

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
            self._resampled[n] = metrics.resample(self.target, n, np.random.default_rng(self.seed))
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
            d = pair_distance(y, pts[ia], True)
            self.last_value = float(d.detach().mean())
            return reduce_terms(d, red, ia, pts.shape[0])
        if self.loss == "chamfer":
            ia, _ = nearest(pts, y)
            ib, _ = nearest(y, pts)
            da, db = pair_distance(pts, y[ia], True), pair_distance(y, pts[ib], True)
            self.last_value = float(da.detach().mean() + db.detach().mean())
            return reduce_terms(da, red, ia, y.shape[0]) + reduce_terms(db, red, ib, pts.shape[0])
        if red == "balanced":  # a bijection: every weight is 1
            red = "sum"
        if self.emd_method(pts.shape[0]) == "exact":
            v = emd_exact(pts, y, p=self.emd_p, reduction="sum")
        else:
            st = self._states.setdefault(key, SinkhornState())
            v = emd_sinkhorn(pts, y, p=self.emd_p, reduction="sum", state=st,
                             **{**GUIDANCE_SINKHORN, **self.sinkhorn})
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
