"""One thin click command per library entry point (parse, call, print a summary).

Each command imports its library module when it runs, not here: ``gpdata --help`` and a command's
``--help`` must not pay for the pipeline, pyarrow or torch (the library modules import their hard
dependencies at their top).
"""
from __future__ import annotations

import sys
from pathlib import Path

import click

from gp_data.cli.common import PathOrURL, echo_json, library_errors, quiet_option

ALL: list[click.Command] = []


def command(fn):
    ALL.append(fn)
    return fn


json_flag = click.option("--json", "as_json", is_flag=True, help="Print one JSON object instead of text.")
config_option = click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False), default=None,
                             help="BuildConfig as JSON/YAML (keys of gp_data.config.BuildConfig); "
                                  "options given on the command line win.")
overwrite_option = click.option("--overwrite", is_flag=True,
                                help="Replace the earlier output in OUT (a non-empty OUT is refused otherwise).")


def _garment_folders_hint(folder: Path) -> str | None:
    """A hint for a folder that is not a garment but holds garment folders, else None."""
    from gp_data.stages.ingest import find_garments

    inner = find_garments(folder)
    if not inner or inner == [folder]:
        return None
    names = ", ".join(p.name for p in inner[:3]) + (", ..." if len(inner) > 3 else "")
    return (f"hint: {folder} holds {len(inner)} garment folder(s) ({names}); inspect one with "
            f"`gpdata inspect {inner[0]}`, or build them all with `gpdata build {folder} OUT`")


@command
@click.command()
@click.argument("folder", type=click.Path(exists=True, file_okay=False, path_type=Path))
@json_flag
@library_errors
def inspect(folder, as_json):
    """Summarise one garment folder (spec, meshes, 2D<->3D correspondence).

    FOLDER holds NAME_specification.json (and, for draped garments, NAME_sim.obj/.ply and the
    segmentation). Exit code 1 when the garment cannot be used.

    \b
    Example:
      gpdata inspect tests/data/sim/rand_0NZAEEONY5 --json
    """
    from gp_data.stages.ingest import inspect_garment

    report = inspect_garment(folder)
    if as_json:
        echo_json(report)
    else:
        err = report["error"]  # its message starts with the category already
        click.echo(f"{report['garment']}: {report['status']}  draped={report['draped']}"
                   + (f"  {err['message']}" if err else ""))
        fmt = lambda v, f: "-" if v is None else format(v, f)
        for p in report["panels"]:
            click.echo(f"  {p['name']:<24} {p['side']:<5} verts={p['n_mesh_vertices']:<6} "
                       f"area={p['area_cm2']:9.1f} cm2  uv_fit={fmt(p['uv_fit_residual_cm'], '.1e')}  "
                       f"outline={fmt(p['outline_hausdorff_cm'], '.3f')}  rigid={fmt(p['rigid_residual_cm'], '.1e')}")
    if report["status"] != "ok" and (report["error"] or {}).get("category") == "missing_file":
        hint = _garment_folders_hint(folder)
        if hint:
            click.echo(hint, err=True)
    sys.exit(0 if report["status"] == "ok" else 1)


def _floats(n):
    def parse(ctx, param, value):
        if value is None:
            return None
        try:
            vals = tuple(float(v) for v in value.split(","))
        except ValueError:
            raise click.BadParameter(f"expected {n} comma-separated numbers") from None
        if len(vals) != n:
            raise click.BadParameter(f"expected {n} comma-separated numbers")
        return vals

    return parse


def _not_ok_hints(out_dir: Path, filtered: list[tuple], failed: list[tuple], k: int = 3) -> list[str]:
    """Lines naming the first ids of every category of filtered and failed garments
    [(garment, category, message)], and the query that lists them all."""
    def by_cat(rows):
        d: dict[str, list[str]] = {}
        for gid, cat, _ in rows:
            d.setdefault(cat or "?", []).append(gid)
        return sorted(d.items())

    first = lambda ids: ", ".join(ids[:k]) + (f", ... ({len(ids)} in all)" if len(ids) > k else "")
    lines = []
    for cat, ids in by_cat(filtered):
        lines.append(f"{len(ids)} garment(s) filtered ({cat}): {first(ids)}")
        if cat == "out_of_bbox":
            lines.append("  their packed pattern left the (u, v) box: a larger `bbox` in a --config file "
                         "(gp_data.config.BuildConfig.bbox) keeps them")
    for cat, ids in by_cat(failed):
        lines.append(f"  failed ({cat}): {first(ids)}")
        if cat == "outside_root":
            lines.append("  symbolic links that leave the input folder are not followed: build their targets "
                         "themselves (gpdata build TARGET OUT), or copy them in")
    if filtered or failed:
        g = f"{str(out_dir).rstrip('/')}/garments.parquet"
        lines.append(f"  list them all: duckdb -c \"SELECT garment, status, category, message FROM '{g}' "
                     "WHERE status <> 'ok'\"")
    return lines


@command
@click.command()
@click.argument("raw_dir", type=PathOrURL(exists=True))
@click.argument("out_dir", type=PathOrURL())
@click.option("--jobs", "-j", default=1, show_default=True, help="Worker processes.")
@click.option("--backend", type=click.Choice(["loky", "dask", "ray"]), default="loky", show_default=True,
              help="Where the workers run: local processes (loky), a Dask cluster or a Ray cluster.")
@click.option("--scheduler", default=None, help="Dask scheduler (tcp://host:8786) or Ray address.")
@click.option("--resume", is_flag=True, help="Finish an interrupted build in OUT_DIR.")
@click.option("--overwrite", is_flag=True, help="Replace an existing data set in OUT_DIR.")
@click.option("--limit", type=int, default=None, help="Only the first N garments (sorted).")
@click.option("--chunk-size", type=click.IntRange(min=1), default=None,
              help="Garments per work unit (default $GPDATA_CHUNK_GARMENTS, else about 8 units per job, "
                   "4 to 64 garments); never changes the output.")
@click.option("--allow-empty", is_flag=True,
              help="Succeed (exit 0) when RAW_DIR holds no garment or none builds ok.")
@config_option
@click.option("--strict", is_flag=True, help="Exit with status 2 when any garment failed (internal errors always do).")
@quiet_option
@library_errors
def build(raw_dir, out_dir, jobs, backend, scheduler, resume, overwrite, limit, chunk_size, allow_empty,
          config_file, strict, quiet):
    """Build a garment-particle data set from every garment folder under RAW_DIR.

    Writes OUT_DIR/particles/*.parquet, garments.parquet, panels.parquet, README.md (a Hugging
    Face dataset card) and dataset.json (last). Exit code 1 when no garment builds ok, unless
    --allow-empty.

    \b
    Example:
      gpdata build tests/data out/sample --overwrite
      gpdata build ../shared/data/garmentcode-sim out/sim --jobs 2
      gpdata build raw/ out/ --backend dask --scheduler tcp://10.0.0.5:8786 --resume
    """
    from gp_data.config import BuildConfig
    from gp_data.dataset.build import build_dataset

    s = build_dataset(raw_dir, out_dir, BuildConfig.load(config_file), jobs=jobs, backend=backend,
                      scheduler=scheduler, resume=resume, overwrite=overwrite, limit=limit, progress=not quiet,
                      chunk_size=chunk_size, allow_empty=allow_empty)
    status = ", ".join(f"{k} {v}" for k, v in sorted(s.status.items()))
    cats = ", ".join(f"{k} {v}" for k, v in sorted(s.category.items()))
    click.echo(f"{s.garments} garments ({status}){' — ' + cats if cats else ''}; {s.particles:,} particles in "
               f"{s.shards} shard(s), {s.bytes_per_particle:.2f} B/particle; {s.garments_per_s:.1f} garments/s "
               f"-> {out_dir}")
    for line in s.problems():
        click.echo(f"warning: {line}", err=True)
    for line in _not_ok_hints(out_dir, s.filtered, s.failed):
        click.echo(line, err=True)
    if s.category.get("internal_error") or (strict and s.failed):
        sys.exit(2)
    if not s.status.get("ok") and not allow_empty:
        click.echo(f"error: the data set in {out_dir} is empty: no garment of {raw_dir} built ok "
                   "(pass --allow-empty to accept that)", err=True)
        sys.exit(1)


@command
@click.command(name="filter")
@click.argument("dataset", type=PathOrURL(exists=True))
@click.argument("out", type=PathOrURL())
@click.option("--bbox", callback=_floats(4), help="UMIN,UMAX,VMIN,VMAX (cm): keep garments whose (u, v) box is inside.")
@click.option("--xyz-bbox", callback=_floats(6), help="XMIN,XMAX,YMIN,YMAX,ZMIN,ZMAX (cm) for (x, y, z).")
@click.option("--min-particles", type=int, help="Keep garments with at least this many particles.")
@click.option("--max-particles", type=int, help="Keep garments with at most this many particles.")
@click.option("--split", type=click.Choice(["train", "val"]), help="Keep one split (default: both).")
@click.option("--status", default=None,
              help="Comma-separated statuses to keep: ok, filtered, failed (default: every status).")
@click.option("--overwrite", is_flag=True, help="Replace an earlier data set in OUT.")
@quiet_option
@library_errors
def filter_cmd(dataset, out, bbox, xyz_bbox, min_particles, max_particles, split, status, overwrite, quiet):
    """Write the garments of DATASET that pass the criteria as a new data set OUT.

    \b
    Example:
      gpdata filter out/sim out/sim-small --max-particles 4000 --split train
      gpdata filter out/sim out/sim-dropped --status filtered,failed
    """
    from gp_data.dataset.filter import filter_dataset

    s = filter_dataset(dataset, out, bbox=bbox, xyz_bbox=xyz_bbox, min_particles=min_particles,
                       max_particles=max_particles, split=split,
                       status=status.split(",") if status else None, overwrite=overwrite, progress=not quiet)
    click.echo(f"kept {s.garments}/{s.garments_in} garments, {s.particles:,} particles; read {s.shards_read}/"
               f"{s.shards_in} shards -> {out}")


@command
@click.command()
@click.argument("folder", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--density", type=float, default=None, help="Pattern area per particle (cm^2).")
@click.option("--max-particles", type=int, default=None, help="Per-garment cap (coarsens density).")
@click.option("--padding", type=float, default=None, help="Packing padding around each panel (cm).")
@config_option
@json_flag
@library_errors
def particles(folder, out_dir, density, max_particles, padding, config_file, as_json):
    """Garment particles of one garment: OUT_DIR/particles.parquet and OUT_DIR/panels.parquet.

    \b
    Example:
      gpdata particles tests/data/sim/rand_0NZAEEONY5 out/shirt --json
    """
    from gp_data.config import BuildConfig
    from gp_data.stages.particles import write_garment

    cfg = BuildConfig.load(config_file, density_cm2=density, max_particles=max_particles, padding_cm=padding)
    r = write_garment(folder, out_dir, cfg)
    if as_json:
        echo_json(r)
    else:
        click.echo(f"{r['garment']}: {r['status']}, {r['n_particles']} particles"
                   + (f" — {r['message']}" if r["message"] else "") + (f" -> {out_dir}" if r["n_particles"] else ""))
    sys.exit(0 if r["status"] == "ok" else 1)


@command
@click.command()
@click.argument("source", type=click.Path(exists=True, path_type=Path))
@click.option("--png", "png", type=click.Path(dir_okay=False, path_type=Path), required=True,
              help="Output PNG file.")
@click.option("--garment", default=None,
              help="Garment id in a data set or multi-garment Parquet file (default: the first with particles).")
@library_errors
def show(source, png, garment):
    """Draw the packed pattern beside front/back 3D views of the particles, or a run's loss curve.

    SOURCE is a garment folder (particles are computed), a data-set folder, a folder holding
    particles.parquet / sample.parquet / edit.parquet (from `gpdata particles`, `gpdata sample`,
    `gpdata edit`), such a Parquet file, or a training run folder (`gpdata train --out`): its
    log.jsonl gives the training (and validation) loss curve.

    \b
    Example:
      gpdata show tests/data/sim/rand_R88D5W5AG0 --png dress.png
      gpdata show out/sample --garment rand_R88D5W5AG0 --png dress.png
      gpdata show runs/tiny --png loss.png
    """
    from gp_data.analysis.show import show as draw

    r = draw(source, png, garment=garment)
    what = "loss curve" if r["kind"] == "run" else f"{r['n_particles']} particles"
    click.echo(f"{r['title']}: {what} -> {png}")


@command
@click.command()
@click.argument("dataset", type=PathOrURL(exists=True))
@click.option("--html", type=click.Path(dir_okay=False, path_type=Path), help="Write the HTML report here.")
@click.option("--json", "json_path", type=click.Path(dir_okay=False, path_type=Path), help="Write the JSON report.")
@click.option("--sample", default=20, show_default=True, help="Garments for geometry checks (0 = all).")
@click.option("--seed", default=0, show_default=True, help="Seed of the garment sample.")
@click.option("--source-root", type=click.Path(exists=True, file_okay=False), default=None,
              help="Raw garments root, if not the build's input_root.")
@quiet_option
@library_errors
def validate(dataset, html, json_path, sample, seed, source_root, quiet):
    """Check a data set's integrity and content; exit code 1 when an integrity check fails.

    \b
    Example:
      gpdata validate out/sim --html report.html --json report.json --sample 0
    """
    from gp_data.analysis.validate import validate_dataset

    r = validate_dataset(dataset, sample=sample, seed=seed, html=html, json_path=json_path,
                         source_root=source_root, progress=not quiet)
    bad = [k for k, v in r["integrity"].items() if not v["ok"]]
    rec = r.get("recovery") or {}
    click.echo(f"{'VALID' if r['ok'] else 'INVALID'}: {dataset}" + (f" — failed: {', '.join(bad)}" if bad else "")
               + (f"; round trip: panel acc {rec['panel_acc']:.4f}, IoU {rec['panel_iou']:.4f}"
                  if rec.get("panel_acc") is not None else "")
               + f"; {len(r['failures'])} geometry/recovery problem(s)")
    for k in bad:
        click.echo(f"  {k}: {r['integrity'][k]['message']}", err=True)
    sys.exit(0 if r["ok"] else 1)


@command
@click.command()
@click.argument("particles", type=click.Path(exists=True, path_type=Path))
@click.option("--png", type=click.Path(path_type=Path), default=None,
              help="PNG file (one garment) or folder (several) showing the recovered panels.")
@click.option("--json", "as_json", is_flag=True, help="Print panel counts and areas as JSON.")
@click.option("--spec", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Recover the full pattern (edges, curves, stitches, placement) of one garment and write it "
                   "as a GarmentCode specification.")
@click.option("--garment", default=None, help="With --spec: the garment (required for a data set; default: the "
              "file's first).")
@quiet_option
@library_errors
def recover(particles, png, as_json, spec, garment, quiet):
    """Recover sewing-pattern panels from garment particles (training-free Delaunay baseline), or with
    --spec the full sewing pattern as a GarmentCode specification.

    PARTICLES is a particles Parquet file (a shard, `gpdata particles` or `gpdata sample`
    output), a `gpdata particles` output folder, or a data-set folder. --quiet prints one total
    instead of a line per garment.

    \b
    Example:
      gpdata particles tests/data/sim/rand_0NZAEEONY5 out/shirt
      gpdata recover out/shirt/particles.parquet --png shirt-panels.png
      gpdata recover out/shirt --spec shirt_specification.json
    """
    if spec is not None:
        from gp_data.cli.patterns import recover_full

        return recover_full(particles, spec, garment, as_json)
    from gp_data.pattern.recover import recover_from_table

    out = recover_from_table(particles, png=png)
    summary = {g: {"n_panels": len(p), "area_cm2": [round(float(q.area), 2) for q in p]} for g, p in out.items()}
    if as_json:
        echo_json(summary)
    elif quiet:
        click.echo(f"{len(summary)} garment(s), {sum(s['n_panels'] for s in summary.values())} panels"
                   + (f" -> {png}" if png else ""))
    else:
        for g, s in summary.items():
            click.echo(f"{g or '(garment)'}: {s['n_panels']} panels, {sum(s['area_cm2']):.0f} cm2")


@command
@click.command()
@click.argument("dataset", type=PathOrURL(exists=True))
@click.option("--config", "config_file", type=click.Path(exists=True, dir_okay=False), required=True,
              help="TrainConfig as JSON/YAML (see configs/tiny.json).")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path), default=Path("run"),
              show_default=True, help="Run folder (checkpoints, log).")
@click.option("--resume", is_flag=True, help="Continue the run in --out exactly.")
@click.option("--steps", type=int, default=None, help="Override config.steps.")
@quiet_option
@library_errors
def train(dataset, config_file, out_dir, resume, steps, quiet):
    """Train GPF (rectified-flow diffusion transformer) on a built data set, or PPF (the
    particles-to-pattern flow) when the config has a "ppf" section (configs/ppf-tiny.json).

    For several GPUs or nodes run the same under torchrun:
    `torchrun --nproc_per_node 8 -m gp_data.train.train DATASET --config FILE --out RUN`.
    `gpdata show RUN --png loss.png` draws the loss curve.

    \b
    Example:
      gpdata train out/sample --config configs/tiny.json --out runs/tiny --steps 200
      gpdata train out/sim --config configs/ppf-tiny.json --out runs/ppf
    """
    from gp_data.train.ppf_config import load_config
    from gp_data.train.train import summary_line
    from gp_data.train.train import train as run_training

    r = run_training(dataset, load_config(config_file, steps=steps, quiet=True if quiet else None), out_dir,
                     resume=resume)
    click.echo(summary_line(r))


@command
@click.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--n-points", type=int, required=True, help="Particles per sample.")
@click.option("--caption", default=None, help="Text condition, e.g. 'dress; with sleeves'.")
@click.option("--steps", default=250, show_default=True, help="Euler steps (the official sampler's 250).")
@click.option("--shift", default=round(1 / 0.3, 4), show_default=True,
              help="Time shift of the step grid (1/0.3: the official sampler's shift 0.3; 1 = uniform).")
@click.option("--cfg-scale", default=1.0, show_default=True, help="Classifier-free guidance scale.")
@click.option("--n-samples", default=1, show_default=True, help="Garments to sample.")
@click.option("--seed", default=0, show_default=True, help="Noise seed.")
@click.option("--image", "images", multiple=True, type=click.Path(exists=True),
              help="Image condition of a run trained with one (image_encoder): a PNG per view of the run "
                   "(front, then back; a silhouette or sketch for runs trained on those), or one particle "
                   "file / data set whose garment is rendered. Repeat for several views.")
@overwrite_option
@quiet_option
@library_errors
def sample(run_dir, out, n_points, caption, steps, shift, cfg_scale, n_samples, seed, images, overwrite, quiet):
    """Sample garment particles from a trained run (Parquet in the shard schema + PLY).

    Writes OUT/sample.parquet and OUT/sample_NNNNN.ply (and OUT/condition_K.png, the pictures an
    image-conditioned run was shown).

    \b
    Example:
      gpdata sample runs/tiny out/samples --n-points 1024 --caption "skirt" --n-samples 4
      gpdata sample runs/img out/img --n-points 1024 --image front.png --image back.png
      gpdata show out/samples --png sample.png
    """
    from gp_data.train.config import SampleConfig
    from gp_data.train.sample import sample as draw

    r = draw(run_dir, n_points, SampleConfig(caption=caption, steps=steps, seed=seed, shift=shift, cfg_scale=cfg_scale,
                                             n_samples=n_samples, image=tuple(images) or None), out_dir=out,
             overwrite=overwrite, progress=not quiet)
    click.echo(f"{n_samples} sample(s) of {n_points} particles -> {r.get('parquet', out)}")


@command
@click.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("out", type=click.Path(file_okay=False, path_type=Path))
@click.option("--task", type=click.Choice(["pointcloud", "complete", "pattern", "silhouette"]), required=True,
              help="pointcloud: match 3D points; complete: fill in a partial scan; pattern: match (u, v) points; "
                   "silhouette: match a PNG mask seen from a view.")
@click.option("--observation", type=click.Path(exists=True, dir_okay=False, path_type=Path), required=True,
              help="PLY / Parquet points, or a PNG mask for silhouettes.")
@click.option("--n-points", type=int, required=True, help="Particles per edited garment.")
@click.option("--garment", default=None, help="Garment of a multi-garment Parquet observation (default: the first).")
@click.option("--bounds", callback=_floats(4), default=None,
              help="L,R,B,T: the silhouette PNG's extent in cm (default: its gp_data:bounds text chunk).")
@click.option("--n-samples", type=click.IntRange(min=1), default=1, show_default=True,
              help="Edited garments (each with its own noise).")
@click.option("--stop-t", type=float, default=None, help="Guide while t <= stop_t.")
@click.option("--opt-n", type=int, default=None, help="Gradient steps per sampling step.")
@click.option("--lr", type=float, default=None, help="Step size eta on the posterior estimate.")
@click.option("--steps", type=int, default=None, help="Sampling steps T.")
@click.option("--caption", default=None, help="Text condition, e.g. 'dress; with sleeves'.")
@click.option("--seed", default=0, show_default=True, help="Noise seed.")
@overwrite_option
@quiet_option
@library_errors
def edit(run_dir, out, task, observation, n_points, garment, bounds, n_samples, stop_t, opt_n, lr, steps, caption,
         seed, overwrite, quiet):
    """Objective-guided editing with a trained prior (diffusion posterior sampling).

    Writes OUT/edit.parquet, edit_NNNNN.ply, the unguided baseline, observation.ply and edit.json.

    \b
    Example:
      gpdata edit runs/tiny out/edit --task complete --observation partial.ply --n-points 1024
      gpdata edit runs/tiny out/sil --task silhouette --observation mask.png --bounds -60,60,0,160 --n-points 1024
    """
    from gp_data.train.config import EditConfig
    from gp_data.train.edit import edit_from_files

    kw = {k: v for k, v in {"stop_t": stop_t, "opt_n": opt_n, "lr": lr, "steps": steps}.items() if v is not None}
    cfg = EditConfig(task=task, n_points=n_points).replace(caption=caption, seed=seed, bounds=bounds, garment=garment,
                                                           n_samples=n_samples, **kw)
    r = edit_from_files(run_dir, observation, out, cfg, progress=not quiet, overwrite=overwrite)
    click.echo(f"{task}: objective {r['objective_mean']:.4g} vs unguided {r['objective_unguided_mean']:.4g} "
               f"(ratio {r['ratio']:.3f}), {n_samples} sample(s) -> {out}")


def _pattern_line(side: str, p: dict) -> str:
    if not p.get("garments"):
        return f"  pattern round trip, {side}: no garment with (u, v, boundary) ({p.get('skipped', 0)} skipped)"
    return (f"  pattern round trip, {side}: {p['n_panels']:.1f} panels/garment (median {p['n_panels_median']:.0f}), "
            f"{100 * p['panels_with_boundary']:.1f}% of panels with boundary, {100 * p['noise_fraction']:.2f}% "
            f"particles in no panel ({p['garments']} garments)")


@command
@click.command(name="eval")
@click.argument("generated", type=click.Path(exists=True, path_type=Path))
@click.argument("reference", type=click.Path(exists=True, path_type=Path))
@click.option("--n-points", type=int, default=None,
              help="Points per set (resampled; default: the convention's, 8192 for paper, 2048 for cm).")
@click.option("--convention", type=click.Choice(["paper", "cm"]), default="paper", show_default=True,
              help="paper: metres and MMD x10^3 as in the paper's Table 1; cm: MMD in cm^2.")
@click.option("--split", type=click.Choice(["val", "train", "all"]), default="val", show_default=True,
              help="Split of a data-set source (score against held-out garments: val).")
@click.option("--max-sets", type=int, default=None, help="Seeded random subset per side.")
@click.option("--seed", default=0, show_default=True, help="Resampling and subset seed.")
@json_flag
@click.option("--patterns", is_flag=True, help="Score sewing patterns instead (Panel Acc, Edge Acc, Stitch Acc, Panel "
              "IoU): GENERATED spec files, or particles whose patterns are recovered; REFERENCE spec files or a data "
              "set with pattern tables.")
@quiet_option
@library_errors
def eval_cmd(generated, reference, n_points, convention, split, max_sets, seed, as_json, patterns, quiet):
    """COV, MMD and 1-NNA (Chamfer) of generated garments against references, with the pattern
    round trip of both; with --patterns the sewing-pattern metrics.

    \b
    Example:
      gpdata eval out/samples out/sim
      gpdata eval out/samples out/sim --split val --convention cm --n-points 2048
      gpdata eval out/sim out/sim --patterns
    """
    if patterns:
        from gp_data.cli.patterns import eval_patterns

        return eval_patterns(generated, reference, as_json, quiet)
    from gp_data.train.evaluate import evaluate_sets

    r = evaluate_sets(generated, reference, n_points=n_points, seed=seed, progress=not quiet, split=split,
                      max_sets=max_sets, convention=convention)
    if as_json:
        echo_json(r)
    else:
        mmd = f"MMD(x10^3) {r['mmd_x1e3']:.3f}" if convention == "paper" else f"MMD {r['mmd']:.4g} cm2"
        click.echo(f"COV {r['cov']:.1f}%  {mmd}  1-NNA {r['one_nna']:.1f}%  "
                   f"({r['n_generated']} generated vs {r['n_reference']} reference, {r['n_points']} points)")
        for side in ("generated", "reference"):
            if side in r.get("pattern", {}):
                click.echo(_pattern_line(side, r["pattern"][side]))


# sewing-pattern commands live in their own modules
from gp_data.cli import patterns as _patterns
from gp_data.cli import ppf as _ppf

ALL.extend(_patterns.COMMANDS)
ALL.extend(_ppf.COMMANDS)
