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
from pathlib import Path

import numpy as np

from gp_data import geometry
from gp_data.config import DEFAULT, BuildConfig
from gp_data.errors import GarmentError
from gp_data.inputs import check_input_file
from gp_data.pattern import curves, spec
from gp_data.records import Garment, PanelMesh, Pattern
from gp_data.stages import flatmesh, labels, meshio

PREFER = ("obj", "ply")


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
    """:func:`gp_data.inputs.check_input_file` with the build's ``max_file_mb``; returns the size (bytes)."""
    return check_input_file(path, what, config.max_file_mb * 2**20, f"max_file_mb={config.max_file_mb:g}")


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
    written inside its input, ``.git``) are not walked; a hidden folder that is itself a garment
    folder (``.x/.x_specification.json``) is returned. One directory listing per folder, no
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
                    # hidden folders (.staging, .git) are not walked, but one that is itself a garment
                    # folder (named like "..." or ".x") is one: it gets its row, never silence
                    if any(os.path.lexists(d / n / f"{n}{x}") for x in ("_specification.json",) + MESH_SUFFIXES):
                        found.append(d / n)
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


# Draped surface area over the box mesh's (the same triangles at rest): 0.32-0.76 on the 12 draped
# garments of tests/data and ../shared/data (the box mesh's panels are laid out with slack). Far outside
# is not a drape: a mesh collapsed to a point, scaled by 1e30, or one vertex thrown to 1e30 cm.
DRAPE_AREA_RATIO = (1e-2, 1e2)


def _check_drape_area(box: meshio.Mesh, sim: meshio.Mesh) -> None:
    """Refuse a draped mesh whose surface area is absurd against its box mesh (``degenerate_mesh``)."""
    a_box, a_sim = (float(geometry.surface_areas(m.vertices, m.faces).sum()) for m in (box, sim))
    if not a_box > 0:
        raise GarmentError("degenerate_mesh", f"box mesh has surface area {a_box:.4g} cm^2 (zero-area faces)",
                           file=box.path)
    lo, hi = DRAPE_AREA_RATIO
    if not lo * a_box <= a_sim <= hi * a_box:
        raise GarmentError("degenerate_mesh", f"draped surface area {a_sim:.4g} cm^2 is not within {lo:g}-{hi:g} "
                           f"times the box mesh's {a_box:.4g} cm^2 ({Path(box.path).name}): collapsed, scaled or "
                           "thrown-away vertices", file=sim.path)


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


def _check_sizes(files: dict, pattern: Pattern, config: BuildConfig) -> None:
    """Refuse unreadable or absurdly large input files before reading them."""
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
    if "segmentation" in sizes and files["box"] is not None and sizes["box"] > 0:  # empty box: its parser says so
        _check_segmentation_size(files["segmentation"], sizes["segmentation"], sizes["box"])


def _check_vertex_labels(path: Path, n_vertices: int, config: BuildConfig) -> None:
    """``*_vertex_labels.yaml`` is readable and indexes welded vertices 0..n_vertices - 1."""
    check_file(path, config, "vertex labels")
    for key, idx in labels.read_vertex_labels(path).items():
        if idx.size and (idx.min() < 0 or idx.max() >= n_vertices):
            raise GarmentError("segmentation_mismatch", f"vertex label {key!r} indexes outside 0..{n_vertices - 1}",
                               file=path, field=key)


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
    _check_sizes(files, pattern, config)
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
        sim = meshio.read_mesh(sim_path, weld_like=box)  # a PLY pair: the drape welded like its box mesh
        used.append(sim_path)
        _check_pair(box, sim)
        _check_drape_area(box, sim)
    seg = labels.read_segmentation(files["segmentation"])
    used.append(files["segmentation"])
    panel_of_label = _check_segmentation(seg, pattern, box.n_vertices)
    if check_labels and files["labels"] is not None:
        _check_vertex_labels(files["labels"], box.n_vertices, config)
        used.append(files["labels"])

    meshes = flatmesh.panel_meshes(pattern, box, sim if sim is not None else box, seg, panel_of_label, config)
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
