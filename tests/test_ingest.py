"""Ingest: the exact 2D <-> 3D correspondence on real garments.

Invariants checked on every draped fixture (and, when ../shared/data exists, on every
draped and box-meshed garment there): the fit tolerances of the issue, box-mesh positions
of non-seam vertices = Panel.place(local), flat-mesh area = spec panel area, a valid
counter-clockwise disk triangulation per panel, seam vertices in exactly the panels their
stitches name, OBJ == PLY, determinism.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import broken_inputs as bi

from gp_data import geometry
from gp_data.errors import CATEGORIES, GarmentError
from gp_data.pattern import curves
from gp_data.records import Garment
from gp_data.stages import ingest, labels, meshio

DATA = Path(__file__).resolve().parent / "data"
SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data"
SIM = sorted((DATA / "sim").iterdir())
SPECS = sorted((DATA / "specs").iterdir())

# The acceptance tolerances of the issue (tighter than the BuildConfig defaults).
RIGID_TOL, UV_TOL, HAUSDORFF_TOL = 1e-4, 1e-3, 0.1


@pytest.fixture(scope="module")
def loaded():
    """Every draped fixture, loaded once from OBJ and once from PLY."""
    return {d.name: (ingest.load_garment(d, prefer="obj"), ingest.load_garment(d, prefer="ply")) for d in SIM}


def check_garment(g: Garment, folder: Path, box_suffix: str = "_boxmesh.obj") -> None:
    """All correspondence invariants of one meshed garment (raises AssertionError)."""
    name = folder.name
    box = meshio.read_mesh(folder / f"{name}{box_suffix}")
    seg = labels.read_segmentation(folder / f"{name}_sim_segmentation.txt")
    panel_names = [p.name for p in g.pattern.panels]
    assert g.meshes is not None and len(g.meshes) == len(g.pattern.panels)
    incidence = np.zeros((box.n_vertices, len(panel_names)), dtype=bool)
    n_faces = 0
    welded_faces = []
    for panel, m in zip(g.pattern.panels, g.meshes):
        assert m.name == panel.name
        n = m.local.shape[0]
        assert m.faces.dtype == np.int32 and m.faces.shape[1] == 3 and m.faces.min() >= 0 and m.faces.max() < n
        assert m.local.shape == (n, 2) and m.xyz.shape == (n, 3) and m.welded.shape == (n,) and m.seam.shape == (n,)
        assert np.isfinite(m.local).all() and np.isfinite(m.xyz).all()
        assert not m.local.flags.writeable and not m.faces.flags.writeable
        # tolerances of the issue
        assert m.rigid_residual_cm <= RIGID_TOL, (panel.name, m.rigid_residual_cm)
        assert m.uv_fit_residual_cm <= UV_TOL, (panel.name, m.uv_fit_residual_cm)
        assert m.outline_hausdorff_cm <= HAUSDORFF_TOL, (panel.name, m.outline_hausdorff_cm)
        # non-seam box-mesh positions are the rigid placement of the local coordinates
        free = ~m.seam
        assert free.sum() >= 3
        assert np.abs(panel.place(m.local[free]) - box.vertices[m.welded[free]]).max() <= RIGID_TOL
        # seam = the segmentation says stitch
        assert np.array_equal(m.seam, seg.is_stitch[m.welded])
        # valid triangulation: every face counter-clockwise and non-degenerate, no duplicate
        # vertex within a face or duplicate face, each edge in <= 2 faces, a disk (V - E + F = 1)
        area = geometry.triangle_areas(m.local, m.faces)
        assert (area > 1e-6).all(), panel.name
        fs = np.sort(m.faces, axis=1)
        assert (fs[:, 0] < fs[:, 1]).all() and (fs[:, 1] < fs[:, 2]).all()
        assert np.unique(fs, axis=0).shape[0] == fs.shape[0]
        edges = np.sort(np.concatenate([m.faces[:, [0, 1]], m.faces[:, [1, 2]], m.faces[:, [2, 0]]]), axis=1)
        _, count = np.unique(edges, axis=0, return_counts=True)
        assert count.max() <= 2
        assert n - count.size + m.faces.shape[0] == 1, panel.name
        # every local vertex is used; no two local vertices of a panel coincide in the pattern
        assert np.unique(m.faces).size == n
        # (two local vertices may share a welded vertex: both sides of a dart)
        from scipy.spatial import cKDTree

        assert cKDTree(m.local).query(m.local, k=2)[0][:, 1].min() > 1e-3
        # the flat mesh covers the spec panel: area within 1 %
        assert abs(area.sum() / curves.panel_area(panel) - 1) < 0.01, panel.name
        assert abs(ingest.mesh_area(m) - area.sum()) < 1e-9 * area.sum()
        incidence[m.welded, panel_names.index(panel.name)] = True
        n_faces += m.faces.shape[0]
        welded_faces.append(m.welded[m.faces])
    # the panels partition the faces, and map back onto exactly the mesh's faces
    assert n_faces == box.n_faces
    got = np.sort(np.sort(np.concatenate(welded_faces), axis=1), axis=0)
    want = np.sort(np.sort(box.faces, axis=1), axis=0)
    assert np.array_equal(np.unique(got, axis=0), np.unique(want, axis=0))
    # every welded vertex is in exactly the panels its labels name
    for j, (lab, st) in enumerate(zip(seg.labels, seg.stitches)):
        expect = np.zeros(len(panel_names), dtype=bool)
        if st:
            for k in st:
                s = g.pattern.stitches[k]
                expect[panel_names.index(s.panel_a)] = expect[panel_names.index(s.panel_b)] = True
        else:
            expect[panel_names.index(lab)] = True
        assert (incidence[seg.index == j] == expect).all(), lab


@pytest.mark.parametrize("folder", SIM, ids=[d.name for d in SIM])
def test_fixture_invariants(folder, loaded):
    g, gp = loaded[folder.name]
    assert (g.source_kind, g.draped, gp.source_kind, gp.draped) == ("sim", True, "sim", True)
    assert Path(g.folder) == folder and Path(g.files[1]).name.endswith("_boxmesh.obj")
    assert all(Path(f).is_file() for f in g.files) and any(f.endswith("_sim.ply") for f in gp.files)
    check_garment(g, folder)
    check_garment(gp, folder, "_boxmesh.ply")
    sim = meshio.read_obj(folder / f"{folder.name}_sim.obj")
    for m in g.meshes:  # the 3D side is the draped mesh
        assert np.array_equal(m.xyz, sim.vertices[m.welded])
        assert m.rigid_residual_cm < 1e-9 and m.uv_fit_residual_cm < 1e-9  # OBJ: exact float text


@pytest.mark.parametrize("folder", SIM, ids=[d.name for d in SIM])
def test_obj_and_ply_give_the_same_garment(folder, loaded):
    g, gp = loaded[folder.name]
    for a, b in zip(g.meshes, gp.meshes):
        assert np.array_equal(a.faces, b.faces) and np.array_equal(a.welded, b.welded)
        assert np.array_equal(a.seam, b.seam)
        # PLY positions are float32 (box mesh: ~1e-5 cm rounding at 100 cm); sim OBJ is float32 text.
        assert np.abs(a.local - b.local).max() < 5e-5
        assert np.abs(a.xyz - b.xyz).max() < 2e-5
        assert abs(a.outline_hausdorff_cm - b.outline_hausdorff_cm) < 5e-5


def test_deterministic():
    a = ingest.load_garment(SIM[0])
    b = ingest.load_garment(SIM[0])
    for x, y in zip(a.meshes, b.meshes):
        for f in ("faces", "local", "xyz", "welded", "seam"):
            assert getattr(x, f).tobytes() == getattr(y, f).tobytes()
        assert x.outline_hausdorff_cm == y.outline_hausdorff_cm


def test_box_only_garment(tmp_path):
    g = bi.copy_garment(tmp_path, drop=("_sim.obj", "_sim.ply"))
    garment = ingest.load_garment(g, prefer="obj")
    assert (garment.source_kind, garment.draped) == ("box", False)
    box = meshio.read_obj(bi.path_of(g, "_boxmesh.obj"))
    check_garment(garment, g)
    for p, m in zip(garment.pattern.panels, garment.meshes):
        assert np.array_equal(m.xyz, box.vertices[m.welded])
    # Only PLY present: same garment as from the OBJ, within float32 rounding.
    bi.path_of(g, "_boxmesh.obj").unlink()
    ply = ingest.load_garment(g)
    assert ply.source_kind == "box"
    for a, b in zip(garment.meshes, ply.meshes):
        assert np.array_equal(a.faces, b.faces) and np.abs(a.local - b.local).max() < 5e-5


@pytest.mark.parametrize("folder", SPECS, ids=[d.name for d in SPECS])
def test_pattern_only_garment_is_rigid(folder):
    g = ingest.load_garment(folder)
    assert (g.meshes, g.source_kind, g.draped) == (None, "rigid", False)
    assert g.files == (str(folder / f"{folder.name}_specification.json"),)
    rep = ingest.inspect_garment(folder)
    assert rep["status"] == "ok" and rep["draped"] is False and len(rep["panels"]) == len(g.pattern.panels)
    for p, r in zip(g.pattern.panels, rep["panels"]):
        assert r["n_mesh_vertices"] == 0 and r["uv_fit_residual_cm"] is None
        assert r["area_cm2"] == pytest.approx(curves.panel_area(p))


def test_inspect_json(loaded):
    folder = SIM[0]
    rep = ingest.inspect_garment(folder, prefer="obj")
    assert set(rep) == {"garment", "status", "draped", "error", "panels"}
    assert (rep["garment"], rep["status"], rep["draped"], rep["error"]) == (folder.name, "ok", True, None)
    g = loaded[folder.name][0]
    keys = {"name", "side", "n_mesh_vertices", "area_cm2", "uv_fit_residual_cm", "outline_hausdorff_cm",
            "rigid_residual_cm"}
    for p, m, r in zip(g.pattern.panels, g.meshes, rep["panels"]):
        assert set(r) == keys and r["name"] == p.name and r["side"] in ("front", "back")
        assert r["n_mesh_vertices"] == m.local.shape[0]
        assert r["area_cm2"] == pytest.approx(curves.panel_area(p), rel=0.01)
        assert r["outline_hausdorff_cm"] == m.outline_hausdorff_cm
    sides = {r["name"]: r["side"] for r in rep["panels"]}
    assert sides["left_ftorso"] == "front" and sides["left_btorso"] == "back"
    assert json.loads(json.dumps(rep)) == rep


def test_find_garments(tmp_path):
    found = ingest.find_garments(DATA)
    assert found == sorted(SIM + SPECS, key=str)
    # GarmentCodeData nesting, and folders that are not garments
    leaf = tmp_path / "garments_5000_0" / "default_body" / "data"
    a = bi.copy_garment(leaf, name=SPECS[1].name, kind="specs")
    b = bi.copy_garment(leaf, name=SPECS[0].name, kind="specs")
    (tmp_path / "stray").mkdir()
    (tmp_path / "stray" / "other_specification.json").write_text("{}")
    assert ingest.find_garments(tmp_path) == [b, a]
    assert ingest.find_garments(b) == [b]
    assert ingest.load_garment(b).name == b.name


def test_load_garment_arguments(tmp_path):
    with pytest.raises(ValueError):
        ingest.load_garment(SIM[0], prefer="stl")
    with pytest.raises(GarmentError) as info:
        ingest.load_garment(tmp_path / "nowhere")
    assert info.value.category == "missing_file"


def test_hausdorff_against_brute_force():
    rng = np.random.default_rng(0)
    t = np.sort(rng.uniform(0, 2 * np.pi, 200))
    a = np.stack([np.cos(t), np.sin(t)], 1) * 10
    s = np.linspace(0, 2 * np.pi, 57, endpoint=False)
    b = np.stack([np.cos(s), 0.9 * np.sin(s)], 1) * 10
    a0, a1, b0, b1 = a, np.roll(a, -1, 0), b, np.roll(b, -1, 0)
    p = geometry.densify(a0, a1, 0.05)
    # brute force point-to-segment over all pairs (fine at test size)
    d = b1 - b0
    tt = np.clip(((p[:, None] - b0) * d).sum(-1) / (d * d).sum(-1), 0, 1)
    brute = np.linalg.norm(p[:, None] - (b0 + tt[..., None] * d), axis=2).min(1)
    assert np.allclose(geometry.points_to_segments(p, b0, b1), brute, atol=1e-12)
    import shapely

    want = shapely.hausdorff_distance(shapely.LinearRing(a), shapely.LinearRing(b), densify=0.001)
    assert geometry.hausdorff_polylines(a0, a1, b0, b1, step=0.05) == pytest.approx(want, abs=1e-3)


# ----------------------------------------------------------------------------- real data sweep
def _shared(sub: str) -> list[Path]:
    root = SHARED / sub
    return ingest.find_garments(root) if root.is_dir() else []


SHARED_MESHED = [d for d in _shared("garmentcode-sim") + _shared("garmentcode-box")
                 if (d / f"{d.name}_boxmesh.obj").is_file()]
SHARED_UNMESHED = [d for d in _shared("garmentcode-box") if not (d / f"{d.name}_boxmesh.obj").is_file()]


@pytest.mark.skipif(not SHARED_MESHED, reason="../shared/data not available")
@pytest.mark.parametrize("folder", SHARED_MESHED, ids=[d.name for d in SHARED_MESHED])
def test_shared_meshed_garments(folder):
    g = ingest.load_garment(folder)
    draped = (folder / f"{folder.name}_sim.obj").is_file()
    assert (g.source_kind, g.draped) == (("sim", True) if draped else ("box", False))
    check_garment(g, folder)


@pytest.mark.skipif(not SHARED_UNMESHED, reason="../shared/data not available")
def test_shared_unmeshed_garments_rigid_or_clear_error():
    outcomes = {}
    for folder in SHARED_UNMESHED:
        try:
            g = ingest.load_garment(folder)
            assert (g.meshes, g.source_kind) == (None, "rigid")
            outcomes[folder.name] = "rigid"
        except GarmentError as exc:
            assert exc.category in CATEGORIES and exc.file and exc.field
            outcomes[folder.name] = exc.category
    assert len(outcomes) == 6
    assert set(outcomes.values()) <= {"rigid", "self_intersecting_panel", "degenerate_panel"}
    assert "rigid" in outcomes.values()
