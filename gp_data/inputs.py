"""The one guard every garment input file passes before it is opened.

A garment folder may hold anything under a file's name: a dangling link, a directory, a FIFO
(opening it would block the build), a device (``/dev/zero`` would never end), a file without
read permission, or a sparse file of many gigabytes. Each is refused here from ``os.stat``
alone, with its own category and the file named, so a reader never opens what it cannot read.
"""
from __future__ import annotations

import os
import stat
from pathlib import Path

from gp_data.errors import GarmentError


def check_input_file(path: str | Path, what: str, max_bytes: float, limit: str) -> int:
    """Refuse an input file that cannot be read as a regular file of sane size.

    Parameters
    ----------
    path : the file
    what : what the file is, for the message ("specification", "draped mesh", ...)
    max_bytes : the largest size accepted (bytes)
    limit : how the limit is named in the message (``"max_file_mb=512"``, ``"1 MB"``)

    Returns
    -------
    int: its size (bytes).

    Raises
    ------
    GarmentError
        ``missing_file`` (no such file); ``unreadable`` (dangling link, directory, device,
        FIFO, socket, no read permission, stat failed); ``input_too_large`` (over ``max_bytes``).
    """
    try:
        st = os.stat(path)
    except FileNotFoundError:
        if os.path.islink(path):
            raise GarmentError("unreadable", f"{what} is a dangling symbolic link", file=path) from None
        raise GarmentError("missing_file", f"{what} file not found", file=path) from None
    except OSError as exc:
        raise GarmentError("unreadable", f"cannot stat the {what}: {exc.strerror}", file=path) from None
    if not stat.S_ISREG(st.st_mode):
        kind = "a directory" if stat.S_ISDIR(st.st_mode) else "not a regular file (device, FIFO or socket)"
        raise GarmentError("unreadable", f"{what} is {kind}", file=path)
    if not os.access(path, os.R_OK):
        raise GarmentError("unreadable", f"{what} is not readable (permission denied)", file=path)
    if st.st_size > max_bytes:
        raise GarmentError("input_too_large", f"{what} is {st.st_size / 2**20:.0f} MB, more than {limit}",
                           file=path)
    return int(st.st_size)
