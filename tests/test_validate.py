"""gpdata validate: integrity, figures, geometry and recovery on real built data sets.

One data set is built once per module from the shipped fixtures (tests/data: 5 draped
garments + 4 pattern-only garments); every damage test works on its own copy, re-sealed
(sha256 and size updated in dataset.json) where the point is that a content check, not the
checksum, must catch the damage.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from gp_data.analysis.validate import (
    check_integrity,
    garment_geometry,
    read_particles,
    validate_dataset,
)
from gp_data.dataset.format import TABLE_LAYOUT, writer_options
from gp_data.dataset.io import sha256_file, write_json
from gp_data.dataset.writer import write_parquet
from gp_data.geometry import point_triangle_distance, surface_distance

DATA = Path(__file__).resolve().parent / "data"


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> Path:
    from gp_data.config import DEFAULT
    from gp_data.dataset.build import build_dataset

    out = tmp_path_factory.mktemp("validate") / "ds"
    # split_seed 1 puts 3 of the 9 fixtures in val (seed 0: none); the split checks need both splits
    build_dataset(DATA, out, config=DEFAULT.replace(split_seed=1), progress=False)
    return out


@pytest.fixture(scope="module")
def clean_report(built, tmp_path_factory) -> tuple[dict, Path]:
    js = tmp_path_factory.mktemp("validate_json") / "report.json"
    return validate_dataset(built, sample=0, json_path=js, progress=False), js


def _copy(src: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "copy"
    shutil.copytree(src, dst)
    return dst


def _info(ds: Path) -> dict:
    return json.loads((ds / "dataset.json").read_text())


def _reseal(ds: Path, rel: str) -> None:
    """Record the current size and sha256 of ``rel`` in dataset.json (hide the damage from the checksum)."""
    info = _info(ds)
    p = ds / rel
    entries = [info["garments"], info["panels"], *info["shards"]]
    (e,) = [e for e in entries if e["path"] == rel]
    e["bytes"] = p.stat().st_size
    e["sha256"] = sha256_file(p)
    write_json(ds / "dataset.json", info)


def _rewrite_shard(ds: Path, rel: str, fn) -> None:
    """Rewrite a shard row group by row group (same boundaries, same writer settings): fn(table, k) -> table."""
    p = ds / rel
    pf = pq.ParquetFile(p)
    tmp = p.with_name(p.name + ".new")
    with pq.ParquetWriter(tmp, pf.schema_arrow, **writer_options()) as w:
        for k in range(pf.metadata.num_row_groups):
            t = fn(pf.read_row_group(k), k)
            w.write_table(t, row_group_size=t.num_rows)
    tmp.replace(p)


def _failing(report: dict) -> set[str]:
    return {k for k, c in report["integrity"].items() if not c["ok"]}


def _ok_rows(ds: Path) -> list[dict]:
    g = pq.read_table(ds / "garments.parquet").to_pylist()
    return [r for r in g if r["status"] == "ok" and r["n_particles"] > 0]


# ----------------------------------------------------------------------------- clean data set
def test_clean_dataset_passes_every_check(built, clean_report):
    report, js = clean_report
    assert report["ok"] is True
    assert _failing(report) == set()
    expected_checks = {"dataset_json", "files", "shard_schema", "shard_rows", "manifest_schema", "manifest_rows",
                       "counts", "finite", "boundary", "panel_index", "splits", "stats", "patterns", "pattern_outlines"}
    assert set(report["integrity"]) == expected_checks
    assert [f for f in report["failures"] if f["kind"] == "integrity"] == []
    # the JSON on disk is strict JSON and is the returned report
    on_disk = json.loads(js.read_text())
    assert on_disk == json.loads(json.dumps(report))


def test_figures_agree_with_the_manifest(built, clean_report):
    report, _ = clean_report
    info = _info(built)
    g = pq.read_table(built / "garments.parquet").to_pylist()
    ok = [r for r in g if r["status"] == "ok"]
    fig = report["figures"]
    assert fig["garments"]["total"] == len(g) == info["counts"]["garments"]
    assert fig["garments"]["status"] == {k: v for k, v in info["counts"]["status"].items() if v}
    assert fig["garments"]["particles_ok"] == sum(r["n_particles"] for r in ok) == info["counts"]["particles"]
    d = fig["distributions"]
    assert d["particles"]["summary"]["n"] == len(ok)
    assert d["particles"]["summary"]["min"] == min(r["n_particles"] for r in ok)
    assert d["particles"]["summary"]["max"] == max(r["n_particles"] for r in ok)
    assert sum(d["particles"]["hist"]["counts"]) == len(ok)
    assert d["panels"]["summary"]["max"] == max(r["n_panels"] for r in ok)
    assert 0 < d["boundary_fraction"]["summary"]["min"] <= d["boundary_fraction"]["summary"]["max"] < 1
    panels = pq.read_table(built / "panels.parquet").to_pylist()
    dens = [p["n_particles"] / p["area_cm2"] for p in panels]
    assert d["panel_density_per_cm2"]["summary"]["n"] == len(panels)
    assert d["panel_density_per_cm2"]["summary"]["max"] == pytest.approx(max(dens))
    # data-set bbox = extremes of the manifest boxes
    for c in "uvxyz":
        assert fig["bbox"][c][0] == pytest.approx(min(r[f"{c}_min"] for r in ok))
        assert fig["bbox"][c][1] == pytest.approx(max(r[f"{c}_max"] for r in ok))
    assert fig["fallback_panels"]["count"] == sum(p["fallback"] for p in panels)
    # near-bbox: slack is per side, after removing the back offset; every ok garment fits the bbox
    nb = fig["near_bbox"]
    assert nb["slack_cm"]["summary"]["n"] == len(ok)
    assert nb["slack_cm"]["summary"]["min"] >= 0


def test_geometry_and_recovery_on_clean_data(built, clean_report):
    report, _ = clean_report
    geo, rec = report["geometry"], report["recovery"]
    n_ok = len(_ok_rows(built))
    assert geo["garments"] == n_ok  # sample=0: all of them
    assert geo["outlines"] == {"spec": n_ok}  # sources reachable through dataset.json's input_root
    # 5 simulated garments are checked against their draped triangles, 4 pattern-only ones
    # against the rigid placement
    assert geo["surface"] == {"mesh": 5, "rigid": n_ok - 5}
    assert geo["garments_with_problems"] == 0
    assert geo["overlap_pairs"] == 0 and geo["overlap_particles"] == 0 and geo["outside"] == 0
    assert geo["surface_bad"] == 0
    assert geo["surface_max_cm"] < 1e-3  # lifted points are exact barycentric points (float32)
    assert geo["outside_max_cm"] < 0.05
    assert rec["garments"] == n_ok and rec["errors"] == 0
    assert rec["panel_acc"] == 1.0
    assert rec["panel_iou"] > 0.8
    assert [f for f in report["failures"] if f["kind"] != "integrity"] == []


def test_sample_is_seeded_and_sources_optional(built, tmp_path):
    a = validate_dataset(built, sample=3, seed=1, progress=False, source_root=tmp_path)  # no sources there
    b = validate_dataset(built, sample=3, seed=1, progress=False, source_root=tmp_path)
    names = [g["garment"] for g in a["garments"]]
    assert names == [g["garment"] for g in b["garments"]] and len(names) == 3
    assert a["geometry"]["outlines"] == {"particles": 3}  # alpha shapes of the particles
    assert a["geometry"]["surface"] == {"None": 3}
    assert a["geometry"]["overlap_pairs"] == 0 and a["geometry"]["overlap_particles"] == 0
    assert a["ok"] is True
    ga = {k: v for k, v in a["geometry"].items() if k != "seconds"}
    gb = {k: v for k, v in b["geometry"].items() if k != "seconds"}
    assert ga == gb and a["recovery"] == b["recovery"]
    c = validate_dataset(built, sample=3, seed=2, progress=False, source_root=tmp_path)
    assert c["geometry"]["garments"] == 3


# ----------------------------------------------------------------------------- damaged copies
def test_missing_dataset_json(built, tmp_path):
    ds = _copy(built, tmp_path)
    (ds / "dataset.json").unlink()
    r = validate_dataset(ds, sample=1, progress=False)
    assert r["ok"] is False
    assert not r["integrity"]["dataset_json"]["ok"]
    assert "dataset.json" in r["integrity"]["dataset_json"]["message"]


def test_truncated_shard(built, tmp_path):
    ds = _copy(built, tmp_path)
    rel = _info(ds)["shards"][0]["path"]
    data = (ds / rel).read_bytes()
    (ds / rel).write_bytes(data[: len(data) // 2])
    r = validate_dataset(ds, sample=1, progress=False)
    assert r["ok"] is False
    msg = r["integrity"]["files"]["message"]
    assert not r["integrity"]["files"]["ok"]
    assert rel in msg and "truncated" in msg and str(len(data) // 2) in msg
    assert not r["integrity"]["shard_schema"]["ok"] and rel in r["integrity"]["shard_schema"]["message"]


def test_flipped_byte_in_shard(built, tmp_path):
    ds = _copy(built, tmp_path)
    rel = _info(ds)["shards"][0]["path"]
    p = ds / rel
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x01
    p.write_bytes(bytes(data))
    r = validate_dataset(ds, sample=1, progress=False)
    assert r["ok"] is False
    assert not r["integrity"]["files"]["ok"]
    assert rel in r["integrity"]["files"]["message"] and "sha256" in r["integrity"]["files"]["message"]


def test_deleted_manifest_row(built, tmp_path):
    ds = _copy(built, tmp_path)
    g = pq.read_table(ds / "garments.parquet")
    rows = g.to_pylist()
    victim = [r for r in rows if r["status"] == "ok"][2]["garment"]
    keep = pa.array([r["garment"] != victim for r in rows])
    write_parquet(ds / "garments.parquet", g.filter(keep), TABLE_LAYOUT)
    _reseal(ds, "garments.parquet")
    r = validate_dataset(ds, sample=1, progress=False)
    assert r["ok"] is False
    mr = r["integrity"]["manifest_rows"]
    assert not mr["ok"] and victim in mr["message"] and "unaccounted" in mr["message"]
    assert r["integrity"]["files"]["ok"]  # resealed: only the content checks can see it
    assert any(f["garment"] == victim and f["check"] == "manifest_rows" for f in r["failures"])


def test_nan_in_shard_is_caught_by_the_finite_check_only(built, tmp_path):
    ds = _copy(built, tmp_path)
    rel = _info(ds)["shards"][0]["path"]
    victim = _ok_rows(ds)[1]
    # a boundary particle: the outline check (sample 0: every garment) must not trip over it either
    b = pq.read_table(ds / rel, columns=["boundary"]).column("boundary").to_numpy(zero_copy_only=False)
    row = victim["row_offset"] + int(np.flatnonzero(b[victim["row_offset"]:])[0])
    starts = np.cumsum([0] + [pq.ParquetFile(ds / rel).metadata.row_group(k).num_rows
                              for k in range(pq.ParquetFile(ds / rel).metadata.num_row_groups)])

    def poke(t, k):
        if not (starts[k] <= row < starts[k + 1]):
            return t
        u = t.column("u").to_numpy().copy()
        u[row - starts[k]] = np.nan
        return t.set_column(t.schema.get_field_index("u"), t.schema.field("u"), pa.array(u, pa.float32()))

    _rewrite_shard(ds, rel, poke)
    _reseal(ds, rel)
    r = validate_dataset(ds, sample=0, progress=False)
    assert r["ok"] is False
    assert _failing(r) == {"finite"}
    msg = r["integrity"]["finite"]["message"]
    assert victim["garment"] in msg and "NaN" in msg and "u" in msg and str(row) in msg


def test_non_contiguous_rows(built, tmp_path):
    ds = _copy(built, tmp_path)
    rel = _info(ds)["shards"][0]["path"]
    a, b = _ok_rows(ds)[:2]
    assert b["row_offset"] == a["row_offset"] + a["n_particles"]
    pf = pq.ParquetFile(ds / rel)
    assert pf.metadata.num_row_groups == 1  # the fixture set is small: one row group

    def swap(t, k):
        idx = np.arange(t.num_rows)
        i, j = a["row_offset"] + 1, b["row_offset"]  # a row of b moves into a's run
        idx[i], idx[j] = idx[j], idx[i]
        return t.take(pa.array(idx))

    _rewrite_shard(ds, rel, swap)
    _reseal(ds, rel)
    r = validate_dataset(ds, sample=1, progress=False)
    mr = r["integrity"]["manifest_rows"]
    assert r["ok"] is False and not mr["ok"]
    assert "not contiguous" in mr["message"] and a["garment"] in mr["message"]


def test_bad_panel_index(built, tmp_path):
    ds = _copy(built, tmp_path)
    rel = _info(ds)["shards"][0]["path"]
    victim = _ok_rows(ds)[0]

    def poke(t, k):
        p = t.column("panel").to_numpy().copy()
        p[victim["row_offset"]] = victim["n_panels"]  # one past the last panel
        return t.set_column(t.schema.get_field_index("panel"), t.schema.field("panel"), pa.array(p, pa.int16()))

    _rewrite_shard(ds, rel, poke)
    _reseal(ds, rel)
    r = validate_dataset(ds, sample=1, progress=False)
    pi = r["integrity"]["panel_index"]
    assert r["ok"] is False and not pi["ok"]
    assert victim["garment"] in pi["message"] and f"[0, {victim['n_panels']})" in pi["message"]


def test_identical_inputs_across_splits(built, tmp_path):
    ds = _copy(built, tmp_path)
    g = pq.read_table(ds / "garments.parquet")
    rows = g.to_pylist()
    tr = [r for r in rows if r["split"] == "train"]
    va = [r for r in rows if r["split"] == "val"]
    assert tr and va, "the fixture build must have both splits"
    hashes = [r["input_hash"] if r["garment"] != va[0]["garment"] else tr[0]["input_hash"] for r in rows]
    g = g.set_column(g.schema.get_field_index("input_hash"), g.schema.field("input_hash"),
                     pa.array(hashes, pa.string()))
    write_parquet(ds / "garments.parquet", g, TABLE_LAYOUT)
    _reseal(ds, "garments.parquet")
    r = validate_dataset(ds, sample=1, progress=False)
    sp = r["integrity"]["splits"]
    assert r["ok"] is False and _failing(r) == {"splits"}
    assert "identical inputs" in sp["message"] and va[0]["garment"] in sp["message"]


def test_tampered_stats(built, tmp_path):
    ds = _copy(built, tmp_path)
    info = _info(ds)
    info["stats"]["std"][3] *= 1.001  # y
    write_json(ds / "dataset.json", info)
    r = validate_dataset(ds, sample=1, progress=False)
    assert r["ok"] is False and _failing(r) == {"stats"}
    assert "stats.std[y]" in r["integrity"]["stats"]["message"]


def test_many_shards_and_a_missing_one(tmp_path):
    from gp_data.config import DEFAULT
    from gp_data.dataset.build import build_dataset

    ds = tmp_path / "ds"
    build_dataset(DATA / "specs", ds, config=DEFAULT.replace(shard_rows=2500), progress=False)
    info = _info(ds)
    assert len(info["shards"]) >= 3  # each garment closes a shard: the per-shard bookkeeping is exercised
    r = validate_dataset(ds, sample=0, progress=False)
    assert r["ok"] is True, {k: c for k, c in r["integrity"].items() if not c["ok"]}
    assert r["geometry"]["garments"] == info["counts"]["status"]["ok"]
    rel = info["shards"][1]["path"]
    (ds / rel).unlink()
    r = validate_dataset(ds, sample=1, progress=False)
    assert r["ok"] is False
    assert f"{rel} is missing" in r["integrity"]["files"]["message"]
    assert rel in r["integrity"]["manifest_rows"]["message"] and "could not be checked" in \
        r["integrity"]["manifest_rows"]["message"]


def test_integrity_pass_alone(built):
    checks, failures, state = check_integrity(built)
    assert all(c["ok"] for c in checks.values()) and failures == []
    panels = pq.read_table(built / "panels.parquet")
    # per-panel counts from the shards equal panels.parquet's
    assert np.array_equal(state.panel_count, panels.column("n_particles").to_numpy())


# ----------------------------------------------------------------------------- geometry checks can fail
def _garment_inputs(built, k=0):
    _, _, state = check_integrity(built)
    m = state.manifest
    i = int(np.flatnonzero((m.status == "ok") & np.array([s is not None for s in m.shard]))[k])
    parts = read_particles(built, m, i, {})
    prow = sorted((p for p in pq.read_table(built / "panels.parquet").to_pylist() if p["garment"] == m.garment[i]),
                  key=lambda p: p["panel"])
    src = pq.read_table(built / "garments.parquet").to_pylist()[i]["source"]
    folder = Path(state.info["input_root"]) / src
    return parts, prow, state.config, folder, float(m.table.column("density_cm2")[i].as_py())


@pytest.mark.parametrize("with_sources", [True, False])
def test_geometry_detects_a_misplaced_panel(built, with_sources):
    parts, prow, config, folder, dens = _garment_inputs(built, 4)  # a draped garment (sorted after rand_03...)
    assert folder.name in {p.name for p in (DATA / "sim").iterdir()}
    clean = garment_geometry(parts.uv, parts.xyz, parts.boundary, parts.panel, prow, config,
                             folder if with_sources else None, dens, recovery=False)
    assert clean["problems"] == []
    uv = parts.uv.astype(np.float64).copy()
    sel0, sel1 = parts.panel == 0, parts.panel == 1
    # move panel 0 so its centre sits on panel 1's centre: an overlap and, against the
    # stored placement, particles outside their outline
    uv[sel0] += uv[sel1].mean(axis=0) - uv[sel0].mean(axis=0)
    bad = garment_geometry(uv, parts.xyz, parts.boundary, parts.panel, prow, config,
                           folder if with_sources else None, dens, recovery=False)
    if with_sources:
        assert bad["outside"] > 0.5 * sel0.sum()
        assert bad["overlap_particles"] > 0
    else:
        assert [0, 1] in [p[:2] for p in bad["overlap_pairs"]] or bad["overlap_particles"] > 0
    assert bad["problems"]


def test_geometry_detects_lifted_points_off_the_surface(built):
    parts, prow, config, folder, dens = _garment_inputs(built, 4)
    xyz = parts.xyz.astype(np.float64).copy()
    sel = np.flatnonzero(parts.panel == 0)[:10]
    # push along an axis by 1 cm: a point of a smooth drape cannot stay on the surface
    xyz[sel] += np.array([0.0, 0.0, 1.0])
    out = garment_geometry(parts.uv, xyz, parts.boundary, parts.panel, prow, config, folder, dens,
                           recovery=False)
    assert out["surface"] == "mesh"
    assert 1 <= out["surface_bad"] <= 10
    assert out["surface_max_cm"] > 0.05


# ----------------------------------------------------------------------------- point-triangle distance
def test_point_triangle_distance_exact():
    rng = np.random.default_rng(0)
    n = 400
    a, b, c = rng.normal(size=(3, n, 3))
    normal = np.cross(b - a, c - a)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    # points above the interior: distance is the offset along the normal
    w = rng.dirichlet([1, 1, 1], size=n)
    inside = w[:, :1] * a + w[:, 1:2] * b + w[:, 2:] * c
    off = rng.uniform(-2, 2, size=n)
    d = point_triangle_distance(inside + off[:, None] * normal, a, b, c)
    np.testing.assert_allclose(d, np.abs(off), atol=1e-9)
    # arbitrary points: never above a dense barycentric sampling of the triangle, and close to it
    p = rng.normal(scale=2, size=(n, 3))
    d = point_triangle_distance(p, a, b, c)
    k = 60
    i, j = np.meshgrid(np.arange(k + 1), np.arange(k + 1), indexing="ij")
    m = (i + j) <= k
    u, v = i[m] / k, j[m] / k
    best = np.full(n, np.inf)
    for uu, vv in zip(u, v):
        q = a + uu * (b - a) + vv * (c - a)
        best = np.minimum(best, np.linalg.norm(p - q, axis=1))
    assert np.all(d <= best + 1e-9)
    edge = np.max(np.linalg.norm(np.stack([b - a, c - a, c - b]), axis=2), axis=0)
    assert np.all(best - d <= edge / k + 1e-9)


def test_surface_distance_on_a_grid_mesh():
    # a 20 x 20 cm sheet z = 0 (1 cm quads, 2 triangles each), points at known heights
    g = np.arange(21, dtype=np.float64)
    x, y = np.meshgrid(g, g, indexing="ij")
    verts = np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])
    idx = np.arange(21 * 21).reshape(21, 21)
    q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], axis=-1).reshape(-1, 4)
    faces = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(0, 20, 300), rng.uniform(0, 20, 300), rng.uniform(-3, 3, 300)])
    np.testing.assert_allclose(surface_distance(pts, verts, faces), np.abs(pts[:, 2]), atol=1e-9)
    out = np.array([[25.0, 10.0, 0.0]])  # 5 cm beyond the edge x = 20
    np.testing.assert_allclose(surface_distance(out, verts, faces), [5.0], atol=1e-9)


# ----------------------------------------------------------------------------- HTML (content)
def test_html_report_is_self_contained_and_lists_failures(built, tmp_path):
    import base64
    import re

    ds = _copy(built, tmp_path)
    g = pq.read_table(ds / "garments.parquet")
    victim = next(r for r in g.to_pylist() if r["status"] == "ok")["garment"]
    write_parquet(ds / "garments.parquet", g.filter(pa.array([r != victim for r in
                                                                      g.column("garment").to_pylist()])),
                         TABLE_LAYOUT)
    _reseal(ds, "garments.parquet")
    html = tmp_path / "r.html"
    r = validate_dataset(ds, sample=2, html=html, progress=False, thumbnails=2)
    text = html.read_text()
    assert "INVALID" in text and victim in text and "unaccounted" in text
    srcs = re.findall(r'<img src="([^"]*)"', text)
    assert len(srcs) >= 2 + 2 + 5  # thumbnails (random + worst) and the histograms
    for s in srcs:
        assert s.startswith("data:image/png;base64,")
        assert base64.b64decode(s.split(",", 1)[1])[:8] == b"\x89PNG\r\n\x1a\n"
    assert not re.search(r'(src|href)="(https?:|//|file:)', text)  # nothing external
    assert r["ok"] is False
