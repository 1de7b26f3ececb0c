"""The integrity pass: every file, every shard, every row (cheapest checks first).

``dataset.json`` is present and well formed; each file's size and sha256 match it; each
shard's schema and row count match; the manifest (``garments.parquet``) accounts for every
shard row exactly: the run-length encoding of a shard's ``garment`` column must equal the
manifest's ``(name, row_offset, n_particles)`` list for that shard, which proves at once that
every garment's rows exist, are contiguous and in range, and that no row is unaccounted for.
From the same column-wise read: no NaN/inf, no nulls, ``boundary`` only 0/1, ``panel`` in
``[0, n_panels)`` with a ``panels.parquet`` row for every panel, the manifest's counts and
bounding boxes equal the rows', splits are disjoint, no ``input_hash`` is in both train and
val, and dataset.json's identical-input groups are those of the input hashes. numpy over whole
columns; Python loops run over shards and, on a mismatch only, over the garments of a shard.
"""
from __future__ import annotations

import json
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
from tqdm import tqdm

from gp_data.analysis.validate.common import (
    MAX_FAILURES_PER_CHECK,
    READ_ERRORS,
    Checks,
    Manifest,
    PanelIndex,
    ValidationState,
    column,
    config_of,
)
from gp_data.analysis.validate.rows import Accumulator, check_shard_content, check_stats
from gp_data.config import DEFAULT, BuildConfig
from gp_data.dataset.format import (
    DATASET_JSON,
    FORMAT,
    PARTICLE_COLUMNS,
    PARTICLES_DIR,
    arrow_schema,
)
from gp_data.dataset.io import sha256_file
from gp_data.dataset.reader import row_group_starts
from gp_data.dataset.writer import identical_input_groups, validate_info
from gp_data.errors import GPDataError

CHECKS = ("dataset_json", "files", "shard_schema", "shard_rows", "manifest_schema", "manifest_rows", "counts",
          "finite", "boundary", "panel_index", "splits", "stats")


def _table_columns(path: Path, table: str):
    """Read a manifest table; returns (pyarrow Table, problems list)."""
    t = pq.read_table(path)
    expected = arrow_schema(table)
    problems = []
    have = {f.name: f.type for f in t.schema}
    for f in expected:
        if f.name not in have:
            problems.append(f"{path.name}: column {f.name!r} missing")
        elif have[f.name] != f.type:
            problems.append(f"{path.name}: column {f.name!r} has type {have[f.name]}, expected {f.type}")
    extra = [n for n in have if n not in expected.names]
    if extra:
        problems.append(f"{path.name}: unexpected columns {extra}")
    for f in expected:
        if f.name in have and not f.nullable and t.column(f.name).null_count:
            problems.append(f"{path.name}: column {f.name!r} holds {t.column(f.name).null_count} nulls")
    return t, problems


def _check_panels_table(chk: Checks, m: Manifest, pidx: PanelIndex | None) -> np.ndarray:
    """panels.parquet has rows 0..n_panels-1 for every ok garment and nothing else.

    Returns (n_garments,) bool: the garment's panel rows are exactly 0..n_panels-1.
    """
    good = np.zeros(m.n, dtype=bool)
    if pidx is None:
        return good
    ok = m.status == "ok"
    for g in pidx.unknown:
        chk.fail("panel_index", f"panels.parquet holds rows of garment {g!r}, which is not in garments.parquet", g)
    # per panel row: its rank inside its garment's group must equal its panel index
    srt = pidx.order
    gs = pidx.gid[srt]
    rank = np.arange(len(srt)) - np.where(gs >= 0, pidx.start[np.maximum(gs, 0)], 0)
    bad_row = (gs >= 0) & (pidx.panel[srt] != rank)
    bad_g = np.zeros(m.n, dtype=bool)
    bad_g[gs[bad_row]] = True
    has_rows = pidx.count > 0
    cnt_bad = (pidx.count != m.n_panels) & (ok | has_rows)
    for i in np.flatnonzero(cnt_bad & ok):
        chk.fail("panel_index", f"garment {m.garment[i]!r}: garments.parquet says {m.n_panels[i]} panels, "
                 f"panels.parquet holds {pidx.count[i]} rows", m.garment[i])
    for i in np.flatnonzero(bad_g & ~cnt_bad):
        chk.fail("panel_index", f"garment {m.garment[i]!r}: panels.parquet panel indices are not 0..{pidx.count[i] - 1}",
                 m.garment[i])
    for i in np.flatnonzero(has_rows & ~ok):
        chk.fail("panel_index", f"panels.parquet holds rows of garment {m.garment[i]!r}, whose status is "
                 f"{m.status[i]!r} (only ok garments have panels)", m.garment[i])
    good = has_rows & ~bad_g & ~cnt_bad
    return good


@dataclass
class _Run:
    """The integrity pass while it runs: what each step found, for the next ones."""

    root: Path
    chk: Checks
    progress: bool = False
    info: dict | None = None
    config: BuildConfig = DEFAULT
    m: Manifest | None = None
    gt: pa.Table | None = None
    pt: pa.Table | None = None
    pidx: PanelIndex | None = None
    panels_ok: np.ndarray | None = None
    readable: dict = field(default_factory=dict)
    shard_rows: dict = field(default_factory=dict)
    with_rows: np.ndarray | None = None
    acc: Accumulator | None = None

    def state(self) -> ValidationState:
        acc = self.acc if self.pt is not None else None
        return ValidationState(info=self.info, manifest=self.m, panels=self.pt, config=self.config,
                               panel_count=None if acc is None else acc.panel_count,
                               panel_box=None if acc is None else acc.panel_box)


def check_integrity(dataset_dir, progress: bool = False) -> tuple[dict, list, ValidationState]:
    """The integrity pass over a whole data set.

    Parameters
    ----------
    dataset_dir : data-set folder
    progress : tqdm bar over shards on stderr

    Returns
    -------
    checks : {check name: {"ok": bool, "message": str}}
    failures : [{"kind": "integrity", "check", "garment", "message"}]
    state : :class:`ValidationState`, what the later passes reuse
    """
    run = _Run(Path(dataset_dir), Checks(), progress)
    run.chk.declare(*CHECKS)
    if not _dataset_json(run):
        for n in CHECKS[1:]:
            run.chk.skip(n, "dataset.json is missing or unusable")
    else:
        _files(run)
        if not _manifest_tables(run):
            for n in CHECKS[2:4] + CHECKS[5:]:
                run.chk.skip(n, "garments.parquet is unreadable")
        else:
            _manifest_rows(run)
            _shards(run)
            _panel_counts(run)
            check_stats(run.chk, run.info.get("stats") or {}, run.acc, run.with_rows, run.m)
            _counts(run)
            _splits(run)
            run.chk.note("finite", "no NaN, inf or null")
            run.chk.note("boundary", "boundary only 0/1")
            run.chk.note("panel_index", "every particle's panel exists in panels.parquet")
    checks, failures = run.chk.finish()
    return checks, failures, run.state()


def _dataset_json(run: _Run) -> bool:
    """dataset.json exists, parses, is our format and matches its schema; False: nothing else can run."""
    chk, info_path = run.chk, run.root / DATASET_JSON
    info = None
    if not info_path.is_file():
        chk.fail("dataset_json", f"{info_path} is missing: not a finished gp_data data set")
    else:
        try:
            info = json.loads(info_path.read_text())
        except (OSError, ValueError) as exc:
            chk.fail("dataset_json", f"{info_path} is not valid JSON: {exc}")
    if info is not None:
        if info.get("format") != FORMAT:
            chk.fail("dataset_json", f"dataset.json format is {info.get('format')!r}, expected {FORMAT!r}")
        for key in ("shards", "garments", "panels", "counts", "config"):
            if key not in info:
                chk.fail("dataset_json", f"dataset.json has no {key!r} entry")
        try:
            validate_info(info)
        except GPDataError as exc:  # names the JSON path
            chk.fail("dataset_json", str(exc))
    if info is None or not chk.checks["dataset_json"]["ok"] and not isinstance(info.get("shards"), list):
        return False
    run.info, run.config = info, config_of(info)
    chk.note("dataset_json", f"format {info.get('format')}, {len(info.get('shards', []))} shards")
    return True


def _files(run: _Run) -> None:
    """Every listed file exists with the size and sha256 dataset.json gives; no unlisted shard."""
    chk, info, root = run.chk, run.info, run.root
    entries = []
    for key in ("garments", "panels"):
        e = info.get(key) or {}
        entries.append((key, e.get("path", f"{key}.parquet"), e))
    for s in info.get("shards", []):
        entries.append(("shard", s.get("path", "?"), s))
    for _, rel, e in entries:
        p = root / rel
        if not p.is_file():
            chk.fail("files", f"{rel} is missing")
            run.readable[rel] = False
            continue
        size = p.stat().st_size
        if "bytes" in e and size != e["bytes"]:
            chk.fail("files", f"{rel}: {size} bytes, dataset.json says {e['bytes']} (truncated or replaced)")
        if "sha256" in e and sha256_file(p) != e["sha256"]:
            chk.fail("files", f"{rel}: sha256 differs from dataset.json (the file was modified or corrupted)")
        run.readable[rel] = True
    listed = {s.get("path") for s in info.get("shards", [])}
    pdir = root / PARTICLES_DIR
    if pdir.is_dir():
        for p in sorted(pdir.glob("*.parquet")):
            if f"{PARTICLES_DIR}/{p.name}" not in listed:
                chk.fail("files", f"{PARTICLES_DIR}/{p.name} is not listed in dataset.json")
    chk.note("files", f"{len(entries)} files, sizes and sha256 match")


def _manifest_tables(run: _Run) -> bool:
    """garments.parquet and panels.parquet in their schemas; False when garments.parquet is unreadable."""
    chk, info, root = run.chk, run.info, run.root
    gpath = root / (info.get("garments") or {}).get("path", "garments.parquet")
    ppath = root / (info.get("panels") or {}).get("path", "panels.parquet")
    try:
        run.gt, probs = _table_columns(gpath, "garments")
        for pr in probs:
            chk.fail("manifest_schema", pr)
        run.m = Manifest(run.gt)
    except READ_ERRORS as exc:
        chk.fail("manifest_schema", f"{gpath.name} cannot be read: {exc}")
    try:
        run.pt, probs = _table_columns(ppath, "panels")
        for pr in probs:
            chk.fail("manifest_schema", pr)
    except READ_ERRORS as exc:
        chk.fail("manifest_schema", f"{ppath.name} cannot be read: {exc}")
    if run.m is None:
        return False
    chk.note("manifest_schema", f"garments.parquet: {run.m.n} rows; panels.parquet: "
             f"{run.pt.num_rows if run.pt else 0} rows")
    if run.pt is not None:
        run.pidx = PanelIndex(run.pt, run.m)
    run.panels_ok = _check_panels_table(chk, run.m, run.pidx)
    return True


def _manifest_rows(run: _Run) -> None:
    """Unique garment ids; every garment with rows names a listed shard and a range inside it."""
    chk, m = run.chk, run.m
    ids = Counter(m.garment.tolist())
    for g, c in ids.items():  # duplicated garment ids break every lookup by name
        if c > 1:
            chk.fail("manifest_rows", f"garment id {g!r} appears {c} times in garments.parquet", g)
    run.shard_rows = shard_rows = {s.get("path"): int(s.get("rows", -1)) for s in run.info.get("shards", [])}
    run.with_rows = with_rows = m.with_rows()
    for i in np.flatnonzero(m.status == "ok"):
        if m.n_particles[i] > 0 and m.shard[i] is None:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r} is ok with {m.n_particles[i]} particles but has "
                     "no shard", m.garment[i])
    for i in with_rows:
        s = m.shard[i]
        if s not in shard_rows:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r} names shard {s!r}, which dataset.json does not "
                     "list", m.garment[i])
        elif m.row_offset[i] < 0 or m.row_offset[i] + m.n_particles[i] > shard_rows[s]:
            chk.fail("manifest_rows", f"garment {m.garment[i]!r}: rows [{m.row_offset[i]}, "
                     f"{m.row_offset[i] + m.n_particles[i]}) out of range of {s} ({shard_rows[s]} rows)",
                     m.garment[i])


def _shards(run: _Run) -> None:
    """Each shard: readable, in the particle schema, its rows as listed, its content checked."""
    chk, m = run.chk, run.m
    run.acc = Accumulator(m.n, run.pt.num_rows if run.pt is not None else 0)
    total_rows = 0
    checked: set[str] = set()
    for s in tqdm(run.info.get("shards", []), desc="validate shards", unit="shard", disable=not run.progress):
        rel = s.get("path")
        t = _open_shard(run, s)
        if t is None:
            continue
        missing = [c for c in PARTICLE_COLUMNS if c not in t.column_names]
        if missing:
            chk.fail("shard_schema", f"{rel}: missing columns {missing}; content checks skipped")
            continue
        total_rows += t.num_rows
        check_shard_content(chk, rel, t, m, run.pidx, run.panels_ok, run.acc)
        checked.add(rel)
        del t
    chk.note("shard_schema", f"{len(run.info.get('shards', []))} shards match the particle schema")
    chk.note("shard_rows", f"{total_rows} rows")
    # garments in shards whose content could not be read were not checked at all (garments of
    # a decoded shard whose runs differ from the manifest were diagnosed by _diagnose_runs)
    unchecked = Counter(m.shard[i] for i in run.with_rows if m.shard[i] not in checked)
    for s_rel, k in sorted(unchecked.items()):
        chk.fail("manifest_rows", f"{s_rel}: the rows of {k} garments could not be checked (shard missing or "
                 "unreadable)")
    chk.note("manifest_rows", f"{len(run.with_rows)} garments' rows found contiguous and in range; every shard row "
             "accounted for")


def _open_shard(run: _Run, s: dict) -> pa.Table | None:
    """A listed shard decoded, after its schema, row count and row groups are checked (None: unusable)."""
    chk, m, rel = run.chk, run.m, s.get("path")
    if not run.readable.get(rel):
        for c in ("shard_schema", "shard_rows"):
            chk.skip(c, f"{rel} is missing")
        return None
    try:
        pf = pq.ParquetFile(run.root / rel)
        schema = pf.schema_arrow
    except READ_ERRORS as exc:
        chk.fail("shard_schema", f"{rel} is not a readable Parquet file: {exc}")
        chk.skip("shard_rows", f"{rel} is unreadable")
        return None
    expected = arrow_schema("particles")
    if [(f.name, f.type) for f in schema] != [(f.name, f.type) for f in expected]:
        chk.fail("shard_schema", f"{rel}: schema {[(f.name, str(f.type)) for f in schema]} differs from "
                 f"{[(f.name, str(f.type)) for f in expected]}")
    nrows = pf.metadata.num_rows
    if nrows != s.get("rows"):
        chk.fail("shard_rows", f"{rel}: {nrows} rows, dataset.json says {s.get('rows')}")
    if "row_groups" in s and pf.metadata.num_row_groups != s["row_groups"]:
        chk.fail("shard_rows", f"{rel}: {pf.metadata.num_row_groups} row groups, dataset.json says "
                 f"{s['row_groups']}")
    # each garment inside its recorded row group
    rg_start = row_group_starts(pf)
    n_groups = len(rg_start) - 1
    sel = run.with_rows[m.shard[run.with_rows] == rel]
    rg = m.row_group[sel]
    bad_rg = (rg < 0) | (rg >= n_groups)
    rgc = np.clip(rg, 0, max(n_groups - 1, 0))
    if n_groups:
        bad_rg |= (m.row_offset[sel] < rg_start[rgc]) | (m.row_offset[sel] + m.n_particles[sel] > rg_start[rgc + 1])
    for i in sel[bad_rg]:
        chk.fail("manifest_rows", f"garment {m.garment[i]!r}: rows [{m.row_offset[i]}, "
                 f"{m.row_offset[i] + m.n_particles[i]}) are not inside row group {m.row_group[i]} of {rel}",
                 m.garment[i])
    try:
        t = pf.read()
    except READ_ERRORS as exc:
        chk.fail("shard_schema", f"{rel}: data cannot be decoded: {exc}")
        return None
    if t.num_rows != nrows:
        chk.fail("shard_rows", f"{rel}: decoded {t.num_rows} rows, metadata says {nrows}")
    return t


def _panel_counts(run: _Run) -> None:
    """panels.parquet's per-panel particle counts equal the shards'."""
    if run.pt is None:
        return
    m, pidx, acc = run.m, run.pidx, run.acc
    pn = column(run.pt.column("n_particles")).astype(np.int64)
    pg = pidx.gid
    checkable = (pg >= 0) & run.panels_ok[np.maximum(pg, 0)] & acc.seen[np.maximum(pg, 0)]
    for r in np.flatnonzero(checkable & (pn != acc.panel_count)):
        g = m.garment[pg[r]]
        run.chk.fail("counts", f"garment {g!r} panel {pidx.panel[r]}: panels.parquet n_particles = {pn[r]}, "
                     f"the shard holds {acc.panel_count[r]}", g)


def _counts(run: _Run) -> None:
    """dataset.json's counts equal the manifest's."""
    chk, info, m, gt = run.chk, run.info, run.m, run.gt
    for key, table in (("garments", gt), ("panels", run.pt)):
        want = (info.get(key) or {}).get("rows")
        if want is not None and table is not None and want != table.num_rows:
            chk.fail("counts", f"dataset.json {key}.rows = {want}, {key}.parquet has {table.num_rows} rows")
    counts = info.get("counts") or {}
    if counts.get("garments") != m.n:
        chk.fail("counts", f"dataset.json counts.garments = {counts.get('garments')}, garments.parquet has {m.n} rows")
    st = Counter(m.status.tolist())
    for k, v in (counts.get("status") or {}).items():
        if st.get(k, 0) != v:
            chk.fail("counts", f"dataset.json counts.status.{k} = {v}, garments.parquet has {st.get(k, 0)}")
    cats = Counter(c for c in gt.column("category").to_pylist() if c is not None)
    for k, v in (counts.get("category") or {}).items():
        if cats.get(k, 0) != v:
            chk.fail("counts", f"dataset.json counts.category.{k} = {v}, garments.parquet has {cats.get(k, 0)}")
    n_listed = int(m.n_particles[run.with_rows].sum())
    if "particles" in counts and counts["particles"] != n_listed:
        chk.fail("counts", f"dataset.json counts.particles = {counts['particles']}, garments.parquet rows sum "
                 f"to {n_listed}")
    if sum(run.shard_rows.values()) != n_listed:
        chk.fail("counts", f"shards hold {sum(run.shard_rows.values())} rows, garments.parquet accounts for "
                 f"{n_listed}")
    chk.note("counts", "manifest counts, boxes and panel counts equal the rows")


def _splits(run: _Run) -> None:
    """Splits are train/val, disjoint, share no input, and agree with dataset.json's counts."""
    chk, m, gt = run.chk, run.m, run.gt
    counts = run.info.get("counts") or {}
    split = np.asarray(gt.column("split").to_pylist(), dtype=object) if "split" in gt.column_names else None
    if split is None:
        chk.fail("splits", "garments.parquet has no split column")
    else:
        bad = ~np.isin(split, ["train", "val"])
        for i in np.flatnonzero(bad)[:MAX_FAILURES_PER_CHECK]:
            chk.fail("splits", f"garment {m.garment[i]!r} has split {split[i]!r}", m.garment[i])
        train = set(m.garment[split == "train"].tolist())
        val = set(m.garment[split == "val"].tolist())
        for g in sorted(train & val):
            chk.fail("splits", f"garment {g!r} is in both train and val", g)
        if "input_hash" in gt.column_names:
            h = np.asarray(gt.column("input_hash").to_pylist(), dtype=object)
            nonempty = np.array([bool(x) for x in h], dtype=bool)
            ht = set(h[nonempty & (split == "train")].tolist())
            hv = set(h[nonempty & (split == "val")].tolist())
            for x in sorted(ht & hv):
                gs = m.garment[h == x].tolist()
                chk.fail("splits", f"identical inputs (input_hash {x[:12]}...) in train and val: {gs[:4]}", gs[0])
            listed = ((run.info.get("duplicates") or {}).get("identical_inputs") or {}).get("list")
            groups = identical_input_groups([{"garment": g, "input_hash": x} for g, x in zip(m.garment.tolist(), h)])
            if listed is not None and listed != groups:
                chk.fail("splits", f"dataset.json duplicates.identical_inputs lists {len(listed)} group(s), the "
                         f"input hashes of garments.parquet make {len(groups)}: {groups[:2]}")
        n_ok = Counter(split[m.status == "ok"].tolist())
        want = (counts.get("split") or {})
        for k, v in want.items():
            if n_ok.get(k, 0) != v:
                chk.fail("splits", f"dataset.json counts.split.{k} = {v}, garments.parquet has {n_ok.get(k, 0)} ok")
        chk.note("splits", f"train {n_ok.get('train', 0)} / val {n_ok.get('val', 0)} ok garments, disjoint, no input "
                 "shared across them")
