"""Readers for GarmentCode mesh files: OBJ and PLY (the per-vertex label files are read by
:mod:`gp_data.stages.labels`).

All readers are vectorised over the whole file (no Python loop over vertices, texture
coordinates or faces) and raise :class:`gp_data.errors.GarmentError` naming the file:

* :func:`read_obj`  -- ASCII OBJ, welded ``v`` + per-corner ``vt`` (what the simulator writes);
* :func:`read_ply`  -- binary little-endian PLY with vertices split per (vertex, uv) pair
  (the GarmentCodeData release), welded back by identical position in order of first
  occurrence, which reproduces the OBJ vertex order (checked on the fixtures);
* :func:`read_mesh` -- either, by suffix.

Both mesh readers return the same :class:`Mesh` layout: welded vertices, texture
coordinates, and two face arrays (into the welded vertices and into the texture
coordinates). For a PLY file the texture-coordinate index of a corner is the index of
the split PLY vertex.
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gp_data.errors import GarmentError
from gp_data.records import freeze


@dataclass(frozen=True)
class Mesh:
    """A triangle mesh with per-corner texture coordinates.

    vertices : (nv, 3) float64, cm, welded positions (a seam vertex appears once)
    uv : (nt, 2) float64, texture-atlas coordinates (one row per OBJ ``vt`` / split PLY vertex)
    faces : (f, 3) int64, indices into ``vertices``
    face_uv : (f, 3) int64, indices into ``uv`` (same corners as ``faces``)
    uv_vertex : (nt,) int64, welded vertex of every uv row (-1 for a uv no face uses)
    path : the file read
    format : ``"obj"`` or ``"ply"``
    split_positions : (nt, 3) float32, cm, the PLY vertices before welding (None for OBJ)
    """

    vertices: np.ndarray
    uv: np.ndarray
    faces: np.ndarray
    face_uv: np.ndarray
    uv_vertex: np.ndarray
    path: str
    format: str
    split_positions: np.ndarray | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])


def _err(category: str, message: str, path, field: str | None = None) -> GarmentError:
    return GarmentError(category, message, file=str(path), field=field)


def read_input(path: Path, what: str) -> bytes:
    """The bytes of an input file; ``missing_file`` (naming ``what``) when it is not a file."""
    if not path.is_file():
        raise _err("missing_file", f"{what} not found", path)
    return path.read_bytes()


def _uv_vertex(faces: np.ndarray, face_uv: np.ndarray, n_uv: int, path) -> np.ndarray:
    """Welded vertex of every uv row; a uv row shared by two welded vertices is an error.

    Returns (n_uv,) int64, -1 where no face corner uses the uv row.
    """
    uv_vertex = np.full(n_uv, -1, dtype=np.int64)
    uv_vertex[face_uv.ravel()] = faces.ravel()
    bad = np.flatnonzero(uv_vertex[face_uv] != faces)
    if bad.size:
        f = int(bad[0] // 3)
        raise _err(
            "mesh_parse_error",
            f"texture coordinate {int(face_uv.ravel()[bad[0]])} is used by more than one vertex "
            f"(face {f}); per-panel uv charts require one vertex per uv",
            path, f"face {f}",
        )
    return uv_vertex


def _check_finite(a: np.ndarray, what: str, path, line_of_row=None) -> None:
    if np.isfinite(a).all():  # the usual case, in one flat pass (a reduction over rows of 2-3 is slow)
        return
    bad = ~np.isfinite(a).all(axis=1)
    if bad.any():
        row = int(np.argmax(bad))
        where = f"line {int(line_of_row[row]) + 1}" if line_of_row is not None else f"{what}[{row}]"
        raise _err("non_finite", f"non-finite {what} coordinate in row {row}: {a[row].tolist()}", path, where)


# ----------------------------------------------------------------------------- OBJ
_KIND_V, _KIND_VT, _KIND_F = 1, 2, 3


def _classify_lines(buf: np.ndarray):
    """Line starts/ends and a kind code per line (1 = ``v``, 2 = ``vt``, 3 = ``f``, 0 = other)."""
    n = buf.shape[0]
    nl = np.flatnonzero(buf == 10)
    starts = np.concatenate([[0], nl + 1])
    ends = np.concatenate([nl, [n]])
    keep = starts < n
    starts, ends = starts[keep], ends[keep]
    c0 = buf[starts]
    c1 = buf[np.minimum(starts + 1, n - 1)]
    c2 = buf[np.minimum(starts + 2, n - 1)]
    short = ends - starts
    sep1 = ((c1 == 32) | (c1 == 9)) & (short > 1)
    sep2 = ((c2 == 32) | (c2 == 9)) & (short > 2)
    kind = np.zeros(starts.shape[0], dtype=np.int8)
    kind[(c0 == ord("v")) & sep1] = _KIND_V
    kind[(c0 == ord("v")) & (c1 == ord("t")) & sep2] = _KIND_VT
    kind[(c0 == ord("f")) & sep1] = _KIND_F
    return starts, ends, kind


def _gather(data: bytes, starts, ends, kind, code: int, prefix_len: int):
    """The lines of one kind, prefixes removed, joined by newlines, plus their line numbers.

    Lines of a kind are usually one contiguous run (the simulator writes all ``v``, then all
    ``vt``, then all ``f``); runs are sliced out of the file without touching single lines.
    """
    idx = np.flatnonzero(kind == code)
    if idx.size == 0:
        return b"", idx
    brk = np.flatnonzero(np.diff(idx) != 1)
    run_a = np.concatenate([[0], brk + 1])
    run_b = np.concatenate([brk, [idx.size - 1]])
    parts = [data[starts[idx[a]] + prefix_len: ends[idx[b]]] for a, b in zip(run_a.tolist(), run_b.tolist())]
    text = b"\n".join(parts)
    # Every line of the run still carries its prefix except the first: drop "\n<prefix>".
    prefix = data[starts[idx[0]]: starts[idx[0]] + prefix_len]
    text = text.replace(b"\n" + prefix, b"\n")
    return text, idx


def _first_bad_line(text: bytes, k: int, dtype) -> int:
    """Index of the first line that is not ``k`` numbers (error path only, so a plain loop)."""
    conv = float if np.dtype(dtype).kind == "f" else int
    for i, line in enumerate(text.split(b"\n")):
        tok = line.split()
        try:
            if len(tok) != k:
                raise ValueError
            [conv(t) for t in tok]
        except ValueError:
            return i
    return 0


def _coordinates(text: bytes, line_no: np.ndarray, k: int, prefix: str, what: str, path) -> np.ndarray:
    """(n, k) float64 finite coordinates of the ``prefix`` lines (``v`` or ``vt``).

    The number of columns is taken from the first line: v may carry w or colours, vt may carry w;
    only the first ``k`` are kept.
    """
    cols = len(text.split(b"\n", 1)[0].split())
    if cols < k:
        raise _err("mesh_parse_error", f"{prefix} lines need {k} coordinates", path, f"line {int(line_no[0]) + 1}")
    a = _parse_numbers(text, line_no.size, cols, np.float64, prefix, path, line_no)
    a = np.ascontiguousarray(a[:, :k])
    _check_finite(a, what, path, line_no)
    return a


def _parse_numbers(text: bytes, n_lines: int, k: int, dtype, what: str, path, line_no) -> np.ndarray:
    """Parse ``n_lines`` lines of ``k`` numbers each into an (n_lines, k) array.

    Only the total count is checked on the fast path; the offending line is searched for
    once parsing failed or the total is wrong.
    """
    arr = None
    with warnings.catch_warnings():
        # Older numpy stops at an unparsable token with a warning, newer raises ValueError.
        warnings.simplefilter("ignore", DeprecationWarning)
        try:
            arr = np.fromstring(text, dtype=dtype, sep=" ")
        except ValueError:
            pass
    if arr is not None and arr.size == n_lines * k:
        return arr.reshape(n_lines, k)
    row = _first_bad_line(text, k, dtype)
    raise _err(
        "mesh_parse_error",
        f"malformed {what} line: expected {k} numbers per line",
        path, f"line {int(line_no[row]) + 1}",
    )


def read_obj(path: str | Path) -> Mesh:
    """Read a triangle OBJ with per-corner texture coordinates.

    Parameters
    ----------
    path : ``*_boxmesh.obj`` or ``*_sim.obj`` (ASCII; ``v`` in cm, ``vt`` in [0, 1],
        faces ``f v/vt v/vt v/vt``; ``v/vt/vn`` is accepted, normals are ignored)

    Returns
    -------
    Mesh

    Raises
    ------
    GarmentError
        ``missing_file``; ``mesh_parse_error`` (malformed lines, non-triangle faces, missing
        texture coordinates, indices out of range); ``non_finite`` (NaN / inf coordinates).
    """
    path = Path(path)
    data = read_input(path, "mesh file")
    if b"\r" in data:
        data = data.replace(b"\r", b"")
    if b"\t" in data:  # one separator byte, so line prefixes are "v ", "vt ", "f "
        data = data.replace(b"\t", b" ")
    buf = np.frombuffer(data, dtype=np.uint8)
    if buf.size == 0:
        raise _err("mesh_parse_error", "empty OBJ file", path)
    starts, ends, kind = _classify_lines(buf)

    vtext, vline = _gather(data, starts, ends, kind, _KIND_V, 2)
    ttext, tline = _gather(data, starts, ends, kind, _KIND_VT, 3)
    ftext, fline = _gather(data, starts, ends, kind, _KIND_F, 2)
    if vline.size == 0 or fline.size == 0:
        raise _err("mesh_parse_error", "OBJ has no vertices or no faces", path)
    if tline.size == 0:
        raise _err("mesh_parse_error", "OBJ has no texture coordinates (vt)", path)

    v = _coordinates(vtext, vline, 3, "v", "vertex", path)
    t = _coordinates(ttext, tline, 2, "vt", "texture", path)

    # Corner layout from the first corner: v/vt (2 numbers) or v/vt/vn (3); v and v//vn lack vt.
    first = ftext.split(b"\n", 1)[0].split()
    corner = first[0] if first else b""
    if b"//" in corner or b"/" not in corner:
        raise _err("mesh_parse_error", "faces carry no texture indices (need f v/vt ...)", path,
                   f"line {int(fline[0]) + 1}")
    if len(first) != 3:
        raise _err("mesh_parse_error", f"faces must be triangles (found {len(first)} corners)", path,
                   f"line {int(fline[0]) + 1}")
    stride = corner.count(b"/") + 1
    # A quad or a v/vt/vn corner among v/vt ones changes the total count, which is checked.
    f = _parse_numbers(ftext.replace(b"/", b" "), fline.size, 3 * stride, np.int64, "f", path, fline)
    faces = f[:, 0::stride] - 1
    face_uv = f[:, 1::stride] - 1
    for arr, n, what, code in ((faces, v.shape[0], "vertex", "v"), (face_uv, t.shape[0], "texture", "vt")):
        bad = (arr < 0) | (arr >= n)
        if bad.any():
            row = int(np.argmax(bad.any(axis=1)))
            raise _err(
                "mesh_parse_error",
                f"face {row} references {what} index {int(arr[row][bad[row]][0]) + 1} outside 1..{n} "
                f"(only positive {code} indices are supported)",
                path, f"line {int(fline[row]) + 1}",
            )
    faces = np.ascontiguousarray(faces)
    face_uv = np.ascontiguousarray(face_uv)
    uv_vertex = _uv_vertex(faces, face_uv, t.shape[0], path)
    freeze(v, t, faces, face_uv, uv_vertex)
    return Mesh(v, t, faces, face_uv, uv_vertex, str(path), "obj")


# ----------------------------------------------------------------------------- PLY
_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "<i2", "int16": "<i2", "ushort": "<u2", "uint16": "<u2",
    "int": "<i4", "int32": "<i4", "uint": "<u4", "uint32": "<u4",
    "float": "<f4", "float32": "<f4", "double": "<f8", "float64": "<f8",
}


def _parse_ply_header(data: bytes, path, formats=("binary_little_endian",)):
    """Elements of a PLY header whose format is one of ``formats``.

    Returns (header_bytes, format, [(element_name, count, [(prop_name, dtype | (count_dtype,
    item_dtype))])]); dtypes are little-endian numpy codes.
    """
    end = data.find(b"end_header")
    if not data.startswith(b"ply") or end < 0:
        raise _err("mesh_parse_error", "not a PLY file (missing 'ply' magic or 'end_header')", path, "header")
    stop = data.find(b"\n", end)
    if stop < 0:
        raise _err("mesh_parse_error", "PLY header not terminated", path, "header")
    try:
        lines = data[:end].decode("ascii").replace("\r", "").split("\n")
    except UnicodeDecodeError:
        raise _err("mesh_parse_error", "PLY header is not ASCII", path, "header") from None
    fmt = None
    elements: list = []
    for k, raw in enumerate(lines[1:], start=2):
        tok = raw.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        try:
            if tok[0] == "format":
                fmt = tok[1]
            elif tok[0] == "element":
                elements.append((tok[1], int(tok[2]), []))
            elif tok[0] == "property" and tok[1] == "list":
                elements[-1][2].append((tok[4], (_PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]])))
            elif tok[0] == "property":
                elements[-1][2].append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise ValueError(raw)
        except (IndexError, KeyError, ValueError):
            raise _err("mesh_parse_error", f"bad PLY header line {raw!r}", path, f"header line {k}") from None
    if fmt not in formats:
        raise _err("mesh_parse_error", f"unsupported PLY format {fmt!r} (need {' or '.join(formats)})", path,
                   "header")
    if any(c < 0 for _, c, _ in elements):
        raise _err("mesh_parse_error", "negative PLY element count", path, "header")
    return stop + 1, fmt, elements


def read_ply_vertices(path: str | Path) -> dict[str, np.ndarray]:
    """The scalar vertex properties of any PLY point cloud or mesh (ASCII, binary little or big
    endian) as float64 arrays: the reader for user observations (:mod:`gp_data.train.edit`).

    Elements after the vertices are ignored; elements before them must hold only scalars.

    Raises
    ------
    GarmentError : ``missing_file``; ``mesh_parse_error`` (bad header, truncated data); ``non_finite``.
    """
    path = Path(path)
    data = read_input(path, "PLY file")
    body, fmt, elements = _parse_ply_header(data, path, ("ascii", "binary_little_endian", "binary_big_endian"))
    names = [e[0] for e in elements]
    if "vertex" not in names:
        raise _err("mesh_parse_error", "PLY has no vertex element", path, "header")
    iv = names.index("vertex")
    for name, _, props in elements[: iv + 1]:
        if any(isinstance(t, tuple) for _, t in props):
            raise _err("mesh_parse_error", f"list property in element {name!r} before the vertices", path, "header")
    count, props = elements[iv][1], elements[iv][2]
    if fmt == "ascii":
        rows = [r for r in data[body:].decode("ascii", errors="replace").split("\n") if r.strip()]
        skip = sum(c for _, c, _ in elements[:iv])
        try:
            arr = np.array(" ".join(rows[skip: skip + count]).split(), dtype=np.float64).reshape(count, len(props))
        except ValueError:
            raise _err("mesh_parse_error", f"vertex data does not hold {count} rows of {len(props)} numbers",
                       path, "vertex") from None
        out = {p: arr[:, j] for j, (p, _) in enumerate(props)}
    else:
        order = "<" if fmt == "binary_little_endian" else ">"
        dtype = lambda pr: np.dtype([(p, np.dtype(t).newbyteorder(order)) for p, t in pr])
        offset = body + sum(c * dtype(pr).itemsize for _, c, pr in elements[:iv])
        dt = dtype(props)
        if offset + dt.itemsize * count > len(data):
            raise _err("mesh_parse_error", f"PLY truncated: {count} vertices need {dt.itemsize * count} bytes",
                       path, "vertex")
        rec = np.frombuffer(data, dtype=dt, count=count, offset=offset)
        out = {p: rec[p].astype(np.float64) for p, _ in props}
    for p, a in out.items():
        if not np.isfinite(a).all():
            raise _err("non_finite", f"vertex property {p!r} holds NaN or inf", path, p)
    return out


def _weld_positions(pos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weld identical positions, numbered in order of first occurrence.

    Parameters
    ----------
    pos : (n, 3) float32

    Returns
    -------
    weld : (n,) int64, welded index of every row
    first : (nw,) int64, the first row of every welded vertex (increasing)
    """
    # +0.0 turns -0.0 into 0.0, so equal numbers have equal bits.
    bits = np.ascontiguousarray(pos + np.float32(0.0)).view(np.uint32).reshape(-1, 3)
    # sort by (x, y, z) bits with two keys, x and y packed into one uint64 (the same order as
    # three uint32 keys, one sorting pass less); stable: ties keep row order
    xy = (bits[:, 0].astype(np.uint64) << np.uint64(32)) | bits[:, 1]
    order = np.lexsort((bits[:, 2], xy))
    sxy, sz = xy[order], bits[order, 2]
    new = np.ones(order.size, dtype=bool)
    new[1:] = (sxy[1:] != sxy[:-1]) | (sz[1:] != sz[:-1])
    group = np.cumsum(new) - 1
    first_of_group = order[new]  # smallest row of each group (stable sort)
    # number the groups by their first row without sorting: a running count of first rows
    is_first = np.zeros(order.size, dtype=bool)
    is_first[first_of_group] = True
    rank = np.cumsum(is_first)[first_of_group] - 1
    weld = np.empty(order.size, dtype=np.int64)
    weld[order] = rank[group]
    return weld, np.flatnonzero(is_first)


def read_ply(path: str | Path, weld_like: Mesh | None = None) -> Mesh:
    """Read a binary little-endian triangle PLY with per-vertex ``s t`` and weld it.

    Vertices are split per seam (one row per distinct (vertex, uv) pair); they are welded
    by identical float32 position in order of first occurrence, which gives the OBJ /
    segmentation vertex order.

    Parameters
    ----------
    path : ``*_boxmesh.ply`` or ``*_sim.ply`` (``x y z`` float, ``s t`` double,
        ``property list uchar int vertex_indices`` faces)
    weld_like : a split PLY mesh to weld like (:func:`reweld_like`, without welding this one first)

    Returns
    -------
    Mesh with ``uv`` / ``face_uv`` indexing the split PLY vertices; positions are float32
    values widened to float64.

    Raises
    ------
    GarmentError
        ``missing_file``; ``mesh_parse_error`` (bad header, wrong size, non-triangle faces,
        indices out of range); ``non_finite``.
    """
    path = Path(path)
    data = read_input(path, "mesh file")
    arrays = _ply_records(data, path)
    pos32, uv, split_faces = _ply_mesh_fields(arrays.get("vertex"), arrays.get("face"), path)
    if weld_like is not None:
        freeze(uv, pos32)
        return _reweld(pos32, uv, split_faces, weld_like, str(path))
    weld, first = _weld_positions(pos32)
    vertices = pos32[first].astype(np.float64)
    faces = weld[split_faces]
    face_uv = np.ascontiguousarray(split_faces)
    used = np.zeros(pos32.shape[0], dtype=bool)
    used[split_faces.ravel()] = True
    uv_vertex = np.where(used, weld, -1)
    freeze(vertices, uv, faces, face_uv, uv_vertex, pos32)
    return Mesh(vertices, uv, faces, face_uv, uv_vertex, str(path), "ply", pos32)


def _ply_records(data: bytes, path: Path) -> dict[str, np.ndarray]:
    """The elements of a binary little-endian PLY as record arrays (name -> (count,) records);
    a face list is read as a fixed-stride record of 3 indices (``_n`` holds its length)."""
    offset, _, elements = _parse_ply_header(data, path)
    arrays = {}
    for name, count, props in elements:
        fields = []
        lists = [p for p, t in props if isinstance(t, tuple)]
        if len(lists) > 1 or (lists and name != "face"):
            raise _err("mesh_parse_error", f"unsupported list properties in element {name!r}", path, "header")
        for pname, ptype in props:
            if isinstance(ptype, tuple):
                # All faces are triangles: the list is a fixed-stride (count, 3 indices) record.
                fields += [("_n", ptype[0]), (pname, ptype[1], (3,))]
            else:
                fields.append((pname, ptype))
        try:
            dt = np.dtype(fields)
        except (TypeError, ValueError):
            raise _err("mesh_parse_error", f"bad properties in element {name!r}", path, "header") from None
        size = dt.itemsize * count
        if offset + size > len(data):
            raise _err("mesh_parse_error", f"file truncated in element {name!r} ({len(data)} bytes)", path, name)
        arrays[name] = np.frombuffer(data, dtype=dt, count=count, offset=offset)
        offset += size
    if offset != len(data):
        # Either trailing garbage, or (more likely) a face record that is not a triangle.
        raise _err("mesh_parse_error", f"file size {len(data)} != {offset} expected from the header "
                   "(non-triangle faces or trailing data)", path, "face")
    return arrays


def _ply_mesh_fields(vert, face, path: Path):
    """Checked split-vertex positions (n, 3) float32, texture coordinates (n, 2) float64 and
    triangles (f, 3) int64 of a PLY's vertex and face records."""
    if vert is None or face is None or vert.size == 0 or face.size == 0:
        raise _err("mesh_parse_error", "PLY needs non-empty 'vertex' and 'face' elements", path, "header")
    names = vert.dtype.names
    missing = [c for c in ("x", "y", "z") if c not in names]
    uvn = next((p for p in (("s", "t"), ("u", "v"), ("texture_u", "texture_v")) if set(p) <= set(names)), None)
    if missing or uvn is None:
        raise _err("mesh_parse_error", f"vertex element lacks {missing or 'texture coordinates s t'}", path,
                   "vertex")
    idx_name = next((n for n in face.dtype.names if n != "_n"), None)
    if "_n" not in face.dtype.names:
        raise _err("mesh_parse_error", "face element has no vertex index list", path, "face")
    counts = face["_n"]
    if (counts != 3).any():
        row = int(np.argmax(counts != 3))
        raise _err("mesh_parse_error", f"face {row} has {int(counts[row])} corners (only triangles)", path,
                   f"face {row}")
    pos32 = np.stack([vert["x"], vert["y"], vert["z"]], axis=1).astype(np.float32)
    _check_finite(pos32, "vertex", path)
    uv = np.stack([vert[uvn[0]], vert[uvn[1]]], axis=1).astype(np.float64)
    _check_finite(uv, "texture", path)
    split_faces = face[idx_name].astype(np.int64)
    bad = (split_faces < 0) | (split_faces >= vert.size)
    if bad.any():
        row = int(np.argmax(bad.any(axis=1)))
        raise _err("mesh_parse_error", f"face {row} references a vertex outside 0..{vert.size - 1}", path,
                   f"face {row}")
    return pos32, uv, split_faces


def reweld_like(mesh: Mesh, reference: Mesh) -> Mesh:
    """Weld a split PLY mesh with the welding of ``reference`` (same split faces).

    A draped PLY is welded like its box mesh: two distinct vertices that the drape brought
    to the same float32 position must not merge. Seam copies of one welded vertex must
    still coincide in ``mesh``.

    Raises
    ------
    GarmentError
        ``vertex_count_mismatch`` when the split faces differ or the seam copies of a
        welded vertex are at different positions.
    """
    if mesh.split_positions is None:
        raise _err("vertex_count_mismatch", f"split PLY faces differ from {Path(reference.path).name}",
                   mesh.path, "face")
    return _reweld(mesh.split_positions, mesh.uv, mesh.face_uv, reference, mesh.path)


def _reweld(split_positions: np.ndarray, uv: np.ndarray, face_uv: np.ndarray, reference: Mesh, path: str) -> Mesh:
    """:func:`reweld_like` on a split PLY's positions (n, 3) float32, uv (n, 2) and faces (f, 3)."""
    if not np.array_equal(face_uv, reference.face_uv) or uv.shape != reference.uv.shape:
        raise _err("vertex_count_mismatch", f"split PLY faces differ from {Path(reference.path).name}",
                   path, "face")
    used = reference.uv_vertex >= 0
    w = reference.uv_vertex[used]
    pos = np.zeros((reference.n_vertices, 3), dtype=np.float32)
    pos[w] = split_positions[used]
    differs = pos[w] != split_positions[used]
    if differs.any():  # rows only then (a reduction over rows of 3 is slow)
        row = int(np.flatnonzero(used)[np.argmax(differs.any(axis=1))])
        raise _err("vertex_count_mismatch", f"seam copies of welded vertex {int(reference.uv_vertex[row])} are "
                   "at different positions", path, f"vertex {row}")
    vertices = pos.astype(np.float64)
    freeze(vertices)
    return Mesh(vertices, uv, reference.faces, reference.face_uv, reference.uv_vertex, path, "ply", split_positions)


def read_mesh(path: str | Path, weld_like: Mesh | None = None) -> Mesh:
    """:func:`read_obj` or :func:`read_ply` by file suffix; a PLY is welded like ``weld_like`` when
    that is a PLY mesh too (:func:`reweld_like`)."""
    path = Path(path)
    if path.suffix.lower() == ".ply":
        return read_ply(path, weld_like if weld_like is not None and weld_like.format == "ply" else None)
    if path.suffix.lower() == ".obj":
        return read_obj(path)
    raise _err("mesh_parse_error", f"unknown mesh format {path.suffix!r}", path)
