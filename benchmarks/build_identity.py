"""Byte identity of ``gpdata build``: build the real garments, compare every output file's sha256.

Builds ``../shared/data/gcd-specs`` and ``../shared/data/garmentcode-sim`` (2 jobs) and compares
the sha256 of every file of both data sets with the stored reference ``build_identity.json``
(beside this script). A restructuring must leave these bytes unchanged; a change that is meant
to change the output (a new column, a new table) updates the reference with ``--update``.

Usage::

    python benchmarks/build_identity.py [--out DIR] [--update]

Prints one line per file (``same`` / ``DIFFERENT`` / ``new`` / ``missing``) and exits 1 on any
difference. Takes about 25 s on 2 cores.

Bytes are a function of the inputs, the config *and* the libraries that compute and encode them:
pyarrow stamps its version into every Parquet footer, and numpy / Triangle versions may move a
float's last bit. The reference therefore records those versions (``versions``); where the
installed ones differ, the bytes are not comparable and the script says which versions differ and
exits 3 (the test skips with that message; the determinism tests in ``tests/test_build.py`` still
compare builds made side by side). Measured 2026-12-24: the same commit built with pyarrow 26.0.1
and 27.0.0 differs in every Parquet footer, and a fresh install's libraries (numpy 2.4.6, Triangle
20250106) moved the particles, panels and garments tables of the session-4 reference, for that very
commit; with equal versions the bytes are equal (14/14, that commit and main).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gp_data.dataset.build import build_dataset

SHARED = ROOT.parent / "shared" / "data"
SETS = ("gcd-specs", "garmentcode-sim")
REFERENCE = Path(__file__).with_name("build_identity.json")
# the libraries whose versions the bytes depend on (computation and encoding)
LIBRARIES = ("numpy", "pyarrow", "triangle", "PyYAML")
NOT_COMPARABLE = 3


def library_versions() -> dict[str, str]:
    """{"python": "3.11", "numpy": ..., ...}: the versions the built bytes depend on."""
    return {"python": "%d.%d" % sys.version_info[:2], **{name: version(name) for name in LIBRARIES}}


def build_hashes(out_root: Path, jobs: int = 2) -> dict[str, str]:
    """{"<set>/<relative path>": sha256} of every file of the data sets built into ``out_root``."""
    hashes = {}
    for name in SETS:
        out = out_root / name
        build_dataset(SHARED / name, out, overwrite=True, jobs=jobs, progress=False)
        for p in sorted(out.rglob("*")):
            if p.is_file():
                hashes[f"{name}/{p.relative_to(out).as_posix()}"] = hashlib.sha256(_portable(p, name)).hexdigest()
    return hashes


def _portable(path: Path, name: str) -> bytes:
    """The file's bytes, with ``dataset.json``'s ``input_root`` (an absolute path, so it differs
    between checkouts) replaced by the set's name; every other byte is compared as written."""
    data = path.read_bytes()
    if path.name == "dataset.json":
        root = json.loads(data)["input_root"]
        data = data.replace(json.dumps(root).encode(), json.dumps(f"<shared>/data/{name}").encode())
    return data


def compare(got: dict[str, str], want: dict[str, str]) -> list[str]:
    """One line per file; differing files are marked in capitals."""
    lines = []
    for k in sorted(set(got) | set(want)):
        if k not in want:
            lines.append(f"new        {k}")
        elif k not in got:
            lines.append(f"MISSING    {k}")
        else:
            lines.append(f"{'same' if got[k] == want[k] else 'DIFFERENT':<10} {k}")
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="build here (default: a temporary folder)")
    ap.add_argument("--update", action="store_true", help="store the hashes as the new reference")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args(argv)
    if not SHARED.is_dir():
        print(f"no real data at {SHARED}: nothing to compare")
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        got = build_hashes(args.out or Path(tmp), args.jobs)
        seconds = time.perf_counter() - t0
    versions = library_versions()
    if args.update:
        REFERENCE.write_text(json.dumps({"versions": versions, "files": got}, indent=1, sort_keys=True) + "\n")
        print(f"stored {len(got)} hashes in {REFERENCE} ({_describe(versions)})")
        return 0
    reference = json.loads(REFERENCE.read_text())
    differ = {k: (v, versions.get(k)) for k, v in reference["versions"].items() if versions.get(k) != v}
    if differ:
        print("not comparable: the reference was written with other library versions ("
              + ", ".join(f"{k}: reference {old}, here {new}" for k, (old, new) in sorted(differ.items()))
              + "); on this install store a new one with --update after checking the change that needs it")
        return NOT_COMPARABLE
    want = reference["files"]
    lines = compare(got, want)
    print("\n".join(lines))
    bad = [ln for ln in lines if not ln.startswith("same")]
    print(f"{len(lines) - len(bad)}/{len(lines)} files byte-identical to {REFERENCE.name} ({seconds:.1f} s)")
    return 1 if bad else 0


def _describe(versions: dict[str, str]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(versions.items()))


if __name__ == "__main__":
    raise SystemExit(main())
