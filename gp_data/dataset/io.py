"""Atomic file writes and content hashes: the one way gp_data puts a file on disk.

Every file the project writes (shards, tables, ``dataset.json``, checkpoints, samples,
pictures) goes through :func:`atomic_write`: the bytes are written to a hidden temporary
name in the destination folder, fsynced, ``os.replace``-d onto the final name and the folder
is fsynced. A reader, or a process killed half-way, never sees a half-written file, and after
a crash the final name never points at unwritten data.
"""
from __future__ import annotations

import contextlib
import hashlib
import json
import os
import uuid
from collections.abc import Iterator
from pathlib import Path


def utf8_text(s: str | None) -> str | None:
    """``s`` with what UTF-8 cannot encode written as escapes: the undecodable bytes of a file
    name (``os`` decodes them to lone surrogates) as ``\\xff``, any other lone surrogate as
    ``\\udxxx``. Text columns (Arrow, Parquet) refuse lone surrogates, so a garment folder named
    with such bytes would otherwise stop a whole build. Valid text is returned unchanged.
    """
    if s is None or s.isascii():
        return s
    try:
        s.encode("utf-8")
        return s
    except UnicodeEncodeError:
        return s.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace") \
            if _only_escapes(s) else s.encode("utf-8", "backslashreplace").decode("utf-8")


def _only_escapes(s: str) -> bool:
    """Whether every lone surrogate of ``s`` is one ``os.fsdecode`` makes of an undecodable byte."""
    return all(not 0xD800 <= ord(c) <= 0xDFFF or 0xDC80 <= ord(c) <= 0xDCFF for c in s)


def temp_path(path: str | Path) -> Path:
    """A unique hidden temporary name beside ``path`` (same folder, so ``os.replace`` is atomic)."""
    path = Path(path)
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def is_temp(path: str | Path) -> bool:
    """Whether ``path`` is a temporary name made by :func:`temp_path`."""
    name = Path(path).name
    return name.startswith(".") and ".tmp-" in name


def remove_temps(folder: str | Path) -> None:
    """Delete the temporary files a killed writer left in ``folder`` (not recursive)."""
    folder = Path(folder)
    if folder.is_dir():
        for p in folder.iterdir():
            if p.is_file() and is_temp(p):
                p.unlink(missing_ok=True)


def _fsync(path: Path, directory: bool = False) -> None:
    fd = os.open(path, os.O_RDONLY | (getattr(os, "O_DIRECTORY", 0) if directory else 0))
    try:
        os.fsync(fd)
    except OSError:
        if not directory:  # some file systems cannot fsync a folder; a file must be durable
            raise
    finally:
        os.close(fd)


def commit(tmp: str | Path, path: str | Path) -> None:
    """fsync ``tmp``, rename it to ``path`` (atomic within a folder), fsync the folder."""
    tmp, path = Path(tmp), Path(path)
    _fsync(tmp)  # before the rename: the final name must never point at unwritten data
    os.replace(tmp, path)
    _fsync(path.parent, directory=True)  # the rename itself survives a crash


@contextlib.contextmanager
def atomic_write(path: str | Path) -> Iterator[Path]:
    """Context manager yielding a temporary path to write ``path``'s content to.

    On a normal exit the temporary file is committed (:func:`commit`); on an exception it is
    removed and ``path`` is left as it was. ``path``'s folder must exist.

    Example
    -------
    >>> with atomic_write(out / "model.pt") as tmp:
    ...     torch.save(state, tmp)
    """
    path = Path(path)
    tmp = temp_path(path)
    try:
        yield tmp
        commit(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_write(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


def write_text(path: str | Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    write_bytes(path, text.encode())


def append_line(path: str | Path, line: str) -> None:
    """Append one line (UTF-8, newline added) to ``path`` and fsync it (and its folder when the
    file is new): a log that survives a crash up to its last complete line."""
    path = Path(path)
    new = not path.exists()
    with open(path, "a", encoding="utf-8") as f:
        f.write(line + "\n")
        f.flush()
        os.fsync(f.fileno())
    if new:
        _fsync(path.parent, directory=True)


def dumps_json(doc, default=None) -> bytes:
    """Canonical JSON bytes (indent 2, keys in insertion order, exact float repr, trailing newline).

    ``default`` converts objects JSON does not know (as in :func:`json.dumps`); NaN and
    infinities are refused.
    """
    return (json.dumps(doc, indent=2, allow_nan=False, default=default) + "\n").encode()


def write_json(path: str | Path, doc, default=None) -> None:
    """Write ``doc`` as canonical JSON (:func:`dumps_json`) to ``path`` atomically."""
    write_bytes(path, dumps_json(doc, default))


def sha256_file(path: str | Path) -> str:
    """Hex sha256 of a file's bytes (read in 1 MiB blocks)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
