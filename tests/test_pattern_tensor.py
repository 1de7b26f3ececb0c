"""Pattern tensor: spec -> tensor -> spec round trip on real GarmentCode specifications."""
from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from conftest import SHARED, SIM_FIXTURES, SPEC_FIXTURES, shared_dir, spec_file

from gp_data.errors import GarmentError
from gp_data.pattern import tensor as T
from gp_data.pattern.spec import load_pattern

FIXTURES = SIM_FIXTURES + SPEC_FIXTURES


def _roundtrip(path: Path, tmp_path: Path):
    p = load_pattern(path)
    pt = T.encode_pattern(p)
    q = T.decode_pattern(pt, name=p.name)
    out = T.write_specification(q, tmp_path / f"{p.name}_specification.json")
    return p, pt, q, load_pattern(out)


@pytest.mark.parametrize("folder", FIXTURES, ids=lambda p: p.name)
def test_roundtrip_exact(folder, tmp_path):
    p, pt, q, r = _roundtrip(spec_file(folder), tmp_path)
    assert pt.tensor.shape == (T.M_MAX, T.E_MAX + 1, T.D) and pt.tensor.dtype == np.float32
    assert pt.n_panels == len(p.panels) and pt.panel_names == tuple(x.name for x in p.panels)
    n_edges = (pt.tensor[:, 1:, T.VALID] > 0.5).sum(axis=1)
    assert n_edges[: len(p.panels)].tolist() == [len(x.edges) for x in p.panels]
    assert not pt.tensor[len(p.panels):].any()  # padding is all zero
    for other in (q, r):
        d = T.pattern_difference(p, other)
        assert d["outline_cm"] < 1e-3, d
        assert d["panels"] and d["kinds"] and d["labels"] and d["panel_labels"] and d["stitches"], d


@pytest.mark.parametrize("folder", FIXTURES, ids=lambda p: p.name)
def test_export_keeps_garmentcode_indices(folder, tmp_path):
    """Writing a parsed spec gives back GarmentCode's own edge order, winding and stitch indices."""
    raw = json.loads(spec_file(folder).read_text())["pattern"]
    doc = T.pattern_to_spec(load_pattern(spec_file(folder)))["pattern"]
    assert [[(s["panel"], s["edge"]) for s in st[:2]] + st[2:] for st in raw["stitches"]] == \
           [[(s["panel"], s["edge"]) for s in st[:2]] + st[2:] for st in doc["stitches"]]
    for name, panel in raw["panels"].items():
        v, w = np.asarray(panel["vertices"]), np.asarray(doc["panels"][name]["vertices"])
        for e, g in zip(panel["edges"], doc["panels"][name]["edges"], strict=True):
            np.testing.assert_allclose(v[e["endpoints"]], w[g["endpoints"]], atol=1e-9)
            assert e.get("curvature", {}).get("type") == g.get("curvature", {}).get("type")


def test_stitch_tags_pair_and_flags():
    p = load_pattern(spec_file(FIXTURES[0]))
    t = T.encode_pattern(p).tensor
    stitched = np.abs(t[:, 1:, T.STITCH]) > 0.5
    assert stitched.sum() == 2 * len(p.stitches)
    tags = t[:, 1:, T.TAG][stitched]
    # every tag is shared by exactly its two sides
    d = np.linalg.norm(tags[:, None] - tags[None], axis=2)
    assert ((d < 1e-4).sum(axis=1) == 2).all()
    assert (t[:, 1:, T.VALID] >= stitched).all()


def test_decode_drops_invalid_and_rejects_bad(tmp_path):
    p = load_pattern(spec_file(FIXTURES[0]))
    t = np.array(T.encode_pattern(p).tensor)
    t[0, 0, T.VALID] = 0.0
    q = T.decode_pattern(t)
    assert len(q.panels) == len(p.panels) - 1
    t[1, 2, 5] = np.nan
    with pytest.raises(GarmentError, match="non_finite"):
        T.decode_pattern(t)
    with pytest.raises(ValueError):
        T.decode_pattern(t[:, :5])


def test_too_many_panels():
    p = load_pattern(spec_file(FIXTURES[0]))
    big = type(p)(p.name, p.panels * (T.M_MAX // len(p.panels) + 1), (), p.source)
    with pytest.raises(GarmentError, match="pattern_too_large"):
        T.encode_pattern(big)


def test_roundtrip_shared_specs(tmp_path):
    """Every 10th real spec of ../shared (benchmarks/pattern_roundtrip.py runs all 312): outlines
    within 1e-3 cm, every kind, label and stitch."""
    files = sorted(shared_dir("gcd-specs").rglob("*_specification.json"))
    files += sorted((SHARED / "garmentcode-sim").rglob("*_specification.json"))
    files = files[::10]
    worst = 0.0
    for f in files:
        p, _, q, r = _roundtrip(f, tmp_path)
        for other in (q, r):
            d = T.pattern_difference(p, other)
            worst = max(worst, d["outline_cm"])
            assert d["kinds"] and d["labels"] and d["stitches"] and d["panel_labels"], (f, d)
    assert worst < 1e-3


def test_garmentcode_meshes_roundtrip(tmp_path):
    """GarmentCode's own box mesher accepts the round-tripped spec of a garment it meshes."""
    tool = SHARED.parent / "tools" / "gc-boxmesh"
    if not tool.is_file() or shutil.which("python3") is None:
        pytest.skip("../shared/tools/gc-boxmesh not present")
    src = spec_file(SPEC_FIXTURES[0])
    _roundtrip(src, tmp_path)
    out = tmp_path / f"{SPEC_FIXTURES[0].name}_specification.json"
    res = subprocess.run([str(tool), str(src), str(out)], check=False, capture_output=True, text=True,
                         timeout=900, env={"GC_RES": "3", "PATH": "/usr/bin:/bin"})
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    if any(r.get("error_type") == "setup" for r in rows):
        pytest.skip("gc-boxmesh could not set up its venv (offline?)")
    status = [r["status"] for r in rows]
    assert status == ["ok", "ok"], res.stdout + res.stderr
