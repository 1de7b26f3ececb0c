"""Procedural text captions from GarmentCode design parameters.

A caption is a list of short keyword phrases (the seed paper's "'with' vs 'without sleeves',
'fitted' vs 'loose shirt', 'pants' vs 'skirts'"), computed from ``<name>_design_params.yaml``
by fixed rules, stored in the manifest as one string joined by ``"; "``. During training
:func:`sample_caption` draws a random non-empty subset of the phrases in random order.

The vocabulary and every rule are listed in ``docs/captions.md``. The rules follow what
GarmentCode actually builds, checked against the panel names of the 312 real specifications
in ``shared/data`` (e.g. strapless only takes effect on a ``FittedShirt``; an asymmetric top
never gets a collar component; a tiered skirt has ``num_levels + 1`` tiers). Unknown or
malformed values never raise: the phrase that needs them is skipped.
"""
from __future__ import annotations

import math
import os
import re
from pathlib import Path

import numpy as np
import yaml

from gp_data.errors import GarmentError
from gp_data.inputs import check_input_file

SEP = "; "

_MISSING = object()

UPPER_FIT = {"FittedShirt": "fitted shirt", "Shirt": "loose shirt"}
SKIRTS = ("SkirtCircle", "AsymmSkirtCircle", "GodetSkirt", "Skirt2", "SkirtManyPanels", "PencilSkirt", "SkirtLevels")
CIRCLE_FAMILY = ("SkirtCircle", "AsymmSkirtCircle", "SkirtManyPanels")
WAISTBANDS = {"StraightWB": "straight waistband", "FittedWB": "fitted waistband"}
NECKLINES = {
    "CircleNeckHalf": "round neckline",
    "CurvyNeckHalf": "curvy neckline",
    "VNeckHalf": "v-neck",
    "SquareNeckHalf": "square neckline",
    "TrapezoidNeckHalf": "trapezoid neckline",
    "CircleArcNeckHalf": "arc neckline",
    "Bezier2NeckHalf": "curved neckline",
}
COLLARS = {"Turtle": "turtleneck", "SimpleLapel": "lapel collar", "Hood2Panels": "with hood"}
CUFFS = {"CuffBand": "band cuffs", "CuffSkirt": "flounce cuffs", "CuffBandSkirt": "band and flounce cuffs"}

# (upper bound, phrase) tables; a value v gets the first phrase with v < bound.
SLEEVE_LENGTH = ((0.35, "short sleeves"), (0.6, "elbow-length sleeves"), (0.85, "three-quarter sleeves"),
                 (math.inf, "long sleeves"))
"""Sleeve ``length`` = fraction of the arm length (0.1-1.15); the elbow sits near 0.45."""
SKIRT_LENGTH = ((0.3, "mini skirt"), (0.55, "knee-length skirt"), (0.8, "midi skirt"), (math.inf, "maxi skirt"))
"""Skirt ``length`` = hem depth below the hip line as a fraction of the leg length (-0.2-0.95);
measured on the real specs: panel height / leg length = length + 0.27, knee at ~0.43."""
PANTS_LENGTH = ((0.35, "shorts"), (0.55, "knee-length pants"), (0.8, "cropped pants"), (math.inf, "full-length pants"))
CIRCLE_FLARE = ((0.5, "slightly flared skirt"), (1.0, "flared skirt"), (math.inf, "very flared skirt"))
"""``flare-skirt.suns``: the skirt's angle as a fraction of a full circle (0.1-1.95)."""
SKIRT2_FLARE = ((3.0, None), (10.0, "slightly flared skirt"), (math.inf, "flared skirt"))
"""``skirt.flare``: hem widening per side in cm (0-20); measured: hem = waist + 2·flare."""


def _v(design, *keys):
    """The value at ``design[k0][k1]...['v']``; :data:`_MISSING` when any level is absent or odd."""
    node = design
    for k in keys:
        if not isinstance(node, dict) or k not in node:
            return _MISSING
        node = node[k]
    if isinstance(node, dict):
        return node.get("v", _MISSING)
    return node  # tolerate a bare value (hand-written files)


def _num(x) -> float | None:
    if isinstance(x, bool) or not isinstance(x, (int, float)):
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _enum(x):
    """A class-name value: the string, None for an explicit null, :data:`_MISSING` otherwise."""
    return x if (x is None or isinstance(x, str)) else _MISSING


def _flag(x) -> bool | None:
    return x if isinstance(x, bool) else None


def _bucket(value, table) -> str | None:
    x = _num(value)
    if x is None:
        return None
    for bound, phrase in table:
        if x < bound:
            return phrase
    return None


def _add(out: list[str], phrase: str | None) -> None:
    if phrase and phrase not in out:
        out.append(phrase)


def _top_phrases(design: dict, upper: str) -> list[str]:
    out: list[str] = []
    _add(out, UPPER_FIT.get(upper))
    asym = _flag(_v(design, "left", "enable_asym")) is True
    _add(out, "asymmetric top" if asym else "symmetric top")
    # right half reads the top-level parameters, left half reads design['left'] when asymmetric
    halves = [design, design.get("left", {}) if asym else design]
    fitted = upper == "FittedShirt"
    # GarmentCode ignores `strapless` on a loose Shirt (checked: such shirts keep their sleeves)
    strapless = [fitted and _flag(_v(h, "shirt", "strapless")) is True for h in halves]
    if all(strapless):
        _add(out, "strapless")
    elif any(strapless):
        _add(out, "one-shoulder")
    strapped = [h for h, s in zip(halves, strapless) if not s]
    sleeved = [h for h in strapped if _flag(_v(h, "sleeve", "sleeveless")) is False]
    if len(sleeved) == 2:
        _add(out, "with sleeves")
    elif len(sleeved) == 1:
        _add(out, "with one sleeve")
    elif all(_flag(_v(h, "sleeve", "sleeveless")) is not None for h in strapped):
        _add(out, "without sleeves")
    if sleeved and not asym:
        sleeved = sleeved[:1]  # a symmetric top: one set of parameters
    for h in sleeved:
        _add(out, _bucket(_v(h, "sleeve", "length"), SLEEVE_LENGTH))
    for h in sleeved:
        cuff = _v(h, "sleeve", "cuff", "type")
        _add(out, CUFFS.get(cuff) if isinstance(cuff, str) else None)
    for h in strapped if asym else strapped[:1]:
        neck = _v(h, "collar", "f_collar")
        _add(out, NECKLINES.get(neck) if isinstance(neck, str) else None)
    # collar components exist only on symmetric tops with both shoulders (checked on 312 specs)
    if not asym and not any(strapless):
        style = _v(design, "collar", "component", "style")
        _add(out, COLLARS.get(style) if isinstance(style, str) else None)
    return out


def _skirt_phrases(design: dict, bottom: str) -> list[str]:
    out: list[str] = []
    base = bottom
    if bottom == "GodetSkirt":
        b = _v(design, "godet-skirt", "base")
        base = b if b in ("PencilSkirt", "Skirt2") else None
    length_key = {"Skirt2": "skirt", "PencilSkirt": "pencil-skirt", "SkirtCircle": "flare-skirt",
                  "AsymmSkirtCircle": "flare-skirt", "SkirtManyPanels": "flare-skirt", "SkirtLevels": "levels-skirt"}
    if bottom == "SkirtCircle":
        _add(out, "circle skirt")
    elif bottom == "AsymmSkirtCircle":
        _add(out, "asymmetric circle skirt")
    elif bottom == "SkirtManyPanels":
        n = _num(_v(design, "flare-skirt", "skirt-many-panels", "n_panels"))
        _add(out, f"{int(n)}-panel skirt" if n is not None and n == int(n) and n >= 1 else "many-panel skirt")
    elif bottom == "PencilSkirt":
        _add(out, "pencil skirt")
    elif bottom == "SkirtLevels":
        _add(out, "tiered skirt")
        n = _num(_v(design, "levels-skirt", "num_levels"))
        if n is not None and n == int(n) and n >= 0:
            _add(out, f"{int(n) + 1} tiers")  # the base skirt plus num_levels levels
    elif bottom == "GodetSkirt":
        _add(out, "godet skirt")
        _add(out, "with godets")
        n = _num(_v(design, "godet-skirt", "num_inserts"))
        if n is not None and n == int(n) and n >= 1:
            _add(out, f"{int(n)} godets")
    if base == "Skirt2":
        flare = _num(_v(design, "skirt", "flare"))
        if bottom == "Skirt2" and flare is not None:
            _add(out, "straight skirt" if flare < SKIRT2_FLARE[0][0] else "a-line skirt")
        _add(out, _bucket(flare, SKIRT2_FLARE))
    elif base == "PencilSkirt":
        flare = _num(_v(design, "pencil-skirt", "flare"))
        if flare is not None:
            _add(out, "tapered skirt" if flare < 0.9 else ("flared skirt" if flare > 1.15 else None))
    elif base in CIRCLE_FAMILY:
        _add(out, _bucket(_v(design, "flare-skirt", "suns"), CIRCLE_FLARE))
    key = length_key.get(base if bottom == "GodetSkirt" else bottom)
    if key is not None:
        _add(out, _bucket(_v(design, key, "length"), SKIRT_LENGTH))
    return out


def _pants_phrases(design: dict) -> list[str]:
    out: list[str] = []
    _add(out, _bucket(_v(design, "pants", "length"), PANTS_LENGTH))
    flare = _num(_v(design, "pants", "flare"))
    if flare is not None:
        _add(out, "tapered pants" if flare < 0.85 else ("flared pants" if flare > 1.05 else None))
    cuff = _v(design, "pants", "cuff", "type")
    if isinstance(cuff, str) and cuff in CUFFS:
        _add(out, "pants with " + CUFFS[cuff])
    return out


def garment_type(design: dict) -> str | None:
    """The garment-type phrase: shirt, dress, skirt, pants or jumpsuit (None when unknown)."""
    meta = design.get("meta") if isinstance(design, dict) else None
    upper = _enum(_v(meta, "upper")) if isinstance(meta, dict) else _MISSING
    bottom = _enum(_v(meta, "bottom")) if isinstance(meta, dict) else _MISSING
    has_upper = upper in UPPER_FIT
    if bottom in SKIRTS:
        return "dress" if has_upper else "skirt"
    if bottom == "Pants":
        return "jumpsuit" if has_upper else "pants"
    return "shirt" if has_upper else None


def caption_phrases(design: dict) -> list[str]:
    """Keyword phrases describing a GarmentCode design.

    Parameters
    ----------
    design : dict
        The ``design`` mapping of a ``*_design_params.yaml`` (the top-level ``{'design': ...}``
        wrapper is accepted too).

    Returns
    -------
    list of str, deterministic order, no duplicates: the garment type first (when known),
    then top, waistband, skirt or pants phrases. Unknown or malformed values skip their phrase.
    """
    if not isinstance(design, dict):
        return []
    if "design" in design and isinstance(design["design"], dict) and "meta" not in design:
        design = design["design"]
    out: list[str] = []
    _add(out, garment_type(design))
    meta = design.get("meta") if isinstance(design.get("meta"), dict) else {}
    upper, wb, bottom = (_enum(_v(meta, k)) for k in ("upper", "wb", "bottom"))
    if upper in UPPER_FIT:
        for p in _top_phrases(design, upper):
            _add(out, p)
    if isinstance(wb, str) and wb in WAISTBANDS:
        _add(out, WAISTBANDS[wb])
    elif wb is None and (bottom in SKIRTS or bottom == "Pants"):
        _add(out, "without waistband")
    if bottom in SKIRTS:
        for p in _skirt_phrases(design, bottom):
            _add(out, p)
    elif bottom == "Pants":
        for p in _pants_phrases(design):
            _add(out, p)
    return out


def design_params_file(path: str | Path) -> Path:
    """``path`` itself, or ``<folder>/<folder name>_design_params.yaml`` when ``path`` is a folder."""
    p = Path(path)
    if p.is_dir() and not p.name.endswith("_design_params.yaml"):  # a folder under the file's name is refused below
        return p / f"{p.name}_design_params.yaml"
    return p


# Largest design-parameter file read (bytes): GarmentCode's are ~15 KB. The file only feeds the
# caption, so a larger one (a sparse 10 GB file would be read whole) is refused unread.
MAX_DESIGN_BYTES = 1 << 20


_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # C parser: ~10x faster on 700-line files
_TAG = "tag:yaml.org,2002:"
_SCALAR_TAGS = frozenset(_TAG + t for t in ("str", "int", "float", "bool", "null"))


class _NotPlain(Exception):
    """A document the plain construction does not handle (anchor, alias, other tag, complex key)."""


def load_yaml(data: bytes):
    """``yaml.load(data, CSafeLoader)`` (``safe_load`` with the C parser), faster on plain documents.

    Most of the cost of a design file is PyYAML composing a node per value and constructing
    through its generic machinery. A document made only of mappings, sequences and str / int /
    float / bool / null scalars, with scalar keys and no anchors, is built straight from the
    parser's events instead: tags resolved by the loader's own resolver, each scalar by PyYAML's
    own constructor of its tag, so the values are the same. Any other document, and any error,
    goes through ``yaml.load`` whole (so errors are PyYAML's own).
    """
    doc = _block_yaml(data)
    if doc is not _MISSING:
        return doc
    loader = _LOADER(data)
    try:
        loader.get_event()  # stream start
        if loader.check_event(yaml.StreamEndEvent):
            return None
        loader.get_event()  # document start
        doc = _plain(loader)
        loader.get_event()  # document end
        if not loader.check_event(yaml.StreamEndEvent):
            raise _NotPlain  # several documents: yaml.load says so
        return doc
    except (_NotPlain, yaml.YAMLError, ValueError, KeyError, TypeError, AttributeError):
        pass  # anything unusual: PyYAML's own result or error, below
    finally:
        loader.dispose()
    return yaml.load(data, Loader=_LOADER)


# One line of the block layout PyYAML's dump writes (GarmentCode's design files): ``key:``,
# ``key: scalar`` or ``- scalar``, indented by spaces. Keys and scalars are restricted to
# characters that cannot start or be part of any YAML indicator, quote, comment, tag, anchor,
# alias, flow collection or multi-line form, so each is one plain scalar.
_PLAIN = r"(?:[A-Za-z0-9_/\\]|\.[A-Za-z0-9]|-\.?[0-9])[A-Za-z0-9_./\\+-]*"
_BLOCK_LINE = re.compile(rf"( *)(?:- ({_PLAIN})|({_PLAIN}):(?: ({_PLAIN}))?)")
_SCALARS: dict = {}  # plain scalar text -> its value (PyYAML's resolver and constructor)
_LINES: dict = {}  # line -> (indentation, item, key, value) of its _BLOCK_LINE match (most lines recur)


class _Resolve(yaml.constructor.SafeConstructor, yaml.resolver.Resolver):
    """The resolver and constructor classes of ``CSafeLoader`` / ``SafeLoader``, without a parser."""


_RESOLVER = _Resolve()


def _scalar(text: str):
    """The value of the plain scalar ``text``, as PyYAML resolves and constructs it (memoised:
    design files repeat ``v``, ``range``, ``type``, ``float``, ``null`` ... hundreds of times)."""
    v = _SCALARS.get(text, _MISSING)
    if v is _MISSING:
        tag = _RESOLVER.resolve(yaml.ScalarNode, text, (True, False))  # (True, False): a plain scalar
        if tag not in _SCALAR_TAGS:
            raise _NotPlain
        v = _RESOLVER.yaml_constructors[tag](_RESOLVER, yaml.ScalarNode(tag, text))
        if len(_SCALARS) > 1 << 14:
            _SCALARS.clear()
        _SCALARS[text] = v
    return v


def _block_yaml(data: bytes):
    """The document of ``data`` when every line is a :data:`_BLOCK_LINE` forming mappings of
    scalars, mappings and sequences of scalars with consistent indentation; else ``_MISSING``
    (the caller then parses it with PyYAML). Same values as ``yaml.load``: each scalar is
    resolved by PyYAML (:func:`_scalar`); anything the layout does not cover (blank lines,
    comments, duplicate keys, a key without a value, tabs, CR) is left to PyYAML."""
    try:
        lines = data.decode("utf-8").split("\n")
    except UnicodeDecodeError:
        return _MISSING
    if lines[-1] == "":
        lines.pop()
    root: dict = {}
    stack = [(0, root)]  # (indentation, container) from the root to the innermost open one
    opened = None  # (mapping, key, indentation) of a ``key:`` line whose value starts on the next line
    try:
        for line in lines:
            parsed = _LINES.get(line)
            if parsed is None:
                m = _BLOCK_LINE.fullmatch(line)
                if m is None:
                    return _MISSING
                parsed = (len(m.group(1)), m.group(2), m.group(3), m.group(4))
                if len(_LINES) > 1 << 14:
                    _LINES.clear()
                _LINES[line] = parsed
            ind, item, key, val = parsed
            if opened is not None:
                parent, pkey, pind = opened
                opened = None
                if item is not None and ind >= pind:  # a sequence, possibly at the key's own indentation
                    child: list | dict = []
                elif item is None and ind > pind:
                    child = {}
                else:
                    return _MISSING  # an empty value: null, left to PyYAML
                parent[pkey] = child
                stack.append((ind, child))
            else:
                while stack[-1][0] > ind or (item is None and stack[-1][0] == ind and type(stack[-1][1]) is list):
                    stack.pop()
                if stack[-1][0] != ind:
                    return _MISSING
            top = stack[-1][1]
            if item is not None:
                if type(top) is not list:
                    return _MISSING
                top.append(_scalar(item))
                continue
            k = _scalar(key)
            if type(top) is not dict or k in top:
                return _MISSING
            if val is None:
                top[k] = None  # keeps the key's position; replaced by the child opened on the next line
                opened = (top, k, ind)
            else:
                top[k] = _scalar(val)
    except (_NotPlain, yaml.YAMLError, ValueError, TypeError):
        return _MISSING
    return root if lines and opened is None else _MISSING


def _plain(loader):
    """The value of the next node of ``loader``'s event stream (see :func:`load_yaml`)."""
    ev = loader.get_event()
    if isinstance(ev, yaml.AliasEvent) or ev.anchor is not None:
        raise _NotPlain
    tag = ev.tag
    if isinstance(ev, yaml.ScalarEvent):
        if tag is None or tag == "!":
            tag = loader.resolve(yaml.ScalarNode, ev.value, ev.implicit)
        if tag not in _SCALAR_TAGS:
            raise _NotPlain
        return loader.yaml_constructors[tag](loader, yaml.ScalarNode(tag, ev.value))
    implicit = tag is None or tag == "!"
    if isinstance(ev, yaml.SequenceStartEvent) and implicit \
            and loader.resolve(yaml.SequenceNode, None, ev.implicit) == _TAG + "seq":
        out = []
        while not loader.check_event(yaml.SequenceEndEvent):
            out.append(_plain(loader))
        loader.get_event()
        return out
    if isinstance(ev, yaml.MappingStartEvent) and implicit \
            and loader.resolve(yaml.MappingNode, None, ev.implicit) == _TAG + "map":
        out = {}
        while not loader.check_event(yaml.MappingEndEvent):
            if not loader.check_event(yaml.ScalarEvent):
                raise _NotPlain
            key = _plain(loader)
            out[key] = _plain(loader)
        loader.get_event()
        return out
    raise _NotPlain


def load_design(path: str | Path) -> dict | None:
    """The ``design`` mapping of a design-parameter file (or a garment folder).

    Returns None when the file does not exist. Raises ``GarmentError``: ``bad_yaml`` when it is
    not YAML or not a mapping, ``unreadable`` when it is not a regular file (a folder, FIFO,
    device, dangling link: never opened), ``input_too_large`` beyond :data:`MAX_DESIGN_BYTES`.
    """
    p = design_params_file(path)
    if not os.path.lexists(p):
        return None
    check_input_file(p, "design parameters", MAX_DESIGN_BYTES, f"{MAX_DESIGN_BYTES / 2**20:g} MB")
    try:
        doc = load_yaml(p.read_bytes())
    except yaml.YAMLError as exc:
        raise GarmentError("bad_yaml", f"design parameters are not valid YAML: {exc}", file=p) from None
    if doc is None:
        return {}
    if not isinstance(doc, dict):
        raise GarmentError("bad_yaml", "design parameters must be a mapping", file=p, field="$")
    design = doc.get("design", doc)
    if not isinstance(design, dict):
        raise GarmentError("bad_yaml", "`design` must be a mapping", file=p, field="$.design")
    return design


def caption_from_file(path: str | Path) -> str | None:
    """The caption of a garment: its phrases joined by ``"; "``.

    Parameters
    ----------
    path : a ``*_design_params.yaml`` file or the garment folder holding one.

    Returns
    -------
    str, or None when the file is missing or yields no phrase.

    Raises
    ------
    GarmentError
        ``bad_yaml`` when the file exists but is not a YAML mapping.
    """
    design = load_design(path)
    if design is None:
        return None
    phrases = caption_phrases(design)
    return SEP.join(phrases) if phrases else None


def split_caption(caption: str | None) -> list[str]:
    """The phrases of a stored caption (empty list for None or '')."""
    if not caption:
        return []
    return [p.strip() for p in caption.split(SEP.strip()) if p.strip()]


def sample_caption(caption: str | None, rng: np.random.Generator, min_phrases: int = 1,
                   keep_type_prob: float = 0.8) -> str:
    """Training-time caption augmentation: a random non-empty subset of the phrases, shuffled.

    The garment-type phrase (the first one) is kept with probability ``keep_type_prob``; the
    number of other phrases is uniform over what still satisfies ``min_phrases``; the chosen
    phrases are returned in uniformly random order.

    Parameters
    ----------
    caption : a stored caption ('; '-joined phrases) or None
    rng : numpy Generator (the only source of randomness)
    min_phrases : at least this many phrases (fewer only when the caption has fewer)
    keep_type_prob : probability of keeping the garment-type phrase

    Returns
    -------
    str, phrases joined by ``"; "``; '' when the caption has no phrase.
    """
    phrases = split_caption(caption)
    if not phrases:
        return ""
    need = max(1, min(int(min_phrases), len(phrases)))
    head, rest = phrases[0], phrases[1:]
    keep_head = bool(rng.random() < keep_type_prob)
    if len(rest) < need - int(keep_head):  # the others alone cannot reach min_phrases
        keep_head = True
    lo = need - int(keep_head)
    k = int(rng.integers(lo, len(rest) + 1))
    chosen = [rest[i] for i in rng.permutation(len(rest))[:k]]
    if keep_head:
        chosen.append(head)
    order = rng.permutation(len(chosen))
    return SEP.join(chosen[i] for i in order)


def phrase_frequencies(folders) -> dict[str, int]:
    """How many of the given garment folders (or design files) carry each phrase."""
    counts: dict[str, int] = {}
    for f in folders:
        for p in split_caption(caption_from_file(f)):
            counts[p] = counts.get(p, 0) + 1
    return dict(sorted(counts.items(), key=lambda kv: (-kv[1], kv[0])))


def vocabulary() -> list[str]:
    """Every fixed phrase the rules can produce (numbered ones -- ``"<n>-panel skirt"``,
    ``"<n> godets"``, ``"<n> tiers"`` -- apart), in a stable order."""
    words = ["shirt", "dress", "skirt", "pants", "jumpsuit"]
    words += list(UPPER_FIT.values()) + ["symmetric top", "asymmetric top", "strapless", "one-shoulder",
                                         "with sleeves", "with one sleeve", "without sleeves"]
    words += [p for _, p in SLEEVE_LENGTH] + list(CUFFS.values()) + list(NECKLINES.values()) + list(COLLARS.values())
    words += list(WAISTBANDS.values()) + ["without waistband"]
    words += ["circle skirt", "asymmetric circle skirt", "many-panel skirt", "pencil skirt", "tiered skirt",
              "godet skirt", "with godets", "straight skirt", "a-line skirt", "tapered skirt"]
    words += [p for _, p in CIRCLE_FLARE] + [p for _, p in SKIRT2_FLARE if p] + [p for _, p in SKIRT_LENGTH]
    words += [p for _, p in PANTS_LENGTH] + ["tapered pants", "flared pants"] + ["pants with " + c for c in
                                                                                 CUFFS.values()]
    out: list[str] = []
    for w in words:
        _add(out, w)
    return out


def main(argv=None) -> int:
    """``python -m gp_data.stages.captions FOLDER...``: print each garment's caption, then phrase counts.

    A folder holding garment folders (e.g. ``shared/data/gcd-specs``) stands for all of them.
    """
    import sys

    args = [Path(a) for a in (sys.argv[1:] if argv is None else argv)]
    folders = []
    for a in args:
        if a.is_dir() and not design_params_file(a).is_file():
            folders += sorted(p for p in a.iterdir() if p.is_dir())
        else:
            folders.append(a)
    for f in folders:
        print(f"{f.name}\t{caption_from_file(f)}")
    freq = phrase_frequencies(folders)
    print(f"\n{len(folders)} garments")
    for phrase, n in freq.items():
        print(f"{n:6d}  {phrase}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
