"""Generation metrics of generated garments against reference garments: the library side of ``gpdata eval``.

:func:`evaluate_sets` computes, on the 3D side, the seed paper's COV, MMD and 1-NNA
(supplementary "Generation Metrics") with the Chamfer distance between point sets resampled to a
fixed count (:func:`gp_data.analysis.metrics.generation_metrics`: squared-distance Chamfer, one
cKDTree per set, a progress bar over pairs), and on the pattern side the training-free round trip
of :mod:`gp_data.pattern.recover` on every garment's (u, v, boundary) particles: the number of recovered
panels, how many of them hold boundary particles, and the share of boundary particles.

Sources (:func:`load_sets`), for both ``generated`` and ``reference``
--------------------------------------------------------------------
* a built data set (a folder with ``dataset.json``): its ``ok`` garments of ``split``;
* a folder of particle Parquet files, searched recursively (``gpdata particles`` outputs
  ``*/particles.parquet``, ``gpdata sample`` / ``gpdata edit`` outputs ``sample.parquet``,
  ``edit.parquet`` ...): every file with the columns u v x y z boundary (others, e.g.
  ``panels.parquet``, are skipped); each file is split by its ``garment`` column (the file stem
  names a file without one). A folder without such Parquet files is read as PLY files (one set
  each, :func:`gp_data.stages.meshio.read_ply_vertices`; x y z required, u v boundary optional);
* a Parquet file with a ``garment`` column (one set per garment, in order of first appearance);
* a PLY file (one set).

The 3D metrics need only x, y, z; a set without u, v (a bare point cloud) is left out of the
pattern figures.

Conventions (:data:`CONVENTIONS`)
---------------------------------
``paper`` (default): the scale of the paper's Table 1 — 8,192 points per garment, garments in
metres (cm / 100, no per-garment recentring or rescaling), Chamfer = mean of squared nearest-
neighbour distances both ways (PointFlow / LION, whose tables the paper's "MMD (×10³)" follows),
MMD also reported ×10³. How it was read from the paper, and the check that real-vs-real figures
land where Table 1 puts them, are in docs/training.md ("Generation metrics"). ``cm``: 2,048 points
in cm (MMD in cm²), cheaper for quick comparisons. COV and 1-NNA do not depend on the unit.
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gp_data.analysis import metrics
from gp_data.dataset.format import VALUE_COLUMNS
from gp_data.dataset.reader import garment_runs, read_table
from gp_data.errors import ConfigError, GarmentError
from gp_data.progress import bar
from gp_data.stages.meshio import read_ply_vertices
from gp_data.train.data import GarmentDataset

log = logging.getLogger(__name__)

CONVENTIONS = {"paper": {"n_points": 8192, "scale": 0.01, "unit": "m^2"},
               "cm": {"n_points": 2048, "scale": 1.0, "unit": "cm^2"}}
"""Point count per garment, factor applied to the cm coordinates, and the unit of MMD."""


# ----------------------------------------------------------------------------- loading
def _parquet_sets(path: Path, stem_prefix: bool = False) -> list[tuple[str, np.ndarray]]:
    t = read_table(path)
    missing = [c for c in ("x", "y", "z") if c not in t.column_names]
    if missing:
        raise GarmentError("schema_violation", f"particle file lacks column(s) {missing}", file=str(path),
                           field=",".join(missing))
    n = t.num_rows
    cols = np.full((n, 6), np.nan, dtype=np.float64)
    for j, c in enumerate(VALUE_COLUMNS):
        if c in t.column_names:
            cols[:, j] = t.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
    if "garment" in t.column_names:
        groups = garment_runs(t.column("garment").to_numpy(zero_copy_only=False))
    else:
        groups = [(path.stem, np.arange(n))]
    pre = f"{path.stem}:" if stem_prefix else ""
    return [(pre + name, cols[rows]) for name, rows in groups if len(rows)]


def _ply_set(path: Path) -> tuple[str, np.ndarray]:
    v = read_ply_vertices(path)
    missing = [c for c in ("x", "y", "z") if c not in v]
    if missing:
        raise GarmentError("mesh_parse_error", f"PLY vertices lack {missing}", file=str(path), field="vertex")
    n = len(v["x"])
    cols = np.full((n, 6), np.nan, dtype=np.float64)
    for j, c in enumerate(VALUE_COLUMNS):
        if c in v:
            cols[:, j] = v[c]
    return path.stem, cols


def _is_particle_parquet(path: Path) -> bool:
    try:
        names = set(pq.read_schema(path).names)
    except (OSError, pa.ArrowException):  # unreadable: not a particle file (reported if nothing else is found)
        return False
    return {"x", "y", "z", "u", "v", "boundary"} <= names


def load_sets(source: str | Path, split: str = "all", max_sets: int | None = None, seed: int = 0,
              progress: bool = False) -> list[tuple[str, np.ndarray]]:
    """Garment point sets of a source (see the module notes).

    Parameters
    ----------
    source : data-set folder, folder of particle files, Parquet file or PLY file
    split : for a data set: ``train``, ``val`` or ``all``
    max_sets : keep at most this many sets, a uniformly random subset (seeded), in source order
    seed : the subset's seed

    Returns
    -------
    list of (name, (n, 6) float64 particles u, v, x, y, z (cm), boundary 0/1); NaN in columns the
    source lacks (u, v, boundary of a bare point cloud).
    """
    p = Path(source)
    if not p.exists():
        raise GarmentError("missing_file", "evaluation source not found", file=str(p))
    sets: list[tuple[str, np.ndarray]] = []
    if p.is_dir() and (p / "dataset.json").exists():
        ds = GarmentDataset(p, split=split, normalize=False)
        if len(ds) == 0:
            raise ConfigError(f"no {split}-split garments in {p}" + ("" if split == "all" else
                              "; choose another split (--split train / all)"))
        idx = np.arange(len(ds))
        if max_sets is not None and len(idx) > max_sets:
            idx = np.sort(np.random.default_rng(seed).choice(len(idx), size=max_sets, replace=False))
        it = idx.tolist()
        if progress:
            it = bar(it, desc="read", unit="garment")
        return [(ds.names[i], ds.read(i).astype(np.float64)) for i in it]
    if p.is_dir():
        files = [f for f in sorted(p.rglob("*.parquet")) if not f.name.startswith(".") and _is_particle_parquet(f)]
        if files:
            for f in files:
                sets += _parquet_sets(f)
            names = [n for n, _ in sets]
            if len(set(names)) != len(names):  # the same garment names in several files
                sets = [s for f in files for s in _parquet_sets(f, stem_prefix=True)]
        else:
            plys = [f for f in sorted(p.rglob("*.ply")) if not f.name.startswith(".")]
            if not plys:
                raise GarmentError("missing_file", "no particle Parquet or PLY file in the folder", file=str(p))
            sets = [_ply_set(f) for f in plys]
    elif p.suffix.lower() == ".ply":
        sets = [_ply_set(p)]
    else:
        sets = _parquet_sets(p)
    if not sets:
        raise GarmentError("schema_violation", "the source holds no points", file=str(p))
    if max_sets is not None and len(sets) > max_sets:
        keep = np.sort(np.random.default_rng(seed).choice(len(sets), size=max_sets, replace=False))
        sets = [sets[i] for i in keep.tolist()]
    return sets


# ----------------------------------------------------------------------------- pattern side
def pattern_stats(sets: list[tuple[str, np.ndarray]], progress: bool = False, config=None) -> dict:
    """Round-trip figures of :func:`gp_data.pattern.recover.recover_panels` on every set with (u, v, boundary).

    Per garment the recovery's clusters (= its recovered panels, empty ones included), computed once
    with :func:`gp_data.pattern.recover.recover_triangles`, give

    * ``n_panels``: recovered panels (``len(recover_panels(uv, boundary))``);
    * ``n_empty``: panels whose triangles were all removed (no area);
    * ``panels_with_boundary``: share of recovered panels holding at least one boundary particle;
    * ``boundary_fraction``: share of particles flagged boundary; ``noise_fraction``: share of
      particles in no panel (clusters under ``min_points``).

    Returns
    -------
    dict: ``garments`` (count used), ``skipped`` (sets without u, v), the means of the per-garment
    figures (``n_panels`` also as ``n_panels_median`` and a histogram ``n_panels_hist``),
    ``garments_with_boundary`` (share with any boundary particle).
    """
    # ~0.5 s to import, for the pattern metric only
    from gp_data.pattern.recover import DEFAULT_RECOVER, recover_triangles

    cfg = config or DEFAULT_RECOVER
    rows = []
    skipped = 0
    it = sets
    if progress:
        it = bar(sets, desc="recover", unit="garment")
    for _, p in it:  # loop over garments
        uv, b = p[:, 0:2], p[:, 5]
        if not (np.isfinite(uv).all() and np.isfinite(b).all()):
            skipped += 1
            continue
        b = b >= 0.5
        _, tcl, labels, _ = recover_triangles(uv, b, config=cfg)
        k = int(labels.max()) + 1 if len(labels) else 0
        inside = labels >= 0
        has_tri = np.bincount(tcl, minlength=k) > 0
        has_b = np.bincount(labels[inside], weights=b[inside].astype(np.float64), minlength=k) > 0
        rows.append((k, k - int(has_tri.sum()), float(has_b.mean()) if k else 0.0, float(b.mean()),
                     float((~inside).mean()), bool(b.any())))
    out = {"garments": len(rows), "skipped": skipped}
    if not rows:
        return out
    a = np.array(rows, dtype=np.float64)
    counts = a[:, 0].astype(np.int64)
    vals, freq = np.unique(counts, return_counts=True)
    out.update(n_panels=float(a[:, 0].mean()), n_panels_median=float(np.median(a[:, 0])),
               n_panels_hist={int(v): int(f) for v, f in zip(vals, freq)}, n_empty=float(a[:, 1].mean()),
               panels_with_boundary=float(a[:, 2].mean()), boundary_fraction=float(a[:, 3].mean()),
               noise_fraction=float(a[:, 4].mean()), garments_with_boundary=float(a[:, 5].mean()))
    return out


# ----------------------------------------------------------------------------- metrics
def evaluate_sets(generated, reference, n_points: int | None = None, seed: int = 0, progress: bool = True, *,
                  split: str = "val", max_sets: int | None = None, workers: int = 1, pattern: bool = True,
                  return_matrices: bool = False, convention: str = "paper") -> dict:
    """COV / MMD / 1-NNA of ``generated`` against ``reference`` plus the pattern round-trip figures.

    Parameters
    ----------
    generated, reference : sources of :func:`load_sets` (data-set folder, folder of particle
        files or sample outputs, Parquet file with a ``garment`` column, PLY file), or lists of
        (name, (n, 6) particles) / (n, 3) xyz arrays
    n_points : every set's xyz is resampled to this many points (:func:`gp_data.analysis.metrics.resample`);
        None = the convention's (8,192 for ``paper``, the paper's count)
    convention : ``paper`` (metres, MMD also ×10³) or ``cm`` (see the module notes)
    seed : resampling (and ``max_sets`` subset) seed
    progress : progress bars (reading, Chamfer pairs, recovery)
    split : data-set split used when a source is a data set: ``val`` (default, as ``gpdata eval``: held-out
        garments), ``train`` or ``all``
    max_sets : cap per side (seeded random subset): the three pairwise matrices cost
        ~(|S_g| + |S_r|)² / 2 Chamfer evaluations (about 2 ms each at 2,048 points)
    workers : threads per cKDTree query
    pattern : also compute :func:`pattern_stats` for both sides
    return_matrices : include the Chamfer matrices ``d_gr``, ``d_gg``, ``d_rr`` (the MMD's unit)

    Returns
    -------
    dict: ``cov`` (%), ``mmd`` (squared-distance Chamfer in ``mmd_unit``), ``mmd_x1e3`` (paper
    convention: the figure Table 1 prints), ``one_nna`` (%), ``convention``, ``n_generated``,
    ``n_reference``, ``n_points``, ``pattern`` {``generated``, ``reference``}, ``seconds``.
    """
    if convention not in CONVENTIONS:
        raise ValueError(f"convention must be one of {sorted(CONVENTIONS)}, got {convention!r}")
    conv = CONVENTIONS[convention]
    n_points = conv["n_points"] if n_points is None else int(n_points)
    t0 = time.perf_counter()
    gen = _as_sets(generated, split, max_sets, seed, progress)
    ref = _as_sets(reference, split, max_sets, seed + 1, progress)
    rng = np.random.default_rng(seed)
    k = conv["scale"]
    m = metrics.generation_metrics([k * p[:, 2:5] for _, p in gen], [k * p[:, 2:5] for _, p in ref],
                                   n_points=n_points, rng=rng, squared=True, progress=progress, workers=workers)
    out = {"cov": m["cov"], "mmd": m["mmd"], "one_nna": m["one_nna"], "n_generated": len(gen),
           "n_reference": len(ref), "n_points": int(n_points), "convention": convention,
           "mmd_unit": conv["unit"], "chamfer": f"squared, {conv['unit']}", "seed": int(seed)}
    if convention == "paper":
        out["mmd_x1e3"] = 1e3 * m["mmd"]
    if pattern:
        out["pattern"] = {"generated": pattern_stats(gen, progress), "reference": pattern_stats(ref, progress)}
    if return_matrices:
        out.update(d_gr=m["d_gr"], d_gg=m["d_gg"], d_rr=m["d_rr"], generated_names=[n for n, _ in gen],
                   reference_names=[n for n, _ in ref])
    out["seconds"] = time.perf_counter() - t0
    return out


def _as_sets(src, split, max_sets, seed, progress) -> list[tuple[str, np.ndarray]]:
    if isinstance(src, (str, Path)):
        return load_sets(src, split=split, max_sets=max_sets, seed=seed, progress=progress)
    sets = []
    for k, item in enumerate(src):
        name, p = item if isinstance(item, tuple) else (f"set_{k:05d}", item)
        p = np.asarray(p, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] not in (3, 6) or len(p) == 0:
            raise ValueError(f"set {name!r} must be a non-empty (n, 6) particle or (n, 3) xyz array, got {p.shape}")
        if p.shape[1] == 3:
            p = np.concatenate([np.full((len(p), 2), np.nan), p, np.full((len(p), 1), np.nan)], axis=1)
        sets.append((str(name), p))
    if not sets:
        raise ValueError("no sets given")
    if max_sets is not None and len(sets) > max_sets:
        keep = np.sort(np.random.default_rng(seed).choice(len(sets), size=max_sets, replace=False))
        sets = [sets[i] for i in keep.tolist()]
    return sets
