"""An advisory lock on a build's output folder: one build (or overwrite) at a time.

``OUT/.gpdata.lock`` is locked with ``flock`` (released by the kernel when the holder dies, so a
``kill -9`` never leaves a stale lock) and holds the owner's pid, host and start time, which a
second build quotes when it refuses. The file is removed by its holder on release; a process
that locked a file another one had just removed notices (the path no longer names its inode)
and tries again. ``flock`` is per host on most network filesystems: two builds from different
machines into one shared folder are not excluded there (docs/guarantees.md).
"""
from __future__ import annotations

import fcntl
import json
import os
import socket
import time
from pathlib import Path

from gp_data.errors import GPDataError

LOCK_NAME = ".gpdata.lock"


class OutputLocked(GPDataError):
    """Another process holds the output folder's lock."""


class OutputLock:
    """Hold ``folder/.gpdata.lock`` exclusively (``with OutputLock(out): ...``).

    Raises
    ------
    OutputLocked
        At once (never waits) when another process holds it, naming that process.
    """

    def __init__(self, folder: str | Path):
        self.path = Path(folder) / LOCK_NAME
        self.fd: int | None = None

    def acquire(self) -> OutputLock:
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder(fd)
                os.close(fd)
                raise OutputLocked(f"{self.path.parent} is in use by another build ({holder}); wait for it to "
                                   f"finish, or remove {self.path} if that process is gone") from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the holder removed the file between our open and our lock: again
        owner = {"pid": os.getpid(), "host": socket.gethostname(), "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(owner).encode())
        os.fsync(fd)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is None:
            return
        try:
            self.path.unlink(missing_ok=True)  # while still locked: nobody can hold the removed file
        finally:
            os.close(self.fd)  # closing releases the flock
            self.fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


def _holder(fd: int) -> str:
    try:
        d = json.loads(os.pread(fd, 4096, 0) or b"{}")
        return f"pid {d['pid']} on {d['host']}, since {d['started']}"
    except (OSError, ValueError, KeyError, TypeError):
        return "a process that has not written its name yet"
