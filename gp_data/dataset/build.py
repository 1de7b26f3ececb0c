"""``build_dataset``: garment folders -> a gp_data data set (see docs/dataset-format.md).

Design (why it is resumable and byte-identical whatever the parallelism):

1. **Plan.** Garments are discovered and sorted by (folder name, source path); names shared
   by several folders get ids ``name``, ``name~2``, ... in that order. The sorted list is cut
   into fixed chunks (contiguous blocks, ``chunk_size`` garments). The plan (config, input
   root, garment list, chunk size) is written to ``OUT/.staging/plan.json``.
2. **Work.** Each chunk is processed by one worker (in-process, loky processes, a Dask or a
   Ray cluster: :mod:`gp_data.dataset.backends`), which writes ``chunk-NNNNN.arrow`` (particle rows
   of its ok garments) then ``chunk-NNNNN.json`` (garment rows, panel rows, the arrow file's
   sha256), each atomically. A chunk is done iff its JSON exists and matches its arrow file.
3. **Assemble.** In the driver, in chunk order: duplicates and splits are decided over the
   whole garment list, rows are appended to shards (boundaries from cumulative row counts),
   statistics are merged garment by garment in order, then garments.parquet, panels.parquet
   and finally ``dataset.json`` are written, and the staging folder is removed.

Nothing in the output depends on jobs, backend, chunk size or timing, so a build killed at
any moment and resumed (``resume=True`` redoes only chunks without valid staging files) gives
the same bytes as an uninterrupted one.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import shutil
import sys
import tempfile
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pyarrow as pa

from gp_data.config import DEFAULT, BuildConfig
from gp_data.dataset import storage
from gp_data.dataset.backends import check_backend, run_tasks
from gp_data.dataset.format import (
    ENTRIES,
    FORMAT,
    STAGING,
    TABLES,
    columns,
    columns_table,
    particle_table,
)
from gp_data.dataset.io import (
    atomic_write,
    dumps_json,
    remove_temps,
    sha256_file,
    write_json,
)
from gp_data.dataset.lock import OutputLock
from gp_data.dataset.reader import is_dataset, read_garments, read_info
from gp_data.dataset.writer import (
    check_out_dir,
    clear_dataset,
    write_dataset,
    writer_versions,
)
from gp_data.errors import GarmentError, GPDataError
from gp_data.pattern.table import pattern_entry

DEFAULT_CHUNK = 64


# ----------------------------------------------------------------------------- discovery
def discover(root: str | Path) -> list[Path]:
    """The garment folders of ``root`` (:func:`gp_data.stages.ingest.find_garments`) in build order:
    sorted by (folder name, path relative to ``root``), so the order, and hence the shards,
    do not depend on how the input is nested.
    """
    from gp_data.stages.ingest import find_garments

    root = Path(root)
    problems: list = []
    found = find_garments(root, problems)
    for p, exc in problems:
        if p is None or p == root:
            raise GPDataError(f"cannot list the input root {root}: {exc.strerror or exc}")
    return sorted(found, key=lambda p: (p.name, _rel(p, root)))


def _rel(p: Path, root: Path) -> str:
    """POSIX path of ``p`` relative to ``root`` (``.`` for the root itself)."""
    return Path(os.path.relpath(p, root)).as_posix()


def garment_ids(folders: list[Path], root: Path) -> tuple[list[tuple[str, str]], list[dict]]:
    """Unique ids for sorted folders: ``name`` for the first folder of a name, ``name~k`` after.

    Returns
    -------
    items : [(garment id, source path relative to root)], in build order
    duplicates : [{"name", "ids", "sources"}] for every name held by several folders
    """
    return named_ids([(f.name, _rel(f, root)) for f in folders])


def named_ids(folders: list[tuple[str, str]]) -> tuple[list[tuple[str, str]], list[dict]]:
    """:func:`garment_ids` of sorted (folder name, source relative to the root) pairs."""
    taken = {name for name, _ in folders}
    seen: dict[str, list[tuple[str, str]]] = {}
    items = []
    for name, src in folders:
        group = seen.setdefault(name, [])
        gid = name
        if group:
            k = len(group) + 1
            gid = f"{name}~{k}"
            while gid in taken:  # never collide with a real folder that is named like an id
                k += 1
                gid = f"{name}~{k}"
            taken.add(gid)
        group.append((gid, src))
        items.append((gid, src))
    dups = [{"name": n, "ids": [g for g, _ in grp], "sources": [s for _, s in grp]}
            for n, grp in seen.items() if len(grp) > 1]
    return items, dups


def split_of(key: str, seed: int, val_fraction: float) -> str:
    """``val`` iff sha256(f"{seed}:{key}") read as a uniform number in [0, 1) is < val_fraction."""
    h = hashlib.sha256(f"{seed}:{key}".encode()).digest()
    u = int.from_bytes(h[:8], "big") / 2.0**64
    return "val" if u < val_fraction else "train"


# ----------------------------------------------------------------------------- summary
@dataclass
class BuildSummary:
    """What a build did (returned by :func:`build_dataset`; timings are not in the data set)."""

    out_dir: str
    garments: int = 0
    status: dict = field(default_factory=dict)
    category: dict = field(default_factory=dict)
    particles: int = 0
    shards: int = 0
    bytes: int = 0
    chunks: int = 0
    chunks_done_before: int = 0
    seconds: float = 0.0
    process_seconds: float = 0.0
    assemble_seconds: float = 0.0
    garments_per_s: float = 0.0
    particles_per_s: float = 0.0
    worker_peak_rss_mb: dict = field(default_factory=dict)
    failed: list = field(default_factory=list)
    filtered: list = field(default_factory=list)  # (garment, category, message) of filtered garments
    already_built: bool = False

    def problems(self) -> list[str]:
        """Lines for the end of a build: failures by category, and internal errors (bugs)."""
        out = []
        if self.failed:
            cats = ", ".join(f"{k} {v}" for k, v in sorted(Counter(c for _, c, _ in self.failed).items()))
            out.append(f"{len(self.failed)} garment(s) failed ({cats}); their reasons are in garments.parquet "
                       "('category', 'message')")
        n_int = self.category.get("internal_error", 0)
        if n_int:
            first = next((m for _, c, m in self.failed if c == "internal_error"), "")
            out.append(f"{n_int} internal error(s): a bug in gp_data, not in the input; please report it: {first}")
        return out

    @property
    def bytes_per_particle(self) -> float:
        return self.bytes / self.particles if self.particles else 0.0

    def to_dict(self) -> dict:
        d = asdict(self)
        d["bytes_per_particle"] = self.bytes_per_particle
        return d


# ----------------------------------------------------------------------------- worker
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
    row = {"garment": gid, "source": source, "status": r.status, "category": r.category,
           "message": r.message, "n_particles": 0, "n_boundary": 0,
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
    row.update({"density_cm2": float(r.density_cm2), "input_hash": r.input_hash, "caption": r.caption,
                "iterations": int(r.iterations), "warnings": "\n".join(r.warnings) if r.warnings else None})
    return row, table


def _peak_rss_mb() -> float:
    import resource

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
    from gp_data.dataset.budget import exit_with_parent, garment_budget
    from gp_data.errors import classify
    from gp_data.stages.particles import GarmentResult, process_garment

    exit_with_parent()
    with _local_garment(raw_root, source) as folder:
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
    from gp_data.stages.particles import GarmentResult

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
    from gp_data.stages.particles import GarmentResult

    real = os.path.realpath(folder)
    base = os.path.realpath(root)
    if not os.path.isdir(folder):
        return GarmentResult(folder.name, "failed", "unreadable", f"garment folder is a dangling symbolic link "
                             f"[{folder}]")
    if real != base and not real.startswith(base + os.sep):
        return GarmentResult(folder.name, "failed", "outside_root", f"garment folder is a symbolic link to {real}, "
                             f"outside the input root {base} [{folder}]")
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
def _local_garment(raw_root: str, source: str):
    """The garment folder as a local path: itself on disk, a temporary copy of it from a store."""
    if not storage.is_url(raw_root):
        yield Path(raw_root) / source
        return
    tmp = tempfile.mkdtemp(prefix="gpdata-garment-")
    try:
        yield storage.fetch_folder(raw_root, source, Path(tmp))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _chunk_meta(staging: Path, index: int, plan_hash: str, check_sha: bool = True) -> dict | None:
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


def _chunk_current(meta: dict | None, items: list, raw: Path) -> bool:
    """A staged chunk may be reused: it is valid and its garments' inputs are unchanged since
    it was staged (same entries, sizes and modification times; see :func:`input_stamp`)."""
    if meta is None:
        return False
    stamps = meta.get("stamps")
    return stamps is not None and stamps == [_stamp(str(raw), src) for _, src in items]


def _read_chunk_particles(staging: Path, meta: dict) -> pa.Table:
    with pa.OSFile(str(staging / meta["particles"]["path"]), "rb") as src:
        return pa.ipc.open_file(src).read_all()


# ----------------------------------------------------------------------------- execution
def _run_chunks(tasks: list[tuple], jobs: int, backend: str, scheduler, on_done) -> None:
    """Run ``process_chunk(*task)`` for every task on ``backend``; ``on_done(summary)`` as each is staged.

    A chunk the backend gave up on (its worker died every time: a garment that crashes or
    exhausts its worker) is redone garment by garment on the same backend; a garment that is
    lost again on its own becomes a ``worker_lost`` failed row, and the driver stages the
    chunk. Every garment thus ends as exactly one row, whatever happens to the workers.
    """
    lost: list[tuple] = []
    remote = backend != "loky"  # Dask/Ray workers may not see the driver's files: results come back
    staged_by = {t[0]: t[4] for t in tasks}

    def done_chunk(i, s):
        if "results" in s:
            r = stage_chunk(s["chunk"], s.pop("results"), staged_by[s["chunk"]], tasks[i][5])
            s.update(pid=s["pid"], rows=r["rows"])
        on_done(s)

    sent = [(*t[:4], None, t[5]) for t in tasks] if remote else tasks
    run_tasks(process_chunk, sent, done_chunk, lambda i, why: lost.append(tasks[i]),
              jobs=jobs, backend=backend, scheduler=scheduler)
    for index, items, raw_root, config, staging, plan_hash in lost:
        results: list = [None] * len(items)

        def done(j, res, results=results):
            results[j] = res

        def gone(j, why, results=results, items=items, raw_root=raw_root):
            results[j] = lost_garment_row(items[j][0], items[j][1], raw_root, why)

        run_tasks(garment_task, [(gid, src, raw_root, config) for gid, src in items], done, gone,
                  jobs=jobs, backend=backend, scheduler=scheduler)
        on_done(stage_chunk(index, results, staging, plan_hash))


# ----------------------------------------------------------------------------- assembly
def assign_duplicates_and_splits(rows: list[dict], config: BuildConfig) -> list[list[str]]:
    """Fill ``duplicate_of`` and ``split`` of every row (in place); returns identical-input groups.

    Garments with the same non-empty ``input_hash`` form a group (``duplicate_of`` names its
    first garment in build order). A garment's split is a function of its own content alone:
    of its ``input_hash`` when it has one, else of its id. So identical inputs never straddle
    train and val, and no other folder of the input (a copy sorting first, junk) can move a
    garment between splits.
    """
    first: dict[str, str] = {}
    groups: dict[str, list[str]] = {}
    for r in rows:
        h = r["input_hash"]
        r["duplicate_of"] = None
        if h:
            if h in first:
                r["duplicate_of"] = first[h]
            else:
                first[h] = r["garment"]
            groups.setdefault(h, []).append(r["garment"])
        r["split"] = split_of(h or r["garment"], config.split_seed, config.val_fraction)
    return [g for g in groups.values() if len(g) > 1]


def _assemble(out: Path, staging: Path, plan: dict, plan_hash: str, n_chunks: int) -> dict:
    config = BuildConfig.from_dict(plan["config"])
    metas = []
    for k in range(n_chunks):
        m = _chunk_meta(staging, k, plan_hash, check_sha=False)
        if m is None:
            raise GPDataError(f"staged chunk {k} is missing or invalid in {staging}; rerun with "
                              "resume=True (--resume)")
        metas.append(m)
    rows = [r for m in metas for r in m["garments"]]
    groups = assign_duplicates_and_splits(rows, config)
    panel_cols = {c: [v for m in metas for v in m["panels"][c]] for c in columns("panels")}
    panels = columns_table(panel_cols, "panels")

    def tables():
        i0 = 0
        for m in metas:
            t = _read_chunk_particles(staging, m)
            off = 0
            for j, r in enumerate(m["garments"]):
                if r["status"] == "ok" and r["n_particles"] > 0:
                    n = r["n_particles"]
                    yield i0 + j, t.slice(off, n)
                    off += n
            if off != t.num_rows:
                raise GPDataError(f"staged chunk {m['chunk']} holds {t.num_rows} rows, its garments {off}")
            i0 += len(m["garments"])

    info = {
        "format": FORMAT,
        "writer": writer_versions(),
        "config": plan["config"],
        "input_root": plan["input_root"],
        "limit": plan["limit"],
        "filter": None,
    }
    dups = {
        "names": {"count": len(plan["duplicate_names"]), "list": plan["duplicate_names"]},
        "identical_inputs": {"groups": len(groups), "garments": sum(len(g) for g in groups), "list": groups},
    }
    patterns = [e for m in metas for e in m.get("patterns", [])]
    return write_dataset(out, rows, panels, tables(), info, config.shard_rows, {"duplicates": dups}, patterns)


# ----------------------------------------------------------------------------- entry point
def build_dataset(raw_dir, out_dir, config: BuildConfig = DEFAULT, jobs: int = 1, backend: str = "loky",
                  scheduler=None, resume: bool = False, overwrite: bool = False, limit: int | None = None,
                  progress: bool = True, chunk_size: int | None = None, allow_empty: bool = False) -> BuildSummary:
    """Build a gp_data data set from every garment folder under ``raw_dir``.

    Parameters
    ----------
    raw_dir : input root (searched recursively, see :func:`discover`)
    out_dir : output folder; must be missing or empty unless ``resume`` or ``overwrite``
    config : BuildConfig, stored verbatim in dataset.json
    jobs : worker processes (loky), or LocalCluster workers (dask without ``scheduler``)
    backend : ``"loky"`` (local processes), ``"dask"`` or ``"ray"`` (see :mod:`gp_data.dataset.backends`)
    scheduler : dask scheduler address / ``distributed.Client``, or Ray address; the workers
        must see ``raw_dir`` and ``out_dir`` at the same paths (they write staging files)
    resume : finish an interrupted build in ``out_dir`` (only unfinished chunks are redone)
    overwrite : delete the data set in ``out_dir`` first
    limit : only the first ``limit`` garments of the sorted list
    progress : tqdm bar on stderr (done, failed, rate, ETA)
    chunk_size : garments per work unit (default ``$GPDATA_CHUNK_GARMENTS`` or 64); does not
        change the output; a resumed build keeps the chunking of the interrupted one
    allow_empty : write a data set of 0 garments when ``raw_dir`` holds none (else an error,
        raised before anything is written)

    Returns
    -------
    BuildSummary

    Raises
    ------
    GPDataError : missing input root, no garment folders (without ``allow_empty``), non-empty
        ``out_dir`` without resume/overwrite, resume against a different plan (config, inputs,
        limit), unknown backend.
    """
    t_start = time.perf_counter()
    check_backend(backend)
    if jobs < 1:
        raise GPDataError("jobs must be >= 1")
    if storage.is_url(str(out_dir)):
        return _build_to_url(raw_dir, str(out_dir), config, jobs, backend, scheduler, resume, overwrite, limit,
                             progress, chunk_size, allow_empty)
    if storage.is_url(str(raw_dir)):
        raw = str(raw_dir).rstrip("/")
    else:
        raw = Path(raw_dir)
        if not raw.is_dir():
            raise GPDataError(f"input root {raw} is not a folder")
        raw = raw.resolve()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise GPDataError(f"output path {out} exists and is not a folder")
    if isinstance(raw, str):  # a store: one listing
        folders = [(storage.folder_name(raw, src), src) for src in storage.find_garments(raw)]
    else:
        folders = [(f.name, _rel(f, raw)) for f in discover(raw)]
    if limit is not None:
        folders = folders[: max(0, int(limit))]
    if not folders and not allow_empty:  # before anything is written
        raise GPDataError(f"no garment folders found under {raw} (a garment folder holds "
                          "NAME_specification.json); pass allow_empty=True (--allow-empty) to write an empty data set")
    out.mkdir(parents=True, exist_ok=True)
    with OutputLock(out):  # a second build into OUT refuses here, naming this one
        summary = _build_locked(raw, out, folders, config, jobs, backend, scheduler, resume, overwrite, limit,
                                progress, chunk_size, t_start)
    return summary


def _build_locked(raw: Path, out: Path, folders: list, config: BuildConfig, jobs: int, backend: str, scheduler,
                  resume: bool, overwrite: bool, limit, progress: bool, chunk_size, t_start: float) -> BuildSummary:
    """The build in a locked ``out``; ``folders`` [(name, source relative to raw)] in build order."""
    check_out_dir(out, resume, overwrite)
    if overwrite:
        clear_dataset(out)
    staging = out / STAGING

    items, dup_names = named_ids(folders)
    if chunk_size is None:
        chunk_size = int(os.environ.get("GPDATA_CHUNK_GARMENTS", DEFAULT_CHUNK))
    plan = {"format": FORMAT, "writer": writer_versions(), "config": config.to_dict(), "input_root": str(raw),
            "limit": limit, "garments": [list(it) for it in items], "duplicate_names": dup_names,
            "chunk_size": int(chunk_size)}
    plan_path = staging / "plan.json"

    summary = BuildSummary(out_dir=str(out))
    if resume and is_dataset(out) and not plan_path.is_file():
        info = read_info(out)
        if not _same_build(out, info, plan):
            raise GPDataError(f"{out} holds a finished data set built with another config or input; "
                              "use overwrite=True (--overwrite) to rebuild it")
        changed = _changed_inputs(out, raw, config)
        if changed:
            raise GPDataError(f"{out} is a finished data set but the inputs of {len(changed)} garment(s) changed "
                              f"since it was built (first: {changed[0]}); use overwrite=True (--overwrite) to "
                              "rebuild it")
        shutil.rmtree(staging, ignore_errors=True)  # leftovers of a kill while staging was being removed
        return _summary_from_info(summary, info, t_start, already=True)

    if plan_path.is_file():
        old = json.loads(plan_path.read_text())
        chunk_size = old.get("chunk_size", chunk_size)
        plan["chunk_size"] = chunk_size
        if old != plan:
            raise GPDataError(f"{out} holds an interrupted build of another plan (config, input, limit or "
                              "pyarrow/gp_data version differ); use overwrite=True (--overwrite) to start again")
    else:
        staging.mkdir(parents=True, exist_ok=True)
        write_json(plan_path, plan)
    remove_temps(staging)
    plan_hash = hashlib.sha256(dumps_json(plan)).hexdigest()

    chunk_size = max(1, int(chunk_size))
    chunks = [items[i:i + chunk_size] for i in range(0, len(items), chunk_size)]
    done, done_status = set(), Counter()  # the statuses of finished chunks start the progress bar's counts
    for k in range(len(chunks)):
        m = _chunk_meta(staging, k, plan_hash)
        if _chunk_current(m, chunks[k], raw):
            done.add(k)
            done_status.update(r["status"] for r in m["garments"])
    tasks = [(k, chunks[k], str(raw), config, str(staging), plan_hash) for k in range(len(chunks)) if k not in done]
    summary.chunks = len(chunks)
    summary.chunks_done_before = len(done)

    from tqdm import tqdm

    counts = done_status
    bar = tqdm(total=len(items), initial=sum(len(chunks[k]) for k in done), unit="garment",
               disable=not progress, dynamic_ncols=True, desc="build")
    bar.set_postfix(ok=counts["ok"], failed=counts["failed"], filtered=counts["filtered"], refresh=False)
    t0 = time.perf_counter()
    done_rows = 0

    def on_done(s):
        nonlocal done_rows
        counts.update({k: s[k] for k in ("ok", "failed", "filtered")})
        done_rows += s["rows"]
        pid = str(s["pid"])
        summary.worker_peak_rss_mb[pid] = max(summary.worker_peak_rss_mb.get(pid, 0.0), s["peak_rss_mb"])
        bar.set_postfix(ok=counts["ok"], failed=counts["failed"], filtered=counts["filtered"], refresh=False)
        bar.update(s["garments"])

    try:
        _run_chunks(tasks, jobs, backend, scheduler, on_done)
    finally:
        bar.close()
    summary.process_seconds = time.perf_counter() - t0

    t1 = time.perf_counter()
    doc = _assemble(out, staging, plan, plan_hash, len(chunks))
    # plan.json goes first: from then on the folder reads as finished, whatever is left of staging
    plan_path.unlink()
    shutil.rmtree(staging, ignore_errors=True)
    summary.assemble_seconds = time.perf_counter() - t1
    _summary_from_info(summary, doc, t_start, already=False)
    n_new = sum(len(chunks[t[0]]) for t in tasks)
    if summary.process_seconds > 0 and n_new:
        summary.garments_per_s = n_new / summary.process_seconds
        summary.particles_per_s = done_rows / summary.process_seconds
    return summary


def _build_to_url(raw_dir, url: str, config, jobs, backend, scheduler, resume, overwrite, limit, progress,
                  chunk_size, allow_empty=False) -> BuildSummary:
    """Build into the driver's work folder for ``url`` (:func:`storage.work_dir`), then publish it.

    The work folder keeps staging across runs, so ``resume`` after a crash redoes only the
    unfinished chunks; publishing uploads every file and ``dataset.json`` last.
    """
    entries = storage.remote_entries(url)
    if entries and not (resume or overwrite):
        raise GPDataError(f"output {url} is not empty; pass resume=True (--resume) to finish an interrupted build "
                          "there, or overwrite=True (--overwrite) to replace it")
    foreign = [e for e in entries if e not in ENTRIES]
    if entries and foreign:
        raise GPDataError(f"refusing to {'overwrite' if overwrite else 'resume in'} {url}: it holds objects that "
                          f"are not part of a gp_data data set: {', '.join(foreign[:5])}")
    work = storage.work_dir(url)
    if overwrite:
        storage.clear_remote(url)
    work.mkdir(parents=True, exist_ok=True)
    # an empty output with neither flag is a fresh build: what the work folder holds is only a cache
    s = build_dataset(raw_dir, work, config, jobs=jobs, backend=backend, scheduler=scheduler, resume=resume,
                      overwrite=overwrite or not (entries or resume), limit=limit, progress=progress,
                      chunk_size=chunk_size, allow_empty=allow_empty)
    storage.publish(work, url)
    s.out_dir = url
    return s


def _same_build(out: Path, info: dict, plan: dict) -> bool:
    """A finished data set in ``out`` is the result of ``plan``."""
    if (info.get("config") != plan["config"] or info.get("input_root") != plan["input_root"]
            or info.get("limit") != plan["limit"] or info.get("filter") is not None
            or info.get("writer") != plan["writer"]):
        return False
    g = read_garments(out, ["garment", "source"])
    return [list(t) for t in zip(g.column("garment").to_pylist(), g.column("source").to_pylist())] == plan["garments"]


def _changed_inputs(out: Path, raw: Path, config: BuildConfig) -> list[str]:
    """Garments of a finished data set whose input files no longer hash to their recorded
    ``input_hash`` (reads every input once: the cost of hashing the input root)."""
    from gp_data.stages.particles import hash_inputs

    g = read_garments(out, ["garment", "source", "input_hash"]).to_pylist()
    changed = []
    for r in g:
        if not r["input_hash"]:
            continue  # recorded without a hash (unreadable folder): nothing to compare
        try:
            with _local_garment(str(raw), r["source"]) as folder:
                now = hash_inputs(folder, config.max_file_mb * 2**20)
        except (OSError, GPDataError):
            now = ""
        if now != r["input_hash"]:
            changed.append(r["garment"])
    return changed


def _summary_from_info(summary: BuildSummary, info: dict, t_start: float, already: bool) -> BuildSummary:
    c = info["counts"]
    summary.garments = c["garments"]
    summary.status = dict(c["status"])
    summary.category = dict(c["category"])
    summary.particles = c["particles"]
    summary.shards = len(info["shards"])
    summary.bytes = sum(s["bytes"] for s in info["shards"])
    summary.already_built = already
    out = Path(summary.out_dir)
    if (out / TABLES["garments"].path).is_file():
        g = read_garments(out, ["garment", "status", "category", "message"])
        rows = g.to_pylist()
        summary.failed = [(r["garment"], r["category"], r["message"]) for r in rows if r["status"] == "failed"]
        summary.filtered = [(r["garment"], r["category"], r["message"]) for r in rows if r["status"] == "filtered"]
    summary.seconds = time.perf_counter() - t_start
    return summary
