"""Broken-input corpus: every corruption of a real garment gives its category and names the file.

Each case copies a real fixture into ``tmp_path``, applies one edit (tests/broken_inputs.py),
and checks ``load_garment`` raises a GarmentError of the expected category whose ``file`` is
the corrupted file, and that ``inspect_garment`` reports the same category.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import broken_inputs as bi

from gp_data.config import DEFAULT
from gp_data.errors import CATEGORIES, GarmentError
from gp_data.stages import ingest, labels, meshio


# ----------------------------------------------------------------------------- corruptions
# Each returns the suffix of the file that must be named by the error.
def truncated_json(g):
    p = bi.path_of(g, "_specification.json")
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    return "_specification.json"


def nan_spec_vertex(g):
    bi.edit_spec(g, lambda d: bi.first_panel(d)["vertices"][1].__setitem__(0, float("nan")))
    return "_specification.json"


def unknown_curvature(g):
    def fn(d):
        edges = bi.first_panel(d)["edges"]
        e = next(e for e in edges if "curvature" in e)
        e["curvature"]["type"] = "spline"

    bi.edit_spec(g, fn)
    return "_specification.json"


def open_edge_loop(g):
    def fn(d):
        edges = bi.first_panel(d)["edges"]
        a, b = edges[1]["endpoints"]
        edges[1]["endpoints"] = [b, a]  # edge 1 no longer starts where edge 0 ends

    bi.edit_spec(g, fn)
    return "_specification.json"


def stitch_unknown_panel(g):
    bi.edit_spec(g, lambda d: d["pattern"]["stitches"][0][0].__setitem__("panel", "no_such_panel"))
    return "_specification.json"


def self_intersecting(g):
    def fn(d):
        v = bi.first_panel(d)["vertices"]
        v[1], v[2] = v[2], v[1]  # a bow tie: edge 0 now crosses edge 2

    bi.edit_spec(g, fn)
    return "_specification.json"


def missing_spec(g):
    bi.path_of(g, "_specification.json").unlink()
    return "_specification.json"


def nan_in_sim_obj(g):
    bi.replace_line(bi.path_of(g, "_sim.obj"), "v ", 10, "v nan 120.0 3.0")
    return "_sim.obj"


def inf_in_box_vt(g):
    bi.replace_line(bi.path_of(g, "_boxmesh.obj"), "vt ", 5, "vt inf 0.5")
    return "_boxmesh.obj"


def nan_in_sim_ply(g):
    bi.ply_set_vertex_x(bi.path_of(g, "_sim.ply"), 7, float("nan"))
    return "_sim.ply"


def deleted_sim_faces(g):
    bi.delete_lines(bi.path_of(g, "_sim.obj"), "f ", slice(100, 110))
    return "_sim.obj"


def deleted_box_vertex_lines(g):
    bi.delete_lines(bi.path_of(g, "_boxmesh.obj"), "v ", slice(-5, None))
    return "_boxmesh.obj"


def deleted_middle_vertex_lines(g):
    bi.delete_lines(bi.path_of(g, "_sim.obj"), "v ", slice(50, 53))
    return "_sim.obj"


def sim_faces_reordered(g):
    def fn(lines):
        idx = bi.line_indices(lines, "f ")
        lines[idx[0]], lines[idx[1]] = lines[idx[1]], lines[idx[0]]
        return lines

    bi.edit_lines(bi.path_of(g, "_sim.obj"), fn)
    return "_sim.obj"


def quad_face(g):
    def fn(lines):
        k = bi.line_indices(lines, "f ")[3]
        lines[k] = lines[k] + " 1/1"
        return lines

    bi.edit_lines(bi.path_of(g, "_boxmesh.obj"), fn)
    return "_boxmesh.obj"


def face_index_out_of_range(g):
    bi.replace_line(bi.path_of(g, "_boxmesh.obj"), "f ", 0, "f 1/1 2/2 999999/3")
    return "_boxmesh.obj"


def malformed_number(g):
    bi.replace_line(bi.path_of(g, "_boxmesh.obj"), "v ", 3, "v 1.0 2.0x 3.0")
    return "_boxmesh.obj"


def shuffled_segmentation(g):
    bi.shuffle_lines(bi.path_of(g, "_sim_segmentation.txt"), seed=0)
    return "_sim_segmentation.txt"


def segmentation_missing_line(g):
    bi.delete_lines(bi.path_of(g, "_sim_segmentation.txt"), "", slice(500, 501))
    return "_sim_segmentation.txt"


def segmentation_unknown_panel(g):
    bi.replace_line(bi.path_of(g, "_sim_segmentation.txt"), "left_ftorso", 0, "no_such_panel")
    return "_sim_segmentation.txt"


def segmentation_stitch_out_of_range(g):
    bi.replace_line(bi.path_of(g, "_sim_segmentation.txt"), "stitch_", 0, "stitch_999")
    return "_sim_segmentation.txt"


def segmentation_swapped_panels(g):
    """Two panel labels exchanged wholesale: counts still match, names do not."""
    def fn(lines):
        return ["TMP" if s == "left_ftorso" else s for s in lines]

    p = bi.path_of(g, "_sim_segmentation.txt")
    bi.edit_lines(p, fn)
    bi.edit_lines(p, lambda ls: ["left_ftorso" if s == "right_ftorso" else s for s in ls])
    bi.edit_lines(p, lambda ls: ["left_ftorso" if s == "TMP" else s for s in ls])
    # Swapping two names keeps every component single-named, so also merge: label one
    # left_btorso vertex as right_btorso -> that component has two names.
    def merge(lines):
        k = next(i for i, s in enumerate(lines) if s == "left_btorso")
        lines[k] = "right_btorso"
        return lines

    bi.edit_lines(p, merge)
    return "_sim_segmentation.txt"


def missing_segmentation(g):
    bi.path_of(g, "_sim_segmentation.txt").unlink()
    return "_sim_segmentation.txt"


def missing_box_mesh(g):
    bi.path_of(g, "_boxmesh.obj").unlink()
    bi.path_of(g, "_boxmesh.ply").unlink()
    return "_boxmesh.obj"


def vertex_label_out_of_range(g):
    p = bi.path_of(g, "_vertex_labels.yaml")
    p.write_text(p.read_text() + "bogus:\n- 0\n- 99999\n")
    return "_vertex_labels.yaml"


def garbage_ply_header(g):
    p = bi.path_of(g, "_boxmesh.ply")
    data = p.read_bytes()
    p.write_bytes(b"PXY garbage\x00\xff" + data[12:])
    return "_boxmesh.ply"


def ascii_ply(g):
    p = bi.path_of(g, "_sim.ply")
    p.write_bytes(p.read_bytes().replace(b"binary_little_endian", b"ascii", 1))
    return "_sim.ply"


def truncated_ply(g):
    p = bi.path_of(g, "_sim.ply")
    p.write_bytes(p.read_bytes()[:-100])
    return "_sim.ply"


def quad_in_ply(g):
    bi.ply_set_face_count(bi.path_of(g, "_boxmesh.ply"), 5, 4)
    return "_boxmesh.ply"


def perturbed_uv(g):
    """Move the texture coordinate of interior vertices of one panel: the affine fit breaks."""
    box = meshio.read_obj(bi.path_of(g, "_boxmesh.obj"))
    seg = labels.read_segmentation(bi.path_of(g, "_sim_segmentation.txt"))
    free = ~seg.is_stitch[box.uv_vertex]
    rows = np.flatnonzero(free)[[100, 200, 300]]

    def fn(lines):
        idx = bi.line_indices(lines, "vt ")
        for r in rows:
            u, v = (float(x) for x in lines[idx[r]].split()[1:3])
            lines[idx[r]] = f"vt {u + 0.01!r} {v!r}"
        return lines

    bi.edit_lines(bi.path_of(g, "_boxmesh.obj"), fn)
    return "_boxmesh.obj"


def shifted_translation_z(g):
    """The spec placement no longer matches the box mesh (out of plane by 1 cm)."""
    bi.edit_spec(g, lambda d: bi.first_panel(d)["translation"].__setitem__(2, bi.first_panel(d)["translation"][2] + 1))
    return "_boxmesh.obj"


def scaled_spec_panel(g):
    """Spec outline 3 % larger than the meshed panel: boundary and outline disagree."""
    def fn(d):
        p = bi.first_panel(d)
        p["vertices"] = [[1.03 * x, 1.03 * y] for x, y in p["vertices"]]
        for e in p["edges"]:  # relative controls scale with the edge; circle radii are in cm
            c = e.get("curvature")
            if isinstance(c, dict) and c.get("type") == "circle":
                c["params"][0] *= 1.03

    bi.edit_spec(g, fn)
    return "_boxmesh.obj"


def flipped_face(g):
    """One face wound the other way in both meshes: the flat mesh is folded."""
    def fn(lines):
        k = bi.line_indices(lines, "f ")[42]
        _, a, b, c = lines[k].split()
        lines[k] = f"f {b} {a} {c}"
        return lines

    bi.edit_lines(bi.path_of(g, "_boxmesh.obj"), fn)
    bi.edit_lines(bi.path_of(g, "_sim.obj"), fn)
    return "_boxmesh.obj"


CASES = [
    # (corruption, expected categories, prefer)
    (truncated_json, {"bad_json"}, "obj"),
    (nan_spec_vertex, {"non_finite", "schema_violation"}, "obj"),
    (unknown_curvature, {"unknown_curvature"}, "obj"),
    (open_edge_loop, {"open_edge_loop"}, "obj"),
    (stitch_unknown_panel, {"schema_violation"}, "obj"),
    (self_intersecting, {"self_intersecting_panel"}, "obj"),
    (missing_spec, {"missing_file"}, "obj"),
    (nan_in_sim_obj, {"non_finite"}, "obj"),
    (inf_in_box_vt, {"non_finite"}, "obj"),
    (nan_in_sim_ply, {"non_finite"}, "ply"),
    (deleted_sim_faces, {"vertex_count_mismatch"}, "obj"),
    (deleted_box_vertex_lines, {"vertex_count_mismatch", "mesh_parse_error"}, "obj"),
    (deleted_middle_vertex_lines, {"vertex_count_mismatch", "mesh_parse_error"}, "obj"),
    (sim_faces_reordered, {"vertex_count_mismatch"}, "obj"),
    (quad_face, {"mesh_parse_error"}, "obj"),
    (face_index_out_of_range, {"mesh_parse_error"}, "obj"),
    (malformed_number, {"mesh_parse_error"}, "obj"),
    (shuffled_segmentation, {"segmentation_mismatch"}, "obj"),
    (segmentation_missing_line, {"segmentation_mismatch"}, "obj"),
    (segmentation_unknown_panel, {"segmentation_mismatch"}, "obj"),
    (segmentation_stitch_out_of_range, {"segmentation_mismatch"}, "obj"),
    (segmentation_swapped_panels, {"segmentation_mismatch"}, "obj"),
    (missing_segmentation, {"missing_file"}, "obj"),
    (missing_box_mesh, {"missing_file"}, "obj"),
    (vertex_label_out_of_range, {"segmentation_mismatch"}, "obj"),
    (garbage_ply_header, {"mesh_parse_error"}, "ply"),
    (ascii_ply, {"mesh_parse_error"}, "ply"),
    (truncated_ply, {"mesh_parse_error"}, "ply"),
    (quad_in_ply, {"mesh_parse_error"}, "ply"),
    (perturbed_uv, {"uv_fit_failed"}, "obj"),
    (shifted_translation_z, {"uv_fit_failed"}, "obj"),
    (scaled_spec_panel, {"outline_mismatch"}, "obj"),
    (flipped_face, {"degenerate_mesh"}, "obj"),
]


@pytest.mark.parametrize("corrupt,categories,prefer", CASES, ids=[c[0].__name__ for c in CASES])
def test_broken_input(tmp_path, corrupt, categories, prefer):
    g = bi.copy_garment(tmp_path)
    suffix = corrupt(g)
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g, DEFAULT, prefer=prefer, check_labels=True)
    err = info.value
    assert err.category in categories, str(err)
    assert err.category in CATEGORIES
    assert err.file is not None and Path(err.file).name == f"{g.name}{suffix}", str(err)
    assert g.name in str(err)  # the message a person sees names the file
    rep = ingest.inspect_garment(g, DEFAULT, prefer=prefer)
    assert rep["status"] == "error" and rep["error"]["category"] == err.category and rep["panels"] == []
    json.dumps(rep)


def test_intact_copy_loads(tmp_path):
    """The corpus base itself is valid, so every failure above is caused by its one edit."""
    g = bi.copy_garment(tmp_path)
    for prefer in ("obj", "ply"):
        assert ingest.load_garment(g, DEFAULT, prefer=prefer).source_kind == "sim"


def test_tolerances_are_enforced(tmp_path):
    """The real garment fails once a tolerance is below its measured residual."""
    g = bi.copy_garment(tmp_path)
    garment = ingest.load_garment(g)
    haus = max(m.outline_hausdorff_cm for m in garment.meshes)
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g, DEFAULT.replace(outline_tol_cm=haus / 2))
    assert info.value.category == "outline_mismatch"
    # PLY positions are float32: the fit residual is ~1e-5 cm, so 1e-7 cm must fail.
    ply = ingest.load_garment(g, prefer="ply")
    assert max(m.uv_fit_residual_cm for m in ply.meshes) > 1e-7
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g, DEFAULT.replace(uv_fit_tol_cm=1e-7), prefer="ply")
    assert info.value.category == "uv_fit_failed"


def test_error_pickles_through_workers(tmp_path):
    import pickle

    g = bi.copy_garment(tmp_path)
    shuffled_segmentation(g)
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g)
    back = pickle.loads(pickle.dumps(info.value))
    assert (back.category, back.file, back.field) == (info.value.category, info.value.file, info.value.field)


def _keep_free_vertices(tmp_path, keep: int):
    """A copy of the real garment whose first panel keeps only its first ``keep`` non-seam vertices: the others
    are relabelled with a stitch label its seam vertices carry. Returns (folder, that panel's mesh before)."""
    g = bi.copy_garment(tmp_path)
    seg_path = bi.path_of(g, "_sim_segmentation.txt")
    seg = labels.read_segmentation(seg_path)
    m = ingest.load_garment(g).meshes[0]
    lab = seg.labels[int(seg.index[m.welded[m.seam][0]])]
    lines = seg_path.read_text().splitlines()
    for w in m.welded[~m.seam][keep:].tolist():
        lines[w] = lab
    seg_path.write_text("\n".join(lines) + "\n")
    return g, m


def test_panel_without_free_vertices_fails_the_fit_not_the_naming(tmp_path):
    """All vertices of one panel relabelled as seam: the panel is still named (through its
    stitches), and then fails the uv fit because no vertex gives exact local coordinates."""
    g, m = _keep_free_vertices(tmp_path, 0)
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g)
    assert info.value.category == "uv_fit_failed" and info.value.field == m.name


def _ply_set_position(path, rows, xyz):
    import struct

    head, _, rec, _ = bi.ply_layout(path)
    for r in rows:
        bi.poke_ply(path, head + int(r) * rec, struct.pack("<fff", *xyz))


def test_draped_ply_is_welded_like_its_box_mesh(tmp_path):
    """Two distinct vertices that the drape put at the same float32 point stay distinct."""
    g = bi.copy_garment(tmp_path)
    sim_path = bi.path_of(g, "_sim.ply")
    sim = meshio.read_ply(sim_path)
    a, b = 100, 900
    target = sim.split_positions[np.flatnonzero(sim.uv_vertex == b)[0]]
    _ply_set_position(sim_path, np.flatnonzero(sim.uv_vertex == a), target)
    assert meshio.read_ply(sim_path).n_vertices == sim.n_vertices - 1  # position welding merges them
    garment = ingest.load_garment(g, prefer="ply")  # ... the box-mesh welding does not
    for m in garment.meshes:
        assert np.array_equal(m.xyz[m.welded == a], np.broadcast_to(target, m.xyz[m.welded == a].shape))


def test_draped_ply_seam_copies_must_agree(tmp_path):
    g = bi.copy_garment(tmp_path)
    sim_path = bi.path_of(g, "_sim.ply")
    sim = meshio.read_ply(sim_path)
    seam_vertex = int(np.flatnonzero(np.bincount(sim.uv_vertex[sim.uv_vertex >= 0]) > 1)[0])
    row = np.flatnonzero(sim.uv_vertex == seam_vertex)[0]
    _ply_set_position(sim_path, [row], sim.split_positions[row] + np.float32(1.0))
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g, prefer="ply")
    assert info.value.category == "vertex_count_mismatch" and Path(info.value.file) == sim_path


def test_panel_with_two_free_vertices_fits_by_scale_and_shift(tmp_path):
    """A panel sewn on all sides but a line (GarmentCode's box mesh of rand_2CCHI27600 has one) leaves its
    non-seam vertices collinear: the affine uv fit is singular, the texture atlas's uniform scale +
    translation is not. Two free vertices left of one real panel give the same local coordinates as all
    of them; one left is a categorised error."""
    g, m = _keep_free_vertices(tmp_path / "two", 2)
    two = ingest.load_garment(g).meshes[0]
    assert two.name == m.name and int((~two.seam).sum()) == 2
    np.testing.assert_allclose(two.local, m.local, atol=1e-4)
    g, m = _keep_free_vertices(tmp_path / "one", 1)
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(g)
    assert info.value.category == "uv_fit_failed" and info.value.field == m.name
