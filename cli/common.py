"""Helpers shared by every command: one-line errors, JSON output."""
from __future__ import annotations

import functools
import json
import sys

import click

from gp_data.errors import GPDataError


def library_errors(fn):
    """Turn gp_data's exceptions into a one-line error and exit code 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except GPDataError as exc:
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)
        except ImportError as exc:  # a missing optional extra names what to install
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)

    return wrapper


def echo_json(obj) -> None:
    click.echo(json.dumps(obj, indent=None, sort_keys=False, default=str))


quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
