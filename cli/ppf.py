"""``gpdata pattern``: sewing patterns from garment particles with a trained PPF run."""
from __future__ import annotations

from pathlib import Path

import click

from gp_data.cli.common import echo_json, library_errors, quiet_option

COMMANDS: list[click.Command] = []


@click.command()
@click.argument("run_dir", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.argument("particles", type=click.Path(exists=True, path_type=Path))
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--garment", default=None,
              help="Garment to convert when PARTICLES is a data set or a multi-garment file (default: all).")
@click.option("--steps", default=50, show_default=True, help="Euler steps of the flow.")
@click.option("--seed", default=0, show_default=True, help="Seed of the flow noise and particle subsets.")
@click.option("--device", default="cpu", show_default=True, help="cpu or cuda.")
@click.option("--json", "as_json", is_flag=True, help="Print one JSON object.")
@quiet_option
@library_errors
def pattern(run_dir, particles, out_dir, garment, steps, seed, device, as_json, quiet):
    """Sewing patterns from garment particles (Particles-to-Pattern Flow).

    PARTICLES is a `gpdata particles` output folder, a `gpdata sample` / `edit` output (Parquet or
    PLY), or a data set (with --garment for one garment). Writes OUT_DIR/<garment>_specification.json
    (GarmentCode's format) and OUT_DIR/<garment>_pattern.png for each garment.

    \b
    Example:
      gpdata train out/sim --config configs/ppf-tiny.json --out runs/ppf
      gpdata pattern runs/ppf out/sim out/patterns --garment rand_0NZAEEONY5
    """
    from gp_data.train.ppf_sample import patterns_from_particles

    r = patterns_from_particles(run_dir, particles, out_dir, garment=garment, steps=steps, seed=seed,
                                device=device, progress=not quiet)
    if as_json:
        echo_json(r)
        return
    for g in r["garments"]:
        click.echo(f"{g['garment']}: {g['n_panels']} panels, {g['n_stitches']} stitches "
                   f"(repaired: {g['panels_dropped']} panels dropped, {g['stitch_flags_cleared']} unpaired stitch "
                   f"flags cleared, closure {g['max_closure_cm']:.2f} cm) -> {g['specification']}")


COMMANDS.append(pattern)
