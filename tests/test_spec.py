"""Parsing real specifications, and the categorised errors of broken ones."""
import json
import math

import numpy as np
import pytest
from conftest import SIM_FIXTURES, SPEC_FIXTURES, shared_dir, spec_file

from gp_data.errors import GarmentError
from gp_data.pattern import curves, spec


@pytest.mark.parametrize("folder", SIM_FIXTURES + SPEC_FIXTURES, ids=lambda p: p.name)
def test_fixture_parses_to_consistent_pattern(folder):
    doc = json.loads(spec_file(folder).read_text())
    pat = spec.load_pattern(spec_file(folder))
    raw = doc["pattern"]["panels"]
    assert [p.name for p in pat.panels][: len(doc["pattern"]["panel_order"])] == doc["pattern"]["panel_order"]
    assert {p.name for p in pat.panels} == set(raw)
    assert len(pat.stitches) == len(doc["pattern"]["stitches"])
    for p in pat.panels:
        assert np.array_equal(p.vertices, np.asarray(raw[p.name]["vertices"], float))
        assert len(p.edges) == len(raw[p.name]["edges"])
        # the placement is rigid: R orthonormal with det +1
        r = p.rotation_matrix
        assert np.allclose(r @ r.T, np.eye(3)) and np.linalg.det(r) == pytest.approx(1.0)
        assert curves.panel_area(p) > 1.0
    for s in pat.stitches:  # seams join edges of real panels (lengths may differ: gathers)
        la = curves.edge_length(pat.panels[pat.panel_index(s.panel_a)], s.edge_a)
        lb = curves.edge_length(pat.panels[pat.panel_index(s.panel_b)], s.edge_b)
        assert 0.3 < la / lb < 3.5


def test_rotation_matches_xyz_euler_convention():
    from scipy.spatial.transform import Rotation

    pat = spec.load_pattern(spec_file(SIM_FIXTURES[0]))
    for p in pat.panels:
        assert np.allclose(p.rotation_matrix, Rotation.from_euler("xyz", p.rotation, degrees=True).as_matrix())


def test_relative_control_points_are_converted():
    doc = json.loads(spec_file(SIM_FIXTURES[0]).read_text())
    pat = spec.parse_pattern(doc, "x")
    for p in pat.panels:
        for k, raw in enumerate(doc["pattern"]["panels"][p.name]["edges"]):
            c = raw.get("curvature")
            if isinstance(c, dict) and c["type"] == "quadratic":
                e = p.edges[k]
                s, t = p.vertices[e.start], p.vertices[e.end]
                d = t - s
                (a, b), = c["params"]
                if e.start == raw["endpoints"][0]:
                    assert np.allclose(e.controls[0], s + a * d + b * np.array([-d[1], d[0]]))


def test_all_300_real_specs_parse():
    root = shared_dir("gcd-specs")
    files = sorted(root.glob("*/*_specification.json"))
    assert len(files) == 300
    for f in files:
        pat = spec.load_pattern(f)
        assert 2 <= len(pat.panels) <= 40


def _broken(tmp_path, mutate):
    doc = json.loads(spec_file(SIM_FIXTURES[0]).read_text())
    mutate(doc)
    f = tmp_path / "x_specification.json"
    f.write_text(json.dumps(doc))
    return f


def _first_panel(doc):
    return doc["pattern"]["panels"][doc["pattern"]["panel_order"][0]]


CASES = {
    "unknown_curvature": lambda d: _first_panel(d)["edges"][0].update(curvature={"type": "spline", "params": []}),
    "open_edge_loop": lambda d: _first_panel(d)["edges"][0].update(endpoints=[0, 2]),
    "non_finite": lambda d: _first_panel(d)["vertices"][1].__setitem__(0, math.nan),
    "schema_violation": lambda d: d["pattern"]["stitches"][0][0].update(panel="no_such_panel"),
    "degenerate_panel": lambda d: _first_panel(d).update(vertices=[[0, 0]] * len(_first_panel(d)["vertices"])),
}


@pytest.mark.parametrize("category", sorted(CASES))
def test_broken_spec_gives_its_category(tmp_path, category):
    f = _broken(tmp_path, CASES[category])
    with pytest.raises(GarmentError) as info:
        spec.load_pattern(f)
    assert info.value.category == category
    assert str(f) in str(info.value) and info.value.field.startswith("$")


def test_schema_violation_names_json_path(tmp_path):
    f = _broken(tmp_path, lambda d: _first_panel(d).update(translation="up"))
    with pytest.raises(GarmentError) as info:
        spec.load_pattern(f)
    assert info.value.category == "schema_violation"
    assert "translation" in info.value.field


def test_missing_and_truncated(tmp_path):
    with pytest.raises(GarmentError, match="missing_file"):
        spec.load_pattern(tmp_path / "nope_specification.json")
    f = tmp_path / "t_specification.json"
    f.write_text(spec_file(SIM_FIXTURES[0]).read_text()[:500])
    with pytest.raises(GarmentError) as info:
        spec.load_pattern(f)
    assert info.value.category == "bad_json"


def test_self_intersecting_real_pattern_fails_clearly():
    # GarmentCode's own mesher failed on this garment (DegenerateTrianglesError)
    f = shared_dir("garmentcode-box") / "rand_KYDCAQQ7ED" / "rand_KYDCAQQ7ED_specification.json"
    with pytest.raises(GarmentError) as info:
        spec.load_pattern(f)
    assert info.value.category == "self_intersecting_panel"


def test_panel_side():
    assert spec.panel_side("left_ftorso") == "front"
    assert spec.panel_side("right_btorso") == "back"
    assert spec.panel_side("sl_left_cuff_skirt_b") == "back"
    assert spec.panel_side("ins_skirt_front_3") == "front"
    assert spec.panel_side("pant_f_r") == "front"
    assert spec.panel_side("skirt_panel_4", tz=-3.0) == "back"
    assert spec.panel_side("skirt_panel_4", tz=12.0) == "front"


def test_fast_schema_validator_is_the_compiled_one(tmp_path, monkeypatch):
    """The cached fastjsonschema code accepts a real spec and rejects a broken one, like fastjsonschema.compile."""
    import fastjsonschema

    from gp_data.pattern import spec as spec_mod
    from gp_data.resources import load_schema

    monkeypatch.setenv("GPDATA_CACHE", str(tmp_path))
    spec_mod._validator.cache_clear()
    try:
        for _ in range(2):  # written to the cache, then imported from it
            fast = spec_mod._validator()
            doc = json.loads(spec_file(SPEC_FIXTURES[0]).read_text())
            fast(doc)
            fastjsonschema.compile(load_schema("specification.schema.json"))(doc)
            bad = dict(doc, pattern=5)
            with pytest.raises(fastjsonschema.JsonSchemaException):
                fast(bad)
            spec_mod._validator.cache_clear()
        assert list((tmp_path / "schemas").glob("spec2_*.py"))
    finally:
        spec_mod._validator.cache_clear()
