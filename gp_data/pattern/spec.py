"""Parse and validate GarmentCode sewing-pattern specifications.

``load_pattern(path)`` reads ``<name>_specification.json``, validates it against
``schemas/specification.schema.json`` (every violation reported with its JSON path), then
checks what a schema cannot: finite numbers, known curvature types, closed edge loops,
stitches naming existing panels and edges, non-degenerate and simple panel outlines.
Relative control coordinates are converted to absolute panel-local cm.
"""
from __future__ import annotations

import json
import math
from functools import lru_cache
from pathlib import Path

import numpy as np

from gp_data.config import DEFAULT
from gp_data.errors import GarmentError
from gp_data.records import Edge, Panel, Pattern, Stitch, freeze

CURVE_KINDS = ("quadratic", "cubic", "circle")


@lru_cache(maxsize=1)
def _validator():
    """(fast boolean check, full error reporter) for the specification schema.

    fastjsonschema compiles the schema to Python (~0.3 ms per garment, vs ~30 ms for
    jsonschema); jsonschema runs only on failure, to list every violation with its path.
    """
    import fastjsonschema
    import jsonschema

    from gp_data.resources import load_schema

    schema = load_schema("specification.schema.json")
    return fastjsonschema.compile(schema), jsonschema.Draft7Validator(schema)


def _json_path(parts) -> str:
    out = "$"
    for p in parts:
        out += f"[{p}]" if isinstance(p, int) else f".{p}"
    return out


def read_json(path: Path) -> dict:
    if not path.is_file():
        raise GarmentError("missing_file", "specification file not found", file=path)
    try:
        return json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise GarmentError("bad_json", f"not valid JSON: {exc}", file=path) from None


def load_pattern(path: str | Path, check_geometry: bool = True) -> Pattern:
    """Read, validate and convert one specification file.

    Parameters
    ----------
    path : path of ``<name>_specification.json``
    check_geometry : also check outline simplicity (costs ~1 ms per garment)

    Returns
    -------
    Pattern, lengths in cm.

    Raises
    ------
    GarmentError
        ``missing_file``, ``bad_json``, ``schema_violation``, ``non_finite``,
        ``unknown_curvature``, ``open_edge_loop``, ``degenerate_panel``,
        ``self_intersecting_panel``.
    """
    path = Path(path)
    doc = read_json(path)
    name = path.name[: -len("_specification.json")] if path.name.endswith("_specification.json") else path.stem
    return parse_pattern(doc, source=str(path), name=name, check_geometry=check_geometry)


def validate_schema(doc: dict, source: str = "") -> None:
    """Raise ``schema_violation`` listing every schema error with its JSON path."""
    fast, full = _validator()
    try:
        fast(doc)
        return
    except Exception:  # fastjsonschema.JsonSchemaException; report with jsonschema below
        pass
    errors = sorted(full.iter_errors(doc), key=lambda e: list(map(str, e.absolute_path)))
    if not errors:  # the two validators disagree: trust the full one
        return
    if errors:
        msgs = [f"{_json_path(e.absolute_path)}: {e.message}" for e in errors[:20]]
        more = f" (+{len(errors) - 20} more)" if len(errors) > 20 else ""
        raise GarmentError(
            "schema_violation", "; ".join(msgs) + more, file=source, field=_json_path(errors[0].absolute_path)
        )


def _check_finite(doc: dict, source: str) -> None:
    """Python's json accepts NaN/Infinity literals; the geometry must not contain them."""

    def walk(x, path):
        if isinstance(x, float) and not math.isfinite(x):
            raise GarmentError("non_finite", f"non-finite number {x}", file=source, field=_json_path(path))
        if isinstance(x, dict):
            for k, v in x.items():
                walk(v, path + [k])
        elif isinstance(x, list):
            for k, v in enumerate(x):
                walk(v, path + [k])

    walk(doc.get("pattern", {}), ["pattern"])


def _rel_to_abs(s: np.ndarray, e: np.ndarray, rel) -> np.ndarray:
    """GarmentCode relative control point (a, b) -> s + a·d + b·n, d = e − s, n = (−d_y, d_x)."""
    rel = np.asarray(rel, dtype=np.float64).reshape(-1, 2)
    d = e - s
    n = np.array([-d[1], d[0]])
    return s + rel[:, :1] * d + rel[:, 1:] * n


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
    cpath = _json_path(where + ["curvature"])
    conv = (lambda p: _rel_to_abs(s, e, p)) if rel else (lambda p: np.asarray(p, dtype=np.float64).reshape(-1, 2))
    if curv is None:
        return Edge(i, j, "straight", np.zeros((0, 2)), None, label)
    if isinstance(curv, list):  # old data: a bare quadratic control point
        if len(curv) != 2:
            raise GarmentError("unknown_curvature", f"bare-list curvature must be [a, b], got {curv}", source, cpath)
        return Edge(i, j, "quadratic", conv(curv), None, label)
    kind = curv.get("type")
    params = curv.get("params")
    if kind not in CURVE_KINDS:
        raise GarmentError("unknown_curvature", f"unknown curvature type {kind!r}", source, cpath + ".type")
    try:
        if kind == "quadratic":
            ctrl = conv(params[0])
            if ctrl.shape != (1, 2):
                raise ValueError
            return Edge(i, j, kind, ctrl, None, label)
        if kind == "cubic":
            ctrl = np.vstack([conv(params[0]), conv(params[1])])
            return Edge(i, j, kind, ctrl, None, label)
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


def parse_pattern(doc: dict, source: str = "", name: str = "", check_geometry: bool = True) -> Pattern:
    """Convert a loaded specification ``doc`` into a :class:`Pattern` (see :func:`load_pattern`)."""
    from gp_data.pattern import curves

    validate_schema(doc, source)
    _check_finite(doc, source)
    props = doc.get("properties", {})
    units = float(props.get("units_in_meter", 100))
    scale = 100.0 / units  # to cm
    rel = props.get("curvature_coords", "relative") == "relative"
    pat = doc["pattern"]
    raw_panels = pat["panels"]
    order = list(pat.get("panel_order") or sorted(raw_panels))
    missing = [p for p in order if p not in raw_panels]
    if missing:
        raise GarmentError(
            "schema_violation", f"panel_order names unknown panels {missing}", source, "$.pattern.panel_order"
        )
    order += sorted(set(raw_panels) - set(order))  # panels absent from panel_order still count

    panels = []
    for pname in order:
        raw = raw_panels[pname]
        where = ["pattern", "panels", pname]
        verts = np.asarray(raw["vertices"], dtype=np.float64).reshape(-1, 2) * scale
        if len(verts) < 3:
            raise GarmentError("degenerate_panel", f"panel has {len(verts)} vertices", source, _json_path(where))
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
        for k, e in enumerate(edges):
            if np.hypot(*(verts[e.end] - verts[e.start])) < 1e-9:
                raise GarmentError("degenerate_panel", f"edge {k} has zero length", source,
                                   _json_path(where + ["edges", k]))
        rot = np.asarray(raw.get("rotation", [0, 0, 0]), dtype=np.float64)
        trans = np.asarray(raw.get("translation", [0, 0, 0]), dtype=np.float64) * scale
        panel = Panel(pname, verts, tuple(edges), rot, trans, raw.get("label"))
        # the build's outline resolution, so later stages reuse this cached outline
        outline, _ = curves.panel_outline(panel, DEFAULT.curve_max_segment_cm)
        area = curves.signed_area(outline)
        if abs(area) < 1e-6:
            raise GarmentError("degenerate_panel", "panel outline has zero area", source, _json_path(where))
        if area < 0:
            panel = _reverse_loop(panel)
            outline = outline[::-1]
        if check_geometry:
            _check_simple(outline, source, where)
        freeze(verts, rot, trans, *(e.controls for e in panel.edges))
        panels.append(panel)

    names = {p.name: p for p in panels}
    stitches = []
    for k, pair in enumerate(pat.get("stitches", [])):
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
        stitches.append(Stitch(ends[0][0], ends[0][1], ends[1][0], ends[1][1]))
    return Pattern(name or Path(source).stem, tuple(panels), tuple(stitches), str(source), units)


def _check_simple(outline: np.ndarray, source: str, where: list) -> None:
    import shapely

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
