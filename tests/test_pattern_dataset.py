"""The data set's pattern tables: patterns.parquet / stitches.parquet, read_patterns, validate, gpdata export."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner
from conftest import DATA, spec_file

from gp_data.dataset.io import sha256_file, write_json
from gp_data.errors import GPDataError
from gp_data.pattern import table as PT
from gp_data.pattern import tensor as T
from gp_data.pattern.curves import edge_order
from gp_data.pattern.spec import load_pattern


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    from gp_data.config import DEFAULT
    from gp_data.dataset.build import build_dataset

    out = tmp_path_factory.mktemp("patterns") / "ds"
    build_dataset(DATA / "specs", out, config=DEFAULT.replace(split_seed=1), progress=False)
    return out


def _spec(garment: str):
    return load_pattern(spec_file(DATA / "specs" / garment))


def test_tables_equal_the_encoded_specs(built):
    info = json.loads((built / "dataset.json").read_text())
    t = pq.read_table(built / PT.PATTERNS_PATH)
    assert t.schema.field("tensor").type == pa.list_(pa.float32(), T.M_MAX * (T.E_MAX + 1) * T.D)
    g = pq.read_table(built / "garments.parquet").to_pylist()
    ok = [r["garment"] for r in g if r["status"] == "ok"]
    d = PT.read_patterns(built)
    assert d["garment"] == ok and len(ok) == 4
    assert d["tensor"].shape == (4, T.M_MAX, T.E_MAX + 1, T.D)
    st = pq.read_table(built / PT.STITCHES_PATH)
    for i, name in enumerate(ok):
        pat = _spec(name)
        np.testing.assert_array_equal(d["tensor"][i], T.encode_pattern(pat).tensor)
        assert d["panel_names"][i] == tuple(p.name for p in pat.panels)
        # stitches: spec order, loop positions, aligned with the particles' panel index
        rows = [r for r in st.to_pylist() if r["garment"] == name]
        pos = {(p.name, int(k)): (i_, j) for i_, p in enumerate(pat.panels) for j, k in enumerate(edge_order(p))}
        want = [(*pos[(s.panel_a, s.edge_a)], *pos[(s.panel_b, s.edge_b)], s.right_wrong) for s in pat.stitches]
        assert [(r["panel_a"], r["edge_a"], r["panel_b"], r["edge_b"], r["right_wrong"]) for r in rows] == want
    # panel k of the tensor is panel k of panels.parquet (and of the particles)
    pn = pq.read_table(built / "panels.parquet").to_pylist()
    for i, name in enumerate(ok):
        assert tuple(r["name"] for r in pn if r["garment"] == name) == d["panel_names"][i]
    # normalisation statistics over the train split's valid rows
    train = [i for i, r in enumerate([r for r in g if r["status"] == "ok"]) if r["split"] == "train"]
    stats = info["patterns"]["stats"]
    assert stats["garments"] == len(train) > 0
    want = PT.tensor_stats(d["tensor"][train])
    for k in ("pose", "edge"):
        np.testing.assert_allclose(stats[k]["mean"], want[k]["mean"])
        np.testing.assert_allclose(stats[k]["std"], want[k]["std"])
        assert stats[k]["rows"] == want[k]["rows"]
    assert stats["edge"]["rows"] == sum(len(p.edges) for i in train for p in _spec(ok[i]).panels)


def test_read_one_garment_and_hash_check(built, tmp_path):
    name = PT.read_patterns(built)["garment"][1]
    one = PT.read_pattern(built, name)
    assert one.panel_names == tuple(p.name for p in _spec(name).panels)
    with pytest.raises(GPDataError, match="no pattern"):
        PT.read_patterns(built, "nope")
    bad = tmp_path / "copy"
    shutil.copytree(built, bad)
    t = pq.read_table(bad / PT.PATTERNS_PATH)
    pq.write_table(t.slice(0, 3), bad / PT.PATTERNS_PATH)
    with pytest.raises(GPDataError, match="sha256"):
        PT.read_patterns(bad)


def _reseal(ds, key):
    info = json.loads((ds / "dataset.json").read_text())
    e = info["patterns"][key]
    e["bytes"] = (ds / e["path"]).stat().st_size
    e["sha256"] = sha256_file(ds / e["path"])
    write_json(ds / "dataset.json", info)


def test_validate_checks_patterns(built, tmp_path):
    from gp_data.analysis.validate import validate_dataset

    rep = validate_dataset(built, sample=0, progress=False)
    assert rep["integrity"]["patterns"]["ok"] and rep["integrity"]["pattern_outlines"]["ok"], rep["integrity"]
    # a tensor whose curve differs from what the particles were sampled from
    bad = tmp_path / "copy"
    shutil.copytree(built, bad)
    t = pq.read_table(bad / PT.PATTERNS_PATH)
    flat = np.array(t.column("tensor").combine_chunks().values.to_numpy()).reshape(-1, T.M_MAX, T.E_MAX + 1, T.D)
    edges = flat[0, 0, 1:]
    j = int(np.flatnonzero((edges[:, T.VALID] > 0) & (edges[:, T.ARC] == 0))[0])
    flat[0, 0, 1 + j, T.C1] += (0.0, 0.3)  # bend one edge by ~0.3 x its length
    col = pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat[0].size)
    pq.write_table(t.set_column(t.schema.get_field_index("tensor"), "tensor", col), bad / PT.PATTERNS_PATH)
    _reseal(bad, "patterns")
    rep = validate_dataset(bad, sample=0, progress=False)
    assert not rep["integrity"]["pattern_outlines"]["ok"]
    assert rep["integrity"]["patterns"]["ok"]  # still well-formed
    assert not rep["ok"]
    # a loop that does not close, and padding that is not zero
    flat[1, 0, 1, T.DX] += 5.0
    flat[2, T.M_MAX - 1, 0, 0] = 1.0
    col = pa.FixedSizeListArray.from_arrays(pa.array(flat.reshape(-1)), flat[0].size)
    pq.write_table(t.set_column(t.schema.get_field_index("tensor"), "tensor", col), bad / PT.PATTERNS_PATH)
    _reseal(bad, "patterns")
    rep = validate_dataset(bad, sample=0, progress=False)
    msgs = " ".join(f["message"] for f in rep["failures"] if f.get("check") == "patterns")
    assert "does not close" in msgs and "padding" in msgs


def test_export_command(built, tmp_path):
    from gp_data.cli.main import main

    name = PT.read_patterns(built)["garment"][0]
    out = tmp_path / f"{name}_specification.json"
    res = CliRunner().invoke(main, ["export", str(built), name, str(out), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["stitches"] == len(_spec(name).stitches)
    d = T.pattern_difference(_spec(name), load_pattern(out))
    assert d["outline_cm"] < 1e-3 and d["stitches"] and d["kinds"], d
    res = CliRunner().invoke(main, ["export", str(built), "nope", str(out)])
    assert res.exit_code == 1 and "no pattern for garment" in res.output and "Traceback" not in res.output
