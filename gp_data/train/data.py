"""Loading a built data set (``gp_data/1``, docs/dataset-format.md) for training.

Pieces
------
:class:`Normalizer`          per-column standardisation with the data set's train statistics
:class:`GarmentDataset`      one garment per item, read straight from its shard rows
:class:`TokenBudgetBatchSampler`  global batches of ~a particle budget, split across ranks
:func:`pad_collate`          padding + mask

Normalisation
-------------
u, v, x, y, z are standardised, ``(c - mean_c) / std_c``, with the mean/std of the data set's train
split (``dataset.json`` ``stats``), computed in float64 and stored as float32. The boundary flag is
mapped to ±1 (``2·b − 1``) instead: it is binary, so a ±1 code has unit scale like the noise
X_0 ~ N(0, I), and its decision threshold is 0 in model space — exactly the 0.5 threshold of the
0/1 flag after un-normalisation (``(y + 1) / 2 >= 0.5``  <=>  ``y >= 0``). :meth:`Normalizer.denormalize`
is the exact algebraic inverse (float64 arithmetic, then float32: a round trip is exact up to one
float32 rounding, and exact for the boundary).

Reading
-------
Each garment's rows are contiguous in one shard (``shard``, ``row_offset``, ``n_particles`` in
garments.parquet). A worker keeps lazily opened ``pyarrow.parquet.ParquetFile`` handles (re-opened
after a fork, never pickled), finds the row groups covering the row range from the footer's row
counts, decodes only the six value columns of those groups, and slices. Decoding a 65536-row group
costs about as much as reading 20 garments from it, so decoded groups are kept in a per-process
LRU cache (``rowgroup_cache_mb``) and the sampler's block shuffle (``shuffle_block``) serves the
garments of a few consecutive row groups together: each group is then decoded about once per
worker and block rather than once per garment. ``benchmarks/loader.py`` measures the variants
(whole-epoch shuffle, LRU only, block shuffle, memory-mapped shards, the flat decoded cache).

Batching under DistributedDataParallel
--------------------------------------
:class:`TokenBudgetBatchSampler` first forms *global* batches from the seed and epoch alone
(independent of the number of ranks): shuffle, sort by length inside windows (less padding), pack
greedily so that ``n_garments × longest ≤ budget``, shuffle the batch order. Each global batch is
then split into ``world_size`` disjoint local batches (longest-first to the least-loaded rank), so
every rank yields exactly one local batch per global batch (equal counts) and the union over ranks
is the 1-rank batch. ``2 ranks × budget B/2`` therefore see, step for step, the same garments as
``1 rank × budget B`` (the budget is the global one in :class:`~gp_data.train.config.TrainConfig`).
How the gradient average then equals the per-garment mean is explained in :mod:`gp_data.train.flow`.
"""
from __future__ import annotations

import logging
import math
import os
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch

from gp_data.dataset.format import DATASET_JSON, PARTICLES_DIR, TABLES, VALUE_COLUMNS
from gp_data.dataset.io import atomic_write
from gp_data.dataset.reader import (
    groups_of_rows,
    read_info_fingerprint,
    row_group_starts,
)
from gp_data.dataset.storage import local_dataset
from gp_data.errors import ConfigError, GarmentError, GPDataError
from gp_data.train.batching import Key

log = logging.getLogger(__name__)

COLUMNS = VALUE_COLUMNS  # the six channels of every (n, 6) particle array, in this order


class DatasetRejected(GPDataError):
    """The data set fails the integrity checks of ``gpdata validate``: training refuses it."""


# (real path, dataset.json sha256, files' (name, size, mtime_ns, inode)) -> verified in this process
_VERIFIED: set[tuple] = set()


def _files_state(root: Path) -> tuple:
    """What changes when any file of the data set is replaced, edited, added or removed."""
    out = []
    for p in [root / DATASET_JSON, *(root / t.path for t in TABLES.values() if t.path),
              *sorted((root / PARTICLES_DIR).glob("*"))]:
        try:
            st = p.stat()
            out.append((p.name, st.st_size, st.st_mtime_ns, st.st_ino))
        except OSError:
            out.append((p.name, -1, -1, -1))
    return tuple(out)


def verify_dataset(root: str | Path, fingerprint: str) -> None:
    """Refuse a data set that ``gpdata validate`` refuses, before any of it is used.

    Runs the integrity pass of :func:`gp_data.analysis.validate.check_integrity` (file sizes and
    sha256 against dataset.json, no unlisted shard, schemas, every row accounted for, finite
    values, splits, statistics recomputed from the rows) once per process and data-set state:
    a second dataset object on the same unchanged files (the val split, a resumed run in the
    same process) costs one stat per file. DataLoader workers receive the verified object and do
    not verify again. The cost is one column-wise read of every shard (docs/guarantees.md
    gives the figures).

    Raises
    ------
    DatasetRejected
        Naming the first failing check and what it found.
    """
    root = Path(root)
    key = (os.path.realpath(root), fingerprint, _files_state(root))
    if key in _VERIFIED:
        return
    # validate/__init__ pulls in the report and pattern checks (~1 s): paid only when a set is verified
    from gp_data.analysis.validate import check_integrity

    checks, _, _ = check_integrity(root)
    bad = [(name, c["message"]) for name, c in checks.items() if not c["ok"]]
    if bad:
        name, msg = bad[0]
        more = f" (and {len(bad) - 1} more failing check(s))" if len(bad) > 1 else ""
        raise DatasetRejected(f"data set {root} fails validation, refusing to train on it: {name}: {msg}{more}; "
                              f"`gpdata validate {root}` lists everything")
    _VERIFIED.add(key)


# ----------------------------------------------------------------------------- normalisation
_CHUNK = 8192  # rows per float64 pass of Normalizer.normalize_columns (a 64 KiB temporary)


@dataclass(frozen=True)
class Normalizer:
    """Maps raw particles (u, v, x, y, z in cm; boundary 0/1) to model space and back.

    mean, std : (6,) float64; the boundary entries are ignored (boundary is coded ±1).
    """

    mean: tuple[float, ...]
    std: tuple[float, ...]

    @classmethod
    def from_manifest(cls, manifest: dict) -> Normalizer:
        """From dataset.json ``stats``; a constant column (std 0) is left unscaled (std 1).

        Raises
        ------
        DatasetRejected
            A missing or non-finite mean or std of u, v, x, y, z (the model would see NaN).
        """
        s = manifest["stats"]
        try:
            mean = [float(x) for x in s["mean"]]
            std = [float(x) for x in s["std"]]
        except (TypeError, ValueError):
            raise DatasetRejected(f"dataset.json stats hold a missing value: mean {s['mean']}, std {s['std']}") from None
        if not all(map(math.isfinite, mean[:5] + std[:5])) or min(std[:5]) < 0:
            raise DatasetRejected(f"dataset.json stats of u, v, x, y, z are not finite and non-negative: mean "
                                  f"{mean[:5]}, std {std[:5]}")
        std = [x if x > 0 and math.isfinite(x) else 1.0 for x in std]
        return cls(tuple(mean), tuple(std))

    def to_dict(self) -> dict:
        return {"columns": list(COLUMNS), "mean": list(self.mean), "std": list(self.std), "boundary": "pm1"}

    @classmethod
    def from_dict(cls, d: dict) -> Normalizer:
        return cls(tuple(float(x) for x in d["mean"]), tuple(float(x) for x in d["std"]))

    def normalize(self, p: np.ndarray) -> np.ndarray:
        """(..., 6) raw (cm, boundary 0/1) -> (..., 6) float32 model space."""
        p = np.asarray(p)
        flat = p.reshape(-1, p.shape[-1])
        return self.normalize_columns([flat[:, j] for j in range(len(COLUMNS))]).reshape(p.shape)

    def normalize_columns(self, columns: list[np.ndarray]) -> np.ndarray:
        """The 6 raw columns (each (n,): u, v, x, y, z in cm, boundary 0/1 or bool) -> (n, 6) float32
        model space, computed in float64.

        Column by column, in chunks whose float64 temporary stays in cache: 3x faster on a
        65536-row group than stacking the columns and normalising the whole array at once.
        """
        n = len(columns[0])
        out = np.empty((n, len(COLUMNS)), dtype=np.float32)
        tmp = np.empty(min(_CHUNK, n), np.float64)
        for j in range(5):  # a loop over 5 columns and chunks of 8192 rows
            c, m, s = columns[j], self.mean[j], self.std[j]
            for i in range(0, n, _CHUNK):
                t = tmp[: min(_CHUNK, n - i)]
                t[:] = c[i:i + _CHUNK]
                t -= m
                t /= s
                out[i:i + _CHUNK, j] = t
        out[:, 5] = np.where(np.asarray(columns[5]) > 0.5, np.float32(1.0), np.float32(-1.0))
        return out

    def denormalize(self, y: np.ndarray) -> np.ndarray:
        """(..., 6) model space -> (..., 6) float32: u, v, x, y, z in cm, boundary 0.0/1.0 (thresholded)."""
        y = np.asarray(y)
        out = np.empty(y.shape, dtype=np.float32)
        m, s = np.asarray(self.mean[:5]), np.asarray(self.std[:5])
        out[..., :5] = y[..., :5].astype(np.float64) * s + m
        # (b + 1) / 2 >= 0.5 is b >= 0: the 0/1 flag thresholded at 0.5.
        out[..., 5] = (y[..., 5] >= 0).astype(np.float32)
        return out


# ----------------------------------------------------------------------------- dataset
class GarmentDataset(torch.utils.data.Dataset):
    """The ok garments of one split of a built data set, one garment per item.

    Parameters
    ----------
    root : data-set folder (holds dataset.json)
    split : ``"train"``, ``"val"`` or ``"all"``
    max_points : int, optional
        Garments with more particles are skipped (never truncated); the number is in
        :attr:`n_skipped` and logged.
    normalize : bool
        Return model-space particles (see :class:`Normalizer`); False returns raw cm / 0-1.
    noise : :class:`gp_data.train.flow.FlowNoise`, optional
        When given and the key is a :class:`Key`, items also carry the flow noise ``x0`` (n, 6),
        time ``t`` and caption-keep flag drawn from (seed, epoch, index) — identical whatever the
        rank, worker or batch the garment lands in.
    memory_map : bool
        Open shards memory-mapped (see benchmarks/loader.py for the measured difference).
    check : bool
        Verify that the rows read carry the garment's name (reads the ``garment`` column too).
    rowgroup_cache_mb : float
        Per-process budget for decoded row groups, kept least-recently-used as (rows, 6) float32
        blocks (already normalised for model-space reads): 24 bytes a row, 1.5 MB per 65536-row
        group. With the sampler's block shuffle (:class:`TokenBudgetBatchSampler`
        ``shuffle_block``) the groups of the block being served stay decoded, so each is decoded
        about once per worker and block instead of once per garment. 0 keeps only the group just
        read.
    cache_dir : path, optional
        Decode the selected garments once into an uncompressed float32 (rows, 6) ``.npy`` file in
        this folder (named by the data-set fingerprint, split and max_points; built atomically on
        first use, in shard order so each row group is decoded once) and serve reads from a
        memory map of it. Random access then costs a copy instead of decoding a whole row group
        (benchmarks/loader.py). 24 bytes per particle of disk.
    verify : bool
        Refuse the data set unless it passes ``gpdata validate``'s integrity checks
        (:func:`verify_dataset`, once per process). False only for benchmarks of the reader.

    images : :class:`gp_data.train.views.ImageFrame`, optional
        Items also carry ``image`` (V, R, R) float32, the garment rendered in the frame's views, and
        ``keep_image`` (False: dropped for classifier-free guidance, drawn with the noise).

    Items are dicts: ``particles`` (n, 6) float32 tensor, ``caption`` str ("" when none),
    ``index`` int, and with noise ``x0`` (n, 6) float32, ``t`` float, ``keep`` bool.
    """

    def __init__(self, root: str | Path, split: str = "train", max_points: int | None = None,
                 normalize: bool = True, noise=None, memory_map: bool = False, check: bool = False,
                 cache_dir: str | Path | None = None, rowgroup_cache_mb: float = 128.0, verify: bool = True,
                 images=None):
        self.root = local_dataset(root)  # a URL: a verified local copy (gp_data.dataset.storage)
        self.manifest, self.fingerprint = read_info_fingerprint(self.root)
        if verify:
            verify_dataset(self.root, self.fingerprint)
        if any(v is None for v in self.manifest["stats"]["std"]):  # the statistics are over train garments
            if normalize:
                raise ConfigError(f"no train-split garments in {self.root}: its normalisation statistics come "
                                  "from the train split (a `gpdata filter --split val` result has none); train on "
                                  "a data set that holds train garments")
            self.normalizer = Normalizer((0.0,) * len(COLUMNS), (1.0,) * len(COLUMNS))  # raw reads only
        else:
            self.normalizer = Normalizer.from_manifest(self.manifest)
        self.normalize_output = bool(normalize)
        self.noise = noise
        self.images = images
        self.memory_map = bool(memory_map)
        self.check = bool(check)
        if split not in ("train", "val", "all"):
            raise ConfigError(f"split must be 'train', 'val' or 'all', got {split!r}")
        self.split = split
        self._select(max_points)
        self._rg_starts = self._row_group_starts()
        self.rowgroup_cache_bytes = max(0, int(rowgroup_cache_mb * 2**20))
        self.decoded_groups = 0  # row groups decoded by this process (benchmarks, tests)
        # Per process: shard handles, the LRU cache (shard, group, space) -> ((rows, 6) float32
        # block, garment names or None), least recent first, and the flat cache's memory map.
        self._reset_handles()
        self.cache_path: Path | None = None
        if cache_dir is not None:
            self.cache_path = self._ensure_flat_cache(Path(cache_dir), split, max_points)
            self._flat_start = np.concatenate([[0], np.cumsum(self.lengths)]).astype(np.int64)

    def _select(self, max_points: int | None) -> None:
        """The ok, non-empty garments of the split from garments.parquet (those above ``max_points``
        counted in :attr:`n_skipped`): names, captions, lengths, shard ids and row offsets."""
        gpath = self.root / self.manifest.get("garments", {}).get("path", "garments.parquet")
        if not gpath.exists():
            raise GarmentError("missing_file", "garments table listed in dataset.json is missing", file=str(gpath))
        cols = ["garment", "status", "shard", "row_offset", "n_particles", "split", "caption"]
        try:
            tab = pq.read_table(gpath, columns=cols)
        except Exception as e:  # pyarrow raises ArrowInvalid / KeyError for missing columns
            raise GarmentError("schema_violation", f"garments table unreadable: {e}", file=str(gpath),
                               field=",".join(cols)) from e
        d = {c: tab.column(c).to_numpy(zero_copy_only=False) for c in cols}
        sel = d["status"] == "ok"
        if self.split != "all":
            sel &= d["split"] == self.split
        n = d["n_particles"].astype(np.int64)
        too_big = sel & (n > max_points) if max_points is not None else np.zeros_like(sel)
        self.n_skipped = int(too_big.sum())
        self.skipped = [str(x) for x in d["garment"][too_big]]
        if self.n_skipped:
            log.warning("skipping %d garment(s) of %s above max_points=%d (e.g. %s)", self.n_skipped,
                        self.root, max_points, self.skipped[:3])
        sel &= ~too_big & (n > 0)
        self.names = [str(x) for x in d["garment"][sel]]
        self.captions = ["" if c is None else str(c) for c in d["caption"][sel]]
        self.lengths = n[sel]
        self.offsets = d["row_offset"][sel].astype(np.int64)
        shard_names = d["shard"][sel]
        self.shards = sorted({str(s) for s in shard_names})
        self.shard_ids = np.searchsorted(np.array(self.shards, dtype=object), shard_names).astype(np.int64) \
            if len(self.shards) else np.zeros(0, np.int64)

    def _row_group_starts(self) -> list[np.ndarray]:
        """Row-group boundaries per shard, from the footers (cheap; read once, shipped to workers),
        checked to cover every selected garment's rows."""
        starts = []
        for k, s in enumerate(self.shards):
            path = self.root / s
            if not path.exists():
                raise GarmentError("missing_file", "shard listed in garments.parquet is missing", file=str(path),
                                   field="shard")
            starts.append(row_group_starts(pq.ParquetFile(path)))
            mine = self.shard_ids == k
            end = (self.offsets[mine] + self.lengths[mine]).max(initial=0)
            if end > starts[k][-1] or (self.offsets[mine] < 0).any():
                raise GarmentError("schema_violation", f"garment rows beyond the shard's {starts[k][-1]} rows",
                                   file=str(path), field="row_offset")
        return starts

    def _ensure_flat_cache(self, cache_dir: Path, split: str, max_points) -> Path:
        path = cache_dir / f"{self.fingerprint[:16]}-{split}-{max_points or 'all'}.npy"
        total = int(self.lengths.sum())
        if path.exists():
            mm = np.load(path, mmap_mode="r")
            if mm.shape == (total, 6) and mm.dtype == np.float32:
                return path
        cache_dir.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as tmp:
            out = np.lib.format.open_memmap(tmp, mode="w+", dtype=np.float32, shape=(total, 6))
            start = np.concatenate([[0], np.cumsum(self.lengths)])
            # Shard order, so the one-group cache decodes every row group exactly once.
            for i in np.lexsort((self.offsets, self.shard_ids)).tolist():  # loop over garments
                out[start[i]:start[i + 1]] = self._read_parquet(i)
            out.flush()
            del out
        self._reset_handles()
        return path

    # -- pickling and forking: worker processes re-open shards lazily ----------------------
    @staticmethod
    def _per_process_state() -> dict:
        """Open files and decoded data: never pickled, never shared with a forked worker."""
        return {"_handles": {}, "_cache": OrderedDict(), "_cache_nbytes": 0, "_flat": None, "_pid": os.getpid()}

    def __getstate__(self):
        state = self.__dict__.copy()
        state.update(self._per_process_state())
        return state

    def _reset_handles(self) -> None:
        self.__dict__.update(self._per_process_state())

    def _own_process(self) -> None:
        if self._pid != os.getpid():  # forked into a DataLoader worker: drop the parent's handles
            self._reset_handles()

    def _file(self, k: int):
        self._own_process()
        f = self._handles.get(k)
        if f is None:
            f = pq.ParquetFile(self.root / self.shards[k], memory_map=self.memory_map)
            self._handles[k] = f
        return f

    def __len__(self) -> int:
        return len(self.names)

    def _row_group(self, k: int, g: int, space: str = "raw") -> tuple[np.ndarray, np.ndarray | None]:
        """Row group ``g`` of shard ``k`` as one (rows, 6) float32 block in ``space`` (``raw`` or
        ``model``, normalised once per decode), with its garment names when ``check``; LRU-cached."""
        key = (k, g, space)
        hit = self._cache.get(key)
        if hit is not None:
            self._cache.move_to_end(key)
            return hit
        cols = list(VALUE_COLUMNS) + (["garment"] if self.check else [])
        t = self._file(k).read_row_group(g, columns=cols, use_threads=False)
        cols = [t.column(c).to_numpy(zero_copy_only=False) for c in COLUMNS]
        if space == "model":  # one vectorised pass per group, then garments are plain slices
            block = self.normalizer.normalize_columns(cols)
        else:
            block = np.empty((t.num_rows, 6), dtype=np.float32)
            for j, c in enumerate(cols):
                block[:, j] = c
        if not np.isfinite(block[:, :5]).all():  # never hand NaN to the model, verified or not
            raise DatasetRejected(f"{self.root / self.shards[k]}: row group {g} holds non-finite values")
        names = t.column("garment").to_numpy(zero_copy_only=False) if self.check else None
        self.decoded_groups += 1
        entry = (block, names)
        nbytes = block.nbytes
        # Evict least recently used groups until this one fits (the newest always stays).
        while self._cache and self._cache_nbytes + nbytes > self.rowgroup_cache_bytes:
            _, (old, _) = self._cache.popitem(last=False)
            self._cache_nbytes -= old.nbytes
        self._cache[key] = entry
        self._cache_nbytes += nbytes
        return entry

    @property
    def storage_key(self) -> np.ndarray:
        """(G,) int64 position of each garment in storage order (shard, then row offset); the
        locality key of the sampler's block shuffle."""
        return self.shard_ids * (1 << 40) + self.offsets

    def read(self, i: int) -> np.ndarray:
        """Raw particles of garment ``i``: (n, 6) float32 — u, v, x, y, z (cm), boundary (0/1)."""
        if self.cache_path is not None:
            self._own_process()
            if self._flat is None:
                self._flat = np.load(self.cache_path, mmap_mode="r")
            return np.array(self._flat[self._flat_start[i]:self._flat_start[i + 1]])
        return self._read_parquet(i)

    def read_model(self, i: int) -> np.ndarray:
        """Model-space particles of garment ``i``: (n, 6) float32 (see :class:`Normalizer`).

        Straight from the shards with a row-group cache, whole decoded groups are normalised once
        and garments sliced from them; otherwise (flat cache, or no room for a group) the garment
        alone is normalised. Both give the same bits.
        """
        if self.cache_path is None and self.rowgroup_cache_bytes:
            return self._read_parquet(i, "model")
        return self.normalizer.normalize(self.read(i))

    def _read_parquet(self, i: int, space: str = "raw") -> np.ndarray:
        k, off, n = int(self.shard_ids[i]), int(self.offsets[i]), int(self.lengths[i])
        starts = self._rg_starts[k]
        out = np.empty((n, 6), dtype=np.float32)
        pos = 0
        for g in groups_of_rows(starts, off, n):  # usually one group; a garment may straddle a group boundary
            a = max(off, starts[g]) - starts[g]
            b = min(off + n, starts[g + 1]) - starts[g]
            block, names = self._row_group(k, g, space)
            out[pos:pos + b - a] = block[a:b]
            if self.check and not (names[a:b] == self.names[i]).all():
                raise GarmentError("schema_violation", f"rows {off}..{off + n} are not all garment {self.names[i]}",
                                   file=str(self.root / self.shards[k]), field="row_offset")
            pos += b - a
        return out

    def __getitem__(self, key):
        if isinstance(key, tuple):
            # A Key may index a repeated epoch (TrainConfig.repeat): index j reads garment j mod G
            # and draws the noise of j, so every repetition has its own noise and time.
            key = Key(*key)
            i = key.index % len(self)
        else:
            i = int(key)
        x = self.read_model(i) if self.normalize_output else self.read(i)
        item = {"particles": torch.from_numpy(x), "caption": self.captions[i], "index": i}
        if self.images is not None:  # the condition pictures, rendered from the garment's own particles
            raw = self.normalizer.denormalize(x) if self.normalize_output else x
            item["image"] = torch.from_numpy(self.images.render(raw))
            item["keep_image"] = True
        if self.noise is not None and isinstance(key, Key):
            x0, t, keep = self.noise.draw(key.epoch, key.index, len(x), x1=x)
            item.update(x0=torch.from_numpy(x0), t=t, keep=keep,
                        caption=self.noise.caption(key.epoch, key.index, item["caption"]))
            if self.images is not None:
                item["keep_image"] = self.noise.keep_image(key.epoch, key.index)
        return item
