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


def _same_value(a, b) -> bool:
    """Equal values of equal types, dict keys in the same order (nan equals nan)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, dict):
        return list(a) == list(b) and all(_same_value(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(map(_same_value, a, b))
    return a == b or (isinstance(a, float) and a != a and b != b)


def _yaml_outcome(fn, data: bytes):
    try:
        return "ok", fn(data)
    except yaml.YAMLError as exc:
        return "error", str(exc)


# documents the block fast path must read exactly like PyYAML, or leave to it: YAML 1.1 scalars
# (bool words, octal, hex, underscores, sexagesimal, inf/nan, timestamps), empty values,
# indentless and indented sequences, bad indentation, plain scalars continued on the next line,
# duplicate keys, tabs, CR, BOM, several documents, document markers, non-string keys
HOSTILE_YAML = [
    "a: 1\n", "a:\n", "a:\nb: 1\n", "a: 1", "", "\n", "a: 1\n\n", "  a: 1\n", "- 1\n- 2\n",
    "a: yes\nb: on\nc: 0x1F\nd: 012\ne: 1_000\nf: .inf\ng: -.inf\nh: .nan\ni: 1e3\nj: 1.0e+3\nk: -0.0\nl: 0b101\n",
    "a: ~\nb: Null\nc: Yes\nd: NO\ne: Off\nf: y\ng: n\nh: 0o17\ni: 0.\nj: 1.\nk: .5\nl: 5.e3\nm: +1\nn: -.5\n",
    "a: 1:30\nb: 190:20:30\nc: 2001-12-14\n", "a: ...\n", "...: 1\n", "a: .\n", "a: b\\c\nd: e/f\n",
    "a:\n- 1\n- 2\nb: 3\n", "a:\n  - 1\n  - 2\nb: 3\n", "a:\n  - 1\n- 2\n", "a:\n- x\n  b: 1\n", "a: x\n  b: 1\n",
    "a: x\n  - y\n", "a:\n  b: 1\n c: 2\n", "a: 1\na: 2\n", "a:\n  b:\n    c: 1\n  d: 2\ne: 3\n",
    "a:\n    b: 1\n    c:\n    - x\n    d: 2\n", "a:\n- -1\n- -.5\n", "a:\n-  1\n", "a:  1\n", "a: 1 \n", "a :1\n",
    "a:\n\tb: 1\n", "a: 1\r\n", "\ufeffa: 1\n", "a: 1\n---\nb: 2\n", "---\na: 1\n", "a: 1\n...\n",
    "1: a\n-1: b\n1.5: c\nnull: d\ntrue: e\n", "a:\n  b: 1\nc:\n", "a: 1\nb:\n  c:\n  - 1\n  d: 2\n",
    "a: 'x'\nb: \"y\"\n", "a: &x 1\nb: *x\n", "a: !!str 1\n", "a: [1, 2]\nb: {c: 1}\n", "a: 1 # c\n", "? a\n: 1\n",
    "a: |\n  x\n", "<<: {b: 1}\n", "a: =\n", "a:\n- - 1\n", "a:\n- b: 1\n",
]


def test_load_yaml_equals_pyyaml():
    """The block fast path of ``load_yaml`` gives PyYAML's values (types, key order) or PyYAML's
    own error, on every design file of tests/data and ../shared and on hostile documents; it
    takes the fast path on GarmentCode's own files."""
    files = sorted(p for root in (SHARED, SIM_FIXTURES[0].parent.parent) if root.is_dir()
                   for p in root.rglob("*_design_params.yaml"))
    assert files
    ref_load = lambda d: yaml.load(d, Loader=getattr(yaml, "CSafeLoader", yaml.SafeLoader))  # noqa: E731
    designs = [p.read_bytes() for p in files]
    for data in designs + [h.encode() for h in HOSTILE_YAML]:
        ref, got = _yaml_outcome(ref_load, data), _yaml_outcome(C.load_yaml, data)
        assert ref[0] == got[0] and (ref[1] == got[1] if ref[0] == "error" else _same_value(ref[1], got[1])), data
        block = C._block_yaml(data)
        if block is not C._MISSING:
            assert ref[0] == "ok" and _same_value(block, ref[1]), data
    assert all(C._block_yaml(d) is not C._MISSING for d in designs)
