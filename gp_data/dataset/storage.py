"""Object storage (any fsspec URL: ``s3://bucket/prefix``, ``gs://...``) for build inputs and data sets.

Credentials and endpoints come the standard way of each file system (for S3:
``AWS_ENDPOINT_URL``, ``AWS_ACCESS_KEY_ID``, ``AWS_SECRET_ACCESS_KEY``, ``AWS_DEFAULT_REGION``),
so a local S3-compatible server needs no flag.

How gp_data uses a store (see docs/scale.md for why):

- **Inputs** (``RAW`` a URL): garment folders are found by one recursive listing (a folder
  is a garment when it holds ``<folder name>_specification.json``, as on disk); each worker
  copies one garment folder's files to a local temporary folder, processes it and deletes
  it. Nothing else of RAW is read.
- **Outputs** (``OUT`` a URL): the build runs in a local work folder of the driver
  (:func:`work_dir`, kept across runs so ``--resume`` works after a crash), then
  :func:`publish` uploads the data set's files and ``dataset.json`` last. On an object store a
  single PUT is atomic (an object appears whole or not at all, there is no rename), so
  "atomic" means: every object is written once, whole, under its final name, and the data
  set exists for readers exactly when ``dataset.json`` exists, which is put after every file
  it lists. Overwriting deletes ``dataset.json`` first.
- **Readers** (``validate``, ``filter``, the training loader) given a URL read a local copy
  (:func:`local_dataset`): ``dataset.json`` first, then every file it lists, each checked
  against the sizes and sha256 in ``dataset.json`` and kept in a cache, so a second read
  downloads nothing.
"""
from __future__ import annotations

import hashlib
import json
import os
import posixpath
import shutil
import tempfile
from pathlib import Path

from gp_data.dataset.io import sha256_file, write_bytes
from gp_data.errors import GPDataError

DATASET_JSON = "dataset.json"


def is_url(path) -> bool:
    """Whether ``path`` names a location of a non-local file system (``scheme://...``)."""
    return isinstance(path, str) and "://" in path and not path.startswith("file://")


def filesystem(url: str):
    """(fsspec file system, path inside it) of ``url``; a missing driver names its package."""
    try:
        from fsspec.core import url_to_fs
    except ImportError:
        raise GPDataError("URLs need fsspec: pip install gp_data[s3]") from None
    try:
        fs, path = url_to_fs(url)
        fs.invalidate_cache()  # listings must see what other processes wrote since (no stale dircache)
        return fs, path
    except (ImportError, ValueError) as exc:
        raise GPDataError(f"cannot open {url}: {exc} (S3 needs: pip install gp_data[s3])") from None


def _cache_root() -> Path:
    return Path(os.environ.get("GPDATA_CACHE") or Path.home() / ".cache" / "gp_data")


def _key(url: str) -> str:
    return hashlib.sha256(url.rstrip("/").encode()).hexdigest()[:16]


def work_dir(url: str) -> Path:
    """The driver's local folder where a build for the output ``url`` runs (kept for resume)."""
    return _cache_root() / "out" / _key(url)


def join(url: str, rel: str) -> str:
    return url.rstrip("/") + "/" + rel if rel not in ("", ".") else url.rstrip("/")


# ----------------------------------------------------------------------------- inputs
def find_garments(url: str) -> list[str]:
    """Garment folders under ``url`` as paths relative to it (POSIX; ``.`` for ``url`` itself),
    sorted by (folder name, relative path) like :func:`gp_data.dataset.build.discover`."""
    fs, root = filesystem(url)
    root = root.rstrip("/")
    try:
        files = fs.find(root)
    except (OSError, ValueError) as exc:
        raise GPDataError(f"cannot list the input root {url}: {exc}") from None
    if not files:
        raise GPDataError(f"input root {url} holds no files")
    found = set()
    for f in files:
        rel = posixpath.relpath(f, root)
        parts = rel.split("/")
        if any(p.startswith(".") for p in parts[:-1]):
            continue  # hidden folders (.staging of a build written inside its input), as on disk
        folder = "/".join(parts[:-1]) or "."
        name = posixpath.basename(root) if folder == "." else parts[-2]
        if parts[-1] == f"{name}_specification.json":
            found.add(folder)
    return sorted(found, key=lambda s: (posixpath.basename(s) if s != "." else posixpath.basename(root), s))


def folder_name(url: str, source: str) -> str:
    return posixpath.basename(filesystem(url)[1].rstrip("/")) if source == "." else posixpath.basename(source)


def stamp(url: str, source: str) -> list:
    """The input stamp of a garment folder on a store: sorted (name, size, ETag or mtime)."""
    fs, root = filesystem(url)
    try:
        entries = fs.ls(posixpath.join(root.rstrip("/"), source) if source != "." else root, detail=True)
    except OSError as exc:
        return [["?", -1, str(exc)]]
    out = []
    for e in sorted(entries, key=lambda e: e["name"]):
        if e.get("type") == "file":
            tag = e.get("ETag") or e.get("etag") or e.get("mtime") or e.get("LastModified") or ""
            out.append([posixpath.basename(e["name"]), int(e.get("size") or 0), str(tag)])
    return out


def fetch_folder(url: str, source: str, dest: Path) -> Path:
    """Copy the files (not sub-folders) of garment folder ``source`` under ``url`` into
    ``dest/<folder name>``; returns that folder (missing from the store: an empty folder)."""
    fs, root = filesystem(url)
    remote = posixpath.join(root.rstrip("/"), source) if source != "." else root.rstrip("/")
    local = Path(dest) / folder_name(url, source)
    local.mkdir(parents=True, exist_ok=True)
    try:
        entries = fs.ls(remote, detail=True)
    except FileNotFoundError:
        return local  # vanished since discovery: the garment fails as missing_file, as on disk
    for e in entries:
        if e.get("type") == "file":
            fs.get_file(e["name"], str(local / posixpath.basename(e["name"])))
    return local


# ----------------------------------------------------------------------------- outputs
def dataset_files(local: Path) -> list[str]:
    """The files of the finished data set in ``local`` (relative POSIX paths), dataset.json last."""
    files = sorted(p.relative_to(local).as_posix() for p in local.rglob("*")
                   if p.is_file() and not any(part.startswith(".") for part in p.relative_to(local).parts))
    files.remove(DATASET_JSON)
    return [*files, DATASET_JSON]


def remote_is_dataset(url: str) -> bool:
    fs, root = filesystem(url)
    return fs.exists(posixpath.join(root.rstrip("/"), DATASET_JSON))


def remote_entries(url: str) -> list[str]:
    """Names directly under ``url`` (empty when it does not exist)."""
    fs, root = filesystem(url)
    try:
        return sorted(posixpath.basename(p.rstrip("/")) for p in fs.ls(root.rstrip("/"), detail=False))
    except FileNotFoundError:
        return []


def clear_remote(url: str) -> None:
    """Delete a data set under ``url``: dataset.json first (it stops being a data set at once)."""
    fs, root = filesystem(url)
    root = root.rstrip("/")
    top = posixpath.join(root, DATASET_JSON)
    if fs.exists(top):
        fs.rm_file(top)
    rest = [p for p in fs.find(root)]
    if rest:
        fs.rm(rest)


def publish(local: Path, url: str) -> None:
    """Upload the finished data set in ``local`` to ``url``, ``dataset.json`` last.

    Objects of an earlier data set under ``url`` that the new one does not list are deleted
    after ``dataset.json`` is taken down and before the new one is put.
    """
    fs, root = filesystem(url)
    root = root.rstrip("/")
    files = dataset_files(local)
    top = posixpath.join(root, DATASET_JSON)
    if fs.exists(top):
        fs.rm_file(top)
    stale = [p for p in (fs.find(root) if fs.exists(root) else [])
             if posixpath.relpath(p, root) not in files]
    if stale:
        fs.rm(stale)
    for rel in files:
        fs.put_file(str(local / rel), posixpath.join(root, rel))


# ----------------------------------------------------------------------------- readers
def local_dataset(path) -> Path:
    """A local folder holding the data set ``path``: ``path`` itself when local, else a
    verified cached copy of the data set at the URL (see the module docstring)."""
    if not is_url(path):
        return Path(path)
    fs, root = filesystem(path)
    root = root.rstrip("/")
    try:
        raw = fs.cat_file(posixpath.join(root, DATASET_JSON))
    except FileNotFoundError:
        raise GPDataError(f"{path} is not a finished gp_data data set (no dataset.json)") from None
    except OSError as exc:
        raise GPDataError(f"cannot read {path}/{DATASET_JSON}: {exc}") from None
    local = _cache_root() / "datasets" / _key(path)
    local.mkdir(parents=True, exist_ok=True)
    try:
        info = json.loads(raw)
    except ValueError:
        info = {}
    wanted = {}
    for s in info.get("shards", []) if isinstance(info, dict) else []:
        wanted[s["path"]] = s.get("sha256")
    for key in ("garments", "panels", "patterns", "stitches"):
        e = info.get(key) if isinstance(info, dict) else None
        if isinstance(e, dict) and isinstance(e.get("path"), str):
            wanted[e["path"]] = e.get("sha256")
        elif isinstance(e, dict):  # pattern tables nest their files one level down
            for v in e.values():
                if isinstance(v, dict) and isinstance(v.get("path"), str):
                    wanted[v["path"]] = v.get("sha256")
    listed = {posixpath.relpath(p, root) for p in fs.find(root)}
    for rel in sorted(listed - {DATASET_JSON}):
        if rel.startswith(".") or "/." in rel:
            continue
        dst = local / rel
        sha = wanted.get(rel)
        if dst.is_file() and sha is not None and sha256_file(dst) == sha:
            continue  # cached and verified
        dst.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=dst.parent, prefix=f".{dst.name}.tmp-", delete=False) as tmp:
            pass
        try:
            fs.get_file(posixpath.join(root, rel), tmp.name)
            os.replace(tmp.name, dst)
        finally:
            Path(tmp.name).unlink(missing_ok=True)
    for p in sorted(local.rglob("*")):  # files of an earlier version of the data set
        if p.is_file() and p.relative_to(local).as_posix() not in listed:
            p.unlink()
    write_bytes(local / DATASET_JSON, raw)  # last: the copy is complete when it has its index
    return local


def cleanup(path: Path) -> None:
    shutil.rmtree(path, ignore_errors=True)
