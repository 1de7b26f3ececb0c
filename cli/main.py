"""``gpdata``: build, inspect and use garment-particle data sets."""
from __future__ import annotations

import click

from gp_data import __version__
from gp_data.cli import commands


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="gpdata")
def main():
    """gp_data: GarmentCode garments -> garment-particle data sets (u, v, x, y, z, boundary).

    \b
    Example:
      gpdata build tests/data/sim out/sample
      gpdata inspect tests/data/sim/rand_0NZAEEONY5 --json
    """


for cmd in commands.ALL:
    main.add_command(cmd)

if __name__ == "__main__":
    main()
