"""The validation report as one self-contained HTML file (no external resources).

Plots are rendered with matplotlib's Agg backend to PNG and embedded as base64 ``data:``
URIs, so the file can be mailed, archived or opened offline. A tiny inline script writes,
after the page's ``load`` event, how many ``<img>`` elements decoded (``naturalWidth > 0``)
into ``#img-status`` (``data-loaded`` / ``data-total``): a headless browser's dumped DOM then
tells whether every image renders (``tests/test_report_chromium.py``).

Entry point: :func:`write_html(report, path, garments)` with the dict of
:func:`gp_data.analysis.validate.validate_dataset`.
"""
from __future__ import annotations

import base64
import html as _html
import io
from pathlib import Path

import numpy as np

from gp_data.analysis.show import scatter_upright
from gp_data.dataset.io import write_bytes

# Panel colours: matplotlib's tab10, cycled (saturated; neighbours rarely share a colour).
_CMAP = "tab10"
_DPI = 100

CSS = """
body{font-family:-apple-system,"Segoe UI",Helvetica,Arial,sans-serif;margin:0;background:#f4f5f7;color:#1d2330}
header{background:#1d2330;color:#fff;padding:18px 32px}
header h1{margin:0;font-size:22px;font-weight:600}
header .sub{color:#aab3c5;font-size:13px;margin-top:4px;word-break:break-all}
main{padding:8px 32px 40px}
section{background:#fff;border-radius:8px;box-shadow:0 1px 3px rgba(0,0,0,.08);margin:18px 0;padding:16px 20px}
h2{font-size:17px;margin:0 0 12px;font-weight:600}
h3{font-size:14px;margin:14px 0 8px;color:#444}
table{border-collapse:collapse;font-size:13px;width:100%}
th,td{text-align:left;padding:5px 8px;border-bottom:1px solid #eceef2;vertical-align:top}
th{background:#f8f9fb;font-weight:600;color:#444}
td.num{text-align:right;font-variant-numeric:tabular-nums}
.badge{display:inline-block;padding:2px 9px;border-radius:10px;font-size:12px;font-weight:600}
.pass{background:#e3f6e8;color:#17753a}.fail{background:#fde8e8;color:#b42318}.warn{background:#fff4e0;color:#9a5b00}
.big{font-size:15px;padding:4px 14px;margin-left:10px;vertical-align:middle}
.cards{display:flex;flex-wrap:wrap;gap:12px;margin-bottom:4px}
.card{background:#f8f9fb;border-radius:6px;padding:10px 14px;flex:1 1 0;min-width:96px}
.card .v{font-size:20px;font-weight:600}.card .k{font-size:12px;color:#667}
.grid{display:grid;grid-template-columns:repeat(auto-fill,minmax(560px,1fr));gap:12px}
.grid figure{margin:0;background:#fafbfc;border:1px solid #eceef2;border-radius:6px;padding:6px}
.grid img{width:100%;height:auto;display:block}
figcaption{font-size:12px;color:#555;padding:4px 2px 0;word-break:break-word}
.plots{display:grid;grid-template-columns:repeat(auto-fill,minmax(330px,1fr));gap:10px}
.plots img{width:100%;height:auto}
.msg{font-family:ui-monospace,Menlo,Consolas,monospace;font-size:12px;word-break:break-word}
.muted{color:#778}
"""

SCRIPT = """
window.addEventListener('load', function () {
  var imgs = document.getElementsByTagName('img'), ok = 0;
  for (var i = 0; i < imgs.length; i++) { if (imgs[i].complete && imgs[i].naturalWidth > 0) ok++; }
  var s = document.getElementById('img-status');
  s.setAttribute('data-loaded', ok); s.setAttribute('data-total', imgs.length);
  s.textContent = ok + ' / ' + imgs.length + ' images loaded';
});
"""


def _e(x) -> str:
    return _html.escape("" if x is None else str(x))


def _fmt(x, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if isinstance(x, int):
        return f"{x:,}"
    if isinstance(x, float):
        if x != 0 and (abs(x) >= 1e5 or abs(x) < 1e-3):
            return f"{x:.{digits}g}"
        return f"{x:,.{digits}f}".rstrip("0").rstrip(".") if "." in f"{x:.{digits}f}" else f"{x:,}"
    return _e(x)


# matplotlib is imported where a figure is drawn, not at the top: it costs ~0.5 s, and validate
# without --html (and the training loader, which runs validate's integrity pass) never draws
def _png(fig) -> str:
    """A matplotlib figure -> ``data:image/png;base64,...`` (figure closed)."""
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI, metadata={"Software": None})
    plt.close(fig)
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def _img(uri: str, alt: str) -> str:
    return f'<img src="{uri}" alt="{_e(alt)}">'


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


# ----------------------------------------------------------------------------- plots
def histogram_png(hist: dict, title: str, xlabel: str, color: str = "#3b6fb6", log: bool = False) -> str | None:
    """A bar plot of ``{"edges", "counts"}`` (from gp_data.analysis.validate.common.histogram) as a data URI.

    ``log``: logarithmic count axis, for heavy-tailed quantities (small panels' density).
    """
    edges, counts = hist.get("edges") or [], hist.get("counts") or []
    if not counts:
        return None
    plt = _plt()
    fig, ax = plt.subplots(figsize=(4.2, 2.6), layout="constrained")
    e = np.asarray(edges, dtype=np.float64)
    ax.bar(e[:-1], counts, width=np.diff(e), align="edge", color=color, edgecolor="white", linewidth=0.5)
    ax.set_title(title, fontsize=10)
    ax.set_xlabel(xlabel, fontsize=9)
    ax.set_ylabel("count (log)" if log else "count", fontsize=9)
    if log:
        ax.set_yscale("log")
    ax.tick_params(labelsize=8)
    ax.spines[["top", "right"]].set_visible(False)
    return _png(fig)


def status_png(garments: dict) -> str | None:
    """Horizontal bars: garments by status, and non-ok garments by category."""
    status = garments.get("status") or {}
    cats = garments.get("category") or {}
    if not status:
        return None
    plt = _plt()
    colours = {"ok": "#2e9e55", "filtered": "#e0a030", "failed": "#d0453a"}
    rank = {"ok": 0, "filtered": 1, "failed": 2}
    rows = [(k, v, colours.get(k, "#888")) for k, v in sorted(status.items(), key=lambda kv: rank.get(kv[0], 3))]
    for c, by in sorted(cats.items(), key=lambda kv: -sum(kv[1].values())):
        for s, v in sorted(by.items()):
            rows.append((f"  {c}", v, "#f0c987" if s == "filtered" else "#eb9a93"))
    fig, ax = plt.subplots(figsize=(4.2, max(2.6, 0.6 + 0.3 * len(rows))), layout="constrained")
    y = np.arange(len(rows))[::-1]
    ax.barh(y, [r[1] for r in rows], color=[r[2] for r in rows])
    ax.set_yticks(y, [r[0] for r in rows], fontsize=8)
    for yy, r in zip(y, rows):
        ax.text(r[1], yy, f" {r[1]}", va="center", fontsize=8)
    ax.set_title("garments by status and category", fontsize=10)
    ax.tick_params(axis="x", labelsize=8)
    ax.spines[["top", "right"]].set_visible(False)
    ax.set_xlim(0, max(r[1] for r in rows) * 1.15 + 1)
    return _png(fig)


def garment_png(parts: dict, title: str | None = None) -> str:
    """Thumbnail of one garment: the packed pattern (u, v) and an oblique 3D view of (x, y, z).

    Particles are coloured by panel; boundary particles are drawn dark on top so outlines
    read at a glance. Marker size shrinks with the particle count so dense and sparse
    garments look alike. The 3D view has equal axis scales (Y up, seen from the front-left).
    """
    plt = _plt()
    uv, xyz = np.asarray(parts.uv, dtype=np.float64), np.asarray(parts.xyz, dtype=np.float64)
    panel, b = np.asarray(parts.panel), np.asarray(parts.boundary, dtype=bool)
    n = max(len(uv), 1)
    s_in = float(np.clip(2.5e3 / n, 0.4, 7.0))
    cmap = plt.get_cmap(_CMAP)
    col = cmap(panel % 10)
    span = (np.ptp(uv, axis=0) if len(uv) else np.ones(2)) + 10.0
    # figure height follows the pattern's aspect so wide two-sided layouts leave no blank band
    height = float(np.clip(6.4 * 0.64 * span[1] / span[0] + 0.55, 2.1, 3.4))
    fig = plt.figure(figsize=(6.4, height), layout="constrained")
    gs = fig.add_gridspec(1, 2, width_ratios=[2.0, 1])
    ax = fig.add_subplot(gs[0])
    ax.scatter(uv[~b, 0], uv[~b, 1], s=s_in, c=col[~b], linewidths=0, rasterized=True)
    ax.scatter(uv[b, 0], uv[b, 1], s=s_in * 0.6, c="#1d2330", linewidths=0, rasterized=True)
    ax.set_aspect("equal")
    ax.set_title("packed pattern (u, v), cm", fontsize=8)
    ax.tick_params(labelsize=6)
    ax.spines[["top", "right"]].set_visible(False)
    a3 = fig.add_subplot(gs[1], projection="3d")
    scatter_upright(a3, xyz, zoom=1.25, s=s_in * 0.8, c=col, linewidths=0, depthshade=False, rasterized=True)
    a3.view_init(elev=12, azim=-62)
    a3.set_axis_off()
    a3.set_title("3D (x, y, z)" + ("" if parts.draped else ", rigid placement"), fontsize=8)
    if title:
        fig.suptitle(title, fontsize=8)
    return _png(fig)


# ----------------------------------------------------------------------------- sections
def _table(head: list[str], rows: list[list[str]], num_cols=()) -> str:
    th = "".join(f"<th>{_e(h)}</th>" for h in head)
    body = []
    for r in rows:
        tds = "".join(f'<td class="num">{c}</td>' if i in num_cols else f"<td>{c}</td>" for i, c in enumerate(r))
        body.append(f"<tr>{tds}</tr>")
    return f"<table><thead><tr>{th}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _badge(ok: bool | None, yes="pass", no="fail") -> str:
    if ok is None:
        return '<span class="badge warn">n/a</span>'
    return f'<span class="badge {"pass" if ok else "fail"}">{yes if ok else no}</span>'


def _summary_section(r: dict) -> str:
    fig = r.get("figures") or {}
    g = fig.get("garments") or {}
    geo = r.get("geometry") or {}
    rec = r.get("recovery") or {}
    cards = [
        ("garments", _fmt(g.get("total"))),
        ("ok", _fmt((g.get("status") or {}).get("ok", 0))),
        ("filtered", _fmt((g.get("status") or {}).get("filtered", 0))),
        ("failed", _fmt((g.get("status") or {}).get("failed", 0))),
        ("particles (ok)", _fmt(g.get("particles_ok"))),
        ("train / val", (f"{_fmt((g.get('split_ok') or {}).get('train', 0))} / "
                         f"{_fmt((g.get('split_ok') or {}).get('val', 0))}")),
        ("geometry sample", _fmt(geo.get("garments"))),
        ("panel acc", _fmt(rec.get("panel_acc"))),
        ("panel IoU", _fmt(rec.get("panel_iou"))),
    ]
    html = '<div class="cards">' + "".join(
        f'<div class="card"><div class="v">{v}</div><div class="k">{_e(k)}</div></div>' for k, v in cards) + "</div>"
    rows = [[_e(name), _badge(c.get("ok")), f'<span class="msg">{_e(c.get("message"))}</span>']
            for name, c in (r.get("integrity") or {}).items()]
    html += "<h3>Integrity</h3>" + _table(["check", "result", "details"], rows)
    return f"<section><h2>Summary</h2>{html}</section>"


def _geometry_section(r: dict) -> str:
    geo = r.get("geometry") or {}
    rec = r.get("recovery") or {}
    rows = [
        ["garments checked", _fmt(geo.get("garments")), "seeded sample of ok garments (0 = all)"],
        ["panel regions from", _e(", ".join(f"{k}: {v}" for k, v in (geo.get("outlines") or {}).items())),
         "spec: exact outlines from the source pattern; particles: alpha shapes"],
        ["3D surface from", _e(", ".join(f"{k}: {v}" for k, v in (geo.get("surface") or {}).items())),
         "mesh: re-ingested draped triangles; rigid: R·(x, y, 0) + T; None: sources not reachable"],
        ["garments with problems", _fmt(geo.get("garments_with_problems")), ""],
        ["overlapping panel pairs", _fmt(geo.get("overlap_pairs")),
         f"largest intersection {_fmt(geo.get('max_overlap_cm2'))} cm²"],
        ["particles inside another panel", _fmt(geo.get("overlap_particles")), ""],
        ["particles outside own outline", _fmt(geo.get("outside")),
         f"worst {_fmt(geo.get('outside_max_cm'))} cm (tolerance {_fmt(geo.get('tolerance_cm'))} cm)"],
        ["lifted points off the surface", _fmt(geo.get("surface_bad")),
         f"worst distance {_fmt(geo.get('surface_max_cm'), 4)} cm"],
        ["recovery: panel-count accuracy", _fmt(rec.get("panel_acc")), f"{_fmt(rec.get('garments'))} garments"],
        ["recovery: mean panel IoU", _fmt(rec.get("panel_iou")), f"{_fmt(rec.get('errors'))} errors"],
    ]
    return "<section><h2>Geometry and round-trip recovery</h2>" + _table(["check", "value", "notes"], rows, (1,)) + \
        "</section>"


def _plots_section(r: dict) -> str:
    fig = r.get("figures") or {}
    d = fig.get("distributions") or {}
    specs = [
        ("particles", "particles per garment", "particles", "#3b6fb6", False),
        ("boundary_fraction", "boundary fraction", "boundary particles / particles", "#3b6fb6", False),
        ("panels", "panels per garment", "panels", "#3b6fb6", False),
        ("panel_density_per_cm2", "per-panel density", "particles per cm²", "#6a4fb0", True),
        ("panel_area_cm2", "panel area", "cm²", "#6a4fb0", True),
        ("u_extent_cm", "pattern width (u extent, both sides)", "cm", "#2e8a8a", False),
        ("v_extent_cm", "pattern height (v extent)", "cm", "#2e8a8a", False),
        ("x_extent_cm", "3D x extent", "cm", "#b0574f", False),
        ("y_extent_cm", "3D y extent", "cm", "#b0574f", False),
        ("z_extent_cm", "3D z extent", "cm", "#b0574f", False),
    ]
    imgs = []
    st = status_png(fig.get("garments") or {})
    if st:
        imgs.append(_img(st, "garments by status"))
    for key, title, xl, colr, log in specs:
        if key in d:
            u = histogram_png(d[key]["hist"], title, xl, colr, log)
            if u:
                imgs.append(_img(u, title))
    nb = (fig.get("near_bbox") or {}).get("slack_cm")
    if nb:
        u = histogram_png(nb["hist"], "slack to the pattern bbox", "cm (per side, smallest)", "#e0a030")
        if u:
            imgs.append(_img(u, "bbox slack"))
    rec = (r.get("recovery") or {}).get("iou")
    if rec and rec.get("hist", {}).get("counts"):
        u = histogram_png(rec["hist"], "recovery: panel IoU per garment", "mean IoU", "#2e9e55")
        if u:
            imgs.append(_img(u, "recovery IoU"))
    rows = []
    for key, title, _, _, _ in specs:
        if key in d:
            s = d[key]["summary"]
            rows.append([_e(title), _fmt(s.get("n")), _fmt(s.get("min")), _fmt(s.get("p5")), _fmt(s.get("median")),
                         _fmt(s.get("mean")), _fmt(s.get("p95")), _fmt(s.get("max"))])
    box = fig.get("bbox") or {}
    brow = ", ".join(f"{c} [{_fmt(v[0], 1)}, {_fmt(v[1], 1)}]" for c, v in box.items() if v)
    return ('<section><h2>Content</h2><div class="plots">' + "".join(imgs) + "</div>"
            + "<h3>Distributions (ok garments)</h3>"
            + _table(["quantity", "n", "min", "p5", "median", "mean", "p95", "max"], rows, range(1, 8))
            + f'<p class="muted">Data-set bounding box (cm): {_e(brow)}</p></section>')


def _thumbs_section(title: str, items: list, note: str) -> str:
    if not items:
        return ""
    figs = []
    for rec, parts in items:
        r = rec.get("recovery") or {}
        iou = r.get("iou_mean")
        probs = rec.get("problems") or []
        cap = f"{rec['garment']} · {len(parts):,} particles"
        if iou is not None:
            cap += f" · IoU {iou:.3f} · panels {r.get('n_recovered')}/{r.get('n_truth')}"
        uri = garment_png(parts)
        extra = "".join(f'<br><span class="badge fail">{_e(p)}</span>' for p in probs[:3])
        figs.append(f"<figure>{_img(uri, rec['garment'])}<figcaption>{_e(cap)}{extra}</figcaption></figure>")
    return f'<section><h2>{_e(title)}</h2><p class="muted">{_e(note)}</p><div class="grid">{"".join(figs)}</div></section>'


def _failures_section(r: dict) -> str:
    fails = r.get("failures") or []
    fig = r.get("figures") or {}
    html = "<section><h2>Failures</h2>"
    if fails:
        rows = [[_e(f.get("kind")), _e(f.get("check")), _e(f.get("garment") or "–"),
                 f'<span class="msg">{_e(f.get("message"))}</span>'] for f in fails[:500]]
        html += f"<h3>Validation ({len(fails)})</h3>" + _table(["kind", "check", "garment", "reason"], rows)
    else:
        html += '<p><span class="badge pass">no validation failures</span></p>'
    bf = fig.get("build_failures") or []
    if bf:
        rows = [[_e(f["garment"]), _e(f["status"]), _e(f.get("category")), f'<span class="msg">{_e(f.get("message"))}</span>']
                for f in bf[:500]]
        html += f"<h3>Garments the build did not keep ({len(bf)})</h3>" + _table(
            ["garment", "status", "category", "reason"], rows)
    fb = fig.get("fallback_panels") or {}
    if fb.get("count"):
        rows = [[_e(n), _fmt(c)] for n, c in (fb.get("names") or {}).items()]
        html += (f"<h3>Panels placed by the fallback rule ({fb['count']} panels in {fb.get('garments')} garments)</h3>"
                 + _table(["panel name", "count"], rows, (1,)))
    nb = fig.get("near_bbox") or {}
    if nb.get("count"):
        rows = [[_e(g["garment"]), _fmt(g["slack_cm"])] for g in nb["garments"][:50]]
        html += (f"<h3>Garments within {_fmt(nb.get('margin_cm'))} cm of the pattern bbox ({nb['count']})</h3>"
                 + _table(["garment", "slack (cm)"], rows, (1,)))
    return html + "</section>"


def render_html(report: dict, garments: dict | None = None) -> str:
    """The report page as a string.

    Parameters
    ----------
    report : the dict of :func:`gp_data.analysis.validate.validate_dataset`
    garments : {"random": [(per-garment record, particles dict)], "worst": [...]}; a particles
        dict holds uv (n, 2) cm, xyz (n, 3) cm, boundary (n,) bool, panel (n,) int
    """
    garments = garments or {}
    ok = report.get("ok")
    t = report.get("timings") or {}
    badge = f'<span class="badge big {"pass" if ok else "fail"}">{"VALID" if ok else "INVALID"}</span>'
    parts = [
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">",
        f"<title>gp_data validation: {_e(Path(str(report.get('dataset', ''))).name)}</title>",
        f"<style>{CSS}</style></head><body>",
        (f"<header><h1>gp_data data-set report {badge}</h1><div class=\"sub\">{_e(report.get('dataset'))} · integrity "
         f"{_fmt(t.get('integrity_s'), 2)} s · geometry {_fmt(t.get('geometry_s'), 2)} s · "
         '<span id="img-status" data-loaded="-1" data-total="-1">images not checked</span></div></header><main>'),
        _summary_section(report),
        _geometry_section(report),
        _plots_section(report),
        _thumbs_section("Random garments", garments.get("random") or [],
                        "From the seeded geometry sample. Colour = panel, dark dots = boundary particles."),
        _thumbs_section("Worst-scoring garments", garments.get("worst") or [],
                        "Most geometry problems first, then lowest round-trip recovery IoU."),
        _failures_section(report),
        f"</main><script>{SCRIPT}</script></body></html>",
    ]
    return "\n".join(parts)


def write_html(report: dict, path, garments: dict | None = None) -> Path:
    """Render :func:`render_html` and write it atomically to ``path``."""
    path = Path(path)
    write_bytes(path, render_html(report, garments).encode("utf-8"))
    return path
