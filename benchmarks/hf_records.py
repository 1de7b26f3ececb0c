"""Is a per-garment record form (one row per garment, list columns) worth shipping beside the shards?

Prints, for a built data set DIR: the time of ``datasets.load_dataset(DIR)`` (one row per
particle, via the dataset card), the time to get every garment's particles from it by
filtering, the time and extra bytes to write a per-garment form (one row per garment, u..boundary
as list columns) and the time to load that form and read every garment.

    python benchmarks/hf_records.py out/sim
"""
from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq


def main(ds: str) -> None:
    import datasets

    ds = Path(ds)
    shards = sorted((ds / "particles").glob("*.parquet"))
    shard_bytes = sum(p.stat().st_size for p in shards)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        parts = datasets.load_dataset(str(ds), split="full", cache_dir=f"{tmp}/hf")
        t_load = time.perf_counter() - t
        names = pq.read_table(ds / "garments.parquet", columns=["garment", "status"]).filter(
            pc.equal(pc.field("status"), "ok")).column("garment").to_pylist()
        t = time.perf_counter()
        tab = parts.data.table  # the Arrow table under the Dataset: the fastest way to group
        for g in names:
            tab.filter(pc.equal(tab.column("garment"), g))
        t_filter = time.perf_counter() - t

        t = time.perf_counter()
        t_all = pa.concat_tables([pq.read_table(p) for p in shards])
        ids = t_all.column("garment").to_numpy(zero_copy_only=False)
        starts = [0] + [i for i in range(1, len(ids)) if ids[i] != ids[i - 1]] + [len(ids)]
        offsets = pa.array(starts, pa.int32())
        cols = {"garment": pa.array([ids[s] for s in starts[:-1]], pa.string())}
        for c in ("panel", "u", "v", "x", "y", "z", "boundary"):
            cols[c] = pa.ListArray.from_arrays(offsets, t_all.column(c).combine_chunks())
        rec = pa.table(cols)
        out = Path(tmp) / "records" / "full-00000.parquet"
        out.parent.mkdir()
        pq.write_table(rec, out, compression="zstd", compression_level=9)
        t_write = time.perf_counter() - t
        rec_bytes = out.stat().st_size
        t = time.perf_counter()
        r = datasets.load_dataset("parquet", data_files=str(out), split="train", cache_dir=f"{tmp}/hf2")
        for i in range(len(r)):
            r[i]
        t_rec = time.perf_counter() - t
    print(f"{ds}: {len(names)} ok garments, {parts.num_rows:,} particles, shards {shard_bytes / 1e6:.2f} MB")
    print(f"  load_dataset(DIR) (per particle): {t_load:.2f} s; every garment by Arrow filter: {t_filter:.2f} s")
    print(f"  per-garment form: written in {t_write:.2f} s, +{rec_bytes / 1e6:.2f} MB on disk "
          f"({rec_bytes / max(shard_bytes, 1):.2f} x the shards); load + read every garment: {t_rec:.2f} s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "out/sample")
