"""Batches of garments for training: padding (:func:`pad_collate`) and the token-budget sampler
(:class:`TokenBudgetBatchSampler`) that forms rank-independent global batches and splits them
across DistributedDataParallel ranks (the scheme is described in :mod:`gp_data.train.data`).
"""
from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from typing import NamedTuple

import numpy as np
import torch

log = logging.getLogger(__name__)


class Key(NamedTuple):
    """A dataset key carrying the epoch, so per-garment flow noise is a pure function of (seed, epoch, index)."""

    index: int
    epoch: int


# ----------------------------------------------------------------------------- collate
def _zeros(shape: tuple[int, ...]) -> torch.Tensor:
    """A float32 zero tensor; inside a DataLoader worker it is allocated in shared memory.

    A worker's batch tensors are otherwise copied into shared memory when they are sent to the
    main process; allocating them there directly (as torch's default_collate does) saves a copy
    of every batch.
    """
    if torch.utils.data.get_worker_info() is None:
        return torch.zeros(shape, dtype=torch.float32)
    storage = torch.empty(0, dtype=torch.float32)._typed_storage()._new_shared(math.prod(shape), device="cpu")
    return torch.empty(0, dtype=torch.float32).new(storage).view(shape).zero_()


def pad_collate(items: list[dict]) -> dict:
    """Pad a list of dataset items to the longest.

    Returns
    -------
    dict with ``particles`` (B, L, 6) float32 (zeros in padding), ``mask`` (B, L) bool (True = real),
    ``lengths`` (B,) int64, ``index`` (B,) int64, ``caption`` list of str, and when the items carry
    flow noise ``x0`` (B, L, 6) float32 (zeros in padding), ``t`` (B,) float32, ``keep`` (B,) bool,
    and when the items carry pictures ``image`` (B, V, R, R) float32 and ``keep_image`` (B,) bool.
    """
    lengths = torch.tensor([len(it["particles"]) for it in items], dtype=torch.int64)
    B, L = len(items), int(lengths.max()) if items else 0
    noise = bool(items) and "x0" in items[0]
    # One (B, L, 6) buffer per field, filled by slice copies (a loop over garments, not particles;
    # measured ~2x faster than a boolean-mask scatter).
    particles = _zeros((B, L, 6))
    x0 = _zeros((B, L, 6)) if noise else None
    for k, it in enumerate(items):
        n = len(it["particles"])
        particles[k, :n] = it["particles"]
        if noise:
            x0[k, :n] = it["x0"]
    out = {
        "particles": particles,
        "mask": torch.arange(L)[None, :] < lengths[:, None],
        "lengths": lengths,
        "index": torch.tensor([it["index"] for it in items], dtype=torch.int64),
        "caption": [it["caption"] for it in items],
    }
    if items and "image" in items[0]:
        out["image"] = torch.stack([it["image"] for it in items])
        out["keep_image"] = torch.tensor([it["keep_image"] for it in items], dtype=torch.bool)
    if noise:
        out["x0"] = x0
        out["t"] = torch.tensor([it["t"] for it in items], dtype=torch.float32)
        out["keep"] = torch.tensor([it["keep"] for it in items], dtype=torch.bool)
    return out


# ----------------------------------------------------------------------------- sampler
def split_lengths(lengths: np.ndarray, max_points: int) -> tuple[np.ndarray, int]:
    """Indices of garments that fit ``max_points`` and the number that do not."""
    lengths = np.asarray(lengths)
    ok = lengths <= max_points
    return np.flatnonzero(ok), int((~ok).sum())


class TokenBudgetBatchSampler:
    """Shuffled batches of about ``budget`` padded particles, sharded over ranks.

    Parameters
    ----------
    lengths : (G,) int, particle count of each garment of the dataset
    budget : int, global budget: a global batch satisfies ``n_garments × longest <= budget``
        (a single garment longer than ``budget`` forms a batch alone only if ``<= max_points``)
    seed : int, shuffling seed (each epoch uses (seed, epoch))
    world_size, rank : the DistributedDataParallel layout
    max_points : int, optional; longer garments are skipped and counted (:attr:`n_skipped`)
    sort_window : int, windows of ``sort_window`` batches' worth of garments are sorted by length
    with_epoch : bool, yield :class:`Key` (index, epoch) items instead of ints
    shuffle_block : int
        0 shuffles the whole epoch. ``k > 0`` shuffles with locality (the block shuffle of
        streaming loaders): garments are cut, in ``storage_key`` order, into blocks of about
        ``k × budget`` particles; the blocks are visited in a random order, garments are shuffled
        and length-sorted inside their block, and batches are shuffled among the batches of their
        block. A block then touches about ``k`` consecutive row groups of 65536 rows, which a
        worker's row-group cache (:class:`GarmentDataset` ``rowgroup_cache_mb``) keeps decoded
        while it serves the block. Batches still mix ~k × budget / mean-length garments; a larger
        ``k`` mixes more and needs a larger cache.
    storage_key : (G,) int, optional
        Storage position of each garment (:attr:`GarmentDataset.storage_key`); default: index order.

    The global plan does not depend on ``world_size``: the epoch's leftover last batch is re-split
    with its predecessor into two balanced batches by a world-size-free rule. Every global batch
    must hold at least ``world_size`` garments so that each rank receives exactly one non-empty
    local batch per global batch; with ``budget >= 2 × world_size × max_points`` that always holds.
    Below that, an undersized batch is merged into a neighbour (logged; the batch may then exceed
    the budget and differ from the 1-rank plan). The sampler resumes from
    ``(epoch, position)``: position counts the batches already consumed in that epoch.
    """

    def __init__(self, lengths, budget: int, seed: int = 0, world_size: int = 1, rank: int = 0,
                 max_points: int | None = None, sort_window: int = 32, with_epoch: bool = False,
                 shuffle_block: int = 0, storage_key=None):
        self.lengths = np.asarray(lengths, dtype=np.int64)
        if shuffle_block < 0:
            raise ValueError("shuffle_block must be >= 0")
        self.shuffle_block = int(shuffle_block)
        self.storage_key = (np.arange(len(self.lengths), dtype=np.int64) if storage_key is None
                            else np.asarray(storage_key, dtype=np.int64))
        if len(self.storage_key) != len(self.lengths):
            raise ValueError("storage_key must hold one entry per garment")
        if budget < 1:
            raise ValueError("budget must be >= 1")
        if not 0 <= rank < world_size:
            raise ValueError(f"rank {rank} outside world of {world_size}")
        self.budget, self.seed = int(budget), int(seed)
        self.world_size, self.rank = int(world_size), int(rank)
        self.max_points = int(max_points) if max_points is not None else int(self.lengths.max(initial=1))
        self.sort_window = int(sort_window)
        self.with_epoch = bool(with_epoch)
        self.valid, self.n_skipped = split_lengths(self.lengths, self.max_points)
        if self.n_skipped:
            log.warning("batch sampler: skipping %d garment(s) above max_points=%d", self.n_skipped, self.max_points)
        if len(self.valid) < self.world_size:
            raise ValueError(f"{len(self.valid)} usable garments cannot feed {self.world_size} ranks")
        self.epoch, self.position = 0, 0
        self._plan_cache: tuple[int, list[np.ndarray]] | None = None

    def set_epoch(self, epoch: int, position: int = 0) -> None:
        self.epoch, self.position = int(epoch), int(position)

    def global_batches(self, epoch: int) -> list[np.ndarray]:
        """The epoch's global batches (arrays of garment indices); independent of world size and rank."""
        if self._plan_cache is not None and self._plan_cache[0] == epoch:
            return self._plan_cache[1]
        rng = np.random.default_rng([self.seed, epoch])
        if self.shuffle_block:
            order, win_id = self._block_order(rng)
        else:
            order = self.valid[rng.permutation(len(self.valid))]
            mean_len = max(float(self.lengths[order].mean()), 1.0)
            window = max(1, int(self.sort_window * max(1.0, self.budget / mean_len)))
            win_id = np.arange(len(order)) // window
        lens = self.lengths[order]
        # Sort by length inside each window (stable, so ties keep the shuffled order).
        o = np.lexsort((lens, win_id))
        order, lens, win_id = order[o], lens[o], win_id[o]
        # Greedy packing: a Python loop over garments (not particles) — ~10^5 iterations at most.
        batches: list[list[int]] = []
        cur: list[int] = []
        longest = 0
        for g, n in zip(order.tolist(), lens.tolist()):
            if cur and (len(cur) + 1) * max(longest, n) > self.budget:
                batches.append(cur)
                cur, longest = [], 0
            cur.append(g)
            longest = max(longest, n)
        if cur:
            batches.append(cur)
        # The epoch's last batch is a leftover and may be tiny (one garment). Re-split it with its
        # predecessor into two batches of balanced garment counts (sorted by length; the first
        # feasible split closest to half-half). The rule ignores the world size on purpose: the
        # global plan must be the same for every number of ranks.
        if len(batches) >= 2 and len(batches[-1]) < len(batches[-2]):
            comb = np.asarray(batches[-2] + batches[-1], dtype=np.int64)
            comb = comb[np.argsort(self.lengths[comb], kind="stable")]
            cl = self.lengths[comb]
            c = len(comb)
            for j in sorted(range(1, c), key=lambda j: (abs(2 * j - c), j)):  # j = size of the long batch
                if (c - j) * cl[c - j - 1] <= self.budget and j * cl[-1] <= self.budget:
                    if min(j, c - j) > len(batches[-1]):
                        batches[-2:] = [comb[: c - j].tolist(), comb[c - j:].tolist()]
                    break
        W = self.world_size
        # A batch still holding fewer than world_size garments (budget below ~2 · world_size ·
        # longest, or a tiny data set) is merged into its neighbour: the only case where a batch may
        # exceed the budget, and where the plan depends on the world size (logged).
        merged: list[list[int]] = []
        for b in batches:
            if merged and (len(b) < W or len(merged[-1]) < W):
                merged[-1].extend(b)
            else:
                merged.append(list(b))
        if len(merged) > 1 and len(merged[-1]) < W:
            last = merged.pop()
            merged[-1].extend(last)
        if len(merged) != len(batches):
            log.warning("epoch %d: %d batch(es) had fewer than %d garments and were merged; raise the budget "
                        "(>= 2 · world_size · max_points) to keep batches identical across world sizes",
                        epoch, len(batches) - len(merged), W)
        if self.shuffle_block:
            # Shuffle batches only among those of the same block (a batch's block is that of its
            # first garment; win_id is the block's visiting position, so blocks keep their order).
            block_of = np.empty(len(self.lengths), np.int64)
            block_of[order] = win_id
            first = block_of[np.array([b[0] for b in merged], dtype=np.int64)]
            perm = np.lexsort((rng.random(len(merged)), first))
        else:
            perm = rng.permutation(len(merged))
        plan = [np.asarray(merged[i], dtype=np.int64) for i in perm]
        self._plan_cache = (epoch, plan)
        return plan

    def _block_order(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Garments in block-shuffled order, and the visiting position of each one's block."""
        valid = self.valid[np.argsort(self.storage_key[self.valid], kind="stable")]
        ends = np.cumsum(self.lengths[valid])
        block = (ends - 1) // (self.shuffle_block * self.budget)  # consecutive in storage
        n_blocks = int(block[-1]) + 1 if len(block) else 0
        visit = np.empty(n_blocks, np.int64)
        visit[rng.permutation(n_blocks)] = np.arange(n_blocks)
        pos = visit[block]
        o = np.lexsort((rng.random(len(valid)), pos))
        return valid[o], pos[o]

    def split(self, batch: np.ndarray) -> list[np.ndarray]:
        """Split one global batch into ``world_size`` disjoint local batches (longest first, least loaded rank)."""
        lens = self.lengths[batch]
        order = np.argsort(-lens, kind="stable")
        load = np.zeros(self.world_size, np.int64)
        parts: list[list[int]] = [[] for _ in range(self.world_size)]
        for j in order.tolist():  # loop over the garments of one batch
            r = int(np.argmin(load))
            parts[r].append(int(batch[j]))
            load[r] += lens[j]
        return [np.asarray(p, dtype=np.int64) for p in parts]

    def local_batches(self, epoch: int) -> list[np.ndarray]:
        return [self.split(b)[self.rank] for b in self.global_batches(epoch)]

    def __len__(self) -> int:
        return len(self.global_batches(self.epoch))

    def __iter__(self) -> Iterator[list]:
        epoch = self.epoch
        for b in self.global_batches(epoch)[self.position:]:
            local = self.split(b)[self.rank]
            if self.with_epoch:
                yield [Key(int(i), epoch) for i in local]
            else:
                yield local.tolist()
