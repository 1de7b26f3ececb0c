"""Choose the particle-shard Parquet layout: size on disk and read time of the options.

Builds the real garments once (``gpdata build`` of ../shared/data/garmentcode-sim and
gcd-specs, or the test fixtures), then rewrites the same particle rows under each layout:
compression codec/level, byte-stream-split floats or not, dictionary or plain ``garment``,
row-group size (always aligned to garment boundaries by ShardWriter). Prints bytes per
particle, write time, full-scan read time and one-garment read time (reading only that
garment's row group).

    python benchmarks/parquet_layout.py [--raw DIR ...] [--limit N] [--repeat 3]
"""
from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.dataset.build import build_dataset
from gp_data.dataset.format import LAYOUT
from gp_data.dataset.reader import read_garment_rows, read_info
from gp_data.dataset.writer import ShardWriter

SHARED = ROOT.parent / "shared" / "data"


def variants() -> list[tuple[str, dict]]:
    base = dict(LAYOUT)
    out = [("chosen", base)]
    for level in (1, 3, 9, 15, 19):
        out.append((f"zstd-{level} bss", {**base, "compression_level": level}))
        out.append((f"zstd-{level} plain-floats", {**base, "compression_level": level, "byte_stream_split": []}))
    out.append(("lz4 bss", {**base, "compression": "lz4", "compression_level": None}))
    out.append(("snappy bss", {**base, "compression": "snappy", "compression_level": None}))
    out.append(("zstd-9 bss dict-garment", {**base, "dictionary": ["garment"]}))
    out.append(("zstd-9 bss dict-all", {**base, "dictionary": True, "byte_stream_split": []}))
    out.append(("zstd-9 bss page-v1", {**base, "data_page_version": "1.0"}))
    for rg in (8192, 16384, 262144, 1 << 20):
        out.append((f"zstd-9 bss rg={rg}", {**base, "row_group_rows": rg}))
    return out


def garments(ds: Path) -> list[pa.Table]:
    g = pq.read_table(ds / "garments.parquet").to_pylist()
    files: dict = {}
    return [read_garment_rows(ds, r["shard"], r["row_offset"], r["n_particles"], files=files)
            for r in g if r["shard"] is not None]


def measure(tables: list[pa.Table], layout: dict, tmp: Path, repeat: int) -> dict:
    out = tmp / "v"
    t0 = time.perf_counter()
    w = ShardWriter(out, shard_rows=1 << 40, layout=layout)
    placed = [w.add(t) for t in tables]
    shards = w.close()
    t_write = time.perf_counter() - t0
    rows = sum(s["rows"] for s in shards)
    size = sum(s["bytes"] for s in shards)
    full, one = [], []
    mid = len(tables) // 2
    for _ in range(repeat):
        t0 = time.perf_counter()
        for s in shards:
            pq.read_table(out / s["path"])
        full.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        p = placed[mid]
        got = read_garment_rows(out, p.shard, p.row_offset, tables[mid].num_rows)
        one.append(time.perf_counter() - t0)
        assert got.equals(tables[mid])
    for s in shards:
        (out / s["path"]).unlink()
    return {"bytes_per_particle": size / rows, "bytes": size, "write_s": t_write,
            "read_all_s": statistics.median(full), "read_one_ms": 1e3 * statistics.median(one),
            "row_groups": sum(s["row_groups"] for s in shards)}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--raw", action="append", type=Path,
                    help="input roots (default: ../shared/data/garmentcode-sim and gcd-specs, else tests/data)")
    ap.add_argument("--limit", type=int, default=None, help="garments per input root")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args(argv)
    raws = a.raw or [p for p in (SHARED / "garmentcode-sim", SHARED / "gcd-specs") if p.is_dir()] \
        or [ROOT / "tests" / "data"]
    with tempfile.TemporaryDirectory() as tmpd:
        tmp = Path(tmpd)
        tables = []
        for k, raw in enumerate(raws):
            ds = tmp / f"ds{k}"
            s = build_dataset(raw, ds, jobs=a.jobs, limit=a.limit, progress=False)
            print(f"# {raw}: {s.garments} garments, {s.status}, {s.particles} particles", flush=True)
            tables += garments(ds)
            assert read_info(ds)["counts"]["particles"] == sum(t.num_rows for t in tables[-s.status["ok"]:])
        n = sum(t.num_rows for t in tables)
        print(f"# {len(tables)} garments, {n} particles, mean {n / max(1, len(tables)):.0f} per garment; "
              f"raw columns = {pa.concat_tables(tables).nbytes / n:.2f} bytes/particle in memory")
        print(f"{'layout':<28} {'B/particle':>10} {'write s':>8} {'read all s':>10} {'read 1 ms':>9} {'groups':>6}")
        for name, layout in variants():
            m = measure(tables, layout, tmp, a.repeat)
            print(f"{name:<28} {m['bytes_per_particle']:>10.3f} {m['write_s']:>8.3f} {m['read_all_s']:>10.4f} "
                  f"{m['read_one_ms']:>9.2f} {m['row_groups']:>6}", flush=True)


if __name__ == "__main__":
    main()
