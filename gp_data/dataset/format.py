"""The gp_data data-set format (``gp_data/1``): version, files, tables, columns, Arrow schemas.

This module is the one definition of what a data set holds on disk; the writer
(:mod:`gp_data.dataset.writer`), the reader (:mod:`gp_data.dataset.reader`), validation and
training all take names, schemas and Parquet settings from here. docs/dataset-format.md
describes the format for users.

A table is described once, in :data:`TABLES` (its file and Parquet layout) and in
``schemas/<name>.schema.json`` (its columns: property order is column order,
``x-arrow-type`` the Arrow type, ``"null"`` in a property's type list makes it nullable).
Adding a table is one entry in :data:`TABLES` plus its schema file (see docs/ARCHITECTURE.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import pyarrow as pa

from gp_data.resources import load_schema

FORMAT = "gp_data/1"

DATASET_JSON = "dataset.json"  # the manifest; written last, its presence marks a finished data set
PARTICLES_DIR = "particles"
STAGING = ".staging"  # an unfinished build's work folder (removed when the build finishes)

# The columns of the particle table (garment, panel, u, v, x, y, z, boundary), in file order.
PARTICLE_COLUMNS = ("garment", "panel", "u", "v", "x", "y", "z", "boundary")
# The six per-particle values, in the order of dataset.json ``stats``, of model channels and of
# every (n, 6) particle array: u, v, x, y, z (cm), boundary (0/1).
VALUE_COLUMNS = ("u", "v", "x", "y", "z", "boundary")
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

# Small tables of repetitive strings (garments, panels): dictionary-encoded, one row group.
TABLE_LAYOUT = {
    "compression": "zstd",
    "compression_level": 9,
    "byte_stream_split": [],
    "dictionary": True,
    "row_group_rows": 1 << 20,
    "data_page_version": "2.0",
}


@dataclass(frozen=True)
class Table:
    """One table of the format.

    name : the table's name, also its schema file ``schemas/<name>.schema.json`` (the pattern
        tables, whose columns are nested lists, take their Arrow schema from
        :mod:`gp_data.pattern.table` instead)
    path : its file relative to the data-set folder (``None``: sharded, see :func:`shard_path`)
    layout : Parquet writer settings (:data:`LAYOUT` or :data:`TABLE_LAYOUT`)
    """

    name: str
    path: str | None
    layout: dict


# Every table, in the order the writer writes them (dataset.json comes after all of them).
TABLES = {
    "particles": Table("particles", None, LAYOUT),
    "garments": Table("garments", "garments.parquet", TABLE_LAYOUT),
    "panels": Table("panels", "panels.parquet", TABLE_LAYOUT),
    "patterns": Table("patterns", "patterns.parquet", TABLE_LAYOUT),
    "stitches": Table("stitches", "stitches.parquet", TABLE_LAYOUT),
}

CARD = "README.md"  # the Hugging Face dataset card (gp_data.dataset.card), written just before dataset.json

# The entries of a data-set folder that the format owns (anything else is not ours to delete).
ENTRIES = frozenset({DATASET_JSON, PARTICLES_DIR, STAGING, CARD} | {t.path for t in TABLES.values() if t.path})


def shard_path(k: int) -> str:
    """Path of particle shard ``k`` relative to the data-set folder."""
    return f"{PARTICLES_DIR}/part-{k:05d}.parquet"


_ARROW_TYPES = {
    "string": pa.string(),
    "int16": pa.int16(),
    "int32": pa.int32(),
    "int64": pa.int64(),
    "float32": pa.float32(),
    "float64": pa.float64(),
    "bool": pa.bool_(),
}


@cache
def arrow_schema(table: str) -> pa.Schema:
    """The Arrow schema of a table of :data:`TABLES` (from its JSON description)."""
    doc = load_schema(f"{table}.schema.json")
    fields = []
    for name, prop in doc["properties"].items():
        types = prop["type"] if isinstance(prop["type"], list) else [prop["type"]]
        fields.append(pa.field(name, _ARROW_TYPES[prop["x-arrow-type"]], nullable="null" in types))
    return pa.schema(fields)


def columns(table: str) -> tuple[str, ...]:
    """Column names of ``table``, in file order."""
    return tuple(arrow_schema(table).names)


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


# ----------------------------------------------------------------------------- building tables
def particle_table(garment: str, panel, uv, xyz, boundary) -> pa.Table:
    """The particle rows of one garment.

    Parameters
    ----------
    garment : garment id, repeated on every row
    panel : (n,) int16 panel index (-1 where unknown, e.g. generated samples)
    uv : (n, 2) float32, cm
    xyz : (n, 3) float32, cm
    boundary : (n,) bool
    """
    uv = np.asarray(uv, dtype=np.float32)
    xyz = np.asarray(xyz, dtype=np.float32)
    n = len(uv)
    arrays = [
        repeated_string(garment, n),
        _numeric(np.asarray(panel, dtype=np.int16), pa.int16()),
        _numeric(uv[:, 0], pa.float32()),
        _numeric(uv[:, 1], pa.float32()),
        _numeric(xyz[:, 0], pa.float32()),
        _numeric(xyz[:, 1], pa.float32()),
        _numeric(xyz[:, 2], pa.float32()),
        pa.Array.from_buffers(pa.bool_(), n, [None, pa.py_buffer(np.packbits(np.asarray(boundary, dtype=bool),
                                                                             bitorder="little"))]),
    ]
    return pa.Table.from_arrays(arrays, schema=arrow_schema("particles"))


def _numeric(a: np.ndarray, typ: pa.DataType) -> pa.Array:
    """A null-free Arrow array over a copy of ``a``'s values. Built from buffers: ``pa.array``
    on numpy imports pandas (~0.3 s) the first time a worker makes a table."""
    return pa.Array.from_buffers(typ, len(a), [None, pa.py_buffer(np.ascontiguousarray(a).copy())])


def repeated_string(value: str, n: int) -> pa.Array:
    """A string array of ``n`` copies of ``value``, built from buffers (no per-row Python objects)."""
    b = value.encode()
    offsets = (np.arange(n + 1, dtype=np.int64) * len(b))
    if offsets[-1] < 2**31:
        return pa.StringArray.from_buffers(n, pa.py_buffer(offsets.astype(np.int32)), pa.py_buffer(b * n))
    return pa.LargeStringArray.from_buffers(n, pa.py_buffer(offsets), pa.py_buffer(b * n)).cast(pa.string())


def rows_table(rows: list[dict], table: str) -> pa.Table:
    """A list of row dicts (every column of ``table`` present) -> an Arrow table of its schema."""
    schema = arrow_schema(table)
    cols = {name: [r[name] for r in rows] for name in schema.names}
    return pa.Table.from_pydict(cols, schema=schema)


def columns_table(cols: dict, table: str) -> pa.Table:
    """A dict of column -> list -> an Arrow table of ``table``'s schema."""
    schema = arrow_schema(table)
    return pa.Table.from_pydict({name: cols[name] for name in schema.names}, schema=schema)
