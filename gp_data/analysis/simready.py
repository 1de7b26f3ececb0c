"""Simulation readiness without a simulator: the share of sewing patterns GarmentCode's box mesher accepts.

GarmentCode's own box mesher (pygarment ``BoxMesh(spec).load()``: every panel triangulated, every
stitch matched) is the judge; it runs as the external tool ``gc-boxmesh`` (its own venv, numpy < 2)
and is never imported. The paper's SSR also drapes the mesh in GarmentCode's simulator, which is out
of reach on CPU at scale: this share is an upper bound of SSR.
"""
from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path


def find_mesher() -> Path | None:
    """``$GP_DATA_BOXMESH``, else ``../shared/tools/gc-boxmesh`` beside the repository; None when absent."""
    env = os.environ.get("GP_DATA_BOXMESH")
    cands = [Path(env)] if env else []
    cands.append(Path(__file__).resolve().parents[3] / "shared" / "tools" / "gc-boxmesh")
    return next((p for p in cands if p.is_file() and os.access(p, os.X_OK)), None)


def spec_files(source: str | Path) -> list[Path]:
    """The ``*_specification.json`` files of a folder (recursively) or the file itself."""
    p = Path(source)
    if p.is_dir():
        return sorted(f for f in p.rglob("*_specification.json") if not f.name.startswith("."))
    return [p] if p.name.endswith("_specification.json") else []


def mesher_share(specs: list[Path], mesher: Path | None = None, timeout_s: float = 3600.0) -> dict:
    """Run the box mesher on ``specs``.

    Returns
    -------
    dict: ``boxmesh_ok`` (share accepted, NaN without specs), ``boxmesh_n``, ``boxmesh_errors``
    ({error type: count}); empty when no mesher is available.
    """
    mesher = mesher or find_mesher()
    if mesher is None or not specs:
        return {}
    out = subprocess.run([str(mesher), *map(str, specs)], capture_output=True, text=True, timeout=timeout_s,
                         check=False)
    rows = [json.loads(x) for x in out.stdout.splitlines() if x.startswith("{")]
    errors: dict[str, int] = {}
    for r in rows:
        if r.get("status") != "ok":
            errors[r.get("error_type") or "unknown"] = errors.get(r.get("error_type") or "unknown", 0) + 1
    ok = sum(r.get("status") == "ok" for r in rows)
    return {"boxmesh_ok": ok / len(specs), "boxmesh_n": len(specs), "boxmesh_errors": errors}
