"""``gpdata``: build, inspect and use garment-particle data sets."""
from __future__ import annotations

import click

from gp_data import __version__
from gp_data.cli import commands


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="gpdata")
def main():
    """gp_data: GarmentCode garments -> garment-particle data sets (u, v, x, y, z, boundary).

    `gpdata COMMAND --help` shows each command's options and an example.

    \b
    Example (from the repository root):
      gpdata build tests/data out/sample --overwrite
      gpdata validate out/sample --html out/report.html
      gpdata show out/sample --png out/garment.png
      gpdata inspect tests/data/sim/rand_0NZAEEONY5 --json
    """


for cmd in commands.ALL:
    main.add_command(cmd)

if __name__ == "__main__":
    main()
