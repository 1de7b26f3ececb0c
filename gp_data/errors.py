"""gp_data's exception hierarchy.

Every failure that a garment's inputs can cause is a :class:`GarmentError` with a stable
``category`` (a short snake_case string recorded in the data-set manifest), the file it
concerns, the JSON path or field inside that file when there is one, and a human reason.
"""
from __future__ import annotations

import errno
import re

# The stable categories. Adding one is fine; renaming one breaks manifests.
CATEGORIES = (
    "missing_file",
    "bad_json",
    "bad_yaml",
    "schema_violation",
    "unknown_curvature",
    "open_edge_loop",
    "self_intersecting_panel",
    "degenerate_panel",
    "mesh_parse_error",
    "vertex_count_mismatch",
    "segmentation_mismatch",
    "non_finite",
    "uv_fit_failed",
    "outline_mismatch",
    "degenerate_mesh",  # flat panel mesh with zero-area or flipped faces (ingest)
    "remesh_failed",
    "lift_failed",
    "overlap",
    "out_of_bbox",
    # hostile or odd input (issue 16): each is the input's fault, never a bug
    "duplicate_key",  # a JSON object names the same key twice (last-one-wins would silently pick one)
    "bad_stitch",  # a stitch from an edge to itself, or the same stitch twice
    "number_out_of_range",  # a finite number too large for the geometry (1e308, 400-digit literals, units 1e-300)
    "nesting_too_deep",  # JSON nested deeper than any specification (would exhaust the parser's stack)
    "input_too_large",  # a file (or one line of it) far larger than its garment can need
    "too_large",  # the garment's estimated work (panel extent, outline points, particles) is absurd
    "resource_limit",  # the garment ran past its per-garment time or memory budget
    "unreadable",  # a file or folder that exists but cannot be read (permissions, a directory, a device, a dangling link)
    "outside_root",  # a garment folder that is a symbolic link to a place outside the input root
    "pattern_too_large",  # more panels or edges than the pattern tensor holds (M_MAX, E_MAX)
    "worker_lost",  # the worker running the garment died every time (crash, OOM kill); see dataset/backends.py
    "bad_particles",  # particles a pattern cannot be recovered from (no boundary flags, one panel, too few)
    "internal_error",
)


# Longest message or field kept (characters): an input's own text (a 10 MB string where a number
# goes, 10^5 unknown panel names) is quoted in its error, and would otherwise be copied whole into
# the garments table and every report for each such garment.
MAX_TEXT = 2000


def clip_text(s: str | None, limit: int = MAX_TEXT) -> str | None:
    """``s`` cut to ``limit`` characters, saying how many were cut; None and short text unchanged."""
    if s is None or len(s) <= limit:
        return s
    return f"{s[:limit]}... ({len(s) - limit} more characters cut)"


class GPDataError(Exception):
    """Base class of every error gp_data raises on purpose."""


class ConfigError(GPDataError):
    """A bad build/training configuration (not a garment's fault)."""


class GarmentError(GPDataError):
    """A garment's inputs are unusable.

    Parameters
    ----------
    category : str
        One of :data:`CATEGORIES`.
    message : str
        What is wrong, for a person.
    file : str, optional
        The offending file (path as given).
    field : str, optional
        JSON path (``$.pattern.panels.left_ftorso.edges[3].curvature``) or line/field name.
    """

    def __init__(self, category: str, message: str, file: str | None = None, field: str | None = None):
        if category not in CATEGORIES:
            raise ValueError(f"unknown error category {category!r}")
        self.category = category
        self.message = clip_text(message)
        self.file = None if file is None else str(file)
        self.field = clip_text(field)
        super().__init__(str(self))

    def __str__(self) -> str:
        where = ""
        if self.file:
            where = f" [{self.file}"
            where += f" at {self.field}]" if self.field else "]"
        elif self.field:
            where = f" [at {self.field}]"
        return f"{self.category}: {self.message}{where}"

    def to_dict(self) -> dict:
        return {"category": self.category, "message": str(self), "file": self.file, "field": self.field}

    def __reduce__(self):  # picklable across joblib / dask workers
        return (type(self), (self.category, self.message, self.file, self.field))


class BudgetExceeded(GPDataError):
    """A garment ran past its per-garment time budget (raised inside the worker)."""


def classify(exc: BaseException) -> tuple[str, str]:
    """(category, message) for an exception that escaped a garment's stages.

    Exceptions that only the input can cause get their own category (a vertex of 1e308
    overflows, a 200,000-deep array recurses, a garment exhausts its budget, a file cannot be
    read); anything else is ``internal_error``, a bug in gp_data.
    """
    text = f"{type(exc).__name__}: {exc}"
    if isinstance(exc, GarmentError):
        return exc.category, str(exc)
    if isinstance(exc, (MemoryError, BudgetExceeded)):
        what = "memory" if isinstance(exc, MemoryError) else "time"
        return "resource_limit", f"garment exceeded its {what} budget ({text})"
    if isinstance(exc, RecursionError):
        return "nesting_too_deep", f"input nested too deeply ({text})"
    if isinstance(exc, OverflowError):
        return "number_out_of_range", f"a number of the input is out of range ({text})"
    if isinstance(exc, OSError):
        where = f" [{exc.filename}]" if exc.filename else ""
        return "unreadable", f"cannot read an input file: {exc.strerror or exc}{where}"
    return "internal_error", text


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


# "pass resume=True (--resume)" / "bounds=(l, r, b, t) (gpdata edit --bounds L,R,B,T)" / "out_dir (--out)":
# the library's messages name the Python argument and the flag; a command line shows only the flag
_ARGUMENT_AND_FLAG = re.compile(r"\b[a-z_]+=(?:True|False|\([^()]*\)) \((?:gpdata [a-z]+ )?(--[^()]*)\)"
                                r"|\b[a-z]+_[a-z_]+ \((--[a-z-]+)\)")


def command_line_message(message: str) -> str:
    """``message`` as the command line shows it: every ``argument=value (--flag ...)`` the library
    names for its Python callers becomes the flag alone (``pass --resume``), so that a ``gpdata``
    user is told only of options the command has.

    Example
    -------
    >>> command_line_message("pass resume=True (--resume) or overwrite=True (--overwrite)")
    'pass --resume or --overwrite'
    """
    return _ARGUMENT_AND_FLAG.sub(lambda m: m.group(1) or m.group(2), message)
