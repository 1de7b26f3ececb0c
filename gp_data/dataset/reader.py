"""Reading data sets and particle files: the one reader API.

* :func:`read_info` — ``dataset.json`` of a finished data set (one error type: a categorised
  :class:`~gp_data.errors.GarmentError` naming the file and field).
* :func:`read_garments`, :func:`read_panels` — the manifest tables.
* :func:`read_garment_rows`, :func:`read_garment` — one garment's rows, decoding only the row
  groups that hold them.
* :func:`read_table` / :func:`read_particles` — particle rows of any *source*: a data-set folder,
  a shard or any particle Parquet file, a ``gpdata particles`` output folder
  (``particles.parquet``), a ``gpdata sample`` / ``gpdata edit`` output folder
  (``sample.parquet``, ``edit.parquet``, ...), or a folder of particle Parquet files.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from gp_data.dataset.format import (
    DATASET_JSON,
    FORMAT,
    PARTICLES_DIR,
    TABLES,
    VALUE_COLUMNS,
    arrow_schema,
)
from gp_data.errors import GarmentError
from gp_data.records import Particles

# The file a folder written by one of our commands holds its particles in, by preference.
OUTPUT_FILES = ("particles.parquet", "sample.parquet", "edit.parquet")


# ----------------------------------------------------------------------------- dataset.json
def read_info_fingerprint(dataset: str | Path) -> tuple[dict, str]:
    """``dataset.json`` of a finished data set and the sha256 of its bytes (its fingerprint).

    Raises
    ------
    GarmentError : ``missing_file`` (no dataset.json: not a data set, or an unfinished build),
        ``bad_json``, ``schema_violation`` (another format, malformed ``stats``).
    """
    path = Path(dataset) / DATASET_JSON
    try:
        raw = path.read_bytes()
    except (FileNotFoundError, NotADirectoryError):
        raise GarmentError("missing_file", "no dataset.json: not a finished gp_data data set (or an unfinished "
                           "build)", file=str(path)) from None
    try:
        info = json.loads(raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise GarmentError("bad_json", f"dataset.json is not JSON: {e}", file=str(path)) from None
    if not isinstance(info, dict) or info.get("format") != FORMAT:
        got = info.get("format") if isinstance(info, dict) else type(info).__name__
        raise GarmentError("schema_violation", f"unsupported format {got!r} (expected {FORMAT!r})",
                           file=str(path), field="$.format")
    stats = info.get("stats") or {}
    for key in ("mean", "std"):
        if len(stats.get(key) or []) != len(VALUE_COLUMNS):
            raise GarmentError("schema_violation", f"stats.{key} must hold {len(VALUE_COLUMNS)} numbers",
                               file=str(path), field=f"$.stats.{key}")
    if list(stats.get("columns", VALUE_COLUMNS)) != list(VALUE_COLUMNS):
        raise GarmentError("schema_violation", f"stats.columns must be {list(VALUE_COLUMNS)}",
                           file=str(path), field="$.stats.columns")
    return info, hashlib.sha256(raw).hexdigest()


def read_info(dataset: str | Path) -> dict:
    """``dataset.json`` of a finished data set (errors as :func:`read_info_fingerprint`)."""
    return read_info_fingerprint(dataset)[0]


def is_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding a ``dataset.json``."""
    return (Path(path) / DATASET_JSON).is_file()


# ----------------------------------------------------------------------------- manifest tables
def _read_file(path: Path, columns=None) -> pa.Table:
    try:
        return pq.ParquetFile(path).read(columns=columns)
    except FileNotFoundError:
        raise GarmentError("missing_file", "file not found", file=str(path)) from None
    except (OSError, pa.ArrowException) as e:
        raise GarmentError("schema_violation", f"not a readable Parquet file: {e}", file=str(path)) from None


def read_garments(dataset: str | Path, columns: list[str] | None = None) -> pa.Table:
    """garments.parquet of a data set."""
    return _read_file(Path(dataset) / TABLES["garments"].path, columns)


def read_panels(dataset: str | Path, columns: list[str] | None = None) -> pa.Table:
    """panels.parquet of a data set."""
    return _read_file(Path(dataset) / TABLES["panels"].path, columns)


# ----------------------------------------------------------------------------- garment rows
def row_group_starts(pf: pq.ParquetFile) -> np.ndarray:
    """(groups + 1,) int64: the first row of each row group of ``pf``, then its row count."""
    md = pf.metadata
    return np.concatenate([[0], np.cumsum([md.row_group(i).num_rows for i in range(md.num_row_groups)])]
                          ).astype(np.int64)


def groups_of_rows(starts: np.ndarray, offset: int, n: int) -> range:
    """The row groups holding rows ``offset .. offset + n`` of a file with row-group ``starts``."""
    g0 = int(np.searchsorted(starts, offset, side="right") - 1)
    g1 = int(np.searchsorted(starts, offset + n, side="left"))  # exclusive
    return range(g0, max(g1, g0 + 1))


def read_rows(pf: pq.ParquetFile, offset: int, n: int, columns: list[str] | None = None,
              starts: np.ndarray | None = None) -> pa.Table:
    """Rows ``offset .. offset + n`` of ``pf``, decoding only the row groups that hold them."""
    starts = row_group_starts(pf) if starts is None else starts
    groups = groups_of_rows(starts, offset, n)
    t = pf.read_row_groups(list(groups), columns=columns) if len(groups) > 1 else \
        pf.read_row_group(groups[0], columns=columns)
    return t.slice(offset - int(starts[groups[0]]), n)


def read_garment_rows(dataset: str | Path, shard: str, row_offset: int, n: int, columns: list[str] | None = None,
                      files: dict | None = None) -> pa.Table:
    """The ``n`` particle rows of one garment (``shard``, ``row_offset`` from garments.parquet).

    ``files`` caches open ParquetFile objects (and their row-group starts) across calls.
    """
    files = {} if files is None else files
    hit = files.get(shard)
    if hit is None:
        path = Path(dataset) / shard
        try:
            pf = pq.ParquetFile(path)
        except FileNotFoundError:
            raise GarmentError("missing_file", "shard not found", file=str(path)) from None
        except (OSError, pa.ArrowException) as e:
            raise GarmentError("schema_violation", f"not a readable Parquet file: {e}", file=str(path)) from None
        hit = files[shard] = (pf, row_group_starts(pf))
    pf, starts = hit
    return read_rows(pf, int(row_offset), int(n), columns, starts)


def read_garment(dataset: str | Path, garment: str, columns: list[str] | None = None) -> pa.Table:
    """The particle rows of garment ``garment`` (looked up in garments.parquet)."""
    g = read_garments(dataset, ["garment", "status", "shard", "row_offset", "n_particles"])
    hits = np.flatnonzero(g.column("garment").to_numpy(zero_copy_only=False).astype(str) == garment)
    if len(hits) == 0:
        raise GarmentError("schema_violation", f"no garment {garment!r} in the data set; it holds "
                           f"{ids_hint(g.column('garment').to_pylist())}",
                           file=str(Path(dataset) / TABLES["garments"].path), field="garment")
    row = g.slice(int(hits[0]), 1).to_pylist()[0]
    if row["shard"] is None:
        raise GarmentError("schema_violation", f"garment {garment!r} has no particles (status {row['status']})",
                           file=str(Path(dataset) / TABLES["garments"].path), field="shard")
    return read_garment_rows(dataset, row["shard"], row["row_offset"], row["n_particles"], columns)


# ----------------------------------------------------------------------------- any source
def source_files(source: str | Path) -> list[Path]:
    """The particle Parquet files of a source that is not a data set (see the module notes)."""
    p = Path(source)
    if p.is_file():
        return [p]
    if not p.is_dir():
        raise GarmentError("missing_file", "no such file or folder", file=str(p))
    for name in OUTPUT_FILES:
        if (p / name).is_file():
            return [p / name]
    folder = p / PARTICLES_DIR if (p / PARTICLES_DIR).is_dir() else p
    files = [f for f in sorted(folder.glob("*.parquet")) if not f.name.startswith(".")]
    if not files:
        raise GarmentError("missing_file", "no particle Parquet file found", file=str(p))
    return files


def read_table(source: str | Path, garment: str | None = None, columns: list[str] | None = None) -> pa.Table:
    """Particle rows of a source (see the module notes), all garments or only ``garment``.

    ``columns``: the columns to read (default: all the file has). A data set is read through
    its manifest (only the garment's row groups when ``garment`` is given).

    Raises
    ------
    GarmentError : ``missing_file`` (no such source), ``schema_violation`` (unreadable file, no
        such garment, a ``garment`` asked of a file without a garment column).
    """
    p = Path(source)
    if is_dataset(p):
        if garment is not None:
            return read_garment(p, garment, columns)
        info = read_info(p)
        files = [p / s["path"] for s in info["shards"]]
        if not files:
            schema = arrow_schema("particles")
            return pa.schema([f for f in schema if columns is None or f.name in columns]).empty_table()
    else:
        files = source_files(p)
    t = pa.concat_tables([_read_file(f, columns) for f in files]) if len(files) > 1 else _read_file(files[0], columns)
    return t if garment is None else select_garment(t, garment, p)


def select_garment(t: pa.Table, garment: str, source: str | Path = "") -> pa.Table:
    """The rows of ``garment`` in a particle table (GarmentError naming ``source`` when none)."""
    if "garment" not in t.column_names:
        raise GarmentError("schema_violation", "file has no garment column to select from", file=str(source),
                           field="garment")
    rows = t.filter(pc.equal(t.column("garment"), garment))
    if rows.num_rows == 0:
        raise GarmentError("schema_violation", f"no rows of garment {garment!r}; the file holds "
                           f"{ids_hint(pc.unique(t.column('garment')).to_pylist())}", file=str(source), field="garment")
    return rows


def ids_hint(ids: list, k: int = 5) -> str:
    """The first ``k`` garment ids and their count, for an error that names what there is."""
    if not ids:
        return "no garment"
    return ", ".join(map(str, ids[:k])) + (f", ... ({len(ids)} in all)" if len(ids) > k else "")


def garment_runs(names) -> list[tuple[str, np.ndarray]]:
    """(garment, row indices) per distinct name of a garment column, in order of first appearance."""
    names = np.asarray(names).astype(str)
    if len(names) == 0:
        return []
    uniq, first, inverse = np.unique(names, return_index=True, return_inverse=True)
    order = np.argsort(inverse, kind="stable")
    counts = np.bincount(inverse, minlength=len(uniq))
    groups = np.split(order, np.cumsum(counts)[:-1])
    return [(str(uniq[k]), groups[k]) for k in np.argsort(first, kind="stable")]


def _col(t: pa.Table, c: str) -> np.ndarray:
    return t.column(c).to_numpy(zero_copy_only=False)


def to_particles(t: pa.Table, garment: str = "", draped: bool = True) -> Particles:
    """A particle table of one garment -> a :class:`~gp_data.records.Particles` record.

    u, v, x, y, z, boundary are required; ``panel`` defaults to -1 (unknown) when absent.
    """
    missing = [c for c in VALUE_COLUMNS if c not in t.column_names]
    if missing:
        raise GarmentError("schema_violation", f"particle table lacks column(s) {missing}", field=",".join(missing))
    panel = _col(t, "panel").astype(np.int16) if "panel" in t.column_names else np.full(t.num_rows, -1, np.int16)
    return Particles(garment=garment,
                     uv=np.column_stack([_col(t, "u"), _col(t, "v")]).astype(np.float32, copy=False),
                     xyz=np.column_stack([_col(t, "x"), _col(t, "y"), _col(t, "z")]).astype(np.float32, copy=False),
                     boundary=_col(t, "boundary").astype(bool), panel=panel, draped=draped)


def read_particles(source: str | Path, garment: str | None = None) -> Particles:
    """One garment's particles of a source (see the module notes) as a typed record.

    garment : its id; default the first garment of the source (in file order)

    Returns
    -------
    Particles : uv (n, 2) float32 cm, xyz (n, 3) float32 cm, boundary (n,) bool, panel (n,) int16
    """
    p = Path(source)
    if garment is None and is_dataset(p):
        g = read_garments(p, ["garment", "shard"])
        have = [n for n, s in zip(g.column("garment").to_pylist(), g.column("shard").to_pylist()) if s is not None]
        if not have:
            raise GarmentError("schema_violation", "the data set has no garment with particles",
                               file=str(p / TABLES["garments"].path), field="shard")
        garment = have[0]
    t = read_table(p, garment)
    if garment is None and "garment" in t.column_names and t.num_rows:
        garment = t.column("garment")[0].as_py()
        t = select_garment(t, garment, p)
    draped = True
    if is_dataset(p):
        g = read_garments(p, ["garment", "draped"])
        hit = np.flatnonzero(_col(g, "garment").astype(str) == garment)
        draped = bool(g.column("draped")[int(hit[0])].as_py()) if len(hit) else True
    return to_particles(t, garment or p.stem, draped)
