"""Parquet particle shards: schemas, deterministic atomic writers, readers, statistics.

Everything a data set holds on disk is written here, always to a temporary name in the
destination folder and then ``os.replace``-d, so a reader (or a killed build) never sees a
half file. Writer settings are fixed (:data:`LAYOUT`) and pyarrow writes no timestamps, so
the same rows give the same bytes with the same pyarrow version.

The Arrow schemas are built from the JSON descriptions in ``schemas/*.schema.json`` (the
property order is the column order, ``x-arrow-type`` the Arrow type, ``"null"`` in a
property's type list makes it nullable); the same files let a validator check rows.
"""
from __future__ import annotations

import hashlib
import json
import os
import uuid
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gp_data.errors import GPDataError
from gp_data.resources import load_schema

FORMAT = "gp_data/1"
PARTICLE_COLUMNS = ("garment", "panel", "u", "v", "x", "y", "z", "boundary")
STAT_COLUMNS = ("u", "v", "x", "y", "z", "boundary")
FLOAT_COLUMNS = ("u", "v", "x", "y", "z")

# Chosen with benchmarks/parquet_layout.py on the real garments (see docs/dataset-format.md):
# byte-stream-split floats compress ~25% better than plain ones under zstd; level 9 is a few
# % smaller than 3 at a write cost the build never notices; reading is unaffected by either.
# The garment column is plain-encoded: a run of one repeated name costs zstd almost nothing.
LAYOUT = {
    "compression": "zstd",
    "compression_level": 9,
    "byte_stream_split": list(FLOAT_COLUMNS),
    "dictionary": [],
    "row_group_rows": 65536,
    "data_page_version": "2.0",
}

# garments.parquet / panels.parquet: small tables of repetitive strings, dictionary-encoded.
TABLE_LAYOUT = {
    "compression": "zstd",
    "compression_level": 9,
    "byte_stream_split": [],
    "dictionary": True,
    "row_group_rows": 1 << 20,
    "data_page_version": "2.0",
}

_ARROW_TYPES = {
    "string": pa.string(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
}


# ----------------------------------------------------------------------------- schemas
@cache
def arrow_schema(table: str) -> pa.Schema:
    """The Arrow schema of ``particles``, ``garments`` or ``panels`` (from its JSON description)."""
    doc = load_schema(f"{table}.schema.json")
    fields = []
    for name, prop in doc["properties"].items():
        types = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
        fields.append(pa.field(name, _ARROW_TYPES[prop["x-arrow-type"]], nullable="null" in types))
    return pa.schema(fields)


def columns(table: str) -> tuple[str, ...]:
    return tuple(arrow_schema(table).names)


def particle_table(garment: str, panel, uv, xyz, boundary) -> pa.Table:
    """The particle rows of one garment.

    Parameters
    ----------
    garment : garment id, repeated on every row
    panel : (n,) int16 panel index
    uv : (n, 2) float32, cm
    xyz : (n, 3) float32, cm
    boundary : (n,) bool
    """
    uv = np.asarray(uv, dtype=np.float32)
    xyz = np.asarray(xyz, dtype=np.float32)
    n = len(uv)
    arrays = [
        repeated_string(garment, n),
        pa.array(np.asarray(panel, dtype=np.int16)),
        pa.array(np.ascontiguousarray(uv[:, 0])),
        pa.array(np.ascontiguousarray(uv[:, 1])),
        pa.array(np.ascontiguousarray(xyz[:, 0])),
        pa.array(np.ascontiguousarray(xyz[:, 1])),
        pa.array(np.ascontiguousarray(xyz[:, 2])),
        pa.array(np.asarray(boundary, dtype=bool)),
    ]
    return pa.Table.from_arrays(arrays, schema=arrow_schema("particles"))


def repeated_string(value: str, n: int) -> pa.Array:
    """A string array of ``n`` copies of ``value``, built from buffers (no per-row Python objects)."""
    b = value.encode()
    offsets = (np.arange(n + 1, dtype=np.int64) * len(b))
    if offsets[-1] < 2**31:
        return pa.StringArray.from_buffers(n, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(b * n))
    return pa.LargeStringArray.from_buffers(n, pa.py_buffer(offsets), pa.py_buffer(b * n)).cast(pa.string())


def rows_table(rows: list[dict], table: str) -> pa.Table:
    """A list of row dicts -> an Arrow table of ``table``'s schema (missing keys must not exist)."""
    schema = arrow_schema(table)
    cols = {name: [r[name] for r in rows] for name in schema.names}
    return pa.Table.from_pydict(cols, schema=schema)


def columns_table(cols: dict, table: str) -> pa.Table:
    """A dict of column -> list -> an Arrow table of ``table``'s schema."""
    schema = arrow_schema(table)
    return pa.Table.from_pydict({name: cols[name] for name in schema.names}, schema=schema)


# ----------------------------------------------------------------------------- files
def sha256_file(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def temp_path(path: Path) -> Path:
    """A unique hidden temporary name beside ``path`` (same folder, so os.replace is atomic)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def is_temp(path: Path) -> bool:
    return path.name.startswith(".") and ".tmp-" in path.name


def remove_temps(folder: Path) -> None:
    """Delete the temporary files a killed writer left in ``folder`` (not recursive)."""
    if folder.is_dir():
        for p in folder.iterdir():
            if p.is_file() and is_temp(p):
                p.unlink(missing_ok=True)


def commit(tmp: Path, path: Path) -> None:
    """fsync ``tmp`` then rename it to ``path`` (atomic within a folder)."""
    # fsync before the rename: after a crash the final name never points at unwritten data.
    fd = os.open(tmp, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    tmp = temp_path(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
        commit(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def dumps_json(doc) -> bytes:
    """Canonical JSON bytes (indent 2, keys in insertion order, exact float repr, trailing newline)."""
    return (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode()


def atomic_write_json(path: str | Path, doc) -> None:
    atomic_write_bytes(path, dumps_json(doc))


def writer_options(layout: dict = LAYOUT, schema: pa.Schema | None = None) -> dict:
    """Keyword arguments of ``pq.ParquetWriter`` / ``pq.write_table`` for ``layout``."""
    names = set(schema.names) if schema is not None else set(PARTICLE_COLUMNS)
    bss = [c for c in layout["byte_stream_split"] if c in names]
    if layout["dictionary"] is True:
        dictionary = True
    else:
        dictionary = [c for c in layout["dictionary"] if c in names] or False
    return {
        "compression": layout["compression"],
        "compression_level": layout["compression_level"],
        "use_dictionary": dictionary,
        "use_byte_stream_split": bss if bss else False,
        "write_statistics": True,
        "data_page_version": layout["data_page_version"],
        "version": "2.6",
    }


def write_parquet(path: str | Path, table: pa.Table, layout: dict = LAYOUT, row_group_rows: int | None = None) -> dict:
    """Write ``table`` atomically; returns ``{"rows", "bytes", "sha256"}``.

    Row groups hold ``row_group_rows`` rows (default: the whole table in one group).
    """
    path = Path(path)
    tmp = temp_path(path)
    try:
        table = table.combine_chunks()
        pq.write_table(table, tmp, row_group_size=max(1, row_group_rows or table.num_rows),
                       **writer_options(layout, table.schema))
        info = {"rows": table.num_rows, "bytes": tmp.stat().st_size, "sha256": sha256_file(tmp)}
        commit(tmp, path)
        return info
    finally:
        tmp.unlink(missing_ok=True)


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
    """

    def __init__(self, root: str | Path, shard_rows: int, layout: dict = LAYOUT):
        self.root = Path(root)
        self.dir = self.root / "particles"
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

    def _shard_name(self, k: int) -> str:
        return f"particles/part-{k:05d}.parquet"

    def _open(self) -> None:
        path = self.root / self._shard_name(len(self.shards))
        self._tmp = temp_path(path)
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
        rel = self._shard_name(len(self.shards))
        path = self.root / rel
        info = {"path": rel, "rows": self._rows, "row_groups": self._groups,
                "bytes": self._tmp.stat().st_size, "sha256": sha256_file(self._tmp)}
        commit(self._tmp, path)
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
        placed = Placed(self._shard_name(len(self.shards)), self._rows, self._groups)
        self._pending.append(table)
        self._pending_rows += n
        self._rows += n
        return placed

    def close(self) -> list[dict]:
        """Finish the last shard; returns ``[{"path", "rows", "row_groups", "bytes", "sha256"}]``."""
        self._close_shard()
        return self.shards

    def abort(self) -> None:
        if self._writer is not None:
            try:
                self._writer.close()
            finally:
                self._tmp.unlink(missing_ok=True)
                self._writer = None


# ----------------------------------------------------------------------------- statistics
@dataclass
class ColumnStats:
    """Exact, order-fixed per-column statistics of the particle columns (:data:`STAT_COLUMNS`).

    Each garment contributes (n, mean, M2, min, max) computed in float64 from its float32 rows;
    garments are merged one by one in build order with Chan et al.'s pairwise update, so the
    result depends only on the data and the order, never on how the build was parallelised.
    ``std`` is the population standard deviation (ddof = 0).
    """

    n: int = 0
    mean: np.ndarray = field(default_factory=lambda: np.zeros(len(STAT_COLUMNS)))
    m2: np.ndarray = field(default_factory=lambda: np.zeros(len(STAT_COLUMNS)))
    lo: np.ndarray = field(default_factory=lambda: np.full(len(STAT_COLUMNS), np.inf))
    hi: np.ndarray = field(default_factory=lambda: np.full(len(STAT_COLUMNS), -np.inf))

    def add_table(self, table: pa.Table) -> None:
        """Merge one garment's particle rows."""
        if table.num_rows == 0:
            return
        a = np.column_stack([table.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
                             for c in STAT_COLUMNS])  # (n, 6) float64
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
            "columns": list(STAT_COLUMNS),
            "mean": lst(self.mean),
            "std": lst(np.sqrt(self.m2 / max(self.n, 1))),
            "min": lst(self.lo),
            "max": lst(self.hi),
            "split": split,
            "status": "ok",
            "n_particles": int(self.n),
            "ddof": 0,
        }


# ----------------------------------------------------------------------------- reading
def read_info(dataset_dir: str | Path) -> dict:
    """``dataset.json`` of a finished data set (GPDataError when there is none)."""
    p = Path(dataset_dir) / "dataset.json"
    if not p.is_file():
        raise GPDataError(f"{dataset_dir} is not a finished gp_data data set (no dataset.json)")
    info = json.loads(p.read_text())
    if info.get("format") != FORMAT:
        raise GPDataError(f"{p}: unsupported format {info.get('format')!r} (expected {FORMAT})")
    return info


def read_garments(dataset_dir: str | Path) -> pa.Table:
    return pq.ParquetFile(Path(dataset_dir) / "garments.parquet").read()


def read_panels(dataset_dir: str | Path) -> pa.Table:
    return pq.ParquetFile(Path(dataset_dir) / "panels.parquet").read()


def read_garment_rows(dataset_dir: str | Path, shard: str, row_offset: int, row_group: int, n: int,
                      columns: list[str] | None = None, _files: dict | None = None) -> pa.Table:
    """The ``n`` particle rows of one garment, reading only its row group.

    ``row_offset`` is the garment's first row in the shard (garments.parquet), ``row_group``
    its row group. ``_files`` caches open ParquetFile objects across calls.
    """
    files = {} if _files is None else _files
    pf = files.get(shard)
    if pf is None:
        pf = files[shard] = pq.ParquetFile(Path(dataset_dir) / shard)
    md = pf.metadata
    start = sum(md.row_group(i).num_rows for i in range(row_group))
    t = pf.read_row_group(row_group, columns=columns)
    return t.slice(row_offset - start, n)


def read_garment(dataset_dir: str | Path, garment: str, columns: list[str] | None = None) -> pa.Table:
    """The particle rows of garment ``garment`` (looked up in garments.parquet)."""
    g = read_garments(dataset_dir)
    names = g.column("garment").to_pylist()
    try:
        i = names.index(garment)
    except ValueError:
        raise GPDataError(f"no garment {garment!r} in {dataset_dir}") from None
    row = g.slice(i, 1).to_pylist()[0]
    if row["shard"] is None:
        raise GPDataError(f"garment {garment!r} has no particles (status {row['status']})")
    return read_garment_rows(dataset_dir, row["shard"], row["row_offset"], row["row_group"], row["n_particles"],
                             columns)
