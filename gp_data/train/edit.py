"""Objective-guided editing with a trained GPF (the seed paper's Algorithm 1, diffusion posterior sampling).

Algorithm (flow convention X_t = t·X_1 + (1 − t)·X_0, noise X_0 at t = 0, data at t = 1)::

    X ~ N(0, I)
    for each step t -> t + Δt of the time grid (T steps, flow.time_grid):
        v = v_θ(X, t; c)
        X̂_0 = X − t·v,  X̂_1 = X + (1 − t)·v                  # posterior estimates
        if t <= stop_t:
            repeat opt_n times:  X̂_1 <- X̂_1 − η ∇ L(A(X̂_1), Y)  # guidance on the data estimate
            X̂_0 <- sqrt(t + Δt)·X̂_0 + sqrt(1 − t − Δt)·ε,  ε ~ N(0, I)   # re-noise
        X <- (t + Δt)·X̂_1 + (1 − t − Δt)·X̂_0

Outside the guided window the last line is exactly the Euler step X + Δt·v, which is computed as
such, so ``stop_t < 0`` reproduces :func:`gp_data.train.sample.sample` bit for bit (same seed, same
initial noise); the re-noising ε comes from a second generator seeded from ``seed``.

Units and the gradient step
---------------------------
``L`` is evaluated in cm on un-normalised particles (the data-set mean/std stored in the run), as a
per-point *sum* (the paper's one-sided Chamfer is a sum; a sum keeps the pull on one particle
independent of the particle count). The model's own space standardises each column separately,
which would distort distances (u spans the front and back layouts: std 157 cm against 23 cm for v
on tests/data/sim), so the step is taken isotropically in units of the data set's characteristic
length ``s`` of the projected columns (:meth:`~gp_data.train.objectives.Projection.scale`): with
``z = x_cm / s`` the update is ``z <- z − η ∇_z (L / s^p)``, i.e. ``x_cm <- x_cm − η s^{2−p} ∇L``
(p = 1 for EMD, 2 for the squared Chamfer losses), mapped back to model space per column. With this
the paper's learning rates apply (EMD η ∈ [0.02, 0.1], opt_n 1–4; Chamfer η ∈ [0.01, 0.02],
opt_n ≈ 10): an EMD step moves a particle by about η·s, a Chamfer step shrinks its offset to its
target by a factor 1 − 2η.

Tasks (:data:`TASKS`)
---------------------
``pointcloud``  EMD between π_I(X) (x, y, z) and an observed 3D point cloud (resampled to N points)
``complete``    one-sided Chamfer: every observed 3D point to its nearest sample point (partial input)
``pattern``     the same on π_D (u, v): a coarse or partial sewing pattern (``loss="emd"`` for a full one)
``silhouette``  EMD in 2D between P·π_I(X) and N points sampled from a silhouette mask seen by view P

Observation files (:func:`load_observation`)
--------------------------------------------
* PLY point cloud (ASCII or binary; vertex properties x, y, z and for ``pattern`` u, v; faces ignored)
* Parquet in the particle schema (columns u v x y z boundary, optional ``garment``: one garment is
  used, ``garment=`` or the first in the file)
* PNG silhouette mask (``silhouette``): foreground = alpha >= 128 when the image has a varying alpha
  channel, else luminance >= 128 (white garment on black). Pixels map to the view plane through
  ``bounds = (left, right, bottom, top)`` in cm — the outer edges of the image — taken from the
  ``bounds`` argument or the PNG text chunk ``gp_data:bounds`` ("left right bottom top"), which
  :func:`write_silhouette` writes together with ``gp_data:view``. A 3D file (PLY / Parquet) is also
  accepted for ``silhouette``: its x, y, z are projected with the view.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from gp_data.dataset.format import VALUE_COLUMNS
from gp_data.dataset.io import atomic_write, write_bytes, write_text
from gp_data.dataset.reader import read_table, select_garment
from gp_data.errors import ConfigError, GarmentError
from gp_data.stages.meshio import read_ply_vertices
from gp_data.train.flow import time_grid
from gp_data.train.objectives import Objective, Projection, view_matrix


# ----------------------------------------------------------------------------- tasks
@dataclass(frozen=True)
class Task:
    """One editing task: the projection A, the default loss L and the observation's columns."""

    name: str
    projection: str  # "image" (π_I), "pattern" (π_D) or "view" (P ∘ π_I)
    loss: str
    columns: tuple[str, ...]


TASKS = {
    "pointcloud": Task("pointcloud", "image", "emd", ("x", "y", "z")),
    "complete": Task("complete", "image", "one_sided_chamfer", ("x", "y", "z")),
    "pattern": Task("pattern", "pattern", "one_sided_chamfer", ("u", "v")),
    "silhouette": Task("silhouette", "view", "emd", ("x", "y", "z")),
}

LOSS_DEFAULTS = {
    # the paper's supplementary "Objective Guided Editing Hyperparameters"
    "emd": {"lr": 0.05, "opt_n": 2},
    "chamfer": {"lr": 0.015, "opt_n": 10},
    "one_sided_chamfer": {"lr": 0.015, "opt_n": 10},
}
DEFAULT_STEPS = 250
DEFAULT_STOP_T = 0.8


def get_task(task: str) -> Task:
    if task not in TASKS:
        raise ConfigError(f"unknown editing task {task!r}; choose one of {sorted(TASKS)}")
    return TASKS[task]


def make_objective(task: str, observation: np.ndarray, view="front", loss: str | None = None,
                   method: str = "auto", seed: int = 0, sinkhorn: dict | None = None) -> Objective:
    """The :class:`~gp_data.train.objectives.Objective` of a task.

    observation : (m, 3) cm for ``pointcloud`` / ``complete``, (m, 2) for ``pattern`` (u, v) and
        ``silhouette`` (view-plane points, e.g. from :func:`read_silhouette`)
    view : the silhouette's view (see :func:`~gp_data.train.objectives.view_matrix`)
    loss : override the task's loss (``emd``, ``chamfer``, ``one_sided_chamfer``)
    """
    t = get_task(task)
    proj = {"image": Projection.image, "pattern": Projection.pattern}.get(t.projection)
    projection = proj() if proj else Projection.view(view)
    return Objective(loss or t.loss, observation, projection, method=method, seed=seed, sinkhorn=sinkhorn or {})


# ----------------------------------------------------------------------------- files: PNG
def _pixel_size(bounds, shape):
    left, right, bottom, top = bounds
    h, w = shape
    return (right - left) / w, (top - bottom) / h


def _parse_bounds(text, path) -> tuple[float, float, float, float]:
    try:
        b = tuple(float(x) for x in str(text).replace(",", " ").split())
    except ValueError:
        b = ()
    if len(b) != 4 or not all(math.isfinite(x) for x in b) or not (b[0] < b[1] and b[2] < b[3]):
        raise GarmentError("schema_violation", f"bounds must be 'left right bottom top' (cm) with left < right, "
                           f"bottom < top; got {text!r}", file=str(path), field="gp_data:bounds")
    return b


def read_silhouette(path: str | Path, n_points: int, bounds=None, seed: int = 0) -> tuple[np.ndarray, dict]:
    """Points sampled uniformly from a silhouette mask PNG, in view-plane cm.

    Parameters
    ----------
    path : PNG (see the module notes for the foreground rule)
    n_points : number of points: foreground pixels drawn without replacement when there are
        enough (all of them plus repeats otherwise), each jittered uniformly inside its pixel
    bounds : (left, right, bottom, top) cm of the image's outer edges; default: the PNG text
        chunk ``gp_data:bounds``
    seed : jitter / selection seed

    Returns
    -------
    points : (n_points, 2) float64 cm (image right, image up)
    info : ``bounds``, ``view`` (the ``gp_data:view`` chunk or None), ``size`` (h, w), ``pixels``
        (foreground count), ``pixel_cm`` (width, height of a pixel)
    """
    from PIL import Image, UnidentifiedImageError

    from gp_data.analysis.metrics import resample

    path = Path(path)
    if not path.is_file():
        raise GarmentError("missing_file", "silhouette PNG not found", file=str(path))
    try:
        with Image.open(path) as im:
            im.load()
            text = dict(getattr(im, "text", {}) or {})
            bands = im.getbands()
            if "A" in bands and im.getextrema()[bands.index("A")][0] != im.getextrema()[bands.index("A")][1]:
                mask = np.asarray(im.getchannel("A")) >= 128
            else:
                mask = np.asarray(im.convert("L")) >= 128
    except (UnidentifiedImageError, OSError) as e:
        raise GarmentError("schema_violation", f"not a readable PNG: {e}", file=str(path)) from None
    if bounds is None:
        if "gp_data:bounds" not in text:
            raise GarmentError("schema_violation", "the PNG has no gp_data:bounds text chunk; pass bounds="
                               "(left, right, bottom, top) in cm", file=str(path), field="gp_data:bounds")
        bounds = _parse_bounds(text["gp_data:bounds"], path)
    else:
        bounds = _parse_bounds(" ".join(str(float(x)) for x in bounds), path)
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        raise GarmentError("schema_violation", "the silhouette mask is empty (no foreground pixel)", file=str(path))
    if n_points < 1:
        raise ConfigError("n_points must be >= 1")
    rng = np.random.default_rng(seed)
    sel = resample(np.arange(len(rows), dtype=np.float64)[:, None], n_points, rng)[:, 0].astype(np.int64)
    sx, sy = _pixel_size(bounds, mask.shape)
    jitter = rng.random((n_points, 2))
    x = bounds[0] + (cols[sel] + jitter[:, 0]) * sx
    y = bounds[3] - (rows[sel] + jitter[:, 1]) * sy  # row 0 is the top of the image
    view = text.get("gp_data:view")
    return np.stack([x, y], axis=1), {"bounds": list(bounds), "view": view, "size": list(mask.shape),
                                      "pixels": len(rows), "pixel_cm": [sx, sy]}


def silhouette_mask(points: np.ndarray, bounds, size: tuple[int, int], radius_px: float) -> np.ndarray:
    """(h, w) bool mask: pixels within ``radius_px`` of a view-plane point (cm), rows from the top."""
    from scipy import ndimage

    p = np.asarray(points, dtype=np.float64)
    h, w = size
    sx, sy = _pixel_size(bounds, size)
    c = np.floor((p[:, 0] - bounds[0]) / sx).astype(np.int64)
    r = np.floor((bounds[3] - p[:, 1]) / sy).astype(np.int64)
    ok = (c >= 0) & (c < w) & (r >= 0) & (r < h)
    mask = np.zeros((h, w), dtype=bool)
    mask[r[ok], c[ok]] = True
    k = math.ceil(radius_px)
    if k > 0:
        yy, xx = np.mgrid[-k:k + 1, -k:k + 1]
        mask = ndimage.binary_dilation(mask, structure=(xx * xx + yy * yy) <= radius_px * radius_px)
    return mask


def write_silhouette(path: str | Path, points: np.ndarray, bounds=None, resolution: int = 256,
                     radius_cm: float | None = None, margin: float = 0.05, view=None) -> dict:
    """Render view-plane points (cm) as a silhouette mask PNG with its scale in text chunks.

    Parameters
    ----------
    points : (n, 2) cm, e.g. ``Projection.view("front")(particles)``
    bounds : (left, right, bottom, top) cm; default the points' box grown by ``margin`` × its size
        and widened to square pixels
    resolution : pixels along the longer side
    radius_cm : splat radius; default 1.5 × the median nearest-neighbour spacing of the points
        (closes the gaps between particles)
    view : recorded as ``gp_data:view`` (a view name, or the 6 numbers of P row by row)

    Returns
    -------
    dict: ``path``, ``bounds``, ``size`` (h, w), ``pixels`` (foreground count)
    """
    from PIL import Image
    from PIL.PngImagePlugin import PngInfo
    from scipy.spatial import cKDTree

    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
        raise ConfigError(f"points must be (n >= 2, 2), got {p.shape}")
    lo, hi = p.min(0), p.max(0)
    if bounds is None:
        ext = float(max(hi - lo)) or 1.0
        lo, hi = lo - margin * ext, hi + margin * ext
        size_cm = hi - lo
        px = max(size_cm) / resolution
        w, h = max(1, math.ceil(size_cm[0] / px)), max(1, math.ceil(size_cm[1] / px))
        cx, cy = (lo + hi) / 2
        bounds = (cx - w * px / 2, cx + w * px / 2, cy - h * px / 2, cy + h * px / 2)
    else:
        bounds = _parse_bounds(" ".join(str(float(x)) for x in bounds), path)
        px = max(bounds[1] - bounds[0], bounds[3] - bounds[2]) / resolution
        w = max(1, round((bounds[1] - bounds[0]) / px))
        h = max(1, round((bounds[3] - bounds[2]) / px))
    if radius_cm is None:
        d, _ = cKDTree(p).query(p, k=2)
        radius_cm = 1.5 * float(np.median(d[:, 1]))
    sx, _ = _pixel_size(bounds, (h, w))
    mask = silhouette_mask(p, bounds, (h, w), radius_cm / sx)
    info = PngInfo()
    info.add_text("gp_data:bounds", " ".join(f"{x:.6f}" for x in bounds))
    if view is not None:
        info.add_text("gp_data:view", view if isinstance(view, str)
                      else " ".join(f"{x:.9g}" for x in view_matrix(view).reshape(-1)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        Image.fromarray((mask * 255).astype(np.uint8), mode="L").save(tmp, format="PNG", pnginfo=info)
    return {"path": str(path), "bounds": list(bounds), "size": [h, w], "pixels": int(mask.sum())}


def _view_from_text(text: str | None):
    if text is None:
        return None
    parts = text.split()
    if len(parts) == 1:
        return parts[0]
    return np.array([float(x) for x in parts]).reshape(3, 2)


# ----------------------------------------------------------------------------- files: any observation
def read_particle_file(path: str | Path, garment: str | None = None) -> tuple[str, dict[str, np.ndarray]]:
    """One garment's columns of a particle Parquet file: (garment name, {column: (n,) float64}).

    ``garment`` selects it when the file holds several (default: the first in file order); read
    with :func:`gp_data.dataset.reader.read_table`.
    """
    path = Path(path)
    if not path.is_file():
        raise GarmentError("missing_file", "observation file not found", file=str(path))
    t = read_table(path)
    name = ""
    if "garment" in t.column_names and t.num_rows:
        name = t.column("garment")[0].as_py() if garment is None else garment
        t = select_garment(t, name, path)
    elif garment is not None:
        raise GarmentError("schema_violation", "file has no garment column to select from", file=str(path),
                           field="garment")
    cols = {c: t.column(c).to_numpy(zero_copy_only=False).astype(np.float64)
            for c in VALUE_COLUMNS if c in t.column_names}
    return name, cols


def load_observation(task: str, path: str | Path, n_points: int, view="front", bounds=None, seed: int = 0,
                     garment: str | None = None) -> tuple[np.ndarray, dict]:
    """The observation Y of a task from a file (see the module notes for the formats).

    Returns
    -------
    points : (m, d) float64 cm — (m, 3) xyz, (m, 2) uv for ``pattern``, (m, 2) view-plane points for
        ``silhouette`` (n_points of them from a PNG)
    info : ``path``, ``format``, ``n_observed`` and format details (``garment``, ``bounds``, ``view``)
    """
    t = get_task(task)
    path = Path(path)
    suffix = path.suffix.lower()
    info: dict = {"path": str(path), "format": suffix.lstrip(".")}
    if suffix == ".png":
        if task != "silhouette":
            raise ConfigError(f"a PNG observation is a silhouette mask; task {task!r} needs a PLY or Parquet file")
        pts, sil = read_silhouette(path, n_points, bounds=bounds, seed=seed)
        info.update(sil)
        info["n_observed"] = len(pts)
        return pts, info
    if suffix == ".ply":
        cols = read_ply_vertices(path)
    elif suffix in (".parquet", ".pq"):
        info["garment"], cols = read_particle_file(path, garment)
    elif not path.exists():
        raise GarmentError("missing_file", "observation file not found", file=str(path))
    else:
        raise GarmentError("schema_violation", f"unsupported observation format {suffix!r} (PLY, Parquet or PNG)",
                           file=str(path))
    missing = [c for c in t.columns if c not in cols]
    if missing:
        raise GarmentError("schema_violation", f"observation lacks column(s) {missing} needed by task {task!r}",
                           file=str(path), field=",".join(missing))
    pts = np.stack([cols[c] for c in t.columns], axis=1)
    if len(pts) == 0:
        raise GarmentError("schema_violation", "observation holds no points", file=str(path))
    if task == "silhouette":  # a 3D observation seen through the view
        pts = Projection.view(view)(np.concatenate([np.zeros((len(pts), 2)), pts, np.zeros((len(pts), 1))], 1))
    info["n_observed"] = len(pts)
    return pts, info


# ----------------------------------------------------------------------------- Algorithm 1
def _velocity(run, x, t, mask, tokens, tmask, keep, cfg_scale: float, autocast: bool) -> torch.Tensor:
    """v_θ(X, t; c) with optional classifier-free guidance (as in flow.euler_sample), float32."""
    B = x.shape[0]
    tt = torch.full((B,), float(t), device=x.device, dtype=torch.float32)
    with torch.no_grad(), torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=autocast):
        if cfg_scale != 1.0 and tokens is not None and bool(keep.any()):
            v = run.model(torch.cat([x, x]), torch.cat([tt, tt]), torch.cat([mask, mask]),
                          torch.cat([tokens, tokens]), torch.cat([tmask, tmask]),
                          torch.cat([keep, torch.zeros_like(keep)])).float()
            return v[B:] + cfg_scale * (v[:B] - v[B:])
        return run.model(x, tt, mask, tokens, tmask, keep).float()


def _as_run(run, device: str = "cpu"):
    from gp_data.train.sample import Run, load_run

    return run if isinstance(run, Run) else load_run(run, device=device)


def guided_sample(run, n_points: int, objective: Objective, stop_t: float = DEFAULT_STOP_T,
                  opt_n: int | None = None, lr: float | None = None, steps: int = DEFAULT_STEPS,
                  caption: str | None = None, seed: int = 0, shift: float = 1.0, *, n_samples: int = 1,
                  cfg_scale: float = 1.0, scale: float | None = None, device: str = "cpu",
                  progress: bool = False) -> dict:
    """Diffusion posterior sampling of a GPF run guided by ``objective`` (the paper's Algorithm 1).

    Parameters
    ----------
    run : a :class:`~gp_data.train.sample.Run` or a run folder
    n_points : particles per sample (N)
    objective : L(A(·), Y) (:func:`make_objective`), evaluated in cm
    stop_t : guidance while t <= stop_t (t = 0 is noise); < 0 disables guidance
    opt_n, lr : gradient steps per sampling step and their learning rate η (None = the loss's
        default, :data:`LOSS_DEFAULTS`); see the module notes for the step's units
    steps, shift : sampling steps T and time shift of :func:`~gp_data.train.flow.time_grid`
        (shift 1 = the paper's uniform grid t = δ / T)
    caption : text conditioning c (None = unconditional)
    seed : initial noise seed; the same seed gives :func:`~gp_data.train.sample.sample`'s noise
    n_samples : samples drawn together (a batch of noises from the one seed, like ``sample``)
    scale : the step's length unit s in cm (default: the projection's scale from the run's stats)

    Returns
    -------
    dict: ``particles`` (S, N, 6) float32 (u, v, x, y, z cm, boundary 0/1), ``uv``, ``xyz``,
    ``boundary``; ``objective`` list of S floats (:meth:`Objective.value` of each final sample:
    EMD cm, Chamfer cm²); ``trace`` list of (t, [objective of X̂_1 per sample]) at each guided step
    before its first gradient step (mean-reduced, the units of ``objective``); ``seconds``, ``guided_steps``,
    ``objective_seconds`` (time in L and its gradient), ``settings``.
    """
    from gp_data.train.sample import _context, _split_sample

    run = _as_run(run, device)
    defaults = LOSS_DEFAULTS[objective.loss]
    opt_n = defaults["opt_n"] if opt_n is None else int(opt_n)
    lr = defaults["lr"] if lr is None else float(lr)
    if n_points < 1 or n_samples < 1:
        raise ConfigError("n_points and n_samples must be >= 1")
    if n_points > run.config.max_points:
        raise ConfigError(f"n_points {n_points} exceeds the model's max_points {run.config.max_points}")
    if opt_n < 0 or lr < 0:
        raise ConfigError("opt_n and lr must be >= 0")
    t0 = time.perf_counter()
    dev = run.device
    ts = time_grid(steps, shift)
    gen = torch.Generator().manual_seed(int(seed))
    x = torch.randn(n_samples, n_points, 6, generator=gen).to(dev)  # exactly sample()'s noise
    renoise = torch.Generator().manual_seed(int(np.random.SeedSequence([int(seed), 1]).generate_state(1)[0]))
    mask = torch.ones(n_samples, n_points, dtype=torch.bool, device=dev)
    tokens, tmask, keep = _context(run, [caption] * n_samples)
    autocast = dev.type == "cuda" and run.config.mixed_precision in ("auto", "bf16")

    mean = torch.tensor(run.normalizer.mean[:5], dtype=torch.float32, device=dev)
    std = torch.tensor(run.normalizer.std[:5], dtype=torch.float32, device=dev)
    s = float(scale) if scale is not None else objective.projection.scale(run.normalizer.std)
    step_cm = lr * s ** (2 - objective.power)  # x_cm <- x_cm - step_cm * grad_cm(L_sum)
    trace, guided, obj_seconds = [], 0, 0.0

    rng_steps = range(steps)
    if progress:
        from tqdm import tqdm

        rng_steps = tqdm(rng_steps, desc=f"edit {objective.loss}", unit="step", dynamic_ncols=True)
    for i in rng_steps:
        t, t_next = float(ts[i]), float(ts[i + 1])
        v = _velocity(run, x, t, mask, tokens, tmask, keep, cfg_scale, autocast)
        if t > stop_t:
            x = x + (t_next - t) * v  # plain Euler outside the guided window (== euler_sample)
            continue
        x1 = x + (1.0 - t) * v
        x0 = x - t * v
        losses = []
        tic = time.perf_counter()
        for b in range(n_samples):  # loop over samples: each has its own observation matching
            y = x1[b]
            for k in range(opt_n):
                cm = torch.cat([y[:, :5] * std + mean, y[:, 5:]], dim=1).detach().requires_grad_(True)
                loss = objective(cm, key=b)  # the guidance reduction: per-point sum (balanced for Chamfer)
                (grad,) = torch.autograd.grad(loss, cm)
                if k == 0:
                    losses.append(objective.last_value)
                y = torch.cat([y[:, :5] - step_cm * grad[:, :5] / std, y[:, 5:]], dim=1)
            x1[b] = y
        obj_seconds += time.perf_counter() - tic
        if opt_n:
            trace.append((t, losses))
        eps = torch.randn(n_samples, n_points, 6, generator=renoise).to(dev)
        x0 = math.sqrt(t_next) * x0 + math.sqrt(max(0.0, 1.0 - t_next)) * eps
        x = t_next * x1 + (1.0 - t_next) * x0
        guided += 1
    p = run.normalizer.denormalize(x.float().cpu().numpy())
    out = _split_sample(p)
    tic = time.perf_counter()
    out["objective"] = [float(objective.value(p[b])) for b in range(n_samples)]
    out.update(trace=trace, guided_steps=guided, objective_seconds=obj_seconds,
               value_seconds=time.perf_counter() - tic, seconds=time.perf_counter() - t0,
               settings={"stop_t": float(stop_t), "opt_n": opt_n, "lr": lr, "steps": int(steps),
                         "shift": float(shift), "caption": caption, "seed": int(seed), "cfg_scale": float(cfg_scale),
                         "scale_cm": s, "loss": objective.loss, "projection": objective.projection.name,
                         "emd_method": objective.emd_method(n_points) if objective.loss == "emd" else None})
    return out


def edit(run, task: str, observation: np.ndarray, n_points: int, stop_t: float = DEFAULT_STOP_T,
         opt_n: int | None = None, lr: float | None = None, steps: int = DEFAULT_STEPS, caption: str | None = None,
         seed: int = 0, *, view="front", loss: str | None = None, method: str = "auto", n_samples: int = 1,
         baseline: bool = True, shift: float = 1.0, cfg_scale: float = 1.0, device: str = "cpu",
         progress: bool = False) -> dict:
    """Guided sampling for one task on an in-memory observation, plus the unguided baseline.

    Returns
    -------
    dict: ``guided`` (the :func:`guided_sample` dict), ``unguided`` (the same seeds without
    guidance, or None), ``objective`` (the task's :class:`Objective`).
    """
    run = _as_run(run, device)
    obj = make_objective(task, observation, view=view, loss=loss, method=method, seed=seed)
    kw = {"caption": caption, "seed": seed, "shift": shift, "n_samples": n_samples, "cfg_scale": cfg_scale, "progress": progress}
    res = guided_sample(run, n_points, obj, stop_t, opt_n, lr, steps, **kw)
    base = guided_sample(run, n_points, obj, -1.0, 0, 0.0, steps, **kw) if baseline else None
    return {"guided": res, "unguided": base, "objective": obj}


# ----------------------------------------------------------------------------- files in, files out
def _write_points_ply(path: Path, pts: np.ndarray) -> Path:
    """Binary PLY of observation points (2D points get z = 0)."""
    p = np.asarray(pts, dtype=np.float32)
    if p.shape[1] == 2:
        p = np.concatenate([p, np.zeros((len(p), 1), np.float32)], axis=1)
    header = (f"ply\nformat binary_little_endian 1.0\ncomment gp_data edit observation (cm)\n"
              f"element vertex {len(p)}\nproperty float x\nproperty float y\nproperty float z\nend_header\n")
    write_bytes(path, header.encode("ascii") + np.ascontiguousarray(p, dtype="<f4").tobytes())
    return path


def edit_from_files(run_dir: str | Path, task: str, observation_path: str | Path, n_points: int,
                    out_dir: str | Path, stop_t: float = DEFAULT_STOP_T, opt_n: int | None = None,
                    lr: float | None = None, steps: int = DEFAULT_STEPS, caption: str | None = None, seed: int = 0,
                    *, view=None, bounds=None, loss: str | None = None, method: str = "auto", n_samples: int = 1,
                    baseline: bool = True, garment: str | None = None, shift: float = 1.0, cfg_scale: float = 1.0,
                    device: str = "cpu", progress: bool = False) -> dict:
    """Load an observation file, run :func:`edit`, write the results; the library side of ``gpdata edit``.

    Writes into ``out_dir``: ``edit.parquet`` (particle schema, one row group per sample) and
    ``edit_{k:05d}.ply`` (:func:`~gp_data.train.sample.write_ply`), ``unguided.parquet`` / ``.ply``
    with ``baseline``, ``observation.ply`` (the points Y used, cm; 2D ones with z = 0) and
    ``edit.json`` (the returned summary). All files are written atomically.

    Parameters
    ----------
    view : silhouette view (a :data:`~gp_data.train.objectives.VIEWS` name, an azimuth in degrees,
        or a (3, 2) matrix); default the PNG's ``gp_data:view`` chunk, else ``front``
    bounds : silhouette PNG extent (left, right, bottom, top) cm; default its ``gp_data:bounds`` chunk
    loss, method : override the task's loss / the EMD solver (``auto``, ``exact``, ``sinkhorn``)
    garment : garment of a multi-garment Parquet observation (default: the first)
    Other parameters as :func:`guided_sample`.

    Returns
    -------
    dict (also ``edit.json``): ``task``, ``loss``, ``projection``, ``view``, ``observation`` (file info),
    ``run`` (folder, step), ``n_points``, ``n_samples``, ``settings``, ``objective_unit``,
    ``objective`` and ``objective_unguided`` (lists, one value per sample; the latter None without
    ``baseline``), ``objective_mean``, ``objective_unguided_mean`` (floats), ``ratio`` (mean guided /
    mean unguided), ``seconds``, ``seconds_unguided``, ``guided_steps``, ``files``.
    """
    from gp_data.train.sample import _write

    run_dir = Path(run_dir)
    out = Path(out_dir)
    get_task(task)
    run = _as_run(run_dir, device)
    if task == "silhouette" and view is None and Path(observation_path).suffix.lower() == ".png":
        from PIL import Image

        try:
            with Image.open(observation_path) as im:
                view = _view_from_text(dict(getattr(im, "text", {}) or {}).get("gp_data:view"))
        except OSError:
            view = None  # read_silhouette reports the unreadable file
    view = "front" if view is None else view
    pts, info = load_observation(task, observation_path, n_points, view=view, bounds=bounds, seed=seed,
                                 garment=garment)
    res = edit(run, task, pts, n_points, stop_t, opt_n, lr, steps, caption, seed, view=view, loss=loss,
               method=method, n_samples=n_samples, baseline=baseline, shift=shift, cfg_scale=cfg_scale,
               progress=progress)
    g, u, obj = res["guided"], res["unguided"], res["objective"]
    out.mkdir(parents=True, exist_ok=True)
    files = {"edit": _write(out, run_dir, "edit", [f"edit_{k:05d}" for k in range(n_samples)], list(g["particles"]))}
    if u is not None:
        files["unguided"] = _write(out, run_dir, "unguided", [f"unguided_{k:05d}" for k in range(n_samples)],
                                   list(u["particles"]))
    files["observation"] = str(_write_points_ply(out / "observation.ply", obj.target))
    files["summary"] = str(out / "edit.json")
    view_out = view if isinstance(view, (str, int, float)) else np.asarray(view_matrix(view)).tolist()
    summary = {
        "task": task, "loss": obj.loss, "projection": obj.projection.name,
        "view": view_out if task == "silhouette" else None,
        "observation": info, "run": {"dir": str(run_dir), "step": run.step},
        "n_points": int(n_points), "n_samples": int(n_samples), "settings": g["settings"],
        "objective_unit": "cm" if obj.power == 1 else "cm^2",
        "objective": g["objective"], "objective_unguided": None if u is None else u["objective"],
        "objective_mean": float(np.mean(g["objective"])),
        "objective_unguided_mean": None if u is None else float(np.mean(u["objective"])),
        "ratio": None if u is None else float(np.mean(g["objective"]) / max(np.mean(u["objective"]), 1e-300)),
        "seconds": g["seconds"], "seconds_unguided": None if u is None else u["seconds"],
        "guided_steps": g["guided_steps"], "files": files,
    }
    write_text(out / "edit.json", json.dumps(summary, indent=2, default=_json_default))
    return summary


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"{type(o).__name__} is not JSON serialisable")
