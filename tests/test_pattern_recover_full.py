"""Training-free full recovery (gp_data.pattern.vectorize), pattern metrics, gpdata recover --spec / eval --patterns."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import DATA, EXTRA, shared_dir, spec_file

from gp_data.errors import GarmentError
from gp_data.pattern import metrics as M
from gp_data.pattern.spec import load_pattern
from gp_data.pattern.tensor import encode_pattern
from gp_data.pattern.vectorize import fit_edge, recover_pattern
from gp_data.stages.particles import garment_particles


@pytest.fixture(scope="module")
def shirt():
    """A draped shirt whose seams coincide in 3D (4 panels, 6 stitches)."""
    return garment_particles(DATA / "sim" / "rand_OOBCHDEW8C")


def _packed_scores(g, layout, rp):
    true = M.frames_of(g.pattern, [pl.apply for pl in layout.placements])
    pred = M.frames_of(rp.pattern, M.offset_frames(rp.offsets))
    return M.score_pattern(pred, true)


def test_recovers_the_draped_shirt(shirt, tmp_path):
    g, _, layout, parts = shirt
    rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
    s = _packed_scores(g, layout, rp)
    assert s["panel_acc"] == 1.0 and s["edge_acc"] == 1.0 and s["stitch_acc"] == 1.0, s
    assert s["panel_iou"] > 0.97, s
    assert s["stitches_pred"] == len(g.pattern.stitches)
    # placement: the rigid fit puts each panel's particles near their 3D positions
    for k, (p, o) in enumerate(zip(rp.pattern.panels, rp.offsets)):
        sel = parts.panel == k
        d = np.linalg.norm(p.place(parts.uv[sel] - o) - parts.xyz[sel], axis=1)
        assert np.median(d) < 10.0
    # the tensor and the spec of a recovered pattern exist and read back
    encode_pattern(rp.pattern)
    from gp_data.pattern.tensor import write_specification

    back = load_pattern(write_specification(rp.pattern, tmp_path / "r_specification.json"))
    assert len(back.panels) == 4 and len(back.stitches) == len(rp.pattern.stitches)


def test_metrics_detect_errors(shirt):
    g, _, layout, _ = shirt
    true = M.frames_of(g.pattern, [pl.apply for pl in layout.placements])
    assert M.score_pattern(true, true)["stitch_acc"] == 1.0
    # drop a stitch and a panel: Stitch Acc and Panel Acc fall
    gone = g.pattern.panels[-1].name
    kept = [st for st in g.pattern.stitches if gone not in (st.panel_a, st.panel_b)]
    fewer = type(g.pattern)(g.name, g.pattern.panels[:-1], tuple(kept))
    pred = M.frames_of(fewer, [pl.apply for pl in layout.placements[:-1]])
    s = M.score_pattern(pred, true)
    assert s["panel_acc"] == 0.0 and s["stitch_acc"] < 1.0 and s["panel_iou"] == pytest.approx(0.75, abs=0.01)
    # canonical frames: a pattern scores perfectly against itself whatever the layout
    s = M.score_patterns(g.pattern, g.pattern)
    assert s["panel_iou"] > 0.999 and s["edge_acc"] == 1.0 and s["stitch_acc"] == 1.0


def test_fit_edge_kinds():
    t = np.linspace(0, 1, 12)[:, None]
    line = np.hstack([t * 10, t * 0])
    assert fit_edge(line, 0.01)[0] == "straight"
    ang = np.linspace(0, np.pi / 2, 15)
    arc = np.stack([10 * np.cos(ang), 10 * np.sin(ang)], 1)
    kind, _, circ, err = fit_edge(arc, 0.01)
    assert kind == "circle" and abs(circ[0] - 10) < 1e-6 and err < 1e-6
    quad = np.hstack([t * 10, 4 * t * (1 - t) * 3])
    assert fit_edge(quad, 0.01)[0] == "quadratic"


def test_bad_input_errors(shirt):
    _, _, _, parts = shirt
    with pytest.raises(GarmentError, match="bad_particles.*boundary"):
        recover_pattern(parts.uv, parts.xyz, np.zeros(len(parts), bool))
    uv = np.array(parts.uv, dtype=np.float64)
    uv[3, 0] = np.nan
    with pytest.raises(GarmentError, match="non_finite"):
        recover_pattern(uv, parts.xyz, parts.boundary)
    one = parts.panel == 0
    with pytest.raises(GarmentError, match="bad_particles.*at least two panels"):
        recover_pattern(parts.uv[one], parts.xyz[one], parts.boundary[one])


def test_cli_recover_spec_and_eval(tmp_path):
    from gp_data.cli.main import main

    run = CliRunner()
    out = tmp_path / "shirt"
    assert run.invoke(main, ["particles", str(DATA / "sim" / "rand_OOBCHDEW8C"), str(out)]).exit_code == 0
    spec = tmp_path / "rand_OOBCHDEW8C_specification.json"
    res = run.invoke(main, ["recover", str(out), "--spec", str(spec), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["stitches"] == 6 and load_pattern(spec).panels
    res = run.invoke(main, ["eval", str(tmp_path), str(spec_file(DATA / "sim" / "rand_OOBCHDEW8C")), "--patterns",
                            "--json", "-q"])
    assert res.exit_code == 0, res.output
    r = json.loads(res.output)
    assert r["panel_acc"] == 1.0 and r["edge_acc"] == 1.0 and r["stitch_acc"] == 1.0 and r["missing"] == 0
    # a particle file without boundary flags: one clear line, no traceback
    import pyarrow.parquet as pq

    t = pq.read_table(out / "particles.parquet")
    pq.write_table(t.drop_columns(["boundary"]), tmp_path / "nob.parquet")
    res = run.invoke(main, ["recover", str(tmp_path / "nob.parquet"), "--spec", str(tmp_path / "x.json")])
    assert res.exit_code == 1 and "boundary" in res.output and "Traceback" not in res.output


def test_denoise_uv_uses_the_clean_3d_side():
    """Noise on (u, v) only: local affine fits to the clean xyz remove most of it; clean input is kept."""
    from gp_data.pattern.vectorize import denoise_uv

    _, _, _, parts = garment_particles(DATA / "specs" / "rand_00YONAPXZE")
    uv, xyz = parts.uv.astype(np.float64), parts.xyz.astype(np.float64)
    hat, res = denoise_uv(uv, xyz, 12, rounds=1)
    assert res < 1e-3 and np.median(np.abs(hat - uv)) < 1e-3  # (so recover_pattern leaves clean input alone)
    sigma = 4.0
    noisy = uv + np.random.default_rng(0).normal(0.0, sigma, uv.shape)
    hat, res = denoise_uv(noisy, xyz)
    assert res > sigma  # the detector sees the noise
    err = np.median(np.linalg.norm(hat - uv, axis=1))
    assert err < 0.3 * np.median(np.linalg.norm(noisy - uv, axis=1))


def test_complete_loop_inserts_what_the_ring_missed():
    """Boundary particles off the region's ring (an acute tip, a slit's two sides) go back in outline order."""
    from gp_data.pattern.loops import complete_loop

    # a counter-clockwise outline: bottom edge, a right side, a slit 0.4 cm wide cut down from the top, a left side
    bottom = np.stack([np.arange(0.0, 11.0), np.zeros(11)], 1)
    right = np.stack([np.full(9, 10.0), np.arange(1.0, 10.0)], 1)
    top_r = np.stack([np.arange(10.0, 5.0, -1.0), np.full(5, 10.0)], 1)
    slit_down = np.stack([np.full(5, 5.2), np.arange(9.0, 4.0, -1.0)], 1)
    slit_up = np.stack([np.full(5, 4.8), np.arange(5.0, 10.0)], 1)
    top_l = np.stack([np.arange(4.0, -1.0, -1.0), np.full(5, 10.0)], 1)
    left = np.stack([np.zeros(9), np.arange(9.0, 0.0, -1.0)], 1)
    uv = np.concatenate([bottom, right, top_r, slit_down, slit_up, top_l, left])
    truth = np.arange(len(uv))
    slit = np.arange(len(bottom) + len(right) + len(top_r), len(bottom) + len(right) + len(top_r) + 10)
    tip = np.array([len(bottom) - 1])  # the bottom-right corner, cut off by the region
    ring = np.setdiff1d(truth, np.r_[slit, tip])
    out = complete_loop(ring, np.r_[slit, tip], uv, 1.0)
    start = int(np.flatnonzero(out == 0)[0])
    assert np.array_equal(np.roll(out, -start), truth)


def test_recovers_a_rigid_placement(tmp_path):
    """GarmentCode's rigid placement (no seam coincides in 3D): edges from corners, spacing steps and stitch
    partner changes, stitches from equal segment counts and placed samples with z scaled down."""
    from scipy.optimize import linear_sum_assignment

    g, _, layout, parts = garment_particles(DATA / "specs" / "rand_00YONAPXZE")
    rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
    s = _packed_scores(g, layout, rp)
    assert s["panel_acc"] == 1.0 and s["panel_iou"] > 0.98, s
    # measured 15/18 panels with their edge counts, 38/54 stitches (before the z-scaled cue and the chain
    # splits: 14/18, 30/54; before the rigid rule: 0.44 / 0.04)
    assert s["edges_ok"] >= 15 and s["stitches_hit"] >= 36 and s["stitches_pred"] <= 1.2 * s["stitches_true"], s
    # the front waistband is sewn along its top to both front torso halves: one collinear, evenly spaced side,
    # split only where its partner changes (seams.chain_splits)
    true = M.frames_of(g.pattern, [pl.apply for pl in layout.placements])
    pred = M.frames_of(rp.pattern, M.offset_frames(rp.offsets))
    iou = M.iou_matrix(pred.polygons, true.polygons)
    r, c = linear_sum_assignment(-iou)
    wb = g.pattern.panel_index("wb_front")
    assert len(rp.pattern.panels[int(r[list(c).index(wb)])].edges) == len(g.pattern.panels[wb].edges) == 7


def _recovered_edge_counts(name: str):
    """A gcd-spec of ../shared (skipped when absent) and {true panel name: recovered edge count}, the
    recovered panels matched to the true ones by IoU in the packed frame."""
    from scipy.optimize import linear_sum_assignment

    g, _, layout, parts = garment_particles(shared_dir("gcd-specs") / name)
    rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
    true = M.frames_of(g.pattern, [pl.apply for pl in layout.placements])
    pred = M.frames_of(rp.pattern, M.offset_frames(rp.offsets))
    r, c = linear_sum_assignment(-M.iou_matrix(pred.polygons, true.polygons))
    return g, {g.pattern.panels[j].name: len(rp.pattern.panels[i].edges) for i, j in zip(r, c)}


@pytest.mark.parametrize("name, panel", [("rand_0DJ4LQD99C", "wb_back"), ("rand_166TVX8TI3", "wb_back"),
                                         ("rand_1CC1X5R0NR", "wb_front"), ("rand_258W5BARKH", "right_sleeve_b"),
                                         ("rand_17OFXQ6IZF", "wb_back"), ("rand_04ANOD2PBA", "wb_back"),
                                         ("rand_0MB6TJ5KYI", "wb_back"), ("rand_0BC49T2K2O", "pant_f_r")])
def test_chain_splits(name, panel):
    """Rigid waistbands whose top is sewn to several edges get every split (seams.chain_splits): a circle-arc
    waistband over four skirt panels, whose particles by the panels' corners are nearest to the panels' sides
    (the partner's panel counts), one over four torso pieces of 2, 3, 3 and 2 segments (a two-segment piece
    is not asked whether it sees the waistband), and one over two torso halves; a sleeve's hem placed
    beside a torso's pieces, across them, is not split (their chords are not parallel); two waistbands whose
    particles are nearest to edges longer than the waistband's (a sleeve's side, a skirt's) look past them; and
    one whose end particle sees the dart side beside a torso's outer piece (a stand-in at the chain's end); a
    pants front's waist placed by the back's dart is not split (a dart's side is sewn to its other side)."""
    g, got = _recovered_edge_counts(name)
    assert got[panel] == len(g.pattern.panels[g.pattern.panel_index(panel)].edges), (panel, got)


def test_chain_splits_circle_skirt():
    """A circle skirt's back waist, two quarter-circle arcs sewn to the two back torso halves' straight hems, is
    split where they meet (seams.chain_splits: each stretch runs parallel to its partner somewhere along it;
    its chord, at 45 degrees to the partner's, is not). (The front waist is not: its middle is nearest to the
    back skirt's.)"""
    from scipy.optimize import linear_sum_assignment

    g, _, layout, parts = garment_particles(DATA / "specs" / "rand_023FMIGQK0")
    rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
    true = M.frames_of(g.pattern, [pl.apply for pl in layout.placements])
    pred = M.frames_of(rp.pattern, M.offset_frames(rp.offsets))
    r, c = linear_sum_assignment(-M.iou_matrix(pred.polygons, true.polygons))
    k = g.pattern.panel_index("skirt_back")
    assert len(rp.pattern.panels[int(r[list(c).index(k)])].edges) == len(g.pattern.panels[k].edges) == 5


def test_garmentcode_meshes_recovered_rigid_specs(tmp_path):
    """GarmentCode's box mesher accepts the specs recovered from rigidly placed particles (two of the four rigid
    test specs, the quick ones; all four mesh: before the stitch validity rule 0/4, and 1/4 before the z-scaled
    cue): no stitch makes an edge collapse or joins two vertices of one panel."""
    import shutil
    import subprocess

    from conftest import SHARED

    from gp_data.pattern.tensor import write_specification

    tool = SHARED.parent / "tools" / "gc-boxmesh"
    if not tool.is_file() or shutil.which("python3") is None:
        pytest.skip("../shared/tools/gc-boxmesh not present")
    out = []
    for name in ("rand_023FMIGQK0", "rand_033UAN6C0K"):
        g, _, _, parts = garment_particles(DATA / "specs" / name)
        rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
        out.append(write_specification(rp.pattern, tmp_path / f"{name}_specification.json"))
    # 1 cm, GarmentCodeData's resolution (pygarment fails on these originals at 3 cm for reasons of its own)
    res = subprocess.run([str(tool), *map(str, out)], check=False, capture_output=True, text=True, timeout=900,
                         env={"GC_RES": "1", "PATH": "/usr/bin:/bin"})
    rows = [json.loads(x) for x in res.stdout.splitlines()]
    if any(r.get("error_type") == "setup" for r in rows):
        pytest.skip("gc-boxmesh could not set up its venv (offline?)")
    assert [r["status"] for r in rows] == ["ok", "ok"], res.stdout + res.stderr


def test_rigid_pairs_on_true_patterns():
    """The rigid rule on the true edges of the four rigid test specs (what it would give with every edge
    recovered): most stitches, every dart, far more than the unscaled 3D distance; the vertex validity rule
    (end vertices given) refuses almost none of the true stitches (2 of 135: a collar joined the wrong way round
    first, by its placed ends, leaves a torso shoulder no valid orientation) and costs the rule little."""
    from gp_data.config import DEFAULT
    from gp_data.pattern.seams import same_direction, _VertexMerge, loop_adjacency, pattern_edges, rigid_pairs
    from gp_data.stages.remesh import spacing_for_density

    hit = {"z 1": 0, "z 0.3": 0, "valid": 0}
    total = refused = 0
    for folder in sorted((DATA / "specs").iterdir()):
        pat = load_pattern(spec_file(folder))
        seg, lens, pts, out, panel, stitched, ends = pattern_edges(pat, spacing_for_density(DEFAULT.density_cm2))
        true = {(min(a, b), max(a, b)) for a, b in stitched.tolist()}
        total += len(true)
        # both sides of every stitch carry the same segment count, whatever their lengths
        assert (seg[stitched[:, 0]] == seg[stitched[:, 1]]).all()
        merge = _VertexMerge(ends, panel)
        refused += sum(merge.add(a, b, same_direction(pts[a], pts[b])) is None for a, b in stitched.tolist())
        for case, z, v in (("z 1", 1.0, None), ("z 0.3", 0.3, None), ("valid", 0.3, ends)):
            got, same = rigid_pairs(seg, lens, pts, out, panel, loop_adjacency(panel), z_weight=z, ends=v)
            assert len(np.unique(got)) == got.size and len(same) == len(got)  # one-to-one
            got = {tuple(p) for p in got.tolist()}
            hit[case] += len(got & true)
            if case == "z 0.3":
                darts = {p for p in true if panel[p[0]] == panel[p[1]]}
                assert darts <= got, folder.name
    # measured 124/135 (z scaled by 0.3) vs 106/135 (plain 3D distance; session 6: 117 vs 91, before the
    # structure rules, which help both)
    assert hit["z 0.3"] >= 0.9 * total and hit["z 0.3"] >= hit["z 1"] + 0.12 * total, (hit, total)
    assert refused <= 2 and hit["valid"] >= hit["z 0.3"] - 0.05 * total, (refused, hit, total)  # 124 vs 124


def _true_rigid(folder):
    """A true pattern's edges as the rigid rule sees recovered ones, and its stitches as a set of pairs."""
    from gp_data.config import DEFAULT
    from gp_data.pattern.seams import pattern_edges
    from gp_data.stages.remesh import spacing_for_density

    pat = load_pattern(spec_file(folder))
    seg, lens, pts, out, panel, stitched, ends = pattern_edges(pat, spacing_for_density(DEFAULT.density_cm2))
    return pat, (seg, lens, pts, out, panel, ends), {(min(a, b), max(a, b)) for a, b in stitched.tolist()}


def _rigid(edges, **kw):
    from gp_data.pattern.seams import loop_adjacency, rigid_pairs

    seg, lens, pts, out, panel, ends = edges
    got, _ = rigid_pairs(seg, lens, pts, out, panel, loop_adjacency(panel), ends=ends, **kw)
    return got


def test_rigid_pairs_join_the_garment_into_one_piece():
    """Every one of the 300 gcd-specs is one piece (its stitch graph over panels is connected); on a shipped
    spec the cheapest pairing is not: a waistband front and back sewn to each other (rand_03EQU44RFB; before
    the V rule a hood sewn only to its twin on rand_00YONAPXZE too). ``seams.connect`` joins the pieces by the
    cheapest valid moves, and finds true stitches doing it (measured 20 -> 22 of 22)."""
    from gp_data.pattern.seams import _components

    for name, gain in (("rand_03EQU44RFB", 2),):
        pat, edges, true = _true_rigid(DATA / "specs" / name)
        panel = edges[4]
        hits, pieces = {}, {}
        for joined in (False, True):
            got = _rigid(edges, connected=joined)
            assert len(np.unique(got)) == got.size  # one-to-one
            hits[joined] = len({tuple(p) for p in got.tolist()} & true)
            pieces[joined] = len(np.unique(_components(panel[got], len(pat.panels))))
        assert pieces == {False: 2, True: 1}, (name, pieces)
        assert hits[True] >= hits[False] + gain, (name, hits)


def test_rigid_pairs_keep_long_edges_first():
    """Validity conflicts refuse the short edge's pair: on rand_00YONAPXZE a cuff's 5 cm side paired, cheaply
    and wrongly, with the torso's 5 cm edge below the armhole used to leave the sleeve caps no valid way into
    the armholes (taken in cost order), so each cap went to its front/back twin. Longer edges first, the four
    armhole stitches are found with the validity step as without it."""
    pat, edges, true = _true_rigid(DATA / "specs" / "rand_00YONAPXZE")
    panel = edges[4]
    names = [pat.panels[j].name for j in panel.tolist()]
    arm = {p for p in true if {names[p[0]], names[p[1]]} in ({"right_sleeve_b", "right_btorso"},
                                                              {"right_sleeve_f", "right_ftorso"},
                                                              {"left_sleeve_b", "left_btorso"},
                                                              {"left_sleeve_f", "left_ftorso"})}
    assert len(arm) == 4
    got = {tuple(p) for p in _rigid(edges).tolist()}
    assert arm <= got


def test_rigid_pairs_respect_the_mirror_symmetry():
    """A pants cuff's front and back (twins: the same x, y) are sewn at their sides; the other leg's cuff
    mirrors them across the body's plane, nearer than the twin. Mirror pairs off the plane whose edges have
    twins are no candidates (on the 300 gcd-specs never a stitch): on rand_033UAN6C0K both cuffs' side seams
    are found (measured 26 -> 28 of 32 true stitches)."""
    pat, edges, true = _true_rigid(DATA / "specs" / "rand_033UAN6C0K")
    names = [f"{pat.panels[j].name}:{k}" for j in range(len(pat.panels)) for k in range(len(pat.panels[j].edges))]
    got = {(names[a], names[b]) for a, b in _rigid(edges).tolist() if (a, b) in true}
    assert {("pant_r_cuff_b:2", "pant_r_cuff_f:1"), ("pant_l_cuff_b:1", "pant_l_cuff_f:3")} <= got
    assert len(got) >= 30  # 30 since the fold rules


def test_rigid_pairs_sew_no_vees():
    """Two edges of two panels that meet at one end only and part (a V), or two straight ones on one line apart
    (stacked strips' sides), are never a stitch on the 300 gcd-specs, yet the nearest pairing took 389 and 112
    of them. No pair of the rule is one on the shipped specs, and the edges they held find their partners:
    rand_00YONAPXZE 48 -> 50 of 54 (the V), rand_033UAN6C0K 28 -> 30 of 32 (pants cuffs on one line)."""
    from gp_data.pattern.seams import _vees

    for folder in sorted((DATA / "specs").iterdir()):
        pat, edges, true = _true_rigid(folder)
        got = _rigid(edges)
        pts, panel = edges[2], edges[4]
        i, j = got.T
        vee = _vees(pts, np.r_[i, j], np.r_[j, i])[i, j] & (panel[i] != panel[j])
        assert not vee.any(), folder.name
        want = {"rand_00YONAPXZE": 50, "rand_023FMIGQK0": 22, "rand_033UAN6C0K": 30, "rand_03EQU44RFB": 22}
        assert len({tuple(p) for p in got.tolist()} & true) >= want[folder.name], folder.name


def test_rigid_pairs_sew_no_half_facing_coplanar_edges():
    """Two panels placed in one plane are sewn where their edges face each other (or coincide); an edge pair of
    which only one has the other on its outer side would fold a panel over, and is never a stitch on the 300
    gcd-specs. Without that candidate the rule finds all 34 stitches of rand_080HTM498A (25 with it)."""
    from gp_data.pattern.seams import _half_facing

    pat, edges, true = _true_rigid(shared_dir("gcd-specs") / "rand_080HTM498A")
    got = _rigid(edges)
    pts, out, panel = edges[2], edges[3], edges[4]
    i, j = got.T
    assert not (_half_facing(pts, out, np.r_[i, j], np.r_[j, i])[i, j] & (panel[i] != panel[j])).any()
    assert len({tuple(p) for p in got.tolist()} & true) == 34


def test_rigid_pairs_take_coincident_edges_first():
    """Edges that coincide in the placement (a collar's centre seam, its halves placed side by side) are sewn
    before any other pair: taken in length order, a longer pair joined their ends first and the validity step
    refused them (19 times on the 300 gcd-specs' true patterns, 2 after)."""
    folder = shared_dir("gcd-specs") / "rand_05V1M7JE75"
    pat, edges, true = _true_rigid(folder)
    names = [f"{pat.panels[j].name}:{k}" for j in range(len(pat.panels)) for k in range(len(pat.panels[j].edges))]
    got = {(names[a], names[b]) for a, b in _rigid(edges).tolist()}
    assert {("right_collar_back:2", "left_collar_back:1"), ("right_collar_front:1", "left_collar_front:2")} <= got


def test_rigid_assignment_leaves_unsewn_edges_single():
    """Forced to pair every edge, the assignment crowds true pairs out with hems and necklines; an edge may
    stay single at the cost of a pair 30 cm apart (the greedy fill pairs what is left afterwards). On the
    300 gcd-specs' true patterns 0.9137 -> 0.9255; rand_1ZDEOMUKAJ's 41 stitches are all found (34 when forced)."""
    folder = shared_dir("gcd-specs") / "rand_1ZDEOMUKAJ"
    pat, edges, true = _true_rigid(folder)
    hits = {sg: len({tuple(p) for p in _rigid(edges, single=sg).tolist()} & true) for sg in (30.0, 1e8)}
    assert hits == {30.0: 41, 1e8: 34}, hits


def test_flat_panels_mean_a_rigid_placement():
    """A rigidly placed garment whose two torso halves touch along the centre (22% of its loop particles on
    seams, above the seam-share rule's 0.22) is still told from a drape: every panel lies in a plane (2e-7;
    drape panels 0.05 and more). Its 15 stitches are all found (2 when only the seam share decides)."""
    import dataclasses

    from gp_data.pattern.vectorize import DEFAULT_VECTORIZE

    g, _, layout, parts = garment_particles(shared_dir("gcd-specs") / "rand_23BLKKML24")
    hits = {}
    for tol in (DEFAULT_VECTORIZE.flat_tol, -1.0):  # -1: no panel counts as flat
        cfg = dataclasses.replace(DEFAULT_VECTORIZE, flat_tol=tol)
        rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name, config=cfg)
        hits[tol] = _packed_scores(g, layout, rp)["stitches_hit"]
    assert hits == {DEFAULT_VECTORIZE.flat_tol: 15, -1.0: 2}, hits


def test_godet_inserts_fill_their_slits():
    """GarmentCode lays godet inserts out in a row wider than the skirt: by placed distance an insert's sides
    go to its front/back twin and the slit's two sides to each other, as a dart. A slit that a wedge of another
    panel fills (equal segment counts and lengths; no dart of the 300 gcd-specs has one) takes the wedge:
    rand_04IMMO8WDD's 16 insert stitches are all found (0 without the rule), rand_2IOVWQGJNP's 20 (4 without)."""
    for name, n, without in (("rand_04IMMO8WDD", 16, 0), ("rand_2IOVWQGJNP", 20, 4)):
        pat, edges, true = _true_rigid(shared_dir("gcd-specs") / name)
        names = [pat.panels[j].name for j in edges[4].tolist()]
        godet = {p for p in true if names[p[0]].startswith("ins_") != names[p[1]].startswith("ins_")}
        assert len(godet) == n
        for rule, want in ((True, n), (False, without)):
            got = {tuple(p) for p in _rigid(edges, godets=rule).tolist()}
            assert len(godet & got) == want, (name, rule, len(godet & got))


def test_coincidence_pairs_need_a_majority():
    """Two 12-particle loops touching at one interior particle: no stitch (and no crash when no vote is left)."""
    from gp_data.pattern.loops import Loops, edge_ids
    from gp_data.pattern.seams import coincidence_pairs

    lp = Loops(np.arange(24), np.repeat([0, 1], 12), np.array([0, 12, 24]))
    v = np.zeros(24, bool)
    v[[0, 6, 12, 18]] = True
    edge_of, first = edge_ids(lp, v)
    assert edge_of.tolist() == [0] * 6 + [1] * 6 + [2] * 6 + [3] * 6 and first.tolist() == [0, 6, 12, 18]
    segments = np.full(4, 6)
    one = coincidence_pairs(lp, v, edge_of, segments, np.array([1, 13]), np.array([13, 1]))
    assert one.shape == (0, 2)
    seam = np.arange(1, 6)  # every interior particle of edge 0 on edge 2 (reversed): a stitch
    pairs = coincidence_pairs(lp, v, edge_of, segments, np.r_[seam, 18 - seam], np.r_[18 - seam, seam])
    assert pairs.tolist() == [[0, 2]]


@pytest.mark.parametrize("folder", ["specs/rand_00YONAPXZE", "sim/rand_OOBCHDEW8C"])
def test_loops_hold_every_boundary_particle_once(folder):
    """Completed loops: each recovered panel's loop visits every boundary particle of its cluster exactly once, and
    every true pattern vertex is on a loop."""
    from scipy.spatial import cKDTree

    from gp_data.pattern.loops import panel_loops
    from gp_data.pattern.vectorize import DEFAULT_VECTORIZE, _panels

    g, _, layout, parts = garment_particles(DATA / folder)
    uv, xyz = parts.uv.astype(np.float64), parts.xyz.astype(np.float64)
    uv, labels, regions, s, _ = _panels(uv, xyz, parts.boundary, DEFAULT_VECTORIZE)
    lp = panel_loops(regions, uv, parts.boundary, labels, s)
    assert len(np.unique(lp.idx)) == len(lp.idx)
    for k in range(len(regions)):
        want = np.flatnonzero(parts.boundary & (labels == k))
        assert np.array_equal(np.sort(lp.idx[lp.loop == k]), want)
    vertices = np.concatenate([pl.apply(p.vertices) for p, pl in zip(g.pattern.panels, layout.placements)])
    d, j = cKDTree(uv).query(vertices)
    assert d.max() < 1e-3 and np.isin(j, lp.idx).all()


def test_shipped_drapes_recover_every_edge():
    """The five shipped drapes, from clean particles: every matched panel has its true edge count (thin darts,
    straps and tight crotch curves included), and the stitches are found (measured: 0.9368 of 95)."""
    scores = []
    for folder in sorted((DATA / "sim").iterdir()):
        g, _, layout, parts = garment_particles(folder)
        scores.append(_packed_scores(g, layout, recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)))
    s = M.summarize_patterns(scores)
    assert s["panel_acc"] == 1.0 and s["edge_acc"] == 1.0 and s["panel_iou"] > 0.99, s
    assert s["stitch_acc"] >= 0.93, s


def test_reorder_restores_scrambled_stretches(shirt):
    """Stretches of a real loop scrambled the ways a region ring goes wrong (a piece run backwards, two pieces
    swapped, two sides interleaved) are put back exactly by the local re-ordering, and a right loop is left
    alone."""
    from gp_data.pattern.loops import Loops, panel_loops, reorder
    from gp_data.pattern.vectorize import DEFAULT_VECTORIZE, _panels

    g, _, layout, parts = shirt
    uv, labels, regions, s, _ = _panels(parts.uv.astype(np.float64), parts.xyz.astype(np.float64), parts.boundary,
                                        DEFAULT_VECTORIZE)
    lp = panel_loops(regions, uv, parts.boundary, labels, s)
    assert np.array_equal(reorder(lp, uv, s).idx, lp.idx)
    k = int(np.argmax(np.diff(lp.start)))
    a = int(lp.start[k]) + 10
    for scramble in (lambda x: x[::-1], lambda x: np.r_[x[4:], x[:4][::-1]], lambda x: np.r_[x[0::2], x[1::2]]):
        idx = lp.idx.copy()
        idx[a:a + 8] = scramble(idx[a:a + 8])
        assert not np.array_equal(idx, lp.idx)
        assert np.array_equal(reorder(Loops(idx, lp.loop, lp.start), uv, s).idx, lp.idx)
    # one particle taken far along the loop (a dart tip the ring gave to a nearby edge): put back
    idx = lp.idx.copy()
    idx[a:a + 41] = np.r_[idx[a + 1:a + 41], idx[a]]
    assert np.array_equal(reorder(Loops(idx, lp.loop, lp.start), uv, s).idx, lp.idx)


def test_arc_factor_turns_circle_chords_into_arcs():
    """On a circle sampled at equal arcs, chord x arc factor is the arc length exactly; a corner's turning is not
    taken for curvature (the segments beside it keep the factor of their other end)."""
    from gp_data.pattern.loops import _arc_factor, turning

    n, r = 24, 5.0
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    p = r * np.c_[np.cos(t), np.sin(t)]
    nxt, prv = np.roll(np.arange(n), -1), np.roll(np.arange(n), 1)
    ang = turning(p, prv, nxt)
    chord = np.linalg.norm(p[nxt] - p, axis=1)
    corner = np.zeros(n, dtype=bool)
    assert np.allclose(chord * _arc_factor(ang, corner, nxt), r * 2 * np.pi / n, rtol=1e-12)
    corner[3] = True
    ang2 = ang.copy()
    ang2[3] = 90.0
    f = _arc_factor(ang2, corner, nxt)
    assert np.allclose(f * chord, r * 2 * np.pi / n, rtol=1e-12)


def test_strand_cycle_orders_shuffled_outlines():
    """From the boundary particles alone, shuffled, the regular triples of gp_data's even sampling give back
    every loop of the five shipped drapes exactly (the order recovery keeps, counter-clockwise); two separate
    outlines are not one cycle (None)."""
    from gp_data.pattern.loops import panel_loops
    from gp_data.pattern.strands import strand_cycle
    from gp_data.pattern.vectorize import DEFAULT_VECTORIZE, _panels

    rng = np.random.default_rng(0)
    n = 0
    for folder in sorted((DATA / "sim").iterdir()):
        _, _, _, parts = garment_particles(folder)
        uv, labels, regions, s, _ = _panels(parts.uv.astype(np.float64), parts.xyz.astype(np.float64),
                                            parts.boundary, DEFAULT_VECTORIZE)
        lp = panel_loops(regions, uv, parts.boundary, labels, s)
        for k in range(len(lp.start) - 1):
            ids = lp.idx[lp.start[k]:lp.start[k + 1]]
            shuffled = ids[rng.permutation(len(ids))]
            got = shuffled[strand_cycle(uv[shuffled], s)]
            assert np.array_equal(np.roll(got, -int(np.flatnonzero(got == ids[0])[0])), ids), (folder.name, k)
            n += 1
    assert n == 39
    t = np.linspace(0, 4, 41)[:-1]
    square = np.c_[np.clip(t, 0, 1) - np.clip(t - 2, 0, 1), np.clip(t - 1, 0, 1) - np.clip(t - 3, 0, 1)] * 10
    assert strand_cycle(square, 1.0) is not None
    assert strand_cycle(np.vstack([square, square + 50]), 1.0) is None


def test_uncross_makes_loops_simple(shirt, tmp_path):
    """A loop whose stretch runs backwards crosses itself; uncross puts it back exactly. The recovered patterns of
    the shipped rigid specs are written and read back by our own spec parser (which refuses a self-intersecting
    panel)."""
    from gp_data.pattern.loops import Loops, panel_loops, uncross
    from gp_data.pattern.tensor import write_specification
    from gp_data.pattern.vectorize import DEFAULT_VECTORIZE, _panels

    g, _, layout, parts = shirt
    uv, labels, regions, s, _ = _panels(parts.uv.astype(np.float64), parts.xyz.astype(np.float64), parts.boundary,
                                        DEFAULT_VECTORIZE)
    lp = panel_loops(regions, uv, parts.boundary, labels, s)
    k = int(np.argmax(np.diff(lp.start)))
    a = int(lp.start[k]) + 5
    idx = lp.idx.copy()
    idx[a:a + 10] = idx[a:a + 10][::-1]
    assert np.array_equal(uncross(Loops(idx, lp.loop, lp.start), uv).idx, lp.idx)
    for folder in sorted((DATA / "specs").iterdir()):
        g, _, _, parts = garment_particles(folder)
        rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
        back = load_pattern(write_specification(rp.pattern, tmp_path / f"{g.name}_specification.json"))
        assert len(back.panels) == len(rp.pattern.panels) and len(back.stitches) == len(rp.pattern.stitches)


def test_tight_curves_and_thin_wedges_make_no_extra_vertices():
    """A gcd-spec with hoods (U-turn tips sampled at 20-40 degrees a step, where turning and chords vary along
    the curve) and back torsos with a thin dart whose region ring passed an interior particle: the loops hold
    boundary particles only, and the hoods and back torsos recover their true edge counts (before 2026-12-24:
    hoods 10 edges of 5, from spikes, turning maxima and chord-ratio steps on the curve; back torsos 15 of 13)."""
    from gp_data.pattern.loops import panel_loops
    from gp_data.pattern.vectorize import DEFAULT_VECTORIZE, _panels

    _, _, _, parts = garment_particles(shared_dir("gcd-specs") / "rand_0MB6TJ5KYI")
    uv, labels, regions, s, _ = _panels(parts.uv.astype(np.float64), parts.xyz.astype(np.float64), parts.boundary,
                                        DEFAULT_VECTORIZE)
    lp = panel_loops(regions, uv, parts.boundary, labels, s)
    assert parts.boundary[lp.idx].all()
    g, got = _recovered_edge_counts("rand_0MB6TJ5KYI")
    for name in ("right_hood", "left_hood", "right_btorso", "left_btorso"):
        assert got[name] == len(g.pattern.panels[g.pattern.panel_index(name)].edges), (name, got)


@pytest.mark.parametrize("name, panels", [("rand_2EJ1B8VRYH", ("right_btorso", "left_btorso")),
                                          ("rand_0734NLMRN9", ("right_ftorso", "left_ftorso"))])
def test_strands_replace_a_crossing_loop(name, panels):
    """A back torso whose thin dart the local re-ordering joins to the armhole curve above it (a loop cheaper than
    the true outline but crossing itself): the strand cycle, simple and cheaper than the uncrossed loop, is taken
    instead (before 2026-12-24, session 7: the left back torso 18 edges of 13, after the uncrossing had made its
    loop simple the wrong way); where the uncrossed loop is the cheaper (a front torso, the strand cycle 20% dearer
    and wrong: 9 edges of 6 when taken), it is kept."""
    g, got = _recovered_edge_counts(name)
    for p in panels:
        assert got[p] == len(g.pattern.panels[g.pattern.panel_index(p)].edges), (p, got)


@pytest.mark.parametrize("name, panels", [("rand_265AEA87Y9", ("right_hood", "left_hood")),
                                          ("rand_1YMR466YTG", ("right_ftorso", "left_ftorso"))])
def test_no_second_vertex_beside_a_spacing_step(name, panels):
    """A curve meeting a corner turns most at the particle before the corner, where the spacing steps; that
    turning, under 45 degrees and without a step of its own, is the same vertex seen twice (before 2026-12-24,
    session 7: one edge too many on each of these panels)."""
    g, got = _recovered_edge_counts(name)
    for p in panels:
        assert got[p] == len(g.pattern.panels[g.pattern.panel_index(p)].edges), (p, got)


def test_vertex_one_segment_from_a_corner():
    """On a straight run, a vertex one segment from a corner steps the chord (here by 0.8-1.5%) while the
    corner's own change beside it is ten times larger: the chord-ratio test compares with the other side only
    (before 2026-12-24, session 7: 8 panels of this spec one edge short, skirt panels and front torsos)."""
    g, got = _recovered_edge_counts("rand_1ZTLDGVYXC")
    for name in ("skirt_panel_1", "skirt_panel_2", "skirt_panel_3", "skirt_panel_7", "right_ftorso", "left_ftorso"):
        assert got[name] == len(g.pattern.panels[g.pattern.panel_index(name)].edges), (name, got)


def test_small_bend_between_straight_runs():
    """A skirt whose sides bend by 7.5 degrees between two straight edges (under the 8 degree spike test): on
    clean particles both neighbours of the bend turn by ~0, so 3 degrees are enough for a corner (before
    2026-12-24, session 7: skirt front and back one edge short)."""
    g, got = _recovered_edge_counts("rand_1LVXR8X01T")
    for name in ("skirt_front", "skirt_back"):
        assert got[name] == len(g.pattern.panels[g.pattern.panel_index(name)].edges), (name, got)


def test_order_costs_equal_path_costs_bitwise():
    """The loop steps' cost tables (every triple's turning, every pair's length, looked up per order) give the
    very values :func:`loops.path_costs` gives on the polylines, so the table form changes no choice."""
    from gp_data.pattern.loops import _block_moves, _permutations, order_costs, path_costs

    rng = np.random.default_rng(0)
    for n, orders in ((10, _permutations(6)), (18, _block_moves(14))):
        nodes = rng.normal(size=(3, n, 2)) * 4.0
        inner = orders + 2
        seq = np.concatenate([np.broadcast_to([0, 1], (len(orders), 2)), inner,
                              np.broadcast_to([n - 2, n - 1], (len(orders), 2))], axis=1)
        want = np.stack([path_costs(w[seq], 2.2) for w in nodes])
        assert np.array_equal(order_costs(nodes, seq, 2.2), want)


def test_small_chord_step_between_steady_chords():
    """A skirt front split where the spacing steps by 2e-4 to 4e-4 only (two edges of nearly the same h), on
    steady chords (neighbours' changes ~1e-6): the chord-ratio test's floor is 1e-4, above float32's ~1e-5
    (before 2026-12-24, session 7: 1e-3, and the skirt front 8 edges of 9)."""
    g, got = _recovered_edge_counts("rand_0A36YXPNV0")
    assert got["skirt_front"] == len(g.pattern.panels[g.pattern.panel_index("skirt_front")].edges) == 9, got


BOX = ("rand_1W5S805WDS", "rand_2SKQXSTILZ")  # GarmentCode's box meshes of two gcd-specs (tests/data_extra)


@pytest.mark.parametrize("name", BOX)
def test_recovers_garmentcode_box_meshes_exactly(name):
    """On GarmentCode's own box mesh (seams welded) every panel, edge and stitch comes back, and nothing more:
    a shirt with cuffs (42 stitches, 16 panels) and one with collars and a waistband (36, 10)."""
    g, _, layout, parts = garment_particles(EXTRA / "box" / name)
    assert g.source_kind == "box"
    rp = recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name)
    s = _packed_scores(g, layout, rp)
    assert (s["panel_acc"], s["edge_acc"], s["stitch_acc"]) == (1.0, 1.0, 1.0), s
    assert s["stitches_pred"] == s["stitches_true"] == len(g.pattern.stitches), s
    assert s["panel_iou"] > 0.99, s


def test_short_seams_pair_by_their_ends_and_curved_seams_by_a_looser_vote(monkeypatch):
    """What each rule adds on the two box meshes (measured): without pairing by ends the cuffs' and
    collars' one-segment side seams are lost (42 -> 37, 36 -> 32 stitches); with the votes at the vertex
    tolerance (0.05 s) one curved collar seam, whose sides meet the welded seam up to 0.2 s apart, is lost."""
    import dataclasses

    from gp_data.pattern import vectorize as V

    def hits(config=V.DEFAULT_VECTORIZE):
        out = []
        for name in BOX:
            g, _, layout, parts = garment_particles(EXTRA / "box" / name)
            s = _packed_scores(g, layout, recover_pattern(parts.uv, parts.xyz, parts.boundary, config=config))
            assert s["stitches_pred"] == s["stitches_hit"], s  # each rule loses stitches, never adds a wrong one
            out.append(s["stitches_hit"])
        return out

    assert hits(dataclasses.replace(V.DEFAULT_VECTORIZE, seam_coincide=V.DEFAULT_VECTORIZE.coincide)) == [42, 35]
    monkeypatch.setattr(V, "endpoint_pairs", lambda *a, **k: np.zeros((0, 2), np.int64))
    assert hits() == [37, 32]


def test_endpoint_pairs_need_free_one_segment_edges_that_meet_at_both_ends():
    """Four one-segment edges, 0 and 1 on loop 0, 2 and 3 on loop 1: 0 meets 2 at both ends, reversed, and
    1 meets 3 at one end only; nothing for a taken edge, two-segment edges or two partners."""
    from gp_data.pattern.seams import endpoint_pairs

    first, last = np.array([0, 1, 10, 11]), np.array([1, 2, 11, 12])
    loop, seg = np.array([0, 0, 1, 1]), np.ones(4, np.int64)
    def meet(*pp):  # seam pairs of loop positions, both directions
        a, b = np.array(pp).T
        return np.r_[a, b], np.r_[b, a]

    pa, pb = meet((0, 11), (1, 10), (2, 12))
    none = np.zeros(0, np.int64)
    assert endpoint_pairs(first, last, loop, seg, pa, pb, none).tolist() == [[0, 2]]
    assert endpoint_pairs(first, last, loop, seg, pa, pb, np.array([2])).tolist() == []
    assert endpoint_pairs(first, last, loop, np.array([2, 1, 2, 1]), pa, pb, none).tolist() == []
    # edge 3 now meets edge 1 at both ends (same direction) and edge 0 (reversed), and edge 0 meets 2 and 3:
    # each of 0 and 3 has two partners, so none is sure; edge 1's one partner (3) is not mutual
    pa2, pb2 = meet((0, 11), (1, 10), (2, 12), (1, 11), (0, 12))
    assert endpoint_pairs(first, last, loop, seg, pa2, pb2, none).tolist() == []
    pa3, pb3 = meet((1, 11), (2, 12))  # only 1 and 3 meet, in the same direction
    assert endpoint_pairs(first, last, loop, seg, pa3, pb3, none).tolist() == [[1, 3]]


def test_box_mesh_particles_are_not_taken_for_noise(tmp_path):
    """A many-panel skirt's box mesh (the shipped drape's own, its draped mesh left out): narrow panels whose
    boundary particles sit on the welded seams fit no local affine map of xyz (residual 0.54 s), but their
    (u, v) is as even as any clean sampling, so it is not denoised: all 11 panels and 21 stitches come back.
    Noise of 0.2% of the pattern extent is still seen as noise, there and on a clean drape."""
    import broken_inputs as bi

    from gp_data.pattern.vectorize import _is_noisy

    name = "rand_LFTCUPK1PE"
    box = bi.copy_garment(tmp_path, name, drop=("_sim.obj", "_sim.ply"))
    rng = np.random.default_rng(0)
    for folder in (box, DATA / "sim" / name):
        g, _, layout, parts = garment_particles(folder)
        uv, xyz = parts.uv.astype(np.float64), parts.xyz.astype(np.float64)
        assert not _is_noisy(uv, xyz)
        assert _is_noisy(uv + rng.normal(0.0, 0.002 * np.ptp(uv, axis=0).max(), uv.shape), xyz)
        s = _packed_scores(g, layout, recover_pattern(parts.uv, parts.xyz, parts.boundary))
        assert (s["panel_acc"], s["edge_acc"], s["stitches_hit"], s["stitches_pred"]) == (1.0, 1.0, 21, 21), s


def test_gc_boxmesh_write_gives_garmentcodes_own_box_mesh(tmp_path):
    """benchmarks/gc_boxmesh_write.py (GarmentCode's mesher, in its own venv) makes of a shipped drape's spec
    exactly the box mesh GarmentCode made of it: the same welded vertices and faces, the same segmentation."""
    import subprocess

    from conftest import SHARED

    from gp_data.stages import meshio

    tool = SHARED.parent / "tools" / "gc-boxmesh"
    vendor = SHARED.parent / "vendor" / "garmentcode"
    if not tool.is_file() or not vendor.is_dir():
        pytest.skip("../shared/tools/gc-boxmesh or ../shared/vendor/garmentcode not present")
    env = {"PATH": "/usr/bin:/bin"}
    setup = subprocess.run([str(tool)], check=False, capture_output=True, text=True, timeout=900, env=env)
    if '"setup"' in setup.stdout:
        pytest.skip("gc-boxmesh could not set up its venv (offline?)")
    name = "rand_0NZAEEONY5"
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "gc_boxmesh_write.py"
    res = subprocess.run(["/tmp/gc-boxmesh-venv/bin/python", str(script), str(tmp_path), str(DATA / "sim" / name)],
                         check=False, capture_output=True, text=True, timeout=900,
                         env={**env, "PYTHONPATH": str(vendor)})
    assert json.loads(res.stdout.splitlines()[-1])["status"] == "ok", res.stdout + res.stderr
    ours = meshio.read_mesh(tmp_path / name / f"{name}_boxmesh.obj")
    theirs = meshio.read_mesh(DATA / "sim" / name / f"{name}_boxmesh.obj")
    assert np.array_equal(ours.vertices, theirs.vertices) and np.array_equal(ours.faces, theirs.faces)
    seg = f"{name}_sim_segmentation.txt"
    assert (tmp_path / name / seg).read_text() == (DATA / "sim" / name / seg).read_text()
    g, _, layout, parts = garment_particles(tmp_path / name)
    assert g.source_kind == "box" and len(g.meshes) == len(g.pattern.panels)


def test_a_curves_alternating_turning_is_no_corner():
    """A hood's S-curve sampled at 4 segments turns 34, 0, 34 degrees, then meets a 38 degree corner: the last
    sample is a spike, and a spike used to be left out of the arc-length correction of its own chords, so their
    2% shrink looked like a spacing step and split the edge one segment before the corner (both hoods of
    rand_080HTM498A, the only such false vertices in 7,622 of 100 garments). Every panel's edges come back."""
    g, _, layout, parts = garment_particles(EXTRA / "hood" / "rand_080HTM498A")
    s = _packed_scores(g, layout, recover_pattern(parts.uv, parts.xyz, parts.boundary, name=g.name))
    assert s["panel_acc"] == 1.0 and s["edges_ok"] == s["matched"] == 8, s
