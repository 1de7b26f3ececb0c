"""Particles -> panels recovery (the paper's Delaunay baseline) and its Panel Acc / IoU scores.

Particles come from real specifications: either our own pipeline
(``gp_data.stages.particles.garment_particles``) or, independently of it, a quality mesh of every
panel's exact outline made here with ``triangle`` (outline samples flagged as boundary),
panels laid side by side with a gap.
"""
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import shapely
import triangle
from conftest import SIM_FIXTURES, SPEC_FIXTURES, shared_dir, spec_file

from gp_data.errors import GarmentError
from gp_data.pattern import recover as R
from gp_data.pattern.curves import panel_area, panel_outline
from gp_data.pattern.spec import load_pattern

FOLDERS = SIM_FIXTURES + SPEC_FIXTURES


def mesh_particles(pattern, spacing=2.5, gap=6.0):
    """Quality-mesh particles of every panel, panels placed in a row ``gap`` cm apart.

    Returns uv (n, 2), boundary (n,), panel (n,), truth polygons (exact outlines, shifted).
    """
    uvs, bs, pid, truth = [], [], [], []
    x0 = 0.0
    for i, panel in enumerate(pattern.panels):
        pts, _ = panel_outline(panel, spacing)
        fine, _ = panel_outline(panel, 0.25)
        m = len(pts)
        seg = np.stack([np.arange(m), (np.arange(m) + 1) % m], 1)
        area = np.sqrt(3) / 4 * spacing**2
        t = triangle.triangulate({"vertices": pts, "segments": seg}, f"pq25a{area:.4f}Q")
        shift = np.array([x0 - fine[:, 0].min(), -fine[:, 1].min()])
        x0 += np.ptp(fine[:, 0]) + gap
        uvs.append(t["vertices"] + shift)
        bs.append(t["vertex_markers"].ravel().astype(bool))
        pid.append(np.full(len(t["vertices"]), i))
        truth.append(shapely.make_valid(shapely.Polygon(fine + shift)))
    return np.concatenate(uvs), np.concatenate(bs), np.concatenate(pid), truth


def _pipeline():
    try:
        from gp_data.stages.particles import garment_particles
    except ImportError as exc:  # the particle pipeline is optional for these tests
        pytest.skip(f"particle pipeline not available: {exc}")
    return garment_particles


# ----------------------------------------------------------------------------- clustering
def test_clustering_separates_blobs_and_drops_noise():
    rng = np.random.default_rng(0)
    a = rng.random((200, 2)) * 10
    b = rng.random((150, 2)) * 10 + [30, 0]
    lone = np.array([[100.0, 100.0], [100.5, 100.0]])  # 2 particles: below min_points
    uv = np.concatenate([a, b, lone])
    lab = R.cluster_particles(uv, radius=3.0, min_points=3)
    assert np.all(lab[:200] == 0) and np.all(lab[200:350] == 1) and np.all(lab[350:] == -1)
    # numbering follows first occurrence, whatever the input order
    lab2 = R.cluster_particles(uv[::-1], radius=3.0, min_points=3)
    assert lab2[0] == -1 and lab2[2] == 0 and lab2[-1] == 1


def test_spacing_is_the_median_nearest_neighbour_distance():
    g = np.stack(np.meshgrid(np.arange(10.0), np.arange(7.0)), -1).reshape(-1, 2) * 2.5
    assert R.estimate_spacing(g) == pytest.approx(2.5)
    assert R.estimate_spacing(np.concatenate([g, g])) == pytest.approx(2.5)  # duplicates ignored


# ----------------------------------------------------------------------------- recovery
@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_recovers_meshed_real_panels(folder):
    pat = load_pattern(spec_file(folder))
    uv, b, _, truth = mesh_particles(pat)
    rec = R.recover_panels(uv, b)
    s = R.score_recovery(rec, truth)
    assert s["panel_count_ok"], (s["n_recovered"], s["n_truth"])
    # recovery matches every panel with its own region (the Hungarian match is the identity
    # here: panels are laid out in order), and each region is close to the exact outline
    assert np.array_equal(s["match"], np.arange(len(truth)))
    assert s["ious"].min() > 0.88 and s["iou_mean"] > 0.97, s["ious"]


@pytest.mark.parametrize("folder", FOLDERS, ids=lambda p: p.name)
def test_recovers_pipeline_particles(folder):
    garment_particles = _pipeline()
    garment, _, layout, parts = garment_particles(folder)
    rec = R.recover_panels(parts.uv, parts.boundary)
    s = R.score_recovery(rec, R.truth_polygons(garment.pattern, layout))
    assert s["panel_count_ok"]
    assert s["iou_mean"] > 0.95, s["ious"]
    # every recovered panel is the region of the particles of one true panel
    lab = R.recover_triangles(parts.uv, parts.boundary)[2]
    for c in range(len(rec)):
        assert len(np.unique(parts.panel[lab == c])) == 1


def test_outline_rule_beats_the_paper_rule_on_strips_and_darts():
    # a 2 cm x 40 cm strip (no room for interior particles) and a panel with a narrow dart
    strip = np.array([[0, 0], [40, 0], [40, 2], [0, 2]], float)
    dart = np.array([[50, 0], [60, 0], [61.5, 25], [63, 0], [75, 0], [75, 30], [50, 30]], float)  # 37.5 cm^2 dart
    uvs, bs, truth = [], [], []
    for poly in (strip, dart):
        seg_pts = []
        for k in range(len(poly)):  # outline samples every <= 2.5 cm, corners exact
            p, q = poly[k], poly[(k + 1) % len(poly)]
            n = max(1, int(np.ceil(np.linalg.norm(q - p) / 2.5)))
            seg_pts.append(p + (q - p) * (np.arange(n) / n)[:, None])
        pts = np.concatenate(seg_pts)
        m = len(pts)
        t = triangle.triangulate({"vertices": pts, "segments": np.stack([np.arange(m), (np.arange(m) + 1) % m], 1)},
                                 "pq25a2.7Q")
        uvs.append(t["vertices"])
        bs.append(t["vertex_markers"].ravel().astype(bool))
        truth.append(shapely.Polygon(poly))
    uv, b = np.concatenate(uvs), np.concatenate(bs)
    ours = R.score_recovery(R.recover_panels(uv, b), truth)
    paper = R.score_recovery(R.recover_panels(uv, b, config=R.RecoverConfig(boundary_rule="paper")), truth)
    long_ = R.score_recovery(R.recover_panels(uv, b, config=R.RecoverConfig(boundary_rule="long")), truth)
    assert ours["ious"][0] > 0.95 and paper["ious"][0] < 0.05  # the paper's rule erases the strip
    assert long_["ious"][1] < 0.965  # "long" fills most of the dart (IoU 0.95 if entirely) ...
    assert ours["ious"][1] > long_["ious"][1] + 0.025 and ours["ious"][1] > 0.985  # ... "outline" opens it


def test_recovery_is_deterministic_and_order_follows_particles():
    pat = load_pattern(spec_file(SPEC_FIXTURES[0]))
    uv, b, _, truth = mesh_particles(pat)
    a, c = R.recover_panels(uv, b), R.recover_panels(uv.copy(), b.copy())
    assert shapely.to_wkb(a).tolist() == shapely.to_wkb(c).tolist()
    s = R.score_recovery(a, truth)
    assert np.array_equal(s["match"], np.arange(len(truth)))


def test_degenerate_inputs():
    assert R.recover_panels(np.zeros((0, 2)), np.zeros(0, bool)) == []
    assert R.recover_panels(np.array([[0.0, 0], [1, 0]]), [True, True]) == []
    line = np.stack([np.arange(10.0), np.zeros(10)], 1)  # collinear: a cluster with no area
    out = R.recover_panels(line, np.ones(10, bool))
    assert len(out) == 1 and out[0].is_empty
    with pytest.raises(GarmentError) as e:
        R.recover_panels(np.array([[0.0, np.nan], [1, 0], [0, 1]]), [1, 1, 1])
    assert e.value.category == "non_finite"
    with pytest.raises(ValueError):
        R.recover_panels(np.zeros((5, 3)), np.zeros(5))
    with pytest.raises(ValueError):
        R.RecoverConfig(boundary_rule="nope")


# ----------------------------------------------------------------------------- scoring
def test_score_recovery_definitions():
    sq = [shapely.box(10 * i, 0, 10 * i + 5, 5) for i in range(4)]
    s = R.score_recovery(sq[::-1], sq)  # order does not matter: Hungarian matching
    assert s["panel_count_ok"] and s["iou_mean"] == pytest.approx(1.0)
    assert s["match"].tolist() == [3, 2, 1, 0]
    s = R.score_recovery(sq[:3], sq)  # a missed panel counts IoU 0
    assert not s["panel_count_ok"] and s["iou_mean"] == pytest.approx(3 / 4) and s["ious"][3] == 0
    extra = sq + [shapely.box(100, 100, 101, 101)]  # a spurious panel dilutes the mean
    s = R.score_recovery(extra, sq)
    assert not s["panel_count_ok"] and s["iou_mean"] == pytest.approx(4 / 5)
    half = [shapely.box(0, 0, 5, 2.5)]  # IoU of a half-covered square = 0.5
    assert R.score_recovery(half, sq[:1])["iou_mean"] == pytest.approx(0.5)
    assert R.score_recovery([], [])["iou_mean"] == 1.0
    far = R.score_recovery([shapely.box(50, 50, 51, 51)], sq[:1])  # no overlap: no match
    assert far["match"].tolist() == [-1] and far["iou_mean"] == 0.0
    summ = R.summarize([R.score_recovery(sq, sq), R.score_recovery(sq[:3], sq)])
    assert summ["panel_acc"] == 0.5 and summ["panel_iou"] == pytest.approx((1 + 0.75) / 2)


def test_truth_polygons_are_the_packed_outlines():
    garment_particles = _pipeline()
    garment, _, layout, parts = garment_particles(SIM_FIXTURES[0])
    truth = R.truth_polygons(garment.pattern, layout)

    for poly, panel in zip(truth, garment.pattern.panels):
        assert poly.area == pytest.approx(panel_area(panel), rel=2e-3)  # placement is rigid
    # every particle of a panel lies in (or on) its true region
    for i, poly in enumerate(truth):
        pts = shapely.points(parts.uv[parts.panel == i].astype(np.float64))
        assert shapely.dwithin(poly, pts, 1e-3).all()


# ----------------------------------------------------------------------------- tables
def test_recover_from_table_groups_garments_and_writes_png(tmp_path):
    uvs, bs, names, truths = [], [], [], []
    for folder in SPEC_FIXTURES[:2]:
        uv, b, _, truth = mesh_particles(load_pattern(spec_file(folder)))
        uvs.append(uv)
        bs.append(b)
        names += [folder.name] * len(uv)
        truths.append(truth)
    uv, b = np.concatenate(uvs), np.concatenate(bs)
    table = pa.table({"garment": names, "u": uv[:, 0].astype(np.float32), "v": uv[:, 1].astype(np.float32),
                      "boundary": b})
    shard = tmp_path / "particles" / "part-00000.parquet"
    shard.parent.mkdir()
    pq.write_table(table, shard)
    for src in (table, shard, tmp_path, table.to_pydict()):
        out = R.recover_from_table(src)
        assert list(out) == [f.name for f in SPEC_FIXTURES[:2]]
        for rec, truth in zip(out.values(), truths):
            s = R.score_recovery(rec, truth)
            assert s["panel_count_ok"] and s["iou_mean"] > 0.97
    one = tmp_path / "one.png"
    R.recover_from_table(table.slice(0, len(uvs[0])), png=one)
    assert one.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    R.recover_from_table(table, png=tmp_path / "figs")
    assert sorted(p.name for p in (tmp_path / "figs").iterdir()) == sorted(f"{f.name}.png" for f in SPEC_FIXTURES[:2])


def test_recover_from_table_errors(tmp_path):
    with pytest.raises(GarmentError) as e:
        R.recover_from_table(tmp_path / "nothing.parquet")
    assert e.value.category == "missing_file"
    with pytest.raises(GarmentError) as e:
        R.recover_from_table({"u": [0.0], "v": [0.0]})
    assert e.value.category == "schema_violation" and e.value.field == "boundary"
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(b"not parquet")
    with pytest.raises(GarmentError) as e:
        R.recover_from_table(bad)
    assert e.value.category == "schema_violation"
    split = {"garment": ["a", "b", "a"], "u": [0.0, 1, 2], "v": [0.0, 0, 0], "boundary": [1, 1, 1]}
    with pytest.raises(GarmentError, match="contiguous"):
        R.recover_from_table(split)


# ----------------------------------------------------------------------------- real data
def test_beats_the_paper_on_shared_specs():
    """Every 5th of the 300 real GarmentCodeData patterns, meshed here. The paper's Delaunay
    baseline: Panel Acc 0.9912, Panel IoU 0.9034 (all 300: see gp_data/recover.py)."""
    root = shared_dir("gcd-specs")
    folders = sorted(p for p in root.iterdir() if p.is_dir())[::5]
    scores = []
    for f in folders:
        uv, b, _, truth = mesh_particles(load_pattern(spec_file(f)))
        scores.append(R.score_recovery(R.recover_panels(uv, b), truth))
    summ = R.summarize(scores)
    assert summ["panel_acc"] >= 0.9912 and summ["panel_iou"] > 0.98, summ


def test_beats_the_paper_on_shared_pipeline_particles():
    """The 12 draped garments and every 10th pattern through our own particle pipeline."""
    garment_particles = _pipeline()
    folders = sorted(p for p in shared_dir("garmentcode-sim").iterdir() if p.is_dir())
    folders += sorted(p for p in shared_dir("gcd-specs").iterdir() if p.is_dir())[::10]
    scores = []
    for f in folders:
        try:
            garment, _, layout, parts = garment_particles(f)
        except GarmentError:  # a garment the pipeline rejects has no particles to recover
            continue
        scores.append(R.score_recovery(R.recover_panels(parts.uv, parts.boundary),
                                       R.truth_polygons(garment.pattern, layout)))
    assert len(scores) >= 0.9 * len(folders)
    summ = R.summarize(scores)
    assert summ["panel_acc"] >= 0.9912 and summ["panel_iou"] > 0.98, summ
