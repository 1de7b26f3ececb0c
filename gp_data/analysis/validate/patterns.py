"""The patterns pass of ``gpdata validate``: checks of the pattern tables (patterns.parquet, stitches.parquet).

Integrity (every garment): one pattern row per ok garment in build order, panel names and counts
equal panels.parquet's, finite tensor, zero padding, closed edge loops, stitch flags and tags
paired, stitches.parquet equal to the tensor's pairing. Content (a seeded sample): the decoded
outline of every panel, placed with the packing of panels.parquet, passes through the panel's
boundary particles (the tensor's local frame is the spec's shifted to the loop start, so the
shift is fitted first).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from gp_data.analysis.validate.common import READ_ERRORS
from gp_data.analysis.validate.geometry_checks import read_particles
from gp_data.errors import GPDataError
from gp_data.pattern.curves import panel_outline
from gp_data.pattern.table import read_patterns, read_stitches
from gp_data.pattern.tensor import DX, STITCH, TAG, VALID, decode_pattern
from gp_data.records import Placement

# boundary particles lie on the exact outline (float32 storage, ~1e-5 cm); 0.05 cm leaves room
# for the outline sampled at 0.02 cm (nearest-sample distance <= 0.01 cm) and the fitted shift
OUTLINE_TOL_CM = 0.05
MAX_PROBLEMS = 20


def _fail(checks: dict, failures: list, name: str, message: str, garment: str | None = None) -> None:
    c = checks[name]
    if c["ok"]:
        c["ok"], c["message"] = False, message
    if sum(f["check"] == name for f in failures) < MAX_PROBLEMS:
        failures.append({"kind": "integrity", "check": name, "garment": garment, "message": message})


def outline_residual(tensor: np.ndarray, panel: int, uv_boundary: np.ndarray, placement) -> float:
    """Max distance (cm) of a panel's boundary particles from its decoded outline.

    tensor : (M_MAX, E_MAX + 1, D) pattern tensor; panel : its panel index
    uv_boundary : (k, 2) packed (u, v) cm of the panel's boundary particles
    placement : records.Placement of the panel (panels.parquet)
    """
    t = np.zeros_like(tensor)
    t[0] = tensor[panel]
    pat = decode_pattern(t)
    if not pat.panels or len(uv_boundary) == 0:
        return float("inf")
    outline, _ = panel_outline(pat.panels[0], 0.02)
    q = placement.invert(uv_boundary)  # spec-local cm
    tree = cKDTree(outline)
    tang = np.roll(outline, -1, axis=0) - np.roll(outline, 1, axis=0)
    normal = np.stack([-tang[:, 1], tang[:, 0]], axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-12)
    shift = q.mean(axis=0) - outline.mean(axis=0)
    for _ in range(12):  # translation-only point-to-line ICP from the centroid guess
        _, j = tree.query(q - shift)
        n = normal[j]
        r = np.einsum("ij,ij->i", n, q - shift - outline[j])
        a = n.T @ n + 1e-9 * np.eye(2)
        shift = shift + np.linalg.solve(a, n.T @ r)
    d, _ = tree.query(q - shift)
    return float(d.max())


def check_patterns(dataset_dir, state, checks: dict, failures: list, sample: int = 20, seed: int = 0) -> None:
    """Add the ``patterns`` and ``pattern_outlines`` integrity checks to ``checks`` / ``failures``.

    state : :func:`gp_data.analysis.validate.check_integrity`'s state (info, manifest, panels)
    sample : garments for the outline check (seeded; 0 = every ok garment)
    """
    root = Path(dataset_dir)
    info = state.info or {}
    for n in ("patterns", "pattern_outlines"):
        checks[n] = {"ok": True, "message": ""}
    if "patterns" not in info:
        checks["patterns"]["message"] = "no pattern tables (a data set built before patterns were stored)"
        checks["pattern_outlines"]["message"] = "no pattern tables"
        return
    try:
        d = read_patterns(root)
        st = read_stitches(root)
    except (GPDataError, OSError, ValueError) as exc:
        _fail(checks, failures, "patterns", f"unreadable pattern tables: {exc}")
        _fail(checks, failures, "pattern_outlines", "not run: unreadable pattern tables")
        return
    m = state.manifest
    if m is not None:
        ok_names = [str(g) for g, s in zip(m.garment, m.status) if s == "ok"]
        if d["garment"] != ok_names:
            _fail(checks, failures, "patterns", f"patterns.parquet lists {len(d['garment'])} garments, the manifest "
                  f"{len(ok_names)} ok garments (or another order)")
    panel_names, placements = _panel_table(state.panels)
    finite = _check_tensors(d, st, panel_names, checks, failures)
    if m is None:
        _fail(checks, failures, "pattern_outlines", "not run: manifest unreadable")
        return
    _check_outlines(root, m, d, finite, placements, checks, failures, sample, seed)


def _panel_table(pt) -> tuple[dict, dict]:
    """panels.parquet as ({garment: [panel names]}, {(garment, panel): Placement}); empty without it."""
    panel_names: dict = {}
    placements: dict = {}
    if pt is None:
        return panel_names, placements
    cols = {c: pt.column(c).to_pylist() for c in ("garment", "panel", "name", "side", "angle", "tx", "ty",
                                                    "mirror", "tree_path")}
    for k in range(pt.num_rows):
        g = cols["garment"][k]
        panel_names.setdefault(g, []).append(cols["name"][k])
        placements[(g, cols["panel"][k])] = Placement(cols["side"][k], cols["angle"][k], cols["tx"][k],
                                                      cols["ty"][k], cols["mirror"][k], cols["tree_path"][k])
    return panel_names, placements


def _check_tensors(d: dict, st, panel_names: dict, checks: dict, failures: list) -> np.ndarray:
    """The ``patterns`` check over every tensor; returns (g,) bool: the tensor is finite."""
    names, tens = d["garment"], d["tensor"]
    finite = np.isfinite(tens).all(axis=(1, 2, 3))
    for i in np.flatnonzero(~finite):
        _fail(checks, failures, "patterns", f"garment {names[i]!r}: pattern tensor holds NaN or inf", names[i])
    pv = tens[:, :, 0, VALID] > 0.5
    ev = (tens[:, :, 1:, VALID] > 0.5) & pv[:, :, None]
    pad_panels = ~pv[:, :, None, None] & (tens != 0)
    pad_edges = ~ev[..., None] & (tens[:, :, 1:] != 0)
    bad_pad = pad_panels.any(axis=(1, 2, 3)) | pad_edges.any(axis=(1, 2, 3))
    loop = np.abs((tens[:, :, 1:, DX] * ev[..., None]).sum(axis=2)).max(axis=(1, 2))
    stitched = (np.abs(tens[:, :, 1:, STITCH]) > 0.5) & ev
    st_g = np.asarray(st.column("garment").to_pylist(), dtype=object)
    for i, g in enumerate(names):
        if not finite[i]:
            continue
        if bad_pad[i]:
            _fail(checks, failures, "patterns", f"garment {g!r}: non-zero padding in the pattern tensor", g)
        if loop[i] > 1e-3:
            _fail(checks, failures, "patterns", f"garment {g!r}: an edge loop does not close ({loop[i]:.2g} cm)", g)
        if g in panel_names and tuple(panel_names[g]) != d["panel_names"][i]:
            _fail(checks, failures, "patterns", f"garment {g!r}: panel names differ from panels.parquet", g)
        if int(pv[i].sum()) != len(d["panel_names"][i]):
            _fail(checks, failures, "patterns", f"garment {g!r}: {int(pv[i].sum())} valid panels, "
                  f"{len(d['panel_names'][i])} names", g)
        rows = st.filter(np.asarray(st_g == g)) if len(st_g) else st
        _check_stitches(g, tens[i], rows, int(d["n_stitches"][i]), stitched[i], checks, failures)
    if checks["patterns"]["ok"]:
        checks["patterns"]["message"] = (f"{len(names)} pattern tensors: finite, zero-padded, closed loops, panels "
                                         f"as panels.parquet, {st.num_rows} stitches paired")
    return finite


def _check_stitches(g: str, tensor: np.ndarray, rows, n_stitches: int, stitched: np.ndarray, checks: dict,
                    failures: list) -> None:
    """One garment's stitches.parquet rows agree with its tensor's stitch flags and tags.

    tensor : (M_MAX, E_MAX + 1, D); stitched : (M_MAX, E_MAX) bool, the tensor's stitched edges
    """
    n_st = rows.num_rows
    if n_st != n_stitches or 2 * n_st != int(stitched.sum()):
        _fail(checks, failures, "patterns", f"garment {g!r}: {n_st} stitches in stitches.parquet, "
              f"{int(stitched.sum())} stitched edges in the tensor", g)
        return
    if not n_st:
        return
    a = (rows.column("panel_a").to_numpy(), rows.column("edge_a").to_numpy() + 1)
    b = (rows.column("panel_b").to_numpy(), rows.column("edge_b").to_numpy() + 1)
    ta, tb = tensor[a][:, TAG], tensor[b][:, TAG]
    if not (stitched[a[0], a[1] - 1].all() and stitched[b[0], b[1] - 1].all()) or np.abs(ta - tb).max() > 1e-3:
        _fail(checks, failures, "patterns", f"garment {g!r}: stitches.parquet disagrees with the tensor's "
              "stitch flags or tags", g)


def _check_outlines(root: Path, m, d: dict, finite: np.ndarray, placements: dict, checks: dict, failures: list,
                    sample: int, seed: int) -> None:
    """The ``pattern_outlines`` check on a seeded sample of ok garments (0: all of them)."""
    names, tens = d["garment"], d["tensor"]
    pv = tens[:, :, 0, VALID] > 0.5
    ok_idx = np.flatnonzero(m.status == "ok")
    rng = np.random.default_rng(seed)
    pick = ok_idx if sample <= 0 or sample >= len(ok_idx) else np.sort(rng.choice(ok_idx, sample, replace=False))
    where = {g: i for i, g in enumerate(names)}
    files: dict = {}
    worst, n_checked = 0.0, 0
    for i in pick:
        g = str(m.garment[i])
        if g not in where or not finite[where[g]]:
            continue
        try:
            parts = read_particles(root, m, int(i), files)
        except READ_ERRORS + (GPDataError,):
            continue  # the integrity pass reports unreadable shards
        uv = parts.uv.astype(np.float64)
        # non-finite rows are the integrity pass's ``finite`` failure; they have no distance to an outline
        b, pan = parts.boundary & np.isfinite(uv).all(axis=1), parts.panel
        for k in range(int(pv[where[g]].sum())):
            pl = placements.get((g, k))
            sel = b & (pan == k)
            if pl is None or not sel.any():
                continue
            r = outline_residual(tens[where[g]], k, uv[sel], pl)
            worst = max(worst, r)
            if r > OUTLINE_TOL_CM:
                _fail(checks, failures, "pattern_outlines", f"garment {g!r} panel {k}: boundary particles up to "
                      f"{r:.3g} cm from the decoded outline", g)
        n_checked += 1
    if checks["pattern_outlines"]["ok"]:
        checks["pattern_outlines"]["message"] = (f"{n_checked} garments: boundary particles within {worst:.2g} cm "
                                                 "of the decoded outlines")
