"""Data sets for the gp_data.train tests and benchmarks, made from the real fixtures in tests/data/sim.

``make_dataset(out_dir, max_points=...)`` runs the real builder (``gp_data.dataset.build.build_dataset``)
on the draped fixtures. ``write_dataset(out_dir, sim_garments(...))`` writes a ``gp_data/1`` data
set (docs/dataset-format.md) directly from the fixtures' ``_sim.obj`` geometry (xyz = vertices in cm,
(u, v) = texture coordinates × 100, no boundary, one panel), in layouts the builder does not
produce: many copies (loader benchmark), fixed row groups that garments straddle (reader tests).

Import the fixtures into a test module with ``pytest_plugins = ["conftest_train"]``; pytest only
auto-loads ``conftest.py``.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gp_data.dataset.format import arrow_schema

SIM_ROOT = Path(__file__).resolve().parent / "data" / "sim"

PARTICLE_SCHEMA = arrow_schema("particles")  # the one particle schema


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _caption(folder: Path) -> str | None:
    """A short caption from the garment's design parameters (meta: upper / bottom / waistband)."""
    import yaml

    files = list(folder.glob("*_design_params.yaml"))
    if not files:
        return None
    meta = (yaml.safe_load(files[0].read_text()) or {}).get("design", {}).get("meta", {})
    words = []
    for key in ("upper", "wb", "bottom"):
        v = (meta.get(key) or {}).get("v")
        if v:
            words.append(str(v).lower())
    return " with ".join(words) if words else None


def sim_garments(sim_root: Path = SIM_ROOT, max_points: int | None = None, copies: int = 1) -> list[dict]:
    """Particles of the real draped fixtures: xyz = sim.obj vertices, (u, v) = texture coords × 100 (cm).

    Parameters
    ----------
    max_points : int, optional
        Keep every k-th vertex, k = ceil(n / max_points), so at most ``max_points`` remain (like the
        builder, which meets its cap by coarsening; counts stay garment-dependent).
    copies : int
        Repeat each garment this many times (names suffixed ``_cK``), for loader benchmarks.
    """
    import trimesh

    out = []
    for folder in sorted(p for p in sim_root.iterdir() if p.is_dir()):
        name = folder.name
        mesh = trimesh.load(folder / f"{name}_sim.obj", process=False, maintain_order=True)
        xyz = np.asarray(mesh.vertices, dtype=np.float32)
        uv = np.asarray(mesh.visual.uv, dtype=np.float32) * 100.0
        if max_points is not None and len(xyz) > max_points:
            stride = -(-len(xyz) // max_points)
            xyz, uv = xyz[::stride], uv[::stride]
        caption = _caption(folder)
        for c in range(copies):
            out.append(
                {
                    "garment": name if copies == 1 else f"{name}_c{c:04d}",
                    "source": name,
                    "uv": uv,
                    "xyz": xyz,
                    "boundary": np.zeros(len(xyz), dtype=bool),
                    "caption": caption,
                    "input_hash": hashlib.sha256(name.encode()).hexdigest(),
                }
            )
    return out


def _split(name: str, val_fraction: float) -> str:
    h = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")
    return "val" if (h % 10_000) < val_fraction * 10_000 else "train"


def write_dataset(out_dir: Path, garments: list[dict], garments_per_group: int = 8,
                  shard_rows: int = 4_000_000, val_fraction: float = 0.1, input_root: str = "",
                  row_group_rows: int | None = None, max_group_rows: int | None = None,
                  compression_level: int | None = None, byte_stream_split: bool = False) -> Path:
    """Write ``garments`` (dicts from :func:`sim_garments`) as a ``gp_data/1`` data set; returns ``out_dir``.

    Row groups hold ``garments_per_group`` whole garments; with ``max_group_rows``, as many whole
    garments as fit that many rows (the builder's layout: 65536, zstd level 9, byte-stream-split
    floats); with ``row_group_rows``, a fixed number of rows (garments then straddle groups).
    """
    from gp_data.config import BuildConfig

    out_dir = Path(out_dir)
    (out_dir / "particles").mkdir(parents=True, exist_ok=True)
    garments = sorted(garments, key=lambda g: g["garment"])
    shards, shard_of, offset_of = [], {}, {}
    cur: list[dict] = []

    def flush():
        if not cur:
            return
        k = len(shards)
        rel = f"particles/part-{k:05d}.parquet"
        path = out_dir / rel
        tmp = path.with_suffix(".tmp")
        if row_group_rows:
            groups = [cur]
        elif max_group_rows:
            groups, rows = [[]], 0
            for g in cur:
                if groups[-1] and rows + len(g["xyz"]) > max_group_rows:
                    groups.append([])
                    rows = 0
                groups[-1].append(g)
                rows += len(g["xyz"])
        else:
            groups = [cur[i:i + garments_per_group] for i in range(0, len(cur), garments_per_group)]
        opts = {"compression": "zstd", "compression_level": compression_level}
        if byte_stream_split:
            opts.update(use_byte_stream_split=list("uvxyz"), use_dictionary=False, data_page_version="2.0")
        with pq.ParquetWriter(tmp, PARTICLE_SCHEMA, **opts) as w:
            for group in groups:
                n = [len(g["xyz"]) for g in group]
                cols = {
                    "garment": pa.array(np.repeat([g["garment"] for g in group], n)),
                    "panel": pa.array(np.zeros(sum(n), np.int16)),
                }
                uv = np.concatenate([g["uv"] for g in group])
                xyz = np.concatenate([g["xyz"] for g in group])
                for j, c in enumerate("uv"):
                    cols[c] = pa.array(uv[:, j])
                for j, c in enumerate("xyz"):
                    cols[c] = pa.array(xyz[:, j])
                cols["boundary"] = pa.array(np.concatenate([g["boundary"] for g in group]))
                w.write_table(pa.table(cols, schema=PARTICLE_SCHEMA), row_group_size=row_group_rows or sum(n))
        os.replace(tmp, path)
        rows = 0
        for g in cur:
            shard_of[g["garment"]] = rel
            offset_of[g["garment"]] = rows
            rows += len(g["xyz"])
        shards.append({"path": rel, "rows": rows, "bytes": path.stat().st_size, "sha256": _sha256(path)})
        cur.clear()

    rows = 0
    for g in garments:
        if cur and rows + len(g["xyz"]) > shard_rows:
            flush()
            rows = 0
        cur.append(g)
        rows += len(g["xyz"])
    flush()

    recs = []
    for g in garments:
        uv, xyz = g["uv"], g["xyz"]
        recs.append({
            "garment": g["garment"], "source": g["source"], "status": "ok", "category": None, "message": None,
            "shard": shard_of[g["garment"]], "row_offset": offset_of[g["garment"]],
            "n_particles": len(xyz), "n_boundary": int(g["boundary"].sum()), "n_panels": 1, "draped": True,
            "u_min": uv[:, 0].min(), "u_max": uv[:, 0].max(), "v_min": uv[:, 1].min(), "v_max": uv[:, 1].max(),
            "x_min": xyz[:, 0].min(), "x_max": xyz[:, 0].max(), "y_min": xyz[:, 1].min(),
            "y_max": xyz[:, 1].max(), "z_min": xyz[:, 2].min(), "z_max": xyz[:, 2].max(),
            "density_cm2": 0.0, "split": _split(g["garment"], val_fraction), "input_hash": g["input_hash"],
            "caption": g["caption"],
        })
    f32 = pa.float32()
    gschema = pa.schema(
        [("garment", pa.string()), ("source", pa.string()), ("status", pa.string()), ("category", pa.string()),
         ("message", pa.string()), ("shard", pa.string()), ("row_offset", pa.int64()),
         ("n_particles", pa.int32()), ("n_boundary", pa.int32()), ("n_panels", pa.int32()),
         ("draped", pa.bool_())]
        + [(f"{c}_{m}", f32) for c in "uvxyz" for m in ("min", "max")]
        + [("density_cm2", f32), ("split", pa.string()), ("input_hash", pa.string()), ("caption", pa.string())]
    )
    gtab = pa.Table.from_pylist(recs, schema=gschema)
    pq.write_table(gtab, out_dir / "garments.parquet.tmp")
    os.replace(out_dir / "garments.parquet.tmp", out_dir / "garments.parquet")
    ptab = pa.table({
        "garment": [g["garment"] for g in garments], "panel": pa.array(np.zeros(len(garments), np.int16)),
        "name": ["whole"] * len(garments), "side": ["front"] * len(garments),
        "tree_path": ["root"] * len(garments), "angle": np.zeros(len(garments)),
        "tx": np.zeros(len(garments)), "ty": np.zeros(len(garments)), "mirror": np.zeros(len(garments), bool),
        "area_cm2": np.zeros(len(garments)),
        "n_particles": pa.array([len(g["xyz"]) for g in garments], pa.int32()),
    })
    pq.write_table(ptab, out_dir / "panels.parquet.tmp")
    os.replace(out_dir / "panels.parquet.tmp", out_dir / "panels.parquet")

    train = [g for g, r in zip(garments, recs) if r["split"] == "train"] or garments
    allp = np.concatenate(
        [np.column_stack([g["uv"], g["xyz"], g["boundary"]]).astype(np.float64) for g in train])
    splits = [r["split"] for r in recs]
    manifest = {
        "format": "gp_data/1",
        "config": BuildConfig().to_dict(),
        "input_root": str(input_root),
        "counts": {"garments": len(garments), "status": {"ok": len(garments)}, "category": {},
                   "split": {s: splits.count(s) for s in sorted(set(splits))}},
        "stats": {"columns": ["u", "v", "x", "y", "z", "boundary"], "mean": allp.mean(0).tolist(),
                  "std": allp.std(0).tolist(), "min": allp.min(0).tolist(), "max": allp.max(0).tolist(),
                  "split": "train", "n_particles": len(allp)},
        "shards": shards,
        "garments": {"path": "garments.parquet", "sha256": _sha256(out_dir / "garments.parquet")},
        "panels": {"path": "panels.parquet", "sha256": _sha256(out_dir / "panels.parquet")},
    }
    tmp = out_dir / "dataset.json.tmp"
    tmp.write_text(json.dumps(manifest, indent=2))
    os.replace(tmp, out_dir / "dataset.json")
    return out_dir


def make_dataset(out_dir: Path, max_points: int = 512) -> Path:
    """``gpdata build`` of the 5 draped fixtures with at most ``max_points`` particles each (at least
    4 must come out ok: the 9-panel skirt cannot be coarsened below ~256)."""
    from gp_data.config import BuildConfig
    from gp_data.dataset.build import build_dataset

    build_dataset(SIM_ROOT, out_dir, config=BuildConfig(max_particles=max_points), jobs=1)
    ok = len(pq.read_table(Path(out_dir) / "garments.parquet", filters=[("status", "=", "ok")]))
    if ok < 4:
        raise RuntimeError(f"the builder made only {ok} ok garments of the fixtures at max_points={max_points}")
    return Path(out_dir)


@pytest.fixture(scope="session")
def train_dataset(tmp_path_factory) -> Path:
    """Session data set: the 5 real draped fixtures, <= 256 particles each."""
    return make_dataset(tmp_path_factory.mktemp("gpf_data") / "ds", max_points=256)


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """One intra-op torch thread for a test module that imports this fixture: on a shared 2-core
    box two threads spin against other processes (measured: 316 s instead of 26 s under load).
    (Registered as a plugin by the train tests, it then applies to every module: harmless.)"""
    try:
        import torch
    except ImportError:  # the train extra is not installed
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
