"""``validate_dataset``: check a built data set and describe it (JSON report, optional HTML).

Three passes, cheapest first:

1. **Integrity** (every garment, every shard). ``dataset.json`` is present and well formed;
   each file's size and sha256 match ``dataset.json``; each shard's schema and row count
   match; the manifest (``garments.parquet``) accounts for every shard row exactly: the
   run-length encoding of a shard's ``garment`` column must equal the manifest's
   ``(name, row_offset, n_particles)`` list for that shard, which proves at once that every
   garment's rows exist, are contiguous and in range, and that no row is unaccounted for.
   Then, from the same column-wise read: no NaN/inf, no nulls, ``boundary`` only 0/1,
   ``panel`` in ``[0, n_panels)`` with a ``panels.parquet`` row for every panel, the
   manifest's counts and bounding boxes equal the rows', splits are disjoint and no
   ``input_hash`` is in both train and val. Everything is numpy over whole columns; Python
   loops run over shards and, on a mismatch only, over the garments of a shard.
2. **Geometry** on a seeded sample of ok garments (``sample=0``: all). With the sources
   reachable (``source_root`` or ``dataset.json``'s ``input_root`` + ``garments.source``):
   each panel's exact outline (:func:`gp_data.pattern.curves.panel_outline`) is placed with the
   stored placement; placed outlines must not overlap (pairwise intersection area, STRtree
   candidates), every particle must lie inside its own panel's outline (placement undone
   with :meth:`Placement.invert`), and the lifted 3D points must lie on the panel's draped
   triangles (re-ingested with :func:`gp_data.stages.ingest.load_garment`; rigid garments: on the
   rigid placement of the panel). Without the sources, panel regions are rebuilt from the
   particles (alpha shape of a Delaunay triangulation) and no particle may fall inside
   another panel's region.
3. **Recovery** on the same sample: :func:`gp_data.pattern.recover.recover_panels` on (u, v,
   boundary), scored against the true placed outlines with
   :func:`gp_data.pattern.recover.score_recovery`.

The report's ``ok`` is True iff no integrity check failed (the CLI's exit code); geometry
and recovery problems are listed in ``failures`` and in the HTML report but do not make a
data set invalid on their own.
"""
from __future__ import annotations

import json
import math
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa

from gp_data.config import DEFAULT, BuildConfig
from gp_data.dataset.format import FORMAT, PARTICLE_COLUMNS, VALUE_COLUMNS, arrow_schema
from gp_data.dataset.io import sha256_file, write_bytes
from gp_data.dataset.reader import read_garment_rows
from gp_data.dataset.writer import validate_info
from gp_data.errors import ConfigError, GPDataError

# What reading a damaged Parquet file can raise (pyarrow's errors derive from these).
_READ_ERRORS = (pa.ArrowException, OSError, ValueError, KeyError, IndexError, TypeError, NotImplementedError)

# Particle float columns and the columns of dataset.json ``stats`` (docs/dataset-format.md).
FLOATS = ("u", "v", "x", "y", "z")

# Tolerance of the geometry checks (cm): the outline polyline is a chord approximation of the
# exact curves (sagitta of a 0.5 cm chord on a 5 cm radius: 0.006 cm) and positions are
# float32 (~1e-5 relative, ~0.003 cm at 300 cm from the origin); 0.05 cm is well above both
# and far below the particle spacing (~2.5 cm).
GEOM_TOL_CM = 0.05

# Two placed outlines whose intersection exceeds this area (cm^2) overlap. Packed panels are
# 2 * padding_cm apart, so any real overlap is far larger; this only absorbs GEOS round-off.
OVERLAP_TOL_CM2 = 1e-6

# Bounding boxes in garments.parquet are float32 copies of float32 extremes: they must be
# equal; the tolerance only covers a builder that rounds a float64 extreme to float32.
BBOX_TOL_CM = 1e-3

# Without the sources, a panel's region is the union of the Delaunay triangles of its
# particles whose edges are all shorter than ALPHA_FACTOR x the particle spacing.
ALPHA_FACTOR = 2.5

# Failures kept per check (the counts in the messages are always complete).
MAX_FAILURES_PER_CHECK = 200


# ----------------------------------------------------------------------------- helpers
class _Checks:
    """Collects integrity checks: name -> {"ok", "message"} plus the per-item failures."""

    def __init__(self):
        self.checks: dict[str, dict] = {}
        self.problems: dict[str, list[tuple[str | None, str]]] = {}
        self.counts: Counter = Counter()

    def declare(self, *names: str) -> None:
        for n in names:
            self.checks.setdefault(n, {"ok": True, "message": ""})
            self.problems.setdefault(n, [])

    def fail(self, check: str, message: str, garment: str | None = None) -> None:
        self.declare(check)
        self.checks[check]["ok"] = False
        self.counts[check] += 1
        if len(self.problems[check]) < MAX_FAILURES_PER_CHECK:
            self.problems[check].append((garment, message))

    def note(self, check: str, message: str) -> None:
        """Set the summary message of a passing check (a failing one keeps its problems)."""
        self.declare(check)
        if self.checks[check]["ok"]:
            self.checks[check]["message"] = message

    def skip(self, check: str, why: str) -> None:
        """A check that could not run fails: an unreadable input is never 'valid'."""
        self.fail(check, f"not run: {why}")

    def finish(self) -> tuple[dict, list]:
        failures = []
        for name, c in self.checks.items():
            probs = self.problems.get(name, [])
            if not c["ok"]:
                n = self.counts[name]
                head = "; ".join(m for _, m in probs[:3])
                more = f" (+{n - 3} more)" if n > 3 else ""
                c["message"] = head + more
                failures.extend({"kind": "integrity", "check": name, "garment": g, "message": m} for g, m in probs)
            elif not c["message"]:
                c["message"] = "ok"
        return self.checks, failures


def _config_of(info: dict) -> BuildConfig:
    """The BuildConfig a data set was built with (defaults for keys this version lacks)."""
    raw = dict(info.get("config") or {})
    known = set(DEFAULT.to_dict())
    try:
        return BuildConfig.from_dict({k: v for k, v in raw.items() if k in known})
    except (ConfigError, TypeError, ValueError):  # a config this version cannot parse: use the defaults
        return DEFAULT


def _np(col) -> np.ndarray:
    """A pyarrow (chunked) array -> numpy (copy only when needed)."""
    return col.to_numpy(zero_copy_only=False) if hasattr(col, "to_numpy") else np.asarray(col)


def _summary(values) -> dict:
    """min / p5 / median / mean / p95 / max of a 1-d array (JSON floats; None when empty)."""
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return {"n": 0, "min": None, "p5": None, "median": None, "mean": None, "p95": None, "max": None}
    q = np.percentile(a, [0, 5, 50, 95, 100])
    return {"n": len(a), "min": float(q[0]), "p5": float(q[1]), "median": float(q[2]),
            "mean": float(a.mean()), "p95": float(q[3]), "max": float(q[4])}


def _histogram(values, bins: int = 30, integer: bool = False) -> dict:
    """{"edges": [...], "counts": [...]} of the finite values (integer-aligned bins if asked)."""
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return {"edges": [], "counts": []}
    lo, hi = float(a.min()), float(a.max())
    if integer:
        width = max(1, math.ceil((hi - lo + 1) / bins))
        edges = np.arange(math.floor(lo), math.floor(hi) + width + 1, width, dtype=np.float64) - 0.5
    else:
        if hi <= lo:
            lo, hi = lo - 0.5, hi + 0.5
        edges = np.linspace(lo, hi, bins + 1)
    counts, edges = np.histogram(a, bins=edges)
    return {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]}


def _distribution(values, bins: int = 30, integer: bool = False) -> dict:
    return {"summary": _summary(values), "hist": _histogram(values, bins, integer)}


# ----------------------------------------------------------------------------- integrity
def _table_columns(path: Path, table: str):
    """Read a manifest table; returns (pyarrow Table, problems list)."""
    import pyarrow.parquet as pq


    t = pq.read_table(path)
    expected = arrow_schema(table)
    problems = []
    have = {f.name: f.type for f in t.schema}
    for f in expected:
        if f.name not in have:
            problems.append(f"{path.name}: column {f.name!r} missing")
        elif have[f.name] != f.type:
            problems.append(f"{path.name}: column {f.name!r} has type {have[f.name]}, expected {f.type}")
    extra = [n for n in have if n not in expected.names]
    if extra:
        problems.append(f"{path.name}: unexpected columns {extra}")
    for f in expected:
        if f.name in have and not f.nullable and t.column(f.name).null_count:
            problems.append(f"{path.name}: column {f.name!r} holds {t.column(f.name).null_count} nulls")
    return t, problems


class _Manifest:
    """garments.parquet as numpy columns, plus lookups by name."""

    def __init__(self, t):
        self.n = t.num_rows
        self.table = t
        cols = t.column_names
        self.garment = np.asarray(t.column("garment").to_pylist(), dtype=object)
        self.status = np.asarray(t.column("status").to_pylist(), dtype=object)
        self.shard = np.asarray(t.column("shard").to_pylist(), dtype=object)
        self.split = np.asarray(t.column("split").to_pylist() if "split" in cols else [None] * self.n, dtype=object)

        def col(name, dtype, fill):
            if name not in cols:
                return np.full(self.n, fill, dtype=dtype)
            return np.asarray(t.column(name).fill_null(fill).to_numpy(zero_copy_only=False), dtype=dtype)

        self.row_offset = col("row_offset", np.int64, -1)
        self.row_group = col("row_group", np.int64, -1)
        self.n_particles = col("n_particles", np.int64, 0)
        self.n_boundary = col("n_boundary", np.int64, 0)
        self.n_panels = col("n_panels", np.int64, 0)
        self.bbox = {f"{c}_{m}": col(f"{c}_{m}", np.float64, np.nan) for c in "uvxyz" for m in ("min", "max")}
        self.index = {}
        for i, g in enumerate(self.garment):
            self.index.setdefault(g, i)

    def with_rows(self) -> np.ndarray:
        """Indices of garments that have particle rows (a shard and n_particles > 0)."""
        return np.flatnonzero(np.array([s is not None for s in self.shard], dtype=bool) & (self.n_particles > 0))


class _PanelIndex:
    """panels.parquet grouped by garment: for garment i, its panel rows are
    ``order[start[i] : start[i] + count[i]]`` sorted by panel index (-1 start when none)."""

    def __init__(self, panels, manifest: _Manifest):
        self.n = panels.num_rows
        g = np.asarray(panels.column("garment").to_pylist(), dtype=object)
        p = _np(panels.column("panel")).astype(np.int64)
        self.gid = np.array([manifest.index.get(x, -1) for x in g], dtype=np.int64)
        self.panel = p
        self.order = np.lexsort((p, self.gid))
        self.start = np.full(manifest.n, -1, dtype=np.int64)
        self.count = np.zeros(manifest.n, dtype=np.int64)
        gs = self.gid[self.order]
        valid = gs >= 0
        if valid.any():
            ids, first, cnt = np.unique(gs[valid], return_index=True, return_counts=True)
            offset = np.flatnonzero(valid)[0]
            self.start[ids] = first + offset
            self.count[ids] = cnt
        self.unknown = sorted(set(g[self.gid < 0]))


def _check_panels_table(chk: _Checks, m: _Manifest, pidx: _PanelIndex | None) -> np.ndarray:
    """panels.parquet has rows 0..n_panels-1 for every ok garment and nothing else.

    Returns (n_garments,) bool: the garment's panel rows are exactly 0..n_panels-1.
    """
    good = np.zeros(m.n, dtype=bool)
    if pidx is None:
        return good
    ok = m.status == "ok"
    for g in pidx.unknown:
        chk.fail("panel_index", f"panels.parquet holds rows of garment {g!r}, which is not in garments.parquet", g)
    # per panel row: its rank inside its garment's group must equal its panel index
    srt = pidx.order
    gs = pidx.gid[srt]
    rank = np.arange(len(srt)) - np.where(gs >= 0, pidx.start[np.maximum(gs, 0)], 0)
    bad_row = (gs >= 0) & (pidx.panel[srt] != rank)
    bad_g = np.zeros(m.n, dtype=bool)
    bad_g[gs[bad_row]] = True
    has_rows = pidx.count > 0
    cnt_bad = (pidx.count != m.n_panels) & (ok | has_rows)
    for i in np.flatnonzero(cnt_bad & ok):
        chk.fail("panel_index", f"garment {m.garment[i]!r}: garments.parquet says {m.n_panels[i]} panels, "
                 f"panels.parquet holds {pidx.count[i]} rows", m.garment[i])
    for i in np.flatnonzero(bad_g & ~cnt_bad):
        chk.fail("panel_index", f"garment {m.garment[i]!r}: panels.parquet panel indices are not 0..{pidx.count[i] - 1}",
                 m.garment[i])
    for i in np.flatnonzero(has_rows & ~ok):
        chk.fail("panel_index", f"panels.parquet holds rows of garment {m.garment[i]!r}, whose status is "
                 f"{m.status[i]!r} (only ok garments have panels)", m.garment[i])
    good = has_rows & ~bad_g & ~cnt_bad
    return good


def _shard_runs(garment_col):
    """Run-length encoding of a string column: (starts, lengths, names) in row order."""
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = garment_col.combine_chunks() if isinstance(garment_col, pa.ChunkedArray) else garment_col
    if len(arr) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), []
    ree = pc.run_end_encode(arr)
    ends = _np(ree.run_ends).astype(np.int64)
    starts = np.concatenate([[0], ends[:-1]])
    return starts, ends - starts, ree.values.to_pylist()


def _diagnose_runs(chk: _Checks, shard: str, m: _Manifest, exp: np.ndarray, starts, lens, names) -> None:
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


class _Acc:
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


def _check_shard_content(chk: _Checks, shard: str, t, m: _Manifest, pidx: _PanelIndex | None,
                         panels_ok: np.ndarray, acc: _Acc) -> None:
    """All row-level checks of one shard's columns (vectorised over rows)."""
    n_rows = t.num_rows
    starts, lens, names = _shard_runs(t.column("garment"))
    exp = np.flatnonzero((m.shard == shard) & (m.n_particles > 0))
    exp = exp[np.argsort(m.row_offset[exp], kind="stable")]
    match = (len(names) == len(exp) and np.array_equal(starts, m.row_offset[exp])
             and np.array_equal(lens, m.n_particles[exp]) and list(m.garment[exp]) == names)
    if not match:
        _diagnose_runs(chk, shard, m, exp, starts, lens, names)
    # manifest row of each run (-1: unknown name); counts compared only where the run is the garment
    gi = np.array([m.index.get(g, -1) for g in names], dtype=np.int64)
    same = (gi >= 0)
    same[same] &= (m.shard[gi[same]] == shard) & (m.row_offset[gi[same]] == starts[same]) \
        & (m.n_particles[gi[same]] == lens[same])
    acc.seen[gi[same]] = True
    acc.rows += n_rows
    if n_rows == 0:
        return
    run_of_row = np.repeat(np.arange(len(starts)), lens)
    # statistics over the ok train rows (compared with dataset.json stats after the pass)
    gsafe = np.maximum(gi, 0)
    train_run = same & (m.status[gsafe] == "ok") & (m.split[gsafe] == "train")
    train_row = train_run[run_of_row]
    n_train = int(train_row.sum())
    if n_train:
        acc.st_n += n_train
        for k, c in enumerate(VALUE_COLUMNS):
            a = _np(t.column(c))[train_row].astype(np.float64)
            if not np.isfinite(a).all():
                acc.st_nonfinite.add(c)
                a = a[np.isfinite(a)]
            if len(a):
                acc.st_sum[k] += a.sum()
                acc.st_sq[k] += np.einsum("i,i->", a, a)  # not np.dot: BLAS threads cost more than they win here
                acc.st_lo[k] = min(acc.st_lo[k], a.min())
                acc.st_hi[k] = max(acc.st_hi[k], a.max())

    def runs_with(bad: np.ndarray) -> np.ndarray:
        return np.add.reduceat(bad.astype(np.int64), starts)

    def name_of(r: int) -> str:
        return names[r]

    # --- nulls / finite -------------------------------------------------------------------
    for c in t.column_names:
        nc = t.column(c).null_count
        if nc:
            chk.fail("finite", f"{shard}: column {c!r} holds {nc} nulls")
    cols = {c: _np(t.column(c)) for c in FLOATS if c in t.column_names}
    nonfinite = np.zeros(n_rows, dtype=bool)
    which = []
    for c, a in cols.items():
        bad = ~np.isfinite(a)
        if bad.any():
            which.append(c)
            nonfinite |= bad
    if nonfinite.any():
        per = runs_with(nonfinite)
        for r in np.flatnonzero(per):
            rows = np.flatnonzero(nonfinite[starts[r]:starts[r] + lens[r]])
            bad_cols = [c for c in which if not np.isfinite(cols[c][starts[r] + rows]).all()]
            chk.fail("finite", f"{shard}: garment {name_of(r)!r} has {per[r]} rows with NaN/inf in "
                     f"{'/'.join(bad_cols)} (first at shard row {starts[r] + rows[0]})", name_of(r))

    # --- boundary only 0/1 ----------------------------------------------------------------
    bcol = t.column("boundary")
    if pa.types.is_boolean(bcol.type):
        b = _np(bcol).astype(bool)
    else:
        raw = _np(bcol)
        bad = ~np.isin(raw, (0, 1))
        if bad.any():
            per = runs_with(bad)
            for r in np.flatnonzero(per):
                chk.fail("boundary", f"{shard}: garment {name_of(r)!r} has {per[r]} boundary values outside {{0, 1}}",
                         name_of(r))
        b = raw == 1

    # --- per-garment counts and boxes against the manifest --------------------------------
    nb = np.add.reduceat(b.astype(np.int64), starts)
    sel = np.flatnonzero(same & (nb != m.n_boundary[np.maximum(gi, 0)]))
    for r in sel:
        chk.fail("counts", f"garment {name_of(r)!r}: garments.parquet n_boundary = {m.n_boundary[gi[r]]}, "
                 f"{shard} holds {nb[r]} boundary rows", name_of(r))
    for c, a in cols.items():
        lo = np.fmin.reduceat(a, starts).astype(np.float64)  # fmin: a NaN is the finite check's business
        hi = np.fmax.reduceat(a, starts).astype(np.float64)
        for tag, val in (("min", lo), ("max", hi)):
            ref = m.bbox[f"{c}_{tag}"][np.maximum(gi, 0)]
            bad = same & ~(np.abs(val - ref) <= BBOX_TOL_CM)
            for r in np.flatnonzero(bad):
                chk.fail("counts", f"garment {name_of(r)!r}: garments.parquet {c}_{tag} = {ref[r]:.6g} cm, "
                         f"its rows give {val[r]:.6g} cm", name_of(r))

    # --- panel index ----------------------------------------------------------------------
    panel = _np(t.column("panel")).astype(np.int64)
    npan = np.where(gi >= 0, m.n_panels[np.maximum(gi, 0)], np.iinfo(np.int64).max)
    npan_row = npan[run_of_row]
    bad = (panel < 0) | (panel >= npan_row)
    if bad.any():
        per = runs_with(bad)
        for r in np.flatnonzero(per):
            seg = panel[starts[r]:starts[r] + lens[r]]
            chk.fail("panel_index", f"garment {name_of(r)!r}: {per[r]} rows of {shard} have a panel index outside "
                     f"[0, {npan[r]}) (seen {int(seg.min())}..{int(seg.max())})", name_of(r))
    if pidx is not None:
        # global panels.parquet row of every particle (only garments whose panel table is sound)
        usable = same & panels_ok[np.maximum(gi, 0)] & (gi >= 0)
        base = np.where(usable, pidx.start[np.maximum(gi, 0)], -1)
        base_row = base[run_of_row]
        keep = (base_row >= 0) & ~bad
        prow = pidx.order[base_row[keep] + panel[keep]]
        acc.panel_count += np.bincount(prow, minlength=len(acc.panel_count))
        u, v = cols.get("u"), cols.get("v")
        if u is not None and v is not None:
            uk, vk = u[keep].astype(np.float64), v[keep].astype(np.float64)
            fin = np.isfinite(uk) & np.isfinite(vk)
            np.minimum.at(acc.panel_box[:, 0], prow[fin], uk[fin])
            np.maximum.at(acc.panel_box[:, 1], prow[fin], uk[fin])
            np.minimum.at(acc.panel_box[:, 2], prow[fin], vk[fin])
            np.maximum.at(acc.panel_box[:, 3], prow[fin], vk[fin])


def _check_stats(chk: _Checks, stats: dict, acc: _Acc, with_rows: np.ndarray, m: _Manifest) -> None:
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
                chk.fail("stats", f"dataset.json stats.{key}[{c}] = {w!r}, the ok train rows give {g!r}")
    skipped = sorted(acc.st_nonfinite)
    chk.note("stats", f"mean/std/min/max of {n} ok train rows match dataset.json"
             + (f" (not compared for {', '.join(skipped)}: non-finite values)" if skipped else ""))


def check_integrity(dataset_dir, progress: bool = False) -> tuple[dict, list, dict]:
    """The integrity pass over a whole data set.

    Parameters
    ----------
    dataset_dir : data-set folder
    progress : tqdm bar over shards on stderr

    Returns
    -------
    checks : {check name: {"ok": bool, "message": str}}
    failures : [{"kind": "integrity", "check", "garment", "message"}]
    state : what the later passes reuse: ``info`` (dataset.json), ``manifest`` (garments
        table), ``panels`` (panels table), ``panel_count`` / ``panel_box`` (per panels.parquet
        row: particles counted in the shards, (u_min, u_max, v_min, v_max) cm), ``config``.
    """
    import pyarrow.parquet as pq


    root = Path(dataset_dir)
    chk = _Checks()
    names = ("dataset_json", "files", "shard_schema", "shard_rows", "manifest_schema", "manifest_rows", "counts",
             "finite", "boundary", "panel_index", "splits", "stats")
    chk.declare(*names)
    state: dict = {"info": None, "manifest": None, "panels": None, "config": DEFAULT}

    # --- dataset.json ---------------------------------------------------------------------
    info_path = root / "dataset.json"
    info = None
    if not info_path.is_file():
        chk.fail("dataset_json", f"{info_path} is missing: not a finished gp_data data set")
    else:
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as exc:
            chk.fail("dataset_json", f"{info_path} is not valid JSON: {exc}")
    if info is not None:
        if info.get("format") != FORMAT:
            chk.fail("dataset_json", f"dataset.json format is {info.get('format')!r}, expected {FORMAT!r}")
        for key in ("shards", "garments", "panels", "counts", "config"):
            if key not in info:
                chk.fail("dataset_json", f"dataset.json has no {key!r} entry")

        try:
            validate_info(info)
        except GPDataError as exc:  # names the JSON path
            chk.fail("dataset_json", str(exc))
    if info is None or not chk.checks["dataset_json"]["ok"] and not isinstance(info.get("shards"), list):
        for n in names[1:]:
            chk.skip(n, "dataset.json is missing or unusable")
        checks, failures = chk.finish()
        return checks, failures, state
    state["info"] = info
    state["config"] = _config_of(info)
    chk.note("dataset_json", f"format {info.get('format')}, {len(info.get('shards', []))} shards")

    # --- files: sizes and sha256 ----------------------------------------------------------
    entries = []
    for key in ("garments", "panels"):
        e = info.get(key) or {}
        entries.append((key, e.get("path", f"{key}.parquet"), e))
    for s in info.get("shards", []):
        entries.append(("shard", s.get("path", "?"), s))
    readable: dict[str, bool] = {}
    for _, rel, e in entries:
        p = root / rel
        if not p.is_file():
            chk.fail("files", f"{rel} is missing")
            readable[rel] = False
            continue
        size = p.stat().st_size
        if "bytes" in e and size != e["bytes"]:
            chk.fail("files", f"{rel}: {size} bytes, dataset.json says {e['bytes']} (truncated or replaced)")
        if "sha256" in e and sha256_file(p) != e["sha256"]:
            chk.fail("files", f"{rel}: sha256 differs from dataset.json (the file was modified or corrupted)")
        readable[rel] = True
    listed = {s.get("path") for s in info.get("shards", [])}
    pdir = root / "particles"
    if pdir.is_dir():
        for p in sorted(pdir.glob("*.parquet")):
            if f"particles/{p.name}" not in listed:
                chk.fail("files", f"particles/{p.name} is not listed in dataset.json")
    chk.note("files", f"{len(entries)} files, sizes and sha256 match")

    # --- manifest tables ------------------------------------------------------------------
    m = pidx = None
    gpath = root / (info.get("garments") or {}).get("path", "garments.parquet")
    ppath = root / (info.get("panels") or {}).get("path", "panels.parquet")
    try:
        gt, probs = _table_columns(gpath, "garments")
        for pr in probs:
            chk.fail("manifest_schema", pr)
        m = _Manifest(gt)
    except _READ_ERRORS as exc:
        chk.fail("manifest_schema", f"{gpath.name} cannot be read: {exc}")
    try:
        pt, probs = _table_columns(ppath, "panels")
        for pr in probs:
            chk.fail("manifest_schema", pr)
        state["panels"] = pt
    except _READ_ERRORS as exc:
        pt = None
        chk.fail("manifest_schema", f"{ppath.name} cannot be read: {exc}")
    if m is None:
        for n in ("shard_schema", "shard_rows", "manifest_rows", "counts", "finite", "boundary", "panel_index",
                  "splits", "stats"):
            chk.skip(n, "garments.parquet is unreadable")
        checks, failures = chk.finish()
        return checks, failures, state
    state["manifest"] = m
    chk.note("manifest_schema", f"garments.parquet: {m.n} rows; panels.parquet: {pt.num_rows if pt else 0} rows")
    if pt is not None:
        pidx = _PanelIndex(pt, m)
    panels_ok = _check_panels_table(chk, m, pidx)

    # duplicated garment ids break every lookup by name
    dup = [g for g, c in Counter(m.garment.tolist()).items() if c > 1]
    for g in dup:
        chk.fail("manifest_rows", f"garment id {g!r} appears {Counter(m.garment.tolist())[g]} times in "
                 "garments.parquet", g)

    # manifest rows that point outside the shard list / outside their shard
    shard_rows = {s.get("path"): int(s.get("rows", -1)) for s in info.get("shards", [])}
    with_rows = m.with_rows()
    ok_idx = np.flatnonzero(m.status == "ok")
    for i in ok_idx:
        if m.n_particles[i] > 0 and m.shard[i] is None:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r} is ok with {m.n_particles[i]} particles but has "
                     "no shard", m.garment[i])
    for i in with_rows:
        s = m.shard[i]
        if s not in shard_rows:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r} names shard {s!r}, which dataset.json does not "
                     "list", m.garment[i])
        elif m.row_offset[i] < 0 or m.row_offset[i] + m.n_particles[i] > shard_rows[s]:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r}: rows [{m.row_offset[i]}, "
                     f"{m.row_offset[i] + m.n_particles[i]}) out of range of {s} ({shard_rows[s]} rows)",
                     m.garment[i])

    # --- shards ---------------------------------------------------------------------------
    from tqdm import tqdm

    n_panel_rows = pt.num_rows if pt is not None else 0
    acc = _Acc(m.n, n_panel_rows)
    expected_schema = arrow_schema("particles")
    total_rows = 0
    checked: set[str] = set()
    for s in tqdm(info.get("shards", []), desc="validate shards", unit="shard", disable=not progress):
        rel = s.get("path")
        if not readable.get(rel):
            for c in ("shard_schema", "shard_rows"):
                chk.skip(c, f"{rel} is missing")
            continue
        try:
            pf = pq.ParquetFile(root / rel)
            schema = pf.schema_arrow
        except _READ_ERRORS as exc:
            chk.fail("shard_schema", f"{rel} is not a readable Parquet file: {exc}")
            chk.skip("shard_rows", f"{rel} is unreadable")
            continue
        if [(f.name, f.type) for f in schema] != [(f.name, f.type) for f in expected_schema]:
            chk.fail("shard_schema", f"{rel}: schema {[(f.name, str(f.type)) for f in schema]} differs from "
                     f"{[(f.name, str(f.type)) for f in expected_schema]}")
        nrows = pf.metadata.num_rows
        if nrows != s.get("rows"):
            chk.fail("shard_rows", f"{rel}: {nrows} rows, dataset.json says {s.get('rows')}")
        if "row_groups" in s and pf.metadata.num_row_groups != s["row_groups"]:
            chk.fail("shard_rows", f"{rel}: {pf.metadata.num_row_groups} row groups, dataset.json says "
                     f"{s['row_groups']}")
        # each garment inside its recorded row group
        rg_rows = np.array([pf.metadata.row_group(k).num_rows for k in range(pf.metadata.num_row_groups)], np.int64)
        rg_start = np.concatenate([[0], np.cumsum(rg_rows)])
        sel = with_rows[m.shard[with_rows] == rel]
        rg = m.row_group[sel]
        bad_rg = (rg < 0) | (rg >= len(rg_rows))
        rgc = np.clip(rg, 0, max(len(rg_rows) - 1, 0))
        if len(rg_rows):
            bad_rg |= (m.row_offset[sel] < rg_start[rgc]) | (m.row_offset[sel] + m.n_particles[sel] > rg_start[rgc + 1])
        for i in sel[bad_rg]:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r}: rows [{m.row_offset[i]}, "
                     f"{m.row_offset[i] + m.n_particles[i]}) are not inside row group {m.row_group[i]} of {rel}",
                     m.garment[i])
        try:
            t = pf.read()
        except _READ_ERRORS as exc:
            chk.fail("shard_schema", f"{rel}: data cannot be decoded: {exc}")
            continue
        if t.num_rows != nrows:
            chk.fail("shard_rows", f"{rel}: decoded {t.num_rows} rows, metadata says {nrows}")
        missing = [c for c in PARTICLE_COLUMNS if c not in t.column_names]
        if missing:
            chk.fail("shard_schema", f"{rel}: missing columns {missing}; content checks skipped")
            continue
        total_rows += t.num_rows
        _check_shard_content(chk, rel, t, m, pidx, panels_ok, acc)
        checked.add(rel)
        del t
    chk.note("shard_schema", f"{len(info.get('shards', []))} shards match the particle schema")
    chk.note("shard_rows", f"{total_rows} rows")

    # garments in shards whose content could not be read were not checked at all (garments of
    # a decoded shard whose runs differ from the manifest were diagnosed by _diagnose_runs)
    unchecked = Counter(m.shard[i] for i in with_rows if m.shard[i] not in checked)
    for s_rel, k in sorted(unchecked.items()):
        chk.fail("manifest_rows", f"{s_rel}: the rows of {k} garments could not be checked (shard missing or "
                 "unreadable)")
    chk.note("manifest_rows", f"{len(with_rows)} garments' rows found contiguous and in range; every shard row "
             "accounted for")

    # --- panel particle counts ------------------------------------------------------------
    if pt is not None:
        pn = _np(pt.column("n_particles")).astype(np.int64)
        pg = pidx.gid
        checkable = (pg >= 0) & panels_ok[np.maximum(pg, 0)] & acc.seen[np.maximum(pg, 0)]
        for r in np.flatnonzero(checkable & (pn != acc.panel_count)):
            g = m.garment[pg[r]]
            chk.fail("counts", f"garment {g!r} panel {pidx.panel[r]}: panels.parquet n_particles = {pn[r]}, "
                     f"the shard holds {acc.panel_count[r]}", g)
        state["panel_count"] = acc.panel_count
        state["panel_box"] = acc.panel_box

    _check_stats(chk, info.get("stats") or {}, acc, with_rows, m)

    # --- dataset.json counts --------------------------------------------------------------
    for key, table in (("garments", gt), ("panels", pt)):
        want = (info.get(key) or {}).get("rows")
        if want is not None and table is not None and want != table.num_rows:
            chk.fail("counts", f"dataset.json {key}.rows = {want}, {key}.parquet has {table.num_rows} rows")
    counts = info.get("counts") or {}
    if counts.get("garments") != m.n:
        chk.fail("counts", f"dataset.json counts.garments = {counts.get('garments')}, garments.parquet has {m.n} rows")
    st = Counter(m.status.tolist())
    for k, v in (counts.get("status") or {}).items():
        if st.get(k, 0) != v:
            chk.fail("counts", f"dataset.json counts.status.{k} = {v}, garments.parquet has {st.get(k, 0)}")
    cats = Counter(c for c in gt.column("category").to_pylist() if c is not None)
    for k, v in (counts.get("category") or {}).items():
        if cats.get(k, 0) != v:
            chk.fail("counts", f"dataset.json counts.category.{k} = {v}, garments.parquet has {cats.get(k, 0)}")
    n_listed = int(m.n_particles[with_rows].sum())
    if "particles" in counts and counts["particles"] != n_listed:
        chk.fail("counts", f"dataset.json counts.particles = {counts['particles']}, garments.parquet rows sum "
                 f"to {n_listed}")
    if sum(shard_rows.values()) != n_listed:
        chk.fail("counts", f"shards hold {sum(shard_rows.values())} rows, garments.parquet accounts for {n_listed}")
    chk.note("counts", "manifest counts, boxes and panel counts equal the rows")

    # --- splits ---------------------------------------------------------------------------
    split = np.asarray(gt.column("split").to_pylist(), dtype=object) if "split" in gt.column_names else None
    if split is None:
        chk.fail("splits", "garments.parquet has no split column")
    else:
        bad = ~np.isin(split, ["train", "val"])
        for i in np.flatnonzero(bad)[:MAX_FAILURES_PER_CHECK]:
            chk.fail("splits", f"garment {m.garment[i]!r} has split {split[i]!r}", m.garment[i])
        train = set(m.garment[split == "train"].tolist())
        val = set(m.garment[split == "val"].tolist())
        for g in sorted(train & val):
            chk.fail("splits", f"garment {g!r} is in both train and val", g)
        if "input_hash" in gt.column_names:
            h = np.asarray(gt.column("input_hash").to_pylist(), dtype=object)
            nonempty = np.array([bool(x) for x in h], dtype=bool)
            ht = set(h[nonempty & (split == "train")].tolist())
            hv = set(h[nonempty & (split == "val")].tolist())
            for x in sorted(ht & hv):
                gs = m.garment[h == x].tolist()
                chk.fail("splits", f"identical inputs (input_hash {x[:12]}...) in train and val: {gs[:4]}", gs[0])
        if "duplicate_of" in gt.column_names and "input_hash" in gt.column_names:
            dup_of = gt.column("duplicate_of").to_pylist()
            for i, d in enumerate(dup_of):
                if d is None:
                    continue
                j = m.index.get(d)
                if j is None or j >= i or h[j] != h[i] or split[j] != split[i]:
                    why = "not an earlier garment" if j is None or j >= i else \
                        "a different input_hash" if h[j] != h[i] else f"split {split[j]} vs {split[i]}"
                    chk.fail("splits", f"garment {m.garment[i]!r}: duplicate_of {d!r} is {why}", m.garment[i])
        n_ok = Counter(split[m.status == "ok"].tolist())
        want = (counts.get("split") or {})
        for k, v in want.items():
            if n_ok.get(k, 0) != v:
                chk.fail("splits", f"dataset.json counts.split.{k} = {v}, garments.parquet has {n_ok.get(k, 0)} ok")
        chk.note("splits", f"train {n_ok.get('train', 0)} / val {n_ok.get('val', 0)} ok garments, disjoint, no input "
                 "shared across them")
    chk.note("finite", "no NaN, inf or null")
    chk.note("boundary", "boundary only 0/1")
    chk.note("panel_index", "every particle's panel exists in panels.parquet")
    checks, failures = chk.finish()
    return checks, failures, state


# ----------------------------------------------------------------------------- figures
def content_figures(state: dict) -> dict:
    """Distributions and counts from the manifest tables (and the shard pass' per-panel boxes).

    Returns a JSON-able dict: ``garments`` (total, by status, by category, by split,
    draped), ``distributions`` (each ``{"summary", "hist"}``: particles, boundary fraction,
    panels per garment, per-panel density in particles/cm^2, u/v/x/y/z extents in cm),
    ``bbox`` (data-set wide min/max of each column), ``fallback_panels`` and
    ``near_bbox`` (garments within ``padding_cm`` of the per-side pattern bbox).
    """
    m: _Manifest | None = state.get("manifest")
    if m is None:
        return {}
    config: BuildConfig = state.get("config", DEFAULT)
    gt = m.table
    ok = m.status == "ok"
    cat = gt.column("category").to_pylist()
    split = gt.column("split").to_pylist() if "split" in gt.column_names else [None] * m.n
    draped = _np(gt.column("draped")).astype(bool) if "draped" in gt.column_names else np.zeros(m.n, bool)
    by_cat: dict = {}
    for s, c in zip(m.status.tolist(), cat):
        if c is not None:
            by_cat.setdefault(c, Counter())[s] += 1
    fig: dict = {
        "garments": {
            "total": int(m.n),
            "status": dict(sorted(Counter(m.status.tolist()).items())),
            "category": {k: dict(v) for k, v in sorted(by_cat.items())},
            "split_ok": dict(sorted(Counter(s for s, o in zip(split, ok) if o).items())),
            "draped_ok": int((draped & ok).sum()),
            "particles_ok": int(m.n_particles[ok].sum()),
        }
    }
    npart = m.n_particles[ok].astype(np.float64)
    dist = {
        "particles": _distribution(npart),
        "boundary_fraction": _distribution(m.n_boundary[ok] / np.maximum(npart, 1)),
        "panels": _distribution(m.n_panels[ok], integer=True),
    }
    box = {}
    for c in "uvxyz":
        lo, hi = m.bbox[f"{c}_min"][ok], m.bbox[f"{c}_max"][ok]
        dist[f"{c}_extent_cm"] = _distribution(hi - lo)
        box[c] = [float(np.nanmin(lo)) if len(lo) else None, float(np.nanmax(hi)) if len(hi) else None]
    fig["bbox"] = box

    pt = state.get("panels")
    fig["fallback_panels"] = {"count": 0, "garments": 0, "names": {}}
    fig["near_bbox"] = {"margin_cm": float(config.padding_cm), "bbox": list(config.bbox), "count": 0, "garments": []}
    if pt is not None and pt.num_rows:
        area = _np(pt.column("area_cm2")).astype(np.float64)
        pn = _np(pt.column("n_particles")).astype(np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            dens = np.where(area > 0, pn / area, np.nan)
        dist["panel_density_per_cm2"] = _distribution(dens)
        dist["panel_area_cm2"] = _distribution(area)
        names = np.asarray(pt.column("name").to_pylist(), dtype=object)
        pg = np.asarray(pt.column("garment").to_pylist(), dtype=object)
        if "fallback" in pt.column_names:
            fb = _np(pt.column("fallback")).astype(bool)
            how = "panels.parquet fallback column"
        else:
            # gp_data.stages.tree: a name no rule matches is attached to its side root, "root/<side>"
            tp = pt.column("tree_path").to_pylist()
            fb = np.array([p.count("/") <= 1 for p in tp], dtype=bool)
            how = "tree_path is a bare side root"
        fig["fallback_panels"] = {"count": int(fb.sum()), "garments": len(set(pg[fb].tolist())),
                                  "names": dict(Counter(names[fb].tolist()).most_common(50)), "source": how,
                                  "examples": [[g, n] for g, n in zip(pg[fb][:50].tolist(), names[fb][:50].tolist())]}
        fig["near_bbox"] = _near_bbox(state, m, pt, config)
    fig["distributions"] = dist
    return fig


def _near_bbox(state: dict, m: _Manifest, pt, config: BuildConfig) -> dict:
    """Ok garments whose pattern comes within ``padding_cm`` of the per-side bbox.

    ``config.bbox`` holds per side (gp_data.stages.pack): the back layout is shifted in u by the side
    offset, so the back panels' u extent is taken after removing it.
    """
    out = {"margin_cm": float(config.padding_cm), "bbox": list(config.bbox), "count": 0, "garments": []}
    pbox = state.get("panel_box")
    if pbox is None or len(pbox) != pt.num_rows:
        return out
    try:
        from gp_data.stages.pack import default_side_offset

        offset = config.side_offset_cm if config.side_offset_cm != 0 else default_side_offset(config)
    except ImportError:
        offset = config.side_offset_cm or (config.bbox[1] - config.bbox[0]) + 2.0 * config.padding_cm
    back = np.asarray([s == "back" for s in pt.column("side").to_pylist()], dtype=bool)
    box = pbox.copy()
    box[back, :2] -= offset
    gid = np.array([m.index.get(g, -1) for g in pt.column("garment").to_pylist()], dtype=np.int64)
    valid = (gid >= 0) & np.isfinite(box).all(axis=1)
    b = config.bbox
    # slack to each bbox side per panel; per garment the smallest
    slack = np.stack([box[:, 0] - b[0], b[1] - box[:, 1], box[:, 2] - b[2], b[3] - box[:, 3]], axis=1).min(axis=1)
    g_slack = np.full(m.n, np.inf)
    np.minimum.at(g_slack, gid[valid], slack[valid])
    near = np.flatnonzero((m.status == "ok") & (g_slack < config.padding_cm))
    order = near[np.argsort(g_slack[near], kind="stable")]
    out["count"] = len(near)
    out["garments"] = [{"garment": str(m.garment[i]), "slack_cm": float(g_slack[i])} for i in order[:100]]
    fin = g_slack[(m.status == "ok") & np.isfinite(g_slack)]
    out["slack_cm"] = _distribution(fin)
    return out


# ----------------------------------------------------------------------------- geometry
def _point_triangle_distance(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Exact distance from points to triangles, row by row: (n, 3) each -> (n,) (same unit).

    Closest point by Voronoi region of the triangle (vertex, edge or face), vectorised.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1 = np.einsum("ij,ij->i", ab, ap)
    d2 = np.einsum("ij,ij->i", ac, ap)
    bp = p - b
    d3 = np.einsum("ij,ij->i", ab, bp)
    d4 = np.einsum("ij,ij->i", ac, bp)
    cp = p - c
    d5 = np.einsum("ij,ij->i", ab, cp)
    d6 = np.einsum("ij,ij->i", ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        q = a + ab * v[:, None] + ac * w[:, None]  # face region
        # edge regions
        t_ab = np.where(d1 - d3 != 0, d1 / (d1 - d3), 0.0)
        t_ac = np.where(d2 - d6 != 0, d2 / (d2 - d6), 0.0)
        t_bc = np.where((d4 - d3) + (d5 - d6) != 0, (d4 - d3) / ((d4 - d3) + (d5 - d6)), 0.0)
    r_a = (d1 <= 0) & (d2 <= 0)
    r_b = (d3 >= 0) & (d4 <= d3)
    r_c = (d6 >= 0) & (d5 <= d6)
    r_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    r_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    r_bc = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
    q = np.where(r_bc[:, None], b + (c - b) * t_bc[:, None], q)
    q = np.where(r_ac[:, None], a + ac * t_ac[:, None], q)
    q = np.where(r_ab[:, None], a + ab * t_ab[:, None], q)
    q = np.where(r_c[:, None], c, q)
    q = np.where(r_b[:, None], b, q)
    q = np.where(r_a[:, None], a, q)
    return np.linalg.norm(p - q, axis=1)


def surface_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, k: int = 16) -> np.ndarray:
    """Distance (cm) of each point to a triangle mesh.

    Candidate triangles are the ``k`` whose centroids are nearest (cKDTree); the exact
    point-triangle distance is taken over them. This is an upper bound of the true distance
    that equals it whenever the closest triangle is among the candidates (always the case
    for a point lying on the mesh, the case validated here).

    Parameters
    ----------
    points : (n, 3) cm; vertices : (v, 3) cm; faces : (f, 3) int
    Returns (n,) float64 cm.
    """
    from scipy.spatial import cKDTree

    points = np.asarray(points, dtype=np.float64)
    tri = np.asarray(vertices, dtype=np.float64)[np.asarray(faces)]  # (f, 3, 3)
    if len(points) == 0 or len(tri) == 0:
        return np.full(len(points), np.inf)
    k = int(min(k, len(tri)))
    _, cand = cKDTree(tri.mean(axis=1)).query(points, k=k)
    cand = cand.reshape(len(points), k)
    best = np.full(len(points), np.inf)
    for j in range(k):  # k passes over all points, each vectorised
        t = tri[cand[:, j]]
        best = np.minimum(best, _point_triangle_distance(points, t[:, 0], t[:, 1], t[:, 2]))
    return best


def alpha_region(uv: np.ndarray, spacing: float):
    """Region covered by a panel's particles: union of the Delaunay triangles whose edges are
    all <= ``ALPHA_FACTOR * spacing`` (cm). Returns a shapely geometry (maybe empty)."""
    import shapely
    from scipy.spatial import Delaunay, QhullError

    uv = np.asarray(uv, dtype=np.float64)
    if len(uv) < 3:
        return shapely.Polygon()
    try:
        tri = Delaunay(uv).simplices
    except (QhullError, ValueError):  # collinear / degenerate panel: no area
        return shapely.Polygon()
    p = uv[tri]
    e = np.linalg.norm(p - np.roll(p, -1, axis=1), axis=2).max(axis=1)
    p = p[e <= ALPHA_FACTOR * spacing]
    if len(p) == 0:
        return shapely.Polygon()
    return shapely.coverage_union_all(shapely.polygons(np.concatenate([p, p[:, :1]], axis=1)))


def _spacing(density_cm2: float, uv: np.ndarray) -> float:
    """Particle spacing (cm): the equilateral-lattice edge of the garment's density, else the
    median nearest-neighbour distance."""
    if density_cm2 and density_cm2 > 0:
        return float(math.sqrt(2.0 * density_cm2 / math.sqrt(3.0)))
    from scipy.spatial import cKDTree

    d, _ = cKDTree(uv).query(uv, k=2)
    return float(np.median(d[:, 1]))


def _placements(prow: list[dict]):
    from gp_data.records import Placement

    return [Placement(r["side"], float(r["angle"]), float(r["tx"]), float(r["ty"]), bool(r["mirror"]),
                      r["tree_path"], bool(r.get("fallback", False))) for r in prow]


def _source_folder(info: dict, source: str | None, source_root) -> Path | None:
    root = source_root if source_root is not None else info.get("input_root")
    if root is None or source is None:
        return None
    folder = Path(root) / source
    return folder if folder.is_dir() else None


def garment_geometry(uv, xyz, boundary, panel, panel_rows: list[dict], config: BuildConfig,
                     folder: Path | None, density_cm2: float = 0.0, recovery: bool = True) -> dict:
    """Geometry and recovery checks of one garment.

    Parameters
    ----------
    uv : (n, 2) float cm; xyz : (n, 3) float cm; boundary : (n,) bool; panel : (n,) int
    panel_rows : panels.parquet rows of the garment, sorted by panel index
    config : the data set's BuildConfig (``curve_max_segment_cm``)
    folder : the garment's source folder, or None when the sources are not reachable
    density_cm2 : area per particle used (for the particle-only fallback)
    recovery : also run recover.recover_panels / score_recovery

    Returns
    -------
    dict: ``outlines`` ("spec" | "particles"), ``overlap_pairs`` [[i, j, area_cm2]],
    ``overlap_particles``, ``outside`` (particles outside their panel's outline, spec only),
    ``outside_max_cm``, ``surface`` ("mesh" | "rigid" | None), ``surface_max_cm``,
    ``surface_bad``, ``recovery`` (score dict or {"error"}), ``problems`` [str].
    """
    import shapely

    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    panel = np.asarray(panel, dtype=np.int64)
    boundary = np.asarray(boundary, dtype=bool)
    n_pan = len(panel_rows)
    places = _placements(panel_rows)
    out = {"outlines": "particles", "overlap_pairs": [], "overlap_particles": 0, "outside": None,
           "outside_max_cm": None, "surface": None, "surface_max_cm": None, "surface_bad": None,
           "recovery": None, "problems": [], "max_overlap_cm2": 0.0}
    problems = out["problems"]
    pattern = None
    if folder is not None:
        try:
            from gp_data.pattern import spec
            from gp_data.stages.ingest import garment_files

            pattern = spec.load_pattern(garment_files(folder)["spec"])
            if len(pattern.panels) != n_pan:
                problems.append(f"source pattern has {len(pattern.panels)} panels, panels.parquet {n_pan}")
                pattern = None
        except GPDataError as exc:
            problems.append(f"source pattern unreadable: {exc}")
            pattern = None

    # --- panel regions in the packed plane ----------------------------------------------
    if pattern is not None:
        from gp_data.pattern import curves

        out["outlines"] = "spec"
        local_outlines = [curves.panel_outline(p, config.curve_max_segment_cm)[0] for p in pattern.panels]
        local_polys = [shapely.make_valid(shapely.Polygon(o)) for o in local_outlines]
        regions = [shapely.make_valid(shapely.Polygon(pl.apply(o))) for pl, o in zip(places, local_outlines)]
    else:
        spacing = _spacing(density_cm2, uv)
        regions = [alpha_region(uv[panel == i], spacing) for i in range(n_pan)]
    regions_arr = np.asarray(regions, dtype=object)

    # --- packed panels do not overlap ---------------------------------------------------
    if n_pan > 1:
        tree = shapely.STRtree(regions_arr)
        a, b = tree.query(regions_arr, predicate="intersects")
        keep = a < b
        a, b = a[keep], b[keep]
        if len(a):
            areas = shapely.area(shapely.intersection(regions_arr[a], regions_arr[b]))
            for i, j, ar in zip(a.tolist(), b.tolist(), areas.tolist()):
                if ar > OVERLAP_TOL_CM2:
                    out["overlap_pairs"].append([i, j, float(ar)])
            out["max_overlap_cm2"] = float(areas.max())
        # particles of one panel strictly inside another panel's region (more than the
        # tolerance from its boundary, so a particle on a touching outline is not counted)
        inside_other = 0
        for i in range(n_pan):
            reg = regions_arr[i]
            if reg.is_empty:
                continue
            x0, y0, x1, y1 = reg.bounds
            cand = np.flatnonzero((panel != i) & (uv[:, 0] >= x0) & (uv[:, 0] <= x1)
                                  & (uv[:, 1] >= y0) & (uv[:, 1] <= y1))
            if len(cand):
                shapely.prepare(reg)
                inside = shapely.contains_xy(reg, uv[cand, 0], uv[cand, 1])
                if inside.any():
                    d = shapely.distance(reg.boundary, shapely.points(uv[cand[inside]]))
                    inside_other += int((d > GEOM_TOL_CM).sum())
        out["overlap_particles"] = inside_other
        if out["overlap_pairs"]:
            desc = ", ".join(f"{panel_rows[i]['name']}/{panel_rows[j]['name']} {ar:.2f} cm2"
                             for i, j, ar in out["overlap_pairs"][:4])
            problems.append(f"{len(out['overlap_pairs'])} overlapping panel pairs ({desc})")
        if inside_other:
            problems.append(f"{inside_other} particles lie inside another panel")

    # --- particles inside their own outline (panel-local) ----------------------------------
    if pattern is not None:
        n_out, worst = 0, 0.0
        for i in range(n_pan):
            sel = np.flatnonzero(panel == i)
            if not len(sel):
                continue
            local = places[i].invert(uv[sel])
            poly = local_polys[i]
            shapely.prepare(poly)
            inside = shapely.contains_xy(poly, local[:, 0], local[:, 1])
            if not inside.all():
                d = shapely.distance(poly, shapely.points(local[~inside]))
                n_out += int((d > GEOM_TOL_CM).sum())
                worst = max(worst, float(d.max()))
        out["outside"], out["outside_max_cm"] = n_out, worst
        if n_out:
            problems.append(f"{n_out} particles outside their panel outline (up to {worst:.3f} cm)")

        # --- lifted points on the draped surface (or on the rigid placement) ---------------
        try:
            dist = np.full(len(uv), np.nan)
            meshes = None
            if folder is not None and any(Path(folder).glob("*_boxmesh.*")):
                from gp_data.stages.ingest import load_garment

                g = load_garment(folder, config)
                meshes = g.meshes
            if meshes is not None:
                out["surface"] = "mesh"
                for i, pm in enumerate(meshes):
                    sel = np.flatnonzero(panel == i)
                    if len(sel):
                        dist[sel] = surface_distance(xyz[sel], pm.xyz, pm.faces)
            else:
                out["surface"] = "rigid"
                for i, p in enumerate(pattern.panels):
                    sel = np.flatnonzero(panel == i)
                    if len(sel):
                        dist[sel] = np.linalg.norm(p.place(places[i].invert(uv[sel])) - xyz[sel], axis=1)
            fin = np.isfinite(dist)
            out["surface_max_cm"] = float(dist[fin].max()) if fin.any() else None
            out["surface_bad"] = int((~fin | (dist > GEOM_TOL_CM)).sum())
            if out["surface_bad"]:
                problems.append(f"{out['surface_bad']} lifted points off the {out['surface']} surface "
                                f"(up to {out['surface_max_cm']:.3f} cm)")
        except Exception as exc:  # noqa: BLE001 - a failing re-ingest is reported, never fatal
            problems.append(f"surface check failed: {type(exc).__name__}: {exc}")

    # --- round-trip recovery ---------------------------------------------------------------
    if recovery:
        try:
            from gp_data.pattern import recover

            rec = recover.recover_panels(uv, boundary)
            sc = recover.score_recovery(rec, list(regions))
            out["recovery"] = {"panel_count_ok": bool(sc["panel_count_ok"]), "iou_mean": float(sc["iou_mean"]),
                               "ious": [float(x) for x in np.asarray(sc["ious"])],
                               "n_recovered": int(sc.get("n_recovered", len(rec))), "n_truth": n_pan}
        except Exception as exc:  # noqa: BLE001 - a recovery bug is reported per garment
            out["recovery"] = {"error": f"{type(exc).__name__}: {exc}"}
    return out


def _sample_indices(m: _Manifest, sample: int, seed: int) -> np.ndarray:
    """Seeded sample of ok garments with rows (sorted by manifest order); sample=0: all."""
    cand = np.flatnonzero((m.status == "ok") & (m.n_particles > 0) & np.array([s is not None for s in m.shard]))
    if sample and sample < len(cand):
        rng = np.random.default_rng(seed)
        cand = np.sort(rng.choice(cand, size=int(sample), replace=False))
    return cand


def read_particles(dataset_dir, m: _Manifest, i: int, files: dict) -> dict:
    """Particle rows of manifest row ``i`` as numpy: uv (n, 2), xyz (n, 3), boundary, panel."""

    t = read_garment_rows(dataset_dir, m.shard[i], int(m.row_offset[i]), int(m.n_particles[i]), files=files)
    col = {c: _np(t.column(c)) for c in t.column_names}
    draped = True
    if "draped" in m.table.column_names:
        draped = bool(m.table.column("draped")[int(i)].as_py())
    return {"uv": np.column_stack([col["u"], col["v"]]), "xyz": np.column_stack([col["x"], col["y"], col["z"]]),
            "boundary": col["boundary"].astype(bool), "panel": col["panel"].astype(np.int64), "draped": draped}


def check_geometry(dataset_dir, state: dict, sample: int = 20, seed: int = 0, source_root=None,
                   progress: bool = False) -> tuple[dict, dict, list, list[dict]]:
    """Geometry checks and round-trip recovery on a seeded sample of ok garments.

    Returns
    -------
    geometry : summary (garments checked, outlines source, counts of problems, worst values)
    recovery : {"garments", "panel_acc", "panel_iou", "errors"}
    failures : [{"kind": "geometry" | "recovery", "garment", "message"}]
    per_garment : [{"garment", "index", ...garment_geometry dict}]
    """
    from tqdm import tqdm

    m: _Manifest | None = state.get("manifest")
    pt = state.get("panels")
    info = state.get("info") or {}
    config: BuildConfig = state.get("config", DEFAULT)
    if m is None or pt is None:
        return {"garments": 0, "skipped": "manifest unreadable"}, {"garments": 0}, [], []
    pidx = _PanelIndex(pt, m)
    pcols = {c: pt.column(c).to_pylist() for c in pt.column_names}
    sources = m.table.column("source").to_pylist() if "source" in m.table.column_names else [None] * m.n
    dens = _np(m.table.column("density_cm2")).astype(np.float64) if "density_cm2" in m.table.column_names \
        else np.zeros(m.n)
    idx = _sample_indices(m, sample, seed)
    files: dict = {}
    per, failures = [], []
    t0 = time.perf_counter()
    for i in tqdm(idx.tolist(), desc="validate geometry", unit="garment", disable=not progress):
        g = str(m.garment[i])
        rec = {"garment": g, "index": int(i)}
        tg = time.perf_counter()
        try:
            parts = read_particles(dataset_dir, m, i, files)
            if pidx.start[i] < 0:
                raise ValueError("no panels.parquet rows")
            rows = pidx.order[pidx.start[i]:pidx.start[i] + pidx.count[i]]
            prow = [{c: pcols[c][r] for c in pcols} for r in rows]
            folder = _source_folder(info, sources[i], source_root)
            rec.update(garment_geometry(parts["uv"], parts["xyz"], parts["boundary"], parts["panel"], prow, config,
                                        folder, float(dens[i])))
        except Exception as exc:  # noqa: BLE001 - one unreadable garment must not stop the report
            rec.update({"problems": [f"cannot check: {type(exc).__name__}: {exc}"], "recovery": None,
                        "outlines": None})
        rec["seconds"] = time.perf_counter() - tg
        for p in rec["problems"]:
            failures.append({"kind": "geometry", "check": "geometry", "garment": g, "message": p})
        r = rec.get("recovery")
        if r and "error" in r:
            failures.append({"kind": "recovery", "check": "recovery", "garment": g, "message": r["error"]})
        per.append(rec)
    seconds = time.perf_counter() - t0

    def total(key):
        return int(sum(x.get(key) or 0 for x in per))

    def worst(key):
        vals = [x.get(key) for x in per if x.get(key) is not None]
        return float(max(vals)) if vals else None

    geom = {
        "garments": len(per),
        "sample": int(sample),
        "seed": int(seed),
        "outlines": dict(Counter(str(x.get("outlines")) for x in per)),
        "surface": dict(Counter(str(x.get("surface")) for x in per)),
        "garments_with_problems": int(sum(bool(x["problems"]) for x in per)),
        "overlap_pairs": int(sum(len(x.get("overlap_pairs") or []) for x in per)),
        "overlap_particles": total("overlap_particles"),
        "max_overlap_cm2": worst("max_overlap_cm2"),
        "outside": total("outside"),
        "outside_max_cm": worst("outside_max_cm"),
        "surface_bad": total("surface_bad"),
        "surface_max_cm": worst("surface_max_cm"),
        "tolerance_cm": GEOM_TOL_CM,
        "seconds": seconds,
    }
    scores = [x["recovery"] for x in per if x.get("recovery") and "error" not in x["recovery"]]
    recovery = {
        "garments": len(scores),
        "panel_acc": float(np.mean([s["panel_count_ok"] for s in scores])) if scores else None,
        "panel_iou": float(np.mean([s["iou_mean"] for s in scores])) if scores else None,
        "errors": int(sum(1 for x in per if x.get("recovery") and "error" in x["recovery"])),
        "iou": _distribution([s["iou_mean"] for s in scores], bins=20),
    }
    return geom, recovery, failures, per


# ----------------------------------------------------------------------------- entry point
def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return [_jsonable(v) for v in obj.tolist()]
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None  # strict JSON has no NaN/inf
    return obj


def _worst(per: list[dict], k: int) -> list[int]:
    """Positions in ``per`` of the k worst garments: most problems first, then lowest IoU."""
    def key(j):
        x = per[j]
        r = x.get("recovery") or {}
        iou = r.get("iou_mean", -1.0) if "error" not in r else -1.0
        return (-len(x.get("problems") or []), iou if iou is not None else -1.0, x["garment"])

    return sorted(range(len(per)), key=key)[:k]


def validate_dataset(dataset_dir, sample: int = 20, seed: int = 0, html=None, json_path=None, source_root=None,
                     progress: bool = True, thumbnails: int = 8) -> dict:
    """Validate a built data set; optionally write the JSON and the self-contained HTML report.

    Parameters
    ----------
    dataset_dir : data-set folder (holding dataset.json)
    sample : garments for the geometry and recovery checks (seeded; 0 = every ok garment)
    seed : seed of the sample
    html : path of the HTML report to write, or None
    json_path : path of the JSON report to write, or None
    source_root : input root holding the garments' source folders; None = dataset.json's
        ``input_root`` (sources are optional: without them the geometry checks use the
        particles only and the surface check is skipped)
    progress : tqdm bars on stderr
    thumbnails : garments shown per thumbnail grid (random and worst) in the HTML report

    Returns
    -------
    dict ``{"ok", "dataset", "integrity", "figures", "geometry", "recovery", "failures",
    "timings", "garments"}``; ``ok`` is True iff every integrity check passed.
    """
    from gp_data.dataset.storage import local_dataset

    root = local_dataset(dataset_dir)  # a URL: a verified local copy (gp_data.dataset.storage)
    t0 = time.perf_counter()
    checks, failures, state = check_integrity(root, progress=progress)
    from gp_data.analysis.pattern_checks import check_patterns

    check_patterns(root, state, checks, failures, sample=sample, seed=seed)
    t_int = time.perf_counter() - t0
    figures = content_figures(state)
    t1 = time.perf_counter()
    geom, recovery, gfail, per = check_geometry(root, state, sample=sample, seed=seed, source_root=source_root,
                                                progress=progress)
    t_geo = time.perf_counter() - t1
    ok = all(c["ok"] for c in checks.values())
    m = state.get("manifest")
    build_failures = []
    if m is not None:
        msg = m.table.column("message").to_pylist()
        cat = m.table.column("category").to_pylist()
        for i in np.flatnonzero(m.status != "ok").tolist():
            build_failures.append({"garment": str(m.garment[i]), "status": str(m.status[i]), "category": cat[i],
                                   "message": msg[i]})
    figures["build_failures"] = build_failures
    report = {
        "ok": bool(ok),
        "dataset": str(root.resolve()),
        "integrity": checks,
        "figures": figures,
        "geometry": geom,
        "recovery": recovery,
        "failures": failures + gfail,
        "garments": [{k: v for k, v in x.items()} for x in per],
        "timings": {"integrity_s": t_int, "geometry_s": t_geo,
                    "garments": int(m.n) if m is not None else 0},
    }
    report = _jsonable(report)
    if json_path is not None:
        write_bytes(json_path, (json.dumps(report, indent=1, allow_nan=False) + "\n").encode())
    if html is not None:
        from gp_data.analysis import report as html_report

        # the sample is random already, but sample=0 is every garment in manifest order: draw again
        rng = np.random.default_rng(seed)
        rand = sorted(rng.choice(len(per), size=min(thumbnails, len(per)), replace=False).tolist()) if per else []
        shows = {"random": rand, "worst": _worst(per, thumbnails)}
        files: dict = {}
        panels = {}
        for tag, pos in shows.items():
            panels[tag] = []
            for j in pos:
                i = per[j]["index"]
                try:
                    parts = read_particles(root, m, i, files)
                except _READ_ERRORS + (GPDataError,):  # already reported by the geometry pass
                    parts = None
                if parts is not None:
                    panels[tag].append((per[j], parts))
        html_report.write_html(report, html, panels)
    return report
