"""Writing a data set: Parquet tables, particle shards, statistics, and ``dataset.json`` last.

:class:`DatasetWriter` is the one way a data set is written (build and filter both use it):
particle tables go into shards as they come, and only when its ``with`` block ends without an
error are the garments and panels tables and then ``dataset.json`` written. ``dataset.json``
marks a finished data set, so a reader never sees a half-written one. Writer settings are
fixed (:data:`~gp_data.dataset.format.LAYOUT`) and pyarrow writes no timestamps, so the same
rows give the same bytes with the same pyarrow version.
"""
from __future__ import annotations

import shutil
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Self

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gp_data import __version__
from gp_data.dataset.card import write_card
from gp_data.dataset.format import (
    CARD,
    DATASET_JSON,
    ENTRIES,
    LAYOUT,
    PARTICLES_DIR,
    STAGING,
    TABLES,
    VALUE_COLUMNS,
    arrow_schema,
    rows_table,
    shard_path,
    writer_options,
)
from gp_data.dataset.io import (
    atomic_write,
    commit,
    is_temp,
    remove_temps,
    sha256_file,
    temp_path,
    write_json,
)
from gp_data.dataset.lock import LOCK_NAME
from gp_data.errors import GPDataError
from gp_data.pattern.table import write_pattern_tables
from gp_data.resources import load_schema


def write_parquet(path: str | Path, table: pa.Table, layout: dict = LAYOUT, row_group_rows: int | None = None) -> dict:
    """Write ``table`` atomically; returns ``{"rows", "bytes", "sha256"}``.

    Row groups hold ``row_group_rows`` rows (default: the whole table in one group).
    """
    table = table.combine_chunks()
    with atomic_write(path) as tmp:
        pq.write_table(table, tmp, row_group_size=max(1, row_group_rows or table.num_rows),
                       **writer_options(layout, table.schema))
        info = {"rows": table.num_rows, "bytes": tmp.stat().st_size, "sha256": sha256_file(tmp)}
    return info


def writer_versions() -> dict:
    """The ``writer`` field of dataset.json: versions that decide the output bytes."""
    return {"gp_data": __version__, "pyarrow": pa.__version__}


# ----------------------------------------------------------------------------- shard writer
@dataclass
class Placed:
    """Where a garment's rows went: shard path (relative), first row, row group."""

    shard: str
    row_offset: int
    row_group: int


class ShardWriter:
    """Append garments' particle tables to ``root/particles/part-NNNNN.parquet``.

    A garment is never split: a shard is closed before a garment that would take it past
    ``shard_rows``, a row group is flushed before a garment that would take it past
    ``row_group_rows`` (a larger garment gets a row group of its own). So every garment lies
    in one row group of one shard and can be read without scanning the rest.
    Boundaries depend only on the sequence of garment sizes, hence deterministic.

    A context manager: a normal exit finishes the last shard (:meth:`close`), an exception
    removes the unfinished one (:meth:`abort`).
    """

    def __init__(self, root: str | Path, shard_rows: int, layout: dict = LAYOUT):
        self.root = Path(root)
        self.dir = self.root / PARTICLES_DIR
        self.dir.mkdir(parents=True, exist_ok=True)
        self.shard_rows = int(shard_rows)
        self.rg_rows = int(layout["row_group_rows"])
        self.layout = layout
        self.shards: list[dict] = []
        self._writer: pq.ParquetWriter | None = None
        self._tmp: Path | None = None
        self._rows = 0  # rows in the open shard (flushed + pending)
        self._groups = 0  # row groups flushed in the open shard
        self._pending: list[pa.Table] = []
        self._pending_rows = 0

    def __enter__(self) -> Self:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def _open(self) -> None:
        self._tmp = temp_path(self.root / shard_path(len(self.shards)))
        schema = arrow_schema("particles")
        self._writer = pq.ParquetWriter(self._tmp, schema, **writer_options(self.layout, schema))
        self._rows = 0
        self._groups = 0

    def _flush_group(self) -> None:
        if not self._pending:
            return
        # One contiguous table per row group, so page boundaries depend on the values only
        # (not on how the rows arrived in chunks).
        t = pa.concat_tables(self._pending).combine_chunks()
        self._writer.write_table(t, row_group_size=t.num_rows)
        self._groups += 1
        self._pending, self._pending_rows = [], 0

    def _close_shard(self) -> None:
        if self._writer is None:
            return
        self._flush_group()
        self._writer.close()
        rel = shard_path(len(self.shards))
        info = {"path": rel, "rows": self._rows, "row_groups": self._groups,
                "bytes": self._tmp.stat().st_size, "sha256": sha256_file(self._tmp)}
        commit(self._tmp, self.root / rel)
        self.shards.append(info)
        self._writer, self._tmp = None, None

    def add(self, table: pa.Table) -> Placed:
        """Append one garment's rows (a particle table); returns where they went."""
        n = table.num_rows
        if self._writer is not None and self._rows > 0 and self._rows + n > self.shard_rows:
            self._close_shard()
        if self._writer is None:
            self._open()
        if self._pending_rows > 0 and self._pending_rows + n > self.rg_rows:
            self._flush_group()
        placed = Placed(shard_path(len(self.shards)), self._rows, self._groups)
        self._pending.append(table)
        self._pending_rows += n
        self._rows += n
        return placed

    def close(self) -> list[dict]:
        """Finish the last shard; returns ``[{"path", "rows", "row_groups", "bytes", "sha256"}]``."""
        self._close_shard()
        return self.shards

    def abort(self) -> None:
        """Drop the open shard (its temporary file); finished shards stay."""
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._tmp.unlink(missing_ok=True)
                self._writer = None


# ----------------------------------------------------------------------------- statistics
@dataclass
class ColumnStats:
    """Exact, order-fixed per-column statistics of the particle values (:data:`VALUE_COLUMNS`).

    Each garment contributes (n, mean, M2, min, max) computed in float64 from its float32 rows;
    garments are merged one by one in build order with Chan et al.'s pairwise update, so the
    result depends only on the data and the order, never on how the build was parallelised.
    ``std`` is the population standard deviation (ddof = 0).
    """

    n: int = 0
    mean: np.ndarray = field(default_factory=lambda: np.zeros(len(VALUE_COLUMNS)))
    m2: np.ndarray = field(default_factory=lambda: np.zeros(len(VALUE_COLUMNS)))
    lo: np.ndarray = field(default_factory=lambda: np.full(len(VALUE_COLUMNS), np.inf))
    hi: np.ndarray = field(default_factory=lambda: np.full(len(VALUE_COLUMNS), -np.inf))

    def add_table(self, table: pa.Table) -> None:
        """Merge one garment's particle rows."""
        if table.num_rows == 0:
            return
        a = np.column_stack([table.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
                             for c in VALUE_COLUMNS])  # (n, 6) float64
        nb = a.shape[0]
        mb = a.mean(axis=0)
        m2b = ((a - mb) ** 2).sum(axis=0)
        na = self.n
        n = na + nb
        delta = mb - self.mean
        self.mean = self.mean + delta * (nb / n)
        self.m2 = self.m2 + m2b + delta * delta * (na * nb / n)
        self.n = n
        self.lo = np.minimum(self.lo, a.min(axis=0))
        self.hi = np.maximum(self.hi, a.max(axis=0))

    def to_dict(self, split: str = "train") -> dict:
        empty = self.n == 0

        def lst(x):
            return [None if empty else float(v) for v in x]

        return {
            "columns": list(VALUE_COLUMNS),
            "mean": lst(self.mean),
            "std": lst(np.sqrt(self.m2 / max(self.n, 1))),
            "min": lst(self.lo),
            "max": lst(self.hi),
            "split": split,
            "status": "ok",
            "n_particles": int(self.n),
            "ddof": 0,
        }


# ----------------------------------------------------------------------------- data-set folder
def check_out_dir(out: Path, resume: bool, overwrite: bool, can_resume: bool = True) -> None:
    """Refuse an output folder that holds anything but a data set (:data:`ENTRIES`, temporary files).

    can_resume : the caller has a ``resume`` option (build does, filter does not); the error
        names only the options that exist.
    """
    if not out.exists():
        return
    if not out.is_dir():
        raise GPDataError(f"output path {out} exists and is not a folder")
    entries = sorted(p.name for p in out.iterdir() if p.name != LOCK_NAME)  # the build's own lock
    if not entries:
        return
    foreign = [e for e in entries if e not in ENTRIES and not is_temp(e)]
    if not (resume or overwrite):
        how = ("pass resume=True (--resume) to finish an interrupted build there, or " if can_resume else "pass ")
        raise GPDataError(f"output folder {out} is not empty; {how}overwrite=True (--overwrite) to replace it")
    if foreign:
        raise GPDataError(f"refusing to {'overwrite' if overwrite else 'resume in'} {out}: it holds files that "
                          f"are not part of a gp_data data set: {', '.join(foreign[:5])}")


def clear_dataset(out: Path) -> None:
    """Remove a data set's files (dataset.json first: the folder stops being a data set at once)."""
    (out / DATASET_JSON).unlink(missing_ok=True)
    remove_temps(out)
    for t in TABLES.values():
        if t.path:
            (out / t.path).unlink(missing_ok=True)
    (out / CARD).unlink(missing_ok=True)
    parts = out / PARTICLES_DIR
    if parts.is_dir():
        for p in parts.iterdir():
            if p.is_file() and (p.suffix == ".parquet" or is_temp(p)):
                p.unlink()
        try:
            parts.rmdir()
        except OSError:
            pass
    shutil.rmtree(out / STAGING, ignore_errors=True)


def counts_of(rows: list[dict], n_particles: int) -> dict:
    """The ``counts`` field of dataset.json from the garments rows."""
    st = Counter(r["status"] for r in rows)
    cat = Counter(r["category"] for r in rows if r["category"] is not None)
    sp = Counter(r["split"] for r in rows if r["status"] == "ok")
    return {"garments": len(rows), "particles": int(n_particles),
            "status": {k: st.get(k, 0) for k in ("ok", "filtered", "failed")},
            "category": {k: cat[k] for k in sorted(cat)},
            "split": {k: sp.get(k, 0) for k in ("train", "val")}}


def identical_input_groups(rows: list[dict]) -> list[list[str]]:
    """Garment ids sharing a non-empty ``input_hash``, each group in row order (groups of 2+).

    A data-set-level record (dataset.json ``duplicates.identical_inputs``): no garment row
    names another garment, so a copy sorting before a garment leaves that garment's row as is.
    """
    groups: dict[str, list[str]] = {}
    for r in rows:
        if r["input_hash"]:
            groups.setdefault(r["input_hash"], []).append(r["garment"])
    return [g for g in groups.values() if len(g) > 1]


def duplicates_entry(names: list[dict], rows: list[dict]) -> dict:
    """dataset.json ``duplicates``: folder names held by several folders (``names``: the
    ``{"name", "ids", "sources"}`` records of :func:`gp_data.dataset.build.named_ids`) and the
    identical-input groups of ``rows``."""
    groups = identical_input_groups(rows)
    return {"names": {"count": len(names), "list": names},
            "identical_inputs": {"groups": len(groups), "garments": sum(map(len, groups)), "list": groups}}


def validate_info(doc: dict) -> None:
    """Check a dataset.json document against schemas/dataset.schema.json."""
    import jsonschema  # here, not at the top: workers never validate a manifest (~0.2 s of imports)

    try:
        jsonschema.validate(doc, load_schema("dataset.schema.json"))
    except jsonschema.ValidationError as exc:
        where = "$" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in exc.absolute_path)
        raise GPDataError(f"dataset.json does not match its schema at {where}: {exc.message}") from None


class DatasetWriter:
    """Write a data set into ``out``: shards as garments come, the index (tables, dataset.json) last.

    Usage::

        with DatasetWriter(out, shard_rows, rows) as w:
            for i, table in garment_tables:   # i: index into rows
                w.add(i, table)
            w.finish(panels, info, after_counts)
        doc = w.doc

    rows : garments rows in build order (every column but shard / row_offset / row_group, which
        :meth:`add` fills in)
    On a normal exit the last shard is closed, shards of an earlier, larger data set in ``out``
    are removed, and garments.parquet, panels.parquet and finally dataset.json are written; on
    an exception the unfinished shard is dropped and no index is written.
    """

    def __init__(self, out: str | Path, shard_rows: int, rows: list[dict]):
        self.out = Path(out)
        self.shard_rows = int(shard_rows)
        self.rows = rows
        self.stats = ColumnStats()
        self.n_particles = 0
        self.doc: dict | None = None
        self._index: tuple | None = None

    def __enter__(self) -> Self:
        remove_temps(self.out)
        remove_temps(self.out / PARTICLES_DIR)
        for r in self.rows:
            r["shard"], r["row_offset"], r["row_group"] = None, -1, -1
        self._shards = ShardWriter(self.out, self.shard_rows, LAYOUT)
        return self

    def add(self, i: int, table: pa.Table) -> None:
        """Append the particle table of ``rows[i]`` (ok train rows also enter the statistics)."""
        r = self.rows[i]
        placed = self._shards.add(table)
        r["shard"], r["row_offset"], r["row_group"] = placed.shard, placed.row_offset, placed.row_group
        self.n_particles += table.num_rows
        if r["status"] == "ok" and r["split"] == "train":
            self.stats.add_table(table)

    def finish(self, panels: pa.Table, info: dict, after_counts: dict | None = None,
               patterns: list | None = None) -> None:
        """What the index needs besides the rows.

        panels : the panels table
        info : the dataset.json fields before "counts" (format, writer, config, input root, ...)
        after_counts : fields placed right after "counts" (e.g. duplicates)
        patterns : :func:`gp_data.pattern.table.pattern_entry` records (build order), written as
            patterns.parquet + stitches.parquet for the ok garments; None writes no pattern tables
        """
        self._index = (panels, info, after_counts or {}, patterns)

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self._shards.abort()
            return
        if self._index is None:
            self._shards.abort()
            raise GPDataError("DatasetWriter: finish() was not called; no index written")
        shards = self._shards.close()
        keep = {s["path"] for s in shards}
        for p in sorted((self.out / PARTICLES_DIR).iterdir()):  # shards of an earlier, larger build here
            if p.is_file() and f"{PARTICLES_DIR}/{p.name}" not in keep:
                p.unlink()
        panels, info, after_counts, patterns = self._index
        tg, tp = TABLES["garments"], TABLES["panels"]
        g = write_parquet(self.out / tg.path, rows_table(self.rows, "garments"), tg.layout)
        pn = write_parquet(self.out / tp.path, panels, tp.layout)
        doc = dict(info)
        doc["counts"] = counts_of(self.rows, self.n_particles)
        doc.update(after_counts)
        doc["stats"] = self.stats.to_dict()
        doc["layout"] = {"shard_rows": self.shard_rows, **LAYOUT}
        doc["shards"] = shards
        doc["garments"] = {"path": tg.path, **g}
        doc["panels"] = {"path": tp.path, **pn}
        if patterns is not None:
            ok = {r["garment"] for r in self.rows if r["status"] == "ok"}
            train = {r["garment"] for r in self.rows if r["status"] == "ok" and r["split"] == "train"}
            doc["patterns"] = write_pattern_tables(self.out, [e for e in patterns if e["garment"] in ok], train,
                                                   write_parquet, TABLES["patterns"].layout)
        validate_info(doc)
        write_card(self.out, doc)  # README.md, the Hugging Face dataset card (before the manifest, which is last)
        write_json(self.out / DATASET_JSON, doc)
        self.doc = doc


def write_dataset(out: Path, rows: list[dict], panels: pa.Table, garment_tables, info: dict,
                  shard_rows: int, after_counts: dict | None = None, patterns: list | None = None) -> dict:
    """Write a whole data set with :class:`DatasetWriter`; returns the dataset.json document.

    garment_tables : iterator of (row index, particle table) for the rows that have particles,
        in build order; the other arguments as in :class:`DatasetWriter`.
    """
    with DatasetWriter(out, shard_rows, rows) as w:
        for i, t in garment_tables:
            w.add(i, t)
        w.finish(panels, info, after_counts, patterns)
    return w.doc
