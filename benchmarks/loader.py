"""Loader throughput: particles per second into padded training batches.

Measures the real training input path — GarmentDataset (with the per-garment flow noise) ->
TokenBudgetBatchSampler -> DataLoader(pad_collate) — for 0, 1 and 2 worker processes and three
ways of reading a garment:

* ``parquet``  : decode the shard row group(s) covering the garment (lazily opened ParquetFile),
                 whole-epoch shuffle (``shuffle_block=0``), a one-group cache: one decode per garment
* ``lru``      : the same with the LRU row-group cache (``--cache-mb``) but no locality
* ``block``    : the training default: block shuffle (``--shuffle-block`` batches' worth) + LRU cache
* ``mmap``     : ``block`` with memory-mapped shard files
* ``flat``     : the decoded float32 cache (``cache_dir``), memory-mapped, whole-epoch shuffle

The default data set is large enough (``--copies 400``: ~7 M particles, ~110 row groups, ~150 MB
decoded) that the LRU cache (``--cache-mb 64``) holds only part of it, as with a real data set.

    python benchmarks/loader.py                      # the fixtures × 400 in the builder's shard layout
    python benchmarks/loader.py --dataset DATA_DIR   # any built data set

"particles/s" counts real particles; "per worker" divides by max(1, workers). With 0 workers the
main process does all the work. The machine's other load shows up directly in these numbers.

Measured on the 2-core development box (2000 garments, 7.1 M particles, 115 row groups, budget
65536, M particles/s; per worker in brackets; runs vary by ~20% with the box's other load):

    mode      0 workers   1 worker      2 workers
    parquet     1.49       1.37          2.59 (1.30)   one decode per garment
    lru         2.41       2.02          3.74 (1.87)   64 MB cache, whole-epoch shuffle
    block       9.73       5.29          6.92 (3.46)   the training default
    mmap        9.75       5.32          6.81 (3.41)
    flat       14.86       5.22          8.13 (4.07)

Per particle the block path costs ~25 ns decoding, ~15 ns normalising (column-wise, once per
decoded group), ~20 ns noise (torch's generator; numpy's float32 normal took ~60 ns) and ~25 ns
collating. With workers, the worker is the bottleneck (the consumer idles half the time) at about
half its in-process speed: the two vCPUs of this box give ~1.4x, not 2x, for two busy processes
(two torch threads run a matmul 1.4x faster than one), so 2 workers cannot exceed ~7-10 M/s here.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(REPO / "tests"))


def run(ds, budget: int, workers: int, epochs: int, seed: int = 0, shuffle_block: int = 0) -> tuple[float, float, int]:
    import torch

    from gp_data.train.batching import TokenBudgetBatchSampler, pad_collate

    s = TokenBudgetBatchSampler(ds.lengths, budget, seed=seed, with_epoch=True, shuffle_block=shuffle_block,
                                storage_key=ds.storage_key)
    dl = torch.utils.data.DataLoader(ds, batch_sampler=s, collate_fn=pad_collate, num_workers=workers,
                                     persistent_workers=workers > 0, prefetch_factor=4 if workers else None)
    real = padded = 0
    t = time.perf_counter()
    for e in range(epochs):
        s.set_epoch(e)
        for b in dl:
            real += int(b["lengths"].sum())
            padded += b["mask"].numel()
    dt = time.perf_counter() - t
    return real / dt, padded / dt, real


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", type=Path, default=None)
    ap.add_argument("--copies", type=int, default=400, help="copies of each fixture in the generated data set")
    ap.add_argument("--shuffle-block", type=int, default=32, help="block of the block shuffle (batches' worth)")
    ap.add_argument("--cache-mb", type=float, default=64.0, help="row-group cache per process (MB)")
    ap.add_argument("--budget", type=int, default=65536, help="particles per batch")
    ap.add_argument("--epochs", type=int, default=2)
    ap.add_argument("--workers", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--modes", nargs="+", default=["parquet", "lru", "block", "mmap", "flat"])
    a = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from gp_data.train.data import GarmentDataset
    from gp_data.train.flow import FlowNoise

    tmp = Path(tempfile.mkdtemp(prefix="gpf_loader_"))
    root = a.dataset
    if root is None:
        from conftest_train import sim_garments, write_dataset

        # the builder's shard layout (gp_data/dataset/format.py LAYOUT): whole garments in row groups of
        # <= 65536 rows, zstd level 9, byte-stream-split floats
        root = write_dataset(tmp / "data", sim_garments(copies=a.copies), max_group_rows=65536,
                             compression_level=9, byte_stream_split=True)
    probe = GarmentDataset(root, split="all", verify=False)
    n_groups = sum(len(s) - 1 for s in probe._rg_starts)
    print(f"data set {root}: {len(probe)} garments, {int(probe.lengths.sum())} particles, "
          f"{len(probe.shards)} shard(s), {n_groups} row groups, mean garment {probe.lengths.mean():.0f} particles")
    print(f"{'mode':8s} {'workers':>7s} {'particles/s':>12s} {'per worker':>11s} {'padded/s':>11s}")
    for mode in a.modes:
        kw = {"memory_map": mode == "mmap", "cache_dir": tmp / "cache" if mode == "flat" else None,
              "rowgroup_cache_mb": 0.0 if mode == "parquet" else a.cache_mb}
        block = a.shuffle_block if mode in ("block", "mmap") else 0
        ds = GarmentDataset(root, split="all", max_points=8192, noise=FlowNoise(seed=0), **kw, verify=False)
        for w in a.workers:
            rate, prate, _ = run(ds, a.budget, w, a.epochs, shuffle_block=block)
            print(f"{mode:8s} {w:7d} {rate / 1e6:10.2f} M {rate / max(1, w) / 1e6:9.2f} M {prate / 1e6:9.2f} M",
                  flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
