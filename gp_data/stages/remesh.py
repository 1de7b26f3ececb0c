"""Area-constrained re-triangulation of every panel: ``Garment`` -> ``Samples``.

Each panel's outline is re-triangulated in pattern space (panel-local cm) with a
constrained Delaunay quality mesher, and the mesh vertices are the garment's particles,
so the number of particles of a panel follows its area.

Method
------
* **Spacing.** ``density_cm2`` (pattern area per particle, d) corresponds to an
  equilateral mesh of edge h with d = (sqrt(3)/2) h^2 (5.4 cm^2 <-> h = 2.5 cm).
* **Outline.** Every edge is sampled from its exact curve (:func:`gp_data.pattern.curves.sample_edge`)
  with n = max(1, round(L / h)) segments, equally spaced in arc length. The edges of a
  seam (``pattern.stitches``; chained seams are grouped) all get the same n, from the
  mean of their arc lengths, so the two sides of a seam carry the same number of
  particles. The outline points are exactly the boundary particles: the mesher runs
  with Triangle's ``Y`` switch (no Steiner points on the boundary), and its vertex
  markers are checked to agree.
* **Interior.** With the boundary fixed at spacing h the outline alone holds B particles,
  so the interior must hold I* = A/d - B of them. A disk triangulation with I interior
  and B boundary vertices has T = 2 I + B - 2 triangles (Euler), so the maximum triangle
  area starts at (A / T*) / e, with e = :func:`area_efficiency` (~0.655) the measured
  mean-to-maximum triangle area ratio of Triangle's quality meshes. One fixed area factor
  for every panel cannot work: with max area = the equilateral triangle's, the count is
  1.6-3.8 x A/d over real panels, because the outline's share of the count depends on the
  panel's shape and size. A panel whose count misses A/d by more than :data:`COUNT_TOL`
  is re-meshed (at most :data:`MAX_PANEL_ITER` times; secant steps on log count vs log
  area bound, safeguarded by bisection); the closest result wins.
  How close the counts come to A/d on the real panels: docs/measurements.md.
* **Cap / exact count.** The per-garment cap ``max_particles`` is met by coarsening the
  whole garment's density (never by dropping particles), to a count in
  [(1 - :data:`CAP_BAND`) cap, cap]; ``target_particles`` solves for a density whose count
  is within :func:`target_tolerance` (1%, at least 2) of the target. Both iterate
  deterministically on the density (:func:`_solve_density`: a cheap monotone count
  predictor corrected by the real count, then bisection); the density used is recorded
  in ``Samples.density_cm2``.

Order: particles are grouped panel by panel (in ``pattern.panels`` order); within a panel
the B outline points come first (counter-clockwise from the start vertex of edge 0, the
order of :func:`gp_data.pattern.curves.panel_outline`), followed by the interior points in
boustrophedon rows of one spacing (:func:`_serpentine`; compresses better than Triangle's
insertion order). Same input and config => bit-identical output.

The mesher is the ``triangle`` package (J. R. Shewchuk's Triangle: free for non-commercial
use only; see ``docs/licences.md``). It is called only from :func:`triangulate_outline`;
swapping the mesher means reimplementing that one function.
"""
from __future__ import annotations

import math

import numpy as np
import triangle

from gp_data import geometry
from gp_data.config import DEFAULT, BuildConfig
from gp_data.errors import ConfigError, GarmentError
from gp_data.pattern import curves
from gp_data.records import Garment, Pattern, Samples, freeze

COUNT_TOL = 0.03
"""Relative per-panel count error below which a panel is not re-meshed."""
MAX_PANEL_ITER = 3
"""Extra triangulations per panel to correct its count."""
MAX_GARMENT_ITER = 24
"""Density iterations of the cap / exact-count search."""
CAP_BAND = 0.03
"""A capped garment ends with between (1 - CAP_BAND) * max_particles and max_particles particles."""
PREDICT_RATIO_MIN = 0.9
"""Lower bound of real / predicted count (measured >= 0.956 on every real garment)."""
MAX_MIN_ANGLE_DEG = 34.0
"""Triangle's Delaunay refinement is only guaranteed to terminate below ~33.8 degrees."""


def area_efficiency(boundary_share: float) -> float:
    """Mean / maximum triangle area of Triangle's quality meshes (min angle 25 deg, ``Y``).

    Calibrated on ~1,400 real GarmentCode panels: 0.655 (10%-90%: 0.63-0.67) while the
    outline holds under 40% of the panel's target count ``boundary_share`` = B / (A/d),
    falling as the graded band along the fixed outline takes over (0.60 at 0.65, 0.53 at
    0.75, 0.43 at 0.9); fitted by 0.655 - 0.9 * max(0, share - 0.4)^2.
    """
    return 0.655 - 0.9 * max(0.0, boundary_share - 0.4) ** 2


# ----------------------------------------------------------------------------- the mesher
def triangulate_outline(points: np.ndarray, max_area: float | None, min_angle: float):
    """Quality constrained Delaunay triangulation of a simple closed polygon.

    The single entry point of the third-party mesher. The polygon's points are kept, in
    order, as the first vertices of the output, and no vertex is added on the boundary
    (Triangle's ``Y`` switch), so the boundary vertices are exactly ``points``.

    Parameters
    ----------
    points : (B, 2) float64
        Counter-clockwise polygon, first point not repeated.
    max_area : float or None
        Maximum triangle area (units of ``points`` squared); None for no area bound.
    min_angle : float
        Minimum angle bound, degrees (Steiner points are added inside to meet it; near
        sharp boundary angles it may not be met since the boundary is fixed).

    Returns
    -------
    vertices : (n, 2) float64, ``vertices[:B]`` equal to ``points`` bit for bit
    triangles : (t, 3) int32, counter-clockwise, indices into ``vertices``

    Raises
    ------
    GarmentError
        ``remesh_failed`` when the mesher fails or returns a mesh that is not a
        triangulated disk with the outline as its boundary: a vertex added on the
        boundary (the outline intersects itself), an unused outline point (duplicate),
        a triangle count off Euler's T = 2 I + B - 2, or a zero-area or flipped triangle.
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    b = pts.shape[0]
    if pts.ndim != 2 or pts.shape[1] != 2 or b < 3 or not np.isfinite(pts).all():
        raise GarmentError("remesh_failed", f"outline must be (>=3, 2) finite points, got shape {pts.shape}")
    if not 0.0 < min_angle <= MAX_MIN_ANGLE_DEG:
        raise GarmentError("remesh_failed", f"min_angle must lie in (0, {MAX_MIN_ANGLE_DEG}] degrees")
    ring = np.arange(b, dtype=np.int32)
    segments = np.column_stack([ring, np.concatenate((ring[1:], ring[:1]))])
    # p: PSLG, q: quality, Y: no boundary Steiner points. Q (quiet) and z (0-based) are
    # added by the binding. Triangle's option parser reads digits and '.', not exponents,
    # so numbers are written in fixed point (callers keep max_area O(1) by scaling).
    opts = f"pq{min_angle:.12f}Y"
    if max_area is not None:
        if not (1e-9 <= max_area < 1e15):
            raise GarmentError("remesh_failed", f"max_area must lie in [1e-9, 1e15), got {max_area}")
        opts += f"a{max_area:.17f}"
    try:
        out = triangle.triangulate({"vertices": pts, "segments": segments, "segment_markers": np.ones((b, 1),
                                   dtype=np.int32)}, opts)
    except Exception as exc:  # noqa: BLE001 - the C binding raises untyped errors (e.g. on memory)
        raise GarmentError("remesh_failed", f"triangle failed: {exc}") from None
    verts = np.asarray(out.get("vertices", np.zeros((0, 2))), dtype=np.float64)
    tris = np.asarray(out.get("triangles", np.zeros((0, 3))), dtype=np.int64).reshape(-1, 3)
    markers = np.asarray(out.get("vertex_markers", np.zeros((0, 1))), dtype=np.int64).reshape(-1)
    n = verts.shape[0]
    if n < b or tris.shape[0] == 0 or not np.array_equal(verts[:b], pts):
        raise GarmentError("remesh_failed", "triangle did not return the outline points as its first vertices")
    if markers.shape[0] != n or (markers[:b] != 1).any() or (markers[b:] != 0).any():
        # A marked Steiner vertex sits on the boundary: the (discretised) outline crosses itself.
        k = int(np.argmax(markers[b:] != 0)) if (markers[b:] != 0).any() else -1
        where = f" at ({verts[b + k, 0]:.3f}, {verts[b + k, 1]:.3f})" if k >= 0 else ""
        raise GarmentError("remesh_failed", f"triangle inserted a vertex on the outline{where}: "
                           "the discretised outline intersects itself")
    used = np.zeros(n, dtype=bool)
    used[tris.ravel()] = True
    if not used.all():
        k = int(np.argmin(used))
        raise GarmentError("remesh_failed", f"outline point {k} is not used by the mesh (duplicate point?)")
    if tris.shape[0] != 2 * (n - b) + b - 2:
        raise GarmentError("remesh_failed", f"mesh is not a triangulated disk: {tris.shape[0]} triangles for "
                           f"{n - b} interior and {b} boundary vertices")
    e1 = verts[tris[:, 1]] - verts[tris[:, 0]]
    e2 = verts[tris[:, 2]] - verts[tris[:, 0]]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    if not (area2 > 0).all():
        raise GarmentError("remesh_failed", f"{int((area2 <= 0).sum())} zero-area or flipped triangles")
    return verts, tris.astype(np.int32)


# ----------------------------------------------------------------------------- outline sampling
def spacing_for_density(density_cm2: float) -> float:
    """Edge length h (cm) of the equilateral mesh with ``density_cm2`` area per vertex: d = (sqrt(3)/2) h^2."""
    return math.sqrt(2.0 * density_cm2 / math.sqrt(3.0))


def edge_lengths(pattern: Pattern) -> tuple[np.ndarray, ...]:
    """Arc length (cm) of every edge: one (n_edges,) float64 array per panel."""
    return tuple(np.array(curves.edge_lengths(p)) for p in pattern.panels)


def _seam_groups(pattern: Pattern) -> tuple[np.ndarray, np.ndarray]:
    """Connected groups of stitched edges (a seam edge may be sewn to several).

    Returns
    -------
    flat_index : (n_stitched,) int64, edges as offset[panel] + edge over all panels
    group : (n_stitched,) int64, dense group id of each
    """
    offset = np.cumsum([0] + [len(p.edges) for p in pattern.panels])
    if not pattern.stitches:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    a = np.array([offset[pattern.panel_index(s.panel_a)] + s.edge_a for s in pattern.stitches])
    b = np.array([offset[pattern.panel_index(s.panel_b)] + s.edge_b for s in pattern.stitches])
    n = int(offset[-1])
    comp = geometry.connected_components(n, a, b)
    flat = np.unique(np.concatenate([a, b]))
    _, group = np.unique(comp[flat], return_inverse=True)
    return flat, group.reshape(-1)


def _segment_counts(flat_len: np.ndarray, seams: tuple[np.ndarray, np.ndarray], splits: np.ndarray,
                    spacing_cm: float) -> tuple[np.ndarray, ...]:
    flat_len_h = flat_len / spacing_cm
    flat, group = seams
    if flat.size:
        mean = np.bincount(group, weights=flat_len_h[flat]) / np.bincount(group)
        flat_len_h[flat] = mean[group]
    counts = np.maximum(np.rint(flat_len_h), 1).astype(np.int64)
    return tuple(np.split(counts, splits))


def edge_segment_counts(pattern: Pattern, spacing_cm: float,
                        lengths: tuple[np.ndarray, ...] | None = None) -> tuple[np.ndarray, ...]:
    """Number of outline segments per edge at spacing ``spacing_cm``.

    n = max(1, round(L / h)) per edge; all edges of one seam (stitches, chained) get the
    count of their mean arc length, so both sides of a seam have the same particles.

    Parameters
    ----------
    pattern : Pattern
    spacing_cm : float, h
    lengths : optional precomputed :func:`edge_lengths`

    Returns
    -------
    One (n_edges,) int64 array per panel (aligned with ``pattern.panels``).
    """
    if lengths is None:
        lengths = edge_lengths(pattern)
    splits = np.cumsum([len(x) for x in lengths])[:-1]
    return _segment_counts(np.concatenate(lengths), _seam_groups(pattern), splits, spacing_cm)


# ----------------------------------------------------------------------------- one panel
def mesh_panel(outline: np.ndarray, area_cm2: float, density_cm2: float, min_angle: float):
    """Re-triangulate one panel outline so that its vertex count approaches area / density.

    Parameters
    ----------
    outline : (B, 2) float64, cm, counter-clockwise boundary points (kept exactly)
    area_cm2 : float, panel area (exact curves)
    density_cm2 : float, pattern area per particle
    min_angle : float, degrees

    Returns
    -------
    vertices : (n, 2) float64, cm; ``vertices[:B] == outline``
    triangles : (t, 3) int32
    """
    b = outline.shape[0]
    h = spacing_for_density(density_cm2)
    # Mesh in units of h, relative to the outline's lower-left corner: the area bound is
    # O(1) whatever the density, and coordinates stay small.
    origin = outline.min(axis=0)
    pts = (outline - origin) / h
    area = area_cm2 / (h * h)
    target = area_cm2 / density_cm2
    interior = target - b
    if interior < 1.0:
        # Boundary-dominated panel: no area bound, only the interior points the angle bound needs.
        verts, tris = triangulate_outline(pts, None, min_angle)
    else:
        # Secant search on log(interior count) vs log(max area), safeguarded by bisection:
        # the count is a steppy, locally steeper-than-1/a function of the area bound
        # (refinement patterns snap), so plain proportional updates oscillate.
        x = math.log(area / (2.0 * interior + b - 2.0) / area_efficiency(b / target))
        y_aim = math.log(interior)
        slope, prev = -1.0, None
        lo_x, hi_x = -math.inf, math.inf  # bracket: count too high at lo_x, too low at hi_x
        best = None
        for _ in range(MAX_PANEL_ITER + 1):
            verts, tris = triangulate_outline(pts, math.exp(x), min_angle)
            n = verts.shape[0]
            err = abs(n - target)
            if best is None or err < best[0]:
                best = (err, verts, tris)
            if err <= COUNT_TOL * target:
                break
            y = math.log(max(n - b, 0.5))
            if n > target:
                lo_x = max(lo_x, x)
            else:
                hi_x = min(hi_x, x)
            if prev is not None and prev[1] != y:
                slope = min(max((y - prev[1]) / (x - prev[0]), -4.0), -0.3)
            prev = (x, y)
            x_new = x + min(max((y_aim - y) / slope, -1.0), 1.0)
            if not lo_x < x_new < hi_x:
                x_new = 0.5 * (lo_x + hi_x)
            x = x_new
        _, verts, tris = best
    local = verts * h + origin
    local[:b] = outline  # exact outline points (the scaling round trip is not exact)
    return _serpentine(local, tris, b, h)


def _serpentine(local: np.ndarray, tris: np.ndarray, b: int, h: float):
    """Reorder the interior points along boustrophedon rows of height h (triangles remapped).

    Triangle emits Steiner points in insertion order, which jumps around the panel; a
    spatially coherent order makes consecutive particles close in (u, v) and (x, y, z),
    which shrinks the byte-stream-split + zstd shards by ~8% (benchmarks/parquet_layout.py).
    Stable sort on integer keys: deterministic.
    """
    inner = local[b:]
    if inner.shape[0] < 2:
        return local, tris
    row = np.floor((inner[:, 1] - inner[:, 1].min()) / h).astype(np.int64)
    along = np.where(row % 2 == 0, inner[:, 0], -inner[:, 0])
    order = np.lexsort((along, row))
    perm = np.concatenate([np.arange(b), b + order])
    inverse = np.empty_like(perm)
    inverse[perm] = np.arange(perm.size)
    return local[perm], inverse[tris].astype(tris.dtype)


# ----------------------------------------------------------------------------- one garment
class _Mesher:
    """Meshes a pattern at a given density; caches the density-independent geometry."""

    def __init__(self, pattern: Pattern, min_angle: float):
        self.pattern = pattern
        self.min_angle = min_angle
        lengths = edge_lengths(pattern)
        self.flat_len = np.concatenate(lengths)
        self.splits = np.cumsum([len(x) for x in lengths])[:-1]
        self.seams = _seam_groups(pattern)
        self.areas = np.array([curves.panel_area(p) for p in pattern.panels])
        self.cache: dict[float, list] = {}

    def segment_counts(self, density: float) -> tuple[np.ndarray, ...]:
        return _segment_counts(self.flat_len, self.seams, self.splits, spacing_for_density(density))

    def boundary_counts(self, density: float) -> np.ndarray:
        """(n_panels,) int64 outline points per panel at ``density`` (cheap: no meshing)."""
        return np.array([c.sum() for c in self.segment_counts(density)])

    def predict(self, density: float) -> float:
        """Cheap count estimate: per panel the larger of A/d and its outline points."""
        return float(np.maximum(self.areas / density, self.boundary_counts(density)).sum())

    def mesh(self, density: float) -> list:
        if density in self.cache:
            return self.cache[density]
        counts = self.segment_counts(density)
        out = []
        for i, panel in enumerate(self.pattern.panels):
            outline, _ = curves.panel_outline(panel, n_segments=counts[i])
            try:
                local, _ = mesh_panel(outline, float(self.areas[i]), density, self.min_angle)
            except GarmentError as exc:
                raise GarmentError(exc.category, f"panel {panel.name!r}: {exc.message}", file=self.pattern.source,
                                   field=f"$.pattern.panels.{panel.name}") from None
            out.append((local, outline.shape[0]))
        self.cache = {density: out}  # only the latest is needed again
        return out

    def count(self, density: float) -> int:
        return int(sum(x[0].shape[0] for x in self.mesh(density)))


def target_tolerance(target: int) -> int:
    """Allowed |count - target| of the exact-count mode: 1% of the target, at least 2 particles."""
    return max(2, math.ceil(0.01 * target))


def _solve_density(m: _Mesher, lo: int, hi: int, d0: float, err_file: str, what: str) -> float:
    """A density whose particle count lies in [lo, hi] (deterministic search).

    Predictor-corrector on x = log(density): the cheap, monotone predictor
    (:meth:`_Mesher.predict`) scaled by the ratio real / predicted count at the last
    density is inverted by bisection (no meshing) to give the next density; once the real
    count is bracketed, a step that leaves the bracket or stalls is replaced by the
    bracket's midpoint. Raises ``remesh_failed`` when no density gives a count in range
    (e.g. the panels' outline vertices alone exceed ``hi``).
    """
    aim = 0.5 * (lo + hi)
    x_min, x_max = math.log(d0) - 8.0, math.log(d0) + 8.0

    def invert(ratio: float) -> float:
        a, b = x_min, x_max  # predict is non-increasing in x
        for _ in range(48):
            mid = 0.5 * (a + b)
            if m.predict(math.exp(mid)) * ratio > aim:
                a = mid
            else:
                b = mid
        return 0.5 * (a + b)

    x = invert(1.0)
    above = -math.inf  # largest x seen with count > hi (density too low)
    below = math.inf  # smallest x seen with count < lo (density too high)
    for _ in range(MAX_GARMENT_ITER):
        c = m.count(math.exp(x))
        if lo <= c <= hi:
            return math.exp(x)
        if c > hi:
            above = max(above, x)
        else:
            below = min(below, x)
        x_new = invert(c / m.predict(math.exp(x)))
        if not above < x_new < below or x_new == x:
            if math.isfinite(above) and math.isfinite(below):
                x_new = 0.5 * (above + below)
            else:  # one-sided: a plain step with count ~ 1 / density
                x_new = x + math.log(c / aim)
        if below - above < 1e-9 or not x_min <= x_new <= x_max:
            break
        x = x_new
    floor = int(sum(len(p.vertices) for p in m.pattern.panels))
    raise GarmentError(
        "remesh_failed",
        f"no density gives {what} (particle count in [{lo}, {hi}]); the panels' corners alone are "
        f"{floor} particles", file=err_file)


def remesh_garment(garment: Garment, config: BuildConfig = DEFAULT) -> Samples:
    """Particles of a garment in panel-local pattern space.

    Parameters
    ----------
    garment : Garment (only ``garment.pattern`` is used)
    config : ``density_cm2``, ``max_particles``, ``target_particles``, ``min_angle_deg``

    Returns
    -------
    Samples with ``local`` (n, 2) float64 cm, ``panel`` (n,) int16, ``boundary`` (n,) bool,
    ``xyz`` None and ``density_cm2`` the density used (>= ``config.density_cm2`` when the
    cap coarsened it; the solved density in exact-count mode). Order: see the module docstring.

    Raises
    ------
    GarmentError
        ``remesh_failed`` (mesher failure or degenerate mesh, or no density meets the cap /
        the target count), with the spec file and the panel's JSON path.
    ConfigError
        ``min_angle_deg`` outside (0, 34] (Triangle's refinement may not terminate above ~33.8).
    """
    return remesh_pattern(garment.pattern, config)


def remesh_pattern(pattern: Pattern, config: BuildConfig = DEFAULT) -> Samples:
    """:func:`remesh_garment` on a bare :class:`~gp_data.records.Pattern`."""
    if not 0.0 < config.min_angle_deg <= MAX_MIN_ANGLE_DEG:
        raise ConfigError(f"min_angle_deg must lie in (0, {MAX_MIN_ANGLE_DEG}], got {config.min_angle_deg}")
    m = _Mesher(pattern, float(config.min_angle_deg))
    density = float(config.density_cm2)
    cap = int(config.max_particles)
    if config.target_particles is not None:
        t = int(config.target_particles)
        tol = target_tolerance(t)
        density = _solve_density(m, t - tol, min(t + tol, cap), float(m.areas.sum()) / t, pattern.source,
                                 f"the target {t} +- {tol}")
    elif m.predict(density) * PREDICT_RATIO_MIN > cap or m.count(density) > cap:
        # (The first test skips meshing at the configured density when the cheap predictor
        # already proves the count exceeds the cap.)
        # Coarsen: aim just under the cap (within CAP_BAND), never above it.
        density = _solve_density(m, int((1.0 - CAP_BAND) * cap), cap, density, pattern.source,
                                 f"at most {cap} particles")
    parts = m.mesh(density)
    local = np.concatenate([p[0] for p in parts])
    sizes = np.array([p[0].shape[0] for p in parts])
    panel = np.repeat(np.arange(len(parts), dtype=np.int16), sizes)
    start = np.concatenate([[0], np.cumsum(sizes)[:-1]])
    nb = np.array([p[1] for p in parts])
    # boundary[k] = (k - start of its panel) < B of its panel
    boundary = (np.arange(local.shape[0]) - np.repeat(start, sizes)) < np.repeat(nb, sizes)
    freeze(local, panel, boundary)
    return Samples(local=local, panel=panel, boundary=boundary, xyz=None, density_cm2=density)
