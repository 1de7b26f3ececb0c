"""The hostile-input corpus (issue 16): odd or malicious garments made at test time from real ones.

Each case is ``(make, category, file suffix, field)``: ``make(tmp_path)`` copies a real fixture
into ``tmp_path`` (tests/broken_inputs.py), applies one hostile edit, and returns the garment
folder; loading it must fail with ``category``, naming ``<folder name><suffix>`` as the file and
a field starting with ``field`` (None: no field is asserted) as the place. Nothing here is committed as data.
"""
from __future__ import annotations

import ctypes
import json
import os
from pathlib import Path

import broken_inputs as bi

SHIRT = bi.SHIRT  # draped, 4 panels
SPEC_ONLY = "rand_00YONAPXZE"  # pattern-only (rigid) fixture
SPEC = "_specification.json"


def rename_garment(folder: Path, new: str) -> Path:
    """Rename a garment folder and its files' name prefix (a garment is found by its folder name)."""
    old = folder.name
    for f in folder.iterdir():
        if f.name.startswith(old):
            f.rename(folder / (new + f.name[len(old):]))
    dst = folder.with_name(new)
    folder.rename(dst)
    return dst


def drop_dac():
    """preexec_fn: remove the capabilities that let root ignore file permissions
    (CAP_DAC_OVERRIDE, CAP_DAC_READ_SEARCH), so permission cases meet real permission errors."""
    libc = ctypes.CDLL(None, use_errno=True)
    for cap in (1, 2):
        if libc.prctl(24, cap, 0, 0, 0) != 0:  # PR_CAPBSET_DROP
            raise OSError(ctypes.get_errno(), "prctl(PR_CAPBSET_DROP)")


def _sim(tmp_path: Path) -> Path:
    return bi.copy_garment(tmp_path, SHIRT)


def _text_edit(folder: Path, old: str, new: str, count: int = 1) -> None:
    p = bi.path_of(folder, SPEC)
    text = json.dumps(json.loads(p.read_text()), indent=1)
    assert old in text, old
    p.write_text(text.replace(old, new, count))


def _panel(doc: dict, name: str = "left_ftorso") -> dict:
    return doc["pattern"]["panels"][name]


def _replace(g: Path, suffix: str, how: str, tmp_path: Path) -> Path:
    """Put a dangling link, a folder, a link to /dev/zero or a FIFO where ``<name><suffix>`` was."""
    p = bi.path_of(g, suffix)
    p.unlink()
    if how == "dangling":
        p.symlink_to(tmp_path / "gone.ply")
    elif how == "directory":
        p.mkdir()
    elif how == "dev_zero":
        p.symlink_to("/dev/zero")
    elif how == "fifo":
        os.mkfifo(p)
    return g


# ----------------------------------------------------------------------------- the specification
def duplicate_units_key(tmp_path):
    """Issue item 4: last-one-wins would build the garment at half its size, silently."""
    g = _sim(tmp_path)
    _text_edit(g, '"units_in_meter": 100', '"units_in_meter": 100, "units_in_meter": 200')
    return g


def duplicate_translation_key(tmp_path):
    g = _sim(tmp_path)
    _text_edit(g, '"translation": [', '"translation": [0, 0, 0], "translation": [')
    return g


def self_stitch(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: d["pattern"]["stitches"][0].__setitem__(1, dict(d["pattern"]["stitches"][0][0])))
    return g


def duplicated_stitch(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: d["pattern"]["stitches"].append(list(reversed(d["pattern"]["stitches"][0]))))
    return g


def sliver_panel(tmp_path):
    """A 1e-4 cm wide panel: 0.002 cm^2 of cloth."""
    g = bi.copy_garment(tmp_path, SPEC_ONLY, "specs")

    def fn(d):
        pat = d["pattern"]
        name = next(n for n, p in pat["panels"].items()
                    if not any(isinstance(e.get("curvature"), dict) and e["curvature"].get("type") == "circle"
                               for e in p["edges"]))
        p = pat["panels"][name]
        ys = [v[1] for v in p["vertices"]]
        lo, hi = min(ys), max(ys)
        p["vertices"] = [[x, lo + (y - lo) * 1e-4 / max(hi - lo, 1e-9)] for x, y in p["vertices"]]
        for e in p["edges"]:
            e.pop("curvature", None)

    bi.edit_spec(g, fn)
    return g


def memory_bomb_units(tmp_path):
    """Issue item 1: units_in_meter 0.01 makes the pattern 100x too large (15 GB, 11 minutes before)."""
    g = bi.copy_garment(tmp_path, SPEC_ONLY, "specs")
    bi.edit_spec(g, lambda d: d["properties"].__setitem__("units_in_meter", 1))
    return g


def tiny_units(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: d["properties"].__setitem__("units_in_meter", 1e-300))
    return g


def zero_units(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: d["properties"].__setitem__("units_in_meter", 0))
    return g


def negative_units(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: d["properties"].__setitem__("units_in_meter", -100))
    return g


def huge_vertex(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: _panel(d)["vertices"][1].__setitem__(0, 1e308))
    return g


def long_integer_literal(tmp_path):
    """A 400-digit integer: Python parses it, float64 cannot hold it (OverflowError before)."""
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: _panel(d)["vertices"][1].__setitem__(0, 10**400))
    return g


def endless_integer_literal(tmp_path):
    """A 5000-digit integer: beyond what Python converts from text at all."""
    g = _sim(tmp_path)
    _text_edit(g, '"units_in_meter": 100', '"units_in_meter": 1' + "0" * 5000)
    return g


def huge_translation(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: _panel(d)["translation"].__setitem__(1, 1e12))
    return g


def deep_nesting(tmp_path):
    """Issue item 9: a 200,000-deep nested array (RecursionError before)."""
    g = _sim(tmp_path)
    depth = 200_000
    _text_edit(g, '"units_in_meter": 100', '"units_in_meter": 100, "junk": ' + "[" * depth + "]" * depth)
    return g


def huge_circle(tmp_path):
    """A large arc of radius 10 km on a 20 cm chord: ~60 km of outline at 0.5 cm."""
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: _panel(d)["edges"][0].__setitem__("curvature",
                                                                {"type": "circle", "params": [1e6, True, False]}))
    return g


def huge_bezier(tmp_path):
    g = _sim(tmp_path)
    bi.edit_spec(g, lambda d: _panel(d)["edges"][0].__setitem__("curvature",
                                                                {"type": "quadratic", "params": [[0.5, 1e5]]}))
    return g


def spec_is_directory(tmp_path):
    return _replace(_sim(tmp_path), SPEC, "directory", tmp_path)


def spec_dangling_link(tmp_path):
    return _replace(_sim(tmp_path), SPEC, "dangling", tmp_path)


def spec_is_dev_zero(tmp_path):
    """An endless file: must be refused unread, never read."""
    return _replace(_sim(tmp_path), SPEC, "dev_zero", tmp_path)


def spec_is_fifo(tmp_path):
    """Opening a FIFO for reading blocks forever: must be refused unopened."""
    return _replace(_sim(tmp_path), SPEC, "fifo", tmp_path)


def too_many_panels(tmp_path):
    """250 copies of a panel (GarmentCodeData: at most 34): packing is quadratic in the panel count."""
    g = bi.copy_garment(tmp_path, SPEC_ONLY, "specs")

    def fn(d):
        pat = d["pattern"]
        name, panel = min(pat["panels"].items())
        for k in range(250):
            pat["panels"][f"{name}_copy{k}"] = json.loads(json.dumps(panel))
        pat.pop("panel_order", None)

    bi.edit_spec(g, fn)
    return g


def polygon_of_5000_edges(tmp_path):
    g = _sim(tmp_path)

    def fn(d):
        import math

        p = _panel(d)
        n = 5000
        p["vertices"] = [[30 * math.cos(2 * math.pi * k / n), 30 * math.sin(2 * math.pi * k / n)] for k in range(n)]
        p["edges"] = [{"endpoints": [k, (k + 1) % n]} for k in range(n)]

    bi.edit_spec(g, fn)
    return g


# ----------------------------------------------------------------------------- meshes and segmentation
def sim_ply_dangling(tmp_path):
    """Issue item 3: the drape silently vanished (ok, draped=False) before."""
    return _replace(_sim(tmp_path), "_sim.ply", "dangling", tmp_path)


def sim_ply_directory(tmp_path):
    return _replace(_sim(tmp_path), "_sim.ply", "directory", tmp_path)


def sim_ply_dev_zero(tmp_path):
    g = _sim(tmp_path)
    bi.path_of(g, "_sim.obj").unlink()
    return _replace(g, "_sim.ply", "dev_zero", tmp_path)


def sim_obj_fifo(tmp_path):
    g = _sim(tmp_path)
    bi.path_of(g, "_sim.ply").unlink()
    return _replace(g, "_sim.obj", "fifo", tmp_path)


def box_ply_dangling(tmp_path):
    return _replace(_sim(tmp_path), "_boxmesh.ply", "dangling", tmp_path)


def segmentation_directory(tmp_path):
    return _replace(_sim(tmp_path), "_sim_segmentation.txt", "directory", tmp_path)


def segmentation_huge_line(tmp_path):
    """Issue item 9: one 20 MB line (the 100 MB one tried to allocate 640 GiB)."""
    g = _sim(tmp_path)
    p = bi.path_of(g, "_sim_segmentation.txt")
    lines = p.read_text().split("\n")
    lines[7] = "x" * (20 << 20)
    p.write_text("\n".join(lines))
    return g


# (make, category, file suffix, field prefix, prefer); field None: not asserted
CASES = [
    (duplicate_units_key, "duplicate_key", SPEC, "$.properties.units_in_meter", "ply"),
    (duplicate_translation_key, "duplicate_key", SPEC, "$.pattern.panels.left_ftorso.translation", "ply"),
    (self_stitch, "bad_stitch", SPEC, "$.pattern.stitches[0]", "ply"),
    (duplicated_stitch, "bad_stitch", SPEC, "$.pattern.stitches[", "ply"),
    (sliver_panel, "degenerate_panel", SPEC, "$.pattern.panels.", "ply"),
    (memory_bomb_units, "too_large", SPEC, "$.pattern.panels.", "ply"),
    (tiny_units, "number_out_of_range", SPEC, "$.properties.units_in_meter", "ply"),
    (zero_units, "schema_violation", SPEC, "$.properties.units_in_meter", "ply"),
    (negative_units, "schema_violation", SPEC, "$.properties.units_in_meter", "ply"),
    (huge_vertex, "number_out_of_range", SPEC, "$.pattern.panels.left_ftorso.vertices[1][0]", "ply"),
    (long_integer_literal, "number_out_of_range", SPEC, "$.pattern.panels.left_ftorso.vertices[1][0]", "ply"),
    (endless_integer_literal, "number_out_of_range", SPEC, None, "ply"),
    (huge_translation, "number_out_of_range", SPEC, "$.pattern.panels.left_ftorso.translation[1]", "ply"),
    (deep_nesting, "nesting_too_deep", SPEC, None, "ply"),
    (huge_circle, "too_large", SPEC, "$.pattern.panels.left_ftorso", "ply"),
    (huge_bezier, "too_large", SPEC, "$.pattern.panels.left_ftorso", "ply"),
    (too_many_panels, "too_large", SPEC, "$.pattern.panels", "ply"),
    (polygon_of_5000_edges, "too_large", SPEC, "$.pattern.panels.left_ftorso", "ply"),
    (spec_is_directory, "unreadable", SPEC, None, "ply"),
    (spec_dangling_link, "unreadable", SPEC, None, "ply"),
    (spec_is_dev_zero, "unreadable", SPEC, None, "ply"),
    (spec_is_fifo, "unreadable", SPEC, None, "ply"),
    (sim_ply_dangling, "unreadable", "_sim.ply", None, "ply"),
    (sim_ply_directory, "unreadable", "_sim.ply", None, "ply"),
    (sim_ply_dev_zero, "unreadable", "_sim.ply", None, "obj"),
    (sim_obj_fifo, "unreadable", "_sim.obj", None, "obj"),
    (box_ply_dangling, "unreadable", "_boxmesh.ply", None, "ply"),
    (segmentation_directory, "unreadable", "_sim_segmentation.txt", None, "ply"),
    (segmentation_huge_line, "input_too_large", "_sim_segmentation.txt", None, "ply"),
]


# ----------------------------------------------------------------------------- generated spoilings
# Each input file of the draped shirt spoiled one way: emptied, 4 KB of garbage, 4 KB of zeros,
# halved, re-encoded as UTF-16. SPOIL_FAILS: (suffix, way) -> the category the garment must fail
# with, naming that file; the other spoilings touch a file the build does not read (an OBJ beside
# the PLY it reads, pattern.png, ...) or keep the content (a UTF-16 spec is valid JSON): see
# benchmarks/attack_run.py, which builds all of them.
SPOIL_WAYS = {
    "empty": lambda p: p.write_bytes(b""),
    "garbage": lambda p: p.write_bytes(bytes((i * 7919 + 13) % 256 for i in range(4096))),
    "zeros": lambda p: p.write_bytes(bytes(4096)),
    "halved": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "utf16": lambda p: p.write_bytes(p.read_bytes().decode("latin-1").encode("utf-16")),
}
SPOIL_FAILS = {
    **{("_boxmesh.ply", w): "mesh_parse_error" for w in SPOIL_WAYS},
    **{("_sim.ply", w): "mesh_parse_error" for w in SPOIL_WAYS},
    **{("_sim_segmentation.txt", w): "segmentation_mismatch" for w in SPOIL_WAYS},
    ("_sim_segmentation.txt", "zeros"): "input_too_large",  # one 4 KB line (> MAX_SEGMENTATION_LINE)
    **{(SPEC, w): "bad_json" for w in ("empty", "garbage", "zeros", "halved")},
}


def spoiled(suffix: str, way: str):
    """make(tmp_path): the draped shirt with ``<name><suffix>`` (``/name``: a file without the
    name prefix, e.g. ``/sim_props.yaml``) spoiled by ``SPOIL_WAYS[way]``."""
    def make(tmp_path):
        g = _sim(tmp_path)
        SPOIL_WAYS[way](g / suffix[1:] if suffix.startswith("/") else bi.path_of(g, suffix))
        return g
    make.__name__ = f"{way}{suffix.replace('/', '_').replace('.', '_')}"
    return make


def shirt_files() -> list[str]:
    """The shirt's files as suffixes (``_sim.ply``; ``/sim_props.yaml`` for one without the name prefix)."""
    return sorted(f.name[len(SHIRT):] if f.name.startswith(SHIRT) else "/" + f.name
                  for f in (bi.DATA / "sim" / SHIRT).iterdir())


# Spec edits: wrong types, empty collections, out-of-range references. (name, edit, category,
# field prefix or None); the first panel of the shirt is right_btorso.
_P = "$.pattern.panels.right_btorso"
SPEC_EDITS = [
    ("units_string", lambda d: d["properties"].__setitem__("units_in_meter", "100"), "schema_violation",
     "$.properties.units_in_meter"),
    ("units_null", lambda d: d["properties"].__setitem__("units_in_meter", None), "schema_violation",
     "$.properties.units_in_meter"),
    ("units_nan", lambda d: d["properties"].__setitem__("units_in_meter", float("nan")), "non_finite",
     "$.properties.units_in_meter"),
    ("properties_list", lambda d: d.__setitem__("properties", []), "schema_violation", "$.properties"),
    ("pattern_null", lambda d: d.__setitem__("pattern", None), "schema_violation", "$.pattern"),
    ("no_panels", lambda d: d["pattern"].__setitem__("panels", {}), "schema_violation", "$.pattern.panels"),
    ("panels_list", lambda d: d["pattern"].__setitem__("panels", []), "schema_violation", "$.pattern.panels"),
    ("stitches_dict", lambda d: d["pattern"].__setitem__("stitches", {}), "schema_violation", "$.pattern.stitches"),
    ("vertices_empty", lambda d: bi.first_panel(d).__setitem__("vertices", []), "schema_violation", f"{_P}.vertices"),
    ("vertex_strings", lambda d: bi.first_panel(d)["vertices"].__setitem__(0, ["a", "b"]), "schema_violation",
     f"{_P}.vertices[0]"),
    ("vertex_3d", lambda d: bi.first_panel(d)["vertices"].__setitem__(0, [1.0, 2.0, 3.0]), "schema_violation",
     f"{_P}.vertices[0]"),
    ("edges_empty", lambda d: bi.first_panel(d).__setitem__("edges", []), "schema_violation", f"{_P}.edges"),
    ("edge_endpoint_out_of_range", lambda d: bi.first_panel(d)["edges"][0].__setitem__("endpoints", [0, 10**6]),
     "schema_violation", None),
    ("edge_negative_endpoint", lambda d: bi.first_panel(d)["edges"][0].__setitem__("endpoints", [-1, 0]),
     "schema_violation", f"{_P}.edges[0].endpoints[0]"),
    ("translation_short", lambda d: bi.first_panel(d).__setitem__("translation", [1.0]), "schema_violation",
     f"{_P}.translation"),
    ("rotation_strings", lambda d: bi.first_panel(d).__setitem__("rotation", ["x", "y", "z"]), "schema_violation",
     f"{_P}.rotation[0]"),
    ("stitch_edge_out_of_range", lambda d: d["pattern"]["stitches"][0][0].__setitem__("edge", 999),
     "schema_violation", None),
    ("stitch_one_side", lambda d: d["pattern"]["stitches"].__setitem__(0, d["pattern"]["stitches"][0][:1]),
     "schema_violation", "$.pattern.stitches[0]"),
    ("top_level_without_pattern", lambda d: (d.clear(), d.__setitem__("x", [])), "schema_violation", "$"),
]


def spec_edited(name: str, fn):
    def make(tmp_path):
        g = _sim(tmp_path)
        bi.edit_spec(g, fn)
        return g
    make.__name__ = f"spec_{name}"
    return make


def spec_is_array(tmp_path):
    g = _sim(tmp_path)
    bi.path_of(g, SPEC).write_text("[1, 2, 3]")
    return g


CASES += [(spoiled(sfx, way), cat, sfx, None, "ply") for (sfx, way), cat in SPOIL_FAILS.items()]
CASES += [(spec_edited(n, fn), cat, SPEC, field, "ply") for n, fn, cat, field in SPEC_EDITS]
CASES += [(spec_is_array, "schema_violation", SPEC, "$", "ply")]
