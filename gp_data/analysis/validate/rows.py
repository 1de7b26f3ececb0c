"""Row-level integrity checks of the shards (vectorised over a decoded shard's columns) and the
recomputed statistics; :mod:`.integrity` runs them shard by shard."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from gp_data.analysis.validate.common import (
    BBOX_TOL_CM,
    FLOATS,
    Checks,
    Manifest,
    PanelIndex,
    column,
)
from gp_data.dataset.format import VALUE_COLUMNS


def shard_runs(garment_col):
    """Run-length encoding of a string column: (starts, lengths, names) in row order."""
    arr = garment_col.combine_chunks() if isinstance(garment_col, pa.ChunkedArray) else garment_col
    if len(arr) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), []
    ree = pc.run_end_encode(arr)
    ends = column(ree.run_ends).astype(np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    return starts, ends - starts, ree.values.to_pylist()


def diagnose_runs(chk: Checks, shard: str, m: Manifest, exp: np.ndarray, starts, lens, names) -> None:
    """Name what differs between a shard's garment runs and the manifest (a loop over garments)."""
    runs_of: dict[str, list[tuple[int, int]]] = {}
    for s, n, g in zip(starts.tolist(), lens.tolist(), names):
        runs_of.setdefault(g, []).append((s, n))
    expected = {m.garment[i]: (int(m.row_offset[i]), int(m.n_particles[i])) for i in exp}
    for g, runs in runs_of.items():
        if len(runs) > 1:
            where = ", ".join(f"[{s}, {s + n})" for s, n in runs[:4])
            chk.fail("manifest_rows", f"{shard}: rows of garment {g!r} are not contiguous ({len(runs)} runs: {where})", g)
        if g not in expected:
            rows = sum(n for _, n in runs)
            s0 = runs[0][0]
            other = m.index.get(g)
            why = "which garments.parquet does not list" if other is None else \
                f"which garments.parquet places in {m.shard[other]!r} (status {m.status[other]})"
            chk.fail("manifest_rows", f"{shard}: {rows} rows from row {s0} belong to garment {g!r}, {why}; "
                     "these rows are unaccounted for", g)
    for g, (off, n) in expected.items():
        runs = runs_of.get(g)
        if runs is None:
            chk.fail("manifest_rows", f"garment {g!r}: its {n} rows [{off}, {off + n}) are missing from {shard}", g)
        elif len(runs) == 1 and runs[0] != (off, n):
            s, k = runs[0]
            chk.fail("manifest_rows", f"garment {g!r}: garments.parquet says rows [{off}, {off + n}) of {shard}, "
                     f"the shard holds it at [{s}, {s + k})", g)


class Accumulator:
    """Per-garment / per-panel quantities accumulated over the shard pass (for the figures)."""

    def __init__(self, n_garments: int, n_panel_rows: int):
        self.panel_count = np.zeros(n_panel_rows, dtype=np.int64)
        self.panel_box = np.empty((n_panel_rows, 4), dtype=np.float64)  # u_min, u_max, v_min, v_max
        self.panel_box[:, [0, 2]] = np.inf
        self.panel_box[:, [1, 3]] = -np.inf
        self.seen = np.zeros(n_garments, dtype=bool)
        self.rows = 0
        # dataset.json stats are over the ok train rows: count, sum, sum of squares, min, max
        # per STAT column (float64; numpy's pairwise sums keep the error ~1e-15 relative)
        self.st_n = 0
        self.st_sum = np.zeros(len(VALUE_COLUMNS))
        self.st_sq = np.zeros(len(VALUE_COLUMNS))
        self.st_lo = np.full(len(VALUE_COLUMNS), np.inf)
        self.st_hi = np.full(len(VALUE_COLUMNS), -np.inf)
        self.st_nonfinite: set[str] = set()


@dataclass
class ShardRuns:
    """One decoded shard split into its garment runs (what every row-level check reads).

    starts, lens : (r,) int64 first row and length of each run of equal ``garment`` values
    names : r garment names; gi : (r,) int64 manifest row of each run (-1: unknown name)
    same : (r,) bool the run is exactly the manifest's garment (shard, offset, count agree)
    run_of_row : (n_rows,) int64 run of each row; cols : the float value columns present
    """

    shard: str
    t: pa.Table
    starts: np.ndarray
    lens: np.ndarray
    names: list
    gi: np.ndarray
    same: np.ndarray
    run_of_row: np.ndarray
    cols: dict

    def runs_with(self, bad: np.ndarray) -> np.ndarray:
        """(r,) int64: rows flagged in ``bad`` (n_rows,) per run."""
        return np.add.reduceat(bad.astype(np.int64), self.starts)


def _runs(chk: Checks, shard: str, t, m: Manifest) -> ShardRuns:
    """The shard's garment runs against the manifest (naming every mismatch)."""
    starts, lens, names = shard_runs(t.column("garment"))
    exp = np.flatnonzero((m.shard == shard) & (m.n_particles > 0))
    exp = exp[np.argsort(m.row_offset[exp], kind="stable")]
    match = (len(names) == len(exp) and np.array_equal(starts, m.row_offset[exp])
             and np.array_equal(lens, m.n_particles[exp]) and list(m.garment[exp]) == names)
    if not match:
        diagnose_runs(chk, shard, m, exp, starts, lens, names)
    # manifest row of each run (-1: unknown name); counts compared only where the run is the garment
    gi = np.array([m.index.get(g, -1) for g in names], dtype=np.int64)
    same = (gi >= 0)
    same[same] &= (m.shard[gi[same]] == shard) & (m.row_offset[gi[same]] == starts[same]) \
        & (m.n_particles[gi[same]] == lens[same])
    run_of_row = np.repeat(np.arange(len(starts)), lens)
    cols = {c: column(t.column(c)) for c in FLOATS if c in t.column_names}
    return ShardRuns(shard, t, starts, lens, names, gi, same, run_of_row, cols)


def check_shard_content(chk: Checks, shard: str, t, m: Manifest, pidx: PanelIndex | None,
                         panels_ok: np.ndarray, acc: Accumulator) -> None:
    """All row-level checks of one shard's columns (vectorised over rows), in this order: runs
    against the manifest, statistics, nulls and finite values, boundary, counts and boxes, panel
    index (and the per-panel figures)."""
    sr = _runs(chk, shard, t, m)
    acc.seen[sr.gi[sr.same]] = True
    acc.rows += t.num_rows
    if t.num_rows == 0:
        return
    _accumulate_stats(sr, m, acc)
    _check_finite(chk, sr)
    b = _check_boundary(chk, sr)
    _check_counts_and_boxes(chk, sr, b, m)
    _check_panel_index(chk, sr, m, pidx, panels_ok, acc)


def _accumulate_stats(sr: ShardRuns, m: Manifest, acc: Accumulator) -> None:
    """Statistics over the ok train rows (compared with dataset.json stats after the pass)."""
    gsafe = np.maximum(sr.gi, 0)
    train_run = sr.same & (m.status[gsafe] == "ok") & (m.split[gsafe] == "train")
    train_row = train_run[sr.run_of_row]
    n_train = int(train_row.sum())
    if not n_train:
        return
    acc.st_n += n_train
    for k, c in enumerate(VALUE_COLUMNS):
        a = column(sr.t.column(c))[train_row].astype(np.float64)
        if not np.isfinite(a).all():
            acc.st_nonfinite.add(c)
            a = a[np.isfinite(a)]
        if len(a):
            acc.st_sum[k] += a.sum()
            acc.st_sq[k] += np.einsum("i,i->", a, a)  # not np.dot: BLAS threads cost more than they win here
            acc.st_lo[k] = min(acc.st_lo[k], a.min())
            acc.st_hi[k] = max(acc.st_hi[k], a.max())


def _check_finite(chk: Checks, sr: ShardRuns) -> None:
    """No nulls in any column, no NaN/inf in the float columns (naming garment and first row)."""
    shard, t, starts, lens, cols = sr.shard, sr.t, sr.starts, sr.lens, sr.cols
    for c in t.column_names:
        nc = t.column(c).null_count
        if nc:
            chk.fail("finite", f"{shard}: column {c!r} holds {nc} nulls")
    nonfinite = np.zeros(t.num_rows, dtype=bool)
    which = []
    for c, a in cols.items():
        bad = ~np.isfinite(a)
        if bad.any():
            which.append(c)
            nonfinite |= bad
    if not nonfinite.any():
        return
    per = sr.runs_with(nonfinite)
    for r in np.flatnonzero(per):
        rows = np.flatnonzero(nonfinite[starts[r]:starts[r] + lens[r]])
        bad_cols = [c for c in which if not np.isfinite(cols[c][starts[r] + rows]).all()]
        chk.fail("finite", f"{shard}: garment {sr.names[r]!r} has {per[r]} rows with NaN/inf in "
                 f"{'/'.join(bad_cols)} (first at shard row {starts[r] + rows[0]})", sr.names[r])


def _check_boundary(chk: Checks, sr: ShardRuns) -> np.ndarray:
    """``boundary`` only 0/1; returns it as (n_rows,) bool."""
    bcol = sr.t.column("boundary")
    if pa.types.is_boolean(bcol.type):
        return column(bcol).astype(bool)
    raw = column(bcol)
    bad = ~np.isin(raw, (0, 1))
    if bad.any():
        per = sr.runs_with(bad)
        for r in np.flatnonzero(per):
            chk.fail("boundary", f"{sr.shard}: garment {sr.names[r]!r} has {per[r]} boundary values outside {{0, 1}}",
                     sr.names[r])
    return raw == 1


def _check_counts_and_boxes(chk: Checks, sr: ShardRuns, b: np.ndarray, m: Manifest) -> None:
    """Per-garment boundary counts and bounding boxes against the manifest."""
    gi, same, starts, names = sr.gi, sr.same, sr.starts, sr.names
    nb = np.add.reduceat(b.astype(np.int64), starts)
    for r in np.flatnonzero(same & (nb != m.n_boundary[np.maximum(gi, 0)])):
        chk.fail("counts", f"garment {names[r]!r}: garments.parquet n_boundary = {m.n_boundary[gi[r]]}, "
                 f"{sr.shard} holds {nb[r]} boundary rows", names[r])
    for c, a in sr.cols.items():
        lo = np.fmin.reduceat(a, starts).astype(np.float64)  # fmin: a NaN is the finite check's business
        hi = np.fmax.reduceat(a, starts).astype(np.float64)
        for tag, val in (("min", lo), ("max", hi)):
            ref = m.bbox[f"{c}_{tag}"][np.maximum(gi, 0)]
            bad = same & ~(np.abs(val - ref) <= BBOX_TOL_CM)
            for r in np.flatnonzero(bad):
                chk.fail("counts", f"garment {names[r]!r}: garments.parquet {c}_{tag} = {ref[r]:.6g} cm, "
                         f"its rows give {val[r]:.6g} cm", names[r])


def _check_panel_index(chk: Checks, sr: ShardRuns, m: Manifest, pidx: PanelIndex | None,
                       panels_ok: np.ndarray, acc: Accumulator) -> None:
    """``panel`` in [0, n_panels); per-panel particle counts and uv boxes into ``acc``."""
    gi, starts, lens = sr.gi, sr.starts, sr.lens
    panel = column(sr.t.column("panel")).astype(np.int64)
    npan = np.where(gi >= 0, m.n_panels[np.maximum(gi, 0)], np.iinfo(np.int64).max)
    bad = (panel < 0) | (panel >= npan[sr.run_of_row])
    if bad.any():
        per = sr.runs_with(bad)
        for r in np.flatnonzero(per):
            seg = panel[starts[r]:starts[r] + lens[r]]
            chk.fail("panel_index", f"garment {sr.names[r]!r}: {per[r]} rows of {sr.shard} have a panel index "
                     f"outside [0, {npan[r]}) (seen {int(seg.min())}..{int(seg.max())})", sr.names[r])
    if pidx is None:
        return
    # global panels.parquet row of every particle (only garments whose panel table is sound)
    usable = sr.same & panels_ok[np.maximum(gi, 0)] & (gi >= 0)
    base_row = np.where(usable, pidx.start[np.maximum(gi, 0)], -1)[sr.run_of_row]
    keep = (base_row >= 0) & ~bad
    prow = pidx.order[base_row[keep] + panel[keep]]
    acc.panel_count += np.bincount(prow, minlength=len(acc.panel_count))
    u, v = sr.cols.get("u"), sr.cols.get("v")
    if u is not None and v is not None:
        uk, vk = u[keep].astype(np.float64), v[keep].astype(np.float64)
        fin = np.isfinite(uk) & np.isfinite(vk)
        np.minimum.at(acc.panel_box[:, 0], prow[fin], uk[fin])
        np.maximum.at(acc.panel_box[:, 1], prow[fin], uk[fin])
        np.minimum.at(acc.panel_box[:, 2], prow[fin], vk[fin])
        np.maximum.at(acc.panel_box[:, 3], prow[fin], vk[fin])


def check_stats(chk: Checks, stats: dict, acc: Accumulator, with_rows: np.ndarray, m: Manifest) -> None:
    """dataset.json ``stats`` equal the statistics of the ok train rows recomputed from the shards.

    A column holding NaN/inf has no meaningful statistics; it is left to the ``finite`` check
    (which names the rows) instead of failing here too.
    """
    if not stats:
        chk.fail("stats", "dataset.json has no stats")
        return
    # only meaningful when every ok train garment's rows were read
    train = with_rows[(m.status[with_rows] == "ok") & (m.split[with_rows] == "train")]
    if not acc.seen[train].all():
        chk.skip("stats", "the rows of some train garments could not be read")
        return
    n = acc.st_n
    if stats.get("n_particles") != n:
        chk.fail("stats", f"dataset.json stats.n_particles = {stats.get('n_particles')}, the shards hold {n} ok "
                 "train rows")
        return
    cols = stats.get("columns") or list(VALUE_COLUMNS)
    if list(cols) != list(VALUE_COLUMNS):
        chk.fail("stats", f"dataset.json stats.columns = {cols}, expected {list(VALUE_COLUMNS)}")
        return
    if n == 0:
        if any(v is not None for key in ("mean", "std", "min", "max") for v in stats.get(key) or []):
            chk.fail("stats", "dataset.json stats hold values but there are no ok train rows")
        return
    mean = acc.st_sum / n
    std = np.sqrt(np.maximum(acc.st_sq / n - mean * mean, 0.0))
    want = {key: np.array([np.nan if v is None else v for v in stats.get(key) or [None] * len(cols)], dtype=np.float64)
            for key in ("mean", "std", "min", "max")}
    got = {"mean": mean, "std": std, "min": acc.st_lo, "max": acc.st_hi}
    # mean/std: different (exact) summation orders agree to ~1e-12 relative; min/max are float32 values
    tol = {"mean": 1e-7, "std": 1e-6, "min": 0.0, "max": 0.0}
    for key in ("mean", "std", "min", "max"):
        for k, c in enumerate(cols):
            if c in acc.st_nonfinite:
                continue
            w, g = want[key][k], got[key][k]
            if not abs(w - g) <= tol[key] * max(1.0, abs(g)):
                chk.fail("stats", f"dataset.json stats.{key}[{c}] = {float(w)!r}, the ok train rows give "
                         f"{float(g)!r}")
    skipped = sorted(acc.st_nonfinite)
    chk.note("stats", f"mean/std/min/max of {n} ok train rows match dataset.json"
             + (f" (not compared for {', '.join(skipped)}: non-finite values)" if skipped else ""))
