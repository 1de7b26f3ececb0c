"""Pictures of garment particles and of training runs.

``draw_garment(uv, xyz, boundary, panel, path_png, title=None)`` draws the packed pattern (u, v)
beside the 3D particles (x, y, z) from plain arrays, so it shows built particles and generated
samples alike; ``draw_loss(run_dir, path_png)`` draws a run's loss curve from ``log.jsonl``.
:func:`show` is the library side of ``gpdata show``: it resolves what a path is (garment folder,
data set, particles file, sample / edit output, training run) and draws it. Figures are drawn on
a matplotlib ``Figure`` with the Agg canvas directly (no pyplot, no global backend switch) and
written atomically (:func:`save_png`).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from gp_data.dataset.io import atomic_write
from gp_data.dataset.reader import OUTPUT_FILES, ids_hint, is_dataset, read_particles
from gp_data.errors import GPDataError
from gp_data.stages.ingest import find_garments
from gp_data.stages.particles import show_source


def _check(uv, xyz, boundary, panel):
    uv = np.asarray(uv, dtype=np.float64)
    xyz = np.asarray(xyz, dtype=np.float64)
    boundary = np.asarray(boundary).astype(bool)
    panel = np.asarray(panel).astype(np.int64)
    n = len(uv)
    if uv.shape != (n, 2) or xyz.shape != (n, 3) or boundary.shape != (n,) or panel.shape != (n,):
        raise ValueError(
            f"expected uv (n, 2), xyz (n, 3), boundary (n,), panel (n,); got {uv.shape}, {xyz.shape}, "
            f"{boundary.shape}, {panel.shape}"
        )
    return uv, xyz, boundary, panel


def scatter_upright(ax3, xyz, zoom: float = 1.0, **scatter_kw) -> None:
    """Scatter (n, 3) points, y up, on a matplotlib 3D axis with equal scales.

    matplotlib's 3D axes are z-up: plot (x, -z, y) so the garment stands upright and, seen
    from azimuth -90, its front (+z) faces the viewer.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    ax3.scatter(xyz[:, 0], -xyz[:, 2], xyz[:, 1], **scatter_kw)
    if len(xyz):
        lo, hi = xyz.min(axis=0), xyz.max(axis=0)
        c, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1.0)
        ax3.set_xlim(c[0] - half, c[0] + half)
        ax3.set_ylim(-c[2] - half, -c[2] + half)
        ax3.set_zlim(c[1] - half, c[1] + half)
    ax3.set_box_aspect((1, 1, 1), zoom=zoom)


def _marker_size(uv: np.ndarray, fig, ax) -> float:
    """Marker area (points^2) so that a particle's dot spans ~70% of the particle spacing."""
    if len(uv) < 2:
        return 12.0
    d, _ = cKDTree(uv).query(uv, k=2)
    spacing = float(np.median(d[:, 1]))
    span = max(float(np.ptp(uv[:, 0])), float(np.ptp(uv[:, 1])) * 3.0, 1e-6)  # the axis is ~3x wider than tall
    width_pt = fig.get_figwidth() * 72 * ax.get_position().width
    return float(np.clip((0.7 * spacing * width_pt / span) ** 2, 0.5, 40.0))


def draw_garment(uv, xyz, boundary, panel, path_png, title: str | None = None,
                 point_size: float | None = None) -> Path:
    """Draw one garment's particles and write a PNG.

    Parameters
    ----------
    uv : (n, 2) float, cm, packed pattern positions
    xyz : (n, 3) float, cm, 3D positions (y up)
    boundary : (n,) bool, particle on a panel outline (ringed in black on the left)
    panel : (n,) int, panel index (colour)
    path_png : output path (parent folders are created)
    title : optional figure title
    point_size : marker area of a particle (points^2); default: from the particle spacing

    Returns
    -------
    Path of the written PNG.
    """
    # matplotlib here, not at the top (~0.5 s): the report imports this module for scatter_upright only
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    uv, xyz, boundary, panel = _check(uv, xyz, boundary, panel)
    colours = panel % 20  # tab20 cycles; neighbouring panel indices get distinct colours
    fig = Figure(figsize=(13, 9.5), dpi=100)
    FigureCanvasAgg(fig)
    gs = fig.add_gridspec(2, 2, height_ratios=(1, 1.25))
    ax = fig.add_subplot(gs[0, :])
    if point_size is None:
        point_size = _marker_size(uv, fig, ax)
    inner = ~boundary
    ax.scatter(uv[inner, 0], uv[inner, 1], c=colours[inner], cmap="tab20", vmin=0, vmax=19, s=point_size,
               linewidths=0)
    # outline particles keep their panel colour, ringed in black, so panels stay readable
    ax.scatter(uv[boundary, 0], uv[boundary, 1], c=colours[boundary], cmap="tab20", vmin=0, vmax=19,
               s=point_size, edgecolors="k", linewidths=0.4)
    ax.set_aspect("equal")
    ax.set_xlabel("u (cm)")
    ax.set_ylabel("v (cm)")
    ax.set_title(f"packed pattern: {len(uv)} particles, {int(boundary.sum())} on outlines (ringed)")

    for k, (azim, name) in enumerate(((-60, "front"), (120, "back"))):
        ax3 = fig.add_subplot(gs[1, k], projection="3d")
        scatter_upright(ax3, xyz, c=colours, cmap="tab20", vmin=0, vmax=19, s=max(point_size, 2.0),
                        linewidths=0, depthshade=True)
        ax3.view_init(elev=12, azim=azim)
        ax3.set_xlabel("x (cm)")
        ax3.set_ylabel("-z (cm)")
        ax3.set_zlabel("y (cm)")
        ax3.set_title(f"3D particles, {name}")
    if title:
        fig.suptitle(title)
    fig.tight_layout()

    return save_png(fig, path_png)


def save_png(fig, path_png, **savefig_kw) -> Path:
    """Write a matplotlib figure as a PNG, atomically (mode 0644 under the usual umask).

    Parent folders are created. Returns the path.
    """
    path = Path(path_png)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path) as tmp:
        fig.savefig(tmp, format="png", **savefig_kw)
    return path


# ----------------------------------------------------------------------------- training runs
def read_log(run_dir) -> dict[str, np.ndarray]:
    """Loss curves of a training run's ``log.jsonl``.

    Returns
    -------
    dict: ``step`` / ``loss`` (k,) of the training records, and ``val_step`` / ``val_loss``
    (m,) of validation records (lines with a ``val_loss`` key, or with ``"split": "val"`` and
    a ``loss``); empty arrays when there are none.
    """
    path = Path(run_dir) / "log.jsonl"
    train, val = [], []
    for line in path.read_text().splitlines():
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a crash: the rest of the log is still a curve
        step = rec.get("step")
        if step is None:
            continue
        if rec.get("split") == "val":
            if rec.get("loss") is not None:
                val.append((step, rec["loss"]))
            continue
        if rec.get("val_loss") is not None:  # the same line also holds that step's training loss
            val.append((step, rec["val_loss"]))
        if rec.get("loss") is not None:
            train.append((step, rec["loss"]))
    arr = lambda pairs, k: np.array([p[k] for p in pairs], dtype=np.float64)
    return {"step": arr(train, 0), "loss": arr(train, 1), "val_step": arr(val, 0), "val_loss": arr(val, 1)}


def draw_loss(run_dir, path_png, title: str | None = None) -> Path:
    """Draw a run's training (and validation) loss against the step, log scale; write a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    curves = read_log(run_dir)
    fig = Figure(figsize=(9, 5), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    if len(curves["step"]):
        ax.plot(curves["step"], curves["loss"], lw=1.0, label=f"train ({len(curves['step'])} records)")
    if len(curves["val_step"]):
        ax.plot(curves["val_step"], curves["val_loss"], "o-", lw=1.5, ms=3,
                label=f"validation ({len(curves['val_step'])} records)")
    if np.all(np.concatenate([curves["loss"], curves["val_loss"]]) > 0) and (len(curves["step"]) or
                                                                          len(curves["val_step"])):
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("flow-matching loss (model units)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    ax.set_title(title or f"{Path(run_dir).resolve().name}: loss")
    fig.tight_layout()
    return save_png(fig, path_png)


# ----------------------------------------------------------------------------- gpdata show
def show(source, png, garment: str | None = None, config=None) -> dict:
    """Draw ``source`` into the PNG ``png``; the library side of ``gpdata show``.

    Parameters
    ----------
    source : one of
        - a garment folder (``NAME_specification.json`` + meshes): its particles are computed;
        - a data-set folder (``dataset.json``): one garment, read from its shard;
        - a folder holding ``particles.parquet`` (``gpdata particles``), ``sample.parquet``
          (``gpdata sample``) or ``edit.parquet`` (``gpdata edit``), or a particle Parquet file
          (:func:`gp_data.dataset.reader.read_particles`);
        - a training run folder (``log.jsonl``, ``gpdata train --out``): the loss curve.
    png : output PNG path
    garment : garment id in a data set or multi-garment file (default: the first with particles);
        an unknown id is an error naming the ids there are
    config : BuildConfig for a garment folder (default: the defaults)

    Returns
    -------
    dict: ``kind`` (``garment`` | ``dataset`` | ``particles`` | ``run``), ``title``, ``garment``,
    ``n_particles`` (0 for a run), ``png``.
    """
    src = Path(source)
    if not src.exists():
        raise GPDataError(f"{src} does not exist")
    if src.is_dir() and (src / f"{src.name}_specification.json").is_file() and not is_dataset(src):
        title, p = show_source(src) if config is None else show_source(src, config)
        kind = "garment"
    elif src.is_dir() and not is_dataset(src) and ((src / "log.jsonl").is_file() or (src / "checkpoints").is_dir()):
        if not (src / "log.jsonl").is_file():
            raise GPDataError(f"training run {src} has no log.jsonl yet (no step logged)")
        path = draw_loss(src, png)
        return {"kind": "run", "title": f"{src.resolve().name}: loss", "garment": None, "n_particles": 0,
                "png": str(path)}
    else:
        if src.is_dir() and not is_dataset(src) and not any((src / f).is_file() for f in OUTPUT_FILES) \
                and not any(src.glob("*.parquet")):
            raise GPDataError(_not_showable(src, OUTPUT_FILES))
        p = read_particles(src, garment)
        kind = "dataset" if is_dataset(src) else "particles"
        title = f"{p.garment} ({src.name})" if kind == "dataset" else p.garment
    draw_garment(p.uv, p.xyz, p.boundary, p.panel, png, title=title)
    return {"kind": kind, "title": title, "garment": p.garment, "n_particles": len(p), "png": str(png)}


def _not_showable(folder: Path, output_files) -> str:
    msg = (f"{folder} is not a garment folder, a data set, a training run or a folder holding "
           f"{' / '.join(output_files)}")
    inner = find_garments(folder)
    if inner:
        msg += (f"; it holds {len(inner)} garment folder(s) ({ids_hint([p.name for p in inner], 3)}): show one "
                f"with `gpdata show {inner[0]} --png OUT.png`, or build them all with `gpdata build {folder} OUT`")
    return msg
