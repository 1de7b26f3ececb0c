"""Helpers shared by every command: one-line errors, JSON output."""
from __future__ import annotations

import functools
import json
import os
import pickle
import sys
from pathlib import Path

import click

from gp_data.dataset.storage import is_url
from gp_data.errors import GPDataError, command_line_message, os_error_line


class PathOrURL(click.ParamType):
    """A local path (``pathlib.Path``; ``exists=True`` checks it) or an fsspec URL (``str``)."""

    name = "path|url"

    def __init__(self, exists: bool = False):
        self.exists = exists

    def convert(self, value, param, ctx):
        if isinstance(value, str) and is_url(value):
            return value
        p = Path(value)
        if self.exists and not p.exists():
            self.fail(f"'{value}' does not exist", param, ctx)
        return p


EXIT_INTERRUPTED = 130
EXIT_INTERNAL = 2  # as a build with internal_error rows


def library_errors(fn):
    """Turn gp_data's exceptions, and the OS errors and bad files a user can cause, into one
    line on stderr and a non-zero exit code (1; 130 when interrupted; 2 for a bug in gp_data,
    whose traceback ``GPDATA_DEBUG=1`` shows). No traceback reaches the user."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except GPDataError as exc:
            click.echo(f"error: {command_line_message(str(exc))}", err=True)
            sys.exit(1)
        except ImportError as exc:  # a missing optional extra names what to install
            click.echo(f"error: {exc}", err=True)
            sys.exit(1)
        except OSError as exc:
            outs = [str(v) for k, v in kwargs.items() if k in ("out_dir", "out", "json_path", "html") and v]
            click.echo(f"error: {os_error_line(exc, outs)}", err=True)
            sys.exit(1)
        except MemoryError:
            click.echo("error: out of memory; use fewer --jobs or a smaller configuration", err=True)
            sys.exit(1)
        except pickle.UnpicklingError as exc:  # never echo pickle's advice to load untrusted files unsafely
            click.echo(f"error: not a gp_data file that can be loaded safely ({type(exc).__name__})", err=True)
            sys.exit(1)
        except KeyboardInterrupt:
            click.echo("interrupted; finished work is kept (a build continues with --resume)", err=True)
            sys.exit(EXIT_INTERRUPTED)
        except (click.exceptions.ClickException, click.exceptions.Exit, click.exceptions.Abort):
            raise  # click's own exits and usage errors: click handles them
        except Exception as exc:
            if os.environ.get("GPDATA_DEBUG"):
                raise
            click.echo(f"error: internal error in gp_data ({type(exc).__name__}: {exc}); this is a bug, please "
                       "report it (GPDATA_DEBUG=1 shows the traceback)", err=True)
            sys.exit(EXIT_INTERNAL)

    return wrapper


def echo_json(obj) -> None:
    click.echo(json.dumps(obj, indent=None, sort_keys=False, default=str))


quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
