"""gpdata filter: garment-level criteria from the manifest == row-by-row filtering of the particles."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import DATA

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset
from gp_data.dataset.filter import filter_dataset
from gp_data.dataset.format import VALUE_COLUMNS
from gp_data.dataset.io import sha256_file
from gp_data.dataset.reader import read_garment, read_info
from gp_data.dataset.writer import ColumnStats
from gp_data.errors import GPDataError


@pytest.fixture(scope="module")
def src(tmp_path_factory) -> Path:
    # shard_rows=1: every garment gets a shard of its own, so "shards read" counts garments
    out = tmp_path_factory.mktemp("src") / "ds"
    build_dataset(DATA, out, config=DEFAULT.replace(shard_rows=1), progress=False)
    return out


def all_particles(ds: Path) -> pa.Table:
    return pa.concat_tables(pq.read_table(ds / s["path"]) for s in read_info(ds)["shards"])


def rowwise_keep(ds: Path, bbox, xyz_bbox) -> list[str]:
    """Garments all of whose particle rows lie in the boxes, by testing every row."""
    t = all_particles(ds)
    inside = np.ones(t.num_rows, dtype=bool)
    for box, cols in ((bbox, "uv"), (xyz_bbox, "xyz")):
        if box is not None:
            for i, c in enumerate(cols):
                a = t.column(c).to_numpy()
                inside &= (a >= box[2 * i]) & (a <= box[2 * i + 1])
    g = np.array(t.column("garment").to_pylist())
    names = list(dict.fromkeys(g.tolist()))
    bad = set(g[~inside].tolist())
    return [n for n in names if n not in bad]


def test_bbox_filter_equals_rowwise(src, tmp_path):
    g = pq.read_table(src / "garments.parquet").to_pylist()
    ok = [r for r in g if r["status"] == "ok"]
    assert len(ok) >= 3
    # a box that cuts through the data set: the median garment extents
    bbox = (float(np.median([r["u_min"] for r in ok])), 1e4, -1e4, 1e4)
    xyz_bbox = (-1e4, 1e4, -1e4, float(np.median([r["y_max"] for r in ok])), -1e4, 1e4)
    want = rowwise_keep(src, bbox, xyz_bbox)
    assert 0 < len(want) < len(ok), "the box must keep some garments and drop others"
    out = tmp_path / "f"
    s = filter_dataset(src, out, bbox=bbox, xyz_bbox=xyz_bbox, status="ok")
    got = pq.read_table(out / "garments.parquet").to_pylist()
    assert [r["garment"] for r in got] == want
    # the particle rows are exactly the source rows of the kept garments, in order
    src_rows = pa.concat_tables(read_garment(src, n) for n in want)
    assert all_particles(out).equals(src_rows)
    # only the shards of kept garments were read (one garment per shard here)
    assert s.shards_read == len(want) < s.shards_in
    # manifest rows: source columns kept, placement recomputed and right
    by_name = {r["garment"]: r for r in g}
    for r in got:
        for k in ("split", "input_hash", "n_particles", "u_min", "y_max", "source", "caption"):
            assert r[k] == by_name[r["garment"]][k]
        assert read_garment(out, r["garment"]).equals(read_garment(src, r["garment"]))
    info = read_info(out)
    assert info["filter"]["source_sha256"] == sha256_file(src / "dataset.json")
    assert info["filter"]["criteria"]["bbox"] == list(bbox)
    assert info["counts"]["garments"] == len(want) and info["counts"]["particles"] == src_rows.num_rows
    for sh in info["shards"]:
        assert sha256_file(out / sh["path"]) == sh["sha256"]
    # statistics recomputed over the kept train garments
    cs = ColumnStats()
    for r in got:
        if r["split"] == "train":
            cs.add_table(read_garment(src, r["garment"]))
    assert info["stats"] == cs.to_dict()
    panels = pq.read_table(out / "panels.parquet")
    assert sorted(set(panels.column("garment").to_pylist())) == sorted(want)
    assert panels.num_rows == sum(r["n_panels"] for r in got)


def test_filter_equals_build_of_kept_garments(src, tmp_path):
    """A filtered data set's shards are byte-identical to a build of just the kept folders."""
    g = pq.read_table(src / "garments.parquet").to_pylist()
    ok = [r for r in g if r["status"] == "ok"]
    limit = sorted(r["n_particles"] for r in ok)[len(ok) // 2]
    s = filter_dataset(src, tmp_path / "f", max_particles=limit, status="ok")
    kept = [r for r in ok if r["n_particles"] <= limit]
    assert s.garments == len(kept) > 0
    raw = tmp_path / "raw"
    for r in kept:
        shutil.copytree(DATA / r["source"], raw / r["source"])
    build_dataset(raw, tmp_path / "b", config=DEFAULT.replace(shard_rows=1), progress=False)
    fi, bi = read_info(tmp_path / "f"), read_info(tmp_path / "b")
    assert fi["shards"] == bi["shards"]
    assert fi["stats"] == bi["stats"]
    # the pattern tables travel too: same bytes (sha256) and tensor statistics as the build's
    assert "patterns" in fi and fi["patterns"] == bi["patterns"]


def passes(r, min_particles=None, max_particles=None, split=None, status=None) -> bool:
    def among(v, want):
        return want is None or v in ([want] if isinstance(want, str) else want)

    return ((min_particles is None or r["n_particles"] >= min_particles)
            and (max_particles is None or r["n_particles"] <= max_particles)
            and among(r["split"], split) and among(r["status"], status))


def test_count_split_status_criteria(src, tmp_path):
    g = pq.read_table(src / "garments.parquet").to_pylist()
    ns = sorted(r["n_particles"] for r in g)
    lo, hi = ns[1], ns[-2]
    for k, crit in enumerate([
        {"min_particles": lo, "max_particles": hi},
        {"split": "train"},
        {"split": ["val"], "status": ["ok", "failed"]},
        {"status": "failed"},
        {},
    ]):
        out = tmp_path / f"c{k}"
        filter_dataset(src, out, **crit)
        want = [r["garment"] for r in g if passes(r, **crit)]
        got = pq.read_table(out / "garments.parquet").column("garment").to_pylist()
        assert got == want, crit
    # no criteria: the same particles (and stats) as the source
    assert all_particles(tmp_path / "c4").equals(all_particles(src))
    assert read_info(tmp_path / "c4")["stats"] == read_info(src)["stats"]
    assert read_info(tmp_path / "c4")["stats"]["columns"] == list(VALUE_COLUMNS)


def test_failed_garments_have_no_box_and_refusals(src, tmp_path):
    out = tmp_path / "big"
    filter_dataset(src, out, bbox=(-1e9, 1e9, -1e9, 1e9))
    g = pq.read_table(src / "garments.parquet").to_pylist()
    got = pq.read_table(out / "garments.parquet").column("garment").to_pylist()
    assert got == [r["garment"] for r in g if r["u_min"] is not None]
    with pytest.raises(GPDataError, match="not empty"):
        filter_dataset(src, out, status="ok")
    filter_dataset(src, out, status="ok", overwrite=True)
    with pytest.raises(GPDataError, match="differ"):
        filter_dataset(src, src, overwrite=True)
    with pytest.raises(GPDataError, match="box"):
        filter_dataset(src, tmp_path / "bad", bbox=(0, 1, 2))
    with pytest.raises(GPDataError, match="not a finished"):
        filter_dataset(tmp_path / "nothing", tmp_path / "x")
