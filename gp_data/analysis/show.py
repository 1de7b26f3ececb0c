"""Pictures of garment particles: the packed pattern (u, v) beside the 3D particles (x, y, z).

``draw_garment(uv, xyz, boundary, panel, path_png, title=None)`` works from plain arrays, so it
shows built particles and generated samples alike. It draws on a matplotlib ``Figure`` with the
Agg canvas directly (no pyplot, no global backend switch), and writes the PNG atomically.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from gp_data.dataset.io import atomic_write


def _check(uv, xyz, boundary, panel):
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    boundary = np.asarray(boundary).astype(bool)
    panel = np.asarray(panel).astype(np.int64)
    n = len(uv)
    if uv.shape != (n, 2) or xyz.shape != (n, 3) or boundary.shape != (n,) or panel.shape != (n,):
        raise ValueError(
            f"expected uv (n, 2), xyz (n, 3), boundary (n,), panel (n,); got {uv.shape}, {xyz.shape}, "
            f"{boundary.shape}, {panel.shape}"
        )
    return uv, xyz, boundary, panel


def scatter_upright(ax3, xyz, zoom: float = 1.0, **scatter_kw) -> None:
    """Scatter (n, 3) points, y up, on a matplotlib 3D axis with equal scales.

    matplotlib's 3D axes are z-up: plot (x, -z, y) so the garment stands upright and, seen
    from azimuth -90, its front (+z) faces the viewer.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    ax3.scatter(xyz[:, 0], -xyz[:, 2], xyz[:, 1], **scatter_kw)
    if len(xyz):
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        c, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1.0)
        ax3.set_xlim(c[0] - half, c[0] + half)
        ax3.set_ylim(-c[2] - half, -c[2] + half)
        ax3.set_zlim(c[1] - half, c[1] + half)
    ax3.set_box_aspect((1, 1, 1), zoom=zoom)


def _marker_size(uv: np.ndarray, fig, ax) -> float:
    """Marker area (points^2) so that a particle's dot spans ~70% of the particle spacing."""
    from scipy.spatial import cKDTree

    if len(uv) < 2:
        return 12.0
    d, _ = cKDTree(uv).query(uv, k=2)
    spacing = float(np.median(d[:, 1]))
    span = max(float(np.ptp(uv[:, 0])), float(np.ptp(uv[:, 1])) * 3.0, 1e-6)  # the axis is ~3x wider than tall
    width_pt = fig.get_figwidth() * 72 * ax.get_position().width
    return float(np.clip((0.7 * spacing * width_pt / span) ** 2, 0.5, 40.0))


def draw_garment(uv, xyz, boundary, panel, path_png, title: str | None = None,
                 point_size: float | None = None) -> Path:
    """Draw one garment's particles and write a PNG.

    Parameters
    ----------
    uv : (n, 2) float, cm, packed pattern positions
    xyz : (n, 3) float, cm, 3D positions (y up)
    boundary : (n,) bool, particle on a panel outline (ringed in black on the left)
    panel : (n,) int, panel index (colour)
    path_png : output path (parent folders are created)
    title : optional figure title
    point_size : marker area of a particle (points^2); default: from the particle spacing

    Returns
    -------
    Path of the written PNG.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    uv, xyz, boundary, panel = _check(uv, xyz, boundary, panel)
    colours = panel % 20  # tab20 cycles; neighbouring panel indices get distinct colours
    fig = Figure(figsize=(13, 9.5), dpi=100)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2, 2, height_ratios=(1, 1.25))
    ax = fig.add_subplot(gs[0, :])
    if point_size is None:
        point_size = _marker_size(uv, fig, ax)
    inner = ~boundary
    ax.scatter(uv[inner, 0], uv[inner, 1], c=colours[inner], cmap="tab20", vmin=0, vmax=19, s=point_size,
               linewidths=0)
    # outline particles keep their panel colour, ringed in black, so panels stay readable
    ax.scatter(uv[boundary, 0], uv[boundary, 1], c=colours[boundary], cmap="tab20", vmin=0, vmax=19,
               s=point_size, edgecolors="k", linewidths=0.4)
    ax.set_aspect("equal")
    ax.set_xlabel("u (cm)")
    ax.set_ylabel("v (cm)")
    ax.set_title(f"packed pattern: {len(uv)} particles, {int(boundary.sum())} on outlines (ringed)")

    for k, (azim, name) in enumerate(((-60, "front"), (120, "back"))):
        ax3 = fig.add_subplot(gs[1, k], projection="3d")
        scatter_upright(ax3, xyz, c=colours, cmap="tab20", vmin=0, vmax=19, s=max(point_size, 2.0),
                        linewidths=0, depthshade=True)
        ax3.view_init(elev=12, azim=azim)
        ax3.set_xlabel("x (cm)")
        ax3.set_ylabel("-z (cm)")
        ax3.set_zlabel("y (cm)")
        ax3.set_title(f"3D particles, {name}")
    if title:
        fig.suptitle(title)
    fig.tight_layout()

    path = Path(path_png)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
