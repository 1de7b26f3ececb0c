"""Training-free recovery of a full sewing pattern (edges, curves, stitches, placement) from clean particles.

Beyond the paper's Delaunay baseline (:mod:`gp_data.pattern.recover`, panel regions only):

1. panels: the baseline's clusters and regions; each panel's outline is the region's exterior
   ring, an ordered loop of (boundary) particles, made counter-clockwise;
2. edges: the loop is split at corners (turning angle above ``corner_deg`` at particle
   resolution, local maxima) and where its seam partner changes (boundary particles of two panels
   that coincide in 3D lie on a seam; the partner is the other panel); each piece is fitted as a
   line, a quadratic, a circle arc or a cubic, the first whose worst deviation is under
   ``fit_tol`` x spacing (else the cubic);
3. stitches: edge A is sewn to edge B when most of A's particles coincide in 3D with B's and
   vice versa;
4. placement: a rigid fit (Kabsch) of each panel's local 2D particles, (x, y, 0), to their 3D
   positions.

The panel-local frame is the packed (u, v) frame shifted to the loop start, so recovered outlines
can be compared with the packed truth directly (``offsets``). Coincidence needs a 3D side where
stitched edges meet (a drape, or a sewn box mesh); GarmentCode's rigid placement keeps panels
apart, so there only corners split edges and no stitches are found (docs/patterns.md).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from gp_data.errors import GarmentError
from gp_data.records import Edge, Panel, Pattern, Stitch, freeze


@dataclass(frozen=True)
class VectorizeConfig:
    """Parameters of :func:`recover_pattern` (lengths x the particle spacing s).

    corner_deg : a loop particle whose turning angle exceeds this is a corner (local maxima only)
    coincide : boundary particles closer than this x s in 3D are on the same seam point
    fit_tol : a curve model is accepted when its worst deviation is under this x s
    min_run : partner runs shorter than this many particles are absorbed by their neighbours
    denoise : "auto" (denoise (u, v) when it is noisy, see :func:`denoise_uv`), "on" or "off"
    denoise_k : 3D neighbours of the local affine fits
    min_panel_points : after denoising, clusters of fewer particles are dropped as noise
    """

    corner_deg: float = 20.0
    coincide: float = 0.05
    fit_tol: float = 0.03
    min_run: int = 2
    denoise: str = "auto"
    denoise_k: int = 48
    min_panel_points: int = 12


DEFAULT_VECTORIZE = VectorizeConfig()


@dataclass(frozen=True)
class RecoveredPattern:
    """The result of :func:`recover_pattern`.

    pattern : records.Pattern (panels ``panel_<k>_<side>``; loops counter-clockwise)
    offsets : (k, 2) float64, cm: packed (u, v) = panel-local + offsets[k]
    regions : list of shapely geometries, the baseline's panel regions (packed frame)
    spacing : float, cm
    """

    pattern: Pattern
    offsets: np.ndarray
    regions: list
    spacing: float


# ----------------------------------------------------------------------------- curve fitting
def _chord_params(p: np.ndarray) -> np.ndarray:
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    return d / d[-1] if d[-1] > 0 else np.linspace(0, 1, len(p))


def _bernstein(t: np.ndarray, k: int) -> np.ndarray:
    from math import comb

    return np.stack([comb(k, i) * t**i * (1 - t) ** (k - i) for i in range(k + 1)], axis=1)


def _fit_bezier(p: np.ndarray, k: int):
    """Least-squares Bezier of degree k with fixed ends; returns (interior controls, max error)."""
    t = _chord_params(p)
    basis = _bernstein(t, k)
    rhs = p - basis[:, :1] * p[0] - basis[:, -1:] * p[-1]
    ctrl, *_ = np.linalg.lstsq(basis[:, 1:-1], rhs, rcond=None)
    for _ in range(2):  # one or two steps of parameter correction (project on the curve)
        full = np.vstack([p[0], ctrl, p[-1]])
        dense = np.linspace(0, 1, 257)
        c = _bernstein(dense, k) @ full
        j = np.argmin(np.linalg.norm(p[:, None] - c[None], axis=2), axis=1)
        t = dense[j]
        t[0], t[-1] = 0.0, 1.0
        basis = _bernstein(t, k)
        rhs = p - basis[:, :1] * p[0] - basis[:, -1:] * p[-1]
        ctrl, *_ = np.linalg.lstsq(basis[:, 1:-1], rhs, rcond=None)
    full = np.vstack([p[0], ctrl, p[-1]])
    c = _bernstein(np.linspace(0, 1, 257), k) @ full
    err = float(np.min(np.linalg.norm(p[:, None] - c[None], axis=2), axis=1).max())
    return ctrl, err


def _fit_arc(p: np.ndarray):
    """Circle arc through the end points fitted to p; returns ((radius, large_arc, right), max error) or None."""
    from gp_data.pattern.curves import arc_geometry
    from gp_data.pattern.tensor import _arc_from_points

    s, e = p[0], p[-1]
    m = len(p)
    q1, q2 = p[m // 3], p[(2 * m) // 3]
    if np.allclose(q1, s) or np.allclose(q2, e):
        return None
    params = _arc_from_points(s, e, q1, q2)
    c, r, _, _ = arc_geometry(s, e, *params)
    err = float(np.abs(np.linalg.norm(p - c, axis=1) - r).max())
    return params, err


def fit_edge(p: np.ndarray, tol: float):
    """Fit one outline piece.

    p : (k, 2) float64 cm, ordered points from start to end vertex
    tol : accept the first model (line, quadratic, arc, cubic) whose worst deviation is < tol (cm)

    Returns
    -------
    (kind, controls (j, 2) absolute cm, circle params or None, max deviation cm)
    """
    s, e = p[0], p[-1]
    d = e - s
    ln = float(np.hypot(*d))
    if len(p) <= 2 or ln == 0:
        return "straight", np.zeros((0, 2)), None, 0.0
    n = np.array([-d[1], d[0]]) / ln
    line_err = float(np.abs((p - s) @ n).max())
    if line_err < tol:
        return "straight", np.zeros((0, 2)), None, line_err
    best = ("straight", np.zeros((0, 2)), None, line_err)
    q, qerr = _fit_bezier(p, 2)
    if qerr < tol:
        return "quadratic", q, None, qerr
    if qerr < best[3]:
        best = ("quadratic", q, None, qerr)
    arc = _fit_arc(p)
    if arc is not None and arc[1] < tol:
        return "circle", np.zeros((0, 2)), arc[0], arc[1]
    if len(p) >= 4:
        c, cerr = _fit_bezier(p, 3)
        if cerr < best[3]:
            best = ("cubic", c, None, cerr)
    if arc is not None and arc[1] < best[3]:
        best = ("circle", np.zeros((0, 2)), arc[0], arc[1])
    return best


# ----------------------------------------------------------------------------- loops
def _loop_indices(region, uv: np.ndarray, tree) -> np.ndarray:
    """Particle indices along the region's largest exterior ring, counter-clockwise."""
    import shapely

    geoms = [g for g in getattr(region, "geoms", [region]) if g.geom_type == "Polygon" and not g.is_empty]
    if not geoms:
        return np.zeros(0, dtype=np.int64)
    poly = max(geoms, key=lambda g: g.area)
    ring = shapely.orient_polygons(poly).exterior if hasattr(shapely, "orient_polygons") else \
        shapely.geometry.polygon.orient(poly, 1.0).exterior
    xy = np.asarray(ring.coords)[:-1]
    _, idx = tree.query(xy)
    # drop repeats (a ring may touch itself at a pinch point)
    keep = np.r_[True, idx[1:] != idx[:-1]]
    idx = idx[keep]
    if len(idx) > 1 and idx[0] == idx[-1]:
        idx = idx[:-1]
    return idx.astype(np.int64)


def _turning(p: np.ndarray) -> np.ndarray:
    """Turning angle (deg) at each point of a closed polyline (n, 2)."""
    a = p - np.roll(p, 1, axis=0)
    b = np.roll(p, -1, axis=0) - p
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    dot = (a * b).sum(axis=1)
    return np.degrees(np.abs(np.arctan2(cross, dot)))


def _kabsch(local: np.ndarray, xyz: np.ndarray):
    """Proper rotation R and translation T minimising |R·(x, y, 0) + T − xyz|."""
    a = np.c_[local, np.zeros(len(local))]
    ca, cb = a.mean(axis=0), xyz.mean(axis=0)
    h = (a - ca).T @ (xyz - cb)
    u, _, vt = np.linalg.svd(h)
    dd = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, dd]) @ u.T
    return r, cb - r @ ca


def _euler_xyz(r: np.ndarray) -> np.ndarray:
    """GarmentCode Euler angles (degrees) of R = Rz·Ry·Rx."""
    import warnings

    from scipy.spatial.transform import Rotation

    with warnings.catch_warnings():  # gimbal lock: scipy picks one of the equivalent triples, which is fine
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_matrix(r).as_euler("xyz", degrees=True)


# ----------------------------------------------------------------------------- denoising
def denoise_uv(uv: np.ndarray, xyz: np.ndarray, k: int = 48, rounds: int = 2):
    """Estimate clean (u, v) from noisy (u, v) and clean 3D positions.

    The pattern map is locally affine (exactly so for a rigid placement, nearly so for a drape): each
    particle's (u, v) is replaced by an affine function of xyz fitted to its ``k`` nearest 3D neighbours
    that belong to the same panel. Neighbours across a seam (adjacent in 3D, far apart in the pattern)
    are excluded: a neighbour counts when its pattern distance exceeds its 3D distance by less than
    3 robust standard deviations (+ 1 cm) of that excess. Two rounds (the second on the first's output).

    Returns
    -------
    uv_hat : (n, 2) float64 cm
    residual : float, median |uv - uv_hat| of the input (cm; ~0 for clean particles)
    """
    from scipy.spatial import cKDTree

    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    k = int(min(k, len(uv) - 1))
    d3, nb = cKDTree(xyz).query(xyz, k=k + 1)
    x = xyz[nb] - xyz[:, None]  # (n, k+1, 3), centred on the particle
    design = np.concatenate([x, np.ones(x.shape[:2] + (1,))], axis=2)  # (n, k+1, 4)
    cur = uv
    residual = 0.0
    for r in range(rounds):
        excess = np.linalg.norm(cur[nb] - cur[:, None], axis=2) - d3
        e = excess[:, 1:]
        med = np.median(e)
        mad = 1.4826 * np.median(np.abs(e - med))
        w = (excess <= med + 3 * mad + 1.0).astype(np.float64)
        w[:, 0] = 1.0
        a = np.einsum("nki,nk,nkj->nij", design, w, design) + 1e-6 * np.eye(4)
        rhs = np.einsum("nki,nk,nkj->nij", design, w, uv[nb])
        coef = np.linalg.solve(a, rhs)  # (n, 4, 2)
        new = coef[:, 3]  # the fit at the particle itself (x = 0)
        few = w.sum(axis=1) < 8  # too few same-panel neighbours for a stable fit: keep the input
        new[few] = cur[few]
        if r == 0:
            residual = float(np.median(np.linalg.norm(uv - new, axis=1)))
        cur = new
    return cur, residual


# ----------------------------------------------------------------------------- main
def _check(uv, xyz, boundary):
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    b = np.asarray(boundary)
    if uv.ndim != 2 or uv.shape[1] != 2 or xyz.shape != (len(uv), 3) or b.shape != (len(uv),):
        raise GarmentError("bad_particles", f"expected uv (n, 2), xyz (n, 3), boundary (n,); got {uv.shape}, "
                           f"{xyz.shape}, {b.shape}")
    if not (np.isfinite(uv).all() and np.isfinite(xyz).all()):
        raise GarmentError("non_finite", "particles hold NaN or inf", field="u, v, x, y, z")
    b = b.astype(bool)
    if len(uv) < 10:
        raise GarmentError("bad_particles", f"{len(uv)} particles: too few to recover a pattern")
    if not b.any() or b.all():
        raise GarmentError("bad_particles", "no boundary flags (every particle has the same boundary value): the "
                           "outline cannot be recovered", field="boundary")
    return uv, xyz, b


def recover_pattern(uv, xyz, boundary, name: str = "recovered",
                    config: VectorizeConfig = DEFAULT_VECTORIZE) -> RecoveredPattern:
    """Recover a full GarmentCode-style pattern from one garment's particles.

    Parameters
    ----------
    uv : (n, 2) float, cm, packed pattern position
    xyz : (n, 3) float, cm, 3D position
    boundary : (n,) bool
    name : the pattern's name

    Returns
    -------
    RecoveredPattern

    Raises
    ------
    GarmentError ``non_finite`` (NaN/inf), ``bad_particles`` (no boundary flags, too few
    particles, fewer than two panels).
    """
    from scipy.spatial import cKDTree

    from gp_data.pattern.recover import (
        DEFAULT_RECOVER,
        recover_panels,
        recover_triangles,
    )

    uv, xyz, b = _check(uv, xyz, boundary)
    noisy = False
    if config.denoise != "off":
        from gp_data.pattern.recover import estimate_spacing

        # clean particles fit small local affine maps (12 neighbours) to a small fraction of the spacing
        noisy = config.denoise == "on" or denoise_uv(uv, xyz, 12, rounds=1)[1] > 0.2 * estimate_spacing(uv)
        if noisy:
            uv = denoise_uv(uv, xyz, config.denoise_k)[0]
    rc = DEFAULT_RECOVER
    if config.denoise != "off" and noisy:
        # what noise leaves after denoising: stray particles forming tiny clusters; drop them
        rc = dataclasses.replace(rc, min_points=max(rc.min_points, config.min_panel_points))
    _, _, labels, s = recover_triangles(uv, b, config=rc)
    regions = recover_panels(uv, b, spacing=s, config=rc)
    if len(regions) < 2:
        raise GarmentError("bad_particles", f"{len(regions)} panel found: a garment needs at least two panels")
    tree_uv = cKDTree(uv)
    loops = [_loop_indices(r, uv, tree_uv) for r in regions]
    loop_of = np.full(len(uv), -1, dtype=np.int64)  # which panel loop a particle is on
    pos_of = np.full(len(uv), -1, dtype=np.int64)
    for k, lp in enumerate(loops):
        loop_of[lp], pos_of[lp] = k, np.arange(len(lp))
    on_loop = np.flatnonzero(loop_of >= 0)
    # seam partners: loop particles of another panel (or far along the same loop) coinciding in 3D
    tree3 = cKDTree(xyz[on_loop])
    tol = config.coincide * s
    pairs = tree3.query_pairs(tol, output_type="ndarray")
    pa_ = pb_ = np.zeros(0, dtype=np.int64)
    if len(pairs):
        pa_, pb_ = on_loop[pairs[:, 0]], on_loop[pairs[:, 1]]
        # the same panel counts only when the two particles are far apart in the pattern
        same = loop_of[pa_] == loop_of[pb_]
        far = np.linalg.norm(uv[pa_] - uv[pb_], axis=1) > 3 * s
        keep = ~same | far
        pa_, pb_ = pa_[keep], pb_[keep]
    partners: dict[int, list[int]] = {}
    for x, y in zip(np.r_[pa_, pb_].tolist(), np.r_[pb_, pa_].tolist()):
        partners.setdefault(x, []).append(y)

    # --- split each loop into edges ------------------------------------------------------------
    pieces = []  # per panel: list of (start pos, end pos) on its loop (end inclusive, wraps)
    split_sets, corners = [], []
    for k, lp in enumerate(loops):
        m = len(lp)
        if m < 3:
            split_sets.append(set())
            corners.append(np.zeros(m, bool))
            continue
        p = uv[lp]
        ang = _turning(p)
        corner = (ang > config.corner_deg) & (ang >= np.roll(ang, 1)) & (ang >= np.roll(ang, -1))
        lab = np.array([loop_of[partners[i][0]] if i in partners else -1 for i in lp.tolist()])
        # smooth tiny runs (a single unmatched particle inside a seam)
        if config.min_run > 1 and (lab >= 0).any():
            for _ in range(2):
                change = np.flatnonzero(lab != np.roll(lab, 1))
                if len(change) < 2:
                    break
                runs = np.diff(np.r_[change, change[0] + m])
                for c0, ln in zip(change, runs):
                    if ln < config.min_run:
                        idx = (c0 + np.arange(ln)) % m
                        lab[idx] = lab[(c0 - 1) % m]
        splits = set(np.flatnonzero(corner).tolist())
        for i in np.flatnonzero(lab != np.roll(lab, 1)).tolist():  # lab[i-1] != lab[i]
            a, c = lab[(i - 1) % m], lab[i]
            if a >= 0 and c < 0:
                splits.add((i - 1) % m)
            elif a < 0 and c >= 0:
                splits.add(i)
            else:  # seam to seam: the vertex is the particle that meets both partner panels
                both = [j for j in ((i - 1) % m, i) if {loop_of[q] for q in partners.get(int(lp[j]), [])} >= {a, c}]
                splits.add(both[0] if both else i)
        split_sets.append(splits)
        corners.append(corner)
    # a vertex on one side of a seam is a vertex on the other side too (GarmentCode stitches whole edges)
    for _ in range(3):
        added = False
        for k, lp in enumerate(loops):
            for x in list(split_sets[k]):
                for j in partners.get(int(lp[x]), []):
                    kk = loop_of[j]
                    if pos_of[j] not in split_sets[kk] and len(loops[kk]) >= 3:
                        split_sets[kk].add(int(pos_of[j]))
                        added = True
        if not added:
            break
    for k, lp in enumerate(loops):
        m = len(lp)
        if m < 3:
            pieces.append([])
            continue
        p = uv[lp]
        corner = corners[k]
        sp = sorted(split_sets[k])
        # merge split points closer than 2 particles (one vertex seen twice)
        merged = []
        for x in sp:
            if merged and x - merged[-1] < 2:
                if corner[x] and not corner[merged[-1]]:
                    merged[-1] = x
                continue
            merged.append(x)
        if len(merged) > 1 and merged[0] + m - merged[-1] < 2:
            merged.pop()
        if len(merged) < 2:  # a smooth closed loop: split at the start and the farthest point
            a0 = merged[0] if merged else 0
            far = int(np.argmax(np.linalg.norm(p - p[a0], axis=1)))
            merged = sorted({a0, far})
        pieces.append([(merged[q], merged[(q + 1) % len(merged)]) for q in range(len(merged))])

    # --- panels ---------------------------------------------------------------------------------
    centroids = np.array([uv[lp].mean(axis=0) if len(lp) else [np.nan, np.nan] for lp in loops])
    order_u = np.sort(centroids[:, 0][np.isfinite(centroids[:, 0])])
    # the packer lays the back panels out shifted in u: the widest gap between panel centroids splits the sides
    cut = None
    if len(order_u) > 1:
        g = int(np.argmax(np.diff(order_u)))
        cut = 0.5 * (order_u[g] + order_u[g + 1])
    panels, offsets, piece_edge = [], [], {}
    for k, lp in enumerate(loops):
        if not pieces[k]:
            continue
        m = len(lp)
        origin = uv[lp[pieces[k][0][0]]]
        verts, edges = [], []
        nk = len(pieces[k])
        for q, (a, c) in enumerate(pieces[k]):
            idx = lp[(a + np.arange(((c - a) % m) + 1)) % m]
            pts = uv[idx] - origin
            kind, ctrl, circ, _ = fit_edge(pts, config.fit_tol * s)
            verts.append(pts[0])
            edges.append(Edge(q, (q + 1) % nk, kind, ctrl, circ, None))
            piece_edge[(k, a)] = (len(panels), q)
        ids = np.flatnonzero(labels == k)
        local = uv[ids] - origin
        r, t = _kabsch(local, xyz[ids])
        side = "f" if cut is None or centroids[k, 0] < cut else "b"
        vv = np.asarray(verts)
        rot, trans = _euler_xyz(r), t
        freeze(vv, rot, trans, *(e.controls for e in edges))
        panels.append(Panel(f"panel_{len(panels)}_{side}", vv, tuple(edges), rot, trans, None))
        offsets.append(origin)

    # --- stitches: mutual majority of coinciding particles ----------------------------------------
    def piece_of(i: int):
        k = loop_of[i]
        if k < 0 or not pieces[k]:
            return None
        pos, m = pos_of[i], len(loops[k])
        for a, c in pieces[k]:
            if (pos - a) % m <= (c - a) % m and (pos - a) % m not in (0, (c - a) % m):
                return (k, a)
        return None

    votes: dict = {}
    for k, lp in enumerate(loops):
        m = len(lp)
        for a, c in pieces[k]:
            inner = lp[(a + 1 + np.arange(max((c - a) % m - 1, 0))) % m]
            cnt: dict = {}
            for i in inner.tolist():
                for j in partners.get(i, []):
                    pc = piece_of(j)
                    if pc is not None and pc != (k, a):
                        cnt[pc] = cnt.get(pc, 0) + 1
            if cnt and len(inner):
                best = max(cnt, key=lambda x: (cnt[x], -x[0], -x[1]))
                if cnt[best] >= 0.5 * len(inner):
                    votes[(k, a)] = best
    def ends(key):
        k, a = key
        m = len(loops[k])
        c = next(c for a2, c in pieces[k] if a2 == a)
        return xyz[loops[k][a]], xyz[loops[k][c % m]]

    def _right_wrong(a_key, b_key, panel_a, panel_b) -> bool:
        # GarmentCode joins a stitch's edges start-to-end unless it is flagged right_wrong (start-to-start);
        # the export may reverse either loop to restore GarmentCode's winding, which flips that edge. The sense
        # (not the xor) was chosen by GarmentCode's mesher on the 12 drapes: 9/12 recovered specs mesh, 8/12 the other way
        from gp_data.pattern.tensor import _faces_outward

        (sa, ea), (sb, eb) = ends(a_key), ends(b_key)
        same = np.linalg.norm(sa - sb) + np.linalg.norm(ea - eb) < np.linalg.norm(sa - eb) + np.linalg.norm(ea - sb)
        return not (bool(same) ^ (not _faces_outward(panel_a)) ^ (not _faces_outward(panel_b)))

    stitches, seen = [], set()
    for a_key, b_key in votes.items():
        if votes.get(b_key) == a_key and frozenset((a_key, b_key)) not in seen and a_key in piece_edge \
                and b_key in piece_edge:
            seen.add(frozenset((a_key, b_key)))
            (pa, ea), (pb, eb) = piece_edge[a_key], piece_edge[b_key]
            stitches.append(Stitch(panels[pa].name, ea, panels[pb].name, eb,
                                   _right_wrong(a_key, b_key, panels[pa], panels[pb])))
    stitches.sort(key=lambda st: ([p.name for p in panels].index(st.panel_a), st.edge_a))
    pat = Pattern(name, tuple(panels), tuple(stitches), "", 100.0)
    return RecoveredPattern(pat, np.asarray(offsets, dtype=np.float64).reshape(-1, 2), regions, float(s))


def read_source(source, garment: str | None = None) -> tuple[str, dict]:
    """(garment name, {"uv", "xyz", "boundary"}) of one garment of a particle source.

    source : a ``gpdata particles`` output folder, a particle Parquet file, or a data-set folder
        (then ``garment`` is required); without ``garment`` a file's first garment
    """
    from pathlib import Path

    from gp_data.dataset.reader import is_dataset, read_table, select_garment
    from gp_data.errors import GPDataError

    src = Path(source)
    if is_dataset(src) and garment is None:
        raise GPDataError(f"{src} is a data set: name the garment with --garment")
    t = read_table(src, garment)
    if garment is None and "garment" in t.column_names and t.num_rows:
        garment = t.column("garment")[0].as_py()
        t = select_garment(t, garment, src)
    missing = [c for c in ("u", "v", "x", "y", "z", "boundary") if c not in t.column_names]
    if missing:
        raise GarmentError("bad_particles", f"particle table lacks column(s) {', '.join(missing)}"
                           + (" (no boundary flags: the outline cannot be recovered)" if "boundary" in missing else ""),
                           file=str(src), field=missing[0])
    col = lambda c: np.asarray(t.column(c).to_numpy(zero_copy_only=False), dtype=np.float64)
    arrays = {"uv": np.stack([col("u"), col("v")], 1), "xyz": np.stack([col("x"), col("y"), col("z")], 1),
              "boundary": col("boundary") > 0.5}
    return str(garment or src.stem), arrays


def recover_spec(source, out=None, garment: str | None = None,
                 config: VectorizeConfig = DEFAULT_VECTORIZE) -> RecoveredPattern:
    """``gpdata recover --spec``: recover one garment's pattern from a particle source and write it as a
    GarmentCode specification ``out`` (when given). See :func:`read_source` for ``source``."""
    from gp_data.pattern.tensor import write_specification

    name, a = read_source(source, garment)
    rp = recover_pattern(a["uv"], a["xyz"], a["boundary"], name=name, config=config)
    if out is not None:
        write_specification(rp.pattern, out)
    return rp
