"""The second hostile-input corpus (issue 16, session 5): kinds not in tests/hostile_inputs.py.

Same contract as there: each case is ``(make, category, file suffix, field, prefer)``;
``make(tmp_path)`` copies a real fixture (tests/broken_inputs.py), applies one hostile edit and
returns the garment folder, whose loading must fail with ``category`` naming
``<folder name><suffix>`` and a field starting with ``field`` (None: not asserted).
``BUILDS_OK`` are kinds that must build ``ok`` with the good garment's particles (odd but valid
input, or a file only the caption reads), each with the reason. Nothing here is committed as data.
"""
from __future__ import annotations

import json
import os
import struct
from pathlib import Path

import numpy as np

import broken_inputs as bi
import hostile_inputs as hi

SPEC = hi.SPEC
SHIRT = hi.SHIRT
_P = "$.pattern.panels.right_btorso"  # the shirt's first panel (panel_order)
_L = "$.pattern.panels.left_ftorso"


def _sim(tmp_path: Path) -> Path:
    return hi._sim(tmp_path)


def _spec_edit(name, fn, base=SHIRT, kind="sim"):
    def make(tmp_path):
        g = bi.copy_garment(tmp_path, base, kind)
        bi.edit_spec(g, fn)
        return g
    make.__name__ = name
    make.base = (base, kind, ())
    return make


def _spec_text(name, fn):
    """make: the shirt with its spec text (indented JSON) rewritten by ``fn(text) -> str | bytes``."""
    def make(tmp_path):
        g = _sim(tmp_path)
        p = bi.path_of(g, SPEC)
        out = fn(json.dumps(json.loads(p.read_text()), indent=1))
        p.write_bytes(out if isinstance(out, bytes) else out.encode())
        return g
    make.__name__ = name
    make.base = (SHIRT, "sim", ())
    return make


def _lp(d):
    return d["pattern"]["panels"]["left_ftorso"]


def _rp(d):
    return bi.first_panel(d)


# ----------------------------------------------------------------------------- spec: types
def _rename_panel(d, old, new):
    pat = d["pattern"]
    pat["panels"] = {(new if k == old else k): v for k, v in pat["panels"].items()}
    if "panel_order" in pat:
        pat["panel_order"] = [new if k == old else k for k in pat["panel_order"]]
    for st in pat["stitches"]:
        for side in st:
            if side["panel"] == old:
                side["panel"] = new


def _rename_first(d, new):
    _rename_panel(d, (d["pattern"].get("panel_order") or sorted(d["pattern"]["panels"]))[0], new)


def _negative_zeros(d):
    """Every 0.0 of the shirt's vertices, translations and rotations written as -0.0: the same numbers."""
    for p in d["pattern"]["panels"].values():
        for key in ("translation", "rotation"):
            p[key] = [-0.0 if x == 0 else x for x in p[key]]
        p["vertices"] = [[-0.0 if x == 0 else x for x in v] for v in p["vertices"]]


def _circle_edge(d):
    """(panel, edge) of the spec-only fixture's first circle arc."""
    for p in d["pattern"]["panels"].values():
        for e in p["edges"]:
            c = e.get("curvature")
            if isinstance(c, dict) and c.get("type") == "circle":
                return p, e
    raise AssertionError("no circle arc")


SPEC_EDITS = [
    # (name, edit, category, field prefix)
    ("vertex_bool", lambda d: _rp(d)["vertices"].__setitem__(1, [True, 0.0]), "schema_violation", f"{_P}.vertices[1]"),
    ("vertex_null", lambda d: _rp(d)["vertices"].__setitem__(1, [None, None]), "schema_violation", f"{_P}.vertices[1]"),
    ("vertices_nested_arrays", lambda d: _rp(d)["vertices"].__setitem__(1, [[1.0, 2.0], [3.0, 4.0]]),
     "schema_violation", f"{_P}.vertices[1]"),
    ("vertex_empty", lambda d: _rp(d)["vertices"].__setitem__(1, []), "schema_violation", f"{_P}.vertices[1]"),
    ("vertex_number_strings", lambda d: _rp(d)["vertices"].__setitem__(1, ["23.3", "0"]), "schema_violation",
     f"{_P}.vertices[1]"),
    ("endpoints_strings", lambda d: _rp(d)["edges"][0].__setitem__("endpoints", ["0", "1"]), "schema_violation",
     f"{_P}.edges[0].endpoints"),
    ("endpoints_float", lambda d: _rp(d)["edges"][0].__setitem__("endpoints", [0.5, 1]), "schema_violation",
     f"{_P}.edges[0].endpoints"),
    ("endpoints_bool", lambda d: _rp(d)["edges"][0].__setitem__("endpoints", [False, True]), "schema_violation",
     f"{_P}.edges[0].endpoints"),
    ("endpoints_three", lambda d: _rp(d)["edges"][0].__setitem__("endpoints", [0, 1, 2]), "schema_violation",
     f"{_P}.edges[0].endpoints"),
    ("edge_identical_endpoints", lambda d: _rp(d)["edges"].insert(1, {"endpoints": [1, 1]}), None, None),
    ("edge_empty_object", lambda d: _rp(d)["edges"].__setitem__(0, {}), "schema_violation", f"{_P}.edges[0]"),
    ("edges_arrays_of_arrays", lambda d: _rp(d).__setitem__("edges", [[0, 1], [1, 2]]), "schema_violation",
     f"{_P}.edges[0]"),
    ("panel_empty_object", lambda d: d["pattern"]["panels"].__setitem__("right_btorso", {}), "schema_violation",
     _P),
    ("panel_null", lambda d: d["pattern"]["panels"].__setitem__("right_btorso", None), "schema_violation", _P),
    ("translation_bools", lambda d: _rp(d).__setitem__("translation", [True, False, True]), "schema_violation",
     f"{_P}.translation"),
    ("rotation_nested_null", lambda d: _rp(d).__setitem__("rotation", [None, [None], {}]), "schema_violation",
     f"{_P}.rotation"),
    ("rotation_huge", lambda d: _rp(d).__setitem__("rotation", [1e300, 0.0, 0.0]), "number_out_of_range",
     f"{_P}.rotation[0]"),
    ("negative_zero_everywhere", lambda d: _negative_zeros(d), None, None),
    ("units_bool", lambda d: d["properties"].__setitem__("units_in_meter", True), "schema_violation",
     "$.properties.units_in_meter"),
    ("units_huge_int", lambda d: d["properties"].__setitem__("units_in_meter", 10**30), None,
     "$.properties.units_in_meter"),
    ("units_empty_object", lambda d: d["properties"].__setitem__("units_in_meter", {}), "schema_violation",
     "$.properties.units_in_meter"),
    ("curvature_string", lambda d: _lp(d)["edges"][2].__setitem__("curvature", "cubic"), None,
     f"{_L}.edges[2].curvature"),
    ("curvature_nan_strings", lambda d: _lp(d)["edges"][2]["curvature"].__setitem__("params",
                                                                                    [["NaN", "NaN"], ["NaN", "0"]]),
     None, f"{_L}.edges[2].curvature"),
    ("curvature_params_null", lambda d: _lp(d)["edges"][2]["curvature"].__setitem__("params", None), None,
     f"{_L}.edges[2].curvature"),
    ("curvature_params_empty", lambda d: _lp(d)["edges"][2]["curvature"].__setitem__("params", []), None,
     f"{_L}.edges[2].curvature"),
    ("curvature_type_null", lambda d: _lp(d)["edges"][2]["curvature"].__setitem__("type", None), None,
     f"{_L}.edges[2].curvature"),
    ("curvature_control_inf", lambda d: _lp(d)["edges"][2]["curvature"].__setitem__("params",
                                                                                     [[0.2, float("inf")], [0.5, 0.2]]),
     "non_finite", f"{_L}.edges[2].curvature"),
    ("panel_order_missing_panel", lambda d: d["pattern"]["panel_order"].__setitem__(0, "no_such_panel"), None,
     "$.pattern.panel_order"),
    ("panel_order_duplicate", lambda d: d["pattern"]["panel_order"].__setitem__(1, "right_btorso"), None,
     "$.pattern.panel_order"),
    ("panel_order_short", lambda d: d["pattern"]["panel_order"].pop(), None, "$.pattern.panel_order"),
    ("panel_order_string", lambda d: d["pattern"].__setitem__("panel_order", "right_btorso"), None,
     "$.pattern.panel_order"),
    ("panel_order_numbers", lambda d: d["pattern"].__setitem__("panel_order", [0, 1, 2, 3]), None,
     "$.pattern.panel_order"),
    ("stitch_negative_edge", lambda d: d["pattern"]["stitches"][0][0].__setitem__("edge", -1), None,
     "$.pattern.stitches[0][0]"),
    ("stitch_float_edge", lambda d: d["pattern"]["stitches"][0][0].__setitem__("edge", 1.5), None,
     "$.pattern.stitches[0][0]"),
    ("stitch_bool_edge", lambda d: d["pattern"]["stitches"][0][0].__setitem__("edge", True), None,
     "$.pattern.stitches[0][0]"),
    ("stitch_string_edge", lambda d: d["pattern"]["stitches"][0][0].__setitem__("edge", "3"), None,
     "$.pattern.stitches[0][0]"),
    ("stitch_null_panel", lambda d: d["pattern"]["stitches"][0][0].__setitem__("panel", None), None,
     "$.pattern.stitches[0][0]"),
    ("stitch_side_array", lambda d: d["pattern"]["stitches"].__setitem__(0, [[0, 1], [2, 3]]), None,
     "$.pattern.stitches[0]"),
    ("stitch_three_sides", lambda d: d["pattern"]["stitches"][0].append(dict(d["pattern"]["stitches"][1][0])),
     None, "$.pattern.stitches[0]"),
    ("edge_in_two_stitches", lambda d: d["pattern"]["stitches"].append(
        [dict(d["pattern"]["stitches"][0][0]), dict(d["pattern"]["stitches"][1][1])]), None, "$.pattern.stitches"),
    ("properties_nulls", lambda d: d["properties"].update(curvature_coords=None, normalized_edge_loops=None), None,
     "$.properties"),
    ("curvature_coords_absolute", lambda d: d["properties"].__setitem__("curvature_coords", "absolute"), None,
     _P),
    ("edge_label_100k", lambda d: _lp(d)["edges"][0].__setitem__("label", "x" * 100_000), None, None),
    ("edges_million", lambda d: _rp(d).__setitem__("edges", [{"endpoints": [k % 6, (k + 1) % 6]}
                                                             for k in range(1_000_000)]), "too_large", _P),
    ("vertices_million", lambda d: _rp(d)["vertices"].extend([[1.0, 1.0]] * 1_000_000), None, _P),
    ("disconnected_duplicate_panel", lambda d: d["pattern"]["panels"].__setitem__(
        "right_btorso_dup", json.loads(json.dumps(_rp(d)))), None, None),
]

def _many_panels(d, side_cm, n=150):
    """``n`` extra unstitched square panels of side ``side_cm`` (within max_panels)."""
    pat = d["pattern"]
    for k in range(n):
        pat["panels"][f"extra{k:03d}"] = {
            "vertices": [[0, 0], [side_cm, 0], [side_cm, side_cm], [0, side_cm]],
            "edges": [{"endpoints": [i, (i + 1) % 4]} for i in range(4)],
            "translation": [k * side_cm, 0, 30], "rotation": [0, 0, 0]}
    pat.pop("panel_order", None)


def _set(path, value):
    """An edit setting ``d[k0][k1]...`` (``path`` keys; "FIRST" is the shirt's first panel) to ``value``."""
    def fn(d):
        x = d
        for k in path[:-1]:
            x = _rp(d) if k == "FIRST" else x[k]
        x[path[-1]] = value
    return fn


def _wild_cubics(d):
    for e in _lp(d)["edges"]:
        e["curvature"] = {"type": "cubic", "params": [[0.3, 300.0], [0.7, -300.0]]}


SPEC_EDITS += [
    ("stitches_million", lambda d: d["pattern"]["stitches"].extend([d["pattern"]["stitches"][0]] * 1_000_000),
     "too_large", "$.pattern.stitches"),
    ("wild_cubic_controls", _wild_cubics, "too_large", _L),
    # the input's own text quoted in its message: clipped (errors.MAX_TEXT), the file still named
    ("units_10mb_string", _set(["properties", "units_in_meter"], "x" * 10_000_000), "schema_violation",
     "$.properties.units_in_meter"),
    ("panel_order_100k_unknown", _set(["pattern", "panel_order"], [f"p{k}" for k in range(100_000)]),
     "schema_violation", "$.pattern.panel_order"),
    ("vertices_10mb_string", _set(["FIRST", "vertices"], "v" * 10_000_000), "schema_violation", f"{_P}.vertices"),
    ("stitch_panel_10mb_name", lambda d: d["pattern"]["stitches"][0][0].__setitem__("panel", "q" * 10_000_000),
     "schema_violation", "$.pattern.stitches[0][0].panel"),
]

_SPEC_ONLY_EDITS = [
    ("panels_150_of_1_5mm", lambda d: _many_panels(d, 0.15), "degenerate_panel", "$.pattern.panels.extra000"),
    ("panel_name_unicode_nul_slash", lambda d: _rename_first(d, "../p\u0000/\u00e9\u202e\U0001f600"), None, None),
    ("panel_name_lone_surrogate", lambda d: _rename_first(d, "p\ud800q"), None, None),
    ("panel_name_empty", lambda d: _rename_first(d, ""), None, None),
    ("panel_name_100k", lambda d: _rename_first(d, "p" * 100_000), None, None),
    ("stitch_label_lone_surrogate", lambda d: d["pattern"]["stitches"][0].append("\udfff"), None, None),
    ("duplicate_panel_same_place", lambda d: d["pattern"]["panels"].__setitem__(
        "zz_dup", json.loads(json.dumps(bi.first_panel(d)))), None, None),
    ("circle_radius_below_half_chord", lambda d: _circle_edge(d)[1]["curvature"]["params"].__setitem__(0, 1e-3),
     None, None),
    ("circle_params_short", lambda d: _circle_edge(d)[1]["curvature"].__setitem__("params", [10.0]), None, None),
    ("circle_radius_nan_string", lambda d: _circle_edge(d)[1]["curvature"]["params"].__setitem__(0, "NaN"), None,
     None),
]


# ----------------------------------------------------------------------------- spec: text and encodings
def _deep_objects(text):
    depth = 100_000
    return text.replace('"units_in_meter": 100', '"units_in_meter": 100, "junk": ' + '{"a":' * depth + "1"
                        + "}" * depth, 1)


SPEC_TEXTS = [
    ("spec_1e400_literal", lambda t: t.replace('"units_in_meter": 100', '"units_in_meter": 1e400', 1), None,
     "$.properties.units_in_meter"),
    ("spec_minus_1e400_vertex", lambda t: t.replace("23.363873616522287", "-1e400", 1), None, None),
    ("spec_nested_objects_bomb", _deep_objects, "nesting_too_deep", None),
    ("spec_utf32", lambda t: t.encode("utf-32"), None, None),
    ("spec_utf16_no_bom", lambda t: t.encode("utf-16-le"), None, None),
    ("spec_latin1_name", lambda t: t.replace('"label": "body"', '"label": "b\u00e9b\u00e9"', 1).encode("latin-1"),
     "bad_json", None),
    ("spec_nul_bytes", lambda t: t.replace('"pattern"', '\x00"pattern"', 1), "bad_json", None),
    ("spec_crlf", lambda t: t.replace("\n", "\r\n"), None, None),
    ("spec_trailing_garbage", lambda t: t + "\n}{]", "bad_json", None),
    ("spec_two_documents", lambda t: t + "\n" + t, "bad_json", None),
    ("spec_top_null", lambda t: "null", "schema_violation", "$"),
    ("spec_top_string", lambda t: '"pattern"', "schema_violation", "$"),
    ("spec_top_number", lambda t: "1e400", None, "$"),
    ("spec_empty_object", lambda t: "{}", "schema_violation", "$"),
    ("spec_infinity_literals", lambda t: t.replace('"units_in_meter": 100', '"units_in_meter": Infinity', 1),
     None, "$.properties.units_in_meter"),
    ("spec_lone_surrogate", lambda t: t.replace('"label": "body"', '"label": "\\ud800"', 1), None, None),
    ("spec_duplicate_panel_names", lambda t: t.replace('"right_ftorso": {', '"right_btorso": {', 1),
     "duplicate_key", "$.pattern.panels.right_btorso"),
]


# ----------------------------------------------------------------------------- segmentation, labels, YAML
SEG = "_sim_segmentation.txt"
FILE_EDITS = [
    # (name, suffix, bytes edit, category, field, drop)
    ("seg_extra_lines", SEG, lambda b: b + b"stitch_0\n" * 50, "segmentation_mismatch", None, ()),
    ("seg_crlf", SEG, lambda b: b.replace(b"\n", b"\r\n"), None, None, ()),
    ("seg_trailing_whitespace", SEG, lambda b: b.replace(b"left_ftorso\n", b"left_ftorso \t\n"), None, None, ()),
    ("seg_binary_junk_line", SEG, lambda b: b.replace(b"\n", b"\n\xff\xfe\x00\x81\n", 1), None, None, ()),
    ("seg_nul_line", SEG, lambda b: b.replace(b"stitch_0\n", b"\x00\x00\x00\n", 1), None, None, ()),
    ("seg_blank_lines", SEG, lambda b: b.replace(b"\n", b"\n\n", 3), None, None, ()),
    ("seg_bom", SEG, lambda b: b"\xef\xbb\xbf" + b, None, None, ()),
    ("seg_path_names", SEG, lambda b: b.replace(b"left_ftorso", b"../../etc/passwd", 1), "segmentation_mismatch",
     None, ()),
    ("seg_no_final_newline_plus_one", SEG, lambda b: b.rstrip(b"\n") + b"\nleft_ftorso", None, None, ()),
    ("seg_million_lines", SEG, lambda b: b + b"s\n" * 1_000_000, None, None, ()),
    ("labels_yaml_bomb", "_vertex_labels.yaml",
     lambda b: b"a: &a [0,0,0,0,0,0,0,0,0,0]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\nc: &c [*b,*b,*b,*b,*b,*b,*b,"
               b"*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\ne: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d,*d]\nf: &f [*e,"
               b"*e,*e,*e,*e,*e,*e,*e,*e,*e]\ng: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f,*f]\nh: &h [*g,*g,*g,*g,*g,*g,*g,*g,"
               b"*g,*g]\ni: [*h,*h,*h,*h,*h,*h,*h,*h,*h,*h]\n", None, None, ()),
    ("labels_python_tag", "_vertex_labels.yaml",
     lambda b: b"x: !!python/object/apply:os.system ['touch /tmp/gp_pwned_labels']\n", None, None, ()),
    ("labels_strings", "_vertex_labels.yaml", lambda b: b"collar: [a, b, c]\n", None, None, ()),
    ("labels_negative", "_vertex_labels.yaml", lambda b: b + b"neg:\n- -5\n", None, None, ()),
    ("labels_huge_int", "_vertex_labels.yaml", lambda b: b + b"big:\n- 100000000000000000000000000\n", None, None,
     ()),
    ("design_yaml_bomb", "_design_params.yaml",
     lambda b: b"design:\n  a: &a [x,x,x,x,x,x,x,x,x,x]\n  b: &b [*a,*a,*a,*a,*a,*a,*a,*a,*a,*a]\n  c: &c [*b,*b,*b,"
               b"*b,*b,*b,*b,*b,*b,*b]\n  d: &d [*c,*c,*c,*c,*c,*c,*c,*c,*c,*c]\n  e: &e [*d,*d,*d,*d,*d,*d,*d,*d,*d,"
               b"*d]\n  f: &f [*e,*e,*e,*e,*e,*e,*e,*e,*e,*e]\n  g: &g [*f,*f,*f,*f,*f,*f,*f,*f,*f,*f]\n  h: &h [*g,*g,"
               b"*g,*g,*g,*g,*g,*g,*g,*g]\n  i: {v: [*h,*h,*h,*h,*h,*h,*h,*h,*h,*h], range: [*h, *h]}\n", None, None,
     ()),
    ("design_python_tag", "_design_params.yaml",
     lambda b: b"design: !!python/object/apply:os.system ['touch /tmp/gp_pwned_design']\n", None, None, ()),
    ("design_crlf", "_design_params.yaml", lambda b: b.replace(b"\n", b"\r\n"), None, None, ()),
    ("design_latin1", "_design_params.yaml", lambda b: b.replace(b"Shirt", b"Sh\xe9rt", 1), None, None, ()),
    ("design_deep_nesting", "_design_params.yaml", lambda b: b"design: " + b"[" * 50_000 + b"]" * 50_000 + b"\n",
     None, None, ()),
    ("design_v_types", "_design_params.yaml",
     lambda b: b"design:\n  meta:\n    upper: {v: [1, {a: null}], range: 7}\n    bottom: {v: .nan}\n  x: 12\n", None,
     None, ()),
    ("sim_props_python_tag", "/sim_props.yaml", lambda b: b"sim: !!python/object/apply:os.system ['true']\n",
     None, None, ()),
    # PLY headers that lie
    ("ply_vertex_count_larger", "_sim.ply", lambda b: b.replace(b"element vertex 1774", b"element vertex 1775", 1),
     "mesh_parse_error", None, ()),
    ("ply_vertex_count_smaller", "_sim.ply", lambda b: b.replace(b"element vertex 1774", b"element vertex 1773", 1),
     "mesh_parse_error", None, ()),
    ("ply_vertex_count_huge", "_sim.ply",
     lambda b: b.replace(b"element vertex 1774", b"element vertex 99999999999999999999", 1), "mesh_parse_error",
     None, ()),
    ("ply_vertex_count_negative", "_sim.ply", lambda b: b.replace(b"element vertex 1774", b"element vertex -1", 1),
     "mesh_parse_error", None, ()),
    ("ply_face_count_larger", "_sim.ply", lambda b: b.replace(b"element face 3152", b"element face 3153", 1),
     "mesh_parse_error", None, ()),
    ("ply_face_count_huge", "_sim.ply", lambda b: b.replace(b"element face 3152", b"element face 4294967296", 1),
     "mesh_parse_error", None, ()),
    ("ply_face_count_zero", "_sim.ply", lambda b: b.replace(b"element face 3152", b"element face 0", 1),
     "mesh_parse_error", None, ()),
    ("ply_big_endian", "_sim.ply", lambda b: b.replace(b"binary_little_endian", b"binary_big_endian", 1),
     "mesh_parse_error", None, ()),
    ("ply_list_count_uint32", "_sim.ply",
     lambda b: b.replace(b"property list uchar int vertex_indices", b"property list uint int vertex_indices", 1),
     "mesh_parse_error", None, ()),
    ("ply_list_index_uint64", "_sim.ply",
     lambda b: b.replace(b"property list uchar int vertex_indices", b"property list uchar uint64 vertex_indices", 1),
     "mesh_parse_error", None, ()),
    ("ply_property_double_x", "_sim.ply", lambda b: b.replace(b"property float x", b"property double x", 1),
     "mesh_parse_error", None, ()),
    ("ply_extra_property", "_sim.ply",
     lambda b: b.replace(b"property double t\n", b"property double t\nproperty uchar red\n", 1), "mesh_parse_error",
     None, ()),
    ("ply_no_end_header", "_sim.ply", lambda b: b.replace(b"end_header\n", b"end_hexder\n", 1), "mesh_parse_error",
     None, ()),
    ("ply_crlf_header", "_sim.ply", lambda b: b[:b.index(b"end_header\n") + 11].replace(b"\n", b"\r\n")
     + b[b.index(b"end_header\n") + 11:], None, None, ()),
    ("ply_huge_comment", "_sim.ply", lambda b: b.replace(b"comment ", b"comment " + b"c" * (8 << 20), 1), None, None,
     ()),
    ("ply_trailing_junk", "_sim.ply", lambda b: b + bytes(range(256)) * 16, "mesh_parse_error", None, ()),
    ("ply_no_faces_element", "_sim.ply", lambda b: b.replace(b"element face 3152\nproperty list uchar int "
                                                             b"vertex_indices\n", b"", 1), "mesh_parse_error", None,
     ()),
    ("ply_ascii_body", "_sim.ply", None, None, None, ()),  # filled below: a real ASCII PLY of the same mesh
    # OBJ (the build reads the PLY when both exist: these garments have no PLY)
    ("obj_negative_indices", "_sim.obj", None, None, None, ("_sim.ply",)),
    ("obj_ngon", "_sim.obj", None, "mesh_parse_error", None, ("_sim.ply",)),
    ("obj_missing_vt", "_sim.obj", None, None, None, ("_sim.ply",)),
    ("obj_crlf", "_sim.obj", lambda b: b.replace(b"\n", b"\r\n"), None, None, ("_sim.ply",)),
    ("obj_huge_coordinates", "_sim.obj", None, None, None, ("_sim.ply",)),
    ("obj_index_zero", "_sim.obj", None, "mesh_parse_error", None, ("_sim.ply",)),
    ("obj_index_overflow", "_sim.obj", None, "mesh_parse_error", None, ("_sim.ply",)),
    ("box_obj_vt_only", "_boxmesh.obj", None, None, None, ("_boxmesh.ply",)),
]


def _ply_ascii(b: bytes) -> bytes:
    """The same PLY written as ASCII (valid PLY; we read binary little-endian only)."""
    import numpy as np

    end = b.index(b"end_header\n") + 11
    head = b[:end].decode()
    nv = int(head.split("element vertex ")[1].split()[0])
    nf = int(head.split("element face ")[1].split()[0])
    vert = np.frombuffer(b, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("s", "<f8"), ("t", "<f8")], count=nv,
                         offset=end)
    face = np.frombuffer(b, dtype=[("n", "u1"), ("i", "<i4", 3)], count=nf, offset=end + vert.nbytes)
    lines = [" ".join(repr(float(v[k])) for k in "xyzst") for v in vert]
    lines += ["3 " + " ".join(str(int(i)) for i in f["i"]) for f in face]
    return head.replace("binary_little_endian", "ascii").encode() + ("\n".join(lines) + "\n").encode()


def _obj_faces(b: bytes, fn) -> bytes:
    lines = b.decode().split("\n")
    idx = bi.line_indices(lines, "f ")
    for k in idx:
        lines[k] = fn(lines[k], k == idx[0])
    return "\n".join(lines).encode()


def _obj_negative(b: bytes) -> bytes:
    """Every face corner as a negative (relative) index: valid OBJ, meaning the same mesh."""
    lines = b.decode().split("\n")
    nv = nt = 0
    out = []
    for s in lines:
        if s.startswith("v "):
            nv += 1
        elif s.startswith("vt "):
            nt += 1
        elif s.startswith("f "):
            corners = []
            for c in s.split()[1:]:
                v, t = c.split("/")[:2]
                corners.append(f"{int(v) - nv - 1}/{int(t) - nt - 1}")
            s = "f " + " ".join(corners)
        out.append(s)
    return "\n".join(out).encode()


def _first_face(new):
    return lambda b: _obj_faces(b, lambda s, first: new(s) if first else s)


_BYTES = {
    "ply_ascii_body": _ply_ascii,
    "obj_negative_indices": _obj_negative,
    "obj_ngon": _first_face(lambda s: s + " " + s.split()[1] + " " + s.split()[2]),
    "obj_missing_vt": lambda b: _obj_faces(b, lambda s, first: "f " + " ".join(c.split("/")[0] for c in s.split()[1:])),
    "obj_huge_coordinates": lambda b: b.replace(b"\nv ", b"\nv 1e30 1e30 1e30\nv_gone ", 1).replace(b"\nv_gone ", b"\n# ", 1),
    "obj_index_zero": _first_face(lambda s: "f 0/0 " + " ".join(s.split()[2:])),
    "obj_index_overflow": _first_face(lambda s: "f 99999999999999999999999/1 " + " ".join(s.split()[2:])),
    "box_obj_vt_only": lambda b: b"\n".join(x for x in b.split(b"\n") if not x.startswith(b"f ")),
}
FILE_EDITS = [(n, s, fn if fn is not None else _BYTES[n], c, f, d) for n, s, fn, c, f, d in FILE_EDITS]


def _file_edit(name, suffix, fn, drop):
    def make(tmp_path):
        g = bi.copy_garment(tmp_path, drop=drop)
        p = g / suffix[1:] if suffix.startswith("/") else bi.path_of(g, suffix)
        p.write_bytes(fn(p.read_bytes()))
        return g
    make.__name__ = name
    make.base = (SHIRT, "sim", tuple(drop))
    return make


# ----------------------------------------------------------------------------- meshes: geometry
def _ply_positions(name, fn):
    """make: the shirt's draped PLY with its (n, 3) float32 positions replaced by ``fn(xyz)``."""
    def make(tmp_path):
        g = _sim(tmp_path)
        p = bi.path_of(g, "_sim.ply")
        head, nv, rec, _ = bi.ply_layout(p)
        data = bytearray(p.read_bytes())
        dt = np.dtype([("xyz", "<f4", 3), ("st", "<f8", 2)])
        vert = np.frombuffer(bytes(data[head:head + nv * rec]), dtype=dt).copy()
        vert["xyz"] = fn(vert["xyz"])
        data[head:head + nv * rec] = vert.tobytes()
        p.write_bytes(bytes(data))
        return g
    make.__name__ = name
    return make


def _zero_area_faces(name, suffixes):
    """make: every face of the PLY meshes ``suffixes`` the triangle (0, 1, 1): zero area everywhere."""
    def make(tmp_path):
        g = _sim(tmp_path)
        for suffix in suffixes:
            p = bi.path_of(g, suffix)
            head, nv, rec, nf = bi.ply_layout(p)
            data = bytearray(p.read_bytes())
            face = np.frombuffer(bytes(data[head + nv * rec:]), dtype=[("n", "u1"), ("i", "<i4", 3)], count=nf).copy()
            face["i"] = [0, 1, 1]
            data[head + nv * rec:head + nv * rec + face.nbytes] = face.tobytes()
            p.write_bytes(bytes(data))
        return g
    make.__name__ = name
    return make


def _ply_face_index(name, value):
    def make(tmp_path):
        g = _sim(tmp_path)
        p = bi.path_of(g, "_sim.ply")
        head, nv, rec, _ = bi.ply_layout(p)
        bi.poke_ply(p, head + nv * rec + 5 * 13 + 1, struct.pack("<i", value))
        return g
    make.__name__ = name
    return make


GEOMETRY = [
    (_ply_positions("sim_ply_inf_vertex", lambda x: (x.__setitem__((3, 1), float("inf")), x)[1]), "non_finite",
     "_sim.ply", None, "ply"),
    (_ply_positions("sim_ply_gigantic", lambda x: x * 1e30), None, "_sim.ply", None, "ply"),
    (_ply_positions("sim_ply_all_one_point", lambda x: x * 0), None, "_sim.ply", None, "ply"),
    (_ply_positions("sim_ply_float32_max", lambda x: (x.__setitem__((3, 1), 3.4e38), x)[1]), None, "_sim.ply",
     None, "ply"),
    (_zero_area_faces("box_ply_zero_area_faces", ("_boxmesh.ply",)), None, "_sim.ply", None, "ply"),
    (_zero_area_faces("box_and_sim_ply_zero_area_faces", ("_boxmesh.ply", "_sim.ply")), None, "_boxmesh.ply", None,
     "ply"),
    (_ply_face_index("sim_ply_face_index_negative", -7), "mesh_parse_error", "_sim.ply", None, "ply"),
    (_ply_face_index("sim_ply_face_index_out_of_range", 10**9), "mesh_parse_error", "_sim.ply", None, "ply"),
]


def _ply_uv(name, suffix, row, value):
    """make: the shirt with texture coordinate s of PLY row ``row`` of ``<name><suffix>`` set to ``value``."""
    def make(tmp_path):
        g = _sim(tmp_path)
        p = bi.path_of(g, suffix)
        head, _, rec, _ = bi.ply_layout(p)
        bi.poke_ply(p, head + row * rec + 12, struct.pack("<d", value))
        return g
    make.__name__ = name
    return make


def meshes_of_another_garment(tmp_path):
    """The shirt's spec with the meshes and segmentation of another real garment under its names."""
    import shutil

    g = _sim(tmp_path)
    other = "rand_3WVTIV1QFO"
    for sfx in ("_boxmesh.ply", "_sim.ply", SEG, "_boxmesh.obj", "_sim.obj"):
        shutil.copyfile(bi.DATA / "sim" / other / f"{other}{sfx}", bi.path_of(g, sfx))
    return g


def box_and_sim_swapped(tmp_path):
    """The box mesh and the draped mesh under each other's names (same topology, other geometry)."""
    g = _sim(tmp_path)
    a, b = bi.path_of(g, "_boxmesh.ply"), bi.path_of(g, "_sim.ply")
    tmp = a.with_name("swap.tmp")
    a.rename(tmp)
    b.rename(a)
    tmp.rename(b)
    return g


GEOMETRY += [
    (_ply_uv("box_ply_uv_nan", "_boxmesh.ply", 5, float("nan")), None, "_boxmesh.ply", None, "ply"),
    (_ply_uv("box_ply_uv_huge", "_boxmesh.ply", 5, 1e300), None, "_boxmesh.ply", None, "ply"),
    (_ply_uv("sim_ply_uv_inf", "_sim.ply", 5, float("inf")), None, "_sim.ply", None, "ply"),
    (meshes_of_another_garment, None, SEG, None, "ply"),
    (box_and_sim_swapped, None, "_boxmesh.ply", None, "ply"),
]


# ----------------------------------------------------------------------------- files that are not files
def _sparse(suffix, size=10 << 30):
    def make(tmp_path):
        g = _sim(tmp_path)
        p = g / suffix[1:] if suffix.startswith("/") else bi.path_of(g, suffix)
        with open(p, "r+b") as f:
            f.truncate(size)
        return g
    make.__name__ = f"sparse_10gb{suffix.replace('/', '_').replace('.', '_')}"
    make.base = (SHIRT, "sim", ())
    return make


def _replaced(suffix, how):
    def make(tmp_path):
        g = _sim(tmp_path)
        p = g / suffix[1:] if suffix.startswith("/") else bi.path_of(g, suffix)
        p.unlink()
        if how == "fifo":
            os.mkfifo(p)
        elif how == "dev_zero":
            p.symlink_to("/dev/zero")
        elif how == "dev_urandom":
            p.symlink_to("/dev/urandom")
        elif how == "self_loop":
            p.symlink_to(p.name)
        elif how == "directory":
            p.mkdir()
        elif how == "outside_file":  # a link to a real file outside the input root (same content)
            src = bi.DATA / "sim" / SHIRT / p.name
            p.symlink_to(src)
        elif how == "socket":
            import socket

            import tempfile

            short = tempfile.mktemp(prefix="gps", dir="/tmp")  # AF_UNIX paths are short: bind, then move
            s = socket.socket(socket.AF_UNIX)
            s.bind(short)
            s.close()
            os.rename(short, p)
        return g
    make.__name__ = f"{how}{suffix.replace('/', '_').replace('.', '_')}"
    make.base = (SHIRT, "sim", ())
    return make


FILES = [
    (_sparse(SPEC), "input_too_large", SPEC),
    (_sparse("_sim.ply"), "input_too_large", "_sim.ply"),
    (_sparse("_boxmesh.ply"), "input_too_large", "_boxmesh.ply"),
    (_sparse(SEG), "input_too_large", SEG),
    (_sparse("_vertex_labels.yaml"), None, "_vertex_labels.yaml"),
    (_sparse("_design_params.yaml"), None, "_design_params.yaml"),
    (_sparse("/sim_props.yaml"), None, "/sim_props.yaml"),
    (_replaced(SEG, "fifo"), "unreadable", SEG),
    (_replaced("_boxmesh.ply", "fifo"), "unreadable", "_boxmesh.ply"),
    (_replaced("_vertex_labels.yaml", "fifo"), None, "_vertex_labels.yaml"),
    (_replaced("_design_params.yaml", "fifo"), None, "_design_params.yaml"),
    (_replaced("/sim_props.yaml", "fifo"), None, "/sim_props.yaml"),
    (_replaced("_design_params.yaml", "dev_zero"), None, "_design_params.yaml"),
    (_replaced(SEG, "dev_urandom"), "unreadable", SEG),
    (_replaced(SPEC, "self_loop"), "unreadable", SPEC),
    (_replaced("_sim.ply", "self_loop"), "unreadable", "_sim.ply"),
    (_replaced("_vertex_labels.yaml", "directory"), None, "_vertex_labels.yaml"),
    (_replaced("_design_params.yaml", "directory"), None, "_design_params.yaml"),
    (_replaced(SPEC, "socket"), "unreadable", SPEC),
    (_replaced(SPEC, "outside_file"), None, SPEC),
]


# ----------------------------------------------------------------------------- all
def all_kinds() -> list[tuple]:
    """(make, category or None, file suffix, field, prefer) of every kind here; category None:
    not yet decided (triage prints what happens)."""
    out = [(_spec_edit(f"spec2_{n}", fn), c, SPEC, f, "ply") for n, fn, c, f in SPEC_EDITS]
    out += [(_spec_edit(f"spec2_{n}", fn, hi.SPEC_ONLY, "specs"), c, SPEC, f, "ply") for n, fn, c, f in
            _SPEC_ONLY_EDITS]
    out += [(_spec_text(n, fn), c, SPEC, f, "ply") for n, fn, c, f in SPEC_TEXTS]
    out += [(_file_edit(n, s, fn, d), c, s, f, "ply") for n, s, fn, c, f, d in FILE_EDITS]
    out += GEOMETRY
    out += [(m, c, s, None, "ply") for m, c, s in FILES]
    return out


# ----------------------------------------------------------------------------- expectations
# the category each kind fails with (measured with benchmarks/attack_run.py's triage, then fixed where wrong)
EXPECT = {
    "box_ply_uv_nan": "non_finite",
    "box_ply_uv_huge": "degenerate_mesh",
    "sim_ply_uv_inf": "non_finite",
    "meshes_of_another_garment": "segmentation_mismatch",
    "box_and_sim_swapped": "uv_fit_failed",
    "spec2_units_10mb_string": "schema_violation",
    "spec2_panel_order_100k_unknown": "schema_violation",
    "spec2_vertices_10mb_string": "schema_violation",
    "spec2_stitch_panel_10mb_name": "schema_violation",
    "spec2_stitches_million": "too_large",
    "spec2_wild_cubic_controls": "too_large",
    "spec2_panels_150_of_1_5mm": "degenerate_panel",
    "spec2_vertex_bool": "schema_violation",
    "spec2_vertex_null": "schema_violation",
    "spec2_vertices_nested_arrays": "schema_violation",
    "spec2_vertex_empty": "schema_violation",
    "spec2_vertex_number_strings": "schema_violation",
    "spec2_endpoints_strings": "schema_violation",
    "spec2_endpoints_float": "schema_violation",
    "spec2_endpoints_bool": "schema_violation",
    "spec2_endpoints_three": "schema_violation",
    "spec2_edge_identical_endpoints": "open_edge_loop",
    "spec2_edge_empty_object": "schema_violation",
    "spec2_edges_arrays_of_arrays": "schema_violation",
    "spec2_panel_empty_object": "schema_violation",
    "spec2_panel_null": "schema_violation",
    "spec2_translation_bools": "schema_violation",
    "spec2_rotation_nested_null": "schema_violation",
    "spec2_rotation_huge": "number_out_of_range",
    "spec2_units_bool": "schema_violation",
    "spec2_units_huge_int": "number_out_of_range",
    "spec2_units_empty_object": "schema_violation",
    "spec2_curvature_string": "schema_violation",
    "spec2_curvature_nan_strings": "schema_violation",
    "spec2_curvature_params_null": "schema_violation",
    "spec2_curvature_params_empty": "schema_violation",
    "spec2_curvature_type_null": "schema_violation",
    "spec2_curvature_control_inf": "non_finite",
    "spec2_panel_order_missing_panel": "schema_violation",
    "spec2_panel_order_duplicate": "schema_violation",
    "spec2_panel_order_string": "schema_violation",
    "spec2_panel_order_numbers": "schema_violation",
    "spec2_stitch_negative_edge": "schema_violation",
    "spec2_stitch_float_edge": "schema_violation",
    "spec2_stitch_bool_edge": "schema_violation",
    "spec2_stitch_string_edge": "schema_violation",
    "spec2_stitch_null_panel": "schema_violation",
    "spec2_stitch_side_array": "schema_violation",
    "spec2_stitch_three_sides": "schema_violation",
    "spec2_edge_in_two_stitches": "bad_stitch",
    "spec2_properties_nulls": "schema_violation",
    "spec2_curvature_coords_absolute": "self_intersecting_panel",
    "spec2_edges_million": "too_large",
    "spec2_vertices_million": "too_large",
    "spec2_disconnected_duplicate_panel": "segmentation_mismatch",
    "spec2_panel_name_lone_surrogate": "bad_json",
    "spec2_stitch_label_lone_surrogate": "bad_json",
    "spec2_circle_params_short": "schema_violation",
    "spec2_circle_radius_nan_string": "schema_violation",
    "spec_1e400_literal": "non_finite",
    "spec_minus_1e400_vertex": "non_finite",
    "spec_nested_objects_bomb": "nesting_too_deep",
    "spec_latin1_name": "bad_json",
    "spec_nul_bytes": "bad_json",
    "spec_trailing_garbage": "bad_json",
    "spec_two_documents": "bad_json",
    "spec_top_null": "schema_violation",
    "spec_top_string": "schema_violation",
    "spec_top_number": "schema_violation",
    "spec_empty_object": "schema_violation",
    "spec_infinity_literals": "non_finite",
    "spec_lone_surrogate": "bad_json",
    "spec_duplicate_panel_names": "duplicate_key",
    "seg_extra_lines": "segmentation_mismatch",
    "seg_binary_junk_line": "segmentation_mismatch",
    "seg_nul_line": "segmentation_mismatch",
    "seg_blank_lines": "segmentation_mismatch",
    "seg_bom": "segmentation_mismatch",
    "seg_path_names": "segmentation_mismatch",
    "seg_no_final_newline_plus_one": "segmentation_mismatch",
    "seg_million_lines": "segmentation_mismatch",
    "ply_vertex_count_larger": "mesh_parse_error",
    "ply_vertex_count_smaller": "mesh_parse_error",
    "ply_vertex_count_huge": "mesh_parse_error",
    "ply_vertex_count_negative": "mesh_parse_error",
    "ply_face_count_larger": "mesh_parse_error",
    "ply_face_count_huge": "mesh_parse_error",
    "ply_face_count_zero": "mesh_parse_error",
    "ply_big_endian": "mesh_parse_error",
    "ply_list_count_uint32": "mesh_parse_error",
    "ply_list_index_uint64": "mesh_parse_error",
    "ply_property_double_x": "mesh_parse_error",
    "ply_extra_property": "mesh_parse_error",
    "ply_no_end_header": "mesh_parse_error",
    "ply_trailing_junk": "mesh_parse_error",
    "ply_no_faces_element": "mesh_parse_error",
    "ply_ascii_body": "mesh_parse_error",
    "obj_negative_indices": "mesh_parse_error",
    "obj_ngon": "mesh_parse_error",
    "obj_missing_vt": "mesh_parse_error",
    "obj_huge_coordinates": "degenerate_mesh",
    "obj_index_zero": "mesh_parse_error",
    "obj_index_overflow": "mesh_parse_error",
    "box_obj_vt_only": "mesh_parse_error",
    "sim_ply_inf_vertex": "non_finite",
    "sim_ply_gigantic": "degenerate_mesh",
    "sim_ply_all_one_point": "degenerate_mesh",
    "sim_ply_float32_max": "vertex_count_mismatch",
    "box_ply_zero_area_faces": "vertex_count_mismatch",
    "box_and_sim_ply_zero_area_faces": "degenerate_mesh",
    "sim_ply_face_index_negative": "mesh_parse_error",
    "sim_ply_face_index_out_of_range": "mesh_parse_error",
    "sparse_10gb_specification_json": "input_too_large",
    "sparse_10gb_sim_ply": "input_too_large",
    "sparse_10gb_boxmesh_ply": "input_too_large",
    "sparse_10gb_sim_segmentation_txt": "input_too_large",
    "fifo_sim_segmentation_txt": "unreadable",
    "fifo_boxmesh_ply": "unreadable",
    "dev_urandom_sim_segmentation_txt": "unreadable",
    "self_loop_specification_json": "unreadable",
    "self_loop_sim_ply": "unreadable",
    "socket_specification_json": "unreadable",
}

# the file a failure names when it is not the edited one
NAMES_FILE = {
    "spec2_disconnected_duplicate_panel": SEG,  # the mesh has no component for the extra panel
    "box_ply_zero_area_faces": "_sim.ply",  # the draped PLY's faces no longer match the box mesh's
}

_SAME = "the same content"
_NOT_READ = "a file the build never reads (vertex labels: check_labels=False; sim_props.yaml: only tested to exist)"
_CAPTION = "only the caption reads it: a warning when it cannot be read, the particles unchanged"
# kind -> (why it builds ok, whether its particles equal those of the unedited garment)
BUILDS_OK = {
    "spec2_negative_zero_everywhere": ("-0.0 is 0.0", True),
    "spec2_panel_order_short": ("panels absent from panel_order follow it in name order (as before)", True),
    "spec2_edge_label_100k": ("a long edge label is only a label", True),
    "spec2_panel_name_unicode_nul_slash": ("a panel name is a key, stored as text, never used as a path", False),
    "spec2_panel_name_empty": ("a panel name is a key, stored as text", False),
    "spec2_panel_name_100k": ("a panel name is a key, stored as text", False),
    "spec2_duplicate_panel_same_place": ("two identical unstitched panels are two pieces of cloth", False),
    "spec2_circle_radius_below_half_chord": ("a radius below half the chord is raised to it, as SVG does", False),
    "spec_utf32": (_SAME + " (JSON in UTF-32)", True),
    "spec_utf16_no_bom": (_SAME + " (JSON in UTF-16 without BOM)", True),
    "spec_crlf": (_SAME + " (CRLF is JSON whitespace)", True),
    "seg_crlf": (_SAME + " (CRLF line ends)", True),
    "seg_trailing_whitespace": (_SAME + " (labels are stripped)", True),
    "labels_yaml_bomb": (_NOT_READ, True),
    "labels_python_tag": (_NOT_READ + "; never executed (safe loader)", True),
    "labels_strings": (_NOT_READ, True),
    "labels_negative": (_NOT_READ, True),
    "labels_huge_int": (_NOT_READ, True),
    "design_yaml_bomb": ("aliases are shared, not expanded: the caption costs ms", True),
    "design_python_tag": (_CAPTION + "; never executed (safe loader)", True),
    "design_crlf": (_SAME + " (CRLF line ends)", True),
    "design_latin1": (_CAPTION, True),
    "design_deep_nesting": (_CAPTION, True),
    "design_v_types": (_CAPTION, True),
    "sim_props_python_tag": (_NOT_READ + "; never executed", True),
    "ply_crlf_header": (_SAME + " (CRLF header lines, the same binary body)", True),
    "ply_huge_comment": (_SAME + " (an 8 MB comment is skipped)", True),
    "obj_crlf": (_SAME + " (CRLF line ends)", True),
    "sparse_10gb_vertex_labels_yaml": (_NOT_READ, True),
    "sparse_10gb_design_params_yaml": (_CAPTION + "; refused unread beyond 1 MB (read whole before)", True),
    "sparse_10gb_sim_props_yaml": (_NOT_READ, True),
    "fifo_vertex_labels_yaml": (_NOT_READ + "; never opened", True),
    "fifo_design_params_yaml": (_CAPTION + "; never opened", True),
    "fifo_sim_props_yaml": (_NOT_READ + "; never opened", True),
    "dev_zero_design_params_yaml": (_CAPTION + "; never opened", True),
    "directory_vertex_labels_yaml": (_NOT_READ, True),
    "directory_design_params_yaml": (_CAPTION, True),
    "outside_file_specification_json": ("a file link is followed (a folder link outside the root is refused)", True),
}
# the caption is missing and a warning says why
CAPTION_WARNS = {"design_python_tag", "design_latin1", "design_deep_nesting", "sparse_10gb_design_params_yaml",
                 "fifo_design_params_yaml", "dev_zero_design_params_yaml", "directory_design_params_yaml"}

_ALL = {m.__name__: (m, s, f, prefer) for m, _c, s, f, prefer in all_kinds()}
assert set(EXPECT) | set(BUILDS_OK) == set(_ALL) and not set(EXPECT) & set(BUILDS_OK)
# (make, category, file suffix, field prefix or None, prefer): as tests/hostile_inputs.CASES
CASES = [(m, EXPECT[n], NAMES_FILE.get(n, s), f, prefer) for n, (m, s, f, prefer) in _ALL.items() if n in EXPECT]
OK_CASES = [_ALL[n][0] for n in BUILDS_OK]
