"""The bbox / overlap filter and the exact overlap helpers."""
import dataclasses

import numpy as np
import pytest
from conftest import SIM_FIXTURES, SPEC_FIXTURES, spec_file

from gp_data.config import DEFAULT
from gp_data.pattern import spec
from gp_data.stages import layout_check as gfilter
from gp_data.stages import pack


def _square(x0, y0, side=10.0):
    return np.array([[x0, y0], [x0 + side, y0], [x0 + side, y0 + side], [x0, y0 + side]], dtype=np.float64)


def test_packed_overlap_is_exact_and_ignores_touching():
    polys = [
        _square(0, 0),  # 0
        _square(10, 0),  # 1: shares an edge with 0 -> not an overlap
        _square(5, 5),  # 2: overlaps 0 (5 x 5) and 1 (5 x 5)
        _square(100, 100, 20),  # 3
        _square(105, 105, 5),  # 4: inside 3 -> containment counts
        _square(200, 0),  # 5: alone
    ]
    pairs, areas = gfilter.packed_overlap(polys)
    assert pairs.tolist() == [[0, 2], [1, 2], [3, 4]]
    assert np.allclose(areas, [25.0, 25.0, 25.0])
    # shapely polygons work too, and a single polygon has nothing to overlap
    import shapely

    assert gfilter.packed_overlap([shapely.Polygon(p) for p in polys])[0].tolist() == pairs.tolist()
    assert len(gfilter.packed_overlap(polys[:1])[0]) == 0


def test_padded_pairs_use_twice_the_padding():
    polys = [_square(0, 0), _square(19, 0), _square(40, 0)]  # gaps 9 cm and 11 cm
    pairs, dist = gfilter.padded_pairs(polys, 5.0)
    assert pairs.tolist() == [[0, 1]] and np.allclose(dist, [9.0])
    assert len(gfilter.padded_pairs(polys, 4.4)[0]) == 0
    assert gfilter.padded_pairs(polys, 6.0)[0].tolist() == [[0, 1], [1, 2]]


@pytest.mark.parametrize("folder", SIM_FIXTURES + SPEC_FIXTURES, ids=lambda p: p.name)
def test_fixtures_pass_the_filter_at_default_settings(folder):
    pat = spec.load_pattern(spec_file(folder))
    layout = pack.pack_garment(pat)
    assert gfilter.check_layout(pat, layout, DEFAULT) == ("ok", None, None)
    # exact overlap of the packed outlines, without padding: none
    assert len(gfilter.packed_overlap(gfilter.packed_outlines(pat, layout))[0]) == 0


def test_out_of_bbox_says_which_side_and_by_how_far():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[0]))
    layout = pack.pack_garment(pat)
    ext = gfilter.side_extents(pat, layout)
    front = ext["front"]
    # a bbox 7.5 cm too low at the top for the front side; wide enough in u
    box = (-150.0, 150.0, -80.0, front[3] - 7.5)
    cfg = DEFAULT.replace(bbox=box)
    status, category, message = gfilter.check_layout(pat, layout, cfg)
    assert (status, category) == ("out_of_bbox", "out_of_bbox")
    by = max(e[3] for e in ext.values()) - box[3]
    assert f"by {by:.2f} cm at v_max" in message
    # packing with that bbox shifts the side down to fit (it is shorter than the box), so it is ok
    repacked = pack.pack_garment(pat, cfg)
    assert gfilter.check_layout(pat, repacked, cfg) == ("ok", None, None)
    assert any("shifted" in w for w in repacked.warnings)
    # a bbox smaller than the side cannot be met: the packer reports the same overflow as the filter
    tiny = DEFAULT.replace(bbox=(-10.0, 10.0, -80.0, 220.0))
    small = pack.pack_garment(pat, tiny)
    status, _, message = gfilter.check_layout(pat, small, tiny)
    assert status == "out_of_bbox"
    worst = max(max(gfilter.bbox_excess(e, tiny.bbox).values(), default=0.0)
                for e in gfilter.side_extents(pat, small).values())
    assert small.overflow_cm == pytest.approx(worst, abs=1e-6)
    assert f"by {worst:.2f} cm" in message


def test_the_back_side_is_checked_without_its_offset():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[0]))
    layout = pack.pack_garment(pat)
    assert layout.side_offset_cm == 310.0
    # the back lies at u ~ 310 in the plane, yet it is inside the (-150, 150) bbox once its offset is removed
    back_tx = [pl.tx for pl in layout.placements if pl.side == "back"]
    assert min(back_tx) > 150.0
    assert gfilter.check_layout(pat, layout, DEFAULT)[0] == "ok"


def test_check_layout_looks_at_the_geometry_not_only_the_flag():
    pat = spec.load_pattern(spec_file(SIM_FIXTURES[0]))
    layout = pack.pack_garment(pat)
    # move every front panel onto the first one, keeping overlap=False: still reported
    front = [i for i, pl in enumerate(layout.placements) if pl.side == "front"]
    ref = layout.placements[front[0]]
    placements = list(layout.placements)
    for i in front[1:]:
        placements[i] = dataclasses.replace(placements[i], tx=ref.tx, ty=ref.ty)
    bad = dataclasses.replace(layout, placements=tuple(placements))
    assert not bad.overlap
    status, category, message = gfilter.check_layout(pat, bad, DEFAULT)
    assert (status, category) == ("overlap", "overlap")
    assert pat.panels[front[0]].name in message
    assert len(gfilter.packed_overlap(gfilter.packed_outlines(pat, bad))[0]) > 0
    with pytest.raises(ValueError):
        gfilter.packed_outlines(pat, dataclasses.replace(layout, placements=layout.placements[:-1]))
