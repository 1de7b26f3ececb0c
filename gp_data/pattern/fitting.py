"""Fitting of recovered outlines: one outline piece -> a GarmentCode edge (line, quadratic, circle arc,
cubic), and one panel's 2D particles -> its rigid 3D placement."""
from __future__ import annotations

import warnings
from math import comb

import numpy as np
from scipy.spatial.transform import Rotation

from gp_data.pattern.curves import arc_geometry
from gp_data.pattern.tensor import arc_from_points

_DENSE = np.linspace(0.0, 1.0, 257)


def _chord_params(p: np.ndarray) -> np.ndarray:
    d = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]
    return d / d[-1] if d[-1] > 0 else np.linspace(0, 1, len(p))


def _bernstein(t: np.ndarray, k: int) -> np.ndarray:
    return np.stack([comb(k, i) * t**i * (1 - t) ** (k - i) for i in range(k + 1)], axis=1)


def _solve_controls(p: np.ndarray, t: np.ndarray, k: int) -> np.ndarray:
    basis = _bernstein(t, k)
    rhs = p - basis[:, :1] * p[0] - basis[:, -1:] * p[-1]
    return np.linalg.lstsq(basis[:, 1:-1], rhs, rcond=None)[0]


def _deviation(p: np.ndarray, full: np.ndarray, k: int):
    """(per-point distance to the densely sampled curve, parameter of the nearest sample)."""
    c = _bernstein(_DENSE, k) @ full
    d = np.linalg.norm(p[:, None] - c[None], axis=2)
    j = np.argmin(d, axis=1)
    return d[np.arange(len(p)), j], _DENSE[j]


def fit_bezier(p: np.ndarray, k: int):
    """Least-squares Bezier of degree k with fixed ends (two rounds of parameter correction).

    p : (m, 2) float64 cm, ordered points from start to end
    Returns (interior controls (k - 1, 2) cm, max deviation cm).
    """
    t = _chord_params(p)
    ctrl = _solve_controls(p, t, k)
    for _ in range(2):
        _, t = _deviation(p, np.vstack([p[0], ctrl, p[-1]]), k)
        t[0], t[-1] = 0.0, 1.0
        ctrl = _solve_controls(p, t, k)
    dev, _ = _deviation(p, np.vstack([p[0], ctrl, p[-1]]), k)
    return ctrl, float(dev.max())


def fit_arc(p: np.ndarray):
    """Circle arc through the end points fitted to p; returns ((radius, large_arc, right), max deviation cm)
    or None when p has too few distinct points."""
    s, e = p[0], p[-1]
    m = len(p)
    q1, q2 = p[m // 3], p[(2 * m) // 3]
    if np.allclose(q1, s) or np.allclose(q2, e):
        return None
    params = arc_from_points(s, e, q1, q2)
    c, r, _, _ = arc_geometry(s, e, *params)
    return params, float(np.abs(np.linalg.norm(p - c, axis=1) - r).max())


def fit_edge(p: np.ndarray, tol: float):
    """Fit one outline piece.

    p : (k, 2) float64 cm, ordered points from start to end vertex
    tol : accept the first model (line, quadratic, arc, cubic) whose worst deviation is < tol (cm)

    Returns
    -------
    (kind, controls (j, 2) absolute cm, circle params or None, max deviation cm); when no model is
    within ``tol``, the one with the smallest deviation.
    """
    s, e = p[0], p[-1]
    d = e - s
    ln = float(np.hypot(*d))
    if len(p) <= 2 or ln == 0:
        return "straight", np.zeros((0, 2)), None, 0.0
    n = np.array([-d[1], d[0]]) / ln
    line_err = float(np.abs((p - s) @ n).max())
    if line_err < tol:
        return "straight", np.zeros((0, 2)), None, line_err
    best = ("straight", np.zeros((0, 2)), None, line_err)
    q, qerr = fit_bezier(p, 2)
    if qerr < tol:
        return "quadratic", q, None, qerr
    if qerr < best[3]:
        best = ("quadratic", q, None, qerr)
    arc = fit_arc(p)
    if arc is not None and arc[1] < tol:
        return "circle", np.zeros((0, 2)), arc[0], arc[1]
    if len(p) >= 4:
        c, cerr = fit_bezier(p, 3)
        if cerr < best[3]:
            best = ("cubic", c, None, cerr)
    if arc is not None and arc[1] < best[3]:
        best = ("circle", np.zeros((0, 2)), arc[0], arc[1])
    return best


def kabsch(local: np.ndarray, xyz: np.ndarray):
    """Proper rotation R (3, 3) and translation T (3,) cm minimising |R·(x, y, 0) + T − xyz|.

    local : (n, 2) float64 cm; xyz : (n, 3) float64 cm
    """
    a = np.c_[local, np.zeros(len(local))]
    ca, cb = a.mean(axis=0), xyz.mean(axis=0)
    h = (a - ca).T @ (xyz - cb)
    u, _, vt = np.linalg.svd(h)
    dd = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    r = vt.T @ np.diag([1.0, 1.0, dd]) @ u.T
    return r, cb - r @ ca


def euler_xyz(r: np.ndarray) -> np.ndarray:
    """GarmentCode Euler angles (3,) degrees of R = Rz·Ry·Rx."""
    with warnings.catch_warnings():  # gimbal lock: scipy picks one of the equivalent triples, which is fine
        warnings.simplefilter("ignore", UserWarning)
        return Rotation.from_matrix(r).as_euler("xyz", degrees=True)
