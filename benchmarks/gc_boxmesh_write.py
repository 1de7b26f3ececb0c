"""GarmentCode's own box mesh for pattern-only garments: the 3D side GarmentCodeData ships with every garment.

    ../shared/tools/gc-boxmesh --help >/dev/null   # once: builds GarmentCode's venv (numpy<2)
    PYTHONPATH=../shared/vendor/garmentcode /tmp/gc-boxmesh-venv/bin/python benchmarks/gc_boxmesh_write.py \
        OUT_ROOT ../shared/data/gcd-specs/*/

For every garment folder, runs pygarment's ``BoxMesh(spec, res).load()`` (the mesher GarmentCodeData's
simulator starts from) and writes ``OUT_ROOT/<name>/`` with the spec, design parameters and body measurements
(symlinks), ``<name>_boxmesh.obj`` (welded vertices, texture corners per panel) and
``<name>_sim_segmentation.txt`` (stitch / panel label per welded vertex), the layout of the garmentcode-sim
folders, so gp_data ingests it as a "box" garment. Seams are welded there (a seam vertex sits at the midpoint
of its two panel positions), which the rigid placement of a pattern-only garment does not give.
With GC_PLY=1 it also writes ``<name>_boxmesh.ply`` as GarmentCodeData's storage step does: trimesh's default
load and export of the OBJ (applied to GarmentCode's own OBJ of a shipped drape, it gives that drape's PLY byte
for byte; here the texture coordinates are this script's), about a third of the OBJ's size.

It runs in GarmentCode's own environment, never in gp_data's: pygarment needs numpy<2. The texture corners
are each panel's local coordinates shifted to their minimum (pygarment's own ``vertex_texture``), the panels
side by side, scaled by one global factor into [0, 1] (:func:`_atlas`); gp_data fits the per-panel map anyway.
Each file is written atomically; a folder whose mesh fails is reported (one JSON line, like gc-boxmesh) and
left out. GC_RES sets the resolution in cm (default 1.0, GarmentCodeData's).
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def _atomic_text(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _atlas(texture, sizes) -> np.ndarray:
    """Each panel's texture corners (local coordinates shifted to their minimum), the panels side by side
    in u with a 3 cm gap (islands apart, as in GarmentCode's own atlas),
    all scaled by one factor into [0, 1]."""
    t = np.asarray(texture, dtype=np.float64).reshape(-1, 2).copy()
    at = 0.0
    for a, c in zip(np.cumsum(sizes) - sizes, np.cumsum(sizes)):
        t[a:c, 0] += at
        at = float(t[a:c, 0].max()) + 3.0
    return t / max(float(t.max()), 1e-9)


def _obj_text(vertices, faces_with_texture, t) -> str:
    v = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces_with_texture, dtype=np.int64).reshape(-1, 6) + 1
    lines = [f"v {a!r} {b!r} {c!r}" for a, b, c in v.tolist()]
    lines += [f"vt {a!r} {b!r}" for a, b in t.tolist()]
    lines += ["s 1"] + [f"f {a}/{b} {c}/{d} {e}/{g}" for a, b, c, d, e, g in f.tolist()]
    return "\n".join(lines) + "\n"


def write_box(folder: Path, out_root: Path, res: float) -> dict:
    import pygarment.meshgen.boxmeshgen as bm

    name = folder.name
    spec = folder / f"{name}_specification.json"
    out = out_root / name
    out.mkdir(parents=True, exist_ok=True)
    b = bm.BoxMesh(str(spec), res=res)
    b.load()
    obj = out / f"{name}_boxmesh.obj"
    sizes = np.array([len(b.panels[p].panel_vertices) for p in b.panelNames])
    assert sizes.sum() == len(b.vertex_texture)
    _atomic_text(obj, _obj_text(b.vertices, b.faces_with_texture, _atlas(b.vertex_texture, sizes)))
    if os.environ.get("GC_PLY") == "1":
        import trimesh

        ply, tmp = out / f"{name}_boxmesh.ply", out / f"{name}_boxmesh.ply.tmp"
        trimesh.load(str(obj)).export(str(tmp), file_type="ply")
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, ply)
    seg = [",".join(r) if isinstance(r, list) else str(r) for r in b.stitch_segmentation]
    _atomic_text(out / f"{name}_sim_segmentation.txt", "\n".join(seg) + "\n")
    for suffix in ("_specification.json", "_design_params.yaml", "_body_measurements.yaml"):
        src, dst = folder / f"{name}{suffix}", out / f"{name}{suffix}"
        if src.exists() and not dst.exists():
            dst.symlink_to(src.resolve())
    return {"panels": len(b.panels), "vertices": len(b.vertices)}


def main() -> None:
    if len(sys.argv) < 3 or sys.argv[1] in ("-h", "--help"):
        print(__doc__)
        sys.exit(0 if len(sys.argv) > 1 else 2)
    out_root = Path(sys.argv[1])
    res = float(os.environ.get("GC_RES", "1.0"))
    for folder in map(Path, sys.argv[2:]):
        rec = {"folder": str(folder)}
        t = time.perf_counter()
        try:
            with contextlib.redirect_stdout(io.StringIO()):
                rec.update(status="ok", **write_box(folder, out_root, res))
        except (KeyboardInterrupt, SystemExit):
            raise
        except BaseException as exc:  # pygarment's mesh errors derive from BaseException: report each as data
            rec.update(status="error", error_type=type(exc).__name__, message=str(exc)[:300])
        rec["seconds"] = round(time.perf_counter() - t, 3)
        print(json.dumps(rec), flush=True)


if __name__ == "__main__":
    main()
