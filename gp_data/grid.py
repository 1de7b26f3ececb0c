"""Uniform-grid candidate search in 2D, for many small independent problems at once.

The build path asks "which triangles / segments are near this point" for every panel of a
garment. Answering it with one uniform grid per panel, all panels in the same arrays (a
*group* is a panel), costs a few dozen numpy calls per garment instead of per panel, and
needs no scipy: importing ``scipy.spatial`` (cKDTree) costs a fresh worker ~0.4 s, more than
the whole garment (docs/scale.md). Candidates are exact supersets: a box is listed in every
cell it overlaps, so a point's cell lists every box that contains it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

MAX_CELLS = 2**16
"""Cells over all groups; 16-bit cell keys sort by radix (~10x faster than int64 keys)."""


@dataclass(frozen=True)
class GroupGrid:
    """One uniform grid per group, cells numbered consecutively across groups.

    origin : (G, 2) float64, lower-left corner of each group's grid
    cell : float, cell side (same unit as the coordinates; one for all groups)
    shape : (G, 2) int64, cells along x and y per group
    base : (G + 1,) int64, number of the first cell of each group (``base[-1]``: all cells)
    """

    origin: np.ndarray
    cell: float
    shape: np.ndarray
    base: np.ndarray

    @classmethod
    def cover(cls, lo: np.ndarray, hi: np.ndarray, group: np.ndarray, n_groups: int, cell: float,
              border: int = 0) -> GroupGrid:
        """Grids covering each group's boxes ``lo``..``hi`` (m, 2) plus ``border`` cells on every
        side, with cells of side ``cell`` (enlarged until all grids together have at most
        :data:`MAX_CELLS` cells). A group without boxes gets one cell."""
        g_lo = np.full((n_groups, 2), np.inf)
        g_hi = np.full((n_groups, 2), -np.inf)
        for k in range(2):  # per-group bounds (no reduction over a length-2 axis: slow in numpy)
            np.minimum.at(g_lo[:, k], group, lo[:, k])
            np.maximum.at(g_hi[:, k], group, hi[:, k])
        empty = ~np.isfinite(g_lo[:, 0])
        g_lo[empty], g_hi[empty] = 0.0, 0.0
        span = np.maximum(g_hi - g_lo, 1e-12)
        if not np.isfinite(span).all():
            raise ValueError("grid over non-finite coordinates")
        cell = max(float(cell), float(np.sqrt((span[:, 0] * span[:, 1]).sum() / MAX_CELLS)), 1e-12)
        while True:
            shape = (np.ceil(span / cell) + 1 + 2 * border).astype(np.int64)
            n = shape[:, 0] * shape[:, 1]
            if n.sum() <= MAX_CELLS:
                break
            cell *= 1.25
        base = np.zeros(n_groups + 1, dtype=np.int64)
        np.cumsum(n, out=base[1:])
        return cls(g_lo - border * cell, cell, shape, base)

    def cell_xy(self, points: np.ndarray, group: np.ndarray) -> np.ndarray:
        """(n, 2) int64 cell coordinates of points in their group's grid, unclipped (non-finite
        coordinates give cell 0)."""
        # floor of a true division, not //: numpy's float floor_divide is ~15x slower. Both are
        # monotone in the coordinate, all that the candidate lists need (a box's cells span its
        # points' cells); where a quotient rounds up onto a cell edge, the point lies a rounding
        # error outside its cell, and :meth:`margin` comes out negative: never too large.
        ij = np.floor((points - self.origin[group]) / self.cell)
        return np.nan_to_num(ij, nan=0.0, posinf=0.0, neginf=0.0).astype(np.int64)

    def buckets(self, lo: np.ndarray, hi: np.ndarray, group: np.ndarray):
        """Boxes ``lo[i]``..``hi[i]`` of group ``group[i]`` listed under every cell they overlap
        (clipped to their grid).

        Returns
        -------
        starts : (cells + 1,) int64; items : (k,) int64. The boxes of cell c are
        ``items[starts[c]:starts[c + 1]]``.
        """
        top = self.shape[group] - 1
        i0 = np.clip(self.cell_xy(lo, group), 0, top)
        i1 = np.clip(self.cell_xy(hi, group), 0, top)
        nx = self.shape[group, 0]
        cell_of = self.base[group] + i0[:, 1] * nx + i0[:, 0]
        wx, wy = i1[:, 0] - i0[:, 0] + 1, i1[:, 1] - i0[:, 1] + 1
        mx, my = int(wx.max(initial=1)), int(wy.max(initial=1))
        if mx * my == 1:
            item = np.arange(lo.shape[0])
        elif mx * my <= 16:  # boxes over a few cells: one masked pass per cell offset
            items, cells = [], []
            for dy in range(my):
                for dx in range(mx):
                    sel = np.flatnonzero((wx > dx) & (wy > dy))
                    items.append(sel)
                    cells.append(cell_of[sel] + dy * nx[sel] + dx)
            item, cell_of = np.concatenate(items), np.concatenate(cells)
        else:  # one entry per (box, cell)
            cnt = wx * wy
            item = np.repeat(np.arange(lo.shape[0]), cnt)
            k = np.arange(item.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
            w = wx[item]
            cell_of = cell_of[item] + (k // w) * nx[item] + k % w
        n_cells = int(self.base[-1])
        order = np.argsort(cell_of.astype(np.uint16) if n_cells <= 2**16 else cell_of, kind="stable")
        starts = np.zeros(n_cells + 1, dtype=np.int64)
        np.cumsum(np.bincount(cell_of, minlength=n_cells), out=starts[1:])
        return starts, item[order]

    def pairs(self, points: np.ndarray, group: np.ndarray, starts: np.ndarray, items: np.ndarray,
              ring: int = 0):
        """Every point with every box of its cell, or of the (2 ring + 1)^2 cells around it
        (within its group's grid; a point outside the grid uses the nearest border cell).

        Returns
        -------
        pi : (k,) int64 point index, ascending; it : (k,) int64 box index
        """
        shape = self.shape[group]
        ij = np.clip(self.cell_xy(points, group), 0, shape - 1)
        owner = np.arange(points.shape[0])
        if ring:
            r = np.arange(-ring, ring + 1)
            off = np.stack(np.meshgrid(r, r, indexing="ij"), axis=-1).reshape(-1, 2)
            cij = (ij[:, None, :] + off[None]).reshape(-1, 2)
            owner = np.repeat(owner, off.shape[0])
            shape = shape[owner]
            ok = (cij[:, 0] >= 0) & (cij[:, 0] < shape[:, 0]) & (cij[:, 1] >= 0) & (cij[:, 1] < shape[:, 1])
            owner, ij, shape = owner[ok], cij[ok], shape[ok]
        c = self.base[group[owner]] + ij[:, 1] * shape[:, 0] + ij[:, 0]
        s0 = starts[c]
        cnt = starts[c + 1] - s0
        pi = np.repeat(owner, cnt)
        k = np.arange(pi.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        return pi, items[np.repeat(s0, cnt) + k]

    def margin(self, points: np.ndarray, group: np.ndarray, ring: int) -> np.ndarray:
        """(n,) distance from each point to the border of the (2 ring + 1)^2 cells around its
        own; -1 for a point outside its group's grid."""
        ij = self.cell_xy(points, group)
        lo = self.origin[group] + ij * self.cell
        m = np.minimum(points - lo, lo + self.cell - points)
        shape = self.shape[group]
        inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < shape[:, 0]) & (ij[:, 1] < shape[:, 1])
        return np.where(inside, ring * self.cell + np.minimum(m[:, 0], m[:, 1]), -1.0)


def first_per_group(group: np.ndarray, key: np.ndarray, tie: np.ndarray, n: int) -> np.ndarray:
    """Rows with the smallest ``key`` (then the smallest ``tie``) of each group.

    group : (k,) int64 in [0, n), ascending; key : (k,) float64; tie : (k,) int64
    Returns the row indices, one per group present, in ascending group order (of rows equal
    in group, key and tie, the first).
    """
    best = np.full(n, np.inf)
    np.minimum.at(best, group, key)
    cand = np.flatnonzero(key == best[group])
    low = np.full(n, np.iinfo(np.int64).max)
    np.minimum.at(low, group[cand], tie[cand])
    rows = cand[tie[cand] == low[group[cand]]]
    g = group[rows]
    return rows[np.r_[True, g[1:] != g[:-1]]] if rows.size else rows
