"""Garment folder -> :class:`gp_data.records.Garment`: the exact 2D <-> 3D correspondence.

A draped GarmentCode garment comes as a sewing pattern (``*_specification.json``), a box
mesh (flat panels placed around the body), a simulated mesh (same vertices and faces,
draped) and a per-vertex segmentation. This module turns them into one flat triangle mesh
per panel, in panel-local cm, whose vertices carry the 3D positions:

1. Faces are assigned to panels by the texture charts: per-corner texture indices (OBJ
   ``vt``; split PLY vertices) differ across a seam, so the connected components of faces
   over shared texture indices are exactly the panels. Each component is named by the
   segmentation labels of its non-seam vertices.
2. Per panel, the texture coordinates are an affine image of panel-local coordinates.
   The map is fitted by least squares on the panel's non-seam vertices, whose local
   coordinates follow from the box mesh by inverting the panel's rigid placement
   (p = R^T (X - T)); seam vertices sit at the midpoint of two panels in the box mesh, so
   they are excluded from the fit and get their local coordinates from the map.
3. Checks, each recorded per panel: ``uv_fit_residual_cm`` (fit), ``rigid_residual_cm``
   (the box mesh is the rigid placement of the fitted local coordinates) and
   ``outline_hausdorff_cm`` (the flat mesh boundary is the spec outline).

Garments without meshes load as rigid garments (``meshes=None``, 3D side = R·(x, y, 0) + T).
"""
from __future__ import annotations

import os
import stat
from dataclasses import replace
from pathlib import Path

import numpy as np

from gp_data import geometry
from gp_data.config import DEFAULT, BuildConfig
from gp_data.errors import GarmentError
from gp_data.pattern import curves, spec
from gp_data.records import Garment, Panel, PanelMesh, Pattern, freeze
from gp_data.stages import labels, meshio

PREFER = ("obj", "ply")

# Spacing (cm) at which boundary polylines are sampled for the Hausdorff distance. The
# distance is 1-Lipschitz along a polyline, so the sampled maximum is within half of it; in
# practice the maximum sits at polyline vertices (~0.5-1 cm apart): on all shared garments,
# 0.5 cm gives the same values as 0.01 cm to 1e-14, at a third of the cost of 0.25 cm.
HAUSDORFF_STEP_CM = 0.5

# A face whose area is below this fraction of the panel's mean face area is degenerate.
MIN_FACE_AREA_FRACTION = 1e-8


# ----------------------------------------------------------------------------- files
def _pick(folder: Path, name: str, stem: str, prefer: str) -> Path | None:
    """The first ``<name>_<stem>.<ext>`` that exists in preference order, broken or not: a
    dangling link or a directory under a mesh's name is reported by :func:`check_file`, never
    silently skipped (that would turn a draped garment into an undraped one)."""
    order = PREFER if prefer == "obj" else PREFER[::-1]
    for ext in order:
        p = folder / f"{name}_{stem}.{ext}"
        if os.path.lexists(p):
            return p
    return None


def check_file(path: Path, config: BuildConfig = DEFAULT, what: str = "file") -> int:
    """Refuse an input file that cannot be read as a regular file of sane size.

    Returns
    -------
    int: its size (bytes).

    Raises
    ------
    GarmentError
        ``unreadable`` (dangling link, directory, device, FIFO, no read permission);
        ``input_too_large`` (more than ``config.max_file_mb``).
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise GarmentError("unreadable", f"{what} is a dangling symbolic link", file=path) from None
    except OSError as exc:
        raise GarmentError("unreadable", f"cannot stat the {what}: {exc.strerror}", file=path) from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (device, FIFO or socket)"
        raise GarmentError("unreadable", f"{what} is {kind}", file=path)
    if not os.access(path, os.R_OK):
        raise GarmentError("unreadable", f"{what} is not readable (permission denied)", file=path)
    if st.st_size > config.max_file_mb * 2**20:
        raise GarmentError("input_too_large", f"{what} is {st.st_size / 2**20:.0f} MB, more than "
                           f"max_file_mb={config.max_file_mb:g}", file=path)
    return int(st.st_size)


# Longest plausible segmentation line (bytes): a vertex where many seams meet is labelled
# "stitch_12,stitch_13,..."; real lines are < 64 bytes. The bound keeps one absurd line from
# making the label array (fixed-width strings) gigabytes wide.
MAX_SEGMENTATION_LINE = 1024


def garment_files(folder: str | Path, prefer: str = "obj") -> dict[str, Path | None]:
    """The input files of a garment folder.

    Returns
    -------
    dict with keys ``spec``, ``box``, ``sim``, ``segmentation``, ``labels``; a value is None
    when that file is absent (``spec`` is always the expected path).
    """
    folder = Path(folder)
    name = folder.resolve().name  # "." and "leaf/" name the folder too
    seg = folder / f"{name}_sim_segmentation.txt"
    lab = folder / f"{name}_vertex_labels.yaml"
    return {
        "spec": folder / f"{name}_specification.json",
        "box": _pick(folder, name, "boxmesh", prefer),
        "sim": _pick(folder, name, "sim", prefer),
        "segmentation": seg if os.path.lexists(seg) else None,
        "labels": lab if os.path.lexists(lab) else None,
    }


# a folder holding <folder name><suffix> for one of these is a garment folder even without its spec
MESH_SUFFIXES = ("_boxmesh.obj", "_boxmesh.ply", "_sim.obj", "_sim.ply", "_sim_segmentation.txt")


def find_garments(root: str | Path, problems: list | None = None) -> list[Path]:
    """Every folder under ``root`` (itself included) holding ``<folder name>_specification.json``
    or one of the garment's meshes (:data:`MESH_SUFFIXES`; its row then says the spec is missing).

    Works for flat layouts and for GarmentCodeData's
    ``garments_5000_<k>/default_body/data/<name>/``. Hidden folders (``.staging`` of a build
    written inside its input, ``.git``) are skipped. One directory listing per folder, no
    per-file stat: cheap on 130k garments. Sorted by path.

    Nothing is dropped silently: a folder that cannot be listed (no read or execute
    permission, or inside such a folder) and a symbolic link to a folder are returned too, so
    that the build gives them a row (``unreadable`` / ``outside_root``). A link to a folder
    inside ``root`` is followed once (a loop or a second link to the same folder is not).

    problems : list, optional
        Receives ``(path, OSError)`` for every folder that could not be listed.
    """
    root = Path(root)
    found = []
    seen = {os.path.realpath(root)}
    real_root = os.path.realpath(root)

    def onerror(exc: OSError):
        p = Path(exc.filename) if exc.filename else None
        if p is not None and p != root:
            found.append(p)  # it gets a row: the build cannot know whether it held a garment
        if problems is not None:
            problems.append((p, exc))

    todo = [root]
    while todo:
        top = todo.pop()
        for dirpath, dirnames, filenames in os.walk(top, onerror=onerror):
            d = Path(dirpath)
            keep = []
            for n in dirnames:
                if n.startswith("."):
                    continue
                sub = d / n
                if os.path.islink(sub):
                    real = os.path.realpath(sub)
                    inside = real == real_root or real.startswith(real_root + os.sep)
                    if not os.path.isdir(sub) or not inside:
                        found.append(sub)  # dangling or outside: recorded, not walked
                    elif real not in seen:
                        seen.add(real)
                        todo.append(sub)
                    continue
                keep.append(n)
            spec_name = f"{d.name}_specification.json"
            if spec_name in keep:  # a folder under the spec's name: the garment's row says so
                keep.remove(spec_name)
                filenames.append(spec_name)
            dirnames[:] = keep
            if d != root and not os.access(d, os.R_OK | os.X_OK):
                found.append(d)  # listed but not enterable: its entries cannot be read
            if spec_name in filenames or any(f"{d.name}{x}" in filenames for x in MESH_SUFFIXES):
                found.append(d)  # meshes without their spec: a garment that lost it (missing_file), not silence
            else:  # outside garment folders, a dangling link may have been one: record it
                found.extend(d / n for n in filenames if not n.startswith(".") and os.path.islink(d / n)
                             and not os.path.exists(d / n))
    return sorted(set(found), key=str)


# ----------------------------------------------------------------------------- checks
def _check_pair(box: meshio.Mesh, sim: meshio.Mesh) -> None:
    if sim.n_vertices != box.n_vertices or sim.n_faces != box.n_faces:
        raise GarmentError(
            "vertex_count_mismatch",
            f"sim mesh has {sim.n_vertices} vertices / {sim.n_faces} faces, box mesh "
            f"{box.n_vertices} / {box.n_faces} ({Path(box.path).name})",
            file=sim.path,
        )
    if not np.array_equal(sim.faces, box.faces):
        row = int(np.argmax((sim.faces != box.faces).any(axis=1)))
        raise GarmentError(
            "vertex_count_mismatch", f"sim and box meshes have different faces (first at face {row})",
            file=sim.path, field=f"face {row}",
        )


def _check_segmentation(seg: labels.Segmentation, pattern: Pattern, n_vertices: int) -> np.ndarray:
    """Validate the segmentation against pattern and mesh.

    Returns
    -------
    (n_labels,) int64: the panel index of every panel-name label, -1 for stitch labels.
    """
    if len(seg) != n_vertices:
        raise GarmentError(
            "segmentation_mismatch",
            f"segmentation has {len(seg)} lines but the mesh has {n_vertices} welded vertices",
            file=seg.path,
        )
    names = {p.name: i for i, p in enumerate(pattern.panels)}
    first_line = np.full(len(seg.labels), -1, dtype=np.int64)
    first_line[seg.index[::-1]] = np.arange(len(seg))[::-1]
    panel_of_label = np.full(len(seg.labels), -1, dtype=np.int64)
    for j, (lab, st) in enumerate(zip(seg.labels, seg.stitches)):
        where = f"line {int(first_line[j]) + 1}"
        if st:
            bad = [s for s in st if s >= len(pattern.stitches)]
            if bad:
                raise GarmentError(
                    "segmentation_mismatch",
                    f"label {lab!r} names stitch {bad[0]} but the pattern has {len(pattern.stitches)} stitches",
                    file=seg.path, field=where,
                )
        elif lab not in names:
            raise GarmentError("segmentation_mismatch", f"label {lab!r} is not a panel of the pattern",
                               file=seg.path, field=where)
        else:
            panel_of_label[j] = names[lab]
    return panel_of_label


def _assign_panels(box: meshio.Mesh, seg: labels.Segmentation, panel_of_label: np.ndarray,
                   pattern: Pattern) -> np.ndarray:
    """Panel index of every face, from texture-chart components named by the segmentation.

    Returns (f,) int64 indices into ``pattern.panels``.
    """
    fu = box.face_uv
    comp = geometry.connected_components(box.uv.shape[0], fu.ravel(), fu[:, [1, 2, 0]].ravel())
    # Compact component ids over the texture rows that faces use.
    used = np.flatnonzero(box.uv_vertex >= 0)
    comp_ids, comp_used = np.unique(comp[used], return_inverse=True)
    n_comp = comp_ids.size
    lab = seg.index[box.uv_vertex[used]].astype(np.int64)
    panel = panel_of_label[lab]
    named = panel >= 0  # non-seam texture rows
    pairs = np.unique(comp_used[named] * len(pattern.panels) + panel[named])
    pc, pp = pairs // len(pattern.panels), pairs % len(pattern.panels)
    count = np.bincount(pc, minlength=n_comp)
    face_comp = np.searchsorted(comp_ids, comp[fu[:, 0]])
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


def _panel_mesh(panel: Panel, faces_uv: np.ndarray, box: meshio.Mesh, xyz_source: meshio.Mesh,
                is_stitch: np.ndarray, config: BuildConfig) -> PanelMesh:
    """The flat mesh of one panel (see the module docstring for the method), before the
    outline check (:func:`_check_outlines`, all panels at once; ``outline_hausdorff_cm`` nan).

    faces_uv : (f, 3) int64 texture-row corners of the panel's faces (box mesh indexing)
    is_stitch : (nv,) bool per welded vertex
    """
    where = {"file": box.path, "field": panel.name}
    rows = np.unique(faces_uv)
    welded = box.uv_vertex[rows]
    uv = box.uv[rows]
    # Canonical local order (welded vertex, then uv): the same for OBJ (vt order) and PLY
    # (split-vertex order), so both formats give identical faces and indices.
    order = np.lexsort((uv[:, 1], uv[:, 0], welded))
    new_index = np.empty(rows.size, dtype=np.int64)
    new_index[order] = np.arange(rows.size)
    faces = new_index[np.searchsorted(rows, faces_uv)]
    rows, welded, uv = rows[order], welded[order], uv[order]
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
    if n_free < 3:
        raise GarmentError("uv_fit_failed", f"panel has only {n_free} non-seam vertices (need 3)", **where)
    q = (x_box - panel.translation) @ panel.rotation_matrix
    # Affine fit local = [uv - c, 1] @ coef; centring uv keeps the normal equations well scaled.
    c = uv[free].mean(axis=0)
    design = np.column_stack([uv[free] - c, np.ones(n_free)])
    coef, _, rank, _ = np.linalg.lstsq(design, q[:, :2], rcond=None)
    if rank < 3 or not np.isfinite(coef).all():
        raise GarmentError("uv_fit_failed", "texture coordinates of the non-seam vertices are collinear "
                           "(singular affine fit)", **where)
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
    a0, a1, ag, b0, b1, bg = [], [], [], [], [], []
    for i, (panel, m) in enumerate(zip(panels, meshes)):
        outline, _ = curves.panel_outline(panel, config.curve_max_segment_cm)
        bnd = geometry.boundary_edges(m.faces, m.local.shape[0])
        a0.append(m.local[bnd[:, 0]])
        a1.append(m.local[bnd[:, 1]])
        ag.append(np.full(bnd.shape[0], i))
        b0.append(outline)
        b1.append(np.roll(outline, -1, axis=0))
        bg.append(np.full(outline.shape[0], i))
    cat = np.concatenate
    haus = geometry.hausdorff_polylines(cat(a0), cat(a1), cat(b0), cat(b1), HAUSDORFF_STEP_CM, cat(ag), cat(bg),
                                        len(meshes))
    bad = np.flatnonzero(~(haus <= config.outline_tol_cm))
    if bad.size:
        i = int(bad[0])
        raise GarmentError(
            "outline_mismatch",
            f"flat mesh boundary is {haus[i]:.3g} cm from the spec outline (outline_tol_cm={config.outline_tol_cm})",
            file=path, field=panels[i].name,
        )
    return tuple(replace(m, outline_hausdorff_cm=float(h)) for m, h in zip(meshes, haus))


def _check_segmentation_size(path: Path, size: int, box_size: int) -> None:
    """A segmentation has one short line per vertex; a box mesh spends more than 8 bytes a
    vertex (OBJ ``v`` lines, PLY records), so more than MAX_SEGMENTATION_LINE bytes of
    segmentation per 8 bytes of box mesh means a line of absurd length (refused unread)."""
    if size > MAX_SEGMENTATION_LINE * (box_size // 8 + 1):
        raise GarmentError("input_too_large", f"segmentation file is {size} bytes for a {box_size}-byte box "
                           f"mesh: lines longer than {MAX_SEGMENTATION_LINE} bytes", file=path)
    with open(path, "rb") as f:  # 1 MB blocks: the longest line, never the whole file at once
        last = -1  # offset of the last newline seen, in file coordinates
        pos = 0
        for block in iter(lambda: f.read(1 << 20), b""):
            nl = np.flatnonzero(np.frombuffer(block, np.uint8) == 10) + pos
            ends = np.concatenate([nl, [pos + len(block)]])
            starts = np.concatenate([[last], nl])
            if int((ends - starts).max()) - 1 > MAX_SEGMENTATION_LINE:
                raise GarmentError("input_too_large", f"a segmentation line is longer than {MAX_SEGMENTATION_LINE} "
                                   "bytes", file=path)
            if nl.size:
                last = int(nl[-1])
            pos += len(block)


def drape_warnings(folder: str | Path, garment: Garment) -> tuple[str, ...]:
    """Warnings about a garment that loaded without its drape although its folder says it was
    simulated (GarmentCode writes ``sim_props.yaml`` next to every draped result)."""
    folder = Path(folder)
    if garment.source_kind != "sim" and os.path.lexists(folder / "sim_props.yaml"):
        msg = (f"{folder / 'sim_props.yaml'} says the garment was simulated but there is no draped mesh "
               f"({folder.name}_sim.ply / _sim.obj): built from the {garment.source_kind} geometry")
        return (msg,)
    return ()


# ----------------------------------------------------------------------------- entry points
def load_garment(folder: str | Path, config: BuildConfig = DEFAULT, prefer: str | None = None,
                 check_labels: bool = False) -> Garment:
    """Ingest one garment folder.

    Parameters
    ----------
    folder : a directory holding ``<name>_specification.json`` with ``name`` = folder name,
        optionally ``<name>_boxmesh.{obj,ply}``, ``<name>_sim.{obj,ply}``,
        ``<name>_sim_segmentation.txt`` and ``<name>_vertex_labels.yaml``.
    config : tolerances (``uv_fit_tol_cm``, ``rigid_tol_cm``, ``outline_tol_cm``,
        ``curve_max_segment_cm``)
    prefer : ``"ply"`` or ``"obj"`` when a mesh exists in both formats (default:
        ``config.mesh_format``)
    check_labels : also read and range-check ``*_vertex_labels.yaml`` (they do not change
        the particles, and YAML parsing costs ~10 ms, so the build skips them)

    Returns
    -------
    Garment: ``source_kind`` "sim" (draped), "box" (box mesh as the 3D side) or "rigid"
    (pattern only, ``meshes=None``).

    Raises
    ------
    GarmentError
        Spec categories from :func:`gp_data.pattern.spec.load_pattern`; ``missing_file``,
        ``mesh_parse_error``, ``non_finite``, ``vertex_count_mismatch``,
        ``segmentation_mismatch``, ``uv_fit_failed``, ``outline_mismatch``, ``degenerate_mesh``.
    """
    prefer = config.mesh_format if prefer is None else prefer
    if prefer not in PREFER:
        raise ValueError(f"prefer must be one of {PREFER}, got {prefer!r}")
    folder = Path(folder)
    if not folder.is_dir():
        raise GarmentError("missing_file", "garment folder not found", file=folder)
    files = garment_files(folder, prefer)
    pattern = spec.load_pattern(files["spec"], config=config)
    sizes = {k: check_file(p, config, k.replace("box", "box mesh").replace("sim", "draped mesh"))
             for k, p in files.items() if p is not None and k not in ("spec", "labels")}
    if "box" in sizes or "sim" in sizes:
        area = sum(abs(curves.panel_area(p)) for p in pattern.panels)
        cap = config.max_mesh_bytes_per_cm2 * area + 2**16
        for k in ("box", "sim"):
            if sizes.get(k, 0) > cap:
                raise GarmentError("input_too_large", f"mesh is {sizes[k]} bytes for {area:.0f} cm^2 of pattern "
                                   f"(max_mesh_bytes_per_cm2={config.max_mesh_bytes_per_cm2:g}): far denser than "
                                   "any GarmentCode mesh", file=files[k])
    if "segmentation" in sizes and files["box"] is not None:
        _check_segmentation_size(files["segmentation"], sizes["segmentation"], sizes["box"])
    used = [files["spec"]]
    box_path, sim_path = files["box"], files["sim"]
    if box_path is None:
        if sim_path is not None:
            raise GarmentError(
                "missing_file",
                "draped mesh without a box mesh: panel-local coordinates need the box mesh",
                file=files["spec"].with_name(files["spec"].name.replace("_specification.json", "_boxmesh.obj")),
            )
        return Garment(pattern.name, pattern, None, False, "rigid", str(folder), tuple(map(str, used)))
    if files["segmentation"] is None:
        raise GarmentError("missing_file", "mesh without a segmentation file",
                           file=files["spec"].with_name(files["spec"].name.replace("_specification.json",
                                                                                   "_sim_segmentation.txt")))

    box = meshio.read_mesh(box_path)
    used.append(box_path)
    sim = None
    if sim_path is not None:
        sim = meshio.read_mesh(sim_path)
        used.append(sim_path)
        if sim.format == "ply" and box.format == "ply":
            sim = meshio.reweld_like(sim, box)
        _check_pair(box, sim)
    seg = labels.read_segmentation(files["segmentation"])
    used.append(files["segmentation"])
    panel_of_label = _check_segmentation(seg, pattern, box.n_vertices)
    if check_labels and files["labels"] is not None:
        check_file(files["labels"], config, "vertex labels")
        named = labels.read_vertex_labels(files["labels"])
        for key, idx in named.items():
            if idx.size and (idx.min() < 0 or idx.max() >= box.n_vertices):
                raise GarmentError("segmentation_mismatch",
                                   f"vertex label {key!r} indexes outside 0..{box.n_vertices - 1}",
                                   file=files["labels"], field=key)
        used.append(files["labels"])

    face_panel = _assign_panels(box, seg, panel_of_label, pattern)
    is_stitch = panel_of_label[seg.index] < 0
    order = np.argsort(face_panel, kind="stable")
    bounds = np.searchsorted(face_panel[order], np.arange(len(pattern.panels) + 1))
    meshes, failed = [], None
    for i, p in enumerate(pattern.panels):
        try:
            meshes.append(_panel_mesh(p, box.face_uv[order[bounds[i]: bounds[i + 1]]], box,
                                      sim if sim is not None else box, is_stitch, config))
        except GarmentError as exc:
            failed = exc
            break
    # The outlines of the panels before a failed one are checked first: the error is the one
    # a panel-by-panel check would meet first.
    meshes = _check_outlines(pattern.panels, meshes, box.path, config)
    if failed is not None:
        raise failed
    kind = "sim" if sim is not None else "box"
    return Garment(pattern.name, pattern, meshes, sim is not None, kind, str(folder), tuple(map(str, used)))


def mesh_area(mesh: PanelMesh) -> float:
    """Area (cm^2) of a flat panel mesh (faces are counter-clockwise in ``local``)."""
    return float(geometry.triangle_areas(mesh.local, mesh.faces).sum())


def inspect_garment(folder: str | Path, config: BuildConfig = DEFAULT, prefer: str | None = None) -> dict:
    """The JSON document of ``gpdata inspect --json`` for one garment folder.

    Returns
    -------
    dict: ``{"garment": str, "status": "ok" | "error", "draped": bool,
    "error": {"category", "message"} | None, "panels": [{"name", "side", "n_mesh_vertices",
    "area_cm2", "uv_fit_residual_cm", "outline_hausdorff_cm", "rigid_residual_cm"}]}``.
    For a rigid (pattern-only) garment ``n_mesh_vertices`` is 0, ``area_cm2`` is the spec
    area and the three residuals are None. On error ``panels`` is empty.
    """
    folder = Path(folder)
    try:
        g = load_garment(folder, config, prefer, check_labels=True)
    except GarmentError as exc:
        return {"garment": folder.name, "status": "error", "draped": False,
                "error": {"category": exc.category, "message": str(exc)}, "panels": []}
    panels = []
    for i, p in enumerate(g.pattern.panels):
        m = g.meshes[i] if g.meshes is not None else None
        panels.append({
            "name": p.name,
            "side": spec.panel_side(p.name, float(p.translation[2])),
            "n_mesh_vertices": int(m.local.shape[0]) if m is not None else 0,
            "area_cm2": mesh_area(m) if m is not None else float(curves.panel_area(p)),
            "uv_fit_residual_cm": float(m.uv_fit_residual_cm) if m is not None else None,
            "outline_hausdorff_cm": float(m.outline_hausdorff_cm) if m is not None else None,
            "rigid_residual_cm": float(m.rigid_residual_cm) if m is not None else None,
        })
    return {"garment": g.name, "status": "ok", "draped": bool(g.draped), "error": None, "panels": panels}
