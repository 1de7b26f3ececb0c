"""The data set's ``README.md``: a Hugging Face dataset card.

Its YAML header declares three configs, so ``datasets.load_dataset(DIR)`` and the Hub viewer
read the folder without guessing (without it, ``load_dataset`` tries to cast
``garments.parquet``, ``panels.parquet`` and the shards into one table and fails):

- ``particles`` (default): the shards, one row per particle (garment, panel, u, v, x, y, z, boundary);
- ``garments``: garments.parquet, one row per garment (status, split, counts, boxes, caption);
- ``panels``: panels.parquet, one row per panel (placement in the packed pattern);
- ``patterns`` / ``stitches``: the pattern tables, when the build wrote them.

The train/val split is a per-garment column (``garments.split``), not a file layout: shards
hold garments in build order so that a build's bytes do not depend on the split. Each config
therefore has one Hugging Face split, ``full``; the card shows how to select train or val. The
body is rendered from the ``dataset.json`` document only, so the card is
byte-identical whenever the data set is.
"""
from __future__ import annotations

from pathlib import Path

from gp_data.dataset.format import CARD
from gp_data.dataset.io import write_text

HF_SPLIT = "full"  # one Hugging Face split per config; the train/val split is the garments' `split` column


def _yaml_header(doc: dict) -> str:
    c = doc["counts"]
    n = c["particles"]
    size = ("n<1K" if n < 1_000 else "1K<n<10K" if n < 10_000 else "10K<n<100K" if n < 100_000 else
            "100K<n<1M" if n < 1_000_000 else "1M<n<10M" if n < 10_000_000 else "10M<n<100M" if n < 100_000_000
            else "100M<n<1B" if n < 1_000_000_000 else "n>1B")
    lines = ["---", "license: cc-by-4.0", "pretty_name: gp_data garment particles", "tags:",
             "- garments", "- sewing-patterns", "- point-cloud", "- garmentcode", f"size_categories:\n- {size}",
             ] + (["viewer: false"] if not c["garments"] else []) + ["configs:"]
    particles = [s["path"] for s in doc.get("shards", [])]
    # an empty data set has no shard: garments (every garment, failed ones too) is then the default
    configs = ([("particles", particles, True)] if particles else []) + [
        ("garments", [doc["garments"]["path"]], not particles), ("panels", [doc["panels"]["path"]], False)]
    pat = doc.get("patterns") or {}
    configs += [(k, [pat[k]["path"]], False) for k in ("patterns", "stitches") if k in pat]
    for name, files, default in configs:
        lines += [f"- config_name: {name}", "  data_files:", f"  - split: {HF_SPLIT}", "    path:"]
        lines += [f"    - {f}" for f in files]
        if default:
            lines.append("  default: true")
    lines.append("---")
    return "\n".join(lines) + "\n"


def render_card(doc: dict) -> str:
    """The card's text for a ``dataset.json`` document (written or about to be)."""
    c = doc["counts"]
    st, sp = c["status"], c["split"]
    cfg = doc.get("config", {})
    flt = doc.get("filter")
    cats = ", ".join(f"{k} {v}" for k, v in c.get("category", {}).items()) or "none"
    # no paths: the card is the same wherever the inputs or the data set live (dataset.json has them)
    made = ("Filtered from another gp_data data set with `gpdata filter` (criteria: "
            + ", ".join(f"{k}={v}" for k, v in flt["criteria"].items() if v is not None)
            + "; the source and its sha256 are in `dataset.json`)."
            if flt else
            f"Built with `gpdata build` (gp_data {doc['writer']['gp_data']}, pyarrow {doc['writer']['pyarrow']}) "
            "from GarmentCode garment folders (each garment's `source` folder is in `garments.parquet`, the input "
            "root in `dataset.json`)" + (f", the first {doc['limit']} garments" if doc.get("limit") is not None
                                          else "") + ".")
    body = f"""
# gp_data garment particles

Garment particles of GarmentCode garments: each particle is `(u, v, x, y, z, boundary)`, its position in
the packed sewing pattern (cm), its position on the draped (or, without a drape, rigidly placed) garment in
3D (cm, y up), and whether it lies on a panel outline.

## Contents

| | count |
|---|---|
| garments | {c['garments']} (ok {st.get('ok', 0)}, filtered {st.get('filtered', 0)}, failed {st.get('failed', 0)}) |
| garments by reason (not ok) | {cats} |
| ok garments by split | train {sp.get('train', 0)}, val {sp.get('val', 0)} |
| particles | {c['particles']} in {len(doc.get('shards', []))} shard(s) |

Only `ok` garments have particles; `filtered` and `failed` garments are listed in `garments.parquet` with
their category and message.

## Configs

- `particles` (default): `particles/*.parquet`, one row per particle: `garment, panel, u, v, x, y, z, boundary`.
  A garment's rows are contiguous.
- `garments`: `garments.parquet`, one row per garment: `status, category, message, split, n_particles`,
  bounding boxes, `caption`, and where its rows are (`shard, row_offset, row_group`).
- `panels`: `panels.parquet`, one row per panel: its placement in the packed pattern.
- `patterns`, `stitches` (when the build wrote them): one sewing-pattern tensor per ok garment and one row
  per stitch (`docs/patterns.md` of gp_data).

The train/val split is the `split` column of `garments` (decided per garment from a seeded hash of its id,
`val_fraction` {cfg.get('val_fraction')}, `split_seed` {cfg.get('split_seed')}); every config has one Hugging
Face split, `{HF_SPLIT}`.

```python
import datasets
particles = datasets.load_dataset("DIR", split="{HF_SPLIT}")               # one row per particle
garments = datasets.load_dataset("DIR", "garments", split="{HF_SPLIT}")
val = set(garments.filter(lambda g: g["split"] == "val" and g["status"] == "ok")["garment"])
```

`datasets` caches by folder name and configs: after rebuilding the folder, pass
`download_mode="force_redownload"` (or another `cache_dir`) to read the new files.

With gp_data itself: `gp_data.read("DIR")`, `gp_data.GarmentDataset("DIR", split="val")` (PyTorch), or
DuckDB: `SELECT * FROM 'DIR/particles/*.parquet' WHERE garment = '...'`.

## How it was made

{made} Each garment's panels were remeshed at {cfg.get('density_cm2')} cm² per particle (at most
{cfg.get('max_particles')} particles per garment), lifted to 3D by exact barycentric interpolation on the
draped mesh, and packed into the (u, v) plane (padding {cfg.get('padding_cm')} cm, box {cfg.get('bbox')} cm).
The full configuration, per-column statistics and the shards' sha256 are in `dataset.json`;
`gpdata validate DIR` checks them.

## Licence

The source garments are GarmentCode output: GarmentCode designs and code are MIT-licensed (© Maria
Korosteleva); GarmentCodeData is distributed under CC BY 4.0 (Korosteleva et al., "GarmentCodeData: A
Dataset of 3D Made-to-Measure Garments With Sewing Patterns", ECCV 2024). This derived data set carries
CC BY 4.0; if you built it from garments of your own, set the licence that applies to them.
"""
    return _yaml_header(doc) + body


def write_card(out_dir: str | Path, doc: dict) -> Path:
    """Write ``out_dir/README.md`` (atomically) for the ``dataset.json`` document ``doc``."""
    path = Path(out_dir) / CARD
    write_text(path, render_card(doc))
    return path
