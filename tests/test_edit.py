"""Objective-guided editing (gp_data.train.edit / objectives): Algorithm 1 on a tiny GPF trained here
on the real fixtures, the torch objectives against gp_data.analysis.metrics, and the observation files."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from conftest_train import make_dataset, one_torch_thread  # noqa: F401  (real fixtures; autouse fixture)

from gp_data.analysis import metrics
from gp_data.analysis import metrics_torch as MT
from gp_data.errors import ConfigError, GarmentError
from gp_data.train import edit as E
from gp_data.train import objectives as O
from gp_data.train import views as V
from gp_data.train.config import TrainConfig
from gp_data.train.data import GarmentDataset
from gp_data.train.sample import load_run, sample, write_ply
from gp_data.train.train import train

N = 256  # particles per edit (the fixtures are built with at most 256)
STEPS = 40


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("edit_data") / "ds", max_points=N)


@pytest.fixture(scope="module")
def run_dir(dataset, tmp_path_factory) -> Path:
    """A tiny GPF trained on the real garments (~13 s on 2 cores): enough of a prior for guidance to act on.

    (With 80 steps the prior is so weak that the one-sided Chamfer guidance is hit or miss.)"""
    cfg = TrainConfig(model="tiny", max_points=N, batch_particles=4 * N, steps=400, warmup_steps=20, lr=3e-3,
                      ema_decay=0.95, caption_dropout=0.2, split="all", ckpt_every=1000, quiet=True, seed=0)
    out = tmp_path_factory.mktemp("edit_run") / "run"
    train(dataset, cfg, out, device="cpu")
    return out


@pytest.fixture(scope="module")
def run(run_dir):
    return load_run(run_dir)


@pytest.fixture(scope="module")
def garments(dataset) -> list[np.ndarray]:
    """Raw particles (n, 6) cm of the real garments built at <= 256 particles (4 of the 5: the 9-panel
    skirt cannot be coarsened that far), in data-set order."""
    ds = GarmentDataset(dataset, split="all", normalize=False)
    return [ds.read(i).astype(np.float64) for i in range(len(ds))]


# ----------------------------------------------------------------------------- objectives
def _real_pair(garments, k=300):
    rng = np.random.default_rng(3)
    a = metrics.resample(garments[0][:, 2:5], k, rng)
    b = metrics.resample(garments[-1][:, 2:5], k, rng)
    return a, b


def test_torch_objectives_match_the_numpy_metrics(garments):
    a, b = _real_pair(garments)
    ta, tb = torch.from_numpy(a), torch.from_numpy(b)
    assert float(MT.chamfer(ta, tb)) == pytest.approx(metrics.chamfer(a, b), rel=1e-12)
    assert float(MT.one_sided_chamfer(ta, tb)) == pytest.approx(metrics.one_sided_chamfer(a, b), rel=1e-12)
    assert float(MT.emd_exact(ta, tb)) == pytest.approx(metrics.emd_exact(a, b), rel=1e-12)
    # blocked nearest neighbours (several blocks) agree with a k-d tree
    from scipy.spatial import cKDTree

    idx, d2 = MT.nearest(ta, tb, block=37)
    dd, _jj = cKDTree(b).query(a)
    np.testing.assert_allclose(d2.numpy(), dd ** 2, rtol=1e-9, atol=1e-9)
    assert (np.linalg.norm(b[idx.numpy()] - a, axis=1) <= dd + 1e-9).all()


def test_sinkhorn_is_close_to_the_exact_emd_on_real_garments(garments):
    a, b = _real_pair(garments)
    exact = metrics.emd_exact(a, b)
    ta, tb = torch.from_numpy(a).float(), torch.from_numpy(b).float()
    approx = float(MT.emd_sinkhorn(ta, tb, rel_eps=1e-3))
    # a feasible plan costs at least the optimum; entropic blur adds a little
    assert exact * (1 - 1e-4) <= approx <= exact * 1.02, (exact, approx)
    # blocked without the cost cache == one cached block
    st1, st2 = MT.SinkhornState(), MT.SinkhornState()
    v1 = float(MT.emd_sinkhorn(ta, tb, block=64, cache_bytes=0, state=st1))
    v2 = float(MT.emd_sinkhorn(ta, tb, state=st2))
    assert v1 == pytest.approx(v2, rel=1e-4)
    # a warm start from the converged potentials needs far fewer iterations
    MT.emd_sinkhorn(ta + 0.01, tb, state=st2)
    assert st2.iterations < st2.history[0] / 3


@pytest.mark.parametrize("p", [1, 2])
def test_sinkhorn_gradient_is_the_fixed_plan_gradient(p):
    g = torch.Generator().manual_seed(0)
    a = torch.randn(40, 3, generator=g, dtype=torch.float64) * 10
    b = torch.randn(30, 3, generator=g, dtype=torch.float64) * 10 + 3
    eps = 2.0 if p == 1 else 40.0  # large enough to converge to 1e-10 in a few hundred iterations
    a1 = a.clone().requires_grad_()
    b1 = b.clone().requires_grad_()
    MT.emd_sinkhorn(a1, b1, eps=eps, p=p, tol=1e-10, max_iter=20000, block=16, cache_bytes=0).backward()
    f, gg, _, err = MT.sinkhorn_potentials(a, b, eps, p, 20000, 1e-10)
    assert err < 1e-9
    a2, b2 = a.clone().requires_grad_(), b.clone().requires_grad_()
    c = torch.cdist(a2, b2) ** p
    plan = torch.exp((f[:, None] + gg[None] - c.detach()) / eps - np.log(40 * 30))
    (plan * c).sum().backward()
    torch.testing.assert_close(a1.grad, a2.grad, rtol=1e-9, atol=1e-12)
    torch.testing.assert_close(b1.grad, b2.grad, rtol=1e-9, atol=1e-12)
    # and it is a descent direction of the entropic EMD itself
    step = a - 0.05 * a1.grad / a1.grad.norm()
    assert float(MT.emd_sinkhorn(step, b, eps=eps, p=p)) < float(MT.emd_sinkhorn(a, b, eps=eps, p=p))


def test_exact_emd_gradient_moves_matched_pairs_together():
    g = torch.Generator().manual_seed(1)
    a = (torch.randn(50, 2, generator=g, dtype=torch.float64) * 5).requires_grad_()
    b = torch.randn(50, 2, generator=g, dtype=torch.float64) * 5
    val, (r, c) = MT.emd_exact(a, b, reduction="sum", return_assignment=True)
    val.backward()
    d = (a.detach()[r] - b[c])
    np.testing.assert_allclose(a.grad[r].numpy(), (d / d.norm(dim=1, keepdim=True)).numpy(), rtol=1e-12)
    with pytest.raises(ValueError):
        MT.emd_exact(a, b[:10])


def test_views_and_projections():
    np.testing.assert_array_equal(O.view_matrix("front"), [[1, 0], [0, 1], [0, 0]])
    np.testing.assert_allclose(O.view_matrix(90.0), O.view_matrix("left"), atol=1e-12)
    np.testing.assert_allclose(O.view_matrix(180.0), O.view_matrix("back"), atol=1e-12)
    np.testing.assert_allclose(O.view_matrix(-90.0), O.view_matrix("right"), atol=1e-12)
    np.testing.assert_allclose(O.view_matrix(0.0, elevation_deg=90.0), O.view_matrix("top"), atol=1e-12)
    P = O.view_matrix(33.0, elevation_deg=20.0)
    np.testing.assert_allclose(P.T @ P, np.eye(2), atol=1e-12)  # orthographic: orthonormal columns
    parts = torch.arange(12.0).reshape(2, 6)
    assert O.Projection.pattern()(parts).tolist() == [[0, 1], [6, 7]]
    assert O.Projection.image()(parts).tolist() == [[2, 3, 4], [8, 9, 10]]
    assert O.Projection.view("back")(parts).tolist() == [[-2, 3], [-8, 9]]
    std = np.array([3.0, 4.0, 1.0, 2.0, 2.0, 1.0])
    assert O.Projection.pattern().scale(std) == pytest.approx(np.sqrt(12.5))
    assert O.Projection.view("front").scale(std) == pytest.approx(np.sqrt(2.5))
    with pytest.raises(ConfigError):
        O.view_matrix("sideways")
    with pytest.raises(ConfigError):
        O.Objective("emd", np.zeros((5, 3)), O.Projection.pattern())  # 3D observation for a 2D projection


# ----------------------------------------------------------------------------- Algorithm 1
def test_unguided_is_exactly_the_plain_sampler(run, run_dir):
    obj = E.make_objective("pointcloud", np.zeros((10, 3)))
    res = E.guided_sample(run, obj, n_points=64, stop_t=-1.0, steps=12, seed=5, n_samples=2)
    ref = sample(run_dir, 64, steps=12, shift=1.0, seed=5, n_samples=2, write=False, run=run)  # edit's grid
    assert np.array_equal(res["particles"], ref["particles"])
    assert res["guided_steps"] == 0 and res["trace"] == []


def test_guided_sampling_is_deterministic(run, garments):
    obj = E.make_objective("complete", garments[1][:60, 2:5])
    a = E.guided_sample(run, obj, n_points=64, stop_t=0.5, steps=10, seed=2, shift=1.0)
    b = E.guided_sample(run, obj, n_points=64, stop_t=0.5, steps=10, seed=2, shift=1.0)
    assert np.array_equal(a["particles"], b["particles"])
    assert a["guided_steps"] == 6  # t = 0, 0.1, ..., 0.5


def _observation(task, g):
    """The observation of each task, cut from a real garment (cm)."""
    xyz, uv = g[:, 2:5], g[:, 0:2]
    if task == "pointcloud":
        return xyz
    if task == "complete":  # the upper half of the garment
        return xyz[xyz[:, 1] > np.median(xyz[:, 1])]
    if task == "pattern":  # the front layout only (u < the back offset)
        return uv[uv[:, 0] < np.median(uv[:, 0])]
    return O.Projection.view("front")(g)  # silhouette points


TASK_RESULTS = {}


@pytest.mark.parametrize("task", ["pointcloud", "complete", "pattern", "silhouette"])
def test_each_task_lowers_its_objective_against_unguided_sampling(run, garments, task):
    g = garments[-1]  # the dress
    res = E.edit(run, _observation(task, g), task=task, n_points=N, stop_t=0.8, steps=STEPS, seed=0, n_samples=8)
    guided, unguided = np.array(res["guided"]["objective"]), np.array(res["unguided"]["objective"])
    TASK_RESULTS[task] = (guided, unguided)
    print(f"{task}: guided {np.round(guided, 2)} unguided {np.round(unguided, 2)} "
          f"({res['objective'].loss}, {'cm' if res['objective'].power == 1 else 'cm^2'})")
    # re-noising makes single samples stochastic: most improve, and the mean clearly does
    assert (guided < unguided).sum() >= 5, (guided, unguided)  # a majority of the 8
    assert guided.mean() < 0.6 * unguided.mean(), (guided, unguided)
    # the guidance loss decreases along the guided window
    tr = res["guided"]["trace"]
    assert np.mean(tr[-1][1]) < np.mean(tr[0][1])


# ----------------------------------------------------------------------------- files
def _ascii_ply(path: Path, xyz: np.ndarray, with_face: bool = True):
    lines = ["ply", "format ascii 1.0", f"element vertex {len(xyz)}", "property float x", "property float y",
             "property float z", "property uchar red"]
    if with_face:
        lines += ["element face 1", "property list uchar int vertex_indices"]
    lines.append("end_header")
    lines += [f"{x} {y} {z} 7" for x, y, z in xyz]
    if with_face:
        lines.append("3 0 1 2")
    path.write_text("\n".join(lines) + "\n")


def test_ply_observations_ascii_and_binary(tmp_path, garments):
    g = garments[0].astype(np.float32)
    p = write_ply(tmp_path / "g.ply", g)  # binary little endian with u, v, boundary
    pts, _info = E.load_observation("pointcloud", p, N)
    np.testing.assert_array_equal(pts, g[:, 2:5].astype(np.float64))
    uv, _ = E.load_observation("pattern", p, N)
    np.testing.assert_array_equal(uv, g[:, 0:2].astype(np.float64))
    _ascii_ply(tmp_path / "a.ply", g[:5, 2:5].astype(np.float64))
    v = E.read_ply_vertices(tmp_path / "a.ply")
    np.testing.assert_allclose(np.stack([v["x"], v["y"], v["z"]], 1), g[:5, 2:5], rtol=1e-6)
    assert (v["red"] == 7).all()
    # big endian binary
    body = b"".join(struct.pack(">fff", *row) for row in g[:4, 2:5])
    (tmp_path / "be.ply").write_bytes(b"ply\nformat binary_big_endian 1.0\nelement vertex 4\nproperty float x\n"
                                      b"property float y\nproperty float z\nend_header\n" + body)
    np.testing.assert_array_equal(E.read_ply_vertices(tmp_path / "be.ply")["y"], g[:4, 3])


def test_bad_observations_raise_garment_errors(tmp_path, garments):
    (tmp_path / "t.ply").write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 9\nproperty float x\n"
                                     b"property float y\nproperty float z\nend_header\n" + b"\0" * 20)
    with pytest.raises(GarmentError) as e:
        E.load_observation("pointcloud", tmp_path / "t.ply", N)
    assert e.value.category == "mesh_parse_error" and e.value.field == "vertex"
    _ascii_ply(tmp_path / "a.ply", garments[0][:5, 2:5])
    with pytest.raises(GarmentError) as e:
        E.load_observation("pattern", tmp_path / "a.ply", N)  # no u, v
    assert e.value.category == "schema_violation" and e.value.field == "u,v"
    with pytest.raises(GarmentError) as e:
        E.load_observation("pointcloud", tmp_path / "missing.ply", N)
    assert e.value.category == "missing_file"
    (tmp_path / "obs.txt").write_text("1 2 3\n")
    with pytest.raises(GarmentError) as e:
        E.load_observation("pointcloud", tmp_path / "obs.txt", N)
    assert e.value.category == "schema_violation"
    with pytest.raises(ConfigError):
        E.load_observation("complete", tmp_path / "x.png", N)


def test_silhouette_png_round_trip(tmp_path, garments):
    from PIL import Image
    from scipy.spatial import cKDTree

    proj = O.Projection.view("front")(garments[-1])
    info = V.write_silhouette(tmp_path / "s.png", proj, resolution=128, view="front")
    pts, rinfo = V.read_silhouette(tmp_path / "s.png", 500, seed=1)
    assert rinfo["bounds"] == pytest.approx(info["bounds"], abs=1e-5) and rinfo["view"] == "front"
    assert rinfo["pixels"] == info["pixels"] and pts.shape == (500, 2)
    left, right, bottom, top = info["bounds"]
    assert (pts[:, 0] >= left).all() and (pts[:, 0] <= right).all()
    assert (pts[:, 1] >= bottom).all() and (pts[:, 1] <= top).all()
    # every sampled point lies within the splat radius (+ a pixel) of the garment's projection
    d, _ = cKDTree(proj).query(pts)
    spacing = np.median(cKDTree(proj).query(proj, k=2)[0][:, 1])
    assert d.max() <= 1.5 * spacing + 2 * max(rinfo["pixel_cm"])
    # an alpha mask (RGBA, transparent background) reads the same; no bounds -> a GarmentError
    m = np.asarray(Image.open(tmp_path / "s.png")) >= 128
    rgba = np.zeros(m.shape + (4,), np.uint8)
    rgba[..., 3] = m * 255
    Image.fromarray(rgba, "RGBA").save(tmp_path / "a.png")
    pa, _ainfo = V.read_silhouette(tmp_path / "a.png", 500, bounds=info["bounds"], seed=1)
    np.testing.assert_allclose(pa, pts, atol=1e-5)  # bounds text holds 6 decimals
    with pytest.raises(GarmentError) as e:
        V.read_silhouette(tmp_path / "a.png", 500)
    assert e.value.category == "schema_violation" and e.value.field == "gp_data:bounds"


def test_edit_from_files_writes_results_and_summary(tmp_path, run_dir, dataset, garments):
    from gp_data.train.evaluate import load_sets

    shard = min((dataset / "particles").glob("*.parquet"))
    ds = GarmentDataset(dataset, split="all", normalize=False)
    out = tmp_path / "pattern"
    s = E.edit_from_files(run_dir, shard, out, task="pattern", n_points=128, stop_t=0.8, steps=12,
                          garment=ds.names[2], seed=3)
    assert s["observation"]["garment"] == ds.names[2]
    assert s["observation"]["n_observed"] == len(garments[2])
    assert json.loads((out / "edit.json").read_text())["objective"] == s["objective"]
    assert s["objective"][0] < s["objective_unguided"][0] and s["ratio"] < 1
    sets = dict(load_sets(out))
    assert set(sets) == {"edit_00000", "unguided_00000"} and sets["edit_00000"].shape == (128, 6)
    assert E.read_ply_vertices(out / "observation.ply")["x"].shape == (len(garments[2]),)

    png = tmp_path / "sil.png"
    V.write_silhouette(png, O.Projection.view("left")(garments[3]), resolution=96, view="left")
    s2 = E.edit_from_files(run_dir, png, tmp_path / "sil", task="silhouette", n_points=96, stop_t=0.8, steps=12,
                           n_samples=2, baseline=False)
    assert s2["view"] == "left" and s2["objective_unguided"] is None and len(s2["objective"]) == 2
    assert s2["observation"]["n_observed"] == 96 and s2["settings"]["emd_method"] == "exact"
    with pytest.raises(ConfigError):
        E.edit_from_files(run_dir, png, tmp_path / "x", task="sculpt", n_points=96)
