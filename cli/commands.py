"""One thin click command per library entry point (parse, call, print a summary)."""
from __future__ import annotations

import sys
from pathlib import Path

import click

from .common import echo_json, library_errors, quiet_option

ALL: list[click.Command] = []


def command(fn):
    ALL.append(fn)
    return fn


@command
@click.command()
@click.argument("folder", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@library_errors
def inspect(folder, as_json):
    """Summarise one garment folder (spec, meshes, 2D<->3D correspondence).

    \b
    Example:
      gpdata inspect tests/data/sim/rand_0NZAEEONY5 --json
    """
    from gp_data.ingest import inspect_garment

    report = inspect_garment(folder)
    if as_json:
        echo_json(report)
    else:
        err = report["error"]
        click.echo(f"{report['garment']}: {report['status']}  draped={report['draped']}"
                   + (f"  {err['category']}: {err['message']}" if err else ""))
        for p in report["panels"]:
            click.echo(f"  {p['name']:<24} {p['side']:<5} verts={p['n_mesh_vertices']:<6} "
                       f"area={p['area_cm2']:9.1f} cm2  uv_fit={p['uv_fit_residual_cm']:.1e}  "
                       f"outline={p['outline_hausdorff_cm']:.3f}  rigid={p['rigid_residual_cm']:.1e}")
    sys.exit(0 if report["status"] == "ok" else 1)
