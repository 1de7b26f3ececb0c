"""The vectorized sewing pattern: a fixed ``(M_MAX, E_MAX + 1, D)`` tensor per garment.

The seed paper's pattern representation (section "Recovering Sewing Patterns"), which the
Particles-to-Pattern Flow generates. ``encode_pattern`` turns a :class:`~gp_data.records.Pattern`
into a :class:`PatternTensor`, ``decode_pattern`` turns it back; every choice the paper leaves
open is documented in ``docs/patterns.md``. In short, per panel ``i`` (rows of ``tensor[i]``):

row 0, the pose row
    0:3 translation T (cm) of the re-anchored panel (loop start vertex at the local origin),
    3:6 Euler angles (degrees, GarmentCode's 'xyz'), 6:9 panel label one-hot (body, arm, leg),
    14 panel valid.
rows 1..E_MAX, the edges in loop order (counter-clockwise, starting at the spec's edge 0)
    0:4 control points c1, c2 in GarmentCode's edge-relative coordinates: every Bezier is
    written as a cubic (straight and quadratic edges degree-elevated, so they decode
    exactly back to their kind); an arc stores its points at t = 1/3 and 2/3;
    4:6 dx = end - start (cm); 6 arc flag; 7 stitch flag (+1, or -1 for GarmentCode's
    ``right_wrong`` stitches); 8:11 stitch tag tau = the mean of the two stitched edges'
    placed 3D midpoints (cm; equal on both sides); 11:14 t_attach, the simulator's attachment
    label (lower_interface, collar, strapless_top as one-hot; armholes -1 in the collar
    channel); 14 edge valid.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gp_data.dataset.io import write_bytes
from gp_data.errors import GarmentError
from gp_data.pattern.curves import arc_geometry, edge_order, edge_points, panel_outline
from gp_data.records import Edge, Panel, Pattern, Stitch, freeze

M_MAX = 37
E_MAX = 37
D = 15

# channels
POSE_T = slice(0, 3)
POSE_R = slice(3, 6)
POSE_LABEL = slice(6, 9)
C1 = slice(0, 2)
C2 = slice(2, 4)
DX = slice(4, 6)
ARC = 6
STITCH = 7
TAG = slice(8, 11)
ATTACH = slice(11, 14)
VALID = 14

PANEL_LABELS = ("body", "arm", "leg")
# edge label -> (t_attach vector, sided). GarmentCode's simulator attaches lower_interface,
# left/right_collar and strapless_top to the body (sim_props.yaml attachment_label_names);
# armhole labels are kept for completeness. Left/right is the sign of the placed edge's x.
_ATTACH_CODES = {
    "lower_interface": ((1.0, 0.0, 0.0), False),
    "collar": ((0.0, 1.0, 0.0), True),
    "strapless_top": ((0.0, 0.0, 1.0), False),
    "armhole": ((0.0, -1.0, 0.0), True),
}
# a cubic whose relative controls are within this of a degree-elevated line / quadratic decodes
# as that kind (float32 round-off is ~1e-7)
_KIND_TOL = 1e-6


@dataclass(frozen=True)
class PatternTensor:
    """A pattern as the model sees it.

    tensor : (M_MAX, E_MAX + 1, D) float32, see the module docstring (cm, degrees)
    panel_names : tuple of str, one per valid panel (decoding without them names panels
        ``panel_<i>``)
    """
    tensor: np.ndarray
    panel_names: tuple[str, ...] = ()

    @property
    def n_panels(self) -> int:
        return int((self.tensor[:, 0, VALID] > 0.5).sum())


# ----------------------------------------------------------------------------- geometry helpers
def _to_rel(s: np.ndarray, e: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Absolute panel-local points p (k, 2) -> GarmentCode edge-relative (a, b): p = s + a·d + b·n."""
    d = e - s
    n = np.array([-d[1], d[0]])
    dd = float(d @ d)
    q = np.asarray(p, dtype=np.float64).reshape(-1, 2) - s
    return np.stack([q @ d / dd, q @ n / dd], axis=1)


def _from_rel(s: np.ndarray, e: np.ndarray, rel: np.ndarray) -> np.ndarray:
    d = e - s
    n = np.array([-d[1], d[0]])
    rel = np.asarray(rel, dtype=np.float64).reshape(-1, 2)
    return s + rel[:, :1] * d + rel[:, 1:] * n


def rotation_matrix(euler_deg) -> np.ndarray:
    """(3, 3) float64, R = Rz·Ry·Rx for GarmentCode Euler angles (degrees)."""
    return Panel("", np.zeros((0, 2)), (), np.asarray(euler_deg, np.float64), np.zeros(3)).rotation_matrix


def _loop(panel: Panel):
    """Edges in counter-clockwise loop order from edge 0, each oriented along the loop."""
    return [panel.edges[k] for k in edge_order(panel)]


def _edge_midpoint(panel: Panel, k: int) -> np.ndarray:
    return panel.place(edge_points(panel, k, [0.5]))[0]


def _label_code(label: str | None) -> np.ndarray:
    v = np.zeros(3)
    if label:
        key = label.replace("left_", "").replace("right_", "")
        if key in _ATTACH_CODES:
            v[:] = _ATTACH_CODES[key][0]
    return v


def _label_of(code: np.ndarray, x: float) -> str | None:
    best, dist = None, 0.5
    for key, (vec, sided) in _ATTACH_CODES.items():
        d = float(np.abs(np.asarray(code) - vec).max())
        if d < dist:
            best, dist = (("left_" if x >= 0 else "right_") + key) if sided else key, d
    return best


# ----------------------------------------------------------------------------- encode
def encode_pattern(pattern: Pattern) -> PatternTensor:
    """Encode a pattern as the fixed-size tensor.

    Parameters
    ----------
    pattern : records.Pattern (panels in ``panel_order``; loops counter-clockwise as
        :mod:`gp_data.pattern.spec` makes them)

    Returns
    -------
    PatternTensor, ``tensor`` (M_MAX, E_MAX + 1, D) float32.

    Raises
    ------
    GarmentError ``pattern_too_large`` with more than M_MAX panels or E_MAX edges in a panel.
    """
    src = pattern.source or pattern.name
    if len(pattern.panels) > M_MAX:
        raise GarmentError("pattern_too_large", f"{len(pattern.panels)} panels > M_MAX = {M_MAX}", src,
                           "$.pattern.panels")
    out = np.zeros((M_MAX, E_MAX + 1, D), dtype=np.float64)
    # position of each (panel, spec edge index) in the tensor, for the stitches
    pos: dict[tuple[str, int], tuple[int, int]] = {}
    for i, panel in enumerate(pattern.panels):
        n = len(panel.edges)
        if n > E_MAX:
            raise GarmentError("pattern_too_large", f"panel has {n} edges > E_MAX = {E_MAX}", src,
                               f"$.pattern.panels.{panel.name}.edges")
        order = edge_order(panel)
        v0 = panel.vertices[panel.edges[order[0]].start]
        r = panel.rotation_matrix
        out[i, 0, POSE_T] = panel.translation + r[:, :2] @ v0
        out[i, 0, POSE_R] = panel.rotation
        if panel.label in PANEL_LABELS:
            out[i, 0, 6 + PANEL_LABELS.index(panel.label)] = 1.0
        out[i, 0, VALID] = 1.0
        for j, k in enumerate(order):
            e = panel.edges[k]
            s, t = panel.vertices[e.start], panel.vertices[e.end]
            row = out[i, j + 1]
            if e.kind == "circle":
                row[C1.start:C2.stop] = _to_rel(s, t, edge_points(panel, k, [1 / 3, 2 / 3])).ravel()
                row[ARC] = 1.0
            elif e.kind == "cubic":
                row[C1.start:C2.stop] = _to_rel(s, t, e.controls).ravel()
            elif e.kind == "quadratic":
                q = e.controls[0]
                row[C1.start:C2.stop] = _to_rel(s, t, np.stack([s + 2 / 3 * (q - s), t + 2 / 3 * (q - t)])).ravel()
            else:
                row[C1.start:C2.stop] = (1 / 3, 0.0, 2 / 3, 0.0)
            row[DX] = t - s
            row[ATTACH] = _label_code(e.label)
            row[VALID] = 1.0
            pos[(panel.name, k)] = (i, j + 1)
    by_name = {p.name: p for p in pattern.panels}
    for st in pattern.stitches:
        ia, ja = pos[(st.panel_a, st.edge_a)]
        ib, jb = pos[(st.panel_b, st.edge_b)]
        tag = 0.5 * (_edge_midpoint(by_name[st.panel_a], st.edge_a) + _edge_midpoint(by_name[st.panel_b], st.edge_b))
        flag = -1.0 if getattr(st, "right_wrong", False) else 1.0
        for i, j in ((ia, ja), (ib, jb)):
            out[i, j, STITCH] = flag
            out[i, j, TAG] = tag
    tensor = out.astype(np.float32)
    freeze(tensor)
    return PatternTensor(tensor, tuple(p.name for p in pattern.panels))


# ----------------------------------------------------------------------------- decode
def arc_from_points(s: np.ndarray, e: np.ndarray, p1: np.ndarray, p2: np.ndarray):
    """(radius, large_arc, right) of the circular arc s -> e through (about) p1 and p2."""
    d = e - s
    chord = float(np.hypot(*d))
    left = np.array([-d[1], d[0]]) / chord
    mid = (s + e) / 2
    # centre c = mid + h·left; |c - p| = |c - s| gives h linearly for each point
    hs = []
    for p in (p1, p2):
        w = p - mid
        denom = 2 * float(w @ left)
        if abs(denom) > 1e-12:
            hs.append((float(w @ w) - chord * chord / 4) / denom)
    h = float(np.mean(hs)) if hs else 0.0
    radius = math.hypot(h, chord / 2)
    best, err = (radius, False, True), np.inf
    for large in (False, True):
        for right in (False, True):
            c, r, a0, sweep = arc_geometry(s, e, radius, large, right)
            a = a0 + sweep * np.array([1 / 3, 2 / 3])
            q = c + r * np.stack([np.cos(a), np.sin(a)], axis=1)
            dist = float(np.abs(q - np.stack([p1, p2])).sum())
            if dist < err:
                best, err = (radius, large, right), dist
    return best


def pair_stitches(cands: list[tuple[int, int, np.ndarray, float]]):
    """Pair stitched edges by their tags: greedy closest pairs first (deterministic)."""
    if len(cands) < 2:
        return []
    tags = np.stack([c[2] for c in cands])
    dist = np.linalg.norm(tags[:, None] - tags[None], axis=2)  # stitched edges per garment: < ~200
    iu, ju = np.triu_indices(len(cands), k=1)
    order = np.lexsort((ju, iu, dist[iu, ju]))
    used = np.zeros(len(cands), bool)
    pairs = []
    for k in order:
        a, b = iu[k], ju[k]
        if not used[a] and not used[b]:
            used[a] = used[b] = True
            pairs.append((a, b))
    return pairs


def decode_pattern(tensor_or_record, name: str = "pattern", panel_names=None) -> Pattern:
    """Decode a pattern tensor into a :class:`~gp_data.records.Pattern`.

    Parameters
    ----------
    tensor_or_record : PatternTensor or (M_MAX, E_MAX + 1, D) array
    name : the pattern's name
    panel_names : names of the valid panels (default: the record's, else ``panel_<i>``)

    Returns
    -------
    Pattern: panels in tensor order, each with its edges in loop order (edge k runs from
    vertex k to vertex k+1, counter-clockwise), the loop start at the local origin; stitches
    paired by tag. Panels with valid < 0.5 and edges with valid < 0.5 are dropped.
    """
    if isinstance(tensor_or_record, PatternTensor):
        arr = tensor_or_record.tensor
        panel_names = panel_names if panel_names is not None else tensor_or_record.panel_names
    else:
        arr = tensor_or_record
    arr = np.asarray(arr, dtype=np.float64)
    if arr.shape != (M_MAX, E_MAX + 1, D):
        raise ValueError(f"pattern tensor must be {(M_MAX, E_MAX + 1, D)}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise GarmentError("non_finite", "pattern tensor holds NaN or inf", field="tensor")
    panels, cands = [], []
    valid_panels = np.flatnonzero(arr[:, 0, VALID] > 0.5)
    names = list(panel_names or [])
    for slot, i in enumerate(valid_panels):
        rows = arr[i, 1:]
        ev = np.flatnonzero(rows[:, VALID] > 0.5)
        pname = names[slot] if slot < len(names) else f"panel_{i}"
        if len(ev) < 2:
            continue
        dx = rows[ev, DX]
        verts = np.concatenate([np.zeros((1, 2)), np.cumsum(dx, axis=0)[:-1]])
        rot = arr[i, 0, POSE_R].copy()
        trans = arr[i, 0, POSE_T].copy()
        r = rotation_matrix(rot)
        lab = arr[i, 0, POSE_LABEL]
        plabel = PANEL_LABELS[int(np.argmax(lab))] if lab.max() > 0.5 else None
        n = len(ev)
        edges = []
        for k, j in enumerate(ev):
            row = rows[j]
            s, t = verts[k], verts[(k + 1) % n]
            if np.hypot(*(t - s)) < 1e-9:
                continue
            c = row[C1.start:C2.stop].reshape(2, 2)
            x_mid = (r[:, :2] @ ((s + t) / 2) + trans)[0]
            label = _label_of(row[ATTACH], x_mid)
            if row[ARC] > 0.5:
                p1, p2 = _from_rel(s, t, c)
                edges.append(Edge(k, (k + 1) % n, "circle", np.zeros((0, 2)), arc_from_points(s, t, p1, p2), label))
            elif np.abs(c - [[1 / 3, 0], [2 / 3, 0]]).max() < _KIND_TOL:
                edges.append(Edge(k, (k + 1) % n, "straight", np.zeros((0, 2)), None, label))
            elif np.abs(c[1] - c[0] - [1 / 3, 0]).max() < _KIND_TOL:
                q = _from_rel(s, t, 1.5 * c[0])
                edges.append(Edge(k, (k + 1) % n, "quadratic", q, None, label))
            else:
                edges.append(Edge(k, (k + 1) % n, "cubic", _from_rel(s, t, c), None, label))
            if abs(row[STITCH]) > 0.5:
                cands.append((len(panels), len(edges) - 1, row[TAG], row[STITCH]))
        # re-index vertices after dropping degenerate edges
        keep = [e.start for e in edges]
        remap = {v: q for q, v in enumerate(keep)}
        edges = [Edge(remap[e.start], remap[edges[(q + 1) % len(edges)].start], e.kind, e.controls, e.circle,
                      e.label) for q, e in enumerate(edges)]
        vv = verts[keep]
        freeze(vv, rot, trans, *(e.controls for e in edges))
        panels.append(Panel(pname, vv, tuple(edges), rot, trans, plabel))
    stitches = []
    for a, b in pair_stitches(cands):
        (pa_, ea, _, fa), (pb, eb, _, fb) = cands[a], cands[b]
        stitches.append(Stitch(panels[pa_].name, ea, panels[pb].name, eb, bool(fa < 0 and fb < 0)))
    return Pattern(name, tuple(panels), tuple(stitches), "", 100.0)


# ----------------------------------------------------------------------------- export
def faces_outward(panel: Panel) -> bool:
    """Whether the panel's CCW normal R·z points away from the body's vertical axis (x = z = 0).

    GarmentCode winds a panel counter-clockwise exactly when this holds (all 3,373 panels of
    the 312 real specs), so the export restores each loop's original winding from it.
    """
    pts, _ = panel_outline(panel, 2.0)
    c = panel.place(pts).mean(axis=0)
    return float(panel.rotation_matrix[:, 2] @ np.array([c[0], 0.0, c[2]])) >= 0.0


def _spec_edge(panel: Panel, e: Edge, start: int, end: int, reverse: bool) -> dict:
    s, t = panel.vertices[e.start], panel.vertices[e.end]
    if reverse:
        s, t = t, s
    out: dict = {"endpoints": [start, end]}
    if e.kind == "circle":
        r, large, right = e.circle
        out["curvature"] = {"type": "circle", "params": [float(r), bool(large), bool(right != reverse)]}
    elif e.kind in ("quadratic", "cubic"):
        ctrl = e.controls[::-1] if reverse else e.controls
        rel = _to_rel(s, t, ctrl)
        out["curvature"] = {"type": e.kind, "params": [[float(a), float(b)] for a, b in rel]}
    if e.label:
        out["label"] = e.label
    return out


def pattern_to_spec(pattern: Pattern) -> dict:
    """A GarmentCode specification document (cm, relative curvature) of ``pattern``.

    Each loop is written with GarmentCode's winding (see :func:`faces_outward`), vertices in
    loop order, edge k from vertex k to k+1; stitch edge indices follow.
    """
    panels, index = {}, {}
    for p in pattern.panels:
        order = list(edge_order(p))
        n = len(order)
        reverse = not faces_outward(p)
        # output edge q: the loop read forwards, or backwards (edge q = loop position -q)
        seq = [order[(-q) % n] for q in range(n)] if reverse else order
        verts = [p.vertices[p.edges[k].end if reverse else p.edges[k].start] for k in seq]
        edges = [_spec_edge(p, p.edges[k], q, (q + 1) % n, reverse) for q, k in enumerate(seq)]
        for q, k in enumerate(seq):
            index[(p.name, k)] = q
        panel = {
            "translation": [float(x) for x in p.translation],
            "rotation": [float(x) for x in p.rotation],
            "vertices": [[float(x), float(y)] for x, y in verts],
            "edges": edges,
        }
        if p.label:
            panel["label"] = p.label
        panels[p.name] = panel
    stitches = []
    for s in pattern.stitches:
        pair = [{"panel": s.panel_a, "edge": index[(s.panel_a, s.edge_a)]},
                {"panel": s.panel_b, "edge": index[(s.panel_b, s.edge_b)]}]
        if getattr(s, "right_wrong", False):
            pair.append("right_wrong")
        stitches.append(pair)
    return {
        "pattern": {"panels": panels, "stitches": stitches, "panel_order": [p.name for p in pattern.panels]},
        "parameters": {},
        "parameter_order": [],
        "properties": {"curvature_coords": "relative", "normalize_panel_translation": False,
                       "normalized_edge_loops": True, "units_in_meter": 100},
    }


def write_specification(pattern: Pattern, path: str | Path) -> Path:
    """Write ``pattern`` as a GarmentCode ``*_specification.json`` (atomically).

    ``gp_data.pattern.spec.load_pattern`` reads it back to the same outlines, stitches and
    placement; GarmentCode's box mesher takes it as simulation input.
    """
    path = Path(path)
    write_bytes(path, (json.dumps(pattern_to_spec(pattern), indent=1) + "\n").encode())
    return path


# ----------------------------------------------------------------------------- comparison
def _loop_samples(panel: Panel, n_per_edge: int) -> np.ndarray:
    t = np.linspace(0.0, 1.0, n_per_edge + 1)[:-1]
    return np.concatenate([edge_points(panel, k, t) for k in edge_order(panel)])


def _stitch_set(pattern: Pattern, shifts: dict | None = None) -> set:
    """Stitches as unordered pairs of (panel, loop position, from the CCW loop's edge 0, less the
    panel's ``shifts``) + right_wrong."""
    pos = {}
    for p in pattern.panels:
        sh = (shifts or {}).get(p.name, 0)
        for j, k in enumerate(edge_order(p)):
            pos[(p.name, int(k))] = (j - sh) % len(p.edges)
    return {(frozenset([(s.panel_a, pos[(s.panel_a, s.edge_a)]), (s.panel_b, pos[(s.panel_b, s.edge_b)])]),
             bool(s.right_wrong)) for s in pattern.stitches}


def pattern_difference(a: Pattern, b: Pattern, n_per_edge: int = 16) -> dict:
    """How far pattern ``b`` is from ``a`` (same panels, by name), for round-trip checks.

    Each panel's loop is sampled at ``n_per_edge`` equal curve parameters per edge from its loop
    start; ``b``'s loop may start at another vertex (a cyclic shift, found in 3D).

    Returns
    -------
    dict: ``outline_cm`` max distance of the placed 3D samples (cm; inf when a panel is
    missing or its edge count differs), ``kinds`` / ``labels`` / ``panel_labels`` (all equal,
    bool), ``stitches`` (same set, bool), ``panels`` (same names in the same order, bool).
    """
    out = {"outline_cm": 0.0, "kinds": True, "labels": True, "panel_labels": True,
           "panels": [p.name for p in a.panels] == [p.name for p in b.panels]}
    bb = {p.name: p for p in b.panels}
    shifts = {}
    for pa_ in a.panels:
        pb = bb.get(pa_.name)
        if pb is None or len(pb.edges) != len(pa_.edges):
            out["outline_cm"] = math.inf
            continue
        sa, sb = pa_.place(_loop_samples(pa_, n_per_edge)), pb.place(_loop_samples(pb, n_per_edge))
        shift = int(np.argmin(np.linalg.norm(sb[::n_per_edge] - sa[0], axis=1)))
        sb = np.roll(sb, -shift * n_per_edge, axis=0)
        shifts[pb.name] = shift
        out["outline_cm"] = max(out["outline_cm"], float(np.linalg.norm(sa - sb, axis=1).max()))
        ea = [pa_.edges[k] for k in edge_order(pa_)]
        eb = [pb.edges[k] for k in np.roll(edge_order(pb), -shift)]
        out["kinds"] &= [e.kind for e in ea] == [e.kind for e in eb]
        out["labels"] &= [e.label for e in ea] == [e.label for e in eb]
        out["panel_labels"] &= pa_.label == pb.label
    out["stitches"] = _stitch_set(a) == _stitch_set(b, shifts) if out["outline_cm"] < math.inf else False
    return out
