"""The semantic panel tree: every real panel name has exactly one node; unknown names fall back."""
import dataclasses
import json
import re

import numpy as np
import pytest
from conftest import DATA, SHARED, SIM_FIXTURES, SPEC_FIXTURES, shared_dir, spec_file

from gp_data.errors import ConfigError
from gp_data.pattern import spec
from gp_data.stages import pack, tree


def _names(folders):
    out = set()
    for f in folders:
        doc = json.loads(spec_file(f).read_text())
        out |= set(doc["pattern"]["panels"])
    return out


def _pattern_of(name: str) -> str:
    return re.sub(r"\d+", "<k>", name)


def _check_names(names):
    t = tree.load_tree()
    for name in sorted(names):
        hits = t.matching_rules(name)
        assert len(hits) == 1, f"{name!r} matches rules {hits} (must be exactly one)"
        assert t.node_of(name) in t.nodes


def test_every_fixture_panel_name_has_exactly_one_node():
    names = _names(SIM_FIXTURES + SPEC_FIXTURES)
    assert len(names) > 20
    _check_names(names)


def test_tree_covers_all_43_name_patterns_of_the_real_specs():
    folders = sorted(p for p in shared_dir("gcd-specs").iterdir() if p.is_dir())
    names = _names(folders)
    for extra in ("garmentcode-sim", "garmentcode-box"):
        if (SHARED / extra).is_dir():
            names |= _names(sorted(p for p in (SHARED / extra).iterdir() if p.is_dir()))
    patterns = {_pattern_of(n) for n in names}
    assert len(patterns) == 43, sorted(patterns)  # the count documented in docs/garmentcode-format.md
    _check_names(names)
    # no dead rule: each one is used by some real name
    t = tree.load_tree()
    used = {t.matching_rules(n)[0] for n in names}
    assert used == set(range(len(t.rules)))


@pytest.mark.parametrize(
    "name, side, path",
    [
        ("left_ftorso", "front", "root/front/top/torso"),
        ("right_btorso", "back", "root/back/top/torso"),
        ("left_sleeve_f", "front", "root/front/top/torso/sleeve"),
        ("sl_left_cuff_skirt_b", "back", "root/back/top/torso/sleeve/cuff"),
        ("left_collar_front", "front", "root/front/top/torso/collar"),
        ("left_hood", "back", "root/back/top/torso/hood"),
        ("wb_front", "front", "root/front/waistband"),
        ("pant_f_r", "front", "root/front/bottom/pants"),
        ("pant_r_cuff_skirt_b", "back", "root/back/bottom/pants/cuff"),
        ("skirt_front", "front", "root/front/bottom/skirt"),
        ("skirt_panel_4", "back", "root/back/bottom/skirt"),
        ("skirt_back_2", "back", "root/back/bottom/skirt/tier"),
        ("ins_skirt_front_3", "front", "root/front/bottom/skirt/insert"),
        ("mystery_piece", "front", "root/front"),
    ],
)
def test_tree_paths(name, side, path):
    assert tree.tree_path(name, side) == path
    assert tree.load_tree().tree_path(name, side) == (path, name == "mystery_piece")


def test_names_are_matched_whole_not_by_prefix():
    t = tree.load_tree()
    assert t.node_of("left_ftorso_extra") is None
    assert t.node_of("xleft_ftorso") is None
    assert t.node_of("skirt_panel_") is None


def test_bad_tree_documents_raise_config_error(tmp_path):
    good = json.loads((DATA.parent.parent / "schemas" / "panel_tree.json").read_text())
    tree.parse_tree(good)
    cases = [
        {**good, "rules": [{"pattern": "a", "node": "nowhere"}]},
        {**good, "rules": [{"pattern": "(", "node": "top"}]},
        {**good, "rules": [{"pattern": "x_[0-9]", "node": "top", "example": "x_a"}]},
        {**good, "nodes": {"top/torso": ""}},
        {**good, "rules": []},
        {**good, "rules": [{"node": "top"}]},
    ]
    for doc in cases:
        with pytest.raises(ConfigError):
            tree.parse_tree(doc)
    p = tmp_path / "t.json"
    p.write_text(json.dumps({"nodes": {"a": ""}, "rules": [{"pattern": "thing_[0-9]+", "node": "a"}]}))
    t = tree.load_tree(p)
    assert t.node_of("thing_12") == "a" and t.node_of("left_ftorso") is None


def _rename(pattern, old, new):
    panels = tuple(dataclasses.replace(p, name=new) if p.name == old else p for p in pattern.panels)
    stitches = tuple(
        dataclasses.replace(s, panel_a=new if s.panel_a == old else s.panel_a,
                            panel_b=new if s.panel_b == old else s.panel_b)
        for s in pattern.stitches
    )
    return dataclasses.replace(pattern, panels=panels, stitches=stitches)


def test_unknown_name_is_attached_to_its_side_with_a_warning_never_dropped():
    pat = spec.load_pattern(spec_file(SPEC_FIXTURES[0]))  # rand_00YONAPXZE: a hooded dress with cuffs
    old = "left_hood"  # side from tz < 0: back, with no side token in the name
    new = "mystery_piece"
    pat2 = _rename(pat, old, new)
    i = pat2.panel_index(new)
    layout = pack.pack_garment(pat2)
    assert len(layout.placements) == len(pat2.panels)
    pl = layout.placements[i]
    assert pl.fallback and pl.tree_path == "root/back" and pl.side == "back"
    assert any(new in w and "root/back" in w for w in layout.warnings)
    assert sum(p.fallback for p in layout.placements) == 1
    assert not layout.overlap
    # every other panel keeps the placement side and path it had
    ref = pack.pack_garment(pat)
    assert not any(p.fallback for p in ref.placements) and not ref.warnings
    for k, (a, b) in enumerate(zip(ref.placements, layout.placements)):
        if k != i:
            assert (a.side, a.tree_path) == (b.side, b.tree_path)


def test_panel_forest_attaches_cuffs_to_the_stitched_sleeve():
    pat = spec.load_pattern(spec_file(SPEC_FIXTURES[0]))
    t = tree.load_tree()
    names = [p.name for p in pat.panels]
    sides = [spec.panel_side(p.name, p.translation[2]) for p in pat.panels]
    nodes = [t.node_of(n) for n in names]
    centres = np.array([p.translation[:2] for p in pat.panels])
    forest = tree.panel_forest(pat, sides, nodes, centres)
    counts = tree.stitch_counts(pat)
    assert np.array_equal(counts, counts.T)
    by_name = {forest.labels[k]: k for k in range(len(forest.labels))}
    for n in names:
        if "cuff" not in n:
            continue
        k = by_name[n]
        parent = forest.labels[forest.parent[k]]
        assert nodes[names.index(parent)] == "top/torso/sleeve"
        assert sides[names.index(parent)] == sides[names.index(n)]
        assert counts[names.index(n), names.index(parent)] >= 1  # it is sewn to that very sleeve
        assert ("left" in n) == ("left" in parent)
    # every panel appears once, under the root of its own side
    for s, root in forest.roots.items():
        sub = forest.subtree_panels(root)
        assert sorted(sub) == [i for i in range(len(names)) if sides[i] == s]
    # the post-order puts children before parents
    order = forest.postorder(forest.roots["front"])
    pos = {k: j for j, k in enumerate(order)}
    for k in order:
        if forest.parent[k] >= 0 and forest.parent[k] in pos:
            assert pos[k] < pos[forest.parent[k]]
