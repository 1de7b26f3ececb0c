"""A build's work unit: a chunk of garments through the pipeline, staged atomically.

Each chunk is processed by one worker (:mod:`gp_data.dataset.backends`), which writes
``.staging/chunk-NNNNN.arrow`` (particle rows of its ok garments, Arrow IPC) then
``chunk-NNNNN.json`` (garment rows, panel rows, pattern entries, input stamps, the arrow file's
sha256), each atomically. A chunk is done iff its JSON exists, belongs to the plan and matches
its arrow file; :mod:`gp_data.dataset.build` assembles the chunks in order.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import resource
import shutil
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from gp_data.config import BuildConfig
from gp_data.dataset import storage
from gp_data.dataset.budget import exit_with_parent, garment_budget, tune_allocator
from gp_data.dataset.format import (
    columns,
    columns_table,
    particle_table,
)
from gp_data.dataset.io import (
    atomic_write,
    sha256_file,
    utf8_text,
    write_json,
)
from gp_data.errors import MAX_TEXT, GarmentError, classify, clip_text
from gp_data.pattern.table import pattern_entry
from gp_data.stages.particles import GarmentResult, process_garment


# a row's message: a GarmentError's clipped message and field (MAX_TEXT each) and its file fit whole
ROW_TEXT = 3 * MAX_TEXT


def garment_row(gid: str, source: str, r) -> tuple[dict, pa.Table | None]:
    """A GarmentResult -> (garments row without split/placement columns, particle table or None).

    Only ``ok`` garments get particle rows in the data set; filtered garments keep their
    counts and bounding boxes in the manifest.
    """
    p = r.particles
    if p is not None and r.status != "failed":
        finite = bool(np.isfinite(p.uv).all() and np.isfinite(p.xyz).all() and np.isfinite(r.density_cm2))
        if not finite:  # the stages should have failed it; never let NaN reach the shards or the JSON
            r = dataclasses.replace(r, status="failed", category="non_finite", particles=None, panels={},
                                    message=f"non-finite particle coordinates or density in garment {gid!r}")
            p = None
    # text columns take valid UTF-8 only: a folder path with undecodable bytes (in source and the
    # messages naming files) or a lone surrogate of a caption is written with escapes (utf8_text)
    row = {"garment": gid, "source": utf8_text(source), "status": r.status, "category": r.category,
           "message": utf8_text(clip_text(r.message, ROW_TEXT)), "n_particles": 0, "n_boundary": 0,
           "n_panels": len(r.panels.get("panel", ())), "draped": bool(r.draped)}
    for c in "uvxyz":
        row[f"{c}_min"] = row[f"{c}_max"] = None
    table = None
    if p is not None and len(p):
        row["n_particles"] = len(p)
        row["n_boundary"] = int(p.boundary.sum())
        lo_uv, hi_uv = p.uv.min(axis=0), p.uv.max(axis=0)
        lo_x, hi_x = p.xyz.min(axis=0), p.xyz.max(axis=0)
        for i, c in enumerate("uv"):
            row[f"{c}_min"], row[f"{c}_max"] = float(lo_uv[i]), float(hi_uv[i])
        for i, c in enumerate("xyz"):
            row[f"{c}_min"], row[f"{c}_max"] = float(lo_x[i]), float(hi_x[i])
        if r.status == "ok":
            table = particle_table(gid, p.panel, p.uv, p.xyz, p.boundary)
    row.update({"density_cm2": float(r.density_cm2), "input_hash": r.input_hash, "caption": utf8_text(r.caption),
                "iterations": int(r.iterations),
                "warnings": utf8_text("\n".join(map(clip_text, r.warnings))) if r.warnings else None})
    return row, table


def _peak_rss_mb() -> float:
    kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return kb / (1 << 20) if sys.platform == "darwin" else kb / 1024


class GarmentOutput(NamedTuple):
    """What a worker sends back for one garment."""

    row: dict
    """garments row (without split/placement columns)"""
    table: pa.Table | None
    """particle rows of an ok garment"""
    panels: dict
    """panel columns (empty lists unless ok)"""
    stamp: list
    """:func:`input_stamp` of its folder"""
    patterns: list
    """its :func:`gp_data.pattern.table.pattern_entry` (0 or 1)"""


def garment_task(gid: str, source: str, raw_root: str, config: BuildConfig) -> GarmentOutput:
    """Process one garment (runs in a worker).

    ``process_garment`` never raises by contract; an exception (a bug, or the garment's time
    or memory budget) becomes a categorised failed row rather than a stopped build.
    """
    exit_with_parent()
    tune_allocator()
    with local_garment(raw_root, source) as folder:
        stamp = _stamp(raw_root, source)
        try:
            r = None if storage.is_url(raw_root) else _outside_root(folder, Path(raw_root))
            if r is None:
                with garment_budget(config.garment_seconds, config.garment_memory_mb, f"garment {gid}"):
                    r = process_garment(folder, config)
        except Exception as exc:  # noqa: BLE001 -- see the docstring
            cat, msg = classify(exc)
            r = GarmentResult(folder.name, "failed", cat, f"{msg} [{folder}]")
        row, table = garment_row(gid, source, r)
        if storage.is_url(raw_root):  # name the object, not the worker's temporary copy
            for k in ("message", "warnings"):
                if row[k]:
                    row[k] = row[k].replace(str(folder), storage.join(raw_root, source))
    panels = {c: [] for c in columns("panels")}
    patterns: list = []
    if table is not None:
        _stage_pattern(gid, r, row, patterns)
        panels["garment"] = [gid] * row["n_panels"]
        for c in columns("panels")[1:]:
            panels[c] = list(r.panels[c])
    return GarmentOutput(row, table, panels, stamp, patterns)


def lost_garment_row(gid: str, source: str, raw_root: str, reason: str) -> GarmentOutput:
    """The failed row of a garment whose worker died every time it ran it (``worker_lost``)."""
    r = GarmentResult(Path(source).name, "failed", "worker_lost",
                      f"the worker processing garment {gid!r} died every time ({reason}) [{source}]")
    row, _ = garment_row(gid, source, r)
    return GarmentOutput(row, None, {c: [] for c in columns("panels")}, _stamp(raw_root, source), [])


def stage_chunk(index: int, results: list, staging: str | Path, plan_hash: str) -> dict:
    """Write ``staging/chunk-<index>.arrow`` then ``staging/chunk-<index>.json`` (atomically).

    results : [GarmentOutput] in the chunk's garment order
    Returns a small summary (counts, pid, peak RSS) for progress reporting.
    """
    staging = Path(staging)
    rows = [r.row for r in results]
    tables = [r.table for r in results if r.table is not None]
    panels = {c: [v for r in results for v in r.panels[c]] for c in columns("panels")}
    stamps = [r.stamp for r in results]
    patterns = [e for r in results for e in r.patterns]
    stem = f"chunk-{index:05d}"
    arrow_path = staging / f"{stem}.arrow"
    schema = columns_table({c: [] for c in columns("particles")}, "particles").schema
    table = pa.concat_tables(tables).combine_chunks() if tables else schema.empty_table()
    # Arrow IPC with lz4: staging is written once and read once, speed matters more than size.
    opts = pa.ipc.IpcWriteOptions(compression="lz4")
    with atomic_write(arrow_path) as tmp, pa.OSFile(str(tmp), "wb") as sink, \
            pa.ipc.new_file(sink, table.schema, options=opts) as w:
        w.write_table(table)
    meta = {"chunk": index, "plan": plan_hash, "garments": rows, "panels": panels, "stamps": stamps,
            "patterns": patterns,
            "particles": {"path": arrow_path.name, "rows": table.num_rows, "sha256": sha256_file(arrow_path)}}
    write_json(staging / f"{stem}.json", meta)
    st = Counter(r["status"] for r in rows)
    return {"chunk": index, "garments": len(rows), "ok": st["ok"], "failed": st["failed"],
            "filtered": st["filtered"], "rows": table.num_rows, "pid": os.getpid(),
            "peak_rss_mb": _peak_rss_mb()}


def process_chunk(index: int, items: list, raw_root: str, config: BuildConfig, staging: str | None,
                  plan_hash: str) -> dict:
    """Process one chunk of garments and stage its results (runs in a worker).

    items : [(garment id, source relative to raw_root)]
    staging : the staging folder; None sends the results back instead (``s["results"]``), for
        workers that do not share the driver's file system (Dask, Ray): the driver stages them
    Returns :func:`stage_chunk`'s summary plus the seconds it took.
    """
    t0 = time.perf_counter()
    results = [garment_task(gid, source, raw_root, config) for gid, source in items]
    if staging is None:
        st = Counter(r.row["status"] for r in results)
        return {"chunk": index, "results": results, "pid": os.getpid(), "peak_rss_mb": _peak_rss_mb(),
                "seconds": time.perf_counter() - t0, "garments": len(results), "ok": st["ok"],
                "failed": st["failed"], "filtered": st["filtered"],
                "rows": sum(r.table.num_rows for r in results if r.table is not None)}
    s = stage_chunk(index, results, staging, plan_hash)
    s["seconds"] = time.perf_counter() - t0
    return s


def _stage_pattern(gid: str, r, row: dict, patterns: list) -> None:
    """Add an ok garment's pattern tensor to the chunk; a pattern that does not fit is a warning."""
    if r.pattern is None:
        return
    try:
        patterns.append(pattern_entry(gid, r.pattern))
    except GarmentError as exc:
        row["warnings"] = "\n".join(filter(None, [row["warnings"], f"no pattern tensor: {exc}"]))


def _outside_root(folder: Path, root: Path):
    """A failed GarmentResult for a garment folder that is a symbolic link leaving the input
    root (or dangling), else None. Such a folder is recorded, never read: the data set must
    not depend on what lies outside its input."""
    if not os.path.islink(folder):
        return None
    real = os.path.realpath(folder)
    base = os.path.realpath(root)
    if not os.path.isdir(folder):
        return GarmentResult(folder.name, "failed", "unreadable", f"garment folder is a dangling symbolic link "
                             f"[{folder}]")
    if real != base and not real.startswith(base + os.sep):
        return GarmentResult(folder.name, "failed", "outside_root", f"symbolic link to {real}, outside the input "
                             f"root {base}: not followed (a data set holds only what lies under its input); build "
                             f"{real} itself, or copy it under the root [{folder}]")
    return None


def input_stamp(folder: Path) -> list:
    """What resume compares to notice an edited garment cheaply: sorted (name, size,
    mtime_ns) of the folder's entries (one listing and a stat per file; no reading)."""
    try:
        out = []
        for e in sorted(os.scandir(folder), key=lambda e: e.name):
            try:
                st = e.stat()
                out.append([e.name, st.st_size, st.st_mtime_ns])
            except OSError:
                out.append([e.name, -1, -1])
        return out
    except OSError as exc:
        return [["?", -1, exc.errno or -1]]


def _stamp(raw_root: str, source: str) -> list:
    """:func:`input_stamp` of a garment folder, on disk or on a store (:func:`storage.stamp`)."""
    return storage.stamp(raw_root, source) if storage.is_url(raw_root) else input_stamp(Path(raw_root) / source)


@contextlib.contextmanager
def local_garment(raw_root: str, source: str):
    """The garment folder as a local path: itself on disk, a temporary copy of it from a store."""
    if not storage.is_url(raw_root):
        yield Path(raw_root) / source
        return
    tmp = tempfile.mkdtemp(prefix="gpdata-garment-")
    try:
        yield storage.fetch_folder(raw_root, source, Path(tmp))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def chunk_meta(staging: Path, index: int, plan_hash: str, check_sha: bool = True) -> dict | None:
    """The staged metadata of a chunk, or None when the chunk is not (validly) done."""
    stem = f"chunk-{index:05d}"
    try:
        meta = json.loads((staging / f"{stem}.json").read_text())
    except (OSError, ValueError):
        return None
    arrow = staging / meta.get("particles", {}).get("path", f"{stem}.arrow")
    if meta.get("plan") != plan_hash or meta.get("chunk") != index or not arrow.is_file():
        return None
    if check_sha and sha256_file(arrow) != meta["particles"]["sha256"]:
        return None
    return meta


def chunk_current(meta: dict | None, items: list, raw: Path) -> bool:
    """A staged chunk may be reused: it is valid and its garments' inputs are unchanged since
    it was staged (same entries, sizes and modification times; see :func:`input_stamp`)."""
    if meta is None:
        return False
    stamps = meta.get("stamps")
    return stamps is not None and stamps == [_stamp(str(raw), src) for _, src in items]


def read_chunk_particles(staging: Path, meta: dict) -> pa.Table:
    with pa.OSFile(str(staging / meta["particles"]["path"]), "rb") as src:
        return pa.ipc.open_file(src).read_all()


