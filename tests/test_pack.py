"""Packing real patterns in the plane: rigid, padded apart, deterministic, front/back disjoint."""
import math

import numpy as np
import pytest
import shapely
from conftest import SIM_FIXTURES, SPEC_FIXTURES, shared_dir, spec_file
from scipy.spatial.distance import pdist

from gp_data.config import DEFAULT
from gp_data.geometry import polygon_area
from gp_data.pattern import curves, spec
from gp_data.records import Placement
from gp_data.stages import layout_check as gfilter
from gp_data.stages import pack

FIXTURES = SIM_FIXTURES + SPEC_FIXTURES


def _load(folder):
    return spec.load_pattern(spec_file(folder))


def _min_distances(outlines, sides):
    """Brute force over all pairs: (min distance within a side, min distance across sides), cm."""
    polys = [shapely.Polygon(o) for o in outlines]
    within, across = math.inf, math.inf
    for i in range(len(polys)):
        for j in range(i + 1, len(polys)):
            d = polys[i].distance(polys[j])
            if sides[i] == sides[j]:
                within = min(within, d)
            else:
                across = min(across, d)
    return within, across


@pytest.mark.parametrize("folder", FIXTURES, ids=lambda p: p.name)
def test_packed_outlines_are_padded_apart_and_sides_disjoint(folder):
    pat = _load(folder)
    for padding in (DEFAULT.padding_cm, 2.0):
        cfg = DEFAULT.replace(padding_cm=padding)
        layout = pack.pack_garment(pat, cfg)
        assert not layout.overlap and layout.overflow_cm == 0.0
        outlines = gfilter.packed_outlines(pat, layout, cfg.curve_max_segment_cm)
        sides = [pl.side for pl in layout.placements]
        within, across = _min_distances(outlines, sides)
        # real outlines (0.5 cm chords), every pair of one side: padded panels do not overlap
        assert within >= 2 * padding - 1e-6
        assert across >= 2 * padding - 1e-6
        if len(set(sides)) == 2:  # and the front layout lies wholly left of the back layout
            front_max = max(o[:, 0].max() for o, s in zip(outlines, sides) if s == "front")
            back_min = min(o[:, 0].min() for o, s in zip(outlines, sides) if s == "back")
            assert back_min - front_max >= 2 * padding - 1e-9
        assert gfilter.check_layout(pat, layout, cfg) == ("ok", None, None)


@pytest.mark.parametrize("folder", FIXTURES, ids=lambda p: p.name)
def test_placement_is_rigid_and_invertible(folder):
    pat = _load(folder)
    layout = pack.pack_garment(pat)
    for panel, pl in zip(pat.panels, layout.placements):
        local = curves.panel_outline(panel, 2.0)[0]
        uv = pl.apply(local)
        assert np.max(np.abs(pdist(uv) - pdist(local))) < 1e-9
        assert np.max(np.abs(pl.invert(uv) - local)) < 1e-9
        # orientation: the CCW local outline stays CCW unless mirrored
        assert (polygon_area(uv) > 0) == (not pl.mirror)


def test_packing_is_deterministic():
    for folder in FIXTURES:
        pat = _load(folder)
        a, b = pack.pack_garment(pat), pack.pack_garment(_load(folder))
        assert a == b
        va = np.array([[p.angle, p.tx, p.ty] for p in a.placements])
        vb = np.array([[p.angle, p.tx, p.ty] for p in b.placements])
        assert va.tobytes() == vb.tobytes()


@pytest.mark.parametrize("folder", FIXTURES, ids=lambda p: p.name)
def test_initial_placement_is_the_rigid_part_of_the_front_or_back_view(folder):
    pat = _load(folder)
    for panel in pat.panels:
        side = spec.panel_side(panel.name, panel.translation[2])
        local = curves.panel_outline(panel, 1.0)[0]
        c = pack.polygon_centroid(local)
        angle, mirror, t = pack.view_placement(panel, side, c)
        view = pack.side_flip_matrix(side)
        proj = panel.place(local)[:, :2] @ view.T  # the drape seen from the front (or from behind)
        pl = Placement(side, angle, t[0], t[1], mirror, "")
        uv = pl.apply(local)
        # the area centroid lands on its projection
        assert np.allclose(pl.apply(c[None])[0], (panel.place(c[None])[0, :2]) @ view.T, atol=1e-9)
        a = view @ panel.rotation_matrix[:2, :2]
        det = np.linalg.det(a)
        assert mirror == (det < -pack.EDGE_ON_DET)
        if abs(abs(det) - 1) < 1e-12:  # rotation about the view axis only: the view itself is rigid
            assert np.max(np.abs(uv - proj)) < 1e-9
        if np.allclose(panel.rotation_matrix, np.eye(3)):  # flat in the body plane
            assert mirror == (side == "back") and abs(angle) < 1e-15


def test_rigid_fit_recovers_rotations_and_mirrors():
    for angle in np.linspace(-3.0, 3.0, 13):
        for mirror in (False, True):
            a, m = pack.rigid_fit(pack.rigid_matrix(angle, mirror))
            assert m == mirror and math.isclose(math.remainder(a - angle, 2 * math.pi), 0.0, abs_tol=1e-12)
            # foreshortening along one local axis changes neither the angle nor the mirror
            a2, m2 = pack.rigid_fit(pack.rigid_matrix(angle, mirror) @ np.diag([0.3, 1.0]))
            assert m2 == mirror and math.isclose(math.remainder(a2 - angle, 2 * math.pi), 0.0, abs_tol=1e-12)
    # edge-on (a hood rotated 90 degrees about y): rank one, never mirrored, vertical axis kept
    a, m = pack.rigid_fit(np.array([[0.0, 0.0], [0.0, 1.0]]))
    assert not m and a == 0.0


def test_back_view_reads_as_seen_from_behind():
    pat = _load(SIM_FIXTURES[0])  # a shirt: left_ftorso/left_btorso lie at x > 0 (the body's left)
    layout = pack.pack_garment(pat)
    cu = {}
    for panel, pl in zip(pat.panels, layout.placements):
        c = pack.polygon_centroid(curves.panel_outline(panel, 1.0)[0])
        cu[panel.name] = pl.apply(c[None])[0, 0] - (layout.side_offset_cm if pl.side == "back" else 0.0)
        assert (panel.place(c[None])[0, 0] > 0) == ("left" in panel.name)
    assert cu["left_ftorso"] > 0 > cu["right_ftorso"]  # seen from the front, the body's left is on the right
    assert cu["left_btorso"] < 0 < cu["right_btorso"]  # seen from behind, it is on the left


def test_side_offset_is_fixed_and_recorded():
    pat = _load(FIXTURES[1])
    layout = pack.pack_garment(pat)
    assert layout.side_offset_cm == pack.default_side_offset(DEFAULT) == 310.0
    shifted = pack.pack_garment(pat, DEFAULT.replace(side_offset_cm=400.0))
    assert shifted.side_offset_cm == 400.0
    for a, b in zip(layout.placements, shifted.placements):
        assert (a.angle, a.ty, a.mirror, a.side) == (b.angle, b.ty, b.mirror, b.side)
        assert b.tx - a.tx == pytest.approx(90.0 if a.side == "back" else 0.0, abs=1e-9)
    # a too small offset is enlarged, with a warning, so the sides stay apart
    tight = pack.pack_garment(pat, DEFAULT.replace(side_offset_cm=1.0))
    assert tight.side_offset_cm > 1.0 and any("side offset enlarged" in w for w in tight.warnings)
    outlines = gfilter.packed_outlines(pat, tight)
    sides = [pl.side for pl in tight.placements]
    assert _min_distances(outlines, sides)[1] >= 2 * DEFAULT.padding_cm - 1e-6


def test_without_repulsion_steps_the_overlap_is_reported():
    pat = _load(SIM_FIXTURES[1])
    layout = pack.pack_garment(pat, DEFAULT.replace(pack_steps=0))
    assert layout.overlap and layout.iterations == 0
    status, category, message = gfilter.check_layout(pat, layout, DEFAULT)
    assert (status, category) == ("overlap", "overlap") and "cm" in message
    # the default budget resolves the same garment
    assert not pack.pack_garment(pat).overlap


def test_fit_shift_moves_a_side_only_when_that_rescues_it():
    box = (-150.0, 150.0, -80.0, 220.0)
    assert pack.fit_shift((-10, 10, 0, 100), box) == (0.0, 0.0)
    du, dv = pack.fit_shift((100, 160, 150, 230), box)
    assert du == pytest.approx(-10.01) and dv == pytest.approx(-10.01)
    assert pack.fit_shift((-200, 200, -100, 0), box) == (0.0, pytest.approx(20.01))


def test_draw_garment_writes_a_png(tmp_path):
    from matplotlib.image import imread

    from gp_data.analysis.show import draw_garment

    pat = _load(SIM_FIXTURES[0])
    layout = pack.pack_garment(pat)
    uv, xyz, boundary, panel = [], [], [], []
    for i, (p, pl) in enumerate(zip(pat.panels, layout.placements)):
        local = curves.panel_outline(p, 2.0)[0]
        inner = local[::3] * 0.5 + 0.5 * pack.polygon_centroid(local)  # a few interior particles
        pts = np.vstack([local, inner])
        uv.append(pl.apply(pts))
        xyz.append(p.place(pts))
        boundary.append(np.r_[np.ones(len(local), bool), np.zeros(len(inner), bool)])
        panel.append(np.full(len(pts), i))
    out = draw_garment(np.vstack(uv), np.vstack(xyz), np.concatenate(boundary), np.concatenate(panel),
                       tmp_path / "sub" / "g.png", title=pat.name)
    img = imread(out)
    assert img.shape[0] > 300 and img.shape[1] > 600
    assert img[..., :3].std() > 0.01  # not blank
    assert [p.name for p in (tmp_path / "sub").iterdir()] == ["g.png"]  # no temp file left
    with pytest.raises(ValueError):
        draw_garment(np.zeros((3, 2)), np.zeros((2, 3)), np.zeros(3, bool), np.zeros(3), tmp_path / "x.png")


def test_real_specs_pack_at_scale():
    """Every garment of ../shared/data/gcd-specs: flags and yield; strong geometry on a sample."""
    folders = sorted(p for p in shared_dir("gcd-specs").iterdir() if p.is_dir())
    ok = 0
    for k, folder in enumerate(folders):
        pat = _load(folder)
        layout = pack.pack_garment(pat)
        status, _, _ = gfilter.check_layout(pat, layout, DEFAULT)
        ok += status == "ok"
        assert not layout.overlap
        if k % 15 == 0:
            outlines = gfilter.packed_outlines(pat, layout)
            within, across = _min_distances(outlines, [pl.side for pl in layout.placements])
            assert min(within, across) >= 2 * DEFAULT.padding_cm - 1e-6
    assert ok / len(folders) >= 0.99
