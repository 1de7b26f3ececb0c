"""PPF training data: (particles, pattern tensor) pairs of one built data set.

Pieces
------
:func:`pattern_tensors`     the raw pattern tensors of a data set's garments (one source, switchable)
:class:`PatternNormalizer`  tensor <-> model space, with the train split's statistics
:class:`PPFDataset`         one garment per item: a random particle subset (augmented), x1, weights, noise
:class:`PPFBatchSampler`    rank-independent global batches of garments, split across ranks
:func:`ppf_collate`         padding of the particle subsets

Model space of the pattern tensor
---------------------------------
Pose rows (row 0) and edge rows (rows 1..) mean different things per channel, so each has its own
per-channel statistics over its *valid* tokens (channel 14 set). Flag channels (validity, arc,
panel label, attachment type: whatever is 0 / 1 in the data outside :data:`CONTINUOUS`) are coded
±1 like GPF's boundary flag, so their decision threshold is 0; the other channels are
standardised, and set to 0 on invalid tokens.

Loss weights (``weights``, same shape as the tensor): the validity channel counts on every token
(the model must learn which panels and edges exist); every other channel of the row kind counts
only where the token is valid (the loss masks of the paper: what an absent edge holds is noise).

Augmentation (the issue asks what the paper implies and what we chose)
----------------------------------------------------------------------
The paper evaluates PPF on particles with Gaussian noise on (u, v) of 1-10 % and argues that PPF
must be robust to GPF's noisy samples; the official data config ships ``jitter_uv_scale: 0`` and
8196 particles per garment, i.e. it trains on clean, fixed-size subsets. We train on a fresh random
subset of ``n_context`` particles per draw, and with probability ``noise_prob`` add Gaussian noise
of std s · E, s ~ U(0, noise_max), E the larger side of the garment's (u, v) bounding box (the unit
of the benchmark's noise levels, as benchmarks/recover_noise.py), to (u, v): clean inputs stay in
the training distribution and the whole 0-10 % range of the paper's table is covered
(:func:`condition`).

All randomness of a draw is a pure function of (seed, epoch, index), as GPF's FlowNoise: the same
whatever the rank, worker or resumption.
"""
from __future__ import annotations

import logging
import math
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gp_data.dataset.reader import read_garments, read_info
from gp_data.errors import ConfigError, GarmentError
from gp_data.pattern.spec import load_pattern
from gp_data.pattern.table import read_patterns
from gp_data.pattern.tensor import E_MAX, M_MAX, VALID, D, encode_pattern
from gp_data.train.data import GarmentDataset, Key
from gp_data.train.flow import seeded_generator

log = logging.getLogger(__name__)

CONTINUOUS = (tuple(range(6)), tuple(range(6)) + (8, 9, 10))
"""Channels that are geometry by the tensor's definition, per row kind (pose: translation, Euler
angles; edge: control points, displacement, stitch tag); any other channel whose values are all
0 / 1 in the data is a flag."""


# ----------------------------------------------------------------------------- source
def spec_path(input_root: str | Path, source: str, garment: str) -> Path:
    """The ``*_specification.json`` of a built garment (``input_root`` / ``source`` folder)."""
    folder = Path(input_root) / source
    p = folder / f"{garment}_specification.json"
    if p.is_file():
        return p
    found = sorted(folder.glob("*_specification.json"))
    if not found:
        raise GarmentError("missing_file", "no *_specification.json for the garment", file=str(folder))
    return found[0]


def pattern_tensors(root: str | Path, names: list[str]) -> np.ndarray:
    """Raw pattern tensors (G, M_MAX, E_MAX + 1, D) float32 of garments ``names`` of data set ``root``.

    The one place PPF gets patterns from: the data set's hash-verified ``patterns.parquet``
    (:func:`gp_data.pattern.table.read_patterns`), or, for a data set built before patterns were
    stored, encoded from each garment's source specification (``dataset.json`` input_root +
    garments.parquet ``source``).
    """
    root = Path(root)
    manifest = read_info(root)
    if "patterns" in manifest:
        d = read_patterns(root)
        row = {g: k for k, g in enumerate(d["garment"])}
        missing = [n for n in names if n not in row]
        if missing:
            raise GarmentError("schema_violation", f"no pattern tensor for {missing[:3]}",
                               file=str(root / "patterns.parquet"), field="garment")
        return np.array(d["tensor"][[row[n] for n in names]], dtype=np.float32).reshape(-1, M_MAX, E_MAX + 1, D)
    g = read_garments(root, columns=["garment", "source"])
    source = dict(zip(g.column("garment").to_pylist(), g.column("source").to_pylist()))
    out = np.zeros((len(names), M_MAX, E_MAX + 1, D), np.float32)
    for k, n in enumerate(names):  # a loop over garments
        out[k] = encode_pattern(load_pattern(spec_path(manifest["input_root"], source[n], n))).tensor
    return out


# ----------------------------------------------------------------------------- normalisation
@dataclass(frozen=True)
class PatternNormalizer:
    """Maps raw pattern tensors to model space and back.

    mean, std : (2, D) float64, row kind (0 = pose, 1 = edge) × channel
    binary : (2, D) bool, channels coded ±1
    used : (2, D) bool, channels that carry a value for the row kind (the rest stay 0, weight 0)
    extent : (panels, rows) of the tensor the training data uses (its largest valid panel slot and
        edge row, + 1); the model works on ``tensor[:panels, :rows]``, the rest is always invalid.
        Attention cost grows with the square of the token count, so cropping 37 × 38 = 1406
        tokens to what a data set uses (11 × 12 on 4 of the test garments: 15× less time per step) is what makes CPU training
        possible; on GarmentCodeData the extent is the full tensor (the paper sized it so).
    """

    mean: np.ndarray
    std: np.ndarray
    binary: np.ndarray
    used: np.ndarray
    extent: tuple[int, int]

    @classmethod
    def from_tensors(cls, tensors: np.ndarray) -> PatternNormalizer:
        """Statistics over the valid tokens of (G, M, R, D) raw tensors (float64)."""
        D = tensors.shape[-1]
        mean, std = np.zeros((2, D)), np.ones((2, D))
        binary, used = np.zeros((2, D), bool), np.zeros((2, D), bool)
        for kind, rows in ((0, tensors[:, :, :1]), (1, tensors[:, :, 1:])):
            tok = rows.reshape(-1, D).astype(np.float64)
            tok = tok[tok[:, VALID] > 0.5]
            # A channel no valid token of this kind ever sets carries nothing: weight 0, decoded 0.
            used[kind] = (tok != 0).any(axis=0) if len(tok) else False
            used[kind, VALID] = True
            for c in range(D):
                if not used[kind, c]:
                    continue
                vals = tok[:, c] if len(tok) else np.zeros(1)
                if c not in CONTINUOUS[kind] and np.isin(vals, (0.0, 1.0)).all():
                    binary[kind, c] = True
                    continue
                mean[kind, c] = vals.mean()
                s = vals.std()
                std[kind, c] = s if s > 1e-8 and math.isfinite(s) else 1.0
        pv = np.flatnonzero((tensors[:, :, 0, VALID] > 0.5).any(axis=0))
        ev = np.flatnonzero((tensors[:, :, 1:, VALID] > 0.5).any(axis=(0, 1)))
        extent = (int(pv.max(initial=0)) + 1, int(ev.max(initial=0)) + 2)
        return cls(mean, std, binary, used, extent)

    def to_dict(self) -> dict:
        d = {k: getattr(self, k).tolist() for k in ("mean", "std", "binary", "used")}
        d["extent"] = list(self.extent)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> PatternNormalizer:
        return cls(np.asarray(d["mean"], np.float64), np.asarray(d["std"], np.float64),
                   np.asarray(d["binary"], bool), np.asarray(d["used"], bool), tuple(int(x) for x in d["extent"]))

    def crop(self, x: np.ndarray) -> np.ndarray:
        """(..., M_MAX, E_MAX + 1, D) -> (..., panels, rows, D): the part the model sees."""
        return x[..., : self.extent[0], : self.extent[1], :]

    def uncrop(self, x: np.ndarray, shape: tuple[int, int, int]) -> np.ndarray:
        """Inverse of :meth:`crop` for raw tensors: pad to ``shape`` with zeros (invalid)."""
        out = np.zeros((*x.shape[:-3], *shape), np.float32)
        out[..., : x.shape[-3], : x.shape[-2], :] = x
        return out

    def _per_row(self, a: np.ndarray, R: int) -> np.ndarray:
        """(2, D) -> (R, D): row 0 takes the pose entry, rows 1.. the edge entry."""
        return np.concatenate([a[:1], np.repeat(a[1:], R - 1, axis=0)])

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """(..., M, R, D) raw -> (..., M, R, D) float32 model space."""
        x = np.asarray(x, np.float64)
        R = x.shape[-2]
        mean, std = self._per_row(self.mean, R), self._per_row(self.std, R)
        binary, used = self._per_row(self.binary, R), self._per_row(self.used, R)
        valid = x[..., VALID:VALID + 1] > 0.5
        y = np.where(valid, (x - mean) / std, 0.0)
        y = np.where(binary, np.where(x > 0.5, 1.0, -1.0), y)
        return np.where(used, y, 0.0).astype(np.float32)

    def denormalize(self, y: np.ndarray) -> np.ndarray:
        """(..., M, R, D) model space -> raw float32; flags thresholded at 0 to exact 0 / 1."""
        y = np.asarray(y, np.float64)
        R = y.shape[-2]
        mean, std = self._per_row(self.mean, R), self._per_row(self.std, R)
        binary, used = self._per_row(self.binary, R), self._per_row(self.used, R)
        x = np.where(binary, (y >= 0).astype(np.float64), y * std + mean)
        return np.where(used, x, 0.0).astype(np.float32)

    def weights(self, x: np.ndarray) -> np.ndarray:
        """(..., M, R, D) raw -> (..., M, R, D) float32 loss weights (see the module docstring)."""
        x = np.asarray(x)
        used = self._per_row(self.used, x.shape[-2])
        valid = x[..., VALID:VALID + 1] > 0.5
        w = (valid & used).astype(np.float32)
        w[..., VALID] = 1.0
        return w


# ----------------------------------------------------------------------------- dataset
class PPFDataset(torch.utils.data.Dataset):
    """(particles, pattern) pairs of one split of a built data set.

    Parameters
    ----------
    root : data-set folder; split : ``train``, ``val`` or ``all``
    config : :class:`~gp_data.train.ppf.PPFConfig` (n_context, noise_max, noise_prob, use_boundary,
        seed, t_mean, t_std)
    normalizer : :class:`PatternNormalizer`; default: from the train split's tensors

    Items for a :class:`~gp_data.train.data.Key` ``(index, epoch)`` (garment ``index mod G``) are dicts:
    ``particles`` (n, 6) float32 model-space subset, ``x1`` (M, R, D) model-space pattern,
    ``weights`` (M, R, D), ``x0`` (M, R, D) noise, ``t`` float, ``index`` int.
    """

    def __init__(self, root: str | Path, config, split: str = "train", normalizer: PatternNormalizer | None = None):
        self.root = Path(root)
        self.config = config
        self.particles = GarmentDataset(self.root, split=split, normalize=True)
        self.fingerprint = self.particles.fingerprint
        self.names = self.particles.names
        if not self.names:
            raise ConfigError(f"split {split!r} of {self.root} has no usable garments")
        raw = pattern_tensors(self.root, self.names)
        if normalizer is None:
            train = raw if split == "train" else pattern_tensors(self.root, GarmentDataset(self.root, "train").names)
            normalizer = PatternNormalizer.from_tensors(train if len(train) else raw)
        self.normalizer = normalizer
        self.raw = raw
        self.x1 = normalizer.normalize(normalizer.crop(raw))
        self.w = normalizer.weights(normalizer.crop(raw))

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.x1.shape[1:])

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, key):
        key = Key(*key)
        i = key.index % len(self)
        g = seeded_generator(np.random.SeedSequence([self.config.seed, key.epoch, key.index]).generate_state(2, np.uint32))
        x0 = torch.randn(self.shape, generator=g, dtype=torch.float32)
        t = float(torch.sigmoid(self.config.t_mean + self.config.t_std * torch.randn(1, generator=g, dtype=torch.float64)))
        p = condition(self.particles.read(i), self.config, self.particles.normalizer, g)
        return {"particles": torch.from_numpy(p), "x1": torch.from_numpy(self.x1[i]), "weights": torch.from_numpy(self.w[i]),
                "x0": x0, "t": t, "index": i}


def condition(raw: np.ndarray, config, normalizer, g: torch.Generator, noise: float | None = None) -> np.ndarray:
    """A garment's raw particles (n, 6) -> the (k, 6) float32 model-space particles PPF is conditioned on.

    A random subset of ``config.n_context`` particles (all when fewer), Gaussian noise on (u, v) of
    standard deviation ``noise × E``, E the larger side of the garment's (u, v) bounding box (the
    benchmark's and the paper's noise levels), then GPF's normalisation (``normalizer``); the
    boundary channel is zeroed when ``config.use_boundary`` is False. ``noise`` None draws it as in
    training: with probability ``noise_prob``, U(0, noise_max), else 0. ``g`` drives every draw.
    """
    p = np.asarray(raw, dtype=np.float32)
    extent = float(np.ptp(p[:, :2], axis=0).max()) if len(p) else 0.0
    if len(p) > config.n_context:
        p = p[np.sort(torch.randperm(len(p), generator=g)[: config.n_context].numpy())]
    p = np.array(p)
    if noise is None:
        u = torch.rand(2, generator=g, dtype=torch.float64)
        noise = float(u[1]) * config.noise_max if float(u[0]) < config.noise_prob else 0.0
    if noise > 0:
        p[:, :2] += np.float32(noise * extent) * torch.randn((len(p), 2), generator=g, dtype=torch.float32).numpy()
    q = normalizer.normalize(p)
    if not config.use_boundary:
        q[:, 5] = 0.0
    return q


def ppf_collate(items: list[dict]) -> dict:
    """Stack fixed-size fields, pad ``particles`` to the longest subset (``particle_mask`` True = real)."""
    n = torch.tensor([len(it["particles"]) for it in items])
    P = torch.zeros(len(items), int(n.max()), items[0]["particles"].shape[-1])
    for k, it in enumerate(items):  # a loop over garments
        P[k, : n[k]] = it["particles"]
    return {"particles": P, "particle_mask": torch.arange(P.shape[1])[None] < n[:, None],
            "x1": torch.stack([it["x1"] for it in items]), "weights": torch.stack([it["weights"] for it in items]),
            "x0": torch.stack([it["x0"] for it in items]),
            "t": torch.tensor([it["t"] for it in items], dtype=torch.float32),
            "index": torch.tensor([it["index"] for it in items])}


# ----------------------------------------------------------------------------- sampler
class PPFBatchSampler:
    """Global batches of ``batch_size`` garment draws from (seed, epoch) alone, split over ranks.

    Every epoch is a seeded permutation of ``n`` draws (``repeat`` × garments) cut into batches; rank
    ``r`` of ``world_size`` takes ``batch[r::world_size]``, so the union over ranks is the 1-rank
    batch. A last batch smaller than ``world_size`` is dropped (some rank would get nothing).
    Yields lists of ``(index, epoch)`` keys from ``position`` on (exact resume).
    """

    def __init__(self, n: int, batch_size: int, seed: int = 0, world_size: int = 1, rank: int = 0):
        if batch_size < world_size:
            raise ConfigError(f"batch_size {batch_size} < {world_size} processes")
        self.n, self.batch_size, self.seed, self.world_size, self.rank = n, batch_size, seed, world_size, rank
        self.epoch, self.position = 0, 0

    def set_epoch(self, epoch: int, position: int = 0) -> None:
        self.epoch, self.position = int(epoch), int(position)

    def global_batches(self, epoch: int) -> list[np.ndarray]:
        perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
        out = [perm[i:i + self.batch_size] for i in range(0, self.n, self.batch_size)]
        return [b for b in out if len(b) >= self.world_size]

    def __len__(self) -> int:
        return len(self.global_batches(self.epoch)) - self.position

    def __iter__(self) -> Iterator[list]:
        for b in self.global_batches(self.epoch)[self.position:]:
            yield [(int(j), self.epoch) for j in b[self.rank::self.world_size]]

