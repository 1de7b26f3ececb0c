"""The flat triangle mesh of every panel of a meshed garment, with its 3D positions (the
method is described in :mod:`gp_data.stages.ingest`): faces assigned to panels by texture
charts, panel-local coordinates fitted from the texture coordinates, checks of the fit, of the
rigid placement and of the outline.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from gp_data import geometry
from gp_data.config import BuildConfig
from gp_data.errors import GarmentError
from gp_data.pattern import curves
from gp_data.records import Panel, PanelMesh, Pattern, freeze
from gp_data.stages import meshio
from gp_data.stages.labels import Segmentation

# Spacing (cm) at which boundary polylines are sampled for the Hausdorff distance. The
# distance is 1-Lipschitz along a polyline, so the sampled maximum is within half of it; in
# practice the maximum sits at polyline vertices (~0.5-1 cm apart): on all shared garments,
# 0.5 cm gives the same values as 0.01 cm to 1e-14, at a third of the cost of 0.25 cm.
HAUSDORFF_STEP_CM = 0.5

# A face whose area is below this fraction of the panel's mean face area is degenerate.
MIN_FACE_AREA_FRACTION = 1e-8


def panel_meshes(pattern: Pattern, box: meshio.Mesh, xyz_source: meshio.Mesh, seg: Segmentation,
                 panel_of_label: np.ndarray, config: BuildConfig) -> tuple[PanelMesh, ...]:
    """One checked :class:`PanelMesh` per panel of ``pattern`` (same order).

    box : the box mesh (texture charts, rigid placement); xyz_source : the mesh whose vertex
    positions become ``PanelMesh.xyz`` (the drape, or the box mesh itself)
    panel_of_label : (n_labels,) int64 panel of every segmentation label, -1 for stitches

    Raises
    ------
    GarmentError
        ``segmentation_mismatch``, ``uv_fit_failed``, ``degenerate_mesh``,
        ``outline_mismatch``: the first a panel-by-panel check would meet.
    """
    face_panel = assign_panels(box, seg, panel_of_label, pattern)
    is_stitch = panel_of_label[seg.index] < 0
    rows, row_bounds, faces, face_bounds = _panel_rows(box, face_panel, len(pattern.panels))
    meshes, failed = [], None
    for i, p in enumerate(pattern.panels):
        try:
            meshes.append(_panel_mesh(p, rows[row_bounds[i]: row_bounds[i + 1]],
                                      faces[face_bounds[i]: face_bounds[i + 1]], box, xyz_source, is_stitch, config))
        except GarmentError as exc:
            failed = exc
            break
    # The outlines of the panels before a failed one are checked first: the error is the one
    # a panel-by-panel check would meet first.
    meshes = _check_outlines(pattern.panels, meshes, box.path, config)
    if failed is not None:
        raise failed
    return meshes


def assign_panels(box: meshio.Mesh, seg: Segmentation, panel_of_label: np.ndarray,
                   pattern: Pattern) -> np.ndarray:
    """Panel index of every face, from texture-chart components named by the segmentation.

    Returns (f,) int64 indices into ``pattern.panels``.
    """
    fu = box.face_uv
    comp = geometry.connected_components(box.uv.shape[0], fu.ravel(), fu[:, [1, 2, 0]].ravel())
    # Compact component ids over the texture rows that faces use.
    used = np.flatnonzero(box.uv_vertex >= 0)
    # np.unique's sorted ids and inverse, by marking: the labels are small dense integers
    present = np.zeros(box.uv.shape[0], dtype=bool)
    present[comp[used]] = True
    compact = np.cumsum(present) - 1  # component label -> its rank among the used ones
    n_comp = int(present.sum())
    comp_used = compact[comp[used]]
    lab = seg.index[box.uv_vertex[used]].astype(np.int64)
    panel = panel_of_label[lab]
    named = panel >= 0  # non-seam texture rows
    pairs = np.flatnonzero(np.bincount(comp_used[named] * len(pattern.panels) + panel[named],
                                       minlength=1))  # the distinct (component, panel), sorted
    pc, pp = pairs // len(pattern.panels), pairs % len(pattern.panels)
    count = np.bincount(pc, minlength=n_comp)
    face_comp = compact[comp[fu[:, 0]]]
    comp_panel = np.full(n_comp, -1, dtype=np.int64)
    comp_panel[pc[count[pc] == 1]] = pp[count[pc] == 1]
    for c in np.flatnonzero(count == 0):
        # A panel one triangle wide has only seam vertices: name it by the panels that the
        # stitches of all its vertices share, minus panels other components already have.
        # (It will then fail the uv fit, which needs non-seam vertices, with that reason.)
        shared = None
        for j in np.unique(lab[comp_used == c]).tolist():
            ends = {n for k in seg.stitches[j] for n in (pattern.stitches[k].panel_a, pattern.stitches[k].panel_b)}
            shared = ends if shared is None else shared & ends
        taken = {pattern.panels[i].name for i in comp_panel if i >= 0}
        cands = sorted((shared or set()) - taken)
        if len(cands) == 1:
            comp_panel[c] = pattern.panel_index(cands[0])
            count[c] = 1
    if (count != 1).any():
        c = int(np.argmax(count != 1))
        f = int(np.argmax(face_comp == c))
        what = ("no non-seam vertex" if count[c] == 0 else
                "vertices labelled " + ", ".join(repr(pattern.panels[i].name) for i in pp[pc == c][:4]))
        raise GarmentError(
            "segmentation_mismatch",
            f"mesh panel component {c} (containing face {f}) has {what}; the segmentation does not match "
            "the mesh's panels", file=seg.path,
        )
    hits = np.bincount(comp_panel, minlength=len(pattern.panels))
    if (hits != 1).any():
        i = int(np.argmax(hits != 1))
        raise GarmentError(
            "segmentation_mismatch",
            f"panel {pattern.panels[i].name!r} has {int(hits[i])} mesh components (expected 1)",
            file=seg.path, field=pattern.panels[i].name,
        )
    return comp_panel[face_comp]


def _panel_rows(box: meshio.Mesh, face_panel: np.ndarray, n_panels: int):
    """The texture rows and faces of every panel's flat mesh, all panels in a few array passes.

    A panel's mesh vertices are the texture rows its faces use, in canonical order (welded
    vertex, then uv; ties by row): the same for OBJ (vt order) and PLY (split-vertex order), so
    both formats give identical faces and indices. A row belongs to one panel (its faces lie in
    one texture chart, :func:`assign_panels`).

    Returns
    -------
    rows : (r,) int64 texture rows, by panel then canonical order; row_bounds : (n_panels + 1,)
    faces : (f, 3) int64 corners as indices into their panel's rows, by panel then face order;
    face_bounds : (n_panels + 1,)
    """
    fu = box.face_uv
    row_panel = np.full(box.uv.shape[0], -1, dtype=np.int64)
    row_panel[fu] = face_panel[:, None]
    used = np.flatnonzero(row_panel >= 0)
    key = row_panel[used] * max(box.n_vertices, 1) + box.uv_vertex[used]  # (panel, welded vertex)
    order = np.argsort(_small(key), kind="stable")
    sk = key[order]
    if (sk[1:] == sk[:-1]).any():  # a welded vertex with two rows in one panel: its uv decides
        uv = box.uv[used]
        order = np.lexsort((uv[:, 1], uv[:, 0], key))
    rows = used[order]
    row_bounds = np.searchsorted(row_panel[rows], np.arange(n_panels + 1))
    local = np.empty(box.uv.shape[0], dtype=np.int64)
    local[rows] = np.arange(rows.size) - np.repeat(row_bounds[:-1], np.diff(row_bounds))
    order = np.argsort(_small(face_panel), kind="stable")
    face_bounds = np.searchsorted(face_panel[order], np.arange(n_panels + 1))
    return rows, row_bounds, local[fu[order]], face_bounds


def _small(key: np.ndarray) -> np.ndarray:
    """``key`` (non-negative int64) as uint16 when it fits: numpy's stable sort of 16-bit keys is a
    radix sort (several times faster), and the same stable order."""
    return key.astype(np.uint16) if key.size and 0 <= key.min() and key.max() < 2**16 else key


def _panel_mesh(panel: Panel, rows: np.ndarray, faces: np.ndarray, box: meshio.Mesh, xyz_source: meshio.Mesh,
                is_stitch: np.ndarray, config: BuildConfig) -> PanelMesh:
    """The flat mesh of one panel (see the module docstring for the method), before the
    outline check (:func:`_check_outlines`, all panels at once; ``outline_hausdorff_cm`` nan).

    rows : (v,) int64 its texture rows (box mesh indexing) in canonical order; faces : (f, 3)
    int64 its faces as indices into ``rows`` (:func:`_panel_rows`)
    is_stitch : (nv,) bool per welded vertex
    """
    where = {"file": box.path, "field": panel.name}
    welded = box.uv_vertex[rows]
    uv = box.uv[rows]
    seam = is_stitch[welded]
    local, uv_res, rigid_res = _fit_local(panel, uv, box.vertices[welded[~seam]], ~seam, config, where)
    faces = _oriented(local, faces, where).astype(np.int32)
    xyz = xyz_source.vertices[welded]
    freeze(faces, local, xyz, welded, seam)
    return PanelMesh(panel.name, faces, local, xyz, welded, seam, uv_res, float("nan"), rigid_res)


def _fit_local(panel: Panel, uv: np.ndarray, x_box: np.ndarray, free: np.ndarray, config: BuildConfig,
               where: dict) -> tuple[np.ndarray, float, float]:
    """Panel-local coordinates of a panel's mesh vertices from their texture coordinates.

    uv : (v, 2) float64 texture coordinates; free : (v,) bool, the non-seam vertices, whose
    box-mesh positions ``x_box`` (n_free, 3) cm give their local coordinates p = R^T (X - T).

    Returns
    -------
    local : (v, 2) float64 cm; the fit's residual and the rigid placement's residual (cm).
    """
    n_free = int(free.sum())
    if n_free < 2:
        raise GarmentError("uv_fit_failed", f"panel has only {n_free} non-seam vertices (need 2)", **where)
    q = (x_box - panel.translation) @ panel.rotation_matrix
    # Affine fit local = [uv - c, 1] @ coef; centring uv keeps the normal equations well scaled.
    c = uv[free].mean(axis=0)
    design = np.column_stack([uv[free] - c, np.ones(n_free)])
    coef, _, rank, _ = np.linalg.lstsq(design, q[:, :2], rcond=None)
    if rank < 3:
        # All non-seam vertices on one line (a narrow panel sewn on all but one side): the affine map is
        # not determined, but GarmentCode's texture atlas is a uniform scale + translation of the local
        # coordinates, which two distinct points determine; the outline check then tests the whole panel.
        coef = _scale_shift_fit(uv[free] - c, q[:, :2])
    if coef is None or not np.isfinite(coef).all():
        raise GarmentError("uv_fit_failed", "texture coordinates of the non-seam vertices coincide "
                           "(no scale + translation fits them)", **where)
    uv_res = float(np.hypot(*(design @ coef - q[:, :2]).T).max())
    if not uv_res <= config.uv_fit_tol_cm:
        raise GarmentError(
            "uv_fit_failed",
            f"uv -> panel-local affine fit residual {uv_res:.3g} cm exceeds uv_fit_tol_cm={config.uv_fit_tol_cm}",
            **where,
        )
    local = np.column_stack([uv - c, np.ones(uv.shape[0])]) @ coef
    rigid_res = float(np.linalg.norm(panel.place(local[free]) - x_box, axis=1).max())
    if not rigid_res <= config.rigid_tol_cm:
        # The fitted local coordinates do not place onto the box mesh (e.g. the panel is
        # out of its plane): the correspondence itself failed, like a bad uv fit.
        raise GarmentError(
            "uv_fit_failed",
            f"box mesh is not the rigid placement of the panel: residual {rigid_res:.3g} cm "
            f"exceeds rigid_tol_cm={config.rigid_tol_cm}",
            **where,
        )
    return local, uv_res, rigid_res


def _scale_shift_fit(uv: np.ndarray, q: np.ndarray) -> np.ndarray | None:
    """The least-squares map q = s * uv + t (uniform scale, no rotation) for centred ``uv`` (n, 2) and ``q``
    (n, 2) cm, as the (3, 2) coefficients of :func:`_fit_local`'s design ``[uv, 1]``; None when the points
    coincide."""
    spread = float((uv * uv).sum())
    if not spread > 0.0:
        return None
    t = q.mean(axis=0)
    scale = float((uv * (q - t)).sum()) / spread
    return np.array([[scale, 0.0], [0.0, scale], [t[0], t[1]]])


def _oriented(local: np.ndarray, faces: np.ndarray, where: dict) -> np.ndarray:
    """``faces`` (f, 3), counter-clockwise in ``local``: refuses zero-area and folded meshes,
    flips a mesh whose faces are all clockwise."""
    area = geometry.triangle_areas(local, faces)
    tiny = MIN_FACE_AREA_FRACTION * np.abs(area).mean()
    if (np.abs(area) <= tiny).any():
        f = int(np.argmax(np.abs(area) <= tiny))
        raise GarmentError("degenerate_mesh", f"face {f} of the flat panel mesh has zero area", **where)
    pos = area > 0
    if pos.any() and not pos.all():
        raise GarmentError(
            "degenerate_mesh",
            f"flat panel mesh is folded: {int((~pos).sum())} of {pos.size} faces are flipped", **where,
        )
    return faces if pos.any() else faces[:, [0, 2, 1]]


def _check_outlines(panels, meshes: list[PanelMesh], path, config: BuildConfig) -> tuple[PanelMesh, ...]:
    """Each flat mesh's boundary against its spec outline, all panels in one call.

    Returns the meshes with ``outline_hausdorff_cm`` set. Raises ``outline_mismatch`` for the
    first panel (in pattern order) farther than ``config.outline_tol_cm``.
    """
    if not meshes:
        return ()
    # the boundaries of all meshes in one call (vertex numbers offset per panel: no edge is
    # shared by two panels); the distances do not depend on the order of the edges
    sizes = np.array([m.local.shape[0] for m in meshes])
    vbase = np.cumsum(sizes) - sizes
    faces = np.concatenate([m.faces.astype(np.int64) + vbase[i] for i, m in enumerate(meshes)])
    local = np.concatenate([m.local for m in meshes])
    bnd = geometry.boundary_edges(faces, int(sizes.sum()))
    ag = np.repeat(np.arange(len(meshes)), sizes)[bnd[:, 0]]
    b0, b1, bg = [], [], []
    for i, panel in enumerate(panels[: len(meshes)]):
        outline, _ = curves.panel_outline(panel, config.curve_max_segment_cm)
        b0.append(outline)
        b1.append(np.concatenate((outline[1:], outline[:1])))  # the next point (np.roll, cheaper)
        bg.append(np.full(outline.shape[0], i))
    cat = np.concatenate
    haus = geometry.hausdorff_polylines(local[bnd[:, 0]], local[bnd[:, 1]], cat(b0), cat(b1), HAUSDORFF_STEP_CM, ag,
                                        cat(bg), len(meshes))
    bad = np.flatnonzero(~(haus <= config.outline_tol_cm))
    if bad.size:
        i = int(bad[0])
        raise GarmentError(
            "outline_mismatch",
            f"flat mesh boundary is {haus[i]:.3g} cm from the spec outline (outline_tol_cm={config.outline_tol_cm})",
            file=path, field=panels[i].name,
        )
    return tuple(replace(m, outline_hausdorff_cm=float(h)) for m, h in zip(meshes, haus))
