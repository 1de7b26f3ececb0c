"""Sampling a trained GPF run: :func:`sample` and :func:`interpolate`, both configured by one
:class:`~gp_data.train.config.SampleConfig`.

Samples integrate the flow ODE from noise with Euler steps (by default the official sampler's 250
steps and time shift, :func:`gp_data.train.flow.guided_velocity` for classifier-free guidance), are un-normalised with the statistics stored in the checkpoint
(boundary thresholded at 0.5 back to bool), and are written as Parquet in the shard schema
(``garment``, ``panel`` = -1 (no panel assignment), ``u, v, x, y, z`` float32 cm, ``boundary`` bool) plus
one binary PLY per sample (xyz, with u, v and boundary as vertex properties; boundary red).

Interpolation (the paper's garment interpolation)
-------------------------------------------------
Two noises z_a (N_a, 6), z_b (N_b, 6) are first integrated separately; particle i of a and j of b are
matched by a linear assignment on the cost Σ_k |A_k[i] − B_k[j]| summed over several ODE states
(``assign_fractions`` of the way from noise to data, the final samples included), because the
particles are unordered and only the flow tells which noise particles end up alike.

* N_a · N_b <= ``dense_limit`` (default 4096², i.e. up to ~4k particles a side): the cost is built in
  row chunks with ``scipy.spatial.distance.cdist`` (no (N_a, N_b, 6) temporary) and solved exactly
  with ``scipy.optimize.linear_sum_assignment`` (O(N³): ~1 s at 2k, tens of seconds at 4k).
* larger: the cost is kept sparse — candidate pairs are the k nearest neighbours in the concatenated
  trajectory space (cKDTree, both directions), weighted by the exact summed cost — and solved with
  ``scipy.sparse.csgraph.min_weight_full_bipartite_matching`` (k doubles until a full matching exists).

Matched pairs are SLERPed (one great-circle interpolation of the whole flattened noise, which keeps
its norm, as i.i.d. Gaussian noise requires). When N_a ≠ N_b the unmatched particles of the larger
garment are paired with their nearest particle of the smaller one and dropped progressively (in a
seeded random order, so no region empties first) as the point count is interpolated linearly,
N_s = round((1 − s) N_a + s N_b). Frame 0 is exactly sample a and the last frame sample b (up to the
order of particles, to which the model is equivariant).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import torch
from scipy.optimize import linear_sum_assignment
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import min_weight_full_bipartite_matching
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from gp_data.dataset.format import arrow_schema, particle_table
from gp_data.dataset.io import atomic_write, write_bytes
from gp_data.dataset.reader import read_particles
from gp_data.errors import ConfigError
from gp_data.progress import bar
from gp_data.train.checkpoint import load_checkpoint
from gp_data.train.config import SampleConfig, TrainConfig
from gp_data.train.data import Normalizer
from gp_data.train.flow import euler_sample, restore_model, use_autocast
from gp_data.train.image import get_image_encoder, model_image
from gp_data.train.models import build_model
from gp_data.train.text import condition as text_condition
from gp_data.train.text import get_encoder
from gp_data.train.views import ImageFrame, read_image, write_png


# ----------------------------------------------------------------------------- run loading
@dataclass
class Run:
    """A trained model ready to sample: config, normaliser, text encoder, and for an image-conditioned
    run the frame its pictures are rendered in and its frozen vision encoder (None for ``cnn``)."""

    model: torch.nn.Module
    config: TrainConfig
    normalizer: Normalizer
    encoder: object
    step: int
    device: torch.device
    image_frame: ImageFrame | None = None
    image_encoder: object = None

    @property
    def autocast(self) -> bool:
        return use_autocast(self.device, self.config.mixed_precision)


def checkpoint_path(run_dir: Path, checkpoint: str | None) -> Path:
    if checkpoint is None:
        return run_dir / "checkpoints" / "last.pt"
    p = Path(checkpoint)
    return p if p.is_absolute() or p.exists() else run_dir / "checkpoints" / checkpoint


def load_run(run_dir: str | Path, checkpoint: str | None = None, use_ema: bool = True, device: str = "cpu") -> Run:
    """The model of a run folder (EMA weights by default), in eval mode on ``device``."""
    run_dir = Path(run_dir)
    ck = load_checkpoint(checkpoint_path(run_dir, checkpoint))
    cfg = TrainConfig.from_dict(ck["config"])
    kind = str(ck.get("image_kind", "none"))
    model = build_model(cfg, text_dim=int(ck["text_dim"]), image_kind=kind, image_dim=int(ck.get("image_dim", 0)))
    dev = restore_model(model, ck, use_ema, device)
    encoder = get_encoder(cfg.text_encoder, cfg)
    frame = ImageFrame.from_dict(ck["image_frame"]) if ck.get("image_frame") else None
    return Run(model, cfg, Normalizer.from_dict(ck["normalizer"]), encoder, int(ck["step"]), dev, frame,
               get_image_encoder(cfg) if kind == "vision" else None)


def condition_pictures(run: Run, image) -> np.ndarray | None:
    """The image condition (V, R, R) float32 of ``run`` from ``image``: None; an array of that shape;
    one particle file or data set (its first garment, or ``path::garment``) rendered in the run's
    frame; or one picture file per view of the run (:func:`gp_data.train.views.read_image`)."""
    if image is None:
        return None
    frame = run.image_frame
    if frame is None:
        raise ConfigError("this run was trained without an image condition (image_encoder 'none')")
    if isinstance(image, np.ndarray):
        if image.shape != (len(frame.views), frame.resolution, frame.resolution):
            raise ConfigError(f"image condition must be {(len(frame.views), frame.resolution, frame.resolution)}, "
                              f"got {image.shape}")
        return image.astype(np.float32)
    files = [str(f) for f in ([image] if isinstance(image, (str, Path)) else image)]
    if len(files) == 1 and Path(files[0].split("::")[0]).suffix.lower() != ".png":
        src, _, garment = files[0].partition("::")
        p = read_particles(src, garment or None)
        return frame.render(np.column_stack([p.uv, p.xyz, p.boundary]))
    if len(files) != len(frame.views):
        raise ConfigError(f"the run's image condition has {len(frame.views)} views {list(frame.views)}: give one "
                          f"picture per view, or one particle file to render, not {len(files)}")
    return np.stack([read_image(f, frame, k) for k, f in enumerate(files)])


def as_run(run, config: SampleConfig | None = None) -> Run:
    """``run`` if it is a loaded :class:`Run`, else the run folder loaded with ``config``'s checkpoint settings."""
    if isinstance(run, Run):
        return run
    c = config or SampleConfig()
    return load_run(run, c.checkpoint, c.use_ema, c.device)


def condition(run: Run, captions: list[str | None]) -> tuple:
    """((tokens, mask, keep), uncond) for a batch; a None caption is unconditional.

    ``uncond`` is the unconditional pass of classifier-free guidance: None for a model with a learned
    null token (keep = False selects it), else the empty caption's tokens (the paper's CLIP scheme).
    """
    B = len(captions)
    ctx = text_condition(run.encoder, run.config.null_mode, captions, torch.ones(B, dtype=torch.bool), run.device)
    uncond = None
    if ctx[0] is not None and run.config.null_mode == "empty":
        uncond = run.encoder.encode([""] * B, run.device)
    return ctx, uncond


def integrate(run: Run, x0: torch.Tensor, mask: torch.Tensor, captions, config: SampleConfig, record=(),
              on_step=None, pictures: np.ndarray | None = None):
    """Euler-integrate noise ``x0`` (B, L, 6) to model-space samples with ``config``'s steps, shift and
    guidance; ``pictures`` (V, R, R) is the image condition of every row (None: no image)."""
    (tokens, tmask, keep), uncond = condition(run, captions)
    image = None
    if pictures is not None:
        B = x0.shape[0]
        batch = torch.from_numpy(pictures)[None].expand(B, *pictures.shape)
        image = model_image(run.image_encoder, batch, torch.ones(B, dtype=torch.bool), run.device)
    return euler_sample(run.model, x0, mask, tokens, tmask, steps=config.steps, shift=config.shift,
                        cfg_scale=config.cfg_scale, record=record, autocast=run.autocast, keep=keep, uncond=uncond,
                        on_step=on_step, image=image)


# ----------------------------------------------------------------------------- writers
OUTPUT_SUFFIXES = (".parquet", ".ply", ".json", ".png")  # what sample / interpolate / edit write into a folder


def prepare_out_dir(out: Path, overwrite: bool) -> None:
    """Make ``out`` ready for a sample / edit output: missing or empty, or emptied with ``overwrite``.

    A non-empty folder is refused (stale ``sample_00003.ply`` files beside a new one-sample
    ``sample.parquet`` would mislead); ``overwrite`` removes the earlier outputs (top-level
    .parquet / .ply / .json files) and refuses a folder that holds anything else.
    """
    out = Path(out)
    if not out.exists():
        return
    if not out.is_dir():
        raise ConfigError(f"output path {out} exists and is not a folder")
    entries = sorted(out.iterdir())
    if not entries:
        return
    if not overwrite:
        raise ConfigError(f"output folder {out} is not empty ({', '.join(p.name for p in entries[:3])}"
                          f"{', ...' if len(entries) > 3 else ''}); pass overwrite=True (--overwrite) to replace "
                          "its outputs, or choose another folder")
    foreign = [p.name for p in entries if not (p.is_file() and p.suffix in OUTPUT_SUFFIXES)]
    if foreign:
        raise ConfigError(f"refusing to overwrite {out}: it holds files that are not sample / edit outputs: "
                          f"{', '.join(foreign[:5])}")
    for p in entries:
        p.unlink()


def _write_parquet(path: Path, names: list[str], particles: list[np.ndarray]) -> Path:
    """Samples in the particle schema (panel -1: unknown), one row group per sample."""
    schema = arrow_schema("particles")
    with atomic_write(path) as tmp, pq.ParquetWriter(tmp, schema, compression="zstd") as w:
        for name, p in zip(names, particles):
            w.write_table(particle_table(name, np.full(len(p), -1, np.int16), p[:, 0:2], p[:, 2:5], p[:, 5] >= 0.5))
    return path


def write_ply(path: Path, particles: np.ndarray) -> Path:
    """Binary little-endian PLY of one sample: x, y, z (cm) float, u, v (cm) float, boundary uchar, RGB."""
    p = np.asarray(particles)
    n = len(p)
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("u", "<f4"), ("v", "<f4"), ("boundary", "u1"),
                   ("red", "u1"), ("green", "u1"), ("blue", "u1")])
    rec = np.empty(n, dtype=dt)
    for j, c in enumerate(("u", "v", "x", "y", "z")):
        rec[c] = p[:, j]
    b = p[:, 5] >= 0.5
    rec["boundary"] = b
    rec["red"] = np.where(b, 220, 160)
    rec["green"] = np.where(b, 30, 160)
    rec["blue"] = np.where(b, 30, 160)
    header = ("ply\nformat binary_little_endian 1.0\ncomment gp_data GPF sample (cm, Y up)\n"
              f"element vertex {n}\n" + "".join(
                  f"property {'float' if dt[c].kind == 'f' else 'uchar'} {c}\n" for c in dt.names) + "end_header\n")
    write_bytes(path, header.encode("ascii") + rec.tobytes())
    return path


def write_samples(out: Path, name: str, names: list[str], parts: list[np.ndarray]) -> dict:
    """``out/{name}.parquet`` (particle schema, one row group per sample) and one PLY per sample."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pq_path = _write_parquet(out / f"{name}.parquet", names, parts)
    plys = [str(write_ply(out / f"{n}.ply", p)) for n, p in zip(names, parts)]
    return {"parquet": str(pq_path), "ply": plys}


def split_sample(p: np.ndarray) -> dict:
    """The result dict of samples (..., N, 6) cm: ``particles``, ``uv``, ``xyz``, ``boundary``."""
    return {"particles": p, "uv": p[..., 0:2], "xyz": p[..., 2:5], "boundary": p[..., 5] >= 0.5}


# ----------------------------------------------------------------------------- sample
def sample(run_dir: str | Path, n_points: int, config: SampleConfig | None = None, *,
           out_dir: str | Path | None = None, write: bool = True, name: str = "sample",
           run: Run | None = None, overwrite: bool = False, progress: bool = False, **settings) -> dict:
    """Generate ``config.n_samples`` garments of ``n_points`` particles each.

    Parameters
    ----------
    config : steps, shift, guidance, caption (one for all samples, a list of one per sample, or
        None = unconditional), seed, sample count, checkpoint (:class:`~gp_data.train.config.SampleConfig`)
    out_dir : where to write ``{name}.parquet`` and ``{name}_{k:05d}.ply`` (default ``run_dir/samples``)
    run : an already loaded :class:`Run` (skips reading the checkpoint)
    overwrite : replace earlier outputs in a non-empty ``out_dir`` (otherwise refused,
        :func:`prepare_out_dir`)
    progress : a bar over the Euler steps (stderr)
    settings : SampleConfig fields overriding ``config`` (``sample(run, 512, steps=50, seed=3)``)

    Returns
    -------
    dict: ``particles`` (S, N, 6) float32 (cm, boundary 0/1), ``uv`` (S, N, 2), ``xyz`` (S, N, 3),
    ``boundary`` (S, N) bool, and when written ``parquet`` / ``ply`` paths.
    """
    cfg = (config or SampleConfig()).replace(**settings)
    run_dir = Path(run_dir)
    if n_points < 1:
        raise ConfigError("n_points must be >= 1")
    run = run or as_run(run_dir, cfg)
    if n_points > run.config.max_points:
        raise ConfigError(f"n_points {n_points} exceeds the model's max_points {run.config.max_points}")
    captions = cfg.caption if isinstance(cfg.caption, list) else [cfg.caption] * cfg.n_samples
    if len(captions) != cfg.n_samples:
        raise ConfigError(f"{len(captions)} captions for {cfg.n_samples} samples")
    if write:
        prepare_out_dir(Path(out_dir) if out_dir is not None else run_dir / "samples", overwrite)
    g = torch.Generator().manual_seed(int(cfg.seed))
    x0 = torch.randn(cfg.n_samples, n_points, 6, generator=g).to(run.device)
    mask = torch.ones(cfg.n_samples, n_points, dtype=torch.bool, device=run.device)
    pictures = condition_pictures(run, cfg.image)
    with bar(total=cfg.steps, desc="sample", unit="step", enabled=progress) as b:
        x1, _ = integrate(run, x0, mask, captions, cfg, on_step=b.update, pictures=pictures)
    p = run.normalizer.denormalize(x1.float().cpu().numpy())
    out = split_sample(p)
    if write:
        folder = Path(out_dir) if out_dir is not None else run_dir / "samples"
        names = [f"{name}_{k:05d}" for k in range(cfg.n_samples)]
        out.update(write_samples(folder, name, names, list(p)))
        if pictures is not None:  # what the model was shown, in its frame (reusable as --image)
            f = run.image_frame
            out["condition"] = [str(write_png(folder / f"condition_{k}.png", pictures[k], f.bounds[k], f.views[k]))
                                for k in range(len(f.views))]
    return out


# ----------------------------------------------------------------------------- interpolation
def _pair_cost(A: list[np.ndarray], B: list[np.ndarray], rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Σ_k |A_k[rows] − B_k[cols]| for index pairs (vectorised)."""
    return sum(np.linalg.norm(a[rows] - b[cols], axis=1) for a, b in zip(A, B))


def assign_particles(A: list[np.ndarray], B: list[np.ndarray], dense_limit: int = 4096 * 4096,
                     k: int = 16) -> tuple[np.ndarray, np.ndarray, float]:
    """Minimum-cost matching of particles of a and b over trajectory states.

    A, B : lists of K states, (N_a, C) and (N_b, C). Returns matched index arrays (rows into a,
    cols into b; min(N_a, N_b) pairs) and the mean matched cost.
    """
    na, nb = len(A[0]), len(B[0])
    if na * nb <= dense_limit:
        cost = np.zeros((na, nb), dtype=np.float64)
        for s in range(0, na, 512):  # row chunks keep cdist's temporaries small
            for a, b in zip(A, B):
                cost[s:s + 512] += cdist(a[s:s + 512], b)
        r, c = linear_sum_assignment(cost)
        return r, c, float(cost[r, c].mean())
    fa, fb = np.concatenate(A, axis=1), np.concatenate(B, axis=1)
    ta, tb = cKDTree(fa), cKDTree(fb)
    while True:
        kk = min(k, nb)
        _, jb = tb.query(fa, k=kk)
        kk2 = min(k, na)
        _, ia = ta.query(fb, k=kk2)
        rows = np.concatenate([np.repeat(np.arange(na), kk), ia.reshape(-1)])
        cols = np.concatenate([jb.reshape(-1), np.repeat(np.arange(nb), kk2)])
        w = _pair_cost(A, B, rows, cols) + 1e-9  # explicit zeros would read as missing edges
        g = csr_matrix((w, (rows, cols)), shape=(na, nb))
        g.sum_duplicates()
        try:
            r, c = min_weight_full_bipartite_matching(g)
            break
        except ValueError:
            if k >= max(na, nb):
                raise
            k *= 2
    return r, c, float(_pair_cost(A, B, r, c).mean())


def slerp(za: np.ndarray, zb: np.ndarray, s: float) -> np.ndarray:
    """Great-circle interpolation of two same-shape arrays viewed as flat vectors (lerp when parallel)."""
    a, b = za.reshape(-1).astype(np.float64), zb.reshape(-1).astype(np.float64)
    cos = float(a @ b / max(np.linalg.norm(a) * np.linalg.norm(b), 1e-300))
    theta = np.arccos(np.clip(cos, -1.0, 1.0))
    if np.sin(theta) < 1e-6:
        out = (1 - s) * a + s * b
    else:
        out = (np.sin((1 - s) * theta) * a + np.sin(s * theta) * b) / np.sin(theta)
    return out.reshape(za.shape).astype(np.float32)


def interpolate(run_dir: str | Path, n_points: tuple[int, int], config: SampleConfig | None = None,
                n_frames: int = 5, seeds: tuple[int, int] = (0, 1),
                assign_fractions: tuple[float, ...] = (0.25, 0.5, 0.75, 1.0), *, out_dir: str | Path | None = None,
                write: bool = True, name: str = "interp", dense_limit: int = 4096 * 4096,
                run: Run | None = None) -> dict:
    """Interpolate between the samples of two noises (see the module notes).

    ``config`` gives steps, shift, guidance, caption and checkpoint (its seed and n_samples are
    not used: the two noises come from ``seeds``).

    Returns
    -------
    dict: ``frames`` list of (N_s, 6) float32 (cm, boundary 0/1), ``counts`` [N_s], ``s`` (n_frames,),
    ``endpoints`` (sample a, sample b), ``assignment_cost`` (mean matched cost, model units), paths.
    """
    cfg = config or SampleConfig()
    steps, caption = cfg.steps, cfg.caption
    run_dir = Path(run_dir)
    na, nb = int(n_points[0]), int(n_points[1])
    if n_frames < 2:
        raise ConfigError("n_frames must be >= 2")
    run = run or as_run(run_dir, cfg)
    for n in (na, nb):
        if not 1 <= n <= run.config.max_points:
            raise ConfigError(f"point count {n} outside [1, max_points={run.config.max_points}]")
    za = torch.randn(1, na, 6, generator=torch.Generator().manual_seed(int(seeds[0])))
    zb = torch.randn(1, nb, 6, generator=torch.Generator().manual_seed(int(seeds[1])))
    record = tuple(sorted({max(1, min(steps, int(np.rint(f * steps)))) for f in assign_fractions}))

    def run_one(z):
        z = z.to(run.device)
        m = torch.ones(z.shape[:2], dtype=torch.bool, device=run.device)
        x1, states = integrate(run, z, m, [caption], cfg, record)
        return x1[0].float().cpu().numpy(), [s[0].float().cpu().numpy() for s in states]

    xa, sa = run_one(za)
    xb, sb = run_one(zb)
    r, c, mean_cost = assign_particles(sa, sb, dense_limit=dense_limit)
    za_np, zb_np = za[0].numpy(), zb[0].numpy()
    # Pairs: matched ones first, then the larger side's unmatched particles with their nearest partner.
    if na >= nb:
        extra = np.setdiff1d(np.arange(na), r)
        _, partner = cKDTree(np.concatenate(sb, 1)).query(np.concatenate(sa, 1)[extra], k=1)
        ia, ib = np.concatenate([r, extra]), np.concatenate([c, np.asarray(partner, np.int64).reshape(-1)])
    else:
        extra = np.setdiff1d(np.arange(nb), c)
        _, partner = cKDTree(np.concatenate(sa, 1)).query(np.concatenate(sb, 1)[extra], k=1)
        ia, ib = np.concatenate([r, np.asarray(partner, np.int64).reshape(-1)]), np.concatenate([c, extra])
    m = len(r)
    if len(extra):
        perm = np.random.default_rng(int(seeds[0]) * 1_000_003 + int(seeds[1])).permutation(len(extra))
        ia[m:], ib[m:] = ia[m:][perm], ib[m:][perm]

    s_values = np.linspace(0.0, 1.0, n_frames)
    frames, counts = [], []
    for s in s_values:  # loop over frames
        n_s = int(np.rint((1 - s) * na + s * nb))
        sel = slice(0, n_s)
        z = slerp(za_np[ia[sel]], zb_np[ib[sel]], float(s))
        z = torch.from_numpy(z)[None].to(run.device)
        mask = torch.ones(1, n_s, dtype=torch.bool, device=run.device)
        x1, _ = integrate(run, z, mask, [caption], cfg)
        frames.append(run.normalizer.denormalize(x1[0].float().cpu().numpy()))
        counts.append(n_s)
    out = {"frames": frames, "counts": counts, "s": s_values, "assignment_cost": mean_cost,
           "endpoints": (run.normalizer.denormalize(xa), run.normalizer.denormalize(xb))}
    if write:
        names = [f"{name}_{k:03d}" for k in range(n_frames)]
        out.update(write_samples(out_dir if out_dir is not None else run_dir / "samples", name, names, frames))
    return out
