"""gp_data.dataset format/io/writer/reader: schemas, deterministic atomic Parquet writing, shard/row-group
boundaries, stats."""
from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import SIM_FIXTURES

from gp_data.dataset.format import LAYOUT, VALUE_COLUMNS, arrow_schema, particle_table
from gp_data.dataset.io import sha256_file, write_json
from gp_data.dataset.reader import read_garment_rows
from gp_data.dataset.writer import ColumnStats, ShardWriter, write_parquet
from gp_data.resources import load_schema
from gp_data.stages.meshio import read_obj


def real_tables(sizes: list[int]) -> list[pa.Table]:
    """Particle tables of the given sizes cut from the real draped meshes (x, y, z = vertices,
    u, v = scaled texture coordinates), so compression sees real coordinates."""
    meshes = [read_obj(f / f"{f.name}_sim.obj") for f in SIM_FIXTURES]
    xyz = np.concatenate([m.vertices for m in meshes]).astype(np.float32)
    uv = np.concatenate([m.uv[: len(m.vertices)] if len(m.uv) >= len(m.vertices) else
                         np.resize(m.uv, (len(m.vertices), 2)) for m in meshes]).astype(np.float32) * 300
    out, k = [], 0
    for i, n in enumerate(sizes):
        idx = (np.arange(n) + k) % len(xyz)
        k += n
        out.append(particle_table(f"g{i:04d}", (idx % 7).astype(np.int16), uv[idx], xyz[idx], idx % 3 == 0))
    return out


def test_arrow_schemas_follow_json_descriptions():
    for name in ("particles", "garments", "panels"):
        doc = load_schema(f"{name}.schema.json")
        s = arrow_schema(name)
        assert s.names == list(doc["properties"]) == doc["required"]
        for f in s:
            t = doc["properties"][f.name]["type"]
            assert f.nullable == (isinstance(t, list) and "null" in t)
    p = arrow_schema("particles")
    assert [str(t) for t in p.types] == ["string", "int16", "float", "float", "float", "float", "float", "bool"]
    # the dataset.json schema is valid JSON Schema
    import jsonschema

    jsonschema.Draft202012Validator.check_schema(load_schema("dataset.schema.json"))


def test_particle_table_values():
    uv = np.array([[1, 2], [3, 4]], np.float32)
    xyz = np.array([[5, 6, 7], [8, 9, 10]], np.float32)
    t = particle_table("rand_X", [0, 3], uv, xyz, [True, False])
    assert t.to_pylist() == [
        {"garment": "rand_X", "panel": 0, "u": 1, "v": 2, "x": 5, "y": 6, "z": 7, "boundary": True},
        {"garment": "rand_X", "panel": 3, "u": 3, "v": 4, "x": 8, "y": 9, "z": 10, "boundary": False}]
    t.validate(full=True)
    assert particle_table("e", np.zeros(0), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, bool)).num_rows == 0


def test_write_parquet_deterministic_and_atomic(tmp_path):
    t = pa.concat_tables(real_tables([3000, 5000]))
    a = write_parquet(tmp_path / "a.parquet", t)
    # the same rows arriving in other chunks give the same bytes
    b = write_parquet(tmp_path / "b.parquet", pa.concat_tables([t.slice(0, 1234), t.slice(1234)]))
    assert (tmp_path / "a.parquet").read_bytes() == (tmp_path / "b.parquet").read_bytes()
    assert a == b and a["sha256"] == sha256_file(tmp_path / "a.parquet") and a["rows"] == 8000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.parquet", "b.parquet"]  # no temp left
    assert pq.read_table(tmp_path / "a.parquet").equals(t)


def test_atomic_json_leaves_no_temp_on_failure(tmp_path):
    p = tmp_path / "x.json"
    write_json(p, {"a": 1})
    with pytest.raises(ValueError):
        write_json(p, {"a": float("nan")})  # not JSON: the old file stays whole
    assert json.loads(p.read_text()) == {"a": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["x.json"]


def greedy(sizes, cap):
    """Independent statement of the boundary rule: start a new block before a garment that would
    take a non-empty block past cap. Returns the block index of every garment."""
    out, k, fill = [], 0, 0
    for n in sizes:
        if fill > 0 and fill + n > cap:
            k, fill = k + 1, 0
        out.append(k)
        fill += n
    return out


def test_shard_and_row_group_boundaries_align_with_garments(tmp_path):
    sizes = [3000, 70000, 10, 60000, 6000, 8000, 1, 65536, 20000, 500]
    tables = real_tables(sizes)
    w = ShardWriter(tmp_path, shard_rows=100_000)
    placed = [w.add(t) for t in tables]
    infos = w.close()
    shard_of = greedy(sizes, 100_000)
    assert [p.shard for p in placed] == [f"particles/part-{k:05d}.parquet" for k in shard_of]
    assert len(infos) == shard_of[-1] + 1
    for s in infos:
        f = pq.ParquetFile(tmp_path / s["path"])
        assert f.metadata.num_rows == s["rows"] and s["sha256"] == sha256_file(tmp_path / s["path"])
        assert f.metadata.num_row_groups == s["row_groups"]
        members = [i for i, p in enumerate(placed) if p.shard == s["path"]]
        groups = greedy([sizes[i] for i in members], LAYOUT["row_group_rows"])
        assert [placed[i].row_group for i in members] == groups
        offs = np.concatenate([[0], np.cumsum([sizes[i] for i in members])[:-1]])
        assert [placed[i].row_offset for i in members] == offs.tolist()
        for i in members:
            p = placed[i]
            got = read_garment_rows(tmp_path, p.shard, p.row_offset, sizes[i])
            assert got.equals(tables[i])
        # row-group statistics let a reader skip to one garment
        for g in range(f.metadata.num_row_groups):
            st = f.metadata.row_group(g).column(0).statistics
            names = [tables[i].column("garment")[0].as_py() for i in members if placed[i].row_group == g]
            assert (st.min, st.max) == (min(names), max(names))
    assert sorted(p.name for p in (tmp_path / "particles").iterdir()) == [f"part-{k:05d}.parquet"
                                                                          for k in range(len(infos))]


def test_shard_writer_abort_leaves_no_half_file(tmp_path):
    w = ShardWriter(tmp_path, shard_rows=10_000)
    for t in real_tables([4000, 5000, 3000]):  # the first shard closes before the third garment
        w.add(t)
    w.abort()
    assert [p.name for p in (tmp_path / "particles").iterdir()] == ["part-00000.parquet"]
    assert pq.ParquetFile(tmp_path / "particles" / "part-00000.parquet").metadata.num_rows == 9000


def test_column_stats_merge():
    tables = real_tables([1719, 3000, 17, 1, 8000])
    cs = ColumnStats()
    for t in tables:
        cs.add_table(t)
    a = np.column_stack([np.concatenate([t.column(c).to_numpy(zero_copy_only=False) for t in tables])
                         .astype(np.float64) for c in VALUE_COLUMNS])
    d = cs.to_dict()
    np.testing.assert_allclose(d["mean"], a.mean(0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(d["std"], a.std(0), rtol=1e-10, atol=1e-12)
    assert d["min"] == a.min(0).tolist() and d["max"] == a.max(0).tolist() and d["n_particles"] == len(a)
    cs2 = ColumnStats()
    for t in tables:
        cs2.add_table(t)
    assert cs2.to_dict() == d  # same order -> same bits
    assert ColumnStats().to_dict()["mean"] == [None] * 6
