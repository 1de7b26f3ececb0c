"""Locate the JSON data files kept in the repository's ``schemas/`` folder.

In a source checkout (and an editable install) they are read from ``<repo>/schemas``; a
wheel installs the same folder as the ``gp_data.schemas`` package.
"""
from __future__ import annotations

import json
from functools import cache
from importlib import resources
from pathlib import Path


def schema_path(name: str) -> Path:
    """The path of ``schemas/<name>``: the repository's folder, else the installed ``gp_data.schemas``."""
    repo = Path(__file__).resolve().parent.parent / "schemas" / name
    if repo.is_file():
        return repo
    return Path(str(resources.files("gp_data.schemas").joinpath(name)))


@cache
def load_schema(name: str) -> dict:
    """The parsed JSON schema ``schemas/<name>`` (read once per process)."""
    return json.loads(schema_path(name).read_text())
