"""Parse and validate GarmentCode sewing-pattern specifications.

``load_pattern(path)`` reads ``<name>_specification.json``, validates it against
``schemas/specification.schema.json`` (every violation reported with its JSON path), then
checks what a schema cannot: finite numbers, known curvature types, closed edge loops,
stitches naming existing panels and edges, non-degenerate and simple panel outlines.
Relative control coordinates are converted to absolute panel-local cm.
"""
from __future__ import annotations

import hashlib
import importlib.util
import json
import math
import os
import re
from functools import lru_cache
from pathlib import Path

import numpy as np
import shapely

from gp_data.config import DEFAULT, BuildConfig, is_number
from gp_data.dataset.io import utf8_text, write_text
from gp_data.errors import GarmentError
from gp_data.inputs import check_input_file
from gp_data.geometry import polygon_area
from gp_data.pattern import curves
from gp_data.records import Edge, Panel, Pattern, Stitch, freeze
from gp_data.resources import load_schema

CURVE_KINDS = ("quadratic", "cubic", "circle")


@lru_cache(maxsize=1)
def _validator():
    """The fast boolean check of the specification schema (a function raising on a violation).

    fastjsonschema compiles the schema to Python (~0.3 ms per garment, vs ~30 ms for
    jsonschema). The generated code is kept in gp_data's cache folder under the schema's
    sha256, so a fresh worker imports it (with its .pyc) instead of compiling it (~90 ms).
    """
    schema = load_schema("specification.schema.json")
    key = hashlib.sha256(json.dumps(schema, sort_keys=True).encode()).hexdigest()[:16]
    cache = Path(os.environ.get("GPDATA_CACHE") or Path.home() / ".cache" / "gp_data") / "schemas"
    path = cache / f"spec2_{key}.py"
    if not path.is_file():
        # imported only on the first run of a schema version (the generated module is cached on disk)
        import fastjsonschema

        code = fastjsonschema.compile_to_code(schema)
        root = re.search(r"^def (\w+)\(", code, re.MULTILINE).group(1)  # the schema's own function comes first
        try:
            cache.mkdir(parents=True, exist_ok=True)
            write_text(path, f"{code}\n\nvalidate = {root}\n")
        except OSError:  # no writable cache: compile in memory
            return fastjsonschema.compile(schema)
    spec = importlib.util.spec_from_file_location(f"gp_data_spec_schema_{key}", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.validate


@lru_cache(maxsize=1)
def _full_validator():
    """jsonschema's validator: runs only on failure, to list every violation with its path."""
    import jsonschema  # lazily: only a failing spec needs it, and it costs ~0.1 s to import

    return jsonschema.Draft7Validator(load_schema("specification.schema.json"))


def _json_path(parts) -> str:
    out = "$"
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


# Any number in a specification beyond this (cm, degrees, indices, relative control
# coordinates) is an input error: real patterns stay below 1e4; 1e9 leaves room and still keeps
# every product and square of coordinates far from float64 overflow.
MAX_ABS_NUMBER = 1e9

# units_in_meter: 100 for cm, 1000 for mm, 1 for m; anything outside this range is not a unit.
UNITS_RANGE = (1e-3, 1e6)


class _Duplicated(dict):
    """A JSON object that named a key twice (``key`` is the first repeated one)."""
    key: str = ""


def _no_duplicates(pairs):
    d = dict(pairs)
    if len(d) != len(pairs):
        seen = set()
        key = next(k for k, _ in pairs if k in seen or seen.add(k))
        d = _Duplicated(d)
        d.key = key
    return d


def _find_duplicated(x, path):
    """JSON path and key of the first object (depth first) that repeated a key, or None."""
    stack = [(x, path)]
    while stack:  # iterative: a deep document must not exhaust the stack here either
        x, p = stack.pop()
        if isinstance(x, _Duplicated):
            return p, x.key
        if isinstance(x, dict):
            stack.extend((v, p + [k]) for k, v in reversed(list(x.items())))
        elif isinstance(x, list):
            stack.extend((v, p + [k]) for k, v in reversed(list(enumerate(x))))
    return None


def read_json(path: Path, max_bytes: float = DEFAULT.max_file_mb * 2**20) -> dict:
    """The JSON document of a specification file, refusing what a parser should not guess at.

    Raises
    ------
    GarmentError
        ``missing_file``; ``unreadable`` (not a regular file, no permission); ``input_too_large``
        (more than ``max_bytes``); ``bad_json``; ``duplicate_key`` (an object names a key twice:
        json's last-one-wins would silently change the garment); ``nesting_too_deep``;
        ``number_out_of_range`` (an integer literal too long to convert).
    """
    check_input_file(path, "specification", max_bytes, f"max_file_mb={max_bytes / 2**20:g}")
    try:
        with open(path, "rb") as f:
            raw = f.read(int(max_bytes) + 1)
    except OSError as exc:
        raise GarmentError("unreadable", f"cannot read the specification: {exc.strerror}", file=path) from None
    repeated = []  # set by the hook: the document is walked for the place only when an object repeated a key

    def hook(pairs):
        d = _no_duplicates(pairs)
        if type(d) is _Duplicated:
            repeated.append(True)
        return d

    try:
        doc = json.loads(raw, object_pairs_hook=hook)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GarmentError("bad_json", f"not valid JSON: {exc}", file=path) from None
    except RecursionError:
        raise GarmentError("nesting_too_deep", "JSON nested too deeply to parse", file=path) from None
    except ValueError as exc:  # Python refuses integer literals of more than 4300 digits
        raise GarmentError("number_out_of_range", f"number literal out of range: {exc}", file=path) from None
    dup = _find_duplicated(doc, []) if repeated else None
    if dup is not None:
        raise GarmentError("duplicate_key", f"key {dup[1]!r} appears more than once in one object",
                           file=path, field=_json_path(dup[0] + [dup[1]]))
    if _SURROGATE_ESCAPE.search(raw):  # rare: only then walk the document for a lone one
        bad = _find_lone_surrogate(doc, [])
        if bad is not None:
            raise GarmentError("bad_json", "a string holds a lone UTF-16 surrogate escape (\\ud800-\\udfff "
                               "without its pair): not text", file=path, field=utf8_text(_json_path(bad)))
    return doc


# \uD800-\uDFFF escapes (any case, in UTF-8 or UTF-16/32 text); a pair encodes one valid character
_SURROGATE_ESCAPE = re.compile(rb"\\(?:\x00)*u(?:\x00)*[dD](?:\x00)*[89abcdefABCDEF]")


def _find_lone_surrogate(x, path):
    """JSON path of the first string (key or value, depth first) holding a lone surrogate, or None.

    json decodes a lone ``\\ud800`` escape to an unpaired surrogate, which no UTF-8 writer (Arrow,
    Parquet, a terminal) accepts: a panel named so would stop the whole build at its assembly.
    """
    stack = [(x, path)]
    while stack:
        x, p = stack.pop()
        if isinstance(x, str):
            try:
                x.encode("utf-8")
            except UnicodeEncodeError:
                return p
        elif isinstance(x, dict):
            stack.extend((v, p + [k]) for k, v in reversed(list(x.items())))
            stack.extend((k, p + [k]) for k in reversed(list(x)))
        elif isinstance(x, list):
            stack.extend((v, p + [k]) for k, v in reversed(list(enumerate(x))))
    return None


def load_pattern(path: str | Path, check_geometry: bool = True, config: BuildConfig = DEFAULT) -> Pattern:
    """Read, validate and convert one specification file.

    Parameters
    ----------
    path : path of ``<name>_specification.json``
    check_geometry : also check outline simplicity (costs ~1 ms per garment)
    config : the guards ``max_file_mb``, ``max_panel_extent_cm``, ``min_panel_width_cm``

    Returns
    -------
    Pattern, lengths in cm.

    Raises
    ------
    GarmentError
        ``missing_file``, ``bad_json``, ``schema_violation``, ``non_finite``,
        ``unknown_curvature``, ``open_edge_loop``, ``degenerate_panel``,
        ``self_intersecting_panel``, ``bad_stitch``, ``too_large``, ``number_out_of_range``, and
        the file categories of :func:`read_json`.
    """
    path = Path(path)
    doc = read_json(path, config.max_file_mb * 2**20)
    name = path.name[: -len("_specification.json")] if path.name.endswith("_specification.json") else path.stem
    return parse_pattern(doc, source=str(path), name=name, check_geometry=check_geometry, config=config)


def validate_schema(doc: dict, source: str = "") -> None:
    """Raise ``schema_violation`` listing every schema error with its JSON path."""
    fast = _validator()  # outside the try: a broken fast validator must not pass silently to the slow one
    try:
        fast(doc)
        return
    except Exception:  # fastjsonschema.JsonSchemaException; report with jsonschema below
        pass
    errors = sorted(_full_validator().iter_errors(doc), key=lambda e: list(map(str, e.absolute_path)))
    if not errors:  # the two validators disagree: trust the full one
        return
    if errors:
        msgs = [f"{_json_path(e.absolute_path)}: {e.message}" for e in errors[:20]]
        more = f" (+{len(errors) - 20} more)" if len(errors) > 20 else ""
        raise GarmentError(
            "schema_violation", "; ".join(msgs) + more, file=source, field=_json_path(errors[0].absolute_path)
        )


def _check_numbers(doc: dict, source: str) -> None:
    """Every number of the pattern and properties finite and within :data:`MAX_ABS_NUMBER`.

    Python's json accepts NaN/Infinity literals and integers of any length; neither may reach
    the geometry (a 1e308 vertex overflows to inf at the first product).
    """
    if _numbers_ok([doc.get("pattern", {}), doc.get("properties", {})]):
        return
    stack = [(doc.get("pattern", {}), ["pattern"]), (doc.get("properties", {}), ["properties"])]
    while stack:
        x, path = stack.pop()
        if isinstance(x, bool):
            continue
        if isinstance(x, float) and not math.isfinite(x):
            raise GarmentError("non_finite", f"non-finite number {x}", file=source, field=_json_path(path))
        if isinstance(x, (int, float)):
            if abs(x) > MAX_ABS_NUMBER:
                shown = f"{x:.3g}" if isinstance(x, float) else f"an integer of {len(str(abs(x)))} digits"
                raise GarmentError("number_out_of_range", f"number {shown} is beyond {MAX_ABS_NUMBER:g}",
                                   file=source, field=_json_path(path))
        elif isinstance(x, dict):
            stack.extend((v, path + [k]) for k, v in reversed(list(x.items())))
        elif isinstance(x, list):
            stack.extend((v, path + [k]) for k, v in reversed(list(enumerate(x))))


def _numbers_ok(values: list) -> bool:
    """True when every number under ``values`` is finite and within :data:`MAX_ABS_NUMBER`, and
    every value is a JSON type (the walk of :func:`_check_numbers` without the JSON paths, which
    it builds only to name a bad number; NaN fails the range test too)."""
    stack = list(values)
    while stack:
        x = stack.pop()
        t = type(x)
        if t is float or t is int:
            if not -MAX_ABS_NUMBER <= x <= MAX_ABS_NUMBER:
                return False
        elif t is dict:
            stack.extend(x.values())
        elif t is list:
            stack.extend(x)
        elif not (t is str or t is bool or x is None):
            return False  # anything else: the full walk decides
    return True


def _check_extent(verts: np.ndarray, edges: list[Edge], limit: float, source: str, where: list) -> None:
    """Refuse a panel whose outline can span more than ``limit`` cm, before it is discretised.

    The curve bounds are cheap and safe: a Bezier curve lies in the convex hull of its control
    polygon, and a circular arc in the disc of its radius around its chord's midpoint (a
    large arc spans ~2r, so a huge radius with the large-arc flag is a huge curve).
    """
    pts = [verts] + [e.controls for e in edges if e.controls.size]
    allp = np.concatenate(pts)
    span = float((allp.max(axis=0) - allp.min(axis=0)).max())
    for e in edges:
        if e.kind == "circle" and e.circle[1]:
            span = max(span, 2.0 * float(e.circle[0]))
    if not span <= limit:
        raise GarmentError("too_large", f"panel spans {span:.4g} cm (max_panel_extent_cm={limit:g}): check "
                           "properties.units_in_meter and the vertex coordinates", source, _json_path(where))


def _rel_to_abs(s: np.ndarray, e: np.ndarray, rel) -> np.ndarray:
    """GarmentCode relative control point (a, b) -> s + a·d + b·n, d = e − s, n = (−d_y, d_x)."""
    rel = np.asarray(rel, dtype=np.float64).reshape(-1, 2)
    d = e - s
    n = np.array([-d[1], d[0]])
    return s + rel[:, :1] * d + rel[:, 1:] * n


def _point(p):
    """``p`` when it is a control point [a, b] of two JSON numbers; ValueError otherwise."""
    if not (isinstance(p, list) and len(p) == 2 and all(is_number(x) for x in p)):
        raise ValueError(p)
    return p


def _parse_edge(raw: dict, verts: np.ndarray, source: str, where: list, rel: bool) -> Edge:
    i, j = (int(v) for v in raw["endpoints"])
    n = len(verts)
    if not (0 <= i < n and 0 <= j < n):
        raise GarmentError(
            "schema_violation", f"endpoint index out of range 0..{n - 1}", file=source,
            field=_json_path(where + ["endpoints"]),
        )
    s, e = verts[i], verts[j]
    curv = raw.get("curvature")
    label = raw.get("label")
    label = None if label in (None, "") else str(label)
    if curv is None:
        return Edge(i, j, "straight", np.zeros((0, 2)), None, label)
    cpath = _json_path(where + ["curvature"])
    conv = (lambda p: _rel_to_abs(s, e, p)) if rel else (lambda p: np.asarray(p, dtype=np.float64).reshape(-1, 2))
    if isinstance(curv, list):  # old data: a bare quadratic control point
        if len(curv) != 2:
            raise GarmentError("unknown_curvature", f"bare-list curvature must be [a, b], got {curv}", source, cpath)
        try:
            return Edge(i, j, "quadratic", conv(_point(curv)), None, label)
        except ValueError:
            raise GarmentError("schema_violation", f"bare-list curvature must hold 2 numbers, got {curv!r}", source,
                               cpath) from None
    kind = curv.get("type")
    params = curv.get("params")
    if kind not in CURVE_KINDS:
        raise GarmentError("unknown_curvature", f"unknown curvature type {kind!r}", source, cpath + ".type")
    try:
        if kind == "quadratic":
            ctrl = conv(_point(params[0]))
            return Edge(i, j, kind, ctrl, None, label)
        if kind == "cubic":
            ctrl = np.vstack([conv(_point(params[0])), conv(_point(params[1]))])
            return Edge(i, j, kind, ctrl, None, label)
        if not is_number(params[0]):
            raise ValueError
        radius, large, right = float(params[0]), bool(params[1]), bool(params[2])
    except (TypeError, ValueError, IndexError):
        raise GarmentError(
            "schema_violation", f"bad params for {kind} curvature: {params!r}", source, cpath + ".params"
        ) from None
    if not radius > 0:
        raise GarmentError("degenerate_panel", f"circle radius must be > 0, got {radius}", source, cpath)
    return Edge(i, j, "circle", np.zeros((0, 2)), (radius, large, right), label)


def _check_loop(edges: list[Edge], n_verts: int, source: str, where: list) -> None:
    for k, e in enumerate(edges):
        nxt = edges[(k + 1) % len(edges)]
        if e.end != nxt.start:
            raise GarmentError(
                "open_edge_loop",
                f"edge {k} ends at vertex {e.end} but edge {(k + 1) % len(edges)} starts at {nxt.start}",
                source, _json_path(where + ["edges", k]),
            )
    if sorted(e.start for e in edges) != list(range(n_verts)):
        raise GarmentError(
            "open_edge_loop", "edge loop does not visit every vertex exactly once", source, _json_path(where + ["edges"])
        )


def _reverse_loop(panel: Panel) -> Panel:
    """Same panel with every edge traversed backwards (edge indices kept, so stitches stay valid)."""
    rev = []
    for e in panel.edges:
        if e.kind == "circle":
            r, large, right = e.circle
            rev.append(Edge(e.end, e.start, e.kind, e.controls, (r, large, not right), e.label))
        else:
            rev.append(Edge(e.end, e.start, e.kind, e.controls[::-1].copy(), None, e.label))
    return Panel(panel.name, panel.vertices, tuple(rev), panel.rotation, panel.translation, panel.label)


def _units_and_order(doc: dict, source: str, config: BuildConfig):
    """(units_in_meter, cm per file unit, relative curvature?, panel names in order) of a spec."""
    props = doc.get("properties", {})
    units = float(props.get("units_in_meter", 100))
    if not UNITS_RANGE[0] <= units <= UNITS_RANGE[1]:
        raise GarmentError("number_out_of_range", f"units_in_meter {units:g} is not a length unit (expected "
                           f"{UNITS_RANGE[0]:g}..{UNITS_RANGE[1]:g}, 100 for cm)", source, "$.properties.units_in_meter")
    pat = doc["pattern"]
    raw_panels = pat["panels"]
    order = list(pat.get("panel_order") or sorted(raw_panels))
    missing = [p for p in order if p not in raw_panels]
    if missing:
        raise GarmentError(
            "schema_violation", f"panel_order names unknown panels {missing}", source, "$.pattern.panel_order"
        )
    order += sorted(set(raw_panels) - set(order))  # panels absent from panel_order still count
    if len(order) > config.max_panels:
        raise GarmentError("too_large", f"{len(order)} panels (max_panels={config.max_panels})", source,
                           "$.pattern.panels")
    return units, 100.0 / units, props.get("curvature_coords", "relative") == "relative", order


def _panel_edges(raw: dict, verts: np.ndarray, scale: float, rel: bool, source: str, where: list,
                 max_extent_cm: float) -> list:
    """A panel's edges (circle radii in cm), checked: at least two, one closed loop, within the extent
    bound, no zero-length edge."""
    # Curvature params are relative to the edge (scale-free) except a circle's radius.
    edges = [_parse_edge(e, verts, source, where + ["edges", k], rel) for k, e in enumerate(raw["edges"])]
    edges = [
        Edge(e.start, e.end, e.kind, e.controls, (e.circle[0] * scale, e.circle[1], e.circle[2]), e.label)
        if e.kind == "circle" else e
        for e in edges
    ]
    if len(edges) < 2:
        raise GarmentError("degenerate_panel", "panel has fewer than 2 edges", source, _json_path(where))
    _check_loop(edges, len(verts), source, where)
    _check_extent(verts, edges, max_extent_cm, source, where)
    for k, e in enumerate(edges):
        if np.hypot(*(verts[e.end] - verts[e.start])) < 1e-9:
            raise GarmentError("degenerate_panel", f"edge {k} has zero length", source,
                               _json_path(where + ["edges", k]))
    return edges


def _parse_panel(pname: str, raw: dict, scale: float, rel: bool, source: str, check_geometry: bool,
                 config: BuildConfig) -> Panel:
    """One panel of a spec, in cm, its loop counter-clockwise; raises on a degenerate or oversized panel."""
    where = ["pattern", "panels", pname]
    if max(len(raw["edges"]), len(raw["vertices"])) > config.max_panel_edges:
        raise GarmentError("too_large", f"panel has {len(raw['edges'])} edges and {len(raw['vertices'])} vertices "
                           f"(max_panel_edges={config.max_panel_edges})", source, _json_path(where))
    verts = np.asarray(raw["vertices"], dtype=np.float64).reshape(-1, 2) * scale
    if len(verts) < 3:
        raise GarmentError("degenerate_panel", f"panel has {len(verts)} vertices", source, _json_path(where))
    edges = _panel_edges(raw, verts, scale, rel, source, where, config.max_panel_extent_cm)
    rot = np.asarray(raw.get("rotation", [0, 0, 0]), dtype=np.float64)
    trans = np.asarray(raw.get("translation", [0, 0, 0]), dtype=np.float64) * scale
    panel = Panel(pname, verts, tuple(edges), rot, trans, raw.get("label"))
    # A loop the exact area says is clockwise is reversed before its outline is sampled, so the
    # outline kept for later stages (cached, at the build's resolution) is sampled once. When that
    # outline is not a plain counter-clockwise panel, the checks below run on the loop as written.
    ccw = _reverse_loop(panel) if curves.signed_area(panel) < 0 else panel
    outline, _ = curves.panel_outline(ccw, DEFAULT.curve_max_segment_cm)
    area = polygon_area(outline)
    if area > 0 and area >= 1e-6 and 2.0 * area / _perimeter(outline) >= config.min_panel_width_cm:
        if check_geometry:
            _check_simple(outline, source, where)
        freeze(verts, rot, trans, *(e.controls for e in ccw.edges))
        return ccw
    outline, _ = curves.panel_outline(panel, DEFAULT.curve_max_segment_cm)
    area = polygon_area(outline)
    if abs(area) < 1e-6:
        raise GarmentError("degenerate_panel", "panel outline has zero area", source, _json_path(where))
    width = 2.0 * abs(area) / _perimeter(outline)
    if width < config.min_panel_width_cm:
        raise GarmentError("degenerate_panel", f"panel is a sliver: area {abs(area):.3g} cm^2, mean width "
                           f"{width:.3g} cm (min_panel_width_cm={config.min_panel_width_cm:g})", source,
                           _json_path(where))
    if area < 0:
        panel = _reverse_loop(panel)
        outline = outline[::-1]
    if check_geometry:
        _check_simple(outline, source, where)
    freeze(verts, rot, trans, *(e.controls for e in panel.edges))
    return panel


def _perimeter(outline: np.ndarray) -> float:
    """Length (cm) of a closed polyline (m, 2), first point not repeated."""
    return float(np.hypot(*(np.concatenate((outline[1:], outline[:1])) - outline).T).sum())


def _parse_stitches(raw_stitches: list, panels: list, source: str) -> tuple:
    """The spec's stitches, checked: known panels and edges, no edge sewn to itself, no repeats."""
    names = {p.name: p for p in panels}
    stitches = []
    seen: dict[frozenset, int] = {}
    used: dict[tuple[str, int], int] = {}  # (panel, edge) -> the stitch that sews it
    for k, pair in enumerate(raw_stitches):
        ends = []
        for side, s in enumerate(pair[:2]):  # an optional 3rd item is an orientation flag
            where = _json_path(["pattern", "stitches", k, side])
            if s["panel"] not in names:
                raise GarmentError("schema_violation", f"stitch names unknown panel {s['panel']!r}", source,
                                   where + ".panel")
            if not 0 <= int(s["edge"]) < len(names[s["panel"]].edges):
                raise GarmentError("schema_violation", f"stitch edge {s['edge']} out of range for panel "
                                   f"{s['panel']!r}", source, where + ".edge")
            ends.append((s["panel"], int(s["edge"])))
        where = _json_path(["pattern", "stitches", k])
        if ends[0] == ends[1]:
            raise GarmentError("bad_stitch", f"stitch joins edge {ends[0][1]} of panel {ends[0][0]!r} to itself",
                               source, where)
        key = frozenset(ends)
        if key in seen:
            raise GarmentError("bad_stitch", f"stitch repeats stitch {seen[key]} ({ends[0][0]!r} edge {ends[0][1]} "
                               f"to {ends[1][0]!r} edge {ends[1][1]})", source, where)
        seen[key] = k
        for end in ends:  # an edge sews to one other edge: a second stitch would pull it two ways
            if end in used:
                raise GarmentError("bad_stitch", f"edge {end[1]} of panel {end[0]!r} is already sewn by stitch "
                                   f"{used[end]}", source, where)
            used[end] = k
        right_wrong = len(pair) > 2 and pair[2] == "right_wrong"
        stitches.append(Stitch(ends[0][0], ends[0][1], ends[1][0], ends[1][1], right_wrong))
    return tuple(stitches)


def parse_pattern(doc: dict, source: str = "", name: str = "", check_geometry: bool = True,
                  config: BuildConfig = DEFAULT) -> Pattern:
    """Convert a loaded specification ``doc`` into a :class:`Pattern` (see :func:`load_pattern`)."""
    _check_counts(doc, source, config)
    validate_schema(doc, source)
    _check_numbers(doc, source)
    units, scale, rel, order = _units_and_order(doc, source, config)
    raw_panels = doc["pattern"]["panels"]
    panels = [_parse_panel(p, raw_panels[p], scale, rel, source, check_geometry, config) for p in order]
    stitches = _parse_stitches(doc["pattern"].get("stitches", []), panels, source)
    return Pattern(name or Path(source).stem, tuple(panels), stitches, str(source), units)


def _check_counts(doc, source: str, config: BuildConfig) -> None:
    """``too_large`` for more panels, or a panel with more edges or vertices, than the limits allow,
    before the schema and number checks: those walk every value (~25 s for a panel of 10^6 edges,
    a 40 MB file). Looks only at list and object lengths; wrong types are the schema's to report."""
    pat = doc.get("pattern") if isinstance(doc, dict) else None
    panels = pat.get("panels") if isinstance(pat, dict) else None
    if not isinstance(panels, dict):
        return
    if len(panels) > config.max_panels:
        raise GarmentError("too_large", f"{len(panels)} panels (max_panels={config.max_panels})", source,
                           "$.pattern.panels")
    for pname, raw in panels.items():
        if not isinstance(raw, dict):
            continue
        ne, nv = (len(x) if isinstance(x, list) else 0 for x in (raw.get("edges"), raw.get("vertices")))
        if max(ne, nv) > config.max_panel_edges:
            raise GarmentError("too_large", f"panel has {ne} edges and {nv} vertices (max_panel_edges="
                               f"{config.max_panel_edges})", source, _json_path(["pattern", "panels", pname]))
    stitches = pat.get("stitches")
    most = config.max_panels * config.max_panel_edges // 2  # each stitch sews two edges, each edge once
    if isinstance(stitches, list) and len(stitches) > most:
        raise GarmentError("too_large", f"{len(stitches)} stitches: more than max_panels x max_panel_edges / 2 = "
                           f"{most} could sew", source, "$.pattern.stitches")


def _check_simple(outline: np.ndarray, source: str, where: list) -> None:
    ring = shapely.LinearRing(outline)
    if not ring.is_simple:
        raise GarmentError("self_intersecting_panel", "panel outline intersects itself", source, _json_path(where))


def panel_side(name: str, tz: float = 0.0) -> str:
    """Garment side of a panel: ``"front"`` or ``"back"``.

    From the name (``_f`` / ``front`` / ``ftorso`` vs ``_b`` / ``back`` / ``btorso`` tokens); names
    without a side token (``skirt_panel_3``) are decided by the sign of the 3D translation z
    (the body faces +z).
    """
    tokens = name.lower().split("_")
    for tok in tokens:
        if tok in ("f", "front", "ftorso"):
            return "front"
        if tok in ("b", "back", "btorso"):
            return "back"
    return "front" if tz >= 0 else "back"
