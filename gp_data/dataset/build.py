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

import hashlib
import json
import os
import shutil
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

from tqdm import tqdm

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
)
from gp_data.dataset.io import (
    dumps_json,
    remove_temps,
    utf8_text,
    write_json,
)
from gp_data.dataset.lock import OutputLock
from gp_data.dataset.reader import is_dataset, read_garments, read_info
from gp_data.dataset.staging import (
    chunk_current,
    chunk_meta,
    garment_task,
    local_garment,
    lost_garment_row,
    process_chunk,
    read_chunk_particles,
    stage_chunk,
)
from gp_data.dataset.writer import (
    check_out_dir,
    clear_dataset,
    duplicates_entry,
    write_dataset,
    writer_versions,
)
from gp_data.errors import GPDataError

DEFAULT_CHUNK = 64  # the largest default work unit (garments)


def default_chunk_size(n_garments: int, jobs: int) -> int:
    """Garments per work unit when neither ``chunk_size`` nor ``$GPDATA_CHUNK_GARMENTS`` is given.

    About eight units per worker, so that the last units spread over every worker (with 64-garment
    units, 300 garments on 2 workers ran as 3 + 2 units) and the driver stages finished units while
    the workers go on; at least 4 garments (a unit costs the driver two small atomic writes) and at
    most ``DEFAULT_CHUNK``. The output never depends on it.
    """
    return max(4, min(DEFAULT_CHUNK, -(-n_garments // (8 * max(1, jobs)))))


# ----------------------------------------------------------------------------- discovery
def discover(root: str | Path) -> list[Path]:
    """The garment folders of ``root`` (:func:`gp_data.stages.ingest.find_garments`) in build order:
    sorted by (folder name, path relative to ``root``), so the order, and hence the shards,
    do not depend on how the input is nested.
    """
    # here, not at the top: the pipeline's modules are the workers' import cost (docs/scale.md);
    # a driver that only plans and assembles a parallel build never loads them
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
def assign_splits(rows: list[dict], config: BuildConfig) -> None:
    """Fill ``split`` of every row (in place) from the garment's own content alone.

    The key is the row's ``input_hash`` when it has one, else its id: identical inputs never
    straddle train and val, and no other folder of the input (a copy sorting first, junk) can
    move a garment between splits.
    """
    for r in rows:
        r["split"] = split_of(r["input_hash"] or r["garment"], config.split_seed, config.val_fraction)


def _assemble(out: Path, staging: Path, plan: dict, plan_hash: str, n_chunks: int) -> dict:
    config = BuildConfig.from_dict(plan["config"])
    metas = []
    for k in range(n_chunks):
        m = chunk_meta(staging, k, plan_hash, check_sha=False)
        if m is None:
            raise GPDataError(f"staged chunk {k} is missing or invalid in {staging}; rerun with "
                              "resume=True (--resume)")
        metas.append(m)
    rows = [r for m in metas for r in m["garments"]]
    assign_splits(rows, config)
    panel_cols = {c: [v for m in metas for v in m["panels"][c]] for c in columns("panels")}
    panels = columns_table(panel_cols, "panels")

    def tables():
        i0 = 0
        for m in metas:
            t = read_chunk_particles(staging, m)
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
    patterns = [e for m in metas for e in m.get("patterns", [])]
    return write_dataset(out, rows, panels, tables(), info, config.shard_rows,
                         {"duplicates": duplicates_entry(plan["duplicate_names"], rows)}, patterns)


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
    chunk_size : garments per work unit (default ``$GPDATA_CHUNK_GARMENTS``, else about 8 units per
        job, 4 to 64 garments: :func:`default_chunk_size`); does not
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
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        # the lock comes before discovery: a second build refuses at once, however large the input
        with OutputLock(out):
            folders = _folders(raw, limit)
            if not folders and not allow_empty:  # before anything is written
                raise GPDataError(f"no garment folders found under {raw} (a garment folder holds "
                                  "NAME_specification.json); pass allow_empty=True (--allow-empty) to write an "
                                  "empty data set")
            summary = _build_locked(raw, out, folders, config, jobs, backend, scheduler, resume, overwrite, limit,
                                    progress, chunk_size, t_start)
    except GPDataError:
        if created:  # leave no empty folder behind a refused build
            try:
                out.rmdir()
            except OSError:
                pass
        raise
    return summary


def _folders(raw, limit) -> list[tuple[str, str]]:
    """(folder name, source relative to ``raw``) of every garment in build order, the first ``limit``."""
    if isinstance(raw, str):  # a store: one listing
        folders = [(storage.folder_name(raw, src), src) for src in storage.find_garments(raw)]
    else:
        # the id is the folder name as text: a name with bytes UTF-8 cannot decode gets escapes (utf8_text);
        # the source stays the real path, for the worker to find the folder
        folders = [(utf8_text(f.name), _rel(f, raw)) for f in discover(raw)]
    return folders if limit is None else folders[: max(0, int(limit))]


def _build_locked(raw: Path, out: Path, folders: list, config: BuildConfig, jobs: int, backend: str, scheduler,
                  resume: bool, overwrite: bool, limit, progress: bool, chunk_size, t_start: float) -> BuildSummary:
    """The build in a locked ``out``; ``folders`` [(name, source relative to raw)] in build order."""
    check_out_dir(out, resume, overwrite)
    if overwrite:
        clear_dataset(out)
    staging = out / STAGING
    items, dup_names = named_ids(folders)
    if chunk_size is None:
        chunk_size = int(os.environ.get("GPDATA_CHUNK_GARMENTS", 0)) or default_chunk_size(len(items), jobs)
    plan = {"format": FORMAT, "writer": writer_versions(), "config": config.to_dict(), "input_root": str(raw),
            "limit": limit, "garments": [list(it) for it in items], "duplicate_names": dup_names,
            "chunk_size": int(chunk_size)}
    plan_path = staging / "plan.json"
    summary = BuildSummary(out_dir=str(out))
    if resume and is_dataset(out) and not plan_path.is_file():
        _check_finished(out, raw, plan, config)
        shutil.rmtree(staging, ignore_errors=True)  # leftovers of a kill while staging was being removed
        return _summary_from_info(summary, read_info(out), t_start, already=True)
    chunk_size = max(1, int(_open_plan(out, staging, plan)))
    remove_temps(staging)
    plan_hash = hashlib.sha256(dumps_json(plan)).hexdigest()

    chunks = [items[i:i + chunk_size] for i in range(0, len(items), chunk_size)]
    done, done_status = set(), Counter()  # the statuses of finished chunks start the progress bar's counts
    for k in range(len(chunks)):
        m = chunk_meta(staging, k, plan_hash)
        if chunk_current(m, chunks[k], raw):
            done.add(k)
            done_status.update(r["status"] for r in m["garments"])
    tasks = [(k, chunks[k], str(raw), config, str(staging), plan_hash) for k in range(len(chunks)) if k not in done]
    summary.chunks = len(chunks)
    summary.chunks_done_before = len(done)

    bar = _ProgressBar(summary, len(items), sum(len(chunks[k]) for k in done), done_status, progress)
    t0 = time.perf_counter()
    try:
        _run_chunks(tasks, jobs, backend, scheduler, bar.on_done)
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
        summary.particles_per_s = bar.rows / summary.process_seconds
    return summary


def _check_finished(out: Path, raw: Path, plan: dict, config: BuildConfig) -> None:
    """``resume`` on a finished data set: refuse unless it is this plan's result on unchanged inputs."""
    if not _same_build(out, read_info(out), plan):
        raise GPDataError(f"{out} holds a finished data set built with another config or input; "
                          "use overwrite=True (--overwrite) to rebuild it")
    changed = _changed_inputs(out, raw, config, dict(map(tuple, plan["garments"])))
    if changed:
        raise GPDataError(f"{out} is a finished data set but the inputs of {len(changed)} garment(s) changed "
                          f"since it was built (first: {changed[0]}); use overwrite=True (--overwrite) to "
                          "rebuild it")


def _open_plan(out: Path, staging: Path, plan: dict) -> int:
    """Write ``plan`` to ``staging/plan.json``, or check an interrupted build's plan against it
    (keeping its chunk size, which ``plan`` takes over); returns the chunk size."""
    plan_path = staging / "plan.json"
    if not plan_path.is_file():
        staging.mkdir(parents=True, exist_ok=True)
        write_json(plan_path, plan)
        return plan["chunk_size"]
    old = json.loads(plan_path.read_text())
    plan["chunk_size"] = old.get("chunk_size", plan["chunk_size"])
    if old != plan:
        raise GPDataError(f"{out} holds an interrupted build of another plan (config, input, limit or "
                          "pyarrow/gp_data version differ); use overwrite=True (--overwrite) to start again")
    return plan["chunk_size"]


class _ProgressBar:
    """The build's tqdm bar (done, ok / failed / filtered) fed by the chunk summaries as they finish;
    also collects the workers' peak memory into ``summary`` and counts the particle rows made."""

    def __init__(self, summary: BuildSummary, total: int, initial: int, counts: Counter, enabled: bool):
        self.summary, self.counts, self.rows = summary, counts, 0
        self.bar = tqdm(total=total, initial=initial, unit="garment", disable=not enabled, dynamic_ncols=True,
                        desc="build")
        self._postfix()

    def _postfix(self) -> None:
        c = self.counts
        self.bar.set_postfix(ok=c["ok"], failed=c["failed"], filtered=c["filtered"], refresh=False)

    def on_done(self, s: dict) -> None:
        """A chunk finished: ``s`` is its summary (statuses, rows, garments, pid, peak_rss_mb)."""
        self.counts.update({k: s[k] for k in ("ok", "failed", "filtered")})
        self.rows += s["rows"]
        peak = self.summary.worker_peak_rss_mb
        pid = str(s["pid"])
        peak[pid] = max(peak.get(pid, 0.0), s["peak_rss_mb"])
        self._postfix()
        self.bar.update(s["garments"])

    def close(self) -> None:
        self.bar.close()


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
    listed = [[gid, utf8_text(src)] for gid, src in plan["garments"]]  # the column holds sources as text
    return [list(t) for t in zip(g.column("garment").to_pylist(), g.column("source").to_pylist())] == listed


def _changed_inputs(out: Path, raw: Path, config: BuildConfig, sources: dict | None = None) -> list[str]:
    """Garments of a finished data set whose input files no longer hash to their recorded
    ``input_hash`` (reads every input once: the cost of hashing the input root).

    sources : garment id -> its folder relative to ``raw`` as listed now (the plan's); the
        ``source`` column is text, with escapes where a folder name is not UTF-8 (utf8_text).
    """
    sources = sources or {}
    from gp_data.stages.particles import hash_inputs  # the pipeline: see discover

    g = read_garments(out, ["garment", "source", "input_hash"]).to_pylist()
    changed = []
    for r in g:
        if not r["input_hash"]:
            continue  # recorded without a hash (unreadable folder): nothing to compare
        try:
            with local_garment(str(raw), sources.get(r["garment"], r["source"])) as folder:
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
