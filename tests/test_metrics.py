"""Chamfer / COV / MMD / 1-NNA / EMD on real garment point sets (tests/data/sim draped meshes).

Dense |a| x |b| references are computed here, inside the tests, for sets of at most 200 points.
"""
import itertools
from functools import cache

import numpy as np
import pytest
import trimesh
from conftest import SIM_FIXTURES

from gp_data.analysis import metrics as M


@cache
def _mesh(i):
    """(vertices, faces) as trimesh reads the OBJ (vertices split per texture corner)."""
    f = SIM_FIXTURES[i]
    m = trimesh.load(f / f"{f.name}_sim.obj", process=False)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


@cache
def verts(i):
    """The welded draped vertices (the OBJ's ``v`` lines), cm."""
    f = SIM_FIXTURES[i]
    lines = [ln for ln in (f / f"{f.name}_sim.obj").read_text().splitlines() if ln.startswith("v ")]
    v = np.array([ln.split()[1:4] for ln in lines], dtype=np.float64)
    v.setflags(write=False)
    return v


def dense_chamfer(a, b, squared=True):
    d = np.linalg.norm(a[:, None, :] - b[None, :, :], axis=2)
    if squared:
        d = d * d
    return d.min(1).mean() + d.min(0).mean()


# ----------------------------------------------------------------------------- chamfer
@pytest.mark.parametrize("squared", [True, False])
def test_chamfer_matches_dense_reference(squared):
    rng = np.random.default_rng(0)
    for i, j in [(0, 4), (1, 2), (3, 3)]:
        a = M.resample(verts(i), 200, rng)
        b = M.resample(verts(j), 137, rng)
        assert M.chamfer(a, b, squared=squared) == pytest.approx(dense_chamfer(a, b, squared), rel=1e-12)
        assert M.chamfer(a, b, squared=squared) == M.chamfer(b, a, squared=squared)
    a = M.resample(verts(0), 150, rng)
    assert M.chamfer(a, a) == 0.0
    assert M.chamfer(a, a + [1.0, 0, 0]) > 0
    # the one-sided variant: a subset lies inside its superset
    assert M.one_sided_chamfer(a[:50], a) == 0.0 and M.one_sided_chamfer(a, a[:50]) > 0


def test_pairwise_chamfer_is_the_chamfer_of_every_pair():
    rng = np.random.default_rng(1)
    A = [M.resample(verts(i % 5), 120, rng) for i in range(6)]
    B = [M.resample(verts(i % 5), 90, rng) for i in range(4)]
    d = M.pairwise_chamfer(A, B)
    assert d.shape == (6, 4)
    for i, j in itertools.product(range(6), range(4)):
        assert d[i, j] == pytest.approx(dense_chamfer(A[i], B[j]), rel=1e-12)
    s = M.pairwise_chamfer(A, progress=False)
    assert np.allclose(s, s.T) and np.all(np.diag(s) == 0)
    assert np.allclose(s, M.pairwise_chamfer(A, A))


def test_chamfer_rejects_bad_sets():
    with pytest.raises(ValueError):
        M.chamfer(np.zeros((0, 3)), np.zeros((3, 3)))
    with pytest.raises(ValueError):
        M.chamfer(np.array([[np.nan, 0, 0]]), np.zeros((3, 3)))


# ----------------------------------------------------------------------------- COV / MMD / 1-NNA
def _subsets(garments, per, n, rng):
    """``per`` random ``n``-point subsets of each garment's draped vertices."""
    return [M.resample(verts(g), n, rng) for g in garments for _ in range(per)]


def test_identical_sets_have_full_coverage_and_zero_mmd():
    rng = np.random.default_rng(2)
    sets = _subsets(range(5), 4, 256, rng)
    res = M.generation_metrics(sets, sets)
    assert res["cov"] == 100.0
    assert res["mmd"] == 0.0


def test_two_halves_of_one_distribution_are_indistinguishable():
    rng = np.random.default_rng(3)
    per = 16
    sets = _subsets(range(5), per, 256, rng)
    gen, ref = sets[0::2], sets[1::2]  # each garment contributes 8 subsets to each side
    res = M.generation_metrics(gen, ref)
    # a subset's nearest neighbour is another subset of its garment: 7 of those 15 are on its
    # own side, so 1-NNA is 7/15 = 46.7 % in expectation (binomial noise ~5.6 % over 80 sets)
    assert 30.0 <= res["one_nna"] <= 65.0, res["one_nna"]
    # every generated subset's nearest reference is a subset of the same garment, so coverage
    # is the share of distinct picks among each garment's 8 references (~66 % expected)
    garment = np.repeat(np.arange(5), per // 2)
    assert np.array_equal(garment[np.argmin(res["d_gr"], axis=1)], garment)
    assert 40.0 <= res["cov"] <= 100.0


def test_different_distributions_are_told_apart():
    rng = np.random.default_rng(4)
    gen = _subsets([0, 1], 8, 256, rng)  # shirt, pants
    ref = _subsets([2, 3, 4], 8, 256, rng)  # skirts, dress
    res = M.generation_metrics(gen, ref)
    assert res["one_nna"] == 100.0
    halves = M.generation_metrics(ref[0::2], ref[1::2])
    assert res["mmd"] > 10 * halves["mmd"]
    assert res["cov"] <= 100 * 16 / 24


def test_metric_definitions_on_a_hand_made_matrix():
    # 3 generated x 4 reference sets
    d_gr = np.array([[1.0, 5, 9, 9], [2, 1, 9, 9], [9, 9, 3, 9]])
    assert M.coverage(d_gr) == pytest.approx(100 * 3 / 4)  # argmins 0, 1, 2
    assert M.mmd(d_gr) == pytest.approx((1 + 1 + 3 + 9) / 4)
    d_gg = np.array([[0.0, 0.5, 9], [0.5, 0, 9], [9, 9, 0]])
    d_rr = np.array([[0.0, 9, 9, 9], [9, 0, 9, 9], [9, 9, 0, 0.1], [9, 9, 0.1, 0]])
    # NN: g0->g1 (same), g1->g0 (same), g2->r2 (other), r0->g0 (other), r1->g1 (other),
    # r2->r3 (same), r3->r2 (same): 4 of 7 in their own set
    assert M.one_nna(d_gr, d_gg, d_rr) == pytest.approx(100 * 4 / 7)
    with pytest.raises(ValueError):
        M.one_nna(d_gr, d_gg[:2, :2], d_rr)


# ----------------------------------------------------------------------------- resampling
def test_resample_and_surface_sampling():
    rng = np.random.default_rng(5)
    v = verts(0)
    s = M.resample(v, 500, rng)
    assert s.shape == (500, 3) and len(np.unique(s, axis=0)) == 500  # no replacement
    small = v[:10]
    s = M.resample(small, 25, rng)
    assert s.shape == (25, 3) and {tuple(p) for p in small} == {tuple(p) for p in s}  # nothing lost
    assert np.array_equal(M.resample(v, 64, np.random.default_rng(9)), M.resample(v, 64, np.random.default_rng(9)))
    # area-weighted: a 1 x 1 and a 3 x 1 rectangle (two triangles each)
    verts2 = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [2, 0, 0], [5, 0, 0], [5, 1, 0], [2, 1, 0]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    p = M.sample_surface(verts2, faces, 20000, rng)
    assert np.all((p[:, 1] >= 0) & (p[:, 1] <= 1)) and np.all(p[:, 2] == 0)
    assert np.all((p[:, 0] <= 1) | (p[:, 0] >= 2))
    assert np.mean(p[:, 0] >= 2) == pytest.approx(0.75, abs=0.015)
    assert np.mean(p[p[:, 0] >= 2, 0]) == pytest.approx(3.5, abs=0.03)  # uniform inside
    vv, ff = _mesh(0)
    q = M.sample_surface(vv, ff, 2000, rng)
    assert M.one_sided_chamfer(q, vv, squared=False) < 1.0  # on the 1 cm-resolution mesh


# ----------------------------------------------------------------------------- EMD
def test_emd_exact_matches_brute_force_permutations():
    rng = np.random.default_rng(6)
    a, b = M.resample(verts(0), 7, rng), M.resample(verts(4), 7, rng)
    c = np.linalg.norm(a[:, None] - b[None], axis=2)
    brute = min(c[np.arange(7), list(p)].mean() for p in itertools.permutations(range(7)))
    assert M.emd_exact(a, b) == pytest.approx(brute, rel=1e-12)
    assert M.emd_exact(a, b, p=2) == pytest.approx(
        min((c[np.arange(7), list(p)] ** 2).mean() for p in itertools.permutations(range(7))), rel=1e-12)
    assert M.emd_exact(a, a) == 0.0
    assert M.emd_exact(a, a[::-1]) == 0.0  # order does not matter
    with pytest.raises(ValueError):
        M.emd_exact(a, b[:5])


@pytest.mark.parametrize("pair", [(0, 4), (1, 3)])
def test_emd_sinkhorn_approximates_exact_on_real_sets(pair):
    rng = np.random.default_rng(7)
    a, b = M.resample(verts(pair[0]), 200, rng), M.resample(verts(pair[1]), 200, rng)
    exact = M.emd_exact(a, b)
    approx, info = M.emd_sinkhorn(a, b, return_info=True)
    assert info["marginal_error"] < 1e-3
    # the cost of a (nearly) feasible plan: above the optimum, by < 1 %
    assert exact * (1 - 1e-3) <= approx <= exact * 1.01, (approx, exact)
    # blockwise recomputation of the cost gives the same value as the cached blocks
    blocked = M.emd_sinkhorn(a, b, block=37, cache_bytes=0)
    assert blocked == pytest.approx(approx, rel=1e-9)
    # a larger epsilon is further from exact
    coarse = M.emd_sinkhorn(a, b, eps=10 * info["eps"])
    assert coarse - exact > approx - exact > -1e-3 * exact


def test_emd_sinkhorn_on_similar_sets():
    """Two subsets of one garment: a small EMD; slow convergence at the default eps (documented)."""
    rng = np.random.default_rng(7)
    a, b = M.resample(verts(2), 200, rng), M.resample(verts(2), 200, rng)
    exact = M.emd_exact(a, b)
    approx, info = M.emd_sinkhorn(a, b, return_info=True)
    assert abs(approx / exact - 1) < 0.06 and info["marginal_error"] < 0.05
    conv, info = M.emd_sinkhorn(a, b, eps=3 * info["eps"], max_iter=3000, return_info=True)
    assert info["marginal_error"] < 1e-3 and exact * (1 - 1e-3) <= conv <= exact * 1.03


def test_emd_sinkhorn_handles_unequal_sizes():
    rng = np.random.default_rng(8)
    a = M.resample(verts(0), 120, rng)
    b = np.concatenate([a, a])  # every point twice: a perfect plan costs 0
    assert M.emd_sinkhorn(a, b) < 0.01 * M.emd_sinkhorn(a, M.resample(verts(4), 240, rng))
