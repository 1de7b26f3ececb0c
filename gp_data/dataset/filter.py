"""``filter_dataset``: a new, self-contained data set holding the garments that pass criteria.

Criteria apply to whole garments, from the manifest (garments.parquet) alone:

- ``bbox = (u_min, u_max, v_min, v_max)`` and ``xyz_bbox = (x_min, x_max, y_min, y_max, z_min,
  z_max)`` keep a garment iff **every** particle lies in the closed box. The manifest's
  bounding boxes are the exact float32 min/max of the particles, so this equals filtering
  the particle rows one by one and keeping the garments none of whose rows was dropped.
  Garments without particles (failed) have no bounding box and fail any box criterion.
- ``min_particles`` / ``max_particles``: inclusive bounds on ``n_particles``;
- ``split``, ``status``: a value or a list of values.

The kept garments' rows are copied into new shards (the output never points into the
source), in the source order; only the shards and row groups holding a kept garment are
read. garments.parquet keeps every source column (split included) with
new shard / row_offset / row_group; statistics are recomputed over the kept ok train rows.
"""
from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from gp_data.config import BuildConfig
from gp_data.dataset import storage
from gp_data.dataset.format import DATASET_JSON
from gp_data.dataset.io import sha256_file
from gp_data.dataset.reader import (
    read_garments,
    read_info,
    read_panels,
    row_group_starts,
)
from gp_data.dataset.writer import (
    check_out_dir,
    clear_dataset,
    duplicates_entry,
    write_dataset,
    writer_versions,
)
from gp_data.errors import GPDataError
from gp_data.pattern.table import pattern_entries
from gp_data.progress import bar


@dataclass
class FilterSummary:
    out_dir: str
    garments: int = 0
    garments_in: int = 0
    particles: int = 0
    shards: int = 0
    bytes: int = 0
    shards_read: int = 0
    shards_in: int = 0
    row_groups_read: int = 0
    seconds: float = 0.0

    def to_dict(self) -> dict:
        return asdict(self)


def _values(x) -> list | None:
    if x is None:
        return None
    return [x] if isinstance(x, str) else list(x)


def _box_mask(g: pa.Table, cols: str, box) -> np.ndarray:
    """(n,) bool: the garment's bounding box lies inside ``box`` (nulls -> False)."""
    box = [float(b) for b in box]
    if len(box) != 2 * len(cols):
        raise GPDataError(f"a {cols} box needs {2 * len(cols)} numbers (min, max per axis), got {len(box)}")
    mask = np.ones(g.num_rows, dtype=bool)
    for i, c in enumerate(cols):
        lo, hi = box[2 * i], box[2 * i + 1]
        if not lo <= hi:
            raise GPDataError(f"box bounds of {c} must satisfy min <= max, got ({lo}, {hi})")
        # compare in float64: the float32 bounds widen exactly, the box is taken as given
        cmin = g.column(f"{c}_min").cast(pa.float64()).to_numpy(zero_copy_only=False)
        cmax = g.column(f"{c}_max").cast(pa.float64()).to_numpy(zero_copy_only=False)
        with np.errstate(invalid="ignore"):
            mask &= (cmin >= lo) & (cmax <= hi)  # NaN (null) compares False
    return mask


def select(g: pa.Table, bbox=None, xyz_bbox=None, min_particles=None, max_particles=None, split=None,
           status=None) -> np.ndarray:
    """(n,) bool over the rows of a garments table: the garments that pass every criterion."""
    mask = np.ones(g.num_rows, dtype=bool)
    if bbox is not None:
        mask &= _box_mask(g, "uv", bbox)
    if xyz_bbox is not None:
        mask &= _box_mask(g, "xyz", xyz_bbox)
    n = g.column("n_particles").to_numpy()
    if min_particles is not None:
        mask &= n >= int(min_particles)
    if max_particles is not None:
        mask &= n <= int(max_particles)
    for col, want in (("split", _values(split)), ("status", _values(status))):
        if want is not None:
            mask &= pc.is_in(g.column(col), value_set=pa.array(want, pa.string())).to_numpy(zero_copy_only=False)
    return mask


def filter_dataset(dataset_dir, out_dir, bbox=None, xyz_bbox=None, min_particles=None, max_particles=None,
                   split=None, status=None, overwrite: bool = False, progress: bool = False) -> FilterSummary:
    """Write the garments of ``dataset_dir`` that pass the criteria as a new data set in ``out_dir``.

    Parameters
    ----------
    dataset_dir : a finished data set (has dataset.json)
    out_dir : missing or empty folder (or any earlier data set with ``overwrite``)
    bbox : (u_min, u_max, v_min, v_max) cm, or None
    xyz_bbox : (x_min, x_max, y_min, y_max, z_min, z_max) cm, or None
    min_particles, max_particles : inclusive bounds on a garment's particle count, or None
    split : "train" / "val" / list, or None
    status : "ok" / "filtered" / "failed" / list, or None (all)
    overwrite : replace an earlier data set in ``out_dir``
    progress : a bar over the kept garments as their rows are copied (stderr)

    Returns
    -------
    FilterSummary (counts, shards and row groups actually read)
    """
    t0 = time.perf_counter()
    src = storage.local_dataset(dataset_dir)  # a URL: a verified local copy
    if storage.is_url(str(out_dir)):  # filter into the driver's work folder, then publish it
        if storage.remote_entries(str(out_dir)) and not overwrite:
            raise GPDataError(f"output {out_dir} is not empty; pass overwrite=True (--overwrite) to replace it")
        s = filter_dataset(src, storage.work_dir(str(out_dir)), bbox, xyz_bbox, min_particles, max_particles,
                           split, status, overwrite=True)
        storage.publish(storage.work_dir(str(out_dir)), str(out_dir))
        return s
    out = Path(out_dir)
    info = read_info(src)
    if out.resolve() == src.resolve():
        raise GPDataError("filter output folder must differ from the input data set")
    check_out_dir(out, resume=False, overwrite=overwrite, can_resume=False)
    if overwrite:
        clear_dataset(out)
    out.mkdir(parents=True, exist_ok=True)

    g = read_garments(src)
    kept = g.filter(pa.array(select(g, bbox, xyz_bbox, min_particles, max_particles, split, status)))
    rows = kept.to_pylist()
    kept_ids = set(kept.column("garment").to_pylist())
    panels = read_panels(src)
    panels = panels.filter(pc.is_in(panels.column("garment"), value_set=pa.array(sorted(kept_ids), pa.string())))
    criteria = {"bbox": None if bbox is None else [float(b) for b in bbox],
                "xyz_bbox": None if xyz_bbox is None else [float(b) for b in xyz_bbox],
                "min_particles": None if min_particles is None else int(min_particles),
                "max_particles": None if max_particles is None else int(max_particles),
                "split": _values(split), "status": _values(status)}
    head = {
        "format": info["format"],
        "writer": writer_versions(),
        "config": info["config"],
        "input_root": info["input_root"],
        "limit": info.get("limit"),
        "filter": {"source": str(src.resolve()), "source_sha256": sha256_file(src / DATASET_JSON),
                   "criteria": criteria},
    }
    rg = _KeptRows(src, rows)
    doc = write_dataset(out, rows, panels, rg.tables(progress), head, BuildConfig.from_dict(info["config"]).shard_rows,
                        {"duplicates": duplicates_entry(_kept_names(info, kept_ids), rows)},
                        pattern_entries(src, kept_ids))
    return FilterSummary(out_dir=str(out), garments=len(rows), garments_in=g.num_rows,
                         particles=doc["counts"]["particles"], shards=len(doc["shards"]),
                         bytes=sum(s["bytes"] for s in doc["shards"]), shards_read=len({s for s, _ in rg.read}),
                         shards_in=len(info["shards"]), row_groups_read=len(rg.read),
                         seconds=time.perf_counter() - t0)


def _kept_names(info: dict, kept_ids: set) -> list[dict]:
    """The source's folder-name groups (dataset.json ``duplicates.names``) restricted to the kept garments."""
    names = []
    for d in info.get("duplicates", {}).get("names", {}).get("list", []):
        idx = [k for k, gid in enumerate(d["ids"]) if gid in kept_ids]
        if len(idx) > 1:
            names.append({"name": d["name"], "ids": [d["ids"][k] for k in idx],
                          "sources": [d["sources"][k] for k in idx]})
    return names


class _KeptRows:
    """The particle rows of the kept garments, read from the source one row group at a time.

    rows : the kept garments rows (source order; their shard / row_group / row_offset say where
        the rows are in ``src``). ``read`` collects the (shard, row group) pairs decoded.
    """

    def __init__(self, src: Path, rows: list[dict]):
        self.src = src
        self.where = [(i, r["garment"], r["shard"], r["row_group"], r["row_offset"], r["n_particles"])
                      for i, r in enumerate(rows) if r["shard"] is not None]
        self.read: set[tuple[str, int]] = set()
        self._opened: dict[str, tuple] = {}  # shard -> (ParquetFile, row-group starts)

    def tables(self, progress: bool):
        """Yield (row index, particle table) in source order (what ``write_dataset`` takes)."""
        key, rows_of_group, start = None, None, 0
        for i, gid, shard, group, offset, n in bar(self.where, desc="filter", unit="garment", enabled=progress):
            if shard not in self._opened:
                pf = pq.ParquetFile(self.src / shard)
                self._opened[shard] = (pf, row_group_starts(pf))
            pf, starts = self._opened[shard]
            if (shard, group) != key:  # kept garments of a group are consecutive: decode it once
                key, start = (shard, group), int(starts[group])
                rows_of_group = pf.read_row_group(group)
                self.read.add(key)
            t = rows_of_group.slice(offset - start, n)
            if t.num_rows != n or (n and t.column("garment")[0].as_py() != gid):
                raise GPDataError(f"{self.src}: the manifest row of {gid!r} does not match {shard}")
            yield i, t
