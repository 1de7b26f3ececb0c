"""Sewing-pattern commands: ``gpdata export`` (a stored pattern tensor as a GarmentCode spec)."""
from __future__ import annotations

from pathlib import Path

import click

from gp_data.cli.common import echo_json, library_errors

COMMANDS: list[click.Command] = []


@click.command()
@click.argument("dataset", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("garment_id")
@click.argument("out", type=click.Path(dir_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@library_errors
def export(dataset, garment_id, out, as_json):
    """Write GARMENT_ID's sewing pattern, decoded from the pattern tensor stored in DATASET, as a
    GarmentCode specification OUT.json (simulation input for GarmentCode).

    \b
    Example:
      gpdata build tests/data out/sample --overwrite
      gpdata export out/sample rand_0NZAEEONY5 shirt_specification.json
    """
    from gp_data.pattern.spec import load_pattern
    from gp_data.pattern.table import export_garment

    path = export_garment(dataset, garment_id, out)
    _echo_spec_summary(garment_id, load_pattern(path), path, as_json)


def _echo_spec_summary(garment: str, pattern, path: Path, as_json: bool) -> None:
    """One line (or JSON) naming a written spec's panel, edge and stitch counts."""
    summary = {"garment": garment, "spec": str(path), "panels": len(pattern.panels),
               "edges": sum(len(x.edges) for x in pattern.panels), "stitches": len(pattern.stitches)}
    if as_json:
        echo_json(summary)
    else:
        click.echo(f"{garment}: {summary['panels']} panels, {summary['edges']} edges, "
                   f"{summary['stitches']} stitches -> {path}")


COMMANDS.append(export)


def recover_full(particles: Path, spec: Path, garment: str | None, as_json: bool) -> None:
    """``gpdata recover PARTICLES --spec OUT.json``: the training-free full recovery."""
    from gp_data.pattern.vectorize import recover_spec

    rp = recover_spec(particles, spec, garment)
    _echo_spec_summary(rp.pattern.name, rp.pattern, spec, as_json)


def eval_patterns(generated: Path, reference: Path, as_json: bool, quiet: bool) -> None:
    """``gpdata eval GENERATED REFERENCE --patterns``: the four sewing-pattern metrics."""
    from gp_data.analysis.simready import mesher_share, spec_files
    from gp_data.pattern.metrics import evaluate_patterns

    r = evaluate_patterns(generated, reference, progress=not quiet)
    r.update(mesher_share(spec_files(generated)))  # when GarmentCode's box mesher is available
    if as_json:
        echo_json(r)
    else:
        click.echo(f"Panel Acc {r['panel_acc']:.4f}  Edge Acc {r['edge_acc']:.4f}  Stitch Acc {r['stitch_acc']:.4f}  "
                   f"Panel IoU {r['panel_iou']:.4f}  ({r['garments']} garments, {r['missing']} missing)"
                   + (f"  box-meshed {r['boxmesh_ok']:.1%} of {r['boxmesh_n']} specs" if "boxmesh_ok" in r else ""))
