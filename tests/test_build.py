"""gpdata build on the real fixtures: contract, determinism, parallel backends, kill -9 + resume."""
from __future__ import annotations

import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import DATA, SIM_FIXTURES, SPEC_FIXTURES, shared_dir

from gp_data.config import DEFAULT
from gp_data.dataset.build import STAGING, build_dataset, discover, split_of
from gp_data.dataset.io import sha256_file
from gp_data.dataset.reader import read_garment, read_info
from gp_data.dataset.writer import ColumnStats
from gp_data.errors import GPDataError
from gp_data.stages.particles import process_garment

REPO = Path(__file__).resolve().parents[1]
RAW = DATA  # tests/data: sim/ (5 draped) + specs/ (4 pattern-only), found recursively
N_FIXTURES = len(SIM_FIXTURES) + len(SPEC_FIXTURES)


def tree(d: Path) -> dict[str, bytes]:
    """Every file under d (relative POSIX path -> bytes)."""
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def assert_same_tree(a: Path, b: Path) -> None:
    ta, tb = tree(a), tree(b)
    assert sorted(ta) == sorted(tb)
    differ = [k for k in ta if ta[k] != tb[k]]
    assert not differ, f"files differ: {differ}"


@pytest.fixture(scope="module")
def ref(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ref") / "ds"
    s = build_dataset(RAW, out, jobs=1, progress=False, chunk_size=2)
    assert s.garments == N_FIXTURES
    return out


# ----------------------------------------------------------------------------- contract
def test_discover_sorted_recursive():
    found = discover(RAW)
    assert [p.name for p in found] == sorted(p.name for p in SIM_FIXTURES + SPEC_FIXTURES)


def test_dataset_contract(ref):
    info = read_info(ref)
    assert set(os.listdir(ref)) == {"dataset.json", "garments.parquet", "panels.parquet", "particles",
                                    "patterns.parquet", "stitches.parquet", "README.md"}
    assert info["config"] == DEFAULT.to_dict()
    assert info["input_root"] == str(RAW.resolve())
    g = pq.read_table(ref / "garments.parquet").to_pylist()
    names = [r["garment"] for r in g]
    assert names == sorted(names) and len(names) == N_FIXTURES
    st = info["counts"]["status"]
    assert st["ok"] + st["filtered"] + st["failed"] == N_FIXTURES
    assert st["ok"] >= 1
    assert info["counts"]["category"] == {
        c: sum(r["category"] == c for r in g) for c in {r["category"] for r in g if r["category"]}}
    # every shard: listed bytes and sha256 are the file's
    total = 0
    for s in info["shards"]:
        p = ref / s["path"]
        assert p.stat().st_size == s["bytes"] and sha256_file(p) == s["sha256"]
        md = pq.ParquetFile(p).metadata
        assert md.num_rows == s["rows"] and md.num_row_groups == s["row_groups"]
        total += s["rows"]
    for key in ("garments", "panels"):
        assert sha256_file(ref / info[key]["path"]) == info[key]["sha256"]
    assert total == info["counts"]["particles"] == sum(r["n_particles"] for r in g if r["status"] == "ok")
    # splits are the hash of the garment's own input (of its id when it has none)
    assert info["duplicates"]["identical_inputs"]["groups"] == 0
    for r in g:
        assert r["split"] == split_of(r["input_hash"] or r["garment"], DEFAULT.split_seed, DEFAULT.val_fraction)
        assert (r["shard"] is None) == (r["status"] != "ok")


def test_rows_contiguous_in_manifest_order_and_equal_pipeline(ref):
    g = pq.read_table(ref / "garments.parquet").to_pylist()
    ok = [r for r in g if r["status"] == "ok"]
    parts = pa.concat_tables(pq.read_table(ref / s["path"]) for s in read_info(ref)["shards"])
    col = parts.column("garment").to_pylist()
    # run-length of the garment column == the ok garments in manifest order
    runs = [col[0]] + [b for a, b in itertools.pairwise(col) if a != b]
    assert runs == [r["garment"] for r in ok]
    for r in ok:
        t = read_garment(ref, r["garment"])
        assert t.num_rows == r["n_particles"]
        assert set(t.column("garment").to_pylist()) == {r["garment"]}
        # the row group holds the whole garment
        pf = pq.ParquetFile(ref / r["shard"])
        rg = pf.metadata.row_group(r["row_group"])
        start = sum(pf.metadata.row_group(k).num_rows for k in range(r["row_group"]))
        assert start <= r["row_offset"] and r["row_offset"] + r["n_particles"] <= start + rg.num_rows
        # bounding boxes and counts are exactly the rows'
        for c in "uvxyz":
            a = t.column(c).to_numpy()
            assert np.float32(r[f"{c}_min"]) == a.min() and np.float32(r[f"{c}_max"]) == a.max()
        assert r["n_boundary"] == int(t.column("boundary").to_numpy(zero_copy_only=False).sum())
    # the shards hold exactly what the pipeline computes
    first = ok[0]
    res = process_garment(RAW / first["source"], DEFAULT)
    t = read_garment(ref, first["garment"])
    np.testing.assert_array_equal(np.column_stack([t.column("u"), t.column("v")]), res.particles.uv)
    np.testing.assert_array_equal(np.column_stack([t.column(c) for c in "xyz"]), res.particles.xyz)
    np.testing.assert_array_equal(t.column("panel").to_numpy(), res.particles.panel)
    np.testing.assert_array_equal(t.column("boundary").to_numpy(zero_copy_only=False), res.particles.boundary)


def test_panels_table(ref):
    g = pq.read_table(ref / "garments.parquet").to_pylist()
    p = pq.read_table(ref / "panels.parquet")
    ok = {r["garment"]: r for r in g if r["status"] == "ok"}
    assert set(p.column("garment").to_pylist()) == set(ok)
    for name, r in ok.items():
        rows = [x for x in p.to_pylist() if x["garment"] == name]
        assert [x["panel"] for x in rows] == list(range(r["n_panels"]))
        assert sum(x["n_particles"] for x in rows) == r["n_particles"]


def test_stats_exact(ref):
    info = read_info(ref)
    g = pq.read_table(ref / "garments.parquet").to_pylist()
    train = [r["garment"] for r in g if r["status"] == "ok" and r["split"] == "train"]
    cols = ["u", "v", "x", "y", "z", "boundary"]
    a = np.column_stack([
        np.concatenate([read_garment(ref, n, columns=[c]).column(c).to_numpy(zero_copy_only=False)
                        .astype(np.float64) for n in train]) for c in cols])
    s = info["stats"]
    assert s["n_particles"] == len(a) and s["columns"] == cols
    np.testing.assert_allclose(s["mean"], a.mean(axis=0), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(s["std"], a.std(axis=0), rtol=1e-10, atol=1e-12)
    assert s["min"] == a.min(axis=0).tolist() and s["max"] == a.max(axis=0).tolist()


def test_parquet_layout(ref):
    s = read_info(ref)["shards"][0]
    md = pq.ParquetFile(ref / s["path"]).metadata
    assert md.schema.to_arrow_schema().names == ["garment", "panel", "u", "v", "x", "y", "z", "boundary"]
    for k in range(md.num_row_groups):
        rg = md.row_group(k)
        for j in range(rg.num_columns):
            c = rg.column(j)
            assert c.compression == "ZSTD"
            if c.path_in_schema in {"u", "v", "x", "y", "z"}:
                assert "BYTE_STREAM_SPLIT" in c.encodings
            if c.path_in_schema == "garment":
                assert not any("DICT" in e for e in c.encodings)
    kv = md.metadata or {}
    assert all(b"time" not in k.lower() for k in kv)  # nothing time-dependent in the footer


# ----------------------------------------------------------------------------- determinism
def test_rerun_byte_identical_and_resume_noop(ref, tmp_path):
    out = tmp_path / "again"
    build_dataset(RAW, out, jobs=1, progress=False, chunk_size=5)  # other chunking, same bytes
    assert_same_tree(ref, out)
    before = tree(out)
    s = build_dataset(RAW, out, resume=True, progress=False)
    assert s.already_built and tree(out) == before


def test_jobs2_and_dask_identical(ref, tmp_path):
    out2 = tmp_path / "jobs2"
    s = build_dataset(RAW, out2, jobs=2, progress=False, chunk_size=1)
    assert s.chunks == N_FIXTURES
    assert_same_tree(ref, out2)

    distributed = pytest.importorskip("distributed")
    with distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                  dashboard_address=None) as cluster:
        out3 = tmp_path / "dask"
        s = build_dataset(RAW, out3, backend="dask", scheduler=cluster.scheduler_address, progress=False,
                          chunk_size=3)
        assert len(s.worker_peak_rss_mb) >= 1
    assert_same_tree(ref, out3)


def test_kill9_then_resume_identical(ref, tmp_path):
    out = tmp_path / "killed"
    code = ("import sys; from gp_data.dataset.build import build_dataset; "
            "build_dataset(sys.argv[1], sys.argv[2], progress=False, chunk_size=1)")
    proc = subprocess.Popen([sys.executable, "-c", code, str(RAW), str(out)], cwd=REPO)
    first = out / STAGING / "chunk-00000.json"
    deadline = time.monotonic() + 120
    while not first.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.005)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert first.exists(), "the build never staged a chunk"
    assert not (out / "dataset.json").exists(), "the build finished before it could be killed"
    with pytest.raises(GPDataError, match="not empty"):
        build_dataset(RAW, out, progress=False)
    s = build_dataset(RAW, out, resume=True, progress=False, chunk_size=4)  # the plan's chunking wins
    assert s.chunks == N_FIXTURES and 1 <= s.chunks_done_before < N_FIXTURES
    assert_same_tree(ref, out)


def test_resume_redoes_torn_staging(ref, tmp_path, monkeypatch):
    """Staged chunks whose files do not agree are redone; stray temp files are ignored."""
    from gp_data.dataset import build

    out = tmp_path / "torn"

    def interrupted(*a, **k):
        raise KeyboardInterrupt  # the build stops after staging every chunk, before assembling

    monkeypatch.setattr(build, "_assemble", interrupted)
    with pytest.raises(KeyboardInterrupt):
        build_dataset(RAW, out, progress=False, chunk_size=2)
    monkeypatch.undo()
    st = out / STAGING
    metas = sorted(st.glob("chunk-*.json"))
    assert len(metas) == (N_FIXTURES + 1) // 2
    metas[0].write_text(metas[0].read_text()[:50])  # torn JSON
    arrow = sorted(st.glob("chunk-*.arrow"))[1]
    arrow.write_bytes(arrow.read_bytes()[:-7])  # torn particle file: sha256 no longer matches
    (st / ".chunk-00002.arrow.tmp-1-deadbeef").write_bytes(b"half")
    s = build_dataset(RAW, out, resume=True, progress=False)
    assert s.chunks_done_before == len(metas) - 2
    assert_same_tree(ref, out)


def test_refusals_and_overwrite(ref, tmp_path):
    out = tmp_path / "ow"
    shutil.copytree(ref, out)
    with pytest.raises(GPDataError, match="not empty"):
        build_dataset(RAW, out, progress=False)
    # a finished data set of another config is not "resumed"
    with pytest.raises(GPDataError, match="another config"):
        build_dataset(RAW, out, config=DEFAULT.replace(split_seed=1), resume=True, progress=False)
    # overwrite replaces a data set, shards of the old one included
    (out / "particles" / "part-00077.parquet").write_bytes(b"old")
    build_dataset(RAW, out, overwrite=True, progress=False, limit=3)
    info = read_info(out)
    assert info["counts"]["garments"] == 3 and info["limit"] == 3
    assert not (out / "particles" / "part-00077.parquet").exists()
    # a folder with foreign files is never overwritten
    (out / "notes.txt").write_text("mine")
    with pytest.raises(GPDataError, match="not part of a gp_data data set"):
        build_dataset(RAW, out, overwrite=True, progress=False)
    assert (out / "dataset.json").exists()
    with pytest.raises(GPDataError, match="backend"):
        build_dataset(RAW, tmp_path / "x", backend="spark", progress=False)


# ----------------------------------------------------------------------------- other readers
def test_duckdb_and_polars_agree_with_manifest(ref):
    duckdb = pytest.importorskip("duckdb")
    pl = pytest.importorskip("polars")
    info = read_info(ref)
    g = pq.read_table(ref / "garments.parquet").to_pylist()
    want = {r["garment"]: r["n_particles"] for r in g if r["status"] == "ok"}
    glob = str(ref / "particles" / "*.parquet")
    con = duckdb.connect()
    assert con.execute(f"select count(*) from read_parquet('{glob}')").fetchone()[0] == info["counts"]["particles"]
    got = dict(con.execute(f"select garment, count(*) from read_parquet('{glob}') group by garment").fetchall())
    assert got == want
    types = dict(con.execute(f"select column_name, column_type from (describe select * from read_parquet('{glob}'))")
                 .fetchall())
    assert types == {"garment": "VARCHAR", "panel": "SMALLINT", "u": "FLOAT", "v": "FLOAT", "x": "FLOAT",
                     "y": "FLOAT", "z": "FLOAT", "boundary": "BOOLEAN"}
    df = pl.scan_parquet(glob).group_by("garment").agg(pl.len().alias("n"), pl.col("u").min().alias("u_min")).collect()
    assert dict(zip(df["garment"].to_list(), df["n"].to_list())) == want
    umin = {r["garment"]: r["u_min"] for r in g if r["status"] == "ok"}
    assert dict(zip(df["garment"].to_list(), df["u_min"].to_list())) == umin


# ----------------------------------------------------------------------------- bad input, duplicates
def test_bad_garment_and_duplicates(tmp_path):
    raw = tmp_path / "raw"
    good, bad = SPEC_FIXTURES[0], SPEC_FIXTURES[1]
    shutil.copytree(good, raw / "a" / good.name)
    shutil.copytree(good, raw / "b" / good.name)  # same name, same content, another folder
    shutil.copytree(SIM_FIXTURES[0], raw / "a" / SIM_FIXTURES[0].name)
    shutil.copytree(bad, raw / "a" / bad.name)
    spec = raw / "a" / bad.name / f"{bad.name}_specification.json"
    spec.write_bytes(spec.read_bytes()[:200])  # truncated JSON
    out = tmp_path / "ds"
    s = build_dataset(raw, out, progress=False)
    g = {r["garment"]: r for r in pq.read_table(out / "garments.parquet").to_pylist()}
    assert list(g) == sorted(g)
    assert set(g) == {good.name, f"{good.name}~2", SIM_FIXTURES[0].name, bad.name}
    assert g[bad.name]["status"] == "failed" and g[bad.name]["category"] == "bad_json"
    assert f"{bad.name}_specification.json" in g[bad.name]["message"]
    assert g[bad.name]["shard"] is None and g[bad.name]["row_offset"] == -1 and g[bad.name]["n_particles"] == 0
    assert s.status["failed"] == 1 and s.category == {"bad_json": 1}
    assert s.failed == [(bad.name, "bad_json", g[bad.name]["message"])]
    for n in (good.name, f"{good.name}~2", SIM_FIXTURES[0].name):
        assert g[n]["status"] == "ok", g[n]["message"]
    a, b = g[good.name], g[f"{good.name}~2"]
    assert (a["source"], b["source"]) == (f"a/{good.name}", f"b/{good.name}")
    assert a["input_hash"] == b["input_hash"] and "duplicate_of" not in a  # the group is dataset.json's record
    assert a["split"] == b["split"] == split_of(a["input_hash"], DEFAULT.split_seed, DEFAULT.val_fraction)
    info = read_info(out)
    assert info["duplicates"]["names"]["list"] == [
        {"name": good.name, "ids": [good.name, f"{good.name}~2"], "sources": [a["source"], b["source"]]}]
    assert info["duplicates"]["identical_inputs"]["list"] == [[good.name, f"{good.name}~2"]]
    assert info["counts"]["category"] == {"bad_json": 1}
    # the two copies hold identical particle rows under their own ids
    ta, tb = read_garment(out, good.name), read_garment(out, f"{good.name}~2")
    assert ta.drop_columns(["garment"]).equals(tb.drop_columns(["garment"]))


def test_identical_inputs_never_straddle_splits(tmp_path):
    """With val_fraction high, every copy gets the split of their common content."""
    raw = tmp_path / "raw"
    good = SPEC_FIXTURES[0]
    for k in range(6):
        shutil.copytree(good, raw / f"c{k}" / good.name)
    ids = [good.name] + [f"{good.name}~{k}" for k in range(2, 7)]
    # a seed under which the ids' own hashes would straddle train and val (so the test can fail)
    seed = next(s for s in range(100) if len({split_of(i, s, 0.5) for i in ids}) == 2)
    cfg = DEFAULT.replace(val_fraction=0.5, split_seed=seed)
    build_dataset(raw, tmp_path / "ds", config=cfg, progress=False)
    g = pq.read_table(tmp_path / "ds" / "garments.parquet").to_pylist()
    assert [r["garment"] for r in g] == ids
    assert {r["split"] for r in g} == {split_of(g[0]["input_hash"], seed, 0.5)}
    assert read_info(tmp_path / "ds")["duplicates"]["identical_inputs"]["list"] == [ids]


def test_stats_chan_merge_is_exact_enough():
    rng = np.random.default_rng(0)
    parts = [rng.normal(50, 30, size=(int(n), 6)).astype(np.float32) for n in rng.integers(100, 5000, 20)]
    cs = ColumnStats()
    for p in parts:
        cs.add_table(pa.table({c: p[:, i] for i, c in enumerate(["u", "v", "x", "y", "z", "boundary"])}))
    a = np.concatenate(parts).astype(np.float64)
    d = cs.to_dict()
    np.testing.assert_allclose(d["mean"], a.mean(0), rtol=1e-13)
    np.testing.assert_allclose(d["std"], a.std(0), rtol=1e-12)


def test_shared_sim_builds(tmp_path):
    raw = shared_dir("garmentcode-sim")
    s = build_dataset(raw, tmp_path / "ds", jobs=2, progress=False)
    assert s.garments == len(discover(raw)) and s.status["ok"] >= 1
    info = read_info(tmp_path / "ds")
    assert json.loads((tmp_path / "ds" / "dataset.json").read_text()) == info


def test_ray_missing_names_the_extra(tmp_path):
    try:
        import ray  # noqa: F401
    except ImportError:
        with pytest.raises(GPDataError, match=r"pip install gp_data\[ray\]"):
            build_dataset(RAW, tmp_path / "r", backend="ray", jobs=2, progress=False)
    else:
        pytest.skip("ray is installed")


def test_progress_bar_reports_done_and_failed(tmp_path, capsys):
    build_dataset(RAW, tmp_path / "p", progress=True, limit=2, chunk_size=1)
    err = capsys.readouterr().err
    assert "2/2" in err and "failed=0" in err and "garment/s" in err
