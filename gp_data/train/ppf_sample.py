"""Sewing patterns from garment particles with a trained PPF run (``gpdata pattern``).

:func:`generate` integrates the flow (GPF's Euler sampler) from noise to a pattern tensor,
conditioned on each garment's particles (``regression`` runs take one forward pass);
:func:`repair_tensor` fixes what the decoder needs and a sampled tensor may violate; :func:`patterns_from_particles`
decodes, writes ``<garment>_specification.json`` (GarmentCode's format) and ``<garment>_pattern.png``.

Repairs (on the raw tensor, before :func:`gp_data.pattern.tensor.decode_pattern`), in order
-------------------------------------------------------------------------------------------
* zero-length edges are merged into the next edge;
* panels with fewer than 3 valid edges are dropped (no outline); a dangling last edge (the loop
  misses by > 10 % of the perimeter and closes 3× better without it) is dropped;
* closed loops: the displacements of a panel's edges must sum to 0. The decoder would put the whole
  closure error on the last edge; we subtract it from every edge in proportion to its length, so
  the outline keeps its shape;
* stitches in equal-count pairs: every stitch-flagged edge must have exactly one partner. Flagged
  edges are paired greedily, closest first (the decoder's rule), by the distance of their stitch
  tags (cm) and edge lengths (cm, × ``length_weight``: a seam's two edges are about equally long);
  each pair's two tags are set to their mean (so the decoder finds the same pairs) and an edge
  left without a partner loses its flag (each seam joins two edges);
* darts (a seam joining two consecutive edges of one panel) are made isosceles, apex on the
  mouth's bisector: a skewed narrow dart is what GarmentCode's box mesher rejects;
* simple outlines: the edges of a panel whose outline crosses or touches itself are made straight
  (its corners stay where they were sampled).

Figures and the reasons behind each rule: docs/ppf.md.
"""
from __future__ import annotations

import io
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import shapely
import torch
from tqdm import tqdm

from gp_data.dataset.io import write_bytes
from gp_data.errors import ConfigError, GarmentError
from gp_data.pattern.curves import panel_outline, sample_edge
from gp_data.pattern.tensor import (
    ARC,
    C1,
    C2,
    DX,
    E_MAX,
    M_MAX,
    STITCH,
    TAG,
    VALID,
    D,
    decode_pattern,
    pair_stitches,
    write_specification,
)
from gp_data.train.data import GarmentDataset, Normalizer
from gp_data.train.evaluate import load_sets
from gp_data.train.flow import euler_sample, restore_model
from gp_data.train.ppf import build_ppf
from gp_data.train.ppf_config import PPFConfig
from gp_data.train.ppf_data import PatternNormalizer, condition
from gp_data.train.sample import checkpoint_path
from gp_data.train.train import load_checkpoint


# ----------------------------------------------------------------------------- run
@dataclass
class PPFRun:
    model: torch.nn.Module
    config: PPFConfig
    normalizer: PatternNormalizer
    particle_normalizer: Normalizer
    step: int
    device: torch.device


def is_ppf_run(run_dir: str | Path) -> bool:
    """Whether a run folder holds a PPF run (its config.json says ``kind: ppf``)."""
    p = Path(run_dir) / "config.json"
    try:
        return json.loads(p.read_text()).get("kind") == "ppf"
    except (OSError, ValueError):
        return False


def load_ppf_run(run_dir: str | Path, checkpoint: str | None = None, use_ema: bool = True,
                 device: str = "cpu") -> PPFRun:
    """The model of a PPF run folder (EMA weights by default), in eval mode on ``device``."""
    ck = load_checkpoint(checkpoint_path(Path(run_dir), checkpoint))
    if ck.get("kind") != "ppf":
        raise ConfigError(f"{run_dir} is not a PPF run (train one with a config holding a 'ppf' section)")
    cfg = PPFConfig.from_dict(ck["config"])
    model = build_ppf(cfg, tuple(ck["shape"]))
    dev = restore_model(model, ck, use_ema, device)
    return PPFRun(model, cfg, PatternNormalizer.from_dict(ck["pattern_normalizer"]),
                  Normalizer.from_dict(ck["normalizer"]), int(ck["step"]), dev)


class _Velocity:
    """GPF's sampler calls model(x, t, mask, context, context_mask, keep); PPF's context is the
    particle encoding, computed once per sample rather than at every step."""

    def __init__(self, model):
        self.model = model

    def __call__(self, x, t, mask, ctx, ctx_mask, keep=None):
        return self.model.velocity(x, t, ctx, ctx_mask)


@torch.no_grad()
def generate(run: PPFRun, particles: list[np.ndarray], steps: int = 50, seed: int = 0,
             noise: float = 0.0, batch: int = 8) -> np.ndarray:
    """Pattern tensors for garments given by their particles.

    Parameters
    ----------
    particles : list of (n, 6) raw particles (u, v, x, y, z cm; boundary 0/1)
    steps : Euler steps of the flow (ignored by ``regression`` runs)
    seed : seeds the flow noise, the particle subsets and ``noise``
    noise : Gaussian noise on (u, v), std ``noise`` × the garment's (u, v) extent (benchmarks; 0 for real use)

    Returns
    -------
    (S, M_MAX, E_MAX + 1, D) float32 raw tensors (cm, degrees, flags 0/1), before repair.
    """
    cfg, dev = run.config, run.device
    shape = (run.model.n_panels, run.model.n_rows, run.model.channels)
    full = (M_MAX, E_MAX + 1, D)
    out = np.zeros((len(particles), *full), np.float32)
    autocast = dev.type == "cuda" and cfg.mixed_precision in ("auto", "bf16")
    for s0 in range(0, len(particles), batch):  # a loop over batches of garments
        chunk = particles[s0:s0 + batch]
        ctx = []
        for k, p in enumerate(chunk):
            g = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, s0 + k]).generate_state(1)[0]))
            ctx.append(condition(p, cfg, run.particle_normalizer, g, noise=float(noise)))
        n = torch.tensor([len(c) for c in ctx])
        P = torch.zeros(len(ctx), int(n.max()), 6)
        for k, c in enumerate(ctx):
            P[k, : len(c)] = torch.from_numpy(c)
        Pm = (torch.arange(P.shape[1])[None] < n[:, None]).to(dev)
        P = P.to(dev)
        with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=autocast):
            enc = run.model.encode(P, Pm)
        B = len(chunk)
        if cfg.objective == "regression":
            with torch.autocast(device_type=dev.type, dtype=torch.bfloat16, enabled=autocast):
                x1 = run.model.velocity(torch.zeros(B, *shape, device=dev), torch.zeros(B, device=dev), enc, Pm)
        else:
            g = torch.Generator().manual_seed(int(seed) * 1_000_003 + s0)
            x0 = torch.randn(B, *shape, generator=g).to(dev)
            x1, _ = euler_sample(_Velocity(run.model), x0, torch.ones(B, dtype=torch.bool, device=dev), enc, Pm,
                                 steps=steps, autocast=autocast)
        out[s0:s0 + B] = run.normalizer.uncrop(run.normalizer.denormalize(x1.float().cpu().numpy()), full)
    return out


# ----------------------------------------------------------------------------- repair
def repair_tensor(tensor: np.ndarray, length_weight: float = 1.0, min_edge_cm: float = 0.02,
                  touch_cm: float = 0.05) -> tuple[np.ndarray, dict]:
    """Repair one raw pattern tensor (M_MAX, E_MAX + 1, D) (see the module docstring).

    Parameters
    ----------
    length_weight : weight of the edge-length difference (cm) beside the tag distance (cm) in the
        seam pairing
    min_edge_cm : edges shorter than this are merged into the next edge (the 300 GarmentCodeData
        specs' shortest edge is 0.036 cm)
    touch_cm : non-adjacent edges of an outline closer than this count as touching (not simple)

    Returns
    -------
    repaired copy (float32) and a report: ``panels_dropped``, ``edges_merged``,
    ``trailing_edges_dropped``, ``max_closure_cm`` (before repair), ``stitch_pairs``,
    ``stitch_flags_cleared``, ``darts``, ``panels_straightened``.
    """
    x = np.array(tensor, dtype=np.float64)
    merged = _merge_short_edges(x, min_edge_cm)
    dropped, trailing, closure = _close_loops(x)
    pairs, cleared = _pair_seams(x, length_weight)
    darts = _symmetric_darts(x, pairs)
    straightened = _straighten_crossing_panels(x, touch_cm)
    return x.astype(np.float32), {"panels_dropped": dropped, "edges_merged": merged, "trailing_edges_dropped": trailing,
                                  "max_closure_cm": closure,
                                  "stitch_pairs": len(pairs), "stitch_flags_cleared": cleared, "darts": darts,
                                  "panels_straightened": straightened}


def _merge_short_edges(x: np.ndarray, min_edge_cm: float) -> int:
    """Remove valid edges shorter than ``min_edge_cm`` (in place): the edge's dx joins the next edge,
    the panel's later rows move up (valid rows stay contiguous). Returns how many were removed."""
    n = 0
    for i in np.flatnonzero(x[:, 0, VALID] > 0.5):  # a loop over panels
        rows = x[i, 1:]
        ev = np.flatnonzero(rows[:, VALID] > 0.5)
        short = np.hypot(rows[ev, DX.start], rows[ev, DX.start + 1]) < min_edge_cm
        if not short.any() or short.all():
            continue
        keep = ev[~short]
        for k in np.flatnonzero(short):  # carry each short edge's dx to the next kept edge (cyclic)
            nxt = keep[np.searchsorted(keep, ev[k]) % len(keep)]
            rows[nxt, DX] += rows[ev[k], DX]
        kept = rows[keep].copy()
        rows[:] = 0.0
        rows[: len(kept)] = kept
        n += int(short.sum())
    return n


def _close_loops(x: np.ndarray, open_share: float = 0.1) -> tuple[int, int, float]:
    """Drop panels with fewer than 3 valid edges; spread each panel's closure error Σ dx over its edges
    in proportion to their lengths (in place).

    A sampled panel sometimes has one edge too many at the end of its loop (the last valid row of
    another panel's kind, e.g. a skirt's second hem arc): its loop then misses closing by a good part
    of the perimeter, and spreading that error wrecks the outline. When the closure error exceeds
    ``open_share`` of the perimeter and the loop without its last edge closes at least 3× better
    (with >= 3 edges left), that edge is dropped first.

    Returns (panels dropped, trailing edges dropped, largest closure error in cm before repair).
    """
    dropped, trailing, closure = 0, 0, 0.0
    for i in np.flatnonzero(x[:, 0, VALID] > 0.5):  # a loop over panels
        rows = x[i, 1:]
        ev = np.flatnonzero(rows[:, VALID] > 0.5)
        if len(ev) < 3:
            x[i, :, VALID] = 0.0
            dropped += 1
            continue
        dx = rows[ev, DX]
        r = dx.sum(axis=0)
        closure = max(closure, float(np.hypot(*r)))
        length = np.hypot(dx[:, 0], dx[:, 1])
        if len(ev) > 3 and np.hypot(*r) > open_share * length.sum() and 3 * np.hypot(*(r - dx[-1])) < np.hypot(*r):
            rows[ev[-1]] = 0.0
            ev, dx, r = ev[:-1], dx[:-1], r - dx[-1]
            trailing += 1
        length = np.hypot(dx[:, 0], dx[:, 1])
        rows[ev, DX] = dx - r[None] * (length / max(length.sum(), 1e-12))[:, None]
    return dropped, trailing, closure


def _pair_seams(x: np.ndarray, length_weight: float) -> tuple[list, int]:
    """Pair the stitch-flagged edges of valid panels (the decoder's greedy rule on tag + length key),
    give both edges of each pair their mean tag, clear the flag of edges left alone (in place).

    Returns
    -------
    pairs : list of ((panel, row), (panel, row)), rows counted in the tensor (1 = first edge)
    cleared : how many flags were cleared
    """
    pv = x[:, 0, VALID] > 0.5
    ei, ej = np.nonzero(pv[:, None] & (x[:, 1:, VALID] > 0.5) & (np.abs(x[:, 1:, STITCH]) > 0.5))
    ej = ej + 1
    # The two edges of a seam have about the same length: |dx| joins the tag in the pairing distance.
    length = np.hypot(x[ei, ej, DX.start], x[ei, ej, DX.start + 1])
    key = np.concatenate([x[ei, ej, TAG], length_weight * length[:, None]], axis=1)
    found = pair_stitches([(int(i), int(j), key[k], x[i, j, STITCH]) for k, (i, j) in enumerate(zip(ei, ej))])
    paired = np.zeros(len(ei), bool)
    pairs = []
    for a, b in found:  # a loop over seams
        paired[[a, b]] = True
        # Equal tags on both sides: the decoder pairs them first (distance 0), whatever the others.
        x[ei[[a, b]], ej[[a, b]], TAG] = (x[ei[a], ej[a], TAG] + x[ei[b], ej[b], TAG]) / 2
        pairs.append(((int(ei[a]), int(ej[a])), (int(ei[b]), int(ej[b]))))
    x[ei[~paired], ej[~paired], STITCH] = 0.0
    return pairs, int((~paired).sum())


def _symmetric_darts(x: np.ndarray, pairs: list) -> int:
    """Make every dart isosceles (in place); returns how many darts there were.

    A dart is a seam joining two consecutive edges of one panel (mouth -> apex -> mouth); sewn to
    each other, its legs must be equally long, as GarmentCode's darts are. A sampled dart is often
    skewed (one leg longer, the apex off the mouth's bisector), which GarmentCode's box mesher
    rejects (``DegenerateTrianglesError``): the apex moves onto the perpendicular bisector of the
    mouth, at its sampled distance from the mouth line. The legs' sum is kept, so the loop stays closed.
    """
    n = 0
    for (pa, ra), (pb, rb) in pairs:  # a loop over seams
        if pa != pb:
            continue
        last = int((x[pa, 1:, VALID] > 0.5).sum())  # valid rows are 1..last
        a, b = sorted((ra, rb))
        if b == a + 1:
            first, second = a, b
        elif a == 1 and b == last:
            first, second = b, a
        else:
            continue
        d1, d2 = x[pa, first, DX].copy(), x[pa, second, DX].copy()
        w = d1 + d2
        wl = float(np.hypot(*w))
        if wl < 1e-9:
            continue
        nrm = np.array([-w[1], w[0]]) / wl
        h = float(d1 @ nrm)
        x[pa, first, DX] = w / 2 + h * nrm
        x[pa, second, DX] = w / 2 - h * nrm
        n += 1
    return n


def _outline_is_simple(panel, touch_cm: float) -> bool:
    """Whether a decoded panel's outline neither crosses nor touches itself: no two non-adjacent edges
    closer than ``touch_cm``."""
    pts, eid = panel_outline(panel, 1.0)
    if not shapely.LinearRing(pts).is_simple:
        return False
    n = len(panel.edges)
    if n < 4:
        return True
    ring = np.vstack([pts, pts[:1]])
    lines = [shapely.LineString(ring[np.r_[np.flatnonzero(eid == k), np.flatnonzero(eid == k).max() + 1]])
             for k in range(n)]
    i, j = np.triu_indices(n, k=2)
    far = (j - i) % n != n - 1  # the last and the first edge meet at the loop start
    i, j = i[far], j[far]
    return bool((shapely.distance(np.array(lines, dtype=object)[i], np.array(lines, dtype=object)[j]) >= touch_cm).all())


def _straighten_crossing_panels(x: np.ndarray, touch_cm: float = 0.05) -> int:
    """Make every edge of each panel whose decoded outline is not simple (crosses or touches itself)
    straight (in place); returns how many panels were straightened."""
    slots = np.flatnonzero(x[:, 0, VALID] > 0.5)
    pattern = decode_pattern(x.astype(np.float32))
    n = 0
    for slot, panel in zip(slots, pattern.panels):  # a loop over panels (repair keeps >= 3 edges each)
        if _outline_is_simple(panel, touch_cm):
            continue
        rows = x[slot, 1:]
        ev = rows[:, VALID] > 0.5
        rows[ev, C1.start:C2.stop] = (1 / 3, 0.0, 2 / 3, 0.0)  # a degree-elevated straight line
        rows[ev, ARC] = 0.0
        n += 1
    return n


# ----------------------------------------------------------------------------- picture
def draw_pattern(pattern, path: str | Path, particles: np.ndarray | None = None, title: str = "") -> Path:
    """PNG of a decoded pattern: panels side by side in their local frames (seams in matching
    colours), beside the conditioning particles' (u, v) (boundary black) when given."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cols = 2 if particles is not None else 1
    fig, axes = plt.subplots(1, cols, figsize=(7 * cols, 6), squeeze=False)
    ax = axes[0, 0]
    seam_colour = {}
    cmap = plt.get_cmap("tab20")
    for k, s in enumerate(pattern.stitches):
        seam_colour[(s.panel_a, s.edge_a)] = seam_colour[(s.panel_b, s.edge_b)] = cmap(k % 20)
    outlines = [panel_outline(p, 1.0)[0] for p in pattern.panels]
    widths = [float(np.ptp(o[:, 0])) + 10.0 for o in outlines]
    row_width = max(max(widths, default=1.0), sum(widths) / max(1.0, np.ceil(np.sqrt(len(widths)))))
    x_off = y_off = row_h = 0.0
    for p, pts, w in zip(pattern.panels, outlines, widths):  # a loop over panels, wrapped in rows
        if x_off > 0 and x_off + w > row_width:
            x_off, y_off, row_h = 0.0, y_off - row_h - 15.0, 0.0
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        shift = np.array([x_off - lo[0], y_off - hi[1]])
        ax.fill(*(pts + shift).T, color="0.9", lw=0)
        for j in range(len(p.edges)):
            e = sample_edge(p, j, 16) + shift
            ax.plot(*e.T, color=seam_colour.get((p.name, j), "k"), lw=2 if (p.name, j) in seam_colour else 0.8)
        ax.text(x_off + (hi[0] - lo[0]) / 2, y_off - (hi[1] - lo[1]) - 6, p.name, ha="center", fontsize=6)
        x_off += w
        row_h = max(row_h, float(hi[1] - lo[1]) + 6)
    ax.set_aspect("equal")
    ax.set_title(f"{title}: {len(pattern.panels)} panels, {len(pattern.stitches)} stitches")
    if particles is not None:
        a2 = axes[0, 1]
        b = np.asarray(particles[:, 5]) >= 0.5
        a2.scatter(particles[~b, 0], particles[~b, 1], s=1, c="0.6")
        a2.scatter(particles[b, 0], particles[b, 1], s=1, c="k")
        a2.set_aspect("equal")
        a2.set_title("input particles (u, v)")
    buf = io.BytesIO()
    fig.savefig(buf, dpi=90, format="png", bbox_inches="tight")
    plt.close(fig)
    path = Path(path)
    write_bytes(path, buf.getvalue())
    return path


# ----------------------------------------------------------------------------- sources
def read_particle_sets(source: str | Path, garment: str | None = None) -> list[tuple[str, np.ndarray]]:
    """(name, (n, 6) raw particles) of a ``gpdata particles`` folder, a sample / edit output (Parquet
    or PLY, file or folder) or a data set (``garment`` picks one; default all of it)."""
    p = Path(source)
    if p.is_dir() and (p / "dataset.json").exists() and garment is not None:
        ds = GarmentDataset(p, split="all", normalize=False)
        if garment not in ds.names:
            raise GarmentError("missing_file", f"garment {garment!r} is not an ok garment of the data set",
                               file=str(p), field="garment")
        return [(garment, ds.read(ds.names.index(garment)).astype(np.float64))]
    sets = load_sets(p)
    if garment is not None:
        sets = [s for s in sets if s[0] == garment]
        if not sets:
            raise GarmentError("missing_file", f"no particles of garment {garment!r}", file=str(p), field="garment")
    for name, q in sets:
        if np.isnan(q[:, :2]).any() or np.isnan(q[:, 5]).any():
            raise GarmentError("schema_violation", "PPF needs u, v and boundary for every particle",
                               file=f"{p}:{name}", field="u,v,boundary")
    return sets


def patterns_from_particles(run_dir: str | Path, source: str | Path, out_dir: str | Path,
                            garment: str | None = None, steps: int = 50, seed: int = 0, *,
                            noise: float = 0.0, picture: bool = True, device: str = "cpu",
                            run: PPFRun | None = None, progress: bool = False) -> dict:
    """Sample, repair, decode and write the pattern of every garment of ``source``.

    Writes ``out_dir/<garment>_specification.json`` and ``out_dir/<garment>_pattern.png``.

    Returns
    -------
    dict: ``garments`` (list of per-garment dicts: ``garment``, ``specification``, ``png``,
    ``n_panels``, ``n_stitches`` and the repair report), ``run_step``, ``steps``.
    """
    run = run or load_ppf_run(run_dir, device=device)
    sets = read_particle_sets(source, garment)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tensors = generate(run, [q for _, q in sets], steps=steps, seed=seed, noise=noise)
    rows = []
    it = zip(sets, tensors)
    if progress:
        it = tqdm(list(it), desc="pattern", unit="garment")
    for (name, q), t in it:  # a loop over garments
        fixed, rep = repair_tensor(t)
        stem = Path(name).name.replace(":", "_")
        pattern = decode_pattern(fixed, name=stem)
        spec = write_specification(pattern, out / f"{stem}_specification.json")
        row = {"garment": stem, "specification": str(spec), "n_panels": len(pattern.panels),
               "n_stitches": len(pattern.stitches), **rep}
        if picture:
            row["png"] = str(draw_pattern(pattern, out / f"{stem}_pattern.png", q, title=stem))
        rows.append(row)
    return {"garments": rows, "run_step": run.step, "steps": steps}
