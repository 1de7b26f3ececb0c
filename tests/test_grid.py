"""The build path's scipy-free searches against brute force and scipy itself."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components as scipy_components

from gp_data import geometry


@pytest.mark.parametrize("seed", range(20))
def test_connected_components_numbered_like_scipy(seed):
    rng = np.random.default_rng(seed)
    n, m = int(rng.integers(1, 400)), int(rng.integers(0, 500))
    a, b = rng.integers(0, n, m), rng.integers(0, n, m)
    _, want = scipy_components(coo_matrix((np.ones(m), (a, b)), shape=(n, n)), directed=False)
    assert np.array_equal(geometry.connected_components(n, a, b), want)


def test_connected_components_long_path():
    n = 20000
    a = np.arange(n - 1)[::-1]
    assert (geometry.connected_components(n, a, a + 1) == 0).all()


def _brute(p, a, b, pg, sg):
    d = b - a
    t = np.clip(((p[:, None] - a) * d).sum(-1) / (d * d).sum(-1), 0, 1)
    dist = np.linalg.norm(p[:, None] - (a + t[..., None] * d), axis=2)
    dist[pg[:, None] != sg[None, :]] = np.inf
    return dist


@pytest.mark.parametrize("seed", range(30))
def test_nearest_segments_grouped_is_exact(seed):
    """Random segments of very different lengths, points near and far, several groups (one
    without segments): distance, segment and parameter agree with the brute force."""
    rng = np.random.default_rng(seed)
    groups = int(rng.integers(1, 5))
    m, n = int(rng.integers(1, 300)), int(rng.integers(1, 400))
    a = rng.uniform(-10, 10, (m, 2)) * rng.uniform(0.01, 3)
    b = a + rng.normal(0, rng.uniform(0.01, 5), (m, 2))
    p = rng.uniform(-15, 15, (n, 2))
    pg, sg = rng.integers(0, groups + 1, n), rng.integers(0, groups, m)  # group `groups`: no segments
    dist = _brute(p, a, b, pg, sg)
    seg, t, got = geometry.nearest_segments(p, a, b, pg, sg, groups + 1)
    want = dist.min(axis=1)
    has = np.isfinite(want)
    assert np.array_equal(np.isfinite(got), has)
    assert np.allclose(got[has], want[has], atol=1e-12)
    assert np.allclose(dist[np.flatnonzero(has), seg[has]], want[has], atol=1e-12)
    at = a[seg] + t[:, None] * (b[seg] - a[seg])
    assert np.allclose(np.linalg.norm(at - p, axis=1)[has], want[has], atol=1e-9)


def test_hausdorff_grouped_equals_one_by_one():
    rng = np.random.default_rng(3)
    sets = []
    for k in range(4):
        s = np.linspace(0, 2 * np.pi, 40 + 10 * k, endpoint=False)
        a = np.stack([np.cos(s), np.sin(s)], 1) * (5 + k)
        b = a + rng.normal(0, 0.05, a.shape)
        sets.append((a, np.roll(a, -1, 0), b, np.roll(b, -1, 0)))
    one = [geometry.hausdorff_polylines(*x, step=0.5) for x in sets]
    cat = np.concatenate
    grouped = geometry.hausdorff_polylines(
        cat([x[0] for x in sets]), cat([x[1] for x in sets]), cat([x[2] for x in sets]), cat([x[3] for x in sets]),
        0.5, cat([np.full(len(x[0]), i) for i, x in enumerate(sets)]),
        cat([np.full(len(x[2]), i) for i, x in enumerate(sets)]), len(sets))
    assert np.allclose(grouped, one, rtol=0, atol=1e-12)
