"""The data set's pattern tables: ``patterns.parquet`` (one pattern tensor per garment) and ``stitches.parquet``.

``patterns.parquet``: one row per ok garment, in build order, aligned with the particles by garment id
and panel index (panel k of the tensor is ``panel`` k of the particles and of panels.parquet).
``stitches.parquet``: the spec's stitches, one row per stitch, edges as loop positions (edge e is
tensor row e + 1). The schemas live here until the data-set format module owns every table.
"""
from __future__ import annotations

import base64
import zlib
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from gp_data.dataset.format import TABLES
from gp_data.dataset.io import sha256_file
from gp_data.dataset.reader import read_info
from gp_data.errors import GPDataError
from gp_data.pattern.curves import edge_order
from gp_data.pattern.tensor import (
    E_MAX,
    M_MAX,
    VALID,
    D,
    PatternTensor,
    decode_pattern,
    encode_pattern,
    write_specification,
)
from gp_data.records import Pattern

PATTERNS_PATH = TABLES["patterns"].path
STITCHES_PATH = TABLES["stitches"].path
TENSOR_SIZE = M_MAX * (E_MAX + 1) * D

PATTERNS_SCHEMA = pa.schema([
    pa.field("garment", pa.string(), nullable=False),
    pa.field("panel_names", pa.list_(pa.string()), nullable=False),
    pa.field("n_panels", pa.int16(), nullable=False),
    pa.field("n_edges", pa.list_(pa.int16()), nullable=False),
    pa.field("n_stitches", pa.int32(), nullable=False),
    # (M_MAX, E_MAX + 1, D) float32, C order (docs/patterns.md)
    pa.field("tensor", pa.list_(pa.float32(), TENSOR_SIZE), nullable=False),
])
STITCHES_SCHEMA = pa.schema([
    pa.field("garment", pa.string(), nullable=False),
    pa.field("stitch", pa.int32(), nullable=False),  # index in the spec's stitch list
    pa.field("panel_a", pa.int16(), nullable=False),
    pa.field("edge_a", pa.int16(), nullable=False),
    pa.field("panel_b", pa.int16(), nullable=False),
    pa.field("edge_b", pa.int16(), nullable=False),
    pa.field("right_wrong", pa.bool_(), nullable=False),
])


def pattern_entry(garment: str, pattern: Pattern) -> dict:
    """A garment's pattern as a small JSON-able record (the build stages it between workers and the writer).

    Returns ``{"garment", "panel_names", "tensor" (zlib + base64 of the float32 bytes), "stitches"
    ([panel_a, edge_a, panel_b, edge_b, right_wrong] with loop positions)}``. Raises what
    :func:`~gp_data.pattern.tensor.encode_pattern` raises.
    """
    pt = encode_pattern(pattern)
    pos = {}
    for i, p in enumerate(pattern.panels):
        for j, k in enumerate(edge_order(p)):
            pos[(p.name, int(k))] = (i, j)
    st = [[*pos[(s.panel_a, s.edge_a)], *pos[(s.panel_b, s.edge_b)], bool(s.right_wrong)] for s in pattern.stitches]
    blob = base64.b64encode(zlib.compress(pt.tensor.tobytes(), 6)).decode()
    return {"garment": garment, "panel_names": list(pt.panel_names), "tensor": blob, "stitches": st}


def _entry_tensor(entry: dict) -> np.ndarray:
    return np.frombuffer(zlib.decompress(base64.b64decode(entry["tensor"])), dtype=np.float32)


def tensor_stats(tensors: np.ndarray) -> dict:
    """Per-channel statistics of pattern tensors over their valid rows.

    tensors : (n, M_MAX, E_MAX + 1, D) float32
    Returns ``{"pose": {...}, "edge": {...}}``, each ``{"mean", "std", "min", "max", "rows"}``
    (D numbers each; population std) over valid pose rows / valid edge rows.
    """
    out = {}
    t = np.asarray(tensors, dtype=np.float64).reshape(-1, M_MAX, E_MAX + 1, D)
    for key, rows in (("pose", t[:, :, 0]), ("edge", t[:, :, 1:])):
        r = rows.reshape(-1, D)
        r = r[r[:, VALID] > 0.5]
        if len(r):
            out[key] = {"mean": r.mean(0).tolist(), "std": r.std(0).tolist(), "min": r.min(0).tolist(),
                        "max": r.max(0).tolist(), "rows": len(r)}
        else:
            z = [0.0] * D
            out[key] = {"mean": z, "std": z, "min": z, "max": z, "rows": 0}
    return out


def write_pattern_tables(out: Path, entries: list[dict], train: set[str], write_parquet, layout: dict) -> dict:
    """Write patterns.parquet and stitches.parquet; return their dataset.json entry.

    entries : :func:`pattern_entry` records of the ok garments, in build order
    train : garment ids of the train split (the statistics are over those)
    write_parquet, layout : the data set's atomic Parquet writer and its table layout
    """
    n = len(entries)
    tensors = np.stack([_entry_tensor(e) for e in entries]) if n else np.zeros((0, TENSOR_SIZE), np.float32)
    t4 = tensors.reshape(n, M_MAX, E_MAX + 1, D)
    n_panels = (t4[:, :, 0, VALID] > 0.5).sum(axis=1)
    n_edges = (t4[:, :, 1:, VALID] > 0.5).sum(axis=2)
    patterns = pa.table({
        "garment": pa.array([e["garment"] for e in entries], pa.string()),
        "panel_names": pa.array([e["panel_names"] for e in entries], pa.list_(pa.string())),
        "n_panels": pa.array(n_panels.astype(np.int16)),
        "n_edges": pa.array([row[:k].astype(np.int16) for row, k in zip(n_edges, n_panels)], pa.list_(pa.int16())),
        "n_stitches": pa.array([len(e["stitches"]) for e in entries], pa.int32()),
        "tensor": pa.FixedSizeListArray.from_arrays(pa.array(tensors.reshape(-1), pa.float32()), TENSOR_SIZE),
    }, schema=PATTERNS_SCHEMA)
    cols: dict = {f.name: [] for f in STITCHES_SCHEMA}
    for e in entries:
        for k, (pa_, ea, pb, eb, rw) in enumerate(e["stitches"]):
            for c, v in zip(cols, (e["garment"], k, pa_, ea, pb, eb, rw)):
                cols[c].append(v)
    stitches = pa.table(cols, schema=STITCHES_SCHEMA)
    # one row group per ~1,000 garments (84 KB of tensor each before compression)
    p = write_parquet(out / PATTERNS_PATH, patterns, layout, row_group_rows=1024)
    s = write_parquet(out / STITCHES_PATH, stitches, layout)
    is_train = np.array([e["garment"] in train for e in entries], bool)
    stats = tensor_stats(t4[is_train])
    stats.update({"split": "train", "garments": int(is_train.sum()),
                  "shape": [M_MAX, E_MAX + 1, D]})
    return {"patterns": {"path": PATTERNS_PATH, **p}, "stitches": {"path": STITCHES_PATH, **s},
            "stats": stats}


# ----------------------------------------------------------------------------- reading
def _verified(dataset: Path, entry: dict) -> Path:
    path = dataset / entry["path"]
    if not path.is_file():
        raise GPDataError(f"{path} is missing (dataset.json lists it)")
    if sha256_file(path) != entry["sha256"]:
        raise GPDataError(f"{path} does not match its sha256 in dataset.json (changed or corrupt)")
    return path


def read_patterns(dataset: str | Path, garment: str | None = None) -> dict:
    """The pattern tensors of a data set (hash-verified against dataset.json).

    Parameters
    ----------
    dataset : data-set folder
    garment : one garment id (default: all, in build order)

    Returns
    -------
    dict with ``garment`` (list of str), ``panel_names`` (list of tuple of str), ``n_stitches``
    ((n,) int32) and ``tensor``: (n, M_MAX, E_MAX + 1, D) float32 (read-only).

    Raises
    ------
    GPDataError : not a data set, built without patterns, a file that fails its hash, an
        unknown garment.
    """
    dataset = Path(dataset)
    info = read_info(dataset)
    if "patterns" not in info:
        raise GPDataError(f"{dataset} has no pattern tables (built before patterns were stored); rebuild it")
    path = _verified(dataset, info["patterns"]["patterns"])
    t = pq.read_table(path)
    if garment is not None:
        names = t.column("garment").to_pylist()
        if garment not in names:
            raise GPDataError(f"no pattern for garment {garment!r} in {dataset}")
        t = t.slice(names.index(garment), 1)
    flat = t.column("tensor").combine_chunks().values.to_numpy(zero_copy_only=False)
    return {
        "garment": t.column("garment").to_pylist(),
        "panel_names": [tuple(x) for x in t.column("panel_names").to_pylist()],
        "n_stitches": t.column("n_stitches").to_numpy(),
        "tensor": flat.reshape(t.num_rows, M_MAX, E_MAX + 1, D),
    }


def read_pattern(dataset: str | Path, garment: str) -> PatternTensor:
    """One garment's :class:`~gp_data.pattern.tensor.PatternTensor` from a data set."""
    d = read_patterns(dataset, garment)
    return PatternTensor(np.array(d["tensor"][0]), d["panel_names"][0])


def read_stitches(dataset: str | Path, garment: str | None = None) -> pa.Table:
    """stitches.parquet of a data set (all garments, or one), hash-verified."""
    dataset = Path(dataset)
    info = read_info(dataset)
    if "patterns" not in info:
        raise GPDataError(f"{dataset} has no pattern tables (built before patterns were stored); rebuild it")
    t = pq.read_table(_verified(dataset, info["patterns"]["stitches"]))
    if garment is not None:
        import pyarrow.compute as pc  # lazily: it doubles pyarrow's import time, and only this filter needs it

        t = t.filter(pc.equal(t.column("garment"), garment))
    return t




def pattern_entries(dataset: str | Path, garments: set[str]) -> list[dict] | None:
    """The :func:`pattern_entry` records of ``garments`` read back from a data set's pattern tables
    (hash-verified), in the data set's order; None when it was built without patterns. Lets
    ``gpdata filter`` carry patterns.parquet and stitches.parquet into the filtered data set."""
    dataset = Path(dataset)
    if "patterns" not in read_info(dataset):
        return None
    d = read_patterns(dataset)
    st = read_stitches(dataset).to_pydict()
    by_garment: dict[str, list] = {}
    order = np.lexsort((np.asarray(st["stitch"]), np.asarray(st["garment"], dtype=object).astype(str)))
    for k in order:
        by_garment.setdefault(st["garment"][k], []).append(
            [int(st["panel_a"][k]), int(st["edge_a"][k]), int(st["panel_b"][k]), int(st["edge_b"][k]),
             bool(st["right_wrong"][k])])
    return [{"garment": g, "panel_names": list(names),
             "tensor": base64.b64encode(zlib.compress(np.ascontiguousarray(t).tobytes(), 6)).decode(),
             "stitches": by_garment.get(g, [])}
            for g, names, t in zip(d["garment"], d["panel_names"], d["tensor"]) if g in garments]


def export_garment(dataset: str | Path, garment: str, out: str | Path) -> Path:
    """Decode garment ``garment``'s stored pattern tensor and write it as a GarmentCode spec (``gpdata export``)."""
    return write_specification(decode_pattern(read_pattern(dataset, garment), name=garment), out)
