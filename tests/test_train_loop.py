"""gp_data.train.train / sample: resume exactness, torchrun (gloo, 2 processes), sampling output."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

torch = pytest.importorskip("torch")

pytest_plugins = ["conftest_train"]  # the session data-set fixture (train_dataset)

from gp_data.analysis.metrics import chamfer
from gp_data.dataset.format import arrow_schema
from gp_data.errors import ConfigError
from gp_data.train.config import SampleConfig, TrainConfig
from gp_data.train.data import GarmentDataset
from gp_data.train.sample import (
    assign_particles,
    interpolate,
    load_run,
    sample,
    slerp,
)
from gp_data.train.train import load_checkpoint, train

REPO = Path(__file__).resolve().parents[1]

CFG = TrainConfig(model="tiny", max_points=256, batch_particles=1024, steps=6, warmup_steps=2, lr=2e-3,
                  ema_decay=0.9, caption_dropout=0.3, split="all", ckpt_every=100, quiet=True, seed=11)


def _log(run):
    rows = [json.loads(ln) for ln in (Path(run) / "log.jsonl").read_text().splitlines()]
    for r in rows:
        r.pop("elapsed_s")
    return rows


def _assert_same_state(a: dict, b: dict):
    assert a.keys() == b.keys()
    for k, va in a.items():
        vb = b[k]
        if isinstance(va, torch.Tensor):
            assert torch.equal(va, vb), k
        elif isinstance(va, dict):
            _assert_same_state(va, vb)
        elif isinstance(va, list | tuple) and va and isinstance(va[0], dict):
            for x, y in zip(va, vb):
                _assert_same_state(x, y)
        else:
            assert va == vb, k


@pytest.fixture(scope="module")
def straight_run(train_dataset, tmp_path_factory):
    out = tmp_path_factory.mktemp("straight") / "run"
    res = train(train_dataset, CFG, out)
    assert res["step"] == CFG.steps and np.isfinite(res["loss"])
    return out


def test_resume_is_bit_identical(train_dataset, straight_run, tmp_path):
    out = tmp_path / "run"
    half = train(train_dataset, CFG, out, stop_at=3)
    assert half["step"] == 3 and load_checkpoint(out / "checkpoints" / "last.pt")["step"] == 3
    with pytest.raises(ConfigError):  # an existing run is never silently overwritten
        train(train_dataset, CFG, out)
    with pytest.raises(ConfigError):  # the maths may not change on resume
        train(train_dataset, CFG.replace(lr=1e-3), out, resume=True)
    # workers may change: the data (and its noise) do not depend on them
    train(train_dataset, CFG.replace(num_workers=2), out, resume=True)
    a, b = _log(straight_run), _log(out)
    assert [r["step"] for r in a] == list(range(1, CFG.steps + 1))
    assert a == b  # bit-identical loss log (losses, grad norms, lr, batch composition)
    ca = load_checkpoint(straight_run / "checkpoints" / "last.pt")
    cb = load_checkpoint(out / "checkpoints" / "last.pt")
    for k in ("model", "ema", "optimizer", "scheduler"):
        _assert_same_state(ca[k], cb[k])
    assert (ca["epoch"], ca["position"]) == (cb["epoch"], cb["position"])
    assert ca["config"] == CFG.to_dict() and ca["dataset_fingerprint"] == cb["dataset_fingerprint"]
    # training moved the weights, and the loss log is not constant (a real run, not a no-op)
    assert len({r["loss"] for r in a}) == len(a)


def test_repeat_draws_every_garment_repeat_times_per_epoch(train_dataset, tmp_path):
    cfg = CFG.replace(repeat=3, steps=60, caption_dropout=0.0)
    res = train(train_dataset, cfg, tmp_path / "run", stop_at=60)
    rows = _log(tmp_path / "run")
    assert rows[-1]["epoch"] >= 1, "the test needs one whole epoch"
    first = [r for r in rows if r["epoch"] == 0]
    assert sum(r["garments"] for r in first) == 3 * res["n_garments"]
    sizes = GarmentDataset(train_dataset, split="all", max_points=cfg.max_points).lengths
    assert sum(r["particles"] for r in first) == 3 * int(sizes.sum())


def test_checkpoint_refuses_another_dataset(train_dataset, straight_run, tmp_path):
    other = tmp_path / "ds"
    other.mkdir()
    for p in train_dataset.rglob("*"):
        if p.is_file():
            (other / p.relative_to(train_dataset)).parent.mkdir(parents=True, exist_ok=True)
            (other / p.relative_to(train_dataset)).write_bytes(p.read_bytes())
    man = json.loads((other / "dataset.json").read_text())
    man["input_root"] = "/elsewhere"
    (other / "dataset.json").write_text(json.dumps(man))
    run = tmp_path / "run"
    run.mkdir()
    (run / "checkpoints").mkdir()
    (run / "checkpoints" / "last.pt").write_bytes((straight_run / "checkpoints" / "last.pt").read_bytes())
    with pytest.raises(ConfigError, match="another data set"):
        train(other, CFG.replace(steps=8), run, resume=True)


def test_torchrun_two_processes_match_one(train_dataset, straight_run, tmp_path):
    cfg_file = tmp_path / "cfg.json"
    cfg_file.write_text(json.dumps({"train": CFG.to_dict()}))
    out = tmp_path / "ddp"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "gp_data.train.train", str(train_dataset), "--config", str(cfg_file), "--out", str(out), "--quiet",
           "--device", "cpu"]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=240, cwd=REPO, check=False)
    assert p.returncode == 0, p.stderr[-3000:]
    one, two = _log(straight_run), _log(out)
    assert len(one) == len(two) == CFG.steps
    for a, b in zip(one, two):
        assert (a["garments"], a["particles"], a["epoch"]) == (b["garments"], b["particles"], b["epoch"])
        assert b["loss"] == pytest.approx(a["loss"], rel=1e-4)
        assert b["grad_norm"] == pytest.approx(a["grad_norm"], rel=1e-3)
    assert any(r["garments"] >= 2 for r in two)  # the steps really were split over the 2 ranks
    ca = load_checkpoint(straight_run / "checkpoints" / "last.pt")["model"]
    cb = load_checkpoint(out / "checkpoints" / "last.pt")
    assert cb["world_size"] == 2
    for k in ca:
        # Adam turns float-summation noise on near-zero gradients into up to ~lr-sized moves of single
        # weights; half an Adam step bounds every weight, and the typical weight agrees to 1e-6.
        d = (cb["model"][k] - ca[k]).abs()
        assert d.max() <= CFG.lr / 2 and d.mean() <= 1e-6, k


def test_sample_writes_shard_schema_and_ply(straight_run, tmp_path):
    out = sample(straight_run, n_points=50, caption="shirt", steps=4, seed=3, cfg_scale=2.0, n_samples=2,
                 out_dir=tmp_path)
    assert out["particles"].shape == (2, 50, 6) and out["particles"].dtype == np.float32
    assert out["boundary"].dtype == bool and out["xyz"].shape == (2, 50, 3)
    t = pq.read_table(out["parquet"])
    assert t.schema.equals(arrow_schema("particles"))
    assert t.num_rows == 100 and set(t.column("garment").to_pylist()) == {"sample_00000", "sample_00001"}
    assert set(t.column("panel").to_pylist()) == {-1}
    np.testing.assert_array_equal(t.column("x").to_numpy()[:50], out["xyz"][0, :, 0])
    np.testing.assert_array_equal(t.column("boundary").to_numpy(zero_copy_only=False)[:50], out["boundary"][0])
    ply = Path(out["ply"][0]).read_bytes()
    head, body = ply.split(b"end_header\n", 1)
    assert b"element vertex 50" in head and len(body) == 50 * (5 * 4 + 4)
    xyz = np.frombuffer(body, dtype=np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rest", "V12")]))
    np.testing.assert_array_equal(xyz["y"], out["xyz"][0, :, 1])
    again = sample(straight_run, n_points=50, caption="shirt", steps=4, seed=3, cfg_scale=2.0, n_samples=2,
                   write=False)
    np.testing.assert_array_equal(again["particles"], out["particles"])
    other = sample(straight_run, n_points=50, caption=None, steps=4, seed=4, write=False)
    assert not np.array_equal(other["particles"][0], out["particles"][0])
    with pytest.raises(ConfigError):
        sample(straight_run, n_points=CFG.max_points + 1, write=False)


def test_untrained_sample_is_the_unnormalised_noise(train_dataset, tmp_path):
    run = tmp_path / "zero"
    train(train_dataset, CFG.replace(steps=0), run)  # step-0 checkpoint: zero-initialised output
    out = sample(run, n_points=30, steps=5, seed=9, write=False)
    r = load_run(run)
    x0 = torch.randn(1, 30, 6, generator=torch.Generator().manual_seed(9)).numpy()
    np.testing.assert_array_equal(out["particles"], r.normalizer.denormalize(x0))


def test_interpolation_endpoints_and_counts(straight_run, tmp_path):
    res = interpolate(straight_run, (40, 60), SampleConfig(caption="pants", steps=4), n_frames=5, seeds=(1, 2),
                      out_dir=tmp_path)
    assert res["counts"] == [40, 45, 50, 55, 60]
    assert [len(f) for f in res["frames"]] == res["counts"]
    a, b = res["endpoints"]
    # frame 0 is sample a and the last frame sample b, up to particle order (equivariant model)
    assert chamfer(res["frames"][0][:, :5], a[:, :5]) < 1e-6
    assert chamfer(res["frames"][-1][:, :5], b[:, :5]) < 1e-6
    assert chamfer(res["frames"][2][:, :5], a[:, :5]) > 1e-4
    assert pq.read_table(res["parquet"]).num_rows == sum(res["counts"])


def test_assignment_dense_vs_sparse_and_slerp():
    rng = np.random.default_rng(0)
    A = [rng.normal(size=(300, 6)) for _ in range(3)]
    perm = rng.permutation(300)[:250]  # b's particle j follows a's particle perm[j] in every state
    B = [a[perm] + 0.3 * rng.normal(size=(250, 6)) for a in A]
    r, c, cost = assign_particles(A, B)
    assert len(r) == 250 and len(set(r)) == 250 and sorted(c) == list(range(250))
    r2, c2, cost2 = assign_particles(A, B, dense_limit=0)  # sparse k-NN matching
    assert len(set(r2)) == 250 and sorted(c2) == list(range(250))
    assert cost - 1e-9 <= cost2 <= cost * 1.02
    assert np.mean(r[np.argsort(c)] == perm) > 0.95  # the planted correspondence is recovered
    za, zb = rng.normal(size=(100, 6)), rng.normal(size=(100, 6))
    np.testing.assert_allclose(slerp(za, zb, 0.0), za, atol=1e-6)
    np.testing.assert_allclose(slerp(za, zb, 1.0), zb, atol=1e-6)
    mid = slerp(za, zb, 0.5)
    assert abs(np.linalg.norm(mid) - np.linalg.norm(za)) < 0.1 * np.linalg.norm(za)
