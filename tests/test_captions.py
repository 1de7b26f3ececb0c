"""Procedural captions: every phrase is checked against what GarmentCode actually built.

The design parameters say what GarmentCode was asked for; the specification's panel names say
what it made (``right_sleeve_f``, ``sl_left_cuff_skirt_b``, ``right_hood``, ``skirt_panel_7``,
``ins_skirt_front_2``, ``wb_front``, ``pant_f_r`` ...). A caption phrase must agree with them.
"""
import json
import re
from collections import Counter

import numpy as np
import pytest
import yaml
from conftest import SHARED, SIM_FIXTURES, SPEC_FIXTURES

from gp_data.errors import GarmentError
from gp_data.stages import captions as C

TYPES = {"shirt", "dress", "skirt", "pants", "jumpsuit"}


def _shared_folders():
    out = []
    for sub in ("gcd-specs", "garmentcode-sim"):
        d = SHARED / sub
        if d.is_dir():
            out += sorted(p for p in d.iterdir() if p.is_dir())
    return out


ALL = SIM_FIXTURES + SPEC_FIXTURES + _shared_folders()


def _panels(folder):
    doc = json.loads((folder / f"{folder.name}_specification.json").read_text())
    return set(doc["pattern"]["panels"])


def _expected_from_panels(names: set) -> dict:
    """What the built pattern shows, independent of the design parameters."""
    sleeves = sum(f"{s}_sleeve_f" in names for s in ("left", "right"))
    cuffs = set()
    for s in ("left", "right"):
        band, flounce = f"sl_{s}_cuff_f" in names, f"sl_{s}_cuff_skirt_f" in names
        if band or flounce:
            cuffs.add({(True, False): "band cuffs", (False, True): "flounce cuffs",
                       (True, True): "band and flounce cuffs"}[(band, flounce)])
    torso = "right_ftorso" in names
    pants = "pant_f_r" in names
    skirt = any(n.startswith(("skirt_", "ins_skirt")) for n in names)
    return {
        "type": ("jumpsuit" if pants else "dress" if skirt else "shirt") if torso else
                ("pants" if pants else "skirt" if skirt else None),
        "sleeves": sleeves,
        "cuffs": cuffs,
        "hood": "right_hood" in names,
        "collar": "right_collar_front" in names,
        "waistband": "wb_front" in names,
        "many": sum(n.startswith("skirt_panel_") for n in names),
        "godets": sum(n.startswith("ins_skirt") for n in names),
        "pant_cuffs": ("pant_r_cuff_f" in names, "pant_r_cuff_skirt_f" in names),
    }


@pytest.mark.parametrize("folder", ALL, ids=lambda p: p.name)
def test_caption_agrees_with_built_panels(folder):
    caption = C.caption_from_file(folder)
    phrases = C.split_caption(caption)
    exp = _expected_from_panels(_panels(folder))
    assert phrases[0] == exp["type"]  # every garment gets its type, first
    assert sum(p in TYPES for p in phrases) == 1
    has = set(phrases)
    if exp["type"] in ("shirt", "dress", "jumpsuit"):
        assert ("with sleeves" in has) == (exp["sleeves"] == 2)
        assert ("with one sleeve" in has) == (exp["sleeves"] == 1)
        assert ("without sleeves" in has) == (exp["sleeves"] == 0)
        assert {p for p in has if p.endswith("cuffs") and not p.startswith("pants")} == exp["cuffs"]
        assert ("with hood" in has) == exp["hood"]
        assert (("turtleneck" in has) or ("lapel collar" in has)) == exp["collar"]
        assert ("fitted shirt" in has) != ("loose shirt" in has)
        assert ("symmetric top" in has) != ("asymmetric top" in has)
        n_len = sum(p.endswith("sleeves") and p.split()[0] in ("short", "elbow-length", "three-quarter", "long")
                    for p in phrases)
        assert (n_len >= 1) == (exp["sleeves"] >= 1)
    else:  # no top phrase on a bottom-only garment
        assert not has & {"fitted shirt", "loose shirt", "with sleeves", "without sleeves", "symmetric top"}
    assert (("straight waistband" in has) or ("fitted waistband" in has)) == exp["waistband"]
    many = [p for p in phrases if re.fullmatch(r"\d+-panel skirt", p)]
    assert many == ([f"{exp['many']}-panel skirt"] if exp["many"] else [])
    godets = [p for p in phrases if re.fullmatch(r"\d+ godets", p)]
    assert godets == ([f"{exp['godets']} godets"] if exp["godets"] else [])
    assert ("with godets" in has) == bool(exp["godets"])
    band, flounce = exp["pant_cuffs"]
    pant_cuff = {(True, False): "pants with band cuffs", (False, True): "pants with flounce cuffs",
                 (True, True): "pants with band and flounce cuffs"}.get((band, flounce))
    assert {p for p in has if p.startswith("pants with")} == ({pant_cuff} if pant_cuff else set())


def test_tiers_count_the_base_skirt_plus_levels():
    checked = 0
    for folder in ALL:
        phrases = C.split_caption(C.caption_from_file(folder))
        tiers = [p for p in phrases if p.endswith(" tiers")]
        if not tiers:
            continue
        # a tier is a front panel of the stack: skirt_front, skirt_front_1, ... (or a panel ring)
        names = _panels(folder)
        fronts = sum(n == "skirt_front" or re.fullmatch(r"skirt_front_\d+", n) is not None for n in names)
        assert tiers == [f"{fronts} tiers"], (folder.name, sorted(names))
        checked += 1
    if not checked:
        pytest.skip("no tiered skirt among the available garments")


def test_phrase_frequencies_over_shared_specs():
    folders = [p for p in _shared_folders() if p.parent.name == "gcd-specs"]
    if len(folders) < 300:
        pytest.skip("../shared/data/gcd-specs not present")
    freq = C.phrase_frequencies(folders)
    # captured: shown with a failure only (`python -m gp_data.stages.captions DIR` prints the table)
    print(f"phrase frequencies over {len(folders)} GarmentCodeData specs:")
    for phrase, n in freq.items():
        print(f"  {n:4d}  {phrase}")
    assert sum(freq.get(t, 0) for t in TYPES) == len(folders)
    vocab = C.vocabulary()
    for phrase in freq:  # every phrase is documented vocabulary
        assert phrase in vocab or re.fullmatch(r"\d+(-panel skirt| godets| tiers)", phrase), phrase
    assert all(freq.get(p, 0) > 0 for p in ("with sleeves", "without sleeves", "fitted shirt", "loose shirt",
                                             "asymmetric top", "symmetric top", "with hood", "tiered skirt"))


def test_vocabulary_is_documented():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "captions.md").read_text()
    for phrase in C.vocabulary():
        assert f"`{phrase}`" in doc, phrase


# ----------------------------------------------------------------------------- robustness
def _design(folder=SIM_FIXTURES[4]):
    return yaml.safe_load((folder / f"{folder.name}_design_params.yaml").read_text())["design"]


def test_odd_values_never_raise():
    assert C.caption_phrases({}) == []
    assert C.caption_phrases(None) == []
    assert C.caption_phrases({"meta": "x"}) == []
    assert C.caption_phrases({"meta": {"upper": {"v": "Hoodie"}, "bottom": {"v": "Kilt"}}}) == []
    assert C.caption_phrases({"meta": {"upper": {"v": "Shirt"}}}) == ["shirt", "loose shirt", "symmetric top"]
    d = _design()
    full = C.caption_phrases(d)
    # break every numeric and enum leaf in turn: the caption loses phrases, never raises
    def leaves(node, path=()):
        if isinstance(node, dict):
            if "v" in node:
                yield path
            else:
                for k, v in node.items():
                    yield from leaves(v, path + (k,))
    import copy

    for path in leaves(d):
        for bad in ("garbage", None, float("nan"), [1, 2], {"x": 1}, True):
            dd = copy.deepcopy(d)
            node = dd
            for k in path:
                node = node[k]
            node["v"] = bad
            out = C.caption_phrases(dd)
            assert len(set(out)) == len(out)
            if path[0] != "meta":
                assert out[0] == full[0]
    # the {'design': ...} wrapper is accepted
    assert C.caption_phrases({"design": d}) == full


def test_caption_from_file_errors(tmp_path):
    assert C.caption_from_file(tmp_path / "missing_design_params.yaml") is None
    assert C.caption_from_file(tmp_path) is None  # a folder without the file
    bad = tmp_path / "x_design_params.yaml"
    bad.write_text("design: [unclosed")
    with pytest.raises(GarmentError) as e:
        C.caption_from_file(bad)
    assert e.value.category == "bad_yaml" and e.value.file == str(bad)
    bad.write_text("- a list\n- not a mapping\n")
    with pytest.raises(GarmentError) as e:
        C.caption_from_file(bad)
    assert e.value.field == "$"
    bad.write_text("design: 5\n")
    with pytest.raises(GarmentError) as e:
        C.caption_from_file(bad)
    assert e.value.field == "$.design"
    bad.write_text("design: {}\n")
    assert C.caption_from_file(bad) is None  # nothing to say


def test_captions_are_deterministic_and_match_the_phrase_list():
    for folder in SIM_FIXTURES + SPEC_FIXTURES:
        a, b = C.caption_from_file(folder), C.caption_from_file(folder)
        assert a == b and C.split_caption(a) == C.caption_phrases(_design(folder))


def test_known_captions():
    # a dress from tests/data/sim, checked by hand against its design file and pattern.png
    assert C.caption_from_file(SIM_FIXTURES[4]) == (
        "dress; fitted shirt; symmetric top; strapless; without sleeves; straight waistband; "
        "asymmetric circle skirt; slightly flared skirt; mini skirt")
    assert C.caption_from_file(SIM_FIXTURES[1]).startswith("pants; without waistband; shorts")


# ----------------------------------------------------------------------------- sampling
def test_sample_caption_draws_shuffled_subsets():
    cap = C.caption_from_file(SIM_FIXTURES[4])
    phrases = C.split_caption(cap)
    rng = np.random.default_rng(0)
    sizes, kept, orders = Counter(), 0, set()
    n = 3000
    for _ in range(n):
        s = C.split_caption(C.sample_caption(cap, rng))
        assert s and len(set(s)) == len(s) and set(s) <= set(phrases)
        sizes[len(s)] += 1
        kept += phrases[0] in s
        orders.add(tuple(s))
    assert kept / n == pytest.approx(0.8, abs=0.04)  # the type phrase is kept with prob 0.8
    assert set(sizes) == set(range(1, len(phrases) + 1))  # every size occurs
    assert len(orders) > n / 3  # random order, not just random subsets
    # same seed, same samples
    r1, r2 = np.random.default_rng(7), np.random.default_rng(7)
    assert [C.sample_caption(cap, r1) for _ in range(20)] == [C.sample_caption(cap, r2) for _ in range(20)]


def test_sample_caption_min_phrases_and_empty():
    cap = C.caption_from_file(SIM_FIXTURES[4])
    rng = np.random.default_rng(1)
    for _ in range(500):
        assert len(C.split_caption(C.sample_caption(cap, rng, min_phrases=4))) >= 4
    assert len(C.split_caption(C.sample_caption("skirt; mini skirt", rng, min_phrases=5))) == 2
    assert C.sample_caption(None, rng) == "" and C.sample_caption("", rng) == ""
    always = [C.split_caption(C.sample_caption(cap, rng, keep_type_prob=1.0))[0:] for _ in range(50)]
    assert all("dress" in s for s in always)
    never = [C.split_caption(C.sample_caption(cap, rng, keep_type_prob=0.0)) for _ in range(50)]
    assert not any("dress" in s for s in never)
