"""gp_data.train.evaluate: COV / MMD / 1-NNA and the pattern round trip, end to end on real files.

(The metric definitions themselves are tested in tests/test_metrics.py.)"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

from conftest_train import make_dataset, one_torch_thread  # noqa: F401  (real fixtures; autouse fixture)

from gp_data.errors import GarmentError
from gp_data.pattern.recover import recover_panels
from gp_data.train.config import TrainConfig
from gp_data.train.evaluate import evaluate_sets, load_sets, pattern_stats
from gp_data.train.sample import sample, write_ply
from gp_data.train.train import train


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("eval_data") / "ds", max_points=512)


@pytest.fixture(scope="module")
def sets(dataset):
    return load_sets(dataset)


def test_a_data_set_against_itself(dataset, sets):
    r = evaluate_sets(dataset, dataset, n_points=512, progress=False, split="all")
    assert r["n_generated"] == r["n_reference"] == len(sets) >= 4
    # every set's nearest reference is its twin at distance 0: full coverage, zero MMD, and the
    # 1-NN classifier is always wrong (the twin is in the other set)
    assert r["cov"] == 100.0 and r["mmd"] == 0.0 and r["one_nna"] == 0.0
    assert r["pattern"]["generated"] == r["pattern"]["reference"]
    pg = r["pattern"]["generated"]
    counts = [len(recover_panels(p[:, 0:2], p[:, 5] >= 0.5)) for _, p in sets]
    assert pg["n_panels"] == pytest.approx(np.mean(counts))
    assert sum(pg["n_panels_hist"].values()) == len(sets) and pg["garments_with_boundary"] == 1.0
    assert 0 < pg["boundary_fraction"] < 1 and pg["panels_with_boundary"] > 0.5


def test_a_shard_file_reads_the_same_sets(dataset, sets):
    shard = min((dataset / "particles").glob("*.parquet"))
    got = load_sets(shard)
    assert [n for n, _ in got] == [n for n, _ in sets]
    for (_, a), (_, b) in zip(got, sets):
        np.testing.assert_array_equal(a, b)
    sub = load_sets(shard, max_sets=2, seed=4)
    names = [n for n, _ in got]
    assert len(sub) == 2 and [n for n, _ in sub] == sorted((n for n, _ in sub), key=names.index)  # source order
    assert [n for n, _ in sub] == [n for n, _ in load_sets(shard, max_sets=2, seed=4)]


def _variants(sets, k: int, rng, scale: float = 1.0):
    """k sets drawn from one distribution: a random real garment, resampled, turned and moved a little."""
    out = []
    for i in range(k):
        name, p = sets[rng.integers(len(sets))]
        q = p[rng.choice(len(p), size=int(0.8 * len(p)), replace=False)].copy()
        a = np.deg2rad(rng.uniform(-4, 4))
        c, s = np.cos(a), np.sin(a)
        xz = q[:, [2, 4]] @ np.array([[c, s], [-s, c]])
        q[:, 2], q[:, 4] = xz[:, 0], xz[:, 1]
        q[:, 2:5] = q[:, 2:5] * scale + rng.normal(0, 0.5, 3)
        out.append((f"{name}_v{i:03d}", q))
    return out


def test_two_halves_of_one_distribution_and_a_different_one(tmp_path, sets):
    rng = np.random.default_rng(0)
    gen, ref = _variants(sets, 16, rng), _variants(sets, 16, rng)
    # generated: one Parquet file with a garment column; reference: a folder of PLY files
    t = pa.table({"garment": np.repeat([n for n, _ in gen], [len(p) for _, p in gen]),
                  **{c: np.concatenate([p[:, j] for _, p in gen]).astype(np.float32)
                     for j, c in enumerate("uvxyz")},
                  "boundary": np.concatenate([p[:, 5] for _, p in gen]) >= 0.5})
    pq.write_table(t, tmp_path / "gen.parquet")
    (tmp_path / "ref").mkdir()
    for name, p in ref:
        write_ply(tmp_path / "ref" / f"{name}.ply", p.astype(np.float32))
    same = evaluate_sets(tmp_path / "gen.parquet", tmp_path / "ref", n_points=512, progress=False)
    assert same["n_generated"] == same["n_reference"] == 16
    print("halves", {k: same[k] for k in ("cov", "mmd", "one_nna")})
    assert 25.0 <= same["one_nna"] <= 75.0, same
    assert same["cov"] >= 40.0
    # the same garments 25 % larger: told apart, poorly covered, far worse MMD
    big = evaluate_sets(_variants(sets, 16, np.random.default_rng(1), scale=1.25), ref, n_points=512,
                        progress=False)
    print("scaled", {k: big[k] for k in ("cov", "mmd", "one_nna")})
    assert big["one_nna"] >= 90.0 and big["cov"] < same["cov"] and big["mmd"] > 3 * same["mmd"], (big, same)


def test_sample_outputs_and_bare_point_clouds(tmp_path, dataset):
    cfg = TrainConfig(model="tiny", max_points=512, batch_particles=2048, steps=0, split="all", quiet=True)
    train(dataset, cfg, tmp_path / "run", device="cpu")  # steps=0: an initialised run
    out = tmp_path / "samples"
    sample(tmp_path / "run", 200, steps=3, n_samples=3, out_dir=out)  # sample.parquet + 3 PLY files
    got = load_sets(out)
    assert [n for n, _ in got] == [f"sample_{k:05d}" for k in range(3)]  # the PLYs are not read twice
    r = evaluate_sets(out, dataset, n_points=256, progress=False, split="all")
    assert r["n_generated"] == 3 and r["pattern"]["generated"]["garments"] == 3
    # xyz-only sets count for the 3D metrics and are skipped by the pattern figures
    xyz = [p[:, 2:5] for _, p in got]
    r2 = evaluate_sets(xyz, out, n_points=256, progress=False)
    assert r2["mmd"] == 0.0 and r2["pattern"]["generated"] == {"garments": 0, "skipped": 3}
    assert pattern_stats(got)["garments"] == 3


def test_bad_sources(tmp_path):
    with pytest.raises(GarmentError) as e:
        load_sets(tmp_path / "nope")
    assert e.value.category == "missing_file"
    (tmp_path / "empty").mkdir()
    pq.write_table(pa.table({"garment": ["a"], "panel": [0]}), tmp_path / "empty" / "panels.parquet")
    with pytest.raises(GarmentError) as e:
        load_sets(tmp_path / "empty")  # panels.parquet is not a particle file
    assert e.value.category == "missing_file"
    with pytest.raises(GarmentError) as e:
        load_sets(tmp_path / "empty" / "panels.parquet")
    assert e.value.category == "schema_violation" and e.value.field == "x,y,z"


def test_paper_convention_is_metres_at_8192_points(dataset):
    """The default is the paper's scale: metres (MMD ×10³ as Table 1 prints it), 8,192 points; ``cm``
    differs only by the unit (1 m² = 10⁴ cm²), COV and 1-NNA not at all."""
    sets = load_sets(dataset)
    half = len(sets) // 2
    gen, ref = sets[:half], sets[half:]
    paper = evaluate_sets(gen, ref, progress=False, pattern=False)
    assert paper["convention"] == "paper" and paper["n_points"] == 8192 and paper["mmd_unit"] == "m^2"
    assert paper["mmd_x1e3"] == pytest.approx(1e3 * paper["mmd"])
    cm = evaluate_sets(gen, ref, n_points=8192, progress=False, pattern=False, convention="cm")
    assert cm["mmd"] == pytest.approx(1e4 * paper["mmd"], rel=1e-9)
    assert (cm["cov"], cm["one_nna"]) == (paper["cov"], paper["one_nna"])
    # different real garments sit at the magnitude of the paper's Table 1 (MMD ×10³ between 1 and 50)
    assert 1.0 < paper["mmd_x1e3"] < 50.0, paper["mmd_x1e3"]
    with pytest.raises(ValueError):
        evaluate_sets(gen, ref, progress=False, convention="inch")
