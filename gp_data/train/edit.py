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
initial noise); the re-noising ε comes from a second generator seeded from ``seed``. Every
setting is one frozen :class:`~gp_data.train.config.EditConfig`.

Units and the gradient step (``update="paper"``, the default)
-------------------------------------------------------------
``L`` is evaluated in cm on un-normalised particles (the data-set mean/std stored in the run), as a
per-point *sum* (the paper's one-sided Chamfer is a sum; a sum keeps the pull on one particle
independent of the particle count). The model's own space standardises each column separately,
which would distort distances (u spans the front and back layouts: std 157 cm against 23 cm for v
on tests/data/sim), so the step is taken isotropically in units of the data set's characteristic
length ``s`` of the projected columns (:meth:`~gp_data.train.objectives.Projection.scale`): with
``z = x_cm / s`` the update is ``z <- z − η ∇_z (L / s^p)``, i.e. ``x_cm <- x_cm − η s^{2−p} ∇L``
(p = 2 for the squared Chamfer losses and for the EMD of squared distances, the official code's
cost and the default ``emd_p``; 1 for the plain EMD), mapped back to model space per column. With
squared costs the step is unit-free: each matched offset shrinks by the factor 1 − 2η, so the
paper's ranges (EMD η ∈ [0.02, 0.1], opt_n 1–4; Chamfer η ∈ [0.01, 0.02], opt_n ≈ 10) mean what
they mean there. ``update="adam"`` is the official code's variant instead (Adam on X̂_1 in model
space, blended with the unguided estimate by (1 − t), no re-noising). Which converges best on the
test prior is measured by ``benchmarks/edit.py`` (docs/editing.md).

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
  :func:`gp_data.train.views.write_silhouette` writes together with ``gp_data:view``. A 3D file (PLY / Parquet) is also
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
from gp_data.dataset.io import write_bytes, write_text
from gp_data.dataset.reader import read_table, select_garment
from gp_data.errors import ConfigError, GarmentError
from gp_data.progress import bar
from gp_data.stages.meshio import read_ply_vertices
from gp_data.train.config import EditConfig
from gp_data.train.flow import guided_velocity, time_grid
from gp_data.train.objectives import Objective, Projection, view_matrix
from gp_data.train.sample import (
    as_run,
    condition,
    prepare_out_dir,
    split_sample,
    write_samples,
)
from gp_data.train.views import read_png, read_silhouette, view_from_text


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
    # paper: the supplementary's "Objective Guided Editing Hyperparameters" (A.5)
    "paper": {"emd": {"lr": 0.05, "opt_n": 2}, "chamfer": {"lr": 0.015, "opt_n": 10},
              "one_sided_chamfer": {"lr": 0.015, "opt_n": 10}},
    # adam: the official code's FlowDPS (Adam on X̂_1 in model space, blended by (1 − t)); its rate 1
    # diverged on the test prior (guided/unguided 1.6 on completion); of 0.01-1, 0.3 was best for
    # EMD and 0.1 for the Chamfer losses (docs/editing.md)
    "adam": {"emd": {"lr": 0.3, "opt_n": 2}, "chamfer": {"lr": 0.1, "opt_n": 10},
             "one_sided_chamfer": {"lr": 0.1, "opt_n": 10}},
}
"""Default (η, opt_n) per update rule and loss (benchmarks/edit.py --skip time opt_n emd; docs/editing.md)."""


def get_task(task: str) -> Task:
    if task not in TASKS:
        raise ConfigError(f"unknown editing task {task!r}; choose one of {sorted(TASKS)}")
    return TASKS[task]


def make_objective(task: str, observation: np.ndarray, view="front", loss: str | None = None,
                   method: str = "auto", seed: int = 0, sinkhorn: dict | None = None, emd_p: int = 1) -> Objective:
    """The :class:`~gp_data.train.objectives.Objective` of a task.

    observation : (m, 3) cm for ``pointcloud`` / ``complete``, (m, 2) for ``pattern`` (u, v) and
        ``silhouette`` (view-plane points, e.g. from :func:`gp_data.train.views.read_silhouette`)
    view : the silhouette's view (see :func:`~gp_data.train.objectives.view_matrix`)
    loss : override the task's loss (``emd``, ``chamfer``, ``one_sided_chamfer``)
    """
    t = get_task(task)
    proj = {"image": Projection.image, "pattern": Projection.pattern}.get(t.projection)
    projection = proj() if proj else Projection.view(view)
    return Objective(loss or t.loss, observation, projection, method=method, seed=seed, sinkhorn=sinkhorn or {},
                     emd_p=emd_p)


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
def dps_step(x: torch.Tensor, v: torch.Tensor, t: float, t_next: float, guide, eps: torch.Tensor | None,
             blend: bool = False) -> torch.Tensor:
    """One guided step of Algorithm 1 from t to t_next = t + Δt (any (..., C) state).

    X̂_0 = X − t·v, X̂_1 = X + (1 − t)·v; X̂_1' = guide(X̂_1); with ``eps`` the noise estimate is
    re-noised, X̂_0 <- sqrt(t_next)·X̂_0 + sqrt(1 − t_next)·ε; returns t_next·X̂_1' + (1 − t_next)·X̂_0.
    ``blend`` (the official code's Adam variant) uses (1 − t)·X̂_1' + t·X̂_1 in place of X̂_1'.
    """
    x1 = x + (1.0 - t) * v
    x0 = x - t * v
    x1g = guide(x1)
    if blend:
        x1g = (1.0 - t) * x1g + t * x1
    if eps is not None:
        x0 = math.sqrt(t_next) * x0 + math.sqrt(max(0.0, 1.0 - t_next)) * eps
    return t_next * x1g + (1.0 - t_next) * x0


class Guide:
    """X̂_1 -> X̂_1' for one batch: ``opt_n`` steps on each sample's objective (see :func:`guided_sample`)."""

    def __init__(self, objective: Objective, normalizer, config: EditConfig, opt_n: int, lr: float, dev):
        self.objective, self.config, self.opt_n, self.lr = objective, config, opt_n, lr
        self.mean = torch.tensor(normalizer.mean[:5], dtype=torch.float32, device=dev)
        self.std = torch.tensor(normalizer.std[:5], dtype=torch.float32, device=dev)
        s = config.scale if config.scale is not None else objective.projection.scale(normalizer.std)
        self.scale = float(s)
        # paper: z = x_cm / s, z <- z − η ∇_z L(z), i.e. x_cm <- x_cm − η s^(2−p) ∇_cm L (L ~ cm^p)
        self.step_cm = lr * self.scale ** (2 - objective.guidance_power)
        self.losses: list[float] = []
        self.seconds = 0.0

    def _cm(self, y: torch.Tensor) -> torch.Tensor:
        return torch.cat([y[:, :5] * self.std + self.mean, y[:, 5:]], dim=1)

    def __call__(self, x1: torch.Tensor) -> torch.Tensor:
        tic = time.perf_counter()
        self.losses = []
        out = x1.clone()
        for b in range(x1.shape[0]):  # loop over samples: each has its own observation matching
            out[b] = self._adam(x1[b], b) if self.config.update == "adam" else self._paper(x1[b], b)
        self.seconds += time.perf_counter() - tic
        return out

    def _paper(self, y: torch.Tensor, b: int) -> torch.Tensor:
        for k in range(self.opt_n):
            cm = self._cm(y).detach().requires_grad_(True)
            (grad,) = torch.autograd.grad(self.objective(cm, key=b), cm)  # per-point sum (guidance reduction)
            if k == 0:
                self.losses.append(self.objective.last_value)
            y = torch.cat([y[:, :5] - self.step_cm * grad[:, :5] / self.std, y[:, 5:]], dim=1)
        return y

    def _adam(self, y: torch.Tensor, b: int) -> torch.Tensor:
        z = y[:, :5].detach().clone().requires_grad_(True)
        opt = torch.optim.Adam([z], lr=self.lr)
        for k in range(self.opt_n):
            with torch.enable_grad():
                loss = self.objective(torch.cat([z * self.std + self.mean, y[:, 5:]], dim=1), key=b)
                opt.zero_grad()
                loss.backward()
            if k == 0:
                self.losses.append(self.objective.last_value)
            opt.step()
        return torch.cat([z.detach(), y[:, 5:]], dim=1)


def guided_sample(run, objective: Objective, config: EditConfig | None = None, progress: bool = False,
                  **settings) -> dict:
    """Diffusion posterior sampling of a GPF run guided by ``objective`` (the paper's Algorithm 1).

    Parameters
    ----------
    run : a :class:`~gp_data.train.sample.Run` or a run folder
    objective : L(A(·), Y) (:func:`make_objective`), evaluated in cm
    config : n_points, stop_t, opt_n, lr, update and the sampler settings
        (:class:`~gp_data.train.config.EditConfig`); the sampler's seed gives
        :func:`~gp_data.train.sample.sample`'s noise, the re-noising ε comes from a second
        generator seeded from it
    settings : EditConfig / SampleConfig fields overriding ``config`` (``stop_t=0.5, steps=40``)

    Returns
    -------
    dict: ``particles`` (S, N, 6) float32 (u, v, x, y, z cm, boundary 0/1), ``uv``, ``xyz``,
    ``boundary``; ``objective`` list of S floats (:meth:`Objective.value` of each final sample:
    EMD cm, Chamfer cm²); ``trace`` list of (t, [objective of X̂_1 per sample]) at each guided step
    before its first gradient step (mean-reduced guidance loss); ``seconds``, ``guided_steps``,
    ``objective_seconds`` (time in L and its gradient), ``settings``.
    """
    cfg = (config or EditConfig()).replace(**settings)
    sc = cfg.sampler
    run = as_run(run, sc)
    defaults = LOSS_DEFAULTS[cfg.update][objective.loss]
    opt_n = defaults["opt_n"] if cfg.opt_n is None else int(cfg.opt_n)
    lr = defaults["lr"] if cfg.lr is None else float(cfg.lr)
    n_points, n_samples = cfg.n_points, sc.n_samples
    if n_points > run.config.max_points:
        raise ConfigError(f"n_points {n_points} exceeds the model's max_points {run.config.max_points}")
    t0 = time.perf_counter()
    dev = run.device
    ts = time_grid(sc.steps, sc.shift)
    gen = torch.Generator().manual_seed(int(sc.seed))
    x = torch.randn(n_samples, n_points, 6, generator=gen).to(dev)  # exactly sample()'s noise
    renoise = torch.Generator().manual_seed(int(np.random.SeedSequence([int(sc.seed), 1]).generate_state(1)[0]))
    mask = torch.ones(n_samples, n_points, dtype=torch.bool, device=dev)
    (tokens, tmask, keep), uncond = condition(run, [sc.caption] * n_samples)
    guide = Guide(objective, run.normalizer, cfg, opt_n, lr, dev)
    trace, guided = [], 0
    rng_steps = range(sc.steps)
    if progress:
        rng_steps = bar(rng_steps, desc=f"edit {objective.loss}", unit="step")
    for i in rng_steps:
        t, t_next = float(ts[i]), float(ts[i + 1])
        v = guided_velocity(run.model, x, t, mask, tokens, tmask, keep, sc.cfg_scale, run.autocast, uncond)
        if t > cfg.stop_t:
            x = x + (t_next - t) * v  # plain Euler outside the guided window (== euler_sample)
            continue
        adam = cfg.update == "adam"
        eps = None if adam else torch.randn(n_samples, n_points, 6, generator=renoise).to(dev)
        x = dps_step(x, v, t, t_next, guide if opt_n else (lambda y: y), eps, blend=adam)
        if opt_n:
            trace.append((t, guide.losses))
        guided += 1
    p = run.normalizer.denormalize(x.float().cpu().numpy())
    out = split_sample(p)
    tic = time.perf_counter()
    out["objective"] = [float(objective.value(p[b])) for b in range(n_samples)]
    out.update(trace=trace, guided_steps=guided, objective_seconds=guide.seconds,
               value_seconds=time.perf_counter() - tic, seconds=time.perf_counter() - t0,
               settings={"stop_t": float(cfg.stop_t), "opt_n": opt_n, "lr": lr, "update": cfg.update,
                         "emd_p": cfg.emd_p, "steps": int(sc.steps), "shift": float(sc.shift), "caption": sc.caption,
                         "seed": int(sc.seed), "cfg_scale": float(sc.cfg_scale), "scale_cm": guide.scale,
                         "loss": objective.loss, "projection": objective.projection.name,
                         "emd_method": objective.emd_method(n_points) if objective.loss == "emd" else None})
    return out


def edit(run, observation: np.ndarray, config: EditConfig | None = None, progress: bool = False, **settings) -> dict:
    """Guided sampling for ``config.task`` on an in-memory observation, plus the unguided baseline.

    ``settings``: EditConfig / SampleConfig fields overriding ``config``. A non-empty ``out_dir``
    is refused unless ``overwrite`` (:func:`~gp_data.train.sample.prepare_out_dir`).

    Returns
    -------
    dict: ``guided`` (the :func:`guided_sample` dict), ``unguided`` (the same seeds without
    guidance, or None), ``objective`` (the task's :class:`Objective`).
    """
    cfg = (config or EditConfig()).replace(**settings)
    run = as_run(run, cfg.sampler)
    obj = make_objective(cfg.task, observation, view=cfg.view if cfg.view is not None else "front", loss=cfg.loss,
                         method=cfg.method, seed=cfg.sampler.seed, emd_p=cfg.emd_p)
    res = guided_sample(run, obj, cfg, progress)
    base = guided_sample(run, obj, cfg.replace(stop_t=-1.0, opt_n=0), progress) if cfg.baseline else None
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


def edit_from_files(run_dir: str | Path, observation_path: str | Path, out_dir: str | Path,
                    config: EditConfig | None = None, progress: bool = False, overwrite: bool = False,
                    **settings) -> dict:
    """Load an observation file, run :func:`edit`, write the results; the library side of ``gpdata edit``.

    Writes into ``out_dir``: ``edit.parquet`` (particle schema, one row group per sample) and
    ``edit_{k:05d}.ply`` (:func:`~gp_data.train.sample.write_ply`), ``unguided.parquet`` / ``.ply``
    with ``baseline``, ``observation.ply`` (the points Y used, cm; 2D ones with z = 0) and
    ``edit.json`` (the returned summary). All files are written atomically.

    ``config`` (:class:`~gp_data.train.config.EditConfig`): the silhouette view defaults to the
    PNG's ``gp_data:view`` chunk, else ``front``; its bounds to the ``gp_data:bounds`` chunk.
    ``settings``: EditConfig / SampleConfig fields overriding ``config``.

    Returns
    -------
    dict (also ``edit.json``): ``task``, ``loss``, ``projection``, ``view``, ``observation`` (file info),
    ``run`` (folder, step), ``n_points``, ``n_samples``, ``settings``, ``objective_unit``,
    ``objective`` and ``objective_unguided`` (lists, one value per sample; the latter None without
    ``baseline``), ``objective_mean``, ``objective_unguided_mean`` (floats), ``ratio`` (mean guided /
    mean unguided), ``seconds``, ``seconds_unguided``, ``guided_steps``, ``files``.
    """
    cfg = (config or EditConfig()).replace(**settings)
    task, n_points, n_samples = cfg.task, cfg.n_points, cfg.sampler.n_samples
    run_dir = Path(run_dir)
    out = Path(out_dir)
    get_task(task)
    prepare_out_dir(out, overwrite)
    run = as_run(run_dir, cfg.sampler)
    view = cfg.view
    if task == "silhouette" and view is None and Path(observation_path).suffix.lower() == ".png":
        try:
            view = view_from_text(read_png(observation_path)[1].get("gp_data:view"))
        except GarmentError:
            view = None  # read_silhouette reports the unreadable file
    view = "front" if view is None else view
    pts, info = load_observation(task, observation_path, n_points, view=view, bounds=cfg.bounds,
                                 seed=cfg.sampler.seed, garment=cfg.garment)
    res = edit(run, pts, cfg.replace(view=view), progress=progress)
    g, u, obj = res["guided"], res["unguided"], res["objective"]
    out.mkdir(parents=True, exist_ok=True)
    files = {"edit": write_samples(out, "edit", [f"edit_{k:05d}" for k in range(n_samples)], list(g["particles"]))}
    if u is not None:
        files["unguided"] = write_samples(out, "unguided", [f"unguided_{k:05d}" for k in range(n_samples)],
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
