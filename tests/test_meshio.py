"""Mesh, segmentation and label readers against independent plain-Python parsers."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
import yaml

from gp_data.errors import GarmentError
from gp_data.stages import labels, meshio

DATA = Path(__file__).resolve().parent / "data" / "sim"
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
NAMES = sorted(p.name for p in DATA.iterdir())


def f(name: str, suffix: str) -> Path:
    return DATA / name / f"{name}{suffix}"


# ----------------------------------------------------------------------------- reference parsers
def naive_obj(path: Path):
    v, vt, fv, ft = [], [], [], []
    for line in path.read_text().splitlines():
        tok = line.split()
        if not tok:
            continue
        if tok[0] == "v":
            v.append([float(x) for x in tok[1:4]])
        elif tok[0] == "vt":
            vt.append([float(x) for x in tok[1:3]])
        elif tok[0] == "f":
            corners = [c.split("/") for c in tok[1:]]
            fv.append([int(c[0]) - 1 for c in corners])
            ft.append([int(c[1]) - 1 for c in corners])
    return np.array(v), np.array(vt), np.array(fv), np.array(ft)


def naive_ply(path: Path):
    data = path.read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    head = data[:end].decode().split("\n")
    nv = int(next(s for s in head if s.startswith("element vertex")).split()[2])
    nf = int(next(s for s in head if s.startswith("element face")).split()[2])
    off = end
    pos, st = [], []
    for _ in range(nv):
        x, y, z, s, t = struct.unpack_from("<fffdd", data, off)
        off += 28
        pos.append((x, y, z))
        st.append((s, t))
    faces = []
    for _ in range(nf):
        (n,) = struct.unpack_from("<B", data, off)
        faces.append(struct.unpack_from("<" + "i" * n, data, off + 1))
        off += 1 + 4 * n
    assert off == len(data)
    return np.array(pos, dtype=np.float32), np.array(st), np.array(faces)


# ----------------------------------------------------------------------------- OBJ
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("kind", ["_boxmesh.obj", "_sim.obj"])
def test_read_obj_matches_reference(name, kind):
    m = meshio.read_obj(f(name, kind))
    v, vt, fv, ft = naive_obj(f(name, kind))
    # Bit-identical: numpy's text parser rounds like float().
    assert np.array_equal(m.vertices, v) and np.array_equal(m.uv, vt)
    assert np.array_equal(m.faces, fv) and np.array_equal(m.face_uv, ft)
    assert m.format == "obj" and m.vertices.dtype == np.float64 and m.faces.dtype == np.int64
    assert np.array_equal(m.faces, m.uv_vertex[m.face_uv])
    assert not m.vertices.flags.writeable


def write(tmp_path: Path, text: str | bytes, name: str = "m.obj") -> Path:
    p = tmp_path / name
    p.write_bytes(text.encode() if isinstance(text, str) else text)
    return p


SQUARE = """# a unit square, two triangles
v 0 0 0
v 1 0 0
v 1 1 0
v 0 1 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3
f 1/1 3/3 4/4
"""


def test_obj_variants_parse_identically(tmp_path):
    ref = meshio.read_obj(write(tmp_path, SQUARE))
    variants = {
        "crlf": SQUARE.replace("\n", "\r\n"),
        "normals": SQUARE.replace("f 1/1 2/2 3/3", "f 1/1/1 2/2/1 3/3/1").replace(
            "f 1/1 3/3 4/4", "f 1/1/1 3/3/1 4/4/1") + "vn 0 0 1\n",
        "interleaved": "o x\nv 0 0 0\nvt 0 0\nv 1 0 0\nvt 1 0\nusemtl a\nv 1 1 0\nvt 1 1\nf 1/1 2/2 3/3\n"
                       "v 0 1 0\nvt 0 1\ns 1\nf 1/1 3/3 4/4",
        "extra_columns": SQUARE.replace("vt 0 0\n", "vt 0 0 0\n").replace("vt 1 0\n", "vt 1 0 0\n")
        .replace("vt 1 1\n", "vt 1 1 0\n").replace("vt 0 1\n", "vt 0 1 0\n"),
        "tabs": SQUARE.replace("v 1 1 0", "v\t1 1 0"),
    }
    for key, text in variants.items():
        m = meshio.read_obj(write(tmp_path, text, f"{key}.obj"))
        for a in ("vertices", "uv", "faces", "face_uv", "uv_vertex"):
            assert np.array_equal(getattr(m, a), getattr(ref, a)), (key, a)


@pytest.mark.parametrize("text,field", [
    ("", None),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", None),                   # no vt
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nf 1//1 2//1 3//1\n", None),   # v//vn: no texture index
    (SQUARE.replace("v 1 1 0", "v 1 1"), "line 4"),                    # short v line
    (SQUARE.replace("vt 1 1", "vt 1 one"), "line 8"),
    (SQUARE.replace("f 1/1 3/3 4/4", "f 1/1 3/3 4/4 2/2"), None),    # quad
    (SQUARE.replace("f 1/1 3/3 4/4", "f 1/1 3/3 5/4"), "line 11"),     # v index out of range
    (SQUARE.replace("f 1/1 3/3 4/4", "f -1/1 3/3 4/4"), "line 11"),    # relative index
    (SQUARE.replace("f 1/1 3/3 4/4", "f 1/2 3/3 4/4"), None),          # vt 2 used by v1 and v2
])
def test_obj_parse_errors(tmp_path, text, field):
    p = write(tmp_path, text)
    with pytest.raises(GarmentError) as info:
        meshio.read_obj(p)
    assert info.value.category == "mesh_parse_error"
    assert info.value.file == str(p)
    if field:
        assert info.value.field == field


def test_obj_non_finite(tmp_path):
    p = write(tmp_path, SQUARE.replace("v 1 1 0", "v 1 NaN 0"))
    with pytest.raises(GarmentError) as info:
        meshio.read_obj(p)
    assert (info.value.category, info.value.field) == ("non_finite", "line 4")


def test_missing_files(tmp_path):
    for reader in (meshio.read_obj, meshio.read_ply, labels.read_segmentation, labels.read_vertex_labels):
        with pytest.raises(GarmentError) as info:
            reader(tmp_path / "nope")
        assert info.value.category == "missing_file"
    with pytest.raises(GarmentError) as info:
        meshio.read_mesh(write(tmp_path, "x", "m.stl"))
    assert info.value.category == "mesh_parse_error"


# ----------------------------------------------------------------------------- PLY
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("kind", ["_boxmesh", "_sim"])
def test_read_ply_matches_reference_and_obj(name, kind):
    m = meshio.read_ply(f(name, kind + ".ply"))
    pos, st, faces = naive_ply(f(name, kind + ".ply"))
    assert faces.shape[1] == 3
    assert np.array_equal(m.uv, st) and np.array_equal(m.face_uv, faces)
    assert np.array_equal(m.vertices[m.uv_vertex], pos.astype(np.float64))
    # Welding by position in order of first occurrence reproduces the OBJ vertex order.
    o = meshio.read_obj(f(name, kind + ".obj"))
    assert np.array_equal(m.vertices, o.vertices.astype(np.float32).astype(np.float64))
    assert np.array_equal(m.faces, o.faces)
    # Same (welded vertex, uv) pairs, only in another order.
    ko = np.lexsort((o.uv[:, 1], o.uv[:, 0], o.uv_vertex))
    kp = np.lexsort((m.uv[:, 1], m.uv[:, 0], m.uv_vertex))
    assert np.array_equal(o.uv_vertex[ko], m.uv_vertex[kp]) and np.array_equal(o.uv[ko], m.uv[kp])


def test_weld_positions_first_occurrence():
    pos = np.array([[1, 0, 0], [0, 0, 0], [1, 0, 0], [-0.0, 0, 0], [2, 2, 2], [0, 0, 0]], dtype=np.float32)
    weld, first = meshio._weld_positions(pos)
    assert weld.tolist() == [0, 1, 0, 1, 2, 1]  # -0.0 welds with 0.0
    assert first.tolist() == [0, 1, 4]


def ply_bytes(header_extra: str = "", faces=((0, 1, 2),), fmt="binary_little_endian", n_corner=3) -> bytes:
    verts = [(0, 0, 0, 0, 0), (1, 0, 0, 1, 0), (0, 1, 0, 0, 1)]
    head = (f"ply\nformat {fmt} 1.0\ncomment test\nelement vertex 3\nproperty float x\nproperty float y\n"
            f"property float z\nproperty double s\nproperty double t\n{header_extra}element face {len(faces)}\n"
            "property list uchar int vertex_indices\nend_header\n")
    body = b"".join(struct.pack("<fffdd", *v) for v in verts)
    body += b"".join(struct.pack("<B" + "i" * n_corner, n_corner, *f[:n_corner]) for f in faces)
    return head.encode() + body


def test_ply_synthetic_and_errors(tmp_path):
    m = meshio.read_ply(write(tmp_path, ply_bytes(), "ok.ply"))
    assert m.faces.tolist() == [[0, 1, 2]] and m.uv[2].tolist() == [0.0, 1.0]
    bad = {
        "magic": b"plx" + ply_bytes()[3:],
        "ascii": ply_bytes(fmt="ascii"),
        "big_endian": ply_bytes(fmt="binary_big_endian"),
        "quad": ply_bytes(faces=((0, 1, 2, 0),), n_corner=4),
        "trailing": ply_bytes() + b"\x00",
        "truncated": ply_bytes()[:-3],
        "bad_type": ply_bytes().replace(b"property float z", b"property float128 z"),
        "index": ply_bytes(faces=((0, 1, 7),)),
        "no_header_end": ply_bytes().replace(b"end_header", b"end_heaxer"),
    }
    for key, data in bad.items():
        p = write(tmp_path, data, f"{key}.ply")
        with pytest.raises(GarmentError) as info:
            meshio.read_ply(p)
        assert info.value.category == "mesh_parse_error", key
        assert info.value.file == str(p)
    nan = ply_bytes().replace(struct.pack("<fff", 1, 0, 0), struct.pack("<fff", np.nan, 0, 0))
    with pytest.raises(GarmentError) as info:
        meshio.read_ply(write(tmp_path, nan, "nan.ply"))
    assert info.value.category == "non_finite"


def test_ply_extra_vertex_properties(tmp_path):
    """Unused per-vertex properties (normals) are skipped by the structured dtype."""
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nproperty float nx\nproperty double s\nproperty double t\nelement face 1\n"
            b"property list uchar int vertex_indices\nend_header\n")
    verts = [(0, 0, 0, 9, 0, 0), (1, 0, 0, 9, 1, 0), (0, 1, 0, 9, 0, 1)]
    body = b"".join(struct.pack("<ffffdd", *v) for v in verts) + struct.pack("<Biii", 3, 0, 1, 2)
    m = meshio.read_ply(write(tmp_path, head + body, "n.ply"))
    assert m.vertices.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]] and m.uv[1].tolist() == [1.0, 0.0]


# ----------------------------------------------------------------------------- segmentation / labels
@pytest.mark.parametrize("name", NAMES)
def test_read_segmentation(name):
    seg = labels.read_segmentation(f(name, "_sim_segmentation.txt"))
    lines = f(name, "_sim_segmentation.txt").read_text().splitlines()
    assert len(seg) == len(lines) == meshio.read_obj(f(name, "_boxmesh.obj")).n_vertices
    assert [seg.labels[i] for i in seg.index] == lines
    assert list(seg.labels) == list(dict.fromkeys(lines))  # order of first appearance
    for lab, st in zip(seg.labels, seg.stitches):
        assert st == (tuple(int(x.split("_")[1]) for x in lab.split(",")) if lab.startswith("stitch_") else ())
    assert np.array_equal(seg.is_stitch, np.array([s.startswith("stitch_") for s in lines]))


def test_segmentation_multi_stitch_and_errors(tmp_path):
    p = write(tmp_path, "stitch_3,stitch_7\nstitch_0\npanel_a\npanel_a\n", "s.txt")
    seg = labels.read_segmentation(p)
    assert seg.stitches == ((3, 7), (0,), ()) and seg.index.tolist() == [0, 1, 2, 2]
    for text in ("panel_a\n\npanel_b\n", "stitch_x\n", "stitch_1,panel\n", ""):
        with pytest.raises(GarmentError) as info:
            labels.read_segmentation(write(tmp_path, text, "bad.txt"))
        assert info.value.category == "segmentation_mismatch", text


@pytest.mark.parametrize("name", NAMES)
def test_read_vertex_labels(name):
    named = labels.read_vertex_labels(f(name, "_vertex_labels.yaml"))
    ref = yaml.safe_load(f(name, "_vertex_labels.yaml").read_text())
    assert list(named) == list(ref)
    for k in ref:
        assert named[k].dtype == np.int64 and named[k].tolist() == ref[k]


def test_vertex_labels_errors(tmp_path):
    for text in ("a: [1, 2\n", "- 1\n- 2\n", "a: [x, y]\n"):
        with pytest.raises(GarmentError) as info:
            labels.read_vertex_labels(write(tmp_path, text, "l.yaml"))
        assert info.value.category == "mesh_parse_error", text


@pytest.mark.skipif(not (SHARED / "garmentcode-box").is_dir(), reason="../shared/data not available")
def test_large_box_mesh_ply_matches_obj():
    d = SHARED / "garmentcode-box" / "rand_09VB18V7T2"
    o = meshio.read_obj(d / "rand_09VB18V7T2_boxmesh.obj")
    p = meshio.read_ply(d / "rand_09VB18V7T2_boxmesh.ply")
    assert o.n_vertices == 64937
    assert np.array_equal(p.vertices, o.vertices.astype(np.float32).astype(np.float64))
    assert np.array_equal(p.faces, o.faces)
    seg = labels.read_segmentation(d / "rand_09VB18V7T2_sim_segmentation.txt")
    assert len(seg) == o.n_vertices and any(len(s) > 1 for s in seg.stitches)
