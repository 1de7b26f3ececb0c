"""gp_data.dataset.reader and io: one reader for every particle source, one dataset.json reader, atomic writes."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from conftest import DATA, SHARED, SIM_FIXTURES

from gp_data.config import DEFAULT
from gp_data.dataset.build import build_dataset
from gp_data.dataset.format import FORMAT, VALUE_COLUMNS, arrow_schema, particle_table
from gp_data.dataset.io import atomic_write, is_temp, write_json
from gp_data.dataset.reader import (
    garment_runs,
    read_garment,
    read_garments,
    read_info,
    read_info_fingerprint,
    read_particles,
    read_rows,
    read_table,
)
from gp_data.dataset.writer import write_parquet
from gp_data.errors import GarmentError
from gp_data.stages.particles import write_garment


@pytest.fixture(scope="module")
def ds(tmp_path_factory):
    out = tmp_path_factory.mktemp("reader") / "ds"
    build_dataset(DATA / "sim", out, config=DEFAULT.replace(shard_rows=1), progress=False)
    return out


def _ok(ds):
    g = read_garments(ds).to_pylist()
    return [r for r in g if r["shard"] is not None]


def test_read_particles_of_a_dataset_equals_its_shard_rows(ds):
    rows = _ok(ds)
    assert len(rows) >= 2 and len({r["shard"] for r in rows}) >= 2  # several shards
    for r in rows:
        p = read_particles(ds, r["garment"])
        t = pq.read_table(ds / r["shard"]).slice(r["row_offset"], r["n_particles"])
        assert p.garment == r["garment"] and len(p) == r["n_particles"] and p.draped == r["draped"]
        np.testing.assert_array_equal(p.uv[:, 1], t.column("v").to_numpy())
        np.testing.assert_array_equal(p.xyz[:, 2], t.column("z").to_numpy())
        np.testing.assert_array_equal(p.boundary, t.column("boundary").to_numpy(zero_copy_only=False))
        np.testing.assert_array_equal(p.panel, t.column("panel").to_numpy())
        assert p.uv.dtype == np.float32 and p.panel.dtype == np.int16
        # the same rows from the shard file itself, and from the whole data set
        assert read_table(ds / r["shard"], r["garment"]).equals(t)
        assert read_garment(ds, r["garment"]).equals(t)
    # default: the first garment with particles, in build order
    assert read_particles(ds).garment == rows[0]["garment"]
    assert read_table(ds).num_rows == sum(r["n_particles"] for r in rows)


def test_read_particles_of_command_outputs(ds, tmp_path):
    # a `gpdata particles` output folder
    s = write_garment(SIM_FIXTURES[0], tmp_path / "one")
    p = read_particles(tmp_path / "one")
    assert p.garment == s["garment"] and len(p) == s["n_particles"]
    ref = read_particles(ds, s["garment"])
    np.testing.assert_array_equal(p.xyz, ref.xyz)
    # a `gpdata sample`-like output: sample.parquet with panel -1, two garments
    (tmp_path / "s").mkdir()
    rng = np.random.default_rng(0)
    tabs = [particle_table(f"sample_{k:05d}", np.full(7, -1), rng.normal(size=(7, 2)), rng.normal(size=(7, 3)),
                           rng.random(7) < 0.5) for k in range(2)]
    write_parquet(tmp_path / "s" / "sample.parquet", pa.concat_tables(tabs))
    q = read_particles(tmp_path / "s", "sample_00001")
    np.testing.assert_array_equal(q.uv, tabs[1].select(["u", "v"]).to_pandas().to_numpy())
    assert (q.panel == -1).all() and read_particles(tmp_path / "s").garment == "sample_00000"


def test_reader_errors_name_file_and_category(ds, tmp_path):
    with pytest.raises(GarmentError) as e:
        read_particles(tmp_path / "nothing")
    assert e.value.category == "missing_file"
    with pytest.raises(GarmentError) as e:
        read_particles(ds, "no_such_garment")
    assert e.value.category == "schema_violation" and e.value.field == "garment"
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(GarmentError) as e:
        read_table(bad)
    assert e.value.category == "schema_violation" and e.value.file == str(bad)


def test_read_info_one_error_type(ds, tmp_path):
    info, fp = read_info_fingerprint(ds)
    assert info == read_info(ds) == json.loads((ds / "dataset.json").read_text()) and info["format"] == FORMAT
    assert info["stats"]["columns"] == list(VALUE_COLUMNS) and len(fp) == 64
    cases = {"missing": (None, "missing_file", None), "notjson": (b"{", "bad_json", None),
             "format": (dict(info, format="other/9"), "schema_violation", "$.format"),
             "stats": (dict(info, stats=dict(info["stats"], mean=[0.0])), "schema_violation", "$.stats.mean")}
    for name, (content, category, field) in cases.items():
        d = tmp_path / name
        d.mkdir()
        if isinstance(content, bytes):
            (d / "dataset.json").write_bytes(content)
        elif content is not None:
            write_json(d / "dataset.json", content)
        with pytest.raises(GarmentError) as e:
            read_info(d)
        assert (e.value.category, e.value.field) == (category, field), name
        assert e.value.file == str(d / "dataset.json")


def test_read_rows_across_row_groups(tmp_path):
    t = particle_table("g", np.arange(1000) % 3, np.random.default_rng(1).normal(size=(1000, 2)),
                       np.zeros((1000, 3)), np.zeros(1000, bool))
    write_parquet(tmp_path / "t.parquet", t, row_group_rows=128)
    pf = pq.ParquetFile(tmp_path / "t.parquet")
    assert pf.metadata.num_row_groups == 8
    for off, n in ((0, 1), (100, 300), (127, 2), (128, 128), (999, 1), (0, 1000)):
        assert read_rows(pf, off, n).equals(t.slice(off, n)), (off, n)


def test_garment_runs_groups_by_first_appearance():
    runs = garment_runs(np.array(["b", "b", "a", "c", "a"], dtype=object))
    assert [(g, r.tolist()) for g, r in runs] == [("b", [0, 1]), ("a", [2, 4]), ("c", [3])]
    assert garment_runs(np.array([], dtype=object)) == []


def test_atomic_write_keeps_old_file_on_error(tmp_path):
    p = tmp_path / "x.bin"
    with atomic_write(p) as tmp:
        tmp.write_bytes(b"one")
    assert p.read_bytes() == b"one"
    with pytest.raises(RuntimeError), atomic_write(p) as tmp:
        tmp.write_bytes(b"half")
        raise RuntimeError("killed")
    assert p.read_bytes() == b"one" and [q.name for q in tmp_path.iterdir()] == ["x.bin"]
    assert not is_temp(p) and is_temp(tmp)


def test_one_particle_schema_everywhere(ds, tmp_path):
    """Shards, `gpdata particles` outputs and samples all carry the schema of format.py."""
    schema = arrow_schema("particles")
    assert pq.read_schema(ds / _ok(ds)[0]["shard"]).equals(schema)
    write_garment(SIM_FIXTURES[1], tmp_path / "p")
    assert pq.read_schema(tmp_path / "p" / "particles.parquet").equals(schema)


def test_no_second_particle_schema_or_format_in_the_library():
    """The format version and the particle columns are declared in format.py only."""
    import gp_data

    root = __import__("pathlib").Path(gp_data.__file__).parent
    hits = []
    for f in root.rglob("*.py"):
        text = f.read_text()
        if f.name != "format.py" and ('"gp_data/1"' in text or 'pa.schema([("garment"' in text):
            hits.append(str(f.relative_to(root)))
    assert hits == []


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED / "gcd-specs").is_dir(), reason="../shared/data not present")
def test_build_is_byte_identical_to_the_reference():
    """benchmarks/build_identity.py: the real garments build to the stored bytes."""
    script = DATA.parent.parent / "benchmarks" / "build_identity.py"
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=600, check=False)
    if r.returncode == 3:  # the reference's library versions are not the installed ones: bytes not comparable
        pytest.skip(r.stdout.strip().splitlines()[-1])
    assert r.returncode == 0, (r.stdout + r.stderr + "\nIf the new bytes are intended (a new column or table), "
                               "store them: python benchmarks/build_identity.py --update")
