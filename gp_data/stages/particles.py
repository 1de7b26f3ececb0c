"""The per-garment pipeline: folder -> garment particles (never raises for bad input).

``process_garment`` chains the stages::

    ingest.load_garment -> remesh.remesh_garment -> lift.lift_samples -> pack.pack_garment
        -> filter.check_layout -> Particles (uv = placement(local), xyz lifted)

and turns every :class:`~gp_data.errors.GarmentError` into a ``failed`` result with its
category, so one bad garment never stops a build.
"""
from __future__ import annotations

import hashlib
import traceback
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from gp_data.config import DEFAULT, BuildConfig
from gp_data.dataset.format import TABLE_LAYOUT, columns_table, particle_table
from gp_data.dataset.io import utf8_text
from gp_data.dataset.writer import write_parquet
from gp_data.errors import BudgetExceeded, GarmentError, classify
from gp_data.pattern import curves
from gp_data.records import Garment, Layout, Particles, Pattern, Samples
from gp_data.stages import ingest, layout_check, lift, pack, remesh
from gp_data.stages.captions import caption_from_file

PANEL_COLUMNS = ("panel", "name", "side", "tree_path", "angle", "tx", "ty", "mirror", "area_cm2", "n_particles",
                 "fallback")


@dataclass(frozen=True)
class GarmentResult:
    """Everything the build records about one garment.

    status : "ok" | "filtered" | "failed"
    category, message : why, for non-ok garments (``filtered``: ``overlap`` / ``out_of_bbox``)
    particles : Particles or None (None for failed garments)
    panels : dict of column -> list, one entry per panel (see :data:`PANEL_COLUMNS`)
    """

    name: str
    status: str
    category: str | None = None
    message: str | None = None
    particles: Particles | None = None
    panels: dict = field(default_factory=dict)
    draped: bool = False
    density_cm2: float = 0.0
    input_hash: str = ""
    caption: str | None = None
    iterations: int = 0
    warnings: tuple[str, ...] = ()
    pattern: Pattern | None = None  # the parsed spec (the build stores its pattern tensor)


def input_files(folder: Path) -> list[Path]:
    """The input files of a garment folder that determine its particles (sorted)."""
    name = folder.name
    keep = ("_specification.json", "_design_params.yaml", "_sim.obj", "_sim.ply", "_boxmesh.obj", "_boxmesh.ply",
            "_sim_segmentation.txt")
    return sorted(p for p in folder.iterdir() if p.is_file() and p.name.startswith(name) and p.name.endswith(keep))


def hash_inputs(folder: Path, max_bytes: float = DEFAULT.max_file_mb * 2**20) -> str:
    """sha256 over (file name suffix, content) of the garment's input files.

    A file larger than ``max_bytes`` enters by its size only (the garment fails as
    ``input_too_large`` anyway; reading it would only cost time). An unreadable
    ``_design_params.yaml`` enters as a marker: it only feeds the caption, whose failure is a
    warning. Any other unreadable input raises ``unreadable`` naming it.
    """
    h = hashlib.sha256()
    name = folder.name
    for p in input_files(folder):
        h.update(p.name[len(name):].encode() + b"\0")
        try:
            size = p.stat().st_size
            if size > max_bytes:
                h.update(b"size:%d" % size)
                continue
            with open(p, "rb") as f:
                for chunk in iter(lambda: f.read(1 << 20), b""):
                    h.update(chunk)
        except OSError as exc:
            if p.name.endswith("_design_params.yaml"):
                h.update(b"unreadable")
                continue
            raise GarmentError("unreadable", f"cannot read input file: {exc.strerror or exc}", file=p) from None
    return h.hexdigest()


def assemble(garment: Garment, samples: Samples, layout: Layout) -> Particles:
    """Apply each panel's placement to its samples' local coordinates -> the particle table."""
    uv = np.empty((len(samples.panel), 2), dtype=np.float64)
    for i, pl in enumerate(layout.placements):
        sel = samples.panel == i
        uv[sel] = pl.apply(samples.local[sel])
    return Particles(
        garment=garment.name,
        uv=uv.astype(np.float32),
        xyz=samples.xyz.astype(np.float32),
        boundary=samples.boundary.astype(bool),
        panel=samples.panel.astype(np.int16),
        draped=garment.draped,
    )


def panel_table(garment: Garment, samples: Samples, layout: Layout) -> dict:
    counts = np.bincount(samples.panel, minlength=len(garment.pattern.panels))
    pls = layout.placements
    return {
        "panel": list(range(len(pls))),
        "name": [p.name for p in garment.pattern.panels],
        "side": [pl.side for pl in pls],
        "tree_path": [pl.tree_path for pl in pls],
        "angle": [float(pl.angle) for pl in pls],
        "tx": [float(pl.tx) for pl in pls],
        "ty": [float(pl.ty) for pl in pls],
        "mirror": [bool(pl.mirror) for pl in pls],
        "area_cm2": [curves.panel_area(p) for p in garment.pattern.panels],
        "n_particles": [int(c) for c in counts],
        "fallback": [bool(pl.fallback) for pl in pls],
    }


def garment_particles(folder: str | Path, config: BuildConfig = DEFAULT):
    """Run every stage on one garment folder; raises GarmentError on bad input.

    Returns
    -------
    garment : Garment
    samples : Samples (lifted)
    layout : Layout
    particles : Particles
    """
    garment = ingest.load_garment(folder, config)
    samples = remesh.remesh_garment(garment, config)
    samples = lift.lift_samples(garment, samples, config)
    layout = pack.pack_garment(garment.pattern, config)
    return garment, samples, layout, assemble(garment, samples, layout)


def process_garment(folder: str | Path, config: BuildConfig = DEFAULT, with_caption: bool = True) -> GarmentResult:
    """:func:`garment_particles` + filtering, with every failure turned into a result row."""
    folder = Path(folder)
    name = folder.name
    try:
        ihash = hash_inputs(folder, config.max_file_mb * 2**20) if folder.is_dir() else ""
    except GarmentError as exc:
        return GarmentResult(name, "failed", exc.category, str(exc))
    except OSError as exc:
        return GarmentResult(name, "failed", "unreadable", f"cannot read garment folder: {exc.strerror or exc} "
                             f"[{folder}]")
    caption, warnings = None, []
    if with_caption:
        try:
            caption = caption_from_file(folder / f"{name}_design_params.yaml")
        except (BudgetExceeded, MemoryError):
            raise  # the garment's time or memory budget ran out here: the garment fails, not the caption
        except Exception as exc:  # noqa: BLE001 -- a caption is a nicety: keep the particles, say why it is missing
            caption = None
            warnings.append(f"no caption: {type(exc).__name__}: {exc} [{folder / f'{name}_design_params.yaml'}]")
    try:
        garment, samples, layout, parts = garment_particles(folder, config)
        status, category, message = layout_check.check_layout(garment.pattern, layout, config)
    except Exception as exc:  # noqa: BLE001 -- bad input and bugs alike become a row, never stop a build
        category, message = classify(exc)
        if category == "internal_error":
            message = f"{traceback.format_exception_only(type(exc), exc)[-1].strip()} [{folder}]"
        return GarmentResult(name, "failed", category, message, input_hash=ihash, caption=caption,
                             warnings=tuple(warnings))
    warnings.extend(ingest.drape_warnings(folder, garment))
    return GarmentResult(
        name=name,
        status="ok" if status == "ok" else "filtered",
        category=None if status == "ok" else category,
        message=None if status == "ok" else message,
        particles=parts,
        panels=panel_table(garment, samples, layout),
        draped=garment.draped,
        density_cm2=float(samples.density_cm2),
        input_hash=ihash,
        caption=caption,
        iterations=layout.iterations,
        warnings=tuple(warnings) + tuple(layout.warnings),
        pattern=garment.pattern,
    )


def write_garment(folder: str | Path, out_dir: str | Path, config: BuildConfig = DEFAULT) -> dict:
    """One garment's ``particles.parquet`` and ``panels.parquet`` in the data-set schemas.

    Returns the summary ``{"garment", "status", "category", "message", "n_particles", "draped"}``
    where status is ``ok`` / ``overlap`` / ``out_of_bbox`` / ``failed``. Files are written for
    filtered garments too (so they can be looked at), never for failed ones.
    """
    r = process_garment(folder, config)
    out = Path(out_dir)
    name = utf8_text(r.name)  # a folder name that is not UTF-8: escapes, as in a build's ids
    if r.particles is not None:
        out.mkdir(parents=True, exist_ok=True)
        p = r.particles
        write_parquet(out / "particles.parquet", particle_table(name, p.panel, p.uv, p.xyz, p.boundary))
        cols = dict(r.panels, garment=[name] * len(r.panels["panel"]))
        write_parquet(out / "panels.parquet", columns_table(cols, "panels"), TABLE_LAYOUT)
    status = r.status if r.status != "filtered" else r.category
    return {"garment": name, "status": status, "category": r.category, "message": utf8_text(r.message),
            "n_particles": 0 if r.particles is None else len(r.particles), "draped": r.draped}


def show_source(folder: str | Path, config: BuildConfig = DEFAULT) -> tuple[str, Particles]:
    """(title, particles) of a raw garment folder, computed with the pipeline."""
    _, _, _, p = garment_particles(folder, config)
    title = f"{utf8_text(p.garment)} ({len(p)} particles{', draped' if p.draped else ', not draped'})"
    return title, p
