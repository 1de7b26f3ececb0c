"""Tampered data sets (issue 16, item 2): training refuses every tampering that ``validate`` refuses.

Each case damages a copy of one real build (the 9 fixtures) in one way, some hiding the damage
from the checksums (the file's size and sha256 recorded again in dataset.json). For each:
``validate_dataset`` reports it invalid, and the training loader refuses it with one line.
``gpdata train`` is run on a few of them (one line on stderr, exit 1, no traceback), and a
resumed run whose shard changed since its checkpoint refuses too.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

pytest_plugins = ["conftest_train"]

from gp_data.analysis.validate import validate_dataset
from gp_data.config import DEFAULT
from gp_data.dataset.format import LAYOUT, TABLE_LAYOUT
from gp_data.dataset.io import sha256_file
from gp_data.dataset.writer import write_parquet
from gp_data.errors import GPDataError
from gp_data.train.config import TrainConfig
from gp_data.train.data import GarmentDataset

DATA = Path(__file__).resolve().parent / "data"
TINY = TrainConfig(model="tiny", max_points=256, batch_particles=1024, steps=2, warmup_steps=1, split="all",
                   ckpt_every=1, quiet=True, seed=1)


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    from gp_data.dataset.build import build_dataset

    out = tmp_path_factory.mktemp("tamper") / "ds"
    build_dataset(DATA, out, config=DEFAULT.replace(split_seed=1, max_particles=256), progress=False)
    return out


def _info(ds):
    return json.loads((ds / "dataset.json").read_text())


def _write_info(ds, info):
    (ds / "dataset.json").write_text(json.dumps(info, indent=2))


def _reseal(ds, rel):
    info = _info(ds)
    e = next(e for e in [info["garments"], info["panels"], *info["shards"]] if e["path"] == rel)
    e["bytes"] = (ds / rel).stat().st_size
    e["sha256"] = sha256_file(ds / rel)
    _write_info(ds, info)


def _shard(ds):
    return _info(ds)["shards"][0]["path"]


def _edit_shard(ds, fn):
    """Rewrite the first shard through fn(table) -> table with the writer's settings, resealed."""
    rel = _shard(ds)
    t = pq.read_table(ds / rel)
    write_parquet(ds / rel, fn(t), LAYOUT)
    _reseal(ds, rel)


def _set_col(t, name, values):
    return t.set_column(t.schema.get_field_index(name), t.schema.field(name), pa.array(values, t.schema.field(name).type))


def _edit_garments(ds, fn):
    t = pq.read_table(ds / "garments.parquet")
    write_parquet(ds / "garments.parquet", fn(t), TABLE_LAYOUT)
    _reseal(ds, "garments.parquet")


def _ok_index(t):
    return int(np.flatnonzero(np.array(t.column("status").to_pylist()) == "ok")[0])


# ----------------------------------------------------------------------------- the tamperings
def flip_shard_byte(ds):
    p = ds / _shard(ds)
    b = bytearray(p.read_bytes())
    b[len(b) // 3] ^= 0x01  # inside the data pages: pyarrow still reads it, a value changes
    p.write_bytes(bytes(b))


def nan_resealed(ds):
    def fn(t):
        x = t.column("x").to_numpy().copy()
        x[5] = np.nan
        return _set_col(t, "x", x)

    _edit_shard(ds, fn)


def rows_dropped_resealed(ds):
    _edit_shard(ds, lambda t: t.slice(0, t.num_rows - 10))


def truncated_shard(ds):
    p = ds / _shard(ds)
    p.write_bytes(p.read_bytes()[:-100])


def deleted_shard(ds):
    (ds / _shard(ds)).unlink()


def extra_shard(ds):
    shutil.copyfile(ds / _shard(ds), ds / "particles" / "part-99999.parquet")


def deleted_panels(ds):
    (ds / "panels.parquet").unlink()


def deleted_garments(ds):
    (ds / "garments.parquet").unlink()


def std_zero(ds):
    info = _info(ds)
    info["stats"]["std"][2] = 0.0
    _write_info(ds, info)


def std_scaled(ds):
    info = _info(ds)
    info["stats"]["std"][3] *= 1.001
    _write_info(ds, info)


def mean_nan(ds):
    info = _info(ds)
    info["stats"]["mean"][0] = float("nan")
    (ds / "dataset.json").write_text(json.dumps(info, indent=2, allow_nan=True))


def status_changed(ds):
    def fn(t):
        st = t.column("status").to_pylist()
        st[_ok_index(t)] = "filtered"
        return _set_col(t, "status", st)

    _edit_garments(ds, fn)


def split_changed(ds):
    def fn(t):
        sp = t.column("split").to_pylist()
        i = _ok_index(t)
        sp[i] = "val" if sp[i] == "train" else "train"
        return _set_col(t, "split", sp)

    _edit_garments(ds, fn)


def row_offset_changed(ds):
    def fn(t):
        off = t.column("row_offset").to_numpy().copy()
        off[_ok_index(t)] += 1
        return _set_col(t, "row_offset", off)

    _edit_garments(ds, fn)


def n_particles_changed(ds):
    def fn(t):
        n = t.column("n_particles").to_numpy().copy()
        n[_ok_index(t)] -= 1
        return _set_col(t, "n_particles", n)

    _edit_garments(ds, fn)


def garment_row_duplicated(ds):
    _edit_garments(ds, lambda t: pa.concat_tables([t, t.slice(_ok_index(t), 1)]))


def counts_changed(ds):
    info = _info(ds)
    info["counts"]["particles"] += 1
    _write_info(ds, info)


def shard_rows_changed(ds):
    info = _info(ds)
    info["shards"][0]["rows"] += 1
    _write_info(ds, info)


def dataset_json_truncated(ds):
    p = ds / "dataset.json"
    p.write_text(p.read_text()[:200])


def format_changed(ds):
    info = _info(ds)
    info["format"] = "gp_data/0"
    _write_info(ds, info)


def dataset_json_deleted(ds):
    (ds / "dataset.json").unlink()


def boundary_flipped_resealed(ds):
    def fn(t):
        b = t.column("boundary").to_numpy(zero_copy_only=False).copy()
        b[3] = not b[3]
        return _set_col(t, "boundary", b)

    _edit_shard(ds, fn)


def panel_row_dropped_resealed(ds):
    t = pq.read_table(ds / "panels.parquet")
    write_parquet(ds / "panels.parquet", t.slice(1), TABLE_LAYOUT)
    _reseal(ds, "panels.parquet")


def identical_inputs_edited(ds):
    """dataset.json claims two different garments are identical inputs (the group record is the data set's)."""
    info = _info(ds)
    ids = pq.read_table(ds / "garments.parquet", columns=["garment"]).column("garment").to_pylist()[:2]
    info["duplicates"]["identical_inputs"] = {"groups": 1, "garments": 2, "list": [ids]}
    _write_info(ds, info)


TAMPERINGS = [flip_shard_byte, nan_resealed, rows_dropped_resealed,
              truncated_shard, deleted_shard, extra_shard, deleted_panels, deleted_garments, std_zero, std_scaled,
              mean_nan, status_changed, split_changed, row_offset_changed, n_particles_changed,
              garment_row_duplicated, counts_changed, shard_rows_changed, dataset_json_truncated, format_changed,
              dataset_json_deleted, boundary_flipped_resealed, panel_row_dropped_resealed, identical_inputs_edited]


def test_the_untampered_build_trains(built):
    assert validate_dataset(built, sample=0, progress=False)["ok"]
    assert len(GarmentDataset(built, split="all")) > 0


@pytest.mark.parametrize("tamper", TAMPERINGS, ids=[f.__name__ for f in TAMPERINGS])
def test_training_refuses_what_validate_refuses(built, tmp_path, tamper):
    ds = tmp_path / "ds"
    shutil.copytree(built, ds)
    tamper(ds)
    assert validate_dataset(ds, sample=0, progress=False)["ok"] is False
    with pytest.raises(GPDataError) as info:
        GarmentDataset(ds, split="all")
    assert "\n" not in str(info.value) and str(ds) in str(info.value)


@pytest.mark.parametrize("tamper", [flip_shard_byte, nan_resealed, deleted_panels], ids=lambda f: f.__name__)
def test_gpdata_train_refuses_in_one_line(built, tmp_path, tamper):
    from click.testing import CliRunner

    from gp_data.cli.main import main

    ds = tmp_path / "ds"
    shutil.copytree(built, ds)
    tamper(ds)
    cfg = tmp_path / "tiny.json"
    cfg.write_text(json.dumps({"train": TINY.to_dict()}))
    r = CliRunner().invoke(main, ["train", str(ds), "--config", str(cfg), "--out", str(tmp_path / "run"), "--quiet"])
    assert r.exit_code == 1, r.output
    lines = r.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in r.output, r.output
    assert not (tmp_path / "run" / "checkpoints" / "last.pt").exists()


def test_resume_refuses_a_changed_shard(built, tmp_path):
    from gp_data.train.train import train

    ds = tmp_path / "ds"
    shutil.copytree(built, ds)
    run = tmp_path / "run"
    train(ds, TrainConfig(**{**TINY.to_dict(), "steps": 1}), run)
    flip_shard_byte(ds)  # dataset.json is unchanged: only the shard's bytes tell
    with pytest.raises(GPDataError, match="sha256"):
        train(ds, TINY, run, resume=True)
