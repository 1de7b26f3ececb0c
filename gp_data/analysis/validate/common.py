"""What the validation passes share: tolerances, the check collector, the manifest as numpy
columns, and the state the integrity pass hands to the later passes."""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np
import pyarrow as pa

from gp_data.config import DEFAULT, BuildConfig
from gp_data.errors import ConfigError

# What reading a damaged Parquet file can raise (pyarrow's errors derive from these).
READ_ERRORS = (pa.ArrowException, OSError, ValueError, KeyError, IndexError, TypeError, NotImplementedError)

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




class Checks:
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


def config_of(info: dict) -> BuildConfig:
    """The BuildConfig a data set was built with (defaults for keys this version lacks)."""
    raw = dict(info.get("config") or {})
    known = set(DEFAULT.to_dict())
    try:
        return BuildConfig.from_dict({k: v for k, v in raw.items() if k in known})
    except (ConfigError, TypeError, ValueError):  # a config this version cannot parse: use the defaults
        return DEFAULT


def column(col) -> np.ndarray:
    """A pyarrow (chunked) array -> numpy (copy only when needed)."""
    return col.to_numpy(zero_copy_only=False) if hasattr(col, "to_numpy") else np.asarray(col)


def summary(values) -> dict:
    """min / p5 / median / mean / p95 / max of a 1-d array (JSON floats; None when empty)."""
    a = np.asarray(values, dtype=np.float64)
    a = a[np.isfinite(a)]
    if len(a) == 0:
        return {"n": 0, "min": None, "p5": None, "median": None, "mean": None, "p95": None, "max": None}
    q = np.percentile(a, [0, 5, 50, 95, 100])
    return {"n": len(a), "min": float(q[0]), "p5": float(q[1]), "median": float(q[2]),
            "mean": float(a.mean()), "p95": float(q[3]), "max": float(q[4])}


def histogram(values, bins: int = 30, integer: bool = False) -> dict:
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


def distribution(values, bins: int = 30, integer: bool = False) -> dict:
    return {"summary": summary(values), "hist": histogram(values, bins, integer)}




class Manifest:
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


class PanelIndex:
    """panels.parquet grouped by garment: for garment i, its panel rows are
    ``order[start[i] : start[i] + count[i]]`` sorted by panel index (-1 start when none)."""

    def __init__(self, panels, manifest: Manifest):
        self.n = panels.num_rows
        g = np.asarray(panels.column("garment").to_pylist(), dtype=object)
        p = column(panels.column("panel")).astype(np.int64)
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




@dataclass(frozen=True)
class ValidationState:
    """What the integrity pass found, for the later passes (figures, geometry, patterns).

    info : dataset.json, or None when it is missing or unusable
    manifest : garments.parquet as columns, or None when unreadable
    panels : panels.parquet, or None when unreadable
    config : the BuildConfig the data set was built with (defaults when unknown)
    panel_count : (panel rows,) int64 particles counted in the shards per panels.parquet row, or None
    panel_box : (panel rows, 4) float64 (u_min, u_max, v_min, v_max) cm per panels.parquet row, or None
    """

    info: dict | None = None
    manifest: Manifest | None = None
    panels: pa.Table | None = None
    config: BuildConfig = DEFAULT
    panel_count: np.ndarray | None = None
    panel_box: np.ndarray | None = None
