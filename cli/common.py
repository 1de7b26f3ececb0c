"""Helpers shared by every command: one-line errors, JSON output."""
from __future__ import annotations

import errno
import functools
import json
import pickle
import sys

import click

from gp_data.errors import GPDataError


class PathOrURL(click.ParamType):
    """A local path (``pathlib.Path``; ``exists=True`` checks it) or an fsspec URL (``str``)."""

    name = "path|url"

    def __init__(self, exists: bool = False):
        self.exists = exists

    def convert(self, value, param, ctx):
        from pathlib import Path

        from gp_data.dataset.storage import is_url

        if isinstance(value, str) and is_url(value):
            return value
        p = Path(value)
        if self.exists and not p.exists():
            self.fail(f"'{value}' does not exist", param, ctx)
        return p


# What a user can cause (a full disk, a file-size limit, permissions, a read-only mount) and
# how to say it; any other OSError is shown with the system's own text.
OS_CAUSES = {
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large (a file-size limit, ulimit -f, or the file system's maximum)",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOENT: "no such file or folder",
    errno.ENOTDIR: "a path component is not a folder",
    errno.EISDIR: "is a folder, not a file",
    errno.EMFILE: "too many open files (ulimit -n)",
    errno.ENFILE: "too many open files on the system",
    errno.EIO: "input/output error (a failing disk or a lost network mount)",
    errno.ENAMETOOLONG: "file name too long",
    errno.ESTALE: "stale network file handle",
}
EXIT_INTERRUPTED = 130


def os_error_line(exc: OSError, outputs: list[str] | None = None) -> str:
    """One line for an OSError: the path (or the command's output folders when the OS did not
    say which file) and the cause."""
    cause = OS_CAUSES.get(exc.errno) or exc.strerror or str(exc)
    code = f" (errno {exc.errno} {errno.errorcode.get(exc.errno, '')})" if exc.errno else ""
    if exc.filename:
        where = f"{exc.filename}" + (f" -> {exc.filename2}" if getattr(exc, "filename2", None) else "")
    elif outputs:
        where = "while writing under " + ", ".join(outputs)
    else:
        where = "an input or output file"
    hint = ""
    if exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        hint = "; finished work is kept: free space (or raise the limit) and run the command again with --resume"
    return f"{where}: {cause}{code}{hint}"


def library_errors(fn):
    """Turn gp_data's exceptions, and the OS errors and bad files a user can cause, into one
    line on stderr and a non-zero exit code (1; 130 when interrupted). No traceback reaches
    the user."""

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

    return wrapper


def echo_json(obj) -> None:
    click.echo(json.dumps(obj, indent=None, sort_keys=False, default=str))


quiet_option = click.option("--quiet", "-q", is_flag=True, help="No progress bar.")
